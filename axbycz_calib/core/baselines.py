"""The paper's comparison baselines (Section II-B): AX = XB, AX = YB, two-step, three-step.

This module owns the classical, non-simultaneous calibrations the paper compares against:

* `hand_eye_axxb(A, B)` -- AX = XB from relative motions: Park & Martin 1994 (default)
  or Horaud & Dornaika 1995 (the paper's reference [17]) for the rotation, then the
  translation by linear least squares.
* `robot_world_axyb(A, B)` -- A_i X = Y B_i from absolute poses: Shah 2013 (Kronecker
  product, default) or Li et al. 2010 (the paper's reference [28]), optionally refined
  by Gauss-Newton on SE(3) x SE(3).
* `two_step(set1, set2)` and `three_step(set1, set2)` -- the paper's pipelines for
  AXB = YCZ from two acquisitions (Section III-B): set 1 with the marker robot (C) held
  still while the sensor robot moves, set 2 with the sensor robot (A) held still while the
  marker robot moves.

Relative motions: by default from *all pairs* (i < j) of samples, A_ij = G_j^-1 G_i and
B_ij = H_j H_i^-1 for a loop G_i X H_i = const -- exactly what OpenCV's
`calibrateHandEye` does, so the two agree to rounding on the same data. That is
m (m - 1) / 2 motions (4950 at m = 100), built with one vectorized product; pass
`pairs="consecutive"` (i, i + 1) or `pairs="reference"` (0, i) for linear cost at large m.

OpenCV correspondences (checked in test/test_baselines.py):
  cv2.calibrateHandEye(R_gripper2base=G, t_gripper2base, R_target2cam=H, ...) returns
  R_cam2gripper = X of G_i X H_i = const.
  cv2.calibrateRobotWorldHandEye(R_world2cam=A_i, ..., R_base2gripper=B_i, ...) returns
  (base2world, gripper2cam) = (X, Y) of A_i X = Y B_i.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike

from axbycz_calib.core.errors import DegenerateDataError, InputError, NotEnoughSamplesError
from axbycz_calib.core.lie import (
    exp_so3,
    invert,
    log_so3,
    make_pose,
    matrix_from_quat_xyzw,
    project_to_so3,
    quat_xyzw_from_matrix,
    skew,
)
from axbycz_calib.core.types import FloatArray, IntArray
from axbycz_calib.core.validate import check_pose_array

__all__ = [
    "relative_motions",
    "hand_eye_axxb",
    "robot_world_axyb",
    "two_step",
    "three_step",
]

# Smallest eigenvalue of the rotation normal matrix relative to the largest below which
# the rotation axes are taken to be all parallel (Park & Martin need two non-parallel ones).
_DEGENERATE_RATIO = 1e-12


def _poses(T: object, name: str, minimum: int) -> FloatArray:
    """(n, 4, 4) rigid transforms (`validate.check_pose_array`) with at least `minimum`."""
    P = check_pose_array(T, name)
    if P.shape[0] < minimum:
        raise NotEnoughSamplesError(
            f"{name}: {P.shape[0]} samples, at least {minimum} are needed"
        )
    return P


def _same_length(name: str, *arrays: FloatArray) -> None:
    n = {a.shape[0] for a in arrays}
    if len(n) != 1:
        raise InputError(f"{name}: arrays have different lengths {[a.shape[0] for a in arrays]}")


def _pair_indices(n: int, pairs: str) -> tuple[IntArray, IntArray]:
    if pairs == "all":
        return np.triu_indices(n, k=1)
    if pairs == "consecutive":
        return np.arange(n - 1), np.arange(1, n)
    if pairs == "reference":
        return np.zeros(n - 1, dtype=int), np.arange(1, n)
    raise InputError(f"pairs must be 'all', 'consecutive' or 'reference', got {pairs!r}")


def relative_motions(
    G: ArrayLike, H: ArrayLike, pairs: str = "all", groups: ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """Relative motions of a constant loop G_i X H_i = K, for AX = XB.

    G_i X H_i = G_j X H_j gives (G_j^-1 G_i) X = X (H_j H_i^-1). Returns (A_rel, B_rel),
    each (k, 4, 4), over the pairs (i, j) chosen by `pairs`: "all" (i < j, OpenCV's
    choice), "consecutive" (j = i + 1) or "reference" ((0, j) for j >= 1). `groups`
    (n,) labels acquisitions with different constants K (the still robot moved between
    them): pairs are then formed within each group only (a loop over groups, not samples).
    """
    Gp = _poses(G, "G", 2)
    Hp = _poses(H, "H", 2)
    _same_length("relative_motions", Gp, Hp)
    if groups is None:
        i, j = _pair_indices(Gp.shape[0], pairs)
    else:
        labels = np.asarray(groups)
        if labels.shape != (Gp.shape[0],):
            raise InputError(f"groups: expected shape ({Gp.shape[0]},), got {labels.shape}")
        ii, jj = [], []
        for g in np.unique(labels):
            members = np.flatnonzero(labels == g)
            if members.size >= 2:
                a, b = _pair_indices(members.size, pairs)
                ii.append(members[a])
                jj.append(members[b])
        if not ii:
            raise NotEnoughSamplesError("relative_motions: no group holds two samples")
        i, j = np.concatenate(ii), np.concatenate(jj)
    A_rel = invert(Gp[j]) @ Gp[i]
    B_rel = Hp[j] @ invert(Hp[i])
    return A_rel, B_rel


def _translation_axxb(A: FloatArray, B: FloatArray, R: FloatArray) -> FloatArray:
    """t_X from (I - R_A) t_X = t_A - R_X t_B stacked over all motions (least squares)."""
    M = (np.eye(3) - A[:, :3, :3]).reshape(-1, 3)
    d = (A[:, :3, 3] - B[:, :3, 3] @ R.T).reshape(-1)
    t: FloatArray = np.linalg.lstsq(M, d, rcond=None)[0]
    return t


def _check_axes(S: FloatArray, what: str) -> None:
    # Rank 2 is enough (the det = +1 polar factor is then still unique); rank <= 1 means
    # every rotation axis is parallel and the rotation about that axis is free.
    ev = np.linalg.eigvalsh(S)
    if not ev[-1] > 0 or ev[1] <= _DEGENERATE_RATIO * ev[-1]:
        raise DegenerateDataError(
            f"{what}: the relative rotations are all about one axis (or zero)",
            advice="add samples rotated about another axis",
        )


def hand_eye_axxb(A: ArrayLike, B: ArrayLike, method: str = "park") -> FloatArray:
    """Solve A_k X = X B_k from relative motions A, B (k, 4, 4); returns X (4, 4).

    method="park" (Park & Martin 1994): alpha_k = log R_Ak, beta_k = log R_Bk satisfy
    alpha_k = R_X beta_k, so with M = sum beta_k alpha_k^T, R_X = (M^T M)^(-1/2) M^T, which
    is the orthogonal polar factor U V^T of M^T = U S V^T (computed by SVD: the same value,
    better conditioned). method="horaud" (Horaud & Dornaika 1995, the paper's [17]): the
    unit quaternion minimizing sum |q_Ak q_X - q_X q_Bk|^2, an eigenvector of a 4x4 matrix.
    Then t_X by least squares from (I - R_Ak) t_X = t_Ak - R_X t_Bk. Needs two motions with
    non-parallel rotation axes.
    """
    Ap = _poses(A, "A (relative motions)", 2)
    Bp = _poses(B, "B (relative motions)", 2)
    _same_length("hand_eye_axxb", Ap, Bp)
    if method == "park":
        alpha = log_so3(Ap[:, :3, :3])
        beta = log_so3(Bp[:, :3, :3])
        M = beta.T @ alpha  # sum_k beta_k alpha_k^T
        _check_axes(M.T @ M, "AX = XB")
        R = project_to_so3(M.T)  # U diag(1, 1, det) V^T: = U V^T whenever that is a rotation
    elif method == "horaud":
        qa = quat_xyzw_from_matrix(Ap[:, :3, :3])  # w >= 0: A_k and B_k have the same angle,
        qb = quat_xyzw_from_matrix(Bp[:, :3, :3])  # so equal scalar parts fix the signs
        D = _quat_left(qa) - _quat_right(qb)  # q_A q_X - q_X q_B = (Q(q_A) - W(q_B)) q_X
        S = np.einsum("kji,kjl->il", D, D)
        w, V = np.linalg.eigh(S)
        if not w[-1] > 0 or w[1] <= _DEGENERATE_RATIO * w[-1]:
            raise DegenerateDataError(
                "AX = XB: the relative rotations are all about one axis (or zero)",
                advice="add samples rotated about another axis",
            )
        R = matrix_from_quat_xyzw(V[:, 0])
    else:
        raise InputError(f"hand_eye_axxb: method must be 'park' or 'horaud', got {method!r}")
    return make_pose(R, _translation_axxb(Ap, Bp, R))


def _quat_left(q: FloatArray) -> FloatArray:
    """Matrix of p -> q p for quaternions [x, y, z, w] (vectors in the same order)."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([w, -z, y, x], -1),
            np.stack([z, w, -x, y], -1),
            np.stack([-y, x, w, z], -1),
            np.stack([-x, -y, -z, w], -1),
        ],
        -2,
    )


def _quat_right(q: FloatArray) -> FloatArray:
    """Matrix of p -> p q for quaternions [x, y, z, w]."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([w, z, -y, x], -1),
            np.stack([-z, w, x, y], -1),
            np.stack([y, -x, w, z], -1),
            np.stack([-x, -y, -z, w], -1),
        ],
        -2,
    )


def _normalize_rotation(M: FloatArray) -> FloatArray:
    """Nearest rotation to a scaled rotation estimate whose overall sign is unknown."""
    det = np.linalg.det(M)
    if not abs(det) > 1e-12:
        raise DegenerateDataError(
            "AX = YB: the rotation estimate is singular (rotations about one axis?)",
            advice="add samples rotated about another axis",
        )
    return project_to_so3(np.sign(det) * M)


def robot_world_axyb(
    A: ArrayLike,
    B: ArrayLike,
    method: str = "shah",
    *,
    refine: bool = False,
    sigma: tuple[float, float] = (1e-3, 1e-3),
    max_iterations: int = 50,
) -> tuple[FloatArray, FloatArray]:
    """Solve A_i X = Y B_i from absolute poses A, B (n, 4, 4); returns (X, Y).

    method="shah" (Shah 2013): A X B^T = Y gives vec(R_Y) = (R_B ⊗ R_A) vec(R_X) (column-
    major vec), so vec(R_X), vec(R_Y) are the leading right / left singular vectors of
    T = sum_i R_Bi ⊗ R_Ai, each projected onto SO(3); then [R_Ai, -I][t_X; t_Y] =
    R_Y t_Bi - t_Ai by least squares. method="li" (Li et al. 2010, the paper's [28]): one
    linear least-squares system in vec(R_X), vec(R_Y), t_X, t_Y (12 equations per sample),
    rotations projected afterwards (the translations are taken as solved, like OpenCV).

    refine=True then minimizes sum_i |log R_Ei / sigma[0]|^2 + |t_Ei / sigma[1]|^2 of
    E_i = (A_i X)(Y B_i)^-1 (the paper's eq. 75) by Gauss-Newton on SE(3) x SE(3); `sigma`
    (rad, m) only sets the relative weight of rotation and translation.
    Needs three samples whose relative rotations are about two non-parallel axes.
    """
    A = _poses(A, "A", 3)
    B = _poses(B, "B", 3)
    _same_length("robot_world_axyb", A, B)
    RA, tA, RB, tB = A[:, :3, :3], A[:, :3, 3], B[:, :3, :3], B[:, :3, 3]
    n = A.shape[0]
    if method == "shah":
        # kron(RB, RA)[3a + c, 3b + d] = RB[a, b] RA[c, d], summed over samples
        T = np.einsum("nab,ncd->acbd", RB, RA).reshape(9, 9)
        U, s, Vt = np.linalg.svd(T)
        if not s[0] - s[1] > 1e-9 * s[0]:
            # a repeated leading singular value leaves vec(R_X) undetermined
            raise DegenerateDataError(
                "AX = YB: the rotations do not determine R_X and R_Y",
                advice="add samples rotated about another axis",
            )
        RX = _normalize_rotation(Vt[0].reshape(3, 3, order="F"))
        RY = _normalize_rotation(U[:, 0].reshape(3, 3, order="F"))
        M = np.zeros((n, 3, 6))
        M[:, :, :3] = RA
        M[:, :, 3:] = -np.eye(3)
        d = tB @ RY.T - tA
        t, *_ = np.linalg.lstsq(M.reshape(-1, 6), d.reshape(-1), rcond=None)
        X, Y = make_pose(RX, t[:3]), make_pose(RY, t[3:])
    elif method == "li":
        # Row-major vec: vec_r(RA RX) = (RA ⊗ I) vec_r(RX), vec_r(RY RB) = (I ⊗ RB^T) vec_r(RY)
        I3 = np.eye(3)
        M = np.zeros((n, 12, 24))
        M[:, :9, :9] = np.einsum("nab,cd->nacbd", RA, I3).reshape(n, 9, 9)
        M[:, :9, 9:18] = -np.einsum("ab,ndc->nacbd", I3, RB).reshape(n, 9, 9)
        # R_Y t_B + t_Y - R_A t_X = t_A: (I ⊗ t_B^T) vec_r(R_Y)
        M[:, 9:, 9:18] = np.einsum("ab,nc->nabc", I3, tB).reshape(n, 3, 9)
        M[:, 9:, 18:21] = -RA
        M[:, 9:, 21:24] = I3
        d = np.zeros((n, 12))
        d[:, 9:] = tA
        solution, _, _, sv = np.linalg.lstsq(M.reshape(-1, 24), d.reshape(-1), rcond=None)
        x = cast(FloatArray, solution)
        if not sv[-1] > 1e-10 * sv[0]:
            raise DegenerateDataError(
                "AX = YB: the rotations do not determine R_X and R_Y",
                advice="add samples rotated about another axis",
            )
        RX, RY = x[:9].reshape(3, 3), x[9:18].reshape(3, 3)
        if not min(abs(np.linalg.det(RX)), abs(np.linalg.det(RY))) > 1e-3:
            # The rotation rows are homogeneous: only the translation rows fix the scale of
            # vec(R), and when t_B barely varies (e.g. a robot that only turns its wrist)
            # least squares shrinks R towards 0 instead.
            raise DegenerateDataError(
                "AX = YB (Li): the linear solution's rotation collapsed towards zero because "
                "the translations of B barely vary; use method='shah'",
                advice="move the robot's flange to different positions, not only orientations",
            )
        RX, RY = _normalize_rotation(RX), _normalize_rotation(RY)
        X, Y = make_pose(RX, x[18:21]), make_pose(RY, x[21:24])
    else:
        raise InputError(f"robot_world_axyb: method must be 'shah' or 'li', got {method!r}")
    if refine:
        X, Y = _refine_axyb(A, B, X, Y, sigma, max_iterations)
    return X, Y


def _jl_inv(phi: FloatArray) -> FloatArray:
    """Inverse left Jacobian of SO(3), (n, 3) -> (n, 3, 3): d log(Exp(w) R) = J_l^-1 w."""
    th = np.linalg.norm(phi, axis=-1)
    K = skew(phi)
    small = th < 1e-5
    ths = np.where(small, 1.0, th)
    c = np.where(
        small,
        1.0 / 12.0 + th**2 / 720.0,
        1.0 / ths**2 - (1.0 + np.cos(ths)) / (2.0 * ths * np.sin(ths)),
    )
    J: FloatArray = np.eye(3) - 0.5 * K + c[:, None, None] * (K @ K)
    return J


def _axyb_residual(
    A: FloatArray, B: FloatArray, X: FloatArray, Y: FloatArray, w: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """E_i = A_i X (Y B_i)^-1, its rotation vector and the weighted 6-vector residual."""
    E = A @ X @ invert(Y @ B)
    phi = log_so3(E[:, :3, :3])
    return E, phi, np.concatenate([phi * w[0], E[:, :3, 3] * w[1]], axis=1)


def _refine_axyb(
    A: FloatArray, B: FloatArray, X: FloatArray, Y: FloatArray, sigma: tuple[float, float], max_iterations: int
) -> tuple[FloatArray, FloatArray]:
    """Gauss-Newton (with step halving) on left perturbations X <- Exp(dx) X, Y <- Exp(dy) Y.

    E_i(d) = A_i Exp(dx) X B_i^-1 Y^-1 Exp(-dy) = Exp(Ad_Ai dx - Ad_Ei dy) E_i to first
    order; a left perturbation Exp([w; v]) E moves log R_E by J_l^-1 w and t_E by
    v - [t_E]x w.
    """
    w = np.array([1.0 / sigma[0], 1.0 / sigma[1]])
    n = A.shape[0]
    E, phi, r = _axyb_residual(A, B, X, Y, w)
    cost = float(np.sum(r * r))
    for _ in range(max_iterations):
        # d(residual)/d(eps), eps = [w; v] left perturbation of E: (n, 6, 6)
        De = np.zeros((n, 6, 6))
        De[:, :3, :3] = _jl_inv(phi) * w[0]
        De[:, 3:, :3] = -skew(E[:, :3, 3]) * w[1]
        De[:, 3:, 3:] = np.eye(3) * w[1]
        J = np.concatenate([De @ _adjoint(A), -De @ _adjoint(E)], axis=2).reshape(-1, 12)
        step, *_ = np.linalg.lstsq(J, -r.reshape(-1), rcond=None)
        for _half in range(20):
            Xn = _exp_se3(step[:6]) @ X
            Yn = _exp_se3(step[6:]) @ Y
            En, phin, rn = _axyb_residual(A, B, Xn, Yn, w)
            cn = float(np.sum(rn * rn))
            if cn <= cost:
                break
            step = 0.5 * step
        else:
            break
        X, Y, E, phi, r = Xn, Yn, En, phin, rn
        done = cost - cn <= 1e-14 * max(cost, 1e-300) or np.max(np.abs(step)) < 1e-13
        cost = cn
        if done:
            break
    return X, Y


def _adjoint(T: FloatArray) -> FloatArray:
    """Ad_T for eps = [w; v]: T Exp(eps) T^-1 = Exp(Ad_T eps); (..., 4, 4) -> (..., 6, 6)."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    Ad = np.zeros(T.shape[:-2] + (6, 6))
    Ad[..., :3, :3] = R
    Ad[..., 3:, 3:] = R
    Ad[..., 3:, :3] = skew(t) @ R
    return Ad


def _exp_se3(eps: FloatArray) -> FloatArray:
    """Exp of eps = [w; v] (first-order translation is enough for a GN step)."""
    R = exp_so3(eps[:3])
    th = np.linalg.norm(eps[:3])
    K = skew(eps[:3])
    if th < 1e-8:
        V = np.eye(3) + 0.5 * K
    else:
        V = np.eye(3) + (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * (K @ K)
    return make_pose(R, V @ eps[3:])


def _split(data: Any, name: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(A, B, C) from a 3-sequence or an object with .A, .B, .C (e.g. simulate.SimData)."""
    if all(hasattr(data, k) for k in ("A", "B", "C")):
        A, B, C = data.A, data.B, data.C
    else:
        try:
            A, B, C = data
        except (TypeError, ValueError):
            raise InputError(f"{name}: expected (A, B, C) or an object with .A .B .C") from None
    A = _poses(A, f"{name} A", 3)
    B = _poses(B, f"{name} B", 3)
    C = _poses(C, f"{name} C", 3)
    _same_length(name, A, B, C)
    return A, B, C


def two_step(
    set1: Any,
    set2: Any,
    *,
    axxb: str = "park",
    axyb: str = "shah",
    refine: bool = False,
    pairs: str = "all",
    groups1: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The paper's two-step pipeline (Section II-B-2, III-B); returns (X, Y, Z).

    Step 1, set 1 (marker robot C still): A_i X B_i = Y C Z is constant, so
    (A_j^-1 A_i) X = X (B_j B_i^-1): X from AX = XB. Step 2, set 2 (sensor robot A still):
    (A_i X B_i) Z^-1 = Y C_i is AX = YB in (Z^-1, Y). The paper used Horaud & Dornaika and
    Li et al. (axxb="horaud", axyb="li"); the defaults are Park & Martin and Shah.
    `groups1` labels set 1's samples by acquisition when the still robot stood at a
    different pose in each (see `relative_motions`); step 2 needs no grouping.
    """
    A1, B1, _ = _split(set1, "set1")
    A2, B2, C2 = _split(set2, "set2")
    X = hand_eye_axxb(*relative_motions(A1, B1, pairs, groups1), method=axxb)
    W, Y = robot_world_axyb(A2 @ X @ B2, C2, method=axyb, refine=refine)
    return X, Y, invert(W)


def three_step(
    set1: Any,
    set2: Any,
    *,
    axxb: str = "park",
    pairs: str = "all",
    groups1: ArrayLike | None = None,
    groups2: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The paper's three-step pipeline (Section II-B-1, III-B); returns (X, Y, Z).

    Step 1: X from AX = XB on set 1, as in `two_step`. Step 2, set 2 (A still):
    C_i Z B_i^-1 = Y^-1 A X is constant, so (C_j^-1 C_i) Z = Z (B_j^-1 B_i): Z from
    AX = XB. Step 3: Y by least squares over all
    samples of both sets: R_Y = argmax tr(R_Y^T sum_i R_Ai R_X R_Bi R_Z^T R_Ci^T) (the
    SO(3) projection of that sum), then t_Y = mean_i (t of A_i X B_i Z^-1 - R_Y t_Ci).
    `groups1`, `groups2`: acquisition labels of each set's samples (see `two_step`).
    """
    A1, B1, C1 = _split(set1, "set1")
    A2, B2, C2 = _split(set2, "set2")
    X = hand_eye_axxb(*relative_motions(A1, B1, pairs, groups1), method=axxb)
    Z = hand_eye_axxb(*relative_motions(C2, invert(B2), pairs, groups2), method=axxb)
    A, B, C = np.concatenate([A1, A2]), np.concatenate([B1, B2]), np.concatenate([C1, C2])
    P = A @ X @ B @ invert(Z)  # = Y C_i
    RY = project_to_so3(np.einsum("nij,nkj->ik", P[:, :3, :3], C[:, :3, :3]))
    tY = np.mean(P[:, :3, 3] - C[:, :3, 3] @ RY.T, axis=0)
    return X, make_pose(RY, tY), Z
