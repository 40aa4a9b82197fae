"""``~/calibrate`` (and any other coroutine service, `add`) on a node and an executor of its
own, so that the node itself may run on any executor.

Owns: a helper node (``<node name>_calibrate`` in the node's namespace, no global
arguments, no parameter services) serving the node's resolved ``~/calibrate`` name, spun
by a SingleThreadedExecutor in a thread of its own, and its end. Why: rclpy's
EventsExecutor (the node's default executor: about a third of the SingleThreadedExecutor's
CPU per message) sends whatever a service callback returns at once, so it cannot serve a
coroutine that awaits a solve running elsewhere, and ``~/calibrate`` answers when its solve
has ended. The callback given is that coroutine; it gets the helper's executor (for the
Future it awaits).
"""

from __future__ import annotations

import threading
from collections.abc import Awaitable, Callable
from typing import Any

import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

__all__ = ["CalibrateService"]

#: The helper's executor looks at the stop flag at least this often (s).
_SLICE = 0.5


class CalibrateService:
    """``~/calibrate`` of `node`, answered by ``callback(executor, request, response)``."""

    def __init__(self, node: Node, callback: Callable[[Any, Any, Any], Awaitable[Any]]) -> None:
        self.name = node.resolve_service_name("~/calibrate")
        self._node = rclpy.create_node(f"{node.get_name()}_calibrate", namespace=node.get_namespace(),
                                       context=node.context, use_global_arguments=False,
                                       start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=node.context)
        executor = self.executor

        async def on_call(request: Any, response: Any) -> Any:
            return await callback(executor, request, response)

        # reentrant: a second call is taken while the first awaits its solve (and says busy)
        self._group = ReentrantCallbackGroup()
        self._parent = node
        self._node.create_service(Trigger, self.name, on_call, callback_group=self._group)
        self.executor.add_node(self._node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, name="axbycz_calibrate_service", daemon=True)
        self._thread.start()

    def add(self, name: str, callback: Callable[[Any, Any], Awaitable[Any]]) -> None:
        """Another coroutine Trigger service of the node (`name` as "~/repair") served here."""
        self._node.create_service(Trigger, self._parent.resolve_service_name(name), callback,
                                  callback_group=self._group)

    def _spin(self) -> None:
        try:
            while not self._stop and self.executor.context.ok():
                self.executor.spin_once(timeout_sec=_SLICE)
        except ExternalShutdownException:
            pass
        except Exception:
            if self.executor.context.ok() and not self._stop:
                raise

    def close(self) -> None:
        """Stop serving and destroy the helper node (after the node's spin has ended)."""
        self._stop = True
        self._thread.join(timeout=5 * _SLICE)
        self.executor.shutdown(timeout_sec=_SLICE)
        self._node.destroy_node()
