"""The per-message path: the checks every incoming pose passes, and its hand-off to the synchronizer.

Owns: the per-stream message and drop counters, the expected parent frame of each
stream, the removal of `time_offset` from the tracker's stamps, and the rules: a pose
with a non-number field is "malformed", with NaN or inf "non_finite", a quaternion of
norm ~0 "zero_quaternion", of a norm off 1 by more than `QUAT_NORM_TOLERANCE`
"non_unit_quaternion", a parent frame other than the expected one "frame_id"; a
quaternion slightly off unit is normalized. ("duplicate" and "late" are the
synchronizer's counts, reported in the same table.) A pose that passes goes to
`Synchronizer.add`, whose triplets go to the owner's callback, all under the owner's
lock. Runs once per message: plain float arithmetic, no numpy (its per-call overhead
would cost more than all of this), and no call but `Synchronizer.add` for a good pose.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable, Sequence
from typing import Any

from axbycz_calib.data.sync import Synchronizer, Triplet

__all__ = ["Intake", "DROP_REASONS", "QUAT_NORM_TOLERANCE"]

#: A quaternion whose norm is off 1 by more than this is refused, not normalized. Float32
#: storage and sloppy drivers give 1e-7 .. 1e-4; a wrong field order or a scaled vector
#: gives far more.
QUAT_NORM_TOLERANCE = 0.01

#: Reasons a single pose is dropped (per stream, in counters as "dropped.<S>.<reason>").
DROP_REASONS = ("malformed", "non_finite", "zero_quaternion", "non_unit_quaternion", "frame_id", "duplicate", "late")

_LO2 = (1.0 - QUAT_NORM_TOLERANCE) ** 2
_HI2 = (1.0 + QUAT_NORM_TOLERANCE) ** 2
# A norm this close to 1 is what any float unit quaternion has: left as it is (every
# consumer renormalizes anyway); only real drift is normalized.
_UNIT_LO, _UNIT_HI = 1.0 - 1e-12, 1.0 + 1e-12


class Intake:
    """Poses of streams 0, 1, 2 (A, B, C) into `sync` under `lock`; the triplets they
    complete go to `on_triplets` (still under `lock`)."""

    def __init__(self, lock: threading.Lock, sync: Synchronizer, frames: list[str], offset: float,
                 on_triplets: Callable[[Sequence[Triplet]], None]) -> None:
        self._lock = lock
        self._sync = sync
        self.frames = frames  # per stream: the expected header.frame_id ("" takes any)
        self._offset = offset  # removed from the tracker's (stream 1's) stamps
        self._on_triplets = on_triplets
        self.messages = [0, 0, 0]
        self.drops: list[dict[str, int]] = []
        self.reset_counters()

    def reset_counters(self) -> None:
        """Zero the message and drop counts (the caller holds the lock)."""
        self.messages = [0, 0, 0]
        self.drops = [dict.fromkeys(DROP_REASONS, 0) for _ in range(3)]

    def malformed(self, i: int) -> None:
        """Count a message of stream i that did not even decode into a pose."""
        with self._lock:
            self.messages[i] += 1
            self.drops[i]["malformed"] += 1

    def add(self, i: int, stamp: Any, frame_id: Any, x: Any, y: Any, z: Any,
            qx: Any, qy: Any, qz: Any, qw: Any) -> None:
        """Check one message's fields and pass the pose on, or count why it was dropped."""
        if i == 1 and self._offset:
            # the tracker's stamps are late by time_offset (a bad stamp is counted below)
            with contextlib.suppress(TypeError):
                stamp = stamp - self._offset
        with self._lock:
            self.messages[i] += 1
            try:
                # One sum is NaN or inf exactly when some term is (or the sum overflows,
                # which only absurd values do): a cheap all-finite test.
                total = stamp + x + y + z + qx + qy + qz + qw
                n2 = qx * qx + qy * qy + qz * qz + qw * qw
            except TypeError:
                self.drops[i]["malformed"] += 1
                return
            if total - total != 0.0:
                self.drops[i]["non_finite"] += 1
                return
            if not _UNIT_LO <= n2 <= _UNIT_HI:
                if n2 > _HI2 or n2 < _LO2:
                    self.drops[i]["zero_quaternion" if n2 < 1e-12 else "non_unit_quaternion"] += 1
                    return
                n = math.sqrt(n2)
                qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
            want = self.frames[i]
            if want and frame_id != want:
                self.drops[i]["frame_id"] += 1
                return
            trips = self._sync.add(i, stamp, (x, y, z, qx, qy, qz, qw))
            if trips:
                self._on_triplets(trips)
