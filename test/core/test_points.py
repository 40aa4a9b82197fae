"""Tests of core.points: calibration from a tracker that measures a point.

Noise-free recovery (closed form and refinement), the observability conditions each refused
in one line naming the robot, the statistics against the Cramér-Rao bound, RANSAC.
"""

from __future__ import annotations

import numpy as np
import pytest

import axbycz_calib
from axbycz_calib.core.errors import DegenerateDataError, InputError, NotEnoughSamplesError
from axbycz_calib.core.lie import exp_so3, invert, make_pose, pose_error
from axbycz_calib.core.points import calibrate_points, point_fisher_covariance, point_jacobian, point_residual_vectors
from axbycz_calib.core.points_closed_form import point_closed_form
from axbycz_calib.sim.paper import TRUTH_TABLE_I
from axbycz_calib.sim.points import point_noise_model, point_samples

X0, Y0, Z0 = TRUTH_TABLE_I
Z_TRUE = Z0[:3, 3]


def _random_rotations(rng, m, scale=1.0):
    return exp_so3(rng.standard_normal((m, 3)) * scale)


def _consistent(A, C, z=Z_TRUE, X=X0, Y=Y0):
    """b from A and C: b = X^-1 A^-1 Y C [z; 1]."""
    f = np.einsum("mij,j->mi", C[:, :3, :3], z) + C[:, :3, 3]
    p = f @ Y[:3, :3].T + Y[:3, 3]
    return np.einsum("mij,mj->mi", invert(A @ X), np.c_[p, np.ones(len(p))])[:, :3]


def _generic(rng, m):
    A = make_pose(_random_rotations(rng, m, 0.6), rng.uniform(-0.3, 0.3, (m, 3)) + [0.5, 0.0, 0.4])
    C = make_pose(_random_rotations(rng, m, 0.6), rng.uniform(-0.3, 0.3, (m, 3)) + [0.5, 0.1, 0.4])
    return A, C


def _errors(r, X=X0, Y=Y0, z=Z_TRUE):
    ex, ey = pose_error(r.X, X), pose_error(r.Y, Y)
    return max(ex[0], ex[1], ey[0], ey[1], np.abs(r.z - z).max())


@pytest.mark.parametrize("spread", [0.0, 0.3])
def test_noise_free_recovery_below_1e9(spread):
    d = point_samples(1, 40, None, 0.0, spread)
    X, Y, z = point_closed_form(d.A, d.b, d.C)
    assert max(*pose_error(X, d.X), *pose_error(Y, d.Y), np.abs(z - d.z).max()) < 1e-9
    r = axbycz_calib.calibrate_points(d.A, d.b, d.C)
    assert r.converged and _errors(r, d.X, d.Y, d.z) < 1e-9
    assert r.residuals.shape == (40,) and r.residuals.max() < 1e-9 and r.inliers.all()
    assert r.covariance is not None and r.covariance.shape == (15, 15)
    assert np.allclose(r.Z, make_pose(np.eye(3), d.z))


def test_five_generic_samples_suffice_from_an_initial_value():
    rng = np.random.default_rng(2)
    A, C = _generic(rng, 5)
    b = _consistent(A, C)
    X1 = make_pose(exp_so3([0.05, -0.03, 0.02]) @ X0[:3, :3], X0[:3, 3] + 0.01)
    Y1 = make_pose(exp_so3([-0.02, 0.04, 0.01]) @ Y0[:3, :3], Y0[:3, 3] - 0.02)
    r = calibrate_points(A, b, C, init=(X1, Y1, Z_TRUE + 0.01))
    assert r.converged and _errors(r) < 1e-9 and r.init == "given"
    with pytest.raises(NotEnoughSamplesError, match="at least 5"):
        calibrate_points(A[:4], b[:4], C[:4], init=(X1, Y1, Z_TRUE))
    with pytest.raises(NotEnoughSamplesError, match="closed-form start needs at least 17"):
        calibrate_points(A, b, C)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    A, C = _generic(rng, 7)
    b = _consistent(A, C) + rng.normal(0, 1e-3, (7, 3))
    J = point_jacobian(A, b, C, X0, Y0, Z_TRUE)
    h = 1e-7
    for k in range(15):
        d = np.zeros(15)
        d[k] = h
        Xn = make_pose(exp_so3(d[0:3]) @ X0[:3, :3], X0[:3, 3] + d[3:6])
        Yn = make_pose(exp_so3(d[6:9]) @ Y0[:3, :3], Y0[:3, 3] + d[9:12])
        num = (point_residual_vectors(A, b, C, Xn, Yn, Z_TRUE + d[12:15])
               - point_residual_vectors(A, b, C, X0, Y0, Z_TRUE)) / h
        assert np.abs(num - J[:, :, k]).max() < 1e-5, k


def _refusal(A, b, C):
    with pytest.raises(DegenerateDataError) as ei:
        calibrate_points(A, b, C)
    msg = str(ei.value)
    assert "\n" not in msg and "\n" not in ei.value.advice
    return msg


def test_sensor_robot_still_refused_naming_it():
    rng = np.random.default_rng(4)
    A, C = _generic(rng, 30)
    A[:, :3, :3] = A[0, :3, :3]  # translating only
    msg = _refusal(A, _consistent(A, C), C)
    assert "sensor robot (A) did not rotate" in msg and "translation of the hand-eye X" in msg


def test_sensor_robot_one_axis_refused_naming_it():
    rng = np.random.default_rng(5)
    A, C = _generic(rng, 30)
    A[:, :3, :3] = A[0, :3, :3] @ exp_so3(np.outer(rng.uniform(-1, 1, 30), [0.0, 0.6, 0.8]))
    msg = _refusal(A, _consistent(A, C), C)
    assert "sensor robot's rotations" in msg and "one axis" in msg and "X along that axis" in msg


def test_marker_robot_still_refused_naming_it():
    rng = np.random.default_rng(6)
    A, C = _generic(rng, 30)
    C[:, :3, :3] = C[0, :3, :3]
    msg = _refusal(A, _consistent(A, C), C)
    assert "marker robot (C) did not rotate" in msg and "marker point z" in msg


def test_marker_robot_one_axis_refused_naming_it():
    rng = np.random.default_rng(7)
    A, C = _generic(rng, 30)
    C[:, :3, :3] = C[0, :3, :3] @ exp_so3(np.outer(rng.uniform(-1, 1, 30), [1.0, 0.0, 0.0]))
    msg = _refusal(A, _consistent(A, C), C)
    assert "marker robot's rotations" in msg and "one axis" in msg and "marker point z" in msg


def test_marker_points_on_one_line_leave_y_rotation_undetermined():
    # z = 0 (the marker at the flange origin) and the flange moving along one line: every
    # marker point lies on that line, so Y's rotation about it is not seen.
    rng = np.random.default_rng(8)
    A, C = _generic(rng, 30)
    C[:, :3, 3] = [0.5, 0.1, 0.4] + np.outer(rng.uniform(-0.3, 0.3, 30), [0.0, 0.0, 1.0])
    z = np.zeros(3)
    msg = _refusal(A, _consistent(A, C, z), C)
    assert "do not determine the rotation of Y (robot-robot)" in msg and "marker robot's flange" in msg


def test_tracker_points_on_one_line_leave_x_rotation_undetermined():
    # The tracker sees the marker only along one line: X's rotation about it is not seen.
    rng = np.random.default_rng(9)
    m = 30
    A, C = _generic(rng, m)
    b = np.array([0.1, 0.0, 1.0]) + np.outer(rng.uniform(-0.3, 0.3, m), [0.0, 0.0, 1.0])
    p = np.einsum("mij,mj->mi", A @ X0, np.c_[b, np.ones(m)])[:, :3]
    f = (p - Y0[:3, 3]) @ Y0[:3, :3]  # marker points in the marker base
    C[:, :3, 3] = f - np.einsum("mij,j->mi", C[:, :3, :3], Z_TRUE)
    msg = _refusal(A, b, C)
    assert "do not determine the rotation of X (hand-eye)" in msg


def test_bad_point_arrays_refused_in_one_line():
    d = point_samples(1, 20, None, 0.0)
    with pytest.raises(InputError, match=r"b has shape \(20, 4\), expected \(m, 3\)"):
        calibrate_points(d.A, np.c_[d.b, np.ones(20)], d.C)
    b = d.b.copy()
    b[7, 1] = np.nan
    with pytest.raises(InputError, match=r"b\[7\] contains NaN or inf"):
        calibrate_points(d.A, b, d.C)
    with pytest.raises(InputError, match="b has 19 samples but A has 20"):
        calibrate_points(d.A, d.b[:19], d.C)


def test_paper_configuration_bound_on_t_y_and_the_weak_y_rotation_warning():
    nm = point_noise_model("high", 25e-6)
    t_y = {}
    for spread in (0.0, 0.3):
        tr = []
        for k in range(10):
            d = point_samples(k, 100, None, 0.0, spread)
            cov = point_fisher_covariance(d.A_true, d.b_true, d.C_true, d.X, d.Y, d.z, nm)
            tr.append(np.trace(cov[9:12, 9:12]))
        t_y[spread] = 1e3 * np.sqrt(np.mean(tr))
    # the figures: about 2.4 mm on the paper's 0.1 m sphere, about 0.6 mm over +-0.3 m
    assert 2.0 < t_y[0.0] < 2.8 and 0.5 < t_y[0.3] < 0.7
    d = point_samples(3, 100, "high", 25e-6, 0.0)
    r = calibrate_points(d.A, d.b, d.C, noise=nm)
    assert any("rotation of Y (robot-robot) is weakly determined" in w for w in r.warnings)
    d = point_samples(3, 100, "high", 25e-6, 0.3)
    r = calibrate_points(d.A, d.b, d.C, noise=nm)
    assert not any("weakly determined" in w for w in r.warnings)


def test_noisy_errors_agree_with_the_covariance():
    nm = point_noise_model("high", 1e-4)
    z2 = []
    for k in range(12):
        d = point_samples(100 + k, 100, "high", 1e-4, 0.3)
        r = calibrate_points(d.A, d.b, d.C, noise=nm)
        assert r.converged and not r.warnings
        e = np.concatenate([
            np.linalg.norm(r.X[:3, 3] - d.X[:3, 3], keepdims=True),
            np.linalg.norm(r.Y[:3, 3] - d.Y[:3, 3], keepdims=True),
            np.linalg.norm(r.z - d.z, keepdims=True),
        ])
        s = np.array([r.sigma["X"][1], r.sigma["Y"][1], r.sigma_z])
        z2.append((e / s) ** 2)
    # the squared error over its predicted mean square: 1 on average (12 x 3 draws)
    assert 0.5 < np.mean(z2) < 1.6


def test_ransac_rejects_gross_tracker_outliers():
    d = point_samples(11, 120, "low", 25e-6, 0.3)
    rng = np.random.default_rng(0)
    bad = rng.choice(120, 24, replace=False)
    d.b[bad] += rng.uniform(0.02, 0.2, (24, 1)) * rng.standard_normal((24, 3))
    nm = point_noise_model("low", 25e-6)
    plain = calibrate_points(d.A, d.b, d.C, noise=nm)
    assert any("outliers" in w for w in plain.warnings)
    for noise in (nm, None):
        r = calibrate_points(d.A, d.b, d.C, noise=noise, robust="ransac", seed=1)
        assert not r.inliers[bad].any() and r.inliers.sum() >= 90
        assert pose_error(r.Y, d.Y)[1] < 2e-3 and np.linalg.norm(r.z - d.z) < 1e-3
