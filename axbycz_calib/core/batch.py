"""Sample blocks: per-sample work done in slices that keep temporaries in cache.

Sums over samples (normal matrices) are accumulated block by block; 1024 samples keep
the (3, k, 19) work arrays of the solver inside a 2nd-level cache, which measured 2-3x
faster than whole-array numpy at m = 100 000. A loop over blocks, not over samples.
"""

from __future__ import annotations

BLOCK = 1024


def blocks(m: int, size: int = BLOCK) -> list[slice]:
    """Consecutive slices of at most `size` covering range(m)."""
    return [slice(i, min(i + size, m)) for i in range(0, m, size)]
