"""The marker robots of a cell in the data path: their names, streams and one Pipeline each.

Owns the names of a cell's marker robots (`marker_robot_names`: the params' own robot,
``marker_robot``, then the ``marker_robots`` parameter's, checked), each extra robot's
streams (`robot_streams`: the names `axbycz_simulate --marker-robots` gives) and Settings
(`robot_settings`: the params with that robot's flange and tracker topics and base frame),
and `CellPipelines`: a `Pipeline` per extra robot, each fed A and its own B and C, whose
samples and the params' own Pipeline's are merged by moment (`cell_merge.merge_pairs`).
The live node and the offline replay (`apps.offline_cell`) run these same Pipelines, so
identical streams give identical cell samples.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from axbycz_calib.core.errors import InputError
from axbycz_calib.data.cell_merge import merge_pairs
from axbycz_calib.data.cell_store import CellSamples
from axbycz_calib.data.errors import ParamsError
from axbycz_calib.data.msgs import PoseInput, Transform
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline

__all__ = ["FIRST_ROBOT", "marker_robot_names", "cell_names", "robot_streams", "robot_settings", "cell_frames",
           "CellPipelines"]

#: The name of the params' own marker robot in a cell.
FIRST_ROBOT = "marker_robot"
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


def _specs(text: str) -> dict[str, tuple[str, ...]]:
    """name -> its overrides (flange topic, tracker topic, base frame; '' = the default) of
    ``marker_robots``: comma-separated ``name[:flange_topic[:tracker_topic[:base_frame]]]``."""
    out: dict[str, tuple[str, ...]] = {}
    for entry in (e.strip() for e in text.split(",")):
        if not entry:
            continue
        name, *fields = (f.strip() for f in entry.split(":"))
        if not _NAME.match(name):
            raise InputError(f"marker_robots: '{name}' is not a robot name (letters, digits, '_'; a letter first)")
        if len(fields) > 3:
            raise InputError(f"marker_robots: '{entry}': name[:flange_topic[:tracker_topic[:base_frame]]], "
                             f"got {len(fields) + 1} fields")
        if name in out or name == FIRST_ROBOT:
            raise InputError(f"marker_robots: {name} named twice ('{FIRST_ROBOT}' is the params' own robot)")
        out[name] = tuple(fields) + ("",) * (3 - len(fields))
    return out


def marker_robot_names(text: str) -> list[str]:
    """The cell's marker robots: `FIRST_ROBOT`, then the robots ``text`` (parameter
    ``marker_robots``) names; InputError (one line) for a name that cannot be a topic
    name, one given twice, or an entry with too many fields."""
    return [FIRST_ROBOT, *_specs(text)]


def robot_streams(name: str, text: str = "") -> tuple[str, str, str]:
    """An extra marker robot's flange topic, tracker topic and base frame: those ``text``
    (parameter ``marker_robots``) gives it, else /<name>/flange_pose,
    /tracker/<name>/marker_pose, <name>_base."""
    given = _specs(text).get(name, ("", "", ""))
    defaults = (f"/{name}/flange_pose", f"/tracker/{name}/marker_pose", f"{name}_base")
    c, b, base = (g or d for g, d in zip(given, defaults))
    return c, b, base


def cell_names(settings: Settings) -> list[str]:
    """`marker_robot_names` of the settings' ``marker_robots``, after checking that every
    per-robot parameter ``<robot>.<key>`` names one of the extra robots and that each one's
    streams and frames fit (`robot_settings`); InputError (one line) otherwise."""
    names = marker_robot_names(settings.marker_robots)
    for robot, own in settings.robot_params.items():
        if robot not in names[1:]:
            raise InputError(f"{robot}.{next(iter(own))}: '{robot}' is not one of marker_robots ("
                             + (", ".join(names[1:]) or "none") + ")")
    for name in names[1:]:
        robot_settings(settings, name)
    return names


def robot_settings(settings: Settings, name: str) -> Settings:
    """The params of the pair (sensor robot, extra marker robot ``name``): its own flange
    and tracker topics and base frame (`robot_streams`), its per-robot parameters
    ``<name>.<key>`` (a stream's source defaults to the params' own robot's; its tf chain to
    ``<name>_base`` -> ``<name>_flange`` and tracker_tf_parent -> ``<name>_marker_tracked``;
    its flange and tool frames to ``<name>_flange``, ``<name>_marker``, or the chain's ends
    when from tf), no samples file of its own. InputError (one line, naming the robot) when
    they do not fit."""
    topic_c, topic_b, base = robot_streams(name, settings.marker_robots)
    given = _specs(settings.marker_robots).get(name, ("", "", ""))[2]
    own = dict(settings.robot_params.get(name, {}))
    values = {p: v for p, v in settings.as_params().items() if "." not in p}
    src_c = own.get("marker_robot_source", settings.marker_robot_source)
    parent_c = own.get("marker_robot_tf_parent", base)
    child_c = own.get("marker_robot_tf_child", f"{name}_flange")
    values.update(
        marker_robot_pose_topic=topic_c, tracker_pose_topic=topic_b,
        marker_base_frame=parent_c if src_c == "tf" and not given else base,
        marker_flange_frame=own.get("marker_flange_frame", child_c if src_c == "tf" else f"{name}_flange"),
        tool_frame=own.get("tool_frame", f"{name}_marker"),
        marker_robot_source=src_c, marker_robot_tf_parent=parent_c, marker_robot_tf_child=child_c,
        tracker_source=own.get("tracker_source", settings.tracker_source),
        tracker_tf_parent=own.get("tracker_tf_parent", settings.tracker_tf_parent),
        tracker_tf_child=own.get("tracker_tf_child", f"{name}_marker_tracked"),
        samples_file="", resume=False, marker_robot_frame_id="", candidate_poses_file="", marker_robots="",
        output_file="", calibration_name="")
    try:
        return Settings.from_params(values, source=f"marker robot {name}")
    except ParamsError as exc:
        raise InputError(str(exc)) from None


def cell_frames(settings: Settings) -> dict[str, dict[str, str]]:
    """Every robot's own frames for the cell result: the params' marker robot's, and each
    extra robot's of `robot_settings`."""
    keys = ("marker_base_frame", "marker_flange_frame", "tool_frame")
    names = marker_robot_names(settings.marker_robots)
    pairs = [settings, *(robot_settings(settings, n) for n in names[1:])]
    return {n: {k: getattr(s, k) for k in keys} for n, s in zip(names, pairs)}


class CellPipelines:
    """A Pipeline per extra marker robot (``names[1:]``) beside ``first``, the params' own."""

    def __init__(self, settings: Settings, names: Sequence[str], first: Pipeline) -> None:
        self.names = list(names)
        self.first = first
        self.settings = settings
        self.extra = [Pipeline(robot_settings(settings, n), label=n) for n in self.names[1:]]

    def add_pose(self, robot: int, stream: str, pose: PoseInput | None) -> None:
        """A pose of extra robot ``robot`` (1-based: robot 0 is `first`'s); A goes to all."""
        if stream == "A":
            for p in self.extra:
                p.add_pose("A", pose)
        else:
            self.extra[robot - 1].add_pose(stream, pose)

    @property
    def tf(self) -> bool:
        """Whether an extra robot has a stream from tf (`add_tf` then wanted)."""
        return any(p.tf is not None for p in self.extra)

    def add_tf(self, transforms: Sequence[Transform], static: bool = False) -> None:
        """One /tf (static: /tf_static) message for every extra robot with a stream from tf."""
        for p in self.extra:
            p.add_tf(transforms, static)

    def samples(self) -> CellSamples:
        """Every robot's samples so far, merged by moment (`cell_merge.merge_pairs`)."""
        pairs = [self.first.samples(), *(p.samples() for p in self.extra)]
        return merge_pairs(pairs, self.names, self.settings.settle_time)

    def suggest(self) -> tuple[bool, str]:
        """``~/suggest`` of the cell: every robot's latest hint, named (success: one has one)."""
        guides = [p.guidance() for p in (self.first, *self.extra)]
        return any(g is not None for g in guides), "; ".join(
            f"{n}: {g.hint if g is not None else 'capture a first sample'}" for n, g in zip(self.names, guides))

    def reset(self) -> None:
        for p in self.extra:
            p.reset()
