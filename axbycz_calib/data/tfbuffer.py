"""The one tf buffer, used by the live node and the offline replay alike.

Owns the tree of transforms heard on /tf and /tf_static and the lookup of T_parent_child
through it, as tf2's lookupTransform does: from `child` up to the common ancestor of the
two frames and down to `parent`, over as many hops as it takes, in either direction.

- A dynamic edge (/tf) keeps its poses in stamp order over a bounded horizon
  (`horizon`, the `tf_buffer_s` parameter); a static edge (/tf_static) keeps its latest
  pose, whatever its stamp; one republished with a new value is said (both values, the
  time) and recorded (`static_changes`).
- A leading '/' of a frame name is stripped, with a warning and a counter, as tf2 does.
- A lookup at stamp t takes every dynamic edge of the chain at t with the stream rule of
  `sync.window_lookup` (the very function the synchronizer uses: slerp and linear
  between two poses at most `max_interpolation_gap` apart, else the nearest within
  `sync_tolerance`, else refused) and composes the chain at that one stamp. It never
  extrapolates beyond that rule: a stamp past an edge's data is refused.
- Every refusal is counted by reason (`REASONS`, attribute `refused`) and the first of
  each kind is said in one line (logged), in the user's words: a frame that never
  appeared (with the frames seen), two disconnected trees, a frame with two parents or a
  loop, an edge going back in time, NaN or a bad quaternion.
- Edges named in `ignore` (the node's own X, Y, Z on /tf_static) are never taken.

Poses are 7-tuples (x, y, z, qx, qy, qz, qw) of floats and the arithmetic is plain
Python, as in `sync`: it runs per message, where numpy's per-call overhead would cost
more than the arithmetic.
"""

from __future__ import annotations

import logging
import math
from bisect import bisect_left
from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

from axbycz_calib.data.sync import JUMP_BACK, Pose7, window_lookup

__all__ = ["REASONS", "TfBuffer", "TfChain", "StaticChange", "compose7", "invert7", "IDENTITY7"]

_log = logging.getLogger(__name__)

#: Why a transform or a lookup was refused (counters ``refused[reason]``).
REASONS = (
    "unknown_frame",  # a lookup names a frame that never appeared
    "disconnected",  # the two frames are in two different trees
    "two_parents",  # an edge would give a frame a second parent (or a frame is on /tf and /tf_static)
    "loop",  # an edge would make a frame its own ancestor
    "back_in_time",  # an edge's stamp older than its newest (jitter; more than JUMP_BACK: the buffer is cleared)
    "duplicate",  # an edge's stamp equal to its newest
    "non_finite",  # NaN or inf in a stamp, translation or rotation
    "bad_quaternion",  # zero or far from unit quaternion
    "own_output",  # one of the node's own outputs (never taken as input)
    "extrapolation",  # a lookup stamp beyond an edge's data
    "gap",  # a lookup stamp between two poses too far apart (and none near enough)
)

#: A quaternion whose norm is off 1 by more than this is refused (the pipeline's rule).
_QUAT_TOL = 0.01
_LO2, _HI2 = (1.0 - _QUAT_TOL) ** 2, (1.0 + _QUAT_TOL) ** 2
_UNIT_LO, _UNIT_HI = 1.0 - 1e-12, 1.0 + 1e-12
IDENTITY7 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
_MAX_LISTED = 24  # frames named in an "unknown frame" line


def _apart(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """(distance m, rotation angle rad) between two poses."""
    dot = min(1.0, abs(a[3] * b[3] + a[4] * b[4] + a[5] * b[5] + a[6] * b[6]))
    return math.dist(a[:3], b[:3]), 2.0 * math.acos(dot)


def _describe7(p: Sequence[float]) -> str:
    x, y, z, qx, qy, qz, qw = p
    angle = 2.0 * math.degrees(math.atan2(math.sqrt(qx * qx + qy * qy + qz * qz), abs(qw)))
    return (f"[{x * 1e3:.1f}, {y * 1e3:.1f}, {z * 1e3:.1f}] mm, q [{qx:.4f}, {qy:.4f}, {qz:.4f}, {qw:.4f}] "
            f"({angle:.2f} deg)")


class StaticChange(NamedTuple):
    """A static edge republished with a new value: `t` the newest /tf stamp when it came (s)."""

    t: float
    parent: str
    child: str
    was: Pose7
    now: Pose7

    def values(self) -> str:
        """Both values and how far apart, in words."""
        d, angle = _apart(self.was, self.now)
        return (f"was {_describe7(self.was)}, now {_describe7(self.now)} ({math.degrees(angle):.3g} deg and "
                f"{d * 1e3:.3g} mm apart)")


def compose7(a: Sequence[float], b: Sequence[float]) -> Pose7:
    """a * b of two poses (x, y, z, qx, qy, qz, qw): rotation qa qb, translation ta + Ra tb."""
    ax, ay, az, qx, qy, qz, qw = a
    bx, by, bz, rx, ry, rz, rw = b
    # Ra tb = tb + 2 w (u x tb) + 2 u x (u x tb), u = (qx, qy, qz)
    cx = qy * bz - qz * by
    cy = qz * bx - qx * bz
    cz = qx * by - qy * bx
    dx = qy * cz - qz * cy
    dy = qz * cx - qx * cz
    dz = qx * cy - qy * cx
    return (
        ax + bx + 2.0 * (qw * cx + dx),
        ay + by + 2.0 * (qw * cy + dy),
        az + bz + 2.0 * (qw * cz + dz),
        qw * rx + qx * rw + qy * rz - qz * ry,
        qw * ry - qx * rz + qy * rw + qz * rx,
        qw * rz + qx * ry - qy * rx + qz * rw,
        qw * rw - qx * rx - qy * ry - qz * rz,
    )


def invert7(a: Sequence[float]) -> Pose7:
    """The inverse pose: rotation q*, translation -R^T t."""
    x, y, z, qx, qy, qz, qw = a
    inv_q = (0.0, 0.0, 0.0, -qx, -qy, -qz, qw)
    t = compose7(inv_q, (x, y, z, 0.0, 0.0, 0.0, 1.0))
    return (-t[0], -t[1], -t[2], -qx, -qy, -qz, qw)


class TfChain:
    """A resolved lookup parent -> child: the edges from `parent` up to the common
    ancestor (taken inverted) then down to `child`, each (child frame, inverted, static);
    `steps` the same for the lookup: a run of static edges composed into one pose, a
    dynamic edge as (stamps, poses, inverted) -- the buffer's own lists, valid while the
    buffer's `version` is the chain's."""

    __slots__ = ("parent", "child", "edges", "dynamic", "version", "steps", "windows")

    def __init__(self, parent: str, child: str, edges: list[tuple[str, bool, bool]], version: int,
                 steps: list[tuple[Any, ...]] | None = None) -> None:
        self.parent, self.child, self.edges, self.version = parent, child, edges, version
        self.dynamic = tuple(c for c, _, st in edges if not st)  # child frames of the dynamic edges
        self.steps = steps or []
        self.windows = [st[0] for st in self.steps if len(st) == 3]  # stamps lists of the dynamic edges

    def describe(self) -> str:
        return f"'{self.parent}' -> '{self.child}' ({len(self.edges)} edges, {len(self.dynamic)} dynamic)"


class TfLookupError(Exception):
    """A lookup that cannot be resolved: `reason` (one of REASONS) and the one-line message."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


class TfBuffer:
    """See the module docstring. Not thread-safe: its owner (`tf_streams.TfStreams`) locks."""

    def __init__(
        self,
        horizon: float = 10.0,
        max_interpolation_gap: float = 0.05,
        sync_tolerance: float = 0.01,
        ignore: Iterable[tuple[str, str]] = (),
    ) -> None:
        self.horizon = float(horizon)
        self.max_gap = float(max_interpolation_gap)
        self.tol = float(sync_tolerance)
        self.ignore = {(p.lstrip("/"), c.lstrip("/")) for p, c in ignore}
        self._parent: dict[str, str] = {}  # child -> parent
        self._static: dict[str, Pose7] = {}  # child -> pose (static edges)
        self._ts: dict[str, list[float]] = {}  # child -> stamps (dynamic edges)
        self._ps: dict[str, list[Pose7]] = {}  # child -> poses of those stamps
        self._first: dict[str, float] = {}  # child -> stamp of its first message (rates)
        self._count: dict[str, int] = {}  # child -> messages taken
        self._arrived: dict[str, float] = {}  # child -> the newest /tf stamp when its edge first came
        self.version = 0  # bumped whenever the tree's shape changes
        self.refused: dict[str, int] = dict.fromkeys(REASONS, 0)
        self.time_jumps = 0
        self.taken = 0
        self.stripped_slash = 0  # transforms whose frame names had a leading '/' (stripped)
        self.static_changes: list[StaticChange] = []  # static edges republished with a new value
        self._said: set[tuple[str, ...]] = set()

    # --- logging --------------------------------------------------------------------
    def _say(self, key: tuple[str, ...], text: str) -> None:
        """Say `text` once per `key` (the first of each kind; the counters count the rest)."""
        if key in self._said:
            return
        self._said.add(key)
        _log.warning(text)

    # --- intake ---------------------------------------------------------------------
    def add(self, parent: str, child: str, stamp: float, pose: Sequence[float], static: bool = False,
            topic: str = "/tf") -> str | None:
        """Take one transform T_parent_child at `stamp` (s): the child frame's name as the
        tree holds it (a leading '/' stripped), None when refused (counted)."""
        try:
            x, y, z, qx, qy, qz, qw = pose
            total = stamp + x + y + z + qx + qy + qz + qw
            n2 = qx * qx + qy * qy + qz * qz + qw * qw
        except (TypeError, ValueError):
            self.refused["non_finite"] += 1
            return None
        ts = self._ts.get(child)
        if ts is not None and self._parent[child] == parent and not static:
            # The hot path: a known dynamic edge.
            if total - total != 0.0:
                return self._refuse("non_finite", parent, child, topic, f"NaN or inf in '{parent}' -> '{child}' "
                                    f"on {topic} at t = {stamp!r}: dropped")
            if ts and stamp <= ts[-1] and not self._older(parent, child, stamp, ts[-1], topic):
                return None
            if n2 > _UNIT_HI or n2 < _UNIT_LO:
                p = self._unit(parent, child, stamp, topic, x, y, z, qx, qy, qz, qw, n2)
                if p is None:
                    return None
            else:
                p = (x, y, z, qx, qy, qz, qw)
            ts.append(stamp)
            self._ps[child].append(p)
            if stamp - ts[0] > 1.5 * self.horizon:
                self._trim(child)
            self._count[child] += 1
            self.taken += 1
            return child
        if parent[:1] == "/" or child[:1] == "/":
            # tf2 strips a leading '/' (every ROS 1 tree, some ROS 2 drivers) with a warning
            self.stripped_slash += 1
            self._say(("slash",), f"frame names with a leading '/' on {topic} ('{parent}' -> '{child}'): "
                      "stripped, as tf2 does (frame ids do not start with '/'); counted as tf.stripped_slash")
            parent, child = parent.lstrip("/"), child.lstrip("/")
        if (parent, child) in self.ignore:
            self.refused["own_output"] += 1
            return None
        if total - total != 0.0:
            return self._refuse("non_finite", parent, child, topic, f"NaN or inf in '{parent}' -> '{child}' "
                                f"on {topic} at t = {stamp!r}: dropped")
        if not parent or not child or parent == child:
            return self._refuse("loop", parent, child, topic, f"'{parent}' -> '{child}' on {topic}: "
                                "an empty frame name or a frame its own parent: dropped")
        p = self._unit(parent, child, stamp, topic, x, y, z, qx, qy, qz, qw, n2)
        if p is None:
            return None
        old = self._parent.get(child)
        if old is not None and old != parent:
            return self._refuse("two_parents", parent, child, topic,
                                f"frame '{child}' has two parents: '{old}' (first) and '{parent}' on {topic}: "
                                f"'{parent}' -> '{child}' is ignored")
        if old is None:
            if self._is_ancestor(child, parent):
                return self._refuse("loop", parent, child, topic,
                                    f"'{parent}' -> '{child}' on {topic} would close a loop ('{child}' is "
                                    f"already an ancestor of '{parent}'): ignored")
            self._parent[child] = parent
            self._first[child] = stamp
            self._arrived[child] = self._now(-math.inf) if static else max(self._now(stamp), stamp)
            self._count[child] = 0
            self.version += 1
            if static:
                self._static[child] = p
            else:
                self._ts[child] = [stamp]
                self._ps[child] = [p]
            self._count[child] += 1
            self.taken += 1
            return child
        if static != (child in self._static):
            where = "/tf_static" if child in self._static else "/tf"
            return self._refuse("two_parents", parent, child, topic,
                                f"'{parent}' -> '{child}' is on both {where} and {topic}: the {topic} one is ignored")
        if static:
            was = self._static[child]
            if was != p:
                if max(_apart(was, p)) > 1e-6:  # moved more than 1 um or 1 urad
                    self._static_changed(parent, child, stamp, was, p, topic)
                self._static[child] = p  # latest per edge
                self.version += 1  # resolved chains hold the composed static poses
            self._count[child] += 1
            self.taken += 1
            return child
        return self.add(parent, child, stamp, p, False, topic)  # a known dynamic edge, names normalized

    def _static_changed(self, parent: str, child: str, stamp: float, was: Pose7, now: Pose7, topic: str) -> None:
        """A static edge republished with a new value: said with both values and the time
        (the newest /tf stamp then), recorded in `static_changes` (the tf streams split
        their poses there)."""
        t = self._now(stamp)
        change = StaticChange(t, parent, child, was, now)
        self.static_changes.append(change)
        _log.warning(f"{topic} '{parent}' -> '{child}' republished with a new value at t = {t:.3f} s "
                     f"(its stamp {stamp:.3f} s): {change.values()}; the poses after it use the new value")

    def _now(self, default: float) -> float:
        """The newest /tf stamp taken (`default` when none): the clock a static edge is said
        on (its own stamp is often zero or its broadcaster's start)."""
        return max((ts[-1] for ts in self._ts.values() if ts), default=default)

    def _unit(self, parent: str, child: str, stamp: float, topic: str, x: float, y: float, z: float,
              qx: float, qy: float, qz: float, qw: float, n2: float) -> Pose7 | None:
        if n2 > _HI2 or n2 < _LO2:
            self._refuse("bad_quaternion", parent, child, topic,
                         f"'{parent}' -> '{child}' on {topic} at t = {stamp!r}: quaternion norm "
                         f"{math.sqrt(n2):.4g} (zero or far from 1): dropped")
            return None
        if n2 > _UNIT_HI or n2 < _UNIT_LO:
            n = math.sqrt(n2)
            qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
        return (x, y, z, qx, qy, qz, qw)

    def _refuse(self, reason: str, parent: str, child: str, topic: str, text: str) -> str | None:
        """Count and say a refusal; None (what `add` returns for it)."""
        self.refused[reason] += 1
        self._say((reason, parent, child), text)
        return None

    def _older(self, parent: str, child: str, stamp: float, last: float, topic: str) -> bool:
        """A stamp not after the edge's newest: True to take it (a time jump back cleared the
        buffer), False when refused (counted)."""
        if stamp == last:
            self.refused["duplicate"] += 1
            return False
        if stamp < last - JUMP_BACK:
            # A bag looping, a simulation reset: what is buffered belongs to another time.
            self.time_jumps += 1
            _log.warning(f"time jumped back {last - stamp:.3f} s on {topic} ('{parent}' -> '{child}' from "
                         f"{last:.3f} to {stamp:.3f} s): tf buffer cleared")
            self.clear_dynamic()
            return True  # take it, into the emptied buffer
        self._refuse("back_in_time", parent, child, topic,
                     f"'{parent}' -> '{child}' on {topic} went back in time ({stamp:.6f} s after "
                     f"{last:.6f} s): dropped, and further ones counted")
        return False

    def _trim(self, child: str) -> None:
        ts, ps = self._ts[child], self._ps[child]
        cut = bisect_left(ts, ts[-1] - self.horizon)
        del ts[:cut]
        del ps[:cut]

    def _is_ancestor(self, frame: str, of: str) -> bool:
        node, steps = of, 0
        par = self._parent
        while node in par and steps <= len(par):
            node = par[node]
            if node == frame:
                return True
            steps += 1
        return False

    # --- the tree ---------------------------------------------------------------------
    def frames(self) -> list[str]:
        """Every frame seen (children and parents), sorted."""
        return sorted(set(self._parent) | set(self._parent.values()))

    def edges(self) -> list[tuple[str, str, bool, int, float | None]]:
        """(parent, child, static, messages, rate Hz or None) of every edge, parent-sorted."""
        out = []
        for child, parent in self._parent.items():
            st = child in self._static
            n = self._count.get(child, 0)
            rate = None
            if not st:
                ts = self._ts[child]
                if ts and n > 1 and ts[-1] > self._first[child]:
                    rate = (n - 1) / (ts[-1] - self._first[child])
            out.append((parent, child, st, n, rate))
        return sorted(out)

    def arrived(self, child: str) -> float:
        """When the edge into `child` first came: the newest /tf stamp then (s; -inf when
        none had come, nan for a frame not in the tree)."""
        return self._arrived.get(child, math.nan)

    def newest(self, child: str) -> float:
        """Newest stamp of the dynamic edge into `child` (-inf when none)."""
        ts = self._ts.get(child)
        return ts[-1] if ts else -math.inf

    def _root_path(self, frame: str) -> list[str]:
        path = [frame]
        par = self._parent
        while path[-1] in par and len(path) <= len(par) + 1:
            path.append(par[path[-1]])
        return path

    def chain(self, parent: str, child: str) -> TfChain:
        """The edges of parent -> child; raises TfLookupError (reason, one line) when none."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        known = set(self._parent) | set(self._parent.values())
        missing = [f for f in (parent, child) if f not in known]
        if missing:
            seen = self.frames()
            listed = ", ".join(seen[:_MAX_LISTED]) + (f" and {len(seen) - _MAX_LISTED} more"
                                                       if len(seen) > _MAX_LISTED else "")
            never = " and ".join(f"'{f}'" for f in missing)
            raise TfLookupError("unknown_frame", f"no transform from '{parent}' to '{child}' in /tf: {never} never "
                                f"appeared; frames seen: {listed or 'none'}")
        up_c = self._root_path(child)
        up_p = self._root_path(parent)
        on_p = set(up_p)
        common = next((f for f in up_c if f in on_p), None)
        if common is None:
            raise TfLookupError("disconnected", f"no transform from '{parent}' to '{child}' in /tf: they are in two "
                                f"disconnected trees (roots '{up_p[-1]}' and '{up_c[-1]}')")
        edges: list[tuple[str, bool, bool]] = []
        for f in up_p[: up_p.index(common)]:  # parent up to the common ancestor: inverted edges
            edges.append((f, True, f in self._static))
        down = up_c[: up_c.index(common)]
        for f in reversed(down):  # common ancestor down to the child
            edges.append((f, False, f in self._static))
        steps: list[tuple[Any, ...]] = []
        run: Pose7 | None = None  # static edges composed since the last dynamic one
        for f, inv, static in edges:
            if static:
                e = self._static[f]
                e = invert7(e) if inv else e
                run = e if run is None else compose7(run, e)
                continue
            if run is not None:
                steps.append((run,))
                run = None
            steps.append((self._ts[f], self._ps[f], inv))
        if run is not None:
            steps.append((run,))
        return TfChain(parent, child, edges, self.version, steps)

    # --- lookups ----------------------------------------------------------------------
    def lookup_chain(self, chain: TfChain, t: float) -> Pose7 | None:
        """T_parent_child of a resolved chain at stamp t, or None (the reason counted)."""
        T = None
        for step in chain.steps:
            if len(step) == 1:
                e = step[0]
            else:
                ts, ps, inv = step
                if ts and ts[-1] == t:
                    e = ps[-1]  # the newest, exactly at t: what window_lookup gives, sooner
                else:
                    e = window_lookup(ts, ps, t, self.max_gap, self.tol)
                    if e is None:
                        reason = "extrapolation" if not ts or t > ts[-1] or t < ts[0] else "gap"
                        self.refused[reason] += 1
                        return None
                if inv:
                    e = invert7(e)
            T = e if T is None else compose7(T, e)
        return T if T is not None else IDENTITY7

    def lookup(self, parent: str, child: str, t: float) -> Pose7 | None:
        """T_parent_child at stamp t through the tree, or None (the reason counted); a frame
        never seen or two disconnected trees are counted too (see `chain` for the words)."""
        try:
            chain = self.chain(parent, child)
        except TfLookupError as exc:
            self.refused[exc.reason] += 1
            return None
        return self.lookup_chain(chain, t)

    def clear_dynamic(self) -> None:
        """Forget the poses of the dynamic edges (the tree and its static edges are kept:
        /tf_static is latched, it comes once)."""
        for c in self._ts:
            self._ts[c].clear()
            self._ps[c].clear()

    def clear(self) -> None:
        """Forget every transform (counters kept)."""
        self._parent.clear()
        self._static.clear()
        self._ts.clear()
        self._ps.clear()
        self._first.clear()
        self._count.clear()
        self._arrived.clear()
        self.version += 1
