"""The table of every ROS parameter of node ``axbycz_calibration`` and the checks of one value.

`PARAMS` holds a `ParamSpec` per parameter (name, default, type, description, range or
choices, whether it may change at run time): the one list the node declares, the offline
replay reads, and ``config/calibration.yaml`` (`params_yaml`) and the table of
docs/PIPELINE.md (`params_markdown`) are generated from. `check_value` / `validate_param`
judge one value of one parameter; `suggest` names the parameter a misspelt key probably
meant. Cross-parameter rules, the typed `Settings` and the params files are in
`axbycz_calib.data.params`.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import dataclass
from typing import Any

from axbycz_calib.core.fit import INITS, METHODS

__all__ = [
    "NODE_NAME",
    "ParamSpec",
    "PARAMS",
    "PARAMS_BY_NAME",
    "ROS_BUILTIN_PARAMS",
    "check_value",
    "validate_param",
    "suggest",
    "yaml_scalar",
    "params_yaml",
    "params_markdown",
    "parse_pose7",
    "sample_range",
    "ROBOT_KEYS",
    "robot_param",
    "spec_of",
]

NODE_NAME = "axbycz_calibration"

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


def _p(name: str, default: Any, typ: type, description: str, *, range: tuple[float, float] | None = None,
       choices: tuple[str, ...] | None = None, dynamic: bool = True, group: str = "") -> ParamSpec:
    return ParamSpec(name, default, typ, description, range, choices, dynamic, group)


_TOPICS = ("Input topics (PoseStamped, TransformStamped or PoseWithCovarianceStamped of geometry_msgs; "
           "header.frame_id is the parent frame)")
_FRAMES = ("Output frame names (X: sensor_hand -> eye, Y: sensor_base -> marker_base, Z: marker_flange -> tool); "
           "where a stream comes from tf, the frames it determines default to its chain ends and must equal them")
_QOS = "Subscription QoS"
_SYNC = "Synchronization of the three streams"
_CAPTURE = "Capture policy (which moments become samples)"
_SOLVER = "Solver"
_NOISE = ("Measurement noise, 1-sigma per axis (all 0 = unknown: solver defaults scaled by the a-posteriori "
          "variance factor)")
_SAMPLES = "Samples, output, housekeeping"
_GUIDE = "Guidance while collecting: the predicted 1-sigma after every capture, the next-motion hint"
_OFFSET = "Time offset of the tracker (stamps late by delta: a pose stamped t was measured at t - delta)"
_DEPLOY = "Deployment: named calibrations, the cell's URDF"
_DRIFT = "Drift watch: is the calibration still true (docs/ROS.md, Drift watch)"
_SOURCES = "Sources of A, B, C: a pose topic (three message types) or the tf tree"
SOURCES = ("topic", "tf")
MSG_TYPE_CHOICES = ("auto", "PoseStamped", "TransformStamped", "PoseWithCovarianceStamped")
#: What the tracker measures: the marker's pose, or only its position.
TRACKER_TYPES = ("pose", "point")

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
    _p("marker_robots", "", str,
       "a cell: the extra marker robots besides the one above, comma-separated "
       "name[:flange_topic[:tracker_topic[:base_frame]]] (defaults /<name>/flange_pose, "
       "/tracker/<name>/marker_pose, <name>_base); ~/calibrate solves X and every robot's Y, Z at once "
       "('' = one marker robot)", dynamic=False, group=_TOPICS),
    # --- output frames ----------------------------------------------------------------
    _p("sensor_base_frame", "sensor_base", str,
       "base frame of the sensor robot (parent of Y; tf source: sensor_robot_tf_parent)",
       dynamic=False, group=_FRAMES),
    _p("sensor_hand_frame", "sensor_hand", str,
       "hand / flange frame of the sensor robot (parent of X; tf source: sensor_robot_tf_child)",
       dynamic=False, group=_FRAMES),
    _p("eye_frame", "tracker", str,
       "frame of the tracker mounted on the sensor hand (child of X; tf source: tracker_tf_parent)",
       dynamic=False, group=_FRAMES),
    _p("marker_base_frame", "marker_base", str,
       "base frame of the marker robot (child of Y; tf source: marker_robot_tf_parent)",
       dynamic=False, group=_FRAMES),
    _p("marker_flange_frame", "marker_flange", str,
       "flange frame of the marker robot (parent of Z; tf source: marker_robot_tf_child)",
       dynamic=False, group=_FRAMES),
    _p("tool_frame", "marker", str, "frame of the marker (tool) on the marker flange (child of Z)",
       dynamic=False, group=_FRAMES),
    # --- QoS ------------------------------------------------------------------------------
    _p("qos_reliability", "reliable", str,
       "reliability of the three subscriptions (and of /tf when a stream's source is tf); best_effort is "
       "needed for publishers using the sensor-data QoS profile",
       choices=("reliable", "best_effort"), dynamic=False, group=_QOS),
    _p("qos_depth", 100, int,
       "history depth of the three subscriptions (and of /tf when a stream's source is tf: at least 1000)",
       range=(1, 100000), dynamic=False, group=_QOS),
    # --- sync -------------------------------------------------------------------------------
    _p("sync_reference", "tracker", str,
       "stream whose stamps define the triplet times; the other two are interpolated there",
       choices=("tracker", "sensor_robot", "marker_robot"), group=_SYNC),
    _p("max_interpolation_gap", 0.0, float,
       "[s] interpolate (slerp + linear) only between two samples at most this far apart; "
       "0 = from each stream's measured rate (1.5 periods, at least 0.05 s: 0.15 s for a 10 Hz tree)",
       range=(0.0, 10.0), group=_SYNC),
    _p("sync_tolerance", 0.01, float,
       "[s] otherwise take the nearest sample if within this of the triplet time, else drop",
       range=(0.0, 10.0), group=_SYNC),
    # --- the tracker's time offset --------------------------------------------
    # Sign convention: the tracker's stamps are late by delta (a tracker pose stamped t was
    # measured at t - delta).
    _p("time_offset", 0.0, float,
       "[s] known offset delta of the tracker's stamps, removed before synchronization; sign: "
       "the stamps are late by delta (a tracker pose stamped t was measured at t - delta)",
       range=(-1.0, 1.0), dynamic=False, group=_OFFSET),
    _p("estimate_time_offset", False, bool,
       "estimate the tracker's time offset as a 19th unknown of the joint fit (needs moving "
       "samples: capture_mode continuous; static samples leave it at time_offset)", group=_OFFSET),
    _p("max_time_offset", 0.2, float,
       "[s] the estimate is searched in time_offset +- this", range=(0.001, 0.5), group=_OFFSET),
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
    _p("noise_point_b_mm", 0.0, float, "[mm] noise of the tracker's point b (tracker_type: point, which needs "
       "this and the four of A and C, not noise_rot_b_deg or noise_trans_b_mm)", range=(0.0, 1e4), group=_NOISE),
    # --- samples, output ---------------------------------------------------------------
    _p("min_samples", 10, int, "~/calibrate refuses with fewer captured samples",
       range=(3, 1000000), group=_SAMPLES),
    _p("max_samples", 2000, int, "captures beyond this many samples are refused (counted)",
       range=(3, 1000000), dynamic=False, group=_SAMPLES),
    _p("samples_file", "axbycz_samples.jsonl", str,
       "every captured sample is appended (and fsync'ed) here; a relative path is under "
       "$ROS_HOME/axbycz_calib/<calibration_name, else the node name>/ (ROS_HOME defaults to ~/.ros); "
       "'' = keep them in memory only",
       dynamic=False, group=_SAMPLES),
    _p("resume", False, bool,
       "true: reload samples_file at start and keep appending; false: start empty (an existing "
       "file is moved to <samples_file>.bak)", dynamic=False, group=_SAMPLES),
    _p("output_file", "axbycz_result.yaml", str,
       "result YAML written after each successful calibration (a relative path: as samples_file's)",
       group=_SAMPLES),
    _p("publish_tf", True, bool, "publish X, Y, Z on /tf_static after a successful calibration",
       group=_SAMPLES),
    _p("diagnostics_period", 1.0, float, "[s] period of /diagnostics", range=(0.01, 3600.0),
       dynamic=False, group=_SAMPLES),
    # --- guidance while collecting ----------------------------------------------
    _p("target_sigma_deg", 0.0, float,
       "[deg] target 1-sigma of the rotation of X, Y and Z: once every predicted sigma is below its "
       "target, the hint says enough samples (0 = no target)", range=(0.0, 180.0), group=_GUIDE),
    _p("target_sigma_mm", 0.0, float,
       "[mm] target 1-sigma of the translation of X, Y and Z (0 = no target)", range=(0.0, 1e6), group=_GUIDE),
    _p("auto_calibrate", False, bool,
       "calibrate by itself (as ~/calibrate) once every predicted sigma is below its target", group=_GUIDE),
    _p("candidate_poses_file", "", str,
       "YAML file of flange pose pairs the cell can reach with the marker in the tracker's view "
       "(docs/ROS.md): the hint then names the one to go to next ('' = the hint is a flange motion)",
       dynamic=False, group=_GUIDE),
    _p("list_samples_range", "", str,
       "the samples ~/list_samples lists, a Python slice of their indices: '-20:' the newest 20, "
       "'100:200' samples 100 to 199 ('' = every sample)", group=_GUIDE),
    # --- drift watch -------------------------------------------------------------------
    _p("drift_watch", True, bool,
       "once there is a calibration, test every new sample for a step in X, Y or Z (the residuals "
       "against it, with its own uncertainty allowed for): /diagnostics drift.* and a log line "
       "whenever the state (ok, suspect, moved) changes", group=_DRIFT),
    _p("watch_result", "", str,
       "the calibration watched and verified: a result file or a calibration name ('' = the "
       "node's own latest result)", dynamic=False, group=_DRIFT),
    _p("drift_action", "report", str,
       "report: say it (/diagnostics, the log, ~/verify); repair: refit the moved transform alone "
       "(as ~/repair) once its predicted 1-sigma is below target_sigma_deg / target_sigma_mm (20 "
       "samples after the change when no target is set)", choices=("report", "repair"), group=_DRIFT),
    # --- deployment ----------------------------------------------------------------------
    _p("calibration_name", "", str,
       "also store every successful result as $ROS_HOME/axbycz_calib/<name>.yaml (ROS_HOME "
       "defaults to ~/.ros; written atomically, the previous one kept as <name>.prev.yaml), "
       "which `axbycz_publish result:=<name>` publishes at boot ('' = not stored)", group=_DEPLOY),
    _p("y_parent_frame", "", str,
       "frame the cell's URDF places both robots in (e.g. world): at calibration time the node "
       "looks up y_parent_frame -> sensor_base_frame in tf and the result also carries "
       "T_yparent_markerbase = T_yparent_sensorbase * Y, with a xacro properties file and URDF "
       "origins ('' = the sensor base frame: Y only)", group=_DEPLOY),
    _p("y_parent_transform", "", str,
       "T_yparent_sensorbase as 'x y z qx qy qz qw' (m; quaternion x, y, z, w) when it is not in "
       "tf (live) or in the bags' /tf_static (offline); when set, it is used instead of that "
       "lookup ('' = look it up)", group=_DEPLOY),
    # --- per-stream sources (a topic of one of three types, or the tf tree) ------
    *(
        spec
        for key, word, parent, child in (
            ("sensor_robot", "A", "sensor_base", "sensor_hand"),
            ("marker_robot", "C", "marker_base", "marker_flange"),
            ("tracker", "B", "tracker", "marker_tracked"),
        )
        for spec in (
            _p(f"{key}_source", "topic", str,
               f"{word} comes from its topic ({key}_pose_topic) or from tf (/tf and /tf_static, looked up "
               f"{key}_tf_parent -> {key}_tf_child over as many hops as it takes)",
               choices=SOURCES, dynamic=False, group=_SOURCES),
            _p(f"{key}_msg_type", "auto", str,
               f"topic source: the message type of {key}_pose_topic; auto = the bag's type offline, the "
               "publisher's type live (the node waits for a publisher and says so)",
               choices=MSG_TYPE_CHOICES, dynamic=False, group=_SOURCES),
            _p(f"{key}_tf_parent", parent, str, f"tf source: parent frame of {word} (header.frame_id of its poses)",
               dynamic=False, group=_SOURCES),
            _p(f"{key}_tf_child", child, str, f"tf source: child frame of {word}"
               + (" (the tracked marker frame: it must differ from tool_frame, Z's child, which the node "
                  "publishes on /tf_static)" if key == "tracker" else ""),
               dynamic=False, group=_SOURCES),
        )
    ),
    _p("tf_buffer_s", 10.0, float,
       "[s] tf source: how long each dynamic edge of /tf is kept (static edges: the latest, always)",
       range=(0.1, 3600.0), dynamic=False, group=_SOURCES),
    _p("tracker_type", "pose", str,
       "pose: the tracker measures the marker's pose (B); point: only its position b (a laser tracker's "
       "retro-reflector, one optical marker), geometry_msgs/PointStamped on tracker_pose_topic or the origin "
       "of tracker_tf_child; X, Y and the marker point z (Z's translation; its rotation is not calibrated) "
       "are solved, noise_point_b_mm is the point's sigma",
       choices=TRACKER_TYPES, dynamic=False, group=_SOURCES),
)

PARAMS_BY_NAME: dict[str, ParamSpec] = {p.name: p for p in PARAMS}

#: The parameters an extra marker robot of ``marker_robots`` has of its own, as
#: ``<robot>.<key>`` (``arm2.tracker_source``; nested ``arm2: {tracker_source: tf}`` in a
#: params file): its flange (C) and tracker (B) streams' sources, message types and tf
#: chains, its flange and tool frames, and the noise of its tracker pose (B) and flange pose
#: (C) (A's is the sensor robot's, one for the cell). Checked as ``<key>`` is; read once,
#: when the node starts.
ROBOT_KEYS = ("marker_robot_source", "marker_robot_msg_type", "marker_robot_tf_parent", "marker_robot_tf_child",
              "tracker_source", "tracker_msg_type", "tracker_tf_parent", "tracker_tf_child", "marker_flange_frame",
              "tool_frame", "noise_rot_b_deg", "noise_trans_b_mm", "noise_rot_c_deg", "noise_trans_c_mm")


def robot_param(name: str) -> tuple[str, str] | None:
    """(robot, key) of a per-robot parameter name ``<robot>.<key>`` (`ROBOT_KEYS`), else None."""
    robot, dot, key = name.partition(".")
    return (robot, key) if dot and robot and key in ROBOT_KEYS else None


def spec_of(name: str) -> ParamSpec | None:
    """The spec of parameter ``name``: a table entry, or a per-robot ``<robot>.<key>`` (the
    spec of ``<key>`` under that name), else None."""
    spec = PARAMS_BY_NAME.get(name)
    if spec is not None:
        return spec
    got = robot_param(name)
    return None if got is None else dataclasses.replace(PARAMS_BY_NAME[got[1]], name=name)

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
    elif t is str and isinstance(value, str):
        return value, None
    return None, f"must be {_TYPE_WORD[t]}, got {type(value).__name__} {value!r}"


def check_value(spec: ParamSpec, value: Any) -> tuple[Any, str | None]:
    """(value converted to the spec's type, None), or (None, the one-line reason it is refused)."""
    v, reason = _coerce(spec, value)
    if reason:
        return None, reason
    if spec.choices is not None and v not in spec.choices:
        return None, f"must be one of {', '.join(spec.choices)}; got {v!r}"
    if spec.range is not None:
        lo, hi = spec.range
        if not (lo <= v <= hi):
            return None, f"must be in [{lo:g}, {hi:g}], got {v!r}"
    if spec.name.endswith(("_topic", "_tf_parent", "_tf_child")) and not v:
        return None, "must not be empty"
    if spec.name.endswith("_frame") and not v and spec.name != "y_parent_frame":
        return None, "must not be empty"
    if spec.name == "y_parent_transform" and v and _pose7(v) is None:
        return None, _pose7_reason(v)
    if spec.name == "list_samples_range" and v and sample_range(v) is None:
        return None, f"must be a slice of sample indices 'first:stop' ('-20:', '100:200'), got {v!r}"
    if spec.name == "calibration_name" and v and not _NAME.match(v):
        return None, (f"must be letters, digits, '_', '-' and '.' (not starting with '.' or '-'), got {v!r}")
    return v, None


_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_SLICE = re.compile(r"^\s*(-?\d+)?\s*:\s*(-?\d+)?\s*$")


def sample_range(text: str) -> slice | None:
    """The slice of a list_samples_range value ('' = every sample), or None when it is not
    'first:stop' (either may be left out, negatives count from the newest)."""
    if not text.strip():
        return slice(None)
    got = _SLICE.match(text)
    if got is None:
        return None
    return slice(*(None if g is None else int(g) for g in got.groups()))


def _pose7(text: str) -> list[float] | None:
    """The 7 numbers of a 'x y z qx qy qz qw' text (commas allowed), or None."""
    try:
        v = [float(t) for t in text.replace(",", " ").split()]
    except ValueError:
        return None
    if len(v) != 7 or not all(math.isfinite(x) for x in v) or abs(math.sqrt(sum(x * x for x in v[3:])) - 1) > 1e-3:
        return None
    return v


def _pose7_reason(text: str) -> str | None:
    return None if _pose7(text) is not None else (
        f"must be 'x y z qx qy qz qw' (7 finite numbers, a unit quaternion), got {text!r}")


def parse_pose7(text: str) -> list[float]:
    """[x, y, z, qx, qy, qz, qw] of a valid y_parent_transform value."""
    v = _pose7(text)
    if v is None:
        raise ValueError(_pose7_reason(text))
    return v


def validate_param(name: str, value: Any) -> str | None:
    """Why `value` is refused for parameter `name` (one line), or None when it is fine.

    Checks only this parameter (type, range, choices, run-time changeability is the node's
    business). Cross-parameter rules are checked by `Settings.from_params`.
    """
    spec = spec_of(name)
    if spec is None:
        return f"unknown parameter '{name}'"
    _, reason = check_value(spec, value)
    return reason


def suggest(key: str) -> str:
    """" (did you mean 'name'?)" for the parameter closest to a misspelt `key`, else ""."""
    robot, dot, _ = key.partition(".")
    names = [f"{robot}.{k}" for k in ROBOT_KEYS] if dot else PARAMS_BY_NAME
    close = difflib.get_close_matches(key, names, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def yaml_scalar(value: Any) -> str:
    """`value` as a YAML scalar that both PyYAML and rcl read back as the same type and value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        # ROS refuses 10 for a double, and YAML 1.1 (PyYAML) reads 1e-05 as a string: keep a '.'.
        text = repr(value)
        if math.isfinite(value) and "." not in text:
            mantissa, _, exponent = text.partition("e")
            text = f"{mantissa}.0" + (f"e{exponent}" if exponent else "")
        return text
    if isinstance(value, int):
        return str(value)
    string: str = value  # a string parameter's value
    return '"' + string.replace("\\", "\\\\").replace('"', '\\"') + '"'


def params_yaml() -> str:
    """The text of config/calibration.yaml: every parameter, its default and its documentation."""
    lines = [
        "# Parameters of node axbycz_calibration (generated from axbycz_calib/data/param_table.py; a",
        "# test checks this file lists exactly those parameters with their defaults).",
        "# Used by the live node:  ros2 run axbycz_calib calibration_node --ros-args "
        "--params-file config/calibration.yaml",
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
        lines.append(f"    {p.name}: {yaml_scalar(p.default)}")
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
        default = yaml_scalar(p.default)
        rows.append(
            f"| `{p.name}` | {_TYPE_NAME[p.type]} | `{default}` | {allowed} | "
            f"{'yes' if p.dynamic else 'no'} | {cell(p.description)} |"
        )
    return "\n".join(rows) + "\n"


_TYPE_NAME = {str: "string", int: "integer", float: "double", bool: "bool"}
