"""Rigid-motion helpers on SO(3) / SE(3), vectorized over leading axes.

Conventions: rotation vectors in rad, translations in m, quaternions in ROS order
[x, y, z, w] at every boundary (the paper's [q0, q1, q2, q3] = [w, x, y, z] is used only
inside `closed_form`). A pose array is (..., 4, 4) float64, T_parent_child.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from axbycz_calib.core.types import BoolArray, FloatArray

__all__ = [
    "skew",
    "exp_so3",
    "log_so3",
    "log_so3_product",
    "log_so3_relative",
    "rotation_angle",
    "pose_error",
    "make_pose",
    "invert",
    "pose_from_pq",
    "pq_from_pose",
    "quat_xyzw_from_matrix",
    "matrix_from_quat_xyzw",
    "slerp_xyzw",
    "project_to_so3",
]


def skew(v: ArrayLike) -> FloatArray:
    """[v]^ of eq. (22): (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def exp_so3(r: ArrayLike) -> FloatArray:
    """Exponential map of eq. (21) (Rodrigues), (..., 3) -> (..., 3, 3); exact near 0."""
    r = np.asarray(r, dtype=float)
    if r.shape == (3,):
        return _exp_single(r)
    th2 = np.einsum("...i,...i->...", r, r)
    th = np.sqrt(th2)
    small = th < 1e-6
    safe = np.where(small, 1.0, th)
    # Taylor series below 1e-6 rad keeps full precision where sin(t)/t loses it.
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = skew(r)
    R: FloatArray = np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)
    return R


def _exp_single(r: FloatArray) -> FloatArray:
    """`exp_so3` of one vector in plain floats (the solver's per-step updates)."""
    x, y, z = r.tolist()
    th2 = x * x + y * y + z * z
    if th2 < 1e-12:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return np.array([
        [1 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z],
        [a * z + b * x * y, 1 - b * (x * x + z * z), -a * x + b * y * z],
        [-a * y + b * x * z, a * x + b * y * z, 1 - b * (x * x + y * y)],
    ])


def log_so3(R: ArrayLike) -> FloatArray:
    """Rotation vector of R, (..., 3, 3) -> (..., 3); accurate near 0 and near pi.

    Pure numpy (no per-call validation) because it sits on the solver's hot path.
    """
    R = np.asarray(R, dtype=float)
    v = 0.5 * np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return _log_finish(v, c, lambda sel: R[sel])


def log_so3_product(L: FloatArray, M: FloatArray) -> FloatArray:
    """``log_so3(L @ M^T)`` for (m, 3, 3) stacks without forming the product: its trace
    is sum(L * M) and its skew part sum_k M[:, k] x L[:, k] (columns)."""
    def dot(i: int, j: int) -> FloatArray:  # sum_k L[:, i, k] M[:, j, k] = (L M^T)[:, i, j]
        out: FloatArray = np.einsum("mk,mk->m", L[:, i], M[:, j])
        return out

    v = np.empty((L.shape[0], 3))
    v[:, 0] = dot(2, 1) - dot(1, 2)
    v[:, 1] = dot(0, 2) - dot(2, 0)
    v[:, 2] = dot(1, 0) - dot(0, 1)
    v *= 0.5
    c = 0.5 * (np.einsum("mij,mij->m", L, M) - 1.0)
    return _log_finish(v, c, lambda sel: L[sel] @ np.swapaxes(M[sel], 1, 2))


def log_so3_relative(R0: FloatArray, R: FloatArray) -> FloatArray:
    """``log_so3(R0^T @ R)`` for one rotation R0 (3, 3) and a stack R (m, 3, 3): all m
    products in one matrix product (R0^T times R's rows side by side), entries stored
    row-first so the skew part and trace are contiguous."""
    m = R.shape[0]
    M = (R0.T @ R.transpose(1, 0, 2).reshape(3, -1)).reshape(3, m, 3)  # M[a, i, b]
    v = np.empty((m, 3))
    v[:, 0] = M[2, :, 1] - M[1, :, 2]
    v[:, 1] = M[0, :, 2] - M[2, :, 0]
    v[:, 2] = M[1, :, 0] - M[0, :, 1]
    v *= 0.5
    c = 0.5 * (M[0, :, 0] + M[1, :, 1] + M[2, :, 2] - 1.0)
    return _log_finish(v, c, lambda sel: M[:, sel].transpose(1, 0, 2))


def _log_finish(v: FloatArray, c: FloatArray, rotations: Callable[[BoolArray], FloatArray]) -> FloatArray:
    """The rotation vector from the skew part v = vee(R - R^T) / 2 and c = (tr R - 1) / 2;
    ``rotations(mask)`` gives the matrices R of the masked entries (near a half turn)."""
    s = np.sqrt(np.einsum("...i,...i->...", v, v))
    th = np.arctan2(s, c)
    small = s < 1e-8
    scale = np.where(small, 1.0 + th * th / 6.0, th / np.where(small, 1.0, s))
    out: FloatArray = v * scale[..., None]
    near_pi = (c < 0) & (s < 1e-3)
    if np.any(near_pi):
        # Near a half turn the skew part vanishes: take the axis from (R + R^T)/2 - cos I
        # = (1 - cos) a a^T, its sign from the skew part.
        Rp = rotations(near_pi)
        cp = c[near_pi]
        Bm = 0.5 * (Rp + np.swapaxes(Rp, -1, -2)) - cp[:, None, None] * np.eye(3)
        k = np.argmax(np.diagonal(Bm, axis1=-2, axis2=-1), axis=-1)
        col = np.take_along_axis(Bm, k[:, None, None], axis=2)[..., 0]
        axis = col / np.linalg.norm(col, axis=-1, keepdims=True)
        vp = v[near_pi]
        sign = np.where(np.einsum("ni,ni->n", axis, vp) < 0, -1.0, 1.0)
        out[near_pi] = axis * (sign * th[near_pi])[:, None]
    return out


def rotation_angle(R: ArrayLike) -> FloatArray:
    """theta(R) of eq. (69)/(72) in rad, (..., 3, 3) -> (...); accurate at small angles."""
    R = np.asarray(R, dtype=float)
    # atan2(|skew part|, trace part) is accurate over the whole range, unlike acos.
    s = 0.5 * np.linalg.norm(
        np.stack(
            [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
            axis=-1,
        ),
        axis=-1,
    )
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    theta: FloatArray = np.arctan2(s, c)
    return theta


def pose_error(T: ArrayLike, T_ref: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Errors of eq. (69)-(70) between poses (..., 4, 4): the rotation angle of
    R R_ref^T in rad and the translation distance |t - t_ref| in m, each (...)."""
    T = np.asarray(T, dtype=float)
    T_ref = np.asarray(T_ref, dtype=float)
    rot = rotation_angle(T[..., :3, :3] @ np.swapaxes(T_ref[..., :3, :3], -1, -2))
    trans: FloatArray = np.linalg.norm(T[..., :3, 3] - T_ref[..., :3, 3], axis=-1)
    return rot, trans


def make_pose(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """Stack rotation (..., 3, 3) and translation (..., 3) into (..., 4, 4)."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T: ArrayLike) -> FloatArray:
    """Inverse of rigid transforms (..., 4, 4), exact (R^T, -R^T t)."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def quat_xyzw_from_matrix(R: ArrayLike) -> FloatArray:
    """Unit quaternion [x, y, z, w] (w >= 0) of rotation matrices (..., 3, 3).

    Shepperd's method, vectorized: each quaternion is computed from the largest of
    (trace, R00, R11, R22), which keeps the division well-conditioned.
    """
    R = np.asarray(R, dtype=float)
    if R.shape == (3, 3):
        return _quat_single(R)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    r00, r11, r22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = r00 + r11 + r22
    k = np.argmax(np.stack([r00, r11, r22, tr], axis=1), axis=1)
    q = np.empty((R.shape[0], 4))
    for p in range(4):  # the four pivots, each on its own subset of the samples
        idx = np.nonzero(k == p)[0]
        if idx.size == 0:
            continue
        M = R[idx]
        if p == 3:
            cols = (M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1], 1 + tr[idx])
        else:
            i, j, h = p, (p + 1) % 3, (p + 2) % 3
            v = np.empty((idx.size, 4))
            v[:, i] = 1 + 2 * M[:, i, i] - tr[idx]
            v[:, j] = M[:, i, j] + M[:, j, i]
            v[:, h] = M[:, i, h] + M[:, h, i]
            v[:, 3] = M[:, h, j] - M[:, j, h]
            cols = (v[:, 0], v[:, 1], v[:, 2], v[:, 3])
        q[idx] = np.stack(cols, axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(shape + (4,))


def _quat_single(R: FloatArray) -> FloatArray:
    """`quat_xyzw_from_matrix` for one matrix in plain floats (numpy's per-call cost
    dominates for a single 3x3)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    tr = r00 + r11 + r22
    k = max(range(4), key=(r00, r11, r22, tr).__getitem__)
    if k == 3:
        q = [r21 - r12, r02 - r20, r10 - r01, 1 + tr]
    elif k == 0:
        q = [1 + 2 * r00 - tr, r01 + r10, r02 + r20, r21 - r12]
    elif k == 1:
        q = [r01 + r10, 1 + 2 * r11 - tr, r12 + r21, r02 - r20]
    else:
        q = [r02 + r20, r12 + r21, 1 + 2 * r22 - tr, r10 - r01]
    n = math.sqrt(sum(v * v for v in q))
    if q[3] < 0:
        n = -n
    return np.array([v / n for v in q])


def matrix_from_quat_xyzw(q: ArrayLike) -> FloatArray:
    """Rotation matrices of quaternions [x, y, z, w] (normalized here), (..., 4) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    # scipy's Rotation.from_quat(q).as_matrix() operation for operation (bit-identical,
    # checked in test_lie), without importing scipy.spatial (about 0.5 s at start-up).
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    n = np.sqrt(x * x + y * y + z * z + w * w)
    if np.any(n == 0):
        raise ValueError("Found zero norm quaternions in `quat`.")
    x, y, z, w = x / n, y / n, z / n, w / n
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    R: FloatArray = np.stack(
        [x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw),
         2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw),
         2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2], axis=-1,
    ).reshape(q.shape[:-1] + (3, 3))
    return R


def pose_from_pq(p: ArrayLike, q_xyzw: ArrayLike) -> FloatArray:
    """Pose (..., 4, 4) from position (..., 3) in m and quaternion (..., 4) [x, y, z, w]."""
    return make_pose(matrix_from_quat_xyzw(q_xyzw), p)


def pq_from_pose(T: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Position (..., 3) and quaternion [x, y, z, w] (..., 4) of poses (..., 4, 4)."""
    T = np.asarray(T, dtype=float)
    return T[..., :3, 3].copy(), quat_xyzw_from_matrix(T[..., :3, :3])


def slerp_xyzw(q0: FloatArray, q1: FloatArray, u: FloatArray) -> FloatArray:
    """Unit quaternions (m, 4) [x, y, z, w] at fraction u (m,) from q0 to q1 (m, 4) along the
    short arc; the vectorized twin of `data.sync.interpolate_pose`'s (scalar, per message)."""
    q1 = np.where((np.sum(q0 * q1, axis=1) < 0.0)[:, None], -q1, q1)  # q and -q: one rotation
    # the angle from chord lengths: accurate at any angle, unlike acos(dot) near 0
    th = 2.0 * np.arctan2(np.linalg.norm(q1 - q0, axis=1), np.linalg.norm(q1 + q0, axis=1))
    small = th < 1e-9
    sth = np.where(small, 1.0, np.sin(th))
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * th) / sth)  # the weights' limit: error O(th^2)
    w1 = np.where(small, u, np.sin(u * th) / sth)
    q = w0[:, None] * q0 + w1[:, None] * q1
    out: FloatArray = q / np.linalg.norm(q, axis=1, keepdims=True)
    return out


def project_to_so3(M: FloatArray) -> FloatArray:
    """Nearest rotation (Frobenius) to each (..., 3, 3) matrix, via SVD with det = +1."""
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones(M.shape[:-2] + (3,))
    D[..., 2] = d
    R: FloatArray = (U * D[..., None, :]) @ Vt
    return R
