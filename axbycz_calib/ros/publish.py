"""The node ``axbycz_publish`` (console script ``axbycz_publish``): restore a calibration at boot.

Reads a result file -- a path, or the name of a calibration the calibration node stored
with ``calibration_name`` (`io.named`) -- and latches its transforms on ``/tf_static`` and
the three PoseWithCovarianceStamped topics ``~/robot_robot``, ``~/hand_eye``,
``~/tool_flange`` (transient local: a subscriber joining later still gets them), then keeps
running until SIGINT/SIGTERM (`ros.run`: a clean stop, exit 0). Before publishing on
/tf_static it listens to /tf and /tf_static for ``tf_check_time`` s (default 3: DDS
discovery of the publishers already running takes up to that) and applies the
calibration node's tf-safety check (`data.heard_tree`: no second parent, no loop); on a conflict
it publishes nothing on /tf_static and says why (and says so too when a publisher found
later conflicts). A missing, unreadable or wrong-schema
file, or a bad parameter, is one line and exit 2.

A cell result (`io.cell_result`: several marker robots) latches X once and every
robot's Y and Z: on /tf_static (the same checks, over all of them) and on ``~/hand_eye``
and ``~/<robot>/robot_robot``, ``~/<robot>/tool_flange``.

Parameters: ``result`` (path or name), ``publish`` (which of X, Y, Z go on /tf_static,
default XYZ: e.g. XZ once Y lives in the cell's URDF), ``tf_check_time`` (s), and the
optional frame renames ``sensor_base_frame`` ... ``tool_frame`` ('' = as in the file).

Usage::

    ros2 run axbycz_calib axbycz_publish --ros-args -p result:=cell_a
    ros2 launch axbycz_calib publish.launch.py result:=cell_a publish:=XZ
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node

from axbycz_calib.core.errors import CalibrationError, UsageError
from axbycz_calib.data.heard_tree import HeardTree
from axbycz_calib.io import named
from axbycz_calib.io.cell_result import is_cell_result, read_cell_result
from axbycz_calib.io.result import KEYS, ResultRecord, read_result
from axbycz_calib.ros.inputs import TF_QOS, TF_STATIC_QOS
from axbycz_calib.ros.messages import pose_with_covariance, result_transforms, tf_message_type
from axbycz_calib.ros.outputs import LATCHED, RESULT_TOPICS
from axbycz_calib.ros.run import run
from axbycz_calib.ros.signals import StopSignals

__all__ = ["PublishNode", "NODE_NAME", "main", "parse_publish"]

NODE_NAME = "axbycz_publish"
#: How long to listen to /tf and /tf_static before publishing (s). Fast DDS answers a new
#: participant at its next announcement, up to ~3 s later: measured here, a transform
#: latched by a running process reached a new one 0.04-3.04 s after its start (5 runs).
TF_CHECK_TIME = 3.0

#: Frame rename parameter -> (unknown, end) it renames.
_RENAMES = {
    "sensor_hand_frame": ("X", "parent"), "eye_frame": ("X", "child"),
    "sensor_base_frame": ("Y", "parent"), "marker_base_frame": ("Y", "child"),
    "marker_flange_frame": ("Z", "parent"), "tool_frame": ("Z", "child"),
}


def parse_publish(text: str) -> tuple[str, ...]:
    """The unknowns named by a ``publish`` value ("XYZ", "X,Z", "xz", "" = none), in tf
    order; ValueError (one line) for anything else."""
    letters = [c for c in text.upper() if c not in " ,"]
    bad = sorted(set(letters) - set(KEYS))
    if bad or len(set(letters)) != len(letters):
        raise ValueError(f"parameter 'publish' must name each of X, Y, Z at most once (e.g. XYZ, XZ), got {text!r}")
    return tuple(k for k in ("Y", "X", "Z") if k in letters)


def load(result: str) -> tuple[Any, list[tuple[str, ResultRecord]]]:
    """(path, [(robot, record)]) of a ``result`` argument: one record with robot "" for a
    result file, one per solved marker robot for a cell result (`io.cell_result`);
    UsageError (one line) when it cannot be read."""
    if not result:
        raise UsageError("parameter 'result' is empty: give a result file or the name of a stored calibration")
    path = named.resolve(result)
    if not path.exists():
        where = f"no file {path}"
        if path.parent == named.store_dir():
            stored = sorted(p.stem for p in path.parent.glob("*.yaml") if not p.stem.endswith(".prev"))
            where += f" (stored calibrations: {', '.join(stored) or 'none'})"
        raise UsageError(f"result '{result}': {where}")
    try:
        if not is_cell_result(path):
            return path, [("", read_result(path))]
        cell = read_cell_result(path)
    except CalibrationError as exc:
        raise UsageError(str(exc)) from None
    robots = [(n, cell.robots[n]) for n in cell.names if n in cell.robots]
    if not robots:
        raise UsageError(f"{path}: the cell result holds no solved marker robot")
    return path, robots


class PublishNode(Node):
    """See the module docstring. Raises UsageError for a bad parameter or result file."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        result = self._param("result", "")
        publish = self._param("publish", "XYZ")
        wait = self._param("tf_check_time", TF_CHECK_TIME)
        renames = {name: self._param(name, "") for name in _RENAMES}
        try:
            self._keys = parse_publish(publish)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if not 0.0 <= wait <= 60.0:
            raise UsageError(f"parameter 'tf_check_time' must be in [0, 60] s, got {wait!r}")
        self._path, self._robots = load(result)
        cell = self._robots[0][0] != ""
        for name, frame in renames.items():
            if not frame:
                continue
            key, end = _RENAMES[name]
            if cell and key != "X" and not name.startswith("sensor_"):
                raise UsageError(f"parameter '{name}': a cell result names each marker robot's frames itself "
                                 "(rename them in the file)")
            for _, rec in self._robots:
                setattr(rec.transforms[key], end, frame)

        stamp = self.get_clock().now().to_msg()
        self._pose_pubs = []
        for i, (robot, rec) in enumerate(self._robots):
            for key, topic in RESULT_TOPICS.items():
                if key == "X" and i > 0:
                    continue  # one X for every marker robot of a cell
                name = f"~/{topic}" if key == "X" or not robot else f"~/{robot.replace(' ', '_')}/{topic}"
                pub = self.create_publisher(PoseWithCovarianceStamped, name, LATCHED)
                pub.publish(pose_with_covariance(rec.transforms[key], stamp))
                self._pose_pubs.append(pub)
        self._tf = HeardTree()
        self._tf_type, missing = tf_message_type()
        self._tf_pub = None
        self._timer = None
        self._recheck: Any = None
        frames = ", ".join(f"{k} {t.parent}->{t.child}" for _, rec in self._robots
                           for k, t in rec.transforms.items() if k in KEYS)
        topics = "~/robot_robot, ~/hand_eye, ~/tool_flange" if not cell else \
            "~/hand_eye and per robot ~/<robot>/robot_robot, ~/<robot>/tool_flange"
        self.get_logger().info(f"{self._path}: {frames}; latched on {topics}")
        if not self._keys:
            self.get_logger().info("publish is empty: nothing goes on /tf_static")
        elif self._tf_type is None:
            self.get_logger().warning(f"tf2_msgs is not importable ({missing}): NOT published on /tf_static")
        else:
            self._tf_pub = self.create_publisher(self._tf_type, "/tf_static", LATCHED)
            self.create_subscription(self._tf_type, "/tf", lambda m: self._tf.add(m.transforms, "/tf"), TF_QOS)
            self.create_subscription(self._tf_type, "/tf_static",
                                     lambda m: self._tf.add(m.transforms, "/tf_static"), TF_STATIC_QOS)
            self._timer = self.create_timer(float(wait), self._publish_tf)

    def _param(self, name: str, default: Any) -> Any:
        try:
            return self.declare_parameter(name, default).value
        except InvalidParameterTypeException:
            kind = "a string" if isinstance(default, str) else "a double (write 1.0, not 1)"
            raise UsageError(f"parameter '{name}' must be {kind}") from None

    def _publish_tf(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        stamp = self.get_clock().now().to_msg()
        transforms = [t for i, (_, rec) in enumerate(self._robots)
                      for t in result_transforms(rec, stamp, tuple(k for k in self._keys if k != "X" or i == 0))]
        problems = self._tf.claim(transforms)
        if problems:
            self.get_logger().error("NOT published on /tf_static: " + "; ".join(problems)
                                    + " -- rename the frames (parameters sensor_base_frame, ..., tool_frame), "
                                    "leave the unknown out with the 'publish' parameter, or remove the other "
                                    "publisher")
            return
        assert self._tf_pub is not None
        self._tf_pub.publish(self._tf_type(transforms=transforms))
        self.get_logger().info("published on /tf_static: " + ", ".join(
            f"{t.header.frame_id} -> {t.child_frame_id}" for t in transforms))
        # A publisher discovered later can still conflict: say so once.
        edges = [(t.header.frame_id, t.child_frame_id) for t in transforms]
        self._recheck = self.create_timer(1.0, lambda: self._check_later(edges))

    def _check_later(self, edges: list[tuple[str, str]]) -> None:
        problems = self._tf.conflicts(edges)
        if problems:
            self.destroy_timer(self._recheck)
            self.get_logger().error("another publisher now conflicts with what is on /tf_static: "
                                    + "; ".join(problems))

    def stop_outputs(self) -> None:
        """Nothing runs in the background: nothing to stop."""

    def close(self) -> None:
        print(f"[INFO] [{NODE_NAME}]: stopped", file=sys.stderr, flush=True)


def _parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog="axbycz_publish",
        description="latch a calibration result on /tf_static; parameters via --ros-args -p result:=PATH|NAME "
                    "(docs/ROS.md)")


def main(argv: Sequence[str] | None = None, stop: StopSignals | None = None) -> int:
    """Console script ``axbycz_publish``: exit 0 on SIGINT/SIGTERM, 2 on a bad start-up."""
    return run("axbycz_publish", PublishNode, _parser(), argv, stop)


if __name__ == "__main__":
    sys.exit(main())

