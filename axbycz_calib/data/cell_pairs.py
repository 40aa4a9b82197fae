"""The marker robots of a cell in the data path: their names, streams and one Pipeline each.

Owns the names of a cell's marker robots (`marker_robot_names`: the params' own robot,
``marker_robot``, then the ``marker_robots`` parameter's, checked; `cell_names` also checks
the per-robot parameters), each extra robot's streams (`robot_streams`: the names
`axbycz_simulate --marker-robots` gives) and Settings (`robot_settings`: the params with
that robot's flange and tracker topics, base frame and its ``<robot>.<key>`` parameters:
sources, tf chains, frames, B and C noise), the robots' noise models (`cell_noises`),
and `CellPipelines`: a `Pipeline` per extra robot, each fed A and its own B and C
(poses, or /tf messages for its tf streams; `CellIntake`: A from the node's own
subscription to every robot), whose samples and the params' own Pipeline's are merged by
moment (`cell_merge.merge_pairs`); and what the node's services answer over every robot
(`CellPipelines.capture`, `sample_lines`, `remove_last`, `status_values`, `markers`,
`suggest`, `auto_ready`). The live node and the offline
replay (`apps.offline_cell`) run these same Pipelines, so identical streams give identical
cell samples.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import replace
from typing import Any, cast

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.residuals import NoiseModel
from axbycz_calib.data.cell_merge import merge_groups, merge_pairs
from axbycz_calib.data.cell_store import CellSamples
from axbycz_calib.data.errors import ParamsError
from axbycz_calib.data.guidance import Guidance
from axbycz_calib.data.markers import MarkerSpec, sample_markers
from axbycz_calib.data.msgs import PoseInput, Transform
from axbycz_calib.data.params import Settings, noise_model
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.store import Samples

__all__ = ["FIRST_ROBOT", "marker_robot_names", "cell_names", "robot_streams", "robot_settings", "cell_noises",
           "cell_frames", "CellIntake", "CellPipelines"]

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
    when from tf; its B and C message types and noise to the params' own), no samples file
    of its own. InputError (one line, naming the robot) when they do not fit."""
    topic_c, topic_b, base = robot_streams(name, settings.marker_robots)
    given = _specs(settings.marker_robots).get(name, ("", "", ""))[2]
    own = settings.robot_params.get(name, {})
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
    values.update({k: v for k, v in own.items() if k.startswith("noise_") or k.endswith("_msg_type")})
    try:
        return Settings.from_params(values, source=f"marker robot {name}")
    except ParamsError as exc:
        raise InputError(str(exc)) from None


def cell_noises(settings: Settings, names: Sequence[str]) -> list[NoiseModel] | None:
    """The noise model of each robot of ``names`` (`params.noise_model`: A's the sensor
    robot's, B's and C's the robot's own ``<name>.noise_*``, else the params'), or None
    when no noise is given (the solve then estimates its scale). InputError (one line,
    naming the robot) when a robot's sigmas do not fit or a ``<robot>.<key>`` names no robot
    of ``names``."""
    for robot, keys in settings.robot_params.items():
        if robot not in names:
            raise InputError(f"{robot}.{next(iter(keys))}: '{robot}' is not one of the cell's marker robots ("
                             + ", ".join(names) + ")")
    models = [noise_model(settings if n not in settings.robot_params else robot_settings(settings, n))
              for n in names]  # all given or none: a robot's sigmas are all six or none, as the params'
    return None if models[0] is None else cast(list[NoiseModel], models)


def cell_frames(settings: Settings) -> dict[str, dict[str, str]]:
    """Every robot's own frames for the cell result: the params' marker robot's, and each
    extra robot's of `robot_settings`."""
    keys = ("marker_base_frame", "marker_flange_frame", "tool_frame")
    names = marker_robot_names(settings.marker_robots)
    pairs = [settings, *(robot_settings(settings, n) for n in names[1:])]
    return {n: {k: getattr(s, k) for k in keys} for n, s in zip(names, pairs)}


class CellIntake:
    """What the node's own subscriptions feed in a cell, as they feed a `Pipeline`: A into
    every robot's Pipeline, B, C and /tf into robot 0's (the extra robots' B, C and /tf
    come in through their own subscriptions)."""

    def __init__(self, first: Pipeline, extra: Sequence[Pipeline]) -> None:
        self._first = first
        self._all = [first, *extra]

    def add_pose(self, stream: str, pose: PoseInput | None) -> None:
        for p in self._all if stream == "A" else (self._first,):
            p.add_pose(stream, pose)

    def add_msg(self, stream: str, msg: Any) -> None:
        for p in self._all if stream == "A" else (self._first,):
            p.add_msg(stream, msg)

    def add_tf(self, transforms: Sequence[Transform], static: bool = False) -> None:
        self._first.add_tf(transforms, static)


class CellPipelines:
    """A Pipeline per extra marker robot (``names[1:]``) beside ``first``, the params' own."""

    def __init__(self, settings: Settings, names: Sequence[str], first: Pipeline) -> None:
        self.names = list(names)
        self.first = first
        self.settings = settings
        self.extra = [Pipeline(robot_settings(settings, n), label=n) for n in self.names[1:]]
        self._seen_b: dict[str, int] = {}  # robot -> its tracker poses at the last `status_values`
        self._shown: list[Guidance | None] | None = None  # the guidances `markers` last showed

    @property
    def intake(self) -> CellIntake:
        """Where the node's own subscriptions (robot 0's and A) go in a cell."""
        return CellIntake(self.first, self.extra)

    @property
    def tf(self) -> bool:
        """Whether an extra robot has a stream from tf (`add_tf` then wanted)."""
        return any(p.tf is not None for p in self.extra)

    def add_tf(self, transforms: Sequence[Transform], static: bool = False) -> None:
        """One /tf (static: /tf_static) message for every extra robot with a stream from tf."""
        for p in self.extra:
            p.add_tf(transforms, static)

    @property
    def pipelines(self) -> list[Pipeline]:
        """Every robot's Pipeline, robot 0 (`first`) first."""
        return [self.first, *self.extra]

    def samples(self) -> CellSamples:
        """Every robot's samples so far, merged by moment (`cell_merge.merge_pairs`)."""
        return merge_pairs([p.samples() for p in self.pipelines], self.names, self.settings.settle_time)

    def __len__(self) -> int:
        """The cell samples so far (moments)."""
        return len(self._moments()[1])

    def suggest(self) -> tuple[bool, str]:
        """``~/suggest`` of the cell: every robot's latest hint, named (success: one has one)."""
        guides = [p.guidance() for p in self.pipelines]
        return any(g is not None for g in guides), "; ".join(
            f"{n}: {g.hint if g is not None else 'capture a first sample'}" for n, g in zip(self.names, guides))

    def auto_ready(self) -> tuple[bool, str]:
        """``auto_calibrate`` of the cell: whether to solve now, and the line saying why not
        (which robots are not ready) or on what. Ready when at least one robot has samples
        and every robot that has been in view has ``min_samples`` and its own predicted
        sigmas below their targets (`Guidance.enough`); a robot never in view does not hold
        the others back (the solve names it)."""
        need = self.settings.min_samples
        ready, waiting, never = [], [], []
        for name, p in zip(self.names, self.pipelines):
            n, g = len(p), p.guidance()
            if n == 0:
                never.append(f"{name} never in view")
            elif n < need:
                waiting.append(f"{name} ({n} samples, min_samples {need})")
            elif g is None or not g.enough:
                waiting.append(f"{name} ({n} samples, a predicted sigma above its target)")
            else:
                ready.append(f"{name} ({n} samples)")
        tail = "".join(f"; {x}" for x in never)
        if ready and not waiting:
            return True, "every marker robot in view has its predicted sigmas below their targets: " + \
                ", ".join(ready) + tail
        return False, ("ready: " + ", ".join(ready) + "; " if ready else "") + "not ready: " + \
            ", ".join(waiting or ["no robot has samples"]) + tail

    # --- the node's services over every robot --------------------------------------------
    def capture(self) -> tuple[bool, str]:
        """``~/capture`` of the cell: a sample of every robot now (`Pipeline.capture`); a
        robot whose tracker pose is not there (out of view) is named with the reason.
        Success when robot 0 or any other was captured."""
        got = [p.capture() for p in self.pipelines]
        taken = [f"{n} sample {c.index}" for n, c in zip(self.names, got) if c.ok]
        missed = [f"{n} not captured ({c.reason or 'nothing to capture'})" for n, c in zip(self.names, got) if not c.ok]
        m = self.samples().A.shape[0]
        if not taken:
            return False, "not captured: " + "; ".join(missed) + f" ({m} cell samples so far)"
        return True, f"cell sample captured: {', '.join(taken)}" + "".join(f"; {x}" for x in missed) + \
            f" ({m} cell samples in total)"

    def _moments(self) -> tuple[list[Samples], list[dict[int, int]]]:
        pairs = [p.samples() for p in self.pipelines]
        return pairs, merge_groups(pairs, self.settings.settle_time)

    def sample_lines(self, page: slice = slice(None)) -> list[str]:
        """``~/list_samples`` of the cell: one line per cell sample of ``page``: its stamp and
        per robot its pair's sample and residual status at the running estimate, or not in view."""
        pairs, groups = self._moments()
        guides = [p.guidance() for p in self.pipelines]
        out = []
        for n in range(*page.indices(len(groups))):
            g = groups[n]
            k0 = min(g)
            parts = []
            for k, name in enumerate(self.names):
                if k not in g:
                    parts.append(f"{name} not in view")
                    continue
                gd = guides[k]
                fresh = gd is not None and gd.n == len(pairs[k]) and gd.rot_residuals is not None
                parts.append(f"{name} #{g[k]} {gd.status(g[k]) if fresh and gd is not None else 'n/a'}")
            out.append(f"{n}: t = {float(pairs[k0].stamps[g[k0]]):.3f} s, " + ", ".join(parts))
        return out

    def remove_last(self) -> tuple[bool, str]:
        """``~/remove_last`` of the cell: the newest cell sample, i.e. the newest sample of
        every robot in view at that moment (`Pipeline.remove_last`: a removal record in the
        samples file of robot 0). CalibrationError when a samples file cannot be written."""
        _, groups = self._moments()
        if not groups:
            return False, "no sample to remove"
        last = groups[-1]
        for k in sorted(last):
            self.pipelines[k].remove_last()
        left = len(groups) - 1
        return True, (f"removed cell sample {left}: " + ", ".join(f"{self.names[k]}'s sample {i}"
                                                               for k, i in sorted(last.items()))
                      + f"; {left} cell samples left")

    def status_values(self) -> list[tuple[str, str]]:
        """The ``/diagnostics`` lines of the cell, one per robot: its samples, at how many of
        the cell's it was in view, and whether its tracker pose is coming (in view) or not,
        with the tracker poses since the previous call."""
        pairs, groups = self._moments()
        out = []
        for k, (name, p) in enumerate(zip(self.names, self.pipelines)):
            n_b = p.counters()["messages.B"]
            new = n_b - self._seen_b.get(name, n_b)
            self._seen_b[name] = n_b
            seen = sum(k in g for g in groups)
            out.append((f"robot {name}", f"{len(pairs[k])} samples, in view at {seen} of {len(groups)} cell samples; "
                        f"tracker: {'in view' if new else 'NOT in view'} ({new} poses since the last report)"))
        return out

    def markers(self) -> list[MarkerSpec] | None:
        """``~/samples_markers`` of every robot (`markers.sample_markers`): robot 0's as for
        one robot, each other robot's flange axes and next motion in its own base frame,
        namespaced ``<robot>/...``; None when no robot's guidance changed since the last call."""
        guides = [p.guidance() for p in self.pipelines]
        if self._shown is not None and all(a is b for a, b in zip(guides, self._shown)):
            return None
        self._shown = guides
        s = self.settings
        out = sample_markers(self.first.samples(), guides[0], s.sensor_base_frame, s.marker_base_frame)
        for name, p, g in zip(self.names[1:], self.extra, guides[1:]):
            out += [replace(m, ns=f"{name}/{m.ns}") for m in sample_markers(p.samples(), g, s.sensor_base_frame,
                                                                             p.settings.marker_base_frame)
                    if m.ns not in ("", "sensor_hand")]
        return out

    def update_settings(self, settings: Settings) -> None:
        """A run-time parameter change, to every extra robot's Pipeline as to robot 0's (each
        with its own streams and frames, `robot_settings`)."""
        self.settings = settings
        for name, p in zip(self.names[1:], self.extra):
            p.update_settings(robot_settings(settings, name))

    def reset(self) -> None:
        for p in self.extra:
            p.reset()
