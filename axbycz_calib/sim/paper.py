"""Simulated AXB = YCZ data: the paper's sample protocol on two PUMA 560 arms (Section III).

Owns the simulation of Section III of Wu et al. (T-RO 2016): two PUMA 560 arms (Corke's
standard-DH ``mdl_puma560``), the ground truth of Table I, the noise of Table II, and the
three ways of drawing samples the benchmark and the tests use:

* ``paper_samples`` — the authors' own protocol (their public MATLAB ``main.m``, the code
  behind Figs. 3-5 and Table V): each arm's hand orientation is drawn around a fixed
  "standard" pose, its position is held at that pose, B follows from A X B = Y C Z, and
  uniform noise of Table II is injected as eq. (67)-(68).
* ``paper_nonsimultaneous`` — the data of the two-step / three-step baselines
  (Section III-B): one robot held still while the other moves, then the other way round.
* ``puma_samples`` — random joint configurations of both arms within their limits, keeping
  only pairs in which the marker lies inside the tracker's field of view and range (the
  Section III-B text); vectorized rejection sampling.

The tracker's measuring volume (``ViewLimits``, ``in_view``) and that rejection sampler
(``sample_joint_pairs``, joint angles) live here once; ``puma_samples`` turns its draws into
poses and ``streams`` uses the joint angles to plan moves (and ``in_view`` per message).

Units are SI (m, rad) throughout; poses are (m, 4, 4) float64, T_parent_child:
A = T_sensorbase_hand, X = T_hand_tracker, B = T_tracker_marker, Y = T_sensorbase_markerbase,
C = T_markerbase_flange, Z = T_flange_marker.

The arm itself (DH table, joint limits, forward kinematics) is `sim.puma`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import exp_so3, make_pose
from axbycz_calib.core.residuals import NoiseModel, b_from
from axbycz_calib.sim.puma import PUMA560_QLIM, Q_A_STANDARD, Q_C_STANDARD, puma560_fk, rot_x, rot_y, rot_z

__all__ = [
    "TRUTH_TABLE_I",
    "PAPER_NOISE",
    "NoiseLevel",
    "SimData",
    "ViewLimits",
    "noise_model",
    "resolve_level",
    "add_noise",
    "around_standard",
    "paper_samples",
    "paper_nonsimultaneous",
    "in_view",
    "sample_joint_pairs",
    "puma_samples",
]



# --------------------------------------------------------------------------------------
# Table I: the true hand-eye X, robot-robot Y and tool-flange Z (translations in m).
# --------------------------------------------------------------------------------------
TRUTH_TABLE_I: tuple[np.ndarray, np.ndarray, np.ndarray] = (
    make_pose(rot_z(np.pi / 2 + 0.01), [0.0, 0.0, 0.197]),
    make_pose(rot_z(np.pi - 0.02), [2.010, 0.0, 0.0]),
    make_pose(rot_z(np.pi / 4 + 0.01), [0.0, 0.0, 0.102]),
)
for _T in TRUTH_TABLE_I:
    _T.setflags(write=False)


@dataclass(frozen=True)
class NoiseLevel:
    """Noise amplitudes of Table II: rotation angle ~ U(0, rot_*) [rad] about a random axis,
    translation magnitude ~ U(0, trans_*) [m] along a random direction, per measurement.

    (Table II writes U(-s, s) for the angle; a symmetric angle about a random axis is the
    same distribution as U(0, s) about a random axis, which is what the authors' code draws.)
    """

    rot_a: float
    trans_a: float
    rot_b: float
    trans_b: float
    rot_c: float
    trans_c: float
    name: str = ""

    def scaled(self, factor: float) -> NoiseLevel:
        """Every amplitude multiplied by ``factor`` (e.g. 0 for noise-free data)."""
        return NoiseLevel(
            self.rot_a * factor,
            self.trans_a * factor,
            self.rot_b * factor,
            self.trans_b * factor,
            self.rot_c * factor,
            self.trans_c * factor,
            name=f"{self.name}x{factor:g}" if self.name else "",
        )


_DEG = np.pi / 180.0
_MM = 1e-3

#: Table II, the three noise levels (amplitudes in rad and m).
PAPER_NOISE: dict[str, NoiseLevel] = {
    "low": NoiseLevel(0.025 * _DEG, 0.1 * _MM, 0.05 * _DEG, 0.2 * _MM, 0.025 * _DEG, 0.1 * _MM, "low"),
    "medium": NoiseLevel(0.1 * _DEG, 0.5 * _MM, 0.2 * _DEG, 1.0 * _MM, 0.1 * _DEG, 0.5 * _MM, "medium"),
    "high": NoiseLevel(0.25 * _DEG, 1.0 * _MM, 0.5 * _DEG, 2.0 * _MM, 0.25 * _DEG, 1.0 * _MM, "high"),
}

LevelLike = str | NoiseLevel | None


def resolve_level(level: LevelLike) -> NoiseLevel | None:
    """``"low" | "medium" | "high"`` -> PAPER_NOISE entry; a NoiseLevel passes; None -> None."""
    if level is None or isinstance(level, NoiseLevel):
        return level
    if isinstance(level, str) and level in PAPER_NOISE:
        return PAPER_NOISE[level]
    raise InputError(
        f"unknown noise level {level!r}: use one of {sorted(PAPER_NOISE)}, a NoiseLevel or None"
    )


def noise_model(level: LevelLike) -> NoiseModel:
    """Per-axis 1-sigma of a noise level, as the solver's ``NoiseModel`` (rad and m).

    The paper's rotation noise is angle ~ U(0, s) about a random unit axis a, so the
    rotation vector w = angle * a has E[w w^T] = E[angle^2] E[a a^T] = (s^2 / 3) (I / 3):
    per-axis sigma s / 3, uncorrelated. This holds for the authors' cube-normalized axis
    too (sign and permutation symmetry give E[a a^T] = I / 3). The translation noise has the
    same form, so its per-axis sigma is s_t / 3. Rotation noise is right-multiplied
    (R_true Exp(w), the measured frame's own axes); translation noise is added in the
    parent frame (eq. 67-68).
    """
    lv = resolve_level(level)
    if lv is None:
        lv = PAPER_NOISE["high"].scaled(0.0)
    return NoiseModel(
        rot_a=lv.rot_a / 3.0,
        trans_a=lv.trans_a / 3.0,
        rot_b=lv.rot_b / 3.0,
        trans_b=lv.trans_b / 3.0,
        rot_c=lv.rot_c / 3.0,
        trans_c=lv.trans_c / 3.0,
    )


@dataclass
class SimData:
    """One simulated data set: measured A, B, C (m, 4, 4), their noise-free values, and
    the truth X, Y, Z (4, 4) with A_true X B_true = Y C_true Z exactly (to rounding)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    A_true: np.ndarray
    B_true: np.ndarray
    C_true: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    Z: np.ndarray

    def __len__(self) -> int:
        return int(self.A.shape[0])

    def subset(self, idx: np.ndarray | slice) -> SimData:
        """The samples at ``idx`` (same truth)."""
        return SimData(
            self.A[idx], self.B[idx], self.C[idx],
            self.A_true[idx], self.B_true[idx], self.C_true[idx],
            self.X, self.Y, self.Z,
        )


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _cube_normalized_dirs(rng: np.random.Generator, n: int) -> np.ndarray:
    """Directions as the authors' code draws them: normalize(1 - 2 * rand(3)).

    Not uniform on the sphere (denser towards the cube's corners), but isotropic in
    second moments; kept because it is what produced the paper's numbers.
    """
    v = 1.0 - 2.0 * rng.random((n, 3))
    nrm = np.linalg.norm(v, axis=1, keepdims=True)
    # A zero vector has probability 0; guard anyway so no NaN can ever come out.
    bad = nrm[:, 0] < 1e-12
    if np.any(bad):
        v[bad] = [1.0, 0.0, 0.0]
        nrm[bad] = 1.0
    return v / nrm


def add_noise(
    rng: np.random.Generator,
    T: np.ndarray,
    rot_amp: float,
    trans_amp: float,
    gaussian: bool = False,
) -> np.ndarray:
    """Noisy copies of poses T (n, 4, 4) (eq. 67-68).

    Uniform (default, the authors' code): R_noisy = R Rot(a, rot_amp * u), a =
    normalize(1 - 2 rand(3)), u ~ U(0, 1); t_noisy = t + (trans_amp * u') b with b drawn
    the same way. Draw order per call: rotation axes (n, 3), rotation fractions (n,),
    translation directions (n, 3), translation fractions (n,).

    ``gaussian=True``: zero-mean Gaussian with the same covariance, R Exp(w) with
    w ~ N(0, (rot_amp / 3)^2 I) and t + v with v ~ N(0, (trans_amp / 3)^2 I).
    """
    T = np.asarray(T, dtype=float)
    n = T.shape[0]
    if gaussian:
        w = rng.standard_normal((n, 3)) * (rot_amp / 3.0)
        v = rng.standard_normal((n, 3)) * (trans_amp / 3.0)
    else:
        w = _cube_normalized_dirs(rng, n) * (rot_amp * rng.random(n))[:, None]
        v = _cube_normalized_dirs(rng, n) * (trans_amp * rng.random(n))[:, None]
    out = T.copy()
    out[:, :3, :3] = T[:, :3, :3] @ exp_so3(w)
    out[:, :3, 3] = T[:, :3, 3] + v
    return out


def around_standard(rng: np.random.Generator, T_std: np.ndarray, n: int) -> np.ndarray:
    """main.m's orientation draw: R = R_std rotx(pi/4 - pi/2 u1) roty(pi/4 - pi/2 u2)
    rotz(pi - 2 pi u3), position held at the standard pose's."""
    u = rng.random((n, 3))
    R = T_std[:3, :3] @ rot_x(np.pi / 4 - np.pi / 2 * u[:, 0]) @ rot_y(
        np.pi / 4 - np.pi / 2 * u[:, 1]
    ) @ rot_z(np.pi - 2 * np.pi * u[:, 2])
    return make_pose(R, np.broadcast_to(T_std[:3, 3], (n, 3)))


def _finish(
    rng: np.random.Generator,
    A_true: np.ndarray,
    C_true: np.ndarray,
    truth: tuple[np.ndarray, np.ndarray, np.ndarray],
    level: NoiseLevel | None,
    gaussian: bool,
) -> SimData:
    X, Y, Z = (np.array(T, dtype=float) for T in truth)
    B_true = b_from(A_true, C_true, X, Y, Z)
    if level is None:
        A, B, C = A_true.copy(), B_true.copy(), C_true.copy()
    else:
        A = add_noise(rng, A_true, level.rot_a, level.trans_a, gaussian)
        B = add_noise(rng, B_true, level.rot_b, level.trans_b, gaussian)
        C = add_noise(rng, C_true, level.rot_c, level.trans_c, gaussian)
    return SimData(A, B, C, A_true, B_true, C_true, X, Y, Z)


def _check_m(m: int, where: str) -> int:
    if not isinstance(m, (int, np.integer)) or isinstance(m, bool) or m < 1:
        raise InputError(f"{where}: the number of samples m must be a positive integer, got {m!r}")
    return int(m)


def paper_samples(
    rng: np.random.Generator | int | None,
    m: int,
    level: LevelLike,
    truth: tuple[np.ndarray, np.ndarray, np.ndarray] = TRUTH_TABLE_I,
    gaussian: bool = False,
    q_a: np.ndarray = Q_A_STANDARD,
    q_c: np.ndarray = Q_C_STANDARD,
) -> SimData:
    """m simultaneous samples with the authors' protocol (Section III; their ``main.m``).

    The sensor robot's hand pose is A_i = [R_Astd Rx(pi/4 - pi/2 u1) Ry(pi/4 - pi/2 u2)
    Rz(pi - 2 pi u3), t_Astd] with T_Astd = fkine(p560, q_a) (translation held fixed), the
    marker robot's C_i the same way around fkine(p560, q_c); B_i = X^-1 A_i^-1 Y C_i Z.
    Noise of ``level`` (Table II) is then added to A, B and C by ``add_noise``: uniform as
    in the authors' code, or ``gaussian=True`` for Gaussian noise of the same covariance.

    Draw order (so a seed reproduces a data set): A's orientations (m, 3), C's (m, 3), then
    noise for A, B, C in that order.
    """
    rng = _rng(rng)
    m = _check_m(m, "paper_samples")
    lv = resolve_level(level)
    A_true = around_standard(rng, puma560_fk(q_a), m)
    C_true = around_standard(rng, puma560_fk(q_c), m)
    return _finish(rng, A_true, C_true, truth, lv, gaussian)


def paper_nonsimultaneous(
    rng: np.random.Generator | int | None,
    m: int,
    level: LevelLike,
    truth: tuple[np.ndarray, np.ndarray, np.ndarray] = TRUTH_TABLE_I,
    gaussian: bool = False,
    q_a: np.ndarray = Q_A_STANDARD,
    q_c: np.ndarray = Q_C_STANDARD,
    static_noise: str = "per_sample",
) -> tuple[SimData, SimData]:
    """The two data sets of the two-step / three-step baselines (Section III-B).

    Set 1: the marker robot is held still at its standard pose (C_i = fkine(p560, q_c) for
    every i) while the sensor robot moves as in ``paper_samples``; A and B vary, so
    A_i X B_i = Y C Z is constant and A_j^-1 A_i X = X B_j B_i^-1 (an AX = XB problem for X).
    Set 2: the sensor robot is held still at its standard pose while the marker robot
    moves; B and C vary (an AX = YB problem, and AX = XB for Z).
    Each set has m samples, so the baselines see 2m measurements against the simultaneous
    method's m, as in the paper.

    ``static_noise``: "per_sample" (default) adds independent noise of ``level`` to every
    reading of the still robot too, like every other measurement ("noise was introduced in
    all generated data"); "once" draws that robot's pose error once per set (a still robot
    repeats the same reading, so its error does not average out).
    """
    if static_noise not in ("per_sample", "once"):
        raise InputError(f"paper_nonsimultaneous: static_noise must be 'per_sample' or 'once', got {static_noise!r}")
    rng = _rng(rng)
    m = _check_m(m, "paper_nonsimultaneous")
    lv = resolve_level(level)
    TA, TC = puma560_fk(q_a), puma560_fk(q_c)
    A1 = around_standard(rng, TA, m)
    C1 = np.broadcast_to(TC, (m, 4, 4)).copy()
    set1 = _finish(rng, A1, C1, truth, lv, gaussian)
    A2 = np.broadcast_to(TA, (m, 4, 4)).copy()
    C2 = around_standard(rng, TC, m)
    set2 = _finish(rng, A2, C2, truth, lv, gaussian)
    if static_noise == "once" and lv is not None:
        set1.C[:] = add_noise(rng, C1[:1], lv.rot_c, lv.trans_c, gaussian)[0]
        set2.A[:] = add_noise(rng, A2[:1], lv.rot_a, lv.trans_a, gaussian)[0]
    return set1, set2


@dataclass(frozen=True)
class ViewLimits:
    """The tracker's measuring volume: the marker position p in the tracker frame lies
    within a cone of full angle ``fov_deg`` about +z and ``min_range <= |p| <= max_range``
    [m]; with ``marker_fov_deg`` the marker's +z must also face the tracker within half
    that angle."""

    fov_deg: float = 90.0
    min_range: float = 0.2
    max_range: float = 3.0
    marker_fov_deg: float | None = None


def in_view(B: np.ndarray, view: ViewLimits) -> np.ndarray:
    """(n,) bool: marker pose B = T_eye_marker (n, 4, 4) inside the tracker's view.

    The acceptance test of the rejection sampler below; ``streams`` also applies it to
    every tracker message while the robots move.
    """
    p = B[..., :3, 3]
    r = np.linalg.norm(p, axis=-1)
    cos_half = math.cos(math.radians(view.fov_deg) / 2.0)
    ok = (r >= view.min_range) & (r <= view.max_range) & (p[..., 2] >= cos_half * r)
    if view.marker_fov_deg is not None:
        # Marker +z in tracker coordinates is B's third column; it faces the tracker
        # when it points back along -p.
        cos_mark = math.cos(math.radians(view.marker_fov_deg) / 2.0)
        ok &= -np.einsum("...i,...i->...", B[..., :3, 2], p) >= cos_mark * r
    return ok


def _draw_in_view(
    rng: np.random.Generator,
    n: int,
    truth: Sequence[np.ndarray],
    view: ViewLimits,
    qlim: np.ndarray,
    max_draws: int,
    min_batch: int,
    where: str,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The rejection sampler: (q_sensor, q_marker, A, C) of n in-view pairs.

    Draw order per batch of max(min_batch, 8 n) candidates: sensor arm's joints (batch, 6),
    then the marker arm's. The poses are returned too so callers need not redo the FK.
    """
    X, Y, Z = (np.asarray(T, dtype=float) for T in truth)
    qlim = np.asarray(qlim, dtype=float)
    lo, span = qlim[:, 0], qlim[:, 1] - qlim[:, 0]
    keep: list[tuple[np.ndarray, ...]] = []
    found = drawn = 0
    batch = max(min_batch, 8 * n)
    while found < n:
        if drawn >= max_draws:
            raise InputError(
                f"{where}: only {found} of {n} joint configurations out of {drawn} random draws put "
                f"the marker inside the tracker's view (fov {view.fov_deg} deg, range {view.min_range}-"
                f"{view.max_range} m): widen the field of view or the range"
            )
        qa = lo + span * rng.random((batch, 6))
        qc = lo + span * rng.random((batch, 6))
        A, C = puma560_fk(qa), puma560_fk(qc)
        ok = in_view(b_from(A, C, X, Y, Z), view)
        keep.append((qa[ok], qc[ok], A[ok], C[ok]))
        found += int(ok.sum())
        drawn += batch
    qa, qc, A, C = (np.concatenate(parts)[:n] for parts in zip(*keep))
    return qa, qc, A, C


def sample_joint_pairs(
    rng: np.random.Generator,
    n: int,
    truth: Sequence[np.ndarray] = TRUTH_TABLE_I,
    view: ViewLimits = ViewLimits(),
    qlim: np.ndarray = PUMA560_QLIM,
    max_draws: int = 5_000_000,
) -> tuple[np.ndarray, np.ndarray]:
    """n joint configuration pairs (q_sensor, q_marker), each (n, 6) rad, uniform within
    ``qlim`` and kept only when the marker is in view (rejection sampling, vectorized).

    The streams simulator needs the joint angles to interpolate moves in joint space;
    ``puma_samples`` uses the same sampler for poses.
    """
    qa, qc, _, _ = _draw_in_view(rng, n, truth, view, qlim, max_draws, 512, "simulator")
    return qa, qc


def puma_samples(
    rng: np.random.Generator | int | None,
    m: int,
    level: LevelLike,
    truth: tuple[np.ndarray, np.ndarray, np.ndarray] = TRUTH_TABLE_I,
    gaussian: bool = False,
    fov_deg: float = 90.0,
    max_range: float = 3.0,
    min_range: float = 0.2,
    marker_fov_deg: float | None = None,
    qlim: np.ndarray = PUMA560_QLIM,
    max_draws: int = 2_000_000,
) -> SimData:
    """m simultaneous samples from random joint configurations (Section III-B text).

    Both arms draw joint angles uniformly within ``qlim``; the tracker sits on the sensor
    arm's hand (frame hand * X), the marker on the marker arm's flange (flange * Z). A pair
    is kept only when the marker is inside the tracker's view (``in_view``): its position in
    the tracker frame, p = t_B, lies within ``fov_deg`` (full cone angle) of the tracker's
    +z axis and ``min_range <= |p| <= max_range`` [m]. With ``marker_fov_deg`` the marker
    must also face the tracker: the angle between the marker's +z axis and the direction
    back to the tracker is at most marker_fov_deg / 2. Candidates are drawn in vectorized
    batches (the sampler of ``sample_joint_pairs``, batches of at least 256), then noise as
    in ``paper_samples``.
    """
    rng = _rng(rng)
    m = _check_m(m, "puma_samples")
    lv = resolve_level(level)
    X, Y, Z = (np.array(T, dtype=float) for T in truth)
    view = ViewLimits(fov_deg, min_range, max_range, marker_fov_deg)
    _, _, A_true, C_true = _draw_in_view(rng, m, (X, Y, Z), view, qlim, max_draws, 256, "puma_samples")
    return _finish(rng, A_true, C_true, (X, Y, Z), lv, gaussian)
