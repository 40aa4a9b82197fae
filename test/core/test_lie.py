"""core.lie: exp/log round trips at every angle up to pi (where the naive formulas lose
all their digits), quaternions in ROS order against scipy, pose inverse and slerp."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from axbycz_calib.core.lie import (
    exp_so3,
    invert,
    log_so3,
    log_so3_product,
    make_pose,
    matrix_from_quat_xyzw,
    quat_xyzw_from_matrix,
    rotation_angle,
    slerp_xyzw,
)

# pi - 1e-k: the log's worst region, down to a few ulps of pi
ANGLES = [1e-12, 1e-6, 0.3, 2.0, 3.0] + [math.pi - 10.0 ** -k for k in (2, 4, 6, 8, 10)]


def _axes(n: int, seed: int) -> np.ndarray:
    a = np.random.default_rng(seed).normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=1, keepdims=True)


@pytest.mark.parametrize("angle", ANGLES)
def test_log_inverts_exp(angle):
    r = _axes(50, 1) * angle
    R = exp_so3(r)
    np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-15)
    back = log_so3(R)
    # the rotation vector itself, to a relative 1e-8 even 1e-10 rad from pi
    assert np.abs(back - r).max() < 1e-8 * max(angle, 1e-6)
    np.testing.assert_allclose(rotation_angle(R), angle, rtol=1e-9, atol=1e-15)


def test_exactly_pi_gives_a_half_turn_back():
    r = _axes(50, 2) * math.pi
    R = exp_so3(r)
    back = log_so3(R)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), math.pi, rtol=1e-12)
    # +axis and -axis are the same half turn: either is right, the rotation must be
    assert np.abs(exp_so3(back) - R).max() < 1e-12
    assert np.abs(np.abs(np.einsum("mi,mi->m", back, r)) - math.pi**2).max() < 1e-9


@pytest.mark.parametrize("angle", [0.5, math.pi - 1e-7, math.pi])
def test_log_of_a_product_without_forming_it(angle):
    L = exp_so3(_axes(30, 3) * angle)
    M = exp_so3(_axes(30, 4) * 0.7)
    got = log_so3_product(L @ M, M)  # = log(L M M^T) = log(L)
    assert np.abs(exp_so3(got) - L).max() < 1e-10


def test_quaternions_ros_order_round_trip():
    r = np.concatenate([_axes(40, 5) * a for a in (0.1, 1.5, math.pi - 1e-9, math.pi)])
    R = exp_so3(r)
    q = quat_xyzw_from_matrix(R)
    ref = Rotation.from_matrix(R).as_quat()  # scipy: [x, y, z, w] too
    # q and -q are one rotation
    assert np.abs(np.abs(np.einsum("mi,mi->m", q, ref)) - 1.0).max() < 1e-12
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    assert np.abs(matrix_from_quat_xyzw(q) - R).max() < 1e-14


def test_invert_and_slerp():
    rng = np.random.default_rng(6)
    T = make_pose(exp_so3(_axes(20, 7) * 2.5), rng.normal(size=(20, 3)))
    np.testing.assert_allclose(T @ invert(T), np.broadcast_to(np.eye(4), T.shape), atol=1e-14)
    q0 = quat_xyzw_from_matrix(exp_so3(_axes(20, 8) * 1.0))
    q1 = quat_xyzw_from_matrix(exp_so3(_axes(20, 9) * 2.0))
    u = rng.uniform(0.0, 1.0, 20)
    got = slerp_xyzw(q0, q1, u)
    for i in range(20):
        ref = Slerp([0.0, 1.0], Rotation.from_quat([q0[i], q1[i]]))(u[i]).as_quat()
        assert abs(abs(float(got[i] @ ref)) - 1.0) < 1e-12


def test_matrix_from_quat_is_scipys_bit_for_bit():
    """Without scipy.spatial at import, the data path still gets scipy's matrices exactly
    (samples, hence results, unchanged): non-unit, tiny and huge quaternions, any shape."""
    rng = np.random.default_rng(11)
    for scale in (1.0, 1e-4, 1e4):
        q = rng.standard_normal((50_000, 4)) * scale
        assert np.array_equal(matrix_from_quat_xyzw(q), Rotation.from_quat(q).as_matrix())
    q = rng.standard_normal((3, 5, 4))
    want = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(3, 5, 3, 3)
    assert np.array_equal(matrix_from_quat_xyzw(q), want)
    assert np.array_equal(matrix_from_quat_xyzw(q[0, 0]), Rotation.from_quat(q[0, 0]).as_matrix())
    with pytest.raises(ValueError, match="zero norm"):
        matrix_from_quat_xyzw(np.zeros(4))
