"""Time-series simulator: the three PoseStamped streams a real two-robot setup produces.

Owns the timeline (move -> settle -> dwell at each joint configuration of two PUMA 560
arms), the message streams sampled from it (robots at 250 Hz, tracker at 60 Hz by
default) and their imperfections (a per-configuration measurement error as in Table II, a
per-message jitter, tracker dropouts, gross outliers, a time offset and jitter on the
tracker stamps), as numpy arrays. What defines a recording is `settings.StreamSettings`;
writing it to a bag is `recording`, its ground-truth file `truth`. The kinematics, Table I
truth, Table II noise, the tracker's view test and the in-view joint-pair sampler come
from `paper`; no rclpy here.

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
``paper.add_noise``, eq. 67-68: R Exp(w), t + v), constant over that configuration's
settle and dwell -- a robot's kinematic error does not average out over a still window --
and blended (same minimum-jerk weight) during the move between two configurations. On
top, each message gets a small Gaussian jitter of its own setting. Gross outliers are
whole configurations whose tracker poses carry a constant large error (what RANSAC,
Section IV-B, must remove); ``spikes`` are single-message glitches.

Comanipulation scenario (``scenario="comanipulation"``): no dwell at all. The
configurations are waypoints of a random walk of both arms' joints (steps up to
``waypoint_step`` per joint, each waypoint within the joint limits and in the tracker's
view), joined by one C2 cubic spline in joint space (zero velocity only at the two ends),
its knot times stretched segment by segment until neither flange turns faster than
``max_flange_rot_speed`` or moves faster than ``max_flange_trans_speed`` (nor a joint
exceeds ``max_joint_speed``). The Table II error of each stream is drawn independently
every `ERROR_INTERVAL` s and joined by a cubic spline over time (samples taken farther
apart than that have nearly independent errors, as dwell samples have).
``robot_error="kinematic"`` makes the robots' error a smooth random function of each arm's
joint configuration instead (sinusoids of the joints, Table II's per-axis variance): the
same pose gives the same error, and the samples of one smooth motion share most of it.

Vectorized: numpy over all messages of a block of configurations (blocks keep memory flat
for multi-gigabyte bags); deterministic for a given seed, whatever the output.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import exp_so3, log_so3, quat_xyzw_from_matrix, rotation_angle
from axbycz_calib.core.residuals import b_from
from axbycz_calib.sim.paper import add_noise, in_view, sample_joint_pairs
from axbycz_calib.sim.puma import PUMA560_QLIM, puma560_fk
from axbycz_calib.sim.settings import STREAMS, StreamSettings

__all__ = [
    "BLOCK_CONFIGS",
    "Plan",
    "Block",
    "StreamArrays",
    "make_plan",
    "joint_state",
    "iter_blocks",
    "generate",
    "merge_order",
    "to_ns",
    "error_draw",
]

_DEG = math.pi / 180.0
_MM = 1e-3

#: Configurations per block; fixed (not an option) so output depends on the seed only.
BLOCK_CONFIGS = 32
#: Phase of each stream's sample clock, as a fraction of its period (the two robot
#: controllers and the tracker are not synchronized; half a period keeps A and C apart).
_PHASE = {"A": 0.0, "C": 0.5, "B": 0.25}
#: Gross outliers: rotation error angle and translation error size, uniform in these ranges
#: (well above the paper's 1.5 deg / 6 mm RANSAC thresholds, Section IV-B).
OUTLIER_ROT_RANGE = (3.0 * _DEG, 10.0 * _DEG)
OUTLIER_TRANS_RANGE = (15.0 * _MM, 60.0 * _MM)
#: Comanipulation: a new Table II error draw per stream every this many s.
ERROR_INTERVAL = 0.3
#: Sinusoids per error axis of a kinematic error field (robot_error "kinematic").
_FIELD_TERMS = 8
#: Settle vibration: decay time constant as a fraction of settle_time.
_SETTLE_DECAY = 0.25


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
    spline: Any = None  # comanipulation: CubicSpline of [q_A, q_C] (12 columns) over time
    err_spline: Any = None  # comanipulation: key -> CubicSpline of [w, v] (6 columns) over time
    err_field: Any = None  # robot_error "kinematic": key -> (K (J, 6) rad^-1, phase (J, 6), coef (J, 6))

    @property
    def n(self) -> int:
        return int(self.seg_start.shape[0])

    def dwell_window(self, k: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """Start and end [s, timeline time] of configuration k's dwell (perfectly still)."""
        s = self.settings
        t0 = self.seg_start[k] + self.move[k] + s.settle_time
        return t0, t0 + s.dwell_time


def error_draw(rng: np.random.Generator, n: int, rot_amp: float, trans_amp: float, gaussian: bool):
    # paper.add_noise on identity poses gives exactly Table II's error (eq. 67-68) as
    # (rotation vector, translation), which can then be blended along a move.
    E = add_noise(rng, np.broadcast_to(np.eye(4), (n, 4, 4)), rot_amp, trans_amp, gaussian)
    return log_so3(E[:, :3, :3]), E[:, :3, 3].copy()


def _waypoints(
    rng: np.random.Generator, n: int, truth: Sequence[np.ndarray], s: StreamSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Comanipulation: n joint waypoint pairs, a random walk from an in-view start."""
    qa, qc = sample_joint_pairs(rng, 1, truth, s.view)
    out_a, out_c = [qa[0]], [qc[0]]
    lo, hi = PUMA560_QLIM[:, 0], PUMA560_QLIM[:, 1]
    for _ in range(n - 1):
        step = s.waypoint_step
        for _ in range(200):
            ca = out_a[-1] + rng.uniform(-step, step, (256, 6))
            cc = out_c[-1] + rng.uniform(-step, step, (256, 6))
            ok = np.all((ca >= lo) & (ca <= hi) & (cc >= lo) & (cc <= hi), axis=1)
            ok &= in_view(b_from(puma560_fk(ca), puma560_fk(cc), *truth), s.view)
            if ok.any():
                j = int(np.argmax(ok))
                out_a.append(ca[j])
                out_c.append(cc[j])
                break
        else:
            raise InputError("simulator: no in-view waypoint found near the last one (check the view limits)")
    return np.array(out_a), np.array(out_c)


def _flange_speed_ratio(spl: CubicSpline, knots: np.ndarray, s: StreamSettings) -> np.ndarray:
    """Per spline segment: the largest of (flange turn rate / its limit, flange speed / its
    limit, joint speed / max_joint_speed) over both arms, from 48 points per segment."""
    u = np.linspace(0.0, 1.0, 49)
    T = np.diff(knots)
    t = knots[:-1, None] + T[:, None] * u  # (n-1, 49)
    q = spl(t.ravel()).reshape(t.shape + (12,))
    dq = spl(t.ravel(), 1).reshape(t.shape + (12,))
    ratio = np.abs(dq).max(axis=(1, 2)) / s.max_joint_speed
    dt = (T / 48.0)[:, None]
    for cols in (slice(0, 6), slice(6, 12)):
        F = puma560_fk(q[:, :, cols].reshape(-1, 6)).reshape(t.shape + (4, 4))
        R0, R1 = F[:, :-1, :3, :3], F[:, 1:, :3, :3]
        w = rotation_angle((np.swapaxes(R0, -1, -2) @ R1).reshape(-1, 3, 3)).reshape(R0.shape[:2]) / dt
        v = np.linalg.norm(F[:, 1:, :3, 3] - F[:, :-1, :3, 3], axis=-1) / dt
        ratio = np.maximum(ratio, np.maximum(w.max(axis=1) / s.max_flange_rot_speed,
                                             v.max(axis=1) / s.max_flange_trans_speed))
    return ratio


def _comanipulation_timeline(qa: np.ndarray, qc: np.ndarray, s: StreamSettings) -> tuple[np.ndarray, CubicSpline]:
    """Knot times of the waypoints and the spline through them within the speed limits."""
    n = qa.shape[0]
    Q = np.concatenate([qa, qc], axis=1)
    T = np.ones(n - 1)
    for _ in range(6):  # stretch each segment to its limit (the spline's shape changes a little)
        knots = np.concatenate([[0.0], np.cumsum(T)])
        spl = CubicSpline(knots, Q, bc_type="clamped")
        T = T * np.clip(_flange_speed_ratio(spl, knots, s), 0.25, 4.0)
    knots = np.concatenate([[0.0], np.cumsum(T)])
    spl = CubicSpline(knots, Q, bc_type="clamped")
    # a uniform time scale keeps the path and scales every speed alike: the limits hold
    worst = float(_flange_speed_ratio(spl, knots, s).max())
    if worst > 1.0:
        knots = knots * (worst * 1.001)
        spl = CubicSpline(knots, Q, bc_type="clamped")
    return knots, spl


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
    spline = None
    if s.scenario == "comanipulation":
        if n < 2:
            raise InputError("simulator setting configurations: comanipulation needs at least 2 waypoints")
        qa, qc = _waypoints(rng, n, truth, s)
        knots, spline = _comanipulation_timeline(qa, qc, s)
        if s.duration > 0.0 and knots[-1] > s.duration:
            n = int(np.searchsorted(knots, s.duration)) + 1  # through the first knot past the end
            qa, qc, knots = qa[:n], qc[:n], knots[:n]
        s = replace(s, settle_time=0.0, configurations=n)
    else:
        qa, qc = sample_joint_pairs(rng, n, truth, s.view)
    q = {"A": qa, "C": qc}

    err_rot: dict[str, np.ndarray] = {}
    err_trans: dict[str, np.ndarray] = {}
    lv = s.noise
    amps = {"A": (0.0, 0.0), "B": (0.0, 0.0), "C": (0.0, 0.0)}
    if lv is not None:
        amps = {"A": (lv.rot_a, lv.trans_a), "B": (lv.rot_b, lv.trans_b), "C": (lv.rot_c, lv.trans_c)}
    for key in STREAMS:
        err_rot[key], err_trans[key] = error_draw(rng, n, *amps[key], s.gaussian)

    settle_dir = {}
    for key in ("A", "C"):
        d = rng.standard_normal((n, 6))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d[0] = 0.0  # the first configuration is not arrived at: no vibration
        settle_dir[key] = d * s.settle_amplitude

    # Minimum-jerk peak speed is 1.875 |dq| / T: stretch a move whose joints would exceed it.
    move = np.zeros(n)
    if spline is not None:
        # comanipulation: segment k is the spline from waypoint k-1 to k, no settle, no dwell
        move[1:] = np.diff(knots)
        seg_start = np.concatenate([[0.0], knots[:-1]])
        duration = float(min(knots[-1], s.duration) if s.duration > 0.0 else knots[-1])
    else:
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
    err_spline = None
    if spline is not None:
        # drawn last, so the draws above stay those of the same seed
        ne = int(math.ceil(duration / ERROR_INTERVAL)) + 2
        grid = np.arange(ne) * ERROR_INTERVAL
        err_spline = {}
        for key in STREAMS:
            w, v = error_draw(rng, ne, *amps[key], s.gaussian)
            err_spline[key] = CubicSpline(grid, np.concatenate([w, v], axis=1))
    err_field = None
    if s.robot_error == "kinematic":
        # a stream of its own, so every other draw stays that of the same seed
        krng = np.random.default_rng([seed, 2])
        err_field = {key: _kinematic_field(krng, *amps[key], s.kinematic_error_scale) for key in ("A", "C")}
    return Plan(s, seed, q, seg_start, move, duration, settle_dir, err_rot, err_trans,
                outlier, outlier_rot, outlier_trans, edges, start_lost, spline, err_spline, err_field)


def _kinematic_field(
    rng: np.random.Generator, rot_amp: float, trans_amp: float, scale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth random error field over the 6 joints: per error axis a sum of
    `_FIELD_TERMS` sinusoids of the joint vector (wave vectors ~ N(0, 1/scale^2)), scaled to
    the per-axis variance of Table II's draw at that level ((amp / 3)^2, as `paper.add_noise`)."""
    K = rng.standard_normal((_FIELD_TERMS, 6, 6)) / scale  # term, error axis, joint
    phase = rng.uniform(0.0, 2.0 * math.pi, (_FIELD_TERMS, 6))
    sd = np.array([rot_amp] * 3 + [trans_amp] * 3) / 3.0
    coef = np.broadcast_to(sd * math.sqrt(2.0 / _FIELD_TERMS), (_FIELD_TERMS, 6)).copy()
    return K, phase, coef


def _field_at(field: tuple[np.ndarray, np.ndarray, np.ndarray], q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(w, v) of a kinematic error field at joint configurations q (n, 6)."""
    K, phase, coef = field
    e = np.einsum("jk,njk->nk", coef, np.sin(np.einsum("jkl,nl->njk", K, q) + phase))
    return e[:, :3], e[:, 3:]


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
    if plan.spline is not None:
        cols = slice(0, 6) if robot == "A" else slice(6, 12)
        out_s: np.ndarray = plan.spline(np.clip(t, 0.0, plan.duration))[:, cols]
        return out_s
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


def _error_at(
    plan: Plan, key: str, k: np.ndarray, blend: np.ndarray, t: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    if plan.err_spline is not None and t is not None:
        e = plan.err_spline[key](t)
        return e[:, :3], e[:, 3:]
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


def to_ns(t: np.ndarray) -> np.ndarray:
    return np.rint(t * 1e9).astype(np.int64)


def _jitter(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    return rng.standard_normal((n, 3)) * sigma if sigma > 0.0 else np.zeros((n, 3))


def _block(plan: Plan, b: int) -> Block:
    s = plan.settings
    k0 = b * BLOCK_CONFIGS
    k1 = min(plan.n, k0 + BLOCK_CONFIGS)
    t0 = float(plan.seg_start[k0])
    t1 = plan.duration if k1 >= plan.n else float(plan.seg_start[k1])
    rng = np.random.default_rng([plan.seed, 1, b])
    truth = [np.asarray(T, dtype=float) for T in s.truth]
    out: dict[str, StreamArrays] = {}

    def robot(key: str) -> tuple[np.ndarray, np.ndarray]:
        t = _sample_times(t0, t1, s.robot_rate, _PHASE[key])
        qj = joint_state(plan, key, t)
        T = puma560_fk(qj)
        if plan.err_field is not None:
            w, v = _field_at(plan.err_field[key], qj)
        else:
            k, blend, _, _ = _locate(plan, t)
            w, v = _error_at(plan, key, k, blend, t)
        w = w + _jitter(rng, t.size, s.robot_jitter_rot)
        v = v + _jitter(rng, t.size, s.robot_jitter_trans)
        p, qu = _apply(T, w, v)
        ns = to_ns(t)
        out[key] = StreamArrays(ns, ns.copy(), p, qu, t)
        return t, T

    robot("A")
    robot("C")

    # Tracker: the true relative pose at its own instants, from the arms' actual joint state.
    t = _sample_times(t0, t1, s.tracker_rate, _PHASE["B"])
    n = t.size
    FA, FC = puma560_fk(joint_state(plan, "A", t)), puma560_fk(joint_state(plan, "C", t))
    B = b_from(FA, FC, *truth)
    if s.step_truth is not None and s.step_time > 0 and t.size and t[-1] >= s.step_time:
        after = t >= s.step_time  # the scene has changed (step_truth)
        B[after] = b_from(FA[after], FC[after], *(np.asarray(T, dtype=float) for T in s.step_truth))
    k, blend, _, arrived = _locate(plan, t)
    w, v = _error_at(plan, "B", k, blend, t)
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
    out["B"] = StreamArrays(to_ns(stamp)[keep], to_ns(log)[keep], p[keep], qu[keep], t[keep])
    return Block(out, n, int((lost & visible).sum()), int((~visible).sum()),
                 int((spike & keep).sum()), int((gross & keep).sum()))


def iter_blocks(plan: Plan) -> Iterator[Block]:
    """The recording, block by block of configurations, in time order."""
    for b in range(math.ceil(plan.n / BLOCK_CONFIGS)):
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
