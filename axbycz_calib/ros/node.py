"""The live ROS 2 node ``axbycz_calibration`` (console script ``calibration_node``).

Owns only the wiring to ROS -- no math: `CalibrationNode` is composed of the parameters
(`ros.parameters`: declared from `params.PARAMS`, run-time sets judged by
`params.check_change`), the `Pipeline` every sample goes through (the offline replay's
own), the subscriptions (`ros.inputs`), the publishers and result files (`ros.outputs`),
the one solve at a time (`ros.solve`), the guidance services and timer (`ros.guide`), and
the Trigger services ``~/calibrate``, ``~/capture``, ``~/reset``, ``~/save`` and the
``/diagnostics`` timer of its own (content by `data.diagnostics.diagnose`). With
``calibration_name`` set each result is also stored under that name (`io.named`) for
``axbycz_publish``. A cell's extra marker robots (``marker_robots``) are `ros.cell`'s.
The program around the node (start-up, spin, a clean stop under any
number of signals) is `ros.run`.

Threading: the node's callbacks run on one rclpy EventsExecutor (C++; a third of the
SingleThreadedExecutor's CPU per message: `--executor single` or `multi` select those);
the solve runs in a process of its own (`data.solve_process`: numpy in a thread of the
node held the GIL the executor needs), waited for by the runner's worker thread; and
``~/calibrate`` is a coroutine awaiting it on a helper node with an executor of its own
(`ros.calibrate_service`: the EventsExecutor cannot serve a coroutine). So message intake
and the other services go on while a solve runs, and a second ``~/calibrate`` answers
"busy" at once. On a stop the running solve is abandoned (its process ended) and its
worker joined before the node's entities are destroyed.

tf2_msgs is optional (a pip venv has it only with the overlay, tools/build_tf2_msgs.sh):
without it the node warns once and publishes X, Y, Z on the result topics and in the file
only.

Usage::

    ros2 run axbycz_calib calibration_node --ros-args --params-file config/calibration.yaml
    ros2 service call /axbycz_calibration/calibrate std_srvs/srv/Trigger
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger

from axbycz_calib.core.errors import CalibrationError, DegenerateDataError, NotEnoughSamplesError, UsageError
from axbycz_calib.data import params
from axbycz_calib.data.candidate_poses import candidate_poses_of
from axbycz_calib.data.cell_pairs import robot_settings
from axbycz_calib.data.diagnostics import Snapshot, diagnose
from axbycz_calib.data.heard_tree import HeardTree
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.solve_process import ProcessSolve
from axbycz_calib.data.store import SampleStore
from axbycz_calib.io.result import ResultRecord, from_calibration
from axbycz_calib.io.urdf import add_y_parent
from axbycz_calib.ros import log_bridge, parameters
from axbycz_calib.ros.calibrate_service import CalibrateService
from axbycz_calib.ros.cell import CellNode
from axbycz_calib.ros.drift import DriftServices
from axbycz_calib.ros.guide import GuidanceServices
from axbycz_calib.ros.inputs import TF_QOS, TF_STATIC_QOS, Inputs
from axbycz_calib.ros.messages import tf_message_type
from axbycz_calib.ros.outputs import LATCHED, RESULT_TOPICS, Outputs
from axbycz_calib.ros.run import run
from axbycz_calib.ros.signals import StopSignals
from axbycz_calib.ros.solve import Answer, SolveRunner

__all__ = ["CalibrationNode", "main", "NODE_NAME", "RESULT_TOPICS", "LATCHED", "TF_QOS", "TF_STATIC_QOS",
           "tf_message_type"]

NODE_NAME = params.NODE_NAME


class CalibrationNode(Node):
    """See the module docstring. Raises UsageError for bad parameters or samples file."""

    def __init__(self, **kwargs: Any) -> None:
        # rclpy declares every value of the params file as it comes; `parameters.declare`
        # re-declares ours with their descriptors and refuses the rest.
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True, **kwargs)
        qos_overrides = parameters.declare(self)
        self._settings = s = parameters.read_settings(self)
        cell_names = CellNode.names_of(s)  # marker_robots: checked before the samples file opens
        tf_type, tf_missing = tf_message_type()
        if tf_type is None and s.tf_chains:
            raise UsageError(f"a stream's source is tf but tf2_msgs is not importable ({tf_missing}); "
                             "in a pip venv build the overlay (make overlay; . tools/env.sh)")
        parameters.check_qos_overrides(qos_overrides, Inputs.topics(self, s, tf_type) + [
            t for n in cell_names[1:] for t in Inputs.topics(self, robot_settings(s, n), None, ("C", "B"))])
        self._solver = ProcessSolve()  # the solve's own process: the GIL stays with the executor
        self._pipeline = self._make_pipeline(s)
        self._heard = HeardTree()  # other publishers' tf tree: the /tf_static check, y_parent_frame
        self._cell = CellNode.of(self, s, cell_names, self._pipeline, self._heard, tf_type,
                                 self._solver)  # None: one robot
        self._inputs = Inputs(self, self._pipeline if self._cell is None else self._cell.intake, s, self._heard,
                              tf_type)
        self._outputs = Outputs(self, self._heard, tf_type, tf_missing)
        self._runner = SolveRunner(self.get_logger())

        services = MutuallyExclusiveCallbackGroup()  # quick services and timers
        # on an executor of its own: a second call must answer "busy" at once, on any executor
        self._calibrate = CalibrateService(self, self._on_calibrate)
        self.create_service(Trigger, "~/capture", self._on_capture, callback_group=services)
        self.create_service(Trigger, "~/reset", self._on_reset, callback_group=services)
        self.create_service(Trigger, "~/save", self._on_save, callback_group=services)
        self._guidance = GuidanceServices(self, self._pipeline, self._outputs, self._runner,
                                          lambda: self._settings, self._solve, services)
        if self._cell is not None:
            self._guidance.cell = self._cell.cell
        try:
            self._drift = DriftServices(self, self._pipeline, self._outputs, self._runner, lambda: self._settings,
                                        ReentrantCallbackGroup(), coroutines=self._calibrate)
        except UsageError:  # a bad watch_result: the helper's thread and the solve's process end first
            self._calibrate.close()
            self._solver.close()
            raise
        self._diag_prev: Snapshot | None = None
        self.create_timer(s.diagnostics_period, self._on_diagnostics, callback_group=services)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)

        if tf_type is None and s.publish_tf:
            self.get_logger().warning(
                f"tf2_msgs is not importable ({tf_missing}): X, Y, Z will NOT be published on "
                "/tf_static; the result topics ~/robot_robot, ~/hand_eye, ~/tool_flange and the result "
                "file still are. In a pip venv build the overlay (make overlay; . tools/env.sh)."
            )
        if self._inputs.waiting_types:
            self.get_logger().info("waiting for a publisher on " + ", ".join(
                f"{s.topics[k]} ({k})" for k in sorted(self._inputs.waiting_types)) + ": subscribed once one "
                "shows its type, PoseStamped, TransformStamped or PoseWithCovarianceStamped (or set <stream>_msg_type)")
        store, t = self._pipeline.store, s.inputs
        self.get_logger().info(
            f"ready: A <- {t['A']}, C <- {t['C']}, B <- {t['B']}; capture_mode {s.capture_mode}, "
            f"min_samples {s.min_samples}; samples file {store.path or '(memory only)'} "
            f"({len(store)} samples); services ~/calibrate ~/capture ~/reset ~/save ~/suggest ~/list_samples "
            "~/remove_last ~/verify ~/repair"
        )

    def _make_pipeline(self, s: params.Settings) -> Pipeline:
        """The samples store (reloaded with resume) and the Pipeline every sample goes through."""
        log_bridge.forward_to(self.get_logger())  # the data layer's log lines, as this node's
        try:
            poses = candidate_poses_of(s)  # before the samples file is opened (or moved to .bak)
            store = SampleStore(s.samples_file or None, s.max_samples, resume=s.resume,
                                point=s.tracker_type == "point")
        except CalibrationError as exc:
            raise UsageError(str(exc)) from None
        if s.resume and s.samples_file:
            self.get_logger().info(f"resume: {len(store)} samples reloaded from {store.path}")
        # intake never waits for the guidance
        return Pipeline(s, store, guide_thread=True, poses=poses)

    # --- parameters at run time -----------------------------------------------------------
    def _on_set_parameters(self, changed: list) -> SetParametersResult:
        """Validate a run-time set (all or nothing); applied in `_on_parameters_set`."""
        reason = params.check_change(self._settings, {p.name: p.value for p in changed})
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _on_parameters_set(self, changed: list) -> None:
        changes = {p.name: p.value for p in changed if p.name in params.PARAMS_BY_NAME}
        if not changes:
            return
        self._settings = self._settings.replace(**changes)
        self._pipeline.update_settings(self._settings)
        if self._cell is not None:  # every marker robot's Pipeline
            self._cell.cell.update_settings(self._settings)
        self.get_logger().info("parameters changed: " + ", ".join(f"{k}={v!r}" for k, v in changes.items()))

    # --- the solve ----------------------------------------------------------------------
    async def _on_calibrate(self, executor: Any, request: Any, response: Any) -> Any:
        answer = self._runner.start(self._solve, "~/calibrate", executor)
        if isinstance(answer, str):
            response.success, response.message = False, answer
        else:
            response.success, response.message = await answer
        return response

    def _solve(self) -> Answer | Callable[[], Answer]:
        """The runner's job: a failure answer, or the function putting the result out."""
        s = self._settings
        if self._cell is not None:
            return self._cell.solve(s, self._pipeline.store.path)
        self.get_logger().info(f"~/calibrate: solving with {len(self._pipeline)} samples ...")
        try:
            outcome = self._pipeline.solve(self._solver)
        except NotEnoughSamplesError as exc:
            return False, f"too few samples: {exc}"
        except DegenerateDataError as exc:
            msg = str(exc)
            if exc.advice and exc.advice not in msg:
                msg = f"{msg}: {exc.advice}"
            return False, msg if msg.startswith("degenerate") else f"degenerate data: {msg}"
        except CalibrationError as exc:
            return False, f"solver failed: {exc}"
        record = from_calibration(
            outcome.result, s, source="live", convention_warning=outcome.convention_warning,
            robust=None if s.robust == "none" else s.robust,
            extra={"node": self.get_fully_qualified_name(),
                   "samples_file": os.path.abspath(s.samples_file) if s.samples_file else None},
        )
        y_note = self._add_y_parent(record, s)

        def put_out() -> Answer:
            ok, answer = self._outputs.put_out(record, s, outcome.convention_warning)
            return ok, answer + (f"; {y_note}" if y_note else "")

        return put_out

    def _add_y_parent(self, record: ResultRecord, s: params.Settings) -> str:
        """y_parent_frame: T_yparent_markerbase added (placement from tf or the parameter)."""
        added, note = add_y_parent(record, s.y_parent_frame, s.y_parent_transform, self._heard.lookup)
        if note and not added:
            self.get_logger().warning(note)
            return f"WARNING: {note}"
        return note

    # --- the other services -----------------------------------------------------------------
    def _on_capture(self, request: Any, response: Any) -> Any:
        if self._cell is not None:  # every marker robot in view
            response.success, response.message = self._cell.cell.capture()
            return response
        got = self._pipeline.capture()
        n = len(self._pipeline)
        response.success = got.ok
        if got.ok:
            response.message = f"sample {got.index} captured ({n} in total)"
        else:
            response.message = f"not captured: {got.reason or 'nothing to capture'} ({n} samples so far)"
        return response

    def _on_reset(self, request: Any, response: Any) -> Any:
        n = len(self._pipeline)
        running = self._runner.discard()  # the samples a running solve solved are about to go
        self._pipeline.reset()
        if self._cell is not None:
            self._cell.reset()
        had = self._outputs.last_record is not None
        self._outputs.forget()
        path = self._pipeline.store.path
        notes = [f"forgot {n} samples" + (f" (the old samples file is {path}.bak)" if path and n else "")]
        if running:
            notes.append("the calibration running on them will publish and write nothing")
        if had:
            notes.append("the last result went with them (~/save has no result until the next ~/calibrate)")
        response.success = True
        response.message = "; ".join(notes)
        self.get_logger().info(f"~/reset: {response.message}")
        return response

    def _on_save(self, request: Any, response: Any) -> Any:
        if self._cell is not None:  # the cell's samples and result
            response.success, response.message = self._cell.save(self._settings, self._pipeline.store.path)
            return response
        response.success, response.message = self._outputs.save(self._settings, self._pipeline.samples(),
                                                                 self._pipeline.store.path)
        return response

    def _on_diagnostics(self) -> None:
        self._drift.poll()  # the samples captured since the last report through the drift watch
        now = self.get_clock().now().nanoseconds * 1e-9
        counters = self._pipeline.counters()
        report = diagnose(now, counters, self._pipeline.status(), self._settings, self._diag_prev,
                          solving=self._runner.busy, last=self._outputs.last_record,
                          last_answer=self._runner.last_answer, guidance=self._pipeline.guidance(),
                          drift=self._drift.watch if self._settings.drift_watch else None)
        self._diag_prev = Snapshot(now, counters)
        if self._cell is not None:  # one line per marker robot
            report = replace(report, values=report.values + self._cell.cell.status_values())
        self._outputs.publish_diagnostics(report)

    def between_spins(self) -> None:
        """What must not run in a callback (`ros.run` calls it between spins)."""
        self._inputs.resubscribe()
        if self._cell is not None:
            self._cell.resubscribe()

    # --- shutdown ----------------------------------------------------------------------
    def stop_outputs(self) -> None:
        """From now on a solve still running publishes, writes and answers nothing (its
        outputs, when under way, are finished first)."""
        self._runner.stop()

    def close(self) -> None:
        """Wait for a running solve, then flush and close the samples file (every sample is
        fsync'ed when captured)."""
        self._calibrate.close()
        # print, not the node's logger: the context is shut down by now and rosout is gone;
        # a solve still running is abandoned (its process ended).
        self._runner.join(lambda line: print(f"[INFO] [{NODE_NAME}]: {line}", file=sys.stderr, flush=True),
                          abandon=self._solver.close)
        self._pipeline.release_waiting()  # moving samples waiting for their tracker window
        store = self._pipeline.store
        n = len(store)
        self._pipeline.stop_guidance()
        store.close()
        print(f"[INFO] [{NODE_NAME}]: stopped: {n} samples"
              + (f" kept in {os.path.abspath(store.path)}" if store.path else ""), file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- the program

def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="calibration_node",
        description="AXB = YCZ calibration node; parameters via --ros-args --params-file FILE (docs/ROS.md)")
    parser.add_argument("--executor", choices=("events", "single", "multi"), default="events",
                        help="rclpy executor: events (default: rclpy's C++ EventsExecutor, about a third of "
                        "single's CPU per message), single or multi")
    parser.add_argument("--threads", type=int, default=4, help="threads of the multi executor")
    return parser


def main(argv: Sequence[str] | None = None, stop: StopSignals | None = None) -> int:
    """Console script ``calibration_node``: spin until SIGINT/SIGTERM (however many, whenever:
    `ros.run`); exit 0, 2 on bad start-up."""
    return run("calibration_node", CalibrationNode, _parser(), argv, stop)


if __name__ == "__main__":
    sys.exit(main())
