"""Our records as ROS messages: a result's X, Y, Z as the PoseWithCovarianceStamped of the
node's result topics and the TransformStamped of ``/tf_static``, and a `ParamSpec` as the
ParameterDescriptor the node declares it with; tf2_msgs' TFMessage where it is importable,
and a raw /tf message's transforms (`tf_transforms_of_raw`).

ROS PoseWithCovariance orders its 6x6 covariance [x, y, z, rx, ry, rz]; a result's block is
[r, t] (both perturbations in the parent frame: R -> Exp(phi) R, t -> t + rho), so the
message's covariance is the block with its two halves swapped (`ros_covariance`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.serialization import deserialize_message

from axbycz_calib.data.msgs import Transform, tf_transforms_from_msg
from axbycz_calib.data.params import ParamSpec
from axbycz_calib.io.cdr import tf_transforms_from_cdr
from axbycz_calib.io.result import ResultRecord, TransformRecord

__all__ = [
    "ROS_COV_ORDER",
    "TF_ORDER",
    "ros_covariance",
    "pose_with_covariance",
    "transform_stamped",
    "result_transforms",
    "parameter_descriptor",
    "tf_message_type",
    "tf_transforms_of_raw",
]

#: Index of the result block's row/column for each row/column of the ROS covariance.
ROS_COV_ORDER = (3, 4, 5, 0, 1, 2)
#: The order of the three transforms in the node's /tf_static message.
TF_ORDER = ("Y", "X", "Z")


def ros_covariance(cov: np.ndarray) -> list[float]:
    """The 36 row-major values of a PoseWithCovariance from a result's (6, 6) [r, t] block."""
    cov = np.asarray(cov, dtype=float)
    return [float(cov[i, j]) for i in ROS_COV_ORDER for j in ROS_COV_ORDER]


def pose_with_covariance(tr: TransformRecord, stamp: Time) -> PoseWithCovarianceStamped:
    """T_parent_child as a pose in the parent frame, with its covariance when it has one
    (else the message's zeros)."""
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = tr.parent
    p, q = tr.pose_pq()
    pos, o = msg.pose.pose.position, msg.pose.pose.orientation
    pos.x, pos.y, pos.z = (float(v) for v in p)
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    if tr.covariance is not None:
        msg.pose.covariance = ros_covariance(tr.covariance)
    return msg


def transform_stamped(tr: TransformRecord, stamp: Time) -> TransformStamped:
    """T_parent_child as a tf transform parent -> child."""
    t = TransformStamped()
    t.header.stamp = stamp
    t.header.frame_id = tr.parent
    t.child_frame_id = tr.child
    p, q = tr.pose_pq()
    tt, r = t.transform.translation, t.transform.rotation
    tt.x, tt.y, tt.z = (float(v) for v in p)
    r.x, r.y, r.z, r.w = (float(v) for v in q)
    return t


def result_transforms(record: ResultRecord, stamp: Time, keys: Sequence[str] = TF_ORDER) -> list[TransformStamped]:
    """Y, X, Z of a result as tf transforms (the node's /tf_static message)."""
    return [transform_stamped(record.transforms[k], stamp) for k in keys]


_PARAMETER_TYPES = {
    str: ParameterType.PARAMETER_STRING,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    bool: ParameterType.PARAMETER_BOOL,
}


def parameter_descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """Type, description, range, choices (as text) and read-only flag of one parameter."""
    d = ParameterDescriptor(name=spec.name, type=_PARAMETER_TYPES[spec.type], description=spec.description,
                            read_only=not spec.dynamic)
    constraints = []
    if spec.choices:
        constraints.append("one of " + ", ".join(spec.choices))
    if spec.range is not None and spec.type is float:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.range[0]),
                                                     to_value=float(spec.range[1]), step=0.0)]
    elif spec.range is not None and spec.type is int:
        d.integer_range = [IntegerRange(from_value=int(spec.range[0]), to_value=int(spec.range[1]), step=1)]
    if not spec.dynamic:
        constraints.append("read only while the node runs (set it in the params file)")
    d.additional_constraints = "; ".join(constraints)
    return d


def tf_message_type() -> tuple[Any, str | None]:
    """tf2_msgs/msg/TFMessage, or (None, reason) when the package is not importable."""
    try:
        from tf2_msgs.msg import TFMessage

        TFMessage.__class__.__import_type_support__()
        return TFMessage, None
    except Exception as exc:  # ImportError, or the overlay's C library not on LD_LIBRARY_PATH
        return None, f"{type(exc).__name__}: {exc}"


def tf_transforms_of_raw(raw: bytes, tf_type: Any) -> list[Transform] | None:
    """The transforms of a raw /tf message (`io.cdr`'s decoder, the message path as
    fallback), or None when its bytes do not decode."""
    transforms = tf_transforms_from_cdr(raw)
    if transforms is not None:
        return transforms
    try:
        return tf_transforms_from_msg(deserialize_message(raw, tf_type))
    except Exception:
        return None
