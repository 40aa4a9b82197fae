"""ROS 2 wiring: the calibration node, the result messages, the tf-tree bookkeeping, the
process and service client helpers, the ROS_DOMAIN_ID claimer. Imports `core`, `data` and
`io`; never `sim` or `apps`.

`main` is the console script ``calibration_node``: it loads `ros.node` (which imports rclpy
at its top) and says in one line, exit 2, when rclpy cannot be imported.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``calibration_node`` (see `axbycz_calib.ros.node.main`)."""
    try:
        from axbycz_calib.ros import node
    except (ImportError, OSError) as exc:  # no ROS 2 here, or its shared libraries not on the path
        if isinstance(exc, ImportError) and (exc.name or "").startswith("axbycz_calib"):
            raise
        print(f"calibration_node: error: rclpy cannot be imported ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    return node.main(argv)
