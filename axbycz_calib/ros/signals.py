"""A clean stop on SIGINT and SIGTERM for our node programs, however many arrive and whenever.

A terminal's Ctrl-C reaches both ``ros2 launch`` and the node (one process group), and
launch then sends the node a second SIGINT (and SIGTERM after its timeout). Python's default
SIGINT handler raises KeyboardInterrupt wherever the main thread happens to be -- inside
``destroy_node``, half-way through writing a sample -- and rclpy chains to it. So before
rclpy is initialised, `StopSignals.install` puts in handlers that only set an event:
rclpy's own handlers (installed by ``rclpy.init``) chain to these, shut the context down on
the first signal (the executor's spin ends with ExternalShutdownException), and every later
signal is ignored while the program closes its files and exits 0. Once it is done,
`ignore` sets SIG_IGN: Python's finalization resets every signal it handles to the default
action (a SIGINT then would end the process with -2 after a clean shutdown), but leaves an
ignored one ignored. Needs no rclpy.

The handler only assigns a flag: a ``threading.Event.set`` there takes a lock, and a second
signal landing inside the first handler's ``set`` then waits forever for the lock its own
thread holds (seen in CI: "stopped:" printed, the process never exited).
"""

from __future__ import annotations

import signal
from types import FrameType

__all__ = ["StopSignals"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """Catches SIGINT/SIGTERM once installed; `requested` once one arrived."""

    def __init__(self) -> None:
        self._requested = False

    def install(self) -> StopSignals:
        """Replace the handlers of SIGINT and SIGTERM (call in the main thread, before rclpy.init)."""
        for sig in _SIGNALS:
            signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self._requested = True  # no lock: see the module docstring

    def ignore(self) -> None:
        """From now on SIGINT and SIGTERM are ignored (the program has shut down)."""
        for sig in _SIGNALS:
            signal.signal(sig, signal.SIG_IGN)

    @property
    def requested(self) -> bool:
        return self._requested
