"""Calibration from a tracker that measures a point: A_i X [b_i; 1] = Y C_i [z; 1].

Owns `calibrate_points` and its result: the measurement model of a point tracker (laser
tracker with a retro-reflector, a single optical marker: a position b_i in the tracker
frame, no orientation), its noise propagation, the maximum-likelihood refinement on
SE(3) x SE(3) x R^3, the 15 x 15 covariance, the Cramér-Rao bound, and RANSAC on top.
Unknowns: X = T_hand_tracker (6), Y = T_sensorbase_markerbase (6) and z, the marker point
in the marker robot's flange frame (3); Z's rotation is not observable and not estimated.

Model and noise. r_i = A_i X [b_i; 1] - Y C_i [z; 1] (3-vector, m). With the robots' pose
noise as in `residuals` (R Exp(eps), t + eta, per-axis sigmas) and the tracker's point
noise b + n (per-axis `NoiseModel.point_b`, else `trans_b`):

    S_i = sA^2 (|a|^2 I - a a^T) + sC^2 (|c|^2 I - c c^T) + (tA^2 + sb^2 + tC^2) I,

a = R_A (R_X b + t_X) (hand -> marker) and c = R_Y R_C z (flange -> marker) the lever
arms in the sensor base frame. Perturbations (Exp(phi) R, t + rho) of X and Y and z + dz,
15-vector order [phi_X, rho_X, phi_Y, rho_Y, dz]; the Jacobian is

    d r_i = [-R_A [R_X b]^, R_A, [v]^, -I, -R_Y R_C],   v = R_Y (R_C z + t_C).

The refinement is Levenberg-Marquardt on sum r_i^T S_i^-1 r_i with S_i re-evaluated at each
accepted step (the first-order maximum-likelihood, Gauss-Helmert estimate, as the pose
solver's joint method); the covariance is (sum J_i^T S_i^-1 J_i)^-1, scaled by the
a-posteriori variance factor when ``noise=None``. The start is `points_closed_form`
(17 samples on) or a given ``init``; which motions determine what: `points_observability`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike

from axbycz_calib.core.chi2 import chi2_quantile
from axbycz_calib.core.errors import CalibrationError, ConvergenceError, InputError, NotEnoughSamplesError
from axbycz_calib.core.lie import exp_so3, make_pose, project_to_so3, skew
from axbycz_calib.core.lm import levenberg_marquardt
from axbycz_calib.core.points_closed_form import CLOSED_FORM_SAMPLES, point_closed_form
from axbycz_calib.core.points_observability import (
    MIN_POINT_SAMPLES,
    check_point_information,
    check_point_motion,
    marker_spread,
)
from axbycz_calib.core.residuals import DEFAULT_NOISE, NoiseModel
from axbycz_calib.core.result_stats import ResidualStats
from axbycz_calib.core.types import BoolArray, FloatArray, IntArray
from axbycz_calib.core.validate import check_pose_array

__all__ = [
    "PointCalibrationResult",
    "calibrate_points",
    "check_point_samples",
    "point_residual_vectors",
    "point_covariances",
    "point_jacobian",
    "point_normal_equations",
    "point_sample_information",
    "point_retract",
    "point_fisher_covariance",
    "point_refine",
    "point_sigma_b",
    "chi2_3_quantile",
    "WEAK_SPREAD",
]

#: Below this RMS spread (m) of the marker points in the marker robot's base, the result
#: warns that Y's rotation is weakly determined (the paper's configurations: 0.10 m).
WEAK_SPREAD = 0.15


def chi2_3_quantile(p: float) -> float:
    """Quantile of chi-square(3), the law of r_i^T S_i^-1 r_i for inliers."""
    return chi2_quantile(p, 3)


_CHI2_3_MEDIAN = chi2_3_quantile(0.5)
_CHI2_3_Q999 = chi2_3_quantile(0.999)


def point_sigma_b(noise: NoiseModel) -> float:
    """The tracker's per-axis point sigma (m): `NoiseModel.point_b`, else `trans_b`."""
    return noise.trans_b if noise.point_b is None else noise.point_b


@dataclass
class PointCalibrationResult(ResidualStats):
    """What `calibrate_points` returns. ``residuals``: |A_i X [b_i; 1] - Y C_i [z; 1]| (m)
    of every sample; ``d2``: r_i^T S_i^-1 r_i (chi-square(3) for inliers); ``covariance``:
    15 x 15 of [phi_X, rho_X, phi_Y, rho_Y, z] (left perturbation, rad and m) or None;
    ``information``: the eigenvalues of the normalized information matrix (observability);
    ``noise``: the noise model the covariance stands for (the given one, or with
    ``noise=None`` the default scaled by the a-posteriori variance factor's square root);
    n_samples, n_inliers, rms_translation and median_translation from `ResidualStats`."""

    X: FloatArray
    Y: FloatArray
    z: FloatArray
    iterations: int
    converged: bool
    residuals: FloatArray
    d2: FloatArray
    inliers: BoolArray
    information: FloatArray
    init: str
    covariance: FloatArray | None = None
    warnings: list[str] = field(default_factory=list)
    noise: NoiseModel | None = None

    @property
    def Z(self) -> FloatArray:  # noqa: N802 - the pose solver's name
        """flange -> marker with identity rotation: only its translation z is calibrated."""
        return make_pose(np.eye(3), self.z)

    @property
    def rms(self) -> float:
        return self.rms_translation

    @property
    def median(self) -> float:
        return self.median_translation

    @property
    def sigma(self) -> dict[str, tuple[float | None, float]] | None:
        """1-sigma (rotation rad, translation m) of X and Y, RMS of the error vector's norm,
        and of Z = [I, z]: (None, sigma of z), its rotation not calibrated."""
        if self.covariance is None:
            return None
        d = np.diag(self.covariance)
        out: dict[str, tuple[float | None, float]] = {
            k: (float(np.sqrt(d[6 * j : 6 * j + 3].sum())), float(np.sqrt(d[6 * j + 3 : 6 * j + 6].sum())))
            for j, k in enumerate("XY")}
        out["Z"] = (None, float(np.sqrt(d[12:15].sum())))
        return out

    # --- what the result record and the summaries read of a pose solve's result -------------
    method = "point"
    time_offset = None

    @property
    def translation_residuals(self) -> FloatArray:
        return self.residuals

    @property
    def rotation_residuals(self) -> FloatArray:
        """A point tracker has no rotation residual: zeros."""
        return np.zeros(self.residuals.shape)

    @property
    def rms_rotation(self) -> float:
        return 0.0

    @property
    def median_rotation(self) -> float:
        return 0.0

    @property
    def observability(self) -> dict[str, object]:
        """The normalized information spectrum (`points_observability.information_spectrum`)."""
        ev = self.information
        return {"normalized_information_eigenvalues": [float(v) for v in ev],
                "smallest_normalized_eigenvalue": float(ev[0])}

    @property
    def sigma_z(self) -> float | None:
        """1-sigma (m) of z, RMS of the error vector's norm."""
        return None if self.covariance is None else float(np.sqrt(np.trace(self.covariance[12:15, 12:15])))


# ----------------------------------------------------------------------------- model

class _Parts(NamedTuple):
    """Per-sample pieces: R_A, R_X b, the lever arms a and c, v = R_Y (R_C z + t_C),
    R_Y R_C and the residual r (m, 3)."""

    RA: FloatArray
    Xb: FloatArray
    a: FloatArray
    c: FloatArray
    v: FloatArray
    YC: FloatArray
    r: FloatArray


def _parts(A: FloatArray, b: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, z: FloatArray) -> _Parts:
    RA, RY = A[:, :3, :3], Y[:3, :3]
    Xb = b @ X[:3, :3].T
    a = np.einsum("mij,mj->mi", RA, Xb + X[:3, 3])
    YC = RY @ C[:, :3, :3]
    c = np.einsum("mij,j->mi", YC, z)
    v = c + C[:, :3, 3] @ RY.T
    r = (a + A[:, :3, 3]) - (v + Y[:3, 3])
    return _Parts(RA, Xb, a, c, v, YC, r)


def point_residual_vectors(
    A: FloatArray, b: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, z: FloatArray
) -> FloatArray:
    """r_i = A_i X [b_i; 1] - Y C_i [z; 1], (m, 3) m."""
    return _parts(A, b, C, X, Y, z).r


def _covariances(p: _Parts, noise: NoiseModel) -> FloatArray:
    sa, sc = noise.rot_a**2, noise.rot_c**2
    st = noise.trans_a**2 + point_sigma_b(noise) ** 2 + noise.trans_c**2
    eye = np.eye(3)
    aa = np.einsum("mi,mi->m", p.a, p.a)[:, None, None] * eye - p.a[:, :, None] * p.a[:, None, :]
    cc = np.einsum("mi,mi->m", p.c, p.c)[:, None, None] * eye - p.c[:, :, None] * p.c[:, None, :]
    S: FloatArray = sa * aa + sc * cc + st * eye
    return S


def point_covariances(
    A: FloatArray, b: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """First-order covariance S_i (m, 3, 3) of r_i from the noise of A_i, b_i, C_i."""
    return _covariances(_parts(A, b, C, X, Y, z), noise)


def _jacobian(p: _Parts) -> FloatArray:
    m = p.r.shape[0]
    J = np.empty((m, 3, 15))
    J[:, :, 0:3] = -(p.RA @ skew(p.Xb))
    J[:, :, 3:6] = p.RA
    J[:, :, 6:9] = skew(p.v)
    J[:, :, 9:12] = -np.eye(3)
    J[:, :, 12:15] = -p.YC
    return J


def point_jacobian(
    A: FloatArray, b: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, z: FloatArray
) -> FloatArray:
    """d r_i / d [phi_X, rho_X, phi_Y, rho_Y, dz], (m, 3, 15) (exact)."""
    return _jacobian(_parts(A, b, C, X, Y, z))


class PointNormal(NamedTuple):
    """H = sum J_i^T S_i^-1 J_i (15 x 15), g = sum J_i^T S_i^-1 r_i, d2_i = r_i^T S_i^-1 r_i,
    the residuals r (m, 3) and the weights W_i = S_i^-1 (m, 3, 3)."""

    H: FloatArray
    g: FloatArray
    d2: FloatArray
    r: FloatArray
    W: FloatArray


def point_normal_equations(
    A: FloatArray, b: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, z: FloatArray, noise: NoiseModel
) -> PointNormal:
    """The weighted normal equations at (X, Y, z), one pass over the samples."""
    p = _parts(A, b, C, X, Y, z)
    W = cast(FloatArray, np.linalg.inv(_covariances(p, noise)))
    J = _jacobian(p)
    WJ = W @ J
    Wr = np.einsum("mij,mj->mi", W, p.r)
    H = np.einsum("mki,mkj->ij", J, WJ)
    g = np.einsum("mki,mk->i", J, Wr)
    d2 = np.einsum("mi,mi->m", p.r, Wr)
    return PointNormal(0.5 * (H + H.T), g, d2, p.r, W)


def point_sample_information(
    A: FloatArray, b: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """Per sample, [G_i | y_i]^T [G_i | y_i] = [J_i | r_i]^T S_i^-1 [J_i | r_i] (m, 16, 16)
    with G_i = L_i^-1 J_i, y_i = L_i^-1 r_i (S_i = L_i L_i^T): H_i = [:15, :15],
    g_i = [:15, 15], d2_i = [15, 15]; `point_normal_equations`' terms before the sum."""
    p = _parts(A, b, C, X, Y, z)
    K = np.concatenate([_jacobian(p), p.r[:, :, None]], axis=2)  # (m, 3, 16)
    WK = np.linalg.solve(_covariances(p, noise), K)
    out: FloatArray = np.einsum("mki,mkj->mij", K, WK)
    return 0.5 * (out + np.swapaxes(out, 1, 2))


def point_fisher_covariance(
    A: FloatArray, b: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """Cramér-Rao bound (15 x 15) for X, Y, z with Gaussian noise on A, b, C, at the true
    values: (sum J_i^T S_i^-1 J_i)^-1 (the true A_i, C_i eliminated as nuisance)."""
    return cast(FloatArray, np.linalg.inv(point_normal_equations(A, b, C, X, Y, z, noise).H))


def _retract(X: FloatArray, Y: FloatArray, z: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(Exp(phi) R, t + rho) for X and Y, z + dz, with d = [phi_X, rho_X, phi_Y, rho_Y, dz]."""
    Xn = make_pose(exp_so3(d[0:3]) @ X[:3, :3], X[:3, 3] + d[3:6])
    Yn = make_pose(exp_so3(d[6:9]) @ Y[:3, :3], Y[:3, 3] + d[9:12])
    return Xn, Yn, z + d[12:15]


def point_retract(
    X: FloatArray, Y: FloatArray, z: FloatArray, d: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """X, Y, z moved by the 15-vector step d = [phi_X, rho_X, phi_Y, rho_Y, dz] (the
    refinement's perturbation)."""
    return _retract(X, Y, z, d)


class PointRefinement(NamedTuple):
    """What `point_refine` returns: the estimate, iterations, whether the step fell below the
    tolerance, and the normal equations at the estimate."""

    X: FloatArray
    Y: FloatArray
    z: FloatArray
    iterations: int
    converged: bool
    normal: PointNormal


def point_refine(
    A: FloatArray, b: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, z: FloatArray, noise: NoiseModel,
    max_iter: int = 100, tol: float = 1e-10,
) -> PointRefinement:
    """Levenberg-Marquardt on sum r_i^T S_i^-1 r_i (module docstring): a step is judged with
    the weights of the point it starts from, the weights re-evaluated at the accepted point;
    converged when an undamped step is below ``tol`` (rad or m) (`lm.levenberg_marquardt`)."""
    def equations(x: tuple[FloatArray, FloatArray, FloatArray]) -> PointNormal:
        return point_normal_equations(A, b, C, *x, noise)

    def judged(ne: PointNormal, new: PointNormal) -> float:
        return float(np.einsum("mi,mij,mj->", new.r, ne.W, new.r))

    fit = levenberg_marquardt((X, Y, z), equations, lambda ne: float(ne.d2.sum()), judged,
                              lambda x, d: _retract(*x, d), "the point refinement", max_iter, tol=tol)
    (X, Y, z), it, converged, ne = fit.point, fit.iterations, fit.converged, fit.equations
    return PointRefinement(X, Y, z, it, converged, ne)


# ----------------------------------------------------------------------------- checks

def check_point_samples(A: object, b: object, C: object) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A and C as (m, 4, 4) rigid transforms, b as finite (m, 3) points; one-line InputError."""
    A = check_pose_array(A, "A")
    m = A.shape[0]
    C = check_pose_array(C, "C", m)
    try:
        bb = np.asarray(b, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"b is not a numeric array of points ({exc})") from None
    if bb.ndim != 2 or bb.shape[1] != 3:
        raise InputError(f"b has shape {bb.shape}, expected (m, 3): the marker point in the tracker frame, m")
    if bb.shape[0] != m:
        raise InputError(f"b has {bb.shape[0]} samples but A has {m}: A, b, C must pair up")
    bad = ~np.isfinite(bb).all(axis=1)
    if bad.any():
        raise InputError(f"b[{int(np.argmax(bad))}] contains NaN or inf")
    return A, bb, C


def _as_init(init: Sequence[ArrayLike]) -> tuple[FloatArray, FloatArray, FloatArray]:
    try:
        X0, Y0, z0 = (np.asarray(v, dtype=float) for v in init)
    except (TypeError, ValueError):
        raise InputError("init must be (X0, Y0, z0): two 4x4 poses and a 3-vector") from None
    if X0.shape != (4, 4) or Y0.shape != (4, 4) or z0.shape != (3,):
        raise InputError(f"init must be (X0 (4, 4), Y0 (4, 4), z0 (3,)), got {X0.shape}, {Y0.shape}, {z0.shape}")
    if not all(np.isfinite(v).all() for v in (X0, Y0, z0)):
        raise InputError("init contains NaN or inf")
    X0 = make_pose(project_to_so3(X0[:3, :3]), X0[:3, 3])
    Y0 = make_pose(project_to_so3(Y0[:3, :3]), Y0[:3, 3])
    return X0, Y0, z0


def _fit(
    A: FloatArray, b: FloatArray, C: FloatArray, noise: NoiseModel | None,
    init: tuple[FloatArray, FloatArray, FloatArray] | None,
) -> tuple[PointRefinement, FloatArray, FloatArray | None]:
    """Start and refinement, the normalized information spectrum at the answer (checked)
    and the covariance; floating-point errors raised as ConvergenceError."""
    model = noise if noise is not None else DEFAULT_NOISE
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        try:
            X, Y, z = init if init is not None else point_closed_form(A, b, C)
            f = point_refine(A, b, C, X, Y, z, model)
        except (FloatingPointError, np.linalg.LinAlgError) as exc:
            raise ConvergenceError(f"the point solve failed numerically ({exc}): the data are likely degenerate") \
                from None
    if not all(np.isfinite(T).all() for T in (f.X, f.Y, f.z)):
        raise ConvergenceError("the point solve produced non-finite values: the data are likely degenerate")
    info = check_point_information(f.normal.H)
    cov: FloatArray | None = cast(FloatArray, np.linalg.inv(f.normal.H))
    if noise is None and cov is not None:
        dof = 3 * A.shape[0] - 15
        cov = cov * (float(f.normal.d2.sum()) / dof) if dof > 0 else None
    return f, info, cov


# ----------------------------------------------------------------------------- RANSAC

def _ransac(
    A: FloatArray, b: FloatArray, C: FloatArray, noise: NoiseModel | None, seed: int | None,
    max_iterations: int = 2000, confidence: float = 0.99,
) -> BoolArray:
    """Consensus of minimal samples of `CLOSED_FORM_SAMPLES`, each solved by the closed form
    and three refinement steps. Known noise: the most samples with r_i^T S_i^-1 r_i below
    chi-square(3)'s 99.9 % quantile; noise=None: least median of squares (the smallest
    median d2, valid below 50 % outliers) fixes the scale (Rousseeuw's small-sample factor).
    The consensus is then refitted once and every sample classified again."""
    m = A.shape[0]
    s = CLOSED_FORM_SAMPLES
    if m < s + 1:
        raise NotEnoughSamplesError(f"RANSAC on point samples: {m} samples, the minimal sample alone needs {s}")
    rng = np.random.default_rng(seed)
    model = noise if noise is not None else DEFAULT_NOISE
    lmeds = noise is None
    factor = (1.0 + 5.0 / (m - s)) ** 2

    def d2_of(X: FloatArray, Y: FloatArray, z: FloatArray) -> FloatArray:
        out: FloatArray = point_normal_equations(A, b, C, X, Y, z, model).d2
        return out

    best_key = (-1.0, math.inf)
    best_d2: FloatArray | None = None
    needed = float(max_iterations)
    draws = 0
    while draws < needed and draws < max_iterations:
        draws += 1
        idx: IntArray = rng.choice(m, size=s, replace=False)
        try:
            with np.errstate(all="ignore"):
                X, Y, z = point_closed_form(A[idx], b[idx], C[idx])
                f = point_refine(A[idx], b[idx], C[idx], X, Y, z, model, max_iter=3)
                d2 = d2_of(f.X, f.Y, f.z)
        except (CalibrationError, np.linalg.LinAlgError, FloatingPointError, ValueError):
            continue
        if not np.isfinite(d2).all():
            continue
        med = float(np.median(d2))
        scale2 = med / _CHI2_3_MEDIAN * factor if lmeds else 1.0
        inl = d2 <= _CHI2_3_Q999 * scale2
        key = (-med, 0.0) if lmeds else (float(inl.sum()), -float(d2[inl].sum()))
        if key > best_key:
            best_key, best_d2 = key, d2 / scale2
            w = float(inl.mean())
            ws = w**s
            if 0.0 < ws < 1.0:
                needed = min(needed, max(math.log(1.0 - confidence) / math.log1p(-ws), 50.0 if lmeds else 1.0))
    if best_d2 is None:
        raise CalibrationError(f"RANSAC on point samples: none of {draws} minimal samples of {s} gave a finite fit")
    inliers: BoolArray = best_d2 <= _CHI2_3_Q999
    if inliers.sum() >= s:
        try:
            f2 = _fit(A[inliers], b[inliers], C[inliers], model, None)[0]
        except CalibrationError:
            return inliers
        d2 = d2_of(f2.X, f2.Y, f2.z)
        scale2 = float(np.median(d2[inliers])) / _CHI2_3_MEDIAN if lmeds else 1.0
        again = d2 <= _CHI2_3_Q999 * scale2
        if lmeds or again.sum() >= inliers.sum():
            inliers = again
    return inliers


# ----------------------------------------------------------------------------- front end

def spread_warning(C: FloatArray, z: FloatArray, cov: FloatArray | None) -> str | None:
    """A sentence when the marker points spread over less than `WEAK_SPREAD`: Y's rotation
    is then weakly determined, and its error moves t_Y by the lever arm."""
    spread = marker_spread(C, z)
    if spread >= WEAK_SPREAD:
        return None
    sig = ""
    if cov is not None:
        sig = (f" (1-sigma {math.degrees(math.sqrt(np.trace(cov[6:9, 6:9]))):.3g} deg, "
               f"t_Y {1e3 * math.sqrt(np.trace(cov[9:12, 9:12])):.3g} mm)")
    return (f"the marker point moved over only {1e3 * spread:.0f} mm RMS in the marker robot's base: the rotation "
            f"of Y (robot-robot) is weakly determined{sig}; move the marker robot's flange over a larger "
            "volume (e.g. +-0.3 m) to tighten it")


def calibrate_points(
    A: Sequence[ArrayLike] | FloatArray,
    b: Sequence[ArrayLike] | FloatArray,
    C: Sequence[ArrayLike] | FloatArray,
    *,
    noise: NoiseModel | None = None,
    robust: str | None = None,
    seed: int | None = None,
    init: Sequence[ArrayLike] | None = None,
) -> PointCalibrationResult:
    """Solve A_i X [b_i; 1] = Y C_i [z; 1] for X (hand -> tracker), Y (sensor base -> marker
    base) and z (the marker point in the marker robot's flange frame).

    A: (m, 4, 4) sensor robot base -> hand; b: (m, 3) the marker point in the tracker frame;
    C: (m, 4, 4) marker robot base -> flange; metres. ``noise``: `NoiseModel` of the robots
    (rot_a, trans_a, rot_c, trans_c) and of the tracker's point (``point_b``, else
    ``trans_b``); None: default ratios, the covariance scaled by the residuals.
    ``robust="ransac"``: minimal samples of 17, deterministic for a given ``seed``.
    ``init``: (X0, Y0, z0) to refine from instead of the closed form (which needs 17
    samples; the refinement needs 5 generic ones).

    Raises `InputError`, `NotEnoughSamplesError`, `DegenerateDataError` (its ``advice``
    names the robot and the motion missing), `ConvergenceError`.
    """
    if robust not in (None, "none", "ransac"):
        raise InputError(f"robust={robust!r}: expected None or 'ransac'")
    if noise is not None and not isinstance(noise, NoiseModel):
        raise InputError("noise must be a NoiseModel (per-axis sigmas in rad and m) or None")
    model = noise if noise is not None else DEFAULT_NOISE
    if model.trans_a**2 + point_sigma_b(model) ** 2 + model.trans_c**2 <= 0:
        raise InputError("noise: trans_a, trans_c and the tracker's point sigma are all 0: at least one must be > 0")
    A, bb, C = check_point_samples(A, b, C)
    m = A.shape[0]
    if m < MIN_POINT_SAMPLES:
        raise NotEnoughSamplesError(
            f"{m} point samples: at least {MIN_POINT_SAMPLES} are needed (15 unknowns X, Y, z; 3 equations per sample)")
    check_point_motion(A, C)
    start = _as_init(init) if init is not None else None
    inliers = np.ones(m, dtype=bool)
    warnings: list[str] = []
    if robust == "ransac":
        inliers = _ransac(A, bb, C, noise, seed)
        if inliers.sum() < max(MIN_POINT_SAMPLES, min(m, CLOSED_FORM_SAMPLES)):
            raise CalibrationError(
                f"RANSAC kept only {int(inliers.sum())} of {m} point samples: the data disagree with any single "
                "X, Y, z (check the pose directions and time synchronization)")
        if not inliers.all():
            warnings.append(f"RANSAC rejected {m - int(inliers.sum())} of {m} samples as outliers")
    f, information, covariance = _fit(A[inliers], bb[inliers], C[inliers], noise, start)
    full = point_normal_equations(A, bb, C, f.X, f.Y, f.z, model)
    res = np.linalg.norm(full.r, axis=1)
    if not f.converged:
        warnings.append(f"the point refinement stopped after {f.iterations} iterations without meeting its tolerance")
    d2 = full.d2[inliers]
    scale = float(np.mean(d2) / 3.0) if noise is not None else float(np.median(d2) / _CHI2_3_MEDIAN)
    if noise is not None and scale > 4.0 and d2.size > 5:
        warnings.append(
            f"residuals are {math.sqrt(scale):.2g}x the given noise model (mean chi-square {np.mean(d2):.3g} for 3 "
            "expected): the noise sigmas are too small, or the data hold outliers or a wrong pose direction")
    level = max(scale, 1.0) if noise is not None else scale  # the data's own level when the noise is unknown
    bad = np.nonzero(inliers)[0][d2 > level * _CHI2_3_Q999]
    if robust != "ransac" and bad.size > max(1, m // 100):
        shown = ", ".join(str(int(i)) for i in bad[:8]) + (", ..." if bad.size > 8 else "")
        warnings.append(f"{bad.size} of {m} samples are outliers at the 99.9 % level (indices {shown}): "
                        "consider robust='ransac'")
    weak = spread_warning(C[inliers], f.z, covariance)
    if weak:
        warnings.append(weak)
    return PointCalibrationResult(
        X=f.X, Y=f.Y, z=f.z, iterations=f.iterations, converged=f.converged, residuals=res, d2=full.d2,
        inliers=inliers, information=information, init="given" if start is not None else "closed_form",
        covariance=covariance, warnings=warnings,
        noise=None if covariance is None else _effective_noise(noise, f.normal.d2))


def _effective_noise(noise: NoiseModel | None, d2: FloatArray) -> NoiseModel:
    """The noise model behind the covariance: `noise` when given, else `DEFAULT_NOISE`
    scaled by the square root of the a-posteriori variance factor (as `_fit` scales it)."""
    if noise is not None:
        return noise
    dof = 3 * d2.size - 15
    f = math.sqrt(float(d2.sum()) / dof) if dof > 0 else 1.0
    n = DEFAULT_NOISE
    return NoiseModel(n.rot_a * f, n.trans_a * f, n.rot_b * f, n.trans_b * f, n.rot_c * f, n.trans_c * f,
                      point_b=point_sigma_b(n) * f)
