"""The tracker's time offset delta as a 19th unknown of the joint fit.

Sign convention, everywhere: the tracker's stamps are late by delta, i.e. the pose in a
tracker message stamped t was measured at t - delta. So the tracker pose that belongs with
the robots' poses A(t), C(t) is the one the tracker stream holds at stamp t + delta.

Tracker window of a sample taken while moving: the raw tracker poses around its stamp,
(k, `TRACKER_COLS`) rows [tau, x, y, z, qx, qy, qz, qw] with tau = stamp - sample stamp
(s, sorted; NaN rows pad a stack of windows), and d, the offset already removed from the
tracker's stamps (`time_offset`) before the sample was formed. With the total offset delta,
sample i's tracker pose at the robots' time is the window interpolated at e_i = delta - d_i
by the synchronizer's own rule (slerp + linear within the bracket of two poses; its
velocity is that bracket's): B_i(delta) = I_i(e_i) (`shift_b`).

Estimation (`calibrate_with_offset`): a coarse 1-D profile of the weighted cost over
[-max, max] (X, Y, Z re-fitted at each delta by `fit.fit`: robust to a poor first fit),
then Levenberg-Marquardt on the 19 unknowns [phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z,
delta] (perturbations as in `residuals`), each sample's residual r_i (eq. 2-3) weighted by
the inverse of its covariance: `residuals.residual_covariances` (the eq. 67-68 noise of A,
B, C propagated) plus the interpolation's own uncertainty at speed, ((1-u)^2 + u^2) s_i^2
per axis, s_i the scatter of the window's poses within `_SCATTER_HALF` of e_i about the
interpolation of their neighbours (tracker jitter, stamp jitter times speed, curvature). Only samples whose
window interpolates every offset tried enter the profile, and those whose window
interpolates the estimate +- `_MARGIN` the fit (no extrapolation past a window's end, no
bracket across the marker out of view; the choice follows a shift of the stamps, so the
estimate does too).

Covariance: the inverse normal matrix (scaled a posteriori without a noise model) holds
for independent samples; the samples of one smooth motion are not (a robot's kinematic
error, the tracker's smooth error and its interpolation are shared by neighbours), so the
19x19 covariance is the sandwich H^-1 Omega H^-1 of `correlated_covariance` (with its
small-sample terms: few independent looks make it short and uncertain) whenever that is
larger, and a 1-sigma of delta more than `_WARN_INFLATION` x its independent-sample figure,
or a sandwich of fewer than `_WARN_DOF` degrees of freedom, is said in a warning (the data
hold fewer independent looks at the offset than samples; with very few, the 1-sigma is a
rough figure). delta is determined by motion only: with no moving sample it stays at the given
value and is reported unobservable; a motion too slow or too uniform (a constant body rate
of B is absorbed by Z) raises `DegenerateDataError`, as does a 1-sigma above
`_MAX_SIGMA_SHARE` of max_time_offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, cast

import numpy as np

from axbycz_calib.core.errors import CalibrationError, ConvergenceError, DegenerateDataError, InputError
from axbycz_calib.core.fit import fit
from axbycz_calib.core.lie import log_so3, matrix_from_quat_xyzw, pose_from_pq, rotation_angle, slerp_xyzw
from axbycz_calib.core.refine import retract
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
    "TRACKER_COLS",
    "TimeOffset",
    "Windows",
    "stack_windows",
    "shift_b",
    "offset_cost",
    "profile",
    "refine_with_offset",
    "estimate",
    "correlated_covariance",
    "calibrate_with_offset",
]

#: Columns of a tracker window row: tau, x, y, z, qx, qy, qz, qw.
TRACKER_COLS = 8
#: A sample moves when its window turns faster than this (rad/s) or moves faster than
#: _STILL_V (m/s), end to end.
_STILL_W = math.radians(0.5)
_STILL_V = 0.002
#: Profile grid: this many intervals over [-max, max].
_GRID_INTERVALS = 20
#: delta is refused as undetermined when its 1-sigma exceeds this share of max_time_offset...
_MAX_SIGMA_SHARE = 0.05
#: ... or when less than this share of its information survives freeing X, Y, Z.
_MIN_UNIQUE = 1e-3
_H = 1e-5  # s, central-difference step of d r / d delta
#: A bracket longer than this many times the windows' median spacing is a gap, not a bracket.
_MAX_BRACKET = 2.5
#: s, the interpolation's scatter is taken from the window poses this near the tracker
#: time interpolated at (equivariant while |delta - d| <= the window's half minus this).
_SCATTER_HALF = 0.1
#: s, the fit keeps the samples whose windows interpolate delta +- this (see `_covered`).
_MARGIN = 0.01
#: Rounds of choosing the samples by the estimate and re-fitting (the choice settles in 1-2).
_MAX_RESELECT = 4
#: The profile's cost (a chi-square) changing by less than this over +-max tells no offset.
_FLAT_COST = 1e-12
_DEGENERATE_ADVICE = ("move both robots faster and change speed and direction often during the collection (a slow "
                      "or uniform motion cannot tell a time offset from the poses); or set estimate_time_offset "
                      "to false and give time_offset")
#: A 1-sigma of delta this many times its independent-sample figure is said in a warning...
_WARN_INFLATION = 2.0
#: ... as is a sandwich estimated with fewer degrees of freedom than this (few independent
#: looks at the offset: the 1-sigma itself is then a rough figure).
_WARN_DOF = 10.0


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
        """"time offset 41.930 +- 0.120 ms (...)" (or why it was not estimated)."""
        if self.sigma is not None:
            return f"time offset {1e3 * self.value:.3f} +- {1e3 * self.sigma:.3f} ms (tracker stamps late)"
        return f"time offset {1e3 * self.value:.3f} ms (given, not estimated{': ' + self.note if self.note else ''})"


class Windows:
    """Stacked tracker windows of m samples: tau (m, K), poses (m, K, 7), offsets d (m,);
    samples with fewer than two poses (no window) are left as they are by `shift_b`."""

    def __init__(self, tracker: Any, offsets: Any, m: int) -> None:
        W = np.asarray(tracker, dtype=float)
        if W.ndim != 3 or W.shape[0] != m or W.shape[2] != TRACKER_COLS:
            raise InputError(f"tracker windows have shape {W.shape}, expected ({m}, K, {TRACKER_COLS})")
        d = np.zeros(m) if offsets is None else np.asarray(offsets, dtype=float)
        if d.shape != (m,) or not np.all(np.isfinite(d)):
            raise InputError(f"tracker offsets have shape {d.shape}, expected ({m},) finite values")
        self.tau: FloatArray = W[:, :, 0]
        self.P: FloatArray = W[:, :, 1:]
        self.d: FloatArray = d
        self.n = np.sum(np.isfinite(self.tau), axis=1)
        self.ok: BoolArray = self.n >= 2
        self.r2_rot, self.r2_trans, self.good = _scatter_terms(self)

    def subset(self, mask: BoolArray) -> Windows:
        out = object.__new__(Windows)
        for k in ("tau", "P", "d", "n", "ok", "r2_rot", "r2_trans", "good"):
            setattr(out, k, getattr(self, k)[mask])
        return out


def stack_windows(windows: list[FloatArray | None]) -> FloatArray:
    """(m, K, TRACKER_COLS) of per-sample windows (k_i, TRACKER_COLS), NaN-padded; None = none."""
    K = max([0] + [w.shape[0] for w in windows if w is not None])
    out = np.full((len(windows), max(K, 1), TRACKER_COLS), np.nan)
    for i, w in enumerate(windows):
        if w is not None and w.shape[0]:
            out[i, : w.shape[0]] = w
    return out


def _interp(win: Windows, e: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Poses (m, 4, 4) of the windows at e (m,) by the synchronizer's rule, and the bracket
    fraction u (beyond the window's ends: its first or last bracket, extrapolated)."""
    m = e.shape[0]
    rows = np.arange(m)
    cnt = np.sum(win.tau <= e[:, None], axis=1)
    j = np.clip(cnt, 1, np.maximum(win.n - 1, 1))
    t0, t1 = win.tau[rows, j - 1], win.tau[rows, j]
    span = np.where(win.ok, t1 - t0, 1.0)
    u = np.where(win.ok, (e - np.nan_to_num(t0)) / span, 0.0)
    p0, p1 = np.nan_to_num(win.P[rows, j - 1]), np.nan_to_num(win.P[rows, j])
    pos = p0[:, :3] + u[:, None] * (p1[:, :3] - p0[:, :3])
    q0 = np.where(win.ok[:, None], p0[:, 3:], [0.0, 0.0, 0.0, 1.0])
    q1 = np.where(win.ok[:, None], p1[:, 3:], [0.0, 0.0, 0.0, 1.0])
    return pose_from_pq(pos, slerp_xyzw(q0, q1, u)), u


def _scatter_terms(win: Windows) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Per window pose (m, K): the squared residual (rad^2, m^2, summed over the axes) of
    the pose about the interpolation of its two neighbours, and whether it has both."""
    m, K = win.tau.shape
    zero = np.zeros((m, K))
    if K < 3:
        return zero, zero, np.zeros((m, K), dtype=bool)
    tau = win.tau
    with np.errstate(all="ignore"):
        a = (tau[:, 2:] - tau[:, 1:-1]) / (tau[:, 2:] - tau[:, :-2])  # weight of the left neighbour
    good = np.zeros((m, K), dtype=bool)
    good[:, 1:-1] = np.isfinite(a)
    a = np.nan_to_num(a)
    P = np.nan_to_num(win.P)
    mid = np.clip(win.n // 2, 0, K - 1)
    Rm = matrix_from_quat_xyzw(np.where(win.ok[:, None], P[np.arange(m), mid, 3:], [0.0, 0.0, 0.0, 1.0]))
    Q = np.where(np.isfinite(win.tau)[:, :, None], P[:, :, 3:], [0.0, 0.0, 0.0, 1.0])
    phi = log_so3(np.swapaxes(Rm, 1, 2)[:, None] @ matrix_from_quat_xyzw(Q))  # (m, K, 3)
    out = []
    for Y in (phi, P[:, :, :3]):
        r = Y[:, 1:-1] - (a[:, :, None] * Y[:, :-2] + (1.0 - a[:, :, None]) * Y[:, 2:])
        ss = zero.copy()
        ss[:, 1:-1] = np.sum(r * r, axis=2)
        out.append(np.where(good, ss, 0.0))
    return out[0], out[1], good


def _scatter(win: Windows, e: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per-axis 1-sigma (rad, m) of each window's poses within `_SCATTER_HALF` of e (the
    tracker's time the window is interpolated at: the same poses whatever the stamps' shift)
    about the interpolation of their two neighbours (1.5 sigma^2 per axis for independent
    noise on evenly spaced poses)."""
    near = win.good & (np.abs(np.nan_to_num(win.tau, nan=np.inf) - e[:, None]) <= _SCATTER_HALF)
    cnt = np.maximum(3.0 * np.sum(near, axis=1), 1.0)
    return (np.sqrt(np.sum(np.where(near, win.r2_rot, 0.0), axis=1) / cnt / 1.5),
            np.sqrt(np.sum(np.where(near, win.r2_trans, 0.0), axis=1) / cnt / 1.5))


def _moving(win: Windows) -> BoolArray:
    """Samples whose window turns or moves faster than the stillness limits, end to end."""
    m = win.tau.shape[0]
    rows = np.arange(m)
    last = np.maximum(win.n - 1, 0)
    span = np.where(win.ok, win.tau[rows, last] - win.tau[:, 0], 1.0)
    P = np.nan_to_num(win.P)
    Q0 = np.where(win.ok[:, None], P[:, 0, 3:], [0.0, 0.0, 0.0, 1.0])
    Q1 = np.where(win.ok[:, None], P[rows, last, 3:], [0.0, 0.0, 0.0, 1.0])
    ang = rotation_angle(np.swapaxes(matrix_from_quat_xyzw(Q0), 1, 2) @ matrix_from_quat_xyzw(Q1))
    dist = np.linalg.norm(P[rows, last, :3] - P[:, 0, :3], axis=1)
    out: BoolArray = win.ok & ((ang / span > _STILL_W) | (dist / span > _STILL_V))
    return out


def _covered(win: Windows, lo: float, hi: float) -> BoolArray:
    """Samples whose window interpolates every delta in [lo, hi] within a bracket of two poses
    no farther apart than `_MAX_BRACKET` x the windows' median spacing (no extrapolation
    beyond its ends, no bracket across the marker out of view); samples without a window
    (static) too."""
    tau = win.tau
    if tau.shape[1] < 2:
        return ~win.ok
    t0, t1 = tau[:, :-1], tau[:, 1:]
    span = t1 - t0
    # the tracker's spacing from every window (a window of two poses across a dropout has no
    # spacing of its own to compare with; one median over all follows a shift of the stamps)
    fin = span[np.isfinite(span)]
    lim = _MAX_BRACKET * float(np.median(fin)) if fin.size else math.inf
    elo, ehi = (lo - win.d)[:, None], (hi - win.d)[:, None]
    wide = np.isfinite(span) & (t1 > elo) & (t0 < ehi) & ~(span <= lim)
    rows = np.arange(tau.shape[0])
    first = tau[:, 0]
    last = tau[rows, np.maximum(win.n - 1, 0)]
    out: BoolArray = ~win.ok | ((first <= elo[:, 0]) & (last >= ehi[:, 0]) & ~wide.any(axis=1))
    return out


def _eps(win: Windows, delta: float) -> FloatArray:
    e: FloatArray = np.where(win.ok, delta - win.d, 0.0)
    return e


def shift_b(B: FloatArray, win: Windows | None, delta: float) -> FloatArray:
    """B_i(delta) = I_i(delta - d_i), I_i the window's interpolation (samples without a
    window unchanged). Not B_i I_i(0)^-1 I_i(e): B_i may be a tracker pose held across a
    dropout (`sync.Synchronizer.tracker_hold`), which only its window says."""
    if win is None:
        return B
    e = _eps(win, delta)
    if not e.any():
        return B
    Ie, _ = _interp(win, e)
    out: FloatArray = np.where(win.ok[:, None, None], Ie, B)
    return out


def _extra_variance(win: Windows, delta: float) -> tuple[FloatArray, FloatArray]:
    """Per-axis variance (rad^2, m^2) of the interpolated tracker pose at delta."""
    e = _eps(win, delta)
    _, u = _interp(win, e)
    f = (1.0 - u) ** 2 + u * u
    sr, st = _scatter(win, e)
    vr: FloatArray = f * sr**2
    vt: FloatArray = f * st**2
    return vr, vt


def _cholesky(
    A: FloatArray, Bd: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray,
    win: Windows, delta: float, noise: NoiseModel,
) -> FloatArray:
    """Lower Cholesky factors (m, 6, 6) of each residual's covariance at delta: the noise of
    A, B, C propagated (`residual_covariances`) plus the uncertainty of B's interpolation,
    isotropic per axis, which enters r_i like B's own noise (rotation block, translation
    block)."""
    S = residual_covariances(A, Bd, C, X, Y, Z, noise)
    vr, vt = _extra_variance(win, delta)
    idx = np.arange(3)
    S[:, idx, idx] += vr[:, None]
    S[:, idx + 3, idx + 3] += vt[:, None]
    L = cast(FloatArray, np.linalg.cholesky(S))
    return L


def _whiten(L: FloatArray, V: FloatArray) -> FloatArray:
    out = cast(FloatArray, np.linalg.solve(L, V if V.ndim == 3 else V[:, :, None]))
    return out if V.ndim == 3 else out[:, :, 0]


def offset_cost(
    A: FloatArray, B: FloatArray, C: FloatArray, win: Windows, X: FloatArray, Y: FloatArray,
    Z: FloatArray, delta: float, noise: NoiseModel | None = None,
) -> float:
    """Weighted cost sum_i r_i^T S_i^-1 r_i at (X, Y, Z, delta)."""
    model = noise if noise is not None else DEFAULT_NOISE
    Bd = shift_b(B, win, delta)
    rw = _whiten(_cholesky(A, Bd, C, X, Y, Z, win, delta, model), residual_vectors(A, Bd, C, X, Y, Z))
    return float(np.einsum("mi,mi->", rw, rw))


def profile(
    A: FloatArray, B: FloatArray, C: FloatArray, win: Windows, max_offset: float,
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
                f = fit(A, shift_b(B, win, float(d)), C, "joint", "auto", noise)
        except (CalibrationError, FloatingPointError, np.linalg.LinAlgError):
            continue
        cost[k] = float(np.sum(f.d2))
    return grid, cost


def _update(
    X: FloatArray, Y: FloatArray, Z: FloatArray, delta: float, d: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """`refine.retract` of X, Y, Z by d[:18], and delta + d[18]."""
    Xn, Yn, Zn = retract(X, Y, Z, d[:18])
    return Xn, Yn, Zn, delta + float(d[18])


def _whitened(
    A: FloatArray, B: FloatArray, C: FloatArray, win: Windows, X: FloatArray, Y: FloatArray,
    Z: FloatArray, delta: float, noise: NoiseModel,
) -> tuple[FloatArray, FloatArray]:
    """[J_i | r_i] whitened by S_i^-1/2 (m, 6, 20; columns 0-17 X, Y, Z, 18 delta, 19 the
    residual) and the Cholesky factors of S_i at the point."""
    Bd = shift_b(B, win, delta)
    r = residual_vectors(A, Bd, C, X, Y, Z)
    L = _cholesky(A, Bd, C, X, Y, Z, win, delta, noise)
    J = np.empty((A.shape[0], 6, 20))
    J[:, :, :18] = jacobian(A, Bd, C, X, Y, Z, r)
    rp = residual_vectors(A, shift_b(B, win, delta + _H), C, X, Y, Z)
    rm = residual_vectors(A, shift_b(B, win, delta - _H), C, X, Y, Z)
    J[:, :, 18] = (rp - rm) / (2.0 * _H)
    J[:, :, 19] = r
    return _whiten(L, J), L


def _normal(
    A: FloatArray, B: FloatArray, C: FloatArray, win: Windows, X: FloatArray, Y: FloatArray,
    Z: FloatArray, delta: float, noise: NoiseModel,
) -> tuple[FloatArray, FloatArray, float, FloatArray, FloatArray]:
    """H (19x19), g, the cost, the Cholesky factors and the per-sample r^T S^-1 r at the point."""
    W, L = _whitened(A, B, C, win, X, Y, Z, delta, noise)
    Jw, rw = W[:, :, :19].reshape(-1, 19), W[:, :, 19]
    d2 = np.einsum("mi,mi->m", rw, rw)
    return Jw.T @ Jw, Jw.T @ rw.reshape(-1), float(d2.sum()), L, d2


def _scores(
    A: FloatArray, B: FloatArray, C: FloatArray, win: Windows, X: FloatArray, Y: FloatArray,
    Z: FloatArray, delta: float, noise: NoiseModel,
) -> FloatArray:
    """Per-sample scores g_i = J_i^T S_i^-1 r_i (m, 19) at the point (their sum is the gradient)."""
    W, _ = _whitened(A, B, C, win, X, Y, Z, delta, noise)
    out: FloatArray = np.einsum("mki,mk->mi", W[:, :, :19], W[:, :, 19])
    return out


def correlated_covariance(H: FloatArray, g: FloatArray) -> tuple[FloatArray, float]:
    """The covariance of the fit when neighbouring samples' errors are correlated (one smooth
    motion, a robot's kinematic error, the tracker's interpolation): the sandwich
    H^-1 Omega H^-1 with Omega the Newey-West (Bartlett) estimate of the scores' long-run
    covariance, g (m, 19) in the samples' time order, its bandwidth S = lag + 1 from the lag-1
    autocorrelation of delta's own (efficient) score, Andrews' AR(1) rule.

    Small-sample terms, which matter when the motion holds few independent looks (a few
    moves between dwells): Omega is estimated from residual scores, which sum to zero, so
    it falls short by 1 - b + b^2/3 on average (Bartlett, b = S / m; Kiefer and Vogelsang
    2005), and it is itself estimated with about nu = 1.5 m / S degrees of freedom, so the
    error over the sandwich's sigma spreads as Student's t_nu, whose 1-sigma is
    sqrt(nu / (nu - 2)) of it. Both are applied. Returns the covariance and nu."""
    m = g.shape[0]
    Hi = cast(FloatArray, np.linalg.inv(H))
    # delta's efficient score: its score with the part explained by X, Y, Z's removed
    h = g[:, 18] - g[:, :18] @ np.linalg.solve(H[:18, :18], H[:18, 18])
    h = h - h.mean()
    den = float(h @ h)
    rho = float(h[1:] @ h[:-1]) / den if den > 0 and m > 2 else 0.0
    rho = min(max(rho, 0.0), 0.97)
    alpha = 4.0 * rho * rho / ((1.0 - rho) ** 2 * (1.0 + rho) ** 2)
    lag = int(min(math.ceil(1.1447 * (alpha * m) ** (1.0 / 3.0)), m // 4))
    omega = g.T @ g
    for k in range(1, lag + 1):
        G = g[k:].T @ g[:-k]
        omega += (1.0 - k / (lag + 1.0)) * (G + G.T)
    b = (lag + 1.0) / max(m, 1)
    nu = 1.5 / b
    scale = (nu / (nu - 2.0) if nu > 2.0 else math.inf) / (1.0 - b + b * b / 3.0)
    cov = cast(FloatArray, Hi @ omega @ Hi) * scale
    return 0.5 * (cov + cov.T), nu


def refine_with_offset(
    A: FloatArray, B: FloatArray, C: FloatArray, win: Windows, X: FloatArray, Y: FloatArray,
    Z: FloatArray, delta: float, noise: NoiseModel, max_iter: int = 50,
) -> tuple[FloatArray, FloatArray, FloatArray, float, FloatArray, float, FloatArray, bool]:
    """Levenberg-Marquardt on [X, Y, Z, delta] (see the module docstring): returns X, Y, Z,
    delta, H (19x19), the cost, the per-sample r^T S^-1 r and whether it converged. A step
    is judged with the weights of its starting point, as `refine.joint_refine` does."""
    lam = 1e-6
    converged = False
    H, g, cost, L, d2 = _normal(A, B, C, win, X, Y, Z, delta, noise)
    for _ in range(max_iter):
        Hd = np.diag(np.diag(H))
        while True:
            step = cast(FloatArray, np.linalg.solve(H + lam * Hd, -g))
            if not np.all(np.isfinite(step)):
                raise ConvergenceError("time-offset refinement produced non-finite values")
            Xn, Yn, Zn, dn = _update(X, Y, Z, delta, step)
            Bn = shift_b(B, win, dn)
            cost_n = float(np.sum(_whiten(L, residual_vectors(A, Bn, C, Xn, Yn, Zn)) ** 2))
            if cost_n <= cost or lam > 1e8:
                break
            lam *= 10.0
        size = float(np.abs(step).max())
        if cost_n > cost:
            # no descent left: converged when only a rounding-level step (rad, m, s) remained
            converged = size < 1e-9
            break
        X, Y, Z, delta = Xn, Yn, Zn, dn
        lam = max(lam * 0.1, 1e-12)
        H, g, cost, L, d2 = _normal(A, B, C, win, X, Y, Z, delta, noise)
        if size < 1e-11:
            converged = True
            break
    return X, Y, Z, delta, H, cost, d2, converged


def estimate(
    A: FloatArray, B: FloatArray, C: FloatArray, win: Windows, X: FloatArray, Y: FloatArray,
    Z: FloatArray, delta0: float, center: float, max_offset: float, noise: NoiseModel | None,
) -> tuple[Poses, float, FloatArray | None, FloatArray, bool, float, float]:
    """Refine (X, Y, Z, delta) from (X, Y, Z, delta0): returns the poses, delta, the 19x19
    covariance (scaled by the a-posteriori variance factor when ``noise`` is None; the
    sandwich of `correlated_covariance` when the samples' correlation makes it larger), the
    per-sample r^T S^-1 r, whether it converged, how many times the independent-sample
    1-sigma of delta its 1-sigma is (>= 1) and the degrees of freedom of the sandwich (inf
    when the independent-sample figure is used). Raises `DegenerateDataError` when the
    motion does not determine delta, CalibrationError when it leaves [-max, max]."""
    model = noise if noise is not None else DEFAULT_NOISE
    X, Y, Z, delta, H, cost, d2, conv = refine_with_offset(A, B, C, win, X, Y, Z, delta0, model)
    try:
        cov = cast(FloatArray, np.linalg.inv(H))
    except np.linalg.LinAlgError:
        cov = None
    m = A.shape[0]
    if cov is not None and noise is None:
        dof = 6 * m - 19
        cov = cov * (cost / dof) if dof > 0 else None
    inflation, nu = 1.0, math.inf
    if cov is not None and cov[18, 18] > 0:
        # Samples of one smooth motion are not independent: the sandwich says what their
        # correlation costs (never less than the independent-sample figure).
        try:
            hac, hac_nu = correlated_covariance(H, _scores(A, B, C, win, X, Y, Z, delta, model))
        except np.linalg.LinAlgError:
            hac = None
        if hac is not None and hac[18, 18] > cov[18, 18]:
            inflation = math.sqrt(float(hac[18, 18] / cov[18, 18]))
            cov, nu = hac, hac_nu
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
            advice=_DEGENERATE_ADVICE,
        )
    if abs(delta - center) > max_offset:
        raise CalibrationError(
            f"the estimated time offset {1e3 * delta:.1f} ms lies outside time_offset +- max_time_offset "
            f"({1e3 * center:g} +- {1e3 * max_offset:g} ms): raise max_time_offset or check the tracker's clock"
        )
    return (X, Y, Z), delta, cov, d2, conv, inflation, nu


def calibrate_with_offset(
    A: Any, B: Any, C: Any, tracker: Any = None, offsets: Any = None, *, time_offset: float = 0.0,
    estimate_offset: bool = False, max_offset: float = 0.2, **kwargs: Any,
) -> CalibrationResult:
    """`solver.calibrate` (``kwargs``) with the tracker's time offset: known (``time_offset``)
    or estimated from the motion (``estimate_offset``, within +-``max_offset`` s).

    ``tracker``: the samples' tracker windows (m, K, `TRACKER_COLS`, NaN-padded, see
    `stack_windows`) or None; ``offsets``: the offset d_i already removed from each
    sample's tracker stamps (default 0). The result's ``time_offset`` is a `TimeOffset`;
    when estimated, ``joint_covariance`` is the 19x19 of the joint fit and ``covariance``
    its 18x18 block of X, Y, Z (the offset's uncertainty included).
    """
    A, B, C = (np.asarray(T, dtype=float) for T in (A, B, C))
    if A.ndim != 3 or B.shape != A.shape or C.shape != A.shape:
        return calibrate(A, B, C, **kwargs)  # malformed: let calibrate say which and how
    if not (math.isfinite(time_offset) and math.isfinite(max_offset) and max_offset > 0):
        raise InputError(f"time_offset = {time_offset!r}, max_offset = {max_offset!r}: must be finite, max > 0")
    win = None if tracker is None else Windows(tracker, offsets, A.shape[0])
    moving = _moving(win) if win is not None else np.zeros(A.shape[0], dtype=bool)
    if not estimate_offset or not moving.any():
        res = calibrate(A, shift_b(B, win, time_offset), C, **kwargs)
        note = ""
        if estimate_offset:
            note = "unobservable: no sample moves (static samples cannot tell a time offset)"
            res.warnings.append(f"time offset {note}; left at time_offset = {1e3 * time_offset:g} ms")
        res.time_offset = TimeOffset(time_offset, None, False, bool(moving.any()), note)
        return res
    if kwargs.get("method", "joint") != "joint":
        raise InputError("estimating the time offset needs method='joint'")
    assert win is not None
    noise = kwargs.get("noise")
    # Only samples whose window interpolates every offset tried (no extrapolation past its
    # ends, no bracket across a gap) enter the profile; the fit then keeps those whose window
    # interpolates the estimate +- _MARGIN (a choice that follows a shift of the stamps).
    keep = _covered(win, time_offset - max_offset, time_offset + max_offset)
    if not (keep & moving).any():
        raise DegenerateDataError(
            "no moving sample's tracker window covers time_offset +- max_time_offset without a gap",
            advice="keep the marker in the tracker's view while moving, or lower max_time_offset")
    grid, cost = profile(A[keep], B[keep], C[keep], win.subset(keep), max_offset, noise, center=time_offset)
    if not np.isfinite(cost).any():
        raise DegenerateDataError(
            "no time offset in +-max_time_offset gives a solvable fit",
            advice="check the data: the samples are degenerate at every offset tried")
    spread = float(np.nanmax(cost) - np.nanmin(cost))
    if spread < _FLAT_COST:
        raise DegenerateDataError(
            f"the motion does not determine the tracker's time offset (the fit's cost changes by {spread:.2g} "
            "over time_offset +- max_time_offset)", advice=_DEGENERATE_ADVICE)
    k = int(np.argmin(cost))
    if k in (0, grid.size - 1):
        raise CalibrationError(
            f"the fit is best at the edge of time_offset +- max_time_offset ({1e3 * grid[k]:.0f} ms): "
            "the tracker's time offset may be larger; raise max_time_offset or check the clocks"
        )
    delta = float(grid[k])
    if np.isfinite(cost[k - 1]) and np.isfinite(cost[k + 1]):
        # the vertex of the parabola through the three lowest grid points
        den = cost[k - 1] - 2.0 * cost[k] + cost[k + 1]
        if den > 0:
            delta += 0.5 * float(grid[1] - grid[0]) * float(cost[k - 1] - cost[k + 1]) / float(den)
    start: Poses | None = None
    for _ in range(_MAX_RESELECT):
        use = _covered(win, delta - _MARGIN, delta + _MARGIN)
        if start is not None and np.array_equal(use, keep):
            break
        keep = use
        sub = win.subset(keep)
        res = calibrate(A[keep], shift_b(B[keep], sub, delta), C[keep], **kwargs)
        inl = res.inliers
        X0, Y0, Z0 = (res.X, res.Y, res.Z) if start is None else start
        start, delta, cov, d2, conv, inflation, nu = estimate(
            A[keep][inl], B[keep][inl], C[keep][inl], sub.subset(inl), X0, Y0, Z0, delta, time_offset,
            max_offset, noise)
    assert start is not None
    X, Y, Z = start
    rot, trans = residuals(A, shift_b(B, win, delta), C, X, Y, Z)
    inliers = np.zeros(A.shape[0], dtype=bool)
    inliers[np.flatnonzero(keep)[inl]] = True
    assert cov is not None
    out = replace(
        res, X=X, Y=Y, Z=Z, rotation_residuals=rot, translation_residuals=trans, inliers=inliers,
        covariance=cov[:18, :18].copy(), converged=res.converged and conv, warnings=list(res.warnings),
    )
    if not conv:
        out.warnings.append(
            "time-offset refinement stopped without meeting its tolerance (no further descent or 50 iterations)")
    left = int((~keep).sum())
    if left:
        out.warnings.append(
            f"{left} of {A.shape[0]} samples left out of the time-offset fit: their tracker window does not "
            f"interpolate the estimate +- {1e3 * _MARGIN:g} ms (the marker out of view, or the stream's ends)")
    note = ""
    if inflation > _WARN_INFLATION or nu < _WARN_DOF:
        # the data hold fewer independent looks at the offset than samples: say how many
        n_fit = int(inl.sum())
        note = (f"the samples' errors are correlated along the motion: the offset's 1-sigma is "
                f"{inflation:.1f}x what {n_fit} independent samples would give (about "
                f"{max(1, int(n_fit / inflation**2))} independent ones)")
        if nu < _WARN_DOF:
            note += (f", and it rests on about {nu:.0f} independent looks at the offset, too few for more than a "
                     "rough figure (its error may well exceed 3 sigma)")
        note += "; longer, more varied motion pins it down better"
        out.warnings.append(f"time offset: {note}")
    out.time_offset = TimeOffset(delta, math.sqrt(float(cov[18, 18])), True, True, note, grid, cost)
    out.joint_covariance = cov
    return out
