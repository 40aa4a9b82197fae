"""Fault-tolerant reading of one MCAP file for the replay: `McapFile`.

Owns: the raw (topic, log time, CDR bytes) of an MCAP file in log-time order, read chunk
by chunk from the chunk index when the summary is readable (message indexes are never
needed, so a file written with rosbag2's ``noMessageIndex`` is read completely), or by a
sequential walk of the records when it is not; and every kind of damage met on the way
as a `Loss` (byte offset, log-time range, reason) instead of an exception: a chunk whose
checksum, compression or records are bad is skipped -- after re-synchronising on the
next intact message record inside it -- and the reading goes on with the next chunk; the
chunk a cut file ends in keeps the records before the cut (whole blocks when compressed).
`bag.PoseBagReader` turns the losses and the count shortfall against the summary's
statistics into its warnings.

Memory stays flat: one decompressed chunk at a time (several only where chunks overlap
in time, merged lazily as rosbags does).
"""

from __future__ import annotations

import contextlib
import heapq
import struct
from binascii import crc32
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

try:
    from compression import zstd  # type: ignore[import-not-found]
except ImportError:  # Python < 3.14: the backport rosbags uses
    from backports import zstd

from lz4.frame import LZ4FrameDecompressor
from lz4.frame import decompress as lz4_decompress
from mcap.reader import SeekingReader

from axbycz_calib.io.bag_files import BagError, check_regular_file, one_line

__all__ = ["MCAP_MAGIC", "Loss", "McapFile", "decompress_zstd", "plain_reason"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
# A record bigger than this is garbage, not data (rosbag2 chunks are ~1 MB).
_RECORD_LIMIT = 256 * 2**20
_OP_HEAD = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQ")  # channel id, sequence, log time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_VALID_OPS = frozenset(range(0x01, 0x10))

#: ``wanted(topic, msgtype) -> bool``: told every channel the file declares (it may raise
#: BagError for a pose topic of the wrong type); True keeps that channel's messages.
Wanted = Callable[[str, str], bool]


@dataclass
class Loss:
    """A damaged part of the file: where, which log times it covered (when known), why."""

    offset: int
    reason: str
    start_ns: int | None = None
    end_ns: int | None = None


class _DamageError(Exception):
    """Raised inside chunk parsing: ``reason`` at byte ``offset`` of the file."""

    def __init__(self, offset: int, reason: str) -> None:
        super().__init__(reason)
        self.offset = offset
        self.reason = reason


def decompress_zstd(data: bytes) -> bytes:
    """One zstd frame (chunk compression, or rosbag2's message compression)."""
    return bytes(zstd.decompress(bytes(data)))


def plain_reason(err: BaseException) -> str:
    """What a parsing exception means for a file, in plain words."""
    name = type(err).__name__
    if isinstance(err, (struct.error, EOFError)) or name in ("EndOfFile", "IncompleteRead"):
        return "truncated (a record ends past the end of the file)"
    if isinstance(err, (OverflowError, MemoryError)) or name == "RecordLengthLimitExceeded":
        return "corrupt record length"
    if name == "InvalidMagic":
        return "corrupt footer (no MCAP magic bytes at the end)"
    return one_line(err)


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        return decompress_zstd(data)
    if compression == "lz4":
        return bytes(lz4_decompress(data))
    raise ValueError(f"unsupported chunk compression {compression!r}")


def _decompress_partial(data: bytes, compression: str) -> bytes:
    """What the first part of a compressed chunk cut short decompresses to (whole blocks)."""
    if compression == "":
        return data
    try:
        if compression == "zstd":
            return bytes(zstd.ZstdDecompressor().decompress(bytes(data)))
        if compression == "lz4":
            return bytes(LZ4FrameDecompressor().decompress(bytes(data)))
    except Exception:  # damaged as well as cut: nothing to recover
        return b""
    return b""


def _string(buf: bytes, pos: int) -> tuple[str, int]:
    n = _U32.unpack_from(buf, pos)[0]
    end = pos + 4 + n
    if end > len(buf):
        raise struct.error("string runs past its record")
    return buf[pos + 4 : end].decode("utf-8", "replace"), end


class McapFile:
    """One MCAP file: its channels, the summary's message counts, and its messages.

    ``counts`` is the summary's per-topic message count (None without a readable
    summary); ``read_counts`` what `messages` actually found per wanted topic (before the
    time window); ``losses`` the damage met; ``disorder`` the backward log-time steps of
    an unchunked file (replayed in file order).
    """

    def __init__(self, path: Path) -> None:
        check_regular_file(path)
        self.path = path
        self.size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            what = "empty" if not head else "it does not start with the MCAP magic bytes"
            raise BagError(f"{path}: not an MCAP file ({what})")
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str]] = {}  # id -> (topic, type)
        self.counts: dict[str, int] | None = None
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.chunks: list[tuple[int, int, int]] = []  # (start ns, end ns, record offset)
        self.summary_problem: str | None = None
        self.indexed = False
        self.read_counts: dict[str, int] = {}
        self.losses: list[Loss] = []
        self.disorder = 0
        self._cut: int | None = None  # offset of the chunk the file ends in (no summary)
        self.max_held = 0  # the most chunks decompressed at once (overlapping in log time)
        self._read_summary()

    # -- summary -----------------------------------------------------------------------
    def _read_summary(self) -> None:
        with self.path.open("rb") as f:
            f.seek(max(0, self.size - len(MCAP_MAGIC)))
            tail = f.read()
        if tail != MCAP_MAGIC:
            self.summary_problem = "no MCAP footer at its end (cut short, or the recorder was killed)"
            return
        try:
            with self.path.open("rb") as f:
                summary = SeekingReader(f, record_size_limit=_RECORD_LIMIT).get_summary()
        except Exception as err:  # mcap raises many types on a damaged end
            self.summary_problem = f"summary unreadable: {plain_reason(err)}"
            return
        if summary is None:
            self.summary_problem = "no summary section"
            return
        self.schemas = {i: s.name for i, s in summary.schemas.items()}
        self.channels = {i: (c.topic, self.schemas.get(c.schema_id, "unknown type"))
                         for i, c in summary.channels.items()}
        stats = summary.statistics
        if stats is not None:
            counts: dict[str, int] = {}
            for cid, n in stats.channel_message_counts.items():
                topic = self.channels.get(cid, (f"channel {cid}", ""))[0]
                counts[topic] = counts.get(topic, 0) + n
            self.counts = counts
            if stats.message_count:
                self.start_ns, self.end_ns = stats.message_start_time, stats.message_end_time
        self.chunks = sorted((c.message_start_time, c.message_end_time, c.chunk_start_offset)
                             for c in summary.chunk_indexes)
        # Chunk indexes cover every message only in a chunked file; an unchunked one
        # (messages outside chunks, stats say so) is read sequentially.
        in_chunks = bool(self.chunks) or (stats is not None and stats.message_count == 0)
        self.indexed = in_chunks and (stats is None or stats.chunk_count == len(self.chunks))

    # -- messages ----------------------------------------------------------------------
    def messages(self, wanted: Wanted, lo: int | None = None, hi: int | None = None,
                 ) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time ns, raw CDR) of the wanted channels with lo <= t < hi, in
        log-time order (file order for an unchunked file); damage becomes `losses`."""
        keep: dict[int, str] = {}
        for cid, (topic, typ) in self.channels.items():
            if wanted(topic, typ):
                keep[cid] = topic
        self.read_counts = dict.fromkeys(keep.values(), 0)
        with self.path.open("rb") as f:
            if not self.indexed and self.counts is None:
                self._scan(f, wanted, keep)  # no summary: build the chunk index ourselves
            if self.indexed:
                yield from self._indexed(f, wanted, keep, lo, hi)
            else:
                yield from self._sequential(f, wanted, keep, lo, hi)

    def _scan(self, f: Any, wanted: Wanted, keep: dict[int, str]) -> None:
        """Without a summary: the chunks' time ranges and offsets and the channels, in one
        pass over the file (record framing only, plus the schema and channel records inside
        the chunks). A file with messages outside chunks stays sequential."""
        pos, size = len(MCAP_MAGIC), self.size
        chunks = []
        while pos + 9 <= size:
            f.seek(pos)
            op, length = _OP_HEAD.unpack(f.read(9))
            if op in (0x0F, 0x02):  # data end / footer
                break
            if op == _OP_CHUNK and length <= _RECORD_LIMIT and pos + 9 + length > size >= pos + 9 + 40:
                start, end = struct.unpack("<QQ", f.read(16))
                if start <= end:  # the file ends inside this chunk: its intact records are read
                    chunks.append((start, end, pos))
                    self._cut = pos
                    break
            if op not in _VALID_OPS or pos + 9 + length > size or length > _RECORD_LIMIT:
                nxt = self._framing_damage(f, pos, op, length, max((c[1] for c in chunks), default=None))
                if nxt is None:
                    break
                pos = nxt
                continue
            if op == _OP_MESSAGE:
                return  # messages outside chunks: read in file order
            body = f.read(length)
            if op == _OP_CHUNK and len(body) >= 40:
                start, end = struct.unpack_from("<QQ", body, 0)
                chunks.append((start, end, pos))
                with contextlib.suppress(Exception):  # a damaged chunk is reported when read
                    self._declare_all(body, wanted, keep)
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                with contextlib.suppress(struct.error, UnicodeDecodeError):
                    self._declare(body, 0, op, keep, wanted)
            pos += 9 + length
        self.chunks = sorted(chunks)
        self.indexed = True

    def _declare_all(self, body: bytes, wanted: Wanted, keep: dict[int, str]) -> None:
        """The schema and channel records of one chunk record's body."""
        _, _, size, _ = _CHUNK_HEAD.unpack_from(body, 0)
        compression, pos = _string(body, 28)
        clen = _U64.unpack_from(body, pos)[0]
        raw = _decompress(body[pos + 8 : pos + 8 + clen], compression, size)
        unpack_op = _OP_HEAD.unpack_from
        pos, n = 0, len(raw)
        while pos + 9 <= n:
            op, length = unpack_op(raw, pos)
            if op in (_OP_SCHEMA, _OP_CHANNEL):
                self._declare(raw, pos + 9, op, keep, wanted)
            elif op not in _VALID_OPS:
                return
            pos += 9 + length

    def _indexed(self, f: Any, wanted: Wanted, keep: dict[int, str], lo: int | None, hi: int | None,
                 ) -> Iterator[tuple[str, int, bytes]]:
        chunks = [c for c in self.chunks if (lo is None or c[1] >= lo) and (hi is None or c[0] < hi)]
        # Clusters of chunks overlapping in log time are merged lazily; the usual
        # recording (chunks one after the other) is yielded chunk by chunk. Chunks that
        # only touch (one ends at the log time the next starts at; every chunk, when all
        # messages share one log time) are read one after the other: the order stays
        # the log-time order and one chunk is held at a time.
        i = 0
        while i < len(chunks):
            j, end = i + 1, chunks[i][1]
            while j < len(chunks) and chunks[j][0] < end:
                end = max(end, chunks[j][1])
                j += 1
            self.max_held = max(self.max_held, j - i)
            if j == i + 1:
                for t, _, topic, data in self._chunk(f, chunks[i], wanted, keep, lo, hi):
                    yield topic, t, data
            else:
                srcs = [self._chunk(f, c, wanted, keep, lo, hi, sentinel=True) for c in chunks[i:j]]
                for t, off, topic, data in heapq.merge(*srcs):
                    if off:
                        yield topic, t, data
            i = j

    def _chunk(self, f: Any, chunk: tuple[int, int, int], wanted: Wanted, keep: dict[int, str],
               lo: int | None, hi: int | None, sentinel: bool = False,
               ) -> Iterator[tuple[int, int, str, bytes]]:
        start, end, offset = chunk
        if sentinel:  # loads this chunk only once the merge reaches its start time
            yield start, 0, "", b""
        try:
            f.seek(offset)
            head = f.read(9)
            if len(head) < 9:
                raise _DamageError(offset, "chunk past the end of the file (truncated)")
            op, length = _OP_HEAD.unpack(head)
            if op != _OP_CHUNK or length > _RECORD_LIMIT:
                raise _DamageError(offset, "chunk index points at no chunk record")
            body = f.read(length)
            cut = len(body) < length
            if cut and offset != self._cut:
                raise _DamageError(offset, "file ends in the middle of a chunk (truncated)")
            out = self._chunk_messages(body, offset, wanted, keep, lo, hi, cut)
        except _DamageError as bad:
            self.losses.append(Loss(bad.offset, bad.reason, start, end))
            return
        out.sort(key=_first)
        off = offset + 1
        for t, topic, data in out:
            yield t, off, topic, data

    def _chunk_messages(self, body: bytes, offset: int, wanted: Wanted, keep: dict[int, str],
                        lo: int | None, hi: int | None, cut: bool = False) -> list[tuple[int, str, bytes]]:
        """The wanted messages of one chunk record's body (offset: the record's); ``cut``:
        the file ends inside this chunk, whose intact first records are kept."""
        try:
            start, end, size, crc = _CHUNK_HEAD.unpack_from(body, 0)
            compression, pos = _string(body, 28)
            clen = _U64.unpack_from(body, pos)[0]
            pos += 8
        except (struct.error, UnicodeDecodeError):
            raise _DamageError(offset, "corrupt chunk header") from None
        if cut:
            raw = _decompress_partial(body[pos : pos + clen], compression)
            out: list[tuple[int, str, bytes]] = []
            self._records(raw, keep, wanted, lo, hi, out, (start, end))
            self.losses.append(Loss(offset, "file ends in the middle of a chunk (truncated)",
                                    max((t for t, _, _ in out), default=start), None))
            return out
        if pos + clen > len(body):
            raise _DamageError(offset, f"corrupt chunk: {clen} bytes of records in a {len(body)}-byte record")
        try:
            raw = _decompress(body[pos : pos + clen], compression, size)
        except Exception as err:
            raise _DamageError(offset, f"chunk does not decompress ({compression}: {one_line(err)})") from None
        damaged = None
        if len(raw) != size:
            damaged = f"chunk holds {len(raw)} bytes, its header says {size}"
        elif crc and crc32(raw) != crc:
            damaged = "chunk checksum mismatch"
        out = []
        problem = self._records(raw, keep, wanted, lo, hi, out, (start, end) if damaged else None)
        if damaged or problem:
            # The intact messages of the chunk are kept (the rest is counted as lost by
            # the caller against the summary); the damage is reported either way.
            self.losses.append(Loss(offset, damaged or problem or "", start, end))
        return out

    def _records(self, raw: bytes, keep: dict[int, str], wanted: Wanted, lo: int | None, hi: int | None,
                 out: list[tuple[int, str, bytes]], strict: tuple[int, int] | None) -> str | None:
        """Parse the records of a chunk into ``out``; re-synchronise past damage.
        ``strict`` (a damaged chunk's time range): every message must fall inside it."""
        counts = self.read_counts
        unpack_op, unpack_msg = _OP_HEAD.unpack_from, _MSG_HEAD.unpack_from
        n, pos = len(raw), 0
        problem = None
        while pos < n:
            bad = None
            try:
                op, length = unpack_op(raw, pos)
            except struct.error:
                op, length = 0, 0
                bad = f"truncated record at byte {pos} of the chunk"
            nxt = pos + 9 + length
            if bad is None and (op not in _VALID_OPS or nxt > n):
                bad = (f"corrupt record length at byte {pos} of the chunk" if op in _VALID_OPS
                       else f"invalid record (opcode 0x{op:02x}) at byte {pos} of the chunk")
            if bad is None and op == _OP_MESSAGE:
                if length < 22:
                    bad = f"corrupt record length at byte {pos} of the chunk"
                else:
                    cid, _, t = unpack_msg(raw, pos + 9)
                    if strict is not None and not (strict[0] <= t <= strict[1] and cid in self.channels):
                        bad = f"implausible message record at byte {pos} of the chunk"
                    else:
                        topic = keep.get(cid)
                        if topic is not None:
                            counts[topic] += 1
                            if (lo is None or t >= lo) and (hi is None or t < hi):
                                out.append((t, topic, raw[pos + 31 : nxt]))
            elif bad is None and op in (_OP_SCHEMA, _OP_CHANNEL):
                try:
                    self._declare(raw, pos + 9, op, keep, wanted)
                except (struct.error, UnicodeDecodeError):
                    bad = f"corrupt {'schema' if op == _OP_SCHEMA else 'channel'} record at byte {pos} of the chunk"
            if bad is None:
                pos = nxt
                continue
            problem = problem or bad
            pos = self._resync(raw, pos + 1, strict)
        return problem

    def _resync(self, raw: bytes, pos: int, strict: tuple[int, int] | None) -> int:
        """The next byte offset that starts a plausible message record (or the end)."""
        n = len(raw)
        while True:
            q = raw.find(b"\x05", pos)
            if q < 0 or q + 31 > n:
                return n
            length = _U64.unpack_from(raw, q + 1)[0]
            nxt = q + 9 + length
            if length >= 22 and nxt <= n:
                cid, _, t = _MSG_HEAD.unpack_from(raw, q + 9)
                in_time = strict is None or strict[0] <= t <= strict[1]
                follows = nxt == n or (raw[nxt] in _VALID_OPS and nxt + 9 <= n)
                if cid in self.channels and in_time and follows:
                    return q
            pos = q + 1

    def _declare(self, raw: bytes, pos: int, op: int, keep: dict[int, str], wanted: Wanted) -> None:
        """A schema or channel record met while reading (files without a summary)."""
        ident = _U16.unpack_from(raw, pos)[0]
        if op == _OP_SCHEMA:
            name, _ = _string(raw, pos + 2)
            self.schemas.setdefault(ident, name)
            return
        if ident in self.channels:
            return
        schema_id = _U16.unpack_from(raw, pos + 2)[0]
        topic, _ = _string(raw, pos + 4)
        typ = self.schemas.get(schema_id, "unknown type")
        self.channels[ident] = (topic, typ)
        if wanted(topic, typ):
            keep[ident] = topic
            self.read_counts.setdefault(topic, 0)

    def _sequential(self, f: Any, wanted: Wanted, keep: dict[int, str], lo: int | None, hi: int | None,
                    ) -> Iterator[tuple[str, int, bytes]]:
        """No usable summary: every record in file order; a damaged chunk is skipped, a
        damaged record framing re-synchronised on the next chunk."""
        pos = len(MCAP_MAGIC)
        size = self.size
        last = -(2**63)
        f.seek(pos)
        while pos + 9 <= size:
            op, length = _OP_HEAD.unpack(f.read(9))
            if op == 0x0F or op == 0x02:  # data end / footer: the data section is over
                return
            if op not in _VALID_OPS or pos + 9 + length > size or length > _RECORD_LIMIT:
                nxt = self._framing_damage(f, pos, op, length, last if last > -(2**63) else None)
                if nxt is None:
                    return
                pos = nxt
                f.seek(pos)
                continue
            body = f.read(length)
            if op == _OP_CHUNK:
                try:
                    items = self._chunk_messages(body, pos, wanted, keep, lo, hi)
                except _DamageError as bad:
                    t0 = _U64.unpack_from(body, 0)[0] if len(body) >= 16 else None
                    t1 = _U64.unpack_from(body, 8)[0] if len(body) >= 16 else None
                    self.losses.append(Loss(bad.offset, bad.reason, t0, t1))
                    items = []
                items.sort(key=_first)
                for t, topic, data in items:
                    if t < last:
                        self.disorder += 1
                    last = t
                    yield topic, t, data
            elif op == _OP_MESSAGE and length >= 22:
                cid, _, t = _MSG_HEAD.unpack_from(body, 0)
                wanted_topic = keep.get(cid)
                if wanted_topic is not None:
                    topic = wanted_topic
                    self.read_counts[topic] += 1
                    if (lo is None or t >= lo) and (hi is None or t < hi):
                        if t < last:
                            self.disorder += 1
                        last = t
                        yield topic, t, body[22:]
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                try:
                    self._declare(body, 0, op, keep, wanted)
                except (struct.error, UnicodeDecodeError):
                    self.losses.append(Loss(pos, f"corrupt record at byte {pos}"))
            pos += 9 + length

    def _framing_damage(self, f: Any, pos: int, op: int, length: int, last_ns: int | None) -> int | None:
        """A record at ``pos`` whose opcode or length is impossible: the loss, in plain
        words, and the offset of the next plausible chunk to go on from (None: the end)."""
        nxt = self._next_chunk(f, pos + 1)
        if op not in _VALID_OPS:
            reason = f"invalid record (opcode 0x{op:02x}) at byte {pos}"
        elif nxt is None and length <= _RECORD_LIMIT:
            reason = "file ends in the middle of a record (truncated)"
        else:
            reason = f"corrupt record length at byte {pos}"
        self.losses.append(Loss(pos, reason, last_ns, None))
        return nxt

    def _next_chunk(self, f: Any, pos: int) -> int | None:
        """The offset of the next plausible chunk record after damage at ``pos``."""
        size = self.size
        block = 1 << 20
        while pos < size:
            f.seek(pos)
            buf = f.read(block + 64)
            q = buf.find(b"\x06")
            while q >= 0:
                if q + 9 + 40 <= len(buf):
                    length = _U64.unpack_from(buf, q + 1)[0]
                    start, end, usize, _ = _CHUNK_HEAD.unpack_from(buf, q + 9)
                    if 40 <= length <= _RECORD_LIMIT and pos + q + 9 + length <= size and start <= end \
                            and usize <= _RECORD_LIMIT:
                        f.seek(pos + q + 9 + length)
                        after = f.read(1)
                        if not after or after[0] in _VALID_OPS:
                            return int(pos + q)
                q = buf.find(b"\x06", q + 1)
            pos += block
        return None


def _first(item: tuple[Any, ...]) -> Any:
    return item[0]
