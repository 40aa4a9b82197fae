"""The node's subscriptions: the pose topics of the streams whose source is a topic, and /tf
and /tf_static (wiring only, no math).

Owns: the raw subscription of a stream's topic as PoseStamped, TransformStamped or
PoseWithCovarianceStamped, each decoded by its `io.cdr` codec into the PoseInput the
offline replay makes of it (the message path as fallback) and handed to
`Pipeline.add_pose`; for ``<stream>_msg_type: auto`` following the type the topic's
publisher offers (the node says it waits for a publisher and subscribes once one shows
its pose type); with a tf stream, the raw /tf and the
/tf_static subscriptions into `Pipeline.add_tf`; and always the transforms of other
publishers into the node's `HeardTree` (the tf-safety check of its /tf_static output).
The input subscriptions take rclpy's ``qos_overrides`` (`parameters.QOS_OVERRIDES`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped, TransformStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription

from axbycz_calib.data.cell_pairs import CellIntake
from axbycz_calib.data.heard_tree import HeardTree
from axbycz_calib.data.msgs import POSE_INPUT_FROM_MSG, tf_transforms_from_msg
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.io.cdr import (
    POINT_STAMPED,
    POSE_INPUT_FROM_CDR,
    POSE_TYPES,
    pose_input_from_cdr,
)
from axbycz_calib.ros.messages import tf_transforms_of_raw
from axbycz_calib.ros.parameters import QOS_OVERRIDES

__all__ = ["Inputs", "TF_INPUT_DEPTH", "TF_QOS", "TF_STATIC_QOS"]

#: The least history depth of /tf when a stream's source is tf (one queue for every tf
#: stream; tf2's 100 lost messages of two 500 Hz trees on a loaded machine).
TF_INPUT_DEPTH = 1000
# What tf2_ros' TransformListener uses for /tf and /tf_static.
TF_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE,
                    reliability=ReliabilityPolicy.RELIABLE)
TF_STATIC_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                           reliability=ReliabilityPolicy.RELIABLE)

_CLASSES = {"PoseStamped": PoseStamped, "PoseWithCovarianceStamped": PoseWithCovarianceStamped,
            "TransformStamped": TransformStamped, "PointStamped": PointStamped}  # PointStamped: tracker_type point


class Inputs:
    """The subscriptions of `node` (see the module docstring); `tf_type` is tf2_msgs'
    TFMessage, or None where it is not importable (no tf input then). A cell's extra marker
    robot (`ros.cell`) has its own: ``streams`` ("B", "C"), ``robot`` (its name, in the lines
    about its topics), without tf (None)."""

    def __init__(self, node: Node, pipeline: Pipeline | CellIntake, settings: Settings, heard: HeardTree,
                 tf_type: Any, *, streams: tuple[str, ...] = ("A", "B", "C"), robot: str = "") -> None:
        self._node = node
        self._of = f", marker robot {robot}" if robot else ""  # in the lines about its topics
        self._pipeline = pipeline
        self._settings = settings
        self._heard = heard
        self._tf_type = tf_type
        self._logger = node.get_logger()
        self._intake_group = ReentrantCallbackGroup()  # Pipeline.add_pose is thread-safe
        self._tf_group = MutuallyExclusiveCallbackGroup()
        s = settings
        self._reliability = (ReliabilityPolicy.RELIABLE if s.qos_reliability == "reliable"
                             else ReliabilityPolicy.BEST_EFFORT)
        # Raw subscriptions: the CDR bytes are decoded by cdr.pose_input_from_cdr, the
        # offline replay's own decoder (same PoseInput bit for bit as from the message),
        # which costs less than rclpy building a message object (~20 % of the node's CPU
        # at 1 kHz); anything but the plain layout goes through the message path. "auto"
        # types are subscribed as the type the publisher offers (`_find_types`).
        self._said_type: dict[str, list[str]] = {}
        self._retype: dict[str, str] = {}  # stream -> the pose type to subscribe it as (`resubscribe`)
        topics = [k for k in streams if s.sources[k] == "topic"]
        # "auto": subscribed once the publisher shows its type (`resubscribe`): rclpy's
        # EventsExecutor refuses a subscription of another type on a topic it had one on
        self._subs = {k: self._subscribe(k, s.msg_types[k]) for k in topics if s.msg_types[k] != "auto"}
        self.waiting_types = {k for k in topics if s.msg_types[k] == "auto"}
        # a point tracker's topic (PointStamped): a pose publisher there never matches, so say so
        self._point_topic = "B" in self._subs and s.tracker_type == "point"
        # on the steady clock: with use_sim_time, /clock may come only once the node subscribes
        self._type_timer = (node.create_timer(0.2, self._find_types, callback_group=MutuallyExclusiveCallbackGroup(),
                                              clock=Clock(clock_type=ClockType.STEADY_TIME))
                            if self.waiting_types or self._point_topic else None)
        if tf_type is not None:
            self._subscribe_tf()

    @staticmethod
    def topics(node: Node, settings: Settings, tf_type: Any, streams: tuple[str, ...] = ("A", "B", "C")) -> list[str]:
        """The fully qualified topics of the subscriptions that take qos_overrides."""
        topics = [node.resolve_topic_name(settings.topics[k]) for k in streams
                  if settings.sources[k] == "topic"]
        return topics + (["/tf"] if tf_type is not None and settings.tf_chains else [])

    def _qos(self, depth: int) -> QoSProfile:
        """The inputs' QoS (a new object: rclpy applies the qos_overrides to it in place)."""
        return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE,
                          reliability=self._reliability)

    def _create(self, cls: Any, topic: str, cb: Callable[..., None], qos: QoSProfile, group: Any,
                **kwargs: Any) -> Subscription:
        """A subscription taking the qos_overrides of its topic (checked beforehand:
        `parameters.check_qos_overrides` of `topics`)."""
        return self._node.create_subscription(cls, topic, cb, qos, callback_group=group,
                                              qos_overriding_options=QOS_OVERRIDES,
                                              **kwargs)

    def _subscribe(self, stream: str, msg_type: str) -> Subscription:
        """A raw subscription of the stream's topic as `msg_type` ("auto": PoseStamped)."""
        name = "PoseStamped" if msg_type == "auto" else msg_type
        cls = _CLASSES[name]
        cb = self._intake(stream) if name == "PoseStamped" else self._typed_intake(stream, cls, name)
        return self._create(cls, self._settings.topics[stream], cb, self._qos(self._settings.qos_depth),
                            self._intake_group, raw=True)

    def _subscribe_tf(self) -> None:
        # rclpy adds QoS-event waitables to every subscription, and its executor rebuilds
        # the wait set from all of them for every message taken: the tf listener does
        # without (the pose inputs keep theirs: they warn about an incompatible publisher).
        quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
        if self._settings.tf_chains:
            # /tf is an input here, carrying every tf stream in one queue: the inputs' QoS, with
            # a history of at least TF_INPUT_DEPTH (tf2's 100 lost messages of two 500 Hz trees).
            self._create(self._tf_type, "/tf", self._on_tf_raw,
                         self._qos(max(self._settings.qos_depth, TF_INPUT_DEPTH)), self._tf_group,
                         event_callbacks=quiet, raw=True)
            on_static = self._on_tf_static
        else:
            heard = self._heard
            self._node.create_subscription(self._tf_type, "/tf", lambda m: heard.add(m.transforms, "/tf"),
                                           TF_QOS, callback_group=self._tf_group, event_callbacks=quiet)
            on_static = self._on_static_heard
        self._node.create_subscription(self._tf_type, "/tf_static", on_static, TF_STATIC_QOS,
                                       callback_group=self._tf_group, event_callbacks=quiet)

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

    def _find_types(self) -> None:
        """Follow the type a publisher offers on each "auto" topic (then stop looking); say
        once when a point tracker's topic is offered as another type."""
        if self._point_topic:
            topic = self._settings.topics["B"]
            offered = sorted({i.topic_type for i in self._node.get_publishers_info_by_topic(topic)})
            wrong = [t for t in offered if t != POINT_STAMPED]
            if wrong and self._said_type.get("B") != wrong:
                self._said_type["B"] = wrong
                self._logger.error(f"topic {topic} (B{self._of}) has type {', '.join(wrong)}, but tracker_type is "
                                   f"point (expected {POINT_STAMPED}): set tracker_type: pose for a pose tracker")
        for stream in sorted(self.waiting_types):
            topic = self._settings.topics[stream]
            offered = sorted({i.topic_type for i in self._node.get_publishers_info_by_topic(topic)})
            types = [t for t in offered if t in POSE_TYPES]
            if not types:
                if offered and self._said_type.get(stream) != offered:
                    self._said_type[stream] = offered
                    hint = (" (a tracker that measures a point: set tracker_type: point)"
                            if stream == "B" and POINT_STAMPED in offered else "")
                    self._logger.error(f"topic {topic} ({stream}{self._of}) has type {', '.join(offered)}; expected "
                                       "one of "
                                       + ", ".join(POSE_TYPES) + hint)
                continue
            self.waiting_types.discard(stream)
            self._retype[stream] = types[0].rsplit("/", 1)[-1]  # `resubscribe`: not in a callback
        if not self.waiting_types and not self._point_topic and self._type_timer is not None:
            self._type_timer.cancel()

    def resubscribe(self) -> None:
        """Subscribe the "auto" streams whose publisher showed its pose type (`_find_types`);
        called between the executor's spins (rclpy's EventsExecutor refuses a subscription
        created in a callback: "invalid allocator")."""
        while self._retype:
            stream, name = self._retype.popitem()
            self._subs[stream] = self._subscribe(stream, name)
            self._logger.info(f"{self._settings.topics[stream]} ({stream}{self._of}): publisher found, type "
                              f"geometry_msgs/msg/{name}")

    def _on_tf_raw(self, raw: bytes) -> None:
        transforms = tf_transforms_of_raw(raw, self._tf_type)
        if transforms is None:
            self._logger.warning("an undecodable /tf message was dropped")
            return
        self._heard.add_tuples(transforms, "/tf")
        self._pipeline.add_tf(transforms)

    def _on_tf_static(self, msg: Any) -> None:
        self._heard.add(msg.transforms, "/tf_static")
        self._pipeline.add_tf(tf_transforms_from_msg(msg), True)

    def _on_static_heard(self, msg: Any) -> None:
        self._heard.add(msg.transforms, "/tf_static")
