"""`PoseInput`, the pipeline's message-independent pose, and its conversion from PoseStamped.

`pose_input_from_msg` uses attribute access only (header.stamp.sec/nanosec,
header.frame_id, pose.position.x/y/z, pose.orientation.x/y/z/w), so the same code takes
an rclpy ``geometry_msgs.msg.PoseStamped`` in the live node and a rosbags-deserialized
one in the offline replay: identical messages give identical PoseInputs, bit for bit.
Plain tuples of floats, not numpy arrays: this runs once per message and numpy's
per-call overhead would dominate.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

__all__ = ["PoseInput", "pose_input_from_msg", "stamp_to_sec", "pose_input_from_transform_msg",
           "pose_input_from_pwcs_msg", "pose_input_from_point_msg", "POINT_STAMPED",
           "POSE_INPUT_FROM_MSG", "tf_transforms_from_msg", "Transform"]


#: (stamp s, parent, child, x, y, z, qx, qy, qz, qw): one transform of a TFMessage.
Transform = tuple[float, str, str, float, float, float, float, float, float, float]


class PoseInput(NamedTuple):
    """One timestamped pose T_parent_child.

    stamp: measurement time in s (header.stamp); frame_id: the parent frame
    (header.frame_id); position: (x, y, z) in m; quaternion: (x, y, z, w).
    Sequences of floats (tuples from `pose_input_from_msg`; arrays are accepted too).
    """

    stamp: float
    frame_id: str
    position: Sequence[float]
    quaternion: Sequence[float]

    @property
    def quaternion_xyzw(self) -> Sequence[float]:
        """Alias of `quaternion`, naming its order."""
        return self.quaternion


def stamp_to_sec(stamp: Any) -> float:
    """builtin_interfaces/Time (sec, nanosec) -> float seconds."""
    sec: float = stamp.sec + stamp.nanosec * 1e-9
    return sec


def _pose_input(header: Any, p: Any, o: Any) -> PoseInput:
    """PoseInput of a header, a position-like p (x, y, z) and a quaternion o (x, y, z, w)."""
    st = header.stamp
    return PoseInput(
        st.sec + st.nanosec * 1e-9,
        header.frame_id,
        (float(p.x), float(p.y), float(p.z)),
        (float(o.x), float(o.y), float(o.z), float(o.w)),
    )


def pose_input_from_msg(msg: Any) -> PoseInput:
    """PoseInput of a PoseStamped-like object (rclpy or rosbags message)."""
    return _pose_input(msg.header, msg.pose.position, msg.pose.orientation)


# --- the other pose types and TFMessage -----------------------------------------------------
def pose_input_from_transform_msg(msg: Any) -> PoseInput:
    """PoseInput of a TransformStamped-like object (header.frame_id the parent)."""
    return _pose_input(msg.header, msg.transform.translation, msg.transform.rotation)


def pose_input_from_pwcs_msg(msg: Any) -> PoseInput:
    """PoseInput of a PoseWithCovarianceStamped-like object (the pose; covariance unused)."""
    return _pose_input(msg.header, msg.pose.pose.position, msg.pose.pose.orientation)


def pose_input_from_point_msg(msg: Any) -> PoseInput:
    """PoseInput of a PointStamped-like object (a point tracker): the point as the position,
    the identity rotation (which a point tracker does not measure and the solve ignores)."""
    return _pose_input(msg.header, msg.point, _IDENTITY)


class _Identity:
    x = y = z = 0.0
    w = 1.0


_IDENTITY = _Identity()

#: The point type of a point tracker (`tracker_type: point`).
POINT_STAMPED = "geometry_msgs/msg/PointStamped"

#: Per pose type (full ROS name): its message -> PoseInput conversion.
POSE_INPUT_FROM_MSG = {
    "geometry_msgs/msg/PoseStamped": pose_input_from_msg,
    "geometry_msgs/msg/TransformStamped": pose_input_from_transform_msg,
    "geometry_msgs/msg/PoseWithCovarianceStamped": pose_input_from_pwcs_msg,
    POINT_STAMPED: pose_input_from_point_msg,
}


def tf_transforms_from_msg(msg: Any) -> list[Transform]:
    """The transforms of a TFMessage-like object as `Transform` tuples."""
    out: list[Transform] = []
    for t in msg.transforms:
        st = t.header.stamp
        tr = t.transform.translation
        q = t.transform.rotation
        out.append((st.sec + st.nanosec * 1e-9, t.header.frame_id, t.child_frame_id,
                    float(tr.x), float(tr.y), float(tr.z), float(q.x), float(q.y), float(q.z), float(q.w)))
    return out
