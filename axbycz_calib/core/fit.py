"""One solve of AXB = YCZ on given samples: initial value, refinement, covariance.

Owns the choice of the initial rotations (``init``), the two methods (``"paper"``: the
paper's refinement, ``"joint"``: the covariance-weighted one, see `refine`), the scaling
of the joint covariance, the checks every solve of user data goes through
(`check_samples` before, `checked_fit` around), and `quick_fit`, the unchecked fast fit
of RANSAC's minimal samples and of the conventions check. `solver.calibrate` is the
front end on top (options, RANSAC, warnings, the result).

Initial values (``init``): ``"enumerate"`` (the paper's, on a well-spread subset of <= 10
samples), ``"kron"``, ``"hybrid"`` (see `closed_form`), ``"auto"``, or a tuple (X0, Y0, Z0)
of 3x3 rotations or 4x4 poses. ``"auto"``: ``method="paper"`` uses ``"enumerate"``;
``method="joint"`` uses ``"hybrid"`` from 30 samples on (faster, and more accurate there)
and ``"enumerate"`` below.

Minimum sample counts (Section II-D): 3 for refinement from a given initial value (9
rotation unknowns, 3 independent equations per sample); 5 for the quaternion
initializer (with m <= 4, W~^T W~ (20x20) has rank <= 16 and its null space holds
several candidates); 10 for the Kronecker initializer.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, TypeAlias, cast

import numpy as np
from numpy.typing import ArrayLike

from axbycz_calib.core import closed_form
from axbycz_calib.core import observability as obs_mod
from axbycz_calib.core.errors import ConvergenceError, InputError, NotEnoughSamplesError
from axbycz_calib.core.lie import project_to_so3
from axbycz_calib.core.refine import joint_refine, refine_rotations, solve_translations
from axbycz_calib.core.residuals import DEFAULT_NOISE, NoiseModel, mahalanobis
from axbycz_calib.core.types import FloatArray, IntArray, Poses, Rotations
from axbycz_calib.core.validate import check_poses

__all__ = ["METHODS", "INITS", "Init", "Fit", "initial_rotations", "fit", "quick_fit", "check_samples", "checked_fit"]

METHODS = ("joint", "paper")
INITS = ("auto", "enumerate", "kron", "hybrid")
#: ``init``: one of `INITS`, or (X0, Y0, Z0) as 3x3 rotations or 4x4 poses.
Init: TypeAlias = str | Sequence[ArrayLike]
_ENUMERATE_SAMPLES = 10  # the paper's "first ten sets of data" (Section III-B)
_HYBRID_FROM = 30
#: Above _PREFIT_SAMPLES samples the closed form and a first refinement run on an evenly
#: spaced subset of _PREFIT_SIZE. Measured at m = 2500-10 000 (48 data sets, medium and
#: high noise): from the subset's solution the full-data refinement always took one pass
#: with H and one without; subsets of 500-700 sometimes needed a third pass.
_PREFIT_SAMPLES = 2000
_PREFIT_SIZE = 1000


class Fit(NamedTuple):
    """One solve: the poses, the refinement's iterations and whether it met its tolerance,
    the 18x18 covariance of [phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z] (joint only, else
    None), the initializer used ("given" for a tuple) and d2, the per-sample chi-square
    statistic r_i^T S_i^-1 r_i."""

    X: FloatArray
    Y: FloatArray
    Z: FloatArray
    iterations: int
    converged: bool
    covariance: FloatArray | None
    init: str
    d2: FloatArray


def _as_initial(init: Sequence[ArrayLike]) -> Rotations:
    try:
        mats = [np.asarray(M, dtype=float) for M in init]
    except (TypeError, ValueError):
        raise InputError("init must be 'auto', 'enumerate', 'kron', 'hybrid' or (X0, Y0, Z0)") from None
    if len(mats) != 3:
        raise InputError(f"init tuple must hold three matrices (X0, Y0, Z0), got {len(mats)}")
    out = []
    for name, M in zip("XYZ", mats):
        if M.shape not in ((3, 3), (4, 4)) or not np.all(np.isfinite(M)):
            raise InputError(f"init {name}0 must be a finite 3x3 rotation or 4x4 pose, got shape {M.shape}")
        R = M[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
            raise InputError(f"init {name}0 rotation block is not a rotation")
        out.append(project_to_so3(R))
    return out[0], out[1], out[2]


def _prefit_subset(m: int) -> IntArray:
    """Evenly spaced indices of _PREFIT_SIZE of m samples (large-m start values)."""
    return np.linspace(0, m - 1, _PREFIT_SIZE).astype(int)


def initial_rotations(A: FloatArray, B: FloatArray, C: FloatArray, method: str, init: Init) -> tuple[Rotations, str]:
    """(R_X, R_Y, R_Z) to start from, and the initializer used ("given" for a tuple)."""
    m = A.shape[0]
    RA, RB, RC = A[:, :3, :3], B[:, :3, :3], C[:, :3, :3]
    if not isinstance(init, str):
        return _as_initial(init), "given"
    if init not in INITS:
        raise InputError(f"init={init!r}: expected one of {', '.join(INITS)} or (X0, Y0, Z0)")
    if init == "auto":
        init = "enumerate" if method == "paper" or m < _HYBRID_FROM else "hybrid"
    if init == "enumerate":
        if m < 5:
            raise NotEnoughSamplesError(
                f"{m} samples: the closed-form initial value needs at least 5 (Section II-D: "
                "with m <= 4, W~^T W~ has rank <= 16 and its null space holds several "
                "candidates); give init=(X0, Y0, Z0) to refine from 3 samples"
            )
        idx = closed_form.spread_subset(RA, RC, _ENUMERATE_SAMPLES)
        return closed_form.paper_initial(RA[idx], RB[idx], RC[idx]), init
    if m < 10:
        raise NotEnoughSamplesError(
            f"{m} samples: init={init!r} needs at least 10 (the Kronecker form's "
            "sum vec(R_C) vec(R_C)^T must have full rank 9); use init='enumerate'"
        )
    fn = closed_form.kronecker_initial if init == "kron" else closed_form.hybrid_initial
    if m > _PREFIT_SAMPLES:  # an initial value needs no more; refinement uses all samples
        sub = _prefit_subset(m)
        RA, RB, RC = RA[sub], RB[sub], RC[sub]
    return fn(RA, RB, RC), init


def fit(A: FloatArray, B: FloatArray, C: FloatArray, method: str, init: Init, noise: NoiseModel | None) -> Fit:
    """Solve on the given samples (validated, method and init as `solver.calibrate`); with
    ``noise=None`` `DEFAULT_NOISE` sets the weights and the covariance is scaled by the
    a-posteriori variance factor of the residuals."""
    (RX, RY, RZ), init_used = initial_rotations(A, B, C, method, init)
    if method == "paper":
        RX, RY, RZ, it, conv = refine_rotations(A, B, C, RX, RY, RZ)
        X, Y, Z = solve_translations(A, B, C, RX, RY, RZ)
        d2 = mahalanobis(A, B, C, X, Y, Z, noise if noise is not None else DEFAULT_NOISE)
        return Fit(X, Y, Z, it, conv, None, init_used, d2)
    model = noise if noise is not None else DEFAULT_NOISE
    m = A.shape[0]
    if m > _PREFIT_SAMPLES:
        # Large m: converge on an evenly spaced subset first, so the full-data passes start
        # about 1e-4 rad away and Gauss-Newton needs two of them (one with H, one with the
        # gradient only). The answer is the full-data fixed point whatever the start, so it
        # does not depend on the order.
        sub = _prefit_subset(m)
        X, Y, Z = solve_translations(A[sub], B[sub], C[sub], RX, RY, RZ)
        X, Y, Z = joint_refine(A[sub], B[sub], C[sub], X, Y, Z, model)[:3]
    else:
        X, Y, Z = solve_translations(A, B, C, RX, RY, RZ)
    # d2: r_i^T S_i^-1 r_i at the last point before the final (rounding-level) step
    X, Y, Z, it, conv, H, cost, d2 = joint_refine(A, B, C, X, Y, Z, model)
    cov: FloatArray | None
    try:
        cov = cast(FloatArray, np.linalg.inv(H))
    except np.linalg.LinAlgError:
        cov = None
    if cov is not None and noise is None:
        dof = 6 * A.shape[0] - 18
        cov = cov * (cost / dof) if dof > 0 else None
    return Fit(X, Y, Z, it, conv, cov, init_used, d2)


def quick_fit(A: FloatArray, B: FloatArray, C: FloatArray, iterations: int = 2) -> Poses:
    """Fast fit without input or degeneracy checks, for RANSAC's minimal samples and the
    conventions check: closed-form rotations (the paper's enumeration below 30 samples,
    the hybrid from 30 on), ``iterations`` steps of the rotation refinement (eq. 36-37),
    translations (eq. 45). Two steps give hypotheses as good as full convergence."""
    (RX, RY, RZ), _ = initial_rotations(A, B, C, "joint", "auto")
    RX, RY, RZ, _, _ = refine_rotations(A, B, C, RX, RY, RZ, tol=1e-9, max_iter=iterations)
    return solve_translations(A, B, C, RX, RY, RZ)


def check_samples(A: object, B: object, C: object) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The checks before a solve: valid pose arrays (`validate.check_poses`), at least 3
    samples, and motion enough to determine X, Y, Z (`observability.check_motion`)."""
    A, B, C = check_poses(A, B, C)
    m = A.shape[0]
    if m < 3:
        raise NotEnoughSamplesError(
            f"{m} samples: at least 3 are needed (Section II-D: 9 rotation unknowns, each "
            "sample gives 3 independent equations)"
        )
    obs_mod.check_motion(A, B, C)
    return A, B, C


def checked_fit(
    A: FloatArray, B: FloatArray, C: FloatArray, method: str, init: Init, noise: NoiseModel | None
) -> tuple[Fit, obs_mod.Observability]:
    """`fit` with floating-point errors raised as `ConvergenceError`, its answer checked
    finite, and its observability computed and checked (`DegenerateDataError`)."""
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        try:
            f = fit(A, B, C, method, init, noise)
        except (FloatingPointError, np.linalg.LinAlgError) as exc:
            raise ConvergenceError(f"the solve failed numerically ({exc}): the data are likely degenerate") from None
    if not all(np.all(np.isfinite(T)) for T in (f.X, f.Y, f.Z)):
        raise ConvergenceError("the solve produced non-finite values: the data are likely degenerate")
    obs = obs_mod.observability(A, B, C, f.X, f.Y, f.Z)
    obs_mod.check_observability(A, B, C, f.X, f.Y, f.Z, obs)
    return f, obs
