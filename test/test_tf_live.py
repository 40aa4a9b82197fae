"""issue 8 live: the node (a real process over real DDS) with A, B and C from /tf and
/tf_static, fed by `axbycz_simulate --live --tf`: its samples equal (1e-12) the offline
replay of the same recording written as three PoseStamped topics with the same stamps, and
of its own recorded tf bag; X, Y, Z to 1e-9; the result goes out on /tf_static (Z's child
'marker' apart from the tracked 'marker_tracked'). A TransformStamped publisher on the
sensor topic is found by itself."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from axbycz_calib.apps.simulate_args import build_parser, settings_from_args
from axbycz_calib.data.store import read_samples_file
from axbycz_calib.io import result as result_io
from axbycz_calib.io.bag_writer import BagWriter
from axbycz_calib.sim.recording import serialize_streams
from axbycz_calib.sim.settings import STREAMS
from axbycz_calib.sim.streams import generate, merge_order

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_helpers

pytestmark = pytest.mark.ros

SIM_ARGS = ["--configurations", "10", "--noise", "medium", "--seed", "7", "--robot-rate", "50",
            "--tracker-rate", "30", "--move-time", "0.6", "--max-joint-speed", "1000", "--settle-time", "0.3",
            "--dwell-time", "1.2"]
TF_ALL = {"sensor_robot_source": "tf", "marker_robot_source": "tf", "tracker_source": "tf"}


def _env() -> dict:
    return ros_helpers.node_env()


def _find(doc, key):
    if isinstance(doc, dict):
        if key in doc:
            return doc[key]
        for v in doc.values():
            got = _find(v, key)
            if got is not None:
                return got
    return None


def _offline(bag: Path, params: Path, tmp: Path, name: str, env: dict) -> tuple:
    smp, out = tmp / f"{name}_samples.jsonl", tmp / f"{name}_result.yaml"
    ros_helpers.replay_offline(bag, params, smp, out, env)
    return read_samples_file(smp), result_io.read_result(out)


@pytest.fixture(scope="module")
def client():
    with ros_helpers.RosClient() as c:
        yield c


@pytest.fixture(scope="module")
def tf_run(tmp_path_factory, client):
    from tf2_msgs.msg import TFMessage

    tmp = tmp_path_factory.mktemp("tf_live")
    ns = "t_tf"
    env = _env()
    params = dict(ros_helpers.FAST_CAPTURE, settle_time=0.5, min_samples=8, **TF_ALL, qos_depth=5000,
                  samples_file=str(tmp / "live_samples.jsonl"), output_file=str(tmp / "live_result.yaml"))
    node = ros_helpers.start_node(tmp, params, env, namespace=ns)
    out = {"tmp": tmp}
    try:
        client.wait_for_service(f"/{ns}/axbycz_calibration/calibrate", proc=node)
        sim = ros_helpers.Proc([sys.executable, "-m", "axbycz_calib.apps.simulate", "--live", "--tf", "--rate", "8",
                      *SIM_ARGS, "--record", str(tmp / "live_tf.mcap"), "--truth-out", str(tmp / "truth.yaml"),
                      "--wait-subscribers", "1", "--quiet"], tmp / "sim.log", env, cwd=tmp)
        end = time.monotonic() + 180
        while sim.p.poll() is None and time.monotonic() < end:
            client.spin(0.1)
        assert sim.wait(10) == 0, sim.log()
        out["answer"] = client.call(f"/{ns}/axbycz_calibration/calibrate")
        out["tf"] = client.latched(TFMessage, "/tf_static", 10)
    finally:
        out["node_rc"] = node.stop()
        out["node_log"] = node.log()
    # The same recording as PoseStamped topics, stamped as the live run was.
    start_ns = int(_find(yaml.safe_load((tmp / "truth.yaml").read_text()), "start_time_ns"))
    settings = settings_from_args(build_parser().parse_args(SIM_ARGS))
    _, streams, _ = generate(settings)
    data = serialize_streams(streams, settings, start_ns)
    log, sid, idx = merge_order(streams)
    with BagWriter(tmp / "topics.mcap", "mcap") as w:
        conns = [w.connection(settings.topics[k]) for k in STREAMS]
        sizes = [len(data[i]) // len(streams[k]) for i, k in enumerate(STREAMS)]
        for ln, si, ix in zip(log.tolist(), sid.tolist(), idx.tolist()):
            w.write(conns[si], ln + start_ns, data[si][ix * sizes[si]:(ix + 1) * sizes[si]])
    topic_params = dict(params)
    for k in TF_ALL:
        topic_params.pop(k)
    ros_helpers.write_params_file(tmp / "topic_params.yaml", topic_params)
    out["topics"] = _offline(tmp / "topics.mcap", tmp / "topic_params.yaml", tmp, "topics", env)
    out["replay"] = _offline(tmp / "live_tf.mcap", tmp / "node_params.yaml", tmp, "replay", env)
    return out


def test_live_tf_calibrates_and_publishes(tf_run):
    ok, message = tf_run["answer"]
    assert ok, message
    assert "published on /tf_static" in message and "marker_flange -> marker" in message, message
    assert tf_run["node_rc"] == 0
    assert "stream A from tf: 'sensor_base' -> 'sensor_hand' (8 edges, 6 dynamic)" in tf_run["node_log"]
    (tf,) = tf_run["tf"][-1:]
    assert {t.child_frame_id for t in tf.transforms} == {"tracker", "marker_base", "marker"}


def _assert_same(live, live_result, smp, res) -> None:
    """The live node's samples and result file equal another run's: samples to 1e-12, X, Y, Z to 1e-9."""
    assert len(live) == len(smp) >= 8
    np.testing.assert_array_equal(live.stamps, smp.stamps)
    for k in "ABC":
        assert np.abs(getattr(live, k) - getattr(smp, k)).max() < 1e-12, k
    a = result_io.read_result(live_result)
    for k in "XYZ":
        assert np.abs(a.transforms[k].matrix - res.transforms[k].matrix).max() < 1e-9, k


@pytest.mark.parametrize("other", ["topics", "replay"])
def test_live_tf_samples_equal_the_pose_topic_recording(tf_run, other):
    tmp = tf_run["tmp"]
    live = read_samples_file(tmp / "live_samples.jsonl")
    smp, res = tf_run[other]
    _assert_same(live, tmp / "live_result.yaml", smp, res)


def test_a_transform_stamped_publisher_is_found(tmp_path, client):
    """msg_type auto: the node follows the type the publisher offers, and says so."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TransformStamped

    env = _env()
    diags: list = []
    node = ros_helpers.start_node(tmp_path, {"samples_file": ""}, env, namespace="t_types")
    try:
        client.wait_for_service("/t_types/axbycz_calibration/calibrate", proc=node)
        pub = client.node.create_publisher(TransformStamped, ros_helpers.DEFAULT_TOPICS["A"], 10)
        end = time.monotonic() + 30
        while time.monotonic() < end and "publisher found" not in node.log():
            client.spin(0.1)
        msg = TransformStamped()
        msg.header.frame_id = "sensor_base"
        msg.transform.rotation.w = 1.0
        for i in range(20):
            msg.header.stamp.sec = 100 + i
            pub.publish(msg)
            client.spin(0.05)
        sub = client.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 50)
        end = time.monotonic() + 10
        while time.monotonic() < end and not any(
                ros_helpers.diagnostics_values(a).get("messages.A") == "20" for a in diags):
            client.spin(0.1)
        client.node.destroy_subscription(sub)
    finally:
        node.stop()
    log = node.log()
    assert ("waiting for a publisher on /sensor_robot/flange_pose (A), /tracker/marker_pose (B), "
            "/marker_robot/flange_pose (C)") in log
    assert "/sensor_robot/flange_pose (A): publisher found, type geometry_msgs/msg/TransformStamped" in log
    values = [ros_helpers.diagnostics_values(a) for a in diags]
    assert any(v.get("messages.A") == "20" and v.get("dropped.A.malformed") == "0" for v in values), values[-1:]


def test_z_onto_the_tracked_marker_frame_is_refused_with_the_reason(tf_run, client, tmp_path):
    """tool_frame equal to tracker_tf_child: the frame already has the tracker as parent on
    /tf, so Z is not published, and the answer says which parameter to change."""
    import shutil

    from tf2_msgs.msg import TFMessage

    samples = tmp_path / "samples.jsonl"
    shutil.copy(tf_run["tmp"] / "live_samples.jsonl", samples)
    params = dict(ros_helpers.FAST_CAPTURE, min_samples=8, **TF_ALL, samples_file=str(samples), resume=True,
                  output_file="", tool_frame="marker_tracked")
    node = ros_helpers.start_node(tmp_path, params, _env(), namespace="t_tf_safety")
    pub = client.node.create_publisher(TFMessage, "/tf", 10)
    try:
        client.wait_for_service("/t_tf_safety/axbycz_calibration/calibrate", proc=node)
        msg = TFMessage()
        from geometry_msgs.msg import TransformStamped

        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = "tracker", "marker_tracked"
        t.transform.rotation.w = 1.0
        msg.transforms = [t]
        end = time.monotonic() + 10
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            client.spin(0.05)
        for i in range(5):
            t.header.stamp.sec = 10 + i
            pub.publish(msg)
            client.spin(0.1)
        ok, answer = client.call("/t_tf_safety/axbycz_calibration/calibrate")
    finally:
        client.node.destroy_publisher(pub)
        node.stop()
    assert not ok
    assert "NOT published on /tf_static: frame 'marker_tracked' already has parent 'tracker' on /tf" in answer
    assert ("with tracker_source tf the tracked marker frame 'marker_tracked' (tracker_tf_child) already has the "
            "tracker as parent, so Z needs another child frame: set tool_frame to a name of its own") in answer


_PLAYER = r"""
import sys, time
import rclpy
import rclpy.duration
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader
from pathlib import Path
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
bag, rate = Path(sys.argv[1]), float(sys.argv[2])
classes = {c.__name__: c for c in (PoseStamped, PoseWithCovarianceStamped, TransformStamped)}
rclpy.init()
node = rclpy.create_node("axbycz_test_player")
with AnyReader([bag]) as r:
    pubs = {c.topic: node.create_publisher(classes[c.msgtype.rsplit("/", 1)[1]], c.topic, QoSProfile(depth=1000))
            for c in r.connections}
    end = time.monotonic() + 30
    while any(p.get_subscription_count() < 1 for p in pubs.values()) and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    t0 = w0 = None
    n = 0
    acked = set()
    for conn, t, raw in r.messages():
        if t0 is None:
            t0, w0 = t, time.monotonic()
        due = w0 + (t - t0) / 1e9 / rate
        left = due - time.monotonic()
        if left > 0:
            time.sleep(left)
        pubs[conn.topic].publish(bytes(raw))
        n += 1
        if conn.topic not in acked:  # the node has matched this writer once it acknowledged: keep pace from here
            acked.add(conn.topic)
            assert pubs[conn.topic].wait_for_all_acked(rclpy.duration.Duration(seconds=30)), conn.topic
            t0, w0 = t, time.monotonic()
    for p in pubs.values():
        p.wait_for_all_acked()
print(f"played {n}", flush=True)
node.destroy_node()
rclpy.shutdown()
"""


def test_live_transform_stamped_and_pose_with_covariance_equal_the_replay(tmp_path, client):
    """A as TransformStamped, B as PoseWithCovarianceStamped, C PoseStamped, played live
    from a bag to the node (types found by itself): the live samples and X, Y, Z equal the
    offline replay of that bag (which test_tf_inputs shows equal to the PoseStamped one)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import test_tf_inputs

    bag = tmp_path / "types.mcap"
    test_tf_inputs._write_other_types(bag)
    env = _env()
    # qos_depth: room for every message of the 4x playback on a loaded machine (with the
    # default 100 a slow moment of the node dropped one, and its samples then differed)
    params = {"samples_file": str(tmp_path / "live_samples.jsonl"), "output_file": str(tmp_path / "live.yaml"),
              "min_samples": 8, "qos_depth": 5000}
    node = ros_helpers.start_node(tmp_path, params, env, namespace="t_types_live")
    try:
        client.wait_for_service("/t_types_live/axbycz_calibration/calibrate", proc=node)
        player = ros_helpers.Proc([sys.executable, "-c", _PLAYER, str(bag), "4"], tmp_path / "player.log", env,
                cwd=tmp_path)
        end = time.monotonic() + 120
        while player.p.poll() is None and time.monotonic() < end:
            client.spin(0.1)
        assert player.wait(10) == 0, player.log()
        ok, answer = client.call("/t_types_live/axbycz_calibration/calibrate")
        assert ok, answer
    finally:
        node.stop()
    log = node.log()
    assert "/sensor_robot/flange_pose (A): publisher found, type geometry_msgs/msg/TransformStamped" in log
    assert "/tracker/marker_pose (B): publisher found, type geometry_msgs/msg/PoseWithCovarianceStamped" in log
    live = read_samples_file(tmp_path / "live_samples.jsonl")
    smp, res = _offline(bag, tmp_path / "node_params.yaml", tmp_path, "replay", env)
    _assert_same(live, tmp_path / "live.yaml", smp, res)
