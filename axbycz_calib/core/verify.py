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
[phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z] (`refine.retract`). All of it is written for
a `models.Model` (default `models.POSE`): with `models.POINT` (a tracker that measures a
point) the same over 15 parameters [phi_X, rho_X, phi_Y, rho_Y, dz], 3-dim residuals and
the transforms X, Y, z; the sizes above (18, 6, 12) are then the model's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, cast

import numpy as np

from axbycz_calib.core.batch import blocks
from axbycz_calib.core.chi2 import chi2_isf, chi2_sf, gammaincc, gammaln
from axbycz_calib.core.errors import InputError, NotEnoughSamplesError
from axbycz_calib.core.models import POSE, Model, split_step
from axbycz_calib.core.residuals import NoiseModel
from axbycz_calib.core.types import FloatArray, Poses

__all__ = [
    "LEVEL",
    "KEYS",
    "Information",
    "information",
    "per_sample_information",
    "chi2_sf",
    "chi2_isf",
    "chi2_log_sf",
    "Verification",
    "verify",
    "Repair",
    "repair",
    "MIN_REPAIR_SAMPLES",
    "min_repair_samples",
    "check_covariance",
]

#: The test's level: inconsistent when p < 1 - 0.999.
LEVEL = 0.999
KEYS = POSE.names
_GN_ITER = 20


def chi2_log_sf(S: FloatArray, dof: float | FloatArray) -> FloatArray:
    """log P(chi-square(dof) > S), exact while it does not underflow, else its asymptote
    -S/2 + (dof/2 - 1) log(S/2) - log Gamma(dof/2)."""
    half = 0.5 * np.maximum(S, 1e-300)
    q = gammaincc(0.5 * dof, half)
    if np.all((q > 0.0) & (half < 600.0)):  # the usual case: no asymptote needed
        exact: FloatArray = np.log(q)
        return exact
    with np.errstate(divide="ignore"):
        exact = np.log(q)
    asym = -half + (0.5 * dof - 1.0) * np.log(half) - gammaln(0.5 * dof)
    out: FloatArray = np.where(np.isfinite(exact) & (half < 600.0), exact, asym)
    return out


def check_covariance(P: object, n: int = 18) -> FloatArray:
    """P as a finite, symmetric positive definite n x n array, else InputError."""
    Q = np.asarray(P, dtype=float)
    if Q.shape != (n, n) or not np.all(np.isfinite(Q)):
        raise InputError(f"the calibration's covariance must be a finite {n}x{n} matrix, got shape {Q.shape}")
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


def information(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, noise: NoiseModel,
                model: Model = POSE) -> Information:
    """`Information` of samples (A, B, C) at `poses` (`Model.normal_equations`)."""
    return Information(*model.normal_equations(A, B, C, poses, noise))


def per_sample_information(
    A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, noise: NoiseModel, model: Model = POSE
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per sample: H_i = G_i^T G_i (m, n, n), g_i = G_i^T y_i (m, n) and
    d2_i = |y_i|^2 (m,) with y_i = L_i^-1 r_i, G_i = L_i^-1 J_i the whitened residual and
    Jacobian (S_i = L_i L_i^T), block by block."""
    m, n = A.shape[0], model.dim
    if m <= 2048:  # one block: views of it
        Hn = model.sample_information(A, B, C, poses, noise)
        return Hn[:, :n, :n], Hn[:, :n, n], Hn[:, n, n]
    H = np.empty((m, n, n))
    g = np.empty((m, n))
    d2 = np.empty(m)
    for sl in blocks(m, 2048):
        Hn = model.sample_information(A[sl], B[sl], C[sl], poses, noise)
        H[sl], g[sl], d2[sl] = Hn[:, :n, :n], Hn[:, :n, n], Hn[:, n, n]
    return H, g, d2


def _marginal(info: Information, P: FloatArray) -> tuple[float, FloatArray, FloatArray]:
    """With e ~ N(0, P) integrated out: the statistic r^T (S + J P J^T)^-1 r, and
    J^T W r (n), J^T W J (n x n) for W = (S + J P J^T)^-1 (Woodbury: g - H M g and
    H - H M H with M = (P^-1 + H)^-1 = P (I + H P)^-1)."""
    H, g = info.H, info.g
    M = P @ np.linalg.inv(np.eye(H.shape[0]) + H @ P)
    M = 0.5 * (M + M.T)
    Mg = M @ g
    stat = info.d2 - float(g @ Mg)
    return stat, g - H @ Mg, H - H @ M @ H


def _moved(poses: Poses, k: int | None, d: FloatArray, model: Model) -> Poses:
    """`poses` with the step d (block k's, or all n when k is None) applied to block k (or all)."""
    full = np.zeros(model.dim)
    if k is None:
        full[:] = d
    else:
        full[model.blocks[k].span] = d
    return model.retract(poses, full)


class _Alternative(NamedTuple):
    step: FloatArray  # (block size,) or (n,)
    cov: FloatArray  # its covariance
    stat: float  # the marginal statistic at the fitted step


def _fit(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, P: FloatArray, noise: NoiseModel,
         k: int | None, model: Model) -> _Alternative:
    """Gauss-Newton on the marginal likelihood for the step of block k (all of them
    when None), the others held; e stays integrated out with its prior P."""
    idx = np.arange(model.dim) if k is None else np.arange(model.dim)[model.blocks[k].span]
    d = np.zeros(idx.size)
    for _ in range(_GN_ITER):
        stat, b, F = _marginal(information(A, B, C, _moved(poses, k, d, model), noise, model), P)
        Fk = F[np.ix_(idx, idx)]
        step = -np.linalg.lstsq(Fk, b[idx], rcond=1e-12)[0]
        d = d + step
        if np.abs(step).max() < 1e-10:
            break
    stat, b, F = _marginal(information(A, B, C, _moved(poses, k, d, model), noise, model), P)
    cov = cast(FloatArray, np.linalg.pinv(F[np.ix_(idx, idx)], rcond=1e-12))
    return _Alternative(d, cov, stat)


@dataclass(frozen=True)
class Verification:
    """What `verify` says. `moved`: None (consistent), a block's name ("X", "Y", "Z"; a
    point model's "z") or "several"; `step`: the fitted change of the moved transform
    [phi, rho] (rad, m; a point's z: rho alone) and `step_cov` its covariance (None unless
    one transform was named); `rotation`, `translation`: its size (rad, m; rotation None
    for z) and `rotation_sigma`, `translation_sigma` their 1-sigma (RMS of the error
    norm, as the result file's sigma); `p_value` of the test; `statistic` the marginal
    chi-square of "nothing moved" with `dof` = 6 m (3 m for a point model);
    `likelihood_ratios` of each block moved against nothing moved."""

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


def _best(lr: list[float], dofs: list[int]) -> int:
    """The block whose likelihood ratio is the most significant: the largest one when all
    blocks have the same size, else the smallest p-value."""
    if len(set(dofs)) == 1:
        return int(np.argmax(lr))
    return int(np.argmin(chi2_log_sf(np.array(lr), np.array(dofs, dtype=float))))


def verify(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, P: FloatArray,
           noise: NoiseModel, level: float = LEVEL, model: Model = POSE) -> Verification:
    """Score samples (A, B, C) against a calibration `poses` = (X, Y, Z) with covariance P
    (n x n) under `noise` (see the module docstring). Consistent when p >= 1 - level,
    p the Bonferroni combination min(1, 2 min(p_all, 3 p_best)) of the chi-square(6m)
    test and of the best single transform's likelihood ratio (chi-square(6); the
    model's residual and block sizes in place of the 6s)."""
    P = check_covariance(P, model.dim)
    m = int(A.shape[0])
    if m < 1:
        raise NotEnoughSamplesError("no samples to verify the calibration on")
    stat0 = _marginal(information(A, B, C, poses, noise, model), P)[0]
    dof = model.residual_dim * m
    names = model.names
    alts = [_fit(A, B, C, poses, P, noise, k, model) for k in range(len(names))]
    lr = {key: stat0 - a.stat for key, a in zip(names, alts)}
    best = _best([lr[k] for k in names], [b.size for b in model.blocks])
    blk = model.blocks[best]
    p_all = chi2_sf(stat0, dof)
    p_best = min(1.0, len(names) * chi2_sf(lr[names[best]], blk.size))
    p = min(1.0, 2.0 * min(p_all, p_best))
    if p >= 1.0 - level:
        return Verification(True, None, p, m, stat0, dof, lr)
    if model.residual_dim * m >= model.dim:  # all n free needs as many equations (pose: 3 samples)
        both = _fit(A, B, C, poses, P, noise, None, model)
        if alts[best].stat - both.stat > chi2_isf(1.0 - level, model.dim - blk.size):
            return Verification(False, "several", p, m, stat0, dof, lr)
    a = alts[best]
    cov = 0.5 * (a.cov + a.cov.T)
    rot, trans = split_step(a.step)
    r, t = blk.rotation, blk.translation
    return Verification(
        False, names[best], p, m, stat0, dof, lr, a.step, cov,
        None if rot is None else float(np.linalg.norm(rot)), float(np.linalg.norm(trans)),
        None if r is None else float(np.sqrt(max(np.trace(cov[r, r]), 0.0))),
        float(np.sqrt(max(np.trace(cov[t, t]), 0.0))),
    )


class Repair(NamedTuple):
    """What `repair` returns: the poses with transform `key` refitted, the new n x n
    covariance (the other blocks and their correlation as before, the refitted block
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


def min_repair_samples(model: Model, key: str) -> int:
    """`MIN_REPAIR_SAMPLES` for block `key` of `model`: the samples that determine it
    (`Model.samples_needed`), plus two (a point model's X or Y: 5, its z: 3)."""
    return model.samples_needed(model.block(key).rotation is not None, True) + MIN_REPAIR_SAMPLES - 1


def repair(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, P: FloatArray, noise: NoiseModel,
           key: str, model: Model = POSE) -> Repair:
    """Refit transform `key` from samples (A, B, C), the other two held at `poses`.

    Weighted Gauss-Newton on sum r_i^T S_i^-1 r_i over the unknowns of `key`. The held
    transforms' error e_o ~ N(0, P_oo) moves the answer by -F^-1 H_ko e_o (F = H_kk),
    so the refitted block's covariance is F^-1 + F^-1 H_ko P_oo H_ok F^-1, with the
    cross-covariance -F^-1 H_ko P_oo to the held ones."""
    names = model.names
    if key not in names:
        raise InputError(f"repair: unknown transform {key!r} ({', '.join(names[:-1])} or {names[-1]})")
    P = check_covariance(P, model.dim)
    m = int(A.shape[0])
    need = min_repair_samples(model, key)
    if m < need:
        raise NotEnoughSamplesError(f"{m} samples after the change: {need - m} more needed to refit {key}")
    k = names.index(key)
    ik = np.arange(model.dim)[model.blocks[k].span]
    io = np.setdiff1d(np.arange(model.dim), ik)
    d = np.zeros(ik.size)
    converged = False
    it = 0
    for it in range(1, _GN_ITER + 1):  # noqa: B007 - the count is returned
        info = information(A, B, C, _moved(poses, k, d, model), noise, model)
        step = -np.linalg.solve(info.H[np.ix_(ik, ik)], info.g[ik])
        d = d + step
        if np.abs(step).max() < 1e-11:
            converged = True
            break
    new = _moved(poses, k, d, model)
    H = information(A, B, C, new, noise, model).H
    Finv = np.linalg.inv(H[np.ix_(ik, ik)])
    K = Finv @ H[np.ix_(ik, io)]  # (size, n - size)
    Poo = P[np.ix_(io, io)]
    cov = np.array(P, dtype=float)
    cov[np.ix_(ik, ik)] = Finv + K @ Poo @ K.T
    cross = -K @ Poo
    cov[np.ix_(ik, io)] = cross
    cov[np.ix_(io, ik)] = cross.T
    return Repair(new, 0.5 * (cov + cov.T), key, m, it, converged)
