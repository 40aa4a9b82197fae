"""The node's parameters as typed settings, and the ROS params files that carry them.

`Settings` is the typed, validated, frozen view of a full set of parameter values (field
names = parameter names; cross-parameter rules checked in `Settings.from_params`), with SI
properties next to the human-facing units (deg, mm live only in parameter names ending in
``_deg``, ``_mm``, ``_deg_s``, ``_mm_s``); `solver_kwargs` / `ransac_kwargs` turn it into
the arguments of `calibrate`. `load_params_file` reads the ROS params-file format so the
offline replay takes the very file the node takes, and `write_params_file` writes one
(tests, demo, tools). The table of parameters itself (`PARAMS`, one `ParamSpec` each, and
the checks of one value) is `axbycz_calib.data.param_table`; its public names are
re-exported here, the one module callers import parameters from.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.core.residuals import NoiseModel
from axbycz_calib.data.param_table import (
    NODE_NAME,
    PARAMS,
    PARAMS_BY_NAME,
    ROS_BUILTIN_PARAMS,
    ParamSpec,
    check_value,
    params_markdown,
    params_yaml,
    parse_pose7,
    suggest,
    validate_param,
    yaml_scalar,
)
from axbycz_calib.data.yaml_file import read_yaml

__all__ = [
    "NODE_NAME",
    "ParamSpec",
    "PARAMS",
    "PARAMS_BY_NAME",
    "ROS_BUILTIN_PARAMS",
    "Settings",
    "validate_param",
    "check_change",
    "suggest",
    "load_params_file",
    "write_params_file",
    "params_yaml",
    "params_markdown",
    "solver_kwargs",
    "ransac_kwargs",
    "noise_model",
    "parse_pose7",
]


#: The string parameters with a fixed set of values (their `ParamSpec.choices`).
QosReliability = Literal["reliable", "best_effort"]
SyncReference = Literal["tracker", "sensor_robot", "marker_robot"]
CaptureMode = Literal["auto", "continuous", "manual"]
Method = Literal["joint", "paper"]
Init = Literal["auto", "enumerate", "kron", "hybrid"]
Robust = Literal["none", "ransac"]
RansacThreshold = Literal["chi2", "fixed"]


@dataclass(frozen=True)
class Settings:
    """Every parameter of the node, typed and validated (field names = parameter names)."""

    sensor_robot_pose_topic: str
    marker_robot_pose_topic: str
    tracker_pose_topic: str
    sensor_robot_frame_id: str
    marker_robot_frame_id: str
    tracker_frame_id: str
    sensor_base_frame: str
    sensor_hand_frame: str
    eye_frame: str
    marker_base_frame: str
    marker_flange_frame: str
    tool_frame: str
    qos_reliability: QosReliability
    qos_depth: int
    sync_reference: SyncReference
    max_interpolation_gap: float
    sync_tolerance: float
    time_offset: float  # issue 11
    estimate_time_offset: bool
    max_time_offset: float
    capture_mode: CaptureMode
    still_rot_deg_s: float
    still_trans_mm_s: float
    velocity_window: float
    settle_time: float
    min_rotation_deg: float
    min_translation_mm: float
    method: Method
    init: Init
    robust: Robust
    ransac_threshold: RansacThreshold
    ransac_rot_threshold_deg: float
    ransac_trans_threshold_mm: float
    check_conventions: bool
    seed: int
    noise_rot_a_deg: float
    noise_trans_a_mm: float
    noise_rot_b_deg: float
    noise_trans_b_mm: float
    noise_rot_c_deg: float
    noise_trans_c_mm: float
    min_samples: int
    max_samples: int
    samples_file: str
    resume: bool
    output_file: str
    publish_tf: bool
    diagnostics_period: float
    # issue 12: guidance while collecting
    target_sigma_deg: float
    target_sigma_mm: float
    auto_calibrate: bool
    candidate_poses_file: str
    calibration_name: str
    y_parent_frame: str
    y_parent_transform: str
    # issue 8: per-stream sources
    sensor_robot_source: str
    sensor_robot_msg_type: str
    sensor_robot_tf_parent: str
    sensor_robot_tf_child: str
    marker_robot_source: str
    marker_robot_msg_type: str
    marker_robot_tf_parent: str
    marker_robot_tf_child: str
    tracker_source: str
    tracker_msg_type: str
    tracker_tf_parent: str
    tracker_tf_child: str
    tf_buffer_s: float

    @classmethod
    def from_params(cls, params: Mapping[str, Any] | None = None, *, source: str = "parameters") -> Settings:
        """Defaults overridden by `params`; raises CalibrationError naming key and reason.

        `source` (a file name, "parameters") prefixes the message.
        """
        values = {p.name: p.default for p in PARAMS}
        for key, value in (params or {}).items():
            spec = PARAMS_BY_NAME.get(key)
            if spec is None:
                if key in ROS_BUILTIN_PARAMS:
                    continue
                raise CalibrationError(f"{source}: unknown parameter '{key}'{suggest(key)}")
            v, reason = check_value(spec, value)
            if reason:
                raise CalibrationError(f"{source}: parameter '{key}' {reason}")
            values[key] = v
        noise = [values[n] for n in _NOISE_NAMES]
        if any(noise) and not all(noise):
            zero = [n for n in _NOISE_NAMES if not values[n]]
            raise CalibrationError(
                f"{source}: noise sigmas must be given all six or none (0 = unknown); "
                f"zero: {', '.join(zero)}"
            )
        if values["estimate_time_offset"] and values["method"] != "joint":
            # issue 11: the offset is a 19th unknown of the joint maximum-likelihood fit
            raise CalibrationError(
                f"{source}: estimate_time_offset needs method 'joint' (the offset is an unknown "
                f"of the joint fit), method is '{values['method']}'"
            )
        for key in ("sensor_robot", "marker_robot", "tracker"):  # issue 8
            if values[f"{key}_source"] == "tf" and values[f"{key}_tf_parent"] == values[f"{key}_tf_child"]:
                raise CalibrationError(f"{source}: {key}_tf_parent and {key}_tf_child are both "
                                       f"'{values[f'{key}_tf_child']}': a pose needs two frames")
        return cls(**values)

    def replace(self, **changes: Any) -> Settings:
        """A copy with `changes` applied and validated (the node's run-time sets)."""
        merged = dataclasses.asdict(self)
        merged.update(changes)
        return Settings.from_params(merged)

    def as_params(self) -> dict[str, Any]:
        """Parameter name -> value, in PARAMS order."""
        return {p.name: getattr(self, p.name) for p in PARAMS}

    # --- SI views (the pipeline works in rad, m, s) ---------------------------------
    @property
    def still_rot_rad_s(self) -> float:
        return math.radians(self.still_rot_deg_s)

    @property
    def still_trans_m_s(self) -> float:
        return self.still_trans_mm_s * 1e-3

    @property
    def min_rotation_rad(self) -> float:
        return math.radians(self.min_rotation_deg)

    @property
    def min_translation_m(self) -> float:
        return self.min_translation_mm * 1e-3

    @property
    def expected_frame_ids(self) -> dict[str, str]:
        """Stream ("A", "B", "C") -> expected header.frame_id ('' = not checked)."""
        return {"A": self.sensor_robot_frame_id, "B": self.tracker_frame_id, "C": self.marker_robot_frame_id}

    @property
    def topics(self) -> dict[str, str]:
        """Stream ("A", "B", "C") -> topic name."""
        return {"A": self.sensor_robot_pose_topic, "B": self.tracker_pose_topic, "C": self.marker_robot_pose_topic}

    # issue 8: sources
    @property
    def sources(self) -> dict[str, str]:
        """Stream ("A", "B", "C") -> "topic" or "tf"."""
        return {"A": self.sensor_robot_source, "B": self.tracker_source, "C": self.marker_robot_source}

    @property
    def tf_chains(self) -> dict[str, tuple[str, str]]:
        """Stream -> (parent, child) frames, for the streams whose source is tf."""
        chains = {"A": (self.sensor_robot_tf_parent, self.sensor_robot_tf_child),
                  "B": (self.tracker_tf_parent, self.tracker_tf_child),
                  "C": (self.marker_robot_tf_parent, self.marker_robot_tf_child)}
        return {k: v for k, v in chains.items() if self.sources[k] == "tf"}

    @property
    def inputs(self) -> dict[str, str]:
        """Stream -> where it comes from, in words: its topic, or "tf 'parent' -> 'child'"."""
        out = dict(self.topics)
        for k, (parent, child) in self.tf_chains.items():
            out[k] = f"tf '{parent}' -> '{child}'"
        return out

    @property
    def msg_types(self) -> dict[str, str]:
        """Stream -> pinned message type of its topic ("auto" = found by itself)."""
        return {"A": self.sensor_robot_msg_type, "B": self.tracker_msg_type, "C": self.marker_robot_msg_type}

    @property
    def output_edges(self) -> list[tuple[str, str]]:
        """(parent, child) of what the node publishes on /tf_static (Y, X, Z): never input."""
        return [(self.sensor_base_frame, self.marker_base_frame), (self.sensor_hand_frame, self.eye_frame),
                (self.marker_flange_frame, self.tool_frame)]

    @property
    def reference_stream(self) -> str:
        """"A", "B" or "C": the stream whose stamps define triplet times. Estimating the
        tracker's time offset from continuous samples, the tracker's stamps must not choose
        the samples' moments (a shift of them would move the robots' poses, not only the
        offset): the sensor robot's stamps define them then."""
        if self.sync_reference == "tracker" and self.capture_mode == "continuous" and self.estimate_time_offset:
            return "A"
        return {"tracker": "B", "sensor_robot": "A", "marker_robot": "C"}[self.sync_reference]


_NOISE_NAMES = (
    "noise_rot_a_deg", "noise_trans_a_mm", "noise_rot_b_deg",
    "noise_trans_b_mm", "noise_rot_c_deg", "noise_trans_c_mm",
)


def check_change(settings: Settings, changes: Mapping[str, Any]) -> str | None:
    """Why the node refuses a run-time set of `changes` (name -> value) to `settings`, in one
    line, or None when it may be applied: a name that is not a parameter, one that is read
    only while the node runs, a bad value, or a cross-parameter rule. ROS built-ins pass."""
    ours = {}
    for name, value in changes.items():
        if name in ROS_BUILTIN_PARAMS:
            continue
        spec = PARAMS_BY_NAME.get(name)
        if spec is None:
            return f"unknown parameter '{name}'"
        if not spec.dynamic:
            return f"'{name}' cannot change while the node runs: set it in the params file and restart"
        reason = validate_param(name, value)
        if reason:
            return f"'{name}' {reason}"
        ours[name] = value
    if ours:
        try:
            settings.replace(**ours)
        except CalibrationError as exc:
            return str(exc)
    return None


def noise_model(settings: Settings) -> NoiseModel | None:
    """`core.residuals.NoiseModel` in rad and m from the six sigmas, or None when they are all 0."""
    vals = [getattr(settings, n) for n in _NOISE_NAMES]
    if not any(vals):
        return None
    r = math.radians
    return NoiseModel(
        r(settings.noise_rot_a_deg), settings.noise_trans_a_mm * 1e-3,
        r(settings.noise_rot_b_deg), settings.noise_trans_b_mm * 1e-3,
        r(settings.noise_rot_c_deg), settings.noise_trans_c_mm * 1e-3,
    )


def solver_kwargs(settings: Settings) -> dict[str, Any]:
    """Keyword arguments of `axbycz_calib.calibrate` (ARCHITECTURE.md) from the settings."""
    return {
        "method": settings.method,
        "init": settings.init,
        "robust": None if settings.robust == "none" else settings.robust,
        "noise": noise_model(settings),
        "seed": None if settings.seed < 0 else settings.seed,
    }


def ransac_kwargs(settings: Settings) -> dict[str, Any]:
    """Keyword arguments of `axbycz_calib.core.ransac.ransac` (threshold kind and values, SI)."""
    return {
        "threshold": settings.ransac_threshold,
        "rot_threshold": math.radians(settings.ransac_rot_threshold_deg),
        "trans_threshold": settings.ransac_trans_threshold_mm * 1e-3,
    }


# --- params files ---------------------------------------------------------------------------

def _is_our_section(key: Any) -> bool:
    if not isinstance(key, str):
        return False
    k = key.strip()
    if k in ("/**", "**"):
        return True
    # "axbycz_calibration", "/axbycz_calibration", "/some_ns/axbycz_calibration"
    return k.lstrip("/").split("/")[-1] == NODE_NAME


def load_params_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Our parameters from a ROS 2 params file (``axbycz_calibration: ros__parameters:``).

    Wildcard sections (``/**:``) apply too, the node's own section wins over them, other
    nodes' sections are ignored. Unknown keys and bad values raise CalibrationError naming
    the file, the key and the reason. Returns only the keys the file sets (apply them
    with `Settings.from_params`); ROS built-ins such as use_sim_time are left out.
    """
    path = os.fspath(path)
    doc = read_yaml(path, "params file")
    if not isinstance(doc, dict):
        raise CalibrationError(
            f"{path}: expected a mapping '{NODE_NAME}: ros__parameters: ...', got {type(doc).__name__}"
        )
    sections = [(k, v) for k, v in doc.items() if _is_our_section(k)]
    if not sections:
        found = ", ".join(repr(k) for k in doc) or "nothing"
        raise CalibrationError(
            f"{path}: no '{NODE_NAME}:' or '/**:' section with ros__parameters (found {found})"
        )
    # Wildcards first so the node's own section overrides them, as ROS applies them.
    sections.sort(key=lambda kv: 0 if kv[0].strip() in ("/**", "**") else 1)
    out: dict[str, Any] = {}
    for key, section in sections:
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise CalibrationError(f"{path}: section '{key}' has no 'ros__parameters:' mapping")
        params = section["ros__parameters"]
        if params is None:
            continue
        if not isinstance(params, dict):
            raise CalibrationError(f"{path}: '{key}: ros__parameters' must be a mapping")
        for name, value in params.items():
            if name in ROS_BUILTIN_PARAMS:
                continue
            spec = PARAMS_BY_NAME.get(name)
            if spec is None:
                raise CalibrationError(f"{path}: unknown parameter '{name}'{suggest(str(name))}")
            v, reason = check_value(spec, value)
            if reason:
                raise CalibrationError(f"{path}: parameter '{name}' {reason}")
            out[name] = v
    Settings.from_params(out, source=path)  # cross-parameter rules, same message style
    return out


def write_params_file(path: str | os.PathLike[str], values: Mapping[str, Any], node: str = NODE_NAME) -> Path:
    """A ROS 2 params file ``<node>: ros__parameters: <values>`` (in the order given).

    `node` is the section key: the node name, or a pattern such as ``/**/axbycz_calibration``
    (any namespace). Values must be bool, int, float or str; doubles keep their decimal point
    (ROS refuses 10 for a double). Nothing is validated here: `load_params_file` and the node
    do that when they read the file.
    """
    lines = [f"{node}:", "  ros__parameters:"]
    for name, value in values.items():
        if not isinstance(value, (bool, int, float, str)):
            raise TypeError(f"parameter '{name}': cannot write {type(value).__name__} {value!r} to a params file")
        lines.append(f"    {name}: {yaml_scalar(value)}")
    out = Path(path)
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out
