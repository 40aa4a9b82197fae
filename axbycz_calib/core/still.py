"""A robot that did not move between samples repeats its pose error.

Owns `StillRobots`: the whitened residuals of a sequence of pose samples (A_i X B_i =
Y C_i Z) when robot A or robot C stays still from one sample to the next. A robot's pose
error is mostly a function of its configuration (its kinematic model's error is far
larger than the repeatability of its encoders), so the samples of a still run share
it: u = [u_A, u_C] (12: rotation, translation of each, the noise model's sigmas) enters
every sample of its run as K_i u (`noise_jacobians`), and the per-sample noise keeps only
the rest, S_i - K_i Sigma_u K_i^T. Its likelihood, sample after sample, is that of the
innovations of a Kalman filter on u, linear in the parameters theta:

    nu_i = (r_i - K_i a_i) + (J_i - K_i M_i) theta,   cov T_i = S_i - K_i (Sigma_u - Q_i) K_i^T,

with u's mean a + M theta and covariance Q given the run's earlier samples (a = 0, M = 0,
Q = Sigma_u at a run's first sample: its innovation is the plain residual). The
whitened innovation y_i = T_i^-1/2 (r_i - K_i a_i) and G_i = T_i^-1/2 (J_i - K_i M_i)
replace `verify.per_sample_information`'s for the samples after the first of a run, so
a still robot's error is not taken for a step of X (A still) or Z (C still). Samples
where both robots moved are left as they are (no work). A robot is still when its pose
moved less than `STILL_SIGMAS` of its noise's per-axis sigmas (rotation angle and
translation distance). A change in the middle of a still run is tested with these
innovations too: its statistic is still chi-square without a change, but its step comes
out too large (the run's earlier samples already fixed u; measured in docs/BENCHMARK.md).
"""

from __future__ import annotations

import numpy as np

from axbycz_calib.core.lie import rotation_angle, skew
from axbycz_calib.core.residuals import NoiseModel, jacobian, lever_arms, residual_covariances, residual_vectors
from axbycz_calib.core.types import BoolArray, FloatArray, Poses

__all__ = ["StillRobots", "noise_jacobians", "STILL_SIGMAS"]

#: A robot moved less than this many of its per-axis noise sigmas is still.
STILL_SIGMAS = 3.0


def noise_jacobians(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses) -> FloatArray:
    """d r_i / d [eps_A, eta_A, eps_C, eta_C] (m, 6, 12): A's and C's rotation (right
    perturbation) and translation noise, the terms of `residuals.residual_covariances`."""
    X, Y, Z = poses
    a, c = lever_arms(A, B, C, X, Y, Z)
    RA = A[:, :3, :3]
    YC = Y[:3, :3] @ C[:, :3, :3]
    K = np.zeros((A.shape[0], 6, 12))
    K[:, :3, 0:3] = RA
    K[:, 3:, 0:3] = -skew(a) @ RA
    K[:, 3:, 3:6] = np.eye(3)
    K[:, :3, 6:9] = -YC
    K[:, 3:, 6:9] = skew(c) @ YC
    K[:, 3:, 9:12] = -Y[:3, :3]
    return K


def _still(T0: FloatArray, T: FloatArray, rot: float, trans: float) -> BoolArray:
    """Per pose of T (m, 4, 4): moved less than STILL_SIGMAS sigmas from the one before it
    (T0 before the first). The translation first: the rotation only where it is small."""
    if T.shape[0] == 1:  # the node's path: one sample, most often moved
        d1 = T[0, :3, 3] - T0[:3, 3]
        if float(d1 @ d1) >= (STILL_SIGMAS * trans) ** 2:
            return np.zeros(1, dtype=bool)
    dt = T[:, :3, 3].copy()
    dt[0] -= T0[:3, 3]
    dt[1:] -= T[:-1, :3, 3]
    out: BoolArray = np.einsum("mi,mi->m", dt, dt) < (STILL_SIGMAS * trans) ** 2
    if out.any():
        i = np.nonzero(out)[0]
        prev = T[i - 1, :3, :3]
        prev[i == 0] = T0[:3, :3]
        out[i] = rotation_angle(np.swapaxes(prev, 1, 2) @ T[i, :3, :3]) < STILL_SIGMAS * rot
    return out


class StillRobots:
    """The innovations of still runs over samples fed in order (see the module docstring)
    at calibration `poses` under `noise`: `apply` to a chunk, then `commit` the samples
    of it that were taken."""

    def __init__(self, poses: Poses, noise: NoiseModel) -> None:
        self.poses = poses
        self.noise = noise
        self._sigma = np.diag(np.array([noise.rot_a] * 3 + [noise.trans_a] * 3 + [noise.rot_c] * 3
                                       + [noise.trans_c] * 3) ** 2)
        self._last: tuple[FloatArray, FloatArray, FloatArray] | None = None  # the last sample (A, B, C)
        self._state: tuple[FloatArray, FloatArray, FloatArray] | None = None  # (a, M, Q) after a sample
        self._carry = False  # self._state is after the last sample
        self._states: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}  # of the last apply, by index
        self._chunk: tuple[FloatArray, FloatArray, FloatArray] = (np.zeros((0, 4, 4)),) * 3

    def _prior(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        return np.zeros(12), np.zeros((12, 18)), self._sigma.copy()

    def _innovation(self, A: FloatArray, B: FloatArray, C: FloatArray,
                    state: tuple[FloatArray, FloatArray, FloatArray]
                    ) -> tuple[FloatArray, FloatArray, float, tuple[FloatArray, FloatArray, FloatArray]]:
        """One sample (1, 4, 4 each): (H_i, g_i, d2_i) of its innovation and the state after it."""
        a, M, Q = state
        X, Y, Z = self.poses
        r = residual_vectors(A, B, C, X, Y, Z)
        J = jacobian(A, B, C, X, Y, Z, r)[0]
        K = noise_jacobians(A, B, C, self.poses)[0]
        T = residual_covariances(A, B, C, X, Y, Z, self.noise)[0] - K @ (self._sigma - Q) @ K.T
        L = np.linalg.cholesky(0.5 * (T + T.T))
        nu = r[0] - K @ a
        Gt = J - K @ M
        y = np.linalg.solve(L, nu)
        G = np.linalg.solve(L, Gt)
        W = np.linalg.solve(T, K @ Q).T  # Q K^T T^-1
        Q = Q - W @ K @ Q
        return G.T @ G, G.T @ y, float(y @ y), (a + W @ nu, M + W @ Gt, 0.5 * (Q + Q.T))

    def apply(self, A: FloatArray, B: FloatArray, C: FloatArray, H: FloatArray, g: FloatArray,
              d2: FloatArray) -> int:
        """Replace H, g, d2 (the plain per-sample information of samples A, B, C, in order
        after those of earlier calls) in place by the innovations' where a robot was still;
        the samples replaced."""
        A0, B0, C0 = self._last if self._last is not None else (A[0], B[0], C[0])
        n = self.noise
        still_a = _still(A0, A, n.rot_a, n.trans_a)
        still_c = _still(C0, C, n.rot_c, n.trans_c)
        if self._last is None:  # the first sample has none before it
            still_a[0] = still_c[0] = False
        at = -1 if self._carry else -2  # the sample self._state is after (-1: the last of the call before)
        self._states = {}
        idx = np.nonzero(still_a | still_c)[0]
        for i in idx.tolist():
            if at == i - 1:
                assert self._state is not None
                a, M, Q = (x.copy() for x in self._state)
            else:  # the run started at the sample before: its innovation was the plain residual
                prev = (A[i - 1 : i], B[i - 1 : i], C[i - 1 : i]) if i > 0 else (A0[None], B0[None], C0[None])
                a, M, Q = self._innovation(*prev, self._prior())[3]
            for part, still in ((slice(0, 6), still_a[i]), (slice(6, 12), still_c[i])):
                if not still:  # this robot moved: its error is a new one
                    a[part], M[part] = 0.0, 0.0
                    Q[part, :], Q[:, part] = 0.0, 0.0
                    Q[part, part] = self._sigma[part, part]
            H[i], g[i], d2[i], state = self._innovation(A[i : i + 1], B[i : i + 1], C[i : i + 1], (a, M, Q))
            self._states[i] = self._state = state
            at = i
        self._chunk = (A, B, C)
        return int(idx.size)

    def commit(self, used: int) -> None:
        """The first `used` samples of the last `apply` are taken (the others come again)."""
        A, B, C = self._chunk
        self._state = self._states.get(used - 1)
        self._carry = self._state is not None
        self._last = (A[used - 1], B[used - 1], C[used - 1])
        self._states = {}
