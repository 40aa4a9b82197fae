"""Pose streams whose source is tf (issue 8): /tf and /tf_static in, A, B or C poses out.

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
decided once the chain resolves: the poses do not depend on that arrival order.

Counters: the buffer's refusals by reason (``tf.refused.<reason>``), plus per stream the
poses made (``tf.poses.<S>``) and the stamps refused (``tf.refused.<S>``).
Thread-safe (one lock): the node's /tf and /tf_static callbacks may run on any thread.
"""

from __future__ import annotations

import logging
import math
import threading
from bisect import insort
from collections.abc import Callable, Iterable, Mapping, Sequence

from axbycz_calib.data.msgs import PoseInput, Transform
from axbycz_calib.data.sync import WAIT
from axbycz_calib.data.tfbuffer import REASONS, TfBuffer, TfChain, TfLookupError

__all__ = ["TfStreams", "Transform", "MAX_WAITING"]

_log = logging.getLogger(__name__)

#: At most this many stamps wait per stream for a lagging edge.
MAX_WAITING = 4096
_new_pose = tuple.__new__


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
    ) -> None:
        self._lock = threading.Lock()
        self._sink = sink
        self.buffer = TfBuffer(horizon, max_interpolation_gap, sync_tolerance, ignore=ignore)
        self.chains = {k: (p.lstrip("/"), c.lstrip("/")) for k, (p, c) in chains.items()}
        self._resolved: dict[str, TfChain | None] = dict.fromkeys(self.chains)
        self._problem: dict[str, tuple[str, str] | None] = dict.fromkeys(self.chains)  # (reason, line)
        self._said: dict[str, str] = {}
        self._failing_since: dict[str, float] = {}  # stream -> first stamp its chain failed at
        self._version = -1  # the buffer version the chains below were resolved at
        self._by_child: dict[str, list[str]] = {}  # child frame of a dynamic edge -> streams
        self._unresolved: list[str] = []  # streams whose chain cannot be looked up now
        self._waiting: dict[str, list[float]] = {k: [] for k in self.chains}
        self.poses = dict.fromkeys(self.chains, 0)
        self.refused = dict.fromkeys(self.chains, 0)
        self.transforms = 0  # transforms received (taken or refused)
        self.messages = 0  # /tf and /tf_static messages received

    # --- intake ---------------------------------------------------------------------
    def add(self, transforms: Sequence[Transform], static: bool = False) -> None:
        """Take the transforms of one /tf (or /tf_static) message."""
        topic = "/tf_static" if static else "/tf"
        with self._lock:
            buf = self.buffer
            add = buf.add
            self.transforms += len(transforms)
            self.messages += 1
            stamps: dict[str, float] = {}  # child -> stamp taken, in this message
            for stamp, parent, child, x, y, z, qx, qy, qz, qw in transforms:
                if add(parent, child, stamp, (x, y, z, qx, qy, qz, qw), static, topic) and not static:
                    stamps[child] = stamp
            if static:
                if transforms and self._version != buf.version:
                    self._reindex()
                return
            if not stamps:
                return
            if self._version != buf.version:
                self._reindex()
            by_child = self._by_child
            touched: set[str] = set()
            for child, t in stamps.items():
                for key in by_child.get(child, ()):
                    touched.add(key)
                    waiting = self._waiting[key]
                    if not waiting or t > waiting[-1]:
                        waiting.append(t)
                    elif t not in waiting:
                        insort(waiting, t)
            if self._unresolved:
                self._hold(stamps)
            for key in touched:
                self._emit(key, self._resolved[key], self._waiting[key])  # type: ignore[arg-type]

    def _hold(self, stamps: dict[str, float]) -> None:
        """A stream whose chain cannot be looked up yet keeps every new stamp for WAIT s
        (the tree may still be completing: live, /tf_static can arrive after the first /tf);
        older ones are refused for good, counted by the chain's problem."""
        newest = max(stamps.values())
        buf = self.buffer
        for key in self._unresolved:
            waiting = self._waiting[key]
            for t in stamps.values():
                if not waiting or t > waiting[-1]:
                    waiting.append(t)
                elif t not in waiting:
                    insort(waiting, t)
            reason, line = self._problem[key]  # type: ignore[misc]
            n = 0
            while n < len(waiting) and (waiting[n] + WAIT < newest or len(waiting) - n > MAX_WAITING):
                n += 1
            if n:
                del waiting[:n]
                self.refused[key] += n
                buf.refused[reason] += n
            self._persisting(key, newest, line)

    def _reindex(self) -> None:
        """Resolve every chain again (the tree changed) and map each dynamic edge to the
        streams it moves. A chain that resolves now keeps, of the stamps it held, those of its
        own dynamic edges, and decides them."""
        was = set(self._unresolved)
        self._by_child = {}
        self._unresolved = []
        ready = []
        for key in self.chains:
            chain = self._resolve(key)
            if chain is None:
                self._unresolved.append(key)
                continue
            self._failing_since.pop(key, None)
            for child in chain.dynamic:
                self._by_child.setdefault(child, []).append(key)
            if key in was and self._waiting[key]:
                ready.append((key, chain))
        self._version = self.buffer.version
        for key, chain in ready:
            mine = set()
            for ts in chain.windows:
                mine.update(ts)
            waiting = self._waiting[key]
            waiting[:] = [t for t in waiting if t in mine]
            if waiting:
                self._emit(key, chain, waiting)

    def _persisting(self, key: str, stamp: float, line: str) -> None:
        """Say a chain's problem once it lasted 1 s of stamps (not the start-up moment when
        one arm's first message came before the other's), once per distinct line."""
        since = self._failing_since.setdefault(key, stamp)
        if stamp - since >= 1.0 and self._said.get(key + "!") != line:
            self._said[key + "!"] = line
            _log.error(f"stream {key}: {line}")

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
            _log.info(f"stream {key} from tf: {chain.describe()}")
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
        """tf.messages, tf.transforms, tf.taken, tf.time_jumps, tf.refused.<reason>, tf.poses.<S>, tf.refused.<S>."""
        with self._lock:
            b = self.buffer
            out = {"tf.messages": self.messages, "tf.transforms": self.transforms, "tf.taken": b.taken,
                   "tf.time_jumps": b.time_jumps}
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
            b.refused = dict.fromkeys(REASONS, 0)
            b.taken = b.time_jumps = 0
            self.poses = dict.fromkeys(self.chains, 0)
            self.refused = dict.fromkeys(self.chains, 0)
            self.transforms = self.messages = 0

    def configure(self, max_interpolation_gap: float, sync_tolerance: float) -> None:
        """The run-time values of the stream rule's two tolerances (the synchronizer's)."""
        with self._lock:
            self.buffer.max_gap = float(max_interpolation_gap)
            self.buffer.tol = float(sync_tolerance)
