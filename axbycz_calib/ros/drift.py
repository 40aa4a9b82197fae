"""The node's drift watch: the services ``~/verify`` and ``~/repair``, and `DriftServices.poll`
(called by the node's /diagnostics timer: no timer of its own, one entity less in the
executor's wait set) that feeds every new sample to the watch (wiring only).

The watch is `data.drift_watch.Watch` (the offline replay's own) against the reference:
``watch_result`` (a result file or calibration name, read at start: `io.reference`), else,
and after each later result the node puts out (a calibration, a repair), that result, from
the samples captured after it (or after ``~/reset``). Its state goes to ``/diagnostics``
(`DriftServices.watch`, read by the node's report) and one log line whenever it changes.
``~/verify`` answers the verification of those samples in one line; ``~/repair`` refits
the moved transform alone and puts the repaired result out like any result (topics,
/tf_static, the result file, the named calibration keeping its ``.prev``) through the
node's `SolveRunner`; ``drift_action: repair`` does so by itself once
`Watch.ready_to_repair`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger

from axbycz_calib.core.drift import MOVED, OK
from axbycz_calib.core.errors import CalibrationError, UsageError
from axbycz_calib.data.drift_watch import Watch, verdict_line
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.io.reference import Reference, load_reference, reference_of, repaired_record
from axbycz_calib.io.result import ResultRecord
from axbycz_calib.ros.outputs import Outputs
from axbycz_calib.ros.solve import SolveRunner

__all__ = ["DriftServices"]


class DriftServices:
    """The drift watch's services and timer of `node` (see the module docstring)."""

    def __init__(self, node: Node, pipeline: Pipeline, outputs: Outputs, runner: SolveRunner,
                 settings: Callable[[], Settings], group: CallbackGroup, coroutines: Any = None) -> None:
        self._node = node
        self._pipeline = pipeline
        self._outputs = outputs
        self._runner = runner
        self._settings = settings
        self._ref: Reference | None = None
        self._seen: ResultRecord | None = None  # the last node result the reference was taken from
        self.watch: Watch | None = None
        self._repaired_alarms = 0  # drift_action repair: alarms already repaired
        s = settings()
        if s.watch_result:
            try:
                self._start(load_reference(s.watch_result, s), len(pipeline))
            except CalibrationError as exc:
                raise UsageError(f"watch_result: {exc}") from None
            node.get_logger().info(f"drift watch: against {self._ref.where if self._ref else ''}")
        node.create_service(Trigger, "~/verify", self._on_verify, callback_group=group)
        if coroutines is not None:  # the EventsExecutor cannot serve a coroutine: `ros.calibrate_service`
            coroutines.add("~/repair", self._on_repair)
            self._executor = coroutines.executor
        else:
            node.create_service(Trigger, "~/repair", self._on_repair, callback_group=group)
            self._executor = None

    def _start(self, ref: Reference, first: int) -> None:
        self._ref = ref
        self.watch = Watch(ref.poses, ref.covariance, ref.noise, first, ref.drift, ref.model)
        self._repaired_alarms = 0

    def _follow_results(self) -> None:
        """A new result of the node (a calibration, a repair) becomes the reference."""
        rec = self._outputs.last_record
        if rec is None or rec is self._seen:
            return
        self._seen = rec
        try:
            ref = reference_of(rec, self._settings(), "the latest result")
        except CalibrationError as exc:  # e.g. method paper: no covariance
            self._node.get_logger().warning(f"drift watch: not watching the latest result: {exc}")
            return
        self._start(ref, len(self._pipeline))
        self._node.get_logger().info(f"drift watch: watching the samples after the latest result "
                                     f"(from sample {len(self._pipeline)})")

    def poll(self) -> None:
        """Feed the samples captured since the last call to the watch (one at a time)."""
        if not self._settings().drift_watch:
            return
        self._follow_results()
        w = self.watch
        if w is None:
            return
        n = len(self._pipeline)
        if n < w.first + len(w):  # ~/reset (or ~/remove_last): watch the samples from here on
            assert self._ref is not None
            self._start(self._ref, n)
            return
        if n == w.first + len(w):
            return
        smp = self._pipeline.samples()
        sl = slice(w.first + len(w), n)
        for i in range(sl.start, sl.stop):  # one at a time, as they were captured
            for line in w.add(smp.A[i : i + 1], smp.B[i : i + 1], smp.C[i : i + 1], smp.stamps[i : i + 1]):
                self._log(line)
        self._auto_repair()

    def _log(self, line: str) -> None:
        st = self.watch.status.state if self.watch is not None else OK
        if st == OK:
            self._node.get_logger().info(line)
        else:
            self._node.get_logger().warning(line)

    def _auto_repair(self) -> None:
        s, w = self._settings(), self.watch
        if s.drift_action != "repair" or w is None or w.status.state != MOVED:
            return
        if len(w.alarms) <= self._repaired_alarms or self._runner.busy:
            return
        if not w.ready_to_repair(s.target_sigma_deg, s.target_sigma_mm):
            return
        self._repaired_alarms = len(w.alarms)
        got = self._repaired()
        if isinstance(got, str):
            self._node.get_logger().warning(f"drift_action repair: {got}")
            return
        self._runner.start(lambda: (lambda: self._put_out(got)), "drift_action repair")

    def _repaired(self) -> ResultRecord | str:
        """The repaired result, or why not."""
        if self.watch is None or self._ref is None:
            return "no calibration to repair (call ~/calibrate or set watch_result)"
        try:
            got = self.watch.repair()
        except CalibrationError as exc:
            return f"not repaired: {exc}"
        return repaired_record(self._ref, got.repair, got.residuals, "live repair",
                               {"node": self._node.get_fully_qualified_name(), "first_sample": got.first})

    def _put_out(self, record: ResultRecord) -> tuple[bool, str]:
        ok, answer = self._outputs.put_out(record, self._settings(), None)
        rep = record.extra["repair"]
        return ok, f"repaired {rep['transform']} from {rep['samples']} samples (the other two held): {answer}"

    def _on_verify(self, request: Any, response: Any) -> Any:
        self._follow_results()
        if self.watch is None:
            response.success = False
            response.message = "no calibration to verify (call ~/calibrate or set watch_result)"
            return response
        try:
            v = self.watch.verify()
        except CalibrationError as exc:
            response.success, response.message = False, str(exc)
            return response
        response.success = True
        response.message = verdict_line(v)
        return response

    async def _on_repair(self, request: Any, response: Any) -> Any:
        self.poll()  # every sample captured so far
        got = self._repaired()
        if isinstance(got, str):
            response.success, response.message = False, got
            return response
        answer = self._runner.start(lambda: (lambda: self._put_out(got)), "~/repair",
                                    self._executor or self._node.executor)
        if isinstance(answer, str):
            response.success, response.message = False, answer
        else:
            response.success, response.message = await answer
        return response
