"""Bag input for the offline replay: `PoseBagReader`.

Owns: opening what a BAG argument names -- rosbag2 folders (metadata.yaml, MCAP or sqlite3
storage, split or compressed), bare .mcap / .db3 / .mcap.zstd / .db3.zstd files, a folder
whose recording was never closed, ROS 1 .bag files -- through rosbags, with the fallbacks
when rosbags refuses an intact file (a broken metadata.yaml: its storage files are read;
an MCAP rosbags cannot open: `mcap_read` reads it); validating the three pose topics (one
line naming every missing or mistyped topic, empty bags, unreadable files); merging the
per-file streams of `bag_stream` by log time (memory stays flat); which files of a bag
folder are read (those its metadata.yaml lists; a split with missing or empty files file by
file, each gap named; a metadata.yaml that disagrees with its intact files said, the files
trusted); the report of the damaged payloads `pose_checks` kept out; and, after the read,
the count shortfall: fewer messages read than the MCAP summary or metadata.yaml lists is
warned with both numbers and the log time lost, and kept in ``lost`` / ``damaged`` for
the caller's exit decision. Writing bags is `bag_writer`.

Messages come out as objects with PoseStamped's attribute layout (``header.stamp.sec``,
``pose.orientation.w``...) -- rosbags' own deserialized messages or a struct-decoded twin
with bit-identical values -- or, with ``poses=True`` (the replay's hot path), directly as
the `msgs.PoseInput` that `msgs.pose_input_from_msg` makes of them.
"""
from __future__ import annotations

import contextlib
import heapq
import os
import sqlite3
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from rosbags.highlevel import AnyReader

from axbycz_calib.io.bag_files import (
    BagError,
    Db3Salvage,
    ListedFile,
    decompressed_copy,
    listed_counts,
    listed_files,
    one_line,
    storage_files,
    storage_sources,
    wal_copy,
)
from axbycz_calib.io.bag_stream import BagSummary, PoseStreams
from axbycz_calib.io.cdr import POINT_STAMPED, POSE_STAMPED, POSE_TYPES, TF_MESSAGE_TYPES, typestore
from axbycz_calib.io.mcap_read import McapFile
from axbycz_calib.io.pose_checks import PayloadChecks


class _DefaultTypestore:
    """The ROS 2 Jazzy typestore (`cdr.typestore`) as AnyReader's default, built only when
    a bag without type definitions needs it (building it takes ~0.1 s)."""

    def __getattr__(self, name: str) -> Any:
        return getattr(typestore(), name)


def _metadata_problem(err: BaseException) -> bool:
    """Whether rosbags failed on a bag folder's metadata.yaml (not on its storage files)."""
    text = str(err)
    return "metadata" in text.lower() or "yaml" in text.lower()


def _metadata_words(folder: Path, err: BaseException) -> str:
    """Why rosbags refused a metadata.yaml, in a user's words."""
    try:
        version = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["version"]
    except Exception:
        version = None
    if isinstance(version, int) and version < 2:
        return f"version {version}, which rosbags cannot read ({one_line(err)})"
    return f"unusable ({one_line(err)})"


__all__ = [
    "POSE_STAMPED",
    "BagError",
    "BagSummary",
    "PoseBagReader",
]


def file_topics(source: Path) -> dict[str, tuple[str, int]] | None:
    """topic -> (type, message count) as a bag folder's storage files themselves hold them
    (the MCAP summaries, the .db3 topics and messages tables), to check metadata.yaml by;
    None when some file does not say (no MCAP summary statistics, an unreadable .db3)."""
    out: dict[str, tuple[str, int]] = {}
    for f in storage_files(source):
        if f.suffix == ".mcap":
            m = McapFile(f)
            if m.counts is None:
                return None
            types = dict(reversed(m.channels.values()))
            pairs = [(t, types.get(t, "unknown type"), n) for t, n in m.counts.items()]
        else:
            try:
                con = sqlite3.connect(f"file:{f}?immutable=1", uri=True)
                try:
                    pairs = con.execute("SELECT t.name, t.type, count(m.id) FROM topics t LEFT JOIN messages m "
                                        "ON m.topic_id = t.id GROUP BY t.id").fetchall()
                finally:
                    con.close()
            except sqlite3.Error:
                return None
        for topic, typ, n in pairs:
            out[str(topic)] = (str(typ), out.get(str(topic), ("", 0))[1] + int(n))
    return out


def _describe_topics(topics: Mapping[str, tuple[str, int]]) -> str:
    if not topics:
        return "no topics"
    return ", ".join(f"{name} [{typ}, {count} msgs]" for name, (typ, count) in sorted(topics.items()))



class PoseBagReader(PoseStreams):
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
        types: Mapping[str, str] | None = None,
        optional: Sequence[str] = (),
        census: bool = False,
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
        self.damage_note: str | None = None  # the first damage met, in one phrase
        self._first_bad: str | None = None
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self._zstd_warned = False
        self._builtin: Callable[[bytes, str], Any] | None = None  # decoder of the built-in type
        self._builtin_topics: set[str] = set()
        # per key the accepted type ("auto": any pose type; keys "tf" and
        # "tf_static" take TFMessage and yield transform tuples), and the type each topic has
        self.pinned = {k: (types or {}).get(k, "auto") for k in self.topics}
        self.optional = set(optional)
        self.census = census  # listing a bag (--info): an empty bag is no error
        self.types: dict[str, str] = {}
        # folders read file by file (see _split_folder): folder -> its missing / empty files
        self._parts: dict[Path, list[tuple[ListedFile, str]]] = {}
        self._part_of: dict[Path, Path] = {}
        self.checks = PayloadChecks()  # damaged payloads kept out, per stream
        self.gaps: list[str] = []  # the missing / empty files, each with the log time it covered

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
        default_store: Any = _DefaultTypestore()  # a Typestore to AnyReader
        try:
            sources = [s for p in self.paths for s in storage_sources(p, self._warn)]
            while sources:
                display = sources.pop(0)
                parts = self._split_folder(display) if display.is_dir() and display not in self._parts else None
                if parts is not None:
                    sources[:0] = parts
                    continue
                source = wal_copy(decompressed_copy(display, self._workdir, self._warn), self._workdir, self._warn)
                summary = BagSummary(display, source=source, part_of=self._part_of.get(display))
                try:
                    reader = AnyReader([source], default_typestore=default_store)
                    reader.open()
                except PermissionError as err:
                    raise BagError(f"{err.filename or display}: permission denied") from None
                except Exception as err:  # rosbags raises many types
                    files = storage_files(display)
                    if display.is_dir() and _metadata_problem(err) and files:
                        # A broken metadata.yaml beside intact storage files: read those.
                        self._warn(f"{display / 'metadata.yaml'}: {_metadata_words(display, err)}; reading "
                                   + ", ".join(f.name for f in files) + " directly")
                        sources[:0] = files
                        continue
                    self._open_without_rosbags(summary, err)
                    continue
                summary.topics = {
                    name: (info.msgtype or "mixed types", info.msgcount)
                    for name, info in reader.topics.items()
                }
                if display.is_dir() and self._mistyped_in_metadata(summary):
                    reader.close()
                    sources[:0] = storage_files(display)
                    continue
                self._readers.append(reader)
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
        self.gaps = [self._gap(f, kind) for gaps in self._parts.values() for f, kind in gaps]

    def _gap(self, f: ListedFile, kind: str) -> str:
        """A missing or empty file of a bag folder, with the log time it covered."""
        span = (f", log time {self._rel(f.start_ns)} to {self._rel(f.end_ns)}"
                if f.start_ns is not None and f.end_ns is not None else "")
        return f"{f.name} ({kind}{span})"

    def _split_folder(self, folder: Path) -> list[Path] | None:
        """The files of a bag folder to read one by one, when its metadata.yaml lists files
        that are missing or empty (read what is there) or .db3 files out of time order
        (merged by log time); None when the folder is read as a whole."""
        listed = listed_files(folder)
        if not listed:
            return None
        present, gaps = [], []
        for f in listed:
            path = folder / f.name
            size = path.stat().st_size if path.is_file() else None
            if size:
                present.append(path)
            else:
                gaps.append((f, "missing" if size is None else "empty (0 bytes)"))
        starts = [f.start_ns for f in listed if f.name.endswith(".db3") and f.start_ns is not None]
        disordered = starts != sorted(starts)
        if not gaps and not disordered:
            return None
        if not present:
            raise BagError(f"{folder}: every storage file metadata.yaml lists is missing or empty: "
                           + ", ".join(f"{f.name} ({kind})" for f, kind in gaps))
        if gaps:
            self._warn(f"{folder}: " + "; ".join(f"{f.name} is {kind}" for f, kind in gaps)
                       + f" (metadata.yaml lists {len(listed)} files): reading the other {len(present)}")
            self.damaged = True
            self.damage_note = self.damage_note or f"{folder}: " + ", ".join(
                f"{f.name} {kind}" for f, kind in gaps)
        if disordered:
            self._warn(f"{folder}: metadata.yaml lists its .db3 files out of time order: they are merged by log time")
        self._parts[folder] = gaps
        for p in present:
            self._part_of[p] = folder
        return present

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
                listed = listed_counts(source)
                if listed:  # the folder's metadata.yaml says what the recording held
                    summary.topics, summary.counts_from, summary.listed = listed, "metadata.yaml", True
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
                self._warn(f"{summary.path}: rosbags cannot open it ({one_line(err)}); its chunk index is "
                           "readable: read chunk by chunk directly")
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
            "log-time order"
        )
        summary.recovering = True
        self.damaged = True
        self.damage_note = self.damage_note or f"{summary.path}: sqlite database damaged ({one_line(err)})"
        listed = listed_counts(source)
        if listed:
            summary.topics, summary.counts_from, summary.listed = listed, "metadata.yaml", True
        self.bags.append(summary)
        self._readers.append(None)

    def _trust_files(self, b: BagSummary) -> bool:
        """metadata.yaml lists other counts (or types) than the intact storage files hold:
        the files are trusted (``b.topics`` becomes theirs) and the disagreement said.
        False when the files do not tell or agree with metadata.yaml."""
        files = file_topics(b.source or b.path)
        if files is None:
            return False
        diff = [f"{t}: {typ} x {n} in metadata.yaml, {files[t][0]} x {files[t][1]} in the files"
                for t, (typ, n) in sorted(b.topics.items()) if t in files and files[t] != (typ, n)]
        if not diff:
            return False
        self._warn(f"{b.path / 'metadata.yaml'} disagrees with the bag's storage files ({'; '.join(diff)}); "
                   "the files are intact and trusted")
        b.topics = {t: files.get(t, v) for t, v in b.topics.items()}
        b.counts_from = "its storage files"
        return True

    def _mistyped_in_metadata(self, b: BagSummary) -> bool:
        """A pose topic whose type metadata.yaml gives wrong while its storage files give
        one the stream takes: said, and True (the files are then read directly)."""
        wrong = [(k, t) for k, t in self.topics.items() if t in b.topics and not self.accepts(k, b.topics[t][0])]
        if not wrong:
            return False
        files = file_topics(b.source or b.path)
        if files is None or not all(t in files and self.accepts(k, files[t][0]) for k, t in wrong):
            return False
        self._warn(f"{b.path / 'metadata.yaml'} disagrees with the bag's storage files ("
                   + "; ".join(f"{t}: {b.topics[t][0]} in metadata.yaml, {files[t][0]} in the files" for _, t in wrong)
                   + "); the files are trusted: reading " + ", ".join(f.name for f in storage_files(b.path))
                   + " directly")
        return True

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
        if indexed and not recovering and not self.census and all(b.message_count == 0 for b in indexed):
            what = "the bag is empty" if len(indexed) == 1 else "every bag is empty"
            raise BagError(f"{self._where()}: {what} (no messages)")
        for b in indexed:
            wrong = [(key, b.topics[topic][0]) for key, topic in self.topics.items()
                     if topic in b.topics and not self.accepts(key, b.topics[topic][0])]
            if wrong:
                text = "; ".join(f"topic {self._label(key)} has type {typ}" for key, typ in wrong)
                hint = ""
                if any(typ in TF_MESSAGE_TYPES for _, typ in wrong):
                    hint = (" (tf2_msgs/msg/TFMessage is a /tf stream of transforms: set <stream>_source: tf "
                            "and the <stream>_tf_parent / _tf_child frames; axbycz_offline --info BAG lists them)")
                if any(typ == POINT_STAMPED for _, typ in wrong):
                    hint = " (a tracker that measures a point: set tracker_type: point)"
                raise BagError(f"{b.path}: {text}, expected {self.expected(wrong[0][0])}{hint}")
            for topic in self.topics.values():
                if topic in b.topics:
                    self.types[topic] = b.topics[topic][0]
        if any(b.recovering for b in self.bags):
            return  # topics of a damaged file are only known while reading it
        for key, topic in self.topics.items():
            if not any(topic in b.topics for b in indexed) and key not in self.optional:
                have = _describe_topics({n: v for b in indexed for n, v in b.topics.items()})
                raise BagError(
                    f"{self._where()}: no topic {self._label(key)} in the bag; it has: {have}"
                )
        for key, topic in self.topics.items():
            if sum(b.topics.get(topic, ("", 0))[1] for b in indexed) == 0 and key not in self.optional:
                raise BagError(f"{self._where()}: topic {self._label(key)} has no messages")
        full = [b for b in indexed if all(t in b.topics for t in self.topics.values())]
        for i, a in enumerate(full):
            for b in full[i + 1 :]:
                if (a.start_ns is not None and a.end_ns is not None and b.start_ns is not None
                        and b.end_ns is not None and a.start_ns < b.end_ns and b.start_ns < a.end_ns):
                    self._warn(
                        f"{a.path} and {b.path} overlap in time and both carry all three "
                        "pose topics; they are merged by log time as `ros2 bag play` would"
                    )

    def accepts(self, key: str, typ: str) -> bool:
        """Whether stream `key` takes a topic of type `typ`."""
        if key in ("tf", "tf_static"):
            return typ in TF_MESSAGE_TYPES
        pin = self.pinned.get(key, "auto")
        return typ in POSE_TYPES if pin == "auto" else typ == f"geometry_msgs/msg/{pin}"

    def expected(self, key: str) -> str:
        """The type(s) stream `key` takes, in words."""
        if key in ("tf", "tf_static"):
            return " or ".join(TF_MESSAGE_TYPES)
        pin = self.pinned.get(key, "auto")
        if pin == "PointStamped":
            return f"{POINT_STAMPED} (tracker_type: point)"
        return " or ".join(POSE_TYPES) if pin == "auto" else f"geometry_msgs/msg/{pin} ({key} msg_type)"

    @property
    def expected_count(self) -> int | None:
        """Messages on the selected topics per the bags' indexes (None when unknown)."""
        if any(b.recovering for b in self.bags):
            return None
        return sum(b.topics.get(t, ("", 0))[1] for b in self.bags for t in self.topics.values())

    def tf_static(self) -> list[Any]:
        """Every TransformStamped recorded on /tf_static in the open bags, in log-time order
        (a recorder has them once near the start: they are latched). Bags read by the damage
        recovery contribute none."""
        out: list[Any] = []
        for reader in self._readers:
            if reader is None:
                continue
            conns = [c for c in reader.connections if c.topic == "/tf_static" and c.msgtype in TF_MESSAGE_TYPES]
            for conn, _, raw in reader.messages(connections=conns) if conns else ():
                out.extend(reader.deserialize(raw, conn.msgtype).transforms)
        return out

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
        for key, topic in self.topics.items():
            n = self.checks.total(key)
            if n:
                self.damaged = True
                self.damage_note = self.damage_note or f"{self._where()}: {n} damaged payloads on {topic}"
                self._warn(f"{self._where()}: kept out {n} implausible poses on {topic} ({self.checks.reasons(key)}), "
                           f"log time {self._rel(self.checks.first[key])} to {self._rel(self.checks.last[key])}: "
                           "damaged payloads, not recorded poses")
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
            if topic not in known and key not in self.optional:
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
        for folder, gaps in self._parts.items():
            phrases = [self._gap(f, kind) for f, kind in gaps]
            listed = listed_counts(folder)
            want = {t: listed[t][1] for t in self.topics.values() if t in listed}
            parts = [b for b in self.bags if b.part_of == folder]
            read = {t: sum(b.read.get(t, 0) for b in parts) for t in want}
            self._shortfall(folder, want, read, "metadata.yaml", [],
                            "; missing: " + ", ".join(phrases) if phrases else "")
        for b in self.bags:
            if (b.recovering and not b.listed) or b.part_of is not None:
                continue
            want = {t: b.topics[t][1] for t in self.topics.values() if t in b.topics}
            if (not b.recovering and b.counts_from == "metadata.yaml"
                    and any(b.read.get(t, 0) < n for t, n in want.items()) and self._trust_files(b)):
                want = {t: b.topics[t][1] for t in self.topics.values() if t in b.topics}
            ranges = [(loss.start_ns, loss.end_ns) for m in b.mcaps for loss in m.losses
                      if loss.start_ns is not None]
            self._shortfall(b.path, want, b.read, b.counts_from, ranges, "")

    def _shortfall(self, path: Path, want: Mapping[str, int], read: Mapping[str, int], counts_from: str,
                   ranges: Sequence[tuple[int, int | None]], gaps: str) -> None:
        """Warn of the messages ``want`` lists per topic that were not ``read``."""
        total = sum(want.values())
        got = sum(read.get(t, 0) for t in want)
        self.expected_total += total
        if got >= total:
            return
        self.lost += total - got
        per = ", ".join(f"{t} {read.get(t, 0)} of {n}" for t, n in want.items() if read.get(t, 0) < n)
        if ranges:
            where = "; log time lost: " + ", ".join(
                f"{self._rel(lo)} to " + (self._rel(hi) if hi is not None else "the end")
                for lo, hi in ranges[:5]) + (f" and {len(ranges) - 5} more" if len(ranges) > 5 else "")
        else:
            where = ""
        self._warn(
            f"{path}: read {got} of the {total} pose messages {counts_from} lists: "
            f"{total - got} lost ({per}){where}{gaps}"
        )

    # -- iterate -----------------------------------------------------------------------
    def __iter__(self) -> Iterator[tuple[str, Any, int]]:
        gens: list[Iterator[tuple[str, Any, int]]] = []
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
