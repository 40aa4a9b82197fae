"""Cross-validation (Section IV-C): held-out errors near the noise level, reproducible."""

from __future__ import annotations

import numpy as np
import pytest

from axbycz_calib import cross_validate
from axbycz_calib.core.errors import InputError, NotEnoughSamplesError
from axbycz_calib.core.lie import exp_so3, make_pose
from axbycz_calib.core.residuals import residuals
from axbycz_calib.sim import paper as simulate


@pytest.fixture(scope="module")
def data():
    return simulate.paper_samples(np.random.default_rng(9), 40, "low")


def test_held_out_errors_near_noise_level(data):
    d = data
    cv = cross_validate(d.A, d.B, d.C, folds=5, repeats=2, seed=0, noise=simulate.noise_model("low"))
    # the residuals of E_i at the true X, Y, Z are the noise level itself
    rot0, trans0 = residuals(d.A, d.B, d.C, d.X, d.Y, d.Z)
    assert 0.9 < cv.median_rotation / np.median(rot0) < 1.5
    assert 0.9 < cv.median_translation / np.median(trans0) < 1.5
    assert cv.rotation.shape == (2, 40) and cv.translation.shape == (2, 40)
    assert np.all(np.isfinite(cv.rotation)) and np.all(cv.translation > 0)
    assert cv.repeat_median_rotation.shape == (2,)
    # every sample held out once per repeat, folds of 8
    for r in range(2):
        assert sorted(np.bincount(cv.fold_of[r])) == [8] * 5
    assert cv.median_rotation == pytest.approx(np.median(cv.rotation))
    assert "5-fold x 2" in cv.summary()


def test_same_seed_same_result(data):
    d = data
    a = cross_validate(d.A, d.B, d.C, folds=4, repeats=1, seed=5, method="paper")
    b = cross_validate(d.A, d.B, d.C, folds=4, repeats=1, seed=5, method="paper")
    assert np.array_equal(a.rotation, b.rotation) and np.array_equal(a.fold_of, b.fold_of)


def test_ransac_runs_on_training_folds_only():
    rng = np.random.default_rng(12)
    d = simulate.paper_samples(rng, 50, "low")
    bad = np.zeros(50, dtype=bool)
    bad[rng.choice(50, 10, replace=False)] = True
    B = d.B.copy()
    B[bad] = make_pose(exp_so3(rng.normal(size=(10, 3)) * 0.3), rng.normal(size=(10, 3)) * 0.05) @ B[bad]
    nm = simulate.noise_model("low")
    plain = cross_validate(d.A, B, d.C, folds=5, repeats=1, seed=1, noise=nm)
    robust = cross_validate(d.A, B, d.C, folds=5, repeats=1, seed=1, noise=nm, robust="ransac")
    rot0, trans0 = residuals(d.A, d.B, d.C, d.X, d.Y, d.Z)
    # clean held-out samples are predicted at the noise level once outliers are rejected
    assert np.median(robust.translation[0, ~bad]) < 1.5 * np.median(trans0)
    assert np.median(plain.translation[0, ~bad]) > 2.0 * np.median(robust.translation[0, ~bad])
    # the held-out outliers are still scored (not dropped): they stay gross
    assert np.min(robust.translation[0, bad]) > 5 * np.median(trans0)


def test_bad_arguments(data):
    d = data
    with pytest.raises(InputError, match="folds"):
        cross_validate(d.A, d.B, d.C, folds=1)
    with pytest.raises(InputError, match="repeats"):
        cross_validate(d.A, d.B, d.C, folds=5, repeats=0)
    with pytest.raises(NotEnoughSamplesError, match="folds"):
        cross_validate(d.A[:3], d.B[:3], d.C[:3], folds=5)
    with pytest.raises(InputError):
        cross_validate(d.A[:, :3], d.B, d.C)
