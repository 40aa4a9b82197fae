"""What one more sample at given poses tells a point tracker's solve: the information a
candidate pose pair (A, C) adds to X, Y and z, and the predicted 1-sigma with it.

Owns `point_pose_jacobians` (the whitened Jacobian (k, 3, 15) of a sample at each pose
pair, its point b predicted at the estimate, b = X^-1 A^-1 Y C [z; 1], so r = 0) and
`point_sigmas` / `point_sigmas_with` (the 15 unknowns' 1-sigma in the (3, 2) rows X, Y, Z
of the pose guidance, Z's rotation NaN: not estimated). The ranking itself is the pose
guidance's (`guidance.score_candidates`).
"""

from __future__ import annotations

import math

import numpy as np

from axbycz_calib.core.lie import make_pose
from axbycz_calib.core.points import point_covariances, point_jacobian
from axbycz_calib.core.residuals import NoiseModel, b_from
from axbycz_calib.core.types import FloatArray

__all__ = ["point_pose_jacobians", "point_sigmas", "point_sigmas_with"]


def point_pose_jacobians(
    A: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """The whitened Jacobian L_i^-1 J_i (k, 3, 15), S_i = L_i L_i^T, of a sample at poses A,
    C (k, 4, 4): its information J_i^T S_i^-1 J_i is that sample's term of the solve's."""
    b = b_from(A, C, X, Y, make_pose(np.eye(3), z))[:, :3, 3]
    L = np.linalg.cholesky(point_covariances(A, b, C, X, Y, z, noise))
    Jw: FloatArray = np.linalg.solve(L, point_jacobian(A, b, C, X, Y, z))
    return Jw


def point_sigmas(H: FloatArray, scale: float = 1.0) -> FloatArray:
    """1-sigma (..., 3, 2) from information H (..., 15, 15) and the variance factor `scale`:
    rows X, Y, Z, columns rotation (rad), translation (m), each the RMS of the error
    vector's norm; Z's rotation NaN (a point tracker does not estimate it)."""
    d = np.diagonal(np.linalg.inv(H), axis1=-2, axis2=-1) * scale
    s = np.sqrt(np.maximum(d, 0.0).reshape(*d.shape[:-1], 5, 3).sum(axis=-1))
    out: FloatArray = np.concatenate([s[..., :4], np.full(s.shape[:-1] + (1,), math.nan), s[..., 4:]], axis=-1)
    return out.reshape(*s.shape[:-1], 3, 2)


def point_sigmas_with(H: FloatArray, J: FloatArray, scale: float = 1.0) -> FloatArray:
    """`point_sigmas` of H (15, 15) plus each candidate's information J_k^T J_k, J (k, 3,
    15) whitened: (k, 3, 2)."""
    return point_sigmas(H[None] + np.einsum("kai,kaj->kij", J, J), scale)
