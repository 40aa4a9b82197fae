"""The measurement model of a cell: one sensor robot, K marker robots, one solve.

Owns the stacked residual of a sample of a cell (A_i X B_ik = Y_k C_ik Z_k for every
marker robot k in view at sample i), its first-order covariance, the weighted normal
equations over the unknowns [X, Y_0, Z_0, ..., Y_(K-1), Z_(K-1)] and the Cramér-Rao
bound of the cell; the solve on top is `cell`.

Each robot's 6-vector residual, Jacobian and 6x6 covariance are those of `residuals`
(the pair's model). What is new is the coupling: the K residuals of one sample share the
sensor robot's reading A_i, so their covariance is not block diagonal. From R_A ->
R_A Exp(eps), t_A -> t_A + eta, robot k's residual moves by [w; -[a_k]^ w + eta] with
w = R_A eps and a_k the lever arm from the hand to marker k (`residuals.lever_arms`), so
for j != k
    S_jk = [[sA^2 I,          sA^2 [a_k]^],
            [-sA^2 [a_j]^,    -sA^2 [a_j]^ [a_k]^ + tA^2 I]].
The tracker's (B) and the marker robots' (C) noises are each robot's own. A marker out of
view at a sample contributes nothing: its residual and Jacobian rows are zero and its
covariance block is the identity, uncoupled, so the batched algebra needs no per-pattern
grouping. The normal equations are dense: X is shared and the A coupling links every
pair of robots seen together.

Parameter vector (length 6 + 12 K): [phi_X, rho_X, phi_Y0, rho_Y0, phi_Z0, rho_Z0, ...],
perturbations as in `residuals`: (Exp(phi) R, t + rho). With K = 1 it is the pair's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, cast

import numpy as np

from axbycz_calib.core.lie import skew
from axbycz_calib.core.refine import retract
from axbycz_calib.core.residuals import NoiseModel, jacobian, lever_arms, residual_vectors
from axbycz_calib.core.types import BoolArray, FloatArray, IntArray

__all__ = ["CellEquations", "n_params", "robot_columns", "cell_equations", "cell_retract",
           "cell_fisher_covariance"]


def n_params(K: int) -> int:
    """Length of the parameter vector of a cell with K marker robots."""
    return 6 + 12 * K


def robot_columns(k: int) -> IntArray:
    """Indices of [X, Y_k, Z_k] in the parameter vector (18,): the pair's order."""
    return np.concatenate([np.arange(6), 6 + 12 * k + np.arange(12)])


def _lower_solve(L: FloatArray, M: FloatArray) -> FloatArray:
    """L_i^-1 M_i for lower-triangular L (m, n, n) and M (m, n, p): forward substitution,
    row by row (n rows, each a batched product over the samples)."""
    y = np.empty(M.shape)
    y[:, 0] = M[:, 0] / L[:, 0, 0, None]
    for i in range(1, L.shape[1]):
        y[:, i] = (M[:, i] - (L[:, i : i + 1, :i] @ y[:, :i])[:, 0]) / L[:, i, i, None]
    return y


class CellEquations(NamedTuple):
    """The weighted normal equations at one point: H (P x P), g (P), the weighted cost,
    the stacked residuals r (m, 6K), the Cholesky factors L_i of the per-sample
    covariances (m, 6K, 6K) (to judge a step with this point's weights:
    `CellEquations.cost_of`) and the number of residual blocks used."""

    H: FloatArray
    g: FloatArray
    cost: float
    r: FloatArray
    L: FloatArray
    n_blocks: int

    def cost_of(self, r: FloatArray) -> float:
        """sum r_i^T S_i^-1 r_i of other residuals (m, 6K) with this point's weights."""
        y = _lower_solve(self.L, r[:, :, None])
        return float(np.einsum("mai,mai->", y, y))


def _stacked(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray,
    noises: Sequence[NoiseModel], use: BoolArray, exact: bool,
) -> tuple[FloatArray, FloatArray]:
    """[J | r] (m, 6K, P + 1) and S (m, 6K, 6K) of every sample (unused blocks zeroed,
    their covariance the identity)."""
    K, m = use.shape
    P = n_params(K)
    Jr = np.zeros((m, 6 * K, P + 1))
    J, r = Jr[:, :, :P], Jr[:, :, P]
    S = np.zeros((m, 6 * K, 6 * K))
    arms, tools = [], []
    for k in range(K):  # the robots, not the samples
        rows = slice(6 * k, 6 * k + 6)
        rk = residual_vectors(A, B[k], C[k], X, Y[k], Z[k])
        Jk = jacobian(A, B[k], C[k], X, Y[k], Z[k], rk if exact else None)
        r[:, rows] = rk
        J[:, rows, 0:6] = Jk[:, :, 0:6]
        J[:, rows, 6 + 12 * k : 18 + 12 * k] = Jk[:, :, 6:18]
        a, c = lever_arms(A, B[k], C[k], X, Y[k], Z[k])
        arms.append(skew(a))
        tools.append(skew(c))
    # S = sum over the noise sources of G Lambda G^T: A's couples every pair of robots
    # (j, k), B's and C's are each robot's own (the diagonal blocks then equal
    # `residuals.residual_covariances`: S_rt = [sA^2 a + sC^2 c]^, ...).
    sa, ta = noises[0].rot_a ** 2, noises[0].trans_a ** 2
    eye = np.eye(3)
    for j in range(K):
        for k in range(j, K):
            blk = S[:, 6 * j : 6 * j + 6, 6 * k : 6 * k + 6]
            blk[:, :3, :3] = sa * eye
            blk[:, :3, 3:] = sa * arms[k]
            blk[:, 3:, :3] = -sa * arms[j]
            blk[:, 3:, 3:] = -sa * (arms[j] @ arms[k]) + ta * eye
            if j == k:
                n, ck = noises[k], tools[k]
                sc = n.rot_c**2
                blk[:, :3, :3] += (n.rot_b**2 + sc) * eye
                blk[:, :3, 3:] += sc * ck
                blk[:, 3:, :3] -= sc * ck
                blk[:, 3:, 3:] += -sc * (ck @ ck) + (n.trans_b**2 + n.trans_c**2) * eye
            else:
                S[:, 6 * k : 6 * k + 6, 6 * j : 6 * j + 6] = np.swapaxes(blk, 1, 2)
    if not use.all():  # the blocks of markers out of view: zero rows, identity covariance
        gone = np.repeat(~use.T, 6, axis=1)  # (m, 6K)
        r[gone] = 0.0
        J[gone] = 0.0
        S[gone[:, :, None] | gone[:, None, :]] = 0.0
        S[:, np.arange(6 * K), np.arange(6 * K)] += gone
    return Jr, S


def cell_equations(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray,
    noises: Sequence[NoiseModel], use: BoolArray, exact: bool = True,
) -> CellEquations:
    """H = sum J_i^T S_i^-1 J_i, g = sum J_i^T S_i^-1 r_i and the cost sum r_i^T S_i^-1 r_i
    over the samples of a cell (A (m, 4, 4); B, C (K, m, 4, 4) with the entries where
    ``use`` (K, m) is false ignored; X (4, 4); Y, Z (K, 4, 4)). ``exact=False``: the
    rotation rows of the Jacobian at r = 0 (the Fisher information)."""
    Jr, S = _stacked(A, B, C, X, Y, Z, noises, use, exact)
    L = cast(FloatArray, np.linalg.cholesky(S))
    P = Jr.shape[2] - 1
    W = _lower_solve(L, Jr).reshape(-1, P + 1)  # whitened [J | r]
    HH = W.T @ W
    return CellEquations(HH[:P, :P], HH[:P, P], float(HH[P, P]), Jr[:, :, P], L, int(use.sum()))


def cell_retract(
    X: FloatArray, Y: FloatArray, Z: FloatArray, d: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(Exp(phi) R, t + rho) on X and every Y_k, Z_k (`refine.retract`, robot by robot)."""
    K = Y.shape[0]
    Yn, Zn = np.empty_like(Y), np.empty_like(Z)
    Xn = X
    for k in range(K):
        Xn, Yn[k], Zn[k] = retract(X, Y[k], Z[k], d[robot_columns(k)])
    return Xn, Yn, Zn


def cell_fisher_covariance(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray,
    noises: Sequence[NoiseModel], use: BoolArray,
) -> FloatArray:
    """Cramér-Rao bound (P x P) of the cell at the true poses (Gaussian noise; the true
    A_i, B_ik, C_ik eliminated as nuisance parameters, A's noise shared by the robots of
    a sample): with K = 1 it is `residuals.fisher_covariance`."""
    H = cell_equations(A, B, C, X, Y, Z, noises, use, exact=False).H
    return cast(FloatArray, np.linalg.inv(H))
