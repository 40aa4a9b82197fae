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
import re
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml

from axbycz_calib.core.residuals import NoiseModel
from axbycz_calib.data.errors import ParamsError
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
    robot_param,
    sample_range,
    spec_of,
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
    "read_params_file",
    "check_params_files",
    "launch_params_file",
    "params_files_in",
    "user_path",
    "node_fqn",
    "section_applies",
    "ros_home",
    "data_dir",
    "ParamsError",
    "write_params_file",
    "params_yaml",
    "params_markdown",
    "solver_kwargs",
    "ransac_kwargs",
    "noise_model",
    "parse_pose7",
    "sample_range",
    "robot_param",
    "spec_of",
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
    marker_robots: str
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
    time_offset: float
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
    noise_point_b_mm: float
    min_samples: int
    max_samples: int
    samples_file: str
    resume: bool
    output_file: str
    publish_tf: bool
    diagnostics_period: float
    # guidance while collecting
    target_sigma_deg: float
    target_sigma_mm: float
    auto_calibrate: bool
    candidate_poses_file: str
    list_samples_range: str
    # drift watch
    drift_watch: bool
    watch_result: str
    drift_action: str
    calibration_name: str
    y_parent_frame: str
    y_parent_transform: str
    # per-stream sources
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
    tracker_type: str
    #: A cell's per-robot parameters ``<robot>.<key>`` (`param_table.ROBOT_KEYS`): robot ->
    #: key -> value (`data.cell_pairs.robot_settings` applies them).
    robot_params: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)

    @classmethod
    def from_params(cls, params: Mapping[str, Any] | None = None, *, source: str = "parameters",
                    node_name: str = NODE_NAME) -> Settings:
        """Defaults overridden by `params`; raises ParamsError naming key and reason.

        `source` (a file name, "parameters") prefixes the message. Where a stream comes from
        tf, the output frames it determines follow its chain ends (`_frames_from_chains`);
        a relative samples_file or output_file is under `data_dir` of calibration_name (of
        `node_name` when that is empty).
        """
        values: dict[str, Any] = {p.name: p.default for p in PARAMS}
        robots: dict[str, dict[str, Any]] = {}
        for key, value in (params or {}).items():
            spec = spec_of(key)
            if spec is None:
                if key in ROS_BUILTIN_PARAMS:
                    continue
                raise ParamsError(f"{source}: unknown parameter '{key}'{suggest(key)}")
            v, reason = check_value(spec, value)
            if reason:
                raise ParamsError(f"{source}: parameter '{key}' {reason}")
            got = robot_param(key)
            if got is None:
                values[key] = v
            else:
                robots.setdefault(got[0], {})[got[1]] = v
        names = _noise_names(values["tracker_type"])
        noise = [values[n] for n in names]
        if any(noise) and not all(noise):
            zero = [n for n in names if not values[n]]
            rule = ("all five or none (tracker_type point: noise_point_b_mm is the tracker's, "
                    "noise_rot_b_deg and noise_trans_b_mm are not used)" if len(names) == 5 else "all six or none")
            raise ParamsError(f"{source}: noise sigmas must be given {rule} (0 = unknown); zero: {', '.join(zero)}")
        if values["estimate_time_offset"] and values["method"] != "joint":
            # the offset is a 19th unknown of the joint maximum-likelihood fit
            raise ParamsError(
                f"{source}: estimate_time_offset needs method 'joint' (the offset is an unknown "
                f"of the joint fit), method is '{values['method']}'"
            )
        for key in ("sensor_robot", "marker_robot", "tracker"):
            if values[f"{key}_source"] == "tf" and values[f"{key}_tf_parent"] == values[f"{key}_tf_child"]:
                raise ParamsError(f"{source}: {key}_tf_parent and {key}_tf_child are both "
                                  f"'{values[f'{key}_tf_child']}': a pose needs two frames")
        _frames_from_chains(values, source)
        for key in ("samples_file", "output_file"):
            if values[key]:
                values[key] = str(data_dir(values["calibration_name"] or node_name) / os.path.expanduser(values[key]))
        return cls(**values, robot_params=robots)

    def replace(self, **changes: Any) -> Settings:
        """A copy with `changes` applied and validated (the node's run-time sets)."""
        return Settings.from_params({**self.as_params(), **changes})

    def as_params(self) -> dict[str, Any]:
        """Parameter name -> value, in PARAMS order, then the per-robot ``<robot>.<key>``."""
        out = {p.name: getattr(self, p.name) for p in PARAMS}
        out.update({f"{robot}.{k}": v for robot, own in self.robot_params.items() for k, v in own.items()})
        return out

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

    # sources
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
        tracker = "PointStamped" if self.tracker_type == "point" else self.tracker_msg_type
        return {"A": self.sensor_robot_msg_type, "B": tracker, "C": self.marker_robot_msg_type}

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
#: A point tracker's: the robots' four and the tracker's point sigma (no tracker rotation).
_POINT_NOISE_NAMES = ("noise_rot_a_deg", "noise_trans_a_mm", "noise_point_b_mm", "noise_rot_c_deg",
                      "noise_trans_c_mm")


def _noise_names(tracker_type: str) -> tuple[str, ...]:
    """The noise parameters a tracker of `tracker_type` needs, all given or none."""
    return _POINT_NOISE_NAMES if tracker_type == "point" else _NOISE_NAMES


#: Output frame -> (stream key, end of its tf chain) it must be: Y = T_sensorbase_markerbase,
#: X = T_hand_eye, Z = T_flange_tool (tool_frame is published under a name of its own).
_CHAIN_FRAMES = {
    "sensor_base_frame": ("sensor_robot", "parent"), "sensor_hand_frame": ("sensor_robot", "child"),
    "marker_base_frame": ("marker_robot", "parent"), "marker_flange_frame": ("marker_robot", "child"),
    "eye_frame": ("tracker", "parent"),
}


def _frames_from_chains(values: dict[str, Any], source: str) -> None:
    """Each output frame left at its default, where its stream comes from tf, becomes the
    chain end it stands for; one set to another name is refused (X, Y, Z would be published
    on frames that exist nowhere)."""
    for frame, (key, end) in _CHAIN_FRAMES.items():
        if values[f"{key}_source"] != "tf":
            continue
        chain_end = values[f"{key}_tf_{end}"]
        if values[frame] == PARAMS_BY_NAME[frame].default:
            values[frame] = chain_end
        elif values[frame] != chain_end:
            raise ParamsError(f"{source}: {frame} '{values[frame]}' contradicts {key}_tf_{end} '{chain_end}' "
                              f"({key}_source is tf): leave {frame} unset or make them equal")


def ros_home(env: Mapping[str, str] | None = None) -> Path:
    """$ROS_HOME, else ~/.ros (what ROS itself uses)."""
    env = os.environ if env is None else env
    home = env.get("ROS_HOME")
    return Path(home).expanduser() if home else Path("~/.ros").expanduser()


def data_dir(name: str, env: Mapping[str, str] | None = None) -> Path:
    """Where the node keeps the files of calibration (or node) `name`: $ROS_HOME/axbycz_calib/<name>."""
    return ros_home(env) / "axbycz_calib" / name


def check_change(settings: Settings, changes: Mapping[str, Any]) -> str | None:
    """Why the node refuses a run-time set of `changes` (name -> value) to `settings`, in one
    line, or None when it may be applied: a name that is not a parameter, one that is read
    only while the node runs, a bad value, or a cross-parameter rule. ROS built-ins pass, and
    so do rclpy's read-only ``qos_overrides.*`` (declared when a subscription is made, which
    may be after the start: a stream whose type is found from its publisher)."""
    ours = {}
    for name, value in changes.items():
        if name in ROS_BUILTIN_PARAMS or name.startswith("qos_overrides."):
            continue
        spec = spec_of(name)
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
        except ParamsError as exc:
            return str(exc)
    return None


def noise_model(settings: Settings) -> NoiseModel | None:
    """`core.residuals.NoiseModel` in rad and m from the sigmas of `_noise_names` (a point
    tracker's: its point sigma as ``point_b``), or None when they are all 0."""
    if not any(getattr(settings, n) for n in _noise_names(settings.tracker_type)):
        return None
    r = math.radians
    point = settings.tracker_type == "point"
    return NoiseModel(
        r(settings.noise_rot_a_deg), settings.noise_trans_a_mm * 1e-3,
        r(settings.noise_rot_b_deg), settings.noise_trans_b_mm * 1e-3,
        r(settings.noise_rot_c_deg), settings.noise_trans_c_mm * 1e-3,
        point_b=settings.noise_point_b_mm * 1e-3 if point else None,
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

#: The node's fully qualified name in the root namespace.
ROOT_FQN = "/" + NODE_NAME
#: First line of a params file `launch_params_file` wrote in place of the user's: it names theirs.
COPY_MARK = "# axbycz_calib: the params file given was "


def node_fqn(namespace: str = "", name: str = NODE_NAME) -> str:
    """'/ns/name' of node `name` in `namespace` ('' or '/' = the root namespace)."""
    ns = namespace.strip().strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"


def _section_regex(key: str) -> re.Pattern[str]:
    """A params-file section name as rcl matches it against a node's fully qualified name:
    a leading '/' added, '/**' = any number of namespaces (none included), '/*' = one name."""
    k = key.strip()
    k = k if k.startswith("/") else "/" + k
    parts = re.split(r"(/\*\*|/\*)", k)
    return re.compile("".join({"/**": r"(/\w+)*", "/*": r"/\w+"}.get(s, re.escape(s)) for s in parts) + r"\Z")


def section_applies(key: str, fqn: str) -> bool:
    """Whether the section `key` of a params file sets parameters of node `fqn` (rcl's rule:
    the node's full name, '/**', '/**/name', '/ns/*', ...)."""
    return _section_regex(key).match(fqn) is not None


def _names_node(key: str, name: str) -> bool:
    """Whether section `key` names node `name` itself (its last part), not any node."""
    return key.strip().rstrip("/").split("/")[-1] == name


def _is_ros_param(name: str) -> bool:
    """A parameter ROS itself gives every node (use_sim_time, qos_overrides.<topic>..., also
    written nested: a key qos_overrides holding the topics)."""
    return name in ROS_BUILTIN_PARAMS or name == "qos_overrides" or name.startswith("qos_overrides.")


def user_path(path: str) -> str:
    """The params file a user gave for `path`: theirs when `path` is the copy
    `launch_params_file` made of it (its first line says so), else `path` itself."""
    try:
        with open(path, encoding="utf-8") as f:
            first = f.readline()
    except (OSError, UnicodeDecodeError):
        return path
    return first[len(COPY_MARK):].strip() if first.startswith(COPY_MARK) else path


def params_files_in(argv: list[str]) -> list[str]:
    """The files given with ``--params-file`` in a command line's ROS arguments, but for
    those launch_ros writes from a launch file's own parameter dicts (``launch_params_*``,
    sections ``/**``): not a file the user wrote or can fix."""
    return [argv[i + 1] for i, a in enumerate(argv[:-1])
            if a == "--params-file" and not os.path.basename(argv[i + 1]).startswith("launch_params_")]


def _sections(path: str, shown: str) -> dict[Any, Any]:
    doc = read_yaml(path, "params file", ParamsError)
    if not isinstance(doc, dict):
        raise ParamsError(f"{shown}: expected a mapping '{NODE_NAME}: ros__parameters: ...', "
                          f"got {type(doc).__name__}")
    for key, section in doc.items():
        if not isinstance(key, str):
            raise ParamsError(f"{shown}: section {key!r} is not a node name")
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ParamsError(f"{shown}: section '{key}' has no 'ros__parameters:' mapping")
        if not isinstance(section["ros__parameters"] or {}, dict):
            raise ParamsError(f"{shown}: '{key}: ros__parameters' must be a mapping")
    return doc


def _offline_fqn(doc: Mapping[str, Any], shown: str) -> str:
    """The node a file's sections are for when no namespace is given: the one node named
    axbycz_calibration it has a section of (the root one when none or only wildcards)."""
    named = sorted({node_fqn(k.strip().rstrip("/").rpartition("/")[0]) for k in doc
                    if _names_node(k, NODE_NAME) and "*" not in k})
    if len(named) > 1:
        raise ParamsError(f"{shown}: sections for {len(named)} nodes ({', '.join(named)}): say which one "
                          "with --namespace")
    return named[0] if named else ROOT_FQN


def read_params_file(path: str | os.PathLike[str], fqn: str | None = None) -> tuple[dict[str, Any], set[str], bool]:
    """(our parameters, other keys the file gives every node, whether any section applies)
    of params file `path` for node `fqn`, as rcl resolves it.

    The sections that apply to the node (`section_applies`) are merged in file order, a
    later one winning, as rcl does. In a section that names this node (its last part is
    axbycz_calibration) a key that is not a parameter of ours nor a ROS one is refused
    with the closest name; in a wildcard section (``/**``, ``/ns/*``) it belongs to other
    nodes and is returned in the second set; ROS' own parameters are left out of both.
    Bad values raise ParamsError naming the file (the user's, for a `launch_params_file`
    copy), the key and the reason. `fqn` None: the one node the file names (offline).
    """
    path = os.fspath(path)
    shown = user_path(path)
    doc = _sections(path, shown)
    return _resolve(doc, fqn or _offline_fqn(doc, shown), shown)


def _resolve(doc: Mapping[str, Any], fqn: str, shown: str,
             also: Sequence[str] = ()) -> tuple[dict[str, Any], set[str], bool]:
    """`read_params_file` of a checked document (`_sections`); the sections in `also` apply too."""
    name = fqn.rsplit("/", 1)[-1]
    out: dict[str, Any] = {}
    foreign: set[str] = set()
    applies = False
    for key, section in doc.items():
        if not (section_applies(key, fqn) or key in also):
            continue
        applies = True
        own = _names_node(key, name)
        for pname, value in _flat(section["ros__parameters"] or {}):
            spec = spec_of(pname)
            if spec is None:
                if _is_ros_param(pname):
                    continue
                if own:
                    raise ParamsError(f"{shown}: section '{key}': unknown parameter '{pname}'{suggest(pname)}")
                foreign.add(pname)
                continue
            v, reason = check_value(spec, value)
            if reason:
                raise ParamsError(f"{shown}: parameter '{pname}' {reason}")
            out[pname] = v
    return out, foreign, applies


def _flat(mapping: Mapping[Any, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """(name, value) of a ``ros__parameters`` mapping, nested mappings joined with '.' as rcl
    does (``arm2: {tracker_source: tf}`` is ``arm2.tracker_source``); ROS' own
    ``qos_overrides`` kept whole."""
    out: list[tuple[str, Any]] = []
    for k, v in mapping.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict) and not _is_ros_param(name):
            out += _flat(v, name + ".")
        else:
            out.append((name, v))
    return out


def no_section_warning(path: str, fqn: str) -> str:
    """The warning for a params file none of whose sections applies to node `fqn`."""
    doc = read_yaml(path, "params file", ParamsError)
    found = ", ".join(f"'{k}'" for k in doc) if isinstance(doc, dict) and doc else "none"
    return (f"{user_path(path)}: no section applies to node {fqn} (sections: {found}): none of its "
            f"parameters are used; name the node '{fqn}:' or '/**/{fqn.rsplit('/', 1)[-1]}:'")


def load_params_file(path: str | os.PathLike[str], fqn: str | None = None) -> dict[str, Any]:
    """Our parameters from a ROS 2 params file (``axbycz_calibration: ros__parameters:``) for
    node `fqn` (None: the one node the file names), resolved as rcl does (`read_params_file`).

    Returns only the keys the file sets (apply them with `Settings.from_params`), checked
    one by one and against the cross-parameter rules; ParamsError when no section applies.
    """
    path = os.fspath(path)
    out, _, applies = read_params_file(path, fqn)
    if not applies:
        raise ParamsError(no_section_warning(path, fqn or ROOT_FQN))
    Settings.from_params(out, source=user_path(path))  # cross-parameter rules, same message style
    return out


def check_params_files(paths: list[str], fqn: str) -> tuple[set[str], list[str]]:
    """What the node makes of the params files it was started with: (keys they give every
    node that are not ours: ignored, warnings: files with no section for `fqn`).
    ParamsError for an unknown key in this node's own section or a bad value."""
    foreign: set[str] = set()
    warnings = []
    for path in paths:
        _, other, applies = read_params_file(path, fqn)
        foreign |= other
        if not applies:
            warnings.append(no_section_warning(path, fqn))
    return foreign, warnings


def launch_params_file(path: str, namespace: str = "",
                       overrides: Mapping[str, Any] | None = None) -> tuple[str, Settings]:
    """(the params file to hand node axbycz_calibration in `namespace`, the settings it and
    `overrides` give) for launch files; ParamsError naming `path` (and its sections) when
    either is refused.

    In a namespace a root-namespace section (``axbycz_calibration:``, which rcl matches only
    in the root namespace) applies too: the node is handed a copy where it is
    ``/**/axbycz_calibration``, whose first line names `path` (`user_path`)."""
    fqn = node_fqn(namespace)
    doc = _sections(path, path)
    root = [k for k in doc if k.strip() in (NODE_NAME, ROOT_FQN)] if fqn != ROOT_FQN else []
    values, _, _ = _resolve(doc, fqn, path, also=root)
    settings = Settings.from_params({**values, **(overrides or {})}, source=path)
    if root:
        doc = {(f"/**/{NODE_NAME}" if k in root else k): v for k, v in doc.items()}
        with tempfile.NamedTemporaryFile("w", prefix="axbycz_params_", suffix=".yaml", delete=False,
                                         encoding="utf-8") as out:
            out.write(f"{COPY_MARK}{os.path.abspath(path)}\n")
            yaml.safe_dump(doc, out, sort_keys=False)
        path = out.name
    return path, settings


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
