"""The live ROS 2 node ``axbycz_calibration`` (console script ``calibration_node``).

Owns only the wiring to ROS -- no math: parameters (declared from `params.PARAMS` with
ParameterDescriptors, run-time sets validated by `params.validate_param` and
`Settings.replace`), the three PoseStamped subscriptions feeding `Pipeline.add_pose` with
`bag.pose_input_from_cdr` of the raw CDR bytes (the very decoder and call of the offline
replay, so identical messages give identical samples),
the Trigger services ``~/calibrate``, ``~/capture``, ``~/reset``, ``~/save``, the outputs of
a successful calibration (``/tf_static``, the latched PoseWithCovarianceStamped topics
``~/robot_robot``, ``~/hand_eye``, ``~/tool_flange``, the result YAML) and ``/diagnostics``.

Threading: every callback runs on one SingleThreadedExecutor thread; the solve runs in a
worker thread and ``~/calibrate`` is a coroutine awaiting it, so message intake and the
other services keep running while a solve is in progress, and a second ``~/calibrate``
answers "busy" at once. (rclpy Jazzy's MultiThreadedExecutor took twice the CPU and lost
half of a 1 078 msg/s stream on this 2-core machine, see docs/ROS.md; ``--executor multi``
selects it anyway, with the same callback groups.)

Usage::

    ros2 run axbycz_calib calibration_node --ros-args --params-file config/calibration.yaml
    ros2 service call /axbycz_calibration/calibrate std_srvs/srv/Trigger
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from axbycz_calib.core.errors import CalibrationError, DegenerateDataError, NotEnoughSamplesError
from axbycz_calib.data import params as P
from axbycz_calib.io.result_text import summary_line
from axbycz_calib.ros.tftree import TfTree

__all__ = ["CalibrationNode", "main", "NODE_NAME", "TfTree", "summary_line"]

NODE_NAME = P.NODE_NAME

#: Service names (relative to the node: /axbycz_calibration/<name>).
SERVICES = ("calibrate", "capture", "reset", "save")
#: Result topics (relative to the node) per unknown, and the message's frame_id parameter.
RESULT_TOPICS = {"Y": "robot_robot", "X": "hand_eye", "Z": "tool_flange"}
#: ROS PoseWithCovariance orders [x, y, z, rx, ry, rz]; the result's 6x6 block is [r, t]
#: (both are perturbations in the parent frame: R -> Exp(phi) R, t -> t + rho), so the
#: message covariance is the block with its two halves swapped.
_ROS_COV_ORDER = (3, 4, 5, 0, 1, 2)


# --------------------------------------------------------------------------- the node

def _import_rclpy():
    import rclpy  # noqa: F401  (import errors surface in main with one line)
    from rclpy.node import Node

    return rclpy, Node


def _tf_message_type():
    """tf2_msgs/msg/TFMessage, or (None, reason) when the package is not importable."""
    try:
        from tf2_msgs.msg import TFMessage

        TFMessage.__class__.__import_type_support__()
        return TFMessage, None
    except Exception as exc:  # ImportError, or the overlay's C library not on LD_LIBRARY_PATH
        return None, f"{type(exc).__name__}: {exc}"


def _descriptor(spec: P.ParamSpec):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

    ptype = {
        str: ParameterType.PARAMETER_STRING,
        int: ParameterType.PARAMETER_INTEGER,
        float: ParameterType.PARAMETER_DOUBLE,
        bool: ParameterType.PARAMETER_BOOL,
    }[spec.type]
    d = ParameterDescriptor(name=spec.name, type=ptype, description=spec.description,
                            read_only=not spec.dynamic)
    constraints = []
    if spec.choices:
        constraints.append("one of " + ", ".join(spec.choices))
    if spec.range is not None and spec.type is float:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.range[0]),
                                                     to_value=float(spec.range[1]), step=0.0)]
    elif spec.range is not None and spec.type is int:
        d.integer_range = [IntegerRange(from_value=int(spec.range[0]), to_value=int(spec.range[1]), step=1)]
    if not spec.dynamic:
        constraints.append("read only while the node runs (set it in the params file)")
    d.additional_constraints = "; ".join(constraints)
    return d


_TYPE_NAMES = {str: "a string", int: "an integer", float: "a double (write 10.0, not 10)", bool: "a bool"}


class StartupError(Exception):
    """A bad parameter or samples file at start: one line, exit code 2."""


def build_node_class():
    """The Node subclass (defined lazily so `import axbycz_calib.ros.node` needs no rclpy)."""
    rclpy, Node = _import_rclpy()
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.task import Future
    from std_srvs.srv import Trigger

    from axbycz_calib.data.pipeline import Pipeline
    from axbycz_calib.data.store import SampleStore

    latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
    # What tf2_ros' TransformListener uses for /tf and /tf_static.
    tf_qos = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                        durability=DurabilityPolicy.VOLATILE, reliability=ReliabilityPolicy.RELIABLE)
    tf_static_qos = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)

    class CalibrationNode(Node):
        """See the module docstring. Raises StartupError for bad parameters."""

        def __init__(self, **kwargs: Any) -> None:
            super().__init__(NODE_NAME, **kwargs)
            self._local = threading.local()  # per-thread capture of pipeline warnings
            self._declare()
            self._settings = self._read_settings()
            s = self._settings
            self._tf_type, self._tf_missing = _tf_message_type()
            try:
                store = SampleStore(s.samples_file or None, s.max_samples, resume=s.resume, log=self._log)
            except CalibrationError as exc:
                raise StartupError(str(exc)) from None
            self._pipeline = Pipeline(s, store, log=self._log)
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
            # Raw subscriptions: the CDR bytes are decoded by bag.pose_input_from_cdr, the
            # offline replay's own decoder (same PoseInput bit for bit as from the message),
            # which costs less than rclpy building a message object (~20 % of the node's CPU
            # at 1 kHz); anything but the plain layout goes through the message path.
            self._subs = [
                self.create_subscription(PoseStamped, s.topics[stream], self._intake(stream), qos,
                                         callback_group=self._intake_group, raw=True)
                for stream in ("A", "B", "C")
            ]

            self._solving = False
            self._solve_started = 0.0
            self._state_lock = threading.Lock()
            self._last_record = None
            self._last_message = ""
            self.create_service(Trigger, "~/calibrate", self._on_calibrate, callback_group=self._solve_group)
            self.create_service(Trigger, "~/capture", self._on_capture, callback_group=self._service_group)
            self.create_service(Trigger, "~/reset", self._on_reset, callback_group=self._service_group)
            self.create_service(Trigger, "~/save", self._on_save, callback_group=self._service_group)

            # rclpy adds two QoS-event waitables to every publisher and subscription, and its
            # executor rebuilds the wait set from all of them for every message taken (the
            # largest cost of intake, by profile). The inputs keep theirs (they warn about a
            # publisher with incompatible QoS); the outputs and the tf listener do without.
            quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)
            quiet_sub = SubscriptionEventCallbacks(use_default_callbacks=False)
            self._pose_pubs = {
                key: self.create_publisher(PoseWithCovarianceStamped, f"~/{name}", latched,
                                           event_callbacks=quiet_pub)
                for key, name in RESULT_TOPICS.items()
            }
            self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10, event_callbacks=quiet_pub)
            self._tf = TfTree()
            self._tf_pub = None
            if self._tf_type is not None:
                self._tf_pub = self.create_publisher(self._tf_type, "/tf_static", latched, event_callbacks=quiet_pub)
                self.create_subscription(self._tf_type, "/tf", lambda m: self._tf.add(m.transforms, "/tf"),
                                         tf_qos, callback_group=self._tf_group, event_callbacks=quiet_sub)
                self.create_subscription(self._tf_type, "/tf_static",
                                         lambda m: self._tf.add(m.transforms, "/tf_static"),
                                         tf_static_qos, callback_group=self._tf_group, event_callbacks=quiet_sub)
            elif s.publish_tf:
                self.get_logger().warning(
                    f"tf2_msgs is not importable ({self._tf_missing}): X, Y, Z will NOT be published on "
                    "/tf_static; the result topics ~/robot_robot, ~/hand_eye, ~/tool_flange and the result "
                    "file still are. In a pip venv build the overlay (make overlay; . tools/env.sh)."
                )

            self._diag_prev: tuple[float, dict[str, int]] | None = None
            self.create_timer(s.diagnostics_period, self._on_diagnostics, callback_group=self._timer_group)
            self.add_on_set_parameters_callback(self._on_set_parameters)
            self.add_post_set_parameters_callback(self._on_parameters_set)

            t = s.topics
            self.get_logger().info(
                f"ready: A <- {t['A']}, C <- {t['C']}, B <- {t['B']}; capture_mode {s.capture_mode}, "
                f"min_samples {s.min_samples}; samples file {store.path or '(memory only)'} "
                f"({len(store)} samples); services ~/calibrate ~/capture ~/reset ~/save"
            )

        def _intake(self, stream: str) -> Callable[[bytes], None]:
            from rclpy.serialization import deserialize_message

            from axbycz_calib.io.cdr import pose_input_from_cdr

            add_pose, add_msg = self._pipeline.add_pose, self._pipeline.add_msg

            def on_raw(raw: bytes) -> None:
                pose = pose_input_from_cdr(raw)
                if pose is not None:
                    add_pose(stream, pose)
                    return
                try:
                    msg = deserialize_message(raw, PoseStamped)
                except Exception:  # noqa: BLE001 - undecodable bytes: counted as malformed
                    add_pose(stream, None)
                    return
                add_msg(stream, msg)

            return on_raw

        # --- parameters ----------------------------------------------------------------
        def _declare(self) -> None:
            for spec in P.PARAMS:
                try:
                    self.declare_parameter(spec.name, spec.default, _descriptor(spec))
                except InvalidParameterTypeException:
                    raise StartupError(
                        f"parameter '{spec.name}' must be {_TYPE_NAMES[spec.type]}"
                    ) from None
                except InvalidParameterValueException as exc:
                    given = getattr(self, "_parameter_overrides", {}).get(spec.name)
                    reason = P.validate_param(spec.name, given.value) if given is not None else None
                    raise StartupError(f"parameter '{spec.name}' {reason or exc}") from None
            # Anything else in the node's params-file section is a typo: say so.
            overrides = getattr(self, "_parameter_overrides", {}) or {}
            unknown = [n for n in overrides if n not in P.PARAMS_BY_NAME and n not in P.ROS_BUILTIN_PARAMS
                       and not n.startswith("qos_overrides.")]
            if unknown:
                hints = "; ".join(f"'{n}'{P._suggest(n)}" for n in sorted(unknown))
                raise StartupError(f"unknown parameter(s): {hints}")

        def _read_settings(self) -> P.Settings:
            values = {p.name: self.get_parameter(p.name).value for p in P.PARAMS}
            for name, value in values.items():
                reason = P.validate_param(name, value)
                if reason:
                    raise StartupError(f"parameter '{name}' {reason}")
            try:
                return P.Settings.from_params(values)
            except CalibrationError as exc:
                raise StartupError(str(exc)) from None

        def _on_set_parameters(self, parameters: list) -> Any:
            """Validate a run-time set (all or nothing); applied in `_on_parameters_set`."""
            changes = {}
            for p in parameters:
                if p.name in P.ROS_BUILTIN_PARAMS:
                    continue
                spec = P.PARAMS_BY_NAME.get(p.name)
                if spec is None:
                    return SetParametersResult(successful=False, reason=f"unknown parameter '{p.name}'")
                if not spec.dynamic:
                    return SetParametersResult(
                        successful=False,
                        reason=f"'{p.name}' cannot change while the node runs: set it in the params file and restart",
                    )
                reason = P.validate_param(p.name, p.value)
                if reason:
                    return SetParametersResult(successful=False, reason=f"'{p.name}' {reason}")
                changes[p.name] = p.value
            if changes:
                try:
                    self._settings.replace(**changes)
                except CalibrationError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            return SetParametersResult(successful=True)

        def _on_parameters_set(self, parameters: list) -> None:
            changes = {p.name: p.value for p in parameters if p.name in P.PARAMS_BY_NAME}
            if not changes:
                return
            self._settings = self._settings.replace(**changes)
            self._pipeline.update_settings(self._settings)
            self.get_logger().info(
                "parameters changed: " + ", ".join(f"{k}={v!r}" for k, v in changes.items())
            )

        # --- logging from the pipeline -----------------------------------------------------
        def _log(self, level: str, msg: str) -> None:
            if level in ("warn", "warning", "error"):
                self._local.last_warning = msg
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
                worker = threading.Thread(target=self._solve_worker, args=(future,), name="axbycz_solve",
                                          daemon=True)
                worker.start()
                success, message = await future
            finally:
                with self._state_lock:
                    self._solving = False
            response.success = success
            response.message = message
            return response

        def _solve_worker(self, future: Any) -> None:
            answer = (False, "internal error: the solve thread ended without an answer")
            try:
                answer = self._calibrate_now()
            except Exception as exc:  # never leave the caller without an answer
                self._log("error", "calibration crashed:\n" + traceback.format_exc())
                answer = (False, f"internal error: {type(exc).__name__}: {exc} (traceback in the node's log)")
            finally:
                self._last_message = answer[1]
                future.set_result(answer)
            self._log("info" if answer[0] else "warn", f"~/calibrate: {answer[1]}")

        def _calibrate_now(self) -> tuple[bool, str]:
            from axbycz_calib.io import result as R

            s = self._settings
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
            res = outcome.result
            record = R.from_calibration(
                res, s, source="live", convention_warning=outcome.convention_warning,
                robust=None if s.robust == "none" else s.robust,
                extra={"node": self.get_fully_qualified_name(),
                       "samples_file": os.path.abspath(s.samples_file) if s.samples_file else None},
            )
            self._last_record = record
            notes = []
            if outcome.convention_warning:
                notes.append(f"WARNING: {outcome.convention_warning}")
            for w in record.warnings:
                notes.append(f"note: {w}")
            ok = True
            stamp = self.get_clock().now().to_msg()
            self._publish_poses(record, stamp)
            if s.output_file:
                try:
                    path = R.write_result(s.output_file, record)
                    notes.append(f"result written to {os.path.abspath(path)}")
                except OSError as exc:
                    ok = False
                    notes.append(f"could NOT write {s.output_file}: {exc.strerror or exc}")
            if s.publish_tf:
                tf_note, tf_ok = self._publish_tf(record, stamp)
                notes.append(tf_note)
                ok = ok and tf_ok
            return ok, "; ".join([summary_line(record)] + notes)

        def _publish_poses(self, record: Any, stamp: Any) -> None:
            for key, pub in self._pose_pubs.items():
                tr = record.transforms[key]
                msg = PoseWithCovarianceStamped()
                msg.header.stamp = stamp
                msg.header.frame_id = tr.parent
                p, q = tr.translation, tr.quaternion
                msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = (float(v) for v in p)
                o = msg.pose.pose.orientation
                o.x, o.y, o.z, o.w = (float(v) for v in q)
                if tr.covariance is not None:
                    cov = tr.covariance
                    msg.pose.covariance = [float(cov[i, j]) for i in _ROS_COV_ORDER for j in _ROS_COV_ORDER]
                pub.publish(msg)

        def _transforms(self, record: Any, stamp: Any) -> list:
            out = []
            for key in ("Y", "X", "Z"):
                tr = record.transforms[key]
                t = TransformStamped()
                t.header.stamp = stamp
                t.header.frame_id = tr.parent
                t.child_frame_id = tr.child
                p, q = tr.translation, tr.quaternion
                t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = (
                    float(v) for v in p)
                r = t.transform.rotation
                r.x, r.y, r.z, r.w = (float(v) for v in q)
                out.append(t)
            return out

        def _publish_tf(self, record: Any, stamp: Any) -> tuple[str, bool]:
            if self._tf_pub is None:
                return (f"NOT published on /tf_static: tf2_msgs is not importable ({self._tf_missing}); "
                        "use the result topics or the result file"), True
            transforms = self._transforms(record, stamp)
            problems = self._tf.conflicts([(t.header.frame_id, t.child_frame_id) for t in transforms])
            if problems:
                return ("NOT published on /tf_static: " + "; ".join(problems)
                        + " -- rename the frame parameters (sensor_base_frame, ..., tool_frame), remove the other "
                        "publisher, or set publish_tf false; X, Y, Z are on the result topics and in the file"), False
            self._tf.mark_own(transforms)
            self._tf_pub.publish(self._tf_type(transforms=transforms))
            return "published on /tf_static: " + ", ".join(
                f"{t.header.frame_id} -> {t.child_frame_id}" for t in transforms), True

        def _on_capture(self, request: Any, response: Any) -> Any:
            self._local.last_warning = None
            before = len(self._pipeline)
            ok = self._pipeline.capture()
            n = len(self._pipeline)
            response.success = bool(ok)
            if ok:
                response.message = f"sample {before} captured ({n} in total)"
            else:
                reason = self._local.last_warning or "nothing to capture"
                response.message = f"not captured: {reason} ({n} samples so far)"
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
            from axbycz_calib.io import result as R

            s = self._settings
            notes, ok = [], True
            store = self._pipeline.store
            smp = self._pipeline.samples()
            if store.path:
                # Every sample is appended and fsync'ed when captured: already safe on disk.
                notes.append(f"{len(smp)} samples in {os.path.abspath(store.path)}")
            else:
                base = Path(s.output_file or "axbycz_result.yaml")
                path = base.with_name(base.stem + "_samples.jsonl")
                try:
                    with SampleStore(str(path), max(len(smp), 1)) as out:
                        for i in range(len(smp)):
                            out.append(_sample(smp, i))
                    notes.append(f"{len(smp)} samples written to {path.resolve()}")
                except (CalibrationError, OSError) as exc:
                    ok = False
                    notes.append(f"samples NOT written: {exc}")
            if self._last_record is None:
                notes.append("no result yet (call ~/calibrate)")
            elif s.output_file:
                try:
                    notes.append(f"result written to {os.path.abspath(R.write_result(s.output_file, self._last_record))}")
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
            c = self._pipeline.counters()
            status = self._pipeline.status()
            s = self._settings
            rates, new_drops = {}, {}
            if self._diag_prev is not None and now > self._diag_prev[0]:
                dt, old = now - self._diag_prev[0], self._diag_prev[1]
                for k in "ABC":
                    rates[k] = (c[f"messages.{k}"] - old[f"messages.{k}"]) / dt
                new_drops = {k[len("dropped."):]: v - old.get(k, 0) for k, v in c.items()
                             if k.startswith("dropped.") and v > old.get(k, 0)}
            self._diag_prev = (now, c)
            n = c["samples.stored"]
            level = DiagnosticStatus.OK
            problems = []
            if new_drops:
                level = DiagnosticStatus.WARN
                problems.append("poses dropped since the last report: "
                                + ", ".join(f"{k} {v}" for k, v in sorted(new_drops.items())))
            silent = [k for k in "ABC" if rates and rates.get(k, 0.0) == 0.0]
            if silent:
                level = DiagnosticStatus.WARN
                problems.append("no messages on " + ", ".join(s.topics[k] for k in silent))
            if c["samples.write_errors"]:
                level = DiagnosticStatus.ERROR
                problems.append(f"{c['samples.write_errors']} samples could not be written")
            if c["samples.refused_full"]:
                level = max(level, DiagnosticStatus.WARN)
                problems.append("max_samples reached")
            msg = f"{n} samples (min_samples {s.min_samples}), capture {status['capture_mode']}"
            if problems:
                msg += "; " + "; ".join(problems)
            values = [("samples", n), ("min_samples", s.min_samples), ("capture_mode", status["capture_mode"]),
                      ("still", status["still"]), ("still_for_s", f"{status['still_for']:.2f}"),
                      ("solving", self._solving)]
            for k in "ABC":
                values.append((f"rate_hz.{k} {s.topics[k]}", f"{rates[k]:.1f}" if k in rates else "n/a"))
            values += sorted(c.items())
            rec = self._last_record
            if rec is not None:
                r = rec.residuals
                values += [
                    ("last.residual_rms_deg", f"{math.degrees(r.get('rotation_rms', float('nan'))):.4f}"),
                    ("last.residual_rms_mm", f"{r.get('translation_rms', float('nan')) * 1000:.3f}"),
                    ("last.inliers", f"{rec.inliers}/{rec.samples_used}"),
                ]
                obs = rec.observability or {}
                for key in ("rotation_condition", "translation_condition"):
                    if key in obs:
                        values.append((f"last.observability.{key}", f"{obs[key]:.4g}"))
                values.append(("last.answer", self._last_message))
            st = DiagnosticStatus(level=level, name=f"{NODE_NAME}: calibration data", message=msg,
                                  hardware_id=self.get_fully_qualified_name())
            st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values]
            arr = DiagnosticArray(status=[st])
            arr.header.stamp = self.get_clock().now().to_msg()
            self._diag_pub.publish(arr)

        # --- shutdown ----------------------------------------------------------------------
        def close(self) -> None:
            """Flush and close the samples file (every sample is fsync'ed when captured)."""
            store = self._pipeline.store
            n = len(store)
            store.close()
            # print, not the node's logger: the context is shut down by now and rosout is gone.
            print(f"[INFO] [{NODE_NAME}]: stopped: {n} samples"
                  + (f" kept in {os.path.abspath(store.path)}" if store.path else ""), file=sys.stderr, flush=True)

    return CalibrationNode


def _sample(smp: Any, i: int) -> Any:
    from axbycz_calib.data.store import Sample

    return Sample(float(smp.stamps[i]), smp.A[i], smp.B[i], smp.C[i])


_NODE_CLASS = None


def CalibrationNode(**kwargs: Any) -> Any:  # noqa: N802 - a factory standing for the class
    """Create the node (needs rclpy initialised)."""
    global _NODE_CLASS
    if _NODE_CLASS is None:
        _NODE_CLASS = build_node_class()
    return _NODE_CLASS(**kwargs)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``calibration_node``: spin until SIGINT/SIGTERM; exit 0, 2 on bad start-up."""
    argv = list(sys.argv if argv is None else argv)
    try:
        import rclpy
        from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
        from rclpy.utilities import remove_ros_args
    except Exception as exc:
        print(f"calibration_node: error: rclpy cannot be imported ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    parser = argparse.ArgumentParser(
        prog="calibration_node",
        description="AXB = YCZ calibration node; parameters via --ros-args --params-file FILE (docs/ROS.md)")
    parser.add_argument("--executor", choices=("single", "multi"), default="single",
                        help="rclpy executor: single (default, 4x cheaper per message) or multi")
    parser.add_argument("--threads", type=int, default=4, help="threads of the multi executor")
    try:
        args = parser.parse_args(remove_ros_args(argv)[1:])
        rclpy.init(args=argv)  # installs SIGINT and SIGTERM handlers that shut the context down
    except Exception as exc:  # rcl's RCLInvalidROSArgsError: a missing or unparsable params file, a bad -p
        # rcl appends ", at /project/src/....c:NNN" source locations: not for users.
        text = re.sub(r",? at /\S+:\d+", "", str(exc)).strip()
        print(f"calibration_node: error: {text}", file=sys.stderr)
        return 2
    node = None
    code = 0
    try:
        try:
            node = CalibrationNode()
        except StartupError as exc:
            files = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--params-file"]
            where = f"{', '.join(files)}: " if files else ""
            print(f"calibration_node: error: {where}{exc}", file=sys.stderr)
            return 2
        executor = (MultiThreadedExecutor(num_threads=args.threads) if args.executor == "multi"
                    else SingleThreadedExecutor())
        executor.add_node(node)
        try:
            executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception:  # noqa: BLE001
            # SIGTERM/SIGINT shut the context down from the signal handler; a spin caught
            # between its ok-check and building the wait set raises rcl's "context is not
            # valid" instead of ExternalShutdownException (seen once in CI). Shutting down
            # is what was asked for: only an error while the context is still valid is one.
            if rclpy.ok():
                raise
        finally:
            executor.shutdown(timeout_sec=0.5)
    finally:
        if node is not None:
            try:
                node.close()
            except Exception as exc:  # noqa: BLE001 - shutting down: report, do not mask
                print(f"calibration_node: error while closing: {exc}", file=sys.stderr)
                code = 1
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
