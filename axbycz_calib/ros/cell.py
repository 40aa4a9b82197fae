"""The node's cell: the extra marker robots of parameter ``marker_robots`` (wiring only).

Owns, when ``marker_robots`` names extra robots: the subscriptions of each one's flange
and tracker streams -- its topics, of the types robot 0's take (`ros.inputs.Inputs`, one
per robot), or /tf and /tf_static when its ``<robot>.*_source`` is tf
(`data.cell_pairs.robot_settings`) -- into `data.cell_pairs.CellPipelines` (a Pipeline
per extra robot beside the node's own; A from the node's own subscription, `intake`); the
cell's ``~/save`` (`save`: its samples and last result) and ``~/reset``; and the cell's
``~/calibrate`` job: the robots' samples merged by moment, one solve
(`data.cell_solve.solve_cell`, in the node's solve process), then X, every Y_k and Z_k on
``/tf_static`` (after the `HeardTree` check over all of them: no second parent, no loop)
and on the latched topics ``~/hand_eye``, ``~/<robot>/robot_robot``, ``~/<robot>/tool_flange``
(as `axbycz_publish` of a cell result), the cell result file at ``output_file``
(`io.cell_result`), the named calibration of ``calibration_name`` (`io.named`, the previous
kept as .prev) and the cell's samples (version 2, `data.cell_store`) beside
``samples_file`` as ``<stem>_cell.jsonl`` -- what ``axbycz_offline`` reads and writes for
the same cell. A robot not solved (never in view, fewer than ``min_samples``) is named in
the answer, which then fails; the others are still solved and put out.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from axbycz_calib.core.errors import (
    CalibrationError,
    ConvergenceError,
    DegenerateDataError,
    InputError,
    NotEnoughSamplesError,
    UsageError,
)
from axbycz_calib.data.cell_pairs import CellIntake, CellPipelines, cell_frames, cell_names
from axbycz_calib.data.cell_solve import solve_cell
from axbycz_calib.data.cell_store import write_cell_samples
from axbycz_calib.data.heard_tree import HeardTree
from axbycz_calib.data.msgs import tf_transforms_from_msg
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.solve_process import ProcessSolve
from axbycz_calib.io.cell_result import CellRecord, cell_record, write_cell_result
from axbycz_calib.io.named import store_named
from axbycz_calib.ros.inputs import TF_INPUT_DEPTH, TF_STATIC_QOS, Inputs
from axbycz_calib.ros.messages import pose_with_covariance, result_transforms, tf_transforms_of_raw
from axbycz_calib.ros.outputs import LATCHED, RESULT_TOPICS
from axbycz_calib.ros.solve import Answer

__all__ = ["CellNode"]

def _cell_samples(beside: str) -> Path:
    """The cell's samples file beside ``beside``: ``<stem>_cell.jsonl``."""
    p = Path(beside)
    return p.with_name(p.stem + "_cell.jsonl")


class CellNode:
    """The cell part of `node` (see the module docstring); `of` gives None for one robot."""

    @staticmethod
    def names_of(settings: Settings) -> list[str]:
        """The cell's marker robots (one: no cell); UsageError (one line) for a bad
        ``marker_robots`` or a cell the node cannot read. Before anything is opened."""
        try:
            names = cell_names(settings)
        except InputError as exc:
            raise UsageError(f"parameter {exc}") from None
        if len(names) > 1 and settings.tracker_type != "pose":
            raise UsageError("parameter marker_robots: a cell needs tracker_type pose")
        return names

    @classmethod
    def of(cls, node: Node, settings: Settings, names: list[str], pipeline: Pipeline, heard: HeardTree,
           tf_type: Any, solver: ProcessSolve) -> CellNode | None:
        """The cell of `names_of`'s robots; None for one robot (today's node)."""
        return cls(node, settings, names, pipeline, heard, tf_type, solver) if len(names) > 1 else None

    def __init__(self, node: Node, settings: Settings, names: list[str], pipeline: Pipeline, heard: HeardTree,
                 tf_type: Any, solver: ProcessSolve) -> None:
        self._node = node
        self._solver = solver
        self._heard = heard
        self._tf_type = tf_type
        self.cell = CellPipelines(settings, names, pipeline)
        reliability = (ReliabilityPolicy.RELIABLE if settings.qos_reliability == "reliable"
                       else ReliabilityPolicy.BEST_EFFORT)

        # each extra robot's flange and tracker topics as robot 0's (the types they take, "auto"
        # following the publisher's, a wrong one said naming the robot); A comes through
        # robot 0's subscription (`intake`)
        self._inputs = [Inputs(node, p, p.settings, heard, None, streams=("C", "B"), robot=n)
                        for n, p in zip(names[1:], self.cell.extra)]
        if self.cell.tf:  # an extra robot's stream from tf: /tf and /tf_static into its Pipeline
            if tf_type is None:
                raise UsageError("parameter marker_robots: a marker robot's stream comes from tf but tf2_msgs is "
                                 "not importable; in a pip venv build the overlay (make overlay; . tools/env.sh)")
            quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
            tf_qos = QoSProfile(depth=max(settings.qos_depth, TF_INPUT_DEPTH), history=HistoryPolicy.KEEP_LAST,
                                durability=DurabilityPolicy.VOLATILE, reliability=reliability)
            tf_group = MutuallyExclusiveCallbackGroup()
            node.create_subscription(tf_type, "/tf", self._on_tf_raw, tf_qos, callback_group=tf_group,
                                     event_callbacks=quiet, raw=True)
            node.create_subscription(tf_type, "/tf_static", self._on_tf_static, TF_STATIC_QOS,
                                     callback_group=tf_group, event_callbacks=quiet)
        node.get_logger().info("cell: marker robots " + ", ".join(names) + "; " + ", ".join(
            f"{n} C <- {p.settings.inputs['C']}, B <- {p.settings.inputs['B']}"
            for n, p in zip(names[1:], self.cell.extra)))
        self._pose_pubs: dict[str, Any] = {"X": node.create_publisher(PoseWithCovarianceStamped,
                                                                      f"~/{RESULT_TOPICS['X']}", LATCHED)}
        for name in names:
            for key in ("Y", "Z"):
                self._pose_pubs[f"{name}/{key}"] = node.create_publisher(
                    PoseWithCovarianceStamped, f"~/{name}/{RESULT_TOPICS[key]}", LATCHED)
        self._tf_pub = node.create_publisher(tf_type, "/tf_static", LATCHED) if tf_type is not None else None
        self.last_record: CellRecord | None = None  # for ~/save

    @property
    def intake(self) -> CellIntake:
        """What the node's own subscriptions feed (`ros.inputs.Inputs`): A to every robot."""
        return self.cell.intake

    def resubscribe(self) -> None:
        """The extra robots' "auto" topics whose publisher showed its type (between spins)."""
        for inputs in self._inputs:
            inputs.resubscribe()

    def _on_tf_raw(self, raw: bytes) -> None:
        transforms = tf_transforms_of_raw(raw, self._tf_type)
        if transforms is None:
            self._node.get_logger().warning("cell: an undecodable /tf message was dropped")
            return
        self.cell.add_tf(transforms)

    def _on_tf_static(self, msg: Any) -> None:
        self.cell.add_tf(tf_transforms_from_msg(msg), True)

    def reset(self) -> None:
        """~/reset: every robot's samples, and the last cell result with them."""
        self.cell.reset()
        self.last_record = None

    def save(self, s: Settings, samples_path: str | None) -> Answer:
        """``~/save`` of the cell: the cell's samples (version 2) beside ``samples_file`` as
        ``<stem>_cell.jsonl`` (else beside ``output_file``), and the last cell result at
        ``output_file``: (ok, answer)."""
        cs = self.cell.samples()
        path = _cell_samples(samples_path or s.output_file or "axbycz_result.yaml")
        notes, ok = [], True
        try:
            write_cell_samples(path, cs)
            notes.append(f"{cs.A.shape[0]} cell samples written to {os.path.abspath(path)}")
        except (CalibrationError, OSError) as exc:
            ok = False
            notes.append(f"cell samples NOT written to {path}: {exc}")
        if self.last_record is None:
            notes.append("no cell result yet (call ~/calibrate)")
        elif s.output_file:
            try:
                written = write_cell_result(s.output_file, self.last_record)[0]
                notes.append(f"cell result written to {os.path.abspath(written)}")
            except OSError as exc:
                ok = False
                notes.append(f"cell result NOT written to {s.output_file}: {exc.strerror or exc}")
        else:
            notes.append("output_file is empty: cell result not written")
        return ok, "; ".join(notes)

    def solve(self, s: Settings, samples_path: str | None) -> Answer | Callable[[], Answer]:
        """The cell's ``~/calibrate`` job (`ros.solve.Job`): a failure answer, or the
        function putting the result out."""
        cs = self.cell.samples()
        samples_out = None
        if samples_path:
            samples_out = _cell_samples(samples_path)
            try:
                write_cell_samples(samples_out, cs)
            except (CalibrationError, OSError) as exc:
                return False, f"cell samples NOT written to {samples_out}: {exc}"
        seen = ", ".join(f"{n} in view at {int(cs.observed[k].sum())}" for k, n in enumerate(cs.names))
        self._node.get_logger().info(f"~/calibrate: solving the cell with {cs.A.shape[0]} samples ({seen}) ...")
        try:
            result = self._solver.run(solve_cell, cs, s)  # in the solve's own process, as one robot's
        except (NotEnoughSamplesError, DegenerateDataError, ConvergenceError) as exc:
            advice = getattr(exc, "advice", "")
            return False, str(exc) if not advice or advice in str(exc) else f"{exc}: {advice}"
        except CalibrationError as exc:
            return False, f"solver failed: {exc}"
        record = cell_record(result, s, cell_frames(s), source="live",
                             inputs=[str(samples_out)] if samples_out else [])
        failure = result.failure_line()

        def put_out() -> Answer:
            ok = failure is None
            notes = [f"cell of {len(record.robots)} marker robots solved ({', '.join(record.robots)}; "
                     f"{result.iterations} iterations)"]
            if failure is not None:
                notes.insert(0, failure)
            self.last_record = record
            stamp = self._node.get_clock().now().to_msg()
            transforms = []
            for i, (name, rec) in enumerate(record.robots.items()):
                if i == 0:
                    self._pose_pubs["X"].publish(pose_with_covariance(rec.transforms["X"], stamp))
                for key in ("Y", "Z"):
                    self._pose_pubs[f"{name}/{key}"].publish(pose_with_covariance(rec.transforms[key], stamp))
                transforms += result_transforms(rec, stamp, ("Y", "X", "Z") if i == 0 else ("Y", "Z"))
            if s.output_file:
                try:
                    path = write_cell_result(s.output_file, record)[0]
                    notes.append(f"cell result written to {os.path.abspath(path)} (with .xacro and .urdf)")
                except OSError as exc:
                    ok = False
                    notes.append(f"could NOT write {s.output_file}: {exc.strerror or exc}")
            if s.calibration_name:
                try:
                    path = store_named(s.calibration_name, record, write=write_cell_result)
                    notes.append(f"stored as calibration '{s.calibration_name}' ({path})")
                except (OSError, ValueError) as exc:
                    ok = False
                    notes.append(f"could NOT store calibration '{s.calibration_name}': "
                                 f"{getattr(exc, 'strerror', None) or exc}")
            if samples_out is not None:
                notes.append(f"cell samples in {os.path.abspath(samples_out)}")
            if s.publish_tf:
                if self._tf_pub is None:
                    notes.append("NOT published on /tf_static: tf2_msgs is not importable")
                else:
                    problems = self._heard.claim(transforms)
                    if problems:
                        ok = False
                        notes.append("NOT published on /tf_static: " + "; ".join(problems))
                    else:
                        self._tf_pub.publish(self._tf_type(transforms=transforms))
                        notes.append("published on /tf_static: " + ", ".join(
                            f"{t.header.frame_id} -> {t.child_frame_id}" for t in transforms))
            return ok, "; ".join(notes)

        return put_out
