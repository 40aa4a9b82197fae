"""When the guidance runs, and the capture log lines that carry its result.

Owns: the captures not yet logged, the newest `guidance.Guidance` and one `Guidance.row`
per capture or removal, and where the guidance runs -- in a thread of its own (the node:
the intake never waits for it; captures arriving meanwhile are guided together, at most
once per `GUIDE_GAP` s) or in line after each capture (the replay). The guidance always
runs outside the pipeline's data lock; `lock` makes it one at a time and is taken before
the data lock by whoever needs both.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from axbycz_calib.data.guidance import Guidance, Guide
from axbycz_calib.data.params import Settings
from axbycz_calib.data.store import Samples

__all__ = ["GuideRunner", "GUIDE_GAP"]

_log = logging.getLogger(__name__)

#: The node's guidance thread runs at most once per this many seconds.
GUIDE_GAP = 0.25


class GuideRunner:
    """Runs `guide` on the samples of `view()` (called under `data_lock`: the samples and
    the settings to guide with). `captured` is called under `data_lock`; the rest takes it
    as needed."""

    def __init__(self, guide: Guide, data_lock: threading.Lock,
                 view: Callable[[], tuple[Samples, Settings]], thread: bool, label: str = "") -> None:
        self.guide = guide
        self._label = f"{label}: " if label else ""  # a cell's marker robot: its log lines name it
        self.lock = threading.Lock()
        self._data_lock = data_lock
        self._view = view
        self.new: list[tuple[int, float]] = []  # captures not yet logged (read without the lock: a hint)
        self.guidance: Guidance | None = None  # read and written under the data lock
        self.rows: list[dict[str, Any]] = []
        self._wake: threading.Event | None = None
        self._stop = False
        if thread:
            self._wake = threading.Event()
            threading.Thread(target=self._loop, name="axbycz_guidance", daemon=True).start()

    def captured(self, index: int, stamp: float) -> None:
        """A sample was stored (under the data lock): guide and log it (`after_capture`)."""
        self.new.append((index, stamp))

    def after_capture(self) -> None:
        """Outside the data lock: the guidance of the samples so far, then the capture lines;
        with the thread, only wake it."""
        if self._wake is not None:
            self._wake.set()
            return
        self._guide_new()

    def stop(self) -> None:
        """End the thread (the node's shutdown)."""
        self._stop = True
        if self._wake is not None:
            self._wake.set()

    def _loop(self) -> None:
        wake = self._wake
        assert wake is not None
        last = -math.inf
        while True:
            wake.wait()
            # At most one guidance per GUIDE_GAP s: captures arriving faster (a continuous
            # flood) are guided together, and the intake keeps the CPU.
            pause = last + GUIDE_GAP - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            wake.clear()
            if self._stop:
                return
            last = time.monotonic()
            self._guide_new()

    def _guide_new(self) -> None:
        with self.lock:
            with self._data_lock:
                new, self.new = self.new, []
                smp, s = self._view()
            if not new:
                return
            g = self.run(smp, s)
            for k, (idx, stamp) in enumerate(new):
                line = f"{self._label}sample {idx} captured at t = {stamp:.3f} s ({len(smp)} in total)"
                if g is not None and k == len(new) - 1:
                    line += "; " + g.log_text()
                _log.info(line)

    def run(self, smp: Samples, s: Settings, row: bool = True) -> Guidance | None:
        """The guidance of `smp` (outside the data lock, under `lock`), kept as the newest
        and, with `row`, appended to the rows; None (said) when it failed."""
        try:
            g = self.guide.update(smp, s)
        except Exception as exc:  # never let the guidance break the intake
            _log.warning(f"guidance failed: {type(exc).__name__}: {exc}")
            return None
        with self._data_lock:
            self.guidance = g
            if row:
                self.rows.append(g.row())
        return g

    def restart(self, smp: Samples, s: Settings) -> None:
        """Forget every row and capture not yet logged; the guidance of `smp` (the pipeline's
        reset, under both locks)."""
        self.guide.reset()
        self.guidance = self.guide.update(smp, s)
        self.rows = []
        self.new = []
