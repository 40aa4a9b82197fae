"""Simulated recordings of a cell: the sensor robot and N marker robots (PUMA 560 arms).

Owns the extra marker robots of ``axbycz_simulate --marker-robots N``: their names,
topics and frames (`CellRobot`; robot 0 is today's marker robot with today's topics and
frames), their per-configuration joint configurations, and each one's `streams.Plan`
built on the sensor robot's: the same timeline (every robot moves, settles and dwells
together, so a dwell is one sample of every robot), the same sensor arm motion and
errors (with ``robot_error="kinematic"`` the same PUMA 560 error field, at each
arm's own joints), and per extra robot its own joint targets, settle vibration, Table II errors of
its flange (C) and tracker (B) streams, jitter and dropouts (independent; the burst model
and gross outliers are the first robot's only). At a fraction ``out_of_view`` of the
configurations an extra robot's marker is put out of the tracker's view for the whole
dwell (the tracker then publishes nothing for it: a sample where it is not observed);
at the others it is in view at the dwell.

`write_cell_bag` writes every stream into one rosbag2 bag: A, B, C on today's topics,
each extra robot's C on ``/<name>/flange_pose`` (frame ``<name>_base``) and its B on
``/tracker/<name>/marker_pose`` (frame the tracker's); with ``tf`` every stream as
robot_state_publisher-style trees on /tf instead (`cell_tf_payloads`), the fixed links on
/tf_static. Dwell scenario only.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.residuals import b_from
from axbycz_calib.io.bag_writer import BagWriter, _qos_static
from axbycz_calib.io.cdr import TF_MESSAGE, encode_pose_stamped_array
from axbycz_calib.sim.cell import cell_truth
from axbycz_calib.sim.paper import in_view
from axbycz_calib.sim.puma import PUMA560_QLIM, puma560_fk
from axbycz_calib.sim.settings import StreamSettings
from axbycz_calib.sim.streams import Plan, StreamArrays, error_draw, generate, make_plan
from axbycz_calib.sim.tf_tree import MARKER_FRAME, static_message, tf_payloads

__all__ = ["CellRobot", "cell_robots", "robot_plans", "cell_streams", "encode_cell", "write_cell_bag",
           "tracked_frame", "cell_tf_payloads", "cell_static_message",
           "MAX_MARKER_ROBOTS"]

#: `sim.cell` has the truth of this many marker robots.
MAX_MARKER_ROBOTS = 4


@dataclass(frozen=True)
class CellRobot:
    """A marker robot of the simulated cell: its name, flange (C) and tracker (B) topics,
    its base / flange / tool frames, and its true Y, Z."""

    name: str
    topic_c: str
    topic_b: str
    frames: dict[str, str]
    Y: np.ndarray
    Z: np.ndarray


def cell_robots(settings: StreamSettings, n: int) -> list[CellRobot]:
    """The ``n`` marker robots: robot 0 is the settings' (today's topics, frames, truth),
    robot k >= 1 ``marker_robot_<k>`` with the `sim.cell` truth of robot k."""
    if not 1 <= n <= MAX_MARKER_ROBOTS:
        raise InputError(f"--marker-robots {n}: the simulated cell has 1 to {MAX_MARKER_ROBOTS} marker robots")
    _, Ys, Zs = cell_truth(n)
    s = settings
    out = [CellRobot("marker_robot", s.topics["C"], s.topics["B"],
                     {k: s.frames[k] for k in ("marker_base_frame", "marker_flange_frame", "tool_frame")},
                     np.asarray(s.truth[1], dtype=float), np.asarray(s.truth[2], dtype=float))]
    for k in range(1, n):
        name = f"marker_robot_{k}"
        out.append(CellRobot(name, f"/{name}/flange_pose", f"/tracker/{name}/marker_pose",
                             {"marker_base_frame": f"{name}_base", "marker_flange_frame": f"{name}_flange",
                              "tool_frame": f"{name}_marker"}, Ys[k], Zs[k]))
    return out


def _targets(rng: np.random.Generator, A: np.ndarray, X: np.ndarray, Y: np.ndarray, Z: np.ndarray,
             settings: StreamSettings, out: np.ndarray, tries: int = 2048) -> np.ndarray:
    """Joint configurations (n, 6) of a marker robot, one per sensor pose A (n, 4, 4): in
    the tracker's view, or out of it where ``out`` (n,) is true (the first of ``tries``
    draws; a sensor pose at which no draw puts the marker in view gets one out of view)."""
    n = A.shape[0]
    lo, span = PUMA560_QLIM[:, 0], PUMA560_QLIM[:, 1] - PUMA560_QLIM[:, 0]
    q = lo + span * rng.random((n, tries, 6))
    seen = in_view(b_from(A[:, None], puma560_fk(q.reshape(-1, 6)).reshape(n, tries, 4, 4), X, Y, Z), settings.view)
    want = seen != out[:, None]
    none = ~want.any(axis=1)
    want[none] = ~seen[none]
    return q[np.arange(n), np.argmax(want, axis=1)]


def robot_plans(settings: StreamSettings, n: int, out_of_view: float) -> tuple[list[Plan], list[CellRobot]]:
    """The plan of every marker robot (robot 0's is `streams.make_plan`'s) and the robots."""
    if settings.scenario != "dwell":
        raise InputError("--marker-robots: the cell simulator has the dwell scenario only")
    if not 0.0 <= out_of_view < 1.0:
        raise InputError(f"--out-of-view {out_of_view}: a fraction in [0, 1)")
    robots = cell_robots(settings, n)
    base = make_plan(settings)
    plans = [base]
    X = np.asarray(settings.truth[0], dtype=float)
    A = puma560_fk(base.q["A"])
    lv = base.settings.noise
    for k in range(1, n):
        r = robots[k]
        rng = np.random.default_rng([base.seed, 100 + k])
        out = np.zeros(base.n, dtype=bool)
        out[rng.permutation(base.n)[: int(round(out_of_view * base.n))]] = True
        qc = _targets(rng, A, X, r.Y, r.Z, base.settings, out)
        err_rot, err_trans = dict(base.err_rot), dict(base.err_trans)
        amps = {"B": (0.0, 0.0), "C": (0.0, 0.0)} if lv is None else \
            {"B": (lv.rot_b, lv.trans_b), "C": (lv.rot_c, lv.trans_c)}
        for key in ("B", "C"):
            err_rot[key], err_trans[key] = error_draw(rng, base.n, *amps[key], base.settings.gaussian)
        d = rng.standard_normal((base.n, 6))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d[0] = 0.0
        s = replace(base.settings, truth=(X, r.Y, r.Z), outliers=0.0)
        plans.append(replace(
            base, settings=s, seed=int(rng.integers(2**62)), q={"A": base.q["A"], "C": qc},
            settle_dir={"A": base.settle_dir["A"], "C": d * s.settle_amplitude}, err_rot=err_rot,
            err_trans=err_trans, outlier=np.zeros(base.n, dtype=bool), dropout_edges=None))
    return plans, robots


def cell_streams(settings: StreamSettings, n: int, out_of_view: float = 0.2
                 ) -> tuple[list[Plan], list[CellRobot], list[tuple[str, str, StreamArrays]]]:
    """Simulate the cell: the plans, the robots and every stream as (topic, frame, arrays):
    A, then per robot its C and B (stamps relative to the recording's start)."""
    plans, robots = robot_plans(settings, n, out_of_view)
    s = plans[0].settings
    streams: list[tuple[str, str, StreamArrays]] = []
    for k, plan in enumerate(plans):
        _, st, _ = generate(plan)
        if k == 0:
            streams.append((s.topics["A"], s.frame_id("A"), st["A"]))
        streams.append((robots[k].topic_c, robots[k].frames["marker_base_frame"], st["C"]))
        streams.append((robots[k].topic_b, s.frame_id("B"), st["B"]))
    return plans, robots, streams


def tracked_frame(robot: CellRobot, k: int) -> str:
    """The tracked marker frame of robot ``k`` in the trees (``--tf``): today's
    ``marker_tracked`` for robot 0, ``<name>_marker_tracked`` for the others."""
    return MARKER_FRAME if k == 0 else f"{robot.name}_{MARKER_FRAME}"


def _tf_settings(plan: Plan, robot: CellRobot) -> StreamSettings:
    """The plan's settings with the robot's own frames (its arm's base and flange in the tree)."""
    return replace(plan.settings, frames={**plan.settings.frames, **robot.frames})


def cell_tf_payloads(plans: list[Plan], robots: list[CellRobot], streams: list[tuple[str, str, StreamArrays]],
                     start_ns: int) -> list[np.ndarray]:
    """The streams of `cell_streams` (A, then per robot C, B) as robot_state_publisher-style
    /tf messages (`sim.tf_tree`): robot 0's arm links ``marker_*`` as today, robot k's
    ``<name>_base_link``, ``<name>_link1..6`` between ``<name>_base`` and ``<name>_flange``,
    its marker ``tracker -> <name>_marker_tracked``; (n, size) uint8 arrays in that order."""
    arrays = [a for _, _, a in streams]
    out: list[np.ndarray] = []
    for k, (plan, robot) in enumerate(zip(plans, robots)):
        st = {"A": arrays[0], "C": arrays[1 + 2 * k], "B": arrays[2 + 2 * k]}
        out += tf_payloads(plan, st, _tf_settings(plan, robot), start_ns, "ACB" if k == 0 else "CB",
                           None if k == 0 else robot.name, tracked_frame(robot, k))
    return out


def cell_static_message(plans: list[Plan], robots: list[CellRobot], stamp_ns: int) -> bytes:
    """The one /tf_static message of the cell's trees: every arm's fixed base and flange links."""
    return static_message(plans[0].settings, stamp_ns,
                          [(_tf_settings(p, r), r.name) for p, r in zip(plans[1:], robots[1:])])


def encode_cell(streams: list[tuple[str, str, StreamArrays]], start_ns: int,
                tf: tuple[list[Plan], list[CellRobot]] | None = None
                ) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
    """The streams' CDR rows (one (n, size) array per stream) with stamps from ``start_ns``,
    and the merged log order: log times (ns after the start), stream index, row index.
    ``tf``: (plans, robots): the rows are the trees' /tf messages (`cell_tf_payloads`)."""
    payloads = (cell_tf_payloads(*tf, streams, start_ns) if tf is not None else
                [encode_pose_stamped_array(a.stamp_ns + start_ns, frame, a.position, a.quaternion)
                 for _, frame, a in streams])
    log = np.concatenate([a.log_ns for _, _, a in streams])
    sid = np.concatenate([np.full(len(a), i, dtype=np.int64) for i, (_, _, a) in enumerate(streams)])
    idx = np.concatenate([np.arange(len(a), dtype=np.int64) for _, _, a in streams])
    order = np.argsort(log, kind="stable")
    return payloads, log[order], sid[order], idx[order]


def write_cell_bag(
    path: str | os.PathLike[str], settings: StreamSettings, n: int, out_of_view: float = 0.2,
    storage: str | None = None, overwrite: bool = False, tf: bool = False,
) -> tuple[list[Plan], list[CellRobot], Path, dict[str, int]]:
    """Simulate the cell and write every stream into one bag (in memory: the sizes of a
    calibration session); ``tf``: as trees on /tf (`cell_tf_payloads`) after one
    /tf_static message. Returns the plans, the robots, the bag's path and the messages per
    topic (per stream's topic name also with ``tf``: what each tree stands for)."""
    plans, robots, streams = cell_streams(settings, n, out_of_view)
    start_ns = int(round(plans[0].settings.start_time * 1e9))
    rec = BagWriter(path, storage, overwrite=overwrite)
    try:
        payloads, log, sid, idx = encode_cell(streams, start_ns, (plans, robots) if tf else None)
        if tf:
            rec.write(rec.connection("/tf_static", TF_MESSAGE, qos=_qos_static()), start_ns - 1,
                      cell_static_message(plans, robots, start_ns))
            conn = rec.connection("/tf", TF_MESSAGE)
            for t, si, ix in zip((log + start_ns).tolist(), sid.tolist(), idx.tolist()):  # one connection
                rec.write(conn, t, payloads[si][ix].tobytes())
        else:
            connections = [rec.connection(topic) for topic, _, _ in streams]
            rec.write_many(connections, log + start_ns, sid, idx, payloads)
        out = rec.close()
    except BaseException:
        rec.abort()
        raise
    return plans, robots, out, {topic: len(a) for topic, _, a in streams}
