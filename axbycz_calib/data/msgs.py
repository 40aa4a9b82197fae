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

__all__ = ["PoseInput", "pose_input_from_msg", "stamp_to_sec"]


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
    return stamp.sec + stamp.nanosec * 1e-9


def pose_input_from_msg(msg: Any) -> PoseInput:
    """PoseInput of a PoseStamped-like object (rclpy or rosbags message)."""
    h = msg.header
    st = h.stamp
    p = msg.pose.position
    o = msg.pose.orientation
    return PoseInput(
        st.sec + st.nanosec * 1e-9,
        h.frame_id,
        (float(p.x), float(p.y), float(p.z)),
        (float(o.x), float(o.y), float(o.z), float(o.w)),
    )
