"""The AXB = YCZ solver: exactness, invariances, degeneracy (Lemmas 1-5), input checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from axbycz_calib import (
    CalibrationError,
    DegenerateDataError,
    InputError,
    NotEnoughSamplesError,
    calibrate,
)
from axbycz_calib.core import closed_form
from axbycz_calib.core.lie import exp_so3, invert, make_pose, pose_error, rotation_angle
from axbycz_calib.core.residuals import b_from, fisher_covariance, mahalanobis, residual_covariances
from axbycz_calib.sim.paper import TRUTH_TABLE_I, noise_model, paper_samples

TRUTH = TRUTH_TABLE_I


def _errors(result, truth=TRUTH):
    rot, tr = pose_error(np.stack((result.X, result.Y, result.Z)), np.stack(truth))
    return float(rot.max()), float(tr.max())


@pytest.fixture(scope="module")
def clean():
    return paper_samples(np.random.default_rng(7), 40, None)


@pytest.fixture(scope="module")
def noisy():
    return paper_samples(np.random.default_rng(11), 60, "high")


@pytest.mark.parametrize("method", ["paper", "joint"])
@pytest.mark.parametrize("init", ["enumerate", "kron", "hybrid", "auto"])
def test_exact_recovery_noise_free(clean, method, init):
    r = calibrate(clean.A, clean.B, clean.C, method=method, init=init)
    rot, tr = _errors(r)
    assert rot < 1e-9 and tr < 1e-9
    assert r.converged
    assert r.rms_rotation < 1e-9 and r.rms_translation < 1e-9


@pytest.mark.parametrize("fn", [closed_form.paper_initial, closed_form.kronecker_initial, closed_form.hybrid_initial])
def test_initializers_exact(clean, fn):
    k = slice(0, 10) if fn is closed_form.paper_initial else slice(None)
    RX, RY, RZ = fn(clean.A[k, :3, :3], clean.B[k, :3, :3], clean.C[k, :3, :3])
    for R, T in zip((RX, RY, RZ), TRUTH):
        assert rotation_angle(R @ T[:3, :3].T) < 1e-9


def test_sign_ambiguity_exercised(clean):
    """The truth needs both signs in eq. (19)/(20): a single sign pattern must fail."""
    RA, RB, RC = clean.A[:10, :3, :3], clean.B[:10, :3, :3], clean.C[:10, :3, :3]
    qX, qY, qZ = (closed_form.quat_wxyz(T[:3, :3]) for T in TRUTH)
    W_AB, W_C = closed_form._w_blocks(RA, RB, RC)
    signs = np.sign(np.einsum("mk,mk->m", W_AB @ qX, W_C @ np.kron(qY, qZ)))
    assert (signs > 0).any() and (signs < 0).any(), "data set does not exercise both signs"
    RXw, _, _ = closed_form._solve_signed(W_AB, W_C, np.ones(10))
    assert rotation_angle(RXw @ TRUTH[0][:3, :3].T) > 1e-3  # all-plus is wrong here
    RX, RY, RZ = closed_form.paper_initial(RA, RB, RC)
    assert rotation_angle(RX @ TRUTH[0][:3, :3].T) < 1e-9
    assert rotation_angle(RZ @ TRUTH[2][:3, :3].T) < 1e-9


def test_half_turn_Y_recovers_Z(clean):
    """R_Y near a half turn (the paper's own truth): q_Y has a near-zero component, the
    paper's sign-of-products decoding flips R_Z; the rank-1 SVD decoding does not."""
    qY = closed_form.quat_wxyz(TRUTH[1][:3, :3])
    assert np.abs(qY).min() < 0.02
    RX, RY, RZ = closed_form.paper_initial(clean.A[:8, :3, :3], clean.B[:8, :3, :3], clean.C[:8, :3, :3])
    assert rotation_angle(RZ @ TRUTH[2][:3, :3].T) < 1e-9


@pytest.mark.parametrize("method", ["paper", "joint"])
def test_order_independent(noisy, method):
    perm = np.random.default_rng(3).permutation(noisy.A.shape[0])
    nm = noise_model("high")
    r1 = calibrate(noisy.A, noisy.B, noisy.C, method=method, noise=nm)
    r2 = calibrate(noisy.A[perm], noisy.B[perm], noisy.C[perm], method=method, noise=nm)
    for T1, T2 in zip((r1.X, r1.Y, r1.Z), (r2.X, r2.Y, r2.Z)):
        assert np.abs(T1 - T2).max() < 1e-9
    assert np.allclose(r1.rotation_residuals[perm], r2.rotation_residuals, atol=1e-12)


def test_swapping_robot_roles_gives_inverses(clean, noisy):
    # A X B = Y C Z  <=>  C Z B^-1 = Y^-1 A X: sensor and marker robots swap roles.
    r = calibrate(clean.C, invert(clean.B), clean.A)
    X, Y, Z = TRUTH
    assert np.abs(r.X - Z).max() < 1e-9
    assert np.abs(r.Y - invert(Y)).max() < 1e-9
    assert np.abs(r.Z - X).max() < 1e-9
    a = calibrate(noisy.A, noisy.B, noisy.C)
    b = calibrate(noisy.C, invert(noisy.B), noisy.A)
    # With noise the two problems weight B differently: agreement to well within 1-sigma.
    sig = a.sigma
    assert rotation_angle(b.Y[:3, :3] @ a.Y[:3, :3]) < 0.5 * sig["Y"][0]
    assert np.linalg.norm(invert(b.Y)[:3, 3] - a.Y[:3, 3]) < 0.5 * sig["Y"][1]


def test_noisy_accuracy_and_uncertainty(noisy):
    nm = noise_model("high")
    r = calibrate(noisy.A, noisy.B, noisy.C, noise=nm)
    rot, tr = _errors(r, (noisy.X, noisy.Y, noisy.Z))
    assert rot < np.radians(0.3) and tr < 0.004
    cov = fisher_covariance(noisy.A_true, noisy.B_true, noisy.C_true, noisy.X, noisy.Y, noisy.Z, nm)
    # The reported covariance is the bound evaluated at the estimate: within 20 %.
    ratio = np.sqrt(np.diag(r.covariance) / np.diag(cov))
    assert np.all(ratio > 0.8) and np.all(ratio < 1.25)
    p = calibrate(noisy.A, noisy.B, noisy.C, method="paper")
    assert p.covariance is None and p.sigma is None


def test_mahalanobis_is_chi_square_6():
    d = paper_samples(np.random.default_rng(5), 4000, "medium", gaussian=True)
    nm = noise_model("medium")
    d2 = mahalanobis(d.A, d.B, d.C, d.X, d.Y, d.Z, nm)
    assert abs(d2.mean() - 6.0) < 0.3  # chi-square(6): mean 6, sd of mean 0.055
    S = residual_covariances(d.A[:5], d.B[:5], d.C[:5], d.X, d.Y, d.Z, nm)
    assert np.allclose(S, np.swapaxes(S, 1, 2)) and np.all(np.linalg.eigvalsh(S) > 0)


def test_unknown_noise_scales_covariance(noisy):
    r = calibrate(noisy.A, noisy.B, noisy.C)  # noise=None: default ratios, rescaled
    known = calibrate(noisy.A, noisy.B, noisy.C, noise=noise_model("high"))
    for k in "XYZ":
        assert 0.3 < r.sigma[k][1] / known.sigma[k][1] < 3.0


# ----------------------------------------------------------------- degenerate data


def _general(m, seed=0):
    d = paper_samples(np.random.default_rng(seed), m, None)
    return d.A.copy(), d.C.copy()


def _with_B(A, C, truth=TRUTH):
    X, Y, Z = truth
    return b_from(A, C, X, Y, Z)


def _about_axis(R0, axis, angles, body=True):
    rots = exp_so3(np.outer(angles, axis / np.linalg.norm(axis)))
    return R0 @ rots if body else rots @ R0


@pytest.mark.parametrize("body", [True, False], ids=["lemma1-hand-frame", "lemma2-base-frame"])
def test_sensor_robot_single_axis(body):
    A, C = _general(20)
    A[:, :3, :3] = _about_axis(A[0, :3, :3], np.array([0.2, 0.5, 1.0]), np.linspace(-1, 1, 20), body)
    with pytest.raises(DegenerateDataError) as e:
        calibrate(A, _with_B(A, C), C)
    assert "sensor robot" in e.value.advice and "another axis" in e.value.advice


def test_marker_robot_single_axis():
    A, C = _general(20)
    C[:, :3, :3] = _about_axis(C[0, :3, :3], np.array([1.0, 0.0, 0.3]), np.linspace(-1, 1, 20))
    with pytest.raises(DegenerateDataError) as e:
        calibrate(A, _with_B(A, C), C)
    assert "marker robot" in e.value.advice


def test_marker_robot_single_axis_with_noise():
    A, C = _general(30, seed=2)
    C[:, :3, :3] = _about_axis(C[0, :3, :3], np.array([0.0, 1.0, 0.0]), np.linspace(-1.2, 1.2, 30))
    rng = np.random.default_rng(1)
    C[:, :3, :3] = C[:, :3, :3] @ exp_so3(rng.normal(scale=np.radians(0.05), size=(30, 3)))
    with pytest.raises(DegenerateDataError):
        calibrate(A, _with_B(A, C), C)


def test_one_robot_still():
    A, C = _general(20)
    A[:] = A[0]
    with pytest.raises(DegenerateDataError) as e:
        calibrate(A, _with_B(A, C), C)
    assert "did not rotate" in str(e.value) and "X and the robot-robot Y" in str(e.value)


def test_lockstep_motion_mixes_X_and_Z():
    """Marker robot copying the sensor robot's rotations seen from the sensor base: B is
    constant and X, Z cannot be separated (the m-sample form of Lemma 5)."""
    A, C = _general(20)
    X, Y, Z = TRUTH
    rel = A[:, :3, :3] @ A[0, :3, :3].T
    C[:, :3, :3] = Y[:3, :3].T @ rel @ Y[:3, :3] @ C[0, :3, :3]
    with pytest.raises(DegenerateDataError) as e:
        calibrate(A, _with_B(A, C), C)
    assert "tracker" in str(e.value)


def test_lemma5_translation_unsolvable():
    """m = 3, each relative rotation of C, rotated by R_Y, coaxial with A's (Lemma 5)."""
    X, Y, Z = TRUTH
    RA1 = exp_so3(np.array([0.3, -0.2, 0.5]))
    RC1 = exp_so3(np.array([-0.4, 0.1, 0.2]))
    axes = [np.array([1.0, 0.2, 0.0]), np.array([0.0, 0.3, 1.0])]
    RA = [RA1] + [exp_so3(0.7 * a / np.linalg.norm(a)) @ RA1 for a in axes]
    RC = [RC1] + [Y[:3, :3].T @ exp_so3(-0.4 * a / np.linalg.norm(a)) @ Y[:3, :3] @ RC1 for a in axes]
    A = make_pose(np.array(RA), np.array([[0.5, 0.1, 0.3], [0.4, 0.2, 0.35], [0.45, 0.0, 0.4]]))
    C = make_pose(np.array(RC), np.array([[0.4, -0.1, 0.3], [0.35, 0.0, 0.3], [0.5, -0.2, 0.25]]))
    with pytest.raises(DegenerateDataError) as e:
        calibrate(A, _with_B(A, C), C, method="paper", init=TRUTH)
    # With three samples this configuration leaves the rotations rank-deficient too
    # (sigma_min/sigma_max ~ 1e-8 for F~); either way the advice is to vary the axes.
    assert "axes" in e.value.advice
    assert "condition" in str(e.value)


def test_bad_given_init_is_flagged(noisy):
    far = tuple(make_pose(exp_so3(np.array(v)) @ T[:3, :3], T[:3, 3]) for v, T in zip(
        ([2.5, 0.0, 0.0], [0.0, 2.8, 0.0], [0.0, 0.0, -2.6]), TRUTH))
    r = calibrate(noisy.A, noisy.B, noisy.C, init=far)
    good = calibrate(noisy.A, noisy.B, noisy.C)
    # This start ends about a half turn off (a local minimum): the result must say so.
    assert _errors(r, (noisy.X, noisy.Y, noisy.Z))[0] > np.radians(90)
    assert any("local minimum" in w and "init='auto'" in w for w in r.warnings)
    near = calibrate(noisy.A, noisy.B, noisy.C, init=(good.X, good.Y, good.Z))
    assert not near.warnings
    assert np.abs(near.X - good.X).max() < 1e-9


def test_three_samples_from_given_init(clean):
    r = calibrate(clean.A[:3], clean.B[:3], clean.C[:3], init=TRUTH)
    assert _errors(r)[0] < 1e-9


@pytest.mark.parametrize(
    "m, init, needle", [(2, "auto", "at least 3"), (4, "auto", "at least 5"), (8, "kron", "at least 10")]
)
def test_not_enough_samples(clean, m, init, needle):
    with pytest.raises(NotEnoughSamplesError, match=needle):
        calibrate(clean.A[:m], clean.B[:m], clean.C[:m], init=init)


# -------------------------------------------------------------------- input checks


def test_bad_inputs_name_array_and_index(clean):
    A, B, C = clean.A.copy(), clean.B.copy(), clean.C.copy()
    B[5, 1, 2] = np.nan
    with pytest.raises(InputError, match=r"B\[5\] contains NaN"):
        calibrate(A, B, C)
    B = clean.B.copy()
    C2 = C.copy()
    C2[3, 3] = [0, 0, 1, 1]
    with pytest.raises(InputError, match=r"C\[3\] bottom row"):
        calibrate(A, B, C2)
    A2 = A.copy()
    A2[7, :3, :3] *= 1.1
    with pytest.raises(InputError, match=r"A\[7\] rotation block is not a rotation"):
        calibrate(A2, B, C)
    with pytest.raises(InputError, match=r"shape \(40, 3, 4\)"):
        calibrate(A[:, :3], B, C)
    with pytest.raises(InputError, match="must pair up"):
        calibrate(A, B[:-1], C)
    with pytest.raises(InputError, match="method"):
        calibrate(A, B, C, method="magic")


def test_tiny_drift_is_reorthonormalized(clean):
    A = clean.A.copy()
    A[:, :3, :3] += 1e-7 * np.random.default_rng(0).normal(size=(A.shape[0], 3, 3))
    r = calibrate(A, clean.B, clean.C)
    assert _errors(r)[0] < 1e-5
    assert np.all(np.isfinite(r.X))


_floats = st.floats(allow_nan=True, allow_infinity=True, width=64, min_value=None, max_value=None)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    m=st.integers(0, 8),
    data=st.data(),
)
def test_fuzz_only_documented_errors(m, data):
    kind = data.draw(st.sampled_from(["random", "poses", "shape"]))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    if kind == "random":
        arrs = [data.draw(hnp.arrays(np.float64, (m, 4, 4), elements=_floats)) for _ in range(3)]
    elif kind == "shape":
        shape = data.draw(hnp.array_shapes(min_dims=0, max_dims=4, max_side=5))
        arrs = [rng.normal(size=shape) for _ in range(3)]
    else:  # valid rigid transforms that need not satisfy the equation, some corrupted
        arrs = [make_pose(exp_so3(rng.normal(size=(m, 3)) * 2), rng.normal(size=(m, 3))) for _ in range(3)]
        if m and data.draw(st.booleans()):
            arrs[rng.integers(3)][rng.integers(m), rng.integers(4), rng.integers(4)] = data.draw(_floats)
    method = data.draw(st.sampled_from(["paper", "joint"]))
    try:
        r = calibrate(*arrs, method=method)
    except CalibrationError as e:
        msg = str(e)
        assert msg and "\n" not in msg
        return
    for T in (r.X, r.Y, r.Z):
        assert np.all(np.isfinite(T))
    assert np.all(np.isfinite(r.rotation_residuals))


def test_large_m_path_subset_start():
    """Above 2000 samples the start values come from a subset; the answer must not."""
    d = paper_samples(np.random.default_rng(21), 2500, None)
    r = calibrate(d.A, d.B, d.C)
    assert max(_errors(r)) < 1e-9
    n = paper_samples(np.random.default_rng(22), 2500, "high")
    nm = noise_model("high")
    perm = np.random.default_rng(0).permutation(2500)
    r1 = calibrate(n.A, n.B, n.C, noise=nm)
    r2 = calibrate(n.A[perm], n.B[perm], n.C[perm], noise=nm)
    assert max(np.abs(a - b).max() for a, b in zip((r1.X, r1.Y, r1.Z), (r2.X, r2.Y, r2.Z))) < 1e-9
    assert r1.converged


def test_inconsistent_residuals_are_reported(noisy):
    nm = noise_model("high")
    assert calibrate(noisy.A, noisy.B, noisy.C, noise=nm).warnings == []
    B = noisy.B.copy()
    B[[5, 17, 40], :3, 3] += 0.05  # three gross tracker errors of 5 cm
    w = calibrate(noisy.A, B, noisy.C).warnings
    assert any("3 of 60 samples are outliers" in x and "5, 17, 40" in x and "ransac" in x for x in w), w
    w = calibrate(noisy.A, noisy.B, noisy.C, noise=noise_model("low")).warnings
    assert any("the given noise model" in x for x in w), w
    r = calibrate(noisy.A, B, noisy.C, robust="ransac", seed=0)
    assert not any("outliers at the 99.9" in x for x in r.warnings)
    assert set(np.nonzero(~r.inliers)[0]) >= {5, 17, 40}
