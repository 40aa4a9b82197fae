"""The node's guidance services (issue 12), mixed into `ros.node.CalibrationNode`.

Wiring only: ``~/suggest`` answers the latest `data.guidance.Guidance` hint,
``~/list_samples`` the pipeline's `sample_lines`, ``~/remove_last`` calls
`Pipeline.remove_last` (a removal record in the samples file); the latched
``~/samples_markers`` MarkerArray is `data.markers.sample_markers` through `ros.markers`,
republished when the guidance changes; ``auto_calibrate`` starts the node's solve worker
once every predicted sigma is below its target. All three services are in the node's
quick-service group, so they answer while a solve runs in its worker thread.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from rclpy.task import Future
from std_srvs.srv import Trigger

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.data.markers import sample_markers
from axbycz_calib.ros.markers import marker_array

__all__ = ["GuidanceServices"]


class GuidanceServices:
    """Mixin of `CalibrationNode` (uses its pipeline, settings, solve worker and locks)."""

    _pipeline: Any
    _settings: Any
    _state_lock: threading.Lock
    _solving: bool
    _solve_started: float
    _markers_pub: Any
    _log: Any
    _solve_worker: Any
    get_clock: Any

    def _setup_guidance(self) -> None:
        node: Any = self
        group = node._service_group
        node.create_service(Trigger, "~/suggest", self._on_suggest, callback_group=group)
        node.create_service(Trigger, "~/list_samples", self._on_list_samples, callback_group=group)
        node.create_service(Trigger, "~/remove_last", self._on_remove_last, callback_group=group)
        self._markers_shown: Any = False  # the guidance the markers show (False: none published yet)
        self._auto_n = -1  # the sample count auto_calibrate last calibrated at

    def _on_suggest(self, request: Any, response: Any) -> Any:
        g = self._pipeline.guidance()
        response.success = g is not None
        response.message = g.hint if g is not None else "capture a first sample"
        return response

    def _on_list_samples(self, request: Any, response: Any) -> Any:
        lines = self._pipeline.sample_lines()
        response.success = True
        response.message = "\n".join(lines) if lines else "no samples"
        return response

    def _on_remove_last(self, request: Any, response: Any) -> Any:
        try:
            response.message = self._pipeline.remove_last()
            response.success = response.message != "no sample to remove"
        except CalibrationError as exc:
            response.success, response.message = False, f"not removed: {exc}"
        self._publish_markers()
        return response

    def _publish_markers(self) -> None:
        """~/samples_markers, when the guidance changed since the last time."""
        g = self._pipeline.guidance()
        if g is self._markers_shown:
            return
        self._markers_shown = g
        s = self._settings
        specs = sample_markers(self._pipeline.samples(), g, s.sensor_base_frame, s.marker_base_frame)
        self._markers_pub.publish(marker_array(specs, self.get_clock().now().to_msg()))

    def _auto_calibrate(self, g: Any) -> None:
        """auto_calibrate: solve by itself once every predicted sigma is below its target."""
        if not (self._settings.auto_calibrate and g is not None and g.enough and g.n != self._auto_n):
            return
        with self._state_lock:
            if self._solving:
                return
            self._solving = True
            self._solve_started = time.monotonic()
        self._auto_n = g.n
        self._log("info", f"auto_calibrate: every predicted sigma is below its target with {g.n} samples: calibrating")

        def work() -> None:
            try:
                self._solve_worker(Future())
            finally:
                with self._state_lock:
                    self._solving = False

        threading.Thread(target=work, name="axbycz_auto_solve", daemon=True).start()
