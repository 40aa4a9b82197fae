"""Bag input and output for the offline replay, through `rosbags`.

Owns: streaming the geometry_msgs/msg/PoseStamped messages of the three pose topics out of
rosbag2 bags (MCAP or sqlite3 .db3; a folder with metadata.yaml, a bare .mcap / .db3 file,
or a folder whose recording was never closed), one message at a time in log-time order,
so memory stays flat whatever the bag size; the one-line errors for bad input (missing
topic, wrong type, empty bag, unreadable file); replaying a damaged file (a truncated
MCAP, a .db3 cut short) up to the damage, with a warning saying where it stopped; and
writing the calibrated X, Y, Z as /tf_static into an MCAP file.

Messages come out as objects with PoseStamped's attribute layout (``header.stamp.sec``,
``pose.orientation.w``...) -- rosbags' own deserialized messages or a struct-decoded twin
with bit-identical values -- or, with ``poses=True`` (the replay's hot path), directly as
the `msgs.PoseInput` that `msgs.pose_input_from_msg` makes of them. The struct decoder is
checked against rosbags + msgs on the first message of every topic.
"""

from __future__ import annotations

import heapq
import os
import struct
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from axbycz_calib.core.errors import InputError
from axbycz_calib.io.cdr import (
    POSE_STAMPED,
    decode_pose_stamped,
    pose_input_from_cdr,
    same_input,
    same_pose,
    typestore,
)

__all__ = [
    "POSE_STAMPED",
    "BagError",
    "BagSummary",
    "PoseBagReader",
]

_STORAGE_SUFFIXES = (".mcap", ".db3")
# A record bigger than this in a damaged MCAP is garbage, not data: stop there.
_RECOVERY_RECORD_LIMIT = 256 * 2**20


class BagError(InputError):
    """A bag cannot be used: unreadable, empty, or missing / mistyped topics (exit code 2)."""


# ---------------------------------------------------------------------------------------
# Reading


@dataclass
class BagSummary:
    """What one storage source holds (filled at open)."""

    path: Path
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)  # name -> (type, count)
    message_count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    recovering: bool = False  # index unreadable: read sequentially up to the damage


def _describe_topics(topics: Mapping[str, tuple[str, int]]) -> str:
    if not topics:
        return "no topics"
    return ", ".join(f"{name} [{typ}, {count} msgs]" for name, (typ, count) in sorted(topics.items()))


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) < 300 else text[:297] + "..."


def _storage_sources(path: Path, warn: Callable[[str], None]) -> list[Path]:
    """The rosbags-readable paths behind one BAG argument."""
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return [path]
        files = sorted(p for p in path.iterdir() if p.suffix in _STORAGE_SUFFIXES and p.is_file())
        if not files:
            raise BagError(
                f"{path}: not a rosbag2 bag (no metadata.yaml and no .mcap or .db3 file in it)"
            )
        warn(
            f"{path}: no metadata.yaml (the recording was not closed?); reading "
            + ", ".join(p.name for p in files)
            + " directly"
        )
        return files
    if path.name == "metadata.yaml":
        return [path.parent]
    if path.suffix in _STORAGE_SUFFIXES:
        return [path]
    raise BagError(f"{path}: not a rosbag2 bag (expected a bag folder, a .mcap or a .db3 file)")


def _storage_files(source: Path) -> list[Path]:
    """The .mcap / .db3 files of a source, for reading them without rosbags' index."""
    if source.is_dir():
        return sorted(p for p in source.iterdir() if p.suffix in _STORAGE_SUFFIXES and p.is_file())
    return [source] if source.suffix in _STORAGE_SUFFIXES else []


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    """SQLite varint at buf[i] -> (value, next index)."""
    v = 0
    for k in range(8):
        b = buf[i + k]
        v = (v << 7) | (b & 0x7F)
        if b < 0x80:
            return v, i + k + 1
    return (v << 8) | buf[i + 8], i + 9


# SQLite record serial types of integers -> byte size (8 and 9 are the constants 0 and 1).
_INT_SIZES = {1: 1, 2: 2, 3: 3, 4: 4, 5: 6, 6: 8, 8: 0, 9: 0}


class _Db3Salvage:
    """Read the intact rows of a damaged rosbag2 sqlite3 file.

    A .db3 cut short keeps its header's page count, so sqlite refuses the whole file
    ("database disk image is malformed"), and the B-tree pages that lead to the first
    rows may be the lost ones. So: the small `topics` table is read through sqlite with
    a read-only VFS that reports the page count the file really has; the `messages` rows
    are read straight from the table-leaf pages, in file order (= insertion order for a
    bag, which is only ever appended to), recognised by their shape (NULL id, integer
    topic_id and timestamp, blob data). The file is read one page at a time.
    """

    _serial = 0

    def __init__(self, path: Path) -> None:
        import apsw

        self.path = path
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(100)
        if len(head) < 100 or not head.startswith(b"SQLite format 3\x00"):
            raise BagError(f"{path}: not an sqlite3 file")
        page = struct.unpack(">H", head[16:18])[0]
        self.page_size = 65536 if page == 1 else page
        self.usable = self.page_size - head[20]
        self.pages = pages = size // self.page_size
        if pages < 1:
            raise BagError(f"{path}: shorter than one sqlite page")

        class PatchedFile(apsw.VFSFile):
            def xRead(self, amount: int, offset: int) -> bytes:  # noqa: N802 - apsw API
                data = super().xRead(amount, offset)
                if offset <= 28 and offset + len(data) >= 32:
                    b = bytearray(data)
                    b[28 - offset : 32 - offset] = struct.pack(">I", pages)
                    data = bytes(b)
                return data

        class PatchedVFS(apsw.VFS):
            def xOpen(self, name: Any, flags: Any) -> apsw.VFSFile:  # noqa: N802 - apsw API
                return PatchedFile("", name, flags)

        _Db3Salvage._serial += 1
        name = f"axbycz_salvage_{os.getpid()}_{_Db3Salvage._serial}"
        vfs = PatchedVFS(name, "")
        try:
            con = apsw.Connection(f"file:{path}?immutable=1", flags=apsw.SQLITE_OPEN_READONLY | apsw.SQLITE_OPEN_URI,
                                  vfs=name)
            try:
                self.topics = {
                    int(i): (str(n), str(t)) for i, n, t in con.execute("SELECT id, name, type FROM topics")
                }
            finally:
                con.close()
        except apsw.Error as err:
            raise BagError(f"{path}: cannot read bag: {_one_line(err)} (damaged beyond repair?)") from None
        finally:
            vfs.unregister()

    def rows(self, topic_ids: Sequence[int]) -> Iterator[tuple[int, int, bytes]]:
        """(topic_id, timestamp, data) of every intact messages row of those topics."""
        wanted = set(topic_ids)
        ps, usable = self.page_size, self.usable
        max_local = usable - 35  # table-leaf payloads up to this size have no overflow page
        with self.path.open("rb") as f:
            # Pass 1: the first rowid of every table-leaf page. Page order is not rowid
            # order (a B-tree split moves the oldest rows to a new page at the end), so the
            # pages are then read in the order of their first rowid: recording order.
            order = []
            for pno in range(1, self.pages + 1):
                f.seek((pno - 1) * ps)
                head = f.read(min(ps, 512))
                base = 100 if pno == 1 else 0
                if len(head) < base + 10 or head[base] != 0x0D:
                    continue
                if struct.unpack_from(">H", head, base + 3)[0] == 0:
                    continue
                off = struct.unpack_from(">H", head, base + 8)[0]
                if off + 18 > len(head):
                    f.seek((pno - 1) * ps + off)
                    cell, k = f.read(18), 0
                else:
                    cell, k = head, off
                try:
                    _, k = _varint(cell, k)
                    rowid, _ = _varint(cell, k)
                except IndexError:
                    continue
                order.append((rowid, pno))
            order.sort()
            for _, pno in order:
                f.seek((pno - 1) * ps)
                page = f.read(ps)
                base = 100 if pno == 1 else 0
                ncells = struct.unpack_from(">H", page, base + 3)[0]
                for c in range(ncells):
                    try:
                        row = self._cell(page, struct.unpack_from(">H", page, base + 8 + 2 * c)[0], max_local)
                    except (IndexError, struct.error):
                        continue  # a torn cell: skip it
                    if row is not None and row[0] in wanted:
                        yield row

    @staticmethod
    def _cell(page: bytes, off: int, max_local: int) -> tuple[int, int, bytes] | None:
        size, i = _varint(page, off)
        _, i = _varint(page, i)  # rowid
        if size > max_local:
            return None  # spills to overflow pages: not a pose message
        payload = page[i : i + size]
        hlen, j = _varint(payload, 0)
        types = []
        while j < hlen:
            t, j = _varint(payload, j)
            types.append(t)
        # messages(id INTEGER PRIMARY KEY -> NULL here, topic_id, timestamp, data BLOB)
        if len(types) != 4 or types[0] != 0 or types[1] not in _INT_SIZES or types[2] not in _INT_SIZES:
            return None
        if types[3] < 12 or types[3] % 2:
            return None
        pos = hlen
        vals = []
        for t in types[1:3]:
            n = _INT_SIZES[t]
            vals.append(t - 8 if n == 0 else int.from_bytes(payload[pos : pos + n], "big", signed=True))
            pos += n
        blob = payload[pos : pos + (types[3] - 12) // 2]
        return vals[0], vals[1], blob

    def close(self) -> None:
        pass


class PoseBagReader:
    """Streams the PoseStamped messages of a few topics from one or more bags.

    ``topics`` maps a stream key ("A", "B", "C") to its topic name; ``labels`` optionally
    maps the key to the parameter that names it (used in error messages). Several bags are
    merged by log time, as ``ros2 bag play`` does. ``start`` / ``end`` are seconds from
    the first message of all bags together (log time). Iterating yields
    ``(key, message, log_time_ns)``, or ``(key, msgs.PoseInput, log_time_ns)`` with
    ``poses=True`` (the replay's hot path, same PoseInput as `msgs.pose_input_from_msg`). Problems that do not stop the replay (a damaged tail,
    an undecodable message) go to ``warn`` and ``warnings``.
    """

    def __init__(
        self,
        paths: Sequence[str | os.PathLike[str]],
        topics: Mapping[str, str],
        *,
        labels: Mapping[str, str] | None = None,
        start: float | None = None,
        end: float | None = None,
        warn: Callable[[str], None] | None = None,
        fast_decode: bool = True,
        poses: bool = False,
    ) -> None:
        if not paths:
            raise BagError("no bag given")
        self.paths = [Path(p) for p in paths]
        self.topics = dict(topics)
        self.labels = dict(labels or {})
        self.start = start
        self.end = end
        self.fast_decode = fast_decode
        self.poses = poses
        self.warnings: list[str] = []
        self._warn_cb = warn
        self.bags: list[BagSummary] = []
        self.counts: dict[str, int] = dict.fromkeys(self.topics, 0)
        self.undecodable: dict[str, int] = dict.fromkeys(self.topics, 0)
        self.seen_topics: dict[str, str] = {}  # recovered sources: topic -> type seen so far
        self._readers: list[Any] = []  # AnyReader per source, None when recovering
        self._by_topic = {t: k for k, t in self.topics.items()}
        self.start_ns: int | None = None
        self.window: tuple[int | None, int | None] = (None, None)

    # -- helpers -----------------------------------------------------------------------
    def _warn(self, text: str) -> None:
        self.warnings.append(text)
        if self._warn_cb is not None:
            self._warn_cb(text)

    def _label(self, key: str) -> str:
        topic = self.topics[key]
        label = self.labels.get(key)
        return f"{topic} ({label})" if label else topic

    def _rel(self, t_ns: int) -> str:
        """A log time as seconds since the first message (and absolute, to find it)."""
        if self.start_ns is None:
            return f"at log time {t_ns / 1e9:.3f} s"
        return f"{(t_ns - self.start_ns) / 1e9:.3f} s (log time {t_ns / 1e9:.3f})"

    def _where(self) -> str:
        return ", ".join(str(p) for p in self.paths)

    # -- open / validate ---------------------------------------------------------------
    def __enter__(self) -> PoseBagReader:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Open every bag and check it has the topics, right types and messages."""
        from rosbags.highlevel import AnyReader

        default_store = typestore()
        try:
            sources = [s for p in self.paths for s in _storage_sources(p, self._warn)]
            for source in sources:
                summary = BagSummary(source)
                try:
                    reader = AnyReader([source], default_typestore=default_store)
                    reader.open()
                except Exception as err:  # noqa: BLE001 - rosbags raises many types
                    files = _storage_files(source)
                    damaged_db3 = "malformed" in str(err) or "not a database" in str(err)
                    if not files or (any(f.suffix == ".db3" for f in files) and not damaged_db3):
                        raise BagError(f"{source}: cannot read bag: {_one_line(err)}") from None
                    for f in files:
                        if f.suffix == ".db3":
                            try:
                                _Db3Salvage(f)  # fails now, naming the file, if hopeless
                            except BagError as bad:
                                raise BagError(
                                    f"{bad} (rosbags: {_one_line(err)}; truncated or corrupted sqlite file?)"
                                ) from None
                    what = "MCAP index unreadable" if files[0].suffix == ".mcap" else "sqlite database damaged"
                    self._warn(
                        f"{source}: {what} ({_one_line(err)}); reading what is intact, in recording "
                        "order, up to the damage"
                    )
                    summary.recovering = True
                    self.bags.append(summary)
                    self._readers.append(None)
                    continue
                self._readers.append(reader)
                summary.topics = {
                    name: (info.msgtype or "mixed types", info.msgcount)
                    for name, info in reader.topics.items()
                }
                summary.message_count = reader.message_count
                if summary.message_count:
                    summary.start_ns, summary.end_ns = reader.start_time, reader.end_time
                self.bags.append(summary)
            self._validate()
        except BaseException:
            self.close()
            raise
        starts = [b.start_ns for b in self.bags if b.start_ns is not None]
        self._set_start(min(starts) if starts else None)

    def _set_start(self, start_ns: int | None) -> None:
        """The first log time, and the --start/--end window in log time from it."""
        self.start_ns = start_ns
        lo = hi = None
        if start_ns is not None:
            if self.start is not None:
                lo = start_ns + int(round(self.start * 1e9))
            if self.end is not None:
                hi = start_ns + int(round(self.end * 1e9))
        self.window = (lo, hi)

    def _validate(self) -> None:
        indexed = [b for b in self.bags if not b.recovering]
        if indexed and not any(b.recovering for b in self.bags):
            if all(b.message_count == 0 for b in indexed):
                what = "the bag is empty" if len(indexed) == 1 else "every bag is empty"
                raise BagError(f"{self._where()}: {what} (no messages)")
        for b in indexed:
            for key, topic in self.topics.items():
                if topic in b.topics and b.topics[topic][0] != POSE_STAMPED:
                    raise BagError(
                        f"{b.path}: topic {self._label(key)} has type {b.topics[topic][0]}, "
                        f"expected {POSE_STAMPED}"
                    )
        if any(b.recovering for b in self.bags):
            return  # topics of a damaged file are only known while reading it
        for key, topic in self.topics.items():
            if not any(topic in b.topics for b in indexed):
                have = _describe_topics({n: v for b in indexed for n, v in b.topics.items()})
                raise BagError(
                    f"{self._where()}: no topic {self._label(key)} in the bag; it has: {have}"
                )
        for key, topic in self.topics.items():
            if sum(b.topics.get(topic, ("", 0))[1] for b in indexed) == 0:
                raise BagError(f"{self._where()}: topic {self._label(key)} has no messages")
        full = [b for b in indexed if all(t in b.topics for t in self.topics.values())]
        for i, a in enumerate(full):
            for b in full[i + 1 :]:
                if a.start_ns is not None and b.start_ns is not None:
                    if a.start_ns < b.end_ns and b.start_ns < a.end_ns:
                        self._warn(
                            f"{a.path} and {b.path} overlap in time and both carry all three "
                            "pose topics; they are merged by log time as `ros2 bag play` would"
                        )

    @property
    def expected_count(self) -> int | None:
        """Messages on the selected topics per the bags' indexes (None when unknown)."""
        if any(b.recovering for b in self.bags):
            return None
        return sum(b.topics.get(t, ("", 0))[1] for b in self.bags for t in self.topics.values())

    def close(self) -> None:
        for reader in self._readers:
            if reader is not None:
                try:
                    reader.close()
                except Exception:  # noqa: BLE001 - closing a failed reader must not mask
                    pass
        self._readers = []

    def check_complete(self) -> None:
        """After iterating: BagError when a topic never appeared (damaged sources only)."""
        if not any(b.recovering for b in self.bags):
            return
        known = dict(self.seen_topics)
        for b in self.bags:
            known.update({n: t for n, (t, _) in b.topics.items()})
        if not known:
            raise BagError(f"{self._where()}: damaged before its first complete record: nothing to replay")
        for key, topic in self.topics.items():
            if topic not in known:
                have = ", ".join(f"{n} [{t}]" for n, t in sorted(known.items())) or "no topics"
                raise BagError(
                    f"{self._where()}: no topic {self._label(key)} in the readable part of "
                    f"the bag; it has: {have}"
                )
        if sum(self.counts.values()) == 0:
            raise BagError(f"{self._where()}: no readable messages on the pose topics")

    # -- iterate -----------------------------------------------------------------------
    def __iter__(self) -> Iterator[tuple[str, Any, int]]:
        gens = []
        for summary, reader in zip(self.bags, self._readers):
            if reader is None:
                gens.extend(
                    self._recover(p) if p.suffix == ".mcap" else self._salvage_db3(p)
                    for p in _storage_files(summary.path)
                )
            else:
                gens.append(self._indexed(summary, reader))
        if len(gens) == 1:
            yield from gens[0]
        else:
            yield from heapq.merge(*gens, key=lambda item: item[2])

    def _decoder(self, reader: Any) -> Callable[[bytes, str], Any]:
        """raw bytes -> message (or PoseInput when ``poses``): the struct decoder when the
        bag's PoseStamped is the standard one, else rosbags' deserializer."""
        from axbycz_calib.data.msgs import pose_input_from_msg

        store = reader.typestore if reader is not None else typestore()
        slow = store.deserialize_cdr
        if self.poses:
            def reference(raw: bytes, topic: str) -> Any:
                return pose_input_from_msg(slow(raw, POSE_STAMPED))

            fast, same = pose_input_from_cdr, same_input
        else:
            def reference(raw: bytes, topic: str) -> Any:
                return slow(raw, POSE_STAMPED)

            fast, same = decode_pose_stamped, same_pose
        if not self.fast_decode:
            return reference
        try:
            standard = typestore().hash_rihs01(POSE_STAMPED) == store.hash_rihs01(POSE_STAMPED)
        except Exception:  # noqa: BLE001 - a type missing from the store: no fast path
            standard = False
        if not standard:
            return reference
        verified: set[str] = set()

        def decode(raw: bytes, topic: str) -> Any:
            item = fast(raw)
            if item is None:
                return reference(raw, topic)
            if topic not in verified:
                # Once per topic: the fast path must give exactly what rosbags + msgs give.
                ref = reference(raw, topic)
                if not same(item, ref):
                    return ref
                verified.add(topic)
            return item

        return decode

    def _indexed(self, summary: BagSummary, reader: Any) -> Iterator[tuple[str, Any, int]]:
        conns = [c for c in reader.connections if c.topic in self._by_topic]
        if not conns:
            return
        decode = self._decoder(reader)
        by_topic = self._by_topic
        counts, bad = self.counts, self.undecodable
        lo, hi = self.window
        it = reader.messages(connections=conns, start=lo, stop=hi)
        last_ns = None
        while True:
            try:
                conn, t_ns, raw = next(it)
            except StopIteration:
                return
            except Exception as err:  # noqa: BLE001 - damage found mid-file
                where = f"after {self._rel(last_ns)} of the recording" if last_ns is not None else "at the start"
                self._warn(
                    f"{summary.path}: read stopped {where} ({sum(counts.values())} pose messages "
                    f"read so far): {_one_line(err)}"
                )
                return
            key = by_topic[conn.topic]
            try:
                msg = decode(raw, conn.topic)
            except Exception as err:  # noqa: BLE001 - one bad message is dropped, counted
                bad[key] += 1
                if bad[key] == 1:
                    self._warn(
                        f"{summary.path}: undecodable message on {conn.topic} {self._rel(t_ns)} into "
                        f"the recording dropped ({_one_line(err)}); further ones are counted"
                    )
                continue
            counts[key] += 1
            last_ns = t_ns
            yield key, msg, t_ns

    def _salvage_db3(self, path: Path) -> Iterator[tuple[str, Any, int]]:
        """The intact rows of a damaged .db3, stopping with a warning at the damage."""
        db = _Db3Salvage(path)
        try:
            wanted: dict[int, str] = {}
            for tid, (name, typ) in db.topics.items():
                self.seen_topics[name] = typ
                key = self._by_topic.get(name)
                if key is not None:
                    if typ != POSE_STAMPED:
                        raise BagError(f"{path}: topic {self._label(key)} has type {typ}, expected {POSE_STAMPED}")
                    wanted[tid] = key
            decode = self._decoder(None)
            rows = db.rows(list(wanted))
            n = 0
            last_ns = None
            while True:
                try:
                    tid, t_ns, raw = next(rows)
                except StopIteration:
                    when = f", the last one {self._rel(last_ns)} into the recording" if last_ns else ""
                    self._warn(
                        f"{path}: damaged sqlite file: replayed the {n} intact pose messages found in "
                        f"its {db.pages} whole pages of {db.page_size} bytes{when}"
                    )
                    break
                except Exception as err:  # noqa: BLE001 - an unreadable page: the damage
                    when = f", the last one {self._rel(last_ns)} into the recording" if last_ns else ""
                    self._warn(f"{path}: stopped after {n} pose messages: {_one_line(err)}{when}")
                    break
                key = wanted[tid]
                if self.start_ns is None:
                    self._set_start(t_ns)
                lo, hi = self.window
                if (lo is not None and t_ns < lo) or (hi is not None and t_ns >= hi):
                    continue
                try:
                    item = decode(raw, self.topics[key])
                except Exception:  # noqa: BLE001 - counted like in the indexed path
                    self.undecodable[key] += 1
                    continue
                self.counts[key] += 1
                n += 1
                last_ns = t_ns
                yield key, item, t_ns
        finally:
            db.close()

    def _recover(self, path: Path) -> Iterator[tuple[str, Any, int]]:
        """Sequential MCAP read (no index needed), stopping with a warning at the damage."""
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader

        decode = self._decoder(None)
        size = path.stat().st_size
        channels: dict[int, str] = {}
        schemas: dict[int, str] = {}
        lo, hi = self.window
        n = 0
        good_pos = 0
        last_ns = None
        with path.open("rb") as f:
            records = StreamReader(f, record_size_limit=_RECOVERY_RECORD_LIMIT).records
            while True:
                try:
                    rec = next(records)
                except StopIteration:
                    break
                except Exception as err:  # noqa: BLE001 - this is the damage we look for
                    reason = _one_line(err) if str(err) else type(err).__name__
                    if type(err).__name__ == "EndOfFile":
                        reason = "file ends in the middle of a record (truncated)"
                    when = f", the last one {self._rel(last_ns)} into the recording" if last_ns else ""
                    self._warn(
                        f"{path}: stopped at byte {good_pos} of {size}: {reason}; replayed the "
                        f"{n} pose messages before that point{when}"
                    )
                    break
                good_pos = f.tell()
                if isinstance(rec, Message):
                    key = channels.get(rec.channel_id)
                    if key is None:
                        continue
                    t_ns = rec.log_time
                    if self.start_ns is None:
                        # No index: the first message met defines the start of the recording.
                        self._set_start(t_ns)
                        lo, hi = self.window
                    if (lo is not None and t_ns < lo) or (hi is not None and t_ns >= hi):
                        continue
                    try:
                        msg = decode(rec.data, self.topics[key])
                    except Exception:  # noqa: BLE001 - counted like in the indexed path
                        self.undecodable[key] += 1
                        continue
                    self.counts[key] += 1
                    n += 1
                    last_ns = t_ns
                    yield key, msg, t_ns
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    typ = schemas.get(rec.schema_id, "unknown type")
                    self.seen_topics[rec.topic] = typ
                    key = self._by_topic.get(rec.topic)
                    if key is not None:
                        if typ != POSE_STAMPED:
                            raise BagError(
                                f"{path}: topic {self._label(key)} has type {typ}, expected {POSE_STAMPED}"
                            )
                        channels[rec.id] = key
