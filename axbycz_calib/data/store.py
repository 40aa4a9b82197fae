"""The crash-safe samples file and the in-memory sample list.

`SampleStore.append` writes one JSON line per sample, flushes and fsyncs it before the
sample counts, so a crash or ``kill -9`` loses nothing that was reported captured. A torn
last line (the process died mid-write) is skipped with a warning when the file is read
back, and cut off before appending resumes. Floats are written with Python's shortest
round-trip repr, so a reload gives the same float64 values bit for bit.

File format (docs/PIPELINE.md), UTF-8 JSON lines::

    {"format": "axbycz_calib.samples", "version": 1, "created": "...", "layout": "..."}
    {"index": 0, "stamp": 12.345, "A": [[r00, r01, r02, tx], [...], [...], [0.0, 0.0, 0.0, 1.0]], "B": ..., "C": ...}
    ...

A, B, C are the 4x4 row-major homogeneous transforms T_parent_child (metres): A sensor
base -> hand, B tracker -> marker, C marker base -> flange; stamp in s (the tracker's
stamps with `time_offset` removed). Optional (files without them load, and
readers that do not know them ignore them): ``"tracker"``, the raw tracker poses around a
sample taken while moving, rows [tau, x, y, z, qx, qy, qz, qw] with tau = their stamp -
the sample's stamp (`core.time_offset`); ``"time_offset"``, the offset d (s) removed from
the tracker's stamps when the sample was formed. So a resume or an offline solve
estimates the offset from exactly what the live one had.

A point tracker's samples (``tracker_type: point``, ``SampleStore(point=True)``) hold
``"b": [x, y, z]``, the marker point in the tracker frame (m), instead of ``"B"``; read back,
B is [I, b].

`SampleStore.remove_last` (the node's ``~/remove_last``) appends a removal record instead of
rewriting the file, so a crash and a resume give exactly the sample set the node had::

    {"remove": 7, "stamp": 12.345}

It removes sample 7, which must be the newest at that point of the file; a sample appended
afterwards takes index 7 again. Files without removal records read as before.
"""

from __future__ import annotations

import datetime
import json
import logging
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np

from axbycz_calib.core.time_offset import TRACKER_COLS, stack_windows
from axbycz_calib.data.errors import StoreError

__all__ = ["Sample", "Samples", "SampleStore", "read_samples_file", "write_samples_file", "with_samples",
           "FORMAT", "VERSION"]

FORMAT = "axbycz_calib.samples"
VERSION = 1
_log = logging.getLogger(__name__)
_LAYOUT = ("A, B, C: 4x4 row-major T_parent_child in m (A sensor_base->hand, B tracker->marker, "
           "C marker_base->flange); stamp: s")


class Sample(NamedTuple):
    """One calibration sample: the three poses (4x4 float64) and its time (s); with the time offset:
    when taken while moving, the tracker window around it ((k, TRACKER_COLS) or None) and
    the time offset removed from the tracker's stamps (s)."""

    stamp: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    tracker: np.ndarray | None = None
    offset: float = 0.0


class Samples(NamedTuple):
    """Every sample as arrays: A, B, C (m, 4, 4), stamps (m,); tracker windows
    (m, K, TRACKER_COLS) NaN-padded (None: no sample has one) and the offsets (m,) removed
    from the tracker's stamps (None: all 0). Copies, safe to keep."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    stamps: np.ndarray
    tracker: np.ndarray | None = None
    offsets: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.stamps.shape[0])

    def sample(self, i: int) -> Sample:
        """Sample `i` (views of the arrays)."""
        win = None
        if self.tracker is not None:
            rows = self.tracker[i]
            win = rows[np.isfinite(rows[:, 0])]
            win = win if win.shape[0] else None
        off = 0.0 if self.offsets is None else float(self.offsets[i])
        return Sample(float(self.stamps[i]), self.A[i], self.B[i], self.C[i], win, off)


def _record_line(index: int, s: Sample, point: bool = False) -> bytes:
    # tolist() yields Python floats; json writes them with repr: exact round trip.
    B = np.asarray(s.B, dtype=np.float64)
    rec = {
        "index": index,
        "stamp": float(s.stamp),
        "A": np.asarray(s.A, dtype=np.float64).tolist(),
        # a point tracker: the marker point b only (B's rotation is not measured)
        **({"b": B[:3, 3].tolist()} if point else {"B": B.tolist()}),
        "C": np.asarray(s.C, dtype=np.float64).tolist(),
    }
    if s.offset:
        rec["time_offset"] = float(s.offset)
    if s.tracker is not None and len(s.tracker):
        rec["tracker"] = np.asarray(s.tracker, dtype=np.float64).tolist()
    return (json.dumps(rec, allow_nan=False, separators=(", ", ": ")) + "\n").encode("utf-8")


def _removal_line(index: int, stamp: float) -> bytes:
    return (json.dumps({"remove": index, "stamp": float(stamp)}, allow_nan=False) + "\n").encode("utf-8")


def _parse_record(line: bytes, where: str) -> Sample | int:
    """The sample of a record line, or the index a removal record removes."""
    try:
        rec = json.loads(line)
    except (ValueError, UnicodeDecodeError) as exc:
        raise StoreError(f"{where}: not a JSON record ({exc})") from None
    if not isinstance(rec, dict):
        raise StoreError(f"{where}: not a samples record (a JSON object expected)")
    if "remove" in rec:
        index = rec["remove"]
        if not isinstance(index, int) or isinstance(index, bool) or index < 0:
            raise StoreError(f"{where}: 'remove' must be a sample index >= 0, got {index!r}")
        return index
    stamp = rec.get("stamp")
    if not isinstance(stamp, (int, float)) or isinstance(stamp, bool) or not math.isfinite(stamp):
        raise StoreError(f"{where}: 'stamp' must be a finite number, got {stamp!r}")
    mats = []
    if "B" not in rec and "b" in rec:  # a point tracker's sample: B = [I, b]
        try:
            b = np.array(rec["b"], dtype=np.float64)
        except (TypeError, ValueError):
            raise StoreError(f"{where}: 'b' is not a point (3 numbers)") from None
        if b.shape != (3,) or not np.isfinite(b).all():
            raise StoreError(f"{where}: 'b' must be 3 finite numbers (the marker point in m), got {rec['b']!r}")
        rec["B"] = np.eye(4)
        rec["B"][:3, 3] = b
    for key in ("A", "B", "C"):
        if key not in rec:
            raise StoreError(f"{where}: record has no '{key}'")
        try:
            M = np.array(rec[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise StoreError(f"{where}: '{key}' is not a 4x4 array of numbers") from None
        if M.shape != (4, 4):
            raise StoreError(f"{where}: '{key}' has shape {M.shape}, expected (4, 4)")
        if not np.isfinite(M).all():
            raise StoreError(f"{where}: '{key}' contains NaN or inf")
        mats.append(M)
    offset = rec.get("time_offset", 0.0)
    if not isinstance(offset, (int, float)) or isinstance(offset, bool) or not math.isfinite(offset):
        raise StoreError(f"{where}: 'time_offset' must be a finite number, got {offset!r}")
    tracker = None
    if rec.get("tracker") is not None:
        try:
            tracker = np.array(rec["tracker"], dtype=np.float64)
        except (TypeError, ValueError):
            raise StoreError(f"{where}: 'tracker' is not a list of rows of numbers") from None
        if tracker.ndim != 2 or tracker.shape[1] != TRACKER_COLS or not np.isfinite(tracker).all():
            raise StoreError(
                f"{where}: 'tracker' must be rows of {TRACKER_COLS} finite numbers, got shape {tracker.shape}")
    return Sample(float(stamp), mats[0], mats[1], mats[2], tracker, float(offset))


def _read(path: str) -> tuple[list[Sample], int, list[str]]:
    """(samples, byte length of the good part, warnings) of a samples file."""
    with open(path, "rb") as f:
        data = f.read()
    warnings: list[str] = []
    samples: list[Sample] = []
    if not data:
        return samples, 0, warnings
    lines = data.split(b"\n")
    # Everything after the last newline is an incomplete (torn) final record, if any.
    tail = lines.pop()
    good = len(data) - len(tail)
    offset = 0
    for n, line in enumerate(lines):
        where = f"{path}: line {n + 1} (byte {offset})"
        if n == 0:
            try:
                head = json.loads(line)
            except (ValueError, UnicodeDecodeError):
                head = None
            if not isinstance(head, dict) or head.get("format") != FORMAT:
                raise StoreError(f"{where}: not an axbycz samples file (no '{FORMAT}' header)")
            if head.get("version") != VERSION:
                raise StoreError(
                    f"{where}: samples file version {head.get('version')!r}, this reader knows {VERSION}")
        elif line.strip():
            try:
                rec = _parse_record(line, where)
                if isinstance(rec, int):
                    if rec != len(samples) - 1:
                        raise StoreError(
                            f"{where}: removal of sample {rec}, but the newest sample there is "
                            f"{len(samples) - 1}")
                    samples.pop()
                else:
                    samples.append(rec)
            except StoreError:
                if n == len(lines) - 1 and not tail.strip(b"\x00 \t\r"):
                    # Complete line but garbled, and the last one: written during the crash
                    # (e.g. zero-filled blocks after a power loss). Same as a torn record.
                    warnings.append(f"{where}: damaged last record skipped")
                    good = offset
                    break
                raise
        offset += len(line) + 1
    if tail.strip(b"\x00 \t\r\n"):
        warnings.append(
            f"{path}: torn last record at byte {len(data) - len(tail)} ({len(tail)} bytes) skipped "
            "(the writer stopped mid-record)"
        )
    elif tail:
        warnings.append(f"{path}: {len(tail)} stray bytes at the end skipped")
    if len(lines) == 0:
        # Only a torn header: treat as an empty file.
        good = 0
    return samples, good, warnings


def read_samples_file(path: str | os.PathLike[str]) -> Samples:
    """Every sample of a samples file (read only); torn-record warnings are logged."""
    path = os.fspath(path)
    try:
        samples, _, warnings = _read(path)
    except OSError as exc:
        raise StoreError(f"{path}: cannot read samples file: {exc.strerror or exc}") from None
    for w in warnings:
        _log.warning(w)
    return _stack(samples)


def _stack(samples: Iterable[Sample]) -> Samples:
    samples = list(samples)
    if not samples:
        e = np.zeros((0, 4, 4))
        return Samples(e, e.copy(), e.copy(), np.zeros(0))
    return Samples(
        np.stack([s.A for s in samples]),
        np.stack([s.B for s in samples]),
        np.stack([s.C for s in samples]),
        np.array([s.stamp for s in samples], dtype=np.float64),
        *_extras([s.tracker for s in samples], [s.offset for s in samples]),
    )


def with_samples(a: Samples, more: Iterable[Sample]) -> Samples:
    """`a` followed by the samples `more` (the pipeline's samples still waiting for
    their tracker window join a solve)."""
    more = list(more)
    if not more:
        return a
    items = [a.sample(i) for i in range(len(a))] + more
    return _stack(items)


def _extras(windows: list[np.ndarray | None], offsets: list[float]) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(stacked tracker windows or None, offsets or None) of a sample list."""
    tracker = stack_windows(windows) if any(w is not None for w in windows) else None
    offs = np.array(offsets, dtype=np.float64) if any(offsets) else None
    return tracker, offs


class SampleStore:
    """Captured samples in memory and, when `path` is given, in a samples file.

    `resume=True` reloads an existing file and appends to it; `resume=False` starts
    empty and moves an existing file aside to ``<path>.bak`` rather than destroying it.
    At most `max_samples` are kept; `append` refuses more (returns None).
    Not thread-safe by itself: the pipeline holds its lock around it.
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | None,
        max_samples: int,
        *,
        resume: bool = False,
        point: bool = False,
    ) -> None:
        self.path = os.path.expanduser(os.fspath(path)) if path else None
        self.point = point  # a point tracker's samples: each line holds "b" instead of "B"
        self.max_samples = int(max_samples)
        self.warnings: list[str] = []
        self._A = np.zeros((0, 4, 4))
        self._B = np.zeros((0, 4, 4))
        self._C = np.zeros((0, 4, 4))
        self._stamps = np.zeros(0)
        self._tracker: list[np.ndarray | None] = []  # per sample
        self._offsets: list[float] = []
        self._n = 0
        self._f: BinaryIO | None = None
        if self.path is None:
            return
        loaded: list[Sample] = []
        good = 0
        exists = os.path.exists(self.path) and os.path.getsize(self.path) > 0
        if exists and resume:
            try:
                loaded, good, self.warnings = _read(self.path)
            except OSError as exc:
                raise StoreError(f"{self.path}: cannot read samples file: {exc.strerror or exc}") from None
            for w in self.warnings:
                self._warn(w)
            if len(loaded) > self.max_samples:
                self._warn(
                    f"{self.path}: holds {len(loaded)} samples, max_samples is {self.max_samples}: "
                    f"the last {len(loaded) - self.max_samples} are ignored"
                )
                loaded = loaded[: self.max_samples]
        elif exists:
            bak = self.path + ".bak"
            os.replace(self.path, bak)
            self._warn(f"{self.path}: existing samples file moved to {bak} (resume is false)")
        try:
            self._open(good if exists and resume else 0)
        except OSError as exc:
            raise StoreError(f"{self.path}: cannot write samples file: {exc.strerror or exc}") from None
        for s in loaded:
            self._put(s)

    # --- file ------------------------------------------------------------------------
    def _open(self, good: int) -> None:
        assert self.path is not None
        d = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(d, exist_ok=True)
        new = not os.path.exists(self.path)
        f = open(self.path, "r+b" if not new else "w+b")  # noqa: SIM115 - open until close()
        if good:
            f.truncate(good)  # cut a torn tail so the next record starts on its own line
            f.seek(good)
        else:
            f.truncate(0)
            head = {
                "format": FORMAT,
                "version": VERSION,
                "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "layout": _LAYOUT,
            }
            f.write((json.dumps(head) + "\n").encode("utf-8"))
        f.flush()
        os.fsync(f.fileno())
        if new:
            # The new directory entry must be durable too, or a crash can lose the whole file.
            try:
                dfd = os.open(d, os.O_RDONLY)
                try:
                    os.fsync(dfd)
                finally:
                    os.close(dfd)
            except OSError:
                pass
        self._f = f

    def _warn(self, msg: str) -> None:
        _log.warning(msg)

    # --- memory ---------------------------------------------------------------------------
    def _put(self, s: Sample) -> None:
        n = self._n
        if n == self._A.shape[0]:
            cap = max(16, 2 * n)
            for name in ("_A", "_B", "_C"):
                old = getattr(self, name)
                new = np.zeros((cap, 4, 4))
                new[:n] = old[:n]
                setattr(self, name, new)
            st = np.zeros(cap)
            st[:n] = self._stamps[:n]
            self._stamps = st
        self._A[n] = s.A
        self._B[n] = s.B
        self._C[n] = s.C
        self._stamps[n] = s.stamp
        del self._tracker[n:], self._offsets[n:]
        self._tracker.append(None if s.tracker is None else np.asarray(s.tracker, float))
        self._offsets.append(float(s.offset))
        self._n = n + 1

    # --- public -------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._n

    @property
    def full(self) -> bool:
        return self._n >= self.max_samples

    def append(self, sample: Sample) -> int | None:
        """Persist then keep `sample`; its index, or None when max_samples is reached.

        Raises StoreError when the file cannot be written (the sample then does
        not count).
        """
        if self.full:
            return None
        index = self._n
        if self._f is not None:
            line = _record_line(index, sample, self.point)
            try:
                self._f.write(line)
                self._f.flush()
                os.fsync(self._f.fileno())
            except OSError as exc:
                raise StoreError(f"{self.path}: cannot append sample {index}: {exc.strerror or exc}") from None
        self._put(Sample(float(sample.stamp), np.asarray(sample.A, float), np.asarray(sample.B, float),
                         np.asarray(sample.C, float), sample.tracker, float(sample.offset)))
        return index

    def remove_last(self) -> Sample | None:
        """Forget the newest sample (a removal record is appended and fsync'ed first); the
        sample removed, or None when there is none.

        Raises StoreError when the file cannot be written (the sample then stays).
        """
        last = self.last()
        if last is None:
            return None
        index = self._n - 1
        if self._f is not None:
            try:
                self._f.write(_removal_line(index, last.stamp))
                self._f.flush()
                os.fsync(self._f.fileno())
            except OSError as exc:
                raise StoreError(f"{self.path}: cannot remove sample {index}: {exc.strerror or exc}") from None
        self._n = index
        return last

    def extend(self, samples: Samples) -> int:
        """`append` every sample of `samples` in order; how many were kept (max_samples)."""
        kept = 0
        for i in range(len(samples)):
            if self.append(samples.sample(i)) is None:
                break
            kept += 1
        return kept

    def last(self) -> Sample | None:
        """The newest sample (copies), or None."""
        if not self._n:
            return None
        i = self._n - 1
        win = self._tracker[i]
        return Sample(float(self._stamps[i]), self._A[i].copy(), self._B[i].copy(), self._C[i].copy(),
                      None if win is None else win.copy(), self._offsets[i])

    def stamps(self) -> np.ndarray:
        """Every sample's stamp (s), copied."""
        return np.array(self._stamps[: self._n], dtype=np.float64)

    def samples(self, n: int | None = None) -> Samples:
        """Every sample (with `n`: the first n), copied."""
        n = self._n if n is None else min(n, self._n)
        return Samples(self._A[:n].copy(), self._B[:n].copy(), self._C[:n].copy(), self._stamps[:n].copy(),
                       *_extras(self._tracker[:n], self._offsets[:n]))

    def clear(self) -> None:
        """Forget every sample; the file is moved to <path>.bak and started afresh."""
        self._n = 0
        if self.path is not None:
            if self._f is not None:
                self._f.close()
                self._f = None
            if os.path.exists(self.path) and os.path.getsize(self.path) > 0:
                os.replace(self.path, self.path + ".bak")
            self._open(0)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> SampleStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_samples_file(path: str | os.PathLike[str], samples: Samples) -> Path:
    """A new samples file at `path` holding `samples` (an existing file there is moved to
    ``<path>.bak`` first, as a fresh `SampleStore` does); the path written.

    Raises StoreError when it cannot be written (OSError when `path` cannot be moved
    aside).
    """
    with SampleStore(path, max(len(samples), 1)) as out:
        out.extend(samples)
        assert out.path is not None
        return Path(out.path)
