"""The command line of ``axbycz_simulate``: its flags (each with its unit and default), the
flags -> `sim.settings.StreamSettings` translation, and the output checks and messages
both modes share (bag mode: `simulate`, live mode: `simulate_live`).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from axbycz_calib.core.errors import UsageError
from axbycz_calib.core.lie import make_pose
from axbycz_calib.data.params import load_params_file
from axbycz_calib.sim.paper import PAPER_NOISE, TRUTH_TABLE_I, NoiseLevel, ViewLimits
from axbycz_calib.sim.settings import (
    COMANIPULATION_OFFSET,
    DEFAULT_FRAMES,
    DEFAULT_TOPICS,
    ROBOT_ERRORS,
    SCENARIOS,
    StreamSettings,
    comanipulation_offset,
    messages_per_configuration,
)
from axbycz_calib.sim.truth import load_truth, truth_path_for

__all__ = ["PROG", "build_parser", "check_outputs", "say", "settings_from_args", "truth_target"]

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


def _whole(lowest: int) -> Callable[[str], int]:
    """An argparse type: a whole number >= lowest."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if v < lowest:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {lowest}, got {text!r}")
        return v

    return parse


_positive_int = _whole(1)
_nonneg_int = _whole(0)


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


def _step_truth(args: argparse.Namespace, truth: Any) -> Any:
    """X, Y, Z after --step-at (the truth with the --step-* given replaced), or None."""
    moved = [getattr(args, f"step_{k}") for k in "xyz"]
    if not args.step_at or all(m is None for m in moved):
        if args.step_at or any(m is not None for m in moved):
            raise UsageError("--step-at needs --step-x, --step-y or --step-z, and they need --step-at")
        return None
    return tuple(T if m is None else m for T, m in zip(truth, moved))


def build_parser() -> argparse.ArgumentParser:
    """The command line; every flag documents its unit and default."""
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
    g.add_argument("--candidate-poses", metavar="PATH",
                   help="also write --candidate-count flange pose pairs the simulated cell reaches (joint "
                        "limits, marker in view) as a candidate_poses_file for the guidance (docs/ROS.md); "
                        "without --out or --live, only that file")
    g.add_argument("--candidate-count", type=_positive_int, default=200, metavar="N",
                   help="pose pairs in --candidate-poses")
    g.add_argument("--quiet", action="store_true", help="print only errors and the final summary line")

    g = p.add_argument_group("motion")
    g.add_argument("--scenario", choices=SCENARIOS, default=d.scenario,
                   help="dwell: move, settle, dwell per configuration; comanipulation: both "
                   "arms moving continuously along a smooth random joint path through --configurations "
                   "waypoints, no dwell, flanges within --max-flange-speed-deg/-mm")
    g.add_argument("--duration", type=_nonneg, default=d.duration, metavar="S",
                   help="comanipulation: end the recording after this many s (0 = at the last waypoint)")
    g.add_argument("--max-flange-speed-deg", type=_positive, default=math.degrees(d.max_flange_rot_speed),
                   metavar="DEG_S", help="comanipulation: top turn rate of either flange, deg/s")
    g.add_argument("--max-flange-speed-mm", type=_positive, default=d.max_flange_trans_speed / _MM,
                   metavar="MM_S", help="comanipulation: top speed of either flange, mm/s")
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
    g.add_argument("--robot-error", choices=ROBOT_ERRORS, default=d.robot_error,
                   help="time: the robots' --noise error drawn per configuration (comanipulation: every "
                        "0.3 s, splined); kinematic: a smooth function of each arm's joint configuration, "
                        "as a real kinematic error (neighbouring samples of one motion share it)")
    g.add_argument("--kinematic-error-scale", type=_positive, default=math.degrees(d.kinematic_error_scale),
                   metavar="DEG", help="--robot-error kinematic: joint motion over which the error changes, deg")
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
    g.add_argument("--tracker", choices=("pose", "point"), default="pose",
                   help="what the tracker measures: the marker's pose (PoseStamped), or only its position "
                        "(point: a laser tracker or one marker, geometry_msgs/PointStamped; calibrate with "
                        "tracker_type: point; with --tf the marker frame's origin is the point)")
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
    g.add_argument("--time-offset", type=_finite, default=None, metavar="S",
                   help="added to every tracker stamp, s (stamps late by it: a tracker pose stamped t "
                        "was measured at t - offset) [default: 0; comanipulation: drawn from the seed "
                        f"in +-{COMANIPULATION_OFFSET * 1e3:g} ms]")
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
    g.add_argument("--step-at", type=_nonneg, default=0.0, metavar="S",
                   help="a calibration gone stale: from S s after the start on, the transforms given by "
                        "--step-x / --step-y / --step-z replace the truth (the tracker sees the moved scene)")
    for key in "xyz":
        g.add_argument(f"--step-{key}", type=_pose6, metavar="'x,y,z,r,p,y'",
                       help=f"with --step-at: {key.upper()} after the step, 'x,y,z,roll,pitch,yaw' in mm and deg")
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
    g.add_argument("--tf", action="store_true",
                   help="publish robot_state_publisher-style tf trees instead of the three pose topics: per arm "
                   "six joint transforms on /tf at the robot rate and fixed base and flange links on /tf_static, "
                   "the marker on /tf (<eye_frame> -> marker_tracked) at the tracker rate; same noise, dropouts "
                   "and offsets (calibrate with <stream>_source: tf)")

    g.add_argument("--marker-robots", type=_positive_int, default=1, metavar="N",
                   help="bag mode, dwell scenario: N marker robots (PUMA 560 arms) around the sensor robot; robot 0 "
                   "is the one of the flags above, robot k >= 1 publishes /marker_robot_<k>/flange_pose (frame "
                   "marker_robot_<k>_base) and /tracker/marker_robot_<k>/marker_pose; the truth file has one "
                   "section per robot")
    g.add_argument("--out-of-view", type=_dropout, default=0.2, metavar="F",
                   help="with --marker-robots: fraction of the configurations at which each extra robot's marker "
                   "is out of the tracker's view")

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


def _time_offset(args: argparse.Namespace) -> float:
    """--time-offset, else 0 (dwell) or drawn uniformly in +-COMANIPULATION_OFFSET from the
    seed (comanipulation)."""
    if args.time_offset is not None:
        return float(args.time_offset)
    if args.scenario != "comanipulation":
        return 0.0
    return comanipulation_offset(int(args.seed or 0))


def settings_from_args(args: argparse.Namespace) -> StreamSettings:
    """Flags -> validated `StreamSettings` (UsageError / CalibrationError on bad input)."""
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
        default = "high" if args.scenario == "comanipulation" else "medium"  # the paper's high noise
        level = "none" if args.ideal else (args.noise or default)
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
        time_offset=_time_offset(args),
        stamp_jitter=args.stamp_jitter,
        robot_error=args.robot_error,
        kinematic_error_scale=args.kinematic_error_scale * _DEG,
        start_time=args.start_time,
        seed=args.seed,
        truth=truth,
        step_time=args.step_at,
        step_truth=_step_truth(args, truth),
        view=ViewLimits(args.fov, args.min_range, args.max_range, args.marker_fov),
        topics=topics,
        frames=frames,
        max_messages=args.messages,
        scenario=args.scenario,
        duration=args.duration,
        max_flange_rot_speed=args.max_flange_speed_deg * _DEG,
        max_flange_trans_speed=args.max_flange_speed_mm * _MM,
        tracker_type=args.tracker,
    )
    if args.messages is not None:
        # ~15% margin: moves longer than --move-time add messages, out-of-view spans remove some.
        need = math.ceil(args.messages / messages_per_configuration(s) * 1.15) + 1
        s = replace(s, configurations=max(need, 1))
    return s.check()


def say(args: argparse.Namespace, text: str) -> None:
    if not args.quiet:
        print(text, flush=True)


def truth_target(args: argparse.Namespace, bag: str | None) -> Path | None:
    if args.truth_out:
        return Path(args.truth_out)
    return truth_path_for(bag) if bag else None


def check_outputs(args: argparse.Namespace, bag: str | None, truth: Path | None) -> None:
    for path in (bag, truth):
        if path is not None and Path(path).exists() and not args.force:
            raise UsageError(f"{path}: exists already (use --force to overwrite)")
