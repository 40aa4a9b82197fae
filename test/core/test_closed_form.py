"""core.closed_form: each initializer recovers R_X, R_Y, R_Z exactly from noise-free data,
including the half-turn R_Y for which the paper's own sign-of-products rule flips R_Z."""

from __future__ import annotations

import math

import numpy as np
import pytest

from axbycz_calib.core.closed_form import hybrid_initial, kronecker_initial, paper_initial
from axbycz_calib.core.lie import exp_so3, make_pose, rotation_angle
from axbycz_calib.core.residuals import b_from


def _data(m: int, seed: int, RY: np.ndarray | None = None):
    rng = np.random.default_rng(seed)

    def pose(R: np.ndarray | None = None) -> np.ndarray:
        return make_pose(exp_so3(rng.normal(size=3)) if R is None else R, rng.uniform(-0.5, 0.5, 3))

    X, Y, Z = pose(), pose(RY), pose()
    A = np.stack([pose() for _ in range(m)])
    C = np.stack([pose() for _ in range(m)])
    B = b_from(A, C, X, Y, Z)
    return (A[:, :3, :3], B[:, :3, :3], C[:, :3, :3]), (X[:3, :3], Y[:3, :3], Z[:3, :3])


def _worst_angle(got, truth) -> float:
    return max(float(rotation_angle(g @ t.T)) for g, t in zip(got, truth))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("init", ["paper", "kron", "hybrid"])
def test_noise_free_recovery(init, seed):
    m = 8 if init == "paper" else 12  # paper: 2^(m-1) sign patterns; kron needs m >= 10
    rot, truth = _data(m, seed)
    fn = {"paper": paper_initial, "kron": kronecker_initial, "hybrid": hybrid_initial}[init]
    got = fn(*rot)
    for R in got:
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    assert _worst_angle(got, truth) < 1e-8


def test_half_turn_Y_recovers_Z():
    # R_Y a half turn: some component of q_Y is 0 and the paper's product-sign rule breaks;
    # the rank-1 factorization of q_Y q_Z^T does not
    RY = exp_so3(np.array([0.0, 0.0, math.pi]))
    rot, truth = _data(8, 7, RY=RY)
    assert _worst_angle(paper_initial(*rot), truth) < 1e-8
    rot, truth = _data(12, 7, RY=RY)  # the hybrid starts from kron: m >= 10
    assert _worst_angle(hybrid_initial(*rot), truth) < 1e-8


def test_paper_refuses_too_many_samples_to_enumerate():
    rot, _ = _data(13, 3)
    with pytest.raises(ValueError, match="at most 12"):
        paper_initial(*rot)
