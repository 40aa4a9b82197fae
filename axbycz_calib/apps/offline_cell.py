"""`axbycz_offline CELL_SAMPLES.jsonl` and `axbycz_offline BAG --marker-robots NAMES`: a cell.

Owns the offline run of a cell (K marker robots): from a version 2 samples file
(`data.cell_store`), or from bags holding every robot's streams (`cell_from_bags`: each
pair replayed through today's Pipeline, the pairs' samples merged by moment); the one
solve of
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

from axbycz_calib.apps.bag_info import feeder, replay_topics
from axbycz_calib.core.errors import (
    CalibrationError,
    ConvergenceError,
    DegenerateDataError,
    NotEnoughSamplesError,
)
from axbycz_calib.data.cell_merge import merge_pairs
from axbycz_calib.data.cell_pairs import FIRST_ROBOT, cell_frames, robot_settings, robot_streams
from axbycz_calib.data.cell_solve import solve_cell
from axbycz_calib.data.cell_store import CellSamples, read_cell_samples, write_cell_samples
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.io.bag import PoseBagReader
from axbycz_calib.io.cell_result import cell_record, write_cell_result

__all__ = ["run_cell", "cell_from_bags", "solve_cell_samples", "robot_streams", "cell_frames"]

_PROG = "axbycz_offline"


def _pose_line(label: str, T: np.ndarray, sigma: tuple[float, float] | None) -> str:
    t = 1e3 * T[:3, 3]
    s = "" if sigma is None else f" (1-sigma {math.degrees(sigma[0]):.3f} deg, {1e3 * sigma[1]:.3f} mm)"
    return f"  {label}: t = [{t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}] mm{s}"


def cell_from_bags(bags: Sequence[str], settings: Any, extra: Sequence[str], warn: Any,
                   start: float | None = None, end: float | None = None) -> CellSamples:
    """Each pair's samples from the bags (today's `Pipeline`, once per marker robot: robot 0
    on the settings' streams, each extra robot on `robot_settings`', topics or tf), merged
    into the cell's (`cell_merge.merge_pairs`, samples of one still moment within
    ``settle_time``). Each robot's topics take the types robot 0's do (PoseStamped,
    TransformStamped, PoseWithCovarianceStamped); a topic that is missing or of another
    type, and a robot's tf stream that made no pose, are one line naming the robot."""
    runs = [settings] + [robot_settings(settings, n) for n in extra]
    pairs = []
    for name, s in zip([FIRST_ROBOT, *extra], runs):  # the robots, not the messages
        pipeline = Pipeline(s)
        if pipeline.tf is not None:  # a chain's lasting problem said at the end, as the offline replay does
            pipeline.tf.live = False
        topics, types, labels, optional = replay_topics(s)
        if name != FIRST_ROBOT:  # its topics' lines name the robot
            labels = {k: f"{v} of marker robot {name}" if k in ("B", "C") else v for k, v in labels.items()}
        with PoseBagReader(bags, topics, labels=labels, start=start, end=end, warn=warn, poses=True, types=types,
                           optional=optional) as reader:
            add = feeder(pipeline, reader.topics)
            for key, pose, _ in reader:
                add(key, pose)
            pipeline.release_waiting()
            reader.check_complete()
        _check_tf(pipeline, name, bags)
        pipeline.flush()
        pairs.append(pipeline.samples())
    return merge_pairs(pairs, [FIRST_ROBOT, *extra], settings.settle_time)


def _check_tf(pipeline: Pipeline, name: str, bags: Sequence[str]) -> None:
    """CalibrationError (one line) for a tf stream of robot ``name``'s pair that made no pose."""
    tf = pipeline.tf
    if tf is None:
        return
    problems = tf.problems()
    for key, (parent, child) in tf.chains.items():
        if tf.poses[key] == 0:
            why = problems.get(key) or f"every lookup of '{parent}' -> '{child}' was refused"
            raise CalibrationError(f"{', '.join(str(b) for b in bags)}: marker robot {name}, stream {key} "
                                   f"(source tf): {why}")


def run_cell(paths: Sequence[str], settings: Any, output: Path | None, quiet: bool, out: TextIO) -> int:
    """Solve the cell of one samples file (several: an error); returns the exit code."""
    if len(paths) != 1:
        raise CalibrationError(f"give one cell samples file (version 2), got {len(paths)} files")
    return solve_cell_samples(read_cell_samples(paths[0]), paths, settings, output, quiet, out)


def solve_cell_samples(cs: CellSamples, inputs: Sequence[str], settings: Any, output: Path | None, quiet: bool,
                       out: TextIO, samples_out: Path | None = None,
                       frames: dict[str, dict[str, str]] | None = None) -> int:
    """Solve, print, write (the result; with ``samples_out`` the samples file too); the exit
    code. ``frames``: a robot's own frames (`io.cell_result.robot_frames` otherwise)."""
    if samples_out is not None:
        write_cell_samples(samples_out, cs)
    lines = [f"Read {cs.A.shape[0]} samples of {len(cs.names)} marker robots from {', '.join(inputs)}: "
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
    record = cell_record(result, settings, frames, source="offline", inputs=list(inputs))
    for key, rec in record.between.items():
        sigma = None if rec.sigma_rotation is None else (rec.sigma_rotation, rec.sigma_translation or 0.0)
        lines.append(_pose_line(f"{key} (base to base)", rec.matrix, sigma))
    if output is not None:
        try:
            paths = write_cell_result(output, record)
        except OSError as exc:
            raise CalibrationError(f"cannot write {exc.filename or output}: {exc.strerror or exc}") from None
        lines.append(f"Written: cell result {output}; xacro properties {paths[1]}; URDF origins {paths[2]}"
                     + (f"; samples {samples_out}" if samples_out else ""))
    if not quiet:
        print("\n".join(lines), file=out, flush=True)
    failure = result.failure_line()
    if failure is not None:
        print(f"{_PROG}: error: {failure}", file=sys.stderr, flush=True)
        return 3
    return 0
