"""Time-series simulator: the three PoseStamped streams a real two-robot setup produces.

Owns the timeline (move -> settle -> dwell at each joint configuration of two PUMA 560
arms), the message streams sampled from it (robots at 250 Hz, tracker at 60 Hz by
default), their imperfections (a per-configuration measurement error as in Table II, a
per-message jitter, tracker dropouts, gross outliers, a time offset and jitter on the
tracker stamps), the serialization of ``geometry_msgs/msg/PoseStamped`` as CDR bytes
(vectorized, byte-identical to rosbags' serializer), and writing them to a rosbag2 bag
(MCAP by default) with ``rosbags`` plus the ground-truth YAML (schema of ``result.py``).
The kinematics, Table I truth, Table II noise, the tracker's view test and the in-view
joint-pair sampler come from ``simulate``; no rclpy here.

Streams (T_parent_child, header.frame_id = parent):
  A  /sensor_robot/flange_pose  T_sensorbase_hand   = fk(q_sensor(t))
  C  /marker_robot/flange_pose  T_markerbase_flange = fk(q_marker(t))
  B  /tracker/marker_pose       T_eye_marker        = X^-1 A^-1 Y C Z   (eq. 1 for B)

Timeline: configuration 0 is a dwell only; every later configuration k is reached by a
minimum-jerk joint-space move from k-1 (duration ``move_time``, longer when a joint would
exceed ``max_joint_speed``), then a decaying joint vibration (``settle_time``), then a
perfect stand-still (``dwell_time``). Each configuration pair is drawn within the joint
limits and kept only if the marker is in the tracker's view (Section III-B); during moves
the marker may leave the view, and the tracker then publishes nothing.

Noise: per configuration one error draw per stream (Table II level through
``simulate.add_noise``, eq. 67-68: R Exp(w), t + v), constant over that configuration's
settle and dwell -- a robot's kinematic error does not average out over a still window --
and blended (same minimum-jerk weight) during the move between two configurations. On
top, each message gets a small Gaussian jitter of its own setting. Gross outliers are
whole configurations whose tracker poses carry a constant large error (what RANSAC,
Section IV-B, must remove); ``spikes`` are single-message glitches.

Vectorized: numpy over all messages of a block of configurations (blocks keep memory flat
for multi-gigabyte bags); deterministic for a given seed, whatever the output.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import exp_so3, log_so3, quat_xyzw_from_matrix

# ViewLimits, in_view and sample_joint_pairs live in simulate (one rejection sampler for
# puma_samples and the streams) and are re-exported here, where callers have used them.
from axbycz_calib.sim.paper import (
    PAPER_NOISE,
    TRUTH_TABLE_I,
    NoiseLevel,
    ViewLimits,
    _b_from,
    add_noise,
    in_view,
    puma560_fk,
    sample_joint_pairs,
)

__all__ = [
    "STREAMS",
    "DEFAULT_TOPICS",
    "DEFAULT_FRAMES",
    "ViewLimits",
    "StreamSettings",
    "Plan",
    "Block",
    "StreamArrays",
    "BagSummary",
    "in_view",
    "sample_joint_pairs",
    "make_plan",
    "joint_state",
    "iter_blocks",
    "generate",
    "merge_order",
    "pose_stamped_cdr",
    "serialize_streams",
    "BagRecorder",
    "write_bag",
    "truth_record",
    "write_truth",
    "load_truth",
    "truth_path_for",
    "messages_per_configuration",
]

#: Stream keys in a fixed order (index = stream id in merged arrays).
STREAMS = ("A", "B", "C")
MSGTYPE = "geometry_msgs/msg/PoseStamped"

_DEG = math.pi / 180.0
_MM = 1e-3
_NS = 1_000_000_000

#: Messages per block of configurations; fixed (not an option) so output depends on the seed only.
_BLOCK_CONFIGS = 32
#: Phase of each stream's sample clock, as a fraction of its period (the two robot
#: controllers and the tracker are not synchronized; half a period keeps A and C apart).
_PHASE = {"A": 0.0, "C": 0.5, "B": 0.25}
#: Gross outliers: rotation error angle and translation error size, uniform in these ranges
#: (well above the paper's 1.5 deg / 6 mm RANSAC thresholds, Section IV-B).
OUTLIER_ROT_RANGE = (3.0 * _DEG, 10.0 * _DEG)
OUTLIER_TRANS_RANGE = (15.0 * _MM, 60.0 * _MM)
#: Settle vibration: decay time constant as a fraction of settle_time.
_SETTLE_DECAY = 0.25


def _param_default(name: str, fallback: str) -> str:
    # The node's parameter defaults, so a simulated bag matches config/calibration.yaml.
    try:
        from axbycz_calib.data.params import PARAMS_BY_NAME

        return str(PARAMS_BY_NAME[name].default)
    except Exception:  # noqa: BLE001 - params not importable: the documented fallback
        return fallback


DEFAULT_TOPICS: dict[str, str] = {
    "A": _param_default("sensor_robot_pose_topic", "/sensor_robot/flange_pose"),
    "B": _param_default("tracker_pose_topic", "/tracker/marker_pose"),
    "C": _param_default("marker_robot_pose_topic", "/marker_robot/flange_pose"),
}
#: The six frame names, keyed by their ROS parameter names (as result.py expects).
DEFAULT_FRAMES: dict[str, str] = {
    name: _param_default(name, fallback)
    for name, fallback in (
        ("sensor_base_frame", "sensor_base"),
        ("sensor_hand_frame", "sensor_hand"),
        ("eye_frame", "tracker"),
        ("marker_base_frame", "marker_base"),
        ("marker_flange_frame", "marker_flange"),
        ("tool_frame", "marker"),
    )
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
    view: ViewLimits = field(default_factory=ViewLimits)
    topics: Mapping[str, str] = field(default_factory=lambda: dict(DEFAULT_TOPICS))
    frames: Mapping[str, str] = field(default_factory=lambda: dict(DEFAULT_FRAMES))
    max_messages: int | None = None  # stop after this many messages in total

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


def _b_true(A: np.ndarray, C: np.ndarray, truth: Sequence[np.ndarray]) -> np.ndarray:
    return _b_from(A, C, *truth)  # eq. (1) solved for B


@dataclass
class Plan:
    """Per-configuration quantities (small arrays, drawn once from the seed)."""

    settings: StreamSettings
    seed: int
    q: dict[str, np.ndarray]  # "A" (sensor arm), "C" (marker arm): (n, 6) rad
    seg_start: np.ndarray  # (n,) s, start of segment k (its move)
    move: np.ndarray  # (n,) s, move duration into configuration k (0 for k = 0)
    duration: float  # s, end of the last dwell
    settle_dir: dict[str, np.ndarray]  # "A", "C": (n, 6) unit joint directions x amplitude
    err_rot: dict[str, np.ndarray]  # "A", "B", "C": (n, 3) rad, per-configuration error
    err_trans: dict[str, np.ndarray]  # (n, 3) m
    outlier: np.ndarray  # (n,) bool
    outlier_rot: np.ndarray  # (n, 3) rad
    outlier_trans: np.ndarray  # (n, 3) m
    dropout_edges: np.ndarray | None  # burst mode: sorted times where the tracker toggles lost/ok
    dropout_start_lost: bool

    @property
    def n(self) -> int:
        return int(self.seg_start.shape[0])

    def dwell_window(self, k: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """Start and end [s, timeline time] of configuration k's dwell (perfectly still)."""
        s = self.settings
        t0 = self.seg_start[k] + self.move[k] + s.settle_time
        return t0, t0 + s.dwell_time


def _error_draw(rng: np.random.Generator, n: int, rot_amp: float, trans_amp: float, gaussian: bool):
    # simulate.add_noise on identity poses gives exactly Table II's error (eq. 67-68) as
    # (rotation vector, translation), which can then be blended along a move.
    E = add_noise(rng, np.broadcast_to(np.eye(4), (n, 4, 4)), rot_amp, trans_amp, gaussian)
    return log_so3(E[:, :3, :3]), E[:, :3, 3].copy()


def make_plan(settings: StreamSettings) -> Plan:
    """Draw the configurations, the timeline and every per-configuration quantity.

    Draw order (so a seed reproduces a recording): joint pairs; errors of A, B, C;
    settle directions of A, C; outlier choice and sizes; dropout bursts.
    """
    s = settings.check()
    seed = s.seed if s.seed is not None else int(np.random.SeedSequence().entropy % 2**63)
    rng = np.random.default_rng([seed, 0])
    n = int(s.configurations)
    truth = [np.asarray(T, dtype=float) for T in s.truth]
    qa, qc = sample_joint_pairs(rng, n, truth, s.view)
    q = {"A": qa, "C": qc}

    err_rot: dict[str, np.ndarray] = {}
    err_trans: dict[str, np.ndarray] = {}
    lv = s.noise
    amps = {"A": (0.0, 0.0), "B": (0.0, 0.0), "C": (0.0, 0.0)}
    if lv is not None:
        amps = {"A": (lv.rot_a, lv.trans_a), "B": (lv.rot_b, lv.trans_b), "C": (lv.rot_c, lv.trans_c)}
    for key in STREAMS:
        err_rot[key], err_trans[key] = _error_draw(rng, n, *amps[key], s.gaussian)

    settle_dir = {}
    for key in ("A", "C"):
        d = rng.standard_normal((n, 6))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d[0] = 0.0  # the first configuration is not arrived at: no vibration
        settle_dir[key] = d * s.settle_amplitude

    # Minimum-jerk peak speed is 1.875 |dq| / T: stretch a move whose joints would exceed it.
    move = np.zeros(n)
    if n > 1:
        dq = np.maximum(np.abs(np.diff(qa, axis=0)).max(axis=1), np.abs(np.diff(qc, axis=0)).max(axis=1))
        move[1:] = np.maximum(s.move_time, 1.875 * dq / s.max_joint_speed)
    seg_len = move + s.settle_time + s.dwell_time
    seg_start = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    duration = float(seg_start[-1] + seg_len[-1])

    outlier = np.zeros(n, dtype=bool)
    order = rng.permutation(n)
    outlier[order[: int(round(s.outliers * n))]] = True
    axis = rng.standard_normal((n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    outlier_rot = axis * rng.uniform(*OUTLIER_ROT_RANGE, size=n)[:, None]
    axis = rng.standard_normal((n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    outlier_trans = axis * rng.uniform(*OUTLIER_TRANS_RANGE, size=n)[:, None]

    edges, start_lost = None, False
    if s.dropout > 0.0 and s.dropout_burst > 0.0:
        # Alternating renewal process: lost spans ~ Exp(burst), good spans ~ Exp(burst (1-p)/p),
        # so the long-run lost fraction is p (occlusions come in bursts, not coin flips).
        mean_lost = s.dropout_burst
        mean_ok = s.dropout_burst * (1.0 - s.dropout) / s.dropout
        start_lost = bool(rng.random() < s.dropout)
        # An even number of spans per draw keeps the lost/ok alternation across draws.
        m = 2 * math.ceil(duration / (mean_lost + mean_ok)) + 64
        means = np.where(np.arange(m) % 2 == 0, mean_lost if start_lost else mean_ok,
                         mean_ok if start_lost else mean_lost)
        spans = [rng.exponential(means)]
        while sum(float(x.sum()) for x in spans) <= duration:
            spans.append(rng.exponential(means))
        edges = np.cumsum(np.concatenate(spans))
    return Plan(s, seed, q, seg_start, move, duration, settle_dir, err_rot, err_trans,
                outlier, outlier_rot, outlier_trans, edges, start_lost)


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def _locate(plan: Plan, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Configuration index k, blend weight s (1 after the move), settle time u (-1 outside
    the settle), and whether t is past the move (settle or dwell), for times t (n,)."""
    k = np.clip(np.searchsorted(plan.seg_start, t, side="right") - 1, 0, plan.n - 1)
    phase = t - plan.seg_start[k]
    mv = plan.move[k]
    moving = phase < mv
    blend = np.where(moving, _min_jerk(np.clip(phase / np.where(mv > 0, mv, 1.0), 0.0, 1.0)), 1.0)
    u = phase - mv
    settling = (~moving) & (u < plan.settings.settle_time)
    return k, blend, np.where(settling, u, -1.0), ~moving


def joint_state(plan: Plan, robot: str, t: np.ndarray) -> np.ndarray:
    """Joint angles (n, 6) of robot "A" (sensor arm) or "C" (marker arm) at times t (n,) s."""
    k, blend, u, _ = _locate(plan, t)
    q = plan.q[robot]
    prev = q[np.maximum(k - 1, 0)]
    out = prev + (q[k] - prev) * blend[:, None]
    s = plan.settings
    if s.settle_time > 0.0 and s.settle_amplitude > 0.0:
        us = np.maximum(u, 0.0)
        # Damped oscillation, windowed to reach exactly zero at the end of the settle phase.
        env = np.sin(2.0 * math.pi * s.settle_frequency * us) * np.exp(-us / (_SETTLE_DECAY * s.settle_time))
        env *= (1.0 - us / s.settle_time) ** 2
        env = np.where(u >= 0.0, env, 0.0)
        out = out + plan.settle_dir[robot][k] * env[:, None]
    return out


def _error_at(plan: Plan, key: str, k: np.ndarray, blend: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    prev = np.maximum(k - 1, 0)
    w = plan.err_rot[key]
    v = plan.err_trans[key]
    b = blend[:, None]
    return w[prev] + (w[k] - w[prev]) * b, v[prev] + (v[k] - v[prev]) * b


def _apply(T: np.ndarray, w: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and quaternion of R Exp(w), t + v (eq. 67-68 form) for poses T (n, 4, 4)."""
    R = T[:, :3, :3] @ exp_so3(w)
    return T[:, :3, 3] + v, quat_xyzw_from_matrix(R)


@dataclass
class StreamArrays:
    """Messages of one stream: stamps and log (publish) times in ns since the timeline's
    t = 0 (add ``start_ns`` for absolute), position (n, 3) m, quaternion (n, 4) [x, y, z, w]."""

    stamp_ns: np.ndarray
    log_ns: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    true_time: np.ndarray  # s, the instant the pose was measured (timeline time)

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    @staticmethod
    def concatenate(parts: Sequence[StreamArrays]) -> StreamArrays:
        return StreamArrays(*(np.concatenate([getattr(p, f) for p in parts])
                              for f in ("stamp_ns", "log_ns", "position", "quaternion", "true_time")))


@dataclass
class Block:
    """The messages of a block of configurations, per stream, plus tracker loss counts."""

    streams: dict[str, StreamArrays]
    tracker_samples: int  # tracker instants in the block (published + lost)
    lost_dropout: int
    lost_out_of_view: int
    spikes: int
    outlier_messages: int


def _sample_times(t0: float, t1: float, rate: float, phase: float) -> np.ndarray:
    # Integer sample indices so adjacent blocks never duplicate or skip an instant.
    i0 = math.ceil(t0 * rate - phase - 1e-9)
    i1 = math.ceil(t1 * rate - phase - 1e-9)
    return (np.arange(i0, i1, dtype=np.float64) + phase) / rate


def _to_ns(t: np.ndarray) -> np.ndarray:
    return np.rint(t * 1e9).astype(np.int64)


def _jitter(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    return rng.standard_normal((n, 3)) * sigma if sigma > 0.0 else np.zeros((n, 3))


def _block(plan: Plan, b: int) -> Block:
    s = plan.settings
    k0 = b * _BLOCK_CONFIGS
    k1 = min(plan.n, k0 + _BLOCK_CONFIGS)
    t0 = float(plan.seg_start[k0])
    t1 = plan.duration if k1 >= plan.n else float(plan.seg_start[k1])
    rng = np.random.default_rng([plan.seed, 1, b])
    truth = [np.asarray(T, dtype=float) for T in s.truth]
    out: dict[str, StreamArrays] = {}

    def robot(key: str) -> tuple[np.ndarray, np.ndarray]:
        t = _sample_times(t0, t1, s.robot_rate, _PHASE[key])
        T = puma560_fk(joint_state(plan, key, t))
        k, blend, _, _ = _locate(plan, t)
        w, v = _error_at(plan, key, k, blend)
        w = w + _jitter(rng, t.size, s.robot_jitter_rot)
        v = v + _jitter(rng, t.size, s.robot_jitter_trans)
        p, qu = _apply(T, w, v)
        ns = _to_ns(t)
        out[key] = StreamArrays(ns, ns.copy(), p, qu, t)
        return t, T

    robot("A")
    robot("C")

    # Tracker: the true relative pose at its own instants, from the arms' actual joint state.
    t = _sample_times(t0, t1, s.tracker_rate, _PHASE["B"])
    n = t.size
    B = _b_true(puma560_fk(joint_state(plan, "A", t)), puma560_fk(joint_state(plan, "C", t)), truth)
    k, blend, _, arrived = _locate(plan, t)
    w, v = _error_at(plan, "B", k, blend)
    w = w + _jitter(rng, n, s.tracker_jitter_rot)
    v = v + _jitter(rng, n, s.tracker_jitter_trans)
    gross = plan.outlier[k] & arrived  # the whole settle + dwell of an outlier configuration
    w = np.where(gross[:, None], w + plan.outlier_rot[k], w)
    v = np.where(gross[:, None], v + plan.outlier_trans[k], v)
    spike = rng.random(n) < s.spikes if s.spikes > 0.0 else np.zeros(n, dtype=bool)
    if spike.any():
        ns_ = int(spike.sum())
        ax = rng.standard_normal((ns_, 3))
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        w[spike] += ax * rng.uniform(*OUTLIER_ROT_RANGE, size=ns_)[:, None]
        ax = rng.standard_normal((ns_, 3))
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        v[spike] += ax * rng.uniform(*OUTLIER_TRANS_RANGE, size=ns_)[:, None]
    p, qu = _apply(B, w, v)

    visible = in_view(B, s.view)
    if plan.dropout_edges is not None:
        toggles = np.searchsorted(plan.dropout_edges, t, side="right")
        lost = (toggles % 2 == 0) == plan.dropout_start_lost
    elif s.dropout > 0.0:
        lost = rng.random(n) < s.dropout
    else:
        lost = np.zeros(n, dtype=bool)
    keep = visible & ~lost
    stamp = t + s.time_offset
    if s.stamp_jitter > 0.0:
        # Clipped so stamps stay strictly increasing, as a tracker driver's stamps do.
        lim = 0.45 / s.tracker_rate
        stamp = stamp + np.clip(rng.standard_normal(n) * s.stamp_jitter, -lim, lim)
    # A tracker message cannot be published before its stamp (positive offset = latency)
    # nor before the measurement.
    log = np.maximum(t, stamp)
    out["B"] = StreamArrays(_to_ns(stamp)[keep], _to_ns(log)[keep], p[keep], qu[keep], t[keep])
    return Block(out, n, int((lost & visible).sum()), int((~visible).sum()),
                 int((spike & keep).sum()), int((gross & keep).sum()))


def iter_blocks(plan: Plan) -> Iterator[Block]:
    """The recording, block by block of configurations, in time order."""
    for b in range(math.ceil(plan.n / _BLOCK_CONFIGS)):
        yield _block(plan, b)


def generate(settings: StreamSettings | Plan) -> tuple[Plan, dict[str, StreamArrays], dict[str, int]]:
    """The whole recording in memory: (plan, streams, tracker counts). For tests and --live;
    large bags go through `write_bag`, which streams blocks. ``max_messages`` is ignored."""
    plan = settings if isinstance(settings, Plan) else make_plan(settings)
    blocks = list(iter_blocks(plan))
    streams = {key: StreamArrays.concatenate([bl.streams[key] for bl in blocks]) for key in STREAMS}
    counts = {
        "tracker_samples": sum(bl.tracker_samples for bl in blocks),
        "lost_dropout": sum(bl.lost_dropout for bl in blocks),
        "lost_out_of_view": sum(bl.lost_out_of_view for bl in blocks),
        "spikes": sum(bl.spikes for bl in blocks),
        "outlier_messages": sum(bl.outlier_messages for bl in blocks),
    }
    return plan, streams, counts


def merge_order(streams: Mapping[str, StreamArrays]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(log_ns, stream id, index within stream) of all messages, sorted by log time (stable:
    ties keep A, B, C order)."""
    logs = [streams[k].log_ns for k in STREAMS]
    log = np.concatenate(logs)
    sid = np.concatenate([np.full(len(x), i, dtype=np.int64) for i, x in enumerate(logs)])
    idx = np.concatenate([np.arange(len(x), dtype=np.int64) for x in logs])
    order = np.argsort(log, kind="stable")
    return log[order], sid[order], idx[order]


def pose_stamped_cdr(stamp_ns: np.ndarray, frame_id: str, position: np.ndarray,
                     quaternion: np.ndarray) -> np.ndarray:
    """CDR (little-endian, ROS 2) serialization of PoseStamped messages, (n, size) uint8.

    Layout: 4-byte encapsulation header, int32 sec, uint32 nanosec, uint32 string length
    (with NUL), frame_id bytes + NUL, padding to 8, 7 float64 (position, orientation).
    Byte-identical to rosbags' ``serialize_cdr`` (a test checks it).
    """
    fid = frame_id.encode("utf-8") + b"\0"
    n = int(stamp_ns.shape[0])
    head = 12 + len(fid)
    pad = (-head) % 8
    off = 4 + head + pad
    buf = np.zeros((n, off + 56), dtype=np.uint8)
    buf[:, 1] = 1  # CDR_LE encapsulation: 00 01 00 00
    sec, nsec = np.divmod(np.asarray(stamp_ns, dtype=np.int64), _NS)
    buf[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    buf[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    buf[:, 12:16] = np.frombuffer(np.array([len(fid)], "<u4").tobytes(), np.uint8)
    buf[:, 16:16 + len(fid)] = np.frombuffer(fid, np.uint8)
    vals = np.ascontiguousarray(np.concatenate([position, quaternion], axis=1), dtype="<f8")
    buf[:, off:] = vals.view(np.uint8).reshape(n, 56)
    return buf


def messages_per_configuration(settings: StreamSettings) -> float:
    """Expected messages per configuration (move at its minimum time, tracker fully visible
    minus dropouts): for choosing ``configurations`` from a wanted message count."""
    s = settings
    seg = s.move_time + s.settle_time + s.dwell_time
    return seg * (2.0 * s.robot_rate + s.tracker_rate * (1.0 - s.dropout))


@dataclass
class BagSummary:
    """What `write_bag` wrote."""

    path: Path
    messages: dict[str, int]  # per stream key
    duration: float  # s, timeline time covered by the written messages
    configurations_completed: int  # configurations whose dwell ended within that time
    tracker_samples: int
    lost_dropout: int
    lost_out_of_view: int
    spikes: int
    outlier_messages: int
    bytes: int = 0
    truncated: bool = False

    @property
    def total(self) -> int:
        return sum(self.messages.values())


def _storage_for(path: Path, storage: str | None) -> tuple[str, bool]:
    """(storage plugin name, single_file) from the output path."""
    suffix = path.suffix.lower()
    if storage is None:
        storage = "sqlite3" if suffix == ".db3" else "mcap"
    if storage not in ("mcap", "sqlite3"):
        raise InputError(f"storage {storage!r}: use mcap or sqlite3")
    single = suffix in (".mcap", ".db3")
    if single and suffix != {"mcap": ".mcap", "sqlite3": ".db3"}[storage]:
        raise InputError(f"{path}: a {storage} bag file must end in "
                         f"{'.mcap' if storage == 'mcap' else '.db3'}")
    return storage, single


class BagRecorder:
    """A rosbag2 writer for the three streams (rosbags), to a single ``.mcap`` / ``.db3``
    file or to a bag directory. Written to a temporary name and renamed on close, so an
    output that exists is complete; `abort` removes the partial output."""

    def __init__(self, path: str | os.PathLike[str], settings: StreamSettings,
                 storage: str | None = None, overwrite: bool = False) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        storage, self.single = _storage_for(self.path, storage)
        if self.path.exists() and not overwrite:
            raise InputError(f"{self.path}: exists already (use --force to overwrite)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmpdir = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        self.bagdir = self.tmpdir / (self.path.stem if self.single else self.path.name)
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self.writer = Writer(self.bagdir, version=9, storage_plugin=plugin)
        self.writer.open()
        ts = get_typestore(Stores.ROS2_JAZZY)
        self.connections = [self.writer.add_connection(settings.topics[k], MSGTYPE, typestore=ts)
                            for k in STREAMS]
        self.counts = dict.fromkeys(STREAMS, 0)
        self.overwrite = overwrite
        self._closed = False

    def write(self, sid: int, log_ns: int, data: bytes) -> None:
        self.writer.write(self.connections[sid], log_ns, data)
        self.counts[STREAMS[sid]] += 1

    def _bulk_target(self) -> Any:
        """rosbags' MCAP storage writer when its chunk layout is the one `write_many`
        reproduces (uncompressed MCAP), else None (then messages go one by one)."""
        try:
            from rosbags.rosbag2.enums import CompressionMode
            from rosbags.rosbag2.storage_mcap import McapWriter
        except ImportError:  # pragma: no cover - another rosbags layout
            return None
        storage = getattr(self.writer, "storage", None)
        if not isinstance(storage, McapWriter) or self.writer.compression_mode != CompressionMode.NONE:
            return None
        chunk = getattr(storage, "chunk", None)
        if not all(hasattr(chunk, a) for a in ("bio", "msgs", "message_start_time", "message_end_time")):
            return None
        if storage.compression != "" or not hasattr(storage, "close_chunk"):
            return None
        if not getattr(storage, "_axbycz_fast_close", False):
            import types

            storage.close_chunk = types.MethodType(_fast_close_chunk, storage)
            storage._axbycz_fast_close = True
        return storage

    def write_many(self, log_ns: np.ndarray, sid: np.ndarray, idx: np.ndarray,
                   payloads: Sequence[np.ndarray], bulk: bool = True) -> None:
        """Write messages (log time ns, stream id, row of that stream's (n, size) payload
        array) in the given order.

        With rosbags' uncompressed MCAP storage the message records are built with numpy
        and appended to the pending chunk exactly as ``Writer.write`` would append them one
        by one (same bytes, same chunk boundaries, same indexes: a test compares the
        files); otherwise, or with ``bulk=False``, each goes through ``Writer.write``.
        """
        storage = self._bulk_target() if bulk else None
        if storage is None:
            rows = [p.tobytes() for p in payloads]
            sizes = [p.shape[1] for p in payloads]
            for ln, si, ix in zip(log_ns.tolist(), sid.tolist(), idx.tolist()):
                sz = sizes[si]
                self.write(si, ln, rows[si][ix * sz:(ix + 1) * sz])
            return
        n = int(log_ns.size)
        cids = [c.id for c in self.connections]
        L = np.array([p.shape[1] for p in payloads], dtype=np.int64)
        R = 31 + L  # opcode 1 + length 8 + channel 2 + sequence 4 + log time 8 + publish time 8
        limit = 2**20  # rosbags closes a chunk once it grows past 1 MiB
        i = 0
        while i < n:
            chunk = storage.chunk
            pos0 = chunk.bio.tell()
            sizes = R[sid[i:]]
            ends = pos0 + np.cumsum(sizes)
            k = int(np.searchsorted(ends, limit, side="right"))  # first message ending past the limit
            take = min(k + 1, n - i)
            psid, pidx, plog = sid[i:i + take], idx[i:i + take], log_ns[i:i + take]
            offs = pos0 + np.concatenate([[0], np.cumsum(sizes[:take])[:-1]])
            buf = np.empty(int(ends[take - 1] - pos0), dtype=np.uint8)
            # Streams in order of first appearance: chunk.msgs (a dict) then lists channels
            # in the order Writer.write would have created them.
            present, first = np.unique(psid, return_index=True)
            for s_ in present[np.argsort(first)].tolist():
                m = psid == s_
                cnt = int(m.sum())
                if not cnt:
                    continue
                rs = int(R[s_])
                rec = np.empty((cnt, rs), dtype=np.uint8)
                rec[:, 0] = 0x05
                rec[:, 1:9] = np.frombuffer(np.array([rs - 9], "<u8").tobytes(), np.uint8)
                rec[:, 9:11] = np.frombuffer(np.array([cids[s_]], "<u2").tobytes(), np.uint8)
                rec[:, 11:15] = 0
                tsb = np.ascontiguousarray(plog[m], dtype="<u8").view(np.uint8).reshape(cnt, 8)
                rec[:, 15:23] = tsb
                rec[:, 23:31] = tsb
                rec[:, 31:] = payloads[s_][pidx[m]]
                buf[(offs[m] - pos0)[:, None] + np.arange(rs)] = rec
                chunk.msgs[cids[s_]].extend(zip(plog[m].tolist(), offs[m].tolist()))
                storage.channel_stats[cids[s_]] += cnt
                self.writer.counts[cids[s_]] += cnt
                self.counts[STREAMS[s_]] += cnt
            chunk.bio.write(buf.data)
            lo, hi = int(plog.min()), int(plog.max())
            chunk.message_start_time = min(chunk.message_start_time, lo)
            chunk.message_end_time = max(chunk.message_end_time, hi)
            storage.message_start_time = min(storage.message_start_time, lo)
            storage.message_end_time = max(storage.message_end_time, hi)
            self.writer.min_timestamp = min(self.writer.min_timestamp, lo)
            self.writer.max_timestamp = max(self.writer.max_timestamp, hi)
            if chunk.bio.tell() > limit:
                storage.close_chunk()
            i += take

    def close(self) -> Path:
        """Finish the bag and move it to its final name; returns that path."""
        if self._closed:
            return self.path
        self.writer.close()
        self._closed = True
        if self.single:
            src = next(p for p in self.bagdir.iterdir() if p.suffix == self.path.suffix)
        else:
            src = self.bagdir
        if self.path.exists() and self.overwrite:
            if self.path.is_dir():
                shutil.rmtree(self.path)
            else:
                self.path.unlink()
        os.replace(src, self.path)
        shutil.rmtree(self.tmpdir, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self.writer.close()
            except Exception:  # noqa: BLE001 - removing the partial output is all that matters
                pass
        shutil.rmtree(self.tmpdir, ignore_errors=True)


def _fast_close_chunk(self: Any) -> None:
    """rosbags' ``McapWriter.close_chunk`` (uncompressed) with the message index records
    built by numpy instead of two ``write_uint64`` calls per message; same bytes."""
    from collections import defaultdict
    from io import BytesIO

    from rosbags.rosbag2.storage_mcap import (
        PendingChunk,
        write_record,
        write_string,
        write_uint16,
        write_uint32,
        write_uint64,
    )

    chunk = self.chunk
    rec = BytesIO()
    write_uint64(rec, chunk.message_start_time)
    write_uint64(rec, chunk.message_end_time)
    write_uint64(rec, chunk.bio.tell())
    write_uint32(rec, 0)
    compressed = self.compressor(chunk.bio.getvalue())
    write_string(rec, self.compression)
    write_uint64(rec, len(compressed))
    rec.write(compressed)
    chunk_start = self.bio.tell()
    write_record(self.bio, 0x06, rec)
    chunk_end = self.bio.tell()
    offsets: list[tuple[int, int]] = []
    for cid, msgs in chunk.msgs.items():
        offsets.append((cid, self.bio.tell()))
        rec = BytesIO()
        write_uint16(rec, cid)
        write_uint32(rec, len(msgs) * 16)
        rec.write(np.asarray(msgs, dtype="<u8").reshape(-1, 2).tobytes())
        write_record(self.bio, 0x07, rec)
    rec = BytesIO()
    write_uint64(rec, chunk.message_start_time)
    write_uint64(rec, chunk.message_end_time)
    write_uint64(rec, chunk_start)
    write_uint64(rec, chunk_end - chunk_start)
    write_uint32(rec, len(offsets) * 10)
    for cid, offset in offsets:
        write_uint16(rec, cid)
        write_uint64(rec, offset)
    write_uint64(rec, self.bio.tell() - chunk_end)
    write_string(rec, self.compression)
    write_uint64(rec, len(compressed))
    write_uint64(rec, chunk.bio.tell())
    self.chunks.append(rec)
    self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


def serialize_streams(streams: Mapping[str, StreamArrays], settings: StreamSettings,
               start_ns: int) -> list[bytes]:
    """CDR payloads as one contiguous bytes object per stream in STREAMS order (each
    message is a fixed-size slice of it); stamps get ``start_ns`` added."""
    return [pose_stamped_cdr(streams[k].stamp_ns + start_ns, settings.frame_id(k),
                             streams[k].position, streams[k].quaternion).tobytes() for k in STREAMS]


def write_bag(
    path: str | os.PathLike[str],
    settings: StreamSettings | Plan,
    storage: str | None = None,
    overwrite: bool = False,
    progress: Any = None,
    bulk: bool = True,
) -> tuple[Plan, BagSummary]:
    """Simulate and write the recording to ``path`` (``.mcap`` file, ``.db3`` file, or a
    rosbag2 directory), block by block so memory stays flat. ``progress(done, total)`` is
    called per block. Stops after ``settings.max_messages`` messages when set.
    ``bulk=False`` sends every message through rosbags' ``Writer.write`` (the reference
    path `BagRecorder.write_many` must reproduce byte for byte)."""
    plan = settings if isinstance(settings, Plan) else make_plan(settings)
    s = plan.settings
    start_ns = int(round(s.start_time * 1e9))
    limit = s.max_messages
    rec = BagRecorder(path, s, storage, overwrite)
    written = 0
    truncated = False
    last_true = 0.0
    totals = dict(tracker_samples=0, lost_dropout=0, lost_out_of_view=0, spikes=0, outlier_messages=0)
    # A tracker message published after the next block's start (time offset) is carried
    # over and merged with that block, so log times are written in order.
    carry: dict[str, StreamArrays] | None = None
    nblocks = math.ceil(plan.n / _BLOCK_CONFIGS)
    try:
        for b, block in enumerate(iter_blocks(plan)):
            for key in totals:
                totals[key] += getattr(block, key)
            streams = block.streams
            if carry is not None:
                streams = {k: StreamArrays.concatenate([carry[k], streams[k]]) for k in STREAMS}
            last = b == nblocks - 1
            if last:
                emit, carry = streams, None
            else:
                nxt = _to_ns(np.array([plan.seg_start[(b + 1) * _BLOCK_CONFIGS]]))[0]
                emit = {k: _take(v, v.log_ns < nxt) for k, v in streams.items()}
                carry = {k: _take(v, v.log_ns >= nxt) for k, v in streams.items()}
            payloads = [pose_stamped_cdr(emit[k].stamp_ns + start_ns, s.frame_id(k), emit[k].position,
                                         emit[k].quaternion) for k in STREAMS]
            log, sid, idx = merge_order(emit)
            if limit is not None and written + log.size > limit:
                truncated = True
                cut = limit - written
                log, sid, idx = log[:cut], sid[:cut], idx[:cut]
            rec.write_many(log + start_ns, sid, idx, payloads, bulk=bulk)
            written += log.size
            if log.size:
                last_true = max(last_true, float(emit[STREAMS[int(sid[-1])]].true_time[int(idx[-1])]))
            if progress is not None:
                progress(b + 1, nblocks)
            if limit is not None and written >= limit:
                truncated = truncated or b < nblocks - 1
                break
        out = rec.close()
    except BaseException:
        rec.abort()
        raise
    duration = plan.duration if not truncated else last_true
    _, dwell_end = plan.dwell_window(np.arange(plan.n))
    summary = BagSummary(
        path=out, messages=dict(rec.counts), duration=float(duration),
        configurations_completed=int((dwell_end <= duration + 1e-9).sum()),
        bytes=_size(out), truncated=bool(truncated), **totals,
    )
    return plan, summary


def _take(v: StreamArrays, mask: np.ndarray) -> StreamArrays:
    return StreamArrays(v.stamp_ns[mask], v.log_ns[mask], v.position[mask], v.quaternion[mask], v.true_time[mask])


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


# ---------------------------------------------------------------------------------------
# Ground truth file (result.py schema, source "simulation truth", simulator data in extra)
# ---------------------------------------------------------------------------------------

#: Per-configuration records are written up to this many configurations (YAML size).
MAX_CONFIG_RECORDS = 1000


def truth_path_for(bag: str | os.PathLike[str]) -> Path:
    """``sim.mcap`` -> ``sim_truth.yaml`` (beside the bag; a directory bag ``sim/`` ->
    ``sim_truth.yaml``)."""
    p = Path(bag)
    stem = p.stem if p.suffix.lower() in (".mcap", ".db3") else p.name
    return p.with_name(f"{stem}_truth.yaml")


def _pq(T: np.ndarray) -> list[list[float]]:
    from axbycz_calib.core.lie import pq_from_pose

    p, q = pq_from_pose(T)
    return np.concatenate([p, q], axis=-1).tolist()


def settings_dict(s: StreamSettings, seed: int) -> dict[str, Any]:
    """The simulator settings in file units (the names say them)."""
    lv = s.noise
    noise: dict[str, Any] = {"level": (lv.name or "custom") if lv else "none",
                             "distribution": "gaussian" if s.gaussian else "uniform (Table II)"}
    if lv is not None:
        noise["amplitude"] = {k: {"rotation_deg": math.degrees(r), "translation_mm": t * 1000}
                              for k, r, t in (("A", lv.rot_a, lv.trans_a), ("B", lv.rot_b, lv.trans_b),
                                              ("C", lv.rot_c, lv.trans_c))}
        # Per-axis 1-sigma (simulate.noise_model): amplitude / 3 for both distributions.
        noise["sigma_per_axis"] = {k: {"rotation_deg": math.degrees(r) / 3, "translation_mm": t * 1000 / 3}
                                   for k, r, t in (("A", lv.rot_a, lv.trans_a), ("B", lv.rot_b, lv.trans_b),
                                                   ("C", lv.rot_c, lv.trans_c))}
    return {
        "seed": int(seed),
        "configurations": int(s.configurations),
        "robot_rate_hz": s.robot_rate,
        "tracker_rate_hz": s.tracker_rate,
        "move_time_s": s.move_time,
        "max_joint_speed_deg_s": math.degrees(s.max_joint_speed),
        "settle_time_s": s.settle_time,
        "dwell_time_s": s.dwell_time,
        "settle_amplitude_deg": math.degrees(s.settle_amplitude),
        "settle_frequency_hz": s.settle_frequency,
        "noise": noise,
        "jitter_per_axis": {
            "robot_rotation_deg": math.degrees(s.robot_jitter_rot),
            "robot_translation_mm": s.robot_jitter_trans * 1000,
            "tracker_rotation_deg": math.degrees(s.tracker_jitter_rot),
            "tracker_translation_mm": s.tracker_jitter_trans * 1000,
        },
        "dropout": s.dropout,
        "dropout_burst_s": s.dropout_burst,
        "outliers": s.outliers,
        "spikes": s.spikes,
        "time_offset_s": s.time_offset,
        "stamp_jitter_s": s.stamp_jitter,
        "start_time_s": s.start_time,
        "view": {k: v for k, v in asdict(s.view).items()},
        "topics": {k: s.topics[k] for k in STREAMS},
        "frame_ids": {k: s.frame_id(k) for k in STREAMS},
        "max_messages": s.max_messages,
    }


def truth_record(plan: Plan, summary: Mapping[str, Any] | None = None, source_bag: str | None = None):
    """The ground truth as a ``result.ResultRecord`` (source "simulation truth"): X, Y, Z
    with the configured frames, and in ``extra`` the simulator settings, the stream counts
    and, per configuration, its dwell window and the true A, B, C ([x, y, z, qx, qy, qz, qw],
    m) there, plus whether it is a gross outlier."""
    from axbycz_calib.io import result

    s = plan.settings
    X, Y, Z = (np.asarray(T, dtype=float) for T in s.truth)
    extra: dict[str, Any] = {"simulator": settings_dict(s, plan.seed)}
    if summary is not None:
        extra["streams"] = dict(summary)
    n = plan.n
    if n <= MAX_CONFIG_RECORDS:
        A = puma560_fk(plan.q["A"])
        C = puma560_fk(plan.q["C"])
        B = _b_true(A, C, (X, Y, Z))
        d0, d1 = plan.dwell_window(np.arange(n))
        extra["configurations"] = {
            "fields": "index, dwell [start, end] s since start_time, outlier, A_true, B_true, C_true "
                      "as [x, y, z, qx, qy, qz, qw] (m), q_sensor, q_marker (rad)",
            "dwell": np.stack([d0, d1], axis=1).tolist(),
            "outlier": plan.outlier.tolist(),
            "A_true": _pq(A),
            "B_true": _pq(B),
            "C_true": _pq(C),
            "q_sensor": plan.q["A"].tolist(),
            "q_marker": plan.q["C"].tolist(),
        }
    return result.from_transforms(X, Y, Z, dict(s.frames), source="simulation truth",
                                  input_bags=[source_bag] if source_bag else [], extra=extra)


def write_truth(path: str | os.PathLike[str], plan: Plan, summary: Mapping[str, Any] | None = None,
                source_bag: str | None = None) -> Path:
    """Write the ground-truth YAML (atomic, via ``result.write_result``)."""
    from axbycz_calib.io import result

    return result.write_result(path, truth_record(plan, summary, source_bag))


def load_truth(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """X, Y, Z (4x4, m) of a result-schema YAML or JSON file (a truth file this module
    wrote, or any calibration result); InputError naming the file otherwise."""
    from axbycz_calib.io import result

    rec = result.read_result(path)
    return tuple(rec.transforms[k].matrix.copy() for k in ("X", "Y", "Z"))  # type: ignore[return-value]
