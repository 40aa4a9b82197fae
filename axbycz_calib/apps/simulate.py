"""Console script ``axbycz_simulate``: simulated two-robot recordings, to a bag or live.

Owns the entry point (`main`: flags checked, exit codes, one-line errors) and bag mode
(`run_bag`: the bag and its ground-truth YAML, and the summary printed). The flags and
their translation to `StreamSettings` are `simulate_args`; ``--live`` (rclpy publishing,
``--record``) is `simulate_live`; a cell (``--marker-robots N``) live and its truth file
are `simulate_cell`.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.apps.simulate_args import (
    PROG,
    build_parser,
    check_outputs,
    say,
    settings_from_args,
    truth_target,
)
from axbycz_calib.apps.simulate_cell import run_live_cell, write_cell_truth
from axbycz_calib.apps.simulate_live import run_live
from axbycz_calib.core.errors import CalibrationError, UsageError
from axbycz_calib.data.candidate_poses import write_candidate_poses
from axbycz_calib.sim.cell_streams import write_cell_bag
from axbycz_calib.sim.paper import sample_joint_pairs
from axbycz_calib.sim.puma import puma560_fk
from axbycz_calib.sim.recording import write_bag
from axbycz_calib.sim.settings import StreamSettings
from axbycz_calib.sim.truth import write_truth

__all__ = ["PROG", "build_parser", "main", "run_bag", "settings_from_args"]


def _summary_dict(summary: Any, **more: Any) -> dict[str, Any]:
    return {
        "messages": {k: int(v) for k, v in summary.messages.items()},
        "messages_total": int(summary.total),
        "duration_s": float(summary.duration),
        "configurations_completed": int(summary.configurations_completed),
        "tracker_samples": int(summary.tracker_samples),
        "tracker_lost_dropout": int(summary.lost_dropout),
        "tracker_lost_out_of_view": int(summary.lost_out_of_view),
        "tracker_spikes": int(summary.spikes),
        "tracker_outlier_messages": int(summary.outlier_messages),
        "truncated": bool(summary.truncated),
        **more,
    }


def run_bag(args: argparse.Namespace, settings: StreamSettings) -> int:
    """Write the bag and its truth file; print a summary."""
    bag = args.out
    truth = truth_target(args, bag)
    check_outputs(args, bag, truth)
    t0 = time.perf_counter()
    show = (lambda done, total: print(f"\r  block {done}/{total}", end="", file=sys.stderr, flush=True)) \
        if (not args.quiet and sys.stderr.isatty()) else None
    plan, summary = write_bag(bag, settings, storage=args.storage, overwrite=args.force, progress=show,
                              tf=args.tf)
    if show is not None:
        print(file=sys.stderr)
    if settings.max_messages is not None and summary.total < settings.max_messages:
        # The estimate of configurations fell short (unusual settings): try once with twice as many.
        plan, summary = write_bag(bag, replace(settings, configurations=settings.configurations * 2),
                                  storage=args.storage, overwrite=True)
    elapsed = time.perf_counter() - t0
    write_truth(truth, plan, _summary_dict(summary, bag=str(summary.path)), source_bag=str(summary.path))
    topics = settings.topics
    say(args, f"bag: {summary.path} ({summary.bytes / 1e6:.1f} MB, {summary.duration:.1f} s of "
               f"recording, {plan.n} configurations, seed {plan.seed})")
    for key in ("A", "C", "B"):
        say(args, f"  {topics[key]}: {summary.messages[key]} messages (frame_id {settings.frame_id(key)})")
    lost = summary.lost_dropout + summary.lost_out_of_view
    if summary.tracker_samples:
        say(args, f"  tracker: {lost} of {summary.tracker_samples} measurements not published "
                   f"({summary.lost_dropout} dropouts, {summary.lost_out_of_view} out of view), "
                   f"{int(plan.outlier.sum())} outlier configurations, {summary.spikes} spikes")
    say(args, f"truth: {truth}")
    print(f"{PROG}: wrote {summary.total} messages in {elapsed:.2f} s "
          f"({summary.total / max(elapsed, 1e-9):,.0f} messages/s) to {summary.path}", flush=True)
    return 0


def run_cell_bag(args: argparse.Namespace, settings: StreamSettings) -> int:
    """``--marker-robots N``: the cell's bag (every robot's streams) and its truth file."""
    bag = args.out
    truth = truth_target(args, bag)
    check_outputs(args, bag, truth)
    t0 = time.perf_counter()
    plans, robots, path, counts = write_cell_bag(bag, settings, args.marker_robots, args.out_of_view,
                                                 storage=args.storage, overwrite=args.force, tf=args.tf)
    elapsed = time.perf_counter() - t0
    write_cell_truth(truth, settings, robots, str(path))
    say(args, f"bag: {path} ({plans[0].n} configurations, {len(robots)} marker robots, seed {plans[0].seed})")
    for topic, c in counts.items():
        say(args, f"  {topic}: {c} messages" + (" (as /tf trees)" if args.tf else ""))
    say(args, f"truth: {truth} (one section per marker robot)")
    print(f"{PROG}: wrote {sum(counts.values())} messages in {elapsed:.2f} s to {path}", flush=True)
    return 0


def write_candidates(args: argparse.Namespace, settings: StreamSettings) -> None:
    """``--candidate-poses``: reachable pose pairs of the simulated cell, marker in view."""
    path = Path(args.candidate_poses)
    if path.exists() and not args.force:
        raise UsageError(f"{path} exists (give --force to overwrite)")
    rng = np.random.default_rng(None if settings.seed is None else [settings.seed, 7])  # not the recording's draws
    qa, qc = sample_joint_pairs(rng, args.candidate_count, settings.truth, settings.view)
    write_candidate_poses(path, puma560_fk(qa), puma560_fk(qc))
    say(args, f"candidate poses: {path} ({args.candidate_count} pose pairs in view of the tracker)")


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``axbycz_simulate``; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if not args.live and not args.out and not args.candidate_poses:
            raise UsageError("give --out PATH (or --live, or --candidate-poses PATH)")
        if args.record and not args.live:
            raise UsageError("--record is for --live mode; use --out PATH to write a bag")
        if args.live and args.record and args.out:
            raise UsageError("in --live mode give --record or --out, not both")
        if args.live and args.messages is not None:
            raise UsageError("--messages is for bag mode, not --live")
        settings = settings_from_args(args)
        if args.candidate_poses:
            write_candidates(args, settings)
            if not args.live and not args.out:
                return 0
        if args.live:
            try:
                import rclpy  # noqa: F401
            except Exception as err:  # ImportError, or a missing shared library (OSError)
                raise UsageError(f"--live needs rclpy (ROS 2 Jazzy), which cannot be imported: "
                                 f"{type(err).__name__}: {err}") from None
            return run_live_cell(args, settings) if args.marker_robots > 1 else run_live(args, settings)
        # SIGTERM like Ctrl-C: the partial bag is removed, not left behind.
        signal.signal(signal.SIGTERM, _raise_interrupt)
        if args.marker_robots > 1:
            if args.messages is not None:
                raise UsageError("--marker-robots: the cell's bag is one whole recording (no --messages)")
            return run_cell_bag(args, settings)
        return run_bag(args, settings)
    except (UsageError, CalibrationError, OSError) as err:
        msg = str(err) if isinstance(err, (UsageError, CalibrationError)) else (
            f"{getattr(err, 'filename', '') or ''}: {err.strerror or err}".lstrip(": "))
        print(f"{PROG}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # Bag mode (live mode handles Ctrl-C itself): the partial bag was removed.
        print(f"{PROG}: interrupted, nothing written", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
