"""The node's one solve at a time: a worker thread, its busy flag, and the rules for its result.

`SolveRunner.start` runs a job in a worker thread unless one is running (then it answers
"busy" at once): ``~/calibrate``, ``auto_calibrate`` and any later caller share it. A job
is the solve (in the worker, no lock held) returning either a failure answer or the
function that puts its result out; that function runs under the runner's output lock and
only while the result still belongs to the node: not once `stop` was called (shutting down:
nothing published, written or answered), and not when `discard` was called since the job
started (``~/reset`` forgot the samples it solved: the result is dropped and the answer
says so). `join` waits for the worker, so the program destroys the node's entities only
after the solve has left numpy and rclpy alone. The answer is an rclpy Future that a
service coroutine awaits: its done callback wakes the executor (rclpy does not resume an
awaiting coroutine on its own when a thread sets the result).
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from typing import Any, Protocol

from rclpy.task import Future

__all__ = ["Answer", "Job", "SolveRunner", "DISCARDED"]

#: (success, one-line message): what ``~/calibrate`` answers.
Answer = tuple[bool, str]
#: A solve: a failure answer, or the function that puts its result out (and answers).
Job = Callable[[], "Answer | Callable[[], Answer]"]

#: The answer of a solve whose samples were forgotten while it ran.
DISCARDED = ("the samples this calibration solved were forgotten while it ran (~/reset): its result was "
             "dropped, nothing published or written; capture new samples and call ~/calibrate")


class _Logger(Protocol):
    def info(self, message: str) -> object: ...
    def warning(self, message: str) -> object: ...
    def error(self, message: str) -> object: ...


class SolveRunner:
    """One job at a time in a worker thread (see the module docstring)."""

    def __init__(self, logger: _Logger) -> None:
        self._logger = logger
        self._lock = threading.Lock()  # the busy flag and the generation
        self._out_lock = threading.Lock()  # held while a result goes out
        self._busy = False
        self._worker: threading.Thread | None = None  # the latest one
        self._started = 0.0
        self._generation = 0  # bumped by `discard`
        self._stopping = False
        self.last_answer = ""

    @property
    def busy(self) -> bool:
        return self._busy

    def start(self, job: Job, name: str, executor: Any = None) -> Future | str:
        """Run `job` in the worker thread (its answer logged as "`name`: ..."): the Future of
        its answer (resolved on `executor`), else why not (a solve is running, or the node is
        stopping)."""
        future = Future(executor=executor)
        if executor is not None:
            future.add_done_callback(lambda _f: None)  # a task on the executor: it wakes up
        with self._lock:
            if self._stopping:
                return "shutting down: no calibration started"
            if self._busy:
                return (f"busy: a calibration started {time.monotonic() - self._started:.1f} s ago is still "
                        "running; call again when it has answered")
            self._busy = True
            self._started = time.monotonic()
            self._worker = threading.Thread(target=self._run, args=(job, self._generation, name, future),
                                            name="axbycz_solve")
            self._worker.start()
        return future

    def _run(self, job: Job, generation: int, name: str, future: Future) -> None:
        try:
            answer: Answer | None = self._finish(job, generation)
        except Exception as exc:  # never leave the caller without an answer
            answer = None if self._stopping else (
                False, f"internal error: {type(exc).__name__}: {exc} (traceback in the node's log)")
            if answer is not None:
                self._logger.error("calibration crashed:\n" + traceback.format_exc())
        with self._out_lock:
            if answer is not None and not self._stopping:  # else the executor is gone: no answer, no log
                # One call per severity, each on its own line: rclpy refuses a call site whose
                # severity changes between calls.
                if answer[0]:
                    self._logger.info(f"{name}: {answer[1]}")
                else:
                    self._logger.warning(f"{name}: {answer[1]}")
                self.last_answer = answer[1]
            with self._lock:
                self._busy = False  # before the answer: a next call right after it is not "busy"
            if answer is not None and not self._stopping:
                future.set_result(answer)

    def _finish(self, job: Job, generation: int) -> Answer | None:
        got = job()
        with self._out_lock:
            if self._stopping:
                return None
            if generation != self._generation:
                return False, DISCARDED
            return got() if callable(got) else got

    def discard(self) -> bool:
        """The samples changed under a running solve: its result is dropped (a result going
        out is finished first). True when a solve was running."""
        with self._out_lock, self._lock:
            self._generation += 1
            return self._busy

    def stop(self) -> None:
        """From now on no job starts, and a running one publishes, writes and answers nothing."""
        with self._out_lock, self._lock:
            self._stopping = True

    def join(self, say: Callable[[str], None], abandon: Callable[[], None] | None = None) -> None:
        """Wait for a running solve to end (after `stop`), saying so with `say` first;
        `abandon` (ends the solve's process) is called once the waiting is said."""
        worker = self._worker
        if worker is None or not worker.is_alive():
            if abandon is not None:
                abandon()
            return
        say(f"stopping: waiting for the calibration started {time.monotonic() - self._started:.1f} s ago "
            "to end (its result is dropped)")
        if abandon is not None:
            abandon()
        worker.join()
        say("stopping: the calibration ended")
