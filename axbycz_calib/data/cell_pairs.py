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
from axbycz_calib.data.msgs import PoseInput
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline

__all__ = ["FIRST_ROBOT", "marker_robot_names", "robot_streams", "robot_settings", "cell_frames",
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


def robot_settings(settings: Settings, name: str) -> Settings:
    """The params of the pair (sensor robot, extra marker robot ``name``): its own flange
    and tracker topics and base frame, no samples file of its own."""
    topic_c, topic_b, base = robot_streams(name, settings.marker_robots)
    return settings.replace(marker_robot_pose_topic=topic_c, tracker_pose_topic=topic_b, marker_base_frame=base,
                            samples_file="", resume=False, marker_robot_frame_id="", candidate_poses_file="")


def cell_frames(settings: Settings) -> dict[str, dict[str, str]]:
    """The robots' own frames for the cell result: the params' marker robot's, and each
    extra robot's base frame (`robot_streams`; its flange and marker frames: the defaults)."""
    frames = {FIRST_ROBOT: {k: getattr(settings, k) for k in ("marker_base_frame", "marker_flange_frame",
                                                              "tool_frame")}}
    for name in marker_robot_names(settings.marker_robots)[1:]:
        frames[name] = {"marker_base_frame": robot_streams(name, settings.marker_robots)[2]}
    return frames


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
