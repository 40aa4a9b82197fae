"""`axbycz_offline CELL_SAMPLES.jsonl`: calibrate a cell (K marker robots) from its samples file.

Owns the offline run of a version 2 samples file (`data.cell_store`): the one solve of
`data.cell_solve.solve_cell`, the lines printed per marker robot (X once, each Y_k, Z_k
with their 1-sigma and residuals, the transforms between the robots' bases), the cell
result file (`io.cell_result`, with ``--output``) and the exit code: 0 when every robot
was solved; 3 (after writing the robots that were) when a robot could not be, named in
one line on stderr.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from axbycz_calib.core.errors import CalibrationError, ConvergenceError, DegenerateDataError, NotEnoughSamplesError
from axbycz_calib.data.cell_solve import solve_cell
from axbycz_calib.data.cell_store import read_cell_samples
from axbycz_calib.io.cell_result import cell_record, write_cell_result

__all__ = ["run_cell"]

_PROG = "axbycz_offline"


def _pose_line(label: str, T: np.ndarray, sigma: tuple[float, float] | None) -> str:
    t = 1e3 * T[:3, 3]
    s = "" if sigma is None else f" (1-sigma {math.degrees(sigma[0]):.3f} deg, {1e3 * sigma[1]:.3f} mm)"
    return f"  {label}: t = [{t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}] mm{s}"


def run_cell(paths: Sequence[str], settings: Any, output: Path | None, quiet: bool, out: TextIO) -> int:
    """Solve the cell of one samples file (several: an error); returns the exit code."""
    if len(paths) != 1:
        raise CalibrationError(f"give one cell samples file (version 2), got {len(paths)} files")
    cs = read_cell_samples(paths[0])
    lines = [f"Read {cs.A.shape[0]} samples of {len(cs.names)} marker robots from {paths[0]}: "
             + ", ".join(f"{n} in view at {int(cs.observed[k].sum())}" for k, n in enumerate(cs.names))]
    try:
        result = solve_cell(cs, settings)
    except (NotEnoughSamplesError, DegenerateDataError, ConvergenceError) as exc:
        advice = getattr(exc, "advice", "")
        msg = str(exc) if not advice or advice in str(exc) else f"{exc}: {advice}"
        if not quiet:
            print("\n".join(lines), file=out, flush=True)
        print(f"{_PROG}: error: {msg}", file=sys.stderr, flush=True)
        return 3
    lines.append(f"Cell solve ({result.method}, {result.iterations} iterations): X once for every marker robot")
    for k in result.solved:
        r = result.robot(k)
        sig = r.sigma or {}
        if k == result.solved[0]:
            lines.append(_pose_line("X (hand-eye)", r.X, sig.get("X")))
        lines.append(f"{result.names[k]}: {r.n_inliers} of {r.n_samples} samples, residual RMS "
                     f"{math.degrees(r.rms_rotation):.3f} deg, {1e3 * r.rms_translation:.3f} mm")
        lines.append(_pose_line("Y (robot-robot)", r.Y, sig.get("Y")))
        lines.append(_pose_line("Z (tool-flange)", r.Z, sig.get("Z")))
    for w in result.warnings:
        lines.append(f"warning: {w}")
    record = cell_record(result, settings, source="offline", inputs=list(paths))
    for key, rec in record.between.items():
        sigma = None if rec.sigma_rotation is None else (rec.sigma_rotation, rec.sigma_translation or 0.0)
        lines.append(_pose_line(f"{key} (base to base)", rec.matrix, sigma))
    if output is not None:
        try:
            write_cell_result(output, record)
        except OSError as exc:
            raise CalibrationError(f"cannot write {exc.filename or output}: {exc.strerror or exc}") from None
        lines.append(f"Written: cell result {output}")
    if not quiet:
        print("\n".join(lines), file=out, flush=True)
    failure = result.failure_line()
    if failure is not None:
        print(f"{_PROG}: error: {failure}", file=sys.stderr, flush=True)
        return 3
    return 0
