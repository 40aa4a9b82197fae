"""Tests of the ``axbycz_simulate`` command line: bag mode in-process, ``--live`` over real
DDS in separate processes (simulator publisher, rclpy subscriber), Ctrl-C handling.

Live tests use their own ROS_DOMAIN_ID in 150..200 (held with a lock file, like
conftest.py's session domain in 1..101) and localhost-only discovery.
"""

from __future__ import annotations

import math
import pickle
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from axbycz_calib.apps import simulate as simulate_cli
from axbycz_calib.core.lie import pose_from_pq
from axbycz_calib.core.residuals import residuals
from axbycz_calib.io import result
from axbycz_calib.io.result import rpy_deg
from axbycz_calib.ros.domain import claim_domain
from axbycz_calib.sim.paper import TRUTH_TABLE_I
from axbycz_calib.sim.truth import load_truth

FAST = ["--move-time", "0.6", "--settle-time", "0.3", "--dwell-time", "0.6", "--max-joint-speed", "1000"]
CLI = [sys.executable, "-m", "axbycz_calib.apps.simulate"]


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err  # one clear line, no usage dump, no traceback
    return err


@pytest.mark.parametrize("argv, needle", [
    (["--out", "x.mcap", "--dropout", "1.5"], "--dropout"),
    (["--out", "x.mcap", "--configurations", "0"], "--configurations"),
    (["--out", "x.mcap", "--robot-rate", "-5"], "--robot-rate"),
    (["--out", "x.mcap", "--noise", "extreme"], "--noise"),
    (["--out", "x.mcap", "--time-offset", "nan"], "--time-offset"),
    (["--out", "x.mcap", "--bogus"], "--bogus"),
    (["--out", "x.mcap", "--truth-x", "1,2,3"], "--truth-x"),
])
def test_bad_flags_one_line_exit_2(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        simulate_cli.main(argv)
    assert exc.value.code == 2
    line = _err_line(capsys)
    assert line.startswith("axbycz_simulate: error:") and needle in line
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("argv, needle", [
    ([], "--out"),
    (["--out", "x.mcap", "--noise", "high", "--sigma-deg", "0.1"], "not both"),
    (["--out", "x.mcap", "--ideal", "--noise", "low"], "--ideal"),
    (["--out", "x.mcap", "--record", "r.mcap"], "--record"),
    (["--out", "x.mcap", "--truth", "missing.yaml"], "missing.yaml"),
    (["--out", "x.txt"], None),  # a directory bag named x.txt is fine: checked below
])
def test_bad_combinations_one_line_exit_2(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if needle is None:
        assert simulate_cli.main(argv + ["--configurations", "1", "--quiet"] + FAST) == 0
        assert (tmp_path / "x.txt" / "metadata.yaml").exists()
        return
    assert simulate_cli.main(argv) == 2
    line = _err_line(capsys)
    assert line.startswith("axbycz_simulate: error:") and needle in line


def test_help_documents_every_flag_with_units(capsys):
    with pytest.raises(SystemExit) as exc:
        simulate_cli.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    parser = simulate_cli.build_parser()
    flags = [o for a in parser._actions for o in a.option_strings if o.startswith("--")]
    for flag in flags:
        assert flag in text
    for a in parser._actions:
        assert a.help, a.option_strings
    for unit in ("Hz", "deg/s", "deg", "mm", " s", "ratio", "epoch seconds"):
        assert unit in text, unit


def test_bag_and_truth_beside_it(tmp_path, capsys):
    out = tmp_path / "sim.mcap"
    rc = simulate_cli.main(["--out", str(out), "--configurations", "4", "--noise", "high", "--dropout", "0.3",
                            "--outliers", "0.25", "--time-offset", "0.02", "--seed", "1"] + FAST)
    assert rc == 0
    text = capsys.readouterr().out
    assert "messages/s" in text and str(out) in text
    truth = tmp_path / "sim_truth.yaml"
    rec = result.read_result(truth)
    for k, T in zip("XYZ", TRUTH_TABLE_I):
        assert np.abs(rec.transforms[k].matrix - T).max() < 1e-12
    sim = rec.extra["simulator"]
    assert sim["noise"]["level"] == "high" and sim["dropout"] == 0.3 and sim["time_offset_s"] == 0.02
    assert sum(rec.extra["configurations"]["outlier"]) == 1
    streams = rec.extra["streams"]
    assert streams["messages_total"] == sum(streams["messages"].values())
    with AnyReader([out]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts == {sim["topics"][k]: streams["messages"][k] for k in "ABC"}
    # Existing outputs are refused without --force, accepted with it.
    assert simulate_cli.main(["--out", str(out), "--configurations", "1"] + FAST) == 2
    assert simulate_cli.main(["--out", str(out), "--configurations", "1", "--force", "--quiet"] + FAST) == 0


def test_custom_truth_flags_and_truth_file_round_trip(tmp_path):
    out = tmp_path / "a.mcap"
    assert simulate_cli.main(["--out", str(out), "--configurations", "2", "--ideal", "--quiet",
                              "--truth-x", "10,-20,150,1,2,90", "--truth-out", str(tmp_path / "a.yaml")] + FAST) == 0
    X, Y, Z = load_truth(tmp_path / "a.yaml")
    np.testing.assert_allclose(X[:3, 3], [0.010, -0.020, 0.150], atol=1e-15)
    np.testing.assert_allclose(rpy_deg(X), [1, 2, 90], atol=1e-9)
    assert np.abs(Y - TRUTH_TABLE_I[1]).max() < 1e-15
    # --truth reads it back: the second bag is generated with exactly the same truth.
    out2 = tmp_path / "b.mcap"
    assert simulate_cli.main(["--out", str(out2), "--configurations", "2", "--ideal", "--quiet",
                              "--truth", str(tmp_path / "a.yaml")] + FAST) == 0
    X2, _, _ = load_truth(tmp_path / "b_truth.yaml")
    assert np.abs(X2 - X).max() < 1e-12

    def tracker(path):
        with AnyReader([path]) as r:
            conn = [c for c in r.connections if c.topic == "/tracker/marker_pose"]
            rows = []
            for _, _, raw in r.messages(connections=conn):
                m = r.deserialize(raw, conn[0].msgtype)
                p, o = m.pose.position, m.pose.orientation
                rows.append([m.header.stamp.sec, m.header.stamp.nanosec, p.x, p.y, p.z, o.x, o.y, o.z, o.w])
            return np.array(rows)

    # The file holds the truth to the last digit of a quaternion round trip (1e-16 rel.).
    a, b = tracker(out), tracker(out2)
    assert a.shape == b.shape and np.array_equal(a[:, :2], b[:, :2])
    assert np.abs(a[:, 2:] - b[:, 2:]).max() < 1e-12


def test_params_file_and_name_flags(tmp_path):
    params = tmp_path / "p.yaml"
    params.write_text(textwrap.dedent("""\
        axbycz_calibration:
          ros__parameters:
            tracker_pose_topic: "/cam/marker"
            eye_frame: "camera"
    """))
    out = tmp_path / "p.mcap"
    assert simulate_cli.main(["--out", str(out), "--configurations", "1", "--quiet", "--params", str(params),
                              "--sensor-topic", "/left/pose", "--marker-base-frame", "right_base"] + FAST) == 0
    with AnyReader([out]) as r:
        frames = {}
        for conn, _, raw in r.messages():
            frames.setdefault(conn.topic, r.deserialize(raw, conn.msgtype).header.frame_id)
    assert frames == {"/left/pose": "sensor_base", "/marker_robot/flange_pose": "right_base",
                      "/cam/marker": "camera"}


def test_messages_option_writes_exactly_n(tmp_path, capsys):
    out = tmp_path / "n.mcap"
    assert simulate_cli.main(["--out", str(out), "--messages", "20000", "--quiet"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "wrote 20000 messages" in line
    with AnyReader([out]) as r:
        assert sum(c.msgcount for c in r.connections) == 20000


# --------------------------------------------------------------------------------------
# Live mode: real DDS, separate processes
# --------------------------------------------------------------------------------------

_SUBSCRIBER = textwrap.dedent("""\
    import pickle, sys, time
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    out, topics = sys.argv[1], sys.argv[2:]
    rclpy.init()
    node = rclpy.create_node("test_simulate_live_subscriber")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE)
    got = {t: [] for t in topics}
    def make(t):
        return lambda raw: got[t].append((time.monotonic(), raw))
    subs = [node.create_subscription(PoseStamped, t, make(t), qos, raw=True) for t in topics]
    from rosgraph_msgs.msg import Clock
    clock = []
    subs.append(node.create_subscription(
        Clock, "/clock", lambda m: clock.append(m.clock.sec * 1_000_000_000 + m.clock.nanosec), 100))
    print("ready", flush=True)
    start, last, n_last = time.monotonic(), None, 0
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.05)
        n, now = sum(len(v) for v in got.values()), time.monotonic()
        if n != n_last:
            n_last, last = n, now
        if (last is not None and now - last > 3.0) or now - start > 120.0:
            break
    got["/clock"] = clock
    with open(out, "wb") as f:
        pickle.dump(got, f)
    node.destroy_node()
    rclpy.try_shutdown()
""")


@pytest.fixture
def live_env(ros_env):
    """ros_env with a ROS_DOMAIN_ID of this test's own in 150..200 (lock-file held)."""
    domain, handle = claim_domain(range(150, 201))
    if handle is None:
        pytest.fail("no free ROS_DOMAIN_ID in 150..200")
    env = dict(ros_env)
    env["ROS_DOMAIN_ID"] = str(domain)
    yield env
    handle.close()


def _raw_by_topic(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, log_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((log_ns, bytes(raw)))
    return out


@pytest.mark.ros
def test_live_publishes_the_recorded_messages(live_env, tmp_path):
    topics = ["/sensor_robot/flange_pose", "/marker_robot/flange_pose", "/tracker/marker_pose"]
    sub_script = tmp_path / "sub.py"
    sub_script.write_text(_SUBSCRIBER)
    got_file = tmp_path / "got.pkl"
    rec = tmp_path / "live.mcap"
    sub = subprocess.Popen([sys.executable, str(sub_script), str(got_file)] + topics, env=live_env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert sub.stdout.readline().strip() == "ready"
        rate = 4.0
        sim = subprocess.run(
            CLI + ["--live", "--rate", str(rate), "--configurations", "3", "--seed", "2", "--noise", "high",
                   "--dropout", "0.3", "--time-offset", "0.02", "--record", str(rec),
                   "--wait-subscribers", "1", "--wait-timeout", "30", "--clock"] + FAST,
            env=live_env, capture_output=True, text=True, timeout=120)
        assert sim.returncode == 0, sim.stderr
        assert "Traceback" not in sim.stderr
        sub_out, sub_err = sub.communicate(timeout=60)
        assert sub.returncode == 0, sub_err
    finally:
        if sub.poll() is None:
            sub.kill()
    with open(got_file, "rb") as f:
        got = pickle.load(f)
    recorded = _raw_by_topic(rec)
    truth = load_truth(tmp_path / "live_truth.yaml")
    assert all(np.abs(a - b).max() < 1e-12 for a, b in zip(truth, TRUTH_TABLE_I))
    doc = result.read_result(tmp_path / "live_truth.yaml").extra
    per_pass = doc["streams"]["messages_per_pass"]
    sim_s = doc["simulator"]
    for key, topic in zip("ACB", topics):
        # Reliable QoS, the subscriber matched before the start: every published message
        # arrives, byte for byte, in the order the recording holds.
        assert [raw for _, raw in got[topic]] == [raw for _, raw in recorded[topic]], topic
        assert len(recorded[topic]) == per_pass[key]
    # Stamps run at the nominal rates in simulated time; the wall clock ran `rate` times
    # faster: the whole pass cannot have been published faster than duration / rate.
    ts = get_typestore(Stores.ROS2_JAZZY)
    for topic, hz in ((topics[0], sim_s["robot_rate_hz"]), (topics[1], sim_s["robot_rate_hz"])):
        stamps = np.array([(lambda m: m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)(
            ts.deserialize_cdr(raw, "geometry_msgs/msg/PoseStamped")) for _, raw in recorded[topic]])
        np.testing.assert_allclose(np.diff(stamps), 1.0 / hz, atol=2e-6)
        recv = np.array([t for t, _ in got[topic]])
        wall_hz = (len(recv) - 1) / (recv[-1] - recv[0])
        print(f"{topic}: {wall_hz:.1f} Hz received on the wall clock (nominal {hz * rate:.0f})")
        span_sim = stamps[-1] - stamps[0]
        assert recv[-1] - recv[0] >= 0.95 * span_sim / rate
    start_ns = doc["streams"]["start_time_ns"]
    first = ts.deserialize_cdr(recorded[topics[0]][0][1], "geometry_msgs/msg/PoseStamped")
    assert abs(first.header.stamp.sec * 1e9 + first.header.stamp.nanosec - start_ns) < 1e6
    # /clock (--clock) runs on the stamps' time line at 100 Hz of simulated time.
    clock = np.array(got["/clock"], dtype=np.int64)
    assert len(clock) > 0.5 * 100 * span_sim and np.all(np.diff(clock) > 0)
    assert start_ns <= clock[0] and clock[-1] <= start_ns + (span_sim + 0.1) * 1e9
    # The recorded poses satisfy A X B = Y C Z at the dwell of configuration 1 (high noise:
    # within the sum of Table II amplitudes).
    X, Y, Z = TRUTH_TABLE_I
    cfg = doc["configurations"]
    d0, d1 = cfg["dwell"][1]
    picked = {}
    for key, topic in zip("ACB", topics):
        for _, raw in recorded[topic]:
            m = ts.deserialize_cdr(raw, "geometry_msgs/msg/PoseStamped")
            t = (m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec - start_ns) / 1e9
            if key == "B":
                t -= sim_s["time_offset_s"]
            if d0 + 0.05 <= t < d1 - 0.05:
                p, o = m.pose.position, m.pose.orientation
                picked[key] = pose_from_pq(np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]))
                break
    rot, _ = residuals(*(picked[k][None] for k in "ABC"), X, Y, Z)
    assert rot[0] < math.radians(0.25 + 0.5 + 0.25 + 0.1)


# Exits 0 as soon as one message arrived on the topic (the event a test waits on).
_FIRST_MESSAGE = textwrap.dedent("""
    import sys, rclpy
    from geometry_msgs.msg import PoseStamped
    rclpy.init()
    node = rclpy.create_node("axbycz_test_first_message")
    got = []
    node.create_subscription(PoseStamped, sys.argv[1], got.append, 10)
    while not got:
        rclpy.spin_once(node, timeout_sec=0.05)
    print("received", flush=True)
""")


@pytest.mark.ros
def test_live_ctrl_c_is_clean_and_keeps_the_recording(live_env, tmp_path):
    rec = tmp_path / "int.mcap"
    proc = subprocess.Popen(CLI + ["--live", "--loop", "--rate", "2", "--configurations", "2", "--record", str(rec),
                                   "--robot-rate", "100"] + FAST,
                            env=live_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("live:"), line + proc.stderr.read()
        first = subprocess.run([sys.executable, "-c", _FIRST_MESSAGE, "/sensor_robot/flange_pose"], env=live_env,
                               capture_output=True, text=True, timeout=60)
        assert first.stdout == "received\n", first.stderr
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert "(interrupted)" in out
    published = int(out.split("published ")[1].split()[0])
    recorded = _raw_by_topic(rec)
    assert published > 0 and sum(len(v) for v in recorded.values()) == published


def test_sigterm_in_bag_mode_leaves_nothing(tmp_path):
    # 3 M messages take several seconds: the signal arrives mid-way.
    proc = subprocess.Popen(CLI + ["--out", str(tmp_path / "big.mcap"), "--messages", "3000000", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Mid-way: once the bag being written (in its temporary folder beside the output) holds data.
    end = time.monotonic() + 120
    while not any(f.is_file() and f.stat().st_size > 0 for f in tmp_path.rglob("*")):
        assert proc.poll() is None and time.monotonic() < end, proc.communicate()
        time.sleep(0.02)
    assert not (tmp_path / "big.mcap").exists()  # still writing
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip() == "axbycz_simulate: interrupted, nothing written"
    assert list(tmp_path.iterdir()) == []
