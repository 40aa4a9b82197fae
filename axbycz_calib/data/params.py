"""Every ROS parameter of node ``axbycz_calibration``: the one list the node, the offline
replay, ``config/calibration.yaml`` and docs/PIPELINE.md are all generated from or checked
against.

`PARAMS` holds a `ParamSpec` per parameter (name, default, type, description, range or
choices, whether it may change at run time). `Settings` is the typed, validated, frozen
view of a full set of values; `validate_param` gives the refusal reason the node answers
to a bad run-time parameter set; `load_params_file` reads the ROS params-file format so the
offline replay takes the very file the node takes. Human-facing units (deg, mm) live only
in parameter names ending in ``_deg``, ``_mm``, ``_deg_s``, ``_mm_s``; `Settings` offers
SI properties next to them.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from axbycz_calib.core.errors import CalibrationError

__all__ = [
    "NODE_NAME",
    "ParamSpec",
    "PARAMS",
    "PARAMS_BY_NAME",
    "Settings",
    "validate_param",
    "load_params_file",
    "params_yaml",
    "params_markdown",
    "solver_kwargs",
    "ransac_kwargs",
    "noise_model",
    "METHODS",
    "INITS",
]

NODE_NAME = "axbycz_calibration"

#: Solver choices offered as parameters: copies of `solver.METHODS` / `solver.INITS` (a
#: test keeps them equal), so the parameter list loads without the numerical modules.
METHODS = ("joint", "paper")
INITS = ("auto", "enumerate", "kron", "hybrid")

_INT_MAX = 2**31 - 1


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter.

    ``type`` is the Python type of the value (str, int, float or bool: ROS STRING,
    INTEGER, DOUBLE, BOOL). ``range`` is an inclusive (low, high) for numbers;
    ``choices`` the allowed strings. ``dynamic`` parameters may be changed at run time;
    the others are read only once the node runs. ``group`` only orders the YAML and docs.
    """

    name: str
    default: Any
    type: type
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    dynamic: bool = True
    group: str = ""


def _p(name, default, typ, description, *, range=None, choices=None, dynamic=True, group=""):
    return ParamSpec(name, default, typ, description, range, choices, dynamic, group)


_TOPICS = "Input topics (geometry_msgs/PoseStamped; header.frame_id is the parent frame)"
_FRAMES = "Output frame names (X: sensor_hand -> eye, Y: sensor_base -> marker_base, Z: marker_flange -> tool)"
_QOS = "Subscription QoS"
_SYNC = "Synchronization of the three streams"
_CAPTURE = "Capture policy (which moments become samples)"
_SOLVER = "Solver"
_NOISE = "Measurement noise, 1-sigma per axis (all 0 = unknown: solver defaults scaled by the a-posteriori variance factor)"
_SAMPLES = "Samples, output, housekeeping"

PARAMS: tuple[ParamSpec, ...] = (
    # --- topics -------------------------------------------------------------------
    _p("sensor_robot_pose_topic", "/sensor_robot/flange_pose", str,
       "A: pose of the sensor robot's hand (flange) in its base, T_sensorbase_hand",
       dynamic=False, group=_TOPICS),
    _p("marker_robot_pose_topic", "/marker_robot/flange_pose", str,
       "C: pose of the marker robot's flange in its base, T_markerbase_flange",
       dynamic=False, group=_TOPICS),
    _p("tracker_pose_topic", "/tracker/marker_pose", str,
       "B: pose of the marker (tool) seen by the tracker (eye), T_tracker_marker",
       dynamic=False, group=_TOPICS),
    _p("sensor_robot_frame_id", "", str,
       "expected header.frame_id of A messages; others are dropped ('' = not checked)",
       group=_TOPICS),
    _p("marker_robot_frame_id", "", str,
       "expected header.frame_id of C messages; others are dropped ('' = not checked)",
       group=_TOPICS),
    _p("tracker_frame_id", "", str,
       "expected header.frame_id of B messages; others are dropped ('' = not checked)",
       group=_TOPICS),
    # --- output frames ----------------------------------------------------------------
    _p("sensor_base_frame", "sensor_base", str, "base frame of the sensor robot (parent of Y)",
       dynamic=False, group=_FRAMES),
    _p("sensor_hand_frame", "sensor_hand", str, "hand / flange frame of the sensor robot (parent of X)",
       dynamic=False, group=_FRAMES),
    _p("eye_frame", "tracker", str, "frame of the tracker mounted on the sensor hand (child of X)",
       dynamic=False, group=_FRAMES),
    _p("marker_base_frame", "marker_base", str, "base frame of the marker robot (child of Y)",
       dynamic=False, group=_FRAMES),
    _p("marker_flange_frame", "marker_flange", str, "flange frame of the marker robot (parent of Z)",
       dynamic=False, group=_FRAMES),
    _p("tool_frame", "marker", str, "frame of the marker (tool) on the marker flange (child of Z)",
       dynamic=False, group=_FRAMES),
    # --- QoS ------------------------------------------------------------------------------
    _p("qos_reliability", "reliable", str,
       "reliability of the three subscriptions; best_effort is needed for publishers using "
       "the sensor-data QoS profile", choices=("reliable", "best_effort"), dynamic=False, group=_QOS),
    _p("qos_depth", 100, int, "history depth of the three subscriptions (messages)",
       range=(1, 100000), dynamic=False, group=_QOS),
    # --- sync -------------------------------------------------------------------------------
    _p("sync_reference", "tracker", str,
       "stream whose stamps define the triplet times; the other two are interpolated there",
       choices=("tracker", "sensor_robot", "marker_robot"), group=_SYNC),
    _p("max_interpolation_gap", 0.05, float,
       "[s] interpolate (slerp + linear) only between two samples at most this far apart",
       range=(0.0, 10.0), group=_SYNC),
    _p("sync_tolerance", 0.01, float,
       "[s] otherwise take the nearest sample if within this of the triplet time, else drop",
       range=(0.0, 10.0), group=_SYNC),
    # --- capture -------------------------------------------------------------------------
    _p("capture_mode", "auto", str,
       "auto: one averaged sample per still dwell; continuous: every synchronized triplet "
       "(thinned by the minimum change); manual: only on the ~/capture service",
       choices=("auto", "continuous", "manual"), group=_CAPTURE),
    _p("still_rot_deg_s", 1.0, float,
       "[deg/s] a stream is still while its angular speed stays below this",
       range=(1e-6, 1000.0), group=_CAPTURE),
    _p("still_trans_mm_s", 5.0, float,
       "[mm/s] a stream is still while its linear speed stays below this",
       range=(1e-6, 100000.0), group=_CAPTURE),
    _p("velocity_window", 0.25, float,
       "[s] speeds are measured over this time lag (longer: less sensitive to jitter; "
       "also the longest tracker time offset the stillness test absorbs)",
       range=(0.001, 10.0), group=_CAPTURE),
    _p("settle_time", 1.0, float,
       "[s] auto: capture after all three streams were still this long; the sample is the "
       "average over that still window", range=(0.0, 600.0), group=_CAPTURE),
    _p("min_rotation_deg", 10.0, float,
       "[deg] capture again only after A or C rotated this much since the last sample ...",
       range=(0.0, 180.0), group=_CAPTURE),
    _p("min_translation_mm", 50.0, float,
       "[mm] ... or A or C moved this far since the last sample",
       range=(0.0, 1e6), group=_CAPTURE),
    # --- solver -----------------------------------------------------------------------------
    _p("method", "joint", str,
       "joint: SE(3) maximum-likelihood refinement (default); paper: Wu et al. 2016 Section II-C",
       choices=METHODS, group=_SOLVER),
    _p("init", "auto", str,
       "closed-form initial value: enumerate (the paper's sign enumeration), kron (Kronecker "
       "form), hybrid (Kronecker fixes the signs, then the paper's system); auto chooses by "
       "sample count", choices=INITS, group=_SOLVER),
    _p("robust", "none", str, "outlier rejection: none, or ransac (paper Section IV-B)",
       choices=("none", "ransac"), group=_SOLVER),
    _p("ransac_threshold", "chi2", str,
       "RANSAC inlier test: chi2 (each residual against its own propagated covariance) or "
       "fixed (the two thresholds below)", choices=("chi2", "fixed"), group=_SOLVER),
    _p("ransac_rot_threshold_deg", 1.5, float, "[deg] fixed RANSAC threshold on the rotation of E_i",
       range=(1e-6, 180.0), group=_SOLVER),
    _p("ransac_trans_threshold_mm", 6.0, float, "[mm] fixed RANSAC threshold on the translation of E_i",
       range=(1e-6, 1e6), group=_SOLVER),
    _p("check_conventions", True, bool,
       "before solving, try A, B, C inverted and say so when that fits far better", group=_SOLVER),
    _p("seed", 0, int, "random seed of RANSAC and subset choices (-1 = not reproducible)",
       range=(-1, _INT_MAX), group=_SOLVER),
    _p("noise_rot_a_deg", 0.0, float, "[deg] rotation noise of A (sensor robot)", range=(0.0, 90.0), group=_NOISE),
    _p("noise_trans_a_mm", 0.0, float, "[mm] translation noise of A", range=(0.0, 1e4), group=_NOISE),
    _p("noise_rot_b_deg", 0.0, float, "[deg] rotation noise of B (tracker)", range=(0.0, 90.0), group=_NOISE),
    _p("noise_trans_b_mm", 0.0, float, "[mm] translation noise of B", range=(0.0, 1e4), group=_NOISE),
    _p("noise_rot_c_deg", 0.0, float, "[deg] rotation noise of C (marker robot)", range=(0.0, 90.0), group=_NOISE),
    _p("noise_trans_c_mm", 0.0, float, "[mm] translation noise of C", range=(0.0, 1e4), group=_NOISE),
    # --- samples, output ---------------------------------------------------------------
    _p("min_samples", 10, int, "~/calibrate refuses with fewer captured samples",
       range=(3, 1000000), group=_SAMPLES),
    _p("max_samples", 2000, int, "captures beyond this many samples are refused (counted)",
       range=(3, 1000000), dynamic=False, group=_SAMPLES),
    _p("samples_file", "axbycz_samples.jsonl", str,
       "every captured sample is appended (and fsync'ed) here; '' = keep them in memory only",
       dynamic=False, group=_SAMPLES),
    _p("resume", False, bool,
       "true: reload samples_file at start and keep appending; false: start empty (an existing "
       "file is moved to <samples_file>.bak)", dynamic=False, group=_SAMPLES),
    _p("output_file", "axbycz_result.yaml", str, "result YAML written after each successful calibration",
       group=_SAMPLES),
    _p("publish_tf", True, bool, "publish X, Y, Z on /tf_static after a successful calibration",
       group=_SAMPLES),
    _p("diagnostics_period", 1.0, float, "[s] period of /diagnostics", range=(0.01, 3600.0),
       dynamic=False, group=_SAMPLES),
)

PARAMS_BY_NAME: dict[str, ParamSpec] = {p.name: p for p in PARAMS}

_TYPE_WORD = {str: "a string", int: "an integer", float: "a number", bool: "a boolean (true/false)"}

#: Parameters ROS itself declares on every node; accepted in params files and ignored here.
ROS_BUILTIN_PARAMS = frozenset({"use_sim_time", "start_type_description_service"})


def _coerce(spec: ParamSpec, value: Any) -> tuple[Any, str | None]:
    """Value converted to the spec's type, or (None, reason). Ints pass as doubles."""
    t = spec.type
    if t is bool:
        if isinstance(value, bool):
            return value, None
    elif t is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value, None
    elif t is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            v = float(value)
            if not math.isfinite(v):
                return None, f"must be finite, got {value!r}"
            return v, None
    elif t is str:
        if isinstance(value, str):
            return value, None
    return None, f"must be {_TYPE_WORD[t]}, got {type(value).__name__} {value!r}"


def _check(spec: ParamSpec, value: Any) -> tuple[Any, str | None]:
    v, reason = _coerce(spec, value)
    if reason:
        return None, reason
    if spec.choices is not None and v not in spec.choices:
        return None, f"must be one of {', '.join(spec.choices)}; got {v!r}"
    if spec.range is not None:
        lo, hi = spec.range
        if not (lo <= v <= hi):
            return None, f"must be in [{lo:g}, {hi:g}], got {v!r}"
    if spec.name.endswith("_topic") and not v:
        return None, "must not be empty"
    if spec.name.endswith("_frame") and not v:
        return None, "must not be empty"
    return v, None


def validate_param(name: str, value: Any) -> str | None:
    """Why `value` is refused for parameter `name` (one line), or None when it is fine.

    Checks only this parameter (type, range, choices, run-time changeability is the node's
    business). Cross-parameter rules are checked by `Settings.from_params`.
    """
    spec = PARAMS_BY_NAME.get(name)
    if spec is None:
        return f"unknown parameter '{name}'"
    _, reason = _check(spec, value)
    return reason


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
    qos_reliability: str
    qos_depth: int
    sync_reference: str
    max_interpolation_gap: float
    sync_tolerance: float
    capture_mode: str
    still_rot_deg_s: float
    still_trans_mm_s: float
    velocity_window: float
    settle_time: float
    min_rotation_deg: float
    min_translation_mm: float
    method: str
    init: str
    robust: str
    ransac_threshold: str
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
                raise CalibrationError(f"{source}: unknown parameter '{key}'{_suggest(key)}")
            v, reason = _check(spec, value)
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

    @property
    def reference_stream(self) -> str:
        """"A", "B" or "C": the stream whose stamps define triplet times."""
        return {"tracker": "B", "sensor_robot": "A", "marker_robot": "C"}[self.sync_reference]


_NOISE_NAMES = (
    "noise_rot_a_deg", "noise_trans_a_mm", "noise_rot_b_deg",
    "noise_trans_b_mm", "noise_rot_c_deg", "noise_trans_c_mm",
)


def _suggest(key: str) -> str:
    import difflib

    close = difflib.get_close_matches(key, PARAMS_BY_NAME, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def noise_model(settings: Settings):
    """`solver.NoiseModel` in rad and m from the six sigmas, or None when they are all 0."""
    vals = [getattr(settings, n) for n in _NOISE_NAMES]
    if not any(vals):
        return None
    from axbycz_calib.core.residuals import NoiseModel  # imported late: the parameter list must not need the solver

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


def load_params_file(path: str | os.PathLike) -> dict[str, Any]:
    """Our parameters from a ROS 2 params file (``axbycz_calibration: ros__parameters:``).

    Wildcard sections (``/**:``) apply too, the node's own section wins over them, other
    nodes' sections are ignored. Unknown keys and bad values raise CalibrationError naming
    the file, the key and the reason. Returns only the keys the file sets (apply them
    with `Settings.from_params`); ROS built-ins such as use_sim_time are left out.
    """
    import yaml

    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read params file: {exc.strerror or exc}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise CalibrationError(f"{path}: not valid YAML{where}: {problem}") from None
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
                raise CalibrationError(f"{path}: unknown parameter '{name}'{_suggest(str(name))}")
            v, reason = _check(spec, value)
            if reason:
                raise CalibrationError(f"{path}: parameter '{name}' {reason}")
            out[name] = v
    Settings.from_params(out, source=path)  # cross-parameter rules, same message style
    return out


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # always with a '.' or exponent: ROS refuses 10 for a double
    if isinstance(value, int):
        return str(value)
    return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'


def params_yaml() -> str:
    """The text of config/calibration.yaml: every parameter, its default and its documentation."""
    lines = [
        "# Parameters of node axbycz_calibration (generated from axbycz_calib/params.py; a test",
        "# checks this file lists exactly those parameters with their defaults).",
        "# Used by the live node:  ros2 run axbycz_calib calibration_node --ros-args --params-file config/calibration.yaml",
        "# and by the replay:      axbycz_offline BAG --params config/calibration.yaml",
        "# Doubles must be written with a decimal point (10.0, not 10): ROS refuses an integer for a double.",
        "# [dyn] = may be changed at run time with `ros2 param set`.",
        f"{NODE_NAME}:",
        "  ros__parameters:",
    ]
    group = None
    for p in PARAMS:
        if p.group != group:
            group = p.group
            lines.append("")
            lines.append(f"    # --- {group}")
        extra = []
        if p.choices:
            extra.append("one of " + " | ".join(p.choices))
        if p.range is not None and p.type is not bool:
            extra.append(f"range [{p.range[0]:g}, {p.range[1]:g}]")
        tag = "[dyn] " if p.dynamic else ""
        lines.append(f"    # {tag}{p.description}" + (f" ({'; '.join(extra)})" if extra else ""))
        lines.append(f"    {p.name}: {_yaml_scalar(p.default)}")
    return "\n".join(lines) + "\n"


def params_markdown() -> str:
    """The parameters table of docs/PIPELINE.md (a test keeps the two equal)."""
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    rows = ["| parameter | type | default | allowed | run time | description |",
            "| --- | --- | --- | --- | --- | --- |"]
    for p in PARAMS:
        allowed = " \\| ".join(p.choices) if p.choices else (
            f"[{p.range[0]:g}, {p.range[1]:g}]" if p.range is not None else "")
        default = _yaml_scalar(p.default)
        rows.append(
            f"| `{p.name}` | {_TYPE_NAME[p.type]} | `{default}` | {allowed} | "
            f"{'yes' if p.dynamic else 'no'} | {cell(p.description)} |"
        )
    return "\n".join(rows) + "\n"


_TYPE_NAME = {str: "string", int: "integer", float: "double", bool: "bool"}
