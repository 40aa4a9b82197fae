"""The geometry_msgs/msg/PoseStamped CDR codec (and PointStamped's, a point tracker's): one
parser (to a message twin or straight to a `msgs.PoseInput`) and one encoder (one message,
or n messages as a numpy array), shared by the live node (raw subscriptions), the bag
reader, the bag writer and the simulator.

Layout (CDR, alignment counted from the end of the 4-byte encapsulation header): int32 sec,
uint32 nanosec, uint32 len, len bytes of frame_id including its NUL, padding to 8, then 7
float64 (position x y z, orientation x y z w). Anything else (another layout, a bad string)
decodes to None, and the caller takes the slow, general path (rosbags or rclpy).
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from axbycz_calib.data.msgs import POINT_STAMPED, PoseInput, Transform

__all__ = [
    "POSE_STAMPED",
    "TF_MESSAGE",
    "TF_MESSAGE_TYPES",
    "PoseStamped",
    "typestore",
    "standard_rihs01",
    "decode_pose_stamped",
    "pose_input_from_cdr",
    "encode_pose_stamped",
    "encode_pose_stamped_array",
    "same_input",
    "same_pose",
    "TRANSFORM_STAMPED",
    "POSE_WITH_COVARIANCE_STAMPED",
    "POSE_TYPES",
    "POSE_INPUT_FROM_CDR",
    "POINT_STAMPED",
    "pose_input_from_point_cdr",
    "encode_point_stamped",
    "encode_point_stamped_array",
    "pose_input_from_transform_cdr",
    "pose_input_from_pwcs_cdr",
    "tf_transforms_from_cdr",
    "encode_tf_message",
    "encode_tf_message_array",
]

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
#: The type of /tf and /tf_static (written as the result's /tf_static, read for y_parent_frame).
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
#: The types read as /tf and /tf_static: ROS 1's tf/tfMessage (a .bag, or one converted
#: from it) has the very fields of tf2_msgs/TFMessage.
TF_MESSAGE_TYPES = (TF_MESSAGE, "tf/msg/tfMessage")


@functools.lru_cache(maxsize=1)
def typestore() -> Any:
    """The ROS 2 Jazzy typestore (built once: it takes ~0.1 s)."""
    return get_typestore(Stores.ROS2_JAZZY)


#: The RIHS01 hashes of the standard (ROS 2 Jazzy) definitions of the types the struct codecs
#: decode: what ``typestore().hash_rihs01`` gives (test/io/test_typestore.py checks it), without
#: building that store, so that a replay of a bag with its own type definitions never does.
_STANDARD_RIHS01 = {
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "geometry_msgs/msg/TransformStamped": "RIHS01_0a241f87d04668d94099cbb5ba11691d5ad32c2f29682e4eb5653424bd275206",
    "geometry_msgs/msg/PoseWithCovarianceStamped":
        "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    "geometry_msgs/msg/PointStamped": "RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}


def standard_rihs01(typ: str) -> str:
    """The RIHS01 hash of the standard (ROS 2 Jazzy) definition of `typ` (KeyError: no such type)."""
    known = _STANDARD_RIHS01.get(typ)
    return known if known is not None else str(typestore().hash_rihs01(typ))


class _Obj:
    __slots__ = ()

    def __repr__(self) -> str:
        slots: tuple[str, ...] = self.__slots__
        inner = ", ".join(f"{k}={getattr(self, k)!r}" for k in slots)
        return f"{type(self).__name__}({inner})"


class Time(_Obj):
    __slots__ = ("sec", "nanosec")

    def __init__(self, sec: int, nanosec: int) -> None:
        self.sec, self.nanosec = sec, nanosec


class Header(_Obj):
    __slots__ = ("stamp", "frame_id")

    def __init__(self, stamp: Time, frame_id: str) -> None:
        self.stamp, self.frame_id = stamp, frame_id


class Point(_Obj):
    __slots__ = ("x", "y", "z")

    def __init__(self, x: float, y: float, z: float) -> None:
        self.x, self.y, self.z = x, y, z


class Quaternion(_Obj):
    __slots__ = ("x", "y", "z", "w")

    def __init__(self, x: float, y: float, z: float, w: float) -> None:
        self.x, self.y, self.z, self.w = x, y, z, w


class Pose(_Obj):
    __slots__ = ("position", "orientation")

    def __init__(self, position: Point, orientation: Quaternion) -> None:
        self.position, self.orientation = position, orientation


class PoseStamped(_Obj):
    """Attribute twin of geometry_msgs/msg/PoseStamped (what decode_pose_stamped returns)."""

    __slots__ = ("header", "pose")

    def __init__(self, header: Header, pose: Pose) -> None:
        self.header, self.pose = header, pose


_HEAD_LE, _HEAD_BE = struct.Struct("<iII"), struct.Struct(">iII")
_BODY_LE, _BODY_BE = struct.Struct("<7d"), struct.Struct(">7d")
_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation header: CDR, little-endian
_NS = 1_000_000_000
_new_tuple = tuple.__new__


def _parse(raw: bytes | memoryview) -> tuple[int, int, str, tuple[float, ...]] | None:
    """(sec, nanosec, frame_id, (px, py, pz, qx, qy, qz, qw)) of a plain CDR PoseStamped."""
    if len(raw) < 16 or raw[0] != 0 or raw[1] > 1:
        return None
    head, body = (_HEAD_LE, _BODY_LE) if raw[1] else (_HEAD_BE, _BODY_BE)
    sec, nanosec, n = head.unpack_from(raw, 4)
    end = 16 + n
    if n == 0 or end > len(raw) or raw[end - 1] != 0:
        return None
    pos = 12 + n
    pos += (-pos) % 8
    if not (4 + pos + 56 <= len(raw) <= 4 + pos + 56 + 3):  # rosbags' size rule: padding only
        return None
    try:
        frame_id = bytes(raw[16 : end - 1]).decode()
    except UnicodeDecodeError:
        return None
    return sec, nanosec, frame_id, body.unpack_from(raw, 4 + pos)


def decode_pose_stamped(raw: bytes | memoryview) -> PoseStamped | None:
    """Decode a CDR PoseStamped, or None when the bytes are not the plain layout."""
    v = _parse(raw)
    if v is None:
        return None
    sec, nanosec, frame_id, (px, py, pz, qx, qy, qz, qw) = v
    return PoseStamped(
        Header(Time(sec, nanosec), frame_id),
        Pose(Point(px, py, pz), Quaternion(qx, qy, qz, qw)),
    )


def pose_input_from_cdr(raw: bytes | memoryview) -> PoseInput | None:
    """`msgs.PoseInput` straight from CDR bytes (None when not the plain layout).

    The replay's and the live node's per-message hot path: it skips building a message
    object only to read it back. It computes exactly what `msgs.pose_input_from_msg`
    computes from the decoded message (the reader checks that on the first message of
    every topic and falls back to the message path if it ever differs), so live and
    offline see the same PoseInput. ``tuple.__new__`` builds the same PoseInput without
    the named tuple's Python-level ``__new__``: that saving pays for the shared `_parse`.
    """
    v = _parse(raw)
    if v is None:
        return None
    sec, nanosec, frame_id, (px, py, pz, qx, qy, qz, qw) = v
    return _new_tuple(PoseInput, (sec + nanosec * 1e-9, frame_id, (px, py, pz), (qx, qy, qz, qw)))


def _frame_id_field(frame_id: str) -> tuple[bytes, int]:
    """The frame_id string as CDR stores it (UTF-8 + NUL) and the padding that follows it."""
    name = frame_id.encode() + b"\x00"
    return name, (-(12 + len(name))) % 8


def encode_pose_stamped(
    sec: int, nanosec: int, frame_id: str, position: Sequence[float], quaternion: Sequence[float]
) -> bytes:
    """CDR little-endian bytes of a PoseStamped (what rosbags' serialize_cdr produces)."""
    name, pad = _frame_id_field(frame_id)
    return b"".join(
        (
            _CDR_LE,
            _HEAD_LE.pack(sec, nanosec, len(name)),
            name,
            b"\x00" * pad,
            _BODY_LE.pack(*position, *quaternion),
        )
    )


def _stamped_rows(stamp_ns: np.ndarray, frame_id: str, body: int) -> tuple[np.ndarray, int]:
    """n messages of a Header (one frame_id) + `body` bytes: the (n, size) uint8 rows with
    the encapsulation and the headers filled in, and the offset of the body."""
    name, pad = _frame_id_field(frame_id)
    n = int(stamp_ns.shape[0])
    off = 16 + len(name) + pad
    buf = np.zeros((n, off + body), dtype=np.uint8)
    buf[:, :4] = np.frombuffer(_CDR_LE, np.uint8)
    sec, nsec = np.divmod(np.asarray(stamp_ns, dtype=np.int64), _NS)
    buf[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    buf[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    buf[:, 12:16] = np.frombuffer(struct.pack("<I", len(name)), np.uint8)
    buf[:, 16 : 16 + len(name)] = np.frombuffer(name, np.uint8)
    return buf, off


def encode_pose_stamped_array(
    stamp_ns: np.ndarray, frame_id: str, position: np.ndarray, quaternion: np.ndarray
) -> np.ndarray:
    """`encode_pose_stamped` of n messages sharing one frame_id, vectorized: (n, size) uint8,
    row i the bytes of message i (stamps in ns, positions (n, 3), quaternions (n, 4))."""
    buf, off = _stamped_rows(stamp_ns, frame_id, 56)
    vals = np.ascontiguousarray(np.concatenate([position, quaternion], axis=1), dtype="<f8")
    buf[:, off:] = vals.view(np.uint8).reshape(-1, 56)
    return buf


def encode_point_stamped_array(stamp_ns: np.ndarray, frame_id: str, position: np.ndarray) -> np.ndarray:
    """`encode_point_stamped` of n messages sharing one frame_id, vectorized: (n, size) uint8."""
    buf, off = _stamped_rows(stamp_ns, frame_id, 24)
    buf[:, off:] = np.ascontiguousarray(position, dtype="<f8").view(np.uint8).reshape(-1, 24)
    return buf


def same_input(a: Any, b: Any) -> bool:
    """Exact equality of two PoseInputs (NaN equals NaN)."""
    x = (a[0], *a[2], *a[3])
    y = (b[0], *b[2], *b[3])
    return a[1] == b[1] and all(u == v or (u != u and v != v) for u, v in zip(x, y))


def same_pose(a: Any, b: Any) -> bool:
    """Field-by-field equality of two PoseStamped-like objects (NaN equals NaN)."""

    def eq(x: float, y: float) -> bool:
        return x == y or (x != x and y != y)

    p, q = a.pose, b.pose
    return (
        a.header.stamp.sec == b.header.stamp.sec
        and a.header.stamp.nanosec == b.header.stamp.nanosec
        and a.header.frame_id == b.header.frame_id
        and all(eq(getattr(p.position, k), getattr(q.position, k)) for k in "xyz")
        and all(eq(getattr(p.orientation, k), getattr(q.orientation, k)) for k in "xyzw")
    )


# --- TransformStamped, PoseWithCovarianceStamped, TFMessage --------------------------------
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
POSE_WITH_COVARIANCE_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
#: The pose topic types a stream accepts (the `<stream>_msg_type` names are their last part).
POSE_TYPES = (POSE_STAMPED, TRANSFORM_STAMPED, POSE_WITH_COVARIANCE_STAMPED)
_U32_LE, _U32_BE = struct.Struct("<I"), struct.Struct(">I")
_TIME_LE, _TIME_BE = struct.Struct("<iI"), struct.Struct(">iI")


def _string(raw: bytes | memoryview, pos: int, u32: struct.Struct) -> tuple[str, int] | None:
    """(text, position after it) of the CDR string at `pos` (4-aligned, from the body start)."""
    pos += (-pos) % 4
    if 4 + pos + 4 > len(raw):
        return None
    (n,) = u32.unpack_from(raw, 4 + pos)
    end = 4 + pos + 4 + n
    if n == 0 or end > len(raw) or raw[end - 1] != 0:
        return None
    try:
        return bytes(raw[4 + pos + 4 : end - 1]).decode(), pos + 4 + n
    except UnicodeDecodeError:
        return None


def _stamped_body(raw: bytes | memoryview, child: bool, tail: int) -> tuple[int, int, str, tuple[float, ...]] | None:
    """(sec, nanosec, frame_id, 7 floats) of a Header [+ child_frame_id string] + 7 float64
    [+ `tail` more bytes] message; None unless exactly that layout."""
    if len(raw) < 16 or raw[0] != 0 or raw[1] > 1:
        return None
    le = bool(raw[1])
    u32, tm, body = (_U32_LE, _TIME_LE, _BODY_LE) if le else (_U32_BE, _TIME_BE, _BODY_BE)
    sec, nanosec = tm.unpack_from(raw, 4)
    s = _string(raw, 8, u32)
    if s is None:
        return None
    frame_id, pos = s
    if child:
        s = _string(raw, pos, u32)
        if s is None:
            return None
        pos = s[1]
    pos += (-pos) % 8
    if not (4 + pos + 56 + tail <= len(raw) <= 4 + pos + 56 + tail + 3):
        return None
    return sec, nanosec, frame_id, body.unpack_from(raw, 4 + pos)


def pose_input_from_transform_cdr(raw: bytes | memoryview) -> PoseInput | None:
    """`msgs.PoseInput` of a CDR geometry_msgs/TransformStamped (translation, rotation;
    header.frame_id the parent), None when not the plain layout."""
    v = _stamped_body(raw, True, 0)
    if v is None:
        return None
    sec, nanosec, frame_id, (px, py, pz, qx, qy, qz, qw) = v
    return _new_tuple(PoseInput, (sec + nanosec * 1e-9, frame_id, (px, py, pz), (qx, qy, qz, qw)))


def pose_input_from_pwcs_cdr(raw: bytes | memoryview) -> PoseInput | None:
    """`msgs.PoseInput` of a CDR geometry_msgs/PoseWithCovarianceStamped (the pose; the
    covariance is not used), None when not the plain layout."""
    v = _stamped_body(raw, False, 36 * 8)
    if v is None:
        return None
    sec, nanosec, frame_id, (px, py, pz, qx, qy, qz, qw) = v
    return _new_tuple(PoseInput, (sec + nanosec * 1e-9, frame_id, (px, py, pz), (qx, qy, qz, qw)))


_POINT_LE, _POINT_BE = struct.Struct("<3d"), struct.Struct(">3d")


def pose_input_from_point_cdr(raw: bytes | memoryview) -> PoseInput | None:
    """`msgs.PoseInput` of a CDR geometry_msgs/PointStamped (a point tracker: Header + 3
    float64): the point as the position, the identity rotation; None when not the plain
    layout."""
    if len(raw) < 16 or raw[0] != 0 or raw[1] > 1:
        return None
    le = bool(raw[1])
    u32, tm, body = (_U32_LE, _TIME_LE, _POINT_LE) if le else (_U32_BE, _TIME_BE, _POINT_BE)
    sec, nanosec = tm.unpack_from(raw, 4)
    s = _string(raw, 8, u32)
    if s is None:
        return None
    frame_id, pos = s
    pos += (-pos) % 8
    if not (4 + pos + 24 <= len(raw) <= 4 + pos + 24 + 3):
        return None
    px, py, pz = body.unpack_from(raw, 4 + pos)
    return _new_tuple(PoseInput, (sec + nanosec * 1e-9, frame_id, (px, py, pz), (0.0, 0.0, 0.0, 1.0)))


def encode_point_stamped(sec: int, nanosec: int, frame_id: str, point: Sequence[float]) -> bytes:
    """CDR little-endian bytes of a PointStamped (what rosbags' serialize_cdr produces)."""
    name, pad = _frame_id_field(frame_id)
    return b"".join((_CDR_LE, _HEAD_LE.pack(sec, nanosec, len(name)), name, b"\x00" * pad, _POINT_LE.pack(*point)))


#: Per pose type: its CDR -> PoseInput fast path (and PointStamped's, a point tracker's).
POSE_INPUT_FROM_CDR = {
    POSE_STAMPED: pose_input_from_cdr,
    TRANSFORM_STAMPED: pose_input_from_transform_cdr,
    POSE_WITH_COVARIANCE_STAMPED: pose_input_from_pwcs_cdr,
    POINT_STAMPED: pose_input_from_point_cdr,
}


def tf_transforms_from_cdr(raw: bytes | memoryview) -> list[Transform] | None:
    """The transforms of a CDR tf2_msgs/TFMessage as `tf_streams.Transform` tuples
    (stamp s, parent, child, x, y, z, qx, qy, qz, qw), or None when not the plain layout.
    The stamp is sec + nanosec * 1e-9, the expression of every PoseInput. (~1.2 us a
    transform; a per-layout struct cache measured slower, in this Python.)"""
    if len(raw) < 8 or raw[0] != 0 or raw[1] > 1:
        return None
    le = bool(raw[1])
    u32, tm, body = (_U32_LE, _TIME_LE, _BODY_LE) if le else (_U32_BE, _TIME_BE, _BODY_BE)
    (count,) = u32.unpack_from(raw, 4)
    out = []
    pos = 4  # body offset
    size = len(raw)
    data = bytes(raw)
    # The two strings of each transform are read inline, not through `_string`: its two
    # calls per transform made this loop 41 % slower (1.18 -> 1.66 us a transform).
    for _ in range(count):
        pos += (-pos) % 4
        if 4 + pos + 12 > size:
            return None
        sec, nanosec = tm.unpack_from(data, 4 + pos)
        (n,) = u32.unpack_from(data, 4 + pos + 8)
        a = 4 + pos + 12
        end = a + n
        if n == 0 or end > size or data[end - 1] != 0:
            return None
        parent = data[a : end - 1]
        pos = pos + 12 + n
        pos += (-pos) % 4
        if 4 + pos + 4 > size:
            return None
        (m,) = u32.unpack_from(data, 4 + pos)
        a = 4 + pos + 4
        end = a + m
        if m == 0 or end > size or data[end - 1] != 0:
            return None
        child = data[a : end - 1]
        pos = pos + 4 + m
        pos += (-pos) % 8
        if 4 + pos + 56 > size:
            return None
        try:
            out.append((sec + nanosec * 1e-9, parent.decode(), child.decode(), *body.unpack_from(data, 4 + pos)))
        except UnicodeDecodeError:
            return None
        pos += 56
    if not (4 + pos <= size <= 4 + pos + 3):
        return None
    return out


def encode_tf_message(transforms: Sequence[tuple[int, int, str, str, Sequence[float]]]) -> bytes:
    """CDR little-endian bytes of a TFMessage of (sec, nanosec, parent, child, 7 floats)
    transforms (what rosbags' serialize_cdr produces)."""
    parts = [_CDR_LE, struct.pack("<I", len(transforms))]
    pos = 4
    for sec, nanosec, parent, child, vals in transforms:
        pad = (-pos) % 4
        p = parent.encode() + b"\x00"
        c = child.encode() + b"\x00"
        parts.append(b"\x00" * pad + struct.pack("<iII", sec, nanosec, len(p)) + p)
        pos += pad + 12 + len(p)
        pad = (-pos) % 4
        parts.append(b"\x00" * pad + struct.pack("<I", len(c)) + c)
        pos += pad + 4 + len(c)
        pad = (-pos) % 8
        parts.append(b"\x00" * pad + _BODY_LE.pack(*vals))
        pos += pad + 56
    return b"".join(parts)


def _tf_layout(edges: Sequence[tuple[str, str]]) -> tuple[bytes, list[int], list[int]]:
    """Template bytes of a TFMessage over these (parent, child) edges (zero stamps and values)
    and, per transform, the byte offsets of its stamp and of its 7 float64."""
    zero = (0.0,) * 7
    raw = encode_tf_message([(0, 0, p, c, zero) for p, c in edges])
    stamps, bodies = [], []
    pos = 4
    for p, c in edges:
        pos += (-pos) % 4
        stamps.append(4 + pos)
        pos += 12 + len(p.encode()) + 1
        pos += (-pos) % 4
        pos += 4 + len(c.encode()) + 1
        pos += (-pos) % 8
        bodies.append(4 + pos)
        pos += 56
    return raw, stamps, bodies


def encode_tf_message_array(stamp_ns: np.ndarray, edges: Sequence[tuple[str, str]], values: np.ndarray) -> np.ndarray:
    """`encode_tf_message` of n messages over the same edges, all transforms of message i
    stamped ``stamp_ns[i]``, vectorized: (n, size) uint8; ``values`` (n, len(edges), 7)."""
    raw, stamps, bodies = _tf_layout(edges)
    n = int(stamp_ns.shape[0])
    buf = np.empty((n, len(raw)), dtype=np.uint8)
    buf[:] = np.frombuffer(raw, np.uint8)
    sec, nsec = np.divmod(np.asarray(stamp_ns, dtype=np.int64), _NS)
    secb = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    nsecb = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    vals = np.ascontiguousarray(values, dtype="<f8")
    for k, (st, bo) in enumerate(zip(stamps, bodies)):
        buf[:, st : st + 4] = secb
        buf[:, st + 4 : st + 8] = nsecb
        buf[:, bo : bo + 56] = vals[:, k].view(np.uint8).reshape(n, 56)
    return buf
