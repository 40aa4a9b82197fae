"""The measurement model of AXB = YCZ: noise, residuals, their covariances and Jacobian.

Owns `NoiseModel` / `DEFAULT_NOISE` (per-stream noise of A, B, C), the residual of a
sample (its angle and norm, eq. 71-73, and its 6-vector, eq. 2-3), the first-order 6x6
covariance of that residual propagated from the noise, its closed-form whitening, the
Jacobian with respect to X, Y, Z, and what is built from them: the weighted normal
equations `normal_equations` (the joint refinement's one pass over the data, from the
Jacobian's 3x3 block structure rather than the dense (6m x 18) matrix), the chi-square(6)
statistic `mahalanobis` and the Cramér-Rao bound `fisher_covariance`.

Measurement noise is R_meas = R Exp(eps), t_meas = t + eta (the paper's eq. 67-68 with
Gaussian noise), isotropic per stream. A pose estimate T = (R, t) is perturbed as
(Exp(phi) R, t + rho); the 18-vector order is [phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, cast

import numpy as np

from axbycz_calib.core.batch import blocks
from axbycz_calib.core.chi2 import chi2_quantile
from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import exp_so3, invert, log_so3, log_so3_product, rotation_angle, skew
from axbycz_calib.core.types import FloatArray

__all__ = [
    "NoiseModel",
    "DEFAULT_NOISE",
    "CHI2_6_MEDIAN",
    "chi2_6_quantile",
    "b_from",
    "residuals",
    "residual_vectors",
    "residual_covariances",
    "sample_information",
    "Whitener",
    "whitener",
    "jacobian",
    "NormalEquations",
    "normal_equations",
    "mahalanobis",
    "fisher_covariance",
    "lever_arms",
]


@dataclass(frozen=True)
class NoiseModel:
    """Per-axis 1-sigma of the measurement noise: rotation (rad) and translation (m).

    Rotation noise is a right perturbation R Exp(eps), eps ~ N(0, rot^2 I); translation
    noise is additive, eta ~ N(0, trans^2 I) (the paper's eq. 67-68 with Gaussian noise).
    """

    rot_a: float
    trans_a: float
    rot_b: float
    trans_b: float
    rot_c: float
    trans_c: float
    #: per-axis 1-sigma (m) of a point tracker's measured position (`core.points`);
    #: None = trans_b (the position part of a pose tracker's noise)
    point_b: float | None = None

    def __post_init__(self) -> None:
        for name in ("rot_a", "trans_a", "rot_b", "trans_b", "rot_c", "trans_c", "point_b"):
            v = getattr(self, name)
            if name == "point_b" and v is None:
                continue
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"noise.{name} = {v!r}: must be a finite sigma >= 0")
        if self.rot_a + self.rot_b + self.rot_c <= 0 or self.trans_a + self.trans_b + self.trans_c <= 0:
            raise InputError("noise: at least one rotation and one translation sigma must be > 0")

    def scaled(self, variance_factor: float) -> NoiseModel:
        """The six pose sigmas times the square root of ``variance_factor``."""
        f = float(np.sqrt(variance_factor))
        return NoiseModel(self.rot_a * f, self.trans_a * f, self.rot_b * f, self.trans_b * f, self.rot_c * f,
                          self.trans_c * f)


#: Used when ``noise=None``: only the ratios matter then (the covariance is rescaled by
#: the residuals). Robots: 0.05 deg, 0.3 mm; tracker: 0.1 deg, 0.5 mm per axis.
DEFAULT_NOISE = NoiseModel(
    rot_a=np.radians(0.05), trans_a=0.0003, rot_b=np.radians(0.1), trans_b=0.0005,
    rot_c=np.radians(0.05), trans_c=0.0003,
)


def chi2_6_quantile(p: float) -> float:
    """Quantile of chi-square(6), the law of `mahalanobis` for inliers (`chi2.chi2_quantile`)."""
    return chi2_quantile(p, 6)


#: The median of chi-square(6).
CHI2_6_MEDIAN = chi2_6_quantile(0.5)


def b_from(A: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray) -> FloatArray:
    """The B that closes A X B = Y C Z (eq. 1 solved for B): X^-1 A^-1 Y C Z, (..., 4, 4)."""
    B: FloatArray = invert(X) @ invert(A) @ (Y @ C @ Z)
    return B


def residuals(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Rotation angle (rad, eq. 72) and translation norm (m, eq. 73) of
    E_i = (A_i X B_i)(Y C_i Z)^-1 (eq. 71)."""
    # From 3x3 blocks: R_E = R_L R_R^T, t_E = t_L - R_E t_R (no 4x4 products or inverse).
    RA, YC, RL, RR, u, a, c, q = _sides(A, B, C, X, Y, Z)
    RE = RL @ np.swapaxes(RR, 1, 2)
    tE = (a + A[:, :3, 3]) - np.einsum("mij,mj->mi", RE, q + Y[:3, 3])
    trans: FloatArray = np.linalg.norm(tE, axis=1)
    return rotation_angle(RE), trans


def residual_vectors(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray
) -> FloatArray:
    """r_i = [log(R_L R_R^T); t_L - t_R], (m, 6), L = A_i X B_i, R = Y C_i Z (eq. 2-3)."""
    return _parts(A, B, C, X, Y, Z).r


class _Parts(NamedTuple):
    """Per-sample pieces of the residual shared by its whitening and its Jacobian:
    R_A, R_Y R_C, u = R_A R_X t_B, the lever arms a and c (see `_lever_arms`),
    q = t_R - t_Y = R_Y R_C t_Z + R_Y t_C, and r (m, 6)."""

    RA: FloatArray
    YC: FloatArray
    u: FloatArray
    a: FloatArray
    c: FloatArray
    q: FloatArray
    r: FloatArray


def _sides(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray
) -> tuple[FloatArray, ...]:
    """Both sides of eq. (1) from 3x3 blocks (no 4x4 products): R_A, Y_C = R_Y R_C,
    R_L = R_A R_X R_B, R_R = Y_C R_Z, u = R_A R_X t_B, a = u + R_A t_X (t_L = a + t_A),
    c = Y_C t_Z and q = c + R_Y t_C (t_R = q + t_Y)."""
    m = A.shape[0]
    RA, RX, RY = A[:, :3, :3], X[:3, :3], Y[:3, :3]
    YC = RY @ C[:, :3, :3]
    RL = RA @ (RX @ B[:, :3, :3])
    RR = (YC.reshape(-1, 3) @ Z[:3, :3]).reshape(m, 3, 3)
    u = np.einsum("mij,mj->mi", RA, B[:, :3, 3] @ RX.T)
    a = u + np.einsum("mij,j->mi", RA, X[:3, 3])
    c = np.einsum("mij,j->mi", YC, Z[:3, 3])
    q = c + C[:, :3, 3] @ RY.T
    return RA, YC, RL, RR, u, a, c, q


def _parts(A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray) -> _Parts:
    """`_sides` and the residual r of eq. (2)-(3)."""
    RA, YC, RL, RR, u, a, c, q = _sides(A, B, C, X, Y, Z)
    r = np.empty((A.shape[0], 6))
    r[:, :3] = log_so3_product(RL, RR)
    r[:, 3:] = (a + A[:, :3, 3]) - (q + Y[:3, 3])
    return _Parts(RA, YC, u, a, c, q, r)


def _lever_arms(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """a = R_A (R_X t_B + t_X) (hand -> marker) and c = R_Y R_C t_Z (flange -> tool), in
    the sensor base frame: the lever arms that turn A's and C's rotation noise into
    position error."""
    RA = A[:, :3, :3]
    tB = B[:, :3, 3]
    a: FloatArray = np.einsum("mij,mj->mi", RA, tB @ X[:3, :3].T + X[:3, 3])
    c: FloatArray = np.einsum("mij,j->mi", C[:, :3, :3], Z[:3, 3]) @ Y[:3, :3].T
    return a, c


def residual_covariances(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """First-order covariance (m, 6, 6) of r_i from the noise on A_i, B_i, C_i.

    With R_A -> R_A Exp(eps_A): dr = [R_A eps_A; -[a]^ R_A eps_A] where a = R_A (R_X t_B +
    t_X) is the lever arm from the hand to the marker; R_C -> R_C Exp(eps_C) gives
    dr = [-R_Y R_C eps_C; [c]^ R_Y R_C eps_C] with c = R_Y R_C t_Z; R_B's noise enters the
    rotation only; translation noises add to the translation block. Hence
        S_rr = (sA^2 + sB^2 + sC^2) I,  S_rt = [b]^ with b = sA^2 a + sC^2 c,
        S_tt = sA^2 (|a|^2 I - a a^T) + sC^2 (|c|^2 I - c c^T) + (tA^2 + tB^2 + tC^2) I.
    """
    a, c = _lever_arms(A, B, C, X, Y, Z)
    w = Whitener(a, c, noise)
    S = np.zeros((A.shape[0], 6, 6))
    S[:, :3, :3] = w.s_r * np.eye(3)
    S[:, :3, 3:] = skew(w.b)
    S[:, 3:, :3] = -skew(w.b)
    S[:, 3:, 3:] = w.S_tt
    return S


class Whitener:
    """Applies L_i^-1 for S_i = L_i L_i^T of `residual_covariances`, in closed form.

    Block LDL^T: the rotation block is s_r I; the translation part is decorrelated by
    t' = t - [b]^T rho / s_r (= t - rho x b / s_r) and whitened by the 3x3 Cholesky
    factor of the Schur complement S_tt - (|b|^2 I - b b^T) / s_r, all element-wise
    over samples (batched LAPACK calls on 6x6 blocks cost 20x more).
    """

    def __init__(self, a: FloatArray, c: FloatArray, noise: NoiseModel) -> None:
        sa, sc = noise.rot_a**2, noise.rot_c**2
        self.s_r = sa + noise.rot_b**2 + sc
        self._sa, self._sc, self._a, self._c = sa, sc, a, c
        self._st = noise.trans_a**2 + noise.trans_b**2 + noise.trans_c**2
        self.b: FloatArray = sa * a + sc * c
        b = self.b
        # The Schur complement M = S_tt - (|b|^2 I - b b^T) / s_r entry by entry:
        # M_jk = d delta_jk - sA^2 a_j a_k - sC^2 c_j c_k + b_j b_k / s_r.
        a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
        c0, c1, c2 = c[:, 0], c[:, 1], c[:, 2]
        bs = b / self.s_r
        b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
        d = sa * (a0 * a0 + a1 * a1 + a2 * a2) + sc * (c0 * c0 + c1 * c1 + c2 * c2) + self._st
        d -= b0 * bs[:, 0] + b1 * bs[:, 1] + b2 * bs[:, 2]

        def entry(j: int, k: int) -> FloatArray:
            out: FloatArray = -sa * a[:, j] * a[:, k] - sc * c[:, j] * c[:, k] + b[:, j] * bs[:, k]
            return out

        l11 = np.sqrt(d + entry(0, 0))
        l21 = entry(1, 0) / l11
        l31 = entry(2, 0) / l11
        l22 = np.sqrt(d + entry(1, 1) - l21 * l21)
        l32 = (entry(2, 1) - l31 * l21) / l22
        l33 = np.sqrt(d + entry(2, 2) - l31 * l31 - l32 * l32)
        self._l = (l11, l21, l31, l22, l32, l33)

    @property
    def S_tt(self) -> FloatArray:  # noqa: N802 - the block's name in the docstrings
        """The translation block (m, 3, 3) of S_i (see `residual_covariances`)."""
        a, c, eye = self._a, self._c, np.eye(3)
        aa = np.einsum("mi,mi->m", a, a)[:, None, None] * eye - a[:, :, None] * a[:, None, :]
        cc = np.einsum("mi,mi->m", c, c)[:, None, None] * eye - c[:, :, None] * c[:, None, :]
        out: FloatArray = self._sa * aa + self._sc * cc + self._st * eye
        return out

    def lower_solve(self, V: FloatArray) -> FloatArray:
        """L_t^-1 V for decorrelated translation rows V stored row-first, (3, m, k)."""
        l11, l21, l31, l22, l32, l33 = (x[:, None] for x in self._l)
        out = np.empty(V.shape)
        tmp = np.empty(V.shape[1:])
        np.divide(V[0], l11, out=out[0])
        np.multiply(out[0], l21, out=tmp)
        np.subtract(V[1], tmp, out=out[1])
        out[1] /= l22
        np.multiply(out[0], l31, out=tmp)
        np.subtract(V[2], tmp, out=out[2])
        np.multiply(out[1], l32, out=tmp)
        out[2] -= tmp
        out[2] /= l33
        return out

    def apply_transpose(self, V: FloatArray) -> FloatArray:
        """L^-T V for V of shape (m, 6): with ``V = apply(r)`` this is S^-1 r."""
        l11, l21, l31, l22, l32, l33 = self._l
        z = np.empty(V.shape)
        z[:, 5] = V[:, 5] / l33
        z[:, 4] = (V[:, 4] - l32 * z[:, 5]) / l22
        z[:, 3] = (V[:, 3] - l21 * z[:, 4] - l31 * z[:, 5]) / l11
        # L^-1 = [[I / sqrt(s_r), 0], [L_t^-1 [b / s_r]^, L_t^-1]], transposed
        z[:, :3] = V[:, :3] / np.sqrt(self.s_r) - _cross(self.b / self.s_r, z[:, 3:])
        return z

    def apply(self, V: FloatArray) -> FloatArray:
        """L^-1 V for V of shape (m, 6) or (m, 6, k)."""
        vec = V.ndim == 2
        if vec:
            V = V[:, :, None]
        rho, t = V[:, :3].transpose(1, 0, 2), V[:, 3:].transpose(1, 0, 2)
        out = np.empty((6,) + V.shape[:1] + V.shape[2:])
        out[:3] = rho / np.sqrt(self.s_r)
        # t' = t - rho x b / s_r = t + [b / s_r]^ rho, column by column.
        out[3:] = self.lower_solve(t + _cross_rows(self.b / self.s_r, rho))
        res: FloatArray = out.transpose(1, 0, 2)
        return res[:, :, 0] if vec else res


def _cross_rows(v: FloatArray, M: FloatArray) -> FloatArray:
    """[v]^ M for v (m, 3) and M stored row-first (3, m, k): v x each column of M."""
    v0, v1, v2 = (v[:, i, None] for i in range(3))
    out = np.empty(M.shape)
    out[0] = v1 * M[2] - v2 * M[1]
    out[1] = v2 * M[0] - v0 * M[2]
    out[2] = v0 * M[1] - v1 * M[0]
    return out


def whitener(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel
) -> Whitener:
    """The `Whitener` of the residual covariances of samples (A, B, C) at (X, Y, Z)."""
    a, c = _lever_arms(A, B, C, X, Y, Z)
    return Whitener(a, c, noise)


def _inv_left_jacobian(rho: FloatArray) -> FloatArray:
    """J_l^-1(rho) of SO(3): log(Exp(d) Exp(rho)) = rho + J_l^-1(rho) d + O(d^2)."""
    _, coef = _jl_coef(rho)
    K = skew(rho)
    out: FloatArray = np.eye(3) - 0.5 * K + coef[:, None, None] * (K @ K)
    return out


def jacobian(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray,
    r: FloatArray | None = None,
) -> FloatArray:
    """d r_i / d [phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z], (m, 6, 18).

    Exact first derivatives (the rotation rows carry J_l^-1 of the residual and R_E),
    so Gauss-Newton's fixed point is the stationary point of the weighted cost; with
    ``r=None`` the rotation rows are taken at r_i = 0 (R_E = I).
    """
    RA = A[:, :3, :3]
    RC, tC = C[:, :3, :3], C[:, :3, 3]
    RX, RY, tZ = X[:3, :3], Y[:3, :3], Z[:3, 3]
    tB = B[:, :3, 3]
    m = A.shape[0]
    YC = RY @ RC
    J = np.zeros((m, 6, 18))
    # Block by block: batched (m,3,3) products only (numpy's stacked matmul with wide
    # right operands is far slower).
    if r is None:
        J[:, :3, 0:3] = RA
        J[:, :3, 6:9] = -np.eye(3)
        J[:, :3, 12:15] = -YC
    else:
        Jinv = _inv_left_jacobian(r[:, :3])
        # Y and Z perturb R_E on the right: R_E Exp(-v) = Exp(-R_E v) R_E.
        JRE = Jinv @ exp_so3(r[:, :3])
        J[:, :3, 0:3] = Jinv @ RA
        J[:, :3, 6:9] = -JRE
        J[:, :3, 12:15] = -(JRE @ YC)
    J[:, 3:, 0:3] = -(RA @ skew(tB @ RX.T))
    J[:, 3:, 3:6] = RA
    J[:, 3:, 6:9] = skew(YC @ tZ + tC @ RY.T)
    J[:, 3:, 9:12] = -np.eye(3)
    J[:, 3:, 15:18] = -YC
    return J


class NormalEquations(NamedTuple):
    """What `normal_equations` returns: H = sum J_i^T S_i^-1 J_i (18x18), g = sum J_i^T
    S_i^-1 r_i (18), d2_i = r_i^T S_i^-1 r_i (m), the residuals r_i (m, 6) and the
    whitener of each sample block; H is None when not asked for (``(slice, Whitener)``, to judge a step from this point
    with these weights)."""

    H: FloatArray | None
    g: FloatArray
    d2: FloatArray
    r: FloatArray
    whiteners: list[tuple[slice, Whitener]]


#: Samples per block of `normal_equations` with and without H (measured fastest at
#: m = 10 000: the (k, 3, 19) rows of H stay in cache, the gradient's arrays are small).
_BLOCK_H = 2048
_BLOCK_G = 4096

#: Columns of [phi_X, phi_Y, phi_Z, r] among the 19 of [J | r]: the only non-zero ones
#: of the rotation rows.
_ROT_COLS = np.array([0, 1, 2, 6, 7, 8, 12, 13, 14, 18])


def _jl_coef(v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """|v|^2 and the coefficient of [v]^2 in J_l^-1(v) (see `_inv_left_jacobian`)."""
    th2 = np.einsum("mi,mi->m", v, v)
    th = np.sqrt(th2)
    small = th < 1e-4
    safe = np.where(small, 1.0, th)
    coef = np.where(
        small, 1.0 / 12.0 + th2 / 720.0,
        1.0 / (safe * safe) - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)),
    )
    return th2, coef


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """a x b for (m, 3) arrays (np.cross's generic axis handling costs more than this)."""
    out = np.empty(a.shape)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _gradient(p: _Parts, z: FloatArray) -> FloatArray:
    """sum_i J_i^T z_i (18) for z_i = S_i^-1 r_i, from `jacobian`'s blocks transposed:
    J_l^-1(r)^T = J_l^-1(-r) and back, so only 3-vector products per sample."""
    zr, zt = z[:, :3], z[:, 3:]
    v = p.r[:, :3]
    th2, coef = _jl_coef(v)
    sym = coef[:, None] * (v * np.einsum("mi,mi->m", v, zr)[:, None] - th2[:, None] * zr) + zr
    half = 0.5 * _cross(v, zr)
    k = v.shape[0]
    # w1 = J_l^-1(-r) z_r = J_l^-1(r)^T z_r, w2 = J_l^-1(r) z_r
    WA = np.empty((k, 3, 2))
    WA[:, :, 0] = sym + half + _cross(p.u, zt)
    WA[:, :, 1] = zt
    WY = np.empty((k, 3, 2))
    WY[:, :, 0] = sym - half
    WY[:, :, 1] = zt
    ga = np.tensordot(p.RA, WA, axes=([0, 1], [0, 1]))  # sum R_A^T [w1 + u x z_t, z_t]
    gy = np.tensordot(p.YC, WY, axes=([0, 1], [0, 1]))  # sum Y_C^T [w2, z_t]
    g = np.empty(18)
    g[0:3], g[3:6] = ga[:, 0], ga[:, 1]
    g[6:9] = -(WY[:, :, 0] + _cross(p.q, zt)).sum(axis=0)
    g[9:12] = -zt.sum(axis=0)
    g[12:15], g[15:18] = -gy[:, 0], -gy[:, 1]
    return g


def _whitened_rows(p: _Parts, wh: Whitener, exact: bool) -> tuple[FloatArray, FloatArray]:
    """L_i^-1 [J_i | r_i] in two parts, stored row-first: the rotation rows (3, k, 10) on
    `_ROT_COLS` (the others are zero) and the translation rows (3, k, 19); `jacobian`'s
    blocks, built from 3x3 products only. With R_E = Exp(r): J_l^-1(r) R_E = J_r^-1(r)
    = J_l^-1(-r)."""
    k = p.r.shape[0]
    rot = np.empty((3, k, 10))
    RA = p.RA.transpose(1, 0, 2)
    YC = p.YC.transpose(1, 0, 2)
    if exact:
        v = p.r[:, :3]
        th2, coef = _jl_coef(v)
        # coef [v]^2 = coef (v v^T - |v|^2 I); J_l^-1(+-v) = I -+ [v]^/2 + coef [v]^2.
        sym = (coef[:, None, None] * v[:, :, None]) * v[:, None, :]
        d = 1.0 - coef * th2
        for i in range(3):
            sym[:, i, i] += d
        half = 0.5 * skew(v)
        JRE = sym + half
        rot[:, :, 0:3] = ((sym - half) @ p.RA).transpose(1, 0, 2)
        rot[:, :, 3:6] = -JRE.transpose(1, 0, 2)
        rot[:, :, 6:9] = -(JRE @ p.YC).transpose(1, 0, 2)
    else:
        rot[:, :, 0:3] = RA
        rot[:, :, 3:6] = -np.eye(3)[:, None, :]
        rot[:, :, 6:9] = -YC
    rot[:, :, 9] = p.r[:, :3].T
    # Translation rows decorrelated: J_t + [b / s_r]^ J_r (see `Whitener.apply`).
    cr = _cross_rows(wh.b / wh.s_r, rot)
    trans = np.empty((3, k, 19))
    trans[:, :, 0:3] = cr[:, :, 0:3] - _cross_rows(p.u, RA)  # R_A [R_X t_B]^ = [R_A R_X t_B]^ R_A
    trans[:, :, 3:6] = RA
    q0, q1, q2 = p.q[:, 0], p.q[:, 1], p.q[:, 2]
    trans[:, :, 6:9] = cr[:, :, 3:6]
    trans[0, :, 7] -= q2
    trans[0, :, 8] += q1
    trans[1, :, 6] += q2
    trans[1, :, 8] -= q0
    trans[2, :, 6] -= q1
    trans[2, :, 7] += q0
    trans[:, :, 9:12] = -np.eye(3)[:, None, :]
    trans[:, :, 12:15] = cr[:, :, 6:9]
    trans[:, :, 15:18] = -YC
    trans[:, :, 18] = p.r[:, 3:].T + cr[:, :, 9]
    rot *= 1.0 / np.sqrt(wh.s_r)
    return rot, wh.lower_solve(trans)


def normal_equations(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel,
    exact: bool = True, hessian: bool = True,
) -> NormalEquations:
    """H = sum J_i^T S_i^-1 J_i, g = sum J_i^T S_i^-1 r_i and d2_i = r_i^T S_i^-1 r_i at
    (X, Y, Z) in one pass over the samples, block by block (`batch.blocks`): the same
    numbers as whitening `jacobian` and `residual_vectors` with `whitener`, from the
    Jacobian's 3x3 block structure (its zero and identity blocks never formed). With
    ``exact=False`` the rotation rows are taken at r_i = 0, as ``jacobian(r=None)``;
    with ``hessian=False`` only g (of the exact Jacobian) and d2 are computed (about
    half the work), H is None."""
    m = A.shape[0]
    H19 = np.zeros((19, 19))
    g = np.zeros(18)
    d2 = np.empty(m)
    r = np.empty((m, 6))
    whs = []
    for sl in blocks(m, _BLOCK_H if hessian else _BLOCK_G):
        p = _parts(A[sl], B[sl], C[sl], X, Y, Z)
        r[sl] = p.r
        wh = Whitener(p.a, p.c, noise)
        whs.append((sl, wh))
        if not hessian:
            y = wh.apply(p.r)
            d2[sl] = np.einsum("mi,mi->m", y, y)
            g += _gradient(p, wh.apply_transpose(y))
            continue
        rot, trans = _whitened_rows(p, wh, exact)
        flat_r, flat_t = rot.reshape(-1, 10), trans.reshape(-1, 19)
        H19 += flat_t.T @ flat_t
        H19[np.ix_(_ROT_COLS, _ROT_COLS)] += flat_r.T @ flat_r
        d2[sl] = np.einsum("jm,jm->m", rot[:, :, 9], rot[:, :, 9])
        d2[sl] += np.einsum("jm,jm->m", trans[:, :, 18], trans[:, :, 18])
    if not hessian:
        return NormalEquations(None, g, d2, r, whs)
    return NormalEquations(H19[:18, :18].copy(), H19[:18, 18].copy(), d2, r, whs)


def sample_information(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """Per sample, [G_i | y_i]^T [G_i | y_i] (m, 19, 19) with G_i = L_i^-1 J_i and
    y_i = L_i^-1 r_i (the exact Jacobian): H_i = [:18, :18], g_i = [:18, 18],
    d2_i = [18, 18]; `normal_equations`' terms before the sum, from the same whitened rows."""
    if A.shape[0] == 1:
        return _one_sample_information(A[0], B[0], C[0], X, Y, Z, noise)
    p = _parts(A, B, C, X, Y, Z)
    rot, trans = _whitened_rows(p, Whitener(p.a, p.c, noise), True)
    out: FloatArray = np.einsum("jmi,jmk->mik", trans, trans)
    out[:, _ROT_COLS[:, None], _ROT_COLS] += np.einsum("jmi,jmk->mik", rot, rot)
    return out


def _one_sample_information(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """`sample_information` of one sample (4x4 poses), as (1, 19, 19): the same rows as
    `_whitened_rows` built densely (6 x 19) and whitened by S's Cholesky factor, which is
    the `Whitener`'s L (the numbers to rounding; a few dozen 2-D operations instead of the
    batched form's hundred, for a sample fed on its own)."""
    RA, RX, RY = A[:3, :3], X[:3, :3], Y[:3, :3]
    YC = RY @ C[:3, :3]
    u = RA @ (RX @ B[:3, 3])
    a = u + RA @ X[:3, 3]
    c = YC @ Z[:3, 3]
    q = c + RY @ C[:3, 3]
    v = log_so3((RA @ (RX @ B[:3, :3])) @ (YC @ Z[:3, :3]).T)
    th2, coef = _jl_coef(v[None])
    sym = (coef[0] * v[:, None]) * v[None, :] + (1.0 - coef[0] * th2[0]) * np.eye(3)
    half = 0.5 * skew(v)
    JRE = sym + half
    W = np.zeros((6, 19))
    W[:3, 0:3] = (sym - half) @ RA
    W[:3, 6:9] = -JRE
    W[:3, 12:15] = -(JRE @ YC)
    W[:3, 18] = v
    W[3:, 0:3] = -(skew(u) @ RA)
    W[3:, 3:6] = RA
    W[3:, 6:9] = skew(q)
    W[3:, 9:12] = -np.eye(3)
    W[3:, 15:18] = -YC
    W[3:, 18] = (a + A[:3, 3]) - (q + Y[:3, 3])
    sa, sc = noise.rot_a**2, noise.rot_c**2
    b = sa * a + sc * c
    S = np.empty((6, 6))
    S[:3, :3] = (sa + noise.rot_b**2 + sc) * np.eye(3)
    S[:3, 3:] = skew(b)
    S[3:, :3] = -S[:3, 3:]
    S[3:, 3:] = (sa * (a @ a) + sc * (c @ c) + noise.trans_a**2 + noise.trans_b**2 + noise.trans_c**2) * np.eye(3) \
        - sa * np.outer(a, a) - sc * np.outer(c, c)
    G = np.linalg.solve(np.linalg.cholesky(S), W)
    out: FloatArray = (G.T @ G)[None]
    return out


def mahalanobis(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """r_i^T S_i^-1 r_i per sample: chi-square with 6 degrees of freedom for inliers."""
    rw = whitener(A, B, C, X, Y, Z, noise).apply(residual_vectors(A, B, C, X, Y, Z))
    d2: FloatArray = np.einsum("mi,mi->m", rw, rw)
    return d2


def fisher_covariance(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel
) -> FloatArray:
    """Cramér-Rao bound (18x18) for X, Y, Z with Gaussian noise on A, B, C, evaluated at
    the true poses: (sum_i J_i^T S_i^-1 J_i)^-1 (Gauss-Helmert Fisher information, the
    true A_i, C_i eliminated as nuisance parameters)."""
    H = normal_equations(A, B, C, X, Y, Z, noise, exact=False).H
    assert H is not None
    cov = cast(FloatArray, np.linalg.inv(H))
    return cov


def lever_arms(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The lever arms (a, c), each (m, 3), of `residual_covariances`: a = R_A (R_X t_B +
    t_X) from the hand to the marker, c = R_Y R_C t_Z from the flange to the marker, in
    the sensor base frame (the cell's model couples robots through a)."""
    return _lever_arms(A, B, C, X, Y, Z)
