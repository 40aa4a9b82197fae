"""`axbycz_offline`: calibrate from recorded rosbag2 bags, through the live node's Pipeline.

    axbycz_offline BAG [BAG ...] [--params config/calibration.yaml] [--output result.yaml]
                   [--report report.png] [--tf-bag tf.mcap] [--method joint|paper]
                   [--robust none|ransac] [--start S] [--end S] [--previous old.yaml]

Owns the command line only: the bags are streamed by `bag.PoseBagReader`, every message
becomes the same `msgs.PoseInput` the node's subscriptions make of it (the reader checks
its fast path against `msgs.pose_input_from_msg`) and goes into `pipeline.Pipeline` one
by one, so identical messages give identical samples and the same X, Y, Z; the answer
is written with `io.result`, `io.result_text`, `io.report` and `io.bag_writer.write_tf_static`.

Exit codes: 0 success; 2 bad usage or unreadable input (bags, params file, previous
result, output paths; also a calibration that fails on what a damaged bag left);
3 not enough or degenerate data (the solver's advice is printed); 4 ``--verify``: the
stored calibration is not consistent with the samples (`apps.offline_verify`);
1 an internal error (a bug: set AXBYCZ_DEBUG=1 for the traceback); 130 interrupted.
Every error is one line on stderr, ``axbycz_offline: error: ...``. docs/OFFLINE.md has
the user documentation and the result file schema.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import yaml

from axbycz_calib.apps.bag_info import feeder, info_lines, replay_topics
from axbycz_calib.apps.offline_args import EXIT_DATA, EXIT_INTERNAL, EXIT_OK, EXIT_USAGE, PROG, build_parser
from axbycz_calib.core.errors import (
    CalibrationError,
    ConvergenceError,
    DegenerateDataError,
    InputError,
    NotEnoughSamplesError,
    UsageError,
)
from axbycz_calib.data.candidate_poses import candidate_poses_of
from axbycz_calib.data.cell_pairs import cell_names
from axbycz_calib.data.cell_store import CELL_VERSION, samples_file_version
from axbycz_calib.data.guidance import table_lines
from axbycz_calib.data.heard_tree import HeardTree
from axbycz_calib.data.params import Settings, load_params_file, node_fqn
from axbycz_calib.data.pipeline import DROP_REASONS, Pipeline
from axbycz_calib.data.store import SampleStore, read_samples_file
from axbycz_calib.io import result as result_mod
from axbycz_calib.io.bag import PoseBagReader
from axbycz_calib.io.report import observability_lines, write_report
from axbycz_calib.io.result import rpy_deg
from axbycz_calib.io.result_text import static_transform_publisher_command, urdf_joint_snippet
from axbycz_calib.io.urdf import add_y_parent, write_result_files

# What only --verify, a cell, --previous, --tf-bag or a progress bar on a terminal needs is
# imported where it is used: a plain replay's start-up does not pay for it.
__all__ = ["main", "run_args", "build_parser", "EXIT_OK", "EXIT_USAGE", "EXIT_DATA", "EXIT_INTERNAL"]


_LABELS = {"A": "sensor_robot_pose_topic", "B": "tracker_pose_topic", "C": "marker_robot_pose_topic"}
_STREAM_NAMES = {"A": "A sensor robot", "B": "B tracker", "C": "C marker robot"}
_MAX_PIPELINE_WARNINGS = 20


class _Console:
    """stderr messages that do not tear a progress bar; warnings deduplicated and capped."""

    def __init__(self, quiet: bool, verbose: bool) -> None:
        self.quiet = quiet
        self.verbose = verbose
        self.bar: Any = None
        self.pipeline_warnings = 0
        self.suppressed = 0

    def err(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)

    def warn(self, text: str) -> None:
        self.err(f"{PROG}: warning: {text}")

    def pipeline_log(self, level: int, text: str) -> None:
        """A log record of the library: warnings and errors counted and capped, the rest
        (captures) only with --verbose."""
        if level >= logging.WARNING:
            self.pipeline_warnings += 1
            if self.pipeline_warnings <= _MAX_PIPELINE_WARNINGS:
                self.warn(text)
            else:
                self.suppressed += 1
        elif self.verbose and not self.quiet:
            self.err(f"{PROG}: {text}")


def _parse_sets(items: Sequence[str]) -> dict[str, Any]:

    out: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise UsageError(f"--set {item!r}: expected NAME=VALUE")
        try:
            out[name.strip()] = yaml.safe_load(value) if value.strip() else ""
        except yaml.YAMLError:
            raise UsageError(f"--set {item!r}: value is not valid YAML") from None
    return out


def _settings(args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:

    params: dict[str, Any] = {}
    if args.params:
        params.update(load_params_file(args.params, node_fqn(args.namespace) if args.namespace else None))
    overrides = _parse_sets(args.set)
    for name, value in (("method", args.method), ("robust", args.robust), ("capture_mode", args.capture_mode)):
        if value is not None:
            overrides[name] = value
    settings = Settings.from_params(params, source=args.params or "parameters")
    if overrides:
        merged = settings.as_params()
        merged.update(overrides)
        settings = Settings.from_params(merged, source="command line")
    if settings.capture_mode == "manual":
        raise UsageError("capture_mode 'manual' needs the node's ~/capture service; use auto or continuous offline")
    return settings, overrides


def _check_output(path: str | None, what: str) -> Path | None:
    if not path:
        return None
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise UsageError(f"{what} {p}: is a directory, expected a file name")
    if not parent.is_dir():
        raise UsageError(f"{what} {p}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"{what} {p}: folder {parent} is not writable")
    return p


def _fmt_counts(counts: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in counts.items() if v) or "none"


def _drop_lines(counters: dict[str, int], undecodable: dict[str, int]) -> list[str]:

    lines = []
    for key in "ABC":
        reasons = {r: counters.get(f"dropped.{key}.{r}", 0) for r in DROP_REASONS}
        if undecodable.get(key):
            reasons["undecodable"] = undecodable[key]
        text = _fmt_counts(reasons)
        lines.append(f"  {_STREAM_NAMES[key]:<16} {text}")
    return lines


def _intake_summary(reader: Any, settings: Any, counters: dict[str, int], elapsed: float) -> list[str]:
    total = sum(reader.counts.values())
    rate = total / elapsed if elapsed > 0 else float("inf")
    lines = [f"Replayed {len(reader.paths)} bag(s): {total} pose messages in {elapsed:.1f} s ({rate:,.0f} msg/s)"]
    if "tf.transforms" in counters:
        n = counters["tf.transforms"]
        lines.append(f"tf: {n} transforms ({n / elapsed if elapsed > 0 else float('inf'):,.0f} /s), poses made "
                     + ", ".join(f"{k} {counters[f'tf.poses.{k}']}" for k in "ABC" if f"tf.poses.{k}" in counters)
                     + "; refused: " + _fmt_counts({r.split('.', 2)[2]: v for r, v in counters.items()
                                                    if r.startswith("tf.refused.") and len(r) > 13})
                     + (f"; {counters['tf.stripped_slash']} with a leading '/' stripped"
                        if counters.get("tf.stripped_slash") else ""))
    gaps = "; files missing or empty: " + ", ".join(reader.gaps) if reader.gaps else ""
    if reader.lost:
        lines.append(f"Lost to damage: {reader.lost} of the {reader.expected_total} pose messages the bags list"
                     f"{gaps} (see the warnings)")
    elif gaps:
        lines.append(f"Lost to damage{gaps} (see the warnings)")
    elif reader.damaged:
        lines.append("Damaged parts of the bags were skipped (see the warnings)")
    lines.append("Messages per topic:")
    for key in reader.topics:
        lines.append(f"  {_STREAM_NAMES.get(key, key):<16} {reader.topics[key]:<32} {reader.counts[key]}")
    lines.append("Dropped per reason:")
    lines += _drop_lines(counters, reader.undecodable)
    missing = ", ".join(
        f"no {k} {counters[f'triplets.missing.{k}']}" for k in "ABC" if counters.get(f"triplets.missing.{k}")
    )
    lines.append(
        f"Triplets: {counters.get('triplets.formed', 0)} synchronized, "
        f"{counters.get('triplets.dropped', 0)} dropped" + (f" ({missing})" if missing else "")
        + (f"; {counters['time_jumps']} backward time jump(s)" if counters.get("time_jumps") else "")
    )
    lines.append(
        f"Samples captured: {counters.get('samples.captured', 0)} (capture_mode {settings.capture_mode})"
        + (f", {counters['samples.refused_full']} refused (max_samples)"
           if counters.get("samples.refused_full") else "")
    )
    return lines


def _check_tf_streams(pipeline: Any, bags: Sequence[str]) -> None:
    """A tf stream that made no pose at all: the one line saying why."""
    tf = pipeline.tf
    if tf is None:
        return
    problems = tf.problems()
    for key in "ABC":
        if key in tf.chains and tf.poses[key] == 0:
            why = problems.get(key) or (
                f"every lookup of '{tf.chains[key][0]}' -> '{tf.chains[key][1]}' was refused ("
                + _fmt_counts({r: v for r, v in tf.buffer.refused.items() if v}) + ")")
            raise CalibrationError(f"{', '.join(str(b) for b in bags)}: stream {_STREAM_NAMES[key]} (source tf): {why}")


def _stream_fault(reader: Any, counters: dict[str, int]) -> str | None:
    """The input fault behind a replay no sample can come from: a stream whose every
    message was rejected (with how many and why), or streams whose clocks are apart."""
    where = ", ".join(str(p) for p in reader.paths)
    for key in "ABC":
        if key not in reader.topics:
            continue
        drops = {r: counters.get(f"dropped.{key}.{r}", 0) for r in DROP_REASONS}
        kept_out, undecodable = reader.checks.total(key), reader.undecodable.get(key, 0)
        total = reader.counts[key] + kept_out + undecodable
        if total and reader.counts[key] - sum(drops.values()) <= 0:
            why = ", ".join(x for x in (reader.checks.reasons(key), _fmt_counts(drops) if any(drops.values()) else "",
                                        f"undecodable {undecodable}" if undecodable else "") if x)
            return (f"{where}: every message of stream {_STREAM_NAMES[key]} ({reader.topics[key]}) was rejected: "
                    f"{total} of {total} ({why}); the input, not the motion, is at fault")
    offsets = {k: v for k, v in reader.checks.offset.items() if k in "ABC"}
    if counters.get("triplets.formed", 0) == 0 and len(offsets) == 3:
        mid = sorted(offsets.values())[1]
        apart = {k: d - mid for k, d in offsets.items() if abs(d - mid) > 1.0}
        if apart:
            start = (reader.start_ns or 0) * 1e-9

            def how(k: str, d: float) -> str:
                if abs(offsets[k] + start) < 1e6:
                    return "has stamps near zero (header.stamp not set?)"
                return f"is stamped {abs(d):.1f} s {'later' if d > 0 else 'earlier'} than the others"

            text = "; ".join(f"stream {_STREAM_NAMES[k]} ({reader.topics[k]}) {how(k, d)}" for k, d in apart.items())
            return (f"{where}: no triplet could be synchronized: {text} (stamps against log time); the clocks "
                    "of the recorded systems are not synchronized: the input, not the motion, is at fault")
    return None


def _damage_cause(reader: Any) -> str:
    """The input problem behind a failed calibration, for its error line."""
    where = ", ".join(str(p) for p in reader.paths)
    if reader.lost:
        return (f"{where}: the bag is damaged ({reader.lost} of the {reader.expected_total} pose messages it lists "
                "could not be read, see the warnings)")
    note = getattr(reader, "damage_note", None)
    return note or f"{where}: the bag is damaged (parts were skipped, see the warnings)"


def _result_lines(outcome: Any, record: Any) -> list[str]:

    res = outcome.result
    lines = [
        f"Solver: method {res.method}, init {res.init}"
        + (f", robust {record.robust}" if record.robust else "")
        + f", {res.iterations} iterations" + ("" if res.converged else " (NOT converged)"),
        f"Inliers: {record.inliers} of {record.samples_used} samples",
        "Residual RMS (inliers): "
        f"{math.degrees(res.rms_rotation):.4f} deg, {res.rms_translation * 1000:.3f} mm "
        f"(median {math.degrees(res.median_rotation):.4f} deg, {res.median_translation * 1000:.3f} mm)",
    ]
    if res.method == "point":  # a point tracker: position residuals only
        lines[-1] = (f"Residual RMS (inliers): {res.rms_translation * 1000:.3f} mm "
                     f"(median {res.median_translation * 1000:.3f} mm; a point tracker: positions only)")
    to = record.time_offset
    if to and (to.get("sigma") is not None or to.get("value") or to.get("note")):
        lines.append("Tracker time offset (stamps late by it): " + (
            f"{to['value'] * 1e3:.3f} +- {to['sigma'] * 1e3:.3f} ms (1-sigma, estimated)" if to.get("sigma") is not None
            else f"{to['value'] * 1e3:.3f} ms (given{', ' + to['note'] if to.get('note') else ''})"))
    for key in ("X", "Y", "Z"):
        t = record.transforms[key]
        p = t.matrix[:3, 3] * 1000
        r = rpy_deg(t.matrix)
        sig_t = f" +- {t.sigma_translation * 1000:.3f} mm" if t.sigma_translation is not None else ""
        sig_r = f" +- {math.degrees(t.sigma_rotation):.4f} deg" if t.sigma_rotation is not None else ""
        lines.append(f"{key} {t.description} ({t.parent} -> {t.child}):")
        lines.append(f"    translation [mm]  {p[0]:10.3f} {p[1]:10.3f} {p[2]:10.3f}{sig_t}")
        lines.append(f"    rpy [deg]         {r[0]:10.4f} {r[1]:10.4f} {r[2]:10.4f}{sig_r}"
                     + ("" if t.rotation_calibrated else "  (not calibrated: a point tracker)"))
    if res.sigma is None:
        lines.append("(no 1-sigma: this method gives no covariance)")
    obs = getattr(res, "observability", None)
    if obs is not None:
        rc = getattr(obs, "rotation_condition", None)
        tc = getattr(obs, "translation_condition", None)
        if rc is not None and tc is not None:
            sv_r = float(np.min(obs.rotation_singular_values))
            sv_t = float(np.min(obs.translation_singular_values))
            lines.append(
                f"Observability: condition number rotation {rc:.3g}, translation {tc:.3g} "
                f"(smallest singular value {sv_r:.3g}, {sv_t:.3g})"
            )
        else:
            lines += observability_lines(obs)
    for w in record.warnings:
        lines.append(f"Solver warning: {w}")
    if outcome.convention_warning:
        lines.append(f"WARNING (conventions): {outcome.convention_warning}")
    return lines


def _paste_lines(record: Any) -> list[str]:
    lines = ["", "static_transform_publisher:"]
    for key in ("Y", "X", "Z"):
        lines.append("  " + static_transform_publisher_command(record.transforms[key]))
    lines += ["", "URDF:"]
    for key in ("Y", "X", "Z"):
        lines += ["  " + ln for ln in urdf_joint_snippet(record.transforms[key]).splitlines()]
    return lines


def _add_y_parent(record: Any, settings: Any, console: _Console, tf_static: Sequence[Any] = ()) -> None:
    """With y_parent_frame set: T_yparent_markerbase added to the record, the sensor base
    placement taken from the y_parent_transform parameter, else from the bags' /tf_static
    (`tf_static`: their TransformStamped messages, composed over as many hops as it takes)."""
    tree = HeardTree()
    tree.add(tf_static, "/tf_static in the bag")
    added, note = add_y_parent(record, settings.y_parent_frame, settings.y_parent_transform,
                               tree.lookup if tf_static else None)
    if note and not added:
        console.warn(note)


def _write_result_files(output: Path, record: Any) -> str:
    """The result YAML with its .xacro properties and .urdf origins; the latter two, said."""
    paths = write_result_files(output, record)
    return f"xacro properties {paths[1]}; URDF origins {paths[2]}"


def _progress(console: _Console, total: int | None, quiet: bool) -> Any:
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="msg", unit_scale=True, file=sys.stderr, dynamic_ncols=True,
                desc="replay", leave=False)


def _replay(reader: Any, pipeline: Any, console: _Console, quiet: bool) -> None:
    """Every message into the pipeline, one by one, as the node's subscriptions do."""
    bar = _progress(console, reader.expected_count, quiet)
    console.bar = bar
    add = feeder(pipeline, reader.topics)
    try:
        if bar is None:
            for key, pose, _ in reader:
                add(key, pose)
        else:
            n = 0
            for key, pose, _ in reader:
                add(key, pose)
                n += 1
                if n == 2000:  # batch the bar updates: tqdm per message costs ~1 us
                    bar.update(n)
                    n = 0
            bar.update(n)
    finally:
        if bar is not None:
            bar.close()
        console.bar = None


class _ConsoleHandler(logging.Handler):
    """The library's log records (logger ``axbycz_calib``) to `_Console.pipeline_log`."""

    def __init__(self, console: _Console) -> None:
        super().__init__()
        self.console = console

    def emit(self, record: logging.LogRecord) -> None:
        self.console.pipeline_log(record.levelno, record.getMessage())


def _run(args: argparse.Namespace, out: TextIO) -> int:
    console = _Console(args.quiet, args.verbose)
    lib = logging.getLogger("axbycz_calib")
    handler = _ConsoleHandler(console)
    saved = lib.level, lib.propagate
    lib.addHandler(handler)
    lib.setLevel(logging.INFO if args.verbose and not args.quiet else logging.WARNING)
    lib.propagate = False  # printed once, by the handler
    try:
        return _run_with(args, out, console)
    finally:
        lib.removeHandler(handler)
        lib.setLevel(saved[0])
        lib.propagate = saved[1]


def _run_with(args: argparse.Namespace, out: TextIO, console: _Console) -> int:
    if args.info:
        print("\n".join(info_lines(args.bags, console.warn)), file=out, flush=True)
        return EXIT_OK

    # --- everything that can be checked before a long replay ----------------------------
    if args.start is not None and (not math.isfinite(args.start) or args.start < 0):
        raise UsageError(f"--start {args.start}: must be a number of seconds >= 0")
    if args.end is not None and not math.isfinite(args.end):
        raise UsageError(f"--end {args.end}: must be a number of seconds")
    if args.start is not None and args.end is not None and args.end <= args.start:
        raise UsageError(f"--end {args.end} must be after --start {args.start}")
    settings, _ = _settings(args)
    output = _check_output(args.output, "--output")
    report_path = _check_output(args.report, "--report")
    tf_path = _check_output(args.tf_bag, "--tf-bag")
    samples_path = _check_output(args.samples, "--samples")
    for a, b, what in ((output, report_path, "--output and --report"), (output, tf_path, "--output and --tf-bag"),
                       (report_path, tf_path, "--report and --tf-bag")):
        if a is not None and b is not None and a.resolve() == b.resolve():
            raise UsageError(f"{what} name the same file {a}")
    if report_path is not None and importlib.util.find_spec("matplotlib") is None:
        raise UsageError("--report needs matplotlib (pip install 'axbycz_calib[report]')")
    previous = result_mod.read_result(args.previous) if args.previous else None
    if args.repair and not args.verify:
        raise UsageError("--repair needs --verify RESULT (the calibration to repair)")
    if args.verify and (report_path or tf_path):
        raise UsageError("--report and --tf-bag need a calibration: not with --verify")
    reference = None
    if args.verify:
        from axbycz_calib.io.reference import load_reference

        reference = load_reference(args.verify, settings)
    samples_in = [b for b in args.bags if str(b).endswith(".jsonl")]
    if samples_in and len(samples_in) != len(args.bags):
        raise UsageError("give either bags or samples files (.jsonl), not both")
    if any(samples_file_version(p) == CELL_VERSION for p in samples_in):  # a cell: K marker robots
        from axbycz_calib.apps.offline_cell import run_cell

        return run_cell(samples_in, settings, output, args.quiet, out)
    if args.marker_robots or (settings.marker_robots and not samples_in):  # a cell's bags: one solve
        from axbycz_calib.apps.offline_cell import cell_frames, cell_from_bags, solve_cell_samples

        if samples_in:
            raise UsageError("--marker-robots is for bags; a cell samples file names its robots itself")
        if args.marker_robots:
            settings = settings.replace(marker_robots=args.marker_robots)
        extra = cell_names(settings)[1:]
        cs = cell_from_bags(args.bags, settings, extra, console.warn, args.start, args.end)
        return solve_cell_samples(cs, [str(b) for b in args.bags], settings, output, args.quiet, out, samples_path,
                                  cell_frames(settings))

    if settings.robot_params:  # a <robot>.<key> parameter without a cell: one line
        cell_names(settings)

    # --- replay ---------------------------------------------------------------------------------
    store = None
    poses = candidate_poses_of(settings)  # before the samples file is opened
    if samples_path is not None:
        store = SampleStore(samples_path, settings.max_samples, resume=False, point=settings.tracker_type == "point")
    # the captures' guidance is for the summary's table: run when it asks (--verbose: in line, for its lines)
    pipeline = Pipeline(settings, store=store, poses=poses, guide_later=not (args.verbose and not args.quiet))
    if pipeline.tf is not None:  # a chain's lasting problem said at the end, when the whole bag is known
        pipeline.tf.live = False
    t0 = time.perf_counter()
    reader: Any = None
    tf_static: list[Any] = []
    if samples_in:  # the node's samples files, removals applied: the same captures again
        for path in samples_in:
            smp_in = read_samples_file(path)
            for i in range(len(smp_in)):
                pipeline.add_sample(smp_in.sample(i))
    else:
        topics, types, labels, optional = replay_topics(settings)
        with PoseBagReader(args.bags, topics, labels=labels, start=args.start, end=args.end,
                           warn=console.warn, poses=True, types=types, optional=optional) as reader:
            _replay(reader, pipeline, console, args.quiet)
            pipeline.release_waiting()  # as the live node does when it stops
            reader.check_complete()
            _check_tf_streams(pipeline, args.bags)
            tf_static = reader.tf_static() if settings.y_parent_frame and not settings.y_parent_transform else []
    elapsed = time.perf_counter() - t0
    if console.suppressed:
        console.warn(f"{console.suppressed} more pipeline warnings not shown")
    counters = pipeline.counters()
    samples = pipeline.samples()
    if store is not None:
        store.close()

    def say(lines: Sequence[str]) -> None:
        if not args.quiet:
            print("\n".join(lines), file=out, flush=True)

    if reader is not None:
        say(_intake_summary(reader, settings, counters, elapsed))
    else:
        say([f"Read {len(samples)} samples from {', '.join(str(p) for p in samples_in)} (removal records applied)"])
    rows = [] if args.quiet else pipeline.guidance_rows()  # quiet: never guided
    if rows:
        say(["Guidance per capture (predicted 1-sigma of X, Y, Z; the hint for the next sample):"]
            + ["  " + ln for ln in table_lines(rows)])

    fault = _stream_fault(reader, counters) if reader is not None else None
    if fault is not None:
        print(f"{PROG}: error: {fault}", file=sys.stderr, flush=True)
        return EXIT_USAGE

    if reference is not None:
        from axbycz_calib.apps import offline_verify

        try:
            return offline_verify.run_verify(reference, samples, output, args.repair, args.bags, say, console.warn)
        except NotEnoughSamplesError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
            return EXIT_DATA

    # --- solve ---------------------------------------------------------------------------------
    try:
        outcome = pipeline.solve()
    except (NotEnoughSamplesError, DegenerateDataError, ConvergenceError) as exc:
        advice = getattr(exc, "advice", "")
        msg = str(exc)
        if advice and advice not in msg:
            msg = f"{msg}: {advice}"
        if reader is not None and (reader.lost or reader.damaged):  # the input is at fault, not the motion
            gist = str(exc).split(": ", 1)[0]  # without the advice on the motion: not the cause
            print(f"{PROG}: error: {_damage_cause(reader)}; what could be read is not enough to calibrate "
                  f"({gist})", file=sys.stderr, flush=True)
            return EXIT_USAGE
        print(f"{PROG}: error: {msg}", file=sys.stderr, flush=True)
        return EXIT_DATA
    except InputError as exc:  # the pipeline let a malformed sample through: a data problem
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_DATA

    robust = None if settings.robust == "none" else settings.robust
    extra = {} if reader is None else {
        "replay": {
            "params_file": str(args.params) if args.params else None,
            "overrides": _parse_sets(args.set) or None,
            "window_s": [args.start, args.end],
            "topics": dict(settings.topics),
            "messages": {k: int(v) for k, v in reader.counts.items()},
            "dropped": {k: int(v) for k, v in counters.items() if k.startswith("dropped.") and v},
            "undecodable": {k: int(v) for k, v in reader.undecodable.items() if v},
            "messages_lost": int(reader.lost),
            "capture_mode": settings.capture_mode,
            "bag_warnings": list(reader.warnings),
        }
    }
    record = result_mod.from_calibration(
        outcome.result, settings, source="offline", input_bags=[str(b) for b in args.bags],
        convention_warning=outcome.convention_warning, robust=robust, extra=extra, tails=outcome.tails,
    )
    _add_y_parent(record, settings, console, tf_static)
    say(_result_lines(outcome, record))
    if outcome.convention_warning and args.quiet:
        console.warn(outcome.convention_warning)

    if previous is not None:
        from axbycz_calib.io.compare import compare, format_comparison

        say([""] + format_comparison(compare(previous, record), str(args.previous)))
    say(_paste_lines(record))

    # --- outputs --------------------------------------------------------------------------------
    written = []
    try:
        if output is not None:
            exports = _write_result_files(output, record)
            written.append(f"result {output}")
        if report_path is not None:

            title = "AXB = YCZ calibration: " + ", ".join(Path(b).name for b in args.bags)
            write_report(report_path, samples.A, samples.B, samples.C, outcome.result, record=record, title=title)
            written.append(f"report {report_path}")
        if tf_path is not None:
            from axbycz_calib.io.bag_writer import write_tf_static

            stamp = (reader.start_ns or 0) if reader is not None else 0
            write_tf_static(tf_path, [record.transforms[k] for k in ("Y", "X", "Z")], stamp)
            written.append(f"tf bag {tf_path}")
        if samples_path is not None:
            written.append(f"samples {samples_path}")
        if output is not None:
            written.append(exports)
    except OSError as exc:
        raise UsageError(f"cannot write {exc.filename or 'output'}: {exc.strerror or exc}") from None
    if written:
        say(["", "Written: " + "; ".join(written)])
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Console script entry point; returns the exit code (see the module docstring)."""
    return run_args(build_parser().parse_args(argv))  # exits 2 itself on bad usage, as promised


def run_args(args: argparse.Namespace) -> int:
    """The program on its parsed command line (`offline_args.main` parses it first)."""
    try:
        return _run(args, sys.stdout)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    except CalibrationError as exc:  # bags, params file, previous result: all input problems
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr, flush=True)
        return 130
    except BrokenPipeError:  # `axbycz_offline ... | head`
        with contextlib.suppress(OSError):  # stdout is replaced for the rest of the process, never closed
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115
        return EXIT_OK
    except Exception as exc:  # one line, never a traceback (unless asked)
        if os.environ.get("AXBYCZ_DEBUG"):
            raise
        print(
            f"{PROG}: internal error: {type(exc).__name__}: {exc} "
            "(set AXBYCZ_DEBUG=1 for the traceback; please report it)",
            file=sys.stderr, flush=True,
        )
        return EXIT_INTERNAL




if __name__ == "__main__":
    sys.exit(main())
