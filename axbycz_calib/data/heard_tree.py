"""The tf tree heard from other publishers (on /tf and /tf_static, live or in a bag): which
parent each frame has, to refuse a publication that would give a frame a second parent or
close a loop, and `lookup` of a transform composed along it (the y_parent_frame -> sensor
base placement of the node and of the offline replay).

Plain Python: it takes TransformStamped-like objects (``header.frame_id``,
``child_frame_id``, ``transform``) or `tf_streams.Transform` tuples, so the ROS-free replay
uses it too.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from axbycz_calib.core.lie import pose_from_pq

__all__ = ["HeardTree"]

#: An edge as heard: (parent, child, x, y, z, qx, qy, qz, qw).
_Key = tuple[Any, ...]


class HeardTree:
    """Parent of every child frame seen on /tf and /tf_static (from other publishers), to
    refuse a publication that would give a frame a second parent or close a loop.

    Plain bookkeeping, thread-safe. Our own transforms come back to us over DDS; they are
    recognised by value (frames, translation and rotation exactly as we sent them: DDS
    carries float64 bit for bit) and left out.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._parents: dict[str, tuple[str, str]] = {}  # child -> (parent, topic)
        self._own: set[_Key] = set()
        self._edges: dict[str, tuple[float, ...]] = {}  # child -> (x, y, z, qx, qy, qz, qw) from its parent

    @staticmethod
    def _key(t: Any) -> _Key:
        tr, q = t.transform.translation, t.transform.rotation
        return (t.header.frame_id.lstrip("/"), t.child_frame_id.lstrip("/"),
                tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w)

    def mark_own(self, transforms: Sequence[Any]) -> None:
        with self._lock:
            for t in transforms:
                self._own.add(self._key(t))

    def claim(self, transforms: Sequence[Any]) -> list[str]:
        """Why publishing these TransformStamped would break the tree (`conflicts`); when
        nothing would, they are marked as our own (never taken back as input) and the list
        is empty."""
        problems = self.conflicts([(t.header.frame_id, t.child_frame_id) for t in transforms])
        if not problems:
            self.mark_own(transforms)
        return problems

    def add(self, transforms: Sequence[Any], topic: str) -> None:
        with self._lock:
            for t in transforms:
                key = self._key(t)
                if key in self._own:
                    continue
                parent, child = key[0], key[1]
                if child:
                    self._parents[child] = (parent, topic)
                    self._edges[child] = key[2:]

    def add_tuples(self, transforms: Sequence[tuple[Any, ...]], topic: str) -> None:
        """`add` for `tf_streams.Transform` tuples (stamp, parent, child, x, y, z, qx, qy, qz, qw)
        of a raw /tf subscription."""
        with self._lock:
            for t in transforms:
                key = (t[1].lstrip("/"), t[2].lstrip("/"), *t[3:])
                if key in self._own:
                    continue
                if key[1]:
                    self._parents[key[1]] = (key[0], topic)
                    self._edges[key[1]] = key[2:]

    def conflicts(self, edges: Sequence[tuple[str, str]]) -> list[str]:
        """Why adding these (parent, child) edges would break the tree (empty list: fine)."""
        with self._lock:
            parents = {c: p for c, (p, _) in self._parents.items()}
            where = {c: topic for c, (_, topic) in self._parents.items()}
        problems = []
        for parent, child in edges:
            if parent == child:
                problems.append(f"'{child}' would be its own parent")
                continue
            old = parents.get(child)
            if old is not None and old != parent:
                problems.append(
                    f"frame '{child}' already has parent '{old}' on {where.get(child, 'this node')}: "
                    f"publishing '{parent}' -> '{child}' would give it a second parent"
                )
                continue
            # A loop: the child is already an ancestor of the parent.
            node, seen = parent, set()
            while node in parents and node not in seen:
                seen.add(node)
                node = parents[node]
                if node == child:
                    chain = [parent]
                    n = parent
                    while n != child:
                        n = parents[n]
                        chain.append(n)
                    problems.append(
                        f"'{parent}' -> '{child}' would close a loop ('{child}' is already an ancestor "
                        f"of '{parent}': {' <- '.join(chain)})"
                    )
                    break
            else:
                parents[child] = parent
                where.setdefault(child, "this node")
                continue
        return problems

    def lookup(self, parent: str, child: str) -> np.ndarray | None:
        """T_parent_child composed along the tree heard so far (our own transforms left
        out), or None when `child` is not below `parent` in it."""
        with self._lock:
            parents = {c: p for c, (p, _) in self._parents.items()}
            edges = dict(self._edges)
        T = np.eye(4)
        node, steps = child, 0
        while node != parent:
            if node not in parents or steps > len(parents):
                return None
            e = edges[node]
            T = pose_from_pq(np.array(e[:3]), np.array(e[3:])) @ T
            node = parents[node]
            steps += 1
        return T

    def known_frames(self) -> int:
        with self._lock:
            return len(self._parents)
