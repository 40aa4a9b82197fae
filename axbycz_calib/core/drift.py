"""The sequential change test on a calibration's residuals: has X, Y or Z moved, and when.

Owns `DriftWatch`: a window-limited generalized likelihood ratio (GLR) test, one
hypothesis per transform, on the whitened residuals of the samples that come after a
calibration (X, Y, Z) with covariance P. The model of `verify`: y_i = L_i^-1 r_i,
G_i = L_i^-1 J_i (`verify.per_sample_information`), and

    y_i = -G_i e - G_ik delta 1[i >= tau] + noise,   e ~ N(0, P) common to all samples,

a step delta (6) in transform k at an unknown sample tau. For each candidate tau among the
last `max_lag` samples (`lags`: every lag up to 12, then 15 % apart) and each k, the GLR
of delta with e estimated jointly from every sample since the calibration and its prior
P (the calibration's own error is allowed for: a poor calibration does not alarm for
being poor) is

    S(tau, k) = b^T F^-1 b,  b = g_post,k - C_k^T Om^-1 g_all,  F = H_post,kk - C_k^T Om^-1 C_k,

with Om = P^-1 + H_all, C_k = H_post[:, k], from prefix sums of H_i = G_i^T G_i and
g_i = G_i^T y_i: chi-square(6) for one (tau, k) without a change; the same on the
rotation or the translation part of delta alone (chi-square(3)). The smallest p-value of
these nine hypotheses, as the chi-square(6) value of that tail probability, is the
statistic. A sample far outside the noise model enters with Huber's weight (bounded
evidence from one outlier); with heavy-tailed residuals (`DriftConfig.tail_dof`: Student's
t, `fit_tails` of a calibration's own residuals) every sample enters with the t score's
weight (nu + p + 2) / (nu + |y_i|^2) (p the residual's size; the + 2 makes the statistic's
scale that of the t's Fisher information, so it stays chi-square without a change). With
the pose model, a robot that stood still since the sample before repeats its pose error
(`still.StillRobots`: the samples of a still run enter as the innovations of that shared
error, so its offset is not taken for a step of X or Z). The state is "suspect" while
the statistic exceeds `suspect`, "moved" (latched) once it exceeds `moved`. The
transform is named over the `confirm` samples after the alarm (the first samples after a
large step fit any of the three), with the change point re-estimated within `_WINDOW`
samples of the alarm's (an alarm one sample after a change places it poorly); the step
is -F^-1 b. Then the watch goes on from what all samples so far say of the poses after
the change: the mean and covariance of e + E_k delta under the joint information of
(e, delta) (the step's uncertainty and its correlation with the calibration's error
carried; inside a still run delta's information from `still.StillRobots.replay` of the
samples since the change, and the alarm's step that one), so another alarm means
something else moved. The tails are the calibration's
own (`calibration_tails`: a result file keeps them, `data.solve.tails_of`).

All of it is written for a `models.Model` (default `models.POSE`): with `models.POINT`
(a tracker that measures a point) the same over the 15 parameters of X, Y, z, where z
(3, a translation) has its full hypothesis only (chi-square(3)); "6" and "18" above are
then a block's and the model's sizes.

Cost: O(lags) 18x18 products per sample, vectorized over chunks of samples (the offline
replay) or one at a time (the node) with the same running sums, so the same alarms.
Everything is computed in coordinates scaled by the calibration's 1-sigma (P's
diagonal), where the 18x18 systems are well conditioned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from axbycz_calib.core.models import POSE, Model, split_step
from axbycz_calib.core.residuals import NoiseModel
from axbycz_calib.core.still import StillRobots
from axbycz_calib.core.types import FloatArray, IntArray, Poses
from axbycz_calib.core.verify import check_covariance, chi2_isf, chi2_log_sf, per_sample_information

__all__ = ["DriftConfig", "fit_tails", "calibration_tails", "Alarm", "DriftStatus", "DriftWatch", "lags", "OK",
           "SUSPECT", "MOVED"]

OK, SUSPECT, MOVED = "ok", "suspect", "moved"
_CHUNK = 64
#: The naming re-estimates the change point within this many samples of the alarm's.
_WINDOW = 5


@dataclass(frozen=True)
class DriftConfig:
    """The test's settings: the longest lag searched for the change (samples); the
    thresholds of "suspect" and "moved" as chi-square(6) values (a 3-dof hypothesis at
    the same tail probability; the run length without a change and the delays "moved"
    gives are measured in docs/BENCHMARK.md); the samples after an alarm over which the
    moved transform is named; the residuals' tails."""

    max_lag: int = 400
    suspect: float = 28.0
    moved: float = 37.5
    confirm: int = 10
    #: the degrees of freedom nu of Student's t for the whitened residuals (`fit_tails`;
    #: inf: Gaussian, a sample far outside the noise model then weighted by Huber's rule)
    tail_dof: float = math.inf
    #: the t's scale kappa: the noise model's covariance times kappa (`fit_tails`)
    tail_scale: float = 1.0
    #: a robot still from one sample to the next repeats its pose error (`core.still`; pose model)
    still_robots: bool = True


def lags(max_lag: int) -> IntArray:
    """The candidate lags (samples since the change): 1..12, then growing by 15 % up to
    max_lag (a change between two candidates loses a few % of its statistic)."""
    out = list(range(1, min(12, max_lag) + 1))
    while out[-1] < max_lag:
        out.append(min(max_lag, max(out[-1] + 1, int(round(out[-1] * 1.15)))))
    return np.array(out, dtype=np.intp)


def fit_tails(d2: FloatArray, dim: int, fitted: int = 0, level: float = 1e-3) -> tuple[float, float]:
    """Student's t for whitened residuals of `dim` components with squared norms `d2`
    (`fitted` parameters fitted to them, e.g. a calibration's own samples): the
    maximum-likelihood (nu, kappa) of y ~ t_nu(0, kappa I), kappa scaling the noise
    model's covariance; (inf, 1.0) -- the noise model as it is -- unless the likelihood
    ratio rejects the Gaussian at `level` (chi-square(1))."""
    m = d2.size
    x = np.asarray(d2, dtype=float) * (dim * m / max(dim * m - fitted, 1))
    k_g = float(x.mean()) / dim
    ll_g = -0.5 * m * dim * (math.log(2.0 * math.pi * k_g) + 1.0)
    nu = np.exp(np.linspace(math.log(0.5), math.log(1000.0), 160))[:, None]
    k = np.full_like(nu, k_g)
    for _ in range(200):  # EM for kappa at each nu: kappa = mean(w d2) / dim
        k_new = (x * (nu + dim) / (nu + x / k)).mean(axis=1, keepdims=True) / dim
        if np.all(np.abs(k_new - k) <= 1e-12 * k):
            break
        k = k_new
    lgam = np.array([[math.lgamma(0.5 * (v + dim)) - math.lgamma(0.5 * v)] for v in nu[:, 0]])
    ll = (m * (lgam - 0.5 * dim * np.log(nu * math.pi * k))
          - 0.5 * (nu + dim) * np.log1p(x / (k * nu)).sum(axis=1, keepdims=True))[:, 0]
    best = int(np.argmax(ll))
    if 2.0 * (float(ll[best]) - ll_g) <= chi2_isf(level, 1):
        return math.inf, 1.0
    return float(nu[best, 0]), float(k[best, 0])


def calibration_tails(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, noise: NoiseModel,
                      model: Model = POSE) -> tuple[float, float]:
    """`fit_tails` of a calibration's own samples (the ones it used) at its poses under
    the noise model its covariance is of, allowing for the model's fitted parameters."""
    d2 = per_sample_information(A, B, C, poses, noise, model)[2]
    return fit_tails(d2, model.residual_dim, model.dim)


def _scaled(noise: NoiseModel, f: float) -> NoiseModel:
    """`noise` with every sigma times `f`."""
    if f == 1.0:
        return noise
    return NoiseModel(noise.rot_a * f, noise.trans_a * f, noise.rot_b * f, noise.trans_b * f, noise.rot_c * f,
                      noise.trans_c * f, None if noise.point_b is None else noise.point_b * f)


class Alarm(NamedTuple):
    """One alarm: the `sample` index at which it fired, the first sample after the change
    (`change`), the `transform` named, its `step` [phi, rho] (rad, m; a point's z: rho
    alone), the statistic."""

    sample: int
    change: int
    transform: str
    step: FloatArray
    statistic: float

    @property
    def rotation(self) -> float | None:
        """The step's rotation (rad); None for a transform whose rotation is not estimated."""
        rot = split_step(self.step)[0]
        return None if rot is None else float(np.linalg.norm(rot))

    @property
    def translation(self) -> float:
        return float(np.linalg.norm(split_step(self.step)[1]))


class DriftStatus(NamedTuple):
    """The watch's state now: ok / suspect / moved, the transform (None when ok), its
    step's size (rad, m; rotation None for a transform whose rotation is not estimated),
    the samples since the change, the largest statistic."""

    state: str
    transform: str | None
    rotation: float | None
    translation: float
    samples_since_change: int
    statistic: float
    samples: int


@dataclass
class _Sums:
    """Prefix sums since the reference, in a ring of `size`: entry q % size holds the sums
    over the first q samples."""

    size: int
    dim: int = 18
    H: FloatArray = field(init=False)
    g: FloatArray = field(init=False)
    n: int = 0

    def __post_init__(self) -> None:
        self.H = np.zeros((self.size, self.dim, self.dim))
        self.g = np.zeros((self.size, self.dim))


def _equivalent(log_p: float) -> float:
    """The chi-square(6) value with tail probability exp(log_p)."""
    if log_p > -690.0:
        return chi2_isf(math.exp(log_p), 6)
    return -2.0 * log_p  # the asymptote's leading term


# The hypotheses per transform: its full 6-dof step, translation only, rotation only,
# compared by p-value (measured on 120 000 samples without a change and 40 steps each: at
# the same run length the three detect 2 mm and 1 mm steps about 20 % sooner than the
# 6-dof one alone, and a pure translation of one transform is not taken for a rotation of
# another).


class _Hypothesis(NamedTuple):
    """A step of block `k` in the parameters `idx` (`within`: their places in its step),
    tested from `need` samples after the change on (`Model.samples_needed`)."""

    k: int
    idx: IntArray
    within: slice
    need: int


def _hypotheses(model: Model) -> list[list[_Hypothesis]]:
    """The hypotheses grouped by their degrees of freedom, the largest first: every
    block's full step, then of each 6-parameter block its translation and its rotation
    (a 3-parameter block's full step is a translation)."""
    groups: dict[int, list[_Hypothesis]] = {}
    for k, b in enumerate(model.blocks):
        groups.setdefault(b.size, []).append(_Hypothesis(k, np.arange(b.start, b.start + b.size), slice(0, b.size),
                                                         model.samples_needed(b.rotation is not None, True)))
    for k, b in enumerate(model.blocks):
        if b.rotation is not None:
            for part, rot in ((b.translation, False), (b.rotation, True)):
                groups.setdefault(3, []).append(_Hypothesis(
                    k, np.arange(b.start + part.start, b.start + part.stop), part, model.samples_needed(rot, not rot)))
    return [groups[d] for d in sorted(groups, reverse=True)]


class DriftWatch:
    """The watch over samples after a calibration `poses` = (X, Y, Z) with covariance `P`
    (n x n, the model's) under `noise` (see the module docstring). Feed the samples in
    order to `update`; `status` and `alarms` say what it found."""

    def __init__(self, poses: Poses, P: FloatArray, noise: NoiseModel, config: DriftConfig | None = None,
                 model: Model = POSE) -> None:
        self.config = config or DriftConfig()
        #: the noise model of the watch's residuals: `noise`, its covariance times the t's scale
        self.noise = _scaled(noise, math.sqrt(self.config.tail_scale))
        self.model = model
        self._groups = _hypotheses(model)
        self._dofs = np.array([[float(g[0].idx.size)] for g in self._groups])
        #: per group: its hypotheses' parameter rows (h, size), the gather indices of their
        #: blocks of F, and the samples each needs after the change
        self._gather = [(idx, idx[:, :, None], idx[:, None, :], np.array([h.need for h in grp]))
                        for grp in self._groups for idx in [np.stack([h.idx for h in grp])]]
        #: Huber's constant on |y_i| (the whitened residual's norm): chi's 99.9 % point.
        self._huber = math.sqrt(chi2_isf(1e-3, model.residual_dim))
        self._lags = lags(self.config.max_lag)
        self._log_moved = float(chi2_log_sf(np.array(self.config.moved), 6))
        self._done: list[Alarm] = []
        self._pending: Alarm | None = None  # fired, its transform named over `confirm` samples
        self._window = np.zeros(0, dtype=np.intp)
        self._seen = 0
        self._last: tuple[float, str | None, FloatArray, int] = (0.0, None, np.zeros(6), 0)
        self._rebase(poses, check_covariance(P, model.dim))

    def _rebase(self, poses: Poses, P: FloatArray) -> None:
        self.poses = poses
        self.P = P
        self._s = np.sqrt(np.diag(P))
        self._ss = np.outer(self._s, self._s)
        self._Pinv = np.linalg.inv(P / self._ss)
        self._sums = _Sums(self.config.max_lag + _CHUNK + 1, self.model.dim)
        still = self.model is POSE and self.config.still_robots
        self._still = StillRobots(poses, self.noise, self._sums.size) if still else None
        self._raw = np.zeros((3, self._sums.size, 4, 4)) if self._still is not None else None  # A, B, C by sample
        self._base = self._seen  # the sample index the sums start at

    @property
    def samples(self) -> int:
        """Samples seen since the watch started."""
        return self._seen

    @property
    def alarms(self) -> list[Alarm]:
        """Every alarm so far (the latest still being named while within `confirm`
        samples of it)."""
        return self._done + ([self._pending] if self._pending is not None else [])

    def update(self, A: FloatArray, B: FloatArray, C: FloatArray) -> list[Alarm]:
        """Take samples (m, 4, 4) in order; the alarms they raised (as named when they fired)."""
        new: list[Alarm] = []
        m = int(A.shape[0])
        i = 0
        while i < m:
            j = min(m, i + _CHUNK)
            if self._pending is not None:
                j = min(j, i + self._pending.sample + 1 + self.config.confirm - self._seen)
            used, alarm = self._chunk(A[i:j], B[i:j], C[i:j])
            i += used
            if alarm is not None:
                new.append(alarm)
        return new

    def _chunk(self, A: FloatArray, B: FloatArray, C: FloatArray) -> tuple[int, Alarm | None]:
        """Test a chunk; stops after the first alarm: (samples used, the alarm or None)."""
        s, sums = self._s, self._sums
        Hi, gi, d2 = per_sample_information(A, B, C, self.poses, self.noise, self.model)
        if self._still is not None:
            self._still.apply(A, B, C, Hi, gi, d2)
        wt = self._weights(d2)
        Hi *= self._ss * wt[:, None, None]
        gi *= s * wt[:, None]
        c = Hi.shape[0]
        n0 = sums.n
        # Running sums added in sample order from the last one: the same rounding whether the
        # samples come one at a time or in a chunk.
        if c == 1:  # the same one addition as the cumulative sum's
            Hc, gc = sums.H[n0 % sums.size] + Hi, sums.g[n0 % sums.size] + gi
        else:
            Hc = np.cumsum(np.concatenate([sums.H[n0 % sums.size][None], Hi]), axis=0)[1:]
            gc = np.cumsum(np.concatenate([sums.g[n0 % sums.size][None], gi]), axis=0)[1:]
        n = n0 + 1 + np.arange(c)
        sums.H[n % sums.size] = Hc
        sums.g[n % sums.size] = gc
        d = np.broadcast_to(self._lags, (c, self._lags.size))
        pending = self._pending
        if pending is not None:  # naming a fired alarm: the change points near the alarm's, as more lags
            d = np.concatenate([d, n[:, None] - (self._window[None] - self._base)], axis=1)
        every = n0 >= self._lags[-1]  # every lag has its samples
        valid = d <= n[:, None]  # (c, L)
        prev = (n[:, None] - np.minimum(d, n[:, None])) % sums.size
        Hp = Hc[:, None] - sums.H[prev]  # (c, L, n, n): sums over the samples after the change
        gp = gc[:, None] - sums.g[prev]
        Li = np.linalg.inv(np.linalg.cholesky(self._Pinv + Hc))  # Om = L L^T, Li = L^-1
        u = (np.swapaxes(Li, 1, 2) @ (Li @ gc[:, :, None]))[:, None]  # Om^-1 g_all, (c, 1, n, 1)
        b = (gp[..., None] - Hp @ u)[..., 0]  # (c, L, n)
        V = Li[:, None] @ Hp  # L^-1 H_post: F = H_post - V^T V
        M = Hp - np.swapaxes(V, 2, 3) @ V
        # Per group of hypotheses of one size (6: the 6-parameter blocks; 3: translations and
        # rotations): their blocks of F and b, one batched solve; S = b^T F^-1 b per
        # (row, lag, hypothesis).
        xs, tops, picks = [], [], []
        for idx, rows, cols, need in self._gather:
            Fg = M[:, :, rows, cols]  # (c, L, h, size, size)
            bg = b[:, :, idx]
            ok = None if every and need.max() == 1 else valid[:, :, None] & (d[:, :, None] >= need)  # (c, L, h)
            if ok is not None and need.max() > 1:  # too few samples after the change for the step: not tested
                Fg[~ok] = np.eye(idx.shape[1])
            xg = np.linalg.solve(Fg, bg[..., None])[..., 0]
            Sg = np.einsum("clhi,clhi->clh", bg, xg)
            if ok is not None and not ok.all():
                Sg[~ok] = -np.inf
            if pending is not None:  # named at a change point near the alarm's alone
                Sg[:, : self._lags.size] = -np.inf
            # log p is monotone in S for one dof: only each row's largest S per group needs it.
            flat = Sg.reshape(c, -1)
            i_g = flat.argmax(axis=1)
            xs.append(xg)
            picks.append(i_g)
            tops.append(flat[np.arange(c), i_g])
        lp = chi2_log_sf(np.stack(tops), self._dofs)  # (groups, c)
        gbest = lp.argmin(axis=0)  # ties: the larger hypothesis
        top = lp[gbest, np.arange(c)]
        hit = np.nonzero(top < self._log_moved)[0] if pending is None else np.zeros(0, dtype=np.intp)
        used = int(hit[0]) + 1 if hit.size else c
        if self._still is not None and self._raw is not None:
            self._still.commit(used)
            slots = (n0 + np.arange(used)) % sums.size
            self._raw[0, slots], self._raw[1, slots], self._raw[2, slots] = A[:used], B[:used], C[:used]
        sums.n = n0 + used
        self._seen += used
        j = used - 1
        gb = int(gbest[j])
        grp = self._groups[gb]
        lag_i, h = divmod(int(picks[gb][j]), len(grp))
        hyp = grp[h]
        k = hyp.k
        blk = self.model.blocks[k]
        lag = int(d[j, lag_i])
        step = np.zeros(blk.size)  # -F^-1 b of the hypothesis, unscaled: [phi, rho] (or rho)
        step[hyp.within] = -xs[gb][j, lag_i, h] * s[hyp.idx]
        stat = _equivalent(float(top[j]))
        self._last = (stat, blk.name, step, lag)
        if pending is not None:
            self._pending = pending._replace(change=self._seen - lag, transform=blk.name, step=step)
            if self._seen >= pending.sample + 1 + self.config.confirm:
                self._finish(k, Hc[j], gc[j], Hp[j, lag_i], gp[j, lag_i])
            return used, None
        if not hit.size:
            return used, None
        alarm = Alarm(self._seen - 1, self._seen - lag, blk.name, step, stat)
        self._pending = alarm
        #: the change points the naming searches: the alarm's give or take WINDOW, up to the alarm
        self._window = np.arange(max(self._base, alarm.change - _WINDOW), min(alarm.sample, alarm.change + _WINDOW) + 1)
        if self.config.confirm == 0:
            self._finish(k, Hc[j], gc[j], Hp[j, lag_i], gp[j, lag_i])
        return used, alarm

    def _weights(self, d2: FloatArray) -> FloatArray:
        """The samples' weights: Huber's (a sample far outside the noise model adds bounded
        evidence), or with `tail_dof` Student's t score's, scaled to its Fisher information."""
        nu = self.config.tail_dof
        if math.isinf(nu):
            return np.minimum(1.0, self._huber / np.sqrt(np.maximum(d2, 1e-300)))
        return (nu + self.model.residual_dim + 2.0) / (nu + d2)

    def _still_step(self, change: int, blk: slice, H_post: FloatArray, g_post: FloatArray
                    ) -> tuple[FloatArray, FloatArray, bool]:
        """(H_post, g_post) over (e, delta) of block `blk` for a step from watch sample
        `change` on: the samples since then replayed through the still-robot filter with
        the step's own regressor (its part of the filter's M from zero at the change; the
        sums' H_post[:, blk] carry M since each run's start, too small inside a still run)."""
        n = self.model.dim
        T = np.hstack([np.eye(n), np.eye(n)[:, blk]])
        ext = (T.T @ H_post @ T, T.T @ g_post)
        if self._still is None or self._raw is None:
            return (*ext, False)
        q0, q1 = change - self._base, self._seen - self._base
        size = self._sums.size
        idx = np.arange(q0, q1) % size
        A, B, C = self._raw[0, idx], self._raw[1, idx], self._raw[2, idx]
        before = None if q0 == 0 else tuple(self._raw[j, (q0 - 1) % size] for j in range(3))
        Hr, gr, d2, still = self._still.replay(A, B, C, before, self._still.state_after(q0 - 1), T)
        if not still:
            return (*ext, False)
        sx = T.T @ self._s
        wt = self._weights(d2)
        return (Hr * wt[:, None, None]).sum(axis=0) * np.outer(sx, sx), (gr * wt[:, None]).sum(axis=0) * sx, True

    def _finish(self, k: int, H_all: FloatArray, g_all: FloatArray, H_post: FloatArray, g_post: FloatArray) -> None:
        """The pending alarm named: go on from what every sample so far says of the poses
        after the change, X, Y, Z with block `k` stepped at the change point: the mean and
        covariance of e + E_k delta under the joint information of (e, delta) -- the prior
        P^-1 and the sums over all samples (`H_all`, `g_all`) and over those after the
        change (`H_post`, `g_post`; scaled coordinates). The step's own uncertainty and its
        correlation with the calibration's error are carried; the samples' sums restart."""
        alarm = self._pending
        assert alarm is not None
        self._done.append(alarm)
        self._pending = None
        n, blk = self.model.dim, self.model.blocks[k].span
        He, ge, replayed = self._still_step(alarm.change, blk, H_post, g_post)
        info = He.copy()
        info[:n, :n] = self._Pinv + H_all
        T = np.hstack([np.eye(n), np.eye(n)[:, blk]])  # e + E_k delta
        cov = T @ np.linalg.solve(info, T.T)
        x = -np.linalg.solve(info, np.concatenate([g_all, ge[n:]]))
        mean = T @ x
        if replayed:  # inside a still run: the step of the replay
            self._done[-1] = alarm._replace(step=x[n:] * self._s[blk])
        self._rebase(self.model.retract(self.poses, mean * self._s), 0.5 * (cov + cov.T) * self._ss)

    @property
    def status(self) -> DriftStatus:
        """The state after the last sample (see the module docstring)."""
        alarms = self.alarms
        if alarms:
            a = alarms[-1]
            return DriftStatus(MOVED, a.transform, a.rotation, a.translation, self._seen - a.change,
                               self._last[0], self._seen)
        stat, key, step, lag = self._last
        if key is None or stat <= self.config.suspect:
            return DriftStatus(OK, None, 0.0, 0.0, 0, stat, self._seen)
        rot, trans = split_step(step)
        return DriftStatus(SUSPECT, key, None if rot is None else float(np.linalg.norm(rot)),
                           float(np.linalg.norm(trans)), lag, stat, self._seen)
