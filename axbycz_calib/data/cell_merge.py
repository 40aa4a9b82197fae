"""The samples of a cell from the samples of its pairs: one moment, every robot in view.

Owns `merge_pairs` (and its moments, `merge_groups`): each pair (the sensor robot and marker robot k) captured its own
samples from the same recording (`pipeline.Pipeline` on A, B_k, C_k); a sample of the
cell is one still moment of the sensor robot, so the pairs' samples whose stamps lie
within ``window`` of each other and whose A agree (the same still pose of the sensor
robot, within `A_ROTATION` / `A_TRANSLATION`) are one sample, and a robot with no sample
there is recorded as not observed. The cell sample's A is that of the first robot (in
the given order) seen at that moment.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from axbycz_calib.core.lie import pose_error
from axbycz_calib.data.cell_store import CellSamples
from axbycz_calib.data.store import Samples

__all__ = ["A_ROTATION", "A_TRANSLATION", "merge_groups", "merge_pairs"]

#: Two pairs' samples are of one still pose of the sensor robot when their A differ by less.
A_ROTATION = np.radians(0.2)
A_TRANSLATION = 1e-3


def merge_groups(pairs: Sequence[Samples], window: float) -> list[dict[int, int]]:
    """The moments of the pairs' samples, in time order: per moment, robot k -> its pair's
    sample index there (the robots in view)."""
    entries = sorted((float(p.stamps[i]), k, i) for k, p in enumerate(pairs) for i in range(len(p)))
    groups: list[dict[int, int]] = []
    start = -np.inf
    for stamp, k, i in entries:  # the samples (tens to hundreds), once each
        g = groups[-1] if groups else None
        if g is not None and stamp - start <= window and k not in g:
            j, ref = next(iter(g.items()))
            rot, tr = pose_error(pairs[k].A[i], pairs[j].A[ref])
            if rot < A_ROTATION and tr < A_TRANSLATION:
                g[k] = i
                continue
        groups.append({k: i})
        start = stamp
    return groups


def merge_pairs(pairs: Sequence[Samples], names: Sequence[str], window: float) -> CellSamples:
    """One `CellSamples` from the samples of each pair (same order as ``names``)."""
    K = len(pairs)
    groups = merge_groups(pairs, window)
    m = len(groups)
    A = np.empty((m, 4, 4))
    B = np.full((K, m, 4, 4), np.nan)
    C = np.full((K, m, 4, 4), np.nan)
    seen = np.zeros((K, m), dtype=bool)
    stamps = np.empty(m)
    for n, g in enumerate(groups):
        first = min(g)
        A[n] = pairs[first].A[g[first]]
        stamps[n] = pairs[first].stamps[g[first]]
        for k, i in g.items():
            B[k, n], C[k, n], seen[k, n] = pairs[k].B[i], pairs[k].C[i], True
    return CellSamples(list(names), A, B, C, seen, stamps)
