"""RANSAC (Section IV-B): gross outliers found, truth recovered, deterministic per seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from axbycz_calib import DEFAULT_NOISE, calibrate
from axbycz_calib.core.errors import InputError, NotEnoughSamplesError
from axbycz_calib.core.lie import exp_so3, make_pose, pose_error
from axbycz_calib.core.ransac import RansacOutcome, ransac
from axbycz_calib.sim import paper as simulate


def _with_outliers(seed: int, m: int, level: str, fraction: float):
    """Paper-protocol samples with `fraction` of B replaced by gross errors (~17 deg, ~5 cm)."""
    rng = np.random.default_rng(seed)
    d = simulate.paper_samples(rng, m, level)
    k = int(round(fraction * m))
    bad = np.zeros(m, dtype=bool)
    bad[rng.choice(m, k, replace=False)] = True
    B = d.B.copy()
    B[bad] = make_pose(exp_so3(rng.normal(size=(k, 3)) * 0.3), rng.normal(size=(k, 3)) * 0.05) @ B[bad]
    return d, B, bad


def _errors(est, true):
    rot, trans = pose_error(est, true)
    return math.degrees(float(rot)), 1e3 * float(trans)


@pytest.fixture(scope="module")
def contaminated():
    return _with_outliers(101, 60, "low", 0.30)


def test_chi2_flags_outliers_and_keeps_inliers(contaminated):
    d, B, bad = contaminated
    out = ransac(d.A, B, d.C, noise=simulate.noise_model("low"), seed=0)
    assert isinstance(out, RansacOutcome)
    assert (~out.inliers[bad]).mean() >= 0.95
    assert out.inliers[~bad].mean() >= 0.95
    assert 1 <= out.iterations < 500


def test_calibrate_with_ransac_recovers_truth(contaminated):
    d, B, bad = contaminated
    res = calibrate(d.A, B, d.C, robust="ransac", noise=simulate.noise_model("low"), seed=3)
    assert (~res.inliers[bad]).mean() >= 0.95
    for est, true in zip((res.X, res.Y, res.Z), (d.X, d.Y, d.Z)):
        rot_deg, trans_mm = _errors(est, true)
        assert rot_deg < 0.1 and trans_mm < 1.0
    # without RANSAC the same data are far off: the test above is not vacuous
    plain = calibrate(d.A, B, d.C, noise=simulate.noise_model("low"))
    assert max(_errors(plain.Y, d.Y)[1], _errors(plain.X, d.X)[1]) > 1.0


@pytest.mark.parametrize("kw", [{"threshold": "fixed"}, {"noise": None}])
def test_fixed_thresholds_and_unknown_scale(contaminated, kw):
    d, B, bad = contaminated
    args = {"noise": simulate.noise_model("low"), **kw}
    out = ransac(d.A, B, d.C, seed=1, **args)
    assert (~out.inliers[bad]).mean() >= 0.95
    assert out.inliers[~bad].mean() >= 0.9


def test_unknown_scale_estimates_the_noise_scale(contaminated):
    d, B, _ = contaminated
    true = simulate.noise_model("low")
    out = ransac(d.A, B, d.C, noise=true, estimate_scale=True, seed=2)
    assert 0.6 < out.scale < 1.6  # the true sigmas were given as the shape: scale ~ 1
    out_default = ransac(d.A, B, d.C, noise=None, seed=2)
    assert out_default.scale < 1.0  # low noise is below DEFAULT_NOISE
    assert out_default.scale != pytest.approx(out.scale)


def test_same_seed_same_result(contaminated):
    d, B, _ = contaminated
    nm = simulate.noise_model("low")
    a = ransac(d.A, B, d.C, noise=nm, seed=42)
    b = ransac(d.A, B, d.C, noise=nm, seed=42)
    assert a.iterations == b.iterations
    assert np.array_equal(a.inliers, b.inliers)
    ra = calibrate(d.A, B, d.C, robust="ransac", noise=nm, seed=7)
    rb = calibrate(d.A, B, d.C, robust="ransac", noise=nm, seed=7)
    assert np.array_equal(ra.X, rb.X) and np.array_equal(ra.inliers, rb.inliers)


def test_adaptive_count_stops_early_without_outliers():
    d = simulate.paper_samples(np.random.default_rng(5), 40, "low")
    out = ransac(d.A, d.B, d.C, noise=simulate.noise_model("low"), seed=0)
    assert out.inliers.mean() >= 0.95
    # w ~ 1: N = log(0.01) / log(1 - w^6) is a handful of draws, far below max_iterations
    assert out.iterations <= 10


def test_bad_arguments(contaminated):
    d, B, _ = contaminated
    nm = simulate.noise_model("low")
    with pytest.raises(NotEnoughSamplesError, match="needs 6"):
        ransac(d.A[:5], B[:5], d.C[:5], noise=nm)
    with pytest.raises(InputError, match="threshold"):
        ransac(d.A, B, d.C, noise=nm, threshold="huber")
    with pytest.raises(InputError, match="confidence"):
        ransac(d.A, B, d.C, noise=nm, confidence=1.0)


def test_calibrate_without_noise_estimates_the_scale():
    """calibrate(noise=None) hands DEFAULT_NOISE to RANSAC as a shape: at high noise (well
    above DEFAULT_NOISE's sigmas) good samples must not be rejected for its small sigmas."""
    d, B, bad = _with_outliers(202, 60, "high", 0.25)
    res = calibrate(d.A, B, d.C, robust="ransac", seed=0)
    assert (~res.inliers[bad]).mean() >= 0.95
    assert res.inliers[~bad].mean() >= 0.9
    trusted = ransac(d.A, B, d.C, noise=DEFAULT_NOISE, estimate_scale=False, seed=0, max_iterations=60)
    assert trusted.inliers[~bad].mean() < res.inliers[~bad].mean()  # taken literally, it rejects good data


@pytest.mark.parametrize("level, kw", [("high", {}), ("low", {"threshold": "fixed"})])
def test_large_sets_are_scored_on_a_subset_and_classified_once(monkeypatch, level, kw):
    """Above SCORE_SUBSET samples the search scores its hypotheses on a subset: every
    sample is evaluated once (the final classification), however many draws it took; the
    outliers are still found and the good samples kept."""
    from axbycz_calib.core import ransac as ransac_mod

    m = 4 * ransac_mod.SCORE_SUBSET
    d, B, bad = _with_outliers(303, m, level, 0.10)
    rows: list[int] = []
    name = "residuals" if kw else "mahalanobis"
    real = getattr(ransac_mod, name)

    def counted(a, *args):
        rows.append(a.shape[0])
        return real(a, *args)

    monkeypatch.setattr(ransac_mod, name, counted)
    out = ransac(d.A, B, d.C, seed=0, **kw)
    assert out.inliers.shape == (m,) and out.statistic.shape == (m,)
    assert rows.count(m) == 1, rows.count(m)  # was one per draw (51 here)
    assert len(rows) > 3 and max(rows[:-1]) == ransac_mod.SCORE_SUBSET
    assert (~out.inliers[bad]).mean() >= 0.99
    assert out.inliers[~bad].mean() >= 0.99
