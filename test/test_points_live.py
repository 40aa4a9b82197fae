"""A point tracker over real DDS: the node with ``tracker_type: point`` and
`axbycz_simulate --live --tracker point` (geometry_msgs/PointStamped) in separate processes;
X, Y and the tool point on /tf_static against the simulator's truth, the offline replay of
the recording identical, and a pose publisher on the point tracker's topic refused in one
line naming the topic, its type and the parameter.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.core.lie import pose_error
from axbycz_calib.data.store import read_samples_file
from axbycz_calib.io import result as result_io

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_helpers

pytestmark = pytest.mark.ros

_CONFIGS = 20  # the point tracker's closed form needs 17


def _svc(ns: str, name: str) -> str:
    return f"/{ns}/axbycz_calibration/{name}"


@pytest.fixture(scope="module")
def client():
    with ros_helpers.RosClient() as c:
        yield c


@pytest.fixture(scope="module")
def point_run(tmp_path_factory, client):
    from tf2_msgs.msg import TFMessage

    tmp = tmp_path_factory.mktemp("point_live")
    ns = "t_point"
    env = ros_helpers.node_env()
    params = dict(ros_helpers.FAST_CAPTURE, settle_time=0.5, min_samples=_CONFIGS, use_sim_time=True,
                  tracker_type="point", samples_file=str(tmp / "live_samples.jsonl"),
                  output_file=str(tmp / "live_result.yaml"))
    node = ros_helpers.start_node(tmp, params, env, name="node", namespace=ns)
    out: dict = {"tmp": tmp}
    try:
        client.wait_for_service(_svc(ns, "calibrate"), proc=node)
        sim = ros_helpers.start_live_sim(tmp, env, "--tracker", "point", "--configurations", str(_CONFIGS),
                                         "--noise", "low", "--seed", "3")
        ros_helpers.spin_until_exit(client, sim, 240)
        out["answer"] = client.call(_svc(ns, "calibrate"))
        out["tf"] = client.latched(TFMessage, "/tf_static", 10)
    finally:
        out["node_rc"] = node.stop()
        out["node_log"] = node.log()
    ros_helpers.replay_offline(tmp / "live.mcap", tmp / "node_params.yaml", tmp / "offline_samples.jsonl",
                               tmp / "offline_result.yaml", env)
    return out


def test_live_point_tracker_puts_x_y_and_the_tool_point_on_tf_static(point_run):
    ok, message = point_run["answer"]
    assert ok, message + point_run["node_log"][-3000:]
    truth = result_io.read_result(point_run["tmp"] / "truth.yaml")
    (tf,) = point_run["tf"][-1:]
    by_child = {t.child_frame_id: t for t in tf.transforms}
    for key in "XYZ":
        tru = truth.transforms[key]
        t = by_child[tru.child]
        assert t.header.frame_id == tru.parent
        M = ros_helpers.matrix_of(t.transform.translation, t.transform.rotation)
        if key == "Z":  # the tool point: flange -> marker with the identity rotation
            np.testing.assert_array_equal(M[:3, :3], np.eye(3))
            assert np.linalg.norm(M[:3, 3] - tru.matrix[:3, 3]) < 2e-3
            continue
        rot, trans = pose_error(M, tru.matrix)
        assert math.degrees(rot) < 0.2 and trans < 2e-3, (key, math.degrees(rot), trans)
    live = result_io.read_result(point_run["tmp"] / "live_result.yaml")
    assert not live.transforms["Z"].rotation_calibrated and live.extra["tracker_type"] == "point"
    assert point_run["node_rc"] == 0


def test_offline_replay_of_the_point_recording_equals_the_live_node(point_run):
    tmp = point_run["tmp"]
    live, off = read_samples_file(tmp / "live_samples.jsonl"), read_samples_file(tmp / "offline_samples.jsonl")
    assert len(live) == len(off) == _CONFIGS
    for name in ("A", "B", "C", "stamps"):
        np.testing.assert_array_equal(getattr(live, name), getattr(off, name))
    a, b = result_io.read_result(tmp / "live_result.yaml"), result_io.read_result(tmp / "offline_result.yaml")
    for key in "XYZ":
        np.testing.assert_array_equal(a.transforms[key].matrix, b.transforms[key].matrix)


def test_pose_publisher_on_a_point_trackers_topic_is_refused_in_one_line(tmp_path, client):
    from geometry_msgs.msg import PoseStamped

    ns = "t_point_type"
    node = ros_helpers.start_node(tmp_path, {"tracker_type": "point"}, ros_helpers.node_env(), name="node",
                                  namespace=ns)
    pub = client.node.create_publisher(PoseStamped, "/tracker/marker_pose", 10)
    try:
        client.wait_for_service(_svc(ns, "calibrate"), proc=node)
        node.wait_for_line("but tracker_type is point", timeout=30)
    finally:
        client.node.destroy_publisher(pub)
        node.stop()
    (line,) = [ln for ln in node.log().splitlines() if "but tracker_type is point" in ln]
    assert "topic /tracker/marker_pose (B) has type geometry_msgs/msg/PoseStamped" in line
    assert "expected geometry_msgs/msg/PointStamped" in line and "set tracker_type: pose" in line
