"""AXB = YCZ solver: `calibrate` and the model it fits.

Methods
-------
``method="paper"`` — Wu et al. 2016, Section II-C, step by step: closed-form rotations
from quaternions (eq. 4-18, Appendix A sign enumeration; see `closed_form`), iterative
rotation refinement F~ dr = c~ (eq. 25-37, stop at |dr| < 1e-10 or 100 iterations, as the
authors' code), then translations by linear least squares (eq. 38-45). One deliberate
fix: q_Y, q_Z are recovered from q_YZ by a rank-1 SVD (see `closed_form`).

``method="joint"`` (default) — beyond the paper: X, Y, Z refined together on SE(3) by
Levenberg-Marquardt with an analytic Jacobian, each sample's 6-vector residual
r_i = [log(R_L R_R^T); t_L - t_R] (L = A_i X B_i, R = Y C_i Z, eq. 2-3) weighted by the
inverse of its own 6x6 covariance propagated from the noise of A, B and C (rotation-
translation cross terms included), re-evaluated at each accepted step: a first-order
maximum-likelihood (Gauss-Helmert) estimate. Its covariance is returned; with
``noise=None`` the default `NoiseModel` sets relative weights and the covariance is
scaled by the a-posteriori variance factor of the residuals.

Perturbations: a pose estimate T = (R, t) is perturbed as (Exp(phi) R, t + rho); the
18-vector order is [phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z]. Measurement noise is
R_meas = R Exp(eps), t_meas = t + eta (as in the paper's eq. 67-68), isotropic per stream.

Initial values (``init``): ``"enumerate"`` (the paper's, on a well-spread subset of <= 10
samples), ``"kron"``, ``"hybrid"`` (see `closed_form`), ``"auto"``, or a tuple (X0, Y0, Z0)
of 3x3 rotations or 4x4 poses. ``"auto"``: ``method="paper"`` uses ``"enumerate"``;
``method="joint"`` uses ``"hybrid"`` from 30 samples on (faster, and more accurate there)
and ``"enumerate"`` below.

Minimum sample counts (Section II-D): 3 for refinement from a given initial value (9
rotation unknowns, 3 independent equations per sample); 5 for the quaternion
initializer (with m <= 4, W~^T W~ (20x20) has rank <= 16 and its null space holds
several candidates); 10 for the Kronecker initializer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from axbycz_calib.core import closed_form
from axbycz_calib.core import observability as obs_mod
from axbycz_calib.core.batch import blocks
from axbycz_calib.core.errors import CalibrationError, ConvergenceError, InputError, NotEnoughSamplesError
from axbycz_calib.core.lie import exp_so3, invert, log_so3, make_pose, project_to_so3, rotation_angle, skew
from axbycz_calib.core.validate import check_poses

__all__ = [
    "NoiseModel",
    "DEFAULT_NOISE",
    "CalibrationResult",
    "calibrate",
    "residuals",
    "residual_vectors",
    "residual_covariances",
    "mahalanobis",
    "quick_fit",
    "fisher_covariance",
    "METHODS",
    "INITS",
]

METHODS = ("joint", "paper")
INITS = ("auto", "enumerate", "kron", "hybrid")
_ENUMERATE_SAMPLES = 10  # the paper's "first ten sets of data" (Section III-B)
_HYBRID_FROM = 30
_PREFIT_SAMPLES = 2000  # above this, the closed form runs on a subset of this size
# scipy.stats.chi2.ppf(0.5, 6) and chi2.ppf(0.999, 6): constants, as scipy.stats costs
# 0.1 s to import and 0.1 ms per call.
_CHI2_6_MEDIAN = 5.348120627447116
_CHI2_6_Q999 = 22.457744484825326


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


@dataclass
class CalibrationResult:
    """What `calibrate` returns. Residuals are of E_i = (A_i X B_i)(Y C_i Z)^-1 (eq. 71-73)."""

    X: np.ndarray
    Y: np.ndarray
    Z: np.ndarray
    method: str
    init: str
    iterations: int
    converged: bool
    rotation_residuals: np.ndarray
    translation_residuals: np.ndarray
    inliers: np.ndarray
    observability: obs_mod.Observability
    covariance: np.ndarray | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def n_samples(self) -> int:
        return int(self.inliers.size)

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())

    @property
    def rms_rotation(self) -> float:
        return float(np.sqrt(np.mean(self.rotation_residuals[self.inliers] ** 2)))

    @property
    def rms_translation(self) -> float:
        return float(np.sqrt(np.mean(self.translation_residuals[self.inliers] ** 2)))

    @property
    def median_rotation(self) -> float:
        return float(np.median(self.rotation_residuals[self.inliers]))

    @property
    def median_translation(self) -> float:
        return float(np.median(self.translation_residuals[self.inliers]))

    @property
    def sigma(self) -> dict[str, tuple[float, float]] | None:
        """1-sigma per unknown: (rotation rad, translation m), each the RMS of the error
        vector's norm (sqrt of the trace of its 3x3 covariance block); None if unknown."""
        if self.covariance is None:
            return None
        d = np.diag(self.covariance)
        return {
            k: (float(np.sqrt(d[6 * j : 6 * j + 3].sum())), float(np.sqrt(d[6 * j + 3 : 6 * j + 6].sum())))
            for j, k in enumerate("XYZ")
        }


# --------------------------------------------------------------------------- model

def _split(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return T[..., :3, :3], T[..., :3, 3]


def residuals(A, B, C, X, Y, Z) -> tuple[np.ndarray, np.ndarray]:
    """Rotation angle (rad) and translation norm (m) of E_i = (A_i X B_i)(Y C_i Z)^-1."""
    E = (A @ X @ B) @ invert(Y @ C @ Z)
    return rotation_angle(E[:, :3, :3]), np.linalg.norm(E[:, :3, 3], axis=1)


def residual_vectors(A, B, C, X, Y, Z) -> np.ndarray:
    """r_i = [log(R_L R_R^T); t_L - t_R], (m, 6), L = A_i X B_i, R = Y C_i Z (eq. 2-3)."""
    L = A @ X @ B
    R = Y @ C @ Z
    r = np.empty((A.shape[0], 6))
    r[:, :3] = log_so3(L[:, :3, :3] @ np.swapaxes(R[:, :3, :3], 1, 2))
    r[:, 3:] = L[:, :3, 3] - R[:, :3, 3]
    return r


def _lever_arms(A, B, C, X, Y, Z) -> tuple[np.ndarray, np.ndarray]:
    """a = R_A (R_X t_B + t_X) (hand -> marker) and c = R_Y R_C t_Z (flange -> tool), in
    the sensor base frame: the lever arms that turn A's and C's rotation noise into
    position error."""
    RA = A[:, :3, :3]
    tB = B[:, :3, 3]
    a = np.einsum("mij,mj->mi", RA, tB @ X[:3, :3].T + X[:3, 3])
    c = np.einsum("mij,j->mi", C[:, :3, :3], Z[:3, 3]) @ Y[:3, :3].T
    return a, c


def residual_covariances(A, B, C, X, Y, Z, noise: NoiseModel) -> np.ndarray:
    """First-order covariance (m, 6, 6) of r_i from the noise on A_i, B_i, C_i.

    With R_A -> R_A Exp(eps_A): dr = [R_A eps_A; -[a]^ R_A eps_A] where a = R_A (R_X t_B +
    t_X) is the lever arm from the hand to the marker; R_C -> R_C Exp(eps_C) gives
    dr = [-R_Y R_C eps_C; [c]^ R_Y R_C eps_C] with c = R_Y R_C t_Z; R_B's noise enters the
    rotation only; translation noises add to the translation block. Hence
        S_rr = (sA^2 + sB^2 + sC^2) I,  S_rt = [b]^ with b = sA^2 a + sC^2 c,
        S_tt = sA^2 (|a|^2 I - a a^T) + sC^2 (|c|^2 I - c c^T) + (tA^2 + tB^2 + tC^2) I.
    """
    a, c = _lever_arms(A, B, C, X, Y, Z)
    w = _Whitener(a, c, noise)
    S = np.zeros((A.shape[0], 6, 6))
    S[:, :3, :3] = w.s_r * np.eye(3)
    S[:, :3, 3:] = skew(w.b)
    S[:, 3:, :3] = -skew(w.b)
    S[:, 3:, 3:] = w.S_tt
    return S


class _Whitener:
    """Applies L_i^-1 for S_i = L_i L_i^T of `residual_covariances`, in closed form.

    Block LDL^T: the rotation block is s_r I; the translation part is decorrelated by
    t' = t - [b]^T rho / s_r (= t - rho x b / s_r) and whitened by the 3x3 Cholesky
    factor of the Schur complement S_tt - (|b|^2 I - b b^T) / s_r, all element-wise
    over samples (batched LAPACK calls on 6x6 blocks cost 20x more).
    """

    def __init__(self, a: np.ndarray, c: np.ndarray, noise: NoiseModel) -> None:
        sa, sc = noise.rot_a**2, noise.rot_c**2
        self.s_r = sa + noise.rot_b**2 + sc
        st = noise.trans_a**2 + noise.trans_b**2 + noise.trans_c**2
        self.b = sa * a + sc * c
        eye = np.eye(3)
        aa = np.einsum("mi,mi->m", a, a)[:, None, None] * eye - a[:, :, None] * a[:, None, :]
        cc = np.einsum("mi,mi->m", c, c)[:, None, None] * eye - c[:, :, None] * c[:, None, :]
        self.S_tt = sa * aa + sc * cc + st * eye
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

    def apply(self, V: np.ndarray) -> np.ndarray:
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


def _whitener(A, B, C, X, Y, Z, noise: NoiseModel) -> _Whitener:
    a, c = _lever_arms(A, B, C, X, Y, Z)
    return _Whitener(a, c, noise)


def _inv_left_jacobian(rho: np.ndarray) -> np.ndarray:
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
    return np.eye(3) - 0.5 * K + coef[:, None, None] * (K @ K)


def _jacobian(A, B, C, X, Y, Z, r: np.ndarray | None = None) -> np.ndarray:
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


def mahalanobis(A, B, C, X, Y, Z, noise: NoiseModel) -> np.ndarray:
    """r_i^T S_i^-1 r_i per sample: chi-square with 6 degrees of freedom for inliers."""
    rw = _whitener(A, B, C, X, Y, Z, noise).apply(residual_vectors(A, B, C, X, Y, Z))
    return np.einsum("mi,mi->m", rw, rw)


def fisher_covariance(A, B, C, X, Y, Z, noise: NoiseModel) -> np.ndarray:
    """Cramér-Rao bound (18x18) for X, Y, Z with Gaussian noise on A, B, C, evaluated at
    the true poses: (sum_i J_i^T S_i^-1 J_i)^-1 (Gauss-Helmert Fisher information, the
    true A_i, C_i eliminated as nuisance parameters)."""
    Jw = _whitener(A, B, C, X, Y, Z, noise).apply(_jacobian(A, B, C, X, Y, Z))
    flat = Jw.reshape(-1, 18)
    return np.linalg.inv(flat.T @ flat)


def _update(X, Y, Z, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    out = []
    for j, T in enumerate((X, Y, Z)):
        N = np.eye(4)
        N[:3, :3] = exp_so3(d[6 * j : 6 * j + 3]) @ T[:3, :3]
        N[:3, 3] = T[:3, 3] + d[6 * j + 3 : 6 * j + 6]
        out.append(N)
    return out[0], out[1], out[2]


# ------------------------------------------------------------------ paper, Sec. II-C

def _refine_rotations(A, B, C, RX, RY, RZ, tol=1e-10, max_iter=100):
    """Eq. (25)-(37): Gauss-Newton on the linearized rotation equation."""
    it = 0
    converged = False
    while it < max_iter:
        FF, Fc = obs_mod.rotation_normal(A, B, C, RX, RY, RZ)
        # eq. (36); lstsq so that rank-deficient data reach the observability check
        dr = np.linalg.lstsq(FF, Fc, rcond=None)[0]
        RX = exp_so3(dr[0:3]) @ RX  # eq. (37)
        RY = exp_so3(dr[3:6]) @ RY
        RZ = exp_so3(dr[6:9]) @ RZ
        it += 1
        if not np.all(np.isfinite(dr)):
            raise ConvergenceError("rotation refinement produced non-finite values")
        if np.linalg.norm(dr) < tol:
            converged = True
            break
    return RX, RY, RZ, it, converged


def _solve_translations(A, B, C, RX, RY, RZ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (38)-(45): t = (J~^T J~)^-1 J~^T p~."""
    JJ, Jp = obs_mod.translation_normal(A, B, C, RX, RY)
    t = np.linalg.lstsq(JJ, Jp, rcond=None)[0]
    return make_pose(RX, t[0:3]), make_pose(RY, t[3:6]), make_pose(RZ, t[6:9])


# ------------------------------------------------------------------------ joint LM

def _normal_equations(A, B, C, X, Y, Z, noise: NoiseModel):
    """H = sum J_i^T S_i^-1 J_i, g = sum J_i^T S_i^-1 r_i and the weighted cost at (X, Y, Z),
    with the per-block whiteners (reused to judge the step from this point) and the
    per-sample r_i^T S_i^-1 r_i."""
    H = np.zeros((18, 18))
    g = np.zeros(18)
    cost = 0.0
    whiteners = []
    d2 = np.empty(A.shape[0])
    for sl in blocks(A.shape[0]):
        a, b, c = A[sl], B[sl], C[sl]
        r = residual_vectors(a, b, c, X, Y, Z)
        wh = _whitener(a, b, c, X, Y, Z, noise)
        whiteners.append(wh)
        W = wh.apply(np.concatenate([_jacobian(a, b, c, X, Y, Z, r), r[:, :, None]], axis=2))
        Jw, rw = W[:, :, :18].reshape(-1, 18), W[:, :, 18].reshape(-1)
        H += Jw.T @ Jw
        g += Jw.T @ rw
        d2[sl] = np.einsum("mi,mi->m", W[:, :, 18], W[:, :, 18])
        cost += float(d2[sl].sum())
    return H, g, cost, whiteners, d2


def _cost_at(A, B, C, whiteners: list, X, Y, Z) -> float:
    """Weighted cost of the residuals at (X, Y, Z) with given per-block whiteners."""
    cost = 0.0
    for sl, wh in zip(blocks(A.shape[0]), whiteners):
        rw = wh.apply(residual_vectors(A[sl], B[sl], C[sl], X, Y, Z))
        cost += float(np.einsum("mi,mi->", rw, rw))
    return cost


def _joint_refine(A, B, C, X, Y, Z, noise: NoiseModel, max_iter=50):
    """Levenberg-Marquardt on the covariance-weighted residuals (see module docstring).

    A step is judged with the weights of the point it starts from; the weights are then
    re-evaluated at the accepted point. The fixed point satisfies
    sum J_i^T S_i(theta)^-1 r_i(theta) = 0: the first-order maximum-likelihood estimate.
    With the exact Jacobian and small residuals each step shrinks the error by a factor
    rho of order 1e-3 or better. Stopping rule: an accepted Gauss-Newton step s_k below
    1e-8 (rad or m), or one whose a-posteriori estimate of the error left,
    s_k^2 / s_(k-1) (= rho s_k), is below 1e-9: the answer is then within a few 1e-9
    (rad or m) of the fixed point (measured: at most 1.4e-9 over 30 high-noise trials
    at m = 100, where this saves a third pass over the data).
    """
    lam = 1e-6
    converged = False
    it = 0
    prev = None
    while it < max_iter:
        it += 1
        H, g, cost, whiteners, d2 = _normal_equations(A, B, C, X, Y, Z, noise)
        Hd = np.diag(np.diag(H))
        while True:
            step = np.linalg.solve(H + lam * Hd, -g)
            if not np.all(np.isfinite(step)):
                raise ConvergenceError("joint refinement produced non-finite values")
            size = np.abs(step).max()
            if size < 1e-12:
                break
            Xn, Yn, Zn = _update(X, Y, Z, step)
            if size < 1e-8 and lam <= 1e-4:
                # The last, rounding-level Gauss-Newton step (not one shrunk by damping):
                # the cost cannot tell it from zero.
                cost_n = cost
                break
            cost_n = _cost_at(A, B, C, whiteners, Xn, Yn, Zn)
            if cost_n <= cost or lam > 1e8:
                break
            lam *= 10.0
        if size < 1e-12:
            converged = True
            break
        if cost_n > cost:
            break  # no descent direction found: not converged
        X, Y, Z = Xn, Yn, Zn
        undamped = lam <= 1e-4
        converged = undamped and (size < 1e-8 or (prev is not None and size < prev and size * size / prev < 1e-9))
        prev = size if undamped else None
        lam = max(lam * 0.1, 1e-12)
        if converged:
            break
    return X, Y, Z, it, converged, H, cost, d2


# ------------------------------------------------------------------------- public

def _as_initial(init) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        mats = [np.asarray(M, dtype=float) for M in init]
    except (TypeError, ValueError):
        raise InputError("init must be 'auto', 'enumerate', 'kron', 'hybrid' or (X0, Y0, Z0)") from None
    if len(mats) != 3:
        raise InputError(f"init tuple must hold three matrices (X0, Y0, Z0), got {len(mats)}")
    out = []
    for name, M in zip("XYZ", mats):
        if M.shape not in ((3, 3), (4, 4)) or not np.all(np.isfinite(M)):
            raise InputError(f"init {name}0 must be a finite 3x3 rotation or 4x4 pose, got shape {M.shape}")
        R = M[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
            raise InputError(f"init {name}0 rotation block is not a rotation")
        out.append(project_to_so3(R))
    return out[0], out[1], out[2]


def _prefit_subset(m: int) -> np.ndarray:
    """Evenly spaced indices of _PREFIT_SAMPLES of m samples (large-m start values)."""
    return np.linspace(0, m - 1, _PREFIT_SAMPLES).astype(int)


def _initial_rotations(A, B, C, method: str, init) -> tuple[tuple, str]:
    m = A.shape[0]
    RA, RB, RC = A[:, :3, :3], B[:, :3, :3], C[:, :3, :3]
    if not isinstance(init, str):
        return _as_initial(init), "given"
    if init not in INITS:
        raise InputError(f"init={init!r}: expected one of {', '.join(INITS)} or (X0, Y0, Z0)")
    if init == "auto":
        init = "enumerate" if method == "paper" or m < _HYBRID_FROM else "hybrid"
    if init == "enumerate":
        if m < 5:
            raise NotEnoughSamplesError(
                f"{m} samples: the closed-form initial value needs at least 5 (Section II-D: "
                "with m <= 4, W~^T W~ has rank <= 16 and its null space holds several "
                "candidates); give init=(X0, Y0, Z0) to refine from 3 samples"
            )
        idx = closed_form.spread_subset(RA, RC, _ENUMERATE_SAMPLES)
        return closed_form.paper_initial(RA[idx], RB[idx], RC[idx]), init
    if m < 10:
        raise NotEnoughSamplesError(
            f"{m} samples: init={init!r} needs at least 10 (the Kronecker form's "
            "sum vec(R_C) vec(R_C)^T must have full rank 9); use init='enumerate'"
        )
    fn = closed_form.kronecker_initial if init == "kron" else closed_form.hybrid_initial
    if m > _PREFIT_SAMPLES:  # an initial value needs no more; refinement uses all samples
        sub = _prefit_subset(m)
        RA, RB, RC = RA[sub], RB[sub], RC[sub]
    return fn(RA, RB, RC), init


def _fit(A, B, C, method: str, init, noise: NoiseModel | None):
    """Solve on the given samples; returns (X, Y, Z, iterations, converged, cov, init, d2)
    with d2 the per-sample chi-square statistic r_i^T S_i^-1 r_i."""
    (RX, RY, RZ), init_used = _initial_rotations(A, B, C, method, init)
    if method == "paper":
        RX, RY, RZ, it, conv = _refine_rotations(A, B, C, RX, RY, RZ)
        X, Y, Z = _solve_translations(A, B, C, RX, RY, RZ)
        d2 = mahalanobis(A, B, C, X, Y, Z, noise if noise is not None else DEFAULT_NOISE)
        return X, Y, Z, it, conv, None, init_used, d2
    model = noise if noise is not None else DEFAULT_NOISE
    m = A.shape[0]
    if m > _PREFIT_SAMPLES:
        # Large m: converge on an evenly spaced subset first, so the full-data passes start
        # a few 1e-5 rad away and Gauss-Newton needs about two of them. The answer is the
        # full-data fixed point whatever the start, so it does not depend on the order.
        sub = _prefit_subset(m)
        X, Y, Z = _solve_translations(A[sub], B[sub], C[sub], RX, RY, RZ)
        X, Y, Z = _joint_refine(A[sub], B[sub], C[sub], X, Y, Z, model)[:3]
    else:
        X, Y, Z = _solve_translations(A, B, C, RX, RY, RZ)
    # d2: r_i^T S_i^-1 r_i at the last point before the final (rounding-level) step
    X, Y, Z, it, conv, H, cost, d2 = _joint_refine(A, B, C, X, Y, Z, model)
    try:
        cov = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        cov = None
    if cov is not None and noise is None:
        dof = 6 * A.shape[0] - 18
        cov = cov * (cost / dof) if dof > 0 else None
    return X, Y, Z, it, conv, cov, init_used, d2


def quick_fit(A, B, C, iterations: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fast fit without input or degeneracy checks, for RANSAC's minimal samples and the
    conventions check: closed-form rotations (the paper's enumeration below 30 samples,
    the hybrid from 30 on), ``iterations`` steps of the rotation refinement (eq. 36-37),
    translations (eq. 45). Two steps give hypotheses as good as full convergence."""
    (RX, RY, RZ), _ = _initial_rotations(A, B, C, "joint", "auto")
    RX, RY, RZ, _, _ = _refine_rotations(A, B, C, RX, RY, RZ, tol=1e-9, max_iter=iterations)
    return _solve_translations(A, B, C, RX, RY, RZ)


def _check_consistency(d2: np.ndarray, index: np.ndarray, noise_given: bool, robust: bool) -> list[str]:
    """Say so when the residuals disagree with the noise model: samples that are outliers
    at the 99.9 % level of chi-square(6) (suggest RANSAC), and, when the noise was given,
    residuals far larger than it predicts (sigmas too small, or data not as described).
    ``d2``: r_i^T S_i^-1 r_i of the fitted samples, ``index``: their sample indices."""
    m = d2.size
    if m <= 6:
        return []
    out = []
    if noise_given:
        factor = float(np.mean(d2) / 6.0)
        if factor > 4.0:
            out.append(
                f"residuals are {np.sqrt(factor):.2g}x the given noise model (mean chi-square "
                f"{np.mean(d2):.3g} for 6 expected): the noise sigmas are too small, or the "
                "data hold outliers or a wrong pose direction"
            )
        scale = max(factor, 1.0)
    else:
        scale = float(np.median(d2) / _CHI2_6_MEDIAN)  # the data's own noise level
    bad = index[d2 > scale * _CHI2_6_Q999]
    if not robust and bad.size > max(1, m // 100):
        shown = ", ".join(str(int(i)) for i in bad[:8]) + (", ..." if bad.size > 8 else "")
        out.append(
            f"{bad.size} of {m} samples are outliers at the 99.9 % level (indices {shown}): "
            "consider robust='ransac'"
        )
    return out


def _check_given_init(A, B, C, method: str, noise, rot: np.ndarray) -> list[str]:
    """A user's initial value may lead to a local minimum (the paper's Fig. 9: about half
    of random starts do): compare with the closed-form start and say so if it fits better."""
    try:
        with np.errstate(divide="raise", invalid="raise", over="raise"):
            X, Y, Z = _fit(A, B, C, method, "auto", noise)[:3]
    except (CalibrationError, FloatingPointError, np.linalg.LinAlgError):
        return []
    alt = residuals(A, B, C, X, Y, Z)[0]
    given_rms, alt_rms = float(np.sqrt(np.mean(rot**2))), float(np.sqrt(np.mean(alt**2)))
    if alt_rms < 0.5 * given_rms:
        return [
            f"the given initial value led to a local minimum: the closed-form start fits "
            f"{given_rms / max(alt_rms, 1e-300):.3g}x better (rotation residual RMS "
            f"{np.degrees(alt_rms):.3g} deg against {np.degrees(given_rms):.3g} deg); use init='auto'"
        ]
    return []


def calibrate(
    A: Sequence | np.ndarray,
    B: Sequence | np.ndarray,
    C: Sequence | np.ndarray,
    *,
    method: str = "joint",
    init: str | tuple = "auto",
    robust: str | None = None,
    noise: NoiseModel | None = None,
    seed: int | None = None,
    ransac_options: dict | None = None,
) -> CalibrationResult:
    """Solve A_i X B_i = Y C_i Z for X (hand-eye), Y (robot-robot), Z (tool-flange).

    A: (m, 4, 4) sensor robot base -> hand; B: (m, 4, 4) tracker -> marker; C: (m, 4, 4)
    marker robot base -> flange; metres. ``method``: "joint" (default) or "paper"; see the
    module docstring for ``init``. ``robust="ransac"`` runs Section IV-B RANSAC
    (`axbycz_calib.core.ransac.ransac`, options in ``ransac_options``, deterministic for a
    given ``seed``) and fits the inliers. ``noise``: `NoiseModel` of A, B, C.

    Raises `InputError` for malformed poses, `NotEnoughSamplesError`,
    `DegenerateDataError` (its ``advice`` says what to change), `ConvergenceError`.
    """
    if method not in METHODS:
        raise InputError(f"method={method!r}: expected one of {', '.join(METHODS)}")
    if robust not in (None, "none", "ransac"):
        raise InputError(f"robust={robust!r}: expected None or 'ransac'")
    if noise is not None and not isinstance(noise, NoiseModel):
        raise InputError("noise must be a NoiseModel (per-axis sigmas in rad and m) or None")
    A, B, C = check_poses(A, B, C)
    m = A.shape[0]
    if m < 3:
        raise NotEnoughSamplesError(
            f"{m} samples: at least 3 are needed (Section II-D: 9 rotation unknowns, each "
            "sample gives 3 independent equations)"
        )
    obs_mod.check_motion(A, B, C)
    inliers = np.ones(m, dtype=bool)
    warnings: list[str] = []
    if robust == "ransac":
        from axbycz_calib.core.ransac import ransac  # local import: ransac builds on this module

        opts = dict(ransac_options or {})
        # noise=None: RANSAC estimates the noise scale itself (robust median residual).
        outcome = ransac(A, B, C, noise=noise, seed=seed, **opts)
        inliers = np.asarray(outcome.inliers, dtype=bool)
        if inliers.sum() < max(3, min(m, 6)):
            raise CalibrationError(
                f"RANSAC kept only {int(inliers.sum())} of {m} samples: the data disagree with "
                "any single X, Y, Z (check the pose directions and time synchronization)"
            )
        if not inliers.all():
            warnings.append(f"RANSAC rejected {m - int(inliers.sum())} of {m} samples as outliers")
    Ai, Bi, Ci = A[inliers], B[inliers], C[inliers]
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        try:
            X, Y, Z, it, conv, cov, init_used, d2 = _fit(Ai, Bi, Ci, method, init, noise)
        except (FloatingPointError, np.linalg.LinAlgError) as exc:
            raise ConvergenceError(f"the solve failed numerically ({exc}): the data are likely degenerate") from None
    if not all(np.all(np.isfinite(T)) for T in (X, Y, Z)):
        raise ConvergenceError("the solve produced non-finite values: the data are likely degenerate")
    obs = obs_mod.observability(Ai, Bi, Ci, X, Y, Z)
    obs_mod.check_observability(Ai, Bi, Ci, X, Y, Z, obs)
    rot, trans = residuals(A, B, C, X, Y, Z)
    if not conv:
        warnings.append(f"{method} refinement stopped after {it} iterations without meeting its tolerance")
    if init_used == "given" and Ai.shape[0] >= 5:
        warnings.extend(_check_given_init(Ai, Bi, Ci, method, noise, rot[inliers]))
    warnings.extend(_check_consistency(d2, np.nonzero(inliers)[0], noise is not None, robust == "ransac"))
    return CalibrationResult(
        X=X, Y=Y, Z=Z, method=method, init=init_used, iterations=it, converged=conv,
        rotation_residuals=rot, translation_residuals=trans, inliers=inliers,
        observability=obs, covariance=cov, warnings=warnings,
    )
