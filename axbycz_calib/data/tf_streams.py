"""Pose streams whose source is tf: /tf and /tf_static in, A, B or C poses out.

`TfStreams` feeds one `tfbuffer.TfBuffer` with the transforms of /tf and /tf_static
messages and, for each stream whose source is "tf", turns the chain
``<stream>_tf_parent`` -> ``<stream>_tf_child`` into that stream's poses: one pose at each
stamp of the chain's dynamic edges, the whole chain looked up at that one stamp (every
dynamic edge with the stream rule, `sync.window_lookup`), once every dynamic edge of the
chain has data up to it (so its bracket is final). Those poses go to the pipeline exactly
as poses of a topic would (`Pipeline.add_pose`), so a chain published by
robot_state_publisher (all joints stamped alike) gives the very poses a PoseStamped topic
of the composed chain gives, and the synchronizer then interpolates them at the reference
stamps as it does for topics: identical samples, live and offline.

A stamp waits at most `sync.WAIT` s (of newer stamps on the chain) for a lagging edge;
then it is looked up with what is there (and refused as an extrapolation when an edge
stopped). While a chain cannot be looked up at all (a frame not seen yet: live, the latched
/tf_static may arrive after the first /tf), every new stamp is held the same WAIT s, and
decided once the chain resolves: the poses do not depend on that arrival order. A chain
that resolves after failing for a second or more of stamps is said as late: the edges that
came late, when, and how many of its stamps before them made no pose. Live, the lasting
problem is said after 1 s of it; a replay (`live` False) leaves it to the end, when the
whole bag is known (`problems`), so a frame that came late is never said as one that
never appeared.

Every transform of a message counts, also several of one edge at several stamps (a tag
detector's batch). A static edge republished with a new value (said by the buffer) splits
the poses of the chains holding it: `splits` records each stream's first pose with the new
value, and `split` keeps the samples after it for the solve (mixing the two values would
give a confident wrong answer), saying which samples used which value.

Counters: the buffer's refusals by reason (``tf.refused.<reason>``), the frame names
stripped of a leading '/' (``tf.stripped_slash``), the static edges that changed
(``tf.static_changes``), plus per stream the poses made (``tf.poses.<S>``) and the
stamps refused (``tf.refused.<S>``).
Thread-safe (one lock): the node's /tf and /tf_static callbacks may run on any thread.
"""

from __future__ import annotations

import logging
import math
import threading
from bisect import bisect_left
from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np

from axbycz_calib.data.msgs import PoseInput, Transform
from axbycz_calib.data.store import Samples
from axbycz_calib.data.sync import WAIT
from axbycz_calib.data.tfbuffer import REASONS, StaticChange, TfBuffer, TfChain, TfLookupError

__all__ = ["TfStreams", "Transform", "MAX_WAITING"]

_log = logging.getLogger(__name__)

#: At most this many stamps wait per stream for a lagging edge.
MAX_WAITING = 4096
_new_pose = tuple.__new__


def _insert(waiting: list[float], t: float) -> None:
    """Put stamp `t`, older than the newest of the sorted list `waiting`, into it once (a
    binary search: the list of a chain that cannot be looked up yet holds WAIT s of every
    edge's stamps). The callers append a newer stamp and skip the newest themselves (the
    hot path)."""
    i = bisect_left(waiting, t)
    if waiting[i] != t:
        waiting.insert(i, t)


class TfStreams:
    """See the module docstring. `chains` maps a stream ("A", "B", "C") to its (parent,
    child) frames; `sink(stream, PoseInput)` receives the poses (the pipeline's add_pose)."""

    def __init__(
        self,
        chains: Mapping[str, tuple[str, str]],
        sink: Callable[[str, PoseInput], None],
        *,
        horizon: float = 10.0,
        max_interpolation_gap: float = 0.05,
        sync_tolerance: float = 0.01,
        ignore: Iterable[tuple[str, str]] = (),
        label: str = "",
    ) -> None:
        self._lock = threading.Lock()
        self._who = f"marker robot {label}, " if label else ""  # a cell's marker robot: its lines name it
        self._sink = sink
        self.buffer = TfBuffer(horizon, max_interpolation_gap, sync_tolerance, ignore=ignore)
        self.chains = {k: (p.lstrip("/"), c.lstrip("/")) for k, (p, c) in chains.items()}
        self._resolved: dict[str, TfChain | None] = dict.fromkeys(self.chains)
        self._problem: dict[str, tuple[str, str] | None] = dict.fromkeys(self.chains)  # (reason, line)
        self._said: dict[str, str] = {}
        self._failing_since: dict[str, float] = {}  # stream -> first stamp its chain failed at
        self._failed_stamps: dict[str, dict[str, int]] = {}  # stream -> child -> its stamps since then
        #: Say a chain's lasting problem while it lasts (the node); False (a replay, which
        #: knows the whole bag): only at its end, by `problems`, so a frame that came late is
        #: said as late, never as one that never appeared.
        self.live = True
        self._version = -1  # the buffer version the chains below were resolved at
        self._by_child: dict[str, list[str]] = {}  # child frame of a dynamic edge -> streams
        self._unresolved: list[str] = []  # streams whose chain cannot be looked up now
        self._waiting: dict[str, list[float]] = {k: [] for k in self.chains}
        self.poses = dict.fromkeys(self.chains, 0)
        self.refused = dict.fromkeys(self.chains, 0)
        self.transforms = 0  # transforms received (taken or refused)
        self.messages = 0  # /tf and /tf_static messages received
        self._changes_seen = 0  # of the buffer's static_changes
        self._new_value: dict[str, StaticChange] = {}  # stream -> change its next pose starts
        #: (stream, stamp of its first pose with the new value, the change), in order
        self.splits: list[tuple[str, float, StaticChange]] = []

    # --- intake ---------------------------------------------------------------------
    def add(self, transforms: Sequence[Transform], static: bool = False) -> None:
        """Take the transforms of one /tf (or /tf_static) message: every one of them, also
        several of one edge at several stamps (a batch)."""
        topic = "/tf_static" if static else "/tf"
        with self._lock:
            buf = self.buffer
            add = buf.add
            self.transforms += len(transforms)
            self.messages += 1
            stamps: list[tuple[str, float]] = []  # (child as stored, stamp) taken, in this message
            for stamp, parent, child, x, y, z, qx, qy, qz, qw in transforms:
                got = add(parent, child, stamp, (x, y, z, qx, qy, qz, qw), static, topic)
                if got is not None and not static:
                    stamps.append((got, stamp))
            if static:
                if len(buf.static_changes) > self._changes_seen:
                    self._static_changed()
                if transforms and self._version != buf.version:
                    self._reindex()
                return
            if not stamps:
                return
            # Chains that resolve now decide their held stamps below, with this message's
            # (deciding them first would emit a stamp this message brings again).
            ready = self._reindex(emit=False) if self._version != buf.version else []
            by_child = self._by_child
            touched: set[str] = set(ready)
            for child, t in stamps:
                for key in by_child.get(child, ()):
                    touched.add(key)
                    waiting = self._waiting[key]
                    if not waiting or t > waiting[-1]:
                        waiting.append(t)
                    elif t != waiting[-1]:
                        _insert(waiting, t)
            if self._unresolved:
                self._hold(stamps)
            for key in touched:
                self._emit(key, self._resolved[key], self._waiting[key])  # type: ignore[arg-type]

    def _hold(self, stamps: list[tuple[str, float]]) -> None:
        """A stream whose chain cannot be looked up yet keeps every new stamp for WAIT s
        (the tree may still be completing: live, /tf_static can arrive after the first /tf);
        older ones are refused for good, counted by the chain's problem."""
        newest = max(t for _, t in stamps)
        buf = self.buffer
        for key in self._unresolved:
            waiting = self._waiting[key]
            seen = self._failed_stamps.setdefault(key, {})
            for child, t in stamps:
                if not waiting or t > waiting[-1]:
                    waiting.append(t)
                elif t != waiting[-1]:
                    _insert(waiting, t)
                seen[child] = seen.get(child, 0) + 1
            reason, line = self._problem[key]  # type: ignore[misc]
            n = 0
            while n < len(waiting) and (waiting[n] + WAIT < newest or len(waiting) - n > MAX_WAITING):
                n += 1
            if n:
                del waiting[:n]
                self.refused[key] += n
                buf.refused[reason] += n
            self._persisting(key, newest, line)

    def _static_changed(self) -> None:
        """Static edges republished with new values: each stream whose chain holds one has
        its next pose mark where the new value starts (`split`)."""
        changes = self.buffer.static_changes[self._changes_seen :]
        self._changes_seen += len(changes)
        for key, chain in self._resolved.items():
            if chain is None:
                continue
            for ch in changes:
                if any(c == ch.child and st for c, _, st in chain.edges):
                    self._new_value[key] = ch

    def _reindex(self, emit: bool = True) -> list[str]:
        """Resolve every chain again (the tree changed) and map each dynamic edge to the
        streams it moves. A chain that resolves now keeps, of the stamps it held, those of its
        own dynamic edges, and decides them (`emit`; else returns those streams, for the
        caller to decide)."""
        was = set(self._unresolved)
        self._by_child = {}
        self._unresolved = []
        ready = []
        for key in self.chains:
            chain = self._resolve(key)
            if chain is None:
                self._unresolved.append(key)
                continue
            for child in chain.dynamic:
                self._by_child.setdefault(child, []).append(key)
            if key in was:
                ready.append((key, chain))
        self._version = self.buffer.version
        for key, chain in ready:
            mine = set()
            for ts in chain.windows:
                mine.update(ts)
            waiting = self._waiting[key]
            waiting[:] = [t for t in waiting if t in mine]
            self._came_late(key, chain, waiting)
            if waiting and emit:
                self._emit(key, chain, waiting)
        return [key for key, _ in ready if self._waiting[key]]

    def _came_late(self, key: str, chain: TfChain, held: list[float]) -> None:
        """A chain that resolves after failing for a second or more of stamps (a /tf_static
        published after the first /tf): which edges came late, when, and how many of the
        chain's stamps before them made no pose. Said in both modes (live, it follows the
        lasting problem's line)."""
        since = self._failing_since.pop(key, None)
        seen = self._failed_stamps.pop(key, {})
        if since is None:
            return
        buf = self.buffer
        # from the chain's own first stamp (the stamps held before it were other edges')
        since = max(since, min(buf.arrived(c) for c in chain.dynamic))
        came = max(buf.arrived(c) for c, _, _ in chain.edges)
        if came - since < 1.0:
            return  # the start-up moment: one edge's first message before another's
        late = [(c, st) for c, _, st in chain.edges if buf.arrived(c) > since]
        parents = {c: p for p, c, *_ in buf.edges()}
        names = ", ".join(f"{'/tf_static' if st else '/tf'} '{parents[c]}' -> '{c}'" for c, st in late)
        # the chain's stamps seen while it failed (its dynamic edges' stamped alike: the most of one)
        before = max((seen.get(c, 0) for c in chain.dynamic), default=0)
        lost = max(0, before - len(held))
        kept = (f"the {len(held)} held since t = {held[0]:.3f} s are looked up now" if held
                else "none was held")
        _log.warning(f"{self._who}stream {key}: {chain.describe()} could not be looked up from t = {since:.3f} s until "
                     f"{names} came late, at t = {came:.3f} s ({came - since:.1f} s later; the newest /tf stamp "
                     f"then): {lost} of the chain's {before} stamps before it made no pose (they waited "
                     f"{WAIT:g} s at most), {kept}")

    def _persisting(self, key: str, stamp: float, line: str) -> None:
        """Live, say a chain's problem once it lasted 1 s of stamps (not the start-up moment
        when one arm's first message came before the other's), once per distinct line."""
        since = self._failing_since.setdefault(key, stamp)
        if self.live and stamp - since >= 1.0 and self._said.get(key + "!") != line:
            self._said[key + "!"] = line
            _log.error(f"{self._who}stream {key}: {line}")

    def _resolve(self, key: str) -> TfChain | None:
        parent, child = self.chains[key]
        try:
            chain = self.buffer.chain(parent, child)
        except TfLookupError as exc:
            self._resolved[key] = None
            self._problem[key] = (exc.reason, str(exc))
            return None
        if not chain.dynamic:
            self._resolved[key] = None
            self._problem[key] = ("unknown_frame", f"'{parent}' -> '{child}' is made of static transforms only "
                                  "(/tf_static): its pose never changes, it cannot be a pose stream")
            return None
        self._resolved[key] = chain
        self._problem[key] = None
        if self._said.get(key) != chain.describe():
            self._said[key] = chain.describe()
            _log.info(f"{self._who}stream {key} from tf: {chain.describe()}")
        return chain

    def _emit(self, key: str, chain: TfChain, waiting: list[float]) -> None:
        buf = self.buffer
        reached, latest = math.inf, -math.inf
        for ts in chain.windows:  # how far every dynamic edge of the chain has come
            last = ts[-1] if ts else -math.inf
            if last < reached:
                reached = last
            if last > latest:
                latest = last
        n = 0
        for t in waiting:
            if t > reached and t + WAIT > latest and len(waiting) - n <= MAX_WAITING:
                break
            n += 1
            pose = buf.lookup_chain(chain, t)
            if pose is None:
                self.refused[key] += 1
                continue
            self.poses[key] += 1
            if self._new_value and key in self._new_value:  # the first pose with a static edge's new value
                self.splits.append((key, t, self._new_value.pop(key)))
            x, y, z, qx, qy, qz, qw = pose
            self._sink(key, _new_pose(PoseInput, (t, chain.parent, (x, y, z), (qx, qy, qz, qw))))
        if n:
            del waiting[:n]

    # --- views ------------------------------------------------------------------------
    def problems(self) -> dict[str, str]:
        """Stream -> the one line saying why its chain cannot be looked up (now)."""
        with self._lock:
            out = {}
            for key in self.chains:
                if self._version != self.buffer.version:
                    self._reindex()
                if self._problem[key] is not None:
                    out[key] = self._problem[key][1]  # type: ignore[index]
            return out

    def counters(self) -> dict[str, int]:
        """tf.messages, tf.transforms, tf.taken, tf.time_jumps, tf.stripped_slash, tf.static_changes,
        tf.refused.<reason>, tf.poses.<S>, tf.refused.<S>."""
        with self._lock:
            b = self.buffer
            out = {"tf.messages": self.messages, "tf.transforms": self.transforms, "tf.taken": b.taken,
                   "tf.time_jumps": b.time_jumps, "tf.stripped_slash": b.stripped_slash,
                   "tf.static_changes": len(b.static_changes)}
            for r in REASONS:
                out[f"tf.refused.{r}"] = b.refused[r]
            for key in self.chains:
                out[f"tf.poses.{key}"] = self.poses[key]
                out[f"tf.refused.{key}"] = self.refused[key]
            return out

    def reset(self) -> None:
        """Forget the dynamic transforms and the waiting stamps (the pipeline's ~/reset); the
        tree and its static edges stay, as /tf_static comes only once. Counters zeroed, as
        the pipeline's are."""
        with self._lock:
            b = self.buffer
            b.clear_dynamic()
            for w in self._waiting.values():
                w.clear()
            self._failing_since.clear()
            self._failed_stamps.clear()
            b.refused = dict.fromkeys(REASONS, 0)
            b.taken = b.time_jumps = b.stripped_slash = 0
            self.splits.clear()  # the samples they split are gone
            self.poses = dict.fromkeys(self.chains, 0)
            self.refused = dict.fromkeys(self.chains, 0)
            self.transforms = self.messages = 0

    def split(self, samples: Samples) -> tuple[Samples, str | None]:
        """The samples that used the newest value of every static edge of the chains, and
        the one line saying which samples used which value (None when no static edge of a
        chain changed). A sample stamped at or after a stream's first pose with the new
        value was interpolated between poses with it only; the earlier ones are set aside,
        not mixed in."""
        with self._lock:
            if not self.splits:
                return samples, None
            key, t, ch = max(self.splits, key=lambda s: s[1])
        keep = samples.stamps >= t
        n_old = int(np.count_nonzero(~keep))
        line = (f"/tf_static '{ch.parent}' -> '{ch.child}' changed at t = {ch.t:.3f} s ({ch.values()}): "
                f"stream {key}'s poses from t = {t:.3f} s on use the new value; ")
        if not n_old:
            return samples, line + f"all {len(keep)} samples are after it"
        first = int(np.argmax(~keep))
        line += (f"{n_old} of the {len(keep)} samples (from sample {first}, t = {samples.stamps[first]:.3f} s) are "
                 f"before it (the old value) and are left out: solving with the {len(keep) - n_old} after it")
        tr, off = samples.tracker, samples.offsets
        return Samples(samples.A[keep], samples.B[keep], samples.C[keep], samples.stamps[keep],
                       None if tr is None else tr[keep], None if off is None else off[keep]), line

    def configure(self, max_interpolation_gap: float, sync_tolerance: float) -> None:
        """The run-time values of the stream rule's two tolerances (the synchronizer's)."""
        with self._lock:
            self.buffer.max_gap = float(max_interpolation_gap)
            self.buffer.tol = float(sync_tolerance)
