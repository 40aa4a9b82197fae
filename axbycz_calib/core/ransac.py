"""RANSAC outlier rejection for AXB = YCZ (Section IV-B), used by calibrate(robust="ransac").

Owns the consensus search only; the final fit on the inliers is `solver.calibrate`'s job.

Per draw: a minimal sample of `sample_size` (6, as the paper) distinct samples, a fit with
`fit.quick_fit`, and one vectorized evaluation of the scoring set against it: every sample,
or above `SCORE_SUBSET` samples a random subset of that size drawn once, so that the
search costs the same at any m and only the final classification (below) sees all of them. Draws whose
fit raises or is not finite are skipped (they still count as draws, so the loop ends).
The number of draws adapts as the paper says: with false-alarm rate eps = 1 - confidence
(0.01) and the best inlier ratio w so far, N = log(eps) / log(1 - w^s), capped by
`max_iterations`. The best consensus has the most inliers, ties broken by the smaller sum
of the inliers' normalized residuals. After the loop the best consensus is refitted once
(`fit.checked_fit(method="joint")` on its inliers, after the input checks `calibrate`
makes) and every sample is classified again against that fit; the new set is kept when
it is at least as large (a 6-sample fit is much noisier than the data, so good samples
near the threshold are often misjudged by it). `calibrate(robust="ransac")` then does
the final fit on the inliers.

Inlier tests:
* threshold="chi2" (default): the noise-aware test, d_i^2 = `residuals.mahalanobis` (E_i's
  error against its own covariance propagated from the noise of A, B, C) below the
  chi-square(6) `chi2_quantile`. Fixed thresholds misjudge long lever arms; this does not.
  With noise=None or residuals.DEFAULT_NOISE (or estimate_scale=True) the shape of the
  covariance is `residuals.DEFAULT_NOISE` (or the given noise) and its unknown scale is
  estimated robustly: the first 50 draws are scored by the median of
  d^2 only (least median of squares, valid below 50% outliers); the smallest median fixes
  s^2 = median / median(chi2(6)) times Rousseeuw's small-sample factor (1 + 5/(m - 6))^2,
  those draws are then scored like all later ones, and after the refit s^2 is estimated
  again from the median d^2 of the consensus (an adaptive count never goes below 50 here:
  a contaminated first hypothesis would otherwise inflate the scale and stop the search).
* threshold="fixed": the paper's rule, rotation angle of E_i <= rot_threshold (1.5 deg)
  and translation norm <= trans_threshold (6 mm).

Deterministic for a given seed: all randomness comes from one numpy Generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from axbycz_calib.core.errors import CalibrationError, DegenerateDataError, InputError, NotEnoughSamplesError
from axbycz_calib.core.fit import check_samples, checked_fit, quick_fit
from axbycz_calib.core.residuals import (
    CHI2_6_MEDIAN,
    DEFAULT_NOISE,
    NoiseModel,
    chi2_6_quantile,
    mahalanobis,
    residuals,
)
from axbycz_calib.core.types import BoolArray, FloatArray, IntArray, Poses

__all__ = ["RansacOutcome", "ransac", "SCORE_SUBSET"]

# Draws spent on the least-median-of-squares scale estimate when the noise is unknown:
# with 30% outliers all 50 miss a clean minimal sample with probability 0.2%.
_SCALE_PROBE = 50
#: Above this many samples the hypotheses are scored on a random subset of this size:
#: its inlier fraction is within about 1 % (one standard error) of the whole set's, which
#: ranks hypotheses and fixes the scale as well as all samples would.
SCORE_SUBSET = 2000


@dataclass(frozen=True)
class RansacOutcome:
    """Result of `ransac`.

    inliers: (m,) bool mask of the consensus set. iterations: minimal samples drawn.
    fit: (X, Y, Z) the inliers were last classified against. statistic: (m,) normalized
    residual of every sample against `fit` (inlier iff <= 1). scale: the noise scale
    factor used (1.0 unless it was estimated, noise=None with threshold="chi2").
    """

    inliers: BoolArray
    iterations: int
    fit: Poses | None = field(default=None, repr=False)
    statistic: FloatArray | None = field(default=None, repr=False)
    scale: float = 1.0


def _required_draws(w: float, s: int, eps: float) -> float:
    """Draws needed so that P(no all-inlier sample) <= eps, inlier ratio w: log eps / log(1 - w^s)."""
    ws = w**s
    if ws >= 1.0:
        return 0.0
    if ws <= 0.0:
        return math.inf
    return math.log(eps) / math.log1p(-ws)


def ransac(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    *,
    noise: NoiseModel | None = None,
    threshold: str = "chi2",
    rot_threshold: float = math.radians(1.5),
    trans_threshold: float = 0.006,
    chi2_quantile: float = 0.999,
    confidence: float = 0.99,
    sample_size: int = 6,
    seed: int | np.random.Generator | None = None,
    max_iterations: int = 2000,
    estimate_scale: bool | None = None,
) -> RansacOutcome:
    """Section IV-B RANSAC on validated pose arrays A, B, C (m, 4, 4); see the module doc.

    noise: a `residuals.NoiseModel` (per-axis 1-sigma of A, B, C) for the chi-square test, or
    None to estimate its scale. estimate_scale: None (default) estimates the scale when
    noise is None or is `residuals.DEFAULT_NOISE` itself (what calibrate passes when the user
    gave no noise: only its ratios are meant); True takes any `noise` as the shape only
    and estimates the scale anyway; False trusts the given sigmas as they are.
    Raises NotEnoughSamplesError when m < sample_size, DegenerateDataError when no
    minimal sample gives a finite fit, InputError for bad options.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    m = A.shape[0]
    s = int(sample_size)
    if threshold not in ("chi2", "fixed"):
        raise InputError(f"ransac: threshold must be 'chi2' or 'fixed', got {threshold!r}")
    if not 0.0 < confidence < 1.0:
        raise InputError(f"ransac: confidence must be in (0, 1), got {confidence!r}")
    if not 0.0 < chi2_quantile < 1.0:
        raise InputError(f"ransac: chi2_quantile must be in (0, 1), got {chi2_quantile!r}")
    if s < 3:
        raise InputError(f"ransac: sample_size must be >= 3, got {sample_size!r}")
    if not (rot_threshold > 0 and trans_threshold > 0):
        raise InputError("ransac: rot_threshold and trans_threshold must be positive")
    if max_iterations < 1:
        raise InputError(f"ransac: max_iterations must be >= 1, got {max_iterations!r}")
    if m < s:
        raise NotEnoughSamplesError(
            f"ransac: {m} samples, the minimal sample alone needs {s}"
        )
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    eps = 1.0 - confidence

    if estimate_scale is None:
        # calibrate(noise=None) passes DEFAULT_NOISE, which by its own definition only sets
        # the relative weights: its absolute sigmas are a guess, so the scale is estimated.
        estimate_scale = noise is None or noise is DEFAULT_NOISE
    estimate_scale = bool(estimate_scale) and threshold == "chi2"
    # The scoring set: every sample, or a random subset of SCORE_SUBSET (sorted indices).
    sub: IntArray | None = np.sort(rng.choice(m, size=SCORE_SUBSET, replace=False)) if m > SCORE_SUBSET else None
    As, Bs, Cs = (A, B, C) if sub is None else (A[sub], B[sub], C[sub])
    n = As.shape[0]
    if threshold == "chi2":
        model = DEFAULT_NOISE if noise is None else noise
        q = chi2_6_quantile(chi2_quantile)

        def statistic(hyp: Poses, full: bool = False) -> FloatArray:
            # d^2 / q: inlier iff <= 1 (times the scale factor when it is estimated)
            a, b, c = (A, B, C) if full else (As, Bs, Cs)
            with np.errstate(all="ignore"):
                st = mahalanobis(a, b, c, *hyp, model) / q
            return np.where(np.isfinite(st), st, np.inf)
    else:
        model = None
        q = 1.0

        def statistic(hyp: Poses, full: bool = False) -> FloatArray:
            a, b, c = (A, B, C) if full else (As, Bs, Cs)
            with np.errstate(all="ignore"):
                rot, trans = residuals(a, b, c, *hyp)
                st = np.maximum(rot / rot_threshold, trans / trans_threshold)
            return np.where(np.isfinite(st), st, np.inf)

    def fit(idx: IntArray) -> Poses | None:
        try:
            with np.errstate(all="ignore"):
                X, Y, Z = quick_fit(As[idx], Bs[idx], Cs[idx])
        except (CalibrationError, np.linalg.LinAlgError, ValueError, FloatingPointError):
            return None
        if not (np.isfinite(X).all() and np.isfinite(Y).all() and np.isfinite(Z).all()):
            return None
        return X, Y, Z

    def refit(mask: BoolArray) -> Poses | None:
        # The consensus is refitted by the full solver (joint, covariance-weighted; the
        # noise scale does not change its estimate), not by quick_fit: that one is for
        # minimal samples only.
        try:
            with np.errstate(all="ignore"):
                f = checked_fit(*check_samples(As[mask], Bs[mask], Cs[mask]), "joint", "auto", model)[0]
        except CalibrationError:
            return None
        return f.X, f.Y, f.Z

    # With an unknown scale, the first `probe` draws only look for the least median of
    # squares; their best median fixes the scale, then the search goes on as usual.
    probe = min(max_iterations, _SCALE_PROBE) if estimate_scale else 0
    probed: list[tuple[Poses, FloatArray]] = []
    scale_known = not estimate_scale
    best_med = math.inf
    scale2 = 1.0
    best_key = (-1, math.inf)  # (inlier count, sum of inliers' statistic)
    best_fit: Poses | None = None
    best_stat: FloatArray | None = None
    needed = float(max_iterations)

    def consider(hyp: Poses, st: FloatArray) -> None:
        nonlocal best_key, best_fit, best_stat, needed
        inl = st <= 1.0
        key = (int(inl.sum()), float(st[inl].sum()))
        if key[0] > best_key[0] or (key[0] == best_key[0] and key[1] < best_key[1]):
            best_key, best_fit, best_stat = key, hyp, st
            needed = min(needed, max(_required_draws(key[0] / n, s, eps), probe))

    draws = 0
    while draws < needed and draws < max_iterations:
        draws += 1
        idx = rng.choice(n, size=s, replace=False)
        hyp = fit(idx)
        if hyp is not None:
            st = statistic(hyp)
            if np.isfinite(st).any():
                if scale_known:
                    consider(hyp, st / scale2)
                else:
                    probed.append((hyp, st))
                    best_med = min(best_med, float(np.median(st)))
        if not scale_known and draws >= probe and probed:
            # d^2 was divided by q; the median of chi2(6) in those units is CHI2_6_MEDIAN / q
            scale2 = max(best_med / (CHI2_6_MEDIAN / q) * _scale_factor(n, s) ** 2, 1e-300)
            scale_known = True
            for hyp, st in probed:
                consider(hyp, st / scale2)

    if best_fit is None or best_stat is None:
        raise DegenerateDataError(
            f"ransac: none of {draws} minimal samples of {s} gave a finite fit",
            advice="the samples do not determine X, Y, Z: vary both robots' orientations about several axes",
        )
    inliers: BoolArray = best_stat <= 1.0  # of the scoring set
    refitted = False

    # One refit on the consensus and a second classification of every sample (see the
    # module doc); with an estimated scale, the scale is estimated again from the refit's
    # inliers.
    if inliers.sum() >= s:
        hyp = refit(inliers)
        if hyp is not None:
            raw = statistic(hyp, full=True)
            raw_s = raw if sub is None else raw[sub]
            new2 = scale2
            if estimate_scale and np.isfinite(raw_s[inliers]).all():
                new2 = max(float(np.median(raw_s[inliers])) / (CHI2_6_MEDIAN / q), 1e-300)
            if (raw_s / new2 <= 1.0).sum() >= inliers.sum() or estimate_scale:
                best_fit, best_stat, scale2, refitted = hyp, raw / new2, new2, True
    if not refitted and sub is not None:  # the best hypothesis, judged on every sample
        best_stat = statistic(best_fit, full=True) / scale2
    inliers = best_stat <= 1.0

    return RansacOutcome(
        inliers=inliers,
        iterations=draws,
        fit=best_fit,
        statistic=best_stat,
        scale=float(math.sqrt(scale2)),
    )


def _scale_factor(m: int, s: int) -> float:
    """Rousseeuw & Leroy's small-sample correction of the LMedS scale, 1 + 5 / (m - s)."""
    return 1.0 + 5.0 / max(m - s, 1)
