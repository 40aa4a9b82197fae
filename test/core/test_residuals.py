"""core.residuals: the residual is zero at the truth, its angle and norm are those of E (eq. 71),
and `jacobian` is the derivative of `residual_vectors` under the documented perturbation
(Exp(phi) R, t + rho), checked against central finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from axbycz_calib.core.lie import exp_so3, invert, make_pose, rotation_angle
from axbycz_calib.core.residuals import b_from, jacobian, residual_vectors, residuals


def _pose(rng: np.random.Generator, angle: float | None = None) -> np.ndarray:
    r = rng.normal(size=3)
    if angle is not None:
        r *= angle / np.linalg.norm(r)
    return make_pose(exp_so3(r), rng.uniform(-0.5, 0.5, 3))


def _data(m: int = 12, seed: int = 0):
    rng = np.random.default_rng(seed)
    X, Y, Z = _pose(rng), _pose(rng), _pose(rng)
    A = np.stack([_pose(rng) for _ in range(m)])
    C = np.stack([_pose(rng) for _ in range(m)])
    return A, b_from(A, C, X, Y, Z), C, X, Y, Z


def _perturb(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, :3] = exp_so3(d[:3]) @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + d[3:]
    return out


def test_zero_at_the_truth():
    A, B, C, X, Y, Z = _data()
    rot, trans = residuals(A, B, C, X, Y, Z)
    assert rot.max() < 1e-7 and trans.max() < 1e-12  # arccos-free angle: ~1e-8 at most
    assert np.abs(residual_vectors(A, B, C, X, Y, Z)).max() < 1e-12


def test_angle_and_norm_are_those_of_E():
    A, B, C, X, Y, Z = _data(seed=1)
    rng = np.random.default_rng(5)
    X2 = _perturb(X, rng.normal(0.0, 0.2, 6))  # a wrong X: residuals of ~0.3 rad, ~0.2 m
    r = residual_vectors(A, B, C, X2, Y, Z)
    rot, trans = residuals(A, B, C, X2, Y, Z)
    assert rot.min() > 1e-3
    np.testing.assert_allclose(rot, np.linalg.norm(r[:, :3], axis=1), rtol=1e-10, atol=1e-13)
    # the translation of E = (A X B)(Y C Z)^-1 (eq. 71, 73), from the 4x4 products
    E = (A @ X2 @ B) @ invert(Y @ C @ Z)
    np.testing.assert_allclose(trans, np.linalg.norm(E[:, :3, 3], axis=1), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(rot, rotation_angle(E[:, :3, :3]), rtol=1e-9)


@pytest.mark.parametrize("seed", [2, 3])
def test_jacobian_matches_finite_differences(seed):
    A, B, C, X, Y, Z = _data(m=8, seed=seed)
    rng = np.random.default_rng(seed + 10)
    # away from the solution, so the rotation rows' J_l^-1 and R_E matter
    X, Y, Z = (_perturb(T, rng.normal(0.0, 0.3, 6)) for T in (X, Y, Z))
    r = residual_vectors(A, B, C, X, Y, Z)
    J = jacobian(A, B, C, X, Y, Z, r=r)
    assert J.shape == (8, 6, 18)
    h = 1e-6
    num = np.zeros_like(J)
    for k in range(18):
        d = np.zeros(18)
        d[k] = h
        plus = [_perturb(T, d[6 * j: 6 * j + 6]) for j, T in enumerate((X, Y, Z))]
        minus = [_perturb(T, -d[6 * j: 6 * j + 6]) for j, T in enumerate((X, Y, Z))]
        num[:, :, k] = (residual_vectors(A, B, C, *plus) - residual_vectors(A, B, C, *minus)) / (2 * h)
    assert np.abs(J - num).max() < 1e-6 * max(1.0, np.abs(num).max())
    # without r the rotation rows are those at r = 0: wrong away from the solution
    J0 = jacobian(A, B, C, X, Y, Z)
    assert np.abs(J0[:, :3] - num[:, :3]).max() > 1e-3
    np.testing.assert_allclose(J0[:, 3:], J[:, 3:], atol=1e-12)  # translation rows agree
