"""A calibration of captured samples with the settings' solver options.

Owns: the "not enough samples" message and its advice per capture mode, the conventions
check run before the solve (its sentence is returned with the result, and added to the
message of a solve that failed), and the call of `core.time_offset.calibrate_with_offset`
with the settings' solver, RANSAC and time-offset options; with `tracker_type: point`, the
call of `core.points.calibrate_points` instead; the tails of the calibration's own
whitened residuals (`tails_of`), which its result file keeps for the drift watch.
"""

from __future__ import annotations

import copy
import logging
from typing import NamedTuple

import numpy as np

from axbycz_calib.core.drift import calibration_tails
from axbycz_calib.core.errors import CalibrationError, DegenerateDataError, NotEnoughSamplesError
from axbycz_calib.core.models import POINT, POSE
from axbycz_calib.core.points import PointCalibrationResult, calibrate_points
from axbycz_calib.core.solver import CalibrationResult, require_converged
from axbycz_calib.core.time_offset import calibrate_with_offset
from axbycz_calib.data import conventions
from axbycz_calib.data.params import Settings, ransac_kwargs, solver_kwargs
from axbycz_calib.data.store import Samples

__all__ = ["Outcome", "Tails", "tails_of", "solve", "solve_points"]

_log = logging.getLogger(__name__)


class Outcome(NamedTuple):
    """What `solve` returns: the solver's result, the conventions check's sentence when
    A, B or C look inverted (else None), and the tails of its own samples' whitened
    residuals (`tails_of`)."""

    result: CalibrationResult | PointCalibrationResult
    convention_warning: str | None
    tails: Tails | None = None


class Tails(NamedTuple):
    """Student's t of a calibration's whitened residuals (`core.drift.fit_tails`): its
    degrees of freedom (inf: Gaussian) and its scale of the noise model's covariance."""

    dof: float
    scale: float


def tails_of(smp: Samples, result: CalibrationResult | PointCalibrationResult) -> Tails | None:
    """The tails of `result`'s inliers' whitened residuals under the noise model its
    covariance is of (None without one): what the drift watch allows for."""
    if result.noise is None or result.covariance is None:
        return None
    inl = np.asarray(result.inliers, dtype=bool)
    model = POINT if isinstance(result, PointCalibrationResult) else POSE
    return Tails(*calibration_tails(smp.A[inl], smp.B[inl], smp.C[inl], (result.X, result.Y, result.Z),
                                    result.noise, model))


def solve(smp: Samples, s: Settings, lost: str | None = None) -> Outcome:
    """Calibrate `smp` with the settings `s`.

    Raises NotEnoughSamplesError below `min_samples` (saying `lost` instead of the advice on
    the motion when given: why the triplets were lost, `Synchronizer.gap_note`),
    DegenerateDataError for a solve that did not converge (`solver.require_converged`: not
    a result), and whatever `calibrate_with_offset` raises (DegenerateDataError,
    ConvergenceError, ...); when the conventions check found a
    stream that looks inverted, what is raised instead is a copy of that error (same type
    and attributes) whose message ends with the check's sentence, chained to the original.
    """
    m = len(smp)
    if m < s.min_samples:
        hint = ""
        if s.capture_mode == "auto":
            hint = (
                f": move the robots to a new configuration (at least {s.min_rotation_deg:g} deg or "
                f"{s.min_translation_mm:g} mm away) and hold both still for {s.settle_time:g} s per sample"
            )
        elif s.capture_mode == "manual":
            hint = ": call ~/capture with the robots still at each new configuration"
        hint = f": {lost}" if lost else hint
        raise NotEnoughSamplesError(f"{m} samples captured, at least {s.min_samples} needed (min_samples){hint}")
    if s.tracker_type == "point":
        res = solve_points(smp, s)
        return Outcome(res, None, tails_of(smp, res))
    kwargs = solver_kwargs(s)
    warning = None
    if s.check_conventions:
        try:
            warning = conventions.check(smp.A, smp.B, smp.C, seed=kwargs["seed"])
        except CalibrationError as exc:  # never let the hint break the solve
            _log.warning(f"conventions check skipped: {exc}")
        if warning:
            _log.warning(warning)
    ransac_options = ransac_kwargs(s) if kwargs["robust"] else None
    try:
        result = calibrate_with_offset(
            smp.A, smp.B, smp.C, smp.tracker, smp.offsets, time_offset=s.time_offset,
            estimate_offset=s.estimate_time_offset, max_offset=s.max_time_offset,
            **kwargs, ransac_options=ransac_options,
        )
        require_converged(result)  # a solve that did not converge is not a result
    except CalibrationError as exc:
        if warning:
            raise _with_warning(exc, warning) from exc
        raise
    return Outcome(result, warning, tails_of(smp, result))


def solve_points(smp: Samples, s: Settings) -> PointCalibrationResult:
    """A point tracker's calibration (`tracker_type: point`): b = the tracker stream's
    positions, `core.points.calibrate_points` with the settings' noise (noise_point_b_mm the
    point's sigma), robust option and seed; not converged is not a result."""
    kw = solver_kwargs(s)
    result = calibrate_points(smp.A, smp.B[:, :3, 3], smp.C, noise=kw["noise"], robust=kw["robust"], seed=kw["seed"])
    if not result.converged:
        raise DegenerateDataError(
            f"degenerate data: the point refinement did not converge ({result.iterations} iterations): the samples "
            "do not determine X, Y, z, and an unconverged answer is not a result",
            "rotate both robots by tens of degrees about different axes, then solve again (the samples are kept)")
    return result


def _with_warning(exc: CalibrationError, warning: str) -> CalibrationError:
    """A copy of `exc` (its type and attributes) whose message also says `warning` (also
    its attribute `convention_warning`), and whose DegenerateDataError advice is `warning`
    (the input is at fault, not the motion); `exc` itself is left as the solver raised it."""
    out = copy.copy(exc)
    out.args = (f"{exc}; also, {warning}",)
    out.convention_warning = warning  # type: ignore[attr-defined]
    if isinstance(out, DegenerateDataError):
        out.advice = warning
    return out
