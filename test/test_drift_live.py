"""The drift watch over real DDS: the node (its own process, use_sim_time) watches a stored
calibration (`watch_result`) while `axbycz_simulate --live` streams the PUMA 560 cell at
the paper's high noise with Z moved by 1 deg / 3 mm halfway (`--step-at`, `--step-z`).

Covered: /diagnostics says moved, Z, within the goal's delay (ERROR level); ``~/verify``
says what moved in one line; ``~/repair`` puts a Z within 0.2 deg / 2 mm of the new truth on
/tf_static; with ``drift_action: repair`` the node does so by itself, no service called,
once 20 samples after the change are in; the node's samples replayed with ``axbycz_offline --verify`` give the same
alarm and exit 4, the samples before the step exit 0 without an alarm.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from axbycz_calib.apps.bench_drift import step_pose
from axbycz_calib.core.lie import pose_error
from axbycz_calib.core.residuals import residuals
from axbycz_calib.core.solver import calibrate
from axbycz_calib.data.drift_watch import AUTO_REPAIR_SAMPLES
from axbycz_calib.data.store import Samples, read_samples_file, write_samples_file
from axbycz_calib.io.result import from_calibration, write_result
from axbycz_calib.sim import paper as sim

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_helpers

pytestmark = pytest.mark.ros

NS = "t_drift"
NM = sim.noise_model("high")
NOISE = {"noise_rot_a_deg": math.degrees(NM.rot_a), "noise_trans_a_mm": NM.trans_a * 1e3,
         "noise_rot_b_deg": math.degrees(NM.rot_b), "noise_trans_b_mm": NM.trans_b * 1e3,
         "noise_rot_c_deg": math.degrees(NM.rot_c), "noise_trans_c_mm": NM.trans_c * 1e3}
CONFIGURATIONS = 50
PERIOD = 0.6 + 0.3 + 1.2  # s of simulated time per configuration: move, settle, dwell
STEP_AFTER = CONFIGURATIONS // 2  # configurations before Z moves


def _svc(name: str) -> str:
    return f"/{NS}/axbycz_calibration/{name}"


def _stream(tmp, configurations: int, extra: dict, during=None) -> dict:
    """A calibration from 100 samples written to tmp/cell.yaml, the node watching it
    (`extra`: more parameters) while the simulator streams `configurations` dwells with Z
    moved by 1 deg / 3 mm after 25 of them; then `during(client, out)` (the service calls),
    /tf_static and the node's exit code and log."""
    from diagnostic_msgs.msg import DiagnosticArray
    from tf2_msgs.msg import TFMessage

    rng = np.random.default_rng(19)
    T = sim.TRUTH_TABLE_I
    cal = sim.puma_samples(rng, 100, "high", gaussian=True)
    res = calibrate(cal.A, cal.B, cal.C, noise=NM)
    write_result(tmp / "cell.yaml", from_calibration(res, None, source="offline"))
    Zn = step_pose(T[2], math.radians(1.0), 0.003, rng)
    rpy = Rotation.from_matrix(Zn[:3, :3]).as_euler("xyz", degrees=True)
    z6 = ",".join(f"{float(v)!r}" for v in [*(Zn[:3, 3] * 1e3), *rpy])
    env = dict(os.environ, PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    params = dict(ros_helpers.FAST_CAPTURE, use_sim_time=True, watch_result=str(tmp / "cell.yaml"),
                  samples_file=str(tmp / "samples.jsonl"), output_file=str(tmp / "repaired.yaml"), **NOISE,
                  **extra)
    out: dict = {"tmp": tmp, "Zn": Zn, "res": res}
    with ros_helpers.RosClient() as client:
        node = ros_helpers.start_node(tmp, params, env, namespace=NS)
        try:
            client.wait_for_service(_svc("repair"), proc=node)
            simp = ros_helpers.Proc(
                [sys.executable, "-m", "axbycz_calib.apps.simulate", "--live", "--rate", "8", "--clock",
                 "--configurations", str(configurations), "--noise", "high", "--gaussian", "--seed", "19",
                 "--robot-rate", "50", "--tracker-rate", "30", "--move-time", "0.6", "--max-joint-speed", "1000",
                 "--settle-time", "0.3", "--dwell-time", "1.2", "--step-at", str(PERIOD * STEP_AFTER),
                 f"--step-z={z6}", "--params", str(tmp / "node_params.yaml"), "--wait-subscribers", "1",
                 "--quiet"], tmp / "sim.log", env, cwd=tmp)
            diags: list = []
            sub = client.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 100)
            end = time.monotonic() + 240
            while simp.p.poll() is None and time.monotonic() < end:
                client.spin(0.1)
            assert simp.wait(10) == 0, simp.log()
            client.spin(1.0)  # the last samples through the watch and one more report
            client.node.destroy_subscription(sub)
            out["diagnostics"] = [ros_helpers.diagnostics_values(a) for a in diags]
            out["levels"] = [a.status[0].level for a in diags if a.status]
            if during is not None:
                during(client, out)
            out["tf"] = client.latched(TFMessage, "/tf_static", 10)
        finally:
            out["node_rc"] = node.stop()
            out["log"] = node.log()
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    def calls(client, out: dict) -> None:
        out["verify"] = client.call(_svc("verify"))
        out["repair"] = client.call(_svc("repair"))

    return _stream(tmp_path_factory.mktemp("drift_live"), CONFIGURATIONS, {}, calls)


@pytest.fixture(scope="module")
def auto(tmp_path_factory):
    """drift_action: repair, no target: the node repairs Z by itself, no service called."""
    return _stream(tmp_path_factory.mktemp("drift_auto"), STEP_AFTER + AUTO_REPAIR_SAMPLES + 15,
                   {"drift_action": "repair"})


def _step_index(smp: Samples, res, Zn) -> int:
    """The first sample of the moved scene: its residual fits the new Z better."""
    old = residuals(smp.A, smp.B, smp.C, res.X, res.Y, res.Z)[0]
    new = residuals(smp.A, smp.B, smp.C, res.X, res.Y, Zn)[0]
    after = np.nonzero(new < old)[0]
    return int(after[0])


def _alarm(log: str) -> tuple[int, str]:
    m = re.search(r"drift watch: MOVED: (\w) moved by .* \(alarm at sample (\d+)", log)
    assert m, log[-3000:]
    return int(m.group(2)), m.group(1)


def test_diagnostics_say_moved_z_within_the_goal(run):
    smp = read_samples_file(run["tmp"] / "samples.jsonl")
    assert len(smp) >= CONFIGURATIONS - 5, len(smp)
    k = _step_index(smp, run["res"], run["Zn"])
    assert CONFIGURATIONS / 2 - 5 <= k <= CONFIGURATIONS / 2 + 5, k
    moved = [d for d in run["diagnostics"] if d.get("drift.state") == "moved"]
    assert moved, [d.get("drift.state") for d in run["diagnostics"]]
    last = moved[-1]
    assert last["drift.transform"] == "Z"
    assert float(last["drift.rotation_deg"]) == pytest.approx(1.0, abs=0.3)
    assert float(last["drift.translation_mm"]) == pytest.approx(3.0, abs=1.5)
    assert max(run["levels"]) == bytes([2])  # ERROR once moved
    alarm, key = _alarm(run["log"])
    assert key == "Z"
    assert 1 <= alarm - k + 1 <= 6, (alarm, k)  # the goal: at most 6 for 0.5 deg at high noise
    # before the step: never moved
    assert all(d.get("drift.state") != "moved" for d in run["diagnostics"][: 3]), run["diagnostics"][:3]


def test_verify_and_repair_put_the_new_z_on_tf_static(run):
    ok, msg = run["verify"]
    assert ok and msg.startswith("NOT consistent") and "Z moved by" in msg, msg
    ok, msg = run["repair"]
    assert ok, msg
    assert msg.startswith("repaired Z from ") and "published on /tf_static" in msg, msg
    _assert_new_z_on_tf_static(run)


def _assert_new_z_on_tf_static(out: dict) -> None:
    """The last /tf_static has Z within 0.2 deg / 2 mm of the moved truth; the node exited 0."""
    (tf,) = out["tf"][-1:]
    z = {t.child_frame_id: t for t in tf.transforms}["marker"]
    assert z.header.frame_id == "marker_flange"
    Z = ros_helpers.matrix_of(z.transform.translation, z.transform.rotation)
    er, et = pose_error(Z, out["Zn"])
    assert math.degrees(float(er)) < 0.2 and float(et) * 1e3 < 2.0, (math.degrees(float(er)), float(et) * 1e3)
    assert out["node_rc"] == 0


def test_drift_action_repair_puts_the_new_z_on_tf_static_by_itself(auto):
    alarm, key = _alarm(auto["log"])
    assert key == "Z"
    m = re.search(r"drift_action repair: repaired Z from (\d+) samples \(the other two held\): .*/tf_static",
                  auto["log"])
    assert m, auto["log"][-3000:]
    smp = read_samples_file(auto["tmp"] / "samples.jsonl")
    k = _step_index(smp, auto["res"], auto["Zn"])
    # no target set: once 20 samples after the alarm's change point are in (the watch is fed at each
    # /diagnostics report, a few samples at a time)
    assert AUTO_REPAIR_SAMPLES <= int(m.group(1)) <= AUTO_REPAIR_SAMPLES + 5, m.group(1)
    assert 1 <= alarm - k + 1 <= 6, (alarm, k)
    assert len(re.findall(r"drift_action repair: repaired", auto["log"])) == 1, auto["log"][-3000:]
    _assert_new_z_on_tf_static(auto)


def test_offline_gives_the_same_alarm_and_exit_codes(run):
    tmp = run["tmp"]
    noise = [f"--set={k}={float(v)!r}" for k, v in NOISE.items()]
    cmd = [sys.executable, "-m", "axbycz_calib.apps.offline", "--quiet", "--verify", str(tmp / "cell.yaml")]
    r = subprocess.run([*cmd[:3], str(tmp / "samples.jsonl"), *cmd[3:], "-o", str(tmp / "v.yaml"), *noise],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 4, r.stdout + r.stderr
    alarms = yaml.safe_load((tmp / "v.yaml").read_text())["drift"]["alarms"]
    assert [(a["sample"], a["transform"]) for a in alarms[:1]] == [_alarm(run["log"])]
    smp = read_samples_file(tmp / "samples.jsonl")
    k = _step_index(smp, run["res"], run["Zn"])
    write_samples_file(tmp / "before.jsonl", Samples(smp.A[:k], smp.B[:k], smp.C[:k], smp.stamps[:k]))
    r = subprocess.run([*cmd[:3], str(tmp / "before.jsonl"), *cmd[3:], "-o", str(tmp / "b.yaml"), *noise],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert yaml.safe_load((tmp / "b.yaml").read_text())["drift"]["alarms"] == []


@pytest.mark.parametrize("case", ["missing", "no_covariance"])
def test_a_bad_watch_result_stops_the_node_with_one_line(tmp_path, case):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    if case == "missing":
        result, want = str(tmp_path / "nope.yaml"), "no such result file"
    else:
        d = sim.paper_samples(0, 20, "low")
        res = calibrate(d.A, d.B, d.C, method="paper")
        write_result(tmp_path / "paper.yaml", from_calibration(res, None))
        result, want = str(tmp_path / "paper.yaml"), "the result has no covariance"
    pfile = tmp_path / "p.yaml"
    pfile.write_text(f"axbycz_calibration:\n  ros__parameters:\n    watch_result: '{result}'\n    samples_file: ''\n")
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.ros", "--ros-args", "--params-file", str(pfile)],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("calibration_node: error: "), lines
    assert f"watch_result: {result}: {want}" in lines[0], lines
