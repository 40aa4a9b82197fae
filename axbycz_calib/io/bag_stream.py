"""The per-file message streams of `bag.PoseBagReader`: `PoseStreams` and `BagSummary`.

Owns: turning one storage file's raw messages into the reader's ``(key, message or
PoseInput, log time)`` items -- an MCAP file through `mcap_read.McapFile`, a .db3 through
rosbags (handing over to `bag_files.Db3Recovery` when damage is met mid-file), a damaged
.db3 through the salvage alone -- with the decoder choice (io.cdr's struct decoder,
checked against rosbags + msgs on the first message of every topic, else rosbags'), the
built-in PoseStamped for a bag whose own definition is unusable, zstd-compressed message
payloads, ROS 1 bags, and the warnings for undecodable messages and damaged parts.
Opening, validating and the count shortfall are `bag.PoseBagReader`'s (a mixin: the
split keeps each module under 500 lines).
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from axbycz_calib.data.msgs import POSE_INPUT_FROM_MSG, pose_input_from_msg, tf_transforms_from_msg
from axbycz_calib.io.bag_files import BagError, Db3Recovery, one_line, storage_files
from axbycz_calib.io.cdr import (
    POSE_INPUT_FROM_CDR,
    POSE_STAMPED,
    TF_MESSAGE_TYPES,
    decode_pose_stamped,
    pose_input_from_cdr,
    same_input,
    same_pose,
    standard_rihs01,
    tf_transforms_from_cdr,
    typestore,
)
from axbycz_calib.io.mcap_read import McapFile, decompress_zstd
from axbycz_calib.io.pose_checks import (
    POSITION_LIMIT,
    QUAT_FAR_HI2,
    QUAT_FAR_LO2,
    REASONS,
    STAMP_JUMP_S,
    PayloadChecks,
)

__all__ = ["BagSummary", "PoseStreams"]

_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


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
    part_of: Path | None = None  # the bag folder this file belongs to, when read file by file


class PoseStreams:
    """The message streams of `bag.PoseBagReader` (state set up by its ``__init__``)."""

    topics: dict[str, str]
    counts: dict[str, int]
    undecodable: dict[str, int]
    seen_topics: dict[str, str]
    start_ns: int | None
    window: tuple[int | None, int | None]
    fast_decode: bool
    poses: bool
    damaged: bool
    damage_note: str | None
    _by_topic: dict[str, str]
    _first_bad: str | None
    _zstd_warned: bool
    _builtin: Callable[[bytes, str], Any] | None
    _builtin_topics: set[str]
    types: dict[str, str]
    checks: PayloadChecks

    def accepts(self, key: str, typ: str) -> bool:
        raise NotImplementedError

    def expected(self, key: str) -> str:
        raise NotImplementedError

    def _warn(self, text: str) -> None:
        raise NotImplementedError

    def _label(self, key: str) -> str:
        raise NotImplementedError

    def _rel(self, t_ns: int) -> str:
        raise NotImplementedError

    def _set_start(self, start_ns: int | None) -> None:
        raise NotImplementedError

    def _wanted(self, path: Path) -> Callable[[str, str], bool]:
        by_topic = self._by_topic

        def wanted(topic: str, typ: str) -> bool:
            self.seen_topics[topic] = typ
            key = by_topic.get(topic)
            if key is None:
                return False
            if not self.accepts(key, typ):
                raise BagError(f"{path}: topic {self._label(key)} has type {typ}, expected {self.expected(key)}")
            self.types[topic] = typ
            return True

        return wanted

    def _implausible(self) -> Callable[[str, Any, int], bool]:
        """``bad(key, item, log_ns)``: True for a pose that `PayloadChecks` keeps out
        (warned the first time per stream; tf items are not poses: never)."""
        checks = self.checks
        check, pose_keys, poses = checks.check, {k for k in self.topics if k not in ("tf", "tf_static")}, self.poses
        topics, types = self.topics, self.types

        def bad(key: str, item: Any, log_ns: int) -> bool:
            if key not in pose_keys:
                return False
            if not poses:
                item = POSE_INPUT_FROM_MSG[types.get(topics[key], POSE_STAMPED)](item)
            reason = check(key, item, log_ns)
            if reason is None:
                return False
            if checks.total(key) == 1:
                self._warn(f"{self._where()}: implausible pose on {topics[key]} {self._rel(log_ns)} into the "
                           f"recording ({REASONS[reason]}): a damaged payload, kept out; further ones are counted")
            return True

        return bad

    def _where(self) -> str:
        raise NotImplementedError

    def _bad_message(self, path: Path, key: str, topic: str, t_ns: int, raw: bytes, err: BaseException,
                     decode: Callable[[bytes, str], Any]) -> Any:
        """A message that did not decode: a zstd-compressed one (message-mode compression
        read without its metadata.yaml) is decompressed; else it is dropped and counted
        (a .db3 row whose data is an integer or text, too: bad input, not a bug)."""
        bytes_like = isinstance(raw, (bytes, bytearray, memoryview))
        if not bytes_like:
            err = ValueError(f"the row's data is {type(raw).__name__}, not the bytes of a message")
        elif bytes(raw[:4]) == _ZSTD_MAGIC:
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
        if decode is not self._builtin and bytes_like:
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
        bad = self._implausible()
        # The checks' fast accept, inline (the replay's hot path): a pose plainly fine
        # (quaternion norm within 0.1 of 1, stamp within half the jump limit of its
        # stream's offset, finite position) skips `bad`, which judges the rest.
        pose_keys = {k for k in self.topics if k not in ("tf", "tf_static")} if self.poses else set()
        messages = not self.poses
        offset = self.checks.offset
        lo2, hi2, jump, limit = QUAT_FAR_LO2, QUAT_FAR_HI2, STAMP_JUMP_S / 2, POSITION_LIMIT
        kept_out: dict[str, int] = {}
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
                    kept_out[topic] = kept_out.get(topic, 0) + 1
                    continue
            if key in pose_keys:
                stamp, _, (x, y, z), (qx, qy, qz, qw) = item
                ref = offset.get(key)
                if (ref is None or not (lo2 <= qx * qx + qy * qy + qz * qz + qw * qw <= hi2
                                        and -jump <= stamp - t_ns * 1e-9 - ref <= jump
                                        and -limit < x + y + z < limit)) and bad(key, item, t_ns):
                    kept_out[topic] = kept_out.get(topic, 0) + 1
                    continue
            elif messages and bad(key, item, t_ns):  # message objects (not the replay's path)
                kept_out[topic] = kept_out.get(topic, 0) + 1
                continue
            counts[key] += 1
            n += 1
            last_ns = t_ns
            yield key, item, t_ns
        for topic, k in mfile.read_counts.items():  # an undecodable or damaged pose was not read
            summary.read[topic] = summary.read.get(topic, 0) + k - kept_out.get(topic, 0)
        self._report_losses(mfile, n, last_ns)

    def _report_losses(self, mfile: McapFile, n: int, last_ns: int | None) -> None:
        if mfile.losses:
            self.damaged = True
            first = mfile.losses[0]
            if self.damage_note is None:
                self.damage_note = f"{mfile.path} is damaged at byte {first.offset} of {mfile.size}: {first.reason}"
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
        """raw bytes -> item, by the topic's type: PoseStamped as before; the
        other pose types the same way through their own codec; TFMessage -> transform tuples."""
        decoders: dict[str, Callable[[bytes, str], Any]] = {}
        types = self.types

        def decode(raw: bytes, topic: str) -> Any:
            typ = types.get(topic, POSE_STAMPED)
            d = decoders.get(typ)
            if d is None:
                d = decoders[typ] = (self._pose_stamped_decoder(reader) if typ == POSE_STAMPED
                                     else self._typed_decoder(reader, typ))
            return d(raw, topic)

        return decode

    def _typed_decoder(self, reader: Any, typ: str) -> Callable[[bytes, str], Any]:
        """raw bytes -> PoseInput (a pose type; the message when not ``poses``) or transform
        tuples (TFMessage): the struct codec of `cdr`, checked once per topic against rosbags."""
        store = reader.typestore if reader is not None else typestore()
        slow = store.deserialize_cdr
        if typ in TF_MESSAGE_TYPES:
            fast: Callable[[bytes], Any] = tf_transforms_from_cdr

            def reference(raw: bytes, topic: str) -> Any:
                return tf_transforms_from_msg(slow(raw, typ))
        elif self.poses:
            fast = POSE_INPUT_FROM_CDR[typ]
            convert = POSE_INPUT_FROM_MSG[typ]

            def reference(raw: bytes, topic: str) -> Any:
                return convert(slow(raw, typ))
        else:
            return lambda raw, topic: slow(raw, typ)
        if not self.fast_decode:
            return reference
        return _checked(store, typ, fast, reference, operator.eq)

    def _pose_stamped_decoder(self, reader: Any) -> Callable[[bytes, str], Any]:
        """raw bytes -> message (or PoseInput when ``poses``): the struct decoder when the
        bag's PoseStamped is the standard one, else rosbags' deserializer."""
        store = reader.typestore if reader is not None else typestore()
        slow = store.deserialize_cdr
        if self.poses:
            def reference(raw: bytes, topic: str) -> Any:
                return pose_input_from_msg(slow(raw, POSE_STAMPED))

            fast: Callable[[bytes], Any] = pose_input_from_cdr
            same: Callable[[Any, Any], bool] = same_input
        else:
            def reference(raw: bytes, topic: str) -> Any:
                return slow(raw, POSE_STAMPED)

            fast, same = decode_pose_stamped, same_pose
        if not self.fast_decode:
            return reference
        return _checked(store, POSE_STAMPED, fast, reference, same)

    def _indexed(self, summary: BagSummary, reader: Any) -> Iterator[tuple[str, Any, int]]:
        """The pose messages of a .db3 source through rosbags; damage met mid-file hands
        over to the page-by-page salvage for the rest of the recording."""
        conns = [c for c in reader.connections if c.topic in self._by_topic]
        if not conns:
            return
        decode = self._decoder(reader)
        if not getattr(reader, "is2", True):  # a ROS 1 bag: ROS 1 serialization, rosbags decodes it
            des, poses, types = reader.deserialize, self.poses, self.types

            def decode(raw: bytes, topic: str) -> Any:
                typ = types.get(topic, POSE_STAMPED)
                msg = des(raw, typ)
                if typ in TF_MESSAGE_TYPES:
                    return tf_transforms_from_msg(msg)
                return POSE_INPUT_FROM_MSG[typ](msg) if poses else msg
        by_topic = self._by_topic
        counts, read = self.counts, summary.read
        lo, hi = self.window
        it = reader.messages(connections=conns, start=lo, stop=hi)
        bad = self._implausible()
        last_ns = None
        while True:
            try:
                conn, t_ns, raw = next(it)
            except StopIteration:
                return
            except Exception as err:  # damage found mid-file
                where = f"after {self._rel(last_ns)} of the recording" if last_ns is not None else "at the start"
                self.damage_note = self.damage_note or f"{summary.path}: sqlite read failed ({one_line(err)})"
                self._warn(
                    f"{summary.path}: sqlite read failed {where} ({sum(counts.values())} pose messages "
                    f"read so far): {'a corrupt row' if isinstance(err, UnicodeDecodeError) else one_line(err)}; "
                    "reading the rest from the intact pages"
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
                    read[topic] -= 1
                    continue
            if bad(key, msg, t_ns):
                read[topic] -= 1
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
        bad = self._implausible()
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
                    summary.read[topic] -= 1
                    continue
            if bad(key, item, t_ns):
                summary.read[topic] -= 1
                continue
            self.counts[key] += 1
            n += 1
            last_ns = t_ns
            yield key, item, t_ns
        when = f", the last one {self._rel(last_ns)} into the recording" if last_ns else ""
        if after is not None and source.error is None:
            self._warn(f"{path}: read the remaining {n} intact pose messages from its pages{when}")
            return
        warning = source.end_warning(n, when)
        if warning is not None:
            self._warn(warning)


def _checked(store: Any, typ: str, fast: Callable[[bytes], Any], reference: Callable[[bytes, str], Any],
             same: Callable[[Any, Any], bool]) -> Callable[[bytes, str], Any]:
    """The struct decoder `fast` when the bag's `typ` is the standard one (else `reference`,
    rosbags' deserializer), checked once per topic: it must give what `reference` gives."""
    try:
        standard = standard_rihs01(typ) == store.hash_rihs01(typ)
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
            ref = reference(raw, topic)
            if not same(item, ref):
                return ref
            verified.add(topic)
        return item

    return decode
