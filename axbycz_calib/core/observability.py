"""Can the data determine X, Y, Z? Section II-D (Lemmas 1-5) turned into checks.

Two layers:

* `check_motion` (before solving): the relative rotations of each measured pose stream
  (R_0^T R_i in the hand frame, Lemma 1; R_i R_0^T in the base frame, Lemmas 2 and 3 —
  the same axes, rotated by R_0) must not all be about one axis, and each robot must
  rotate at all. By (57)-(58)
  the same holds for the tracker's view B and for the marker robot C (Lemma 4).
* `observability` (at the solution): singular values of the stacked rotation Jacobian
  F~ (9m x 9, eq. 32-34) and translation matrix J~ (3m x 9, eq. 39, 43), from their
  normal matrices summed in closed form per 3x3 block (`rotation_normal`,
  `translation_normal`; `stacked_F` / `stacked_J` give the matrices themselves). A near-zero
  singular value means a direction of X, Y, Z the data do not see; `check_observability`
  names the unknown it moves and, for J~, tests Lemma 5 (the two robots' relative
  rotations coaxial seen from the sensor base).

Each failure raises `DegenerateDataError` whose `advice` is a sentence for the user.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from axbycz_calib.core.errors import DegenerateDataError
from axbycz_calib.core.lie import log_so3, log_so3_relative, skew
from axbycz_calib.core.types import FloatArray

__all__ = [
    "Observability",
    "check_motion",
    "rotation_fault",
    "rotation_spread",
    "observability",
    "check_observability",
    "stacked_F",
    "stacked_J",
    "AXIS_TOLERANCE",
    "STILL_TOLERANCE",
    "CONDITION_TOLERANCE",
]

#: Relative rotations count as "about one axis" when the second singular value of their
#: stacked rotation vectors is below this fraction of the first.
AXIS_TOLERANCE = 0.02
#: A stream whose largest relative rotation is below this (rad, 0.5 deg) did not rotate.
STILL_TOLERANCE = np.radians(0.5)
#: F~ or J~ with sigma_min / sigma_max below this is treated as rank-deficient.
CONDITION_TOLERANCE = 1e-3

# Per stream: who moves, the frames seen from, and which unknowns a still stream mixes
# (A constant: X and Y; C constant: Y and Z; B constant: X and Z).
_STREAMS = {
    "A": ("the sensor robot", "its hand", "its base", "the hand-eye X and the robot-robot Y",
          "rotate the sensor robot's hand by tens of degrees about different axes between samples"),
    "C": ("the marker robot", "its flange", "its base", "the robot-robot Y and the tool-flange Z",
          "rotate the marker robot's flange by tens of degrees about different axes between samples"),
    "B": ("the marker seen by the tracker", "the marker", "the tracker",
          "the hand-eye X and the tool-flange Z",
          "move the robots so that the marker's orientation seen by the tracker changes by "
          "tens of degrees about different axes"),
}


@dataclass(frozen=True)
class Observability:
    """Singular values (descending) and condition numbers of F~ and J~ at the solution."""

    rotation_singular_values: FloatArray
    translation_singular_values: FloatArray

    @property
    def rotation_condition(self) -> float:
        s = self.rotation_singular_values
        return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")

    @property
    def translation_condition(self) -> float:
        s = self.translation_singular_values
        return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")

    def as_dict(self) -> dict[str, Any]:
        return {
            "rotation_singular_values": [float(v) for v in self.rotation_singular_values],
            "translation_singular_values": [float(v) for v in self.translation_singular_values],
            "rotation_condition": self.rotation_condition,
            "translation_condition": self.translation_condition,
        }


def rotation_spread(R: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per stream of rotations R (s, m, 3, 3), m >= 2: the largest relative rotation (s,)
    rad, the spread sigma_2 / sigma_1 (s,) of the relative rotation vectors and their
    dominant axis (s, 3), unit, in the frame of the first rotation.

    The axes are those of R_0^T R_i (hand frame, Lemma 1); those of R_i R_0^T (base frame,
    Lemmas 2-4) are the same vectors rotated by R_0, so one test covers both. A spread
    below `AXIS_TOLERANCE` means the rotations are all about one axis.
    """
    rv = np.stack([log_so3_relative(T[0], T[1:]) for T in R])  # the streams, not the samples
    biggest: FloatArray = np.sqrt(np.einsum("smi,smi->sm", rv, rv).max(axis=1))
    ev, vec = np.linalg.eigh(np.swapaxes(rv, 1, 2) @ rv)
    ev = np.clip(ev, 0.0, None)
    spread: FloatArray = np.sqrt(ev[:, 1] / np.where(ev[:, 2] > 0, ev[:, 2], 1.0))
    axis: FloatArray = vec[:, :, 2]
    return biggest, spread, axis


def rotation_fault(R: FloatArray) -> tuple[int, bool, float] | None:
    """The first stream of R (s, m, 3, 3) whose rotations are degenerate, as (its index,
    still: True when it did not rotate, False when all about one axis, its largest change
    in rad), else None (also with fewer than 2 samples); stream by stream, "did not rotate"
    before "one axis"."""
    if R.shape[1] < 2:
        return None
    biggest, spread, _ = rotation_spread(R)
    for s in range(R.shape[0]):
        if biggest[s] < STILL_TOLERANCE or spread[s] < AXIS_TOLERANCE:
            return s, bool(biggest[s] < STILL_TOLERANCE), float(biggest[s])
    return None


def check_motion(A: FloatArray, B: FloatArray, C: FloatArray) -> None:
    """Raise DegenerateDataError when a stream's rotations cannot separate X, Y, Z."""
    fault = rotation_fault(np.stack([A[:, :3, :3], C[:, :3, :3], B[:, :3, :3]]))
    if fault is None:
        return
    s, still, biggest = fault
    name = "ACB"[s]
    who, body, base, mixed, remedy = _STREAMS[name]
    if still:
        advice = (f"{who} ({name}) did not rotate between samples (largest change "
                  f"{np.degrees(biggest):.2f} deg), so {mixed} cannot be separated: {remedy}")
        raise DegenerateDataError(f"degenerate data: {advice}", advice)
    advice = (f"{who}'s rotations between samples ({name}) are all about one axis "
              f"(fixed in {body}, and so in {base}): add samples rotated about another axis")
    raise DegenerateDataError(f"degenerate data (Lemmas 1-4 of Wu et al. 2016): {advice}", advice)


def stacked_F(  # noqa: N802 - the paper's F_i
    A: FloatArray, B: FloatArray, C: FloatArray, RX: FloatArray, RY: FloatArray, RZ: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per-sample F_i (m, 9, 9) of eq. (32) and c_i (m, 9) of eq. (31)."""
    RA, RB, RC = A[:, :3, :3], B[:, :3, :3], C[:, :3, :3]
    XB = RX @ RB
    YCZ = RY @ RC @ RZ
    YC = RY @ RC
    m = RA.shape[0]
    F = np.empty((m, 9, 9))
    for k in range(3):  # the three columns of eq. (27), not a loop over samples
        rows = slice(3 * k, 3 * k + 3)
        F[:, rows, 0:3] = -RA @ skew(XB[:, :, k])
        F[:, rows, 3:6] = skew(YCZ[:, :, k])
        F[:, rows, 6:9] = YC @ skew(RZ[:, k])
    D = -RA @ XB + YCZ
    c = np.swapaxes(D, 1, 2).reshape(m, 9)  # columns stacked, eq. (31)
    return F, c


def stacked_J(  # noqa: N802 - the paper's J_i
    A: FloatArray, B: FloatArray, C: FloatArray, RX: FloatArray, RY: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per-sample J_i (m, 3, 9) of eq. (39) and p_i (m, 3) of eq. (41).

    Eq. (41) as printed reads R_A R_X R_B; from eq. (3) it is R_A R_X t_B.
    """
    RA, RC = A[:, :3, :3], C[:, :3, :3]
    tA, tB, tC = A[:, :3, 3], B[:, :3, 3], C[:, :3, 3]
    m = RA.shape[0]
    J = np.empty((m, 3, 9))
    J[:, :, 0:3] = RA
    J[:, :, 3:6] = -np.eye(3)
    J[:, :, 6:9] = -RY @ RC
    p: FloatArray = -tA - np.einsum("mij,mj->mi", RA @ RX, tB) + np.einsum("ij,mj->mi", RY, tC)
    return J, p


def rotation_normal(
    A: FloatArray, B: FloatArray, C: FloatArray, RX: FloatArray, RY: FloatArray, RZ: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """F~^T F~ and F~^T c~ of eq. (33)-(36), in closed form per 3x3 block.

    With X_B = R_X R_B, Y_C = R_Y R_C, R_L = R_A X_B and E = R_L (Y_C R_Z)^T, summing the
    three column equations of eq. (27) with [p]^[q]^ = q p^T - (p.q) I and R [v]^ =
    [R v]^ R gives per sample: the diagonal blocks 2 I, the (X, Y) block
    R_A^T (E^T - tr(E) I), the (X, Z) block R_A^T (E^T - tr(E) I) Y_C, the (Y, Z) block
    2 Y_C, and with e = vee(E - E^T): F_i^T c_i = [-R_A^T e; e; Y_C^T e]. The same sums as
    `stacked_F` (to rounding), without its (m, 9, 9) array.
    """
    m = A.shape[0]
    RA = A[:, :3, :3]
    YC = RY @ C[:, :3, :3]
    RL = RA @ (RX @ B[:, :3, :3])
    YCZ = (YC.reshape(-1, 3) @ RZ).reshape(m, 3, 3)
    Ebar = YCZ @ np.swapaxes(RL, 1, 2)  # E^T, then E^T - tr(E) I
    e = np.stack([Ebar[:, 1, 2] - Ebar[:, 2, 1], Ebar[:, 2, 0] - Ebar[:, 0, 2], Ebar[:, 0, 1] - Ebar[:, 1, 0]], axis=1)
    tr = Ebar[:, 0, 0] + Ebar[:, 1, 1] + Ebar[:, 2, 2]
    for i in range(3):
        Ebar[:, i, i] -= tr
    FF = np.empty((9, 9))
    FF[0:3, 0:3] = FF[3:6, 3:6] = FF[6:9, 6:9] = 2.0 * m * np.eye(3)
    # sum R_A^T [Ebar, Ebar Y_C, e] in one product over the samples
    S = np.tensordot(RA, np.concatenate([Ebar, Ebar @ YC, e[:, :, None]], axis=2), axes=([0, 1], [0, 1]))
    FF[0:3, 3:6] = S[:, 0:3]
    FF[0:3, 6:9] = S[:, 3:6]
    FF[3:6, 6:9] = 2.0 * YC.sum(axis=0)
    FF[3:6, 0:3] = FF[0:3, 3:6].T
    FF[6:9, 0:3] = FF[0:3, 6:9].T
    FF[6:9, 3:6] = FF[3:6, 6:9].T
    Fc = np.concatenate([-S[:, 6], e.sum(axis=0), np.tensordot(YC, e, axes=([0, 1], [0, 1]))])
    return FF, Fc


def translation_normal(
    A: FloatArray, B: FloatArray, C: FloatArray, RX: FloatArray, RY: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """J~^T J~ and J~^T p~ of eq. (42)-(45), in closed form per 3x3 block: with
    J_i = [R_A, -I, -R_Y R_C] (eq. 39), J~^T J~ = [[m I, -S_A^T, -S_AYC], [., m I,
    R_Y S_C], [., ., m I]] with S_A = sum R_A, S_C = sum R_C, S_AYC = sum R_A^T R_Y R_C;
    the same sums as `stacked_J` (to rounding)."""
    m = A.shape[0]
    RA, RC = A[:, :3, :3], C[:, :3, :3]
    tA, tB, tC = A[:, :3, 3], B[:, :3, 3], C[:, :3, 3]
    p = -tA - np.einsum("mij,mj->mi", RA, tB @ RX.T) + tC @ RY.T  # eq. (41)
    pY = p @ RY
    S = np.tensordot(RA, np.concatenate([RY @ RC, p[:, :, None]], axis=2), axes=([0, 1], [0, 1]))
    S_AYC = S[:, :3]  # sum_i R_A^T R_Y R_C
    S_A = A.reshape(m, 16).sum(axis=0).reshape(4, 4)[:3, :3]
    YCs = RY @ C.reshape(m, 16).sum(axis=0).reshape(4, 4)[:3, :3]
    eye = m * np.eye(3)
    JJ = np.block([
        [eye, -S_A.T, -S_AYC],
        [-S_A, eye, YCs],
        [-S_AYC.T, YCs.T, eye],
    ])
    Jp = np.concatenate([
        S[:, 3], -p.sum(axis=0), -np.tensordot(RC, pY, axes=([0, 1], [0, 1])),
    ])
    return JJ, Jp


def _singular_values(N: FloatArray) -> FloatArray:
    """Singular values of a stacked matrix from its 9x9 normal matrix N = M^T M."""
    ev = np.linalg.eigvalsh(N)[::-1]
    sv: FloatArray = np.sqrt(np.clip(ev, 0.0, None))
    return sv


def observability(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray
) -> Observability:
    """Singular values of F~ and J~ at (X, Y, Z)."""
    FF, _ = rotation_normal(A, B, C, X[:3, :3], Y[:3, :3], Z[:3, :3])
    JJ, _ = translation_normal(A, B, C, X[:3, :3], Y[:3, :3])
    return Observability(_singular_values(FF), _singular_values(JJ))


_UNKNOWNS = ("X (hand-eye)", "Y (robot-robot)", "Z (tool-flange)")


def _weakest_unknown(N: FloatArray) -> str:
    _, vecs = np.linalg.eigh(N)
    v = vecs[:, 0].reshape(3, 3)
    return _UNKNOWNS[int(np.argmax(np.linalg.norm(v, axis=1)))]


def check_observability(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, obs: Observability
) -> None:
    """Raise DegenerateDataError when F~ or J~ is numerically rank-deficient."""
    RX, RY, RZ = X[:3, :3], Y[:3, :3], Z[:3, :3]
    s = obs.rotation_singular_values
    t = obs.translation_singular_values
    if s[-1] >= CONDITION_TOLERANCE * s[0] and t[-1] >= CONDITION_TOLERANCE * t[0]:
        return
    FF, _ = rotation_normal(A, B, C, RX, RY, RZ)
    JJ, _ = translation_normal(A, B, C, RX, RY)
    if s[-1] < CONDITION_TOLERANCE * s[0]:
        who = _weakest_unknown(FF)
        advice = (
            f"the rotations in the data do not determine the rotation of {who}: "
            "move both robots to orientations differing by tens of degrees about "
            "different axes"
        )
        raise DegenerateDataError(
            f"degenerate data: rotation part rank-deficient (condition {obs.rotation_condition:.3g}): "
            f"{advice}",
            advice,
        )
    if t[-1] < CONDITION_TOLERANCE * t[0]:
        who = _weakest_unknown(JJ)
        RA, RC = A[:, :3, :3], C[:, :3, :3]
        a = log_so3(RA[1:] @ np.swapaxes(RA[:1], 1, 2))
        c = log_so3(RY @ RC[1:] @ np.swapaxes(RC[:1], 1, 2) @ RY.T)
        cosang = np.abs(np.einsum("mi,mi->m", a, c)) / (
            np.linalg.norm(a, axis=1) * np.linalg.norm(c, axis=1) + 1e-300
        )
        if np.all(cosang > 0.999):
            advice = (
                "seen from the sensor robot's base, the sensor and marker robots rotated "
                "about the same axes between samples (Lemma 5): rotate the robots about "
                "different axes from each other"
            )
        else:
            advice = (
                f"the motions in the data do not determine the translation of {who}: "
                "rotate both robots about different axes between samples"
            )
        raise DegenerateDataError(
            f"degenerate data: translation part rank-deficient (condition "
            f"{obs.translation_condition:.3g}): {advice}",
            advice,
        )
