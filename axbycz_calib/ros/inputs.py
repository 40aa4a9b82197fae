"""The node's inputs besides its PoseStamped intake (issue 8): pose topics of the other two
types and /tf, as a mixin of `node.CalibrationNode` (wiring only, no math).

Owns: the raw subscription of a stream's topic as PoseStamped, TransformStamped or
PoseWithCovarianceStamped (each decoded by its `io.cdr` codec into the PoseInput the
offline replay makes of it, the message path as fallback); for ``<stream>_msg_type: auto``
following the type the topic's publisher offers (the node starts as PoseStamped, says it
waits for a publisher, and re-subscribes when one offers another pose type); and the raw
/tf and the /tf_static subscriptions' callbacks, which hand the transforms to
`Pipeline.add_tf` (and to the node's `TfTree`, for the tf-safety check).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
from rclpy.serialization import deserialize_message

from axbycz_calib.data.msgs import POSE_INPUT_FROM_MSG, tf_transforms_from_msg
from axbycz_calib.io.cdr import POSE_INPUT_FROM_CDR, POSE_TYPES, tf_transforms_from_cdr

__all__ = ["InputsMixin", "TF_INPUT_DEPTH"]

#: The least history depth of /tf when a stream's source is tf (one queue for every tf
#: stream; tf2's 100 lost messages of two 500 Hz trees on a loaded machine).
TF_INPUT_DEPTH = 1000

_CLASSES = {"PoseStamped": PoseStamped, "PoseWithCovarianceStamped": PoseWithCovarianceStamped,
            "TransformStamped": TransformStamped}


class InputsMixin:
    """Methods of `node.CalibrationNode` (which sets `_settings`, `_pipeline`, `_qos`,
    `_subs`, `_auto`, `_said_type`, `_type_timer`, `_tf`, `_tf_type`, `_intake_group`)."""

    _settings: Any
    _pipeline: Any
    _qos: Any
    _subs: dict[str, Any]
    _auto: set[str]
    _said_type: dict[str, list[str]]
    _type_timer: Any
    _tf: Any
    _tf_type: Any
    _intake_group: Any

    def _subscribe(self, stream: str, msg_type: str) -> Any:
        """A raw subscription of the stream's topic as `msg_type` ("auto": PoseStamped)."""
        name = "PoseStamped" if msg_type == "auto" else msg_type
        cls = _CLASSES[name]
        cb = self._intake(stream) if name == "PoseStamped" else self._typed_intake(stream, cls, name)
        return self.create_subscription(cls, self._settings.topics[stream], cb, self._qos,  # type: ignore[attr-defined]
                                        callback_group=self._intake_group, raw=True)

    def _find_types(self) -> None:
        """Follow the type a publisher offers on each "auto" topic (then stop looking)."""
        for stream in sorted(self._auto):
            topic = self._settings.topics[stream]
            offered = sorted({i.topic_type for i in self.get_publishers_info_by_topic(topic)})
            types = [t for t in offered if t in POSE_TYPES]
            if not types:
                if offered and self._said_type.get(stream) != offered:
                    self._said_type[stream] = offered
                    self._log("error", f"topic {topic} ({stream}) has type {', '.join(offered)}; expected one of "
                                       + ", ".join(POSE_TYPES))
                continue
            self._auto.discard(stream)
            name = types[0].rsplit("/", 1)[-1]
            if name != "PoseStamped":
                self.destroy_subscription(self._subs[stream])
                self._subs[stream] = self._subscribe(stream, name)
            self._log("info", f"{topic} ({stream}): publisher found, type {types[0]}")
        if not self._auto:
            self._type_timer.cancel()

    def _typed_intake(self, stream: str, cls: Any, name: str) -> Callable[[bytes], None]:
        add_pose = self._pipeline.add_pose
        fast = POSE_INPUT_FROM_CDR[f"geometry_msgs/msg/{name}"]
        slow = POSE_INPUT_FROM_MSG[f"geometry_msgs/msg/{name}"]

        def on_raw(raw: bytes) -> None:
            pose = fast(raw)
            if pose is None:
                try:
                    pose = slow(deserialize_message(raw, cls))
                except Exception:  # undecodable bytes: counted as malformed
                    pose = None
            add_pose(stream, pose)

        return on_raw

    def _on_tf_raw(self, raw: bytes) -> None:
        transforms = tf_transforms_from_cdr(raw)
        if transforms is None:
            try:
                transforms = tf_transforms_from_msg(deserialize_message(raw, self._tf_type))
            except Exception:
                self._log("warn", "an undecodable /tf message was dropped")
                return
        self._tf.add_tuples(transforms, "/tf")
        self._pipeline.add_tf(transforms)

    def _on_tf_static(self, msg: Any) -> None:
        self._tf.add(msg.transforms, "/tf_static")
        self._pipeline.add_tf(tf_transforms_from_msg(msg), True)

