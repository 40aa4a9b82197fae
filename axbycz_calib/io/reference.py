"""A stored calibration as the reference of a verification, a drift watch and a repair.

Owns: `Reference` (X, Y, Z, their covariance, the noise model it is of, the
measurement model -- `core.models.POSE`, or `POINT` for a point tracker's result, whose Z
is [I, z] -- and the drift watch's settings of its residuals' tails, from a result file
or a calibration name: `load_reference`), the checks that make a result usable as one --
each a one-line `InputError`: missing or unreadable, of the other tracker type, frames of
another cell, no covariance, no noise model --, the result file's ``verify:`` and
``drift: alarms:`` sections, and the record of a repaired calibration.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from typing import Any, NamedTuple

import numpy as np

from axbycz_calib.core.drift import Alarm, DriftConfig
from axbycz_calib.core.errors import InputError
from axbycz_calib.core.models import POINT, POSE, Model, model_of
from axbycz_calib.core.residuals import NoiseModel
from axbycz_calib.core.types import FloatArray, Poses
from axbycz_calib.core.verify import Repair, Verification
from axbycz_calib.data.params import Settings, noise_model
from axbycz_calib.io import named
from axbycz_calib.io.result import FRAME_PAIRS, KEYS, Y_PARENT, ResultRecord, frame_names, read_result

__all__ = ["Reference", "load_reference", "reference_of", "verify_section", "drift_section", "repaired_record"]


class Reference(NamedTuple):
    """A calibration to score new samples against: its record, where it came from, the
    poses (X, Y, Z), the covariance (the model's n x n), the noise model and the
    measurement model."""

    record: ResultRecord
    where: str
    poses: Poses
    covariance: FloatArray
    noise: NoiseModel
    model: Model = POSE
    #: the drift watch's settings: the tails the result keeps (Gaussian without them)
    drift: DriftConfig = DriftConfig()


def load_reference(result: str, settings: Settings, env: Mapping[str, str] | None = None) -> Reference:
    """The reference a ``RESULT`` argument (a result file, or a calibration name) names."""
    path = named.resolve(result, env)
    if not path.exists():
        if path == named.named_path(result, env):
            raise InputError(f"{result}: no such stored calibration ({path})")
        raise InputError(f"{result}: no such result file")
    return reference_of(read_result(path), settings, str(path))


def _covariance(record: ResultRecord, where: str, model: Model) -> FloatArray:
    if record.covariance is not None:
        P = np.array(record.covariance, dtype=float)
        if P.shape != (model.dim, model.dim):
            raise InputError(f"{where}: joint_covariance is {P.shape[0]}x{P.shape[1]}, a {model.name} tracker's "
                             f"calibration has {model.dim}x{model.dim}")
        return P
    if model is POINT:
        raise InputError(f"{where}: the result has no joint_covariance (written by an older version): a point "
                         "tracker's calibration can be verified only against its 15x15 covariance; calibrate again")
    blocks = [record.transforms[k].covariance for k in KEYS]
    if any(b is None for b in blocks):
        raise InputError(f"{where}: the result has no covariance (method paper, or a truth file): a calibration "
                         "can be verified only against its uncertainty; calibrate with method joint")
    P = np.zeros((18, 18))
    for j, b in enumerate(blocks):
        P[6 * j : 6 * j + 6, 6 * j : 6 * j + 6] = np.asarray(b, dtype=float)
    return P  # an older file: the blocks without their correlations


def reference_of(record: ResultRecord, settings: Settings, where: str) -> Reference:
    """`record` as a reference under `settings` (their frames, tracker type and noise
    parameters)."""
    kind = "point" if record.method == "point" or record.extra.get("tracker_type") == "point" else "pose"
    if kind != settings.tracker_type:
        raise InputError(f"{where}: a {kind} tracker's calibration (tracker_type {kind}), but tracker_type is "
                         f"{settings.tracker_type} here: verify it on samples of the same tracker")
    model = model_of(kind)
    frames = frame_names(settings)
    for key in KEYS:
        pa, ch = (frames[n] for n in FRAME_PAIRS[key])
        t = record.transforms[key]
        if (t.parent, t.child) != (pa, ch):
            raise InputError(
                f"{where}: a calibration of other frames: {key} is {t.parent} -> {t.child} there, {pa} -> {ch} "
                f"here ({FRAME_PAIRS[key][0]}, {FRAME_PAIRS[key][1]}): not this cell's calibration")
    P = _covariance(record, where, model)
    nm = noise_model(settings)
    if nm is None:
        if record.noise is None:
            raise InputError(f"{where}: the result has no noise model (written by an older version): set the "
                             "noise_* parameters to verify against it")
        sigmas = {k: float(record.noise[k]) for k in ("rot_a", "trans_a", "rot_b", "trans_b", "rot_c", "trans_c")}
        nm = NoiseModel(**sigmas, point_b=record.noise.get("point_b"))
    poses = (record.transforms["X"].matrix, record.transforms["Y"].matrix, record.transforms["Z"].matrix)
    return Reference(record, where, poses, P, nm, model, _drift_config(record, nm))


def _drift_config(record: ResultRecord, nm: NoiseModel) -> DriftConfig:
    """The watch under the tails the result keeps (`noise: tail_dof, tail_scale`), when it
    is watched under the noise model they are of; else Gaussian."""
    rn = record.noise
    if rn is None or "tail_scale" not in rn or any(not math.isclose(float(rn[k]), getattr(nm, k), rel_tol=1e-9)
                                                    for k in ("rot_a", "trans_a", "rot_b", "trans_b", "rot_c",
                                                              "trans_c")):
        return DriftConfig()
    dof = rn["tail_dof"]
    return DriftConfig(tail_dof=math.inf if dof is None else float(dof), tail_scale=float(rn["tail_scale"]))


def verify_section(v: Verification) -> dict[str, Any]:
    """The ``verify:`` section (file units)."""
    return {
        "consistent": bool(v.consistent),
        "moved": v.moved,
        "rotation_deg": None if v.rotation is None else math.degrees(v.rotation),
        "translation_mm": None if v.translation is None else v.translation * 1e3,
        "rotation_sigma_deg": None if v.rotation_sigma is None else math.degrees(v.rotation_sigma),
        "translation_sigma_mm": None if v.translation_sigma is None else v.translation_sigma * 1e3,
        "p_value": float(v.p_value),
        "samples": int(v.samples),
    }


def drift_section(alarms: Sequence[Alarm], stamps: FloatArray, first: int = 0) -> dict[str, Any]:
    """The ``drift: alarms:`` section: per alarm the sample index (`first` + the watch's),
    its stamp, the transform and the step's size."""
    return {"alarms": [{
        "sample": first + a.sample, "stamp": float(stamps[a.sample]), "transform": a.transform,
        "rotation_deg": None if a.rotation is None else math.degrees(a.rotation), "translation_mm": a.translation * 1e3,
        "change_sample": first + a.change,
    } for a in alarms]}


def repaired_record(ref: Reference, rep: Repair, residuals: tuple[FloatArray | None, FloatArray], source: str,
                    extra: Mapping[str, Any] | None = None) -> ResultRecord:
    """The reference's record with transform `rep.key` refitted: its pose, sigma and
    covariance (the joint covariance replaced), the residuals of the samples it used
    (rotation None: a point tracker's, positions only)."""
    rec = copy.deepcopy(ref.record)
    blk = ref.model.block(rep.key)
    j = KEYS.index(blk.key)
    t = rec.transforms[blk.key]
    t.matrix = np.array(rep.poses[j], dtype=float)
    cov = rep.covariance[blk.span, blk.span]
    r, tr = blk.rotation, blk.translation
    if r is not None:
        t.covariance = cov.copy()
        t.sigma_rotation = float(np.sqrt(np.trace(cov[r, r])))
    t.sigma_translation = float(np.sqrt(np.trace(cov[tr, tr])))
    rec.covariance = rep.covariance.copy()
    if blk.key == "Y":
        rec.transforms.pop(Y_PARENT, None)  # it was of the old Y
    rot, trans = residuals
    rec.residuals = {} if rot is None else {
        "rotation_rms": float(np.sqrt(np.mean(rot**2))), "rotation_median": float(np.median(rot)),
        "rotation_max": float(rot.max())}
    rec.residuals.update({"translation_rms": float(np.sqrt(np.mean(trans**2))),
                          "translation_median": float(np.median(trans)), "translation_max": float(trans.max())})
    rec.source = source
    rec.samples_used = rec.inliers = rep.samples
    rec.created = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    rec.warnings = []
    rec.extra = {"repair": {"of": ref.where, "transform": rep.key, "samples": rep.samples}, **dict(extra or {})}
    return rec
