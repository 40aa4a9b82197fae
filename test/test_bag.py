"""The bag reader and writer (io.bag, io.bag_writer, io.cdr) on real files: bags written
by rosbags (MCAP and sqlite3) and by a second, independent writer (mcap + mcap_ros2.writer)
read back to the same messages; every bad input gives its one-line error; a damaged file
replays up to the damage with a warning; the /tf_static file is readable by an
independent reader."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import exp_so3, make_pose, pq_from_pose
from axbycz_calib.data.msgs import pose_input_from_msg
from axbycz_calib.io.bag import POSE_STAMPED, BagError, PoseBagReader
from axbycz_calib.io.bag_writer import BagWriter, write_tf_static
from axbycz_calib.io.cdr import decode_pose_stamped, encode_pose_stamped, pose_input_from_cdr
from axbycz_calib.io.result import TransformRecord

TOPICS = {"A": "/sensor_robot/flange_pose", "B": "/tracker/marker_pose", "C": "/marker_robot/flange_pose"}
FRAMES = {"A": "sensor_base", "B": "tracker", "C": "marker_base"}
T0 = 1_700_000_000_000_000_000

# geometry_msgs/msg/PoseStamped as `ros2 bag record` stores it (concatenated .msg text),
# typed here by hand so the second writer shares nothing with rosbags.
POSE_STAMPED_MSGDEF = """std_msgs/Header header
geometry_msgs/Pose pose
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
"""


def _typestore():
    return get_typestore(Stores.ROS2_JAZZY)


def make_messages(n_per_robot=300, seed=0):
    """Interleaved messages of the three topics: (key, stamp_ns, log_ns, frame, p, q)."""
    rng = np.random.default_rng(seed)
    out = []
    for key, rate, n in (("A", 250.0, n_per_robot), ("C", 250.0, n_per_robot), ("B", 60.0, n_per_robot // 4)):
        t = T0 + (np.arange(n) * 1e9 / rate).astype(np.int64) + int(rng.integers(0, 1000))
        p = rng.normal(size=(n, 3))
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        for i in range(n):
            stamp = int(t[i])
            out.append((key, stamp, stamp + 1000 + int(rng.integers(0, 5_000_000)), FRAMES[key], p[i], q[i]))
    out.sort(key=lambda m: m[2])
    return out


def write_rosbags(path, messages, storage="mcap"):
    """rosbags' own Writer and serializer (not io.cdr's encoder)."""
    ts = _typestore()
    T = ts.types
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {}
        for key, stamp, log, frame, p, q in messages:
            topic = TOPICS[key]
            if topic not in conns:
                conns[topic] = w.add_connection(topic, POSE_STAMPED, typestore=ts)
            msg = T[POSE_STAMPED](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=frame
                ),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                ),
            )
            w.write(conns[topic], log, ts.serialize_cdr(msg, POSE_STAMPED))
    return Path(path)


def write_mcap_ros2(path, messages):
    """The independent writer: mcap + mcap_ros2.writer, messages as plain dicts."""
    from mcap_ros2.writer import Writer as McapRos2Writer

    with open(path, "wb") as f:
        w = McapRos2Writer(f)
        schema = w.register_msgdef(POSE_STAMPED, POSE_STAMPED_MSGDEF)
        for key, stamp, log, frame, p, q in messages:
            w.write_message(
                TOPICS[key],
                schema,
                {
                    "header": {"stamp": {"sec": stamp // 10**9, "nanosec": stamp % 10**9}, "frame_id": frame},
                    "pose": {
                        "position": {"x": p[0], "y": p[1], "z": p[2]},
                        "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
                    },
                },
                log_time=log,
                publish_time=log,
            )
        w.finish()
    return Path(path)


def read_all(paths, topics=TOPICS, **kw):
    warnings = []
    with PoseBagReader([paths] if isinstance(paths, (str, Path)) else paths, topics,
                       warn=warnings.append, **kw) as r:
        rows = []
        for key, m, log in r:
            h, pp, oo = m.header, m.pose.position, m.pose.orientation
            rows.append((key, h.stamp.sec, h.stamp.nanosec, h.frame_id, pp.x, pp.y, pp.z,
                         oo.x, oo.y, oo.z, oo.w, log))
        r.check_complete()
    return rows, warnings


def expected_rows(messages):
    return [(k, s // 10**9, s % 10**9, f, *map(float, p), *map(float, q), log) for k, s, log, f, p, q in messages]


@pytest.fixture(scope="module")
def messages():
    return make_messages()


@pytest.fixture(scope="module")
def bags(tmp_path_factory, messages):
    d = tmp_path_factory.mktemp("bags")
    return {
        "rosbags_mcap": write_rosbags(d / "rb_mcap", messages, "mcap"),
        "rosbags_db3": write_rosbags(d / "rb_db3", messages, "sqlite3"),
        "mcap_ros2": write_mcap_ros2(d / "independent.mcap", messages),
    }


# --- codec -------------------------------------------------------------------------------

@pytest.mark.parametrize("frame", ["", "a", "base", "abcdefg", "x" * 13, "tracker_optical_frame", "üñï"])
def test_codec_matches_rosbags_bit_for_bit(frame):
    ts = _typestore()
    rng = np.random.default_rng(len(frame))
    p = rng.normal(size=3)
    q = np.array([-0.0, np.nan, np.inf, 1.0])
    raw = encode_pose_stamped(-5, 999_999_999, frame, p, q)
    ref = ts.deserialize_cdr(raw, POSE_STAMPED)
    assert bytes(ts.serialize_cdr(ref, POSE_STAMPED, little_endian=True)) == raw
    for data in (raw, bytes(ts.serialize_cdr(ref, POSE_STAMPED, little_endian=False))):
        m = decode_pose_stamped(data)
        assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (-5, 999_999_999, frame)
        got = struct.pack("<7d", m.pose.position.x, m.pose.position.y, m.pose.position.z, m.pose.orientation.x,
                          m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w)
        assert got == struct.pack("<7d", *p, *q)  # bit-identical, NaN and -0.0 included


@pytest.mark.parametrize("frame", ["", "base", "x" * 13])
def test_pose_input_fast_path_equals_msgs_conversion(frame):
    ts = _typestore()
    rng = np.random.default_rng(3)
    for _ in range(200):
        sec, nsec = int(rng.integers(0, 2**31)), int(rng.integers(0, 10**9))
        raw = encode_pose_stamped(sec, nsec, frame, rng.normal(size=3), rng.normal(size=4))
        assert pose_input_from_cdr(raw) == pose_input_from_msg(ts.deserialize_cdr(raw, POSE_STAMPED))


def test_codec_refuses_what_is_not_plain_pose_stamped():
    raw = encode_pose_stamped(1, 2, "base", [1, 2, 3], [0, 0, 0, 1])
    assert decode_pose_stamped(raw[:-8]) is None  # short
    assert decode_pose_stamped(raw + b"\x00" * 8) is None  # longer than padding allows
    assert decode_pose_stamped(b"\x00\x02" + raw[2:]) is None  # unknown encapsulation


# --- same messages, three writers ----------------------------------------------------------

def test_three_writers_read_back_to_the_same_messages(bags, messages):
    want = expected_rows(messages)
    for name, path in bags.items():
        rows, warnings = read_all(path)
        assert warnings == [], name
        assert rows == want, name
        slow, _ = read_all(path, fast_decode=False)  # rosbags' own deserializer
        assert slow == want, name
        with PoseBagReader([path], TOPICS, poses=True) as r:
            poses = [(k, p.stamp, p.frame_id, *p.position, *p.quaternion, t) for k, p, t in r]
        assert poses == [(k, s + ns * 1e-9, f, *rest) for k, s, ns, f, *rest in want], name


def test_expected_count_and_counts(bags, messages):
    with PoseBagReader([bags["rosbags_db3"]], TOPICS) as r:
        assert r.expected_count == len(messages)
        n = sum(1 for _ in r)
        assert n == len(messages)
        assert r.counts == {k: sum(1 for m in messages if m[0] == k) for k in "ABC"}


def test_time_window_is_relative_to_the_first_message(bags, messages):
    first = messages[0][2]
    rows, _ = read_all(bags["rosbags_mcap"], start=0.2, end=0.6)
    want = [r for r in expected_rows(messages) if first + 0.2e9 <= r[-1] < first + 0.6e9]
    assert len(want) > 100
    assert rows == want


def test_several_bags_are_merged_by_log_time(tmp_path, messages):
    robots = [m for m in messages if m[0] != "B"]
    tracker = [m for m in messages if m[0] == "B"]
    a = write_rosbags(tmp_path / "robots", robots)
    b = write_mcap_ros2(tmp_path / "tracker.mcap", tracker)
    rows, warnings = read_all([a, b])
    assert rows == expected_rows(messages)
    assert warnings == []


def test_folder_without_metadata_is_read_with_a_warning(tmp_path, bags, messages):
    d = tmp_path / "unclosed"
    d.mkdir()
    src = next(bags["rosbags_mcap"].glob("*.mcap"))
    (d / src.name).write_bytes(src.read_bytes())
    rows, warnings = read_all(d)
    assert rows == expected_rows(messages)
    assert len(warnings) == 1 and "no metadata.yaml" in warnings[0] and str(d) in warnings[0]


# --- bad input -----------------------------------------------------------------------------

def _bag_error(paths, topics=TOPICS, **kw):
    with pytest.raises(BagError) as info:
        read_all(paths, topics, **kw)
    text = str(info.value)
    assert "\n" not in text
    return text


def test_missing_topic_lists_what_the_bag_has(bags):
    topics = dict(TOPICS, B="/camera/pose")
    text = _bag_error(bags["rosbags_mcap"], topics, labels={"B": "tracker_pose_topic"})
    assert "no topic /camera/pose (tracker_pose_topic)" in text
    for t in TOPICS.values():
        assert f"{t} [{POSE_STAMPED}" in text
    assert str(bags["rosbags_mcap"]) in text


def test_wrong_type_is_named(tmp_path, messages):
    path = tmp_path / "wrongtype"
    with BagWriter(path) as w:
        for key, stamp, log, frame, p, q in messages[:50]:
            if key != "B":
                w.add(TOPICS[key], stamp, frame, p, q, log)
        T = _typestore().types
        w.add_message(TOPICS["B"], "geometry_msgs/msg/Point", T0, T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0))
    text = _bag_error(path)
    assert f"topic {TOPICS['B']} has type geometry_msgs/msg/Point, expected {POSE_STAMPED}" in text


def test_empty_bag_says_so(tmp_path):
    path = tmp_path / "empty"
    with BagWriter(path) as w:
        for t in TOPICS.values():
            w.connection(t)
    assert "the bag is empty (no messages)" in _bag_error(path)


def test_topic_without_messages_says_so(tmp_path, messages):
    path = tmp_path / "noB"
    with BagWriter(path) as w:
        w.connection(TOPICS["B"])
        for key, stamp, log, frame, p, q in messages[:100]:
            if key != "B":
                w.add(TOPICS[key], stamp, frame, p, q, log)
    assert f"topic {TOPICS['B']} has no messages" in _bag_error(path)


def test_not_a_bag(tmp_path):
    assert "no such file or directory" in _bag_error(tmp_path / "missing.mcap")
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    assert "not a rosbag2 bag" in _bag_error(txt)
    (tmp_path / "emptydir").mkdir()
    assert "no metadata.yaml and no .mcap or .db3 file" in _bag_error(tmp_path / "emptydir")
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(os.urandom(1000))
    text = _bag_error(garbage)
    assert str(garbage) in text


def _cut_half(path: Path) -> Path:
    size = path.stat().st_size
    with open(path, "r+b") as f:
        f.truncate(size // 2)
    return path


@pytest.fixture(scope="module")
def big(tmp_path_factory):
    """~3.7 MB: several 1 MB chunks, so that half the file holds whole chunks."""
    d = tmp_path_factory.mktemp("big")
    msgs = make_messages(12000, seed=1)
    return msgs, {"rosbags_mcap": write_rosbags(d / "rb_mcap", msgs),
                  "mcap_ros2": write_mcap_ros2(d / "ind.mcap", msgs)}


@pytest.mark.parametrize("writer", ["rosbags_mcap", "mcap_ros2"])
def test_mcap_cut_at_half_replays_up_to_the_damage(tmp_path, big, writer):
    messages, bags = big
    src = bags[writer]
    files = list(src.glob("*.mcap")) if src.is_dir() else [src]
    cut = tmp_path / files[0].name
    cut.write_bytes(files[0].read_bytes())
    _cut_half(cut)
    rows, warnings = read_all(cut)
    want = expected_rows(messages)
    # The readable part is whole chunks: a time-ordered prefix of the recording, per topic.
    assert 0 < len(rows) < len(want)
    for key in "ABC":
        got_k = [r for r in rows if r[0] == key]
        assert got_k == [r for r in want if r[0] == key][: len(got_k)]
    stop = [w for w in warnings if "stopped at byte" in w]
    assert len(stop) == 1 and str(cut) in stop[0] and f"of {cut.stat().st_size}" in stop[0]
    assert f"replayed the {len(rows)} pose messages" in stop[0]


def test_mcap_cut_before_its_first_chunk_says_nothing_to_replay(tmp_path, bags):
    cut = tmp_path / "tiny.mcap"
    cut.write_bytes(bags["mcap_ros2"].read_bytes()[:200])
    assert "nothing to replay" in _bag_error(cut)


@pytest.fixture(scope="module")
def big_db3(tmp_path_factory, big):
    messages, _ = big
    return messages, write_rosbags(tmp_path_factory.mktemp("bigdb") / "rb_db3", messages, "sqlite3")


def _copy_dir(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    return dst


def test_db3_cut_at_half_replays_up_to_the_damage(tmp_path, big_db3):
    messages, src = big_db3
    dst = _copy_dir(src, tmp_path / "cut_db3")
    db = next(dst.glob("*.db3"))
    _cut_half(db)
    rows, warnings = read_all(dst)
    want = expected_rows(messages)
    # The rows of the surviving pages, in recording order: an ordered subset of the bag
    # (the lost pages are the newest ones, plus whichever old page a B-tree split moved).
    assert len(want) // 3 < len(rows) < len(want)
    position = {r: i for i, r in enumerate(want)}
    idx = [position[r] for r in rows]
    assert idx == sorted(idx)
    assert any("sqlite database damaged" in w for w in warnings)
    done = [w for w in warnings if "damaged sqlite file: replayed the" in w]
    assert len(done) == 1 and str(db) in done[0] and f"replayed the {len(rows)} intact pose messages" in done[0]


def test_db3_damaged_beyond_repair_fails_naming_the_file(tmp_path, bags):
    dst = _copy_dir(bags["rosbags_db3"], tmp_path / "hopeless")
    db = next(dst.glob("*.db3"))
    db.write_bytes(db.read_bytes()[:1000])  # not even the first page
    text = _bag_error(dst)
    assert str(db) in text and "truncated or corrupted sqlite file" in text


def test_corrupted_chunk_is_skipped_with_a_warning(tmp_path, big):
    # mcap_ros2's writer stores chunk CRCs: zeroing bytes mid-file is detected on read.
    messages, bags = big
    data = bytearray(bags["mcap_ros2"].read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = bytes(64)
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    rows, warnings = read_all(bad)
    want = expected_rows(messages)
    # Only the damaged chunk is skipped: the chunks after it are read, and it is said.
    assert 0 < len(rows) < len(messages) and rows[-1] == want[-1] and set(rows) < set(want)
    assert any(str(bad) in w and "damaged at byte" in w and "chunk" in w for w in warnings), warnings
    assert any(f"read {len(rows)} of the {len(want)} pose messages the MCAP summary lists" in w
               for w in warnings), warnings


# --- /tf_static -----------------------------------------------------------------------------

def test_tf_static_is_readable_by_an_independent_reader(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    def read_ros2_messages(name):
        with open(name, "rb") as f:
            return [
                type("M", (), {"channel": c, "schema": s, "log_time_ns": m.log_time, "ros_msg": d})
                for s, c, m, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
            ]

    rng = np.random.default_rng(11)
    recs = [
        TransformRecord(k, parent, child, make_pose(exp_so3(rng.normal(size=3)), rng.normal(size=3)))
        for k, parent, child in (("Y", "sensor_base", "marker_base"), ("X", "sensor_hand", "tracker"),
                                 ("Z", "marker_flange", "marker"))
    ]
    path = write_tf_static(tmp_path / "tf.mcap", recs, T0 + 123)
    assert path.is_file()
    msgs = list(read_ros2_messages(str(path)))
    assert len(msgs) == 1
    m = msgs[0]
    assert m.channel.topic == "/tf_static" and m.schema.name == "tf2_msgs/msg/TFMessage"
    assert m.log_time_ns == T0 + 123
    assert "durability: transient_local" in m.channel.metadata["offered_qos_profiles"]
    assert len(m.ros_msg.transforms) == 3
    for rec, tf in zip(recs, m.ros_msg.transforms):
        assert (tf.header.frame_id, tf.child_frame_id) == (rec.parent, rec.child)
        assert (tf.header.stamp.sec, tf.header.stamp.nanosec) == divmod(T0 + 123, 10**9)
        p, q = pq_from_pose(rec.matrix)
        t, r = tf.transform.translation, tf.transform.rotation
        assert [t.x, t.y, t.z] == p.tolist()
        assert [r.x, r.y, r.z, r.w] == q.tolist()
    # ... and by rosbags, as a bare MCAP file.
    with AnyReader([path]) as r:
        assert {c.topic: c.msgtype for c in r.connections} == {"/tf_static": "tf2_msgs/msg/TFMessage"}
    # Writing again replaces the file.
    write_tf_static(path, recs[:1], T0)
    assert len(list(read_ros2_messages(str(path)))[0].ros_msg.transforms) == 1
    # A folder of that name is refused, never replaced by the file.
    folder = tmp_path / "keep.mcap"
    (folder / "inner").mkdir(parents=True)
    with pytest.raises(InputError, match=r"keep\.mcap: is a folder, expected a file name ending in \.mcap"):
        write_tf_static(folder, recs, T0)
    assert (folder / "inner").is_dir()
