"""The calibration result file: its YAML schema (shared by the node, the offline replay and
the simulator's ground truth), the record it holds, reading and writing it. The forms a
person reads or pastes -- the one-line summary, the `static_transform_publisher` line, the
URDF joint -- are `result_text`; how far X, Y, Z moved between two results is `compare`.

Schema (version 1), documented for users in docs/OFFLINE.md::

    schema: axbycz_calib/result
    schema_version: 1
    source: offline | live | simulation truth
    package_version: 0.1.0
    created: 2025-01-01T12:00:00Z         # UTC, ISO 8601
    method: joint                         # solver method (null for a truth file)
    init: hybrid
    robust: ransac | null
    input_bags: [recording/]              # offline: the replayed bags
    samples: {used: 40, inliers: 38}
    residuals: {rotation_rms_deg, rotation_median_deg, rotation_max_deg,
                translation_rms_mm, translation_median_mm, translation_max_mm}
    observability: {...}                  # singular values / condition numbers
    convention_warning: null | "the tracker pose B looks inverted: ..."
    warnings: []
    time_offset:                          # only when the solve knew of one
      value_ms: 41.9                      # delta: tracker stamps late by delta (a tracker
      sigma_ms: 0.12 | null               #   pose stamped t was measured at t - delta)
      estimated: true
      observable: true
      note: ""
    transforms:
      X:                                  # hand-eye, T_sensor_hand_eye
        description: hand-eye
        parent_frame: sensor_hand
        child_frame: eye
        translation: [x, y, z]            # m
        quaternion: [x, y, z, w]
        rpy_deg: [roll, pitch, yaw]       # fixed axes X, Y, Z (ROS / URDF convention)
        sigma: {rotation_deg: 0.05, translation_mm: 0.3}   # 1-sigma of the error norm, or null
        covariance: 6x6 | null            # [rx, ry, rz, tx, ty, tz], rad and m
      Y: ...                              # robot-robot, T_sensor_base_marker_base
      Z: ...                              # tool-flange, T_marker_flange_tool
      Y_parent: ...                       # only with y_parent_frame: T_yparent_marker_base
    joint_covariance: 18x18 | null        # X, Y, Z blocks of [rx, ry, rz, tx, ty, tz] with their
                                          #   correlations (what a verification needs); a point
                                          #   tracker's: 15x15, X, Y and z = [tx, ty, tz] of Z
    noise: {rot_a_deg, trans_a_mm, ..., estimated}   # the noise model the covariance is of
                                          #   (a point tracker's also point_b_mm; tail_dof,
                                          #   tail_scale: Student's t of the calibration's own
                                          #   whitened residuals, tail_dof null = Gaussian)
    verify: {...} | drift: {alarms: [...]}  # only in a verification's file (`io.reference`)

Inside the program everything is SI (m, rad); mm and deg appear only in the file's
human-facing fields whose names say so (``*_deg``, ``*_mm``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import pose_from_pq, pq_from_pose
from axbycz_calib.data.param_table import PARAMS_BY_NAME
from axbycz_calib.data.params import Settings, noise_model
from axbycz_calib.data.yaml_file import read_yaml, write_text_atomic

__all__ = [
    "SCHEMA",
    "SCHEMA_VERSION",
    "KEYS",
    "Y_PARENT",
    "DESCRIPTIONS",
    "DEFAULT_FRAMES",
    "FRAME_PAIRS",
    "TransformRecord",
    "ResultRecord",
    "frame_names",
    "from_calibration",
    "from_transforms",
    "to_dict",
    "from_dict",
    "write_result",
    "read_result",
    "rpy_deg",
    "package_version",
]

SCHEMA = "axbycz_calib/result"
SCHEMA_VERSION = 1
KEYS = ("X", "Y", "Z")
#: Present only when y_parent_frame is set: T_yparent_markerbase = T_yparent_sensorbase * Y.
Y_PARENT = "Y_parent"
DESCRIPTIONS = {"X": "hand-eye", "Y": "robot-robot", "Z": "tool-flange",
                Y_PARENT: "robot-robot in the cell frame"}

#: The six frame names keyed by their parameter names, with the parameters' defaults
#: (data/param_table.py, config/calibration.yaml): used where no settings name them.
DEFAULT_FRAMES: dict[str, str] = {
    name: str(PARAMS_BY_NAME[name].default)
    for name in ("sensor_base_frame", "sensor_hand_frame", "eye_frame", "marker_base_frame",
                 "marker_flange_frame", "tool_frame")
}
# Which frames each unknown connects: T_parent_child (child coords -> parent coords).
_FRAME_PAIRS = {
    "X": ("sensor_hand_frame", "eye_frame"),
    "Y": ("sensor_base_frame", "marker_base_frame"),
    "Z": ("marker_flange_frame", "tool_frame"),
}
#: The same, public: the frame parameters of each unknown's parent and child.
FRAME_PAIRS = _FRAME_PAIRS
# Block index of each unknown in CalibrationResult.covariance ([rX, tX, rY, tY, rZ, tZ]).
_COV_BLOCK = {"X": 0, "Y": 6, "Z": 12}


def package_version() -> str:
    """Installed version of axbycz_calib, or "unknown" when run from a bare checkout."""
    try:
        return version("axbycz_calib")
    except Exception:  # metadata missing is not an error for a result file
        return "unknown"


@dataclass
class TransformRecord:
    """One calibrated rigid transform T_parent_child with its 1-sigma."""

    key: str
    parent: str
    child: str
    matrix: np.ndarray
    # 1-sigma as the solver gives it: RMS of the norm of the error vector (sqrt of the
    # trace of its 3x3 covariance block), rad and m.
    sigma_rotation: float | None = None
    sigma_translation: float | None = None
    covariance: np.ndarray | None = None  # (6, 6) [r, t], rad and m
    # The exact translation and quaternion a file gave (matrix -> quaternion is not
    # bit-exact, so a re-written or pasted result keeps the file's digits). Cleared
    # whenever `matrix` is assigned.
    pq: tuple[np.ndarray, np.ndarray] | None = None
    #: False for Z from a point tracker: only its translation (the marker point) is
    #: calibrated, its rotation is the identity written as such.
    rotation_calibrated: bool = True

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "matrix":
            object.__setattr__(self, "pq", None)
        object.__setattr__(self, name, value)

    @property
    def description(self) -> str:
        return DESCRIPTIONS.get(self.key, self.key)

    def pose_pq(self) -> tuple[np.ndarray, np.ndarray]:
        """Translation (3,) m and quaternion [x, y, z, w] (4,) of this transform."""
        if self.pq is not None:
            return self.pq[0].copy(), self.pq[1].copy()
        return pq_from_pose(self.matrix)

    @property
    def translation(self) -> np.ndarray:
        return self.pose_pq()[0]

    @property
    def quaternion(self) -> np.ndarray:
        return self.pose_pq()[1]


@dataclass
class ResultRecord:
    """Everything a result file holds, in SI units."""

    transforms: dict[str, TransformRecord]
    source: str = "offline"
    method: str | None = None
    init: str | None = None
    robust: str | None = None
    samples_used: int | None = None
    inliers: int | None = None
    residuals: dict[str, float] = field(default_factory=dict)  # rad and m, see _RESIDUAL_FIELDS
    observability: dict[str, Any] | None = None
    convention_warning: str | None = None
    warnings: list[str] = field(default_factory=list)
    input_bags: list[str] = field(default_factory=list)
    package_version: str = field(default_factory=package_version)
    created: str = field(
        default_factory=lambda: datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    )
    extra: dict[str, Any] = field(default_factory=dict)
    #: the tracker's time offset: {"value": s, "sigma": s | None, "estimated": bool, "observable": bool,
    #: "note": str}, the tracker's stamps late by value; None when the solve knew of none.
    time_offset: dict[str, Any] | None = None
    #: the 18x18 covariance of [phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z] (a point tracker's:
    #: 15x15 of [phi_X, rho_X, phi_Y, rho_Y, z]; None: unknown)
    covariance: np.ndarray | None = None
    #: the noise model that covariance is of: the six sigmas (rad, m) keyed as NoiseModel's
    #: fields, and "estimated" (scaled by the residuals: no noise was given)
    noise: dict[str, Any] | None = None
    #: a verification's verdict and the drift watch's alarms (file units), else None
    verify: dict[str, Any] | None = None
    drift: dict[str, Any] | None = None


#: The NoiseModel fields and their file keys and factors.
_NOISE_FIELDS = {"rot_a": ("rot_a_deg", 180.0 / math.pi), "trans_a": ("trans_a_mm", 1000.0),
                 "rot_b": ("rot_b_deg", 180.0 / math.pi), "trans_b": ("trans_b_mm", 1000.0),
                 "rot_c": ("rot_c_deg", 180.0 / math.pi), "trans_c": ("trans_c_mm", 1000.0)}


def _noise_of(result: Any, given: bool, tails: Any = None) -> dict[str, Any] | None:
    nm = getattr(result, "noise", None)
    if nm is None:
        return None
    out: dict[str, Any] = {k: float(getattr(nm, k)) for k in _NOISE_FIELDS}
    if getattr(nm, "point_b", None) is not None:  # a point tracker's point sigma
        out["point_b"] = float(nm.point_b)
    out["estimated"] = not given
    if tails is not None:  # Student's t of the calibration's whitened residuals (dof None: Gaussian)
        out["tail_dof"] = None if math.isinf(tails.dof) else float(tails.dof)
        out["tail_scale"] = float(tails.scale)
    return out


#: Sign convention of the time offset, written next to it.
TIME_OFFSET_CONVENTION = "tracker stamps late by delta: a tracker pose stamped t was measured at t - delta"


def _time_offset_of(result: Any) -> dict[str, Any] | None:
    to = getattr(result, "time_offset", None)
    if to is None:
        return None
    return {"value": float(to.value), "sigma": None if to.sigma is None else float(to.sigma),
            "estimated": bool(to.estimated), "observable": bool(to.observable), "note": str(to.note)}


# residuals dict key (SI) -> (file key, factor to the file's unit)
_RESIDUAL_FIELDS = {
    "rotation_rms": ("rotation_rms_deg", 180.0 / math.pi),
    "rotation_median": ("rotation_median_deg", 180.0 / math.pi),
    "rotation_max": ("rotation_max_deg", 180.0 / math.pi),
    "translation_rms": ("translation_rms_mm", 1000.0),
    "translation_median": ("translation_median_mm", 1000.0),
    "translation_max": ("translation_max_mm", 1000.0),
}


def frame_names(settings: Any = None) -> dict[str, str]:
    """The six frame names from a Settings object, a mapping, or None (defaults)."""
    out = dict(DEFAULT_FRAMES)
    if settings is None:
        return out
    for name in DEFAULT_FRAMES:
        if isinstance(settings, Mapping):
            value = settings.get(name)
        else:
            value = getattr(settings, name, None)
        if isinstance(value, str) and value:
            out[name] = value
    return out


def _plain(value: Any) -> Any:
    """numpy scalars/arrays and tuples -> plain Python for yaml.safe_dump."""
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "__dataclass_fields__"):
        return {k: _plain(getattr(value, k)) for k in value.__dataclass_fields__}
    return value


def _transforms(
    X: np.ndarray, Y: np.ndarray, Z: np.ndarray, frames: Mapping[str, str]
) -> dict[str, TransformRecord]:
    out = {}
    for key, T in zip(KEYS, (X, Y, Z)):
        parent, child = _FRAME_PAIRS[key]
        out[key] = TransformRecord(key, frames[parent], frames[child], np.array(T, dtype=float))
    return out


def from_transforms(
    X: np.ndarray,
    Y: np.ndarray,
    Z: np.ndarray,
    settings: Any = None,
    *,
    source: str = "simulation truth",
    **fields: Any,
) -> ResultRecord:
    """A record of given X, Y, Z without uncertainty (e.g. the simulator's ground truth)."""
    return ResultRecord(_transforms(X, Y, Z, frame_names(settings)), source=source, **fields)


def from_calibration(
    result: Any,
    settings: Any = None,
    *,
    source: str = "offline",
    input_bags: Sequence[str] = (),
    convention_warning: str | None = None,
    robust: str | None = None,
    extra: Mapping[str, Any] | None = None,
    noise_given: bool | None = None,
    tails: Any = None,
) -> ResultRecord:
    """Record of a solver CalibrationResult, with frame names from the params' Settings
    (`noise_given`: the solve was given its noise model, else it was estimated; None: as
    the settings say; `tails`: the `data.solve.Tails` of its residuals, kept with the noise)."""
    if noise_given is None:
        noise_given = isinstance(settings, Settings) and noise_model(settings) is not None
    transforms = _transforms(result.X, result.Y, result.Z, frame_names(settings))
    sigma = getattr(result, "sigma", None) or {}
    cov = getattr(result, "covariance", None)
    for key, rec in transforms.items():
        if key in sigma and sigma[key] is not None:
            rot_sigma = sigma[key][0]  # None: a rotation not calibrated (a point tracker's Z)
            rec.sigma_rotation = None if rot_sigma is None else float(rot_sigma)
            rec.sigma_translation = float(sigma[key][1])
            rec.rotation_calibrated = rot_sigma is not None
        if cov is not None:
            cov = np.asarray(cov, dtype=float)
            if cov.shape == (18, 18) or (cov.shape == (15, 15) and key != "Z"):  # 15: a point tracker's
                i = _COV_BLOCK[key]
                rec.covariance = cov[i : i + 6, i : i + 6].copy()
    rot = np.asarray(result.rotation_residuals, dtype=float)
    trans = np.asarray(result.translation_residuals, dtype=float)
    inl = np.asarray(getattr(result, "inliers", np.ones(rot.shape, bool)), dtype=bool)
    residuals = {
        "rotation_rms": float(result.rms_rotation),
        "rotation_median": float(result.median_rotation),
        "translation_rms": float(result.rms_translation),
        "translation_median": float(result.median_translation),
    }
    if inl.any():
        residuals["rotation_max"] = float(rot[inl].max())
        residuals["translation_max"] = float(trans[inl].max())
    point = getattr(result, "method", None) == "point"  # a point tracker: no rotation residual
    if point:
        residuals = {k: v for k, v in residuals.items() if not k.startswith("rotation")}
    obs = getattr(result, "observability", None)
    return ResultRecord(
        transforms=transforms,
        source=source,
        method=getattr(result, "method", None),
        init=getattr(result, "init", None),
        robust=robust,
        samples_used=int(rot.shape[0]),
        inliers=int(inl.sum()),
        residuals=residuals,
        observability=_observability(obs),
        convention_warning=convention_warning,
        warnings=[str(w) for w in (getattr(result, "warnings", None) or [])],
        input_bags=[str(b) for b in input_bags],
        extra={**({"tracker_type": "point"} if point else {}), **dict(extra or {})},
        time_offset=_time_offset_of(result),
        covariance=None if cov is None or np.shape(cov) != ((15, 15) if point else (18, 18))
        else np.array(cov, dtype=float),
        noise=_noise_of(result, noise_given, tails),
    )


def _observability(obs: Any) -> dict[str, Any] | None:
    if obs is None:
        return None
    plain: dict[str, Any] = _plain(obs.as_dict() if hasattr(obs, "as_dict") else obs)
    return plain


def rpy_deg(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw in deg about fixed X, Y, Z (R = Rz(yaw) Ry(pitch) Rx(roll)), as URDF."""
    M = np.asarray(R, dtype=float)[:3, :3]
    c = math.hypot(M[0, 0], M[1, 0])
    pitch = math.atan2(-M[2, 0], c)
    if c < 1e-9:  # gimbal lock (pitch +-90 deg): yaw 0, all of the turn in roll (as scipy)
        return np.degrees([math.atan2(-M[1, 2], M[1, 1]), pitch, 0.0])
    return np.degrees([math.atan2(M[2, 1], M[2, 2]), pitch, math.atan2(M[1, 0], M[0, 0])])


def _transform_dict(rec: TransformRecord) -> dict[str, Any]:
    p, q = rec.pose_pq()
    sigma: dict[str, float | None] | None = None
    if rec.sigma_rotation is not None and rec.sigma_translation is not None:
        sigma = {
            "rotation_deg": math.degrees(rec.sigma_rotation),
            "translation_mm": rec.sigma_translation * 1000.0,
        }
    extra: dict[str, Any] = {}
    if not rec.rotation_calibrated:
        extra["rotation_calibrated"] = False
        extra["note"] = ("a point tracker measures the marker's position only: the translation is the calibrated "
                         "marker point, the rotation is not calibrated (identity)")
        if rec.sigma_translation is not None:
            sigma = {"rotation_deg": None, "translation_mm": rec.sigma_translation * 1000.0}
    return {
        "description": rec.description,
        "parent_frame": rec.parent,
        "child_frame": rec.child,
        "translation": _plain(p),
        "quaternion": _plain(q),
        "rpy_deg": _plain(rpy_deg(rec.matrix)),
        "sigma": sigma,
        "covariance": _plain(rec.covariance) if rec.covariance is not None else None,
        **extra,
    }


def to_dict(record: ResultRecord) -> dict[str, Any]:
    """The YAML document of a record (plain Python types, file units)."""
    residuals = {
        fkey: record.residuals[key] * factor
        for key, (fkey, factor) in _RESIDUAL_FIELDS.items()
        if key in record.residuals
    }
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "source": record.source,
        "package_version": record.package_version,
        "created": record.created,
        "method": record.method,
        "init": record.init,
        "robust": record.robust,
        "input_bags": list(record.input_bags),
        "samples": {"used": record.samples_used, "inliers": record.inliers},
        "residuals": _plain(residuals),
        "observability": record.observability,
        "convention_warning": record.convention_warning,
        "warnings": list(record.warnings),
        "transforms": {k: _transform_dict(record.transforms[k]) for k in (*KEYS, Y_PARENT)
                       if k in record.transforms},
    }
    if record.time_offset is not None:
        to = record.time_offset
        doc["time_offset"] = {
            "value_ms": float(to["value"]) * 1e3,
            "sigma_ms": None if to.get("sigma") is None else float(to["sigma"]) * 1e3,
            "estimated": bool(to.get("estimated", False)),
            "observable": bool(to.get("observable", False)),
            "note": str(to.get("note", "")),
            "convention": TIME_OFFSET_CONVENTION,
        }
    if record.covariance is not None:
        doc["joint_covariance"] = _plain(record.covariance)
    if record.noise is not None:
        doc["noise"] = {fkey: float(record.noise[k]) * f for k, (fkey, f) in _NOISE_FIELDS.items()}
        if record.noise.get("point_b") is not None:
            doc["noise"]["point_b_mm"] = float(record.noise["point_b"]) * 1e3
        doc["noise"]["estimated"] = bool(record.noise.get("estimated", False))
        if "tail_scale" in record.noise:
            doc["noise"]["tail_dof"] = record.noise["tail_dof"]
            doc["noise"]["tail_scale"] = float(record.noise["tail_scale"])
    for key in ("verify", "drift"):
        if getattr(record, key) is not None:
            doc[key] = _plain(getattr(record, key))
    if record.extra:
        doc["extra"] = _plain(record.extra)
    return doc


def _noise_from(value: Any, where: str) -> dict[str, Any] | None:
    if value is None:
        return None
    try:
        out: dict[str, Any] = {k: float(value[fkey]) / f for k, (fkey, f) in _NOISE_FIELDS.items()}
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: noise needs {', '.join(k for k, _ in _NOISE_FIELDS.values())}") from None
    if value.get("point_b_mm") is not None:
        try:
            out["point_b"] = float(value["point_b_mm"]) / 1e3
        except (TypeError, ValueError):
            raise InputError(f"{where}: noise.point_b_mm must be a number") from None
    if not all(math.isfinite(v) and v >= 0 for v in out.values()):
        raise InputError(f"{where}: noise sigmas must be finite and >= 0")
    out["estimated"] = bool(value.get("estimated", False))
    if value.get("tail_scale") is not None:
        try:
            dof = value.get("tail_dof")
            out["tail_dof"] = None if dof is None else float(dof)
            out["tail_scale"] = float(value["tail_scale"])
        except (TypeError, ValueError):
            raise InputError(f"{where}: noise.tail_dof must be a number or null, noise.tail_scale a number") from None
        if not (out["tail_scale"] > 0 and math.isfinite(out["tail_scale"])) or (
                out["tail_dof"] is not None and not out["tail_dof"] > 0):
            raise InputError(f"{where}: noise.tail_dof must be > 0 (null: Gaussian), noise.tail_scale finite and > 0")
    return out


def _joint_covariance_from(value: Any, where: str) -> np.ndarray | None:
    if value is None:
        return None
    try:
        c = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{where}: joint_covariance must be an 18x18 matrix of numbers") from None
    if c.shape not in ((18, 18), (15, 15)) or not np.all(np.isfinite(c)):
        raise InputError(f"{where}: joint_covariance must be a finite 18x18 (a point tracker's: 15x15) matrix, "
                         f"got shape {c.shape}")
    return c


def _time_offset_from(value: Any, where: str) -> dict[str, Any] | None:
    if value is None:
        return None
    try:
        ms = float(value["value_ms"])
        sig = value.get("sigma_ms")
        sig = None if sig is None else float(sig) * 1e-3
    except (KeyError, TypeError, ValueError, AttributeError):
        raise InputError(f"{where}: time_offset needs value_ms (and sigma_ms: a number or null)") from None
    if not math.isfinite(ms) or (sig is not None and not (math.isfinite(sig) and sig >= 0)):
        raise InputError(f"{where}: time_offset.value_ms / sigma_ms must be finite (sigma >= 0)")
    return {"value": ms * 1e-3, "sigma": sig, "estimated": bool(value.get("estimated", False)),
            "observable": bool(value.get("observable", False)), "note": str(value.get("note", ""))}


def _vector(where: str, value: Any, n: int) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected {n} numbers, got {value!r}") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise InputError(f"{where}: expected {n} finite numbers, got {value!r}")
    return v


def from_dict(doc: Any, where: str = "result") -> ResultRecord:
    """Parse a result document; InputError naming the field when it is malformed."""
    if not isinstance(doc, Mapping):
        raise InputError(f"{where}: not a result file (expected a YAML mapping)")
    if doc.get("schema") != SCHEMA:
        raise InputError(f"{where}: not a result file (schema is {doc.get('schema')!r}, expected {SCHEMA!r})")
    version = doc.get("schema_version")
    if not isinstance(version, int) or version > SCHEMA_VERSION:
        raise InputError(f"{where}: unsupported schema_version {version!r} (this version reads <= {SCHEMA_VERSION})")
    tdoc = doc.get("transforms")
    if not isinstance(tdoc, Mapping):
        raise InputError(f"{where}: missing 'transforms'")
    transforms = {}
    for key in (*KEYS, Y_PARENT):
        t = tdoc.get(key)
        if key == Y_PARENT and t is None:
            continue
        if not isinstance(t, Mapping):
            raise InputError(f"{where}: missing transforms.{key}")
        p = _vector(f"{where}: transforms.{key}.translation", t.get("translation"), 3)
        q = _vector(f"{where}: transforms.{key}.quaternion", t.get("quaternion"), 4)
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > 1e-3:
            raise InputError(f"{where}: transforms.{key}.quaternion has norm {norm:.6f}, expected 1")
        q = q / norm if abs(norm - 1.0) > 1e-12 else q  # keep the file's digits when already unit
        rec = TransformRecord(key, str(t.get("parent_frame", "")), str(t.get("child_frame", "")), pose_from_pq(p, q))
        rec.pq = (p, q)
        sigma = t.get("sigma")
        rec.rotation_calibrated = t.get("rotation_calibrated", True) is not False
        if isinstance(sigma, Mapping):
            try:
                rot_deg = sigma["rotation_deg"]
                if rot_deg is not None or rec.rotation_calibrated:
                    rec.sigma_rotation = math.radians(float(rot_deg))
                rec.sigma_translation = float(sigma["translation_mm"]) / 1000.0
            except (KeyError, TypeError, ValueError):
                raise InputError(f"{where}: transforms.{key}.sigma needs rotation_deg and translation_mm") from None
        cov = t.get("covariance")
        if cov is not None:
            c = np.asarray(cov, dtype=float)
            if c.shape != (6, 6):
                raise InputError(f"{where}: transforms.{key}.covariance must be 6x6")
            rec.covariance = c
        transforms[key] = rec
    residuals = {}
    for key, (fkey, factor) in _RESIDUAL_FIELDS.items():
        value = (doc.get("residuals") or {}).get(fkey)
        if value is not None:
            residuals[key] = float(value) / factor
    samples = doc.get("samples") or {}
    return ResultRecord(
        transforms=transforms,
        source=str(doc.get("source", "")),
        method=doc.get("method"),
        init=doc.get("init"),
        robust=doc.get("robust"),
        samples_used=samples.get("used"),
        inliers=samples.get("inliers"),
        residuals=residuals,
        observability=doc.get("observability"),
        convention_warning=doc.get("convention_warning"),
        warnings=list(doc.get("warnings") or []),
        input_bags=list(doc.get("input_bags") or []),
        package_version=str(doc.get("package_version", "unknown")),
        created=str(doc.get("created", "")),
        extra=dict(doc.get("extra") or {}),
        time_offset=_time_offset_from(doc.get("time_offset"), where),
        covariance=_joint_covariance_from(doc.get("joint_covariance"), where),
        noise=_noise_from(doc.get("noise"), where),
        verify=doc.get("verify") if isinstance(doc.get("verify"), Mapping) else None,
        drift=doc.get("drift") if isinstance(doc.get("drift"), Mapping) else None,
    )


class _Dumper(yaml.SafeDumper):
    """Block mappings, but lists of numbers on one line ([x, y, z]) as a person writes them."""


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flat = all(isinstance(v, (int, float)) or v is None for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat and bool(data))


_Dumper.add_representer(list, _represent_list)


def write_result(path: str | os.PathLike[str], record: ResultRecord) -> Path:
    """Write the YAML atomically (temp file + rename) so a reader never sees half a file."""
    path = Path(path)
    text = "# axbycz_calib calibration result; schema: docs/OFFLINE.md\n" + yaml.dump(
        to_dict(record), Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=100
    )
    return write_text_atomic(path, text)


def read_result(path: str | os.PathLike[str]) -> ResultRecord:
    """Read a result file; InputError (one line, naming the file) when unreadable."""
    doc = read_yaml(path, "result file", InputError)
    return from_dict(doc, str(path))
