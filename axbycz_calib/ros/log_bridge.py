"""The package's Python log records (logger ``axbycz_calib``) forwarded to a node's rclpy logger.

Owns: the one `logging.Handler` of a node process. The library below ros/ logs with
``logging.getLogger(__name__)`` and never configures logging; the node installs this
handler (`forward_to`) so those lines appear on /rosout and the console with the node's
name, at their severity.
"""

from __future__ import annotations

import logging

from rclpy.impl.rcutils_logger import RcutilsLogger

__all__ = ["RclpyHandler", "forward_to"]

LIBRARY_LOGGER = "axbycz_calib"


class RclpyHandler(logging.Handler):
    """Sends each record's message to an rclpy logger (`node.get_logger()`)."""

    def __init__(self, ros_logger: RcutilsLogger) -> None:
        super().__init__()
        self._ros = ros_logger

    def emit(self, record: logging.LogRecord) -> None:
        try:
            msg = record.getMessage()
            ros = self._ros
            # One call per severity, each on its own line: rclpy refuses a call site whose
            # severity changes between calls.
            if record.levelno >= logging.ERROR:
                ros.error(msg)
            elif record.levelno >= logging.WARNING:
                ros.warning(msg)
            elif record.levelno >= logging.INFO:
                ros.info(msg)
            else:
                ros.debug(msg)
        except Exception:
            self.handleError(record)


def forward_to(ros_logger: RcutilsLogger) -> RclpyHandler:
    """Forward the package's records of level INFO and above to `ros_logger`, replacing
    the handler an earlier call installed (one per process); returns the handler."""
    lib = logging.getLogger(LIBRARY_LOGGER)
    for h in list(lib.handlers):
        if isinstance(h, RclpyHandler):
            lib.removeHandler(h)
    handler = RclpyHandler(ros_logger)
    lib.addHandler(handler)
    lib.setLevel(logging.INFO)
    lib.propagate = False  # the node's records go to rclpy only, not also to a root handler
    return handler
