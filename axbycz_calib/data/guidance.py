"""Guidance after every capture: running estimate, newest residual, observability,
predicted 1-sigma of X, Y, Z and the next-motion hint, as plain data and text.

`Guide.update(samples, settings)` runs after each capture (the `Pipeline` calls it, live
and offline alike) and returns a `Guidance`:

* the running estimate, from 5 samples on and once every robot's rotations span two axes:
  `core.fit.fit` (joint) started from the previous estimate (the closed form only for the
  first one, or when the warm start fails);
* the newest sample's residual (eq. 71-73) and chi-square(6) statistic, an outlier at the
  99.9 % level (the scale as `solver.calibrate` judges its samples), the same for every
  sample (``~/list_samples``, the RViz markers);
* the observability in user words (which robot has not rotated, or rotated about one axis
  only: Lemmas 1-4), and the predicted 1-sigma of X, Y, Z from the Fisher information at
  the estimate (`core.guidance`) with the noise model: the given one, else the default
  scaled by the a-posteriori variance factor from 10 samples on;
* the hint: the turn that lifts a Lemma 1-4 degeneracy, else the candidate motion that
  most lowers the largest sigma relative to its target, in an operator's sentence, or
  "enough samples: call ~/calibrate" once every sigma is below its target.

With candidate poses (`data.candidate_poses`: poses the cell is known to reach, the
``candidate_poses_file`` parameter) the hint names one of them instead: before an estimate
the one whose rotations are farthest from every sample's, then the one that most lowers
the largest sigma relative to its target; a pose a sample was already taken at is not
recommended again (both robots within `VISIT_ROT` and `VISIT_TRANS`). Once all are
visited, the candidate motions take over.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from axbycz_calib.core import guidance as core_guidance
from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.core.fit import fit
from axbycz_calib.core.refine import retract
from axbycz_calib.core.residuals import (
    CHI2_6_MEDIAN,
    DEFAULT_NOISE,
    NoiseModel,
    chi2_6_quantile,
    mahalanobis,
    normal_equations,
    residuals,
)
from axbycz_calib.data.candidate_poses import CandidatePoses
from axbycz_calib.data.params import Settings, noise_model
from axbycz_calib.data.store import Samples

__all__ = ["Guide", "Guidance", "ENOUGH", "MIN_ESTIMATE", "MIN_POSTERIORI", "OUTLIER_P", "WITHIN_1_SIGMA",
           "named_quantity", "sample_lines", "table_lines", "state_words"]

#: Samples for the first running estimate (the closed form's minimum, fit.py).
MIN_ESTIMATE = 5
#: Samples from which an unknown noise level is estimated a posteriori.
MIN_POSTERIORI = 10
#: Up to this many samples the estimate is refined after every capture; beyond, after
#: every (m // REFIT_EVERY)-th, and in between the newest sample's information is added
#: at the estimate kept, or a removed sample's taken away (the cost per capture or
#: removal stays bounded for a long continuous run).
FULL_UP_TO = 500
REFIT_EVERY = 250
#: From this many samples on, a refit is one Gauss-Newton step from the kept estimate with
#: the information kept (its gradient from one pass over the samples): a full refit at
#: 30 000 samples took 170 ms of CPU, the step about a third of it.
STEP_FROM = 2000
#: The outlier level of a sample's chi-square(6) statistic.
OUTLIER_P = 0.999
_Q_OUT = chi2_6_quantile(OUTLIER_P)
#: chi-square(6) quantile of 1 sigma (68.27 %): the "within 1 sigma" of the markers.
WITHIN_1_SIGMA = chi2_6_quantile(math.erf(1.0 / math.sqrt(2.0)))
#: A candidate pose counts as visited when a sample's poses are this close (rad, m).
VISIT_ROT = math.radians(2.0)
VISIT_TRANS = 0.01
#: The hint once every predicted sigma is below its target.
ENOUGH = "enough samples: call ~/calibrate"
_PARTS = ("rotation", "translation")


@dataclass(frozen=True)
class Guidance:
    """What the samples so far say (see the module docstring). Angles rad, lengths m.

    ``rot_residuals``, ``trans_residuals``, ``d2`` (per sample, at the estimate) and
    ``outliers`` are None before an estimate; ``d2_scale`` is the chi-square scale of the
    outlier test (the noise level relative to the model). ``sigma`` (3, 2) rows X, Y, Z,
    columns rotation, translation; None before an estimate. ``noise_source``: "given",
    "a posteriori" or "default". ``motion`` is the recommended `core.guidance.Motion`, or
    ``pose`` the index of the recommended candidate pose and ``target`` its (A, C) (None
    when enough or nothing to say), ``hint`` the sentence; ``enough`` when every sigma is
    below its target; ``seconds`` the time this took; ``predicted`` (k, 3, 2) the sigma with
    each candidate ranked (the motions, or the unvisited candidate poses)."""

    n: int
    stamp: float | None
    estimate: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    rot_residuals: np.ndarray | None
    trans_residuals: np.ndarray | None
    d2: np.ndarray | None
    d2_scale: float
    outliers: np.ndarray | None
    sigma: np.ndarray | None
    noise_source: str
    observability: str
    degenerate: bool
    motion: core_guidance.Motion | None
    hint: str
    enough: bool
    seconds: float = 0.0
    predicted: np.ndarray | None = field(default=None, repr=False)
    pose: int | None = None
    target: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def newest_outlier(self) -> bool | None:
        return None if self.outliers is None else bool(self.outliers[-1])

    def status(self, i: int) -> str:
        """"ok" (within 1 sigma), "high" (beyond 1 sigma), "outlier" or "n/a" for sample i."""
        if self.d2 is None or self.outliers is None:
            return "n/a"
        if self.outliers[i]:
            return "outlier"
        return "ok" if self.d2[i] <= self.d2_scale * WITHIN_1_SIGMA else "high"

    def sigma_text(self) -> str:
        if self.sigma is None:
            return "predicted 1-sigma n/a"
        parts = [f"{k} {_deg(self.sigma[j, 0])}/{_mm(self.sigma[j, 1])}"
                 for j, k in enumerate(core_guidance.UNKNOWN_NAMES)]
        return f"predicted 1-sigma (deg/mm, noise {self.noise_source}) " + ", ".join(parts)

    def residual_text(self) -> str:
        if self.rot_residuals is None or self.trans_residuals is None or self.d2 is None:
            return "residual n/a (no estimate yet)"
        flag = "OUTLIER (99.9 %)" if self.newest_outlier else "ok"
        return (f"residual {math.degrees(self.rot_residuals[-1]):.3f} deg {self.trans_residuals[-1] * 1000:.2f} mm "
                f"(chi2 {self.d2[-1] / self.d2_scale:.1f}, {flag})")

    def log_text(self) -> str:
        """The guidance part of the capture's log line."""
        return "; ".join([self.residual_text(), self.sigma_text(), self.observability, f"next: {self.hint}"])

    def values(self) -> list[tuple[str, str]]:
        """The /diagnostics key/value pairs (``predicted_sigma.X_deg``, ... and ``hint``)."""
        out = []
        for j, k in enumerate(core_guidance.UNKNOWN_NAMES):
            s = self.sigma[j] if self.sigma is not None else (None, None)
            out.append((f"predicted_sigma.{k}_deg", _deg(s[0])))
            out.append((f"predicted_sigma.{k}_mm", _mm(s[1])))
        out += [
            ("predicted_sigma.noise", self.noise_source),
            ("observability", self.observability),
            ("newest_residual", self.residual_text()),
            ("hint", self.hint),
            ("enough", str(self.enough)),
            ("guidance_ms", f"{self.seconds * 1000:.1f}"),
        ]
        return out

    def row(self) -> dict[str, Any]:
        """One row of the offline per-capture table (plain numbers, rad and m)."""
        return {
            "index": self.n - 1, "stamp": self.stamp,
            "rot": None if self.rot_residuals is None else float(self.rot_residuals[-1]),
            "trans": None if self.trans_residuals is None else float(self.trans_residuals[-1]),
            "outlier": self.newest_outlier,
            "sigma": None if self.sigma is None else self.sigma.copy(),
            "hint": self.hint,
        }


def _deg(v: float | None) -> str:
    if v is None or math.isnan(v):  # NaN: not estimated (a point tracker's Z rotation)
        return "n/a"
    return "inf" if not math.isfinite(v) else f"{math.degrees(v):.3g}"


def _mm(v: float | None) -> str:
    if v is None or math.isnan(v):
        return "n/a"
    return "inf" if not math.isfinite(v) else f"{v * 1000:.3g}"


def _quantity(part: int, value: float) -> str:
    return f"{_deg(value)} deg" if part == 0 else f"{_mm(value)} mm"


def _sentence(action: str, j: int, part: int, now: float, new: float) -> str:
    what = f"{core_guidance.UNKNOWN_NAMES[j]}'s {_PARTS[part]}"
    return f"{action}: the predicted sigma of {what} drops from {_quantity(part, now)} to {_quantity(part, new)}"


def state_words(states: dict[str, core_guidance.RotationState]) -> str:
    """The Lemma 1-4 state in user words."""
    bad = []
    for robot, st in states.items():
        who = core_guidance.ROBOT_NAMES[robot]
        if not st.rotated:
            bad.append(f"{who} has not rotated yet")
        elif st.one_axis:
            a = st.axis
            k = int(np.argmax(np.abs(a)))
            about = (f"its own {'xyz'[k]} axis" if abs(a[k]) > 0.9
                     else f"the axis [{a[0]:.2f}, {a[1]:.2f}, {a[2]:.2f}] of its flange")
            bad.append(f"{who}'s rotations so far are all about one axis ({about}; Lemma 1-4)")
    if not bad:
        return "observability: both robots' rotations span more than one axis"
    return "observability: " + "; ".join(bad)


@dataclass(frozen=True)
class _Kept:
    """The estimate of the last update at m samples with noise `model`: X, Y, Z, the
    information H, each sample's residuals and chi-square statistic, and the newest
    sample's A, B, C (1, 4, 4) (its information is what a removal takes away)."""

    m: int
    model: NoiseModel
    X: np.ndarray
    Y: np.ndarray
    Z: np.ndarray
    H: np.ndarray
    rot: np.ndarray
    trans: np.ndarray
    d2: np.ndarray
    newest: tuple[np.ndarray, np.ndarray, np.ndarray]


class Guide:
    """Runs `update` after each capture, keeping the previous estimate as the next start;
    `poses`: the cell's candidate poses, recommended instead of the candidate motions."""

    def __init__(self, poses: CandidatePoses | None = None) -> None:
        self._poses = poses
        self._previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._kept: _Kept | None = None  # the last estimate's, for the update beyond FULL_UP_TO

    def reset(self) -> None:
        self._previous = None
        self._kept = None

    def update(self, samples: Samples, settings: Settings) -> Guidance:
        """The guidance for `samples` (every sample so far, the newest last)."""
        t0 = time.perf_counter()
        g = self._assess(samples, settings)
        return _with_time(g, time.perf_counter() - t0)

    def _estimate(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, model: NoiseModel,
                  noise_given: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """(X, Y, Z, d2) from the previous estimate, else the closed form; None when it fails."""
        starts: list[Any] = ([self._previous] if self._previous is not None else []) + ["auto"]
        for start in starts:
            try:
                with np.errstate(divide="raise", invalid="raise", over="raise"):
                    f = fit(A, B, C, "joint", start, model if noise_given else None)
            except (CalibrationError, FloatingPointError, np.linalg.LinAlgError):
                continue
            if all(np.all(np.isfinite(T)) for T in (f.X, f.Y, f.Z)):
                self._previous = (f.X, f.Y, f.Z)
                return f.X, f.Y, f.Z, f.d2
        return None

    def _free_poses(self, A: np.ndarray, C: np.ndarray) -> np.ndarray | None:
        """Indices of the candidate poses no sample (A, C) was taken at; None when there
        are no candidate poses or every one has a sample."""
        poses = self._poses
        if poses is None:
            return None
        free = np.flatnonzero(~core_guidance.visited(poses.A, poses.C, A, C, VISIT_ROT, VISIT_TRANS))
        return free if free.size else None

    def _farthest(self, empty: Guidance, A: np.ndarray, C: np.ndarray, free: np.ndarray, why: str) -> Guidance:
        """Before an estimate: the free candidate pose whose rotations differ most from the samples'."""
        poses = self._poses
        assert poses is not None
        i = int(free[int(np.argmax(core_guidance.farthest_rotation(poses.A[free], poses.C[free], A, C)))])
        return _replace(empty, pose=i, target=(poses.A[i], poses.C[i]),
                        hint=f"go to candidate pose {poses.names[i]}, the one whose rotations differ most "
                             f"from the samples' ({why})")

    def _go_to_pose(self, base: Guidance, free: np.ndarray, best: int, j: int, part: int) -> Guidance:
        """The hint to go to free candidate pose `best` (of the ranked `base.predicted`),
        naming quantity (j, part) and its predicted sigma now and with that sample."""
        poses = self._poses
        assert poses is not None and base.sigma is not None and base.predicted is not None
        i = int(free[best])
        hint = _sentence(f"go to candidate pose {poses.names[i]}", j, part, float(base.sigma[j, part]),
                         float(base.predicted[best, j, part]))
        return _replace(base, pose=i, target=(poses.A[i], poses.C[i]), hint=hint)

    def _assess(self, samples: Samples, s: Settings) -> Guidance:
        m = len(samples)
        A, B, C = samples.A, samples.B, samples.C
        stamp = float(samples.stamps[-1]) if m else None
        given = noise_model(s)
        model = given if given is not None else DEFAULT_NOISE
        targets = (math.radians(s.target_sigma_deg), s.target_sigma_mm * 1e-3)
        states = {r: core_guidance.rotation_state(T[:, :3, :3]) for r, T in (("A", A), ("C", C))}
        words = state_words(states)
        b_state = core_guidance.rotation_state(B[:, :3, :3])  # Lemma 4: the tracker's view must turn too
        b_degenerate = m >= 2 and b_state.degenerate and not any(st.degenerate for st in states.values())
        if b_degenerate:
            words = ("observability: the marker's orientation seen by the tracker has "
                     + ("not changed" if not b_state.rotated else "changed about one axis only") + " (Lemma 4)")
        degenerate = any(st.degenerate for st in states.values()) or b_degenerate
        source = "given" if given is not None else "default"
        empty = Guidance(m, stamp, None, None, None, None, 1.0, None, None, source, words, degenerate, None, "", False)
        if m == 0:
            return _replace(empty, hint="capture a first sample", observability="observability: no samples yet")

        def turn(robot: str) -> core_guidance.Motion:
            """`core.guidance.rotation_motion` for robot "A" or "C" from its poses so far."""
            return core_guidance.rotation_motion((A if robot == "A" else C)[:, :3, :3], robot)

        poses = self._poses
        free = self._free_poses(A, C)

        def farthest(why: str) -> Guidance:
            assert free is not None
            return self._farthest(empty, A, C, free, why)

        if degenerate:
            if free is not None:
                state = words.removeprefix("observability: ")
                return farthest(state if "Lemma" in state else f"{state}: Lemma 1-4")
            # Lemmas 1-4 first: the sensor robot, then the marker robot.
            robot = next((r for r, st in states.items() if st.degenerate), "A")
            motion = turn(robot)
            why = ("the tracker's view of the marker must turn about another axis too" if b_degenerate
                   else "it has not rotated yet" if not states[robot].rotated
                   else "its rotations so far are all about one axis")
            return _replace(empty, motion=motion, hint=f"{motion.sentence()} ({why}: Lemma 1-4)")
        if m < MIN_ESTIMATE:
            if free is not None:
                return farthest(f"a first estimate needs {MIN_ESTIMATE} samples")
            motion = turn("A" if m % 2 else "C")
            return _replace(empty, motion=motion,
                            hint=f"{motion.sentence()} (a first estimate needs {MIN_ESTIMATE} samples)")
        kept = self._kept
        between = kept is not None and kept.model == model and m > FULL_UP_TO
        if between and kept is not None and kept.m == m - 1 and m % max(1, m // REFIT_EVERY):
            # between refits: the newest sample at the estimate kept (its information added)
            X, Y, Z = kept.X, kept.Y, kept.Z
            a, b, c = A[-1:], B[-1:], C[-1:]
            r1, t1 = residuals(a, b, c, X, Y, Z)
            rot, trans = np.r_[kept.rot, r1], np.r_[kept.trans, t1]
            d2 = np.r_[kept.d2, mahalanobis(a, b, c, X, Y, Z, model)]
            H = kept.H + core_guidance.information(a, b, c, X, Y, Z, model)
        elif between and kept is not None and kept.m == m - 1 and m >= STEP_FROM:
            # a refit at large m: one Gauss-Newton step from the estimate kept
            a, b, c = A[-1:], B[-1:], C[-1:]
            H = kept.H + core_guidance.information(a, b, c, kept.X, kept.Y, kept.Z, model)
            ne = normal_equations(A, B, C, kept.X, kept.Y, kept.Z, model, hessian=False)
            step = np.asarray(np.linalg.solve(H, -ne.g), dtype=np.float64)
            X, Y, Z = retract(kept.X, kept.Y, kept.Z, step)
            self._previous = (X, Y, Z)
            rot, trans = residuals(A, B, C, X, Y, Z)
            d2 = ne.d2  # at the start of the step, as `fit` gives it
        elif between and kept is not None and kept.m == m + 1:
            # the newest sample removed: its information taken away at the estimate kept
            X, Y, Z = kept.X, kept.Y, kept.Z
            rot, trans, d2 = kept.rot[:m], kept.trans[:m], kept.d2[:m]
            H = kept.H - core_guidance.information(*kept.newest, X, Y, Z, model)
        else:
            est = self._estimate(A, B, C, model, given is not None)
            if est is None:
                self._kept = None
                if free is not None:
                    return farthest("no estimate from these samples yet")
                motion = turn("C" if m % 2 else "A")
                return _replace(empty, motion=motion, hint=f"{motion.sentence()} (no estimate from these samples yet)")
            X, Y, Z, d2 = est
            rot, trans = residuals(A, B, C, X, Y, Z)
            H = core_guidance.information(A, B, C, X, Y, Z, model)
        self._kept = _Kept(m, model, X, Y, Z, H, rot, trans, d2, (A[-1:].copy(), B[-1:].copy(), C[-1:].copy()))
        # The variance factor of the covariance, and the chi-square scale of the outlier test
        # (as solver._check_consistency: the data's own level when the noise is unknown).
        scale, d2_scale = 1.0, 1.0
        if given is not None:
            d2_scale = max(float(np.mean(d2)) / 6.0, 1.0) if m > 6 else 1.0
        elif m >= MIN_POSTERIORI:
            scale = float(np.sum(d2)) / (6 * m - 18)
            d2_scale = max(float(np.median(d2)) / CHI2_6_MEDIAN, 1e-300)
            source = "a posteriori"
        outliers = d2 > d2_scale * _Q_OUT
        motions = core_guidance.candidate_motions()
        if free is not None and poses is not None:
            Jc = core_guidance.pose_jacobians(poses.A[free], poses.C[free], X, Y, Z, model)
        else:
            Jc = core_guidance.candidate_jacobians(A[-1], C[-1], X, Y, Z, model, motions)
        score, now, new = core_guidance.rank_candidates(H, Jc, scale, targets)
        tgt = np.array(targets)[None, :]
        has_target = tgt > 0
        enough = bool(np.any(has_target)) and bool(np.all(np.where(has_target, now <= tgt, True)))
        base = Guidance(m, stamp, (X, Y, Z), rot, trans, d2, d2_scale, outliers, now, source, words, False,
                        None, ENOUGH, enough, predicted=new)
        if enough:
            return base
        best, j, part = named_quantity(score, now, new, targets)
        if free is not None:
            return self._go_to_pose(base, free, best, j, part)
        hint = _sentence(motions[best].sentence(), j, part, float(now[j, part]), float(new[best, j, part]))
        if poses is not None:
            hint = f"every candidate pose has a sample; {hint}"
        return _replace(base, motion=motions[best], hint=hint)


def named_quantity(score: np.ndarray, now: np.ndarray, new: np.ndarray,
                   targets: tuple[float, float]) -> tuple[int, int, int]:
    """(the best candidate, row j, column part) of ranked candidates (`core.guidance.
    rank_candidates`): with a target, the quantity furthest above its target now, else the
    one the best candidate lowers the most, relatively; a NaN sigma (not estimated) is
    never named."""
    best = int(np.argmin(score))
    tgt = np.array(targets)[None, :]
    has_target = tgt > 0
    if np.any(has_target):
        rel = np.where(has_target, now / np.where(has_target, tgt, 1.0), -np.inf)
    else:
        rel = 1.0 - new[best] / np.where(np.isfinite(now) & (now > 0), now, np.inf)
    j, part = np.unravel_index(int(np.argmax(np.where(np.isnan(rel), -np.inf, rel))), rel.shape)
    return best, int(j), int(part)


def _replace(g: Guidance, **changes: Any) -> Guidance:
    return dataclasses.replace(g, **changes)


def _with_time(g: Guidance, seconds: float) -> Guidance:
    return _replace(g, seconds=seconds)


def sample_lines(stamps: np.ndarray, guidance: Guidance | None, page: slice = slice(None)) -> list[str]:
    """``~/list_samples``: one line per sample of `page` (a slice of the sample indices),
    index, stamp, rotation / translation residual at the running estimate and its status
    (ok: within 1 sigma, high, OUTLIER); `stamps`: every sample's."""
    m = len(stamps)
    known = (guidance is not None and guidance.rot_residuals is not None and guidance.trans_residuals is not None
             and guidance.n == m)
    out = []
    for i in range(*page.indices(m)):
        st = float(stamps[i])
        if not known:
            out.append(f"{i}: t = {st:.3f} s, residual n/a (no estimate yet)")
            continue
        assert guidance is not None and guidance.rot_residuals is not None and guidance.trans_residuals is not None
        status = guidance.status(i)
        out.append(
            f"{i}: t = {st:.3f} s, residual {math.degrees(guidance.rot_residuals[i]):.3f} deg "
            f"{guidance.trans_residuals[i] * 1000:.2f} mm, {'OUTLIER' if status == 'outlier' else status}"
        )
    return out


def table_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The offline summary's per-capture table of `Guidance.row` rows: sample, stamp, the
    newest sample's residual and outlier flag, the predicted 1-sigma of X, Y, Z, the hint."""
    head = (f"{'sample':>6} {'t [s]':>10} {'res deg':>8} {'res mm':>8} {'outlier':>7} "
            + " ".join(f"{k + ' deg':>7} {k + ' mm':>7}" for k in core_guidance.UNKNOWN_NAMES) + "  next")
    out = [head]
    for r in rows:
        sig = r["sigma"]
        cells = []
        for j in range(3):
            cells.append(f"{_deg(sig[j, 0]) if sig is not None else 'n/a':>7}")
            cells.append(f"{_mm(sig[j, 1]) if sig is not None else 'n/a':>7}")
        rot = f"{math.degrees(r['rot']):.3f}" if r["rot"] is not None else "n/a"
        trans = f"{r['trans'] * 1000:.2f}" if r["trans"] is not None else "n/a"
        flag = "n/a" if r["outlier"] is None else ("YES" if r["outlier"] else "no")
        stamp = f"{r['stamp']:.3f}" if r["stamp"] is not None else "n/a"
        out.append(f"{r['index']:>6} {stamp:>10} {rot:>8} {trans:>8} {flag:>7} " + " ".join(cells) + f"  {r['hint']}")
    return out
