"""Console script ``axbycz_simulate``: simulated two-robot recordings, to a bag or live.

Owns the command line of the stream simulator (``streams``): flags -> `StreamSettings`,
writing the bag and its ground-truth YAML, and ``--live``: publishing the same streams
over ROS 2 with rclpy (imported only in live mode) in real time or ``--rate`` times
faster, optionally recording exactly the published bytes to a bag (``--record``).

Time in live mode: stamps are simulated time, which starts at the wall clock and runs
``--rate`` times faster than it (at --rate 1 stamps are the wall clock); durations,
speeds and the tracker time offset keep their meaning in stamp time, so a capture policy
tuned in seconds works at any rate. ``--clock`` also publishes /clock with that time for
nodes run with use_sim_time. Publication is paced by time.monotonic against absolute
due times, so there is no drift however long it runs.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.core.errors import CalibrationError, UsageError

PROG = "axbycz_simulate"
_DEG = math.pi / 180.0
_MM = 1e-3


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad flag as one line (no usage dump) and exits 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(2)


class _Help(argparse.HelpFormatter):
    """Appends '(default: X)' where a default exists and the help does not state one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        value = action.default
        if "[default" in text or value is None or value is False or value == argparse.SUPPRESS:
            return text
        if isinstance(value, float):
            value = f"{value:.0f}" if value.is_integer() else f"{value:.6g}"
        return f"{text} (default: {value})"


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return v


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return v


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _nonneg(text: str) -> float:
    v = _finite(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _positive(text: str) -> float:
    v = _finite(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _ratio(text: str) -> float:
    v = _finite(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a ratio in [0, 1], got {text!r}")
    return v


def _dropout(text: str) -> float:
    v = _finite(text)
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"expected a ratio in [0, 1), got {text!r}")
    return v


def _pose6(text: str) -> np.ndarray:
    """'x,y,z,roll,pitch,yaw' in mm and deg -> 4x4 pose (m)."""
    from scipy.spatial.transform import Rotation

    from axbycz_calib.core.lie import make_pose

    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) != 6 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(
            f"expected 6 numbers 'x,y,z,roll,pitch,yaw' (mm, deg), got {text!r}")
    R = Rotation.from_euler("xyz", vals[3:], degrees=True).as_matrix()
    return make_pose(R, np.array(vals[:3]) * _MM)


def build_parser() -> argparse.ArgumentParser:
    """The command line; every flag documents its unit and default."""
    from axbycz_calib.sim.paper import ViewLimits
    from axbycz_calib.sim.settings import DEFAULT_FRAMES, DEFAULT_TOPICS, StreamSettings

    d = StreamSettings()
    v = ViewLimits()
    p = _Parser(
        prog=PROG,
        formatter_class=_Help,
        description=(
            "Simulate a two-robot AXB = YCZ recording: two PUMA 560 arms (tracker on the sensor "
            "arm, marker on the marker arm) move, settle and dwell at random joint configurations "
            "with the marker in view; three geometry_msgs/PoseStamped streams (A: sensor robot "
            "base -> hand, C: marker robot base -> flange, B: tracker -> marker). Writes a bag "
            "(MCAP by default) and a ground-truth YAML beside it, or publishes live over ROS 2."),
        epilog=(
            "Examples:  axbycz_simulate --out sim.mcap --configurations 40 --noise high --dropout 0.3 "
            "--seed 1  |  axbycz_simulate --live --rate 4 --record live.mcap  |  axbycz_simulate "
            "--out big.mcap --messages 300000 --quiet.  Exit codes: 0 done (also after Ctrl-C in "
            "live mode), 1 live mode found no subscriber in time, 2 bad usage or input, 130 bag mode interrupted."),
    )
    g = p.add_argument_group("output")
    g.add_argument("--out", metavar="PATH",
                   help="bag to write: NAME.mcap (one MCAP file), NAME.db3 (one sqlite3 file), or a "
                        "rosbag2 directory (MCAP storage); in --live mode the same as --record")
    g.add_argument("--truth-out", metavar="PATH",
                   help="ground-truth YAML (result schema) [default: <bag stem>_truth.yaml beside the bag]")
    g.add_argument("--storage", choices=("mcap", "sqlite3"), default=None,
                   help="storage of a directory bag [default: from the suffix, else mcap]")
    g.add_argument("--force", action="store_true", help="overwrite an existing bag / truth file")
    g.add_argument("--messages", type=_positive_int, metavar="N",
                   help="write exactly N messages in total (chooses --configurations to reach N; "
                        "for throughput benchmarks)")
    g.add_argument("--quiet", action="store_true", help="print only errors and the final summary line")

    g = p.add_argument_group("motion")
    g.add_argument("--configurations", type=_positive_int, default=d.configurations, metavar="N",
                   help="joint configuration pairs to visit (each: move, settle, dwell)")
    g.add_argument("--seed", type=_nonneg_int, default=d.seed, metavar="N",
                   help="random seed: the same seed and flags give the same recording")
    g.add_argument("--robot-rate", type=_positive, default=d.robot_rate, metavar="HZ",
                   help="publication rate of both robot poses (A and C), Hz")
    g.add_argument("--tracker-rate", type=_positive, default=d.tracker_rate, metavar="HZ",
                   help="measurement rate of the tracker (B), Hz")
    g.add_argument("--move-time", type=_nonneg, default=d.move_time, metavar="S",
                   help="minimum duration of the minimum-jerk joint-space move between two configurations, s")
    g.add_argument("--max-joint-speed", type=_positive, default=math.degrees(d.max_joint_speed),
                   metavar="DEG_S", help="peak joint speed, deg/s (a longer move is used when exceeded)")
    g.add_argument("--settle-time", type=_nonneg, default=d.settle_time, metavar="S",
                   help="duration of the decaying vibration after arrival, s")
    g.add_argument("--settle-amplitude", type=_nonneg, default=math.degrees(d.settle_amplitude),
                   metavar="DEG", help="joint vibration amplitude at arrival, deg")
    g.add_argument("--settle-frequency", type=_nonneg, default=d.settle_frequency, metavar="HZ",
                   help="joint vibration frequency, Hz")
    g.add_argument("--dwell-time", type=_positive, default=d.dwell_time, metavar="S",
                   help="perfectly still time at each configuration, s")
    g.add_argument("--fov", type=_positive, default=v.fov_deg, metavar="DEG",
                   help="tracker field of view (full cone angle about its +z), deg")
    g.add_argument("--min-range", type=_nonneg, default=v.min_range, metavar="M",
                   help="tracker minimum measuring distance, m")
    g.add_argument("--max-range", type=_positive, default=v.max_range, metavar="M",
                   help="tracker maximum measuring distance, m")
    g.add_argument("--marker-fov", type=_positive, default=None, metavar="DEG",
                   help="the marker must face the tracker within this full cone angle, deg [default: not required]")

    g = p.add_argument_group("noise (per configuration, constant over a dwell) and jitter (per message)")
    g.add_argument("--noise", choices=("none", "low", "medium", "high"), default=None,
                   help="Table II level of the per-configuration error of A, B, C (uniform, eq. 67-68) "
                        "[default: medium]")
    g.add_argument("--gaussian", action="store_true",
                   help="draw the --noise level as Gaussian of the same covariance instead of uniform")
    g.add_argument("--sigma-deg", type=_nonneg, metavar="DEG",
                   help="instead of --noise: Gaussian per-axis 1-sigma of the robots' (A, C) rotation error, deg")
    g.add_argument("--sigma-mm", type=_nonneg, metavar="MM",
                   help="instead of --noise: Gaussian per-axis 1-sigma of the robots' translation error, mm")
    g.add_argument("--tracker-sigma-deg", type=_nonneg, metavar="DEG",
                   help="with --sigma-*: tracker (B) rotation 1-sigma, deg [default: 2 x --sigma-deg, as Table II]")
    g.add_argument("--tracker-sigma-mm", type=_nonneg, metavar="MM",
                   help="with --sigma-*: tracker translation 1-sigma, mm [default: 2 x --sigma-mm]")
    g.add_argument("--robot-jitter-deg", type=_nonneg, default=math.degrees(d.robot_jitter_rot),
                   metavar="DEG", help="per-message Gaussian jitter of A and C rotation (per axis), deg")
    g.add_argument("--robot-jitter-mm", type=_nonneg, default=d.robot_jitter_trans / _MM,
                   metavar="MM", help="per-message jitter of A and C translation (per axis), mm")
    g.add_argument("--tracker-jitter-deg", type=_nonneg, default=math.degrees(d.tracker_jitter_rot),
                   metavar="DEG", help="per-message jitter of B rotation (per axis), deg")
    g.add_argument("--tracker-jitter-mm", type=_nonneg, default=d.tracker_jitter_trans / _MM,
                   metavar="MM", help="per-message jitter of B translation (per axis), mm")
    g.add_argument("--ideal", action="store_true",
                   help="noise-free: --noise none and all jitter 0 (poses then satisfy AXB = YCZ exactly)")

    g = p.add_argument_group("tracker imperfections")
    g.add_argument("--dropout", type=_dropout, default=d.dropout, metavar="RATIO",
                   help="fraction of tracker messages lost, in [0, 1) (Table III reports 0.25-0.6); "
                        "losses while the marker is out of view come on top")
    g.add_argument("--dropout-burst", type=_nonneg, default=d.dropout_burst, metavar="S",
                   help="mean length of a dropout burst, s (occlusions); 0 = independent losses")
    g.add_argument("--outliers", type=_ratio, default=d.outliers, metavar="RATIO",
                   help="fraction of configurations whose tracker poses carry a gross error (3-10 deg, "
                        "15-60 mm) for their whole settle and dwell")
    g.add_argument("--spikes", type=_ratio, default=d.spikes, metavar="RATIO",
                   help="fraction of tracker messages replaced by a single-message gross error")
    g.add_argument("--time-offset", type=_finite, default=d.time_offset, metavar="S",
                   help="constant offset added to every tracker stamp, s (stamp = measurement time + "
                        "offset; positive = uncompensated latency)")
    g.add_argument("--stamp-jitter", type=_nonneg, default=d.stamp_jitter, metavar="S",
                   help="1-sigma jitter of tracker stamps, s (clipped to 0.45 of the tracker period)")

    g = p.add_argument_group("ground truth, topics and frames")
    g.add_argument("--truth", metavar="FILE",
                   help="X, Y, Z from a result-schema YAML/JSON file (e.g. a previous *_truth.yaml) "
                        "[default: Table I]")
    for key, what in (("x", "X = T_hand_eye"), ("y", "Y = T_sensorbase_markerbase"),
                      ("z", "Z = T_flange_tool")):
        g.add_argument(f"--truth-{key}", type=_pose6, metavar="'x,y,z,r,p,y'",
                       help=f"{what} as 'x,y,z,roll,pitch,yaw' in mm and deg (fixed axes; overrides --truth)")
    g.add_argument("--params", metavar="FILE",
                   help="take topic and frame names from the node's ROS params file "
                        "(config/calibration.yaml); explicit flags below win")
    g.add_argument("--sensor-topic", default=None, metavar="TOPIC",
                   help=f"topic of A [default: {DEFAULT_TOPICS['A']}]")
    g.add_argument("--marker-topic", default=None, metavar="TOPIC",
                   help=f"topic of C [default: {DEFAULT_TOPICS['C']}]")
    g.add_argument("--tracker-topic", default=None, metavar="TOPIC",
                   help=f"topic of B [default: {DEFAULT_TOPICS['B']}]")
    frame_help = {
        "sensor_base_frame": "sensor robot base: header.frame_id of A, parent of Y",
        "sensor_hand_frame": "sensor robot hand: parent of X (the child of A)",
        "eye_frame": "tracker: header.frame_id of B, child of X",
        "marker_base_frame": "marker robot base: header.frame_id of C, child of Y",
        "marker_flange_frame": "marker robot flange: parent of Z (the child of C)",
        "tool_frame": "marker (tool): child of Z (the child of B)",
    }
    for name, value in DEFAULT_FRAMES.items():
        g.add_argument("--" + name.replace("_", "-"), default=None, metavar="FRAME",
                       help=f"{frame_help[name]} [default: {value}]")
    g.add_argument("--start-time", type=_nonneg, default=d.start_time, metavar="S",
                   help="bag mode: stamp of the first message, epoch seconds")

    g = p.add_argument_group("live mode (rclpy)")
    g.add_argument("--live", action="store_true",
                   help="publish the streams over ROS 2 (ROS_DOMAIN_ID from the environment) instead of writing a bag")
    g.add_argument("--rate", type=_positive, default=1.0, metavar="K",
                   help="play K times faster than real time (stamps advance K s per wall second)")
    g.add_argument("--loop", action="store_true", help="start over after the last configuration, until Ctrl-C")
    g.add_argument("--record", metavar="PATH",
                   help="also write every published message (same bytes, same stamps) to this bag")
    g.add_argument("--qos-depth", type=_positive_int, default=100, metavar="N", help="publisher history depth")
    g.add_argument("--qos-reliability", choices=("reliable", "best_effort"), default="reliable",
                   help="publisher reliability")
    g.add_argument("--wait-subscribers", type=_nonneg_int, default=0, metavar="N",
                   help="before starting, wait until each topic has at least N subscribers")
    g.add_argument("--wait-timeout", type=_positive, default=30.0, metavar="S",
                   help="give up waiting for subscribers after S seconds (exit 1)")
    g.add_argument("--clock", action="store_true",
                   help="also publish /clock (rosgraph_msgs/Clock, 100 Hz of simulated time) for use_sim_time nodes")
    g.add_argument("--linger", type=_nonneg, default=1.0, metavar="S",
                   help="after the last message, wait up to S seconds for reliable delivery to be acknowledged")
    return p


def settings_from_args(args: argparse.Namespace):
    """Flags -> validated `StreamSettings` (UsageError / CalibrationError on bad input)."""
    from axbycz_calib.sim.paper import PAPER_NOISE, TRUTH_TABLE_I, NoiseLevel, ViewLimits
    from axbycz_calib.sim.settings import DEFAULT_FRAMES, DEFAULT_TOPICS, StreamSettings
    from axbycz_calib.sim.truth import load_truth

    sigma_flags = [args.sigma_deg, args.sigma_mm, args.tracker_sigma_deg, args.tracker_sigma_mm]
    if args.ideal and (args.noise not in (None, "none") or any(x is not None for x in sigma_flags)):
        raise UsageError("--ideal is noise-free: do not combine it with --noise or --sigma-*")
    gaussian = args.gaussian
    if any(x is not None for x in sigma_flags):
        if args.noise is not None:
            raise UsageError("give either --noise LEVEL or --sigma-deg/--sigma-mm, not both")
        if args.sigma_deg is None and args.sigma_mm is None:
            raise UsageError("--tracker-sigma-* needs --sigma-deg and/or --sigma-mm for the robots")
        rd = (args.sigma_deg or 0.0) * _DEG
        tm = (args.sigma_mm or 0.0) * _MM
        rb = args.tracker_sigma_deg * _DEG if args.tracker_sigma_deg is not None else 2 * rd
        tb = args.tracker_sigma_mm * _MM if args.tracker_sigma_mm is not None else 2 * tm
        # add_noise's Gaussian mode uses sigma = amplitude / 3 (same covariance as Table II).
        noise = NoiseLevel(3 * rd, 3 * tm, 3 * rb, 3 * tb, 3 * rd, 3 * tm, name="gaussian")
        gaussian = True
    else:
        level = "none" if args.ideal else (args.noise or "medium")
        noise = None if level == "none" else PAPER_NOISE[level]

    truth = TRUTH_TABLE_I
    if args.truth:
        truth = load_truth(args.truth)
    truth = tuple(
        given if given is not None else base
        for given, base in zip((args.truth_x, args.truth_y, args.truth_z), truth)
    )

    topics = dict(DEFAULT_TOPICS)
    frames = dict(DEFAULT_FRAMES)
    if args.params:
        from axbycz_calib.data.params import load_params_file

        values = load_params_file(args.params)
        for key, name in (("A", "sensor_robot_pose_topic"), ("B", "tracker_pose_topic"),
                          ("C", "marker_robot_pose_topic")):
            if name in values:
                topics[key] = values[name]
        for name in frames:
            if name in values:
                frames[name] = values[name]
    for key, flag in (("A", args.sensor_topic), ("B", args.tracker_topic), ("C", args.marker_topic)):
        if flag is not None:
            topics[key] = flag
    for name in frames:
        value = getattr(args, name)
        if value is not None:
            frames[name] = value

    jit = (0.0, 0.0, 0.0, 0.0) if args.ideal else (
        args.robot_jitter_deg * _DEG, args.robot_jitter_mm * _MM,
        args.tracker_jitter_deg * _DEG, args.tracker_jitter_mm * _MM)
    s = StreamSettings(
        configurations=args.configurations,
        robot_rate=args.robot_rate,
        tracker_rate=args.tracker_rate,
        move_time=args.move_time,
        max_joint_speed=args.max_joint_speed * _DEG,
        settle_time=args.settle_time,
        dwell_time=args.dwell_time,
        settle_amplitude=args.settle_amplitude * _DEG,
        settle_frequency=args.settle_frequency,
        noise=noise,
        gaussian=gaussian,
        robot_jitter_rot=jit[0],
        robot_jitter_trans=jit[1],
        tracker_jitter_rot=jit[2],
        tracker_jitter_trans=jit[3],
        dropout=args.dropout,
        dropout_burst=args.dropout_burst,
        outliers=args.outliers,
        spikes=args.spikes,
        time_offset=args.time_offset,
        stamp_jitter=args.stamp_jitter,
        start_time=args.start_time,
        seed=args.seed,
        truth=truth,
        view=ViewLimits(args.fov, args.min_range, args.max_range, args.marker_fov),
        topics=topics,
        frames=frames,
        max_messages=args.messages,
    )
    if args.messages is not None:
        from axbycz_calib.sim.settings import messages_per_configuration

        # ~15% margin: moves longer than --move-time add messages, out-of-view spans remove some.
        need = math.ceil(args.messages / messages_per_configuration(s) * 1.15) + 1
        s = replace(s, configurations=max(need, 1))
    return s.check()


def _say(args: argparse.Namespace, text: str) -> None:
    if not args.quiet:
        print(text, flush=True)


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


def _truth_target(args: argparse.Namespace, bag: str | None) -> Path | None:
    from axbycz_calib.sim.truth import truth_path_for

    if args.truth_out:
        return Path(args.truth_out)
    return truth_path_for(bag) if bag else None


def _check_outputs(args: argparse.Namespace, bag: str | None, truth: Path | None) -> None:
    for path in (bag, truth):
        if path is not None and Path(path).exists() and not args.force:
            raise UsageError(f"{path}: exists already (use --force to overwrite)")


def run_bag(args: argparse.Namespace, settings: Any) -> int:
    """Write the bag and its truth file; print a summary."""
    from axbycz_calib.sim.recording import write_bag
    from axbycz_calib.sim.truth import write_truth

    bag = args.out
    truth = _truth_target(args, bag)
    _check_outputs(args, bag, truth)
    t0 = time.perf_counter()
    show = (lambda done, total: print(f"\r  block {done}/{total}", end="", file=sys.stderr, flush=True)) \
        if (not args.quiet and sys.stderr.isatty()) else None
    plan, summary = write_bag(bag, settings, storage=args.storage, overwrite=args.force, progress=show)
    if show is not None:
        print(file=sys.stderr)
    if settings.max_messages is not None and summary.total < settings.max_messages:
        # The estimate of configurations fell short (unusual settings): try once with twice as many.
        plan, summary = write_bag(bag, replace(settings, configurations=settings.configurations * 2),
                                  storage=args.storage, overwrite=True)
    elapsed = time.perf_counter() - t0
    write_truth(truth, plan, _summary_dict(summary, bag=str(summary.path)), source_bag=str(summary.path))
    topics = settings.topics
    _say(args, f"bag: {summary.path} ({summary.bytes / 1e6:.1f} MB, {summary.duration:.1f} s of "
               f"recording, {plan.n} configurations, seed {plan.seed})")
    for key in ("A", "C", "B"):
        _say(args, f"  {topics[key]}: {summary.messages[key]} messages (frame_id {settings.frame_id(key)})")
    lost = summary.lost_dropout + summary.lost_out_of_view
    if summary.tracker_samples:
        _say(args, f"  tracker: {lost} of {summary.tracker_samples} measurements not published "
                   f"({summary.lost_dropout} dropouts, {summary.lost_out_of_view} out of view), "
                   f"{int(plan.outlier.sum())} outlier configurations, {summary.spikes} spikes")
    _say(args, f"truth: {truth}")
    print(f"{PROG}: wrote {summary.total} messages in {elapsed:.2f} s "
          f"({summary.total / max(elapsed, 1e-9):,.0f} messages/s) to {summary.path}", flush=True)
    return 0


# ---------------------------------------------------------------------------------------
# Live mode
# ---------------------------------------------------------------------------------------

class _Stop:
    """SIGINT / SIGTERM set a flag; the publishing loop checks it and finishes cleanly."""

    def __init__(self) -> None:
        self.signal: int | None = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: Any) -> None:
        self.signal = signum

    def __bool__(self) -> bool:
        return self.signal is not None

    def sleep(self, seconds: float) -> None:
        if seconds > 0 and self.signal is None:
            time.sleep(seconds)


def run_live(args: argparse.Namespace, settings: Any) -> int:
    """Publish the streams with rclpy at ``--rate`` x real time; see the module docstring."""
    stop = _Stop()  # before rclpy: Ctrl-C during start-up is clean too
    record = args.record or args.out
    truth = _truth_target(args, record)
    _check_outputs(args, record, truth)

    from axbycz_calib.io.bag_writer import BagWriter
    from axbycz_calib.sim.recording import serialize_streams
    from axbycz_calib.sim.settings import STREAMS
    from axbycz_calib.sim.streams import generate, merge_order
    from axbycz_calib.sim.truth import write_truth

    plan, streams, counts = generate(settings)
    log_ns, sid, idx = merge_order(streams)
    n_msgs = int(log_ns.size)
    due = log_ns.astype(np.float64) / (1e9 * args.rate)  # wall seconds after the start
    sid_l, idx_l = sid.tolist(), idx.tolist()
    period_sim_ns = int(round(plan.duration * 1e9)) + int(round(1.0 * 1e9))  # 1 s pause between loops

    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("axbycz_simulator")
    recorder = None
    try:
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=args.qos_depth,
            reliability=(ReliabilityPolicy.RELIABLE if args.qos_reliability == "reliable"
                         else ReliabilityPolicy.BEST_EFFORT),
            durability=DurabilityPolicy.VOLATILE)
        pubs = [node.create_publisher(PoseStamped, settings.topics[k], qos) for k in STREAMS]
        clock_pub = None
        if args.clock:
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, "/clock", 10)

        if args.wait_subscribers > 0:
            deadline = time.monotonic() + args.wait_timeout
            while not stop:
                missing = [settings.topics[k] for k, pb in zip(STREAMS, pubs)
                           if pb.get_subscription_count() < args.wait_subscribers]
                if not missing:
                    break
                if time.monotonic() > deadline:
                    print(f"{PROG}: error: no {args.wait_subscribers} subscriber(s) on "
                          f"{', '.join(missing)} after {args.wait_timeout:g} s "
                          f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})", file=sys.stderr)
                    return 1
                stop.sleep(0.05)
            # The publisher has matched; let the subscribers' side of discovery finish
            # too, or the first messages (the first dwell: the stream starts still) are
            # lost and a live node's first sample differs from the recording's replay
            # (seen once in CI with 0.2 s).
            stop.sleep(1.0)

        if record:
            recorder = BagWriter(record, args.storage, overwrite=args.force)
            rec_conns = [recorder.connection(settings.topics[k]) for k in STREAMS]

        lead = 0.1  # s: serialization happens before the first due time
        start_epoch_ns = time.time_ns() + int(lead * 1e9)
        t0 = time.monotonic() + lead
        plan.settings = replace(settings, start_time=start_epoch_ns / 1e9)  # the truth file's clock
        if truth is not None:
            write_truth(truth, plan, {"mode": "live", "rate": args.rate, "loop": bool(args.loop),
                                      "start_time_ns": start_epoch_ns,
                                      "messages_per_pass": {k: len(streams[k]) for k in STREAMS},
                                      "tracker_lost_dropout": counts["lost_dropout"],
                                      "tracker_lost_out_of_view": counts["lost_out_of_view"],
                                      "record": str(record) if record else None},
                        source_bag=str(record) if record else None)
        _say(args, f"live: {n_msgs} messages per pass over {plan.duration:.1f} s of simulated time "
                   f"at {args.rate:g}x ({plan.duration / args.rate:.1f} s wall), {plan.n} configurations; "
                   f"topics {', '.join(settings.topics[k] for k in ('A', 'C', 'B'))}; "
                   f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}")

        published = 0
        late = np.zeros(n_msgs)
        first_pub = [math.inf] * 3
        last_pub = [0.0] * 3
        count_pub = [0] * 3
        passes = 0
        clock_step_ns = 10_000_000  # 100 Hz of simulated time
        pass_wall = period_sim_ns / 1e9 / args.rate
        clock_msg = None
        if clock_pub is not None:
            from rosgraph_msgs.msg import Clock

            clock_msg = Clock()
        next_clock = 0  # ns of simulated time since start_epoch_ns

        def clock_tick(now_wall: float) -> float:
            """Publish /clock when due; returns the wall seconds until the next tick."""
            nonlocal next_clock
            if clock_pub is None:
                return math.inf
            sim_ns = int((now_wall - t0) * args.rate * 1e9)
            if sim_ns >= next_clock:
                clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(start_epoch_ns + sim_ns, 1_000_000_000)
                clock_pub.publish(clock_msg)
                next_clock = (sim_ns // clock_step_ns + 1) * clock_step_ns
            return max(t0 + next_clock / 1e9 / args.rate - now_wall, 0.0)

        while not stop:
            start_ns = start_epoch_ns + passes * period_sim_ns
            t_pass = t0 + passes * pass_wall
            data = serialize_streams(streams, settings, start_ns)
            sizes = [len(data[i]) // max(len(streams[k]), 1) for i, k in enumerate(STREAMS)]
            i = 0
            while i < n_msgs and not stop:
                mono = time.monotonic()
                to_clock = clock_tick(mono)
                now = mono - t_pass
                if due[i] > now:
                    stop.sleep(min(due[i] - now, to_clock, 0.05))
                    continue
                j = int(np.searchsorted(due, now, side="right"))
                for m in range(i, j):
                    si, ix = sid_l[m], idx_l[m]
                    sz = sizes[si]
                    raw = data[si][ix * sz:(ix + 1) * sz]
                    pubs[si].publish(raw)
                    if passes == 0:
                        tp = time.monotonic() - t_pass
                        late[m] = tp - due[m]
                        first_pub[si] = min(first_pub[si], tp)
                        last_pub[si] = tp
                        count_pub[si] += 1
                    if recorder is not None:
                        recorder.write(rec_conns[si], time.time_ns(), raw)
                published += j - i
                i = j
            passes += 1
            if not args.loop:
                break
            # The pause before the next pass (stamps keep increasing; /clock keeps ticking).
            while not stop:
                mono = time.monotonic()
                left = t0 + passes * pass_wall - mono
                if left <= 0:
                    break
                stop.sleep(min(left, clock_tick(mono), 0.05))

        if not stop:
            for pb in pubs:
                try:
                    pb.wait_for_all_acked(Duration(seconds=args.linger))
                except Exception:  # noqa: BLE001 - best effort: the publisher may not support it
                    pass
        if recorder is not None:
            recorder.close()
            recorder = None
        n_first = min(published, n_msgs)
        lat = late[:n_first] * 1000.0
        rates = []
        for key, si in (("A", 0), ("C", 2), ("B", 1)):
            span = last_pub[si] - first_pub[si]
            hz = (count_pub[si] - 1) / span if count_pub[si] > 1 and span > 0 else float("nan")
            rates.append(f"{settings.topics[key]} {hz:.1f} Hz")  # first pass
        why = " (interrupted)" if stop else ""
        print(f"{PROG}: published {published} messages in {passes} pass(es){why}; "
              f"publish lateness mean {lat.mean() if lat.size else 0:.2f} ms, "
              f"p99 {np.percentile(lat, 99) if lat.size else 0:.2f} ms, "
              f"max {lat.max() if lat.size else 0:.2f} ms; wall rates {', '.join(rates)}"
              + (f"; recorded to {record}" if record else ""), flush=True)
        return 0
    finally:
        if recorder is not None:
            # Interrupted or failed mid-way: keep what was published (a valid bag).
            try:
                recorder.close()
            except Exception:  # noqa: BLE001
                recorder.abort()
        node.destroy_node()
        rclpy.try_shutdown()


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``axbycz_simulate``; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if not args.live and not args.out:
            raise UsageError("give --out PATH (or --live)")
        if args.record and not args.live:
            raise UsageError("--record is for --live mode; use --out PATH to write a bag")
        if args.live and args.record and args.out:
            raise UsageError("in --live mode give --record or --out, not both")
        if args.live and args.messages is not None:
            raise UsageError("--messages is for bag mode, not --live")
        settings = settings_from_args(args)
        if args.live:
            try:
                import rclpy  # noqa: F401
            except Exception as err:  # ImportError, or a missing shared library (OSError)
                raise UsageError(f"--live needs rclpy (ROS 2 Jazzy), which cannot be imported: "
                                 f"{type(err).__name__}: {err}") from None
            return run_live(args, settings)
        # SIGTERM like Ctrl-C: the partial bag is removed, not left behind.
        signal.signal(signal.SIGTERM, _raise_interrupt)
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
