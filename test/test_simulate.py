"""Tests of axbycz_calib.sim.paper: PUMA 560 kinematics, the paper's protocol, noise statistics."""

from __future__ import annotations

import numpy as np
import pytest

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import log_so3, rotation_angle
from axbycz_calib.sim import paper as sim
from axbycz_calib.sim import puma


def _closure(d: sim.SimData, noisy: bool = False) -> float:
    A, B, C = (d.A, d.B, d.C) if noisy else (d.A_true, d.B_true, d.C_true)
    return float(np.abs(A @ d.X @ B - d.Y @ C @ d.Z).max())


def test_fk_known_poses():
    # Closed-form values of the standard-DH PUMA 560 (Corke): qz, qr and qn.
    T = puma.puma560_fk(np.zeros(6))
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [0.4318 + 0.0203, -0.15005, 0.4318], atol=1e-15)
    T = puma.puma560_fk([0, np.pi / 2, -np.pi / 2, 0, 0, 0])
    np.testing.assert_allclose(T[:3, 3], [0.0203, -0.15005, 0.4318 + 0.4318], atol=1e-15)
    T = puma.puma560_fk([0, np.pi / 4, np.pi, 0, np.pi / 4, 0])
    np.testing.assert_allclose(T[:3, :3], [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-15)
    s2 = np.sqrt(0.5)
    # x = a2 cos(q2) - a3 cos(q2) + d4 sin(q2) with q3 = pi, z = a2 sin(q2) - a3 sin(q2) - d4 cos(q2)
    np.testing.assert_allclose(
        T[:3, 3],
        [(0.4318 - 0.0203 + 0.4318) * s2, -0.15005, (0.4318 - 0.0203 - 0.4318) * s2],
        atol=1e-15,
    )
    assert abs(T[0, 3] - 0.5963) < 1e-4 and abs(T[2, 3] + 0.0144) < 1e-4  # Corke's printed qn pose


def test_fk_vectorized_matches_single_and_is_rigid():
    rng = np.random.default_rng(1)
    q = rng.uniform(puma.PUMA560_QLIM[:, 0], puma.PUMA560_QLIM[:, 1], size=(50, 6))
    T = puma.puma560_fk(q)
    assert T.shape == (50, 4, 4)
    for i in (0, 17, 49):
        np.testing.assert_allclose(T[i], puma.puma560_fk(q[i]), atol=1e-15)
    R = T[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-13)
    # The wrist centre never leaves the arm's reach (a2 + |(a3, d4)| + d3 for d1 = 0).
    reach = 0.4318 + np.hypot(0.0203, 0.4318) + 0.15005
    assert np.linalg.norm(T[:, :3, 3], axis=1).max() < reach


def test_fk_rejects_bad_shape():
    with pytest.raises(InputError, match="shape"):
        puma.puma560_fk(np.zeros((3, 5)))


def test_truth_table_i():
    X, Y, Z = sim.TRUTH_TABLE_I
    assert rotation_angle(X[:3, :3]) == pytest.approx(np.pi / 2 + 0.01, abs=1e-14)
    assert rotation_angle(Y[:3, :3]) == pytest.approx(np.pi - 0.02, abs=1e-14)
    assert rotation_angle(Z[:3, :3]) == pytest.approx(np.pi / 4 + 0.01, abs=1e-14)
    np.testing.assert_allclose([X[2, 3], Y[0, 3], Z[2, 3]], [0.197, 2.010, 0.102])


def test_noise_free_closure_all_protocols():
    d = sim.paper_samples(0, 40, None)
    assert _closure(d) < 1e-12 and _closure(d, noisy=True) < 1e-12
    s1, s2 = sim.paper_nonsimultaneous(1, 30, None)
    assert _closure(s1, noisy=True) < 1e-12 and _closure(s2, noisy=True) < 1e-12
    d = sim.puma_samples(2, 30, None)
    assert _closure(d, noisy=True) < 1e-12


def test_paper_protocol_geometry():
    d = sim.paper_samples(3, 200, "high")
    TA = puma.puma560_fk(puma.Q_A_STANDARD)
    TC = puma.puma560_fk(puma.Q_C_STANDARD)
    # Translations of the true A and C are held at the standard poses (main.m).
    np.testing.assert_allclose(d.A_true[:, :3, 3], np.broadcast_to(TA[:3, 3], (200, 3)), atol=1e-15)
    np.testing.assert_allclose(d.C_true[:, :3, 3], np.broadcast_to(TC[:3, 3], (200, 3)), atol=1e-15)
    # Orientations vary: Rx, Ry within +-45 deg and Rz within +-180 deg about the standard.
    rel = np.swapaxes(TA[:3, :3], 0, 1) @ d.A_true[:, :3, :3]
    assert rotation_angle(rel).max() > np.deg2rad(120)
    # Noise is present, bounded by Table II's high amplitudes.
    hi = sim.PAPER_NOISE["high"]
    ang = rotation_angle(np.swapaxes(d.B_true[:, :3, :3], 1, 2) @ d.B[:, :3, :3])
    dt = np.linalg.norm(d.B[:, :3, 3] - d.B_true[:, :3, 3], axis=1)
    assert 0 < ang.max() <= hi.rot_b + 1e-15 and 0 < dt.max() <= hi.trans_b + 1e-15
    # Same seed, same data.
    d2 = sim.paper_samples(3, 200, "high")
    assert np.array_equal(d.B, d2.B)


@pytest.mark.parametrize("gaussian", [False, True])
def test_noise_statistics_match_documented_sigma(gaussian):
    n = 20000
    rot_amp, trans_amp = np.deg2rad(0.5), 2e-3
    rng = np.random.default_rng(11)
    T = puma.puma560_fk(rng.uniform(-1, 1, size=(n, 6)))
    Tn = sim.add_noise(rng, T, rot_amp, trans_amp, gaussian=gaussian)
    w = log_so3(np.swapaxes(T[:, :3, :3], 1, 2) @ Tn[:, :3, :3])  # right-multiplied noise
    v = Tn[:, :3, 3] - T[:, :3, 3]
    nm = (rot_amp / 3.0, trans_amp / 3.0)  # documented per-axis sigma: amplitude / 3
    for k in range(3):
        assert np.std(w[:, k]) == pytest.approx(nm[0], rel=0.03)
        assert np.std(v[:, k]) == pytest.approx(nm[1], rel=0.03)
    assert np.abs(np.mean(w, axis=0)).max() < 0.05 * nm[0]
    # Uncorrelated axes: off-diagonal correlation near 0.
    cw = np.corrcoef(w.T)
    assert np.abs(cw - np.eye(3)).max() < 0.03
    if not gaussian:
        # Uniform magnitudes: |w| <= amplitude, and its mean is amplitude / 2.
        mag = np.linalg.norm(w, axis=1)
        assert mag.max() <= rot_amp * (1 + 1e-9)
        assert mag.mean() == pytest.approx(rot_amp / 2, rel=0.02)


def test_noise_model_values():
    pytest.importorskip("axbycz_calib.core.solver")
    nm = sim.noise_model("high")
    assert nm.rot_b == pytest.approx(np.deg2rad(0.5) / 3)
    assert nm.trans_a == pytest.approx(1e-3 / 3)
    assert nm.trans_c == pytest.approx(1e-3 / 3)


def test_nonsimultaneous_sets_hold_one_robot_still():
    s1, s2 = sim.paper_nonsimultaneous(5, 25, "medium")
    assert np.ptp(s1.C_true, axis=0).max() == 0.0
    assert np.ptp(s2.A_true, axis=0).max() == 0.0
    assert np.ptp(s1.A_true[:, :3, :3], axis=0).max() > 0.5
    assert np.ptp(s2.C_true[:, :3, :3], axis=0).max() > 0.5
    assert _closure(s1) < 1e-12 and _closure(s2) < 1e-12
    # Per-sample noise on the still robot by default; one fixed error with "once".
    assert np.ptp(s1.C, axis=0).max() > 0
    o1, o2 = sim.paper_nonsimultaneous(5, 25, "medium", static_noise="once")
    assert np.ptp(o1.C, axis=0).max() == 0.0 and np.ptp(o2.A, axis=0).max() == 0.0
    assert np.abs(o1.C[0] - o1.C_true[0]).max() > 0


def test_puma_samples_respect_view_and_limits():
    d = sim.puma_samples(7, 300, "low", fov_deg=60.0, max_range=2.5, min_range=0.5, marker_fov_deg=120.0)
    p = d.B_true[:, :3, 3]
    r = np.linalg.norm(p, axis=1)
    assert r.min() >= 0.5 and r.max() <= 2.5
    off_axis = np.degrees(np.arccos(p[:, 2] / r))
    assert off_axis.max() <= 30.0 + 1e-9
    facing = np.degrees(np.arccos(-np.einsum("ni,ni->n", d.B_true[:, :3, 2], p) / r))
    assert facing.max() <= 60.0 + 1e-9
    # The samples span many orientations, not a single pose.
    assert np.ptp(d.A_true[:, :3, 3], axis=0).min() > 0.2


def test_puma_samples_impossible_view_raises():
    with pytest.raises(InputError, match="view"):
        sim.puma_samples(0, 5, None, max_range=0.01, min_range=0.0, max_draws=2000)


def test_bad_level_and_m():
    with pytest.raises(InputError, match="noise level"):
        sim.paper_samples(0, 10, "extreme")
    with pytest.raises(InputError, match="positive integer"):
        sim.paper_samples(0, 0, "low")
