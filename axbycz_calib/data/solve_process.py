"""The solve in a process of its own, so that the caller's interpreter stays free while it runs.

Owns: one long-lived child process (``python -m axbycz_calib.data.solve_process``, in a
session of its own, so a terminal's Ctrl-C reaches only the caller), the hand-over of
the samples and settings to it (pickled arrays over a pipe), and the answer coming back:
the `solve.Outcome`, or the exception the solve raised, with the solve's log records,
which are logged again in the caller (its `logging` configuration applies).

Why: numpy code holds Python's GIL for much of its time, and a thread waiting for the GIL
gets it only every switch interval; a solve in a thread of the node delayed every callback
of its executor (the other services answered 0.5-7.9 s late during a 30 000-sample solve).
With the solve in a child, the node's interpreter only waits on a pipe.

`ProcessSolve()(smp, settings, lost)` is a drop-in for `solve.solve` (same result, same
exceptions), one call at a time; `ProcessSolve.run(func, *args)` runs another module-level
solve the same way (a cell's: `cell_solve.solve_cell`). The child starts when the `ProcessSolve` is made (its
imports overlap the caller's start-up), is started again when it died (the solve that was
running then raises `CalibrationError`), and ends with `close` or when its stdin closes
(the caller died).
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import signal
import subprocess
import sys
import threading
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, TypeVar

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.data.params import Settings
from axbycz_calib.data.solve import Outcome, solve
from axbycz_calib.data.store import Samples

__all__ = ["ProcessSolve", "main"]

T = TypeVar("T")
_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])  # the folder holding axbycz_calib/


class ProcessSolve:
    """`solve.solve` in a child process (see the module docstring)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # one call at a time
        self._proc: subprocess.Popen[bytes] | None = None
        self._closed = False
        self._start()

    def _start(self) -> subprocess.Popen[bytes]:
        env = dict(os.environ)
        # The child imports this very package, wherever it was imported from here.
        env["PYTHONPATH"] = os.pathsep.join(p for p in (_PACKAGE_ROOT, env.get("PYTHONPATH")) if p)
        self._proc = subprocess.Popen([sys.executable, "-m", __name__], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, env=env, start_new_session=True)
        return self._proc

    @property
    def pid(self) -> int | None:
        """The child's pid (None once closed)."""
        return None if self._proc is None else self._proc.pid

    def __call__(self, smp: Samples, settings: Settings, lost: str | None = None) -> Outcome:
        return self.run(solve, smp, settings, lost)

    def run(self, func: Callable[..., T], *args: Any) -> T:
        """``func(*args)`` in the child: ``func`` a module-level function (pickled by its
        name), the arguments and the answer pickled; its exceptions raised here."""
        with self._lock:
            if self._closed:
                raise CalibrationError("the solver process was closed (shutting down): no solve")
            proc = self._proc
            if proc is None or proc.poll() is not None:
                proc = self._start()
            assert proc.stdin is not None and proc.stdout is not None
            try:
                pickle.dump((func, args), proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                proc.stdin.flush()
                kind, value, records = pickle.load(proc.stdout)
            except (OSError, EOFError, pickle.UnpicklingError):
                self._proc = None
                code = proc.poll() if self._closed else _reap(proc)
                raise CalibrationError(f"the solver process (pid {proc.pid}) ended during the solve"
                                       + (" (shutting down)" if self._closed else f" (exit code {code})")) from None
        for name, level, text in records:
            logging.getLogger(name).log(level, text)
        if kind == "ok":
            return value  # type: ignore[no-any-return]
        if isinstance(value, BaseException):
            raise value
        raise RuntimeError(f"the solve failed in the solver process: {value}")

    def close(self) -> None:
        """End the child (a solve running in it is abandoned: its call raises)."""
        self._closed = True
        proc = self._proc
        if proc is None:
            return
        proc.kill()
        _reap(proc)
        for f in (proc.stdin, proc.stdout):
            if f is not None:
                with contextlib.suppress(OSError):
                    f.close()


def _reap(proc: subprocess.Popen[bytes]) -> int | None:
    try:
        return proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


class _Collect(logging.Handler):
    """The child's log records, to be sent back with the answer."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.records: list[tuple[str, int, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append((record.name, record.levelno, record.getMessage()))


def _answer(request: tuple[Callable[..., Any], tuple[Any, ...]], collect: _Collect) -> tuple[str, Any, list[Any]]:
    collect.records = []
    func, args = request
    try:
        return "ok", func(*args), collect.records
    except CalibrationError as exc:
        return "error", exc, collect.records
    except Exception as exc:  # a bug: its traceback, as text
        text = f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"
        return "crash", text, collect.records


def _serve(stdin: IO[bytes], stdout: IO[bytes]) -> int:
    collect = _Collect()
    lib = logging.getLogger("axbycz_calib")
    lib.addHandler(collect)
    lib.setLevel(logging.INFO)
    while True:
        try:
            request = pickle.load(stdin)
        except (EOFError, OSError):
            return 0  # the caller closed the pipe or died
        out = _answer(request, collect)
        try:
            data = pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL)
        except (pickle.PicklingError, TypeError, AttributeError) as exc:  # an exception that does not pickle
            data = pickle.dumps(("crash", f"{out[1]!r} (not picklable: {exc})", out[2]))
        try:
            stdout.write(data)
            stdout.flush()
        except OSError:  # the caller is gone
            return 0


def main() -> int:
    """The child: answer solve requests on stdin until it closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the caller decides when the child ends
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing printed can corrupt the answers
    return _serve(stdin, stdout)


if __name__ == "__main__":
    sys.exit(main())
