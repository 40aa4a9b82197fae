"""The node's guidance: the services ``~/suggest``, ``~/list_samples``, ``~/remove_last``, and a
timer of its own (at ``diagnostics_period``) that republishes ``~/samples_markers`` when the guidance changed and starts
``auto_calibrate``'s solve (wiring only).

``~/suggest`` answers the latest `data.guidance.Guidance` hint, ``~/list_samples`` the
pipeline's `sample_lines` of the samples in ``list_samples_range``, ``~/remove_last`` calls
`Pipeline.remove_last` (a removal record in the samples file); a cell's
(`data.cell_pairs.CellPipelines`, `cell`) answer over every marker robot; the markers are
`data.markers.sample_markers` through the node's `Outputs`; ``auto_calibrate`` hands the
node's solve to its `SolveRunner` once every predicted sigma is below its target. The
services are in the group given (the node's quick-service group), so they answer while a
solve runs in its own process.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.data.cell_pairs import CellPipelines
from axbycz_calib.data.guidance import Guidance
from axbycz_calib.data.markers import sample_markers
from axbycz_calib.data.params import Settings, sample_range
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.ros.outputs import Outputs
from axbycz_calib.ros.solve import Job, SolveRunner

__all__ = ["GuidanceServices"]


class GuidanceServices:
    """The guidance services and timer of `node`; `settings` gives the node's current
    settings, `solve` the node's solve job (for auto_calibrate)."""

    def __init__(self, node: Node, pipeline: Pipeline, outputs: Outputs, runner: SolveRunner,
                 settings: Callable[[], Settings], solve: Job, group: CallbackGroup) -> None:
        self._node = node
        self._pipeline = pipeline
        self._outputs = outputs
        self._runner = runner
        self._settings = settings
        self._solve = solve
        self._shown: Guidance | None | bool = False  # the guidance the markers show (False: none published)
        self._auto_n = -1  # the sample count auto_calibrate last calibrated at
        self._auto_said = ""  # a cell's: the robots auto_calibrate last said it waits for
        self.cell: CellPipelines | None = None  # a cell's: the services answer over every marker robot
        node.create_service(Trigger, "~/suggest", self._on_suggest, callback_group=group)
        node.create_service(Trigger, "~/list_samples", self._on_list_samples, callback_group=group)
        node.create_service(Trigger, "~/remove_last", self._on_remove_last, callback_group=group)
        node.create_timer(settings().diagnostics_period, self._on_timer, callback_group=group)

    def _on_suggest(self, request: Any, response: Any) -> Any:
        if self.cell is not None:
            response.success, response.message = self.cell.suggest()
            return response
        g = self._pipeline.guidance()
        response.success = g is not None
        response.message = g.hint if g is not None else "capture a first sample"
        return response

    def _on_list_samples(self, request: Any, response: Any) -> Any:
        page = sample_range(self._settings().list_samples_range) or slice(None)  # checked when set
        lines = self._pipeline.sample_lines(page) if self.cell is None else self.cell.sample_lines(page)
        response.success = True
        response.message = "\n".join(lines) if lines else (
            "no samples" if not len(self.cell if self.cell is not None else self._pipeline)
            else "no samples in list_samples_range")
        return response

    def _on_remove_last(self, request: Any, response: Any) -> Any:
        try:
            if self.cell is not None:
                response.success, response.message = self.cell.remove_last()
            else:
                response.message = self._pipeline.remove_last()
                response.success = response.message != "no sample to remove"
        except CalibrationError as exc:
            response.success, response.message = False, f"not removed: {exc}"
        self._publish_markers(self._pipeline.guidance())
        return response

    def _on_timer(self) -> None:
        g = self._pipeline.guidance()
        self._publish_markers(g)
        self._auto_calibrate(g)

    def _publish_markers(self, g: Guidance | None) -> None:
        """~/samples_markers, when the guidance changed since the last time (a cell's: any robot's)."""
        if self.cell is not None:
            specs = self.cell.markers()
            if specs is not None:
                self._outputs.publish_markers(specs)
            return
        if g is self._shown:
            return
        self._shown = g
        s = self._settings()
        self._outputs.publish_markers(sample_markers(self._pipeline.samples(), g, s.sensor_base_frame,
                                                     s.marker_base_frame))

    def _auto_calibrate(self, g: Guidance | None) -> None:
        """auto_calibrate: solve by itself once every predicted sigma is below its target (a
        cell's: of every robot in view, `CellPipelines.auto_ready`, saying which are not)."""
        if not self._settings().auto_calibrate:
            return
        if self.cell is not None:
            ready, why = self.cell.auto_ready()
            n = len(self.cell)
            if not ready and why.startswith("ready: ") and why != self._auto_said:
                self._auto_said = why  # once per change: which robots hold the solve back
                self._node.get_logger().info(f"auto_calibrate: waiting: {why}")
        else:
            ready, n = g is not None and g.enough, -1 if g is None else g.n
            why = f"every predicted sigma is below its target with {n} samples"
        if not ready or n == self._auto_n or self._runner.busy:
            return
        self._node.get_logger().info(f"auto_calibrate: {why}: calibrating")
        if not isinstance(self._runner.start(self._solve, "auto_calibrate"), str):
            self._auto_n = n
