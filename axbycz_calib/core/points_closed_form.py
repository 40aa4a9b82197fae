"""Closed-form start of the point-tracker calibration A_i X [b_i; 1] = Y C_i [z; 1].

Owns the linear lifting that gives X, Y and z without an initial value, and the number of
samples it needs (`CLOSED_FORM_SAMPLES`).

Derivation. Written out in the sensor robot's base frame, each sample reads

    R_A R_X b + R_A t_X + t_A = R_Y (R_C z + t_C) + t_Y = M C~ + t_Y,

where C~ = [R_C | t_C] is the top 3x4 block of C and M the 3x3x4 tensor
M[l, j, k] = (R_Y)_lj w_k with w = [z; 1]. The left side is linear in the
9 entries of R_X (coefficients (R_A)_lj b_k) and in t_X; the right side is linear in the
36 entries of M (coefficients (C~)_jk) and in t_Y. So

    sum_jk (R_A)_lj b_k (R_X)_jk + (R_A t_X)_l - sum_jk (C~)_jk M_ljk - (t_Y)_l = -(t_A)_l

is a linear system in 9 + 3 + 36 + 3 = 51 lifted unknowns, 3 equations per sample:
least squares from `CLOSED_FORM_SAMPLES` = 17 samples on. The known t_A is taken as the
column of one more unknown s (= 1) and the scale fixed instead by |R_X|_F^2 = 3: when
neither robot's position moves (t_A and t_C constant, the paper's configurations) the
system is homogeneous and only that fixes the scale. So: minimize |D_r r + D_o o|^2 over
R_X's entries r (|r|^2 = 3) and the 43 others o (`_rotation_lstsq`). Then:

* R_X: the nearest rotation to r (SVD, det +1);
* R_Y: with X known the marker points in the sensor base p_i = A_i X [b_i; 1] are known,
  and R_Y^T p_i + u - R_C z = t_C (u = -R_Y^T t_Y) is linear in the 9 entries of R_Y^T,
  u and z (15 unknowns; t_C again as the column of a scale fixed by |R_Y|_F^2 = 3), then
  the nearest rotation. It needs the points
  p_i not to be coplanar (they lie on a sphere about the flange when only the flange's
  orientation changes);
* t_X, z, t_Y: given the two rotations the model is linear in them (9 unknowns):
  R_A t_X - R_Y R_C z - t_Y = R_Y t_C - t_A - R_A R_X b, least squares.

Conditions: the 9 + 3 columns of X must be determined next to M and t_Y: the sensor
robot's hand must rotate about two or more axes and the marker points b seen by the
tracker must spread in 3-D (true for generic motion); the marker robot's flange must
rotate about two or more axes (M's z part), and the marker points must not be coplanar.
Noise-free data give the exact answer (to rounding); with noise it is the start of the
maximum-likelihood refinement (`core.points`).
"""

from __future__ import annotations

import numpy as np

from axbycz_calib.core.errors import NotEnoughSamplesError
from axbycz_calib.core.lie import make_pose, project_to_so3
from axbycz_calib.core.types import FloatArray

__all__ = ["CLOSED_FORM_SAMPLES", "point_closed_form", "point_translations"]

#: 51 lifted unknowns, 3 equations per sample.
CLOSED_FORM_SAMPLES = 17


def point_translations(
    A: FloatArray, b: FloatArray, C: FloatArray, RX: FloatArray, RY: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(t_X, z, t_Y) given R_X and R_Y: linear least squares over all samples."""
    m = A.shape[0]
    RA, RC = A[:, :3, :3], C[:, :3, :3]
    D = np.zeros((m, 3, 9))
    D[:, :, 0:3] = RA
    D[:, :, 3:6] = -(RY @ RC)
    D[:, :, 6:9] = -np.eye(3)
    rhs = C[:, :3, 3] @ RY.T - A[:, :3, 3] - np.einsum("mij,mj->mi", RA, b @ RX.T)
    t = np.linalg.lstsq(D.reshape(3 * m, 9), rhs.reshape(3 * m), rcond=None)[0]
    return t[0:3], t[3:6], t[6:9]


def point_closed_form(A: FloatArray, b: FloatArray, C: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(X, Y, z) from the linear lifting of the module docstring; A, C (m, 4, 4), b (m, 3)."""
    m = A.shape[0]
    if m < CLOSED_FORM_SAMPLES:
        raise NotEnoughSamplesError(
            f"{m} samples: the point tracker's closed-form start needs at least {CLOSED_FORM_SAMPLES} "
            "(51 lifted unknowns, 3 equations per sample); give init=(X0, Y0, z0) to refine from 5"
        )
    RA = A[:, :3, :3]
    Ct = C[:, :3, :4]  # [R_C | t_C]
    D = np.zeros((m, 3, 52))
    D[:, :, 0:9] = (RA[:, :, :, None] * b[:, None, None, :]).reshape(m, 3, 9)
    D[:, :, 9:12] = RA
    for ell in range(3):  # the three rows of M: equation l holds only M[l]
        D[:, ell, 12 + 12 * ell : 24 + 12 * ell] = -Ct.reshape(m, 12)
    D[:, :, 48:51] = -np.eye(3)
    D[:, :, 51] = A[:, :3, 3]  # the known t_A, as the column of an unknown scale s = 1
    r, o = _rotation_lstsq(D.reshape(3 * m, 52))
    RX, tX = project_to_so3(r), o[0:3]
    # R_Y from the marker points in the sensor base, p_i = A_i X [b_i; 1], now known:
    # R_Y^T p_i + u - R_C z - s t_C = 0 (u = -R_Y^T t_Y, s = 1) is linear in R_Y^T's
    # entries, u, z and s; the scale again from |R_Y|_F^2 = 3 (t_C constant makes it
    # homogeneous as well).
    p = np.einsum("mij,mj->mi", RA, b @ RX.T + tX) + A[:, :3, 3]
    E = np.zeros((m, 3, 16))
    for ell in range(3):  # equation l holds row l of R_Y^T
        E[:, ell, 3 * ell : 3 * ell + 3] = p
    E[:, :, 9:12] = np.eye(3)
    E[:, :, 12:15] = -C[:, :3, :3]
    E[:, :, 15] = -C[:, :3, 3]
    q, _ = _rotation_lstsq(E.reshape(3 * m, 16))
    RY = project_to_so3(q.T)
    tX, z, tY = point_translations(A, b, C, RX, RY)
    return make_pose(RX, tX), make_pose(RY, tY), z


def _rotation_lstsq(D: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Minimize |D_r r + D_o o|^2 over the 9 entries r of a rotation (the first 9 columns
    of D, row-major) with |r|^2 = 3 and det > 0, and the other unknowns o: o eliminated
    by projecting onto the complement of D_o's column space (its rank from the SVD, so
    columns a motion leaves undetermined drop out), r the smallest eigenvector of the 9x9
    reduced normal matrix, o by least squares. Returns (r as 3x3, o)."""
    Dr, Do = D[:, :9], D[:, 9:]
    U, sv, _ = np.linalg.svd(Do, full_matrices=False)
    U = U[:, sv > sv[0] * 1e-10]
    Rr = Dr - U @ (U.T @ Dr)
    r = np.linalg.eigh(Rr.T @ Rr)[1][:, 0] * np.sqrt(3.0)
    if np.linalg.det(r.reshape(3, 3)) < 0:
        r = -r
    o = np.linalg.lstsq(Do, -(Dr @ r), rcond=None)[0]
    return r.reshape(3, 3), o
