"""The drift watch of the data path, shared by the node and the offline replay.

Owns `Watch`: the `core.drift.DriftWatch` over the samples captured after a reference
calibration (their store indices and stamps kept), the state as `/diagnostics` values
with their level and one log line whenever it changes, the verification of those samples
(`core.verify.verify`) and the repair of the moved transform from the samples after the
change (`core.verify.repair`), with the rule of ``drift_action: repair`` (the repaired
transform's predicted 1-sigma below the targets, or `AUTO_REPAIR_SAMPLES` samples after
the change when no target is set). Plain data: no ROS, no files.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from axbycz_calib.core.drift import MOVED, OK, SUSPECT, Alarm, DriftConfig, DriftStatus, DriftWatch
from axbycz_calib.core.errors import CalibrationError, NotEnoughSamplesError
from axbycz_calib.core.models import POSE, Model
from axbycz_calib.core.residuals import NoiseModel
from axbycz_calib.core.types import FloatArray, Poses
from axbycz_calib.core.verify import Repair, Verification, min_repair_samples, repair, verify

__all__ = ["Watch", "Repaired", "AUTO_REPAIR_SAMPLES", "LEVELS", "verdict_line"]

#: Samples after the change ``drift_action: repair`` waits for when no target is set.
AUTO_REPAIR_SAMPLES = 20
#: The diagnostics level of each state (diagnostic_msgs: 0 OK, 1 WARN, 2 ERROR).
LEVELS = {OK: 0, SUSPECT: 1, MOVED: 2}


def _rotation_part(rotation: float | None) -> str:
    """"0.500 deg, " of a step's rotation; "" when the transform's rotation is not estimated."""
    return "" if rotation is None else f"{math.degrees(rotation):.3f} deg, "


def verdict_line(v: Verification) -> str:
    """A verification in one line (the ``~/verify`` answer, the replay's summary)."""
    head = f"{v.samples} samples against the calibration, p = {v.p_value:.3g}"
    if v.consistent:
        return f"consistent: {head}"
    if v.moved == "several":
        return f"NOT consistent ({head}): more than one transform moved: recalibrate"
    assert v.translation is not None
    rot = "" if v.rotation is None else (f"{math.degrees(v.rotation):.3f} +- "
                                         f"{math.degrees(v.rotation_sigma or 0.0):.3f} deg, ")
    return (f"NOT consistent ({head}): {v.moved} moved by {rot}{v.translation * 1e3:.2f} +- "
            f"{(v.translation_sigma or 0.0) * 1e3:.2f} mm (1-sigma); the repair refits {v.moved} alone")


class Repaired(NamedTuple):
    """A repair: the core's answer, the residuals (rad, m; rotation None for a point
    tracker) of the samples it used at the repaired poses, and the store index of the
    first of them."""

    repair: Repair
    residuals: tuple[FloatArray | None, FloatArray]
    first: int


class Watch:
    """The watch over the samples captured from store index `first` on, against `poses`
    (X, Y, Z) with covariance `P` under `noise` and the measurement `model`."""

    def __init__(self, poses: Poses, P: FloatArray, noise: NoiseModel, first: int = 0,
                 config: DriftConfig | None = None, model: Model = POSE) -> None:
        self.poses, self.P, self.noise, self.first, self.model = poses, P, noise, first, model
        self._watch = DriftWatch(poses, P, noise, config, model)
        self._A: list[FloatArray] = []
        self._B: list[FloatArray] = []
        self._C: list[FloatArray] = []
        self._stamps: list[FloatArray] = []
        self._said: tuple[str, str | None] = (OK, None)

    def __len__(self) -> int:
        return self._watch.samples

    @property
    def status(self) -> DriftStatus:
        return self._watch.status

    @property
    def alarms(self) -> list[Alarm]:
        return self._watch.alarms

    def stamps(self) -> FloatArray:
        return np.concatenate(self._stamps) if self._stamps else np.zeros(0)

    def _samples(self, start: int = 0) -> tuple[FloatArray, FloatArray, FloatArray]:
        if not self._A:
            z = np.zeros((0, 4, 4))
            return z, z, z
        return (np.concatenate(self._A)[start:], np.concatenate(self._B)[start:], np.concatenate(self._C)[start:])

    def add(self, A: FloatArray, B: FloatArray, C: FloatArray, stamps: FloatArray) -> list[str]:
        """Watch the next samples (in capture order, one at a time live, a batch in a replay:
        the same numbers); the log lines: one per change of the state (for a batch: its
        alarms, then the state at its end)."""
        stamps = np.asarray(stamps, dtype=float)
        before = len(self._watch.alarms)
        self._watch.update(A, B, C)
        self._A.append(A)
        self._B.append(B)
        self._C.append(C)
        self._stamps.append(stamps)
        lines = [self._alarm_line(a) for a in self._watch.alarms[before:-1]] if A.shape[0] > 1 else []
        st = self._watch.status
        if (st.state, st.transform) != self._said or len(self._watch.alarms) > before:
            self._said = (st.state, st.transform)
            lines.append(self.line())
        return lines

    def _alarm_line(self, a: Alarm) -> str:
        at = self.stamps()
        return (f"drift watch: MOVED: {a.transform} moved by {_rotation_part(a.rotation)}"
                f"{a.translation * 1e3:.2f} mm at sample {self.first + a.change} (alarm at sample "
                f"{self.first + a.sample}, stamp {at[a.sample]:.3f}): ~/repair refits {a.transform} alone, "
                "or recalibrate")

    def line(self) -> str:
        """The one log line of the state now."""
        st = self._watch.status
        if st.state == OK:
            return f"drift watch: ok ({st.samples} samples since the calibration)"
        if st.state == SUSPECT:
            return (f"drift watch: suspect: {st.transform} may have moved ({_rotation_part(st.rotation)}"
                    f"{st.translation * 1e3:.2f} mm over the last {st.samples_since_change} samples; statistic "
                    f"{st.statistic:.1f})")
        return self._alarm_line(self._watch.alarms[-1])

    def values(self) -> list[tuple[str, str]]:
        """The ``drift.*`` diagnostics key/values."""
        st = self._watch.status
        return [("drift.state", st.state), ("drift.transform", st.transform or ""),
                ("drift.rotation_deg", "" if st.rotation is None else f"{math.degrees(st.rotation):.4f}"),
                ("drift.translation_mm", f"{st.translation * 1e3:.3f}"),
                ("drift.samples_since_change", str(st.samples_since_change)),
                ("drift.samples", str(st.samples)), ("drift.statistic", f"{st.statistic:.2f}"),
                ("drift.alarms", str(len(self._watch.alarms)))]

    @property
    def level(self) -> int:
        return LEVELS[self._watch.status.state]

    def verify(self) -> Verification:
        """The verification of every sample watched (NotEnoughSamplesError without any);
        after an alarm, what moved and by how much is of the samples after its change (the
        test itself, of all)."""
        A, B, C = self._samples()
        if A.shape[0] == 0:
            raise NotEnoughSamplesError("no samples captured since the calibration to verify it on")
        v = verify(A, B, C, self.poses, self.P, self.noise, model=self.model)
        alarms = self._watch.alarms
        if v.consistent or not alarms or alarms[0].change == 0:
            return v
        after = verify(A[alarms[0].change:], B[alarms[0].change:], C[alarms[0].change:], self.poses, self.P,
                       self.noise, model=self.model)
        if after.consistent:
            return v
        return replace(after, consistent=False, p_value=v.p_value, samples=v.samples, statistic=v.statistic,
                       dof=v.dof)

    def _what_to_repair(self) -> tuple[str, int]:
        """(the transform, the watch index of the first sample after its change)."""
        if self._watch.alarms:
            a = self._watch.alarms[-1]
            return a.transform, a.change
        v = self.verify()
        if v.consistent:
            raise CalibrationError(f"nothing moved (verification of {v.samples} samples: consistent, "
                                   f"p = {v.p_value:.3g}): nothing to repair")
        if v.moved not in self.model.names:
            raise CalibrationError("more than one transform moved: recalibrate (a repair refits one)")
        return v.moved, 0

    def repair(self) -> Repaired:
        """Refit the moved transform from the samples after the change (the last alarm's;
        without an alarm, the verification's, from every sample watched). CalibrationError
        when nothing or several moved, NotEnoughSamplesError with the samples missing."""
        key, start = self._what_to_repair()
        A, B, C = self._samples(start)
        need = min_repair_samples(self.model, key)
        if A.shape[0] < need:
            raise NotEnoughSamplesError(
                f"{A.shape[0]} samples since {key} moved: {need - A.shape[0]} more needed to refit it")
        rep = repair(A, B, C, self.poses, self.P, self.noise, key, self.model)
        return Repaired(rep, self.model.residual_sizes(A, B, C, rep.poses), self.first + start)

    def ready_to_repair(self, target_deg: float, target_mm: float) -> bool:
        """``drift_action: repair``: moved, and the repaired transform's predicted 1-sigma
        below the targets (AUTO_REPAIR_SAMPLES samples after the change with no target)."""
        st = self._watch.status
        if st.state != MOVED or len(self._watch.alarms) == 0:
            return False
        if target_deg <= 0 and target_mm <= 0:
            return st.samples_since_change >= AUTO_REPAIR_SAMPLES
        blk = self.model.block(st.transform or "X")
        if st.samples_since_change < min_repair_samples(self.model, blk.name):
            return False
        try:
            cov = self.repair().repair.covariance[blk.span, blk.span]
        except CalibrationError:
            return False
        r, t = blk.rotation, blk.translation
        ok_r = target_deg <= 0 or r is None or math.degrees(math.sqrt(np.trace(cov[r, r]))) <= target_deg
        ok_t = target_mm <= 0 or math.sqrt(np.trace(cov[t, t])) * 1e3 <= target_mm
        return ok_r and ok_t
