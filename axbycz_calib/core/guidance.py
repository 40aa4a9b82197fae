"""Guidance while collecting: what the samples so far determine, and which motion next.

Owns the math of the collection guidance on a growing sample set, given an estimate (X, Y, Z):

* the Fisher information H = sum_i J_i^T S_i^-1 J_i of the samples (the Gauss-Helmert
  information of `residuals.fisher_covariance`, kept as a sum so a candidate sample adds
  its own term) and the predicted 1-sigma of X, Y, Z from (scale * H)^-1, per unknown the
  RMS of the rotation and of the translation error (as `CalibrationResult.sigma`);
* the candidate next samples: each robot's flange turned by about 30, 90 or 180 deg about,
  or moved 0.1 to 0.5 m along, each of its own axes, or both flanges turned at once
  (`Motion`, `candidate_motions`); the B they would give is predicted by eq. (1) at the
  estimate (`residuals.b_from`);
* `rank_candidates`: the candidate that most lowers the largest predicted sigma relative
  to its target (the current sigma where there is no target), each candidate's sigma by a
  rank-6 update of the current inverse (`sigmas_with`);
* the same for a pool of poses the cell is known to reach (`pose_jacobians`), the pool
  poses samples were already taken at (`visited`), and before an estimate exists the pool
  pose whose rotations are farthest from every sample's (`farthest_rotation`);
* before an estimate exists, the rotation state of each robot (Lemmas 1-4 through
  `observability.rotation_spread`) and `rotation_motion`, the turn about the flange axis
  that spreads a robot's rotations the most.

Numpy only; the data layer (`data.guidance`) runs it after every capture.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from axbycz_calib.core.lie import exp_so3
from axbycz_calib.core.observability import AXIS_TOLERANCE, STILL_TOLERANCE, rotation_spread
from axbycz_calib.core.residuals import NoiseModel, b_from, jacobian, normal_equations, whitener
from axbycz_calib.core.types import BoolArray, FloatArray

__all__ = [
    "STEP_ROTATION",
    "ROBOT_NAMES",
    "UNKNOWN_NAMES",
    "Motion",
    "candidate_motions",
    "moved",
    "whitened_jacobians",
    "information",
    "candidate_jacobians",
    "pose_jacobians",
    "visited",
    "farthest_rotation",
    "predicted_sigmas",
    "sigmas_with",
    "rank_candidates",
    "score_candidates",
    "RotationState",
    "rotation_state",
    "rotation_motion",
]

#: The turn of the Lemma 1-4 hints (rad).
STEP_ROTATION = math.radians(30.0)
#: The turns of the candidates (rad): about 30 deg, and the larger turns that spread the
#: rotations over SO(3) (sum_i R_A,i -> 0 decorrelates X from Y, sum_i R_C,i Z from Y).
TURNS = (math.radians(30.0), math.radians(90.0), math.radians(180.0))
#: The moves of the candidates (m), both ways along each flange axis: the longer ones
#: spread the positions, which the translations of X and Y need (with 0.1 m moves only,
#: following the hints exactly took 0.87x the samples of random poses; with up to 0.5 m,
#: 0.57x: docs/BENCHMARK.md).
MOVES = (0.1, -0.1, 0.3, -0.3, 0.5, -0.5)
#: Operator words per moving stream.
ROBOT_NAMES = {"A": "the sensor robot", "C": "the marker robot"}
#: Operator words per unknown.
UNKNOWN_NAMES = ("X", "Y", "Z")
_AXES = "xyz"
#: A predicted sigma above this (rad or m) is reported as infinite: not determined.
_UNDETERMINED = 1e3


@dataclass(frozen=True)
class Motion:
    """One candidate motion of one robot's flange in its own frame: ``kind`` "rotate"
    (``amount`` rad about flange axis ``axis``) or "move" (``amount`` m along it);
    ``robot`` "A" (sensor robot) or "C" (marker robot). The new pose is T @ delta().
    ``also``: the other robot's motion at the same time (a motion of both robots), or None."""

    robot: str
    kind: str
    axis: int
    amount: float
    also: Motion | None = None

    def delta(self) -> FloatArray:
        """The 4x4 motion in the flange frame (right-multiplied)."""
        D = np.eye(4)
        e = np.zeros(3)
        e[self.axis] = 1.0
        if self.kind == "rotate":
            D[:3, :3] = exp_so3(self.amount * e)
        else:
            D[:3, 3] = self.amount * e
        return D

    def sentence(self) -> str:
        """What the operator does, e.g. "rotate the marker robot's flange about its own x
        axis by about 30 deg"."""
        who = f"{ROBOT_NAMES[self.robot]}'s flange"
        if self.kind == "rotate":
            text = f"rotate {who} about its own {_AXES[self.axis]} axis by about {math.degrees(self.amount):.0f} deg"
        else:
            sign = "+" if self.amount >= 0 else "-"
            text = f"move {who} by about {abs(self.amount) * 1000:.0f} mm along its own {sign}{_AXES[self.axis]} axis"
        return text if self.also is None else f"{text}, and {self.also.sentence()}"

    def parts(self) -> tuple[Motion, ...]:
        """The single-robot motions this one is made of."""
        return (self,) if self.also is None else (Motion(self.robot, self.kind, self.axis, self.amount), self.also)


@functools.lru_cache(maxsize=8)
def candidate_motions(turns: tuple[float, ...] = TURNS, moves: tuple[float, ...] = MOVES) -> tuple[Motion, ...]:
    """The candidates: each robot, each own axis, turned by each of `turns` rad and moved by
    each of `moves` m; and both robots turned at once, every pair of those turns (18 + 36
    + 81 with the defaults)."""
    out = []
    for robot in ("A", "C"):
        for amount in turns:
            for axis in range(3):
                out.append(Motion(robot, "rotate", axis, amount))
        for amount in moves:
            for axis in range(3):
                out.append(Motion(robot, "move", axis, amount))
    for a_amount in turns:
        for a_axis in range(3):
            for c_amount in turns:
                for c_axis in range(3):
                    out.append(Motion("A", "rotate", a_axis, a_amount, Motion("C", "rotate", c_axis, c_amount)))
    return tuple(out)


@functools.lru_cache(maxsize=8)
def _deltas(motions: tuple[Motion, ...]) -> tuple[FloatArray, FloatArray]:
    """The flange motions of each candidate for A and for C (k, 4, 4), identity for the
    robot that stays (computed once per candidate set)."""
    k = len(motions)
    DA = np.broadcast_to(np.eye(4), (k, 4, 4)).copy()
    DC = DA.copy()
    for j, motion in enumerate(motions):  # a loop over the candidates, once
        for mo in motion.parts():
            (DA if mo.robot == "A" else DC)[j] = mo.delta()
    return DA, DC


def moved(A_last: FloatArray, C_last: FloatArray, motions: tuple[Motion, ...]) -> tuple[FloatArray, FloatArray]:
    """(A, C) of each candidate (k, 4, 4): the moving robot's pose times the motion, the
    other robot where it is."""
    DA, DC = _deltas(motions)
    A: FloatArray = A_last @ DA
    C: FloatArray = C_last @ DC
    return A, C


def whitened_jacobians(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """Per-sample whitened Jacobian W_i J_i (m, 6, 18) at (X, Y, Z), W_i^T W_i = S_i^-1: its
    information J_i^T S_i^-1 J_i is a term of `residuals.fisher_covariance` (rotation rows
    at r_i = 0)."""
    Jw: FloatArray = whitener(A, B, C, X, Y, Z, noise).apply(jacobian(A, B, C, X, Y, Z))
    return Jw


def information(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """The Fisher information sum_i J_i^T S_i^-1 J_i (18, 18) of all samples at (X, Y, Z):
    the inverse of `residuals.fisher_covariance`, from the same block-wise pass."""
    H = normal_equations(A, B, C, X, Y, Z, noise, exact=False).H
    assert H is not None
    return H


def candidate_jacobians(
    A_last: FloatArray, C_last: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray,
    noise: NoiseModel, motions: tuple[Motion, ...],
) -> FloatArray:
    """The whitened Jacobian (k, 6, 18) of each candidate motion's sample."""
    return pose_jacobians(*moved(A_last, C_last, motions), X, Y, Z, noise)


def pose_jacobians(
    A: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """The whitened Jacobian (k, 6, 18) of a sample at poses A, C (k, 4, 4), its B predicted
    by eq. (1) at the estimate."""
    return whitened_jacobians(A, b_from(A, C, X, Y, Z), C, X, Y, Z, noise)


def _cosines(R: FloatArray, S: FloatArray) -> FloatArray:
    """Cosine of the rotation angle between every R (k, 3, 3) and every S (m, 3, 3), (k, m):
    (trace(R^T S) - 1) / 2, the trace as one matrix product."""
    out: FloatArray = (R.reshape(-1, 9) @ S.reshape(-1, 9).T - 1.0) / 2.0
    return out


def visited(
    A_pool: FloatArray, C_pool: FloatArray, A: FloatArray, C: FloatArray, rot_tol: float, trans_tol: float
) -> BoolArray:
    """(k,) bool: pool poses (A_pool, C_pool) (k, 4, 4) some sample (A, C) (m, 4, 4) was
    taken at, both robots within `rot_tol` rad and `trans_tol` m."""
    p, t = A_pool[:, :3, 3], A[:, :3, 3]
    # the sensor robot's positions over every pair (one matrix product), the rest over the near pairs
    d2 = np.sum(p * p, axis=1)[:, None] + np.sum(t * t, axis=1)[None, :] - 2.0 * (p @ t.T)
    i, j = np.nonzero(d2 <= trans_tol**2)
    cos = math.cos(rot_tol)
    near = np.linalg.norm(C_pool[i, :3, 3] - C[j, :3, 3], axis=-1) <= trans_tol
    for P, T in ((A_pool, A), (C_pool, C)):
        near &= (np.einsum("nab,nab->n", P[i, :3, :3], T[j, :3, :3]) - 1.0) / 2.0 >= cos
    out: BoolArray = np.zeros(A_pool.shape[0], dtype=bool)
    out[i[near]] = True
    return out


def farthest_rotation(A_pool: FloatArray, C_pool: FloatArray, A: FloatArray, C: FloatArray) -> FloatArray:
    """(k,) score of each pool pose before an estimate exists: the smallest rotation angle
    (rad) between it and any sample, over both robots; the largest spreads the rotations
    the most (Lemmas 1-4 ask for rotations about several axes)."""
    cos = np.maximum(_cosines(A_pool[:, :3, :3], A[:, :3, :3]), _cosines(C_pool[:, :3, :3], C[:, :3, :3]))
    out: FloatArray = np.arccos(np.clip(cos.max(axis=1), -1.0, 1.0))
    return out


def predicted_sigmas(H: FloatArray, scale: float = 1.0) -> FloatArray:
    """1-sigma of X, Y, Z from information H (..., 18, 18) and the variance factor
    `scale`: (..., 3, 2), rows X, Y, Z, columns rotation (rad) and translation (m), each the
    RMS of the error vector's norm (sqrt of the trace of its 3x3 covariance block). A
    direction H does not determine gives inf."""
    # Well-conditioned information (every estimate that passed the Lemma checks): the
    # inverse's diagonal, batched; anything else through the eigen-decomposition.
    try:
        with np.errstate(all="ignore"):
            d = np.diagonal(np.linalg.inv(H), axis1=-2, axis2=-1) * scale
    except np.linalg.LinAlgError:
        d = np.zeros(1)
    if np.all(np.isfinite(d)) and np.all(d > 0) and np.all(d < 1e-6 * _UNDETERMINED**2):
        fast: FloatArray = np.sqrt(d.reshape(*d.shape[:-1], 3, 2, 3).sum(axis=-1))
        return fast
    w, V = np.linalg.eigh(H)
    wmax = np.max(w, axis=-1, keepdims=True)
    inv_w = np.where(w > 1e-12 * wmax, 1.0 / np.where(w > 0, w, 1.0), 1e30)
    var = np.einsum("...ij,...j->...i", V * V, inv_w) * scale  # diag of V diag(1/w) V^T
    s = np.sqrt(var.reshape(*var.shape[:-1], 3, 2, 3).sum(axis=-1))
    out: FloatArray = np.where(s > _UNDETERMINED, np.inf, s)
    return out


def sigmas_with(H: FloatArray, J: FloatArray, scale: float = 1.0) -> FloatArray:
    """`predicted_sigmas` of H (18, 18) plus each candidate's information J_k^T J_k, J (k, 6,
    18) whitened: (k, 3, 2). Where H is well conditioned, from its inverse P by the
    rank-6 update (Woodbury) diag((H + J^T J)^-1) = diag(P) - diag(U^T (I + U J^T)^-1 U),
    U = J P: a 6x6 solve per candidate instead of an 18x18 inverse; else directly."""
    with np.errstate(all="ignore"):
        try:
            P = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            P = np.full_like(H, np.nan)
        d = np.diag(P) * scale
    if not (np.all(np.isfinite(d)) and np.all(d > 0) and np.all(d < 1e-6 * _UNDETERMINED**2)):
        return predicted_sigmas(H[None] + np.einsum("kai,kaj->kij", J, J), scale)
    U = J @ P
    V = np.linalg.solve(U @ np.swapaxes(J, 1, 2) + np.eye(J.shape[1]), U)
    var = np.maximum(np.diag(P)[None, :] - np.sum(U * V, axis=1), 0.0) * scale
    out: FloatArray = np.sqrt(var.reshape(-1, 3, 2, 3).sum(axis=-1))
    return out


def rank_candidates(
    H: FloatArray, J_candidates: FloatArray, scale: float, targets: tuple[float, float]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(score (k,), sigma now (3, 2), sigma with each candidate (k, 3, 2)), the candidates'
    whitened Jacobians `J_candidates` (k, 6, 18).

    The score of a candidate is its largest predicted sigma relative to the target of its
    kind (`targets` = (rad, m); 0 = no target: relative to the current sigma, 1 where that
    is not determined); the best candidate has the lowest score.
    """
    now = predicted_sigmas(H, scale)
    new = sigmas_with(H, J_candidates, scale)
    return score_candidates(now, new, targets), now, new


def score_candidates(now: FloatArray, new: FloatArray, targets: tuple[float, float]) -> FloatArray:
    """The score (k,) of `rank_candidates` from the sigma now (3, 2) and with each candidate
    (k, 3, 2); a NaN sigma (not estimated: a point tracker's Z rotation) takes no part."""
    tgt = np.array(targets, dtype=float)[None, :]
    ref = np.where(tgt > 0, tgt, np.where(np.isfinite(now), now, 1.0))
    ref = np.where(ref > 0, ref, 1e-300)
    ratio = new / ref
    ratio = np.where(np.isnan(ratio), -np.inf, ratio)
    score: FloatArray = ratio.reshape(ratio.shape[0], -1).max(axis=1)
    return score


@dataclass(frozen=True)
class RotationState:
    """One robot's rotations so far (Lemmas 1-4): ``rotated`` (largest relative rotation
    at least `STILL_TOLERANCE`), ``one_axis`` (all about one axis: spread below
    `AXIS_TOLERANCE`), the dominant ``axis`` (unit, in the first sample's flange frame)
    and the largest relative rotation ``biggest`` (rad)."""

    rotated: bool
    one_axis: bool
    axis: FloatArray
    biggest: float

    @property
    def degenerate(self) -> bool:
        return not self.rotated or self.one_axis


def rotation_state(R: FloatArray) -> RotationState:
    """`RotationState` of rotations R (m, 3, 3) of one stream."""
    if R.shape[0] < 2:
        return RotationState(False, True, np.array([1.0, 0.0, 0.0]), 0.0)
    biggest, spread, axis = rotation_spread(R[None])
    rotated = bool(biggest[0] >= STILL_TOLERANCE)
    return RotationState(rotated, bool(spread[0] < AXIS_TOLERANCE), axis[0], float(biggest[0]))


def rotation_motion(R: FloatArray, robot: str, rotation: float = STEP_ROTATION) -> Motion:
    """The turn of `robot`'s flange about one of its own axes (from the newest pose) that
    spreads the rotations R (m, 3, 3) the most: for rotations so far about one axis, an
    axis other than that one (Lemma 1); for none yet, the x axis."""
    best, best_spread = 0, -1.0
    for axis in range(3):
        mo = Motion(robot, "rotate", axis, rotation)
        Rn = np.concatenate([R, (R[-1] @ mo.delta()[:3, :3])[None]]) if R.shape[0] else mo.delta()[None, :3, :3]
        if Rn.shape[0] < 3:
            spread = 1.0 if Rn.shape[0] == 2 else 0.0  # one relative rotation: any axis will do
            spread -= 1e-3 * axis  # prefer x, then y, then z
        else:
            spread = float(rotation_spread(Rn[None])[1][0])
        if spread > best_spread + 1e-9:
            best, best_spread = axis, spread
    return Motion(robot, "rotate", best, rotation)
