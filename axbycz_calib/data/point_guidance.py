"""Guidance after every capture for a tracker that measures a point (`tracker_type: point`).

Owns `PointGuide`, the point tracker's twin of `guidance.Guide` (same `Guidance` out, so the
log lines, /diagnostics, ``~/suggest``, ``~/list_samples`` and the offline table show it
unchanged): the robots' rotation state (X's translation needs the sensor robot to rotate
about two or more axes, z the marker robot: `core.points_observability`), the running
estimate (`core.points.calibrate_points`, from the previous estimate, else the closed form
from its 17 samples on), each sample's residual and chi-square(3) outlier flag, the
predicted 1-sigma of the 15 unknowns (rows X, Y, Z of ``sigma``: Z's rotation is not
calibrated, NaN) and the hint: the turn a robot still needs, then, while the marker points
spread over less than `core.points.WEAK_SPREAD`, to move the marker robot's flange over a
larger volume (Y's rotation is weakly determined from positions), else the motion for the
unknown furthest above its target. With candidate poses (``candidate_poses_file``) the hint
names one of them, as the pose guidance does: before an estimate the one whose rotations
differ most from the samples', then the one whose sample most lowers the largest predicted
sigma of the 15 unknowns relative to its target (`core.points_guidance`), the weak spread
said beside it; once every one has a sample, the motions above take over.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from axbycz_calib.core import guidance as core_guidance
from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.core.points import WEAK_SPREAD, calibrate_points, chi2_3_quantile, point_normal_equations
from axbycz_calib.core.points_closed_form import CLOSED_FORM_SAMPLES
from axbycz_calib.core.points_guidance import point_pose_jacobians, point_sigmas_with
from axbycz_calib.core.points_observability import marker_spread
from axbycz_calib.core.residuals import DEFAULT_NOISE
from axbycz_calib.data.candidate_poses import CandidatePoses
from axbycz_calib.data.guidance import ENOUGH, Guidance, Guide, named_quantity, state_words
from axbycz_calib.data.params import Settings, noise_model
from axbycz_calib.data.store import Samples

__all__ = ["PointGuide"]

_Q_OUT = chi2_3_quantile(0.999)
_MEDIAN = chi2_3_quantile(0.5)


class PointGuide(Guide):
    """`update` after each capture, the previous estimate as the next start; `poses`: the
    cell's candidate poses, recommended instead of the motions."""

    def __init__(self, poses: CandidatePoses | None = None) -> None:
        super().__init__(poses)
        self._start: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        super().reset()
        self._start = None

    def _assess(self, samples: Samples, s: Settings) -> Guidance:
        m = len(samples)
        A, C = samples.A, samples.C
        b = samples.B[:, :3, 3]
        stamp = float(samples.stamps[-1]) if m else None
        given = noise_model(s)
        states = {r: core_guidance.rotation_state(T[:, :3, :3]) for r, T in (("A", A), ("C", C))}
        words = state_words(states)
        degenerate = any(st.degenerate for st in states.values())
        empty = Guidance(m, stamp, None, None, None, None, 1.0, None, None, "given" if given else "default",
                         words, degenerate, None, "", False)
        if m == 0:
            return _with(empty, hint="capture a first sample", observability="observability: no samples yet")
        free = self._free_poses(A, C)
        if degenerate:
            robot = next(r for r, st in states.items() if st.degenerate)
            unknown = "the hand-eye X's translation" if robot == "A" else "the marker point z"
            why = f"{unknown} needs rotations about two or more axes: a point tracker sees no orientation"
            if free is not None:
                return self._farthest(empty, A, C, free, why)
            motion = core_guidance.rotation_motion((A if robot == "A" else C)[:, :3, :3], robot)
            return _with(empty, motion=motion, hint=f"{motion.sentence()} ({why})")
        result = None
        if self._start is not None or m >= CLOSED_FORM_SAMPLES:
            for init in ([self._start] if self._start is not None else []) + [None]:
                if init is None and m < CLOSED_FORM_SAMPLES:
                    continue
                try:
                    result = calibrate_points(A, b, C, noise=given, init=init)
                    break
                except CalibrationError:
                    continue
        if result is None or result.covariance is None:
            self._start = None
            motion = core_guidance.rotation_motion((C if m % 2 else A)[:, :3, :3], "C" if m % 2 else "A")
            why = (f"a first estimate from a point tracker needs {CLOSED_FORM_SAMPLES} samples"
                   if m < CLOSED_FORM_SAMPLES else "no estimate from these samples yet")
            if free is not None:
                return self._farthest(empty, A, C, free, why)
            return _with(empty, motion=motion, hint=f"{motion.sentence()} ({why})")
        self._start = (result.X, result.Y, result.z)
        cov = result.covariance
        sig = np.sqrt([np.trace(cov[i : i + 3, i : i + 3]) for i in range(0, 15, 3)])
        sigma = np.array([[sig[0], sig[1]], [sig[2], sig[3]], [math.nan, sig[4]]])
        d2 = result.d2
        d2_scale = max(float(np.mean(d2)) / 3.0, 1.0) if given is not None else max(float(np.median(d2)) / _MEDIAN,
                                                                                    1e-300)
        source = "given" if given is not None else "a posteriori"
        base = Guidance(m, stamp, (result.X, result.Y, result.Z), np.zeros(m), result.residuals, d2, d2_scale,
                        d2 > d2_scale * _Q_OUT, sigma, source, words, False, None, ENOUGH, False)
        targets = np.array([math.radians(s.target_sigma_deg), s.target_sigma_mm * 1e-3])
        above = np.where(targets > 0, np.nan_to_num(sigma, nan=0.0) / np.where(targets > 0, targets, 1.0), 0.0)
        if (targets > 0).any() and above.max() <= 1.0:
            return _with(base, enough=True)
        spread = marker_spread(C, result.z)
        weak = (f"the marker points spread over only {spread * 1e3:.0f} mm RMS, so Y's rotation is weakly "
                f"determined from positions" if spread < WEAK_SPREAD else "")
        if free is not None and self._poses is not None:
            # rank the free candidate poses by the sigmas with their sample: H at the noise
            # model (given, else the default scaled by the a-posteriori variance factor)
            model = given if given is not None else DEFAULT_NOISE
            scale = 1.0 if given is not None else float(np.sum(d2)) / (3 * m - 15)
            H = point_normal_equations(A, b, C, result.X, result.Y, result.z, model).H
            J = point_pose_jacobians(self._poses.A[free], self._poses.C[free], result.X, result.Y, result.z, model)
            new = point_sigmas_with(H, J, scale)
            tgt = (float(targets[0]), float(targets[1]))
            best, j, part = named_quantity(core_guidance.score_candidates(sigma, new, tgt), sigma, new, tgt)
            g = self._go_to_pose(_with(base, predicted=new), free, best, j, part)
            return _with(g, hint=f"{g.hint} ({weak})") if weak else g
        if weak:
            motion = core_guidance.Motion("C", "move", int(np.argmin(np.ptp(C[:, :3, 3], axis=0))), 0.3)
            return _with(base, motion=motion, hint=(
                f"move the marker robot's flange over a larger volume (+-0.3 m, e.g. {motion.sentence()}): {weak} "
                f"(predicted 1-sigma {math.degrees(sig[2]):.3g} deg, t_Y {sig[3] * 1e3:.3g} mm)"))
        rel = above if (targets > 0).any() else np.nan_to_num(sigma, nan=0.0) / np.array([1e-3, 1e-3])
        j = int(np.unravel_index(int(np.argmax(rel)), rel.shape)[0])
        robot = "A" if j == 0 else "C"
        motion = core_guidance.rotation_motion((A if robot == "A" else C)[:, :3, :3], robot)
        now = (f"{math.degrees(sigma[j, 0]):.3g} deg, " if j < 2 else "") + f"{sigma[j, 1] * 1e3:.3g} mm"
        return _with(base, motion=motion,
                     hint=f"{motion.sentence()}: {('X', 'Y', 'z')[j]} has the largest predicted sigma ({now})")


def _with(g: Guidance, **changes: Any) -> Guidance:
    return dataclasses.replace(g, **changes)
