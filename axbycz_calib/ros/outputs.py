"""The node's outputs: its publishers and the files a result goes to, and the last result.

Owns the latched PoseWithCovarianceStamped result topics ``~/robot_robot``, ``~/hand_eye``,
``~/tool_flange``, ``/tf_static`` (after the `HeardTree` check: no second parent, no loop),
``/diagnostics``, the latched ``~/samples_markers``; the result YAML with its .xacro and
.urdf (`io.urdf`), the named calibration (`io.named`) and ``~/save``'s files; and the
last result record (``~/save`` writes it again; `forget` when its samples are gone).
The messages are built by `ros.messages` and `ros.markers`; no math here.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import MarkerArray

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.data.diagnostics import Report
from axbycz_calib.data.heard_tree import HeardTree
from axbycz_calib.data.markers import MarkerSpec
from axbycz_calib.data.params import NODE_NAME, Settings
from axbycz_calib.data.store import Samples, write_samples_file
from axbycz_calib.io import named
from axbycz_calib.io.result import ResultRecord
from axbycz_calib.io.result_text import summary_line
from axbycz_calib.io.urdf import write_result_files
from axbycz_calib.ros.markers import marker_array
from axbycz_calib.ros.messages import pose_with_covariance, result_transforms

__all__ = ["Outputs", "LATCHED", "RESULT_TOPICS"]

#: Result topics (relative to the node) per unknown.
RESULT_TOPICS = {"Y": "robot_robot", "X": "hand_eye", "Z": "tool_flange"}

LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)


class Outputs:
    """The publishers of `node` and the result files (see the module docstring).
    `tf_type` is tf2_msgs' TFMessage, or None (`tf_missing` says why): no /tf_static then."""

    def __init__(self, node: Node, heard: HeardTree, tf_type: Any, tf_missing: str | None) -> None:
        self._node = node
        self._heard = heard
        self._tf_type = tf_type
        self._tf_missing = tf_missing
        self.last_record: ResultRecord | None = None
        # rclpy adds QoS-event waitables to every publisher, and its executor rebuilds the
        # wait set from all of them for every message taken (the largest cost of intake,
        # by profile): the outputs do without.
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self._pose_pubs = {key: node.create_publisher(PoseWithCovarianceStamped, f"~/{name}", LATCHED,
                                                      event_callbacks=quiet)
                           for key, name in RESULT_TOPICS.items()}
        self._diag_pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10, event_callbacks=quiet)
        self._markers_pub = node.create_publisher(MarkerArray, "~/samples_markers", LATCHED, event_callbacks=quiet)
        self._tf_pub = (node.create_publisher(tf_type, "/tf_static", LATCHED, event_callbacks=quiet)
                        if tf_type is not None else None)

    def _now(self) -> Time:
        return self._node.get_clock().now().to_msg()

    # --- a result -------------------------------------------------------------------
    def put_out(self, record: ResultRecord, s: Settings, convention_warning: str | None) -> tuple[bool, str]:
        """A new result to the topics, the file(s) and /tf_static: (ok, answer)."""
        self.last_record = record
        notes = []
        if convention_warning:
            notes.append(f"WARNING: {convention_warning}")
        notes += [f"note: {w}" for w in record.warnings]
        ok = True
        stamp = self._now()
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
            tf_note, tf_ok = self._publish_tf(record, s, stamp)
            notes.append(tf_note)
            ok = ok and tf_ok
        return ok, "; ".join([summary_line(record), *notes])

    def _publish_tf(self, record: ResultRecord, s: Settings, stamp: Time) -> tuple[str, bool]:
        if self._tf_pub is None:
            return (f"NOT published on /tf_static: tf2_msgs is not importable ({self._tf_missing}); "
                    "use the result topics or the result file"), True
        transforms = result_transforms(record, stamp)
        problems = self._heard.claim(transforms)
        if problems and s.tracker_source == "tf" and s.tool_frame == s.tracker_tf_child:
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

    def forget(self) -> None:
        """The samples of the last result are gone: ``~/save`` has no result to write."""
        self.last_record = None

    # --- ~/save -------------------------------------------------------------------------
    def save(self, s: Settings, samples: Samples, samples_path: str | None) -> tuple[bool, str]:
        """``~/save``: the samples (already on disk when there is a samples file) and the
        last result to their files: (ok, answer)."""
        notes, ok = [], True
        if samples_path:
            # Every sample is appended and fsync'ed when captured: already safe on disk.
            notes.append(f"{len(samples)} samples in {os.path.abspath(samples_path)}")
        else:
            base = Path(s.output_file or "axbycz_result.yaml")
            try:
                path = write_samples_file(base.with_name(base.stem + "_samples.jsonl"), samples)
                notes.append(f"{len(samples)} samples written to {path.resolve()}")
            except (CalibrationError, OSError) as exc:
                ok = False
                notes.append(f"samples NOT written: {exc}")
        if self.last_record is None:
            notes.append("no result yet (call ~/calibrate)")
        elif s.output_file:
            try:
                path = write_result_files(s.output_file, self.last_record)[0]
                notes.append(f"result written to {os.path.abspath(path)}")
            except OSError as exc:
                ok = False
                notes.append(f"result NOT written to {s.output_file}: {exc.strerror or exc}")
        else:
            notes.append("output_file is empty: result not written")
        return ok, "; ".join(notes)

    # --- the rest -------------------------------------------------------------------
    def publish_markers(self, specs: Sequence[MarkerSpec]) -> None:
        self._markers_pub.publish(marker_array(specs, self._now()))

    def publish_diagnostics(self, report: Report) -> None:
        st = DiagnosticStatus(level=bytes([report.level]), name=f"{NODE_NAME}: calibration data",
                              message=report.message, hardware_id=self._node.get_fully_qualified_name())
        st.values = [KeyValue(key=k, value=v) for k, v in report.values]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self._now()
        self._diag_pub.publish(arr)
