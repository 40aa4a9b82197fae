"""One solve for a whole cell: one sensor robot, K >= 1 marker robots (`calibrate_cell`).

Owns `calibrate_cell` and the `CellResult` it returns. The sensor robot carries the
tracker (one X = T_hand_tracker); marker robot k has its own Y_k = T_sensorbase_basek and
Z_k = T_flangek_markerk. A sample i is one moment: A_i, and for every marker robot k in
view then, B_ik (tracker -> marker k) and C_ik (base k -> flange k).

``method="joint"`` (default):
1. each pair (the sensor robot and marker robot k, on the samples where k is in view)
   alone: the checks of `solver.calibrate` (valid poses, enough samples, the motion and
   observability lemmas) and its closed-form start; with ``robust="ransac"`` the pair is
   solved by `calibrate` with RANSAC, whose inliers the joint solve keeps. A robot with
   no or too few samples, or whose data cannot determine its pair, is named in
   `CellResult.failed` and the others are still solved;
2. the start: X as the mean of the pairs' X on SE(3) (weighted by the inverses of their
   6x6 covariance blocks when the pairs were solved in full), each Y_k, Z_k its pair's;
3. the joint maximum likelihood on SE(3) over X and every Y_k, Z_k: Levenberg-Marquardt
   on the stacked residuals of `cell_model` (A's noise shared by the robots of a sample,
   so their residuals are weighted together), its covariance the inverse of the
   information at the answer (with ``noise=None`` scaled by the a-posteriori variance
   factor, as `calibrate`). With one robot solved the pair is the cell: the answer is
   `calibrate`'s, unchanged.

``method="pairwise"``: the pairs alone, chained as the paper's Section V-F (star topology
about the sensor robot): Y_j^-1 Y_k from two separate solves, X the first solved pair's
(every pair's result, X included, is in `CellResult.pairs`). The baseline of the joint
solve.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike

from axbycz_calib.core import observability as obs_mod
from axbycz_calib.core.cell_model import cell_equations, cell_retract, n_params, robot_columns
from axbycz_calib.core.errors import CalibrationError, ConvergenceError, InputError, NotEnoughSamplesError
from axbycz_calib.core.fit import check_samples, initial_rotations
from axbycz_calib.core.lie import invert, log_so3, skew
from axbycz_calib.core.lm import levenberg_marquardt
from axbycz_calib.core.refine import retract, solve_translations
from axbycz_calib.core.residuals import DEFAULT_NOISE, NoiseModel, residuals
from axbycz_calib.core.solver import CalibrationResult, calibrate
from axbycz_calib.core.types import BoolArray, FloatArray
from axbycz_calib.core.validate import check_pose_array

__all__ = ["CELL_METHODS", "CellResult", "calibrate_cell", "between_covariance"]

CELL_METHODS = ("joint", "pairwise")


def between_covariance(Yj: FloatArray, Yk: FloatArray, cov: FloatArray) -> FloatArray:
    """First-order 6x6 covariance of T = Y_j^-1 Y_k (perturbed as (Exp(phi) R, t + rho))
    from the 12x12 covariance of [phi_Yj, rho_Yj, phi_Yk, rho_Yk]. With R = R_j^T R_k and
    t = R_j^T (t_k - t_j): dT from Y_k is (R_j^T phi_k, R_j^T rho_k); from Y_j it is
    (-R_j^T phi_j, R_j^T [t_k - t_j]^ phi_j - R_j^T rho_j)."""
    Rt = Yj[:3, :3].T
    G = np.zeros((6, 12))
    G[:3, 0:3] = -Rt
    G[3:, 0:3] = Rt @ skew(Yk[:3, 3] - Yj[:3, 3])
    G[3:, 3:6] = -Rt
    G[:3, 6:9] = Rt
    G[3:, 9:12] = Rt
    return cast(FloatArray, G @ cov @ G.T)


@dataclass
class CellResult:
    """What `calibrate_cell` returns. Robot k is index k of B, C (its name `names[k]`).

    ``Y``, ``Z`` (K, 4, 4) are NaN for a robot in `failed`. ``covariance`` ((6 + 12K)^2,
    order [X, Y_0, Z_0, Y_1, Z_1, ...], each block [phi, rho]) is NaN in a failed robot's
    rows; ``method="pairwise"`` has no cross-robot terms (the pairs are independent
    solves). Residuals of E_ik (eq. 71-73), (K, m), NaN where robot k was not in view;
    ``inliers`` (K, m) False there."""

    X: FloatArray
    Y: FloatArray
    Z: FloatArray
    names: list[str]
    method: str
    iterations: int
    converged: bool
    covariance: FloatArray | None
    rotation_residuals: FloatArray
    translation_residuals: FloatArray
    inliers: BoolArray
    observed: BoolArray
    pairs: list[CalibrationResult | None]
    observability: list[obs_mod.Observability | None]
    failed: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    #: per robot, the noise model its covariance stands for: the given one, or (noise=None)
    #: the default one scaled by the a-posteriori variance factor; None where unknown
    noise: list[NoiseModel | None] = field(default_factory=list)
    #: whether the noise was given (else its scale was estimated from the residuals)
    noise_given: bool = False

    @property
    def K(self) -> int:  # noqa: N802 - the number of marker robots, as in the docs
        return len(self.names)

    @property
    def solved(self) -> list[int]:
        """Indices of the robots solved."""
        return [k for k, n in enumerate(self.names) if n not in self.failed]

    def failure_line(self) -> str | None:
        """One line naming every robot not solved and why, or None."""
        if not self.failed:
            return None
        return "; ".join(self.failed.values())

    def _index(self, k: int | str) -> int:
        if isinstance(k, str):
            if k not in self.names:
                raise InputError(f"no marker robot named {k!r} (robots: {', '.join(self.names)})")
            return self.names.index(k)
        if not 0 <= k < self.K:
            raise InputError(f"marker robot index {k} out of range 0..{self.K - 1}")
        return k

    def between(self, j: int | str, k: int | str) -> tuple[FloatArray, FloatArray | None]:
        """T_basej_basek = Y_j^-1 Y_k (marker robot k's base in robot j's) and its 6x6
        covariance (first-order, [phi, rho] as everywhere; None if unknown)."""
        j, k = self._index(j), self._index(k)
        for i in (j, k):
            if self.names[i] in self.failed:
                raise CalibrationError(f"{self.names[i]} was not solved: {self.failed[self.names[i]]}")
        T = invert(self.Y[j]) @ self.Y[k]
        if self.covariance is None:
            return T, None
        idx = np.r_[6 + 12 * j : 12 + 12 * j, 6 + 12 * k : 12 + 12 * k]
        return T, between_covariance(self.Y[j], self.Y[k], self.covariance[np.ix_(idx, idx)])

    def robot(self, k: int | str) -> CalibrationResult:
        """Robot k's part of the answer as a two-robot `CalibrationResult` (X, Y_k, Z_k,
        the 18x18 block of the covariance, the residuals of its samples in view)."""
        k = self._index(k)
        obs = self.observability[k]
        if obs is None:
            raise CalibrationError(self.failed[self.names[k]])
        pair = self.pairs[k]
        seen = self.observed[k]
        cols = robot_columns(k)
        cov = None if self.covariance is None else self.covariance[np.ix_(cols, cols)].copy()
        return CalibrationResult(
            X=self.X.copy(), Y=self.Y[k].copy(), Z=self.Z[k].copy(), method=self.method,
            init="pairs" if pair is None else pair.init,
            iterations=self.iterations, converged=self.converged,
            rotation_residuals=self.rotation_residuals[k][seen],
            translation_residuals=self.translation_residuals[k][seen],
            inliers=self.inliers[k][seen], observability=obs, covariance=cov,
            warnings=[] if pair is None else list(pair.warnings),
            noise=self.noise[k] if self.noise else None,
        )


def _noises(noise: NoiseModel | Sequence[NoiseModel] | None, K: int) -> list[NoiseModel | None]:
    if noise is None or isinstance(noise, NoiseModel):
        return [noise] * K
    out = list(noise)
    if len(out) != K or not all(isinstance(n, NoiseModel) for n in out):
        raise InputError(f"noise: one NoiseModel, or one per marker robot ({K}), expected")
    a = {(n.rot_a, n.trans_a) for n in out}
    if len(a) > 1:
        raise InputError("noise: the sensor robot's A noise (rot_a, trans_a) must be the same for every marker robot")
    return list(out)


def _inputs(
    A: object, B: object, C: object, observed: object, names: Sequence[str] | None,
) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray, list[str]]:
    """Checked arrays: A (m, 4, 4), B and C (K, m, 4, 4) with identity where a marker is
    out of view, observed (K, m), the names."""
    A = check_pose_array(A, "A")
    m = A.shape[0]
    try:
        Bn, Cn = np.asarray(B, dtype=float), np.asarray(C, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"B and C must be numeric arrays (K, m, 4, 4) ({exc})") from None
    for nm, arr in (("B", Bn), ("C", Cn)):
        if arr.ndim != 4 or arr.shape[1:] != (m, 4, 4):
            raise InputError(f"{nm} has shape {arr.shape}, expected (K, {m}, 4, 4): one array per marker robot")
    if Bn.shape[0] != Cn.shape[0] or Bn.shape[0] < 1:
        raise InputError(f"B holds {Bn.shape[0]} marker robots and C {Cn.shape[0]}: they must be equal and >= 1")
    K = Bn.shape[0]
    if observed is None:
        seen = np.ones((K, m), dtype=bool)
    else:
        seen = np.asarray(observed)
        if seen.shape != (K, m) or seen.dtype != bool:
            raise InputError(f"observed must be a bool array of shape ({K}, {m}), got {seen.dtype} {seen.shape}")
    robot_names = [f"marker robot {k}" for k in range(K)] if names is None else [str(n) for n in names]
    if len(robot_names) != K or len(set(robot_names)) != K:
        raise InputError(f"names: {K} distinct names expected, got {list(robot_names)}")
    eye = np.eye(4)
    Bf = np.where(seen[:, :, None, None], Bn, eye)
    Cf = np.where(seen[:, :, None, None], Cn, eye)
    for k in range(K):
        Bf[k] = check_pose_array(Bf[k], f"{robot_names[k]}: B", m)
        Cf[k] = check_pose_array(Cf[k], f"{robot_names[k]}: C", m)
    return A, Bf, Cf, seen, robot_names


class _Pair(NamedTuple):
    """One pair's part of a cell solve: its X, Y, Z (today's answer, or the closed-form
    start), their 18x18 covariance (None for a start), the observability at them, and
    today's `CalibrationResult` when it was solved in full."""

    X: FloatArray
    Y: FloatArray
    Z: FloatArray
    covariance: FloatArray | None
    observability: obs_mod.Observability
    result: CalibrationResult | None


def _pair(
    A: FloatArray, B: FloatArray, C: FloatArray, noise: NoiseModel | None, robust: str | None, seed: int | None,
    full: bool,
) -> _Pair:
    """Robot k's pair alone: ``full``: `calibrate` (RANSAC with ``robust``); otherwise the
    checks of `calibrate` (`fit.check_samples`: valid poses, at least 3 samples, motion
    enough, Lemmas 1-4) and the closed-form start (`fit.initial_rotations` with
    init="auto", translations by eq. 38-45) with its observability checked (Lemma 5)."""
    if full:
        res = calibrate(A, B, C, noise=noise, robust=robust, seed=seed)
        return _Pair(res.X, res.Y, res.Z, res.covariance, res.observability, res)
    A, B, C = check_samples(A, B, C)
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        try:
            (RX, RY, RZ), _ = initial_rotations(A, B, C, "joint", "auto")
            X, Y, Z = solve_translations(A, B, C, RX, RY, RZ)
        except (FloatingPointError, np.linalg.LinAlgError) as exc:
            raise ConvergenceError(f"the closed-form start failed numerically ({exc}): the data are likely "
                                   "degenerate") from None
    obs = obs_mod.observability(A, B, C, X, Y, Z)
    obs_mod.check_observability(A, B, C, X, Y, Z, obs)
    return _Pair(X, Y, Z, None, obs, None)


def _mean_x(pairs: Sequence[_Pair]) -> FloatArray:
    """The pairs' X averaged on SE(3), each weighted by the inverse of its 6x6 covariance
    (equal weights where a covariance is unknown), about the first pair's X."""
    X0 = pairs[0].X
    info, rhs = np.zeros((6, 6)), np.zeros(6)
    for p in pairs:
        d = np.concatenate([log_so3(p.X[:3, :3] @ X0[:3, :3].T), p.X[:3, 3] - X0[:3, 3]])
        W = np.eye(6) if p.covariance is None else np.linalg.inv(p.covariance[:6, :6])
        info += W
        rhs += W @ d
    step = np.linalg.solve(info, rhs)
    return retract(X0, np.eye(4), np.eye(4), np.concatenate([step, np.zeros(12)]))[0]


def _joint(
    A: FloatArray, B: FloatArray, C: FloatArray, X: FloatArray, Y: FloatArray, Z: FloatArray,
    noises: Sequence[NoiseModel], use: BoolArray, max_iter: int = 50,
) -> tuple[FloatArray, FloatArray, FloatArray, int, bool, FloatArray, float, int]:
    """Levenberg-Marquardt on the cell's weighted cost from (X, Y, Z), as
    `refine.joint_refine`: a trial step is judged with the weights of the point it starts
    from, in the same pass that builds the next normal equations. Stopping rule (that of
    `refine.joint_refine`): an undamped step below 1e-10 (rad or m), or one whose
    a-posteriori remaining error s_k^2 / s_(k-1) is below 1e-9, taken without a further
    pass. Returns X, Y, Z, iterations, converged, H and the cost at the last point
    evaluated, the residual blocks used."""
    def final(size: float, prev: float | None) -> bool:
        return size < 1e-10 or (prev is not None and size < prev and size * size / prev < 1e-9)

    fit = levenberg_marquardt(
        (X, Y, Z), lambda x: cell_equations(A, B, C, *x, noises, use), lambda ne: ne.cost,
        lambda ne, new: ne.cost_of(new.r), lambda x, d: cell_retract(*x, d), "the cell's joint refinement",
        max_iter, final)
    (X, Y, Z), ne = fit.point, fit.equations
    return X, Y, Z, fit.iterations, fit.converged, ne.H, ne.cost, ne.n_blocks


def calibrate_cell(
    A: Sequence[ArrayLike] | FloatArray,
    B: Sequence[ArrayLike] | FloatArray,
    C: Sequence[ArrayLike] | FloatArray,
    observed: ArrayLike | None = None,
    *,
    method: str = "joint",
    noise: NoiseModel | Sequence[NoiseModel] | None = None,
    robust: str | None = None,
    seed: int | None = None,
    names: Sequence[str] | None = None,
    min_samples: int = 0,
) -> CellResult:
    """Solve A_i X B_ik = Y_k C_ik Z_k for X and every marker robot's Y_k, Z_k.

    A: (m, 4, 4) sensor robot base -> hand; B: (K, m, 4, 4) tracker -> marker k; C: (K, m,
    4, 4) base k -> flange k; metres. ``observed`` (K, m) bool, default all true: where it
    is false the entries of B, C are ignored (they may be NaN). ``method``: "joint" or
    "pairwise" (see the module docstring). ``noise``: one `NoiseModel`, or one per robot
    (the same A noise). ``robust="ransac"``: RANSAC per robot (seed ``seed + k`` for robot
    k). ``names``: the robots' names in messages (default "marker robot k").
    ``min_samples``: a robot with fewer samples in view is not solved (and named).

    A robot never in view, with too few samples, or whose data cannot determine its pair
    is named in `CellResult.failed` (one line each) and the others are still solved; with
    K = 1, or when no robot can be solved, the error is raised (K = 1: `calibrate`'s own).
    """
    if method not in CELL_METHODS:
        raise InputError(f"method={method!r}: expected one of {', '.join(CELL_METHODS)}")
    A, Bf, Cf, seen, robot_names = _inputs(A, B, C, observed, names)
    K, m = seen.shape
    noises = _noises(noise, K)
    # Each pair alone: today's solve when it is the answer (pairwise, K = 1) or when RANSAC
    # picks its inliers; otherwise its checks and closed-form start only (the joint solve
    # refines them all at once).
    full = method == "pairwise" or robust == "ransac" or K == 1
    starts: list[_Pair | None] = []
    failed: dict[str, str] = {}
    warnings: list[str] = []
    inliers = np.zeros((K, m), dtype=bool)
    for k in range(K):  # the robots, not the samples
        name, idx = robot_names[k], np.nonzero(seen[k])[0]
        try:
            if idx.size == 0:
                raise CalibrationError(f"never in view (0 of {m} samples)")
            if idx.size < min_samples:
                raise NotEnoughSamplesError(f"in view at {idx.size} of {m} samples, at least {min_samples} needed "
                                            "(min_samples)")
            start = _pair(A[idx], Bf[k][idx], Cf[k][idx], noises[k], robust, None if seed is None else seed + k, full)
        except CalibrationError as exc:
            if K == 1:
                raise
            failed[name] = f"{name} not solved: {exc}"
            starts.append(None)
            continue
        if start.result is not None:
            inliers[k, idx] = start.result.inliers
            sub = "" if idx.size == m else f" (sample numbers among its {idx.size} samples in view)"
            warnings += [f"{name}: {w}{sub}" for w in start.result.warnings]
        else:
            inliers[k, idx] = True
        starts.append(start)
    solved = [k for k in range(K) if starts[k] is not None]
    if not solved:
        raise CalibrationError("no marker robot could be solved: " + "; ".join(failed.values()))
    if len(solved) == 1 and cast(_Pair, starts[solved[0]]).result is None:
        k = solved[0]  # one robot left: its pair is the cell, today's solve is the answer
        idx = np.nonzero(seen[k])[0]
        starts[k] = _pair(A[idx], Bf[k][idx], Cf[k][idx], noises[k], robust, None if seed is None else seed + k, True)
    pairs = [None if p is None else p.result for p in starts]
    obs = [None if p is None else p.observability for p in starts]
    first = cast(_Pair, starts[solved[0]])
    nan = np.full((4, 4), np.nan)
    Y = np.stack([nan if p is None else p.Y for p in starts])
    Z = np.stack([nan if p is None else p.Z for p in starts])
    P = n_params(K)
    cov: FloatArray | None = np.zeros((P, P))
    used: list[NoiseModel | None] = [None] * K  # the noise each robot's covariance stands for
    if method == "pairwise" or len(solved) == 1:
        pfirst = cast(CalibrationResult, first.result)
        X, iterations = pfirst.X, pfirst.iterations
        converged = all(cast(CalibrationResult, pairs[k]).converged for k in solved)
        for k in solved:  # the pairs are separate solves: no cross-robot terms
            pk = cast(CalibrationResult, pairs[k])
            if pk.covariance is None or cov is None:
                cov = None
                continue
            used[k] = pk.noise
            keep = slice(0, 18) if k == solved[0] else slice(6, 18)
            cols = robot_columns(k)[keep]
            cov[np.ix_(cols, cols)] = pk.covariance[keep, keep]
    else:
        sel = np.array(solved)
        model = [n if n is not None else DEFAULT_NOISE for n in noises]
        X0 = _mean_x([cast(_Pair, starts[k]) for k in solved])
        with np.errstate(divide="raise", invalid="raise", over="raise"):
            try:
                X, Ys, Zs, iterations, converged, H, cost, blocks = _joint(
                    A, Bf[sel], Cf[sel], X0, Y[sel], Z[sel], [model[k] for k in solved], inliers[sel])
            except (FloatingPointError, np.linalg.LinAlgError) as exc:
                raise ConvergenceError(f"the cell's joint solve failed numerically ({exc})") from None
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Ys)) and np.all(np.isfinite(Zs))):
            raise ConvergenceError("the cell's joint solve produced non-finite values")
        Y[sel], Z[sel] = Ys, Zs
        dof = 6 * blocks - n_params(len(solved))
        sub_cov: FloatArray | None
        try:
            sub_cov = cast(FloatArray, np.linalg.inv(H))
        except np.linalg.LinAlgError:
            sub_cov = None
        else:
            if noise is None:  # scaled by the a-posteriori variance factor (unknown without dof)
                sub_cov = sub_cov * (cost / dof) if dof > 0 else None
            for k in solved:
                used[k] = model[k] if noise is not None else DEFAULT_NOISE.scaled(cost / dof) if dof > 0 else None
            cols = np.concatenate([np.arange(6)] + [robot_columns(k)[6:] for k in solved])
            cov = None if sub_cov is None else np.zeros((P, P))
            if cov is not None:
                cov[np.ix_(cols, cols)] = sub_cov
        if not converged:
            warnings.append(f"the cell's joint refinement stopped after {iterations} iterations without meeting "
                            "its tolerance")
    if cov is not None:
        for k in range(K):
            if starts[k] is None:
                cov[robot_columns(k)[6:], :] = np.nan
                cov[:, robot_columns(k)[6:]] = np.nan
    rot = np.full((K, m), np.nan)
    trans = np.full((K, m), np.nan)
    for k in solved:
        r, t = residuals(A, Bf[k], Cf[k], X, Y[k], Z[k])
        rot[k] = np.where(seen[k], r, np.nan)
        trans[k] = np.where(seen[k], t, np.nan)
    return CellResult(
        X=X, Y=Y, Z=Z, names=robot_names, method=method, iterations=iterations, converged=converged,
        covariance=cov, rotation_residuals=rot, translation_residuals=trans, inliers=inliers, observed=seen,
        pairs=pairs, observability=obs, failed=failed, warnings=warnings, noise=used, noise_given=noise is not None,
    )
