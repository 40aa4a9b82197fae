"""The solver's fast paths equal the plain formulas they replace (issue 12, part 5).

Each fast path (the block-structured normal equations, the gradient-only pass, the
closed-form F~^T F~ and J~^T J~, the product logarithm, the element-wise pose checks) is
compared with the straightforward computation on the same data, away from the solution
(so residuals and their Jacobian terms are not negligible) and with outliers.
"""

from __future__ import annotations

import numpy as np
import pytest

from axbycz_calib.core import observability as obs
from axbycz_calib.core import residuals as res
from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import exp_so3, invert, log_so3, log_so3_product, log_so3_relative, rotation_angle
from axbycz_calib.core.refine import joint_refine, solve_translations
from axbycz_calib.core.validate import check_poses
from axbycz_calib.sim.paper import noise_model, paper_samples


@pytest.fixture(scope="module")
def off():
    """High-noise paper data with 5% gross outliers on B, and X, Y, Z off the truth."""
    d = paper_samples(np.random.default_rng(3), 2500, "high")
    B = d.B.copy()
    bad = np.arange(0, 2500, 20)
    B[bad, :3, :3] = exp_so3(np.random.default_rng(4).normal(size=(bad.size, 3))) @ B[bad, :3, :3]
    B[bad, :3, 3] += 0.05
    X, Y, Z = d.X.copy(), d.Y.copy(), d.Z.copy()
    X[:3, :3] = exp_so3([0.02, -0.03, 0.01]) @ X[:3, :3]
    Y[:3, :3] = exp_so3([-0.01, 0.02, 0.04]) @ Y[:3, :3]
    Z[:3, 3] += [0.004, -0.002, 0.003]
    return d.A, B, d.C, X, Y, Z


def _dense(A, B, C, X, Y, Z, noise, exact):
    """The plain way: whiten the dense (6m x 18) Jacobian and the residuals."""
    r = res.residual_vectors(A, B, C, X, Y, Z)
    J = res.jacobian(A, B, C, X, Y, Z, r if exact else None)
    W = res.whitener(A, B, C, X, Y, Z, noise).apply(np.concatenate([J, r[:, :, None]], axis=2)).reshape(-1, 19)
    N = W.T @ W
    return N[:18, :18], N[:18, 18], (W[:, 18].reshape(-1, 6) ** 2).sum(axis=1)


@pytest.mark.parametrize("exact", [True, False])
def test_normal_equations_equal_dense_jacobian(off, exact):
    A, B, C, X, Y, Z = off
    nm = noise_model("high")
    H, g, d2 = _dense(A, B, C, X, Y, Z, nm, exact)
    ne = res.normal_equations(A, B, C, X, Y, Z, nm, exact=exact)
    assert ne.H is not None
    assert np.abs(ne.H - H).max() < 1e-12 * np.abs(H).max()
    assert np.abs(ne.g - g).max() < 1e-11 * np.abs(g).max()
    assert np.abs(ne.d2 - d2).max() < 1e-11 * d2.max()
    assert np.abs(ne.r - res.residual_vectors(A, B, C, X, Y, Z)).max() == 0.0
    if exact:  # the gradient-only pass (always the exact Jacobian)
        lean = res.normal_equations(A, B, C, X, Y, Z, nm, hessian=False)
        assert lean.H is None
        assert np.abs(lean.g - g).max() < 1e-11 * np.abs(g).max()
        assert np.abs(lean.d2 - d2).max() < 1e-11 * d2.max()


def test_one_sample_information_equals_the_batched_rows(off):
    # One sample (the drift watch fed as samples come) takes a dense 6 x 19 path of its own.
    A, B, C, X, Y, Z = off
    nm = noise_model("high")
    batch = res.sample_information(A[:40], B[:40], C[:40], X, Y, Z, nm)
    one = np.concatenate([res.sample_information(A[i : i + 1], B[i : i + 1], C[i : i + 1], X, Y, Z, nm)
                          for i in range(40)])
    assert np.abs(one - batch).max() < 1e-12 * np.abs(batch).max()
    H, g, d2 = _dense(A[:40], B[:40], C[:40], X, Y, Z, nm, True)
    assert np.abs(one[:, :18, :18].sum(axis=0) - H).max() < 1e-12 * np.abs(H).max()


def test_whitener_transpose_gives_inverse_covariance(off):
    A, B, C, X, Y, Z = off
    nm = noise_model("medium")
    r = res.residual_vectors(A, B, C, X, Y, Z)
    S = res.residual_covariances(A, B, C, X, Y, Z, nm)
    wh = res.whitener(A, B, C, X, Y, Z, nm)
    z = wh.apply_transpose(wh.apply(r))
    ref = np.linalg.solve(S, r[:, :, None])[:, :, 0]
    assert np.abs(z - ref).max() < 1e-9 * np.abs(ref).max()


def test_observability_normals_equal_stacked(off):
    A, B, C, X, Y, Z = off
    RX, RY, RZ = X[:3, :3], Y[:3, :3], Z[:3, :3]
    F, c = obs.stacked_F(A, B, C, RX, RY, RZ)
    F2, c2 = F.reshape(-1, 9), c.reshape(-1)
    FF, Fc = obs.rotation_normal(A, B, C, RX, RY, RZ)
    assert np.abs(FF - F2.T @ F2).max() < 1e-12 * np.abs(FF).max()
    assert np.abs(Fc - F2.T @ c2).max() < 1e-12 * np.abs(Fc).max()
    J, p = obs.stacked_J(A, B, C, RX, RY)
    J2, p2 = J.reshape(-1, 9), p.reshape(-1)
    JJ, Jp = obs.translation_normal(A, B, C, RX, RY)
    assert np.abs(JJ - J2.T @ J2).max() < 1e-12 * np.abs(JJ).max()
    assert np.abs(Jp - J2.T @ p2).max() < 1e-12 * np.abs(Jp).max()


def test_log_product_equals_log_including_half_turns():
    rng = np.random.default_rng(5)
    L = exp_so3(rng.normal(size=(400, 3)))
    v = rng.normal(size=(400, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    ang = np.concatenate([rng.uniform(0, np.pi, 300), np.pi - rng.uniform(0, 1e-5, 50), np.full(50, 1e-9)])
    E = exp_so3(v * ang[:, None])
    M = np.swapaxes(E, 1, 2) @ L  # L M^T = E
    assert np.abs(log_so3_product(L, M) - log_so3(L @ np.swapaxes(M, 1, 2))).max() < 1e-9
    assert np.abs(np.linalg.norm(log_so3_product(L, M), axis=1) - ang).max() < 1e-9
    R0 = L[0]
    R = R0 @ E  # R0^T R = E
    assert np.abs(log_so3_relative(R0, R) - log_so3(np.swapaxes(R0, 0, 1) @ R)).max() < 1e-9


def test_large_data_refinement_reaches_the_fixed_point():
    # m > 2000 reuses H across gradient-only passes: the answer must still be the point
    # where the gradient vanishes (a fresh full pass there gives a rounding-level step).
    d = paper_samples(np.random.default_rng(9), 6000, "high")
    nm = noise_model("high")
    X, Y, Z = solve_translations(d.A, d.B, d.C, d.X[:3, :3], d.Y[:3, :3], d.Z[:3, :3])
    out = joint_refine(d.A, d.B, d.C, X, Y, Z, nm)
    assert out.converged
    ne = res.normal_equations(d.A, d.B, d.C, out.X, out.Y, out.Z, nm)
    assert ne.H is not None
    step = np.linalg.solve(ne.H, -ne.g)
    assert np.abs(step).max() < 1e-9


def test_pose_checks_name_the_first_bad_sample():
    d = paper_samples(np.random.default_rng(1), 50, "low")
    B = d.B.copy()
    B[17, 3, 1] = 1e-6
    with pytest.raises(InputError, match=r"B\[17\] bottom row"):
        check_poses(d.A, B, d.C)
    C = d.C.copy()
    C[23, :3, :3] *= 1.01
    with pytest.raises(InputError, match=r"C\[23\] rotation block is not a rotation"):
        check_poses(d.A, d.B, C)
    A = d.A.copy()
    A[4, :3, :3] = A[4, :3, :3] @ np.diag([1.0, 1.0, -1.0])
    with pytest.raises(InputError, match=r"A\[4\] rotation block.*det = -1"):
        check_poses(A, d.B, d.C)
    A = d.A.copy()
    A[8, :3, :3] *= 1.0 + 1e-6  # tiny drift: projected back, nothing else changes
    out = check_poses(A, d.B, d.C)
    assert np.abs(out[0][8, :3, :3].T @ out[0][8, :3, :3] - np.eye(3)).max() < 1e-12
    assert np.abs(out[0][7] - d.A[7]).max() == 0.0


def test_residuals_equal_the_4x4_products(off):
    A, B, C, X, Y, Z = off
    E = (A @ X @ B) @ invert(Y @ C @ Z)
    rot, trans = res.residuals(A, B, C, X, Y, Z)
    assert np.abs(rot - rotation_angle(E[:, :3, :3])).max() < 1e-12
    assert np.abs(trans - np.linalg.norm(E[:, :3, 3], axis=1)).max() < 1e-12
