"""The bag fault corpus, built at test time with real writers (mcap's Writer with its index
and chunk options, rosbags' Writer, Python's sqlite3): valid files rosbags alone reads
only in part (no message indexes, an un-checkpointed WAL) are read completely, damage in
the middle of a file skips only the damaged part and says so with both message counts,
and input faults end in a line naming the input (exit 2), never the robots' motion."""

from __future__ import annotations

import hashlib
import re
import shutil
import sqlite3
import struct
import sys
from pathlib import Path

import pytest
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from axbycz_calib.io.bag import PoseBagReader
from axbycz_calib.io.bag_files import BagError
from axbycz_calib.io.cdr import encode_pose_stamped

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_bag
from test_bag import POSE_STAMPED, POSE_STAMPED_MSGDEF, TOPICS, expected_rows, make_messages, read_all

CHUNK = 16 * 1024


def write_mcap(path: Path, messages, *, msgdef: str = POSE_STAMPED_MSGDEF, profile: str = "ros2",
               **writer_options) -> Path:
    """mcap's own Writer (`writer_options` over chunks of CHUNK bytes, uncompressed, fully
    indexed), CDR bytes by io.cdr (checked against rosbags in test_bag)."""
    options = {"chunk_size": CHUNK, "compression": CompressionType.NONE, "index_types": IndexType.ALL,
               **writer_options}
    with open(path, "wb") as f:
        w = McapWriter(f, **options)
        w.start(profile=profile, library="test")
        sid = w.register_schema(POSE_STAMPED, "ros2msg", msgdef.encode())
        chans = {k: w.register_channel(t, "cdr", sid) for k, t in TOPICS.items()}
        for key, stamp, log, frame, p, q in messages:
            data = encode_pose_stamped(stamp // 10**9, stamp % 10**9, frame, p, q)
            w.add_message(chans[key], log_time=log, data=data, publish_time=log)
        w.finish()
    return path


@pytest.fixture(scope="module")
def msgs():
    return make_messages(2000, seed=3)  # 4500 messages, ~30 chunks of 16 KB


@pytest.fixture(scope="module")
def good(tmp_path_factory, msgs):
    d = tmp_path_factory.mktemp("faults")
    return write_mcap(d / "good.mcap", msgs)


def _chunk_offsets(path: Path) -> list[int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return sorted(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)


def test_chunk_index_without_message_indexes_is_read_completely(tmp_path, msgs):
    path = write_mcap(tmp_path / "nomsgidx.mcap", msgs, index_types=IndexType.CHUNK)
    rows, warnings = read_all(path)
    assert rows == expected_rows(msgs)
    assert warnings == []


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD])
def test_zeroed_block_in_one_chunk_skips_only_that_part_and_says_how_much(tmp_path, msgs, compression):
    path = write_mcap(tmp_path / "src.mcap", msgs, compression=compression)
    offsets = _chunk_offsets(path)
    data = bytearray(path.read_bytes())
    target = offsets[len(offsets) // 2]
    data[target + 200 : target + 200 + 4096] = bytes(4096)
    bad = tmp_path / "zeroed.mcap"
    bad.write_bytes(bytes(data))
    rows, warnings = read_all(bad)
    want = expected_rows(msgs)
    assert len(want) // 2 < len(rows) < len(want)
    assert rows[-1] == want[-1]  # the chunks after the damage are read
    assert set(rows) <= set(want) and rows == sorted(rows, key=lambda r: r[-1])
    lost = [re.search(rf"read (\d+) of the {len(want)} pose messages the MCAP summary lists: (\d+) lost", w)
            for w in warnings]
    lost = [m for m in lost if m]
    assert len(lost) == 1, warnings
    n_read, n_lost = map(int, lost[0].groups())
    undecodable = sum("undecodable message" in w for w in warnings)  # a zeroed payload, framing intact
    assert n_read - undecodable <= len(rows) <= n_read and n_lost == len(want) - n_read > 0
    assert any("log time lost: " in w for w in warnings)
    assert any(f"damaged at byte {target}" in w for w in warnings), warnings


def test_sixteen_zeroed_bytes_fail_the_chunk_checksum_and_later_chunks_are_read(tmp_path, msgs):
    path = write_mcap(tmp_path / "src.mcap", msgs, compression=CompressionType.ZSTD)
    offsets = _chunk_offsets(path)
    data = bytearray(path.read_bytes())
    target = offsets[3]
    data[target + 100 : target + 116] = bytes(16)
    bad = tmp_path / "crc.mcap"
    bad.write_bytes(bytes(data))
    rows, warnings = read_all(bad)
    want = expected_rows(msgs)
    assert rows[-1] == want[-1] and rows[0] == want[0]
    assert 0 < len(want) - len(rows) < len(want) // 5
    assert any(f"damaged at byte {target}" in w for w in warnings), warnings


def test_no_summary_and_damage_in_the_middle(tmp_path, msgs):
    """Sequential reading: a corrupt record length re-synchronises on the next chunk."""
    path = write_mcap(tmp_path / "src.mcap", msgs, compression=CompressionType.ZSTD)
    offsets = _chunk_offsets(path)
    data = bytearray(path.read_bytes())
    cut = data[: offsets[-1]]  # no summary, no footer: a killed recorder
    target = offsets[5]
    cut[target + 1 : target + 9] = struct.pack("<Q", 2**40)  # absurd chunk length
    bad = tmp_path / "nosummary.mcap"
    bad.write_bytes(bytes(cut))
    rows, warnings = read_all(bad)
    want = expected_rows(msgs)
    assert 0 < len(rows) < len(want) and rows[0] == want[0]
    assert any(f"corrupt record length at byte {target}" in w for w in warnings), warnings
    # Chunks after the damaged one are read: more than the first 5 chunks' worth.
    assert len(rows) > len(want) * 6 // len(offsets)


def test_unchunked_and_chunked_give_the_same_messages(tmp_path, msgs):
    variants = {"plain": {}, "unchunked": {"use_chunking": False}, "lz4": {"compression": CompressionType.LZ4}}
    for name, kw in variants.items():
        rows, warnings = read_all(write_mcap(tmp_path / f"{name}.mcap", msgs, **kw))
        assert rows == expected_rows(msgs), name
        assert warnings == [], (name, warnings)


def test_text_file_named_mcap_is_not_an_mcap_file(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("just some notes\n")
    with pytest.raises(BagError, match=r"notes\.mcap: not an MCAP file"):
        read_all(bad)


def test_fifo_is_refused_at_once(tmp_path):
    import os

    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    with pytest.raises(BagError, match=r"pipe\.mcap: not a regular file \(a FIFO\)"):
        read_all(fifo)


# --- sqlite3 ---------------------------------------------------------------------------------

def _sha(folder: Path) -> dict[str, str]:
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(folder.iterdir())}


def test_db3_with_uncheckpointed_wal_is_read_completely_without_touching_it(tmp_path, msgs):
    first, second = msgs[: len(msgs) // 2], msgs[len(msgs) // 2 :]
    src = test_bag.write_rosbags(tmp_path / "rec", first, "sqlite3")
    db = next(src.glob("*.db3"))
    con = sqlite3.connect(db)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA wal_autocheckpoint=0")
    ids = dict(con.execute("SELECT name, id FROM topics"))
    with con:
        con.executemany(
            "INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)",
            [(ids[TOPICS[k]], log, encode_pose_stamped(s // 10**9, s % 10**9, fr, p, q))
             for k, s, log, fr, p, q in second],
        )
    user = tmp_path / "killed"  # what a killed recorder leaves: db + wal, no metadata.yaml
    user.mkdir()
    shutil.copyfile(db, user / db.name)
    shutil.copyfile(f"{db}-wal", user / f"{db.name}-wal")
    con.close()
    assert (user / f"{db.name}-wal").stat().st_size > 0
    before = _sha(user)
    rows, warnings = read_all(user)
    assert rows == expected_rows(msgs)
    assert any("un-checkpointed write-ahead log" in w and "not modified" in w for w in warnings), warnings
    assert _sha(user) == before


def _flip_cell_pointer(db: Path) -> int:
    """Flip one bit of one cell pointer of a table-leaf page in the middle of the file (the
    leaf headers stay valid, so sqlite opens the file and fails only when it reads that
    cell); returns how many messages rows that page holds."""
    data = bytearray(db.read_bytes())
    ps = struct.unpack(">H", data[16:18])[0]
    pages = len(data) // ps
    for pno in range(pages // 2, pages + 1):
        base = (pno - 1) * ps
        ncells = struct.unpack_from(">H", data, base + 3)[0]
        if data[base] == 0x0D and ncells > 4:
            data[base + 8 + 2 * 2] ^= 0x0E  # third cell's pointer: into another cell
            db.write_bytes(bytes(data))
            return ncells
    raise AssertionError("no leaf page")


def test_db3_flipped_bit_replays_every_intact_row_in_order(tmp_path):
    many = make_messages(6000, seed=4)
    src = test_bag.write_rosbags(tmp_path / "big", many, "sqlite3")
    db = next(src.glob("*.db3"))
    _flip_cell_pointer(db)
    rows, warnings = read_all(src)
    want = expected_rows(many)
    # Every row but the one behind the flipped pointer, each once, in recording order.
    assert len(rows) == len(want) - 1 and set(rows) < set(want)
    assert rows == sorted(rows, key=lambda r: r[-1])
    assert any("damaged sqlite file: replayed the 13499 intact pose messages" in w for w in warnings), warnings
    # metadata.yaml lists one more: the shortfall is said, with both numbers.
    assert any(f"read {len(rows)} of the {len(want)} pose messages metadata.yaml lists: 1 lost" in w
               for w in warnings), warnings


def test_all_messages_undecodable_names_the_input(tmp_path, msgs):
    path = tmp_path / "garbled.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f, chunk_size=CHUNK)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(POSE_STAMPED, "ros2msg", POSE_STAMPED_MSGDEF.encode())
        chans = {k: w.register_channel(t, "cdr", sid) for k, t in TOPICS.items()}
        for key, _, log, *_ in msgs[:300]:
            w.add_message(chans[key], log_time=log, data=b"\x00\x01\x00\x00garbage", publish_time=log)
        w.finish()
    with pytest.raises(BagError, match=r"none of the 300 messages on the pose topics decodes"):
        read_all(path)


def test_reader_counts_match_when_nothing_is_lost(good, msgs):
    with PoseBagReader([good], TOPICS) as r:
        n = sum(1 for _ in r)
        r.check_complete()
        assert n == len(msgs) and r.lost == 0 and r.expected_total == len(msgs)


# --- intact inputs rosbags alone refuses or misreads -------------------------------------------

def _service_event_bag(path: Path, messages) -> Path:
    """What `ros2 bag record --all` writes on Jazzy beside the topics: a service-event channel."""
    with open(path, "wb") as f:
        w = McapWriter(f, chunk_size=CHUNK)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(POSE_STAMPED, "ros2msg", POSE_STAMPED_MSGDEF.encode())
        ev = w.register_schema("example_interfaces/srv/AddTwoInts_Event", "ros2msg",
                               b"service_msgs/ServiceEventInfo info\n"
                               b"example_interfaces/AddTwoInts_Request[<=1] request\n"
                               b"example_interfaces/AddTwoInts_Response[<=1] response\n")
        chans = {k: w.register_channel(t, "cdr", sid) for k, t in TOPICS.items()}
        evc = w.register_channel("/add_two_ints/_service_event", "cdr", ev)
        for key, stamp, log, frame, p, q in messages:
            w.add_message(chans[key], log_time=log, publish_time=log,
                          data=encode_pose_stamped(stamp // 10**9, stamp % 10**9, frame, p, q))
        w.add_message(evc, log_time=messages[0][2], publish_time=0, data=b"\x00\x01\x00\x00" + bytes(40))
        w.finish()
    return path


def _shuffled_unindexed(path: Path, messages) -> Path:
    import random

    shuffled = list(messages)
    random.Random(1).shuffle(shuffled)
    return write_mcap(path, shuffled, index_types=IndexType.NONE, use_statistics=False, use_summary_offsets=False,
                      repeat_channels=False, repeat_schemas=False, chunk_size=4096)


def _broken_metadata(path: Path, messages, storage: str) -> Path:
    bag = test_bag.write_rosbags(path, messages, storage)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: \n")
    return bag


def _metadata_v1(path: Path, messages) -> Path:
    """metadata.yaml version 1 (topics_with_message_count entries without topic_metadata)."""
    bag = test_bag.write_rosbags(path, messages, "sqlite3")
    db = next(bag.glob("*.db3"))
    (bag / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 1\n  storage_identifier: sqlite3\n"
        f"  relative_file_paths: [{db.name}]\n  duration: {{nanoseconds: 1}}\n"
        "  starting_time: {nanoseconds_since_epoch: 1}\n  message_count: 1\n"
        "  topics_with_message_count:\n    - {topic_name: /x, message_count: 1}\n")
    return bag


def _message_compressed_db3_without_metadata(path: Path, messages) -> Path:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    ts = test_bag._typestore()
    w = Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3)
    w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    with w:
        conns = {}
        for key, stamp, log, frame, p, q in messages:
            if key not in conns:
                conns[key] = w.add_connection(TOPICS[key], POSE_STAMPED, typestore=ts)
            w.write(conns[key], log, encode_pose_stamped(stamp // 10**9, stamp % 10**9, frame, p, q))
    (path / "metadata.yaml").unlink()
    return path


def _zstd_file(path: Path, messages, storage: str) -> Path:
    """A bare file of rosbag2's file compression: x.mcap.zstd / x.db3.zstd."""
    from backports import zstd

    bag = test_bag.write_rosbags(path, messages, storage)
    inner = next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    out = path.parent / f"{inner.name}.zstd"
    out.write_bytes(zstd.compress(inner.read_bytes()))
    return out


def _ros1_bag(path: Path, messages) -> Path:
    """A ROS 1 bag written by rosbags' rosbag1 Writer (ROS 1 serialization, with header.seq)."""
    from rosbags.rosbag1 import Writer as Ros1Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    with Ros1Writer(path) as w:
        conns = {}
        for i, (key, stamp, log, frame, p, q) in enumerate(messages):
            if key not in conns:
                conns[key] = w.add_connection(TOPICS[key], "geometry_msgs/msg/PoseStamped", typestore=ts)
            msg = T["geometry_msgs/msg/PoseStamped"](
                header=T["std_msgs/msg/Header"](seq=i, stamp=T["builtin_interfaces/msg/Time"](
                    sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=frame),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))
            w.write(conns[key], log, ts.serialize_ros1(msg, "geometry_msgs/msg/PoseStamped"))
    return path


INTACT = {
    "bare .mcap.zstd": lambda d, m: _zstd_file(d / "z_mcap", m, "mcap"),
    "bare .db3.zstd": lambda d, m: _zstd_file(d / "z_db3", m, "sqlite3"),
    "ROS 1 .bag": lambda d, m: _ros1_bag(d / "ros1.bag", m),
    "empty schema text": lambda d, m: write_mcap(d / "empty_schema.mcap", m, msgdef=""),
    "profile ''": lambda d, m: write_mcap(d / "no_profile.mcap", m, profile=""),
    "service-event channel": lambda d, m: _service_event_bag(d / "svc.mcap", m),
    "shuffled, no index": lambda d, m: _shuffled_unindexed(d / "shuffled.mcap", m),
    "broken metadata.yaml + mcap": lambda d, m: _broken_metadata(d / "bm_mcap", m, "mcap"),
    "broken metadata.yaml + db3": lambda d, m: _broken_metadata(d / "bm_db3", m, "sqlite3"),
    "metadata.yaml version 1": lambda d, m: _metadata_v1(d / "v1", m),
    "message-compressed db3, no metadata.yaml": lambda d, m: _message_compressed_db3_without_metadata(d / "mc", m),
}


@pytest.mark.parametrize("case", list(INTACT))
def test_intact_storage_is_read_completely_and_never_called_damaged(tmp_path, msgs, case):
    few = msgs[:900]
    rows, warnings = read_all(INTACT[case](tmp_path, few))
    assert sorted(rows, key=lambda r: r[-1]) == expected_rows(few)
    assert rows == sorted(rows, key=lambda r: r[-1])
    assert not any("damaged" in w or "index unreadable" in w or "lost" in w for w in warnings), warnings
    if case == "metadata.yaml version 1":
        assert any("metadata.yaml: version 1, which rosbags cannot read" in w for w in warnings), warnings


def test_every_mistyped_topic_is_named_and_tf_points_to_transforms(tmp_path, msgs):
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = test_bag._typestore()
    path = tmp_path / "typed"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        a = w.add_connection(TOPICS["A"], "tf2_msgs/msg/TFMessage", typestore=ts)
        b = w.add_connection(TOPICS["B"], "geometry_msgs/msg/Point", typestore=ts)
        w.add_connection(TOPICS["C"], POSE_STAMPED, typestore=ts)
        w.write(a, 1, ts.serialize_cdr(ts.types["tf2_msgs/msg/TFMessage"](transforms=[]), "tf2_msgs/msg/TFMessage"))
        point = ts.types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0)
        w.write(b, 2, ts.serialize_cdr(point, "geometry_msgs/msg/Point"))
    with pytest.raises(BagError) as err:
        read_all(path)
    text = str(err.value)
    assert f"topic {TOPICS['A']} has type tf2_msgs/msg/TFMessage" in text
    assert f"topic {TOPICS['B']} has type geometry_msgs/msg/Point" in text
    assert "a /tf stream of transforms" in text


def _first_rowid_at(data: bytes, ps: int, pno: int) -> int | None:
    """Offset of the rowid varint of page `pno`'s first cell, when it is a table-leaf page
    of more than 4 cells (page size `ps`), else None."""
    base = (pno - 1) * ps
    if data[base] != 0x0D or struct.unpack_from(">H", data, base + 3)[0] <= 4:
        return None
    off = base + struct.unpack_from(">H", data, base + 8)[0]
    while data[off] & 0x80:  # payload size varint
        off += 1
    return off + 1


def _tear_first_cell(db: Path) -> None:
    """A torn table-leaf page in the middle: its first cell's rowid reads as 0."""
    data = bytearray(db.read_bytes())
    ps = struct.unpack(">H", data[16:18])[0]
    pages = len(data) // ps
    for pno in range(pages // 2, pages + 1):
        off = _first_rowid_at(data, ps, pno)
        if off is not None:
            k = off
            while data[k] & 0x80:  # the rowid varint, same length, value 0
                data[k] = 0x80
                k += 1
            data[k] = 0x00
            db.write_bytes(bytes(data))
            return
    raise AssertionError("no leaf page")


def test_salvaged_rows_are_ordered_and_a_torn_page_does_not_come_first(tmp_path):
    many = make_messages(6000, seed=5)
    src = test_bag.write_rosbags(tmp_path / "torn", many, "sqlite3")
    db = next(src.glob("*.db3"))
    _tear_first_cell(db)
    with open(db, "r+b") as f:  # cut short too: sqlite refuses it, the salvage reads it
        f.truncate(db.stat().st_size * 9 // 10)
    want = expected_rows(many)
    rows, warnings = read_all(src)
    logs = [r[-1] for r in rows]
    assert rows[0] == want[0] and logs == sorted(logs) and set(rows) < set(want)
    assert not any(" -0." in w for w in warnings), warnings  # "the last one -0.036 s" never again
    # --start / --end select the right window of the recording.
    t0 = want[0][-1]
    win, _ = read_all(src, start=2.0, end=3.0)
    assert win and all(t0 + 2e9 <= r[-1] < t0 + 3e9 for r in win)
    assert win == [r for r in rows if t0 + 2e9 <= r[-1] < t0 + 3e9]


def test_corrupt_summary_length_in_plain_words_and_everything_read(tmp_path, msgs):
    path = write_mcap(tmp_path / "src.mcap", msgs[:600])
    data = bytearray(path.read_bytes())
    footer = len(data) - 8 - 29  # Footer record: opcode, length, summary start, ..., then the magic
    start = struct.unpack_from("<Q", data, footer + 9)[0]
    data[start + 1 : start + 9] = struct.pack("<Q", 2**62)  # absurd length of the summary's first record
    bad = tmp_path / "badsummary.mcap"
    bad.write_bytes(bytes(data))
    rows, warnings = read_all(bad)
    assert rows == expected_rows(msgs[:600])
    text = " ".join(warnings)
    assert "summary unreadable: corrupt record length" in text, warnings
    assert "unpack requires" not in text and "ssize_t" not in text


def _garble_record_header(db: Path) -> None:
    """One cell's record header in a middle table-leaf page made invalid: sqlite opens the
    file (its count uses the timestamp index) and fails only when it reads that row."""
    data = bytearray(db.read_bytes())
    ps = struct.unpack(">H", data[16:18])[0]
    pages = len(data) // ps
    for pno in range(pages // 2, pages + 1):
        base = (pno - 1) * ps
        if data[base] == 0x0D and struct.unpack_from(">H", data, base + 3)[0] > 4:
            k = base + struct.unpack_from(">H", data, base + 8 + 4)[0]
            for _ in range(2):  # payload size and rowid varints
                while data[k] & 0x80:
                    k += 1
                k += 1
            data[k + 4] = 0x7F  # the data column's serial type: not a blob any more
            db.write_bytes(bytes(data))
            return
    raise AssertionError("no leaf page")


def test_db3_damage_met_mid_read_hands_over_to_the_page_reader(tmp_path):
    many = make_messages(6000, seed=4)
    src = test_bag.write_rosbags(tmp_path / "mid", many, "sqlite3")
    _garble_record_header(next(src.glob("*.db3")))
    rows, warnings = read_all(src)
    want = expected_rows(many)
    assert len(rows) == len(want) - 1 and set(rows) < set(want)
    assert rows == sorted(rows, key=lambda r: r[-1])
    handover = [w for w in warnings if "sqlite read failed after" in w and "reading the rest from the intact" in w]
    assert len(handover) == 1, warnings
    assert any("read the remaining" in w for w in warnings), warnings
    assert any(f"read {len(rows)} of the {len(want)} pose messages metadata.yaml lists: 1 lost" in w
               for w in warnings), warnings


def test_db3_rows_whose_data_is_an_integer_or_text_are_skipped_and_counted(tmp_path, msgs):
    few = msgs[:900]
    bag = test_bag.write_rosbags(tmp_path / "typed_rows", few, "sqlite3")
    con = sqlite3.connect(next(bag.glob("*.db3")))
    with con:
        con.execute("UPDATE messages SET data = 12345 WHERE id = 10")
        con.execute("UPDATE messages SET data = 'not a message' WHERE id = 20")
    con.close()
    warnings: list[str] = []
    with PoseBagReader([bag], test_bag.TOPICS, warn=warnings.append) as r:
        n = sum(1 for _ in r)
        r.check_complete()
    assert n == len(few) - 2 and sum(r.undecodable.values()) == 2
    assert any("the row's data is int, not the bytes of a message" in w for w in warnings), warnings


def test_messages_sharing_one_log_time_hold_one_chunk_at_a_time(tmp_path, msgs):
    """Every message at the same log time: chunk ranges touch but never overlap, so they are
    read one after the other (memory flat), not all merged at once."""
    same = [(k, s, msgs[0][2], fr, p, q) for k, s, _, fr, p, q in msgs]
    path = write_mcap(tmp_path / "same_time.mcap", same)
    from axbycz_calib.io.mcap_read import McapFile

    m = McapFile(path)
    assert len(m.chunks) > 20
    got = [(t, topic) for topic, t, _ in m.messages(lambda topic, typ: True)]
    assert len(got) == len(same) and m.max_held == 1
    rows, _ = read_all(path)
    assert rows == expected_rows(same)  # file order = the recording's order at equal times


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD])
def test_mcap_cut_inside_its_last_chunk_keeps_that_chunks_intact_records(tmp_path, compression):
    """A copy cut at 90 %: the records of the partial last chunk that lie before the cut
    are replayed too (zstd: its whole blocks), not only the complete chunks."""
    many = make_messages(12000, seed=6)
    src = tmp_path / "src.mcap"
    write_mcap(src, many, chunk_size=1 << 20, compression=compression)
    from mcap.reader import make_reader

    with open(src, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    size = src.stat().st_size
    cut_at = size * 9 // 10
    last = next(c for c in chunks if c.chunk_start_offset + c.chunk_length > cut_at)
    assert last.chunk_start_offset < cut_at - 100_000
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:cut_at])
    rows, warnings = read_all(cut)
    want = expected_rows(many)
    whole = sum(1 for m in many if m[2] < last.message_start_time)
    assert rows == want[: len(rows)]
    assert len(rows) > whole + 1000, (len(rows), whole)
    stop = [w for w in warnings if "stopped at byte" in w]
    assert len(stop) == 1 and f"replayed the {len(rows)} pose messages" in stop[0], warnings
    assert "file ends in the middle of a chunk (truncated)" in stop[0]


def _write_uncompressed_without_crc(path: Path, messages) -> dict[int, bytes]:
    """What rosbags' Writer and the simulator write: chunks without a CRC, uncompressed.
    Returns each message's payload by its index in ``messages``."""
    payloads = {}
    with open(path, "wb") as f:
        w = McapWriter(f, chunk_size=CHUNK, compression=CompressionType.NONE, enable_crcs=False)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(POSE_STAMPED, "ros2msg", POSE_STAMPED_MSGDEF.encode())
        chans = {k: w.register_channel(t, "cdr", sid) for k, t in TOPICS.items()}
        for i, (key, stamp, log, frame, p, q) in enumerate(messages):
            payloads[i] = encode_pose_stamped(stamp // 10**9, stamp % 10**9, frame, p, q)
            w.add_message(chans[key], log_time=log, data=payloads[i], publish_time=log)
        w.finish()
    return payloads


def test_damaged_payloads_in_chunks_without_a_crc_are_counted_named_and_kept_out(tmp_path, msgs):
    import numpy as np

    path = tmp_path / "nocrc.mcap"
    payloads = _write_uncompressed_without_crc(path, msgs)
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(8)
    tracker = [i for i, m in enumerate(msgs) if m[0] == "B"]
    hit = sorted(rng.choice(tracker, 300, replace=False).tolist())
    for k, i in enumerate(hit):
        at = data.find(payloads[i])
        assert at > 0
        if k % 3 == 0:  # the stamp's seconds
            data[at + 4 : at + 8] = rng.integers(0, 256, 4, dtype=np.uint8).tobytes()
        else:  # the pose's seven doubles
            body = at + len(payloads[i]) - 56
            data[body : body + 56] = rng.integers(0, 256, 56, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))
    rows, warnings = read_all(path)
    want = expected_rows(msgs)
    damaged = {want[i] for i in hit}
    assert len(rows) == len(want) - 300 and set(rows) == set(want) - damaged
    assert any("kept out 300 implausible poses on /tracker/marker_pose" in w for w in warnings), warnings
    assert any("implausible pose on /tracker/marker_pose" in w and "into the recording" in w
               for w in warnings), warnings
    assert any("read 4200 of the 4500 pose messages the MCAP summary lists: 300 lost" in w for w in warnings), warnings


def test_records_recovered_from_a_damaged_compressed_chunk_count_what_was_dropped(tmp_path, msgs):
    """A zstd chunk with flipped bits decompresses to the right size with garbled records:
    what is not replayed of it (undecodable, implausible) is counted as lost."""
    path = write_mcap(tmp_path / "src.mcap", msgs, compression=CompressionType.ZSTD)
    offsets = _chunk_offsets(path)
    data = bytearray(path.read_bytes())
    want = expected_rows(msgs)
    for target in offsets[3:12:2]:
        for k in range(0, 2000, 97):
            data[target + 300 + k] ^= 0x10
    bad = tmp_path / "zstd_damaged.mcap"
    bad.write_bytes(bytes(data))
    warnings: list[str] = []
    with PoseBagReader([bad], TOPICS, warn=warnings.append) as r:
        n = sum(1 for _ in r)
        r.check_complete()
    assert 0 < n < len(want)
    assert r.lost == len(want) - n, (r.lost, len(want) - n)
    assert any(f"read {n} of the {len(want)} pose messages the MCAP summary lists" in w for w in warnings), warnings


def _flip_rowid_bit(db: Path) -> int:
    """One flipped bit in the rowid of the first cell of an early table-leaf page: its
    rowid becomes larger than every other row's. Returns that page's number."""
    data = bytearray(db.read_bytes())
    ps = struct.unpack(">H", data[16:18])[0]
    for pno in range(3, len(data) // ps):
        off = _first_rowid_at(data, ps, pno)
        if off is not None:
            if not (data[off] & 0x80 and not data[off + 1] & 0x80 and not data[off] & 0x40):
                continue  # not a 2-byte rowid varint below 8192
            data[off] |= 0x40  # + 8192
            db.write_bytes(bytes(data))
            return pno
    raise AssertionError("no leaf page")


def test_db3_salvage_judges_rows_by_their_content_not_by_one_flipped_rowid(tmp_path):
    many = make_messages(3000, seed=9)  # 7500 rows: rowids below 8192
    src = test_bag.write_rosbags(tmp_path / "rowid", many, "sqlite3")
    db = next(src.glob("*.db3"))
    _flip_rowid_bit(db)
    with open(db, "r+b") as f:  # cut short too: sqlite refuses it, the salvage reads it
        f.truncate(db.stat().st_size * 19 // 20)
    rows, warnings = read_all(src)
    want = expected_rows(many)
    logs = [r[-1] for r in rows]
    assert logs == sorted(logs) and set(rows) <= set(want)
    assert rows == want[: len(rows)]  # every row before the cut, the flipped one too
    assert len(rows) > len(want) * 9 // 10, (len(rows), len(want))


def test_db3_salvage_replays_in_log_time_order_not_rowid_order(tmp_path):
    import random

    many = make_messages(3000, seed=10)
    written = list(many)
    for i in range(0, len(written) - 8, 8):  # rows inserted a little out of time order
        block = written[i : i + 8]
        random.Random(i).shuffle(block)
        written[i : i + 8] = block
    src = test_bag.write_rosbags(tmp_path / "disorder", written, "sqlite3")
    db = next(src.glob("*.db3"))
    with open(db, "r+b") as f:
        f.truncate(db.stat().st_size * 19 // 20)
    rows, warnings = read_all(src)
    logs = [r[-1] for r in rows]
    assert len(rows) > len(many) * 9 // 10 and logs == sorted(logs)
