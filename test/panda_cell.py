"""A two-arm cell recorded as a real one publishes it, for the tf-input tests: two Franka
Panda arms through robot_state_publisher (the seven joints of each arm on /tf, stamped
alike, one message per tick; the fixed links on /tf_static, latched) and a tag detector
publishing camera -> tag on /tf. Written by rosbags' own writers: a ROS 1 .bag with
`tf/tfMessage` (frames with a leading '/', as ROS 1 trees had them) or a rosbag2 MCAP with
`tf2_msgs/msg/TFMessage`.

The arms are the Panda of franka_description (panda_arm.urdf.xacro: the joint origins
below, every joint about its own z), the camera on the left hand (X), the tag on the right
hand (Z); B is computed from the truth with noise. The robots go to `configurations`
joint configurations (the ready pose plus uniform(-amplitude, amplitude) per joint), hold
each still for `hold` s and move between them for `move` s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from axbycz_calib.core.lie import exp_so3, invert, make_pose, quat_xyzw_from_matrix

#: (xyz, rpy) of joints 1..7 of panda_arm.urdf.xacro, then the fixed link8 and hand.
PANDA_JOINTS = [
    ((0.0, 0.0, 0.333), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (-np.pi / 2, 0.0, 0.0)),
    ((0.0, -0.316, 0.0), (np.pi / 2, 0.0, 0.0)),
    ((0.0825, 0.0, 0.0), (np.pi / 2, 0.0, 0.0)),
    ((-0.0825, 0.384, 0.0), (-np.pi / 2, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (np.pi / 2, 0.0, 0.0)),
    ((0.088, 0.0, 0.0), (np.pi / 2, 0.0, 0.0)),
]
PANDA_FIXED = [((0.0, 0.0, 0.107), (0.0, 0.0, 0.0)), ((0.0, 0.0, 0.0), (0.0, 0.0, -np.pi / 4))]
READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])

TF1 = "tf/msg/tfMessage"
TF2 = "tf2_msgs/msg/TFMessage"
#: The ROS 1 definition of tf/tfMessage (what rosbag records as its message definition).
TF1_MSG = "geometry_msgs/TransformStamped[] transforms\n"


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    def rot(axis: int, a: float) -> np.ndarray:
        v = np.zeros(3)
        v[axis] = a
        return exp_so3(v)

    return rot(2, y) @ rot(1, p) @ rot(0, r)


def _origin(xyz, rpy) -> np.ndarray:
    return make_pose(_rpy(*rpy), np.array(xyz, dtype=float))


def joint_poses(q: np.ndarray) -> np.ndarray:
    """(n, 7, 4, 4): each joint's transform origin * Rz(q_i) (what robot_state_publisher sends)."""
    n = q.shape[0]
    out = np.empty((n, 7, 4, 4))
    for i, (xyz, rpy) in enumerate(PANDA_JOINTS):  # 7 joints; the sample axis stays vectorized
        rv = np.zeros((n, 3))
        rv[:, 2] = q[:, i]
        out[:, i] = _origin(xyz, rpy) @ make_pose(exp_so3(rv), np.zeros((n, 3)))
    return out


def fixed_poses() -> list[np.ndarray]:
    return [_origin(xyz, rpy) for xyz, rpy in PANDA_FIXED]


def hand_pose(q: np.ndarray) -> np.ndarray:
    """(n, 4, 4) link0 -> hand."""
    J = joint_poses(q)
    T = np.broadcast_to(np.eye(4), (q.shape[0], 4, 4)).copy()
    for i in range(7):
        T = T @ J[:, i]
    for F in fixed_poses():
        T = T @ F
    return T


@dataclass
class Cell:
    """The recording's settings and its truth."""

    configurations: int = 14
    amplitude_deg: float = 25.0
    hold: float = 1.5
    move: float = 0.6
    robot_rate: float = 50.0
    tracker_rate: float = 30.0
    noise_rot_deg: float = 0.05
    noise_trans_mm: float = 0.3
    seed: int = 0
    slash: str = ""  # "/": the ROS 1 style of frame names
    tag_batch: int = 1  # tag poses per /tf message (each with its own stamp)
    #: (time s, (dx, dy, dz m, dyaw deg)): the left hand's fixed link published that far off,
    #: then republished right on /tf_static at that time
    republish: tuple[float, tuple[float, float, float, float]] | None = None
    #: when (s) the fixed links come on /tf_static (0: first; later: after the first /tf, as a
    #: static broadcaster started after the bag recorder gives them; None: never)
    static_at: float | None = 0.0
    X: np.ndarray = field(default_factory=lambda: _origin((0.05, -0.02, 0.06), (0.1, -0.2, 1.4)))
    Y: np.ndarray = field(default_factory=lambda: _origin((1.1, 0.2, 0.0), (0.0, 0.0, np.pi - 0.3)))
    Z: np.ndarray = field(default_factory=lambda: _origin((0.0, 0.03, 0.12), (0.3, 0.1, -0.5)))

    def frame(self, name: str) -> str:
        return self.slash + name

    def params(self) -> dict:
        """The node's parameters for this cell (source tf for the three streams)."""
        return {
            "sensor_robot_source": "tf", "sensor_robot_tf_parent": "left_panda_link0",
            "sensor_robot_tf_child": "left_panda_hand",
            "marker_robot_source": "tf", "marker_robot_tf_parent": "right_panda_link0",
            "marker_robot_tf_child": "right_panda_hand",
            "tracker_source": "tf", "tracker_tf_parent": "camera_mount", "tracker_tf_child": "tag",
            "sensor_base_frame": "left_panda_link0", "sensor_hand_frame": "left_panda_hand",
            "eye_frame": "camera_mount", "marker_base_frame": "right_panda_link0",
            "marker_flange_frame": "right_panda_hand", "tool_frame": "tag_on_flange",
            "samples_file": "", "output_file": "",
        }


def _plan(cell: Cell, qs: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(n, 7) joint values at times t: hold, then a smooth move to the next configuration."""
    period = cell.hold + cell.move
    k = np.minimum((t // period).astype(int), cell.configurations - 1)
    u = np.clip((t - k * period - cell.hold) / cell.move, 0.0, 1.0)
    u = u * u * (3 - 2 * u)
    nxt = np.minimum(k + 1, cell.configurations - 1)
    return qs[k] + u[:, None] * (qs[nxt] - qs[k])


def _tf(ts, sec, nsec, parent, child, T, ros1):
    T_ = ts.types
    p, q = T[:3, 3], quat_xyzw_from_matrix(T[:3, :3])
    hdr = {"stamp": T_["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), "frame_id": parent}
    if ros1:
        hdr["seq"] = 0
    return T_["geometry_msgs/msg/TransformStamped"](
        header=T_["std_msgs/msg/Header"](**hdr), child_frame_id=child,
        transform=T_["geometry_msgs/msg/Transform"](
            translation=T_["geometry_msgs/msg/Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            rotation=T_["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                        w=float(q[3]))))


def messages(cell: Cell, ros1: bool, ts) -> list[tuple[int, str, list]]:
    """(log time ns, topic, transforms) of the whole recording, in log-time order. With
    `republish`, the left hand's fixed link is first published wrong (off by that pose) and
    republished right at that time (B always follows the true arm)."""
    rng = np.random.default_rng(cell.seed)
    start = 1_700_000_000.0
    duration = cell.configurations * (cell.hold + cell.move)
    out: list[tuple[int, str, list]] = []

    def add(t: float, topic: str, items: list[tuple[str, str, np.ndarray]], stamps: list[float] | None = None) -> None:
        ns = int(round((start + t) * 1e9))
        tf = []
        for i, (p, c, T) in enumerate(items):  # each transform stamped t, or its own stamp
            sec, nsec = divmod(ns if stamps is None else int(round((start + stamps[i]) * 1e9)), 1_000_000_000)
            tf.append(_tf(ts, sec, nsec, cell.frame(p), cell.frame(c), T, ros1))
        out.append((ns, topic, tf))

    amp = np.radians(cell.amplitude_deg)
    qs = {arm: READY + rng.uniform(-amp, amp, (cell.configurations, 7)) for arm in ("left", "right")}
    F8, Fh = fixed_poses()
    wrong = None
    if cell.republish is not None:
        t_re, (dx, dy, dz, angle_deg) = cell.republish
        wrong = make_pose(exp_so3(np.array([0.0, 0.0, np.radians(angle_deg)])), np.array([dx, dy, dz]))
    statics = []
    for arm in ("left", "right"):
        hand = Fh @ wrong if arm == "left" and wrong is not None else Fh
        statics += [(f"{arm}_panda_link7", f"{arm}_panda_link8", F8), (f"{arm}_panda_link8", f"{arm}_panda_hand", hand)]
    if cell.static_at is not None:
        add(cell.static_at, "/tf_static", statics)
    tr = np.arange(0.0, duration, 1.0 / cell.robot_rate)
    for arm, lag in (("left", 0.0), ("right", 0.001)):
        J = joint_poses(_plan(cell, qs[arm], tr))
        names = [f"{arm}_panda_link{i}" for i in range(8)]
        for k in range(len(tr)):
            add(tr[k] + lag, "/tf", [(names[i], names[i + 1], J[k, i]) for i in range(7)])
    tb = np.arange(0.5 / cell.tracker_rate, duration, 1.0 / cell.tracker_rate)
    A, C = hand_pose(_plan(cell, qs["left"], tb)), hand_pose(_plan(cell, qs["right"], tb + 0.001))
    B = invert(cell.X) @ invert(A) @ cell.Y @ C @ cell.Z
    n = len(tb)
    B = make_pose(B[:, :3, :3] @ exp_so3(rng.normal(0.0, np.radians(cell.noise_rot_deg), (n, 3))),
                  B[:, :3, 3] + rng.normal(0.0, cell.noise_trans_mm * 1e-3, (n, 3)))
    for k in range(0, n, cell.tag_batch):  # a detector batching its detections: one message each tag_batch
        last = min(n, k + cell.tag_batch)
        add(tb[last - 1], "/tf", [("camera_mount", "tag", B[j]) for j in range(k, last)], list(tb[k:last]))
    if cell.republish is not None:
        add(cell.republish[0], "/tf_static", [("left_panda_link8", "left_panda_hand", Fh)])
    out.sort(key=lambda m: m[0])
    return out


def write_ros1_bag(path: Path, cell: Cell) -> Path:
    """A ROS 1 .bag as rosbag recorded it: /tf and /tf_static of type tf/tfMessage."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg(TF1_MSG, TF1))
    Msg = ts.types[TF1]
    with Writer(path) as w:
        conns = {"/tf": w.add_connection("/tf", TF1, typestore=ts),
                 "/tf_static": w.add_connection("/tf_static", TF1, typestore=ts, latching=1)}
        for ns, topic, items in messages(cell, True, ts):
            w.write(conns[topic], ns, ts.serialize_ros1(Msg(transforms=items), TF1))
    return path


def write_mcap(path: Path, cell: Cell) -> Path:
    """A rosbag2 MCAP bag (rosbags' writer) with /tf and /tf_static as tf2_msgs/msg/TFMessage."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    Msg = ts.types[TF2]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, TF2, typestore=ts) for t in ("/tf", "/tf_static")}
        for ns, topic, items in messages(cell, False, ts):
            w.write(conns[topic], ns, ts.serialize_cdr(Msg(transforms=items), TF2))
    return path
