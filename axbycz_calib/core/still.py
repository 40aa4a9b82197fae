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
innovations too (its statistic is still chi-square without a change); its step's own
regressor differs, as the run's samples before the change did not see it: `replay`
gives the samples after a change point over (theta, delta) with delta's part of M started
at zero there (from the states `state_after` keeps), which sizes the step.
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

    def __init__(self, poses: Poses, noise: NoiseModel, history: int = 0) -> None:
        self.poses = poses
        self.noise = noise
        self._history = history  # the states after the last `history` samples are kept (`state_after`)
        self._kept: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._count = 0  # samples committed
        self._sigma = np.diag(np.array([noise.rot_a] * 3 + [noise.trans_a] * 3 + [noise.rot_c] * 3
                                       + [noise.trans_c] * 3) ** 2)
        self._last: tuple[FloatArray, FloatArray, FloatArray] | None = None  # the last sample (A, B, C)
        self._state: tuple[FloatArray, FloatArray, FloatArray] | None = None  # (a, M, Q) after a sample
        self._carry = False  # self._state is after the last sample
        self._states: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}  # of the last apply, by index
        self._chunk: tuple[FloatArray, FloatArray, FloatArray] = (np.zeros((0, 4, 4)),) * 3

    def _prior(self, width: int = 18) -> tuple[FloatArray, FloatArray, FloatArray]:
        return np.zeros(12), np.zeros((12, width)), self._sigma.copy()

    def _innovation(self, A: FloatArray, B: FloatArray, C: FloatArray,
                    state: tuple[FloatArray, FloatArray, FloatArray], cols: FloatArray | None = None
                    ) -> tuple[FloatArray, FloatArray, float, tuple[FloatArray, FloatArray, FloatArray]]:
        """One sample (1, 4, 4 each): (H_i, g_i, d2_i) of its innovation and the state after it
        (`cols`: the parameters' regressor is J_i cols)."""
        a, M, Q = state
        X, Y, Z = self.poses
        r = residual_vectors(A, B, C, X, Y, Z)
        J = jacobian(A, B, C, X, Y, Z, r)[0]
        if cols is not None:
            J = J @ cols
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

    def state_after(self, i: int) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """The state after committed sample `i` (of the last `history`) when a robot was still
        at it, else None."""
        return self._kept.get(i)

    def replay(self, A: FloatArray, B: FloatArray, C: FloatArray, before: tuple[FloatArray, ...] | None,
               state: tuple[FloatArray, FloatArray, FloatArray] | None, T: FloatArray
               ) -> tuple[FloatArray, FloatArray, FloatArray, int]:
        """The information of samples A, B, C (in order; `before`: the sample before them,
        `state`: the state after it, None when no robot was still at it) over parameters
        whose regressor is J_i T from these samples on and J_i [I 0] before (a step that
        starts here: its part of the filter's M starts at zero): per sample (H, g, d2), and
        the samples at which a robot was still."""
        m, w = A.shape[0], T.shape[1]
        H, g, d2 = np.empty((m, w, w)), np.empty((m, w)), np.empty(m)
        if state is None and before is not None:
            state = self._innovation(before[0][None], before[1][None], before[2][None], self._prior())[3]
        if state is not None:
            state = (state[0], np.hstack([state[1], np.zeros((12, w - state[1].shape[1]))]), state[2])
        n = self.noise
        still = 0
        for i in range(m):
            if i == 0 and before is None:
                sa = sc = False
            else:
                pa, pc = (before[0], before[2]) if i == 0 else (A[i - 1], C[i - 1])  # type: ignore[index]
                sa = bool(_still(pa, A[i : i + 1], n.rot_a, n.trans_a)[0])
                sc = bool(_still(pc, C[i : i + 1], n.rot_c, n.trans_c)[0])
            if (sa or sc) and state is not None:
                a, M, Q = (x.copy() for x in state)
                for part, st in ((slice(0, 6), sa), (slice(6, 12), sc)):
                    if not st:
                        a[part], M[part] = 0.0, 0.0
                        Q[part, :], Q[:, part] = 0.0, 0.0
                        Q[part, part] = self._sigma[part, part]
                still += 1
            else:  # no robot still: the plain residual (the prior's innovation)
                a, M, Q = self._prior(w)
            H[i], g[i], d2[i], state = self._innovation(A[i : i + 1], B[i : i + 1], C[i : i + 1], (a, M, Q), T)
        return H, g, d2, still

    def commit(self, used: int) -> None:
        """The first `used` samples of the last `apply` are taken (the others come again)."""
        A, B, C = self._chunk
        if self._history:
            for i, st in self._states.items():
                if i < used:
                    self._kept[self._count + i] = st
            for i in range(self._count - self._history, self._count + used - self._history):
                self._kept.pop(i, None)
            self._count += used
        self._state = self._states.get(used - 1)
        self._carry = self._state is not None
        self._last = (A[used - 1], B[used - 1], C[used - 1])
        self._states = {}
