"""AXB = YCZ solver front end: `calibrate` and the `CalibrationResult` it returns.

Owns the public entry point: option checks, the optional RANSAC outlier rejection
(`ransac`), the solve on the inliers (`fit.checked_fit`), the residuals of every sample,
and the warnings a user should read (refinement not converged, a given initial value
stuck in a local minimum, residuals that disagree with the noise model).

Methods
-------
``method="paper"`` — Wu et al. 2016, Section II-C, step by step: closed-form rotations
from quaternions (eq. 4-18, Appendix A sign enumeration; see `closed_form`), iterative
rotation refinement F~ dr = c~ (eq. 25-37, stop at |dr| < 1e-10 or 100 iterations, as the
authors' code), then translations by linear least squares (eq. 38-45); see `refine`. One
deliberate fix: q_Y, q_Z are recovered from q_YZ by a rank-1 SVD (see `closed_form`).

``method="joint"`` (default) — beyond the paper: X, Y, Z refined together on SE(3) by
Levenberg-Marquardt with an analytic Jacobian, each sample's 6-vector residual
r_i = [log(R_L R_R^T); t_L - t_R] (L = A_i X B_i, R = Y C_i Z, eq. 2-3) weighted by the
inverse of its own 6x6 covariance propagated from the noise of A, B and C (rotation-
translation cross terms included), re-evaluated at each accepted step: a first-order
maximum-likelihood (Gauss-Helmert) estimate (see `refine`; the noise and covariance model
is `residuals`). Its covariance is returned; with ``noise=None`` the default `NoiseModel`
sets relative weights and the covariance is scaled by the a-posteriori variance factor of
the residuals.

Initial values (``init``) and the minimum sample counts of Section II-D: see `fit`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from axbycz_calib.core import observability as obs_mod
from axbycz_calib.core.errors import CalibrationError, DegenerateDataError, InputError
from axbycz_calib.core.fit import METHODS, Init, check_samples, checked_fit, fit, initial_rotations
from axbycz_calib.core.lie import make_pose
from axbycz_calib.core.ransac import ransac
from axbycz_calib.core.residuals import CHI2_6_MEDIAN, DEFAULT_NOISE, NoiseModel, chi2_6_quantile, residuals
from axbycz_calib.core.result_stats import ResidualStats
from axbycz_calib.core.types import BoolArray, FloatArray, IntArray

if TYPE_CHECKING:
    from axbycz_calib.core.time_offset import TimeOffset

__all__ = ["CalibrationResult", "calibrate", "require_converged"]

_CHI2_6_Q999 = chi2_6_quantile(0.999)
#: `_check_given_init`'s screen, from _SCREEN_FROM samples on: there the refined solution's
#: rotation residual RMS is at least 0.90 of the hybrid closed-form start's (measured, 40
#: high-noise paper trials each at m = 30, 40, 100; 0.999 at m = 1000), so a start whose
#: RMS is at least _SCREEN of the given result's cannot end twice better. (With fewer
#: samples the closed form uses 10 of them and refining can lower its RMS 30-fold.)
_SCREEN = 0.75
_SCREEN_FROM = 30


@dataclass
class CalibrationResult(ResidualStats):
    """What `calibrate` returns. Residuals are of E_i = (A_i X B_i)(Y C_i Z)^-1 (eq. 71-73);
    n_samples, n_inliers, rms_* and median_* from `ResidualStats`."""

    X: FloatArray
    Y: FloatArray
    Z: FloatArray
    method: str
    init: str
    iterations: int
    converged: bool
    rotation_residuals: FloatArray
    translation_residuals: FloatArray
    inliers: BoolArray
    observability: obs_mod.Observability
    covariance: FloatArray | None = None
    warnings: list[str] = field(default_factory=list)
    #: the tracker's time offset (`time_offset.calibrate_with_offset`), and when it
    #: was estimated the 19x19 covariance of [phi_X, rho_X, ..., rho_Z, delta].
    time_offset: TimeOffset | None = None
    joint_covariance: FloatArray | None = None
    #: the noise model the covariance stands for: the given one, or (noise=None, joint) the
    #: default one scaled by the a-posteriori variance factor; None for the paper method.
    noise: NoiseModel | None = None

    @property
    def sigma(self) -> dict[str, tuple[float, float]] | None:
        """1-sigma per unknown: (rotation rad, translation m), each the RMS of the error
        vector's norm (sqrt of the trace of its 3x3 covariance block); None if unknown."""
        if self.covariance is None:
            return None
        d = np.diag(self.covariance)
        return {
            k: (float(np.sqrt(d[6 * j : 6 * j + 3].sum())), float(np.sqrt(d[6 * j + 3 : 6 * j + 6].sum())))
            for j, k in enumerate("XYZ")
        }


def _check_consistency(d2: FloatArray, index: IntArray, noise_given: bool, robust: bool) -> list[str]:
    """Say so when the residuals disagree with the noise model: samples that are outliers
    at the 99.9 % level of chi-square(6) (suggest RANSAC), and, when the noise was given,
    residuals far larger than it predicts (sigmas too small, or data not as described).
    ``d2``: r_i^T S_i^-1 r_i of the fitted samples, ``index``: their sample indices."""
    m = d2.size
    if m <= 6:
        return []
    out = []
    if noise_given:
        factor = float(np.mean(d2) / 6.0)
        if factor > 4.0:
            out.append(
                f"residuals are {np.sqrt(factor):.2g}x the given noise model (mean chi-square "
                f"{np.mean(d2):.3g} for 6 expected): the noise sigmas are too small, or the "
                "data hold outliers or a wrong pose direction"
            )
        scale = max(factor, 1.0)
    else:
        scale = float(np.median(d2) / CHI2_6_MEDIAN)  # the data's own noise level
    bad = index[d2 > scale * _CHI2_6_Q999]
    if not robust and bad.size > max(1, m // 100):
        shown = ", ".join(str(int(i)) for i in bad[:8]) + (", ..." if bad.size > 8 else "")
        out.append(
            f"{bad.size} of {m} samples are outliers at the 99.9 % level (indices {shown}): "
            "consider robust='ransac'"
        )
    return out


def _check_given_init(
    A: FloatArray, B: FloatArray, C: FloatArray, method: str, noise: NoiseModel | None, rot: FloatArray
) -> list[str]:
    """A user's initial value may lead to a local minimum (the paper's Fig. 9: about half
    of random starts do): compare with the closed-form start and say so if it fits better.

    From 30 samples on, screened first by the hybrid closed-form rotations alone (no
    refinement): when they do not fit the rotations markedly better (RMS residual above
    `_SCREEN` of the given result's), the refined closed-form solution cannot fit twice
    better and the check ends there. That is the case of a good start (a running
    estimate), which then costs no second solve."""
    given_rms = float(np.sqrt(np.mean(rot**2)))
    try:
        with np.errstate(divide="raise", invalid="raise", over="raise"):
            if A.shape[0] >= _SCREEN_FROM:
                (RX, RY, RZ), _ = initial_rotations(A, B, C, method, "hybrid")
                zero = np.zeros(3)
                screen = residuals(A, B, C, make_pose(RX, zero), make_pose(RY, zero), make_pose(RZ, zero))[0]
                if float(np.sqrt(np.mean(screen**2))) >= _SCREEN * given_rms:
                    return []
            X, Y, Z = fit(A, B, C, method, "auto", noise)[:3]
    except (CalibrationError, FloatingPointError, np.linalg.LinAlgError):
        return []
    alt = residuals(A, B, C, X, Y, Z)[0]
    alt_rms = float(np.sqrt(np.mean(alt**2)))
    if alt_rms < 0.5 * given_rms:
        return [
            f"the given initial value led to a local minimum: the closed-form start fits "
            f"{given_rms / max(alt_rms, 1e-300):.3g}x better (rotation residual RMS "
            f"{np.degrees(alt_rms):.3g} deg against {np.degrees(given_rms):.3g} deg); use init='auto'"
        ]
    return []


def require_converged(result: CalibrationResult) -> None:
    """A solve that did not converge is not a result: raise `DegenerateDataError` (with the
    advice on the motion) unless `result` converged. The data path's solve calls it, so
    nothing unconverged is written or published, live or offline."""
    if result.converged:
        return
    obs = result.observability
    advice = ("move both robots to orientations differing by tens of degrees about different axes, "
              "then solve again (the samples so far are kept)")
    cond = "" if obs is None else (f"; condition numbers rotation {obs.rotation_condition:.3g}, translation "
                                   f"{obs.translation_condition:.3g}")
    raise DegenerateDataError(
        f"degenerate data: the {result.method} refinement did not converge ({result.iterations} iterations{cond}): "
        "the samples do not determine X, Y, Z, and an unconverged answer is not a result", advice)


def calibrate(
    A: Sequence[ArrayLike] | FloatArray,
    B: Sequence[ArrayLike] | FloatArray,
    C: Sequence[ArrayLike] | FloatArray,
    *,
    method: str = "joint",
    init: Init = "auto",
    robust: str | None = None,
    noise: NoiseModel | None = None,
    seed: int | None = None,
    ransac_options: dict[str, Any] | None = None,
) -> CalibrationResult:
    """Solve A_i X B_i = Y C_i Z for X (hand-eye), Y (robot-robot), Z (tool-flange).

    A: (m, 4, 4) sensor robot base -> hand; B: (m, 4, 4) tracker -> marker; C: (m, 4, 4)
    marker robot base -> flange; metres. ``method``: "joint" (default) or "paper"; see the
    `fit` module for ``init``. ``robust="ransac"`` runs Section IV-B RANSAC
    (`axbycz_calib.core.ransac.ransac`, options in ``ransac_options``, deterministic for a
    given ``seed``) and fits the inliers. ``noise``: `NoiseModel` of A, B, C.

    Raises `InputError` for malformed poses, `NotEnoughSamplesError`,
    `DegenerateDataError` (its ``advice`` says what to change), `ConvergenceError`.
    """
    if method not in METHODS:
        raise InputError(f"method={method!r}: expected one of {', '.join(METHODS)}")
    if robust not in (None, "none", "ransac"):
        raise InputError(f"robust={robust!r}: expected None or 'ransac'")
    if noise is not None and not isinstance(noise, NoiseModel):
        raise InputError("noise must be a NoiseModel (per-axis sigmas in rad and m) or None")
    A, B, C = check_samples(A, B, C)
    m = A.shape[0]
    inliers = np.ones(m, dtype=bool)
    warnings: list[str] = []
    if robust == "ransac":
        opts = dict(ransac_options or {})
        # noise=None: RANSAC estimates the noise scale itself (robust median residual).
        outcome = ransac(A, B, C, noise=noise, seed=seed, **opts)
        inliers = np.asarray(outcome.inliers, dtype=bool)
        if inliers.sum() < max(3, min(m, 6)):
            raise CalibrationError(
                f"RANSAC kept only {int(inliers.sum())} of {m} samples: the data disagree with "
                "any single X, Y, Z (check the pose directions and time synchronization)"
            )
        if not inliers.all():
            warnings.append(f"RANSAC rejected {m - int(inliers.sum())} of {m} samples as outliers")
    Ai, Bi, Ci = A[inliers], B[inliers], C[inliers]
    f, obs = checked_fit(Ai, Bi, Ci, method, init, noise)
    rot, trans = residuals(A, B, C, f.X, f.Y, f.Z)
    if not f.converged:
        warnings.append(f"{method} refinement stopped after {f.iterations} iterations without meeting its tolerance")
    if f.init == "given" and Ai.shape[0] >= 5:
        warnings.extend(_check_given_init(Ai, Bi, Ci, method, noise, rot[inliers]))
    warnings.extend(_check_consistency(f.d2, np.nonzero(inliers)[0], noise is not None, robust == "ransac"))
    return CalibrationResult(
        X=f.X, Y=f.Y, Z=f.Z, method=method, init=f.init, iterations=f.iterations, converged=f.converged,
        rotation_residuals=rot, translation_residuals=trans, inliers=inliers,
        observability=obs, covariance=f.covariance, warnings=warnings,
        noise=_effective_noise(noise, f.d2) if f.covariance is not None else None,
    )


def _effective_noise(noise: NoiseModel | None, d2: FloatArray) -> NoiseModel:
    """The noise model behind the covariance: `noise` when given, else `DEFAULT_NOISE`
    scaled by the square root of the a-posteriori variance factor (as `fit.fit` scales the
    covariance)."""
    if noise is not None:
        return noise
    dof = 6 * d2.size - 18
    return DEFAULT_NOISE.scaled(float(d2.sum()) / dof if dof > 0 else 1.0)
