"""``axbycz_publish`` over real DDS: a stored calibration restored at boot.

Covered: a missing, unreadable or wrong-schema result (or an unknown name) is one line and
exit 2; a named calibration in $ROS_HOME/axbycz_calib is latched on /tf_static (only the
unknowns ``publish`` names) and on the three result topics, for a subscriber joining later;
a frame that already has another parent is refused; and the real ``ros2 launch
publish.launch.py`` -- the time from starting it to a late-joining subscriber holding the
transforms is printed (not asserted) -- stopped by Ctrl-C to the process group, exit 0.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.core.lie import exp_so3, make_pose, pose_error
from axbycz_calib.data.store import Samples, write_samples_file
from axbycz_calib.io import named
from axbycz_calib.io import result as result_io
from axbycz_calib.sim.paper import paper_samples

sys.path.insert(0, str(Path(__file__).resolve().parent))
import deploy_helpers
import ros_helpers

pytestmark = pytest.mark.ros

X = make_pose(exp_so3(np.array([0.1, 0.2, 0.3])), np.array([0.01, 0.02, 0.15]))
Y = make_pose(exp_so3(np.array([0.0, 0.0, 2.5])), np.array([1.4, -0.3, 0.05]))
Z = make_pose(exp_so3(np.array([-0.2, 0.1, 0.0])), np.array([0.0, 0.0, 0.12]))


@pytest.fixture(scope="module")
def client():
    with ros_helpers.RosClient("axbycz_publish_client") as c:
        yield c


def _run_publish(args: list[str], env: dict, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "axbycz_calib.ros.publish", "--ros-args", *args],
                          capture_output=True, text=True, env=env, timeout=timeout)


def test_bad_result_is_one_line_and_exit_2(tmp_path, ros_env):
    ros_env["ROS_HOME"] = str(tmp_path / "home")
    garbage = tmp_path / "garbage.yaml"
    garbage.write_text("transforms: [1, 2\n")
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("schema: something/else\n")
    named.store_named("kept", result_io.from_transforms(X, Y, Z), ros_env)
    cases = [
        (str(tmp_path / "nothere.yaml"), f"result '{tmp_path / 'nothere.yaml'}': no file {tmp_path / 'nothere.yaml'}"),
        ("cell_b", f"result 'cell_b': no file {tmp_path / 'home' / 'axbycz_calib' / 'cell_b.yaml'} "
                   "(stored calibrations: kept)"),
        (str(garbage), f"{garbage}"),
        (str(wrong), f"{wrong}: not a result file (schema is 'something/else'"),
    ]
    for result, needle in cases:
        r = _run_publish(["-p", f"result:={result}"], ros_env)
        err = r.stderr.strip()
        assert r.returncode == 2, (result, r.returncode, err)
        assert len(err.splitlines()) == 1 and err.startswith(f"axbycz_publish: error: {needle}"), err
    r = _run_publish(["-p", "result:=kept", "-p", "publish:=XW"], ros_env)
    assert r.returncode == 2 and "parameter 'publish' must name each of X, Y, Z" in r.stderr, r.stderr


def _latched_tf(client: ros_helpers.RosClient, wanted: set, timeout: float = 20.0) -> dict:
    """child frame -> TransformStamped from /tf_static, subscribing now, until `wanted` are in."""
    from tf2_msgs.msg import TFMessage

    got: dict = {}
    end = time.monotonic() + timeout
    sub = client.node.create_subscription(TFMessage, "/tf_static",
                                          lambda m: got.update({t.child_frame_id: t for t in m.transforms}),
                                          ros_helpers.latched_qos(10))
    try:
        while not wanted <= set(got) and time.monotonic() < end:
            client.executor.spin_once(timeout_sec=0.02)
    finally:
        client.node.destroy_subscription(sub)
    return got


def test_named_calibration_latched_for_a_late_joiner(tmp_path, client, ros_env):
    from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
    from tf2_msgs.msg import TFMessage

    ros_env["ROS_HOME"] = str(tmp_path / "home")
    frames = {"sensor_base_frame": "pb_sensor_base", "marker_base_frame": "pb_marker_base",
              "sensor_hand_frame": "pb_hand", "eye_frame": "pb_eye", "marker_flange_frame": "pb_flange",
              "tool_frame": "pb_tool"}
    named.store_named("cell_a", result_io.from_transforms(X, Y, Z, frames), ros_env)
    node = ros_helpers.Proc([sys.executable, "-m", "axbycz_calib.ros.publish", "--ros-args", "-r", "__ns:=/pb",
                   "-p", "result:=cell_a", "-p", "publish:=XZ", "-p", "tool_frame:=pb_marker"],
                  tmp_path / "publish.log", ros_env)
    try:
        node.wait_for_line("published on /tf_static", 60)
        got = _latched_tf(client, {"pb_eye", "pb_marker"})
        poses = client.latched(PoseWithCovarianceStamped, "/pb/axbycz_publish/robot_robot", 10)
        for child, T in (("pb_eye", X), ("pb_marker", Z)):
            t = got[child]
            np.testing.assert_allclose(ros_helpers.matrix_of(t.transform.translation, t.transform.rotation), T,
                    atol=1e-12)
        assert got["pb_eye"].header.frame_id == "pb_hand" and got["pb_marker"].header.frame_id == "pb_flange"
        assert "pb_marker_base" not in got  # Y kept out of tf (publish:=XZ)
        assert poses and poses[0].header.frame_id == "pb_sensor_base"
        np.testing.assert_allclose(ros_helpers.matrix_of(poses[0].pose.pose.position,
                poses[0].pose.pose.orientation), Y,
                                   atol=1e-12)

        # Another publisher already gives the marker base a parent: a second publish refuses.
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = "pb_world", "pb_marker_base"
        t.transform.rotation.w = 1.0
        pub = client.node.create_publisher(TFMessage, "/tf_static", ros_helpers.latched_qos())
        pub.publish(TFMessage(transforms=[t]))
        client.spin(0.5)
        node2 = ros_helpers.Proc([sys.executable, "-m", "axbycz_calib.ros.publish", "--ros-args", "-r", "__ns:=/pb2",
                        "-p", "result:=cell_a", "-p", "tf_check_time:=6.0"], tmp_path / "publish2.log", ros_env)
        try:
            node2.wait_for_line("NOT published on /tf_static", 60)
            assert "frame 'pb_marker_base' already has parent 'pb_world' on /tf_static" in node2.log()
            rc2 = node2.stop()
        finally:
            node2.stop()
            client.node.destroy_publisher(pub)
        assert rc2 == 0
        rc = node.stop()
    finally:
        node.stop()
    assert rc == 0 and "Traceback" not in node.log(), node.tail(20)


_LATE_PROCESS = """
import sys, time
t0 = time.monotonic()
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage
rclpy.init()
node = rclpy.create_node("axbycz_late_tf_listener")
t1 = time.monotonic()
got = []
qos = QoSProfile(depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
node.create_subscription(TFMessage, "/tf_static",
                         lambda m: got.extend(t.child_frame_id for t in m.transforms), qos)
while sys.argv[1] not in got and time.monotonic() - t1 < 30:
    rclpy.spin_once(node, timeout_sec=0.01)
t2 = time.monotonic()
print(("received" if sys.argv[1] in got else "NOT received")
      + f" {t2 - t1:.2f} s after subscribing ({t1 - t0:.2f} s to start rclpy)")
"""


def test_ros2_launch_publish_late_joiner(tmp_path, tmp_path_factory, client):
    env = dict(os.environ, PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env = deploy_helpers.with_install(deploy_helpers.ros2_env(env, tmp_path),
            deploy_helpers.colcon_build(tmp_path_factory))
    env["ROS_HOME"] = str(tmp_path / "home")
    frames = {"sensor_base_frame": "pl_sensor_base", "marker_base_frame": "pl_marker_base",
              "sensor_hand_frame": "pl_hand", "eye_frame": "pl_eye", "marker_flange_frame": "pl_flange",
              "tool_frame": "pl_tool"}
    named.store_named("boot", result_io.from_transforms(X, Y, Z, frames), env)
    log_path = tmp_path / "launch.log"
    t0 = time.monotonic()
    with deploy_helpers.Group([deploy_helpers.ros2(env), "launch", "axbycz_calib", "publish.launch.py",
            "result:=boot", "namespace:=pl"],
                 log_path, env, tmp_path) as launch:
        launch.wait_for("published on /tf_static")
        t_published = time.monotonic()
        got = _latched_tf(client, {"pl_eye", "pl_marker_base", "pl_tool"})
        t_received = time.monotonic()
        assert {"pl_eye", "pl_marker_base", "pl_tool"} <= set(got), sorted(got)
        t = got["pl_marker_base"]
        np.testing.assert_allclose(ros_helpers.matrix_of(t.transform.translation, t.transform.rotation), Y, atol=1e-12)
        # And a tf listener started as a process of its own, later (DDS discovery included).
        t_proc = time.monotonic()
        r = subprocess.run([sys.executable, "-c", _LATE_PROCESS, "pl_marker_base"], capture_output=True, text=True,
                           env=env, timeout=60)
        t_proc_end = time.monotonic()
        assert r.returncode == 0 and r.stdout.startswith("received"), r.stdout + r.stderr
        print(f"ros2 launch publish.launch.py: published {t_published - t0:.2f} s after the start; "
              f"a late-joining subscription (running process) had X, Y, Z {t_received - t0:.2f} s after the start "
              f"({t_received - t_published:.2f} s after joining); a new late-joining process: {r.stdout.strip()} "
              f"({t_proc_end - t_proc:.2f} s from its start to its exit)")
        launch.ctrl_c()
        rc = launch.wait(30)
    log = launch.log
    assert rc == 0, log()[-3000:]
    assert "process has finished cleanly" in log() and "Traceback" not in log(), log()[-3000:]


# --------------------------------------------------------------------------- the calibration node's side

def test_node_stores_named_calibration_with_y_parent_from_tf(tmp_path, client, ros_env):
    """calibration_name + y_parent_frame on the live node: world -> sensor_base heard on
    /tf_static, each result stored atomically under the name (previous one kept), carrying
    T_world_marker_base = T_world_sensor_base * Y, with its .xacro and .urdf."""
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    ros_env["ROS_HOME"] = str(tmp_path / "home")
    d = paper_samples(np.random.default_rng(8), 40, "low")
    write_samples_file(tmp_path / "s.jsonl", Samples(d.A, d.B, d.C, np.arange(40, dtype=float)))
    ns = "t_named"
    W = make_pose(exp_so3(np.array([0.0, 0.0, 0.4])), np.array([0.5, 1.5, 0.75]))
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = "nw_world", "nw_sensor_base"
    p, q = result_io.TransformRecord("Y", "", "", W).pose_pq()
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = (float(v) for v in p)
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = (float(v) for v in q)
    pub = client.node.create_publisher(TFMessage, "/tf_static", ros_helpers.latched_qos())
    pub.publish(TFMessage(transforms=[t]))
    params = {"samples_file": str(tmp_path / "s.jsonl"), "resume": True, "output_file": str(tmp_path / "r.yaml"),
              "calibration_name": "cell_n", "y_parent_frame": "nw_world", "sensor_base_frame": "nw_sensor_base",
              "marker_base_frame": "nw_marker_base", "sensor_hand_frame": "nw_hand", "eye_frame": "nw_eye",
              "marker_flange_frame": "nw_flange", "tool_frame": "nw_tool"}
    node = ros_helpers.start_node(tmp_path, params, ros_env, namespace=ns)
    try:
        calibrate = f"/{ns}/axbycz_calibration/calibrate"
        client.wait_for_service(calibrate, proc=node)
        end = time.monotonic() + 30
        ok1, msg1 = False, ""
        while time.monotonic() < end:  # until the node has heard world -> sensor_base
            ok1, msg1 = client.call(calibrate)
            if "composed with nw_world -> nw_sensor_base from tf" in msg1:
                break
            client.spin(0.5)
        assert ok1 and "composed with nw_world -> nw_sensor_base from tf" in msg1, msg1
        ok2, msg2 = client.call(calibrate)
        assert ok2, msg2
        rc = node.stop()
    finally:
        node.stop()
        client.node.destroy_publisher(pub)
    assert rc == 0
    store = tmp_path / "home" / "axbycz_calib"
    assert "stored as calibration 'cell_n'" in msg2
    assert sorted(p.name for p in store.iterdir()) == ["cell_n.prev.yaml", "cell_n.urdf", "cell_n.xacro",
                                                       "cell_n.yaml"]
    rec = result_io.read_result(store / "cell_n.yaml")
    assert result_io.read_result(store / "cell_n.prev.yaml").transforms["Y"].matrix.shape == (4, 4)
    yp = rec.transforms[result_io.Y_PARENT]
    assert (yp.parent, yp.child) == ("nw_world", "nw_marker_base")
    np.testing.assert_allclose(yp.matrix, W @ rec.transforms["Y"].matrix, atol=1e-9)
    rot, trans = (float(v) for v in pose_error(yp.matrix, W @ d.Y))
    assert rot < np.radians(0.05) and trans < 1e-3  # against the ground truth
    assert (tmp_path / "r.xacro").exists() and (tmp_path / "r.urdf").exists()


def test_ros2_cli_on_the_installed_package(tmp_path, tmp_path_factory):
    """`ros2 launch calibrate.launch.py` with its arguments, then `ros2 param get`,
    `ros2 service call` and `ros2 run ... axbycz_publish` against the colcon install."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env = deploy_helpers.with_install(deploy_helpers.ros2_env(env, tmp_path),
            deploy_helpers.colcon_build(tmp_path_factory))
    env["ROS_HOME"] = str(tmp_path / "home")
    ros2 = deploy_helpers.ros2(env)
    pfile = tmp_path / "p.yaml"
    pfile.write_text(f"axbycz_calibration:\n  ros__parameters:\n    calibration_name: cli_cell\n"
                     f"    samples_file: {tmp_path / 's.jsonl'}\n")
    log_path = tmp_path / "launch.log"
    with deploy_helpers.Group([ros2, "launch", "axbycz_calib", "calibrate.launch.py", f"params_file:={pfile}",
            "namespace:=cli",
                  "use_sim_time:=true"], log_path, env, tmp_path) as launch:
        launch.wait_for("ready:")

        def cli(*args: str) -> str:
            r = subprocess.run([ros2, *args], capture_output=True, text=True, env=env, timeout=60)
            return r.stdout + r.stderr

        node = "/cli/axbycz_calibration"
        assert cli("param", "get", "--no-daemon", "--timeout", "5", node, "use_sim_time").strip() == \
            "Boolean value is: True"
        assert cli("param", "get", "--no-daemon", "--timeout", "5", node, "calibration_name").strip() == \
            "String value is: cli_cell"
        answer = cli("service", "call", f"{node}/calibrate", "std_srvs/srv/Trigger")
        assert "success=False" in answer and "too few samples" in answer, answer
        r = subprocess.run([ros2, "run", "axbycz_calib", "axbycz_publish", "--ros-args", "-p", "result:=cli_cell"],
                           capture_output=True, text=True, env=env, timeout=60)
        assert r.returncode == 2, r.stderr
        missing = tmp_path / "home" / "axbycz_calib" / "cli_cell.yaml"
        assert r.stderr.strip() == (f"axbycz_publish: error: result 'cli_cell': no file {missing} "
                                    "(stored calibrations: none)")
        launch.ctrl_c()
        rc = launch.wait(30)
    assert rc == 0 and "process has finished cleanly" in log_path.read_text(), log_path.read_text()[-3000:]
