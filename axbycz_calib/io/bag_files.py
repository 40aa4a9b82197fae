"""The storage files behind a BAG argument, and reading what is intact in a damaged one.

Owns: which rosbags-readable sources and .mcap / .db3 files one BAG argument means (a bag
folder, a bare file, a folder whose recording was never closed); `BagError`, the one-line
error of a bag that cannot be used; and the two recoveries the reader falls back to when
rosbags cannot open a file -- `McapRecovery` (a sequential MCAP read that needs no index)
and `Db3Recovery` (the intact rows of a truncated sqlite3 file, read page by page by
`Db3Salvage` through apsw). Both yield raw (topic, log time, CDR bytes) in recording
order up to the damage and say where they stopped; windowing, decoding and counting are
the reader's (`bag.PoseBagReader`).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from axbycz_calib.core.errors import InputError

__all__ = [
    "STORAGE_SUFFIXES",
    "BagError",
    "Db3Recovery",
    "Db3Salvage",
    "McapRecovery",
    "one_line",
    "storage_files",
    "storage_sources",
]

STORAGE_SUFFIXES = (".mcap", ".db3")
# A record bigger than this in a damaged MCAP is garbage, not data: stop there.
_RECOVERY_RECORD_LIMIT = 256 * 2**20


class BagError(InputError):
    """A bag cannot be used: unreadable, empty, or missing / mistyped topics (exit code 2)."""


def one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) < 300 else text[:297] + "..."


def storage_sources(path: Path, warn: Callable[[str], None]) -> list[Path]:
    """The rosbags-readable paths behind one BAG argument."""
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return [path]
        files = sorted(p for p in path.iterdir() if p.suffix in STORAGE_SUFFIXES and p.is_file())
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
    if path.suffix in STORAGE_SUFFIXES:
        return [path]
    raise BagError(f"{path}: not a rosbag2 bag (expected a bag folder, a .mcap or a .db3 file)")


def storage_files(source: Path) -> list[Path]:
    """The .mcap / .db3 files of a source, for reading them without rosbags' index."""
    if source.is_dir():
        return sorted(p for p in source.iterdir() if p.suffix in STORAGE_SUFFIXES and p.is_file())
    return [source] if source.suffix in STORAGE_SUFFIXES else []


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


class Db3Salvage:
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

        Db3Salvage._serial += 1
        name = f"axbycz_salvage_{os.getpid()}_{Db3Salvage._serial}"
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
            raise BagError(f"{path}: cannot read bag: {one_line(err)} (damaged beyond repair?)") from None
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


#: ``wanted(topic, msgtype) -> bool``: told every topic a damaged file declares (it may
#: raise BagError for a pose topic of the wrong type); True keeps that topic's messages.
Wanted = Callable[[str, str], bool]


class Db3Recovery:
    """The intact messages of a damaged .db3 (see `Db3Salvage`), in recording order."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.db = Db3Salvage(path)
        self.error: BaseException | None = None

    def messages(self, wanted: Wanted) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time ns, raw CDR) of the wanted topics, up to an unreadable page."""
        names = {tid: name for tid, (name, typ) in self.db.topics.items() if wanted(name, typ)}
        rows = self.db.rows(list(names))
        while True:
            try:
                tid, t_ns, raw = next(rows)
            except StopIteration:
                return
            except Exception as err:  # an unreadable page: the damage
                self.error = err
                return
            yield names[tid], t_ns, raw

    def end_warning(self, n: int, when: str) -> str:
        """What the replay says once ``n`` messages of this file were used."""
        if self.error is not None:
            return f"{self.path}: stopped after {n} pose messages: {one_line(self.error)}{when}"
        return (f"{self.path}: damaged sqlite file: replayed the {n} intact pose messages found in "
                f"its {self.db.pages} whole pages of {self.db.page_size} bytes{when}")


class McapRecovery:
    """Sequential read of an MCAP file (no index needed), stopping at the damage."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.size = path.stat().st_size
        self.damage: tuple[int, str] | None = None  # (last good byte, reason)

    def messages(self, wanted: Wanted) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time ns, raw CDR) of the wanted topics, in file order."""
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader

        channels: dict[int, str] = {}
        schemas: dict[int, str] = {}
        good_pos = 0
        with self.path.open("rb") as f:
            records = StreamReader(f, record_size_limit=_RECOVERY_RECORD_LIMIT).records
            while True:
                try:
                    rec = next(records)
                except StopIteration:
                    return
                except Exception as err:  # this is the damage we look for
                    reason = one_line(err) if str(err) else type(err).__name__
                    if type(err).__name__ == "EndOfFile":
                        reason = "file ends in the middle of a record (truncated)"
                    self.damage = (good_pos, reason)
                    return
                good_pos = f.tell()
                if isinstance(rec, Message):
                    topic = channels.get(rec.channel_id)
                    if topic is not None:
                        yield topic, rec.log_time, rec.data
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel) and wanted(rec.topic, schemas.get(rec.schema_id, "unknown type")):
                    channels[rec.id] = rec.topic

    def end_warning(self, n: int, when: str) -> str | None:
        """What the replay says once ``n`` messages of this file were used (None: no damage met)."""
        if self.damage is None:
            return None
        good_pos, reason = self.damage
        return (f"{self.path}: stopped at byte {good_pos} of {self.size}: {reason}; replayed the "
                f"{n} pose messages before that point{when}")
