"""issue 8 offline: the same simulated recording as three PoseStamped topics, as tf trees
(MCAP and .db3), and with A as TransformStamped and B as PoseWithCovarianceStamped gives
the same samples (1e-12) and X, Y, Z (1e-9) through `axbycz_offline`; `--info` lists the
tree; a frame that never appears is one line naming the frames seen."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.data.params import write_params_file
from axbycz_calib.data.store import read_samples_file
from axbycz_calib.io import result as result_mod
from axbycz_calib.io.bag_writer import BagWriter
from axbycz_calib.io.cdr import POSE_WITH_COVARIANCE_STAMPED, TRANSFORM_STAMPED, typestore
from axbycz_calib.sim.recording import write_bag
from axbycz_calib.sim.settings import StreamSettings
from axbycz_calib.sim.streams import generate, merge_order

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_offline import error_line, run_cli

SETTINGS = StreamSettings(configurations=12, seed=8, time_offset=0.004, stamp_jitter=0.001, dropout=0.05)
TF_ALL = {"sensor_robot_source": "tf", "marker_robot_source": "tf", "tracker_source": "tf"}


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("tfin")
    write_bag(d / "topic.mcap", SETTINGS)
    write_bag(d / "tf.mcap", SETTINGS, tf=True)
    write_bag(d / "tf_db3", SETTINGS, tf=True, storage="sqlite3")
    write_params_file(d / "tf.yaml", TF_ALL)
    _write_other_types(d / "types.mcap")
    return d


def _write_other_types(path: Path) -> None:
    """The topic recording with A as TransformStamped and B as PoseWithCovarianceStamped."""
    store = typestore()
    T = store.types
    _, streams, _ = generate(SETTINGS)
    start = int(round(SETTINGS.start_time * 1e9))
    log, sid, idx = merge_order(streams)
    kinds = {"A": TRANSFORM_STAMPED, "B": POSE_WITH_COVARIANCE_STAMPED, "C": "geometry_msgs/msg/PoseStamped"}
    with BagWriter(path, "mcap") as w:
        for ln, si, ix in zip(log.tolist(), sid.tolist(), idx.tolist()):
            key = "ABC"[si]
            s = streams[key]
            sec, nsec = divmod(int(s.stamp_ns[ix]) + start, 1_000_000_000)
            header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                              frame_id=SETTINGS.frame_id(key))
            p, q = s.position[ix], s.quaternion[ix]
            quat = T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
            if key == "A":
                msg = T[TRANSFORM_STAMPED](header=header, child_frame_id="sensor_hand", transform=T[
                    "geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
                                                   rotation=quat))
            else:
                pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                                   orientation=quat)
                if key == "B":
                    msg = T[POSE_WITH_COVARIANCE_STAMPED](header=header, pose=T[
                        "geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.eye(6).ravel() * 1e-6))
                else:
                    msg = T[kinds[key]](header=header, pose=pose)
            w.connection(SETTINGS.topics[key], kinds[key])
            w.add_message(SETTINGS.topics[key], kinds[key], ln + start, msg)


def _replay(bags, name, *extra):
    out = bags / f"{name}_result.yaml"
    smp = bags / f"{name}_samples.jsonl"
    rc, stdout, stderr = run_cli(bags / name, "--samples", smp, "-o", out, "-q", *extra)
    assert rc == 0, stderr
    return read_samples_file(smp), result_mod.read_result(out), stdout


@pytest.fixture(scope="module")
def reference(bags):
    return _replay(bags, "topic.mcap")


@pytest.mark.parametrize("name", ["tf.mcap", "tf_db3", "types.mcap"])
def test_same_samples_and_result_as_pose_topics(bags, reference, name):
    smp0, res0, _ = reference
    extra = ("--params", bags / "tf.yaml") if name.startswith("tf") else ()
    smp, res, _ = _replay(bags, name, *extra)
    assert len(smp.A) == len(smp0.A) >= 10
    np.testing.assert_array_equal(smp.stamps, smp0.stamps)
    for k in "ABC":
        assert np.abs(getattr(smp, k) - getattr(smp0, k)).max() < 1e-12, k
    for k in "XYZ":
        assert np.abs(res.transforms[k].matrix - res0.transforms[k].matrix).max() < 1e-9, k


def test_tf_only_for_the_tracker_and_a_pinned_type(bags, reference):
    """Mixed sources: B from tf, A and C from their topics (of the tf bag there are none:
    here the types bag's A is pinned TransformStamped, which it is)."""
    smp0, _, _ = reference
    smp, _, _ = _replay(bags, "types.mcap", "--set", "sensor_robot_msg_type=TransformStamped")
    for k in "ABC":
        assert np.abs(getattr(smp, k) - getattr(smp0, k)).max() < 1e-12, k
    rc, _, stderr = run_cli(bags / "types.mcap", "--set", "tracker_msg_type=PoseStamped", "-q")
    assert rc == 2
    assert error_line(stderr).endswith(
        "topic /tracker/marker_pose (tracker_pose_topic) has type geometry_msgs/msg/PoseWithCovarianceStamped, "
        "expected geometry_msgs/msg/PoseStamped (B msg_type)")


def test_info_lists_topics_and_the_tree(bags):
    rc, out, stderr = run_cli("--info", bags / "tf.mcap")
    assert rc == 0, stderr
    lines = out.splitlines()
    assert any(ln.strip().startswith("/tf ") and "tf2_msgs/msg/TFMessage" in ln for ln in lines)
    edges = {ln.split("(")[0].strip(): ln for ln in lines if ln.startswith("  ") and "->" in ln}
    assert "static" in edges["sensor_base -> sensor_base_link"]
    assert "static" in edges["marker_link6 -> marker_flange"]
    joint = edges["sensor_link5 -> sensor_link6"]
    assert "dynamic" in joint and "250.0 Hz" in joint
    assert "dynamic" in edges["tracker -> marker_tracked"]
    assert len(edges) == 2 * 8 + 1


def test_unknown_frame_is_one_line_with_the_frames_seen(bags):
    rc, _, stderr = run_cli(bags / "tf.mcap", "--params", bags / "tf.yaml", "--set", "sensor_robot_tf_child=tool0",
                            "-q")
    assert rc == 2
    line = error_line(stderr)
    assert ("stream A sensor robot (source tf): no transform from 'sensor_base' to 'tool0' in /tf: 'tool0' never "
            "appeared; frames seen: marker_base, marker_base_link, marker_flange") in line


def test_tf_bag_as_pose_topics_says_how(bags):
    rc, _, stderr = run_cli(bags / "tf.mcap", "--set", "tracker_pose_topic=/tf", "-q")
    assert rc == 2
    assert "set <stream>_source: tf" in error_line(stderr)


def test_the_simulated_joints_compose_to_the_puma_kinematics():
    """sim.tf_tree: joint i = F_{i-1} Rz(q_i); the six compose to puma560_fk, and the flange
    link closes the chain (F_6)."""
    from axbycz_calib.sim.puma import PUMA560_QLIM, puma560_fk
    from axbycz_calib.sim.tf_tree import _fixed, joint_matrices

    rng = np.random.default_rng(3)
    q = rng.uniform(PUMA560_QLIM[:, 0], PUMA560_QLIM[:, 1], size=(50, 6))
    J = joint_matrices(q)
    T = np.broadcast_to(np.eye(4), (50, 4, 4)).copy()
    for i in range(6):
        T = T @ J[:, i]
    np.testing.assert_allclose(T @ _fixed(6), puma560_fk(q), atol=1e-14)
    # each joint turns about its own z only (what a revolute URDF joint does)
    for i in range(6):
        R = np.linalg.inv(_fixed(i))[:3, :3] @ J[:, i, :3, :3]
        np.testing.assert_allclose(R[:, 2], np.broadcast_to([0.0, 0.0, 1.0], (50, 3)), atol=1e-14)


def test_info_on_a_topic_bag(bags):
    rc, out, stderr = run_cli("--info", bags / "types.mcap")
    assert rc == 0, stderr
    assert "/sensor_robot/flange_pose  geometry_msgs/msg/TransformStamped" in out
    assert "/tracker/marker_pose       geometry_msgs/msg/PoseWithCovarianceStamped" in out
    assert "tf tree: no /tf or /tf_static transforms in the bag" in out
