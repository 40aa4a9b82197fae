"""Telling a damaged pose payload from a recorded pose: `PayloadChecks`.

Owns: the checks every pose read from a bag passes before the pipeline sees it -- a
quaternion whose norm is far from 1, a value that is not finite (or absurdly large), a
stamp that jumps far from its stream's own stamps (relative to the log time) -- which
bytes damaged without a checksum to say so (MCAP chunks written without a CRC, .db3
rows, records recovered from a damaged chunk) produce, and which no recorder writes;
the count of what was kept out per stream and reason, and where the first and last
were. The pipeline's own, finer checks (`QUAT_NORM_TOLERANCE`, frames, order) still apply
to what passes.
"""

from __future__ import annotations

from typing import Any

__all__ = ["POSITION_LIMIT", "QUAT_FAR", "QUAT_FAR_HI2", "QUAT_FAR_LO2", "REASONS", "STAMP_JUMP_S",
           "PayloadChecks"]

#: A pose whose quaternion norm is off 1 by more than this is damage, not drift (the
#: pipeline refuses more than 1 % off, and normalizes less).
QUAT_FAR = 0.1
QUAT_FAR_LO2, QUAT_FAR_HI2 = (1.0 - QUAT_FAR) ** 2, (1.0 + QUAT_FAR) ** 2
#: A coordinate beyond this (m) is damage: no cell is 1000 km wide.
POSITION_LIMIT = 1e6
#: A stamp whose offset from its log time differs from the stream's by more than this (s)
#: is damage; a stream whose offset really changes (a clock step) is followed after
#: `_ADOPT` messages agree on the new one.
STAMP_JUMP_S = 10.0
_ADOPT = 3

REASONS = {
    "quaternion": "quaternion norm far from 1",
    "non_finite": "values not finite or absurd",
    "stamp": f"stamp more than {STAMP_JUMP_S:g} s off the stream's",
}


class PayloadChecks:
    """The checks of one replay, per stream key. ``check(key, pose, log_ns)`` gives None for
    a plausible `msgs.PoseInput`, else the reason (a key of `REASONS`) and counts it."""

    def __init__(self) -> None:
        self.rejected: dict[str, dict[str, int]] = {}
        self.first: dict[str, int] = {}  # key -> log time of the first pose kept out
        self.last: dict[str, int] = {}
        self.offset: dict[str, float] = {}  # per stream: stamp - log time of its last good pose (s)
        self._candidate: dict[str, tuple[float, int]] = {}

    def check(self, key: str, pose: Any, log_ns: int) -> str | None:
        stamp, _, p, q = pose
        x, y, z = p
        n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
        total = stamp + x + y + z + n2
        if total - total != 0.0 or abs(x) + abs(y) + abs(z) > POSITION_LIMIT:
            return self._count(key, "non_finite", log_ns)
        if not QUAT_FAR_LO2 <= n2 <= QUAT_FAR_HI2:
            return self._count(key, "quaternion", log_ns)
        d = stamp - log_ns * 1e-9
        ref = self.offset.get(key)
        if ref is None or -STAMP_JUMP_S <= d - ref <= STAMP_JUMP_S:
            self.offset[key] = d
            return None
        cand = self._candidate.get(key)
        if cand is not None and abs(d - cand[0]) <= STAMP_JUMP_S:
            if cand[1] + 1 >= _ADOPT:  # the stream's clock stepped: follow it
                del self._candidate[key]
                self.offset[key] = d
                return None
            self._candidate[key] = (d, cand[1] + 1)
        else:
            self._candidate[key] = (d, 1)
        return self._count(key, "stamp", log_ns)

    def _count(self, key: str, reason: str, log_ns: int) -> str:
        per = self.rejected.setdefault(key, dict.fromkeys(REASONS, 0))
        per[reason] += 1
        self.first.setdefault(key, log_ns)
        self.last[key] = log_ns
        return reason

    def total(self, key: str) -> int:
        return sum(self.rejected.get(key, {}).values())

    def reasons(self, key: str) -> str:
        """'quaternion norm far from 1 250, stamp ... 20' for one stream."""
        return ", ".join(f"{REASONS[r]} {n}" for r, n in self.rejected.get(key, {}).items() if n)
