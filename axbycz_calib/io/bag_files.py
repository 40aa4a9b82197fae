"""The storage files behind a BAG argument, and reading what is intact in a damaged one.

Owns: which rosbags-readable sources and .mcap / .db3 files one BAG argument means (a bag
folder, a bare file, a folder whose recording was never closed); `BagError`, the one-line
error of a bag that cannot be used (defined in `io.errors`); the checks that refuse an unreadable or non-regular
file at once; the checkpointed copy of a .db3 left with an un-checkpointed write-ahead log
(`wal_copy`); and `Db3Recovery`, the intact rows of a damaged sqlite3 file read page by
page by `Db3Salvage` through apsw, in log-time order, saying what it read. Windowing,
decoding and counting are the reader's (`bag.PoseBagReader`); damaged MCAP files are
`mcap_read`'s.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import stat
import struct
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

try:
    from compression import zstd  # type: ignore[import-not-found]
except ImportError:  # Python < 3.14: the backport rosbags uses
    from backports import zstd

from axbycz_calib.io.errors import BagError

__all__ = [
    "STORAGE_SUFFIXES",
    "BagError",
    "Db3Recovery",
    "Db3Salvage",
    "check_regular_file",
    "ListedFile",
    "decompressed_copy",
    "listed_counts",
    "listed_files",
    "unlisted_files",
    "one_line",
    "storage_files",
    "storage_sources",
    "wal_copy",
]

STORAGE_SUFFIXES = (".mcap", ".db3")
# rosbag2's file compression (`ros2 bag record --compression-mode file`): x.mcap.zstd, x.db3.zstd
COMPRESSED_SUFFIXES = (".mcap.zstd", ".db3.zstd")


def _is_storage_name(name: str) -> bool:
    return name.endswith(STORAGE_SUFFIXES) or name.endswith(COMPRESSED_SUFFIXES)


def one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) < 300 else text[:297] + "..."


def check_regular_file(path: Path) -> None:
    """BagError unless ``path`` is a readable regular file (a FIFO would block forever)."""
    try:
        mode = path.stat().st_mode
    except PermissionError:
        raise BagError(f"{path}: permission denied") from None
    if not stat.S_ISREG(mode):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device"
        raise BagError(f"{path}: not a regular file ({kind}); copy the recording to a file first")
    if not os.access(path, os.R_OK):
        raise BagError(f"{path}: permission denied (not readable by this user)")


def storage_sources(path: Path, warn: Callable[[str], None]) -> list[Path]:
    """The rosbags-readable paths behind one BAG argument."""
    try:
        exists = path.exists()
    except PermissionError:
        exists = True
    if not exists:
        raise BagError(f"{path}: no such file or directory")
    if path.is_dir():
        if not os.access(path, os.R_OK | os.X_OK):
            raise BagError(f"{path}: permission denied (folder not readable by this user)")
        for f in storage_files(path):
            check_regular_file(f)
        if (path / "metadata.yaml").exists():
            if not os.access(path / "metadata.yaml", os.R_OK):
                raise BagError(f"{path / 'metadata.yaml'}: permission denied (not readable by this user)")
            extra = unlisted_files(path)
            if extra:
                warn(f"{path}: " + ", ".join(p.name for p in extra) + (" is" if len(extra) == 1 else " are")
                     + " not listed in its metadata.yaml: not part of this recording, not read")
            return [path]
        files = sorted(p for p in path.iterdir() if _is_storage_name(p.name) and p.is_file())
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
        return storage_sources(path.parent, warn)
    if _is_storage_name(path.name) or path.suffix == ".bag":  # .bag: ROS 1, which rosbags reads too
        check_regular_file(path)
        return [path]
    if not os.access(path.parent, os.X_OK):
        raise BagError(f"{path}: permission denied")
    raise BagError(f"{path}: not a rosbag2 bag (expected a bag folder, a .mcap or a .db3 file, or a ROS 1 .bag)")


def decompressed_copy(path: Path, workdir: Callable[[], Path], warn: Callable[[str], None]) -> Path:
    """``path``, or for a file of rosbag2's file compression (x.mcap.zstd) its decompressed
    copy in ``workdir()`` (streamed: memory stays flat)."""
    if not path.name.endswith(COMPRESSED_SUFFIXES):
        return path
    dst = workdir() / path.name[: -len(".zstd")]
    try:
        with zstd.open(path, "rb") as src, dst.open("wb") as out:
            shutil.copyfileobj(src, out, 1 << 20)
    except (zstd.ZstdError, EOFError) as err:
        raise BagError(f"{path}: not a readable zstd file ({one_line(err)}); damaged or cut short?") from None
    warn(f"{path}: zstd-compressed (rosbag2 file compression): read through a decompressed temporary copy")
    return dst


def listed_counts(source: Path) -> dict[str, tuple[str, int]]:
    """topic -> (type, message count) per a bag folder's metadata.yaml ({} if unreadable)."""
    meta = source / "metadata.yaml" if source.is_dir() else None
    if meta is None or not meta.is_file():
        return {}
    try:
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
        out = {}
        for item in doc["rosbag2_bagfile_information"]["topics_with_message_count"]:
            md = item["topic_metadata"]
            out[str(md["name"])] = (str(md["type"]), int(item["message_count"]))
        return out
    except Exception:  # a broken metadata.yaml: no counts to compare with
        return {}


def wal_copy(source: Path, workdir: Callable[[], Path], warn: Callable[[str], None]) -> Path:
    """``source``, or a checkpointed copy of it when a .db3 of it has an un-checkpointed
    ``-wal`` file (what a killed recorder leaves with the ``resilient`` preset): rosbags
    opens sqlite files immutable, which ignores the WAL. The user's files are not touched:
    the .db3 and its -wal are copied into ``workdir()`` and the copy is checkpointed."""
    dbs = [f for f in storage_files(source) if f.suffix == ".db3"]
    wals = [f for f in dbs if Path(f"{f}-wal").is_file() and Path(f"{f}-wal").stat().st_size > 0]
    if not wals:
        return source
    dst_dir = workdir()
    if source.is_dir():
        dst = dst_dir / source.name
        dst.mkdir()
        for f in source.iterdir():
            if f in wals:
                shutil.copyfile(f, dst / f.name)
            elif f.is_file() and not f.name.endswith(("-wal", "-shm")):
                (dst / f.name).symlink_to(f.resolve())
    else:
        dst = dst_dir / source.name
        shutil.copyfile(source, dst)
    for f in wals:
        copy = dst / f.name if source.is_dir() else dst
        wal = Path(f"{f}-wal")
        shutil.copyfile(wal, Path(f"{copy}-wal"))
        try:
            con = sqlite3.connect(copy)
            try:
                con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
                con.execute("PRAGMA journal_mode=DELETE")
            finally:
                con.close()
        except sqlite3.Error as err:
            warn(f"{wal}: write-ahead log unreadable ({one_line(err)}); only the checkpointed part of {f.name} "
                 "is read")
            continue
        warn(f"{f}: un-checkpointed write-ahead log {wal.name} ({wal.stat().st_size} bytes; the recorder was "
             "not closed?): read through a checkpointed copy, the original files are not modified")
    return dst


def storage_files(source: Path) -> list[Path]:
    """The .mcap / .db3 files of a source, for reading them without rosbags' index: those
    its metadata.yaml lists (in their order) when it lists them, else every one in it."""
    if not source.is_dir():
        return [source] if source.suffix in STORAGE_SUFFIXES else []
    listed = listed_files(source)
    if listed is None:
        return sorted(p for p in source.iterdir() if p.suffix in STORAGE_SUFFIXES and p.is_file())
    return [p for p in (source / f.name for f in listed) if p.suffix in STORAGE_SUFFIXES and p.is_file()]


@dataclass(frozen=True)
class ListedFile:
    """One storage file metadata.yaml lists: its name, log-time range and message count
    (None where the metadata.yaml does not say)."""

    name: str
    start_ns: int | None = None
    end_ns: int | None = None
    messages: int | None = None


def listed_files(folder: Path) -> list[ListedFile] | None:
    """The storage files a bag folder's metadata.yaml lists for this recording, in its
    order (None without a metadata.yaml or a usable ``relative_file_paths``)."""
    meta = folder / "metadata.yaml"
    try:
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        names = [str(n) for n in doc["relative_file_paths"]]
    except Exception:  # no or a broken metadata.yaml: no list
        return None
    info: dict[str, ListedFile] = {}
    for item in doc.get("files") or []:
        try:
            start = int(item["starting_time"]["nanoseconds_since_epoch"])
            info[str(item["path"])] = ListedFile(str(item["path"]), start,
                                                 start + int(item["duration"]["nanoseconds"]),
                                                 int(item["message_count"]))
        except (KeyError, TypeError, ValueError):
            continue
    return [info.get(Path(n).name, info.get(n, ListedFile(n))) for n in names]


def unlisted_files(folder: Path) -> list[Path]:
    """Storage files in a bag folder that its metadata.yaml does not list (another take
    copied in, say): not part of the recording ([] when nothing is listed)."""
    listed = listed_files(folder)
    if listed is None:
        return []
    names = {Path(f.name).name for f in listed}
    return sorted(p for p in folder.iterdir() if _is_storage_name(p.name) and p.name not in names and p.is_file())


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
    are read straight from the table-leaf pages, recognised by their shape (NULL id,
    integer topic_id and timestamp, blob data), each row once, in log-time order. The file
    is read one page at a time, twice: first where each row is (a few ints per row), then
    the rows in time order.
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
        """(topic_id, timestamp, data) of every intact messages row of those topics, each
        once, in log-time order (rowid order at equal times)."""
        wanted = set(topic_ids)
        ps, usable = self.page_size, self.usable
        max_local = usable - 35  # table-leaf payloads up to this size have no overflow page
        with self.path.open("rb") as f:
            # Pass 1: where every valid row is, judged by its own content only: a freed
            # page's stale copy of a row is the same (rowid, topic, timestamp) seen again;
            # a row whose rowid one flipped bit changed is still a row. Page order is not
            # time order (a B-tree split moves the oldest rows to a new page at the end).
            seen: set[tuple[int, int, int]] = set()
            where: list[tuple[int, int, int, int]] = []  # (timestamp, rowid, page, cell)
            for pno in range(1, self.pages + 1):
                f.seek((pno - 1) * ps)
                for cell, (rowid, (tid, ts, _)) in enumerate(self._page_rows(f.read(ps), pno, max_local)):
                    key = (rowid, tid, ts)
                    if tid in wanted and key not in seen:
                        seen.add(key)
                        where.append((ts, rowid, pno, cell))
            seen.clear()
            where.sort()
            # Pass 2: the rows in time order; pages are re-read as needed (a few cached).
            cache: dict[int, list[tuple[int, tuple[int, int, bytes]]]] = {}
            for _, _, pno, cell in where:
                rows = cache.get(pno)
                if rows is None:
                    if len(cache) >= 64:
                        cache.pop(next(iter(cache)))
                    f.seek((pno - 1) * ps)
                    rows = cache[pno] = self._page_rows(f.read(ps), pno, max_local)
                yield rows[cell][1]

    def _page_rows(self, page: bytes, pno: int, max_local: int) -> list[tuple[int, tuple[int, int, bytes]]]:
        """(rowid, row) of the valid messages rows of one table-leaf page (none otherwise)."""
        base = 100 if pno == 1 else 0
        if len(page) < base + 8 or page[base] != 0x0D:
            return []
        ncells = struct.unpack_from(">H", page, base + 3)[0]
        if base + 8 + 2 * ncells > len(page):
            return []
        out = []
        for c in range(ncells):
            off = struct.unpack_from(">H", page, base + 8 + 2 * c)[0]
            if off < base + 8 + 2 * ncells or off >= len(page):
                continue
            try:
                rowid, row = self._cell(page, off, max_local)
            except (IndexError, struct.error, ValueError):
                continue  # a torn cell: skip it
            if row is not None and rowid > 0 and row[1] > 0 and row[0] in self.topics:
                out.append((rowid, row))
        return out

    @staticmethod
    def _cell(page: bytes, off: int, max_local: int) -> tuple[int, tuple[int, int, bytes] | None]:
        size, i = _varint(page, off)
        rowid, i = _varint(page, i)
        if size > max_local or i + size > len(page):
            return rowid, None  # spills to overflow pages (not a pose message), or torn
        payload = page[i : i + size]
        hlen, j = _varint(payload, 0)
        types = []
        while j < hlen:
            t, j = _varint(payload, j)
            types.append(t)
        # messages(id INTEGER PRIMARY KEY -> NULL here, topic_id, timestamp, data BLOB)
        if len(types) != 4 or types[0] != 0 or types[1] not in _INT_SIZES or types[2] not in _INT_SIZES:
            return rowid, None
        if types[3] < 12 or types[3] % 2:
            return rowid, None
        pos = hlen
        vals = []
        for t in types[1:3]:
            n = _INT_SIZES[t]
            vals.append(t - 8 if n == 0 else int.from_bytes(payload[pos : pos + n], "big", signed=True))
            pos += n
        blob = payload[pos : pos + (types[3] - 12) // 2]
        if len(blob) != (types[3] - 12) // 2:
            return rowid, None  # torn
        return rowid, (vals[0], vals[1], blob)

    def close(self) -> None:
        pass


#: ``wanted(topic, msgtype) -> bool``: told every topic a damaged file declares (it may
#: raise BagError for a pose topic of the wrong type); True keeps that topic's messages.
Wanted = Callable[[str, str], bool]


class Db3Recovery:
    """The intact messages of a damaged .db3 (see `Db3Salvage`), in log-time order."""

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
