"""ROS 2 wiring: the calibration node (its parameters, inputs, outputs, solve runner and
guidance services), the publisher of a stored result (``axbycz_publish``), the result
messages, the program around a node and its clean stop, the process and service client
helpers, the ROS_DOMAIN_ID claimer. Imports `core`, `data` and `io`; never `sim` or `apps`;
plain Python belongs below (`test_layers`).

`main` and `publish_main` are the console scripts ``calibration_node`` and
``axbycz_publish``: each installs the clean-stop signal handlers first (`ros.signals`: a
Ctrl-C while rclpy is still loading ends it with exit 0), then loads its module (which
imports rclpy at its top) and says in one line, exit 2, when rclpy cannot be imported.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from types import ModuleType

from axbycz_calib.ros.signals import StopSignals


def _run(prog: str, load: Callable[[], ModuleType], argv: Sequence[str] | None) -> int:
    stop = StopSignals().install()
    try:
        mod = load()
    except (ImportError, OSError) as exc:  # no ROS 2 here, or its shared libraries not on the path
        if isinstance(exc, ImportError) and (exc.name or "").startswith("axbycz_calib"):
            raise
        print(f"{prog}: error: rclpy cannot be imported ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    if stop.requested:  # stopped while rclpy was loading
        stop.ignore()
        return 0
    return int(mod.main(argv, stop))


def _node() -> ModuleType:
    from axbycz_calib.ros import node  # imports rclpy at its top

    return node


def _publish() -> ModuleType:
    from axbycz_calib.ros import publish  # imports rclpy at its top

    return publish


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``calibration_node`` (see `axbycz_calib.ros.node.main`)."""
    return _run("calibration_node", _node, argv)


def publish_main(argv: Sequence[str] | None = None) -> int:
    """Console script ``axbycz_publish`` (see `axbycz_calib.ros.publish.main`)."""
    return _run("axbycz_publish", _publish, argv)
