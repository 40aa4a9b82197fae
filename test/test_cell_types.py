"""A cell's extra marker robots take the pose types robot 0 takes (PoseStamped,
TransformStamped, PoseWithCovarianceStamped), offline and live through the same code; a
topic of another type is one line naming the topic, its type and the robot."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from axbycz_calib.data.cell_store import read_cell_samples
from axbycz_calib.io.bag_writer import BagWriter
from axbycz_calib.io.cdr import POINT_STAMPED, POSE_WITH_COVARIANCE_STAMPED, TRANSFORM_STAMPED, typestore

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_offline import error_line, run_cli  # the CLI as a user runs it, one copy

EXTRA = "marker_robot_1"
#: the extra robot's topics and the type each is rewritten as
RETYPE = {f"/{EXTRA}/flange_pose": TRANSFORM_STAMPED, f"/tracker/{EXTRA}/marker_pose": POSE_WITH_COVARIANCE_STAMPED}
_SIM = ["--marker-robots", "2", "--configurations", "14", "--seed", "5", "--noise", "medium", "--dwell-time", "1.5",
        "--move-time", "1.5", "--out-of-view", "0.2", "--quiet"]


def _retyped(src: Path, dst: Path, retype: dict[str, str]) -> None:
    """``src`` with each topic of ``retype`` rewritten as that type (same stamps, frames, poses)."""
    store = typestore()
    T = store.types
    with AnyReader([src]) as reader, BagWriter(dst, "mcap") as w:
        for conn in reader.connections:
            w.connection(conn.topic, retype.get(conn.topic, conn.msgtype))
        for conn, t, raw in reader.messages():
            kind = retype.get(conn.topic)
            if kind is None:
                w.add_raw(conn.topic, conn.msgtype, t, raw)
                continue
            m = reader.deserialize(raw, conn.msgtype)
            p, q = m.pose.position, m.pose.orientation
            if kind == TRANSFORM_STAMPED:
                msg = T[kind](header=m.header, child_frame_id="flange", transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](x=p.x, y=p.y, z=p.z), rotation=q))
            elif kind == POSE_WITH_COVARIANCE_STAMPED:
                msg = T[kind](header=m.header, pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=m.pose, covariance=np.eye(6).ravel() * 1e-6))
            else:
                msg = T[kind](header=m.header, point=p)
            w.add_message(conn.topic, kind, t, msg)


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("cell_types")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--out", str(d / "poses.mcap"), *_SIM],
                       capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    _retyped(d / "poses.mcap", d / "types.mcap", RETYPE)
    _retyped(d / "poses.mcap", d / "wrong.mcap", {f"/tracker/{EXTRA}/marker_pose": POINT_STAMPED})
    return d


def _replay(bags, name):
    smp = bags / f"{name}_cell.jsonl"
    code, _, stderr = run_cli(bags / name, "--marker-robots", EXTRA, "--samples", smp, "-q")
    assert code == 0, stderr
    return read_cell_samples(smp)


def test_offline_an_extra_robots_other_pose_types_give_the_same_cell_samples(bags):
    ref, got = _replay(bags, "poses.mcap"), _replay(bags, "types.mcap")
    assert ref.names == got.names == ["marker_robot", EXTRA] and ref.A.shape[0] >= 10
    assert ref.observed[1].sum() >= 8 and np.array_equal(ref.observed, got.observed)
    np.testing.assert_array_equal(ref.stamps, got.stamps)
    seen = ref.observed
    for key in "BC":
        a, b = getattr(ref, key)[seen], getattr(got, key)[seen]
        assert np.abs(a - b).max() < 1e-12, key


def test_offline_an_extra_robots_topic_of_another_type_is_one_line_naming_the_robot(bags):
    code, _, stderr = run_cli(bags / "wrong.mcap", "--marker-robots", EXTRA)
    assert code == 2
    line = error_line(stderr)
    assert (f"topic /tracker/{EXTRA}/marker_pose (tracker_pose_topic of marker robot {EXTRA}) has type "
            f"{POINT_STAMPED}, expected geometry_msgs/msg/PoseStamped or ") in line, line


@pytest.mark.ros
def test_live_an_extra_robots_other_pose_types_are_taken_and_a_wrong_one_is_one_line(tmp_path):
    """The node with two extra robots over real DDS: arm2's flange as TransformStamped and
    its tracker pose as PoseWithCovarianceStamped make its sample; arm3's tracker topic as
    PointStamped is one line naming the topic, its type and the robot."""
    import ros_helpers
    from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped, TransformStamped

    params = dict(ros_helpers.FAST_CAPTURE, capture_mode="manual", marker_robots="arm2, arm3", samples_file="",
                  output_file="")
    node = ros_helpers.start_node(tmp_path, params, ros_helpers.node_env(), namespace="t_cell_types")
    wrong = ("topic /tracker/arm3/marker_pose (B, marker robot arm3) has type geometry_msgs/msg/PointStamped; "
             "expected one of ")
    try:
        with ros_helpers.RosClient() as c:
            capture = "/t_cell_types/axbycz_calibration/capture"
            c.wait_for_service(capture, proc=node)
            kinds = {"/sensor_robot/flange_pose": PoseStamped, "/arm2/flange_pose": TransformStamped,
                     "/tracker/arm2/marker_pose": PoseWithCovarianceStamped, "/tracker/arm3/marker_pose": PointStamped}
            pubs = {t: (cls, c.node.create_publisher(cls, t, 50)) for t, cls in kinds.items()}

            def tick() -> None:  # every robot still: the same poses, stamped now
                stamp = c.node.get_clock().now().to_msg()
                for cls, pub in pubs.values():
                    m = cls()
                    m.header.stamp = stamp
                    if cls is TransformStamped:
                        m.transform.translation.x, m.transform.rotation.w = 0.4, 1.0
                    elif cls is PoseWithCovarianceStamped:
                        m.pose.pose.position.z, m.pose.pose.orientation.w = 1.2, 1.0
                    elif cls is PoseStamped:
                        m.pose.position.y, m.pose.orientation.w = 0.3, 1.0
                    pub.publish(m)

            c.node.create_timer(0.02, tick)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 30 and not (wrong in node.log() and time.monotonic() - t0 > 2.0):
                c.spin(0.2)
            c.spin(1.0)  # still for longer than settle_time since arm2's subscriptions matched
            ok, answer = c.call(capture)
    finally:
        node.stop()
    log = node.log()
    assert "/arm2/flange_pose (C, marker robot arm2): publisher found, type geometry_msgs/msg/TransformStamped" in log
    assert ok and "arm2 sample 0" in answer, answer
    assert "arm3 not captured" in answer, answer
    lines = [ln for ln in log.splitlines() if wrong in ln]
    assert len(lines) == 1, log


def test_an_extra_robots_types_follow_robot_0s_or_its_own_pinned_types():
    from axbycz_calib.data.cell_pairs import robot_settings
    from axbycz_calib.data.params import Settings

    s = Settings.from_params({"marker_robots": "arm2, arm3", "tracker_msg_type": "PoseStamped",
                              "arm2.marker_robot_msg_type": "TransformStamped"})
    assert robot_settings(s, "arm2").msg_types == {"A": "auto", "B": "PoseStamped", "C": "TransformStamped"}
    assert robot_settings(s, "arm3").msg_types == {"A": "auto", "B": "PoseStamped", "C": "auto"}


def test_live_an_extra_robots_topics_take_qos_overrides(tmp_path):
    """rclpy's qos_overrides.<topic>.subscription.<policy> for an extra robot's tracker topic
    set that subscription's QoS (as another process sees it), the other robots' untouched;
    one for a topic no robot of the cell has is still refused in one line."""
    import ros_helpers
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import ReliabilityPolicy

    def params_file(topic: str) -> Path:
        pfile = tmp_path / "qos.yaml"
        pfile.write_text("/**/axbycz_calibration:\n  ros__parameters:\n    marker_robots: 'arm2'\n"
                         "    samples_file: ''\n    output_file: ''\n    qos_overrides:\n"
                         f"      {topic}:\n        subscription:\n          reliability: best_effort\n")
        return pfile

    ns = "t_cell_qos"
    node = ros_helpers.Proc([sys.executable, "-m", "axbycz_calib.ros", "--ros-args", "-r", f"__ns:=/{ns}",
                             "--params-file", str(params_file("/tracker/arm2/marker_pose"))],
                            tmp_path / "node.log", ros_helpers.node_env(), cwd=tmp_path)
    topics = ("/tracker/arm2/marker_pose", "/tracker/marker_pose", "/arm2/flange_pose")
    info: dict = {}
    try:
        with ros_helpers.RosClient() as c:
            # an "auto" stream is subscribed once a publisher shows its type: one on each topic
            pubs = [c.node.create_publisher(PoseStamped, t, 10) for t in topics]
            node.wait_for_line("ready:")
            end = time.monotonic() + 30
            while len(info) < len(topics) and time.monotonic() < end:
                c.spin(0.1)
                info = {t: [e.qos_profile for e in c.node.get_subscriptions_info_by_topic(t)
                            if e.node_namespace == f"/{ns}"] for t in topics}
                info = {k: v for k, v in info.items() if v}
            for pub in pubs:
                c.node.destroy_publisher(pub)
    finally:
        rc = node.stop()
    assert rc == 0, node.tail()
    assert info["/tracker/arm2/marker_pose"][0].reliability == ReliabilityPolicy.BEST_EFFORT
    assert info["/tracker/marker_pose"][0].reliability == ReliabilityPolicy.RELIABLE
    assert info["/arm2/flange_pose"][0].reliability == ReliabilityPolicy.RELIABLE

    r = subprocess.run([sys.executable, "-m", "axbycz_calib.ros", "--ros-args", "--params-file",
                        str(params_file("/tracker/arm9/marker_pose"))], capture_output=True, text=True,
                       env=ros_helpers.node_env(), timeout=60, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "/tracker/arm9/marker_pose" in err[0] and "/tracker/arm2/marker_pose" in err[0], err
