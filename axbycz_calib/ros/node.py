"""The live ROS 2 node ``axbycz_calibration`` (console script ``calibration_node``).

Owns only the wiring to ROS -- no math: parameters (declared from `params.PARAMS` with
ParameterDescriptors, run-time sets judged by `params.check_change`), the three
PoseStamped subscriptions feeding `Pipeline.add_pose` with `cdr.pose_input_from_cdr` of the
raw CDR bytes (the very decoder and call of the offline replay, so identical messages give
identical samples), the Trigger services ``~/calibrate``, ``~/capture``, ``~/reset``,
``~/save``, the guidance services ``~/suggest``, ``~/list_samples``, ``~/remove_last`` and
the latched ``~/samples_markers`` (issue 12: content from `data.guidance` and `data.markers`,
``auto_calibrate``), the outputs of a successful calibration (``/tf_static``, the latched
PoseWithCovarianceStamped topics ``~/robot_robot``, ``~/hand_eye``, ``~/tool_flange``, the
result YAML) and ``/diagnostics``. The messages are built by `ros.messages`, the
diagnostics content by `data.diagnostics.diagnose`; with ``calibration_name`` set each
result is also stored under that name (`io.named`) for ``axbycz_publish``. The program
around the node (start-up, spin, a clean stop under any number of signals) is `ros.run`.

Threading: every callback runs on one SingleThreadedExecutor thread; the solve runs in a
worker thread and ``~/calibrate`` is a coroutine awaiting it, so message intake and the
other services keep running while a solve is in progress, and a second ``~/calibrate``
answers "busy" at once. (rclpy Jazzy's MultiThreadedExecutor took twice the CPU and lost
half of a 1 078 msg/s stream on this 2-core machine, see docs/ROS.md; ``--executor multi``
selects it anyway, with the same callback groups.)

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
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import ListParameters
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.task import Future
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from axbycz_calib.core.errors import CalibrationError, DegenerateDataError, NotEnoughSamplesError, UsageError
from axbycz_calib.data import params as P
from axbycz_calib.data.candidate_poses import candidate_poses_of
from axbycz_calib.data.diagnostics import Snapshot, diagnose
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.store import SampleStore, write_samples_file
from axbycz_calib.io import named
from axbycz_calib.io import result as R
from axbycz_calib.io.cdr import pose_input_from_cdr
from axbycz_calib.io.result_text import summary_line
from axbycz_calib.io.urdf import add_y_parent, write_result_files
from axbycz_calib.ros import log_bridge
from axbycz_calib.ros.guide import GuidanceServices
from axbycz_calib.ros.inputs import TF_INPUT_DEPTH, InputsMixin
from axbycz_calib.ros.messages import parameter_descriptor, pose_with_covariance, result_transforms
from axbycz_calib.ros.run import run
from axbycz_calib.ros.signals import StopSignals
from axbycz_calib.ros.tftree import TfTree

__all__ = ["CalibrationNode", "main", "NODE_NAME", "RESULT_TOPICS", "LATCHED", "TF_QOS", "TF_STATIC_QOS",
           "tf_message_type"]

NODE_NAME = P.NODE_NAME

#: Result topics (relative to the node) per unknown.
RESULT_TOPICS = {"Y": "robot_robot", "X": "hand_eye", "Z": "tool_flange"}

LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)
# What tf2_ros' TransformListener uses for /tf and /tf_static.
TF_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE,
                    reliability=ReliabilityPolicy.RELIABLE)
TF_STATIC_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                           reliability=ReliabilityPolicy.RELIABLE)

#: What rcl's type check at declaration means, per parameter type.
_TYPE_NAMES = {str: "a string", int: "an integer", float: "a double (write 10.0, not 10)", bool: "a bool"}


def tf_message_type() -> tuple[Any, str | None]:
    """tf2_msgs/msg/TFMessage, or (None, reason) when the package is not importable."""
    try:
        from tf2_msgs.msg import TFMessage

        TFMessage.__class__.__import_type_support__()
        return TFMessage, None
    except Exception as exc:  # ImportError, or the overlay's C library not on LD_LIBRARY_PATH
        return None, f"{type(exc).__name__}: {exc}"


class CalibrationNode(GuidanceServices, InputsMixin, Node):
    """See the module docstring. Raises UsageError for bad parameters or samples file."""

    def __init__(self, **kwargs: Any) -> None:
        # rclpy declares every value of the params file as it comes; `_declare` re-declares
        # ours with their descriptors and refuses the rest.
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True, **kwargs)
        self._declare()
        self._settings = self._read_settings()
        s = self._settings
        self._tf_type, self._tf_missing = tf_message_type()
        log_bridge.forward_to(self.get_logger())  # the data layer's log lines, as this node's
        try:
            poses = candidate_poses_of(s)  # before the samples file is opened (or moved to .bak)
            store = SampleStore(s.samples_file or None, s.max_samples, resume=s.resume)
        except CalibrationError as exc:
            raise UsageError(str(exc)) from None
        # intake never waits for the guidance
        self._pipeline = Pipeline(s, store, guide_thread=True, poses=poses)
        if s.resume and s.samples_file:
            self.get_logger().info(f"resume: {len(store)} samples reloaded from {store.path}")

        # Callback groups: intake, tf listening, quick services and timers, the solve.
        self._intake_group = ReentrantCallbackGroup()  # Pipeline.add_msg is thread-safe
        self._tf_group = MutuallyExclusiveCallbackGroup()
        self._service_group = MutuallyExclusiveCallbackGroup()
        self._solve_group = ReentrantCallbackGroup()  # a second call must answer "busy"
        self._timer_group = MutuallyExclusiveCallbackGroup()

        qos = QoSProfile(
            depth=s.qos_depth, history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE,
            reliability=ReliabilityPolicy.RELIABLE if s.qos_reliability == "reliable"
            else ReliabilityPolicy.BEST_EFFORT,
        )
        # Raw subscriptions: the CDR bytes are decoded by cdr.pose_input_from_cdr, the
        # offline replay's own decoder (same PoseInput bit for bit as from the message),
        # which costs less than rclpy building a message object (~20 % of the node's CPU
        # at 1 kHz); anything but the plain layout goes through the message path.
        # issue 8: only the streams whose source is a topic; "auto" types start as
        # PoseStamped and follow the type the publisher offers (`_find_types`).
        self._qos = qos
        self._said_type: dict[str, list[str]] = {}
        self._subs = {stream: self._subscribe(stream, s.msg_types[stream])
                      for stream in ("A", "B", "C") if s.sources[stream] == "topic"}
        self._auto = {k for k in self._subs if s.msg_types[k] == "auto"}

        self._solving = False
        self._solve_started = 0.0
        self._state_lock = threading.Lock()
        # Held while a solve's outputs go out; `stop_outputs` takes it to end them for good.
        self._out_lock = threading.Lock()
        self._closing = False
        self._last_record: R.ResultRecord | None = None
        self._last_message = ""
        self.create_service(Trigger, "~/calibrate", self._on_calibrate, callback_group=self._solve_group)
        self.create_service(Trigger, "~/capture", self._on_capture, callback_group=self._service_group)
        self.create_service(Trigger, "~/reset", self._on_reset, callback_group=self._service_group)
        self.create_service(Trigger, "~/save", self._on_save, callback_group=self._service_group)
        self._setup_guidance()  # issue 12: ~/suggest, ~/list_samples, ~/remove_last

        # rclpy adds two QoS-event waitables to every publisher and subscription, and its
        # executor rebuilds the wait set from all of them for every message taken (the
        # largest cost of intake, by profile). The inputs keep theirs (they warn about a
        # publisher with incompatible QoS); the outputs and the tf listener do without.
        quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)
        quiet_sub = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._pose_pubs = {
            key: self.create_publisher(PoseWithCovarianceStamped, f"~/{name}", LATCHED, event_callbacks=quiet_pub)
            for key, name in RESULT_TOPICS.items()
        }
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10, event_callbacks=quiet_pub)
        self._markers_pub = self.create_publisher(MarkerArray, "~/samples_markers", LATCHED, event_callbacks=quiet_pub)
        self._tf = TfTree()
        self._tf_pub = None
        if self._tf_type is None and s.tf_chains:
            raise UsageError(f"a stream's source is tf but tf2_msgs is not importable ({self._tf_missing}); "
                             "in a pip venv build the overlay (make overlay; . tools/env.sh)")
        if self._tf_type is not None and s.tf_chains:  # issue 8: /tf raw, into the pipeline's tf streams
            self._tf_pub = self.create_publisher(self._tf_type, "/tf_static", LATCHED, event_callbacks=quiet_pub)
            # /tf is an input here, carrying every tf stream in one queue: the inputs' QoS, with
            # a history of at least TF_INPUT_DEPTH (tf2's 100 lost messages of two 500 Hz trees).
            tf_qos = QoSProfile(depth=max(s.qos_depth, TF_INPUT_DEPTH), history=qos.history,
                                durability=qos.durability, reliability=qos.reliability)
            self.create_subscription(self._tf_type, "/tf", self._on_tf_raw, tf_qos, callback_group=self._tf_group,
                                     event_callbacks=quiet_sub, raw=True)
            self.create_subscription(self._tf_type, "/tf_static", self._on_tf_static, TF_STATIC_QOS,
                                     callback_group=self._tf_group, event_callbacks=quiet_sub)
        elif self._tf_type is not None:
            self._tf_pub = self.create_publisher(self._tf_type, "/tf_static", LATCHED, event_callbacks=quiet_pub)
            self.create_subscription(self._tf_type, "/tf", lambda m: self._tf.add(m.transforms, "/tf"),
                                     TF_QOS, callback_group=self._tf_group, event_callbacks=quiet_sub)
            self.create_subscription(self._tf_type, "/tf_static", lambda m: self._tf.add(m.transforms, "/tf_static"),
                                     TF_STATIC_QOS, callback_group=self._tf_group, event_callbacks=quiet_sub)
        elif s.publish_tf:
            self.get_logger().warning(
                f"tf2_msgs is not importable ({self._tf_missing}): X, Y, Z will NOT be published on "
                "/tf_static; the result topics ~/robot_robot, ~/hand_eye, ~/tool_flange and the result "
                "file still are. In a pip venv build the overlay (make overlay; . tools/env.sh)."
            )

        self._diag_prev: Snapshot | None = None
        self.create_timer(s.diagnostics_period, self._on_diagnostics, callback_group=self._timer_group)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)

        t = s.inputs
        if self._auto:
            self.get_logger().info("waiting for a publisher on " + ", ".join(
                f"{s.topics[k]} ({k})" for k in sorted(self._auto)) + ": taken as PoseStamped until one "
                "offers TransformStamped or PoseWithCovarianceStamped (or set <stream>_msg_type)")
            self._type_timer = self.create_timer(0.2, self._find_types, callback_group=self._timer_group)
        self.get_logger().info(
            f"ready: A <- {t['A']}, C <- {t['C']}, B <- {t['B']}; capture_mode {s.capture_mode}, "
            f"min_samples {s.min_samples}; samples file {store.path or '(memory only)'} "
            f"({len(store)} samples); services ~/calibrate ~/capture ~/reset ~/save ~/suggest ~/list_samples "
            "~/remove_last"
        )

    def _intake(self, stream: str) -> Callable[[bytes], None]:
        add_pose, add_msg = self._pipeline.add_pose, self._pipeline.add_msg

        def on_raw(raw: bytes) -> None:
            pose = pose_input_from_cdr(raw)
            if pose is not None:
                add_pose(stream, pose)
                return
            try:
                msg = deserialize_message(raw, PoseStamped)
            except Exception:  # undecodable bytes: counted as malformed
                add_pose(stream, None)
                return
            add_msg(stream, msg)

        return on_raw

    # --- parameters ----------------------------------------------------------------
    def _declare(self) -> None:
        """Declare every parameter of PARAMS with its descriptor, keeping the value the
        params file (or a -p) gave; refuse a bad value or a name that is not ours."""
        names = self.list_parameters([], ListParameters.Request.DEPTH_RECURSIVE).names
        given = {}
        for name in names:
            if name in P.PARAMS_BY_NAME or name.startswith("qos_overrides."):
                given[name] = self.get_parameter(name).value
                self.undeclare_parameter(name)  # as declared from the file, without a descriptor
        for spec in P.PARAMS:
            try:
                self.declare_parameter(spec.name, spec.default, parameter_descriptor(spec))
            except InvalidParameterTypeException:
                raise UsageError(f"parameter '{spec.name}' must be {_TYPE_NAMES[spec.type]}") from None
            except InvalidParameterValueException as exc:
                reason = P.validate_param(spec.name, given[spec.name]) if spec.name in given else None
                raise UsageError(f"parameter '{spec.name}' {reason or exc}") from None
        # Anything else set for this node is a typo, but for other nodes' keys in a wildcard section.
        try:
            foreign, warnings = P.check_params_files(P.params_files_in(sys.argv), self.get_fully_qualified_name())
        except CalibrationError as exc:
            raise UsageError(str(exc)) from None
        for warning in warnings:
            self.get_logger().warning(warning)
        unknown = [n for n in names if n not in P.PARAMS_BY_NAME and n not in P.ROS_BUILTIN_PARAMS
                   and not n.startswith("qos_overrides.") and n not in foreign]
        if unknown:
            raise UsageError("unknown parameter(s): " + "; ".join(f"'{n}'{P.suggest(n)}" for n in sorted(unknown)))

    def _read_settings(self) -> P.Settings:
        values = {p.name: self.get_parameter(p.name).value for p in P.PARAMS}
        for name, value in values.items():
            reason = P.validate_param(name, value)
            if reason:
                raise UsageError(f"parameter '{name}' {reason}")
        try:
            return P.Settings.from_params(values, node_name=self.get_name())
        except CalibrationError as exc:
            raise UsageError(str(exc)) from None

    def _on_set_parameters(self, parameters: list) -> SetParametersResult:
        """Validate a run-time set (all or nothing); applied in `_on_parameters_set`."""
        reason = P.check_change(self._settings, {p.name: p.value for p in parameters})
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _on_parameters_set(self, parameters: list) -> None:
        changes = {p.name: p.value for p in parameters if p.name in P.PARAMS_BY_NAME}
        if not changes:
            return
        self._settings = self._settings.replace(**changes)
        self._pipeline.update_settings(self._settings)
        self.get_logger().info("parameters changed: " + ", ".join(f"{k}={v!r}" for k, v in changes.items()))

    # --- logging from the pipeline -----------------------------------------------------
    def _log(self, level: str, msg: str) -> None:
        logger = self.get_logger()
        # One call per severity, each on its own line: rclpy refuses a call site whose
        # severity changes between calls.
        if level in ("warn", "warning"):
            logger.warning(msg)
        elif level == "error":
            logger.error(msg)
        elif level == "debug":
            logger.debug(msg)
        else:
            logger.info(msg)

    # --- services -------------------------------------------------------------------
    async def _on_calibrate(self, request: Any, response: Any) -> Any:
        with self._state_lock:
            if self._solving:
                response.success = False
                response.message = (
                    f"busy: a calibration started {time.monotonic() - self._solve_started:.1f} s ago "
                    "is still running; call again when it has answered"
                )
                return response
            self._solving = True
            self._solve_started = time.monotonic()
        try:
            future = Future(executor=self.executor)
            # Done callbacks run as executor tasks; scheduling one wakes the executor,
            # which then resumes this coroutine (rclpy does not on its own).
            future.add_done_callback(lambda _f: None)
            worker = threading.Thread(target=self._solve_worker, args=(future,), name="axbycz_solve", daemon=True)
            worker.start()
            success, message = await future
        finally:
            with self._state_lock:
                self._solving = False
        response.success = success
        response.message = message
        return response

    def _solve_worker(self, future: Future) -> None:
        try:
            answer = self._calibrate_now()
        except Exception as exc:  # never leave the caller without an answer
            if self._closing:  # shutting down under a running solve: nobody to answer
                return
            self._log("error", "calibration crashed:\n" + traceback.format_exc())
            answer = (False, f"internal error: {type(exc).__name__}: {exc} (traceback in the node's log)")
        with self._out_lock:
            if self._closing:  # the executor is gone: no answer, no log line
                return
            self._last_message = answer[1]
            future.set_result(answer)
        self._log("info" if answer[0] else "warn", f"~/calibrate: {answer[1]}")

    def _calibrate_now(self) -> tuple[bool, str]:
        s = self._settings
        self._log("info", f"~/calibrate: solving with {len(self._pipeline)} samples ...")
        try:
            outcome = self._pipeline.solve()
        except NotEnoughSamplesError as exc:
            return False, f"too few samples: {exc}"
        except DegenerateDataError as exc:
            msg = str(exc)
            if exc.advice and exc.advice not in msg:
                msg = f"{msg}: {exc.advice}"
            return False, msg if msg.startswith("degenerate") else f"degenerate data: {msg}"
        except CalibrationError as exc:
            return False, f"solver failed: {exc}"
        record = R.from_calibration(
            outcome.result, s, source="live", convention_warning=outcome.convention_warning,
            robust=None if s.robust == "none" else s.robust,
            extra={"node": self.get_fully_qualified_name(),
                   "samples_file": os.path.abspath(s.samples_file) if s.samples_file else None},
        )
        y_note = self._add_y_parent(record, s)
        with self._out_lock:
            if self._closing:
                return False, "shutting down: the result was not published"
            ok, answer = self._put_out(record, outcome.convention_warning)
            return ok, answer + (f"; {y_note}" if y_note else "")

    def _add_y_parent(self, record: R.ResultRecord, s: P.Settings) -> str:
        """y_parent_frame: T_yparent_markerbase added (placement from tf or the parameter)."""
        added, note = add_y_parent(record, s.y_parent_frame, s.y_parent_transform, self._tf.lookup)
        if note and not added:
            self._log("warn", note)
            return f"WARNING: {note}"
        return note

    def _put_out(self, record: R.ResultRecord, convention_warning: str | None) -> tuple[bool, str]:
        """A new result to the topics, the file(s) and /tf_static: (ok, answer)."""
        s = self._settings
        self._last_record = record
        notes = []
        if convention_warning:
            notes.append(f"WARNING: {convention_warning}")
        for w in record.warnings:
            notes.append(f"note: {w}")
        ok = True
        stamp = self.get_clock().now().to_msg()
        for key, pub in self._pose_pubs.items():
            pub.publish(pose_with_covariance(record.transforms[key], stamp))
        if s.output_file:
            try:
                path = write_result_files(s.output_file, record)[0]
                notes.append(f"result written to {os.path.abspath(path)} (with .xacro and .urdf)")
            except OSError as exc:
                ok = False
                notes.append(f"could NOT write {s.output_file}: {exc.strerror or exc}")
        if s.calibration_name:
            try:
                path = named.store_named(s.calibration_name, record)
                notes.append(f"stored as calibration '{s.calibration_name}' ({path})")
            except (OSError, ValueError) as exc:
                ok = False
                why = getattr(exc, "strerror", None) or exc
                notes.append(f"could NOT store calibration '{s.calibration_name}': {why}")
        if s.publish_tf:
            tf_note, tf_ok = self._publish_tf(record, stamp)
            notes.append(tf_note)
            ok = ok and tf_ok
        return ok, "; ".join([summary_line(record), *notes])

    def _publish_tf(self, record: R.ResultRecord, stamp: Any) -> tuple[str, bool]:
        s = self._settings
        if self._tf_pub is None:
            return (f"NOT published on /tf_static: tf2_msgs is not importable ({self._tf_missing}); "
                    "use the result topics or the result file"), True
        transforms = result_transforms(record, stamp)
        problems = self._tf.claim(transforms)
        if problems and s.tracker_source == "tf" and s.tool_frame == s.tracker_tf_child:  # issue 8
            problems.append(
                f"with tracker_source tf the tracked marker frame '{s.tracker_tf_child}' (tracker_tf_child) already "
                f"has the tracker as parent, so Z needs another child frame: set tool_frame to a name of its own "
                f"(the defaults: tool_frame 'marker', tracker_tf_child 'marker_tracked')")
        if problems:
            return ("NOT published on /tf_static: " + "; ".join(problems)
                    + " -- rename the frame parameters (sensor_base_frame, ..., tool_frame), remove the other "
                    "publisher, or set publish_tf false; X, Y, Z are on the result topics and in the file"), False
        self._tf_pub.publish(self._tf_type(transforms=transforms))
        return "published on /tf_static: " + ", ".join(
            f"{t.header.frame_id} -> {t.child_frame_id}" for t in transforms), True

    def _on_capture(self, request: Any, response: Any) -> Any:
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
        self._pipeline.reset()
        path = self._pipeline.store.path
        response.success = True
        response.message = f"forgot {n} samples" + (f" (the old samples file is {path}.bak)" if path and n else "")
        self.get_logger().info(f"~/reset: {response.message}")
        return response

    def _on_save(self, request: Any, response: Any) -> Any:
        s = self._settings
        notes, ok = [], True
        store = self._pipeline.store
        smp = self._pipeline.samples()
        if store.path:
            # Every sample is appended and fsync'ed when captured: already safe on disk.
            notes.append(f"{len(smp)} samples in {os.path.abspath(store.path)}")
        else:
            base = Path(s.output_file or "axbycz_result.yaml")
            try:
                path = write_samples_file(base.with_name(base.stem + "_samples.jsonl"), smp)
                notes.append(f"{len(smp)} samples written to {path.resolve()}")
            except (CalibrationError, OSError) as exc:
                ok = False
                notes.append(f"samples NOT written: {exc}")
        if self._last_record is None:
            notes.append("no result yet (call ~/calibrate)")
        elif s.output_file:
            try:
                path = write_result_files(s.output_file, self._last_record)[0]
                notes.append(f"result written to {os.path.abspath(path)}")
            except OSError as exc:
                ok = False
                notes.append(f"result NOT written to {s.output_file}: {exc.strerror or exc}")
        else:
            notes.append("output_file is empty: result not written")
        response.success = ok
        response.message = "; ".join(notes)
        return response

    # --- diagnostics -------------------------------------------------------------------
    def _on_diagnostics(self) -> None:
        now = self.get_clock().now().nanoseconds * 1e-9
        counters = self._pipeline.counters()
        guidance = self._pipeline.guidance()
        self._publish_markers()
        self._auto_calibrate(guidance)
        report = diagnose(now, counters, self._pipeline.status(), self._settings, self._diag_prev,
                          solving=self._solving, last=self._last_record, last_answer=self._last_message,
                          guidance=guidance)
        self._diag_prev = Snapshot(now, counters)
        st = DiagnosticStatus(level=bytes([report.level]), name=f"{NODE_NAME}: calibration data",
                              message=report.message, hardware_id=self.get_fully_qualified_name())
        st.values = [KeyValue(key=k, value=v) for k, v in report.values]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)

    # --- shutdown ----------------------------------------------------------------------
    def stop_outputs(self) -> None:
        """From now on a solve still running publishes, writes and answers nothing (its
        outputs, when under way, are finished first)."""
        with self._out_lock:
            self._closing = True

    def close(self) -> None:
        """Flush and close the samples file (every sample is fsync'ed when captured)."""
        self._pipeline.release_waiting()  # issue 11: moving samples waiting for their tracker window
        store = self._pipeline.store
        n = len(store)
        self._pipeline.stop_guidance()
        store.close()
        # print, not the node's logger: the context is shut down by now and rosout is gone.
        print(f"[INFO] [{NODE_NAME}]: stopped: {n} samples"
              + (f" kept in {os.path.abspath(store.path)}" if store.path else ""), file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- the program

def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="calibration_node",
        description="AXB = YCZ calibration node; parameters via --ros-args --params-file FILE (docs/ROS.md)")
    parser.add_argument("--executor", choices=("single", "multi"), default="single",
                        help="rclpy executor: single (default, about half the CPU per message) or multi")
    parser.add_argument("--threads", type=int, default=4, help="threads of the multi executor")
    return parser


def main(argv: Sequence[str] | None = None, stop: StopSignals | None = None) -> int:
    """Console script ``calibration_node``: spin until SIGINT/SIGTERM (however many, whenever:
    `ros.run`); exit 0, 2 on bad start-up."""
    return run("calibration_node", CalibrationNode, _parser(), argv, stop)


if __name__ == "__main__":
    sys.exit(main())
