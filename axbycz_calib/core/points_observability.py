"""Can point samples determine X, Y and z? The motions each unknown needs, as checks.

Owns the observability of A_i X [b_i; 1] = Y C_i [z; 1] (15 unknowns, 3 equations per
sample: at least `MIN_POINT_SAMPLES` = 5 generic samples). A perturbation
(phi_X, rho_X, phi_Y, rho_Y, dz) leaves every sample unchanged when, for all i,

    R_A (phi_X x R_X b + rho_X) = phi_Y x v + rho_Y + R_Y R_C dz,    v = R_Y (R_C z + t_C),

which gives the conditions (what the checks test, in this order):

* **X's translation needs the sensor robot to rotate about two or more axes.** rho_X
  enters as R_A rho_X only; if A does not rotate, any rho_X is matched by rho_Y = R_A rho_X
  (t_X cannot be told from t_Y: three directions lost). If A's rotations between samples
  are all about one axis n (fixed in the hand, hence R_A n constant in the base), rho_X
  along n is matched by rho_Y = R_A n: one direction lost.
* **z needs the marker robot to rotate about two or more axes**, for the same reason with
  R_Y R_C dz: no rotation of C loses all of z (against t_Y), one axis loses z along it.
* **Y's rotation needs the marker points to spread**: phi_Y x v is matched by rho_Y for
  phi_Y along a line all the points v_i lie on (v_i - c parallel to phi_Y); points spread
  over a small volume leave R_Y weakly determined (its error moves t_Y by the lever arm to
  the points), see `marker_spread`.
* **X's rotation needs the tracker's points to spread**: phi_X x R_X b is matched by
  rho_X = -phi_X x R_X b_0 when all b_i lie on one line b_0 + s d and phi_X || R_X d.

`check_point_motion` tests the robots' rotations before the solve (from A and C alone);
`check_point_information` tests the whole 15 x 15 information matrix at the solution and
names the unknown a weak direction moves. Each failure raises `DegenerateDataError` with
advice in user words naming the robot.
"""

from __future__ import annotations

import numpy as np

from axbycz_calib.core.errors import DegenerateDataError
from axbycz_calib.core.observability import rotation_fault
from axbycz_calib.core.types import FloatArray

__all__ = [
    "MIN_POINT_SAMPLES",
    "INFORMATION_TOLERANCE",
    "POINT_BLOCKS",
    "check_point_motion",
    "information_spectrum",
    "check_point_information",
    "marker_spread",
]

#: 15 unknowns, 3 independent equations per generic sample.
MIN_POINT_SAMPLES = 5
#: The normalized information matrix (unit diagonal) with a smallest eigenvalue below this
#: is treated as singular: a direction of the 15 unknowns the data do not see.
INFORMATION_TOLERANCE = 1e-7

#: The five 3-blocks of the 15 unknowns [phi_X, rho_X, phi_Y, rho_Y, z]: name and advice.
POINT_BLOCKS: tuple[tuple[str, str], ...] = (
    ("the rotation of X (hand-eye)",
     "move the robots so that the marker crosses the tracker's view in different directions (the "
     "points the tracker measured must not lie on one line)"),
    ("the translation of X (hand-eye)",
     "rotate the sensor robot's hand by tens of degrees about two or more different axes between samples"),
    ("the rotation of Y (robot-robot)",
     "move the marker robot's flange over a larger volume (the marker points must not lie on one line; "
     "+-0.3 m rather than a 0.1 m sphere)"),
    ("the translation of Y (robot-robot)",
     "rotate both robots by tens of degrees about different axes between samples"),
    ("the marker point z (in the marker robot's flange)",
     "rotate the marker robot's flange by tens of degrees about two or more different axes between samples"),
)

_ROBOTS = {
    "A": ("the sensor robot", "its hand", "the translation of the hand-eye X", "the robot-robot Y's",
          "rotate the sensor robot's hand by tens of degrees about two or more different axes between samples"),
    "C": ("the marker robot", "its flange", "the marker point z in its flange", "the robot-robot Y's translation",
          "rotate the marker robot's flange by tens of degrees about two or more different axes between samples"),
}


def check_point_motion(A: FloatArray, C: FloatArray) -> None:
    """Raise DegenerateDataError when a robot's rotations leave t_X (A) or z (C) undetermined."""
    fault = rotation_fault(np.stack([A[:, :3, :3], C[:, :3, :3]]))
    if fault is None:
        return
    s, still, biggest = fault
    name = "AC"[s]
    who, body, unknown, other, remedy = _ROBOTS[name]
    if still:
        advice = (f"{who} ({name}) did not rotate between samples (largest change {np.degrees(biggest):.2f} deg), "
                  f"so {unknown} cannot be told from {other} (a point tracker sees no orientation): {remedy}")
    else:
        advice = (f"{who}'s rotations between samples ({name}) are all about one axis (fixed in {body}), so "
                  f"{unknown} along that axis cannot be told from {other}: add samples rotated about another axis")
    raise DegenerateDataError(f"degenerate data: {advice}", advice)


def information_spectrum(H: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Eigenvalues (ascending) and eigenvectors of H normalized to a unit diagonal,
    D^-1/2 H D^-1/2: unit-free (rad and m mixed), 1 for unknowns seen independently, 0 for a
    combination the data do not see."""
    d = np.sqrt(np.clip(np.diag(H), 1e-300, None))
    N = H / d[:, None] / d[None, :]
    ev, vec = np.linalg.eigh(0.5 * (N + N.T))
    return ev, vec


def check_point_information(H: FloatArray) -> FloatArray:
    """The normalized information spectrum of H (15 x 15); raise DegenerateDataError naming
    the unknown its weakest direction moves most when it is singular."""
    ev, vec = information_spectrum(H)
    if ev[0] >= INFORMATION_TOLERANCE * max(ev[-1], 1e-300):
        return ev
    # the weak direction in physical units (rad, m: rotations weighed at a 1 m lever arm);
    # t_Y absorbs every other unknown's lost direction, so another block of at least half
    # its share is the one named
    d = np.sqrt(np.clip(np.diag(H), 1e-300, None))
    share = np.linalg.norm((vec[:, 0] / d).reshape(5, 3), axis=1)
    k = int(np.argmax(share))
    if k == 3:
        others = share.copy()
        others[3] = 0.0
        if others.max() >= 0.5 * share[3]:
            k = int(np.argmax(others))
    name, remedy = POINT_BLOCKS[k]
    advice = f"the samples do not determine {name}: {remedy}"
    raise DegenerateDataError(
        f"degenerate data: the point samples' information is singular (smallest normalized eigenvalue "
        f"{ev[0]:.3g}): {advice}", advice)


def marker_spread(C: FloatArray, z: FloatArray) -> float:
    """RMS distance (m) of the marker points C_i [z; 1] (marker robot's base) from their
    centroid: the lever arm that determines Y's rotation."""
    f = np.einsum("mij,j->mi", C[:, :3, :3], z) + C[:, :3, 3]
    f -= f.mean(axis=0)
    return float(np.sqrt(np.einsum("mi,mi->", f, f) / max(f.shape[0], 1)))
