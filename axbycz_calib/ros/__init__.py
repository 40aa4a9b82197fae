"""ROS 2 wiring: the calibration node, the tf-tree bookkeeping, the ROS_DOMAIN_ID claimer.
Imports `core`, `data` and `io`; never `sim` or `apps`.
"""
