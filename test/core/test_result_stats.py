"""The pose and the point solvers' results read their counts and residual statistics from
one place (`core.result_stats.ResidualStats`), with the values of the plain formulas."""

from __future__ import annotations

import numpy as np

from axbycz_calib import CalibrationResult, PointCalibrationResult, calibrate, calibrate_points
from axbycz_calib.core.result_stats import ResidualStats
from axbycz_calib.sim.paper import paper_samples
from axbycz_calib.sim.points import point_noise_model, point_samples


def test_one_definition_of_the_counts_and_statistics():
    for name in ("n_samples", "n_inliers", "rms_translation", "median_translation"):
        assert getattr(CalibrationResult, name) is getattr(PointCalibrationResult, name) is getattr(ResidualStats, name)
    assert CalibrationResult.rms_rotation is ResidualStats.rms_rotation


def test_the_values_are_the_plain_formulas():
    d = paper_samples(np.random.default_rng(2), 60, "high")
    r = calibrate(d.A, d.B, d.C)
    inl = r.inliers
    assert (r.n_samples, r.n_inliers) == (60, int(inl.sum()))
    assert r.rms_rotation == float(np.sqrt(np.mean(r.rotation_residuals[inl] ** 2)))
    assert r.median_translation == float(np.median(r.translation_residuals[inl]))
    p = point_samples(3, 80, "high", 1e-4, 0.3)
    q = calibrate_points(p.A, p.b, p.C, noise=point_noise_model("high", 1e-4))
    inl = q.inliers
    assert (q.n_samples, q.n_inliers) == (80, int(inl.sum()))
    assert q.rms == q.rms_translation == float(np.sqrt(np.mean(q.residuals[inl] ** 2))) > 0
    assert q.median == q.median_translation == float(np.median(q.residuals[inl]))
    assert q.rms_rotation == q.median_rotation == 0.0
