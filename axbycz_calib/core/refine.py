"""Iterative refinement of X, Y, Z from initial rotations: the paper's and the joint one.

The paper's (Wu et al. 2016, Section II-C): Gauss-Newton on the linearized rotation
equation F~ dr = c~ (eq. 25-37, stop at |dr| < 1e-10 or 100 iterations, as the authors'
code), then the translations by linear least squares (eq. 38-45).

The joint one (beyond the paper): X, Y, Z refined together on SE(3) by Levenberg-Marquardt
with the analytic Jacobian of `residuals.jacobian` (its normal equations built by
`residuals.normal_equations`, one pass over the data per accepted step; on large data
the later passes build only the gradient and reuse H), each sample's 6-vector residual
r_i = [log(R_L R_R^T); t_L - t_R] (L = A_i X B_i, R = Y C_i Z, eq. 2-3) weighted by the
inverse of its own 6x6 covariance propagated from the noise of A, B and C (rotation-
translation cross terms included), re-evaluated at each accepted step: a first-order
maximum-likelihood (Gauss-Helmert) estimate. Perturbations as in `residuals`:
(Exp(phi) R, t + rho), the 18-vector ordered [phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z].
"""

from __future__ import annotations

from typing import NamedTuple, cast

import numpy as np

from axbycz_calib.core import observability as obs_mod
from axbycz_calib.core.errors import ConvergenceError
from axbycz_calib.core.lie import exp_so3, make_pose
from axbycz_calib.core.residuals import NoiseModel, NormalEquations, normal_equations, residual_vectors
from axbycz_calib.core.types import FloatArray, Poses

__all__ = ["refine_rotations", "solve_translations", "joint_refine", "JointRefinement", "retract"]


# ------------------------------------------------------------------ paper, Sec. II-C

def refine_rotations(
    A: FloatArray, B: FloatArray, C: FloatArray, RX: FloatArray, RY: FloatArray, RZ: FloatArray,
    tol: float = 1e-10, max_iter: int = 100,
) -> tuple[FloatArray, FloatArray, FloatArray, int, bool]:
    """Eq. (25)-(37): Gauss-Newton on the linearized rotation equation; returns
    (R_X, R_Y, R_Z, iterations, converged)."""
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


def solve_translations(
    A: FloatArray, B: FloatArray, C: FloatArray, RX: FloatArray, RY: FloatArray, RZ: FloatArray
) -> Poses:
    """Eq. (38)-(45): t = (J~^T J~)^-1 J~^T p~; returns the poses (X, Y, Z)."""
    JJ, Jp = obs_mod.translation_normal(A, B, C, RX, RY)
    t = np.linalg.lstsq(JJ, Jp, rcond=None)[0]
    return make_pose(RX, t[0:3]), make_pose(RY, t[3:6]), make_pose(RZ, t[6:9])


# ------------------------------------------------------------------------ joint LM

def retract(X: FloatArray, Y: FloatArray, Z: FloatArray, d: FloatArray) -> Poses:
    """(Exp(phi) R, t + rho) for each of X, Y, Z, with d = [phi_X, rho_X, ..., rho_Z]."""
    out = []
    for j, T in enumerate((X, Y, Z)):
        N = np.eye(4)
        N[:3, :3] = exp_so3(d[6 * j : 6 * j + 3]) @ T[:3, :3]
        N[:3, 3] = T[:3, 3] + d[6 * j + 3 : 6 * j + 6]
        out.append(N)
    return out[0], out[1], out[2]


#: With more than _REUSE_FROM samples, after an accepted step below _REUSE_H (rad or m)
#: the next pass builds g only and the step after it reuses H: over so short a step H
#: changes by a relative amount of that order, which slows Gauss-Newton's contraction by
#: as little and leaves its fixed point (g = 0) unchanged, while the pass costs about
#: half as much. (With fewer samples a pass is cheap and H is always rebuilt.)
_REUSE_H = 1e-3
_REUSE_FROM = 2000
#: With an H built a distance d away (rad or m), Gauss-Newton contracts the error by about
#: this times d per step: measured about 5 per rad on the paper's protocol (m = 60-100,
#: high noise); the stopping rule then takes the larger of this and s_k / s_(k-1).
_STALE_RATE = 20.0


def _cost_at(ne: NormalEquations, r: FloatArray) -> float:
    """Weighted cost of residuals ``r`` (m, 6) with the per-block whiteners of ``ne``."""
    cost = 0.0
    for sl, wh in ne.whiteners:
        rw = wh.apply(r[sl])
        cost += float(np.einsum("mi,mi->", rw, rw))
    return cost


class JointRefinement(NamedTuple):
    """What `joint_refine` returns: the poses, the iterations and whether the stopping rule
    was met, H = sum J_i^T S_i^-1 J_i (18x18) at the last point where it was built, and at
    the last point where the residuals were evaluated (the accepted point before the
    final step), the weighted cost and the per-sample r_i^T S_i^-1 r_i."""

    X: FloatArray
    Y: FloatArray
    Z: FloatArray
    iterations: int
    converged: bool
    H: FloatArray
    cost: float
    d2: FloatArray


def joint_refine(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray,
    noise: NoiseModel, max_iter: int = 50,
) -> JointRefinement:
    """Levenberg-Marquardt on the covariance-weighted residuals (see the module docstring).

    A step is judged with the weights of the point it starts from; the weights are then
    re-evaluated at the accepted point. The fixed point satisfies
    sum J_i^T S_i(theta)^-1 r_i(theta) = 0: the first-order maximum-likelihood estimate.
    With the exact Jacobian and small residuals each step shrinks the error by a factor
    rho of order 1e-3 or better. Stopping rule: an undamped Gauss-Newton step s_k below
    1e-8 (rad or m), or one whose a-posteriori estimate of the error left, rho s_k with
    rho = s_k / s_(k-1) (or, when H is of an earlier point a distance d away, the larger
    of that and `_STALE_RATE` d), is below 1e-9: the answer is then within a few 1e-9
    (rad or m) of the fixed point (measured: at most 1.4e-9 over 30 high-noise trials
    at m = 100, where this saves a third pass over the data). Such a final step is taken
    without evaluating the cost; every other trial step is judged in the same pass that
    builds the next normal equations (`normal_equations`), so an accepted step costs one
    pass over the data.
    """
    lam = 1e-6
    converged = False
    it = 0
    prev: float | None = None
    ne = normal_equations(A, B, C, X, Y, Z, noise)
    assert ne.H is not None
    H = ne.H  # of the last point where it was built (see _REUSE_H)
    fresh = True  # H is of the current point
    moved = 0.0  # distance (max-norm, summed over steps) from there to the current point
    reuse = A.shape[0] > _REUSE_FROM
    cost = float(ne.d2.sum())

    def final(size: float) -> bool:
        """The stopping rule for an undamped step of this size (see the docstring)."""
        if size < 1e-8:
            return True
        if prev is None or size >= prev:
            return False
        rate = size / prev if fresh else max(size / prev, _STALE_RATE * moved)
        return size * rate < 1e-9

    while it < max_iter:
        it += 1
        g = ne.g
        Hd = np.diag(np.diag(H))
        ne_n = None
        while True:
            step = cast(FloatArray, np.linalg.solve(H + lam * Hd, -g))
            if not np.all(np.isfinite(step)):
                raise ConvergenceError("joint refinement produced non-finite values")
            size = float(np.abs(step).max())
            if size < 1e-12:
                break
            Xn, Yn, Zn = retract(X, Y, Z, step)
            undamped = lam <= 1e-4
            if undamped and final(size):
                # A Gauss-Newton step (not one shrunk by damping) that meets the stopping
                # rule: below 1e-8, or tiny against the previous one (s_k^2 / s_(k-1) <
                # 1e-9), deep in the quadratic regime where the descent direction cannot
                # overshoot: taken without a pass over the data to evaluate the cost.
                cost_n = cost
                ne_n = None
                break
            if it == max_iter:
                # Accepting this step ends the iteration: the cost alone judges it.
                ne_n = None
                cost_n = _cost_at(ne, residual_vectors(A, B, C, Xn, Yn, Zn))
            else:
                # One pass gives the cost for the judgement (with this point's weights)
                # and, if accepted, the next iteration's normal equations; H only after
                # a large step (see _REUSE_H).
                ne_n = normal_equations(A, B, C, Xn, Yn, Zn, noise, hessian=not reuse or size >= _REUSE_H)
                cost_n = _cost_at(ne, ne_n.r)
            if cost_n <= cost or lam > 1e8:
                break
            if not fresh:
                # A rejected step from an H of an earlier point: rebuild H here first.
                ne = normal_equations(A, B, C, X, Y, Z, noise)
                assert ne.H is not None
                H, g, fresh, moved = ne.H, ne.g, True, 0.0
                Hd = np.diag(np.diag(H))
                continue
            lam *= 10.0
        if size < 1e-12:
            converged = True
            break
        if cost_n > cost:
            break  # no descent direction found: not converged
        X, Y, Z = Xn, Yn, Zn
        undamped = lam <= 1e-4
        converged = undamped and final(size)
        prev = size if undamped else None
        lam = max(lam * 0.1, 1e-12)
        if converged or ne_n is None:
            break
        ne = ne_n
        fresh = ne.H is not None
        moved = 0.0 if ne.H is not None else moved + size
        if ne.H is not None:
            H = ne.H
        cost = float(ne.d2.sum())
    return JointRefinement(X, Y, Z, it, converged, H, cost, ne.d2)
