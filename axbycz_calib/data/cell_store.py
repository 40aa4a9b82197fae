"""The samples file of a cell (version 2): every marker robot of a sample, or its absence.

Version 2 of the samples format (`store` reads and writes version 1, one marker robot)
records, per sample, A and for every marker robot either its B and C or ``null`` when its
marker was out of view::

    {"format": "axbycz_calib.samples", "version": 2, "created": "...", "layout": "...",
     "marker_robots": ["left", "right"]}
    {"index": 0, "stamp": 12.345, "A": [[...], ...], "robots": {"left": {"B": [[...]], "C": [[...]]}, "right": null}}

`read_cell_samples` reads both versions (a version 1 file is one marker robot, named
``marker_robots[0]`` of the caller or "marker robot 0"), so `calibrate_cell` runs on
either. Floats round-trip exactly (Python's shortest repr), as in `store`. A torn last
line (the writer stopped mid-record) is skipped with a warning; any other bad line is a
`StoreError` naming the file, the line and the robot.
"""

from __future__ import annotations

import datetime
import json
import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from axbycz_calib.data.errors import StoreError
from axbycz_calib.data.store import FORMAT, read_samples_file
from axbycz_calib.data.yaml_file import write_text_atomic

__all__ = ["CELL_VERSION", "CellSamples", "read_cell_samples", "write_cell_samples", "samples_file_version"]

CELL_VERSION = 2
_log = logging.getLogger(__name__)
_LAYOUT = ("A: 4x4 row-major T_sensorbase_hand in m; robots: per marker robot {B: tracker->marker, "
           "C: markerbase->flange} or null (marker out of view); stamp: s")


class CellSamples(NamedTuple):
    """Every sample of a cell: the robots' names, A (m, 4, 4), B and C (K, m, 4, 4) (NaN
    where not observed), observed (K, m) bool, stamps (m,)."""

    names: list[str]
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    observed: np.ndarray
    stamps: np.ndarray


def samples_file_version(path: str | os.PathLike[str]) -> int | None:
    """The version in a samples file's header line, or None if it has none."""
    try:
        with open(path, "rb") as f:
            head = json.loads(f.readline())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        return None
    v = head.get("version")
    return v if isinstance(v, int) else None


def _matrix(value: Any, where: str) -> np.ndarray:
    try:
        M = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise StoreError(f"{where} is not a 4x4 array of numbers") from None
    if M.shape != (4, 4):
        raise StoreError(f"{where} has shape {M.shape}, expected (4, 4)")
    if not np.isfinite(M).all():
        raise StoreError(f"{where} contains NaN or inf")
    return M


def read_cell_samples(path: str | os.PathLike[str], names: Sequence[str] | None = None) -> CellSamples:
    """The samples of a version 2 (cell) or version 1 (one marker robot) samples file."""
    path = os.fspath(path)
    version = samples_file_version(path)
    if version == 1:
        s = read_samples_file(path)
        name = names[0] if names else "marker robot 0"
        return CellSamples([name], s.A, s.B[None], s.C[None], np.ones((1, len(s)), dtype=bool), s.stamps)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise StoreError(f"{path}: cannot read samples file: {exc.strerror or exc}") from None
    lines = data.split(b"\n")
    tail = lines.pop()
    if tail.strip(b"\x00 \t\r"):
        _log.warning(f"{path}: torn last record at byte {len(data) - len(tail)} ({len(tail)} bytes) skipped "
                     "(the writer stopped mid-record)")
    if not lines:
        raise StoreError(f"{path}: empty samples file")
    head = json.loads(lines[0]) if version == CELL_VERSION else None
    if not isinstance(head, dict):
        raise StoreError(f"{path}: line 1: not an axbycz samples file of version 1 or {CELL_VERSION} "
                         f"(header version {version!r})")
    robots = head.get("marker_robots")
    if not isinstance(robots, list) or not robots or not all(isinstance(r, str) and r for r in robots) \
            or len(set(robots)) != len(robots):
        raise StoreError(f"{path}: line 1: 'marker_robots' must list distinct robot names, got {robots!r}")
    A, stamps = [], []
    B: list[list[np.ndarray]] = [[] for _ in robots]
    C: list[list[np.ndarray]] = [[] for _ in robots]
    seen: list[list[bool]] = [[] for _ in robots]
    nan = np.full((4, 4), np.nan)
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        where = f"{path}: line {n}"
        try:
            rec = json.loads(line)
        except (ValueError, UnicodeDecodeError) as exc:
            raise StoreError(f"{where}: not a JSON record ({exc})") from None
        if not isinstance(rec, dict) or not isinstance(rec.get("robots"), dict):
            raise StoreError(f"{where}: a record with 'A' and 'robots' expected")
        stamp = rec.get("stamp")
        if not isinstance(stamp, (int, float)) or isinstance(stamp, bool) or not math.isfinite(stamp):
            raise StoreError(f"{where}: 'stamp' must be a finite number, got {stamp!r}")
        unknown = set(rec["robots"]) - set(robots)
        if unknown:
            raise StoreError(f"{where}: robot {sorted(unknown)[0]!r} is not in the header's marker_robots")
        A.append(_matrix(rec.get("A"), f"{where}: 'A'"))
        stamps.append(float(stamp))
        for k, name in enumerate(robots):
            entry = rec["robots"].get(name)
            if entry is None:
                B[k].append(nan)
                C[k].append(nan)
                seen[k].append(False)
                continue
            if not isinstance(entry, dict):
                raise StoreError(f"{where}: robot {name!r} must be {{'B': ..., 'C': ...}} or null")
            B[k].append(_matrix(entry.get("B"), f"{where}: robot {name!r} 'B'"))
            C[k].append(_matrix(entry.get("C"), f"{where}: robot {name!r} 'C'"))
            seen[k].append(True)
    m = len(A)
    shape = (len(robots), m, 4, 4)
    return CellSamples(
        list(robots), np.array(A).reshape(m, 4, 4), np.array(B).reshape(shape), np.array(C).reshape(shape),
        np.array(seen, dtype=bool).reshape(len(robots), m), np.array(stamps, dtype=float),
    )


def write_cell_samples(path: str | os.PathLike[str], samples: CellSamples) -> Path:
    """Write a version 2 samples file (atomically: temp file and rename)."""
    head = {"format": FORMAT, "version": CELL_VERSION,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "layout": _LAYOUT, "marker_robots": list(samples.names)}
    out = [json.dumps(head)]
    for i in range(samples.A.shape[0]):
        robots = {
            name: ({"B": samples.B[k, i].tolist(), "C": samples.C[k, i].tolist()} if samples.observed[k, i] else None)
            for k, name in enumerate(samples.names)
        }
        rec = {"index": i, "stamp": float(samples.stamps[i]), "A": samples.A[i].tolist(), "robots": robots}
        out.append(json.dumps(rec, allow_nan=False, separators=(", ", ": ")))
    return write_text_atomic(Path(path), "\n".join(out) + "\n")
