"""What defines a simulated recording: `StreamSettings` (SI units, validated by `check`), the
stream keys, and the default topic and frame names -- the node's parameter defaults
(`data.params`), so a simulated bag matches config/calibration.yaml.

Streams (T_parent_child, header.frame_id = parent):
  A  /sensor_robot/flange_pose  T_sensorbase_hand   = fk(q_sensor(t))
  C  /marker_robot/flange_pose  T_markerbase_flange = fk(q_marker(t))
  B  /tracker/marker_pose       T_eye_marker        = X^-1 A^-1 Y C Z   (eq. 1 for B)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from axbycz_calib.core.errors import InputError
from axbycz_calib.data.params import PARAMS_BY_NAME
from axbycz_calib.io.result import DEFAULT_FRAMES
from axbycz_calib.sim.paper import PAPER_NOISE, TRUTH_TABLE_I, NoiseLevel, ViewLimits

__all__ = [
    "STREAMS",
    "SCENARIOS",
    "ROBOT_ERRORS",
    "COMANIPULATION_OFFSET",
    "comanipulation_offset",
    "DEFAULT_TOPICS",
    "DEFAULT_FRAMES",
    "StreamSettings",
    "messages_per_configuration",
]

#: Stream keys in a fixed order (index = stream id in merged arrays).
STREAMS = ("A", "B", "C")
#: Timelines of the simulator.
SCENARIOS = ("dwell", "comanipulation")
#: Models of the robots' (A, C) error: "time" (per configuration / splined over time, the
#: default) or "kinematic" (a smooth function of the arm's joint configuration).
ROBOT_ERRORS = ("time", "kinematic")
#: The comanipulation scenario's tracker time offset is drawn in +- this (s).
COMANIPULATION_OFFSET = 0.08


def comanipulation_offset(seed: int) -> float:
    """The tracker time offset (s; stamps late by it) the comanipulation scenario draws for a
    seed when none is given: uniform in +-COMANIPULATION_OFFSET."""
    rng = np.random.default_rng([int(seed), 11])
    return float(rng.uniform(-COMANIPULATION_OFFSET, COMANIPULATION_OFFSET))

_DEG = math.pi / 180.0
_MM = 1e-3


def _param_default(name: str) -> str:
    return str(PARAMS_BY_NAME[name].default)


DEFAULT_TOPICS: dict[str, str] = {
    "A": _param_default("sensor_robot_pose_topic"),
    "B": _param_default("tracker_pose_topic"),
    "C": _param_default("marker_robot_pose_topic"),
}
#: header.frame_id of each stream = the parent frame of its pose.
_PARENT = {"A": "sensor_base_frame", "B": "eye_frame", "C": "marker_base_frame"}


@dataclass(frozen=True)
class StreamSettings:
    """Everything that defines a simulated recording. SI units (s, Hz, rad, m)."""

    configurations: int = 40
    robot_rate: float = 250.0  # Hz, both robots
    tracker_rate: float = 60.0  # Hz
    move_time: float = 2.0  # s, minimum duration of a move
    max_joint_speed: float = math.pi  # rad/s, peak joint speed; longer moves when exceeded
    settle_time: float = 0.5  # s, decaying vibration after arrival
    dwell_time: float = 2.0  # s, perfectly still
    settle_amplitude: float = 0.05 * _DEG  # rad, joint vibration amplitude at arrival
    settle_frequency: float = 6.0  # Hz
    noise: NoiseLevel | None = PAPER_NOISE["medium"]  # per-configuration error, Table II
    gaussian: bool = False  # Gaussian of the same covariance instead of Table II's uniform
    robot_jitter_rot: float = 0.001 * _DEG  # rad, per-axis 1-sigma per message
    robot_jitter_trans: float = 0.002 * _MM  # m
    tracker_jitter_rot: float = 0.01 * _DEG  # rad
    tracker_jitter_trans: float = 0.05 * _MM  # m
    dropout: float = 0.0  # fraction of tracker messages lost (besides out-of-view)
    dropout_burst: float = 0.0  # s, mean length of a dropout burst; 0 = independent losses
    outliers: float = 0.0  # fraction of configurations with a gross tracker error
    spikes: float = 0.0  # fraction of tracker messages replaced by a gross error
    time_offset: float = 0.0  # s, added to every tracker stamp (stamp = true time + offset)
    stamp_jitter: float = 0.0  # s, 1-sigma of tracker stamp jitter (clipped to +-0.45 period)
    start_time: float = 1_700_000_000.0  # s, stamp of t = 0 (epoch seconds)
    seed: int | None = 0
    truth: tuple[np.ndarray, np.ndarray, np.ndarray] = TRUTH_TABLE_I
    # A calibration that goes stale: from step_time (s after t = 0; 0 = never) on, the
    # tracker sees the scene of step_truth (X, Y, Z after a bump, a bent tool, ...).
    step_time: float = 0.0
    step_truth: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    view: ViewLimits = field(default_factory=ViewLimits)
    topics: Mapping[str, str] = field(default_factory=lambda: dict(DEFAULT_TOPICS))
    frames: Mapping[str, str] = field(default_factory=lambda: dict(DEFAULT_FRAMES))
    max_messages: int | None = None  # stop after this many messages in total
    # "dwell" (move -> settle -> dwell per configuration) or "comanipulation": both
    # arms move continuously along a smooth (C2 cubic spline) random joint path through the
    # `configurations` waypoints, no dwell, timed so that neither flange exceeds the speeds
    # below (nor any joint max_joint_speed); settle_time and dwell_time are not used.
    scenario: str = "dwell"
    max_flange_rot_speed: float = 30.0 * _DEG  # rad/s
    max_flange_trans_speed: float = 0.2  # m/s
    waypoint_step: float = 25.0 * _DEG  # rad, comanipulation: per-joint random-walk step
    duration: float = 0.0  # s, comanipulation: the recording ends here (0 = at the last waypoint)
    # "kinematic": the robots' Table II error is a smooth function of their joint
    # configuration, as a real arm's kinematic error is (the same pose, the same error;
    # neighbouring samples of one motion share most of it), not a draw per configuration
    # or per `ERROR_INTERVAL`; it varies over about `kinematic_error_scale` rad of joint motion.
    robot_error: str = "time"
    kinematic_error_scale: float = 0.5  # rad
    # "pose": the tracker publishes the marker's pose (PoseStamped); "point": a point tracker
    # (laser tracker, one marker) publishes its position only, geometry_msgs/PointStamped
    tracker_type: str = "pose"

    def msgtype(self, stream: str) -> str:
        """The message type of a stream's topic."""
        return "geometry_msgs/msg/PointStamped" if stream == "B" and self.tracker_type == "point" \
            else "geometry_msgs/msg/PoseStamped"

    def frame_id(self, stream: str) -> str:
        return self.frames[_PARENT[stream]]

    def check(self) -> StreamSettings:
        """Raise InputError (one line naming the setting) for values that cannot work."""

        def bad(name: str, value: Any, want: str) -> None:
            raise InputError(f"simulator setting {name} = {value!r}: {want}")

        if not isinstance(self.configurations, (int, np.integer)) or self.configurations < 1:
            bad("configurations", self.configurations, "must be an integer >= 1")
        for name in ("robot_rate", "tracker_rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v <= 100_000.0):
                bad(name, v, "must be a rate in Hz in (0, 100000]")
        for name in ("move_time", "settle_time", "dwell_time", "settle_amplitude", "settle_frequency",
                     "robot_jitter_rot", "robot_jitter_trans", "tracker_jitter_rot",
                     "tracker_jitter_trans", "dropout_burst", "stamp_jitter"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                bad(name, v, "must be finite and >= 0")
        if not (math.isfinite(self.max_joint_speed) and self.max_joint_speed > 0):
            bad("max_joint_speed", self.max_joint_speed, "must be > 0")
        if self.dwell_time <= 0.0:
            bad("dwell_time", self.dwell_time, "must be > 0 (the still window the calibration uses)")
        if not 0.0 <= self.dropout < 1.0:
            bad("dropout", self.dropout, "must be a ratio in [0, 1)")
        for name in ("outliers", "spikes"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                bad(name, v, "must be a ratio in [0, 1]")
        if not math.isfinite(self.time_offset) or abs(self.time_offset) > 3600.0:
            bad("time_offset", self.time_offset, "must be finite, |offset| <= 3600 s")
        if not (math.isfinite(self.start_time) and 0.0 <= self.start_time < 2**31 - 7200):
            bad("start_time", self.start_time, "must be epoch seconds in [0, 2^31)")
        if self.scenario not in SCENARIOS:
            bad("scenario", self.scenario, f"must be one of {', '.join(SCENARIOS)}")
        for name in ("max_flange_rot_speed", "max_flange_trans_speed", "waypoint_step"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                bad(name, v, "must be finite and > 0")
        if not (math.isfinite(self.duration) and self.duration >= 0.0):
            bad("duration", self.duration, "must be finite and >= 0 (0 = through the last waypoint)")
        if self.robot_error not in ROBOT_ERRORS:
            bad("robot_error", self.robot_error, f"must be one of {', '.join(ROBOT_ERRORS)}")
        if not (math.isfinite(self.kinematic_error_scale) and self.kinematic_error_scale > 0.0):
            bad("kinematic_error_scale", self.kinematic_error_scale, "must be finite and > 0")
        if self.max_messages is not None and self.max_messages < 1:
            bad("max_messages", self.max_messages, "must be >= 1")
        v = self.view
        if not (0.0 < v.fov_deg <= 360.0):
            bad("fov_deg", v.fov_deg, "must be in (0, 360]")
        if not (0.0 <= v.min_range < v.max_range):
            bad("min_range/max_range", (v.min_range, v.max_range), "need 0 <= min_range < max_range")
        for key in STREAMS:
            if not self.topics.get(key, "").startswith("/"):
                bad(f"topic of {key}", self.topics.get(key), "must be an absolute topic name")
        for name, value in self.frames.items():
            if not value:
                bad(name, value, "must not be empty")
        for i, T in enumerate(self.truth):
            T = np.asarray(T, dtype=float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                bad("truth", "XYZ"[i], "must be a finite 4x4 pose")
        return self


def messages_per_configuration(settings: StreamSettings) -> float:
    """Expected messages per configuration (move at its minimum time, tracker fully visible
    minus dropouts): for choosing ``configurations`` from a wanted message count."""
    s = settings
    seg = s.move_time + s.settle_time + s.dwell_time
    return seg * (2.0 * s.robot_rate + s.tracker_rate * (1.0 - s.dropout))
