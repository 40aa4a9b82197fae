"""Scoring new samples against a stored calibration: is it still true, and if not, what moved.

Owns the linear-Gaussian model of new residuals at a calibration (X, Y, Z) with covariance
P: r_i = J_i e + n_i, n_i ~ N(0, S_i) (`residuals.residual_covariances`), and the
calibration's own error e ~ N(0, P) COMMON to every sample (a random effect, not a noise
added per sample: with many samples that error would otherwise either be averaged away or
counted m times). Integrating e out gives the whole data set's covariance S + J P J^T,
whose inverse Woodbury's identity reduces to 18x18 algebra on the sums
H = sum J_i^T S_i^-1 J_i, g = sum J_i^T S_i^-1 r_i (`Information`):

    r^T (S + J P J^T)^-1 r = sum r_i^T S_i^-1 r_i - g^T (P^-1 + H)^-1 g.

`verify` is the consistency test (that statistic against chi-square(6m), and the best
single-transform likelihood ratio against chi-square(6)) and the explanation: each of
"X moved", "Y moved", "Z moved" fitted by Gauss-Newton (the moved transform free, the
other two held at the calibration's values, e still integrated out), compared by
likelihood with "nothing moved" and with "all three moved" (chi-square(12) at 99.9 %:
"several"). `repair` refits one transform from new samples with the other two held at
the calibration's values and their uncertainty carried into the new covariance.

Perturbations are the solver's: T -> (Exp(phi) R, t + rho), 18-vector
[phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z] (`refine.retract`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, cast

import numpy as np

from axbycz_calib.core.batch import blocks
from axbycz_calib.core.chi2 import chi2_isf, chi2_sf
from axbycz_calib.core.errors import InputError, NotEnoughSamplesError
from axbycz_calib.core.refine import retract
from axbycz_calib.core.residuals import NoiseModel, normal_equations, sample_information
from axbycz_calib.core.types import FloatArray, Poses

__all__ = [
    "LEVEL",
    "KEYS",
    "Information",
    "information",
    "per_sample_information",
    "chi2_sf",
    "chi2_isf",
    "Verification",
    "verify",
    "Repair",
    "repair",
    "MIN_REPAIR_SAMPLES",
    "check_covariance",
]

#: The test's level: inconsistent when p < 1 - 0.999.
LEVEL = 0.999
KEYS = ("X", "Y", "Z")
_GN_ITER = 20


def check_covariance(P: object) -> FloatArray:
    """P as a finite, symmetric positive definite 18x18 array, else InputError."""
    Q = np.asarray(P, dtype=float)
    if Q.shape != (18, 18) or not np.all(np.isfinite(Q)):
        raise InputError(f"the calibration's covariance must be a finite 18x18 matrix, got shape {Q.shape}")
    Q = 0.5 * (Q + Q.T)
    if np.any(np.diag(Q) <= 0) or np.linalg.eigvalsh(Q / np.sqrt(np.outer(np.diag(Q), np.diag(Q)))).min() <= 0:
        raise InputError("the calibration's covariance is not positive definite")
    out: FloatArray = Q
    return out


class Information(NamedTuple):
    """Sums over samples at one (X, Y, Z): H = sum J^T S^-1 J (18x18), g = sum J^T S^-1 r
    (18), d2 = sum r^T S^-1 r."""

    H: FloatArray
    g: FloatArray
    d2: float


def information(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, noise: NoiseModel) -> Information:
    """`Information` of samples (A, B, C) at `poses` (`residuals.normal_equations`)."""
    ne = normal_equations(A, B, C, *poses, noise)
    assert ne.H is not None
    return Information(ne.H, ne.g, float(ne.d2.sum()))


def per_sample_information(
    A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, noise: NoiseModel
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per sample: H_i = G_i^T G_i (m, 18, 18), g_i = G_i^T y_i (m, 18) and
    d2_i = |y_i|^2 (m,) with y_i = L_i^-1 r_i, G_i = L_i^-1 J_i the whitened residual and
    Jacobian (S_i = L_i L_i^T), block by block."""
    m = A.shape[0]
    H = np.empty((m, 18, 18))
    g = np.empty((m, 18))
    d2 = np.empty(m)
    for sl in blocks(m, 2048):
        H19 = sample_information(A[sl], B[sl], C[sl], *poses, noise)
        H[sl], g[sl], d2[sl] = H19[:, :18, :18], H19[:, :18, 18], H19[:, 18, 18]
    return H, g, d2


def _marginal(info: Information, P: FloatArray) -> tuple[float, FloatArray, FloatArray]:
    """With e ~ N(0, P) integrated out: the statistic r^T (S + J P J^T)^-1 r, and
    J^T W r (18), J^T W J (18x18) for W = (S + J P J^T)^-1 (Woodbury: g - H M g and
    H - H M H with M = (P^-1 + H)^-1 = P (I + H P)^-1)."""
    H, g = info.H, info.g
    M = P @ np.linalg.inv(np.eye(18) + H @ P)
    M = 0.5 * (M + M.T)
    Mg = M @ g
    stat = info.d2 - float(g @ Mg)
    return stat, g - H @ Mg, H - H @ M @ H


def _block(k: int) -> slice:
    return slice(6 * k, 6 * k + 6)


def _moved(poses: Poses, k: int | None, d: FloatArray) -> Poses:
    """`poses` with the step d (6, or 18 when k is None) applied to transform k (or all)."""
    full = np.zeros(18)
    if k is None:
        full[:] = d
    else:
        full[_block(k)] = d
    return retract(*poses, full)


class _Alternative(NamedTuple):
    step: FloatArray  # (6,) or (18,)
    cov: FloatArray  # its covariance
    stat: float  # the marginal statistic at the fitted step


def _fit(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, P: FloatArray, noise: NoiseModel,
         k: int | None) -> _Alternative:
    """Gauss-Newton on the marginal likelihood for the step of transform k (all three
    when None), the others held; e stays integrated out with its prior P."""
    idx = np.arange(18) if k is None else np.arange(6 * k, 6 * k + 6)
    d = np.zeros(idx.size)
    for _ in range(_GN_ITER):
        stat, b, F = _marginal(information(A, B, C, _moved(poses, k, d), noise), P)
        Fk = F[np.ix_(idx, idx)]
        step = -np.linalg.lstsq(Fk, b[idx], rcond=1e-12)[0]
        d = d + step
        if np.abs(step).max() < 1e-10:
            break
    stat, b, F = _marginal(information(A, B, C, _moved(poses, k, d), noise), P)
    cov = cast(FloatArray, np.linalg.pinv(F[np.ix_(idx, idx)], rcond=1e-12))
    return _Alternative(d, cov, stat)


@dataclass(frozen=True)
class Verification:
    """What `verify` says. `moved`: None (consistent), "X", "Y", "Z" or "several";
    `step`: the fitted change of the moved transform [phi, rho] (rad, m) and `step_cov` its
    6x6 covariance (None unless one transform was named); `rotation`, `translation`: its
    size (rad, m) and `rotation_sigma`, `translation_sigma` their 1-sigma (RMS of the error
    norm, as the result file's sigma); `p_value` of the test; `statistic` the marginal
    chi-square of "nothing moved" with `dof` = 6 m; `likelihood_ratios` of X, Y, Z moved
    against nothing moved."""

    consistent: bool
    moved: str | None
    p_value: float
    samples: int
    statistic: float
    dof: int
    likelihood_ratios: dict[str, float]
    step: FloatArray | None = None
    step_cov: FloatArray | None = None
    rotation: float | None = None
    translation: float | None = None
    rotation_sigma: float | None = None
    translation_sigma: float | None = None


def verify(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, P: FloatArray,
           noise: NoiseModel, level: float = LEVEL) -> Verification:
    """Score samples (A, B, C) against a calibration `poses` = (X, Y, Z) with covariance P
    (18x18) under `noise` (see the module docstring). Consistent when p >= 1 - level,
    p the Bonferroni combination min(1, 2 min(p_all, 3 p_best)) of the chi-square(6m)
    test and of the best single transform's likelihood ratio (chi-square(6))."""
    P = check_covariance(P)
    m = int(A.shape[0])
    if m < 1:
        raise NotEnoughSamplesError("no samples to verify the calibration on")
    stat0 = _marginal(information(A, B, C, poses, noise), P)[0]
    dof = 6 * m
    alts = [_fit(A, B, C, poses, P, noise, k) for k in range(3)]
    lr = {key: stat0 - a.stat for key, a in zip(KEYS, alts)}
    best = int(np.argmax([lr[k] for k in KEYS]))
    p_all = chi2_sf(stat0, dof)
    p_best = min(1.0, 3.0 * chi2_sf(lr[KEYS[best]], 6))
    p = min(1.0, 2.0 * min(p_all, p_best))
    if p >= 1.0 - level:
        return Verification(True, None, p, m, stat0, dof, lr)
    if m >= 3:  # all 18 free needs motion between at least three samples
        both = _fit(A, B, C, poses, P, noise, None)
        if alts[best].stat - both.stat > chi2_isf(1.0 - level, 12):
            return Verification(False, "several", p, m, stat0, dof, lr)
    a = alts[best]
    cov = 0.5 * (a.cov + a.cov.T)
    return Verification(
        False, KEYS[best], p, m, stat0, dof, lr, a.step, cov,
        float(np.linalg.norm(a.step[:3])), float(np.linalg.norm(a.step[3:])),
        float(np.sqrt(max(np.trace(cov[:3, :3]), 0.0))), float(np.sqrt(max(np.trace(cov[3:, 3:]), 0.0))),
    )


class Repair(NamedTuple):
    """What `repair` returns: the poses with transform `key` refitted, the new 18x18
    covariance (the other two blocks and their correlation as before, the refitted block
    from the new samples plus the others' uncertainty carried into it), the samples used,
    the Gauss-Newton iterations and whether it converged."""

    poses: Poses
    covariance: FloatArray
    key: str
    samples: int
    iterations: int
    converged: bool


#: Samples a one-transform refit needs: one sample determines X, Y or Z given the other
#: two (six equations, six unknowns); three leave the redundancy that shows a bad one.
MIN_REPAIR_SAMPLES = 3


def repair(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, P: FloatArray, noise: NoiseModel,
           key: str) -> Repair:
    """Refit transform `key` from samples (A, B, C), the other two held at `poses`.

    Weighted Gauss-Newton on sum r_i^T S_i^-1 r_i over the 6 unknowns of `key`. The held
    transforms' error e_o ~ N(0, P_oo) moves the answer by -F^-1 H_ko e_o (F = H_kk),
    so the refitted block's covariance is F^-1 + F^-1 H_ko P_oo H_ok F^-1, with the
    cross-covariance -F^-1 H_ko P_oo to the held ones."""
    if key not in KEYS:
        raise InputError(f"repair: unknown transform {key!r} (X, Y or Z)")
    P = check_covariance(P)
    m = int(A.shape[0])
    need = MIN_REPAIR_SAMPLES
    if m < need:
        raise NotEnoughSamplesError(f"{m} samples after the change: {need - m} more needed to refit {key}")
    k = KEYS.index(key)
    ik = np.arange(6 * k, 6 * k + 6)
    io = np.setdiff1d(np.arange(18), ik)
    d = np.zeros(6)
    converged = False
    it = 0
    for it in range(1, _GN_ITER + 1):  # noqa: B007 - the count is returned
        info = information(A, B, C, _moved(poses, k, d), noise)
        step = -np.linalg.solve(info.H[np.ix_(ik, ik)], info.g[ik])
        d = d + step
        if np.abs(step).max() < 1e-11:
            converged = True
            break
    new = _moved(poses, k, d)
    H = information(A, B, C, new, noise).H
    Finv = np.linalg.inv(H[np.ix_(ik, ik)])
    K = Finv @ H[np.ix_(ik, io)]  # (6, 12)
    Poo = P[np.ix_(io, io)]
    cov = np.array(P, dtype=float)
    cov[np.ix_(ik, ik)] = Finv + K @ Poo @ K.T
    cross = -K @ Poo
    cov[np.ix_(ik, io)] = cross
    cov[np.ix_(io, ik)] = cross.T
    return Repair(new, 0.5 * (cov + cov.T), key, m, it, converged)
