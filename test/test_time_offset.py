"""Issue 11: the tracker's time offset as a 19th unknown (core.time_offset), its parameters,
and its path through the samples (sync's motion fit, the store, the pipeline)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from axbycz_calib.core.errors import DegenerateDataError
from axbycz_calib.core.lie import exp_so3, pose_error
from axbycz_calib.core.time_offset import MOTION_COLS, calibrate_with_offset, shift_b
from axbycz_calib.sim.paper import TRUTH_TABLE_I, paper_samples


def _moving_data(m: int, delta: float, seed: int = 3, applied: float = 0.0):
    """Noise-free samples whose tracker poses are late by `delta` along random motions that
    obey the motion records exactly (rates up to ~30 deg/s and 0.2 m/s)."""
    rng = np.random.default_rng(seed)
    d = paper_samples(rng, m, None)
    M = np.zeros((m, MOTION_COLS))
    M[:, 0:3] = rng.uniform(-0.3, 0.3, (m, 3))
    M[:, 3:6] = rng.uniform(-0.12, 0.12, (m, 3))
    M[:, 6:9] = rng.uniform(-0.2, 0.2, (m, 3))
    M[:, 9:12] = rng.uniform(-0.1, 0.1, (m, 3))
    M[:, 12:16] = [1e-3, 1e-4, 1e-2, 1e-3]
    M[:, 16] = applied
    e = delta - applied
    # The tracker pose at stamp t is the truth at t - e: undo the shift of the record.
    B = d.B.copy()
    B[:, :3, :3] = d.B[:, :3, :3] @ exp_so3(-(e * M[:, 0:3] + e * e * M[:, 6:9]))
    B[:, :3, 3] = d.B[:, :3, 3] - (e * M[:, 3:6] + e * e * M[:, 9:12])
    return d.A, B, d.C, M


def test_shift_b_undoes_the_late_stamps():
    A, B, C, M = _moving_data(20, 0.05)
    from axbycz_calib.core.residuals import b_from

    Bt = b_from(A, C, *TRUTH_TABLE_I)
    assert np.abs(shift_b(B, M, 0.05) - Bt).max() < 1e-12
    assert np.abs(shift_b(B, M, 0.0) - Bt).max() > 1e-3


@pytest.mark.parametrize("delta", [0.063, -0.0417])
def test_noise_free_moving_data_recover_delta_and_xyz(delta):
    A, B, C, M = _moving_data(60, delta)
    res = calibrate_with_offset(A, B, C, M, estimate_offset=True, max_offset=0.2)
    to = res.time_offset
    assert to is not None and to.estimated and to.observable
    assert abs(to.value - delta) < 1e-6
    for T, T0 in zip((res.X, res.Y, res.Z), TRUTH_TABLE_I):
        er, et = pose_error(T, T0)
        assert er < 1e-9 and et < 1e-9
    assert res.joint_covariance is not None and res.joint_covariance.shape == (19, 19)
    assert to.grid is not None and to.cost is not None and to.grid.size == to.cost.size
    # the profile's lowest grid point is next to the truth
    assert abs(to.grid[int(np.argmin(to.cost))] - delta) <= 0.02


def test_offset_already_removed_at_the_source_is_accounted_for():
    A, B, C, M = _moving_data(60, 0.07, applied=0.05)
    res = calibrate_with_offset(A, B, C, M, time_offset=0.05, estimate_offset=True, max_offset=0.2)
    assert abs(res.time_offset.value - 0.07) < 1e-6


def test_static_samples_leave_delta_fixed_and_say_unobservable():
    d = paper_samples(np.random.default_rng(5), 40, None)
    M = np.full((40, MOTION_COLS), np.nan)  # still-window averages carry no motion
    res = calibrate_with_offset(d.A, d.B, d.C, M, time_offset=0.031, estimate_offset=True)
    to = res.time_offset
    assert to.value == 0.031 and to.sigma is None and not to.estimated and not to.observable
    assert "unobservable" in to.note
    assert any("unobservable" in w for w in res.warnings)
    for T, T0 in zip((res.X, res.Y, res.Z), TRUTH_TABLE_I):
        assert pose_error(T, T0)[0] < 1e-9


def test_uniform_motion_is_degenerate_in_plain_words():
    # One constant body rate of B for every sample: the shift is a constant right factor
    # of B, which Z absorbs: the offset is not determined.
    A, B, C, M = _moving_data(60, 0.0)
    M[:, 0:12] = M[0, 0:12]
    M[:, 3:6] = 0.0  # constant body rate (no translation rate in the tracker frame)
    M[:, 9:12] = 0.0
    with pytest.raises(DegenerateDataError) as ei:
        calibrate_with_offset(A, B, C, M, estimate_offset=True, max_offset=0.2)
    assert "time offset" in str(ei.value) and "faster" in ei.value.advice
    assert "\n" not in str(ei.value)


def test_motion_of_wrong_shape_is_refused():
    A, B, C, M = _moving_data(10, 0.0)
    from axbycz_calib.core.errors import InputError

    with pytest.raises(InputError, match="motion has shape"):
        calibrate_with_offset(A, B, C, M[:, :5], estimate_offset=True)
    assert math.isfinite(float(M.sum()))
