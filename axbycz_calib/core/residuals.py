"""The measurement model of AXB = YCZ: noise, residuals, their covariances and Jacobian.

Owns `NoiseModel` / `DEFAULT_NOISE` (per-stream noise of A, B, C), the residual of a
sample (its angle and norm, eq. 71-73, and its 6-vector, eq. 2-3), the first-order 6x6
covariance of that residual propagated from the noise, its closed-form whitening, the
Jacobian with respect to X, Y, Z, and what is built from them: the chi-square(6)
statistic `mahalanobis` and the Cramér-Rao bound `fisher_covariance`.

Measurement noise is R_meas = R Exp(eps), t_meas = t + eta (the paper's eq. 67-68 with
Gaussian noise), isotropic per stream. A pose estimate T = (R, t) is perturbed as
(Exp(phi) R, t + rho); the 18-vector order is [phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import gammaincinv

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import exp_so3, invert, log_so3, rotation_angle, skew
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
    "Whitener",
    "whitener",
    "jacobian",
    "mahalanobis",
    "fisher_covariance",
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

    def __post_init__(self) -> None:
        for name in ("rot_a", "trans_a", "rot_b", "trans_b", "rot_c", "trans_c"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"noise.{name} = {v!r}: must be a finite sigma >= 0")
        if self.rot_a + self.rot_b + self.rot_c <= 0 or self.trans_a + self.trans_b + self.trans_c <= 0:
            raise InputError("noise: at least one rotation and one translation sigma must be > 0")


#: Used when ``noise=None``: only the ratios matter then (the covariance is rescaled by
#: the residuals). Robots: 0.05 deg, 0.3 mm; tracker: 0.1 deg, 0.5 mm per axis.
DEFAULT_NOISE = NoiseModel(
    rot_a=np.radians(0.05), trans_a=0.0003, rot_b=np.radians(0.1), trans_b=0.0005,
    rot_c=np.radians(0.05), trans_c=0.0003,
)


def chi2_6_quantile(p: float) -> float:
    """Quantile of chi-square(6), the law of `mahalanobis` for inliers: 2 P^-1(3, p) with
    P the regularized lower incomplete gamma function (what scipy.stats.chi2.ppf computes,
    bit for bit, without scipy.stats' import time and per-call cost)."""
    return float(2.0 * gammaincinv(3.0, p))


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
    E = (A @ X @ B) @ invert(Y @ C @ Z)
    trans: FloatArray = np.linalg.norm(E[:, :3, 3], axis=1)
    return rotation_angle(E[:, :3, :3]), trans


def residual_vectors(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray
) -> FloatArray:
    """r_i = [log(R_L R_R^T); t_L - t_R], (m, 6), L = A_i X B_i, R = Y C_i Z (eq. 2-3)."""
    L = A @ X @ B
    R = Y @ C @ Z
    r = np.empty((A.shape[0], 6))
    r[:, :3] = log_so3(L[:, :3, :3] @ np.swapaxes(R[:, :3, :3], 1, 2))
    r[:, 3:] = L[:, :3, 3] - R[:, :3, 3]
    return r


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
        st = noise.trans_a**2 + noise.trans_b**2 + noise.trans_c**2
        self.b: FloatArray = sa * a + sc * c
        eye = np.eye(3)
        aa = np.einsum("mi,mi->m", a, a)[:, None, None] * eye - a[:, :, None] * a[:, None, :]
        cc = np.einsum("mi,mi->m", c, c)[:, None, None] * eye - c[:, :, None] * c[:, None, :]
        self.S_tt: FloatArray = sa * aa + sc * cc + st * eye
        b = self.b
        bb = np.einsum("mi,mi->m", b, b)[:, None, None] * eye - b[:, :, None] * b[:, None, :]
        M = self.S_tt - bb / self.s_r
        l11 = np.sqrt(M[:, 0, 0])
        l21 = M[:, 1, 0] / l11
        l31 = M[:, 2, 0] / l11
        l22 = np.sqrt(M[:, 1, 1] - l21 * l21)
        l32 = (M[:, 2, 1] - l31 * l21) / l22
        l33 = np.sqrt(M[:, 2, 2] - l31 * l31 - l32 * l32)
        self._l = (l11, l21, l31, l22, l32, l33)

    def apply(self, V: FloatArray) -> FloatArray:
        """L^-1 V for V of shape (m, 6) or (m, 6, k)."""
        vec = V.ndim == 2
        if vec:
            V = V[:, :, None]
        rho, t = V[:, :3], V[:, 3:]
        b = self.b[:, :, None]
        # t' = t - rho x b / s_r, column by column (b broadcast over the k columns).
        cx = np.stack(
            [rho[:, 1] * b[:, 2] - rho[:, 2] * b[:, 1],
             rho[:, 2] * b[:, 0] - rho[:, 0] * b[:, 2],
             rho[:, 0] * b[:, 1] - rho[:, 1] * b[:, 0]],
            axis=1,
        )
        tp = t - cx / self.s_r
        l11, l21, l31, l22, l32, l33 = (x[:, None] for x in self._l)
        y1 = tp[:, 0] / l11
        y2 = (tp[:, 1] - l21 * y1) / l22
        y3 = (tp[:, 2] - l31 * y1 - l32 * y2) / l33
        out = np.concatenate([rho / np.sqrt(self.s_r), y1[:, None], y2[:, None], y3[:, None]], axis=1)
        return out[:, :, 0] if vec else out


def whitener(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray, noise: NoiseModel
) -> Whitener:
    """The `Whitener` of the residual covariances of samples (A, B, C) at (X, Y, Z)."""
    a, c = _lever_arms(A, B, C, X, Y, Z)
    return Whitener(a, c, noise)


def _inv_left_jacobian(rho: FloatArray) -> FloatArray:
    """J_l^-1(rho) of SO(3): log(Exp(d) Exp(rho)) = rho + J_l^-1(rho) d + O(d^2)."""
    th2 = np.einsum("mi,mi->m", rho, rho)
    th = np.sqrt(th2)
    small = th < 1e-4
    safe = np.where(small, 1.0, th)
    coef = np.where(
        small, 1.0 / 12.0 + th2 / 720.0,
        1.0 / (safe * safe) - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)),
    )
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
    Jw = whitener(A, B, C, X, Y, Z, noise).apply(jacobian(A, B, C, X, Y, Z))
    flat = Jw.reshape(-1, 18)
    return np.linalg.inv(flat.T @ flat)
