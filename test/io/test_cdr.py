"""io.cdr against rclpy's own serializer: rclpy reads what every encoder writes (same length
as its own bytes; the padding bytes rclpy leaves uninitialized, so they are not compared),
every decoder reads rclpy's bytes back to the values it was given (frame ids of every
padding length, extreme stamps, non-ASCII names, -0.0, NaN), and what is not the plain
layout decodes to None."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from axbycz_calib.io import cdr

pytestmark = pytest.mark.ros  # rclpy's serializer is the reference (imports inside the tests)

# frame ids of every length mod 8 (the CDR padding before the float64s), one non-ASCII
FRAMES = ["a", "ab", "abc", "abcd", "tracker", "world_01", "sensor_base", "caméra_ü", "x" * 61]
STAMPS = [(0, 0), (1_700_000_000, 999_999_999), (-5, 1), (2**31 - 1, 123)]
VALS = (0.1, -2.5, 1e300, 0.0, -0.0, 0.6, 0.8)


def _pose_stamped(sec, nanosec, frame, v):
    from geometry_msgs.msg import PoseStamped

    m = PoseStamped()
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = sec, nanosec, frame
    p, o = m.pose.position, m.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = v
    return m


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("stamp", STAMPS)
def test_pose_stamped_bytes_are_rclpys(frame, stamp):
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message, serialize_message

    raw = serialize_message(_pose_stamped(*stamp, frame, VALS))
    ours = cdr.encode_pose_stamped(*stamp, frame, VALS[:3], VALS[3:])
    assert len(ours) == len(raw)
    assert cdr.same_pose(deserialize_message(ours, PoseStamped), _pose_stamped(*stamp, frame, VALS))
    got = cdr.pose_input_from_cdr(raw)
    assert got is not None and got.frame_id == frame
    assert got.stamp == stamp[0] + stamp[1] * 1e-9
    assert struct.pack("<7d", *got.position, *got.quaternion) == struct.pack("<7d", *VALS)  # -0.0 too
    msg = cdr.decode_pose_stamped(raw)
    assert msg is not None and cdr.same_pose(msg, _pose_stamped(*stamp, frame, VALS))


def test_the_array_encoder_gives_the_single_encoders_bytes():
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message

    rng = np.random.default_rng(0)
    n = 50
    ns = rng.integers(0, 2**62 // 2**31, n) * 1000 + rng.integers(0, 1000, n)
    pos, quat = rng.normal(size=(n, 3)), rng.normal(size=(n, 4))
    rows = cdr.encode_pose_stamped_array(ns, "marker_base", pos, quat)
    for i in range(n):
        sec, nsec = divmod(int(ns[i]), 1_000_000_000)
        want = _pose_stamped(sec, nsec, "marker_base", (*pos[i], *quat[i]))
        assert rows[i].tobytes() == cdr.encode_pose_stamped(sec, nsec, "marker_base", pos[i], quat[i])
        assert cdr.same_pose(deserialize_message(rows[i].tobytes(), PoseStamped), want)


def test_nan_survives_and_bad_layouts_decode_to_none():
    from rclpy.serialization import serialize_message

    raw = serialize_message(_pose_stamped(3, 4, "f", (math.nan, 0, 0, 0, 0, 0, 1.0)))
    got = cdr.pose_input_from_cdr(raw)
    assert got is not None and math.isnan(got.position[0])
    assert cdr.pose_input_from_cdr(raw[:-8]) is None  # truncated
    assert cdr.pose_input_from_cdr(raw + b"\x00" * 8) is None  # more than padding after it
    assert cdr.pose_input_from_cdr(b"\x00\x02" + raw[2:]) is None  # not CDR
    empty = serialize_message(_pose_stamped(3, 4, "", VALS))
    got = cdr.pose_input_from_cdr(empty)
    assert got is not None and got.frame_id == ""  # an empty frame id is a NUL alone


def test_transform_and_covariance_types_read_rclpys_bytes():
    from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
    from rclpy.serialization import serialize_message

    for frame in FRAMES:
        t = TransformStamped()
        t.header.stamp.sec, t.header.stamp.nanosec, t.header.frame_id = 7, 8, frame
        t.child_frame_id = frame + "_child"
        tr, q = t.transform.translation, t.transform.rotation
        tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w = VALS
        got = cdr.pose_input_from_transform_cdr(serialize_message(t))
        assert got is not None and got.frame_id == frame and (*got.position, *got.quaternion) == VALS
        w = PoseWithCovarianceStamped()
        w.header.stamp.sec, w.header.frame_id = 9, frame
        p, o = w.pose.pose.position, w.pose.pose.orientation
        p.x, p.y, p.z, o.x, o.y, o.z, o.w = VALS
        w.pose.covariance = [float(k) for k in range(36)]
        got = cdr.pose_input_from_pwcs_cdr(serialize_message(w))
        assert got is not None and got.stamp == 9.0 and (*got.position, *got.quaternion) == VALS


def test_tf_message_round_trip():
    from geometry_msgs.msg import TransformStamped
    from rclpy.serialization import deserialize_message, serialize_message
    from tf2_msgs.msg import TFMessage

    edges = [("world", "a"), ("a", "bcd"), ("bcd", "tool0_ü"), ("x" * 13, "y")]
    rows = []
    msg = TFMessage()
    for k, (parent, child) in enumerate(edges):
        vals = tuple(float(v) for v in np.random.default_rng(k).normal(size=7))
        t = TransformStamped()
        t.header.stamp.sec, t.header.stamp.nanosec, t.header.frame_id = 100 + k, 5 * k, parent
        t.child_frame_id = child
        tr, q = t.transform.translation, t.transform.rotation
        tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w = vals
        msg.transforms.append(t)
        rows.append((100 + k, 5 * k, parent, child, vals))
    raw = serialize_message(msg)
    ours = cdr.encode_tf_message(rows)
    assert len(ours) == len(raw) and deserialize_message(ours, TFMessage) == msg
    got = cdr.tf_transforms_from_cdr(raw)
    assert got == [(s + ns * 1e-9, p, c, *v) for s, ns, p, c, v in rows]
    stamp_ns = np.array([7_000_000_011])
    values = np.array([[r[4] for r in rows]])
    arr = cdr.encode_tf_message_array(stamp_ns, edges, values)
    for t in msg.transforms:
        t.header.stamp.sec, t.header.stamp.nanosec = 7, 11
    assert deserialize_message(arr[0].tobytes(), TFMessage) == msg
