"""The program around a node: rclpy started on the command line's --ros-args, the node
created, spun until SIGINT/SIGTERM, closed and destroyed, exit 0 -- or one line and exit 2
for a start-up mistake (UsageError). Shared by ``calibration_node`` and ``axbycz_publish``.

Shutdown is clean however many signals arrive and whenever (`ros.signals.StopSignals`):
a signal before the node exists skips the spin, one during the spin ends it, any later one
is ignored; the node's ``stop_outputs`` (a solve still running publishes and
answers nothing from then on) runs before the executor is shut down, its ``close`` (files
flushed and closed) before it is destroyed.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.utilities import remove_ros_args

from axbycz_calib.core.errors import UsageError
from axbycz_calib.data.params import params_files_in, user_path
from axbycz_calib.ros.signals import StopSignals

__all__ = ["ClosableNode", "run", "SPIN_SLICE"]

#: The executor waits at most this long (s) before it looks at the stop flag again.
SPIN_SLICE = 0.5


class ClosableNode(Protocol):
    def stop_outputs(self) -> None: ...
    def close(self) -> None: ...
    def destroy_node(self) -> Any: ...


def _start_ros(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    """The program's own flags, and rclpy initialised. UsageError for a bad --ros-args part
    (rcl's message)."""
    try:
        options = parser.parse_args(remove_ros_args(argv)[1:])
        rclpy.init(args=argv)
    except Exception as exc:  # rcl's RCLInvalidROSArgsError: a missing or unparsable params file, a bad -p
        # rcl appends ", at /project/src/....c:NNN" source locations: not for users.
        raise UsageError(re.sub(r",? at /\S+:\d+", "", str(exc)).strip()) from None
    return options


class _SafeDel:
    """rclpy's ``Executor.__del__`` reads ``_sigint_gc``, which a constructor stopped half-way
    (a signal shut the context down under it) never set: an "Exception ignored ...
    AttributeError" traceback on stderr after a clean stop (seen in CI)."""

    def __del__(self) -> None:
        if hasattr(self, "_sigint_gc"):
            super().__del__()  # type: ignore[misc]


class _Single(_SafeDel, SingleThreadedExecutor):
    pass


class _Multi(_SafeDel, MultiThreadedExecutor):
    pass


def _executor(options: argparse.Namespace) -> Any:
    """The executor the options name: single (default), multi or events (rclpy's C++
    EventsExecutor, `rclpy.experimental`)."""
    kind = getattr(options, "executor", "single")
    if kind == "multi":
        return _Multi(num_threads=options.threads)
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    return _Single()


def _spin(node: Any, options: argparse.Namespace, stop: StopSignals) -> None:
    """Until SIGINT or SIGTERM shut the context down (at once when one already did)."""
    executor = None
    try:
        # Even creating the executor fails once a signal shut the context down.
        executor = _executor(options)
        executor.add_node(node)
        # In slices, not executor.spin(): after a SIGINT, axbycz_publish was seen still waiting
        # in rcl_wait 10 s later (a faulthandler dump; test_publish, about 1 run in 6 on
        # this machine), the wait set never woken; between slices the stop flag and the
        # context are read again, so a lost wake-up costs at most SPIN_SLICE.
        between = getattr(node, "between_spins", None)  # what must not run in a callback
        while not stop.requested and executor.context.ok():
            executor.spin_once(timeout_sec=SPIN_SLICE)
            if between is not None:
                between()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # SIGTERM/SIGINT shut the context down from the signal handler; a spin caught
        # between its ok-check and building the wait set raises rcl's "context is not
        # valid" instead of ExternalShutdownException (seen once in CI). Shutting down
        # is what was asked for: only an error while the context is still valid is one.
        if rclpy.ok() and not stop.requested:
            raise
    finally:
        node.stop_outputs()
        if executor is not None:
            executor.shutdown(timeout_sec=0.5)


def _shut_down(prog: str, node: ClosableNode | None) -> bool:
    """Close and destroy the node, shut rclpy down. False when closing failed (reported)."""
    ok = True
    if node is not None:
        try:
            node.close()
        except Exception as exc:  # shutting down: report, do not mask
            print(f"{prog}: error while closing: {exc}", file=sys.stderr)
            ok = False
        node.destroy_node()
    if rclpy.ok():
        rclpy.shutdown()
    return ok


def run(prog: str, make_node: Callable[[], Any], parser: argparse.ArgumentParser,
        argv: Sequence[str] | None = None, stop: StopSignals | None = None) -> int:
    """Spin `make_node()` until SIGINT/SIGTERM; exit 0, 2 on a bad start-up (one line)."""
    args = list(sys.argv if argv is None else argv)
    stop = stop or StopSignals().install()
    node = None
    try:
        options = _start_ros(parser, args)
        try:
            node = make_node()
        except UsageError as exc:
            files, msg = [user_path(f) for f in params_files_in(args)], str(exc)  # the user's, not launch's copies
            raise UsageError(msg if not files or msg.startswith(tuple(files))
                             else f"{', '.join(files)}: {msg}") from None
        except Exception:
            if not stop.requested:  # a signal during start-up: the context went away under us
                raise
        if node is not None:
            _spin(node, options, stop)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        closed = _shut_down(prog, node)
        stop.ignore()
    return 0 if closed else 1
