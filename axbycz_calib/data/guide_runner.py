"""When the guidance runs, and the capture log lines that carry its result.

Owns: the captures not yet logged, the newest `guidance.Guidance` and one `Guidance.row`
per capture or removal, and where the guidance runs -- in a thread of its own (the node:
the intake never waits for it; captures arriving meanwhile are guided together, at most
once per `GUIDE_GAP` s), in line after each capture (the replay that logs as it goes), or
later (the replay that does not): each capture's guidance then runs at `settle`, on the
samples that capture had (a prefix of the append-only store), so the rows, the newest
guidance and the log lines are those of the in-line run. The guidance always runs
outside the pipeline's data lock; `lock` makes it one at a time and is taken before the
data lock by whoever needs both.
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
    """Runs `guide` on the samples of `view(n)` (called under `data_lock`: the first n
    samples, all when None, and the settings to guide with). `captured` is called under
    `data_lock`; the rest takes it as needed. `later`: guide at `settle` (without the thread)."""

    def __init__(self, guide: Guide, data_lock: threading.Lock,
                 view: Callable[[int | None], tuple[Samples, Settings]], thread: bool, label: str = "",
                 later: bool = False) -> None:
        self.guide = guide
        self._label = f"{label}: " if label else ""  # a cell's marker robot: its log lines name it
        self.lock = threading.Lock()
        self._data_lock = data_lock
        self._view = view
        self.new: list[tuple[int, float]] = []  # captures not yet logged (read without the lock: a hint)
        self.guidance: Guidance | None = None  # read and written under the data lock
        self.rows: list[dict[str, Any]] = []
        # later: each batch of captures with the number of samples it was guided on
        self._later: list[tuple[list[tuple[int, float]], int]] | None = [] if later and not thread else None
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
        with the thread, only wake it; later, only note them."""
        if self._wake is not None:
            self._wake.set()
            return
        if self._later is not None:
            with self._data_lock:
                new, self.new = self.new, []
            if new:  # the batch's newest was stored last: the store then held its index + 1 samples
                self._later.append((new, new[-1][0] + 1))
            return
        self._guide_new()

    def settle(self) -> None:
        """Later: the guidance of every capture noted, in order, each on the samples it had
        (what the in-line run would have given; before the samples or the settings change)."""
        if self._later is None:
            return
        self.after_capture()
        with self.lock:
            batches, self._later = self._later, []
            for new, n in batches:
                with self._data_lock:
                    smp, s = self._view(n)
                self._guide_batch(new, smp, s)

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
                smp, s = self._view(None)
            if new:
                self._guide_batch(new, smp, s)

    def _guide_batch(self, new: list[tuple[int, float]], smp: Samples, s: Settings) -> None:
        """The guidance of `smp` and the capture lines of `new` (under `lock`)."""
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
        if self._later is not None:
            self._later.clear()
