"""``python -m axbycz_calib.ros``: the node as the console script ``calibration_node`` runs it
(`axbycz_calib.ros.main`: one line, exit 2, where rclpy cannot be imported)."""

import sys

from axbycz_calib.ros import main

sys.exit(main())
