"""Closed-form initial values for the rotations R_X, R_Y, R_Z of AXB = YCZ.

Three initializers, all returning rotation matrices (3x3):

* `paper_initial` — Section II-C1: the quaternion system W~_ABC q_XYZ = 0 (eq. 4-18) with
  the sign ambiguity of Appendix A resolved by enumerating the 2^(k-1) sign patterns of
  k <= 10 samples. Vectorized: only the cross blocks of W~^T W~ change sign between
  patterns, so all patterns are assembled at once and solved by one batched `eigh`.
  Like the authors' reference code, the five patterns with the smallest eigenvalue are
  kept and the one with the smallest rotation residual wins.
  Deviation from the paper, on purpose: q_Y and q_Z are recovered from q_YZ as the rank-1
  factors of the 4x4 matrix q_Y q_Z^T (SVD). The paper's sign-of-products rule breaks
  when a component of q_Y or q_Z is near zero (it happens with the paper's own truth,
  R_Y near a half turn) and then flips R_Z.
* `kronecker_initial` — linear in m, no enumeration: (R_B^T (x) R_A) vec(R_X) =
  (R_Z^T (x) R_Y) vec(R_C), linear in vec(R_X) and the 81 entries of kron(R_Z^T, R_Y).
  The 81 unknowns are eliminated in closed form (their normal matrix is
  (sum vec(R_C) vec(R_C)^T) (x) I_9), leaving a 9x9 eigenproblem; the 9x9 Kronecker
  factor is split by a rank-1 SVD of its rearrangement. Needs m >= 10 distinct R_C.
* `hybrid_initial` — the Kronecker estimate fixes every quaternion sign, then the paper's
  quaternion system (eq. 13) is solved once over all m samples.

Quaternions here are the paper's [q0, q1, q2, q3] = [w, x, y, z] (internal only).
"""

from __future__ import annotations

import functools
import itertools

import numpy as np

from axbycz_calib.core.lie import project_to_so3, quat_xyzw_from_matrix, rotation_angle
from axbycz_calib.core.types import FloatArray, IntArray

__all__ = [
    "paper_initial",
    "kronecker_initial",
    "hybrid_initial",
    "spread_subset",
    "quat_wxyz",
]


def _product_tensor() -> FloatArray:
    """P[k, i, j] with (a o b)_k = sum_ij P[k, i, j] a_i b_j, quaternions [w, x, y, z]."""
    P = np.zeros((4, 4, 4))
    for i, j in itertools.product(range(4), range(4)):
        a = np.eye(4)[i]
        b = np.eye(4)[j]
        w = a[0] * b[0] - a[1:] @ b[1:]
        v = a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:])
        P[:, i, j] = np.concatenate([[w], v])
    return P


_P = _product_tensor()
# W_AB = RQ(q_B) LQ(q_A) (eq. 5-7): (q_A o q_X o q_B)_k = sum_j W_AB[k, j] q_X[j].
_T_AB = np.einsum("kln,lij->kijn", _P, _P)  # [k, i(A), j(X), n(B)]
_T_AB_MAT = _T_AB.transpose(1, 3, 0, 2).reshape(16, 16)  # rows (i, n), columns (k, j)
# W_C (eq. 9): (q_Y o q_C o q_Z)_k = sum_{i,j} W_C[k, 4i + j] q_Y[i] q_Z[j].
_T_C = np.einsum("klj,lin->kijn", _P, _P)  # [k, i(Y), j(Z), n(C)]
_T_C_MAT = _T_C.transpose(3, 0, 1, 2).reshape(4, 64)  # rows n, columns (k, i, j)


def quat_wxyz(R: FloatArray) -> FloatArray:
    """Unit quaternions [w, x, y, z] of rotations (..., 3, 3)."""
    return quat_xyzw_from_matrix(R)[..., [3, 0, 1, 2]]


def _rot_from_wxyz(q: FloatArray) -> FloatArray:
    """Rotation matrices of (not necessarily unit) quaternions [w, x, y, z], (..., 4)."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    if q.ndim == 1:  # one quaternion: plain floats beat numpy's per-call cost
        w, x, y, z = q.tolist()
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _w_blocks(RA: FloatArray, RB: FloatArray, RC: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per-sample W_AB (m, 4, 4) and W_C (m, 4, 16) of eq. (5)-(9)."""
    qA, qB, qC = quat_wxyz(RA), quat_wxyz(RB), quat_wxyz(RC)
    # Plain matrix products rather than multi-operand einsum: this is on the hot path.
    qAB = (qA[:, :, None] * qB[:, None, :]).reshape(-1, 16)
    W_AB = (qAB @ _T_AB_MAT).reshape(-1, 4, 4)
    W_C = (qC @ _T_C_MAT).reshape(-1, 4, 16)
    return W_AB, W_C


def _rotations_from_eigvec(v: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(R_X, R_Y, R_Z) from eigenvectors v (..., 20) = [q_X; q_YZ] (eq. 16-18)."""
    qX = v[..., :4]
    Q = v[..., 4:].reshape(v.shape[:-1] + (4, 4))  # q_Y q_Z^T, row index Y, column Z (eq. 8)
    U, _, Vt = np.linalg.svd(Q)
    return _rot_from_wxyz(qX), _rot_from_wxyz(U[..., :, 0]), _rot_from_wxyz(Vt[..., 0, :])


def _rotation_cost(
    RA: FloatArray, RB: FloatArray, RC: FloatArray, RX: FloatArray, RY: FloatArray, RZ: FloatArray
) -> FloatArray:
    """Sum over samples of theta(R_A R_X R_B (R_Y R_C R_Z)^T), for candidates (..., 3, 3)."""
    L = RA @ RX[..., None, :, :] @ RB
    R = RY[..., None, :, :] @ RC @ RZ[..., None, :, :]
    cost: FloatArray = rotation_angle(L @ np.swapaxes(R, -1, -2)).sum(axis=-1)
    return cost


def spread_subset(RA: FloatArray, RC: FloatArray, k: int) -> IntArray:
    """Indices of k samples spread over the joint (R_A, R_C) configurations.

    Greedy farthest-point selection in the chordal metric, started from the sample
    farthest from the mean: taking the first k samples instead fails on data recorded
    with one robot held still at the start (the NAO data set does this).
    Deterministic in the data, not in its order (up to exact ties).
    """
    m = RA.shape[0]
    if k >= m:
        return np.arange(m)
    f = np.concatenate([RA.reshape(m, 9), RC.reshape(m, 9)], axis=1)
    d = ((f - f.mean(axis=0)) ** 2).sum(axis=1)
    chosen = [int(np.argmax(d))]
    dmin = ((f - f[chosen[0]]) ** 2).sum(axis=1)
    for _ in range(k - 1):
        nxt = int(np.argmax(dmin))
        chosen.append(nxt)
        dmin = np.minimum(dmin, ((f - f[nxt]) ** 2).sum(axis=1))
    return np.sort(np.array(chosen))


@functools.lru_cache(maxsize=16)
def _sign_patterns(k: int) -> FloatArray:
    """The 2^(k-1) sign patterns of Appendix A, first sample's sign fixed to +1."""
    rest = np.array(list(itertools.product([1.0, -1.0], repeat=k - 1))).reshape(-1, k - 1)
    out = np.concatenate([np.ones((rest.shape[0], 1)), rest], axis=1)
    out.flags.writeable = False
    return out


def paper_initial(
    RA: FloatArray, RB: FloatArray, RC: FloatArray, keep: int = 5, shortlist: int = 16
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Section II-C1 with the Appendix A enumeration over all given samples (k <= 10).

    All 2^(k-1) sign patterns (the first sample's sign is fixed: -q is the same rotation)
    are ranked at once (see the shortlist below); of the best, the `keep` patterns with
    the smallest eigenvalue of W~^T W~ (eq. 15) are decoded and the one with the smallest
    rotation residual over the given samples is returned (as the authors' code does).
    """
    k = RA.shape[0]
    if k > 12:
        raise ValueError("paper_initial enumerates 2^(k-1) patterns: pass at most 12 samples")
    W_AB, W_C = _w_blocks(RA, RB, RC)
    S_aa = W_AB.reshape(-1, 4).T @ W_AB.reshape(-1, 4)
    S_cc = W_C.reshape(-1, 16).T @ W_C.reshape(-1, 16)
    K = np.swapaxes(W_AB, 1, 2) @ W_C  # per-sample cross block W_AB^T W_C
    signs = _sign_patterns(k)
    # Shortlist: a pattern whose W~^T W~ (eq. 15) is singular has a singular 4x4 Schur
    # complement S_aa - C S_cc^-1 C^T (the q_YZ block is fixed across patterns), and the
    # Schur complements of all patterns cost one small batched eigvalsh. The shortlisted
    # patterns then get the exact 20x20 eigen-decomposition of the paper.
    G = np.linalg.pinv(S_cc)
    KG = (K @ G).reshape(4 * k, 16)
    Q = (KG @ K.reshape(4 * k, 16).T).reshape(k, 4, k, 4).transpose(0, 2, 1, 3)
    pairs = (signs[:, :, None] * signs[:, None, :]).reshape(-1, k * k)
    schur = S_aa - (pairs @ Q.reshape(k * k, 16)).reshape(-1, 4, 4)
    proxy = np.linalg.eigvalsh(schur)[:, 0]
    short = np.argsort(proxy, kind="stable")[: min(shortlist, len(proxy))]
    cross = -(signs[short] @ K.reshape(k, 64)).reshape(-1, 4, 16)  # [W_AB, -W_C] of eq. (10), signs (19)-(20)
    M = np.empty((len(short), 20, 20))
    M[:, :4, :4] = S_aa
    M[:, 4:, 4:] = S_cc
    M[:, :4, 4:] = cross
    M[:, 4:, :4] = np.swapaxes(cross, 1, 2)
    evals, evecs = np.linalg.eigh(M)
    best = np.argsort(evals[:, 0], kind="stable")[: min(keep, len(evals))]
    RX, RY, RZ = _rotations_from_eigvec(evecs[best, :, 0])
    cost = _rotation_cost(RA, RB, RC, RX, RY, RZ)
    j = int(np.argmin(cost))
    return RX[j], RY[j], RZ[j]


def _solve_signed(W_AB: FloatArray, W_C: FloatArray, signs: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eq. (13)-(18) for one known sign per sample, over all samples.

    W~^T W~ is assembled block by block (W_AB^T W_AB, the signed cross block and
    W_C^T W_C) with matrix products over all samples at once.
    """
    m = W_AB.shape[0]
    a = W_AB.reshape(4 * m, 4)
    c = W_C.reshape(4 * m, 16)
    M = np.empty((20, 20))
    M[:4, :4] = a.T @ a
    M[4:, 4:] = c.T @ c
    cross = -((signs[:, None, None] * W_AB).reshape(4 * m, 4).T @ c)
    M[:4, 4:] = cross
    M[4:, :4] = cross.T
    _, evecs = np.linalg.eigh(M)
    return _rotations_from_eigvec(evecs[:, 0])


def kronecker_initial(
    RA: FloatArray, RB: FloatArray, RC: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Linear initializer from vec(R_A R_X R_B) = (R_Z^T (x) R_Y) vec(R_C); m >= 10."""
    m = RA.shape[0]
    # kron(R_B^T, R_A)[3i+k, 3j+l] = R_B[j, i] R_A[k, l] (column-major vec convention).
    Kb = (RB.transpose(0, 2, 1)[:, :, None, :, None] * RA[:, None, :, None, :]).reshape(m, 9, 9)
    c = np.swapaxes(RC, 1, 2).reshape(m, 9)  # column-major vec(R_C)
    # Normal equations of [Kb_i, -(c_i^T (x) I_9)] [x; w] = 0. Kb_i is orthogonal, so the
    # x-block is m I; the w-block is (sum c c^T) (x) I_9 and is eliminated in closed form.
    # T[r, j, k] = sum_i c_i[j] Kb_i[k, r]: -N_xw reshaped [x-row, j, k] (matrix products,
    # not multi-operand einsum: this runs on every default solve).
    T = (c.T @ Kb.reshape(m, 81)).reshape(9, 9, 9).transpose(2, 0, 1)
    Cinv = np.linalg.pinv(c.T @ c)
    Tj = T.transpose(1, 0, 2).reshape(9, 81)  # [j, (r, k)]
    CT = (Cinv @ Tj).reshape(9, 9, 9)  # [l, r, k]
    S = m * np.eye(9) - np.tensordot(CT, Tj.reshape(9, 9, 9), axes=([0, 2], [0, 2]))
    _, vecs = np.linalg.eigh(S)
    x = vecs[:, 0]
    if np.linalg.det(x.reshape(3, 3).T) < 0:
        x = -x
    RX = project_to_so3(x.reshape(3, 3).T)
    w = Cinv @ np.tensordot(x, T, axes=(0, 0))  # w[j, k] = vec(K)[9j + k] = K[k, j]
    Kmat = w.T
    # Rearrange K = R_Z^T (x) R_Y into vec(R_Z^T) vec(R_Y)^T (row-major) and split it.
    Rr = Kmat.reshape(3, 3, 3, 3).transpose(0, 2, 1, 3).reshape(9, 9)
    U, s, Vt = np.linalg.svd(Rr)
    Zt = U[:, 0].reshape(3, 3)
    Yr = Vt[0].reshape(3, 3)
    if np.linalg.det(Zt) < 0:
        Zt, Yr = -Zt, -Yr
    return RX, project_to_so3(Yr), project_to_so3(Zt.T)


def hybrid_initial(
    RA: FloatArray, RB: FloatArray, RC: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Kronecker estimate -> one quaternion sign per sample -> eq. (13) once over all m."""
    RX, RY, RZ = kronecker_initial(RA, RB, RC)
    qX, qY, qZ = quat_wxyz(RX), quat_wxyz(RY), quat_wxyz(RZ)
    W_AB, W_C = _w_blocks(RA, RB, RC)
    lhs = W_AB @ qX
    rhs = W_C @ np.kron(qY, qZ)
    signs = np.where(np.einsum("mk,mk->m", lhs, rhs) >= 0, 1.0, -1.0)
    return _solve_signed(W_AB, W_C, signs)
