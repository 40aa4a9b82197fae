"""Synchronization of the three pose streams into triplets (A, B, C) at one time.

Per stream a time-ordered window of recent poses. Every pose of the reference stream
(the tracker B by default) at stamp t becomes a triplet once the other two streams have
data up to t: each of them is interpolated at t (slerp for the rotation, linear for the
translation) when two of its samples bracket t at most `max_interpolation_gap` apart
(0: from the stream's measured rate, `AUTO_GAP_PERIODS`), else its nearest sample is taken
when within `sync_tolerance` of t, else the triplet is dropped and counted against the
stream that was missing (and said once when a set gap is below the stream's period).
With a `tracker_hold` (s; set when the tracker's time offset is estimated and a robot's
stamps define the moments) a missing tracker pose does not drop the triplet: its B is the
nearest tracker pose within the hold, else `NO_POSE` (the moment still counts for the
capture's comparisons, so where the tracker drops out does not move the samples' moments;
it never becomes a sample; such a triplet waits for the tracker to reach its stamp + the
hold, so that which it is does not depend on the arrival interleaving).

Triplets come out in stamp order, and which triplets form depends only on the stamps,
not on the order in which the three streams' messages were interleaved on arrival (the
live node and a bag replay see different interleavings of the same messages and must form
the same triplets; the measured rate is taken from the poses before the bracket only).

Duplicate stamps are dropped, out-of-order ones inserted where they belong, a stamp more
than `JUMP_BACK` s behind its stream's newest (a bag looping, a simulation reset) clears
every window with a warning. Memory is bounded: a window that exceeds `MAX_WINDOW`
poses is trimmed to its last `HORIZON` s (its newest half in a flood); at most
`MAX_PENDING` reference poses wait for the others.

A pose is a 7-tuple (x, y, z, qx, qy, qz, qw) of floats: this module runs per message, in
pure Python, because numpy's per-call overhead would cost more than the arithmetic.
"""

from __future__ import annotations

import logging
import math
from bisect import bisect_left, bisect_right, insort
from collections.abc import Callable, Sequence
from typing import NamedTuple

__all__ = ["Triplet", "NO_POSE", "Synchronizer", "interpolate_pose", "window_lookup", "measured_period", "JUMP_BACK",
           "HORIZON", "AUTO_GAP_PERIODS", "AUTO_GAP_MIN"]

Pose7 = tuple[float, float, float, float, float, float, float]  # (x, y, z, qx, qy, qz, qw)

#: The B of a triplet formed without a tracker pose near it (see `Synchronizer.tracker_hold`).
NO_POSE: Pose7 = (math.nan,) * 7
#: A stamp this far (s) behind its stream's newest is a time jump, not jitter.
JUMP_BACK = 1.0
#: Poses older than this (s) behind their stream's newest are forgotten.
HORIZON = 3.0
#: A reference pose waits at most this long (s of the newest stamp seen on any stream)
#: for the other streams to reach its stamp; then it is decided with what is there.
#: Only a lag longer than this makes live triplets depend on the arrival interleaving
#: (a replay has none), so it is generous: a 0.3 s stall of a simulator played 8x fast
#: is 2.4 s of stamps (seen in CI with 1.0). A stopped stream is reported this late.
WAIT = 5.0
MAX_WINDOW = 8192
#: max_interpolation_gap 0 (the default): a stream's poses are interpolated across at most
#: this many of its measured periods (the median of its last AUTO_GAP_INTERVALS intervals),
#: and at least AUTO_GAP_MIN s (a 10 Hz tree: 0.15 s; 30 Hz and faster: 0.05 s).
AUTO_GAP_PERIODS = 1.5
AUTO_GAP_MIN = 0.05
AUTO_GAP_INTERVALS = 16

MAX_PENDING = 4096

_log = logging.getLogger(__name__)
_NAMES = ("A", "B", "C")
_new_triplet = tuple.__new__
_EMPTY: tuple[()] = ()


class Triplet(NamedTuple):
    """Poses of the three streams at one time `stamp` (s); each a 7-tuple x y z qx qy qz qw."""

    stamp: float
    A: Pose7
    B: Pose7
    C: Pose7


def interpolate_pose(u: float, p0: Sequence[float], p1: Sequence[float]) -> Pose7:
    """Pose at fraction u in [0, 1] from p0 to p1: linear translation, slerp rotation."""
    x0, y0, z0, a0, b0, c0, d0 = p0
    x1, y1, z1, a1, b1, c1, d1 = p1
    if a0 * a1 + b0 * b1 + c0 * c1 + d0 * d1 < 0.0:  # q and -q are one rotation: take the short arc
        a1, b1, c1, d1 = -a1, -b1, -c1, -d1
    # Half the angle between the unit quaternions from chord lengths: accurate at any angle,
    # unlike acos(dot) near 0.
    da, db, dc, dd = a1 - a0, b1 - b0, c1 - c0, d1 - d0
    sa, sb, sc, sd = a1 + a0, b1 + b0, c1 + c0, d1 + d0
    th = 2.0 * math.atan2(math.sqrt(da * da + db * db + dc * dc + dd * dd),
                          math.sqrt(sa * sa + sb * sb + sc * sc + sd * sd))
    if th < 1e-9:
        w0, w1 = 1.0 - u, u  # the slerp weights' limit; error O(th^2)
    else:
        s = math.sin(th)
        w0 = math.sin((1.0 - u) * th) / s
        w1 = math.sin(u * th) / s
    qa = w0 * a0 + w1 * a1
    qb = w0 * b0 + w1 * b1
    qc = w0 * c0 + w1 * c1
    qd = w0 * d0 + w1 * d1
    n = math.sqrt(qa * qa + qb * qb + qc * qc + qd * qd)
    return (
        x0 + u * (x1 - x0), y0 + u * (y1 - y0), z0 + u * (z1 - z0),
        qa / n, qb / n, qc / n, qd / n,
    )


class Synchronizer:
    """Forms triplets from three streams; see the module docstring for the rules.

    `add(i, stamp, pose)` with i = 0, 1, 2 for A, B, C returns the triplets that became
    complete (usually none). Not thread-safe: the pipeline holds its lock around it.
    Counters (ints, attributes): `duplicates[i]`, `late[i]`, `out_of_order[i]`,
    `missing[i]` (reference poses dropped because stream i had nothing near),
    `triplets`, `dropped_triplets`, `time_jumps`. `on_clear()` is called whenever the
    windows are cleared (time jump, reset, new reference stream).
    """

    def __init__(
        self,
        reference: str = "B",
        max_interpolation_gap: float = 0.05,
        sync_tolerance: float = 0.01,
        on_clear: Callable[[], None] | None = None,
    ) -> None:
        self.ref = _NAMES.index(reference)
        self.others = tuple(i for i in range(3) if i != self.ref)
        self.max_gap = float(max_interpolation_gap)
        self.tol = float(sync_tolerance)
        #: s; > 0 with a robot as reference: a missing tracker pose keeps the triplet (module docstring)
        self.tracker_hold = 0.0
        self._t: list[list[float]] = [[], [], []]  # per stream: sorted stamps
        self._p: list[list[Pose7]] = [[], [], []]  # per stream: poses of those stamps
        self._pending_t: list[float] = []  # sorted stamps of reference poses waiting
        self._pending_p: dict[float, Pose7] = {}
        self.last_emitted = -math.inf  # stamp of the newest triplet decided (formed or dropped)
        self.reset_counters()
        self._on_clear = on_clear

    # --- state -------------------------------------------------------------------------
    def _clear(self) -> None:
        for lst in self._t + self._p:
            lst.clear()
        self._pending_t.clear()
        self._pending_p.clear()
        self.last_emitted = -math.inf  # stamp of the newest triplet decided (formed or dropped)
        if self._on_clear is not None:
            self._on_clear()

    def reset_counters(self) -> None:
        """Zero every counter (the windows and waiting poses are kept)."""
        self.duplicates = [0, 0, 0]
        self.late = [0, 0, 0]
        self.out_of_order = [0, 0, 0]
        self.missing = [0, 0, 0]
        self.gap_drops = [0, 0, 0]  # of `missing`: a set max_interpolation_gap below the stream's period
        self.gap_periods = [0.0, 0.0, 0.0]
        self.triplets = 0
        self.dropped_triplets = 0
        self.time_jumps = 0

    def reset(self) -> None:
        """Forget every window and waiting pose (counters are kept)."""
        self._clear()

    def configure(self, reference: str, max_interpolation_gap: float, sync_tolerance: float) -> None:
        """New settings; a new reference stream starts from empty windows."""
        ref = _NAMES.index(reference)
        self.max_gap = float(max_interpolation_gap)
        self.tol = float(sync_tolerance)
        if ref != self.ref:
            self.ref = ref
            self.others = tuple(i for i in range(3) if i != ref)
            self._clear()

    @property
    def latest(self) -> float:
        """Newest stamp seen on any stream since the last clear (-inf before the first).

        Windows are sorted and trimmed only at the old end, so that is the largest last
        element (computed when needed rather than tracked per message).
        """
        a, b, c = self._t
        m = -math.inf
        if a and a[-1] > m:
            m = a[-1]
        if b and b[-1] > m:
            m = b[-1]
        if c and c[-1] > m:
            m = c[-1]
        return m

    def pending(self) -> int:
        return len(self._pending_t)

    def tracker_window(self, t: float, half: float) -> list[tuple[float, Pose7]]:
        """The tracker (B) poses stamped in [t - half, t + half], as (stamp - t,
        pose): the brackets a time-offset estimate interpolates the tracker in."""
        ts = self._t[1]
        lo = bisect_left(ts, t - half)
        hi = bisect_left(ts, t + half)
        if hi < len(ts) and ts[hi] == t + half:
            hi += 1
        ps = self._p[1]
        return [(ts[k] - t, ps[k]) for k in range(lo, hi)]

    def tracker_final(self, t: float) -> bool:
        """Can no tracker pose stamped at or before t still arrive? With the tracker
        as reference, once t is decided (a later pose comes late); otherwise once the tracker
        stream reached t (an out-of-order pose behind it is then not expected)."""
        if self.ref == 1:
            return self.last_emitted >= t
        ts = self._t[1]
        return bool(ts) and ts[-1] >= t

    # --- intake -------------------------------------------------------------------------
    def add(self, i: int, stamp: float, pose: Pose7) -> Sequence[Triplet]:
        """Add a pose of stream i; returns the triplets it completed (often empty).

        The common case (8 messages of 9 at 250/250/60 Hz) is this method's own fast path:
        an in-order pose of a non-reference stream that decides no waiting reference pose
        is appended and returns at once, so callers need no shortcut of their own.
        """
        ts = self._t[i]
        if i != self.ref and (not ts or stamp > ts[-1]):
            # The hot path (8 of 9 messages with robots at 250 Hz, tracker at 60 Hz): an
            # in-order pose of a non-reference stream. Keep it short.
            ts.append(stamp)
            self._p[i].append(pose)
            if len(ts) > MAX_WINDOW:
                self._trim(i)
            pt = self._pending_t
            if not pt or stamp < pt[0]:
                # Nothing waits for a stamp this stream has just reached. (A time-out
                # cannot have started either: stamp < pt[0] < pt[0] + WAIT.)
                return _EMPTY
            if not self._reached(i, stamp):
                return _EMPTY
            return self._resolve(False)
        if ts and stamp <= ts[-1]:
            last = ts[-1]
            if stamp == last:
                self.duplicates[i] += 1
                return _EMPTY
            if stamp < last - JUMP_BACK:
                self.time_jumps += 1
                _log.warning(
                    f"time jumped back {last - stamp:.3f} s on stream {_NAMES[i]} "
                    f"(from {last:.3f} to {stamp:.3f} s): synchronization windows cleared"
                )
                self._clear()
                ts = self._t[i]
                ts.append(stamp)
                self._p[i].append(pose)
            else:
                k = bisect_left(ts, stamp)
                if ts[k] == stamp:
                    self.duplicates[i] += 1
                    return _EMPTY
                if i == self.ref and stamp <= self.last_emitted:
                    self.late[i] += 1  # its moment has been decided already
                    return _EMPTY
                self.out_of_order[i] += 1
                ts.insert(k, stamp)
                self._p[i].insert(k, pose)
        else:
            if i == self.ref and stamp <= self.last_emitted:
                # Only possible right after a window trim or clear: still late.
                self.late[i] += 1
                return _EMPTY
            ts.append(stamp)
            self._p[i].append(pose)
            if len(ts) > MAX_WINDOW:
                self._trim(i)
        if i == self.ref:
            pt = self._pending_t
            if not pt or stamp > pt[-1]:
                pt.append(stamp)
            else:
                insort(pt, stamp)
            self._pending_p[stamp] = pose
        if not self._pending_t:
            return _EMPTY
        return self._resolve(False)

    def _reached(self, i: int, stamp: float) -> bool:
        """Can a pose of non-reference stream i at `stamp` decide the oldest waiting one?

        Only if the third stream has reached it too, or this stamp starts its time-out
        (a time-out started by any other stream was acted on when that pose came in).
        """
        pt = self._pending_t
        t0 = pt[0]
        other = self._t[3 - i - self.ref]
        return (bool(other) and other[-1] >= t0) or stamp >= t0 + WAIT or len(pt) > MAX_PENDING

    def flush(self) -> list[Triplet]:
        """Decide every waiting reference pose with the data there is (end of a bag)."""
        return list(self._resolve(True))

    def _trim(self, i: int) -> None:
        ts, ps = self._t[i], self._p[i]
        cut = bisect_left(ts, ts[-1] - HORIZON)
        cut = max(cut, len(ts) - MAX_WINDOW // 2)  # a flood: keep the newest half
        del ts[:cut]
        del ps[:cut]

    def _resolve(self, force: bool) -> Sequence[Triplet]:
        out: list[Triplet] | None = None
        pt = self._pending_t
        t_ = self._t
        while pt:
            t = pt[0]
            if not force and len(pt) <= MAX_PENDING:
                # Wait until every other stream has reached t (the bracket is then final),
                # or for WAIT s of newer data elsewhere (a stream stopped or lags).
                o1, o2 = self.others
                t1, t2 = t_[o1], t_[o2]
                if (not t1 or t1[-1] < t or not t2 or t2[-1] < t) and self.latest < t + WAIT:
                    break
                h = self.tracker_hold
                if h > 0.0 and t_[1][-1] < t + h and self.latest < t + WAIT and self._lookup(1, t) is None:
                    break  # the tracker to be held: its poses up to t + tracker_hold must be final
            del pt[0]
            pose = self._pending_p.pop(t)
            self.last_emitted = t
            o1, o2 = self.others
            q1 = self._lookup(o1, t)
            q2 = self._lookup(o2, t)
            if self.tracker_hold > 0.0 and (q1 is None) != (q2 is None):
                # only the tracker missing: its nearest pose held, else NO_POSE (`_held`)
                if o1 == 1 and q1 is None:
                    q1 = self._held(t)
                elif o2 == 1 and q2 is None:
                    q2 = self._held(t)
            if q1 is None or q2 is None:
                if q1 is None:
                    self.missing[o1] += 1
                    self._gap_drop(o1, t)
                if q2 is None:
                    self.missing[o2] += 1
                    self._gap_drop(o2, t)
                self.dropped_triplets += 1
                continue
            self.triplets += 1
            ref = self.ref
            # tuple.__new__ directly: a NamedTuple's own __new__ is a slow Python function
            if ref == 1:
                tr = _new_triplet(Triplet, (t, q1, pose, q2))
            elif ref == 0:
                tr = _new_triplet(Triplet, (t, pose, q1, q2))
            else:
                tr = _new_triplet(Triplet, (t, q1, q2, pose))
            if out is None:
                out = [tr]
            else:
                out.append(tr)
        return _EMPTY if out is None else out

    def _held(self, t: float) -> Pose7:
        """The tracker's nearest pose to t when it has two within `tracker_hold` of t (a
        window the offset estimate can use), else `NO_POSE`; counted in `missing`."""
        self.missing[1] += 1
        ts, h = self._t[1], self.tracker_hold
        if bisect_right(ts, t + h) - bisect_left(ts, t - h) < 2:
            return NO_POSE
        return window_lookup(ts, self._p[1], t, self.max_gap, h) or NO_POSE

    def _gap_drop(self, j: int, t: float) -> None:
        """A triplet dropped for stream j: when a set max_interpolation_gap is below the
        stream's measured period, count it and say so once (naming the stream and its rate)."""
        ts = self._t[j]
        k = bisect_left(ts, t)
        period = measured_period(ts, k) if 0 < k < len(ts) else None
        if period is None or not 0.0 < self.max_gap < period:
            return
        self.gap_drops[j] += 1
        self.gap_periods[j] = period
        note = self.gap_note(j)
        if self.gap_drops[j] == 1 and note:
            _log.warning(note)

    def gap_note(self, j: int | None = None) -> str | None:
        """The line saying max_interpolation_gap is too small for stream j (None: the first
        stream with such drops), or None when there were none."""
        if j is None:
            j = next((i for i in range(3) if self.gap_drops[i]), None)
            if j is None:
                return None
        period = self.gap_periods[j]
        return (f"max_interpolation_gap {self.max_gap:g} s is too small for stream {_NAMES[j]}: its poses are "
                f"{period:.3f} s apart ({1.0 / period:.1f} Hz measured), so the triplets between two of them are "
                f"dropped ({self.gap_drops[j]} so far); set max_interpolation_gap to 0 (from the measured rate) "
                f"or at least {AUTO_GAP_PERIODS * period:.3g} s")

    def _lookup(self, j: int, t: float) -> Pose7 | None:
        return window_lookup(self._t[j], self._p[j], t, self.max_gap, self.tol)


def measured_period(ts: Sequence[float], k: int) -> float | None:
    """The median interval of the (up to) `AUTO_GAP_INTERVALS` intervals of a window before
    index k (stamps final by then, whatever the arrival interleaving); None below 3."""
    lo = max(1, k - AUTO_GAP_INTERVALS)
    if k - lo < 3:
        return None
    d = sorted(ts[j] - ts[j - 1] for j in range(lo, k))
    return d[len(d) // 2]


def _auto_gap(ts: Sequence[float], k: int) -> float:
    period = measured_period(ts, k)
    return AUTO_GAP_MIN if period is None else max(AUTO_GAP_MIN, AUTO_GAP_PERIODS * period)


def window_lookup(ts: Sequence[float], ps: Sequence[Pose7], t: float, max_gap: float, tol: float) -> Pose7 | None:
    """The pose of a window (sorted stamps `ts`, their poses `ps`) at time t: the stream rule.

    Interpolated (`interpolate_pose`) between the two samples bracketing t when they are at
    most `max_gap` apart (`max_gap` 0: `AUTO_GAP_PERIODS` of the window's measured period,
    at least `AUTO_GAP_MIN`); else the nearest sample when within `tol` of t; else None.
    Shared by the synchronizer and the tf buffer (`tfbuffer`: every dynamic edge of a chain).
    """
    n = len(ts)
    k = bisect_left(ts, t)  # ts[k-1] < t <= ts[k]
    if k < n:
        t1 = ts[k]
        if t1 == t:
            return ps[k]
        if k > 0:
            t0 = ts[k - 1]
            if t1 - t0 <= max_gap or (max_gap <= 0.0 and (t1 - t0 <= AUTO_GAP_MIN or t1 - t0 <= _auto_gap(ts, k))):
                return interpolate_pose((t - t0) / (t1 - t0), ps[k - 1], ps[k])
            # No bracket close enough: the nearest sample, if close enough.
            if t - t0 <= t1 - t:
                return ps[k - 1] if t - t0 <= tol else None
        return ps[k] if t1 - t <= tol else None
    if k > 0 and t - ts[k - 1] <= tol:
        return ps[k - 1]
    return None
