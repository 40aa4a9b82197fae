"""The drift watch of a point tracker over real DDS: the node (``tracker_type: point``, its
own process, use_sim_time) watches a stored point calibration (`watch_result`) while
`axbycz_simulate --live --tracker point` (PointStamped) streams the PUMA 560 cell at the
paper's high noise with the marker point z moved by 3 mm halfway (``--step-at --step-z``).

Covered: /diagnostics says moved, z (in mm only) within a few samples; ``~/verify`` says
"z moved" in one line; ``~/repair`` puts a tool point within 2 mm of the new one on
/tf_static (identity rotation); the node's samples replayed with ``axbycz_offline
--verify`` give the same alarm and exit 4.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from axbycz_calib.core.lie import make_pose
from axbycz_calib.core.points import calibrate_points
from axbycz_calib.data.params import Settings
from axbycz_calib.data.store import read_samples_file
from axbycz_calib.io.result import from_calibration, write_result
from axbycz_calib.sim import paper as sim
from axbycz_calib.sim.points import point_noise_model, point_samples

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_helpers

pytestmark = pytest.mark.ros

NS = "t_pdrift"
LEVEL = sim.noise_model("high")
NM = point_noise_model("high", LEVEL.trans_b)  # the simulator's point: B's translation noise
NOISE = {"noise_rot_a_deg": math.degrees(NM.rot_a), "noise_trans_a_mm": NM.trans_a * 1e3,
         "noise_rot_c_deg": math.degrees(NM.rot_c), "noise_trans_c_mm": NM.trans_c * 1e3,
         "noise_point_b_mm": LEVEL.trans_b * 1e3}
CONFIGURATIONS = 50
PERIOD = 0.6 + 0.3 + 1.2  # s of simulated time per configuration: move, settle, dwell
DZ = np.array([0.0, 0.003, 0.0])


def _svc(name: str) -> str:
    return f"/{NS}/axbycz_calibration/{name}"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from tf2_msgs.msg import TFMessage

    tmp = tmp_path_factory.mktemp("pdrift_live")
    X, Y, Z = sim.TRUTH_TABLE_I
    cal = point_samples(21, 100, "high", LEVEL.trans_b)
    res = calibrate_points(cal.A, cal.b, cal.C, noise=NM)
    write_result(tmp / "cell.yaml", from_calibration(res, Settings.from_params({"tracker_type": "point"}),
                                                     source="offline", noise_given=True))
    z_new = Z[:3, 3] + DZ
    z6 = ",".join(f"{float(v)!r}" for v in [*(z_new * 1e3), 0.0, 0.0, 0.0])
    env = ros_helpers.node_env()
    params = dict(ros_helpers.FAST_CAPTURE, use_sim_time=True, tracker_type="point",
                  watch_result=str(tmp / "cell.yaml"), samples_file=str(tmp / "samples.jsonl"),
                  output_file=str(tmp / "repaired.yaml"), **NOISE)
    out: dict = {"tmp": tmp, "z_new": z_new, "res": res}
    with ros_helpers.RosClient() as client:
        node = ros_helpers.start_node(tmp, params, env, namespace=NS)
        try:
            client.wait_for_service(_svc("repair"), proc=node)
            simp = ros_helpers.start_live_sim(
                tmp, env, "--tracker", "point", "--configurations", str(CONFIGURATIONS), "--noise", "high",
                "--gaussian", "--seed", "19", "--step-at", str(PERIOD * CONFIGURATIONS / 2), f"--step-z={z6}")
            ros_helpers.diagnostics_until_exit(client, simp, 240, out)
            out["verify"] = client.call(_svc("verify"))
            out["repair"] = client.call(_svc("repair"))
            out["tf"] = client.latched(TFMessage, "/tf_static", 10)
        finally:
            out["node_rc"] = node.stop()
            out["log"] = node.log()
    return out


def _step_index(tmp: Path) -> int:
    """The first sample of the moved scene: the first stamped at or after --step-at."""
    smp = read_samples_file(tmp / "samples.jsonl")
    start = yaml.safe_load((tmp / "truth.yaml").read_text())["extra"]["simulator"]["start_time_s"]
    return int(np.searchsorted(smp.stamps - start, PERIOD * CONFIGURATIONS / 2))


def _alarm(log: str) -> tuple[int, str]:
    import re

    m = re.search(r"drift watch: MOVED: (\w) moved by [0-9.]+ mm at sample \d+ \(alarm at sample (\d+)", log)
    assert m, log[-3000:]
    return int(m.group(2)), m.group(1)


def test_diagnostics_say_moved_z_in_mm(run):
    k = _step_index(run["tmp"])
    assert CONFIGURATIONS / 2 - 5 <= k <= CONFIGURATIONS / 2 + 5, k
    moved = [d for d in run["diagnostics"] if d.get("drift.state") == "moved"]
    assert moved, [d.get("drift.state") for d in run["diagnostics"]]
    last = moved[-1]
    assert last["drift.transform"] == "z" and last["drift.rotation_deg"] == ""
    assert float(last["drift.translation_mm"]) == pytest.approx(3.0, abs=1.5)
    assert max(run["levels"]) == bytes([2])  # ERROR once moved
    alarm, key = _alarm(run["log"])
    assert key == "z"
    assert 1 <= alarm - k + 1 <= 15, (alarm, k)  # 3 mm against ~2.5 mm RMS residuals per sample
    assert all(d.get("drift.state") != "moved" for d in run["diagnostics"][:3]), run["diagnostics"][:3]


def test_verify_and_repair_put_the_new_tool_point_on_tf_static(run):
    ok, msg = run["verify"]
    assert ok and msg.startswith("NOT consistent") and "z moved by" in msg and " deg" not in msg, msg
    ok, msg = run["repair"]
    assert ok, msg + run["log"][-3000:]
    assert msg.startswith("repaired z from ") and "published on /tf_static" in msg and "nan" not in msg, msg
    (tf,) = run["tf"][-1:]
    z = {t.child_frame_id: t for t in tf.transforms}["marker"]
    assert z.header.frame_id == "marker_flange"
    Z = ros_helpers.matrix_of(z.transform.translation, z.transform.rotation)
    np.testing.assert_array_equal(Z[:3, :3], np.eye(3))
    assert np.linalg.norm(Z[:3, 3] - run["z_new"]) < 2e-3, Z[:3, 3] - run["z_new"]
    assert np.linalg.norm(Z[:3, 3] - make_pose(np.eye(3), run["res"].z)[:3, 3]) > 2e-3  # it did move
    assert run["node_rc"] == 0


def test_offline_gives_the_same_alarm_and_exit_4(run):
    tmp = run["tmp"]
    noise = [f"--set={k}={float(v)!r}" for k, v in NOISE.items()]
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.offline", str(tmp / "samples.jsonl"), "--quiet",
                        "--set", "tracker_type=point", "--verify", str(tmp / "cell.yaml"), "-o", str(tmp / "v.yaml"),
                        *noise], capture_output=True, text=True, timeout=300)
    assert r.returncode == 4, r.stdout + r.stderr
    alarms = yaml.safe_load((tmp / "v.yaml").read_text())["drift"]["alarms"]
    assert [(a["sample"], a["transform"]) for a in alarms[:1]] == [_alarm(run["log"])]


def test_a_pose_watch_result_stops_a_point_node_with_one_line(tmp_path):
    from axbycz_calib.core.solver import calibrate

    d = sim.paper_samples(0, 30, "low")
    write_result(tmp_path / "pose.yaml", from_calibration(calibrate(d.A, d.B, d.C, noise=sim.noise_model("low")),
                                                          None, noise_given=True))
    pfile = tmp_path / "p.yaml"
    pfile.write_text(f"axbycz_calibration:\n  ros__parameters:\n    tracker_type: point\n    watch_result: "
                     f"'{tmp_path / 'pose.yaml'}'\n    samples_file: ''\n")
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.ros", "--ros-args", "--params-file", str(pfile)],
                       capture_output=True, text=True, env=ros_helpers.node_env(), cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("calibration_node: error: ") and "watch_result: " in lines[0], lines
    assert ("a pose tracker's calibration (tracker_type pose), but tracker_type is point here"
            in lines[0]), lines
