"""A cell over real DDS: the node with ``marker_robots: marker_robot_1`` and
`axbycz_simulate --live --marker-robots 2` in separate processes; X and both robots' Y and
Z on /tf_static against the simulator's truth, the offline replay of the recording giving
the same samples and result, and a marker robot never in view named by ``~/calibrate``
while the others are still solved.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.core.lie import pose_error
from axbycz_calib.data.cell_store import read_cell_samples
from axbycz_calib.io.cell_result import read_cell_result

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_helpers

pytestmark = pytest.mark.ros

_CONFIGS = 30
_SIM = ["--live", "--marker-robots", "2", "--rate", "4", "--configurations", str(_CONFIGS), "--noise", "low",
        "--seed", "3", "--robot-rate", "50", "--tracker-rate", "30", "--move-time", "0.6",
        "--max-joint-speed", "1000", "--settle-time", "0.3", "--dwell-time", "1.2", "--wait-subscribers", "1",
        "--quiet"]


def _svc(ns: str, name: str) -> str:
    return f"/{ns}/axbycz_calibration/{name}"


@pytest.fixture(scope="module")
def client():
    with ros_helpers.RosClient() as c:
        yield c


#: Every robot's streams from tf: the sources once (each extra robot's default), the chains of
#: `axbycz_simulate --marker-robots 2 --tf`; marker_robot_1's tracker chain given per robot.
_TF_PARAMS = {"sensor_robot_source": "tf", "marker_robot_source": "tf", "tracker_source": "tf",
              "marker_robot_1.tracker_tf_child": "marker_robot_1_marker_tracked"}


def _run(tmp: Path, client, ns: str, marker_robots: str, tf: bool = True, trees: bool = False) -> dict:
    from tf2_msgs.msg import TFMessage

    env = ros_helpers.node_env()
    params = dict(ros_helpers.FAST_CAPTURE, settle_time=0.5, min_samples=10, marker_robots=marker_robots,
                  samples_file=str(tmp / "live_samples.jsonl"), output_file=str(tmp / "live_result.yaml"),
                  **(_TF_PARAMS if trees else {}), **({"calibration_name": "cell_t"} if tf else {}))
    env["ROS_HOME"] = str(tmp / "ros_home")
    node = ros_helpers.start_node(tmp, params, env, name="node", namespace=ns)
    out: dict = {"tmp": tmp, "trees": trees}
    try:
        client.wait_for_service(_svc(ns, "calibrate"), proc=node)
        sim = ros_helpers.Proc([sys.executable, "-m", "axbycz_calib.apps.simulate", *_SIM, *(["--tf"] if trees else []),
                                "--record", str(tmp / "live.mcap"), "--truth-out", str(tmp / "truth.yaml"),
                                "--params", str(tmp / "node_params.yaml")], tmp / "sim.log", env, cwd=tmp)
        ros_helpers.spin_until_exit(client, sim, 240)
        out["answer"] = client.call(_svc(ns, "calibrate"))
        out["suggest"] = client.call(_svc(ns, "suggest"))
        if tf:  # once more: the named calibration keeps the first as .prev; then ~/save
            out["answer2"] = client.call(_svc(ns, "calibrate"))
            out["save"] = client.call(_svc(ns, "save"))
        if tf:
            from diagnostic_msgs.msg import DiagnosticArray

            out["tf"] = client.latched(TFMessage, "/tf_static", 10)
            out["diagnostics"] = [ros_helpers.diagnostics_values(a)
                                  for a in client.collect(DiagnosticArray, "/diagnostics", 2.5)]
            out["list"] = client.call(_svc(ns, "list_samples"))
            out["remove"] = client.call(_svc(ns, "remove_last"))
            out["list_after"] = client.call(_svc(ns, "list_samples"))
    finally:
        out["node_rc"] = node.stop()
        out["node_log"] = node.log()
    return out


@pytest.fixture(scope="module", params=["topics", "tf"])
def cell_run(request, tmp_path_factory, client):
    tmp = tmp_path_factory.mktemp(f"cell_live_{request.param}")
    out = _run(tmp, client, f"t_cell_{request.param}", "marker_robot_1", trees=request.param == "tf")
    ros_helpers.replay_offline(tmp / "live.mcap", tmp / "node_params.yaml", tmp / "offline_samples.jsonl",
                               tmp / "offline_result.yaml", ros_helpers.node_env())
    return out


def test_live_cell_puts_x_and_every_robots_y_and_z_on_tf_static(cell_run):
    """Pose topics, and every robot's streams from tf (the trees of ``--tf``)."""
    ok, message = cell_run["answer"]
    assert ok, message + cell_run["node_log"][-3000:]
    truth = read_cell_result(cell_run["tmp"] / "truth.yaml")
    assert truth.names == ["marker_robot", "marker_robot_1"]
    (tf,) = cell_run["tf"][-1:]
    by_child = {t.child_frame_id: t for t in tf.transforms}
    checked = set()
    for name in truth.names:
        for key in "XYZ":
            tru = truth.robots[name].transforms[key]
            t = by_child[tru.child]
            assert t.header.frame_id == tru.parent
            rot, trans = pose_error(ros_helpers.matrix_of(t.transform.translation, t.transform.rotation), tru.matrix)
            assert math.degrees(rot) < 0.2 and trans < 2e-3, (name, key, math.degrees(rot), trans)
            checked.add(tru.child)
    assert len(checked) == len(by_child) == 5  # X once, two Y, two Z
    live = read_cell_samples(cell_run["tmp"] / "live_samples_cell.jsonl")
    seen = live.observed.sum(axis=1)
    assert seen[0] == _CONFIGS and 10 <= seen[1] < _CONFIGS, seen  # robot 1 out of view at some samples
    assert "marker_robot_1: sample 0 captured at t = " in cell_run["node_log"]  # the guidance names the robot
    if cell_run["trees"]:  # marker_robot_1's streams from its own chains
        assert ("marker_robot_1 C <- tf 'marker_robot_1_base' -> 'marker_robot_1_flange', "
                "B <- tf 'tracker' -> 'marker_robot_1_marker_tracked'") in cell_run["node_log"]
    ok, hint = cell_run["suggest"]
    assert ok and hint.startswith("marker_robot: ") and "; marker_robot_1: " in hint, hint
    assert cell_run["node_rc"] == 0


def test_offline_replay_of_the_cell_recording_equals_the_live_node(cell_run):
    tmp = cell_run["tmp"]
    live, off = read_cell_samples(tmp / "live_samples_cell.jsonl"), read_cell_samples(tmp / "offline_samples.jsonl")
    assert live.names == off.names
    for name in ("A", "B", "C", "observed", "stamps"):
        np.testing.assert_array_equal(getattr(live, name), getattr(off, name))
    a, b = read_cell_result(tmp / "live_result.yaml"), read_cell_result(tmp / "offline_result.yaml")
    assert list(a.robots) == list(b.robots) == ["marker_robot", "marker_robot_1"]
    for name in a.robots:
        for key in "XYZ":
            np.testing.assert_array_equal(a.robots[name].transforms[key].matrix, b.robots[name].transforms[key].matrix)


def test_list_samples_remove_last_and_diagnostics_cover_every_robot(cell_run):
    live = read_cell_samples(cell_run["tmp"] / "live_samples_cell.jsonl")
    m, seen = live.A.shape[0], live.observed.sum(axis=1)
    ok, text = cell_run["list"]
    lines = text.split("\n")
    assert ok and len(lines) == m, text
    for i, line in enumerate(lines):  # which robots were observed at each moment
        assert line.startswith(f"{i}: t = {live.stamps[i]:.3f} s, marker_robot #")
        assert ("marker_robot_1 not in view" in line) == (not live.observed[1, i]), line
    ok, line = cell_run["remove"]
    assert ok and line.startswith(f"removed cell sample {m - 1}: marker_robot's sample {seen[0] - 1}"), line
    assert line.endswith(f"; {m - 1} cell samples left")
    assert len(cell_run["list_after"][1].split("\n")) == m - 1
    diag = [d for d in cell_run["diagnostics"] if "robot marker_robot_1" in d]
    assert diag, cell_run["diagnostics"]
    assert diag[-1]["robot marker_robot_1"].startswith(f"{seen[1]} samples, in view at {seen[1]} of {m} cell samples")
    assert diag[-1]["robot marker_robot"].startswith(f"{seen[0]} samples, in view at {seen[0]} of {m} cell samples")


def test_calibration_name_stores_the_cell_result_keeping_the_previous_and_save_writes_it(cell_run):
    tmp = cell_run["tmp"]
    store = tmp / "ros_home" / "axbycz_calib"
    for key in ("answer", "answer2"):
        ok, message = cell_run[key]
        assert ok and f"stored as calibration 'cell_t' ({store / 'cell_t.yaml'})" in message, message
    live = read_cell_result(tmp / "live_result.yaml")
    for path in (store / "cell_t.yaml", store / "cell_t.prev.yaml"):
        named = read_cell_result(path)  # a cell result, what axbycz_publish result:=cell_t reads
        assert list(named.robots) == list(live.robots) == ["marker_robot", "marker_robot_1"]
        for name in live.robots:
            for key in "XYZ":
                np.testing.assert_array_equal(named.robots[name].transforms[key].matrix,
                                              live.robots[name].transforms[key].matrix)
    assert (store / "cell_t.xacro").exists() and (store / "cell_t.urdf").exists()
    ok, message = cell_run["save"]
    m = read_cell_samples(tmp / "live_samples_cell.jsonl").A.shape[0]
    assert ok and message == (f"{m} cell samples written to {tmp / 'live_samples_cell.jsonl'}; "
                              f"cell result written to {tmp / 'live_result.yaml'}"), message


def test_a_robot_never_in_view_is_named_and_the_others_still_solved(tmp_path, client):
    # marker_robot_2 has no streams at all: never in view
    out = _run(tmp_path, client, "t_cell_gone", "marker_robot_1, marker_robot_2", tf=False)
    ok, message = out["answer"]
    assert not ok and "marker_robot_2" in message, message
    assert "\n" not in message
    res = read_cell_result(tmp_path / "live_result.yaml")
    assert list(res.robots) == ["marker_robot", "marker_robot_1"] and "marker_robot_2" in res.not_solved


@pytest.mark.parametrize("value, more, needle", [
    ("left, 2right", "", "parameter marker_robots: '2right' is not a robot name (letters, digits, '_'; a letter "
                         "first)"),
    ("left, left", "", "parameter marker_robots: left named twice ('marker_robot' is the params' own robot)"),
    ("left", "    right:\n      tracker_source: tf\n",
     "parameter right.tracker_source: 'right' is not one of marker_robots (left)"),
    ("left", "    left.tracker_source: tf\n    left.tracker_tf_child: tracker\n",
     "parameter marker robot left: tracker_tf_parent and tracker_tf_child are both 'tracker': a pose needs two frames"),
])
def test_bad_marker_robots_is_one_line_and_exit_2(tmp_path, value, more, needle):
    pfile = tmp_path / "bad.yaml"
    pfile.write_text(f"axbycz_calibration:\n  ros__parameters:\n    marker_robots: '{value}'\n{more}")
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.ros", "--ros-args", "--params-file", str(pfile)],
                       capture_output=True, text=True, env=ros_helpers.node_env(), cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    err = r.stderr.strip()
    assert err.startswith("calibration_node: error: ") and err.endswith(needle) and "\n" not in err, err
    assert not (tmp_path / "axbycz_samples.jsonl").exists()  # nothing started


@pytest.mark.parametrize("flag", ["--loop", "--clock"])
def test_live_cell_refuses_what_it_does_not_publish_in_one_line(tmp_path, flag):
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--live", "--marker-robots", "2", flag],
                       capture_output=True, text=True, env=ros_helpers.node_env(), cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == ("axbycz_simulate: error: --live --marker-robots: one pass "
                                "(no --loop or --clock)"), r.stderr


def test_services_answer_while_the_cells_solve_runs(tmp_path, client):
    """The cell's solve in the node's solve process: ~/list_samples, ~/suggest and ~/capture
    answer while it runs, a second ~/calibrate answers busy (~/save, which writes the cell's
    20 000 samples, after it). Robot 0's 20 000 samples
    reloaded (resume; RANSAC over 40 % gross outliers), marker_robot_1 never in view."""
    from axbycz_calib.data.store import FORMAT, VERSION
    from axbycz_calib.sim.paper import paper_samples

    m = 20000
    rng = np.random.default_rng(4)
    d = paper_samples(rng, m, "medium", gaussian=True)
    bad = rng.random(m) < 0.4
    d.B[bad, :3, 3] += rng.normal(0.0, 0.05, (int(bad.sum()), 3))
    path = tmp_path / "samples.jsonl"
    path.write_text("\n".join([json.dumps({"format": FORMAT, "version": VERSION})] + [
        json.dumps({"index": i, "stamp": float(i), "A": d.A[i].tolist(), "B": d.B[i].tolist(), "C": d.C[i].tolist()})
        for i in range(m)]) + "\n")
    ns = "t_cell_busy"
    params = {"samples_file": str(path), "resume": True, "max_samples": 50000, "robust": "ransac",
              "capture_mode": "manual", "marker_robots": "marker_robot_1", "output_file": str(tmp_path / "r.yaml")}
    node = ros_helpers.start_node(tmp_path, params, ros_helpers.node_env(), namespace=ns)
    try:
        client.wait_for_service(_svc(ns, "remove_last"), timeout=120, proc=node)
        pending = ["list_samples", "suggest", "capture", "calibrate"]
        answers: dict[str, tuple[bool, str]] = {}
        waited: dict[str, float] = {}  # s from the call to the answer, during the solve (printed)
        rounds = 0
        while pending and rounds < 6:
            rounds += 1
            first = client.call_async(_svc(ns, "calibrate"))
            end = time.monotonic() + 60
            while node.log().count("~/calibrate: solving the cell with") < rounds and time.monotonic() < end:
                client.spin(0.02)
            while pending and not first.done():
                t_call = time.monotonic()
                r = client.wait_future(client.call_async(_svc(ns, pending[0])), 60)
                if first.done():
                    break  # the solve may have ended before this answer: ask again in the next one
                waited[pending[0]] = time.monotonic() - t_call
                answers[pending.pop(0)] = (bool(r.success), str(r.message))
            r1 = client.wait_future(first, 300)
            assert not r1.success and r1.message.startswith("marker_robot_1 not solved: "), r1.message
        assert not pending, f"not answered during the cell's solve: {pending} ({rounds} solves)"
        print(f"the four services answered during {rounds} cell solve(s) of {m} samples, in "
              + ", ".join(f"{k} {v:.3f} s" for k, v in waited.items()))
        answers["save"] = client.call(_svc(ns, "save"))
        lines = answers["list_samples"][1].splitlines()
        assert len(lines) == m and lines[-1].startswith(f"{m - 1}: t = {m - 1:.3f} s, marker_robot #{m - 1} ")
        assert lines[-1].endswith("marker_robot_1 not in view")
        assert answers["suggest"][1].startswith("marker_robot: ") and "; marker_robot_1: " in answers["suggest"][1]
        assert answers["capture"] == (False, "not captured: marker_robot not captured (capture refused: no "
                                      "synchronized triplet yet); marker_robot_1 not captured (capture refused: no "
                                      f"synchronized triplet yet) ({m} cell samples so far)")
        assert answers["save"][0] and answers["save"][1].startswith(f"{m} cell samples written to ")
        ok, msg = answers["calibrate"]
        assert not ok and msg.startswith("busy: a calibration started"), msg
    finally:
        rc = node.stop()
    assert rc == 0, node.tail()


def test_auto_calibrate_solves_the_cell_once_every_robot_in_view_is_ready(tmp_path, client):
    """auto_calibrate in a cell: the solve starts once robot 0 and marker_robot_1 each have
    min_samples and their own predicted sigmas below the targets (robot 0 alone no longer
    decides), and solves both."""
    env = ros_helpers.node_env()
    params = dict(ros_helpers.FAST_CAPTURE, settle_time=0.5, min_samples=10, marker_robots="marker_robot_1",
                  auto_calibrate=True, target_sigma_deg=5.0, target_sigma_mm=50.0, diagnostics_period=0.5,
                  samples_file=str(tmp_path / "live_samples.jsonl"), output_file=str(tmp_path / "live_result.yaml"))
    env["ROS_HOME"] = str(tmp_path / "ros_home")
    ns = "t_cell_auto"
    node = ros_helpers.start_node(tmp_path, params, env, name="node", namespace=ns)
    try:
        client.wait_for_service(_svc(ns, "calibrate"), proc=node)
        sim = ros_helpers.Proc([sys.executable, "-m", "axbycz_calib.apps.simulate", *_SIM], tmp_path / "sim.log", env,
                               cwd=tmp_path)
        ros_helpers.spin_until_exit(client, sim, 240)
        end = time.monotonic() + 60
        while time.monotonic() < end and "auto_calibrate: cell of 2 marker robots solved" not in node.log():
            client.spin(0.2)
    finally:
        node.stop()
    log = node.log()
    start = [ln for ln in log.splitlines() if "auto_calibrate: every marker robot in view has its predicted sigmas "
             "below their targets: marker_robot (" in ln]
    assert start and "), marker_robot_1 (" in start[0] and start[0].endswith("samples): calibrating"), log
    n0, n1 = (int(part.split("(")[1].split()[0]) for part in start[0].split(": ")[-2].split(", "))
    assert min(n0, n1) >= 10, start[0]
    assert "auto_calibrate: cell of 2 marker robots solved (marker_robot, marker_robot_1" in log, log
    res = read_cell_result(tmp_path / "live_result.yaml")
    assert list(res.robots) == ["marker_robot", "marker_robot_1"] and not res.not_solved
