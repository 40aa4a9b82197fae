"""Bag input for the offline replay, through `rosbags`: `PoseBagReader`.

Owns: streaming the geometry_msgs/msg/PoseStamped messages of the three pose topics out of
rosbag2 bags (MCAP or sqlite3 .db3; a folder with metadata.yaml, a bare .mcap / .db3 file,
or a folder whose recording was never closed), one message at a time in log-time order,
so memory stays flat whatever the bag size; the one-line errors for bad input (missing
topic, wrong type, empty bag, unreadable file); and replaying a damaged file (a truncated
MCAP, a .db3 cut short) up to the damage, with a warning saying where it stopped (the
damaged-file reading itself is `bag_files`). Writing bags is `bag_writer`.

Messages come out as objects with PoseStamped's attribute layout (``header.stamp.sec``,
``pose.orientation.w``...) -- rosbags' own deserialized messages or a struct-decoded twin
with bit-identical values -- or, with ``poses=True`` (the replay's hot path), directly as
the `msgs.PoseInput` that `msgs.pose_input_from_msg` makes of them. The struct decoder is
checked against rosbags + msgs on the first message of every topic.
"""

from __future__ import annotations

import contextlib
import heapq
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader

from axbycz_calib.data.msgs import pose_input_from_msg
from axbycz_calib.io.bag_files import (
    BagError,
    Db3Recovery,
    Db3Salvage,
    decompressed_copy,
    listed_counts,
    one_line,
    storage_files,
    storage_sources,
    wal_copy,
)
from axbycz_calib.io.cdr import (
    POSE_STAMPED,
    decode_pose_stamped,
    pose_input_from_cdr,
    same_input,
    same_pose,
    typestore,
)
from axbycz_calib.io.mcap_read import McapFile, decompress_zstd

_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"




def _metadata_problem(err: BaseException) -> bool:
    """Whether rosbags failed on a bag folder's metadata.yaml (not on its storage files)."""
    text = str(err)
    return "metadata" in text.lower() or "yaml" in text.lower()


__all__ = [
    "POSE_STAMPED",
    "BagError",
    "BagSummary",
    "PoseBagReader",
]


@dataclass
class BagSummary:
    """What one storage source holds (filled at open)."""

    path: Path
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)  # name -> (type, count)
    message_count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    recovering: bool = False  # index unreadable: topics only known while reading
    source: Path | None = None  # what is opened: ``path``, or a checkpointed copy of it
    mcaps: list[McapFile] = field(default_factory=list)  # MCAP files, read by `mcap_read`
    counts_from: str = "the bag's index"  # where topics' counts come from (for warnings)
    listed: bool = False  # topics' counts known although ``recovering``
    read: dict[str, int] = field(default_factory=dict)  # messages found per pose topic, window aside


def _describe_topics(topics: Mapping[str, tuple[str, int]]) -> str:
    if not topics:
        return "no topics"
    return ", ".join(f"{name} [{typ}, {count} msgs]" for name, (typ, count) in sorted(topics.items()))



class PoseBagReader:
    """Streams the PoseStamped messages of a few topics from one or more bags.

    ``topics`` maps a stream key ("A", "B", "C") to its topic name; ``labels`` optionally
    maps the key to the parameter that names it (used in error messages). Several bags are
    merged by log time, as ``ros2 bag play`` does. ``start`` / ``end`` are seconds from
    the first message of all bags together (log time). Iterating yields
    ``(key, message, log_time_ns)``, or ``(key, msgs.PoseInput, log_time_ns)`` with
    ``poses=True`` (the replay's hot path, same PoseInput as `msgs.pose_input_from_msg`).
    Problems that do not stop the replay (a damaged tail, an undecodable message) go to
    ``warn`` and ``warnings``.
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
        self.lost = 0  # messages the bags' indexes list on the pose topics that were not read
        self.expected_total = 0
        self.damaged = False  # some part of some file was skipped as damaged
        self._first_bad: str | None = None
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self._zstd_warned = False
        self._builtin: Callable[[bytes, str], Any] | None = None  # decoder of the built-in type
        self._builtin_topics: set[str] = set()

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
        default_store = typestore()
        try:
            sources = [s for p in self.paths for s in storage_sources(p, self._warn)]
            while sources:
                display = sources.pop(0)
                source = wal_copy(decompressed_copy(display, self._workdir, self._warn), self._workdir, self._warn)
                summary = BagSummary(display, source=source)
                try:
                    reader = AnyReader([source], default_typestore=default_store)
                    reader.open()
                except PermissionError as err:
                    raise BagError(f"{err.filename or display}: permission denied") from None
                except Exception as err:  # rosbags raises many types
                    files = storage_files(display)
                    if display.is_dir() and _metadata_problem(err) and files:
                        # A broken metadata.yaml beside intact storage files: read those.
                        self._warn(f"{display / 'metadata.yaml'}: unusable ({one_line(err)}); reading "
                                   + ", ".join(f.name for f in files) + " directly")
                        sources[:0] = files
                        continue
                    self._open_without_rosbags(summary, err)
                    continue
                self._readers.append(reader)
                summary.topics = {
                    name: (info.msgtype or "mixed types", info.msgcount)
                    for name, info in reader.topics.items()
                }
                summary.message_count = reader.message_count
                if summary.message_count:
                    summary.start_ns, summary.end_ns = reader.start_time, reader.end_time
                summary.mcaps = [McapFile(f) for f in storage_files(source) if f.suffix == ".mcap"]
                summary.counts_from = "metadata.yaml" if source.is_dir() else "the MCAP summary"
                self.bags.append(summary)
            self._validate()
        except PermissionError as err:  # a folder on the way that cannot be entered
            self.close()
            raise BagError(f"{err.filename or self._where()}: permission denied") from None
        except BaseException:
            self.close()
            raise
        starts = [b.start_ns for b in self.bags if b.start_ns is not None]
        self._set_start(min(starts) if starts else None)

    def _workdir(self) -> Path:
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="axbycz_bag_")
        return Path(self._tmp.name)

    def _open_without_rosbags(self, summary: BagSummary, err: BaseException) -> None:
        """rosbags cannot open a source: read its MCAP files directly, or salvage its .db3."""
        source = summary.source or summary.path
        files = storage_files(source)
        if files and all(f.suffix == ".mcap" for f in files):
            summary.mcaps = [McapFile(f) for f in files]  # "not an MCAP file" fails here
            problems = [f"{m.path.name}: {m.summary_problem}" for m in summary.mcaps if m.counts is None]
            if problems:
                summary.recovering = True
                self._warn(f"{summary.path}: MCAP index unreadable ({'; '.join(problems)}); reading the file "
                           "record by record, skipping what is damaged")
            else:
                for m in summary.mcaps:
                    assert m.counts is not None
                    types = dict(reversed(m.channels.values()))  # the first channel's type of each topic
                    for topic, typ in types.items():
                        n = summary.topics.get(topic, (typ, 0))[1]
                        summary.topics[topic] = (typ, n + m.counts.get(topic, 0))
                    summary.message_count += sum(m.counts.values())
                starts = [m.start_ns for m in summary.mcaps if m.start_ns is not None]
                ends = [m.end_ns for m in summary.mcaps if m.end_ns is not None]
                if starts:
                    summary.start_ns, summary.end_ns = min(starts), max(ends)
                summary.counts_from = "the MCAP summary"
                self._warn(f"{summary.path}: rosbags cannot open it ({one_line(err)}); the MCAP data itself is "
                           "intact and is read directly")
            self.bags.append(summary)
            self._readers.append(None)
            return
        damaged_db3 = "malformed" in str(err) or "not a database" in str(err)
        if not files or not damaged_db3:
            raise BagError(f"{summary.path}: cannot read bag: {one_line(err)}") from None
        for f in files:
            if f.suffix == ".db3":
                try:
                    Db3Salvage(f)  # fails now, naming the file, if hopeless
                except BagError as bad:
                    raise BagError(
                        f"{bad} (rosbags: {one_line(err)}; truncated or corrupted sqlite file?)"
                    ) from None
        self._warn(
            f"{summary.path}: sqlite database damaged ({one_line(err)}); reading what is intact, in "
            "recording order"
        )
        summary.recovering = True
        listed = listed_counts(source)
        if listed:
            summary.topics, summary.counts_from, summary.listed = listed, "metadata.yaml", True
        self.bags.append(summary)
        self._readers.append(None)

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
        recovering = any(b.recovering for b in self.bags)
        if indexed and not recovering and all(b.message_count == 0 for b in indexed):
            what = "the bag is empty" if len(indexed) == 1 else "every bag is empty"
            raise BagError(f"{self._where()}: {what} (no messages)")
        for b in indexed:
            wrong = [(key, b.topics[topic][0]) for key, topic in self.topics.items()
                     if topic in b.topics and b.topics[topic][0] != POSE_STAMPED]
            if wrong:
                text = "; ".join(f"topic {self._label(key)} has type {typ}" for key, typ in wrong)
                hint = ""
                if any(typ == "tf2_msgs/msg/TFMessage" for _, typ in wrong):
                    hint = (" (tf2_msgs/msg/TFMessage is a /tf stream of transforms: this replay reads one "
                            "PoseStamped topic per pose; record those, or name them in the params file)")
                raise BagError(f"{b.path}: {text}, expected {POSE_STAMPED}{hint}")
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
                known = a.start_ns is not None and b.start_ns is not None
                if known and a.start_ns < b.end_ns and b.start_ns < a.end_ns:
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
                with contextlib.suppress(Exception):  # closing a failed reader must not mask
                    reader.close()
        self._readers = []
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def check_complete(self) -> None:
        """After iterating: warn about messages the indexes list but the read did not find;
        BagError when a topic never appeared (damaged sources) or nothing decoded."""
        self._check_shortfall()
        undecodable = sum(self.undecodable.values())
        if sum(self.counts.values()) == 0 and undecodable:
            raise BagError(
                f"{self._where()}: none of the {undecodable} messages on the pose topics decodes as "
                f"{POSE_STAMPED} ({self._first_bad}); the input, not the motion, is at fault"
            )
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

    def _check_shortfall(self) -> None:
        """Fewer messages read than the summary / metadata.yaml lists is never silent."""
        if self.start is not None or self.end is not None:
            return  # a window reads only part of the bag by design
        for b in self.bags:
            if b.recovering and not b.listed:
                continue
            want = {t: b.topics[t][1] for t in self.topics.values() if t in b.topics}
            total = sum(want.values())
            got = sum(b.read.get(t, 0) for t in want)
            self.expected_total += total
            if got >= total:
                continue
            self.lost += total - got
            per = ", ".join(f"{t} {b.read.get(t, 0)} of {n}" for t, n in want.items() if b.read.get(t, 0) < n)
            ranges = [(loss.start_ns, loss.end_ns) for m in b.mcaps for loss in m.losses
                      if loss.start_ns is not None]
            if ranges:
                where = "; log time lost: " + ", ".join(
                    f"{self._rel(lo)} to " + (self._rel(hi) if hi is not None else "the end")
                    for lo, hi in ranges[:5]) + (f" and {len(ranges) - 5} more" if len(ranges) > 5 else "")
            else:
                where = ""
            self._warn(
                f"{b.path}: read {got} of the {total} pose messages {b.counts_from} lists: "
                f"{total - got} lost ({per}){where}"
            )

    # -- iterate -----------------------------------------------------------------------
    def __iter__(self) -> Iterator[tuple[str, Any, int]]:
        gens = []
        for summary, reader in zip(self.bags, self._readers):
            if summary.mcaps:
                gens.extend(self._from_mcap(summary, m, reader) for m in summary.mcaps)
            elif reader is None:
                gens.extend(self._recovered(summary, p) for p in storage_files(summary.source or summary.path))
            else:
                gens.append(self._indexed(summary, reader))
        if len(gens) == 1:
            yield from gens[0]
        else:
            yield from heapq.merge(*gens, key=lambda item: item[2])

    def _wanted(self, path: Path) -> Callable[[str, str], bool]:
        by_topic = self._by_topic

        def wanted(topic: str, typ: str) -> bool:
            self.seen_topics[topic] = typ
            key = by_topic.get(topic)
            if key is None:
                return False
            if typ != POSE_STAMPED:
                raise BagError(f"{path}: topic {self._label(key)} has type {typ}, expected {POSE_STAMPED}")
            return True

        return wanted

    def _bad_message(self, path: Path, key: str, topic: str, t_ns: int, raw: bytes, err: BaseException,
                     decode: Callable[[bytes, str], Any]) -> Any:
        """A message that did not decode: a zstd-compressed one (message-mode compression
        read without its metadata.yaml) is decompressed; else it is dropped and counted."""
        if bytes(raw[:4]) == _ZSTD_MAGIC:
            try:
                item = decode(decompress_zstd(raw), topic)
            except Exception:
                pass
            else:
                if not self._zstd_warned:
                    self._zstd_warned = True
                    self._warn(f"{path}: messages on {topic} are zstd-compressed (message compression; "
                               "metadata.yaml missing?): decompressed")
                return item
        if self._builtin is None:
            self._builtin = self._decoder(None)
        if decode is not self._builtin:
            # The bag's own definition of the type is unusable (an empty schema text, say):
            # the built-in PoseStamped decodes it when the bytes are a standard one.
            try:
                item = self._builtin(raw, topic)
            except Exception:
                pass
            else:
                if topic not in self._builtin_topics:
                    self._builtin_topics.add(topic)
                    self._warn(f"{path}: the bag's definition of {POSE_STAMPED} on {topic} does not decode its "
                               f"messages ({one_line(err)}); decoded with the built-in definition")
                return item
        self.undecodable[key] += 1
        if self.undecodable[key] == 1:
            if self._first_bad is None:
                self._first_bad = f"first on {topic}: {one_line(err)}"
            self._warn(
                f"{path}: undecodable message on {topic} {self._rel(t_ns)} into "
                f"the recording dropped ({one_line(err)}); further ones are counted"
            )
        return None

    def _from_mcap(self, summary: BagSummary, mfile: McapFile, reader: Any) -> Iterator[tuple[str, Any, int]]:
        """The pose messages of one MCAP file through `mcap_read` (damage skipped, reported)."""
        decode = self._decoder(reader)
        by_topic = self._by_topic
        counts = self.counts
        n, last_ns = 0, None
        filter_here = self.start_ns is None  # no summary: the first message met starts the recording
        if filter_here:
            it = mfile.messages(self._wanted(mfile.path))
        else:
            lo, hi = self.window
            it = mfile.messages(self._wanted(mfile.path), lo, hi)
        for topic, t_ns, raw in it:
            if filter_here:
                if self.start_ns is None:
                    self._set_start(t_ns)
                lo, hi = self.window
                if (lo is not None and t_ns < lo) or (hi is not None and t_ns >= hi):
                    continue
            key = by_topic[topic]
            try:
                item = decode(raw, topic)
            except Exception as err:
                item = self._bad_message(mfile.path, key, topic, t_ns, raw, err, decode)
                if item is None:
                    continue
            counts[key] += 1
            n += 1
            last_ns = t_ns
            yield key, item, t_ns
        for topic, k in mfile.read_counts.items():
            summary.read[topic] = summary.read.get(topic, 0) + k
        self._report_losses(mfile, n, last_ns)

    def _report_losses(self, mfile: McapFile, n: int, last_ns: int | None) -> None:
        if mfile.losses:
            self.damaged = True
        for loss in mfile.losses[:5]:
            if loss.end_ns is None and loss is mfile.losses[-1] and loss.reason.endswith("(truncated)"):
                when = f", the last one {self._rel(last_ns)} into the recording" if last_ns is not None else ""
                self._warn(f"{mfile.path}: stopped at byte {loss.offset} of {mfile.size}: {loss.reason}; "
                           f"replayed the {n} pose messages before that point{when}")
                continue
            span = ""
            if loss.start_ns is not None:
                span = f", log time {self._rel(loss.start_ns)} to " + (
                    self._rel(loss.end_ns) if loss.end_ns is not None else "the end")
            self._warn(f"{mfile.path}: damaged at byte {loss.offset} of {mfile.size}: {loss.reason}; "
                       f"what is damaged there is skipped{span}")
        if len(mfile.losses) > 5:
            self._warn(f"{mfile.path}: {len(mfile.losses) - 5} more damaged parts skipped")
        if mfile.disorder:
            self._warn(f"{mfile.path}: {mfile.disorder} messages out of log-time order in a file without an "
                       "index: replayed in file order")

    def _decoder(self, reader: Any) -> Callable[[bytes, str], Any]:
        """raw bytes -> message (or PoseInput when ``poses``): the struct decoder when the
        bag's PoseStamped is the standard one, else rosbags' deserializer."""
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
        except Exception:  # a type missing from the store: no fast path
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
        """The pose messages of a .db3 source through rosbags; damage met mid-file hands
        over to the page-by-page salvage for the rest of the recording."""
        conns = [c for c in reader.connections if c.topic in self._by_topic]
        if not conns:
            return
        decode = self._decoder(reader)
        if not getattr(reader, "is2", True):  # a ROS 1 bag: ROS 1 serialization, rosbags decodes it
            des, poses = reader.deserialize, self.poses

            def decode(raw: bytes, topic: str) -> Any:
                msg = des(raw, POSE_STAMPED)
                return pose_input_from_msg(msg) if poses else msg
        by_topic = self._by_topic
        counts, read = self.counts, summary.read
        lo, hi = self.window
        it = reader.messages(connections=conns, start=lo, stop=hi)
        last_ns = None
        while True:
            try:
                conn, t_ns, raw = next(it)
            except StopIteration:
                return
            except Exception as err:  # damage found mid-file
                where = f"after {self._rel(last_ns)} of the recording" if last_ns is not None else "at the start"
                self._warn(
                    f"{summary.path}: sqlite read failed {where} ({sum(counts.values())} pose messages "
                    f"read so far): {one_line(err)}; reading the rest from the intact pages"
                )
                self.damaged = True
                for p in storage_files(summary.source or summary.path):
                    yield from self._recovered(summary, p, after=last_ns)
                return
            topic = conn.topic
            key = by_topic[topic]
            read[topic] = read.get(topic, 0) + 1
            try:
                msg = decode(raw, topic)
            except Exception as err:  # one bad message is dropped, counted
                msg = self._bad_message(summary.path, key, topic, t_ns, raw, err, decode)
                if msg is None:
                    continue
            counts[key] += 1
            last_ns = t_ns
            yield key, msg, t_ns

    def _recovered(self, summary: BagSummary, path: Path, after: int | None = None,
                   ) -> Iterator[tuple[str, Any, int]]:
        """The intact messages of a damaged .db3, ending with a warning saying what was read
        (``after``: only those later than this log time, the rest was read already)."""
        source = Db3Recovery(path)
        decode = self._decoder(None)
        by_topic = self._by_topic
        n = 0
        last_ns = None
        for topic, t_ns, raw in source.messages(self._wanted(path)):
            if after is not None and t_ns <= after:
                continue
            key = by_topic[topic]
            summary.read[topic] = summary.read.get(topic, 0) + 1
            if self.start_ns is None:
                # No index: the first message met defines the start of the recording.
                self._set_start(t_ns)
            lo, hi = self.window
            if (lo is not None and t_ns < lo) or (hi is not None and t_ns >= hi):
                continue
            try:
                item = decode(raw, topic)
            except Exception as err:  # counted like in the indexed path
                item = self._bad_message(path, key, topic, t_ns, raw, err, decode)
                if item is None:
                    continue
            self.counts[key] += 1
            n += 1
            last_ns = t_ns
            yield key, item, t_ns
        when = f", the last one {self._rel(last_ns)} into the recording" if last_ns else ""
        warning = source.end_warning(n, when)
        if warning is not None:
            self._warn(warning)
