"""The guidance services of the live node over real DDS (issue 12): every service answers
while a solve runs, ~/list_samples and ~/remove_last, the latched ~/samples_markers, the
predicted sigmas and the hint in /diagnostics, auto_calibrate, a candidate poses file."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.data import markers
from axbycz_calib.data.store import FORMAT, VERSION, read_samples_file
from axbycz_calib.sim.paper import paper_samples

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_helpers

pytestmark = pytest.mark.ros


def _svc(ns: str, name: str) -> str:
    return f"/{ns}/axbycz_calibration/{name}"


def _write_samples(path: Path, A, B, C) -> None:
    """A samples file in the documented format, written in one go (no fsync per sample)."""
    lines = [json.dumps({"format": FORMAT, "version": VERSION})]
    for i in range(A.shape[0]):
        lines.append(json.dumps({"index": i, "stamp": float(i), "A": A[i].tolist(), "B": B[i].tolist(),
                                 "C": C[i].tolist()}))
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def client():
    with ros_helpers.RosClient() as c:
        yield c


def test_every_service_answers_while_a_solve_runs(tmp_path, client, ros_env):
    from visualization_msgs.msg import Marker, MarkerArray

    m = 20000
    rng = np.random.default_rng(4)
    d = paper_samples(rng, m, "medium", gaussian=True)
    bad = rng.random(m) < 0.4  # 40 % gross outliers: RANSAC has work to do
    d.B[bad, :3, 3] += rng.normal(0.0, 0.05, (int(bad.sum()), 3))
    path = tmp_path / "samples.jsonl"
    _write_samples(path, d.A, d.B, d.C)
    ns = "t_guide"
    params = {"samples_file": str(path), "resume": True, "max_samples": 50000, "robust": "ransac",
              "capture_mode": "manual", "output_file": str(tmp_path / "result.yaml"), "diagnostics_period": 0.5}
    node = ros_helpers.start_node(tmp_path, params, ros_env, namespace=ns)
    try:
        client.wait_for_service(_svc(ns, "remove_last"), timeout=120, proc=node)
        # the latched markers: the newest MAX_SHOWN samples' axes, as the samples file says
        arr = client.latched(MarkerArray, f"/{ns}/axbycz_calibration/samples_markers", 30)
        assert arr, node.tail()
        mk = arr[-1].markers
        assert mk[0].action == Marker.DELETEALL
        hands = [x for x in mk if x.ns == "sensor_hand"]
        flanges = [x for x in mk if x.ns == "marker_flange"]
        assert [x.id for x in hands] == list(range(m - markers.MAX_SHOWN, m)) == [x.id for x in flanges]
        last = hands[-1]
        assert last.header.frame_id == "sensor_base" and flanges[-1].header.frame_id == "marker_base"
        assert np.allclose([last.points[0].x, last.points[0].y, last.points[0].z], d.A[-1, :3, 3])
        assert np.allclose([flanges[-1].points[1].x, flanges[-1].points[1].y, flanges[-1].points[1].z],
                           d.C[-1, :3, 3] + markers.AXIS_LENGTH * d.C[-1, :3, 0])
        diag = client.diagnostics(5.0)
        for k in "XYZ":
            assert float(diag[f"predicted_sigma.{k}_deg"]) > 0 and float(diag[f"predicted_sigma.{k}_mm"]) > 0, diag
        assert diag["hint"].startswith(("rotate ", "move ")), diag["hint"]

        # Every other service, each called while a ~/calibrate solve is in progress (a new
        # solve when one ended before all had answered).
        pending = ["suggest", "list_samples", "remove_last", "capture", "save"]
        answers: dict[str, tuple[bool, str]] = {}
        rounds = 0
        while pending and rounds < 6:
            rounds += 1
            first = client.call_async(_svc(ns, "calibrate"))
            end = time.monotonic() + 60
            while node.log().count("~/calibrate: solving with") < rounds and time.monotonic() < end:
                client.spin(0.02)
            while pending and not first.done():
                r = client.wait_future(client.call_async(_svc(ns, pending[0])), 60)
                if first.done():
                    break  # the solve may have ended before this answer: ask again in the next one
                answers[pending.pop(0)] = (bool(r.success), str(r.message))
            r1 = client.wait_future(first, 300)
            assert r1.success, r1.message
        assert not pending, f"not answered during a solve: {pending} ({rounds} solves)"
        print(f"all five services answered during {rounds} solve(s) of {m} samples")
        ok, msg = answers["suggest"]
        assert ok and msg.startswith(("rotate the ", "move the ")), msg
        ok, msg = answers["list_samples"]
        lines = msg.splitlines()
        assert ok and len(lines) == m and lines[0].startswith("0: t = 0.000 s, residual ")
        assert sum(ln.endswith("OUTLIER") for ln in lines) > 0.3 * m
        ok, msg = answers["remove_last"]
        assert ok and msg.startswith(f"removed sample {m - 1} (t = {m - 1:.3f} s); {m - 1} samples left"), msg
        ok, msg = answers["capture"]
        assert not ok and msg.startswith("not captured: capture refused: no synchronized triplet yet"), msg
        ok, msg = answers["save"]
        assert ok and msg.startswith(f"{m - 1} samples in "), msg

        # The removal is in the file and in the markers
        assert len(read_samples_file(path)) == m - 1
        arr = client.latched(MarkerArray, f"/{ns}/axbycz_calibration/samples_markers", 10)
        assert max(x.id for x in arr[-1].markers if x.ns == "sensor_hand") == m - 2
    finally:
        rc = node.stop()
    assert rc == 0, node.tail()


def test_a_service_storm_during_a_30000_sample_solve_gets_every_answer(tmp_path, client, ros_env):
    """While ~/calibrate solves 30 000 samples (RANSAC, 10 % outliers) and the three topics
    stream at 500/500/100 Hz, a storm of every other service, three calls of each sent at
    once, gets every answer before the solve's own, and each ~/calibrate among them says
    busy. (With the solve in a thread of the node, its numpy work held the GIL the executor
    needs, and the answers came only after the solve's.)"""
    m = 30000
    rng = np.random.default_rng(9)
    d = paper_samples(rng, m, "high")
    bad = rng.random(m) < 0.10
    d.B[bad, :3, 3] += rng.normal(0.0, 0.05, (int(bad.sum()), 3))
    path = tmp_path / "samples.jsonl"
    _write_samples(path, d.A, d.B, d.C)
    ns = "t_storm"
    params = {"samples_file": str(path), "resume": True, "max_samples": 50000, "robust": "ransac",
              "capture_mode": "manual", "output_file": str(tmp_path / "result.yaml"), "qos_depth": 1000,
              "list_samples_range": "-20:"}
    node = ros_helpers.start_node(tmp_path, params, ros_env, namespace=ns)
    # 40 s of stream at the issue's rates (stamps new: the stored samples' stamps are 0..m-1)
    plan = ros_helpers.dwell_plan(d.A[:40], d.B[:40], d.C[:40], dwell=1.0, robot_rate=500, tracker_rate=100,
                                  speedup=1.0)
    pub = None
    try:
        client.wait_for_service(_svc(ns, "remove_last"), timeout=120, proc=node)
        pub = ros_helpers.start_publisher(tmp_path, plan, ros_env, name="pub_storm")
        pub.wait_for_line("publisher: started")
        client.spin(1.0)
        solve = client.call_async(_svc(ns, "calibrate"))
        end = time.monotonic() + 120
        while "~/calibrate: solving with" not in node.log() and time.monotonic() < end and not solve.done():
            client.spin(0.01)
        names = ["suggest", "list_samples", "save", "remove_last", "capture", "calibrate"] * 3
        storm = [client.call_async(_svc(ns, name)) for name in names]
        # Which answers had come when the solve's did (looked at between spins of 10 ms).
        late: list[str] | None = None
        end = time.monotonic() + 300
        while not (solve.done() and all(f.done() for f in storm)) and time.monotonic() < end:
            client.spin(0.01)
            if late is None and solve.done():
                late = [n for n, f in zip(names, storm) if not f.done()]
        answers = [f.result() if f.done() else None for f in storm]
        assert solve.done() and solve.result().success, solve.result()
        assert all(a is not None for a in answers), [n for n, a in zip(names, answers) if a is None]
        assert late == [], f"answered only after the solve's own answer: {late}"
        got = dict(zip(names, answers))  # the last of each
        for name, a in zip(names, answers):
            if name == "calibrate":
                assert not a.success and a.message.startswith("busy: a calibration started"), a.message
            elif name == "list_samples":
                lines = a.message.splitlines()
                assert a.success and len(lines) == 20 and all(re.match(r"\d+: t = ", ln) for ln in lines), a.message
            elif name in ("suggest", "save", "remove_last"):
                assert a.success, (name, a.message)
        assert got["remove_last"].message.startswith("removed sample "), got["remove_last"].message
        assert got["capture"].message.startswith(("sample ", "not captured")), got["capture"].message
    finally:
        if pub is not None:
            pub.stop()
        rc = node.stop()
    assert rc == 0, node.tail()


def test_reset_during_a_solve_drops_its_result(tmp_path, client, ros_env):
    """~/reset while ~/calibrate solves: the result of the forgotten samples is not
    published, not written, and ~/save has no result to write again."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    m = 20000
    d = paper_samples(np.random.default_rng(8), m, "medium", gaussian=True)
    path, out = tmp_path / "samples.jsonl", tmp_path / "result.yaml"
    _write_samples(path, d.A, d.B, d.C)
    ns = "t_reset_solve"
    params = {"samples_file": str(path), "resume": True, "max_samples": 50000, "robust": "ransac",
              "capture_mode": "manual", "output_file": str(out)}
    node = ros_helpers.start_node(tmp_path, params, ros_env, namespace=ns)
    try:
        client.wait_for_service(_svc(ns, "reset"), timeout=120, proc=node)
        solve = client.call_async(_svc(ns, "calibrate"))
        end = time.monotonic() + 60
        while "~/calibrate: solving with" not in node.log() and time.monotonic() < end:
            client.spin(0.02)
        ok, msg = client.call(_svc(ns, "reset"))
        assert not solve.done(), "the solve ended before ~/reset: nothing tested"
        assert ok and msg.startswith(f"forgot {m} samples") and "running on them will publish and write nothing" in msg
        r = client.wait_future(solve, 300)
        assert not r.success and r.message.startswith("the samples this calibration solved were forgotten"), r.message
        ok, msg = client.call(_svc(ns, "save"))
        assert "no result yet" in msg, msg
        assert client.latched(PoseWithCovarianceStamped, f"/{ns}/axbycz_calibration/hand_eye", 5.0) == []
    finally:
        rc = node.stop()
    assert rc == 0, node.tail()
    assert not out.exists()


def test_auto_calibrate_once_every_sigma_is_below_target(tmp_path, client, ros_env):
    d = paper_samples(np.random.default_rng(6), 40, "low", gaussian=True)
    path = tmp_path / "samples.jsonl"
    _write_samples(path, d.A, d.B, d.C)
    out = tmp_path / "result.yaml"
    ns = "t_auto"
    params = {"samples_file": str(path), "resume": True, "capture_mode": "manual", "output_file": str(out),
              "target_sigma_deg": 1.0, "target_sigma_mm": 10.0, "auto_calibrate": True, "diagnostics_period": 0.2}
    node = ros_helpers.start_node(tmp_path, params, ros_env, namespace=ns)
    try:
        node.wait_for_line("auto_calibrate: every predicted sigma is below its target with 40 samples", 60)
        end = time.monotonic() + 60
        while not out.exists() and time.monotonic() < end:
            time.sleep(0.1)
        assert out.exists(), node.tail()
        ok, msg = client.call(_svc(ns, "suggest"))
        assert ok and msg == "enough samples: call ~/calibrate", msg
    finally:
        rc = node.stop()
    assert rc == 0, node.tail()
    assert node.log().count("auto_calibrate: every predicted sigma") == 1  # once, not on every report


def test_suggest_names_a_candidate_pose_and_a_bad_file_stops_the_node(tmp_path, client, ros_env):
    from visualization_msgs.msg import MarkerArray

    from axbycz_calib.data.candidate_poses import read_candidate_poses

    poses = tmp_path / "poses.yaml"  # the simulated cell's reachable poses, as a user's tool writes them
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--candidate-poses", str(poses),
                        "--candidate-count", "80"], capture_output=True, text=True, timeout=120, env=ros_env)
    assert r.returncode == 0, r.stderr
    pool = read_candidate_poses(poses)
    d = paper_samples(np.random.default_rng(8), 15, "medium", gaussian=True)
    path = tmp_path / "samples.jsonl"
    _write_samples(path, d.A, d.B, d.C)
    ns = "t_pool"
    params = {"samples_file": str(path), "resume": True, "capture_mode": "manual",
              "output_file": str(tmp_path / "result.yaml"), "candidate_poses_file": str(poses)}
    node = ros_helpers.start_node(tmp_path, params, ros_env, namespace=ns)
    try:
        client.wait_for_service(_svc(ns, "suggest"), timeout=120, proc=node)
        ok, msg = client.call(_svc(ns, "suggest"))
        hit = re.match(r"go to candidate pose p(\d+): the predicted sigma of [XYZ]'s (rotation|translation) drops "
                       r"from ([\d.]+) (deg|mm) to ([\d.]+) (deg|mm)$", msg)
        assert ok and hit, msg
        k = int(hit.group(1))
        assert float(hit.group(5)) < float(hit.group(3))
        arr = client.latched(MarkerArray, f"/{ns}/axbycz_calibration/samples_markers", 30)
        arrows = [x for x in arr[-1].markers if x.ns == "next_motion"]
        assert len(arrows) == 2, node.tail()
        for a, T in zip(arrows, (pool.A[k], pool.C[k])):
            assert np.allclose([a.points[1].x, a.points[1].y, a.points[1].z], T[:3, 3], atol=1e-9)
    finally:
        rc = node.stop()
    assert rc == 0, node.tail()

    bad = tmp_path / "bad.yaml"
    bad.write_text("candidate_poses:\n  - {sensor_robot: [0, 0, 1, 0, 0, 0, 1], marker_robot: [0, 0, 1]}\n")
    kept = path.read_bytes()
    node = ros_helpers.start_node(tmp_path, {**params, "candidate_poses_file": str(bad), "resume": False},
                        ros_env, name="bad", namespace="t_bad")
    rc = node.wait(60)
    errors = [ln for ln in node.log().splitlines() if "candidate_poses[0].marker_robot" in ln]
    assert rc == 2 and len(errors) == 1 and "Traceback" not in node.log(), node.tail()
    assert f"{bad}: candidate_poses[0].marker_robot must be [x, y, z, qx, qy, qz, qw]" in errors[0]
    # refused before the samples file is opened: not moved to .bak, not touched
    assert path.read_bytes() == kept and not Path(f"{path}.bak").exists()
