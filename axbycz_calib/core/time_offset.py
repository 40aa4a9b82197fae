"""The tracker's time offset delta as a 19th unknown of the joint fit (issue 11).

Sign convention, everywhere: the tracker's stamps are late by delta, i.e. the pose in a
tracker message stamped t was measured at t - delta. So the tracker pose that belongs with
the robots' poses A(t), C(t) is the one the tracker stream holds at stamp t + delta.

Motion record of a sample (`MOTION_COLS` floats; a row of NaN = none, e.g. the average of
a still window): the local quadratic fit of B's stream around the sample's stamp
(`data.sync.motion_fit`), B(t + e) = (R_B Exp(e w + e^2 q_w), t_B + e v + e^2 q_v),
w the body rotation rate (rad/s), v the rate of t_B in the tracker frame (m/s), q_w, q_v
half the second derivatives; the 1-sigma (per axis) of the four coefficient vectors; and
d, the offset already removed from the tracker's stamps before the sample was formed
(`time_offset`). With the total offset delta, sample i's tracker pose at the robots' time
is B_i(delta) = B_i shifted by e_i = delta - d_i (`shift_b`).

Estimation (`estimate`): a coarse 1-D profile of the weighted cost over [-max, max] (X, Y,
Z re-fitted at each delta by `fit.fit`: robust to a poor first fit), then
Levenberg-Marquardt on the 19 unknowns [phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z, delta]
(perturbations as in `residuals`), each sample's residual r_i (eq. 2-3) weighted by the
inverse of its covariance: `residuals.residual_covariances` (eq. 67-68 noise propagated)
plus the uncertainty of B's extrapolation by e_i (e_i^2 s_w^2 + e_i^4 s_q^2 per axis: the
interpolation's own uncertainty at speed). Its inverse normal matrix is the 19x19
covariance. delta is determined by motion only: with no moving sample it stays at the
given value and is reported unobservable; a motion too slow or too uniform (a constant
body rate of B is absorbed by Z) raises `DegenerateDataError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, cast

import numpy as np

from axbycz_calib.core.errors import CalibrationError, ConvergenceError, DegenerateDataError, InputError
from axbycz_calib.core.fit import fit
from axbycz_calib.core.lie import exp_so3
from axbycz_calib.core.residuals import (
    DEFAULT_NOISE,
    NoiseModel,
    jacobian,
    residual_covariances,
    residual_vectors,
    residuals,
)
from axbycz_calib.core.solver import CalibrationResult, calibrate
from axbycz_calib.core.types import BoolArray, FloatArray, Poses

__all__ = [
    "MOTION_COLS",
    "TimeOffset",
    "has_motion",
    "shift_b",
    "offset_cost",
    "profile",
    "refine_with_offset",
    "estimate",
    "calibrate_with_offset",
]

#: Columns of a motion record: w(3) v(3) q_w(3) q_v(3) s_w s_v s_qw s_qv d.
MOTION_COLS = 17
_W, _V, _QW, _QV = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
_SW, _SV, _SQW, _SQV, _D = 12, 13, 14, 15, 16
#: A sample moves when B turns faster than this (rad/s) or moves faster than _STILL_V (m/s).
_STILL_W = math.radians(0.5)
_STILL_V = 0.002
#: Profile grid: this many intervals over [-max, max].
_GRID_INTERVALS = 20
#: delta is refused as undetermined when its 1-sigma exceeds this share of max_time_offset.
_MAX_SIGMA_SHARE = 0.05
#: ... or when less than this share of its information survives freeing X, Y, Z.
_MIN_UNIQUE = 1e-3
_H = 1e-5  # s, central-difference step of d r / d delta


@dataclass(frozen=True)
class TimeOffset:
    """The tracker's time offset in a result: ``value`` (s; stamps late by delta), its 1-sigma
    (None when not estimated), whether it was ``estimated`` and is ``observable``, a
    one-line ``note``, and the cost profile (``grid`` s, ``cost``) when estimated."""

    value: float
    sigma: float | None
    estimated: bool
    observable: bool
    note: str = ""
    grid: FloatArray | None = None
    cost: FloatArray | None = None

    def summary(self) -> str:
        """"delta = 41.93 +- 0.12 ms" (or why it was not estimated)."""
        if self.sigma is not None:
            return f"time offset {1e3 * self.value:.3f} +- {1e3 * self.sigma:.3f} ms (tracker stamps late)"
        return f"time offset {1e3 * self.value:.3f} ms (given, not estimated{': ' + self.note if self.note else ''})"


def _check_motion(motion: object, m: int) -> FloatArray | None:
    if motion is None:
        return None
    M = np.asarray(motion, dtype=float)
    if M.shape != (m, MOTION_COLS):
        raise InputError(f"motion has shape {M.shape}, expected ({m}, {MOTION_COLS})")
    return M


def has_motion(motion: FloatArray | None) -> BoolArray:
    """Rows holding a motion record (all finite)."""
    if motion is None:
        return np.zeros(0, dtype=bool)
    ok: BoolArray = np.all(np.isfinite(motion), axis=1)
    return ok


def _moving(motion: FloatArray | None) -> BoolArray:
    """Samples whose tracker pose moves (rate above the stillness limits)."""
    if motion is None:
        return np.zeros(0, dtype=bool)
    M = np.nan_to_num(motion)
    w = np.linalg.norm(M[:, _W], axis=1)
    v = np.linalg.norm(M[:, _V], axis=1)
    out: BoolArray = has_motion(motion) & ((w > _STILL_W) | (v > _STILL_V))
    return out


def _eps(motion: FloatArray, delta: float) -> FloatArray:
    e: FloatArray = np.where(has_motion(motion), delta - np.nan_to_num(motion[:, _D]), 0.0)
    return e


def shift_b(B: FloatArray, motion: FloatArray | None, delta: float) -> FloatArray:
    """B_i(delta): each tracker pose moved along its motion record by e_i = delta - d_i
    (rows without a record unchanged)."""
    if motion is None:
        return B
    e = _eps(motion, delta)[:, None]
    if not e.any():
        return B
    M = np.nan_to_num(motion)
    phi = e * M[:, _W] + e * e * M[:, _QW]
    p = e * M[:, _V] + e * e * M[:, _QV]
    out: FloatArray = B.copy()
    out[:, :3, :3] = B[:, :3, :3] @ exp_so3(phi)
    out[:, :3, 3] = B[:, :3, 3] + p
    return out


def _extra_variance(motion: FloatArray, delta: float) -> tuple[FloatArray, FloatArray]:
    """Per-axis variance (rad^2, m^2) the extrapolation by e_i adds to B_i."""
    M = np.nan_to_num(motion)
    e2 = _eps(motion, delta) ** 2
    vr: FloatArray = e2 * M[:, _SW] ** 2 + e2 * e2 * M[:, _SQW] ** 2
    vt: FloatArray = e2 * M[:, _SV] ** 2 + e2 * e2 * M[:, _SQV] ** 2
    return vr, vt


def _cholesky(
    A: FloatArray, Bd: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray,
    motion: FloatArray, delta: float, noise: NoiseModel,
) -> FloatArray:
    """Lower Cholesky factors (m, 6, 6) of each residual's covariance at delta: the noise of
    A, B, C propagated (`residual_covariances`) plus B's extrapolation uncertainty, which
    is isotropic per axis and enters r_i like B's own noise (rotation block, translation
    block)."""
    S = residual_covariances(A, Bd, C, X, Y, Z, noise)
    vr, vt = _extra_variance(motion, delta)
    idx = np.arange(3)
    S[:, idx, idx] += vr[:, None]
    S[:, idx + 3, idx + 3] += vt[:, None]
    L = cast(FloatArray, np.linalg.cholesky(S))
    return L


def _whiten(L: FloatArray, V: FloatArray) -> FloatArray:
    out = cast(FloatArray, np.linalg.solve(L, V if V.ndim == 3 else V[:, :, None]))
    return out if V.ndim == 3 else out[:, :, 0]


def offset_cost(
    A: FloatArray, B: FloatArray, C: FloatArray, motion: FloatArray, X: FloatArray, Y: FloatArray,
    Z: FloatArray, delta: float, noise: NoiseModel | None = None,
) -> float:
    """Weighted cost sum_i r_i^T S_i^-1 r_i at (X, Y, Z, delta)."""
    model = noise if noise is not None else DEFAULT_NOISE
    Bd = shift_b(B, motion, delta)
    rw = _whiten(_cholesky(A, Bd, C, X, Y, Z, motion, delta, model), residual_vectors(A, Bd, C, X, Y, Z))
    return float(np.einsum("mi,mi->", rw, rw))


def profile(
    A: FloatArray, B: FloatArray, C: FloatArray, motion: FloatArray, max_offset: float,
    noise: NoiseModel | None = None, center: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """The coarse profile: (grid of delta in [center - max, center + max], the joint fit's
    weighted cost at each, X, Y, Z re-fitted from the closed form); inf where the fit
    fails (degenerate shifted data)."""
    grid: FloatArray = center + np.linspace(-max_offset, max_offset, _GRID_INTERVALS + 1)
    cost = np.full(grid.size, np.inf)
    for k, d in enumerate(grid):
        try:
            with np.errstate(divide="raise", invalid="raise", over="raise"):
                f = fit(A, shift_b(B, motion, float(d)), C, "joint", "auto", noise)
        except (CalibrationError, FloatingPointError, np.linalg.LinAlgError):
            continue
        cost[k] = float(np.sum(f.d2))
    return grid, cost


def _update(
    X: FloatArray, Y: FloatArray, Z: FloatArray, delta: float, d: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """(Exp(phi) R, t + rho) for each of X, Y, Z, and delta + d[18]."""
    out = []
    for j, T in enumerate((X, Y, Z)):
        N = np.eye(4)
        N[:3, :3] = exp_so3(d[6 * j : 6 * j + 3]) @ T[:3, :3]
        N[:3, 3] = T[:3, 3] + d[6 * j + 3 : 6 * j + 6]
        out.append(N)
    return out[0], out[1], out[2], delta + float(d[18])


def _normal(
    A: FloatArray, B: FloatArray, C: FloatArray, motion: FloatArray, X: FloatArray, Y: FloatArray,
    Z: FloatArray, delta: float, noise: NoiseModel,
) -> tuple[FloatArray, FloatArray, float, FloatArray, FloatArray]:
    """H (19x19), g, the cost, the Cholesky factors and the per-sample r^T S^-1 r at the point."""
    Bd = shift_b(B, motion, delta)
    r = residual_vectors(A, Bd, C, X, Y, Z)
    L = _cholesky(A, Bd, C, X, Y, Z, motion, delta, noise)
    J = np.empty((A.shape[0], 6, 20))
    J[:, :, :18] = jacobian(A, Bd, C, X, Y, Z, r)
    rp = residual_vectors(A, shift_b(B, motion, delta + _H), C, X, Y, Z)
    rm = residual_vectors(A, shift_b(B, motion, delta - _H), C, X, Y, Z)
    J[:, :, 18] = (rp - rm) / (2.0 * _H)
    J[:, :, 19] = r
    W = _whiten(L, J)
    Jw, rw = W[:, :, :19].reshape(-1, 19), W[:, :, 19]
    d2 = np.einsum("mi,mi->m", rw, rw)
    return Jw.T @ Jw, Jw.T @ rw.reshape(-1), float(d2.sum()), L, d2


def refine_with_offset(
    A: FloatArray, B: FloatArray, C: FloatArray, motion: FloatArray, X: FloatArray, Y: FloatArray,
    Z: FloatArray, delta: float, noise: NoiseModel, max_iter: int = 50,
) -> tuple[FloatArray, FloatArray, FloatArray, float, FloatArray, float, FloatArray, bool]:
    """Levenberg-Marquardt on [X, Y, Z, delta] (see the module docstring): returns X, Y, Z,
    delta, H (19x19), the cost, the per-sample r^T S^-1 r and whether it converged. A step
    is judged with the weights of its starting point, as `refine.joint_refine` does."""
    lam = 1e-6
    converged = False
    H, g, cost, L, d2 = _normal(A, B, C, motion, X, Y, Z, delta, noise)
    for _ in range(max_iter):
        Hd = np.diag(np.diag(H))
        while True:
            step = cast(FloatArray, np.linalg.solve(H + lam * Hd, -g))
            if not np.all(np.isfinite(step)):
                raise ConvergenceError("time-offset refinement produced non-finite values")
            Xn, Yn, Zn, dn = _update(X, Y, Z, delta, step)
            Bn = shift_b(B, motion, dn)
            cost_n = float(np.sum(_whiten(L, residual_vectors(A, Bn, C, Xn, Yn, Zn)) ** 2))
            if cost_n <= cost or lam > 1e8:
                break
            lam *= 10.0
        if cost_n > cost:
            break
        X, Y, Z, delta = Xn, Yn, Zn, dn
        lam = max(lam * 0.1, 1e-12)
        H, g, cost, L, d2 = _normal(A, B, C, motion, X, Y, Z, delta, noise)
        if float(np.abs(step).max()) < 1e-11:
            converged = True
            break
    return X, Y, Z, delta, H, cost, d2, converged


def estimate(
    A: FloatArray, B: FloatArray, C: FloatArray, motion: FloatArray, X: FloatArray, Y: FloatArray,
    Z: FloatArray, delta0: float, max_offset: float, noise: NoiseModel | None,
) -> tuple[Poses, float, FloatArray | None, FloatArray, bool]:
    """Refine (X, Y, Z, delta) from (X, Y, Z, delta0): returns the poses, delta, the 19x19
    covariance (scaled by the a-posteriori variance factor when ``noise`` is None), the
    per-sample r^T S^-1 r and whether it converged. Raises `DegenerateDataError` when the
    motion does not determine delta, CalibrationError when it leaves [-max, max]."""
    model = noise if noise is not None else DEFAULT_NOISE
    X, Y, Z, delta, H, cost, d2, conv = refine_with_offset(A, B, C, motion, X, Y, Z, delta0, model)
    try:
        cov = cast(FloatArray, np.linalg.inv(H))
    except np.linalg.LinAlgError:
        cov = None
    m = A.shape[0]
    if cov is not None and noise is None:
        dof = 6 * m - 19
        cov = cov * (cost / dof) if dof > 0 else None
    sigma = math.sqrt(cov[18, 18]) if cov is not None and cov[18, 18] > 0 else math.inf
    # Scale-free too: the share of delta's information left once X, Y, Z are free (1 - R^2
    # of its Jacobian column on the other 18); ~0 when the motion's effect is absorbed.
    unique = 0.0
    if H[18, 18] > 0:
        try:
            schur = H[18, 18] - H[18, :18] @ np.linalg.solve(H[:18, :18], H[:18, 18])
            unique = float(schur / H[18, 18])
        except np.linalg.LinAlgError:
            pass
    if not (sigma <= _MAX_SIGMA_SHARE * max_offset and unique > _MIN_UNIQUE):
        raise DegenerateDataError(
            f"the motion does not determine the tracker's time offset (1-sigma "
            f"{1e3 * sigma:.3g} ms, limit {1e3 * _MAX_SIGMA_SHARE * max_offset:.3g} ms; "
            f"{100 * unique:.2g} % of its information independent of X, Y, Z)",
            advice="move both robots faster and change speed and direction often during the "
            "collection (a slow or uniform motion cannot tell a time offset from the poses); "
            "or set estimate_time_offset to false and give time_offset",
        )
    if abs(delta) > max_offset:
        raise CalibrationError(
            f"the estimated time offset {1e3 * delta:.1f} ms lies outside +-max_time_offset "
            f"({1e3 * max_offset:.0f} ms): raise max_time_offset or check the tracker's clock"
        )
    return (X, Y, Z), delta, cov, d2, conv


def calibrate_with_offset(
    A: Any, B: Any, C: Any, motion: Any, *, time_offset: float = 0.0, estimate_offset: bool = False,
    max_offset: float = 0.2, **kwargs: Any,
) -> CalibrationResult:
    """`solver.calibrate` (``kwargs``) with the tracker's time offset: known (``time_offset``)
    or estimated from the motion (``estimate_offset``, within +-``max_offset`` s). The
    result's ``time_offset`` is a `TimeOffset`; when estimated its covariance is the 19x19
    of the joint fit, the result's ``covariance`` its 18x18 block of X, Y, Z (the offset's
    uncertainty included)."""
    A, B, C = (np.asarray(T, dtype=float) for T in (A, B, C))
    if A.ndim != 3:
        return calibrate(A, B, C, **kwargs)  # malformed: let calibrate say so
    M = _check_motion(motion, A.shape[0])
    if not (math.isfinite(time_offset) and math.isfinite(max_offset) and max_offset > 0):
        raise InputError(f"time_offset = {time_offset!r}, max_offset = {max_offset!r}: must be finite, max > 0")
    moving = _moving(M)
    if not estimate_offset or not moving.any():
        res = calibrate(A, shift_b(B, M, time_offset), C, **kwargs)
        note = ""
        if estimate_offset:
            note = "unobservable: no sample moves (static samples cannot tell a time offset)"
        res.time_offset = TimeOffset(time_offset, None, False, bool(moving.any()), note)
        if note:
            res.warnings.append(f"time offset {note}; left at time_offset = {1e3 * time_offset:g} ms")
        return res
    if kwargs.get("method", "joint") != "joint":
        raise InputError("estimating the time offset needs method='joint'")
    assert M is not None
    noise = kwargs.get("noise")
    grid, cost = profile(A, B, C, M, max_offset, noise)
    if not np.isfinite(cost).any():
        raise DegenerateDataError(
            "no time offset in +-max_time_offset gives a solvable fit",
            advice="check the data: the samples are degenerate at every offset tried")
    k = int(np.argmin(cost))
    if k in (0, grid.size - 1):
        raise CalibrationError(
            f"the fit is best at the edge of +-max_time_offset ({1e3 * grid[k]:.0f} ms): the "
            "tracker's time offset may be larger; raise max_time_offset or check the clocks"
        )
    d0 = float(grid[k])
    if np.isfinite(cost[k - 1]) and np.isfinite(cost[k + 1]):
        # parabola through the three lowest grid points: a start well inside the basin
        den = cost[k - 1] - 2.0 * cost[k] + cost[k + 1]
        if den > 0:
            d0 += 0.5 * float(grid[1] - grid[0]) * float(cost[k - 1] - cost[k + 1]) / float(den)
    res = calibrate(A, shift_b(B, M, d0), C, **kwargs)
    inl = res.inliers
    (X, Y, Z), delta, cov, d2, conv = estimate(
        A[inl], B[inl], C[inl], M[inl], res.X, res.Y, res.Z, d0, max_offset, noise)
    rot, trans = residuals(A, shift_b(B, M, delta), C, X, Y, Z)
    assert cov is not None
    sigma = math.sqrt(float(cov[18, 18]))
    out = replace(
        res, X=X, Y=Y, Z=Z, rotation_residuals=rot, translation_residuals=trans,
        covariance=cov[:18, :18].copy(), converged=res.converged and conv, warnings=list(res.warnings),
    )
    out.time_offset = TimeOffset(delta, sigma, True, True, "", grid, cost)
    out.joint_covariance = cov
    return out
