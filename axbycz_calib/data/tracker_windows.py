"""The tracker window of each sample taken while moving, and the queue of those waiting for it.

Owns: the window rule -- the raw tracker (B) poses within +-(max_time_offset +
`WINDOW_MARGIN`) of the sample's stamp, as (stamp - t, pose) rows of
`core.time_offset.TRACKER_COLS`, None when fewer than two -- the offset removed from the
tracker's stamps, and the samples that wait, in capture order, until no tracker pose in
their window can still arrive (`Synchronizer.tracker_final`): so the live node and a
replay store the same window whatever the arrival interleaving. Not thread-safe: the
pipeline holds its lock around it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator

import numpy as np

from axbycz_calib.core.time_offset import TRACKER_COLS
from axbycz_calib.data.store import Sample
from axbycz_calib.data.sync import Synchronizer, Triplet

__all__ = ["TrackerWindows", "PENDING", "WINDOW_MARGIN"]

#: The tracker window of a sample taken while moving that is not complete yet (told by identity).
PENDING = np.zeros((0, TRACKER_COLS))
#: The tracker window reaches this far (s) beyond +-max_time_offset: it must hold the
#: brackets of every offset the estimate may try.
WINDOW_MARGIN = 0.05


class TrackerWindows:
    """Windows cut from `sync`'s tracker stream; `offset` (s) is recorded with each sample."""

    def __init__(self, sync: Synchronizer, offset: float, max_offset: float) -> None:
        self._sync = sync
        self.offset = offset
        self.half = max_offset + WINDOW_MARGIN
        self._waiting: deque[Sample] = deque()

    def configure(self, max_offset: float) -> None:
        self.half = max_offset + WINDOW_MARGIN

    def __len__(self) -> int:
        return len(self._waiting)

    def tracker_of(self, tr: Triplet) -> np.ndarray:
        """The window of a triplet taken while moving (`CapturePolicy`'s ``tracker_of``):
        the final one when it is complete already and no earlier sample waits, else `PENDING`."""
        if not self._waiting and self._sync.tracker_final(tr.stamp + self.half):
            return self._rows(tr.stamp)
        return PENDING

    def _rows(self, t: float) -> np.ndarray:
        rows = self._sync.tracker_window(t, self.half)
        return np.array([(tau, *p) for tau, p in rows], dtype=float).reshape(-1, TRACKER_COLS)

    def with_window(self, smp: Sample, rows: np.ndarray | None = None) -> Sample:
        """`smp` with its window (`rows`, else the one there is now) and the offset."""
        win = self._rows(smp.stamp) if rows is None else rows
        return smp._replace(tracker=win if len(win) >= 2 else None, offset=self.offset)

    def wait(self, smp: Sample) -> None:
        """Queue a sample whose window is `PENDING`."""
        self._waiting.append(smp)

    def ready(self, force: bool) -> Iterator[Sample]:
        """Take out, with their windows, the waiting samples whose window is complete (all
        when `force`: no more poses come), oldest first."""
        q = self._waiting
        while q and (force or self._sync.tracker_final(q[0].stamp + self.half)):
            yield self.with_window(q.popleft())

    def windowless(self) -> Iterator[Sample]:
        """Take out every waiting sample without a window (the synchronizer's windows were
        cleared: they are kept as static samples rather than lost)."""
        q = self._waiting
        while q:
            yield q.popleft()._replace(tracker=None, offset=self.offset)

    def now(self) -> list[Sample]:
        """The waiting samples (kept waiting) with the windows there are now."""
        return [self.with_window(s) for s in self._waiting]

    def clear(self) -> None:
        self._waiting.clear()
