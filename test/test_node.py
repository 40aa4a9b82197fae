"""The live node over real DDS: the node, the simulator / a test publisher and the test's
rclpy client are separate processes on this session's ROS_DOMAIN_ID (conftest.py),
localhost-only discovery. Each test runs its node in its own namespace.

Covered: a full calibration from the live simulator recovers the truth and puts the same
numbers on /tf_static, the latched result topics and the YAML, under use_sim_time; the
replay of the recorded MCAP with axbycz_offline gives the same samples and X, Y, Z; the
failure answers (too few samples, degenerate motion, busy); run-time parameter sets;
bad live input (NaN, wrong frame_id, stamps going backwards, the marker out of view, a
1 kHz flood); SIGKILL and resume; refusing a second parent / a loop in the tf tree; no
tf2_msgs.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.core.lie import exp_so3, invert, make_pose, pose_error
from axbycz_calib.core.residuals import residuals as solver_residuals
from axbycz_calib.data.store import read_samples_file
from axbycz_calib.io import result as result_io
from axbycz_calib.sim.paper import paper_samples

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_helpers

pytestmark = pytest.mark.ros

FRAMES = ("sensor_base", "tracker", "marker_base")  # expected header.frame_id of A, B, C


def _svc(ns: str, name: str) -> str:
    return f"/{ns}/axbycz_calibration/{name}"


def _frames_params() -> dict:
    return {"sensor_robot_frame_id": FRAMES[0], "tracker_frame_id": FRAMES[1], "marker_robot_frame_id": FRAMES[2]}


def _start(tmp: Path, ns: str, params: dict, env: dict, name: str = "node", **kw) -> ros_helpers.Proc:
    return ros_helpers.start_node(tmp, params, env, name=name, namespace=ns, **kw)


def _errors(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation error rad, translation error m)."""
    rot, trans = pose_error(T, T_true)
    return float(rot), float(trans)


@pytest.fixture(scope="module")
def client():
    with ros_helpers.RosClient() as c:
        yield c


def _module_env() -> dict:
    return ros_helpers.node_env()


# --------------------------------------------------------------------------- 1. live simulator

@pytest.fixture(scope="module")
def sim_run(tmp_path_factory, client):
    """Node (use_sim_time) + `axbycz_simulate --live --clock --record`, then ~/calibrate,
    the late-joined outputs, and the offline replay of the recorded bag."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from tf2_msgs.msg import TFMessage

    from axbycz_calib.ros.node import RESULT_TOPICS

    tmp = tmp_path_factory.mktemp("sim_run")
    ns = "t_sim"
    env = _module_env()
    params = dict(ros_helpers.FAST_CAPTURE, settle_time=0.5, min_samples=8, use_sim_time=True,
                  samples_file=str(tmp / "live_samples.jsonl"), output_file=str(tmp / "live_result.yaml"))
    node = _start(tmp, ns, params, env)
    out = {"tmp": tmp}
    try:
        client.wait_for_service(_svc(ns, "calibrate"), proc=node)
        sim = ros_helpers.start_live_sim(tmp, env, "--configurations", "12", "--noise", "medium", "--seed", "7")
        diags: list = []  # while the simulator runs
        sub = client.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 50)
        try:
            ros_helpers.spin_until_exit(client, sim, 180)
        finally:
            client.node.destroy_subscription(sub)
        out["wall_at_calibrate"] = time.time()
        out["answer"] = client.call(_svc(ns, "calibrate"))
        out["tf"] = client.latched(TFMessage, "/tf_static", 10)
        out["poses"] = {key: client.latched(PoseWithCovarianceStamped, f"/{ns}/axbycz_calibration/{topic}", 10)
                        for key, topic in RESULT_TOPICS.items()}
        out["diagnostics"] = diags
    finally:
        out["node_rc"] = node.stop()
        out["node_log"] = node.log()
    ros_helpers.replay_offline(tmp / "live.mcap", tmp / "node_params.yaml", tmp / "offline_samples.jsonl",
                               tmp / "offline_result.yaml", env)
    return out


def test_live_calibration_recovers_the_simulator_truth(sim_run):
    ok, message = sim_run["answer"]
    assert ok, message
    assert message.startswith("calibrated: X hand-eye") and "inliers 12/12" in message, message
    assert "\n" not in message
    live = result_io.read_result(sim_run["tmp"] / "live_result.yaml")
    truth = result_io.read_result(sim_run["tmp"] / "truth.yaml")
    assert live.samples_used == 12 and live.inliers == 12
    for key in "XYZ":
        est, tru = live.transforms[key], truth.transforms[key]
        assert (est.parent, est.child) == (tru.parent, tru.child)
        rot, trans = _errors(est.matrix, tru.matrix)
        # Table II "medium" noise, 12 averaged dwells: the solver's own 1-sigma (RMS of the
        # error norm) predicts the error; 4 sigma is far in the tail of a 3-dof chi.
        assert rot < 4 * est.sigma_rotation and trans < 4 * est.sigma_translation, (key, rot, trans)
        assert math.degrees(rot) < 0.3 and trans < 3e-3, (key, rot, trans)


def test_same_numbers_on_tf_static_topics_and_yaml(sim_run):
    live = result_io.read_result(sim_run["tmp"] / "live_result.yaml")
    (tf,) = sim_run["tf"][-1:]
    by_child = {t.child_frame_id: t for t in tf.transforms}
    assert len(tf.transforms) == 3  # one TFMessage with all three, as StaticTransformBroadcaster
    for key in "XYZ":
        rec = live.transforms[key]
        t = by_child[rec.child]
        assert t.header.frame_id == rec.parent
        M = ros_helpers.matrix_of(t.transform.translation, t.transform.rotation)
        np.testing.assert_allclose(M, rec.matrix, rtol=0, atol=1e-12)
        (pose,) = sim_run["poses"][key][-1:]
        assert pose.header.frame_id == rec.parent
        np.testing.assert_allclose(ros_helpers.matrix_of(pose.pose.pose.position, pose.pose.pose.orientation),
                rec.matrix,
                                   rtol=0, atol=1e-12)
        cov = np.array(pose.pose.covariance).reshape(6, 6)
        # ROS order [x y z rx ry rz]; the file's block is [r, t].
        np.testing.assert_allclose(cov[:3, :3], rec.covariance[3:, 3:], rtol=1e-12, atol=0)
        np.testing.assert_allclose(cov[3:, 3:], rec.covariance[:3, :3], rtol=1e-12, atol=0)
        np.testing.assert_allclose(cov[:3, 3:], rec.covariance[3:, :3], rtol=1e-12, atol=1e-30)
        assert math.isclose(math.sqrt(np.trace(cov[:3, :3])), rec.sigma_translation, rel_tol=1e-9)


def test_use_sim_time_stamps_follow_the_simulator_clock(sim_run):
    live = read_samples_file(sim_run["tmp"] / "live_samples.jsonl")
    last = float(live.stamps[-1])
    # The simulator's clock runs 8x: by the end it is well ahead of the wall clock.
    assert sim_run["wall_at_calibrate"] < last - 5.0
    (tf,) = sim_run["tf"][-1:]
    stamp = tf.transforms[0].header.stamp.sec + tf.transforms[0].header.stamp.nanosec * 1e-9
    assert last <= stamp <= last + 20.0, (stamp, last)


def test_offline_replay_of_the_recording_equals_the_live_node(sim_run):
    tmp = sim_run["tmp"]
    live, off = read_samples_file(tmp / "live_samples.jsonl"), read_samples_file(tmp / "offline_samples.jsonl")
    assert len(live) == len(off) == 12
    for name in ("A", "B", "C", "stamps"):
        np.testing.assert_array_equal(getattr(live, name), getattr(off, name))
    a, b = result_io.read_result(tmp / "live_result.yaml"), result_io.read_result(tmp / "offline_result.yaml")
    for key in "XYZ":
        np.testing.assert_allclose(a.transforms[key].matrix, b.transforms[key].matrix, rtol=0, atol=1e-9)


def test_diagnostics_report_rates_and_samples_while_streaming(sim_run):
    arrays = [a for a in sim_run["diagnostics"] if ros_helpers.diagnostics_values(a)]
    # The 1 s timer runs on the simulator's 8x clock: several per wall second.
    assert len(arrays) >= 10
    values = ros_helpers.diagnostics_values(arrays[len(arrays) // 2])
    rates = {k: v for k, v in values.items() if k.startswith("rate_hz.")}
    assert len(rates) == 3
    # 50 Hz robots and 30 Hz tracker of simulated time; diagnostics run on that clock too.
    robot = float(values["rate_hz.A /sensor_robot/flange_pose"])
    tracker = float(values["rate_hz.B /tracker/marker_pose"])
    assert 35.0 < robot < 65.0 and 18.0 < tracker < 40.0, values
    assert int(values["messages.A"]) > 0 and values["dropped.B.non_finite"] == "0"
    assert sim_run["node_rc"] == 0 and "stopped: 12 samples" in sim_run["node_log"]


# --------------------------------------------------------------------------- 2. failure answers

def _ideal(m: int, seed: int):
    d = paper_samples(np.random.default_rng(seed), m, None)
    return d


def test_failure_answers_busy_and_parameters(tmp_path, client, ros_env):
    """Too few samples, degenerate motion, busy, run-time parameter sets; without tf2_msgs."""
    ns = "t_fail"
    env = dict(ros_env)
    # No tf2_msgs in this node's environment: it must warn once and still publish the topics.
    for var in ("PYTHONPATH", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH"):
        if var in env:
            env[var] = os.pathsep.join(p for p in env[var].split(os.pathsep) if "tf2_msgs" not in p)
    params = dict(ros_helpers.FAST_CAPTURE, capture_mode="continuous", min_rotation_deg=0.0, min_translation_mm=0.0,
                  min_samples=10, qos_depth=2000, samples_file=str(tmp_path / "s.jsonl"),
                  output_file=str(tmp_path / "r.yaml"), **_frames_params())
    node = _start(tmp_path, ns, params, env)
    try:
        client.wait_for_service(_svc(ns, "calibrate"), proc=node)
        ok, msg = client.call(_svc(ns, "calibrate"))
        assert not ok and msg.startswith("too few samples: 0 samples captured, at least 10 needed"), msg

        # Degenerate: the marker robot only rotates about its flange z axis.
        d = _ideal(12, 3)
        th = np.linspace(-1.0, 1.0, 12)
        C = d.C_true[0] @ make_pose(exp_so3(np.outer(th, [0.0, 0.0, 1.0])), np.zeros((12, 3)))
        B = invert(d.X) @ invert(d.A_true) @ d.Y @ C @ d.Z
        plan = ros_helpers.dwell_plan(d.A_true, B, C, dwell=0.1, robot_rate=40, tracker_rate=10, speedup=1.0,
                frames=FRAMES)
        pub = ros_helpers.start_publisher(tmp_path, plan, env, name="pub_degenerate")
        assert pub.wait(60) == 0, pub.log()
        ok, msg = client.call(_svc(ns, "calibrate"))
        assert not ok and msg.startswith("degenerate data"), msg
        assert "marker robot" in msg and "about one axis" in msg and "add samples rotated about another axis" in msg

        # Run-time parameters: refused with the reason, accepted when valid.
        def set_param(name, value):
            return client.set_parameter(f"/{ns}/axbycz_calibration", name, value)

        ok, reason = set_param("capture_mode", "sometimes")
        assert not ok and "one of auto, continuous, manual" in reason, reason
        ok, reason = set_param("max_samples", 50)
        assert not ok and ("read-only" in reason.lower() or "cannot change" in reason), reason
        ok, reason = set_param("settle_time", -1.0)
        assert not ok, reason
        ok, reason = set_param("noise_rot_a_deg", 0.1)  # the six sigmas go together
        assert not ok and "all six or none" in reason, reason
        assert set_param("robust", "ransac") == (True, "")

        # Manual capture (mode switched at run time: that starts the motion history afresh,
        # so stream one more configuration first), save, reset.
        assert set_param("capture_mode", "manual") == (True, "")
        d1 = _ideal(1, 9)
        pub = ros_helpers.start_publisher(tmp_path, ros_helpers.dwell_plan(d1.A, d1.B, d1.C, dwell=0.5,
                speedup=1.0, t0=1.7e9 + 10,
                                                       frames=FRAMES), env, name="pub_manual")
        assert pub.wait(60) == 0, pub.log()
        ok, msg = client.call(_svc(ns, "capture"))
        assert ok and msg == "sample 12 captured (13 in total)", msg
        ok, msg = client.call(_svc(ns, "save"))
        assert ok and msg.startswith(f"13 samples in {tmp_path / 's.jsonl'}") and "no result yet" in msg, msg
        assert len(read_samples_file(tmp_path / "s.jsonl")) == 13
        ok, msg = client.call(_svc(ns, "reset"))
        assert ok and msg.startswith("forgot 13 samples"), msg
        ok, msg = client.call(_svc(ns, "capture"))
        assert not ok and msg.startswith("not captured: capture refused: no synchronized triplet yet"), msg
        assert set_param("capture_mode", "continuous") == (True, "")

        # Busy: 1 500 good samples with RANSAC take long enough for a second call to overlap.
        d = _ideal(1500, 4)
        plan = ros_helpers.dwell_plan(d.A, d.B, d.C, dwell=0.05, robot_rate=40, tracker_rate=20, speedup=12.0,
                            frames=FRAMES)
        pub = ros_helpers.start_publisher(tmp_path, plan, env, name="pub_many")
        assert pub.wait(120) == 0, pub.log()
        first = client.call_async(_svc(ns, "calibrate"))
        second = client.call_async(_svc(ns, "calibrate"))
        r2 = client.wait_future(second, 30)
        assert not r2.success and r2.message.startswith("busy: a calibration started"), r2.message
        r1 = client.wait_future(first, 120)
        assert r1.success, r1.message
        # Every sample is an inlier. On a loaded machine (four sessions on two cores) the node lost
        # up to 14 % of this 1 200 msg/s burst; intake loss is measured by tools/bench_node.py.
        m = re.search(r"inliers (\d+)/(\d+)", r1.message)
        assert m and m[1] == m[2] and int(m[2]) >= 1200, r1.message
        assert "NOT published on /tf_static: tf2_msgs" in r1.message, r1.message
        # The result topics are published all the same.
        from geometry_msgs.msg import PoseWithCovarianceStamped

        got = client.latched(PoseWithCovarianceStamped, f"/{ns}/axbycz_calibration/hand_eye", 10)
        assert len(got) == 1
        rot, trans = _errors(ros_helpers.matrix_of(got[0].pose.pose.position, got[0].pose.pose.orientation), d.X)
        assert math.degrees(rot) < 0.1 and trans < 1e-3
    finally:
        rc = node.stop()
    log = node.log()
    assert rc == 0
    warnings = [ln for ln in log.splitlines() if ln.startswith("[WARN]") and "tf2_msgs is not importable" in ln]
    assert len(warnings) == 1, log[-3000:]


# --------------------------------------------------------------------------- 3. bad live input

def test_bad_live_input_is_dropped_counted_and_never_kept(tmp_path, client, ros_env):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    ns = "t_bad"
    params = dict(ros_helpers.FAST_CAPTURE, min_samples=5, qos_depth=5000, samples_file=str(tmp_path / "s.jsonl"),
                  output_file=str(tmp_path / "r.yaml"), **_frames_params())
    node = _start(tmp_path, ns, params, ros_env)
    m_slow, m_flood = 14, 4
    d = _ideal(m_slow + m_flood, 5)
    slow = ros_helpers.dwell_plan(d.A[:m_slow], d.B[:m_slow], d.C[:m_slow], dwell=0.6, robot_rate=50, tracker_rate=20,
                        speedup=2.0, frames=FRAMES)
    # Inject, in configurations 1..4: NaN poses (A, B), wrong frame ids (C, B), stamps
    # going back 0.5 s carrying another configuration's pose (A, C), and a zero quaternion.
    rng = np.random.default_rng(0)
    t0 = slow.stamp[0]
    conf = ((slow.stamp - t0) // 0.6).astype(int)
    picks = {}

    def pick(stream: int, c: int, n: int) -> np.ndarray:
        idx = np.flatnonzero((slow.stream == stream) & (conf == c))
        return rng.choice(idx[5:-5] if stream != 1 else idx[1:-1], n, replace=False)

    picks["nan_A"], picks["nan_B"] = pick(0, 1, 4), pick(1, 1, 2)
    slow.pose[picks["nan_A"], 0] = np.nan
    slow.pose[picks["nan_B"], 6] = np.inf
    picks["frame_C"], picks["frame_B"] = pick(2, 2, 3), pick(1, 2, 1)
    slow.frames.append("wrong_frame")
    slow.frame[picks["frame_C"]] = slow.frame[picks["frame_B"]] = len(slow.frames) - 1
    picks["zero_q_C"] = pick(2, 4, 2)
    slow.pose[picks["zero_q_C"], 3:] = 0.0
    back = []
    for s in (0, 2):
        for i in pick(s, 3, 3):
            back.append(i)
            slow.stamp[i] -= 0.503  # back by less than the 1 s time-jump limit
            slow.pose[i] = ros_helpers.pose7(d.A[9] if s == 0 else d.C[9])
    # The marker leaves the tracker's view for configurations 6 and 7: no B at all.
    out_of_view = (slow.stream == 1) & ((conf == 6) | (conf == 7))
    keep = ~out_of_view
    slow = ros_helpers.Plan(slow.wall[keep], slow.stream[keep], slow.stamp[keep], slow.frame[keep], slow.pose[keep],
                  slow.frames)
    # Then a flood: 1 kHz on all three topics, new configurations, 2.4 s.
    flood = ros_helpers.dwell_plan(d.A[m_slow:], d.B[m_slow:], d.C[m_slow:], dwell=0.6, robot_rate=1000,
                         tracker_rate=1000, speedup=1.0, t0=slow.stamp.max() + 1.0, frames=FRAMES)
    plan = slow.concat(flood, gap=0.3)
    flood_start = slow.wall[-1] + 0.3
    try:
        client.wait_for_service(_svc(ns, "calibrate"), proc=node)
        reports: list = []  # every /diagnostics while it runs
        diag_sub = client.node.create_subscription(DiagnosticArray, "/diagnostics", reports.append, 100)
        pub = ros_helpers.start_publisher(tmp_path, plan, ros_env, name="pub_bad")
        # Wait into the flood (1 s of its 2.4 s), then ask for a calibration.
        pub.wait_for_line("publisher: started")
        client.spin(flood_start + 1.0)
        flooding = pub.p.poll() is None
        t = time.monotonic()
        ok, msg = client.call(_svc(ns, "calibrate"), timeout=30)
        latency = time.monotonic() - t
        print(f"~/calibrate answered in {latency * 1000:.0f} ms (flood still running: {flooding}): {msg[:80]}")
        assert ok, msg
        assert pub.wait(60) == 0, pub.log()
        client.spin(0.5)
        client.spin(2.5)
        client.node.destroy_subscription(diag_sub)
        arrays = [a for a in reports if ros_helpers.diagnostics_values(a)]
        assert node.p.poll() is None, node.log()[-3000:]
        ok, msg = client.call(_svc(ns, "calibrate"), timeout=30)
        assert ok, msg
    finally:
        rc = node.stop()
    assert rc == 0
    values = ros_helpers.diagnostics_values(arrays[-1])
    # The status went WARN when the drops happened, naming them; summed over the reports
    # they are the injected counts.
    said = " ".join(a.status[0].message for a in arrays if a.status[0].level == DiagnosticStatus.WARN)
    told = {key: sum(int(n) for n in re.findall(re.escape(key) + r" (\d+)", said))
            for key in ("A.non_finite", "B.non_finite", "C.frame_id", "C.zero_quaternion")}
    assert told == {"A.non_finite": 4, "B.non_finite": 2, "C.frame_id": 3, "C.zero_quaternion": 2}, said
    assert values["dropped.A.non_finite"] == "4" and values["dropped.B.non_finite"] == "2"
    assert values["dropped.C.frame_id"] == "3" and values["dropped.B.frame_id"] == "1"
    assert values["dropped.C.zero_quaternion"] == "2"
    # Stamps gone back: each either dropped as late or (when its moment is still open) put
    # in its place in the window -- never used as if it were new.
    for s in "AC":
        assert int(values[f"dropped.{s}.late"]) + int(values[f"out_of_order.{s}"]) == 3, values
    assert values["dropped.A.frame_id"] == "0" and values["dropped.B.late"] == "0"
    # Every message arrived, the flood included (reliable QoS, deep history).
    counts = np.bincount(plan.stream, minlength=3)
    assert [int(values[f"messages.{s}"]) for s in "ABC"] == counts.tolist()
    smp = read_samples_file(tmp_path / "s.jsonl")
    # One sample per configuration the tracker saw, none for the two out of view...
    assert len(smp) == m_slow - 2 + m_flood
    # ...and not one bad: each satisfies A X B = Y C Z with the truth (noise-free data).
    rot, trans = solver_residuals(smp.A, smp.B, smp.C, d.X, d.Y, d.Z)
    assert rot.max() < 1e-9 and trans.max() < 1e-9, (rot.max(), trans.max())


# --------------------------------------------------------------------------- 4. SIGKILL, resume, tf tree

def test_sigkill_then_resume_keeps_every_sample_and_the_result(tmp_path, client, ros_env):
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    ns = "t_kill"
    params = dict(ros_helpers.FAST_CAPTURE, min_samples=8, samples_file=str(tmp_path / "s.jsonl"),
                  output_file=str(tmp_path / "r.yaml"))
    d = paper_samples(np.random.default_rng(11), 10, "medium")
    plan = ros_helpers.dwell_plan(d.A, d.B, d.C, dwell=0.5, robot_rate=50, tracker_rate=20, speedup=2.0)
    # Then the last configuration held still for 6 s more: the node keeps collecting.
    tail = ros_helpers.dwell_plan(d.A[-1:], d.B[-1:], d.C[-1:], dwell=6.0, robot_rate=50, tracker_rate=20, speedup=1.0,
                        t0=plan.stamp.max() + 0.02)
    plan = plan.concat(tail, gap=0.02)
    node = _start(tmp_path, ns, params, ros_env, name="node1")
    try:
        client.wait_for_service(_svc(ns, "calibrate"), proc=node)
        pub = ros_helpers.start_publisher(tmp_path, plan, ros_env, name="pub_kill")
        end = time.monotonic() + 60
        while node.log().count("captured at t") < 10 and time.monotonic() < end:
            client.spin(0.1)
        ok1, msg1 = client.call(_svc(ns, "calibrate"))
        assert ok1, msg1
        assert pub.p.poll() is None  # still streaming
        node.signal(signal.SIGKILL)
        assert node.wait(10) == -signal.SIGKILL
        before = result_io.read_result(tmp_path / "r.yaml")
        captured = node.log().count("captured at t")
    finally:
        node.stop()
    pub.stop()
    assert captured == 10
    node2 = _start(tmp_path, ns, dict(params, resume=True), ros_env, name="node2")
    try:
        client.wait_for_service(_svc(ns, "calibrate"), proc=node2)
        ok2, msg2 = client.call(_svc(ns, "calibrate"))
        assert ok2, msg2
        after = result_io.read_result(tmp_path / "r.yaml")
        assert after.samples_used == before.samples_used == 10
        for key in "XYZ":
            np.testing.assert_array_equal(after.transforms[key].matrix, before.transforms[key].matrix)
        assert msg2.split("; result written")[0] == msg1.split("; result written")[0]

        # Another publisher already gives marker_base a parent, and puts the tracker above
        # the sensor base, itself above the hand: publishing Y and X would break the tree.
        pubs = []
        for parent, child in (("world", "marker_base"), ("tracker", "sensor_base"), ("sensor_base", "sensor_hand")):
            t = TransformStamped()
            t.header.frame_id, t.child_frame_id = parent, child
            t.transform.rotation.w = 1.0
            p = client.node.create_publisher(TFMessage, "/tf_static", ros_helpers.latched_qos())
            p.publish(TFMessage(transforms=[t]))
            pubs.append(p)
        client.spin(1.0)
        ok3, msg3 = client.call(_svc(ns, "calibrate"))
        assert not ok3, msg3
        assert "NOT published on /tf_static" in msg3
        assert "frame 'marker_base' already has parent 'world' on /tf_static" in msg3, msg3
        assert "'sensor_hand' -> 'tracker' would close a loop" in msg3, msg3
        for p in pubs:
            client.node.destroy_publisher(p)
        node2.signal(signal.SIGTERM)  # a clean stop: flush, exit 0
        rc = node2.wait(20)
    finally:
        node2.stop()
    assert rc == 0
    log = node2.log()
    assert "resume: 10 samples reloaded" in log and "stopped: 10 samples kept in" in log
    assert "Traceback" not in log


# --------------------------------------------------------------------------- the solve runner, without DDS

class _Lines:
    def __init__(self):
        self.lines = []

    def info(self, m):
        self.lines.append(m)

    warning = error = info


def test_the_solve_runner_drops_a_forgotten_result_and_joins_on_a_stop():
    import threading

    from axbycz_calib.ros.solve import DISCARDED, SolveRunner

    log = _Lines()
    runner = SolveRunner(log)
    go, put = threading.Event(), []

    def job():
        go.wait(30)
        return lambda: (put.append(1), (True, "calibrated"))[1]

    first = runner.start(job, "~/calibrate")
    assert runner.busy and runner.start(job, "~/calibrate").startswith("busy: a calibration started")
    assert runner.discard() is True  # ~/reset under the running solve
    go.set()
    runner.join(log.info)
    assert first.result() == (False, DISCARDED) and put == [] and not runner.busy
    assert runner.last_answer == DISCARDED
    # A solve of the samples held puts its result out; one running at a stop does not.
    second = runner.start(job, "~/calibrate")
    runner.join(log.info)
    assert second.result() == (True, "calibrated") and put == [1] and "~/calibrate: calibrated" in log.lines
    go.clear()
    third = runner.start(job, "~/calibrate")
    runner.stop()
    assert runner.start(job, "~/calibrate") == "shutting down: no calibration started"
    done = threading.Thread(target=runner.join, args=(log.info,))
    done.start()
    assert done.is_alive()  # join waits for the running solve
    go.set()
    done.join(30)
    assert not done.is_alive() and not third.done() and put == [1]
    assert log.lines[-2].startswith("stopping: waiting for the calibration started")
    assert log.lines[-1] == "stopping: the calibration ended"


# --------------------------------------------------------------------------- 5. start-up errors

@pytest.mark.parametrize("line, needle", [
    ("settle_time: 10", "parameter 'settle_time' must be a double (write 10.0, not 10)"),
    ("settle_time: -1.0", "parameter 'settle_time' must be in [0, 600], got -1.0"),
    ("settle_tme: 1.0", "section 'axbycz_calibration': unknown parameter 'settle_tme' (did you mean 'settle_time'?)"),
    ("capture_mode: sometimes", "parameter 'capture_mode' must be one of auto, continuous, manual; got 'sometimes'"),
    ("qos_overrides: {/nothere: {subscription: {depth: 5}}}",
     "parameter(s) 'qos_overrides./nothere.subscription.depth' override no QoS of this node; it takes "
     "qos_overrides.<topic>.subscription.{history,depth,reliability} for /marker_robot/flange_pose, "
     "/sensor_robot/flange_pose, /tracker/marker_pose"),
    ("qos_overrides: {/tracker/marker_pose: {subscription: {reliability: sometimes}}}",
     "parameter 'qos_overrides./tracker/marker_pose.subscription.reliability' must be one of system_default, "
     "reliable, best_effort, best_available; got 'sometimes'"),
])
def test_bad_params_file_is_one_line_and_exit_2(tmp_path, ros_env, line, needle):
    pfile = tmp_path / "bad.yaml"
    pfile.write_text(f"axbycz_calibration:\n  ros__parameters:\n    {line}\n")
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.ros", "--ros-args", "--params-file", str(pfile)],
                       capture_output=True, text=True, env=ros_env, cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    err = r.stderr.strip()
    assert err == f"calibration_node: error: {pfile}: {needle}", err
    assert not (tmp_path / "axbycz_samples.jsonl").exists()  # nothing started


def test_qos_overrides_are_applied_to_the_inputs(tmp_path, client, ros_env):
    """rclpy's qos_overrides.<topic>.subscription.<policy> (as a params file gives them) set
    the QoS of the node's input subscription, as the graph reports it to another process."""
    from rclpy.qos import ReliabilityPolicy

    ns = "t_qos"
    pfile = tmp_path / "qos.yaml"
    pfile.write_text("/**/axbycz_calibration:\n  ros__parameters:\n    min_samples: 5\n    qos_overrides:\n"
                     "      /tracker/marker_pose:\n        subscription:\n          reliability: best_effort\n")
    node = ros_helpers.Proc([sys.executable, "-m", "axbycz_calib.ros", "--ros-args", "-r", f"__ns:=/{ns}",
            "--params-file",
                   str(pfile)], tmp_path / "node.log", ros_env, cwd=tmp_path)
    from geometry_msgs.msg import PoseStamped

    # an "auto" stream is subscribed once a publisher shows its type: one on each topic
    pubs = [client.node.create_publisher(PoseStamped, topic, 10)
            for topic in ("/tracker/marker_pose", "/sensor_robot/flange_pose")]
    try:
        node.wait_for_line("ready:")
        end = time.monotonic() + 30
        info: dict = {}
        while len(info) < 2 and time.monotonic() < end:
            client.spin(0.1)
            info = {topic: [e.qos_profile for e in client.node.get_subscriptions_info_by_topic(topic)
                            if e.node_namespace == f"/{ns}"]
                    for topic in ("/tracker/marker_pose", "/sensor_robot/flange_pose")}
            info = {k: v for k, v in info.items() if v}
    finally:
        rc = node.stop()
        for pub in pubs:
            client.node.destroy_publisher(pub)
    assert rc == 0, node.tail()
    tracker, robot = info["/tracker/marker_pose"][0], info["/sensor_robot/flange_pose"][0]
    assert tracker.reliability == ReliabilityPolicy.BEST_EFFORT
    assert robot.reliability == ReliabilityPolicy.RELIABLE  # only the topic named


def test_missing_params_file_is_one_line_and_exit_2(tmp_path, ros_env):
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.ros", "--ros-args", "--params-file",
                        str(tmp_path / "nothere.yaml")], capture_output=True, text=True, env=ros_env, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"calibration_node: error: Failed to parse ROS arguments: Couldn't parse params "
                                f"file: '--params-file {tmp_path / 'nothere.yaml'}'. Error: Error opening YAML file")
