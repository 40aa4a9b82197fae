"""Simulated cells: one sensor robot with the tracker, K marker robots (PUMA 560 arms).

Owns the ground truth of a cell (`CELL_TRUTH`: X of Table I, and per marker robot a
Y_k, Z_k; robot 0 is Table I's pair) and the two ways of drawing its samples:

* ``cell_samples(..., generator="puma")`` — random joint configurations within the joint
  limits (the Section III-B text, as `paper.puma_samples`): a sensor arm pose is kept
  when every marker robot has a configuration that puts its marker in the tracker's view
  (vectorized rejection sampling, candidates per sensor pose);
* ``generator="paper"`` — the authors' protocol (`paper.paper_samples`) for every robot:
  each arm's orientation drawn around its standard pose, B_ik following from the model.

A marker can be taken out of view at a fraction of the samples (``out_of_view``: robot k
-> fraction); its B, C entries are then NaN and ``observed`` is false. Noise of Table II
(`paper.add_noise`) on A once per sample and on each robot's B, C.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import make_pose
from axbycz_calib.core.residuals import b_from
from axbycz_calib.sim.paper import (
    TRUTH_TABLE_I,
    LevelLike,
    ViewLimits,
    add_noise,
    around_standard,
    in_view,
    resolve_level,
)
from axbycz_calib.sim.puma import PUMA560_QLIM, Q_A_STANDARD, Q_C_STANDARD, puma560_fk, rot_x, rot_z

__all__ = ["CELL_TRUTH", "CellData", "cell_truth", "cell_samples"]

#: Y_k, Z_k of up to four marker robots: robot 0 is Table I's; the others stand around
#: the sensor robot's base at other places and headings, each with its own tool, within
#: about 50 deg of robot 0 as seen from the sensor robot (a 90 deg tracker sees them together).
_MARKER_TRUTH: tuple[tuple[np.ndarray, np.ndarray], ...] = (
    (TRUTH_TABLE_I[1], TRUTH_TABLE_I[2]),
    (make_pose(rot_z(-np.pi / 2 + 0.03), [1.35, 1.45, 0.05]),
     make_pose(rot_z(-np.pi / 6) @ rot_x(0.02), [0.01, 0.0, 0.118])),
    (make_pose(rot_z(np.pi / 2 - 0.04), [1.75, -1.00, -0.03]), make_pose(rot_z(np.pi / 3), [0.0, -0.012, 0.095])),
    (make_pose(rot_z(0.05), [2.30, 1.10, 0.02]), make_pose(rot_z(np.pi / 8), [0.0, 0.0, 0.11])),
)
#: X (Table I) and the marker robots' (Y_k, Z_k).
CELL_TRUTH = (TRUTH_TABLE_I[0], _MARKER_TRUTH)
for _Y, _Z in _MARKER_TRUTH:
    _Y.setflags(write=False)
    _Z.setflags(write=False)


def cell_truth(K: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X (4, 4), Y (K, 4, 4), Z (K, 4, 4)) of a cell with K marker robots (1..4)."""
    if not 1 <= K <= len(_MARKER_TRUTH):
        raise InputError(f"a simulated cell has 1 to {len(_MARKER_TRUTH)} marker robots, got {K}")
    Y = np.stack([y for y, _ in _MARKER_TRUTH[:K]])
    Z = np.stack([z for _, z in _MARKER_TRUTH[:K]])
    return np.array(TRUTH_TABLE_I[0]), Y, Z


@dataclass
class CellData:
    """One simulated cell data set: measured A (m, 4, 4), B and C (K, m, 4, 4) (NaN where
    not observed), their noise-free values, ``observed`` (K, m) and the truth."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    observed: np.ndarray
    A_true: np.ndarray
    B_true: np.ndarray
    C_true: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    Z: np.ndarray


def _puma_cell(rng: np.random.Generator, m: int, X: np.ndarray, Y: np.ndarray, Z: np.ndarray,
               view: ViewLimits, tries: int = 64, max_rounds: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """A_true (m, 4, 4), C_true (K, m, 4, 4): sensor poses at which every marker robot
    has one of ``tries`` random configurations in view (the first such one is kept)."""
    K = Y.shape[0]
    lo, span = PUMA560_QLIM[:, 0], PUMA560_QLIM[:, 1] - PUMA560_QLIM[:, 0]
    keep_a: list[np.ndarray] = []
    keep_c: list[np.ndarray] = []
    found = 0
    batch = max(64, 2 * m)
    for _ in range(max_rounds):
        A = puma560_fk(lo + span * rng.random((batch, 6)))
        ok = np.ones(batch, dtype=bool)
        Cs = []
        for k in range(K):  # the robots, not the samples
            Cc = puma560_fk(lo + span * rng.random((batch * tries, 6))).reshape(batch, tries, 4, 4)
            Bc = b_from(A[:, None], Cc, X, Y[k], Z[k])
            hit = in_view(Bc, view)
            ok &= hit.any(axis=1)
            Cs.append(Cc[np.arange(batch), np.argmax(hit, axis=1)])
        keep_a.append(A[ok])
        keep_c.append(np.stack(Cs)[:, ok])
        found += int(ok.sum())
        if found >= m:
            return np.concatenate(keep_a)[:m], np.concatenate(keep_c, axis=1)[:, :m]
    raise InputError(f"cell_samples: only {found} of {m} sensor poses had every marker in view: widen the view")


def cell_samples(
    rng: np.random.Generator | int | None,
    m: int,
    K: int,
    level: LevelLike,
    *,
    generator: str = "puma",
    gaussian: bool = False,
    out_of_view: Mapping[int, float] | None = None,
    view: ViewLimits | None = None,
) -> CellData:
    """m samples of a cell with K marker robots (see the module docstring). Draw order:
    the poses, then A's noise, then per robot B's and C's, then the out-of-view draws."""
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if generator not in ("puma", "paper"):
        raise InputError(f"cell_samples: generator must be 'puma' or 'paper', got {generator!r}")
    lv = resolve_level(level)
    X, Y, Z = cell_truth(K)
    if generator == "puma":
        A_true, C_true = _puma_cell(rng, m, X, Y, Z, view or ViewLimits())
    else:
        A_true = around_standard(rng, puma560_fk(Q_A_STANDARD), m)
        C_true = np.stack([around_standard(rng, puma560_fk(Q_C_STANDARD), m) for _ in range(K)])
    B_true = np.stack([b_from(A_true, C_true[k], X, Y[k], Z[k]) for k in range(K)])
    if lv is None:
        A, B, C = A_true.copy(), B_true.copy(), C_true.copy()
    else:
        A = add_noise(rng, A_true, lv.rot_a, lv.trans_a, gaussian)
        B = np.empty_like(B_true)
        C = np.empty_like(C_true)
        for k in range(K):
            B[k] = add_noise(rng, B_true[k], lv.rot_b, lv.trans_b, gaussian)
            C[k] = add_noise(rng, C_true[k], lv.rot_c, lv.trans_c, gaussian)
    observed = np.ones((K, m), dtype=bool)
    for k, frac in (out_of_view or {}).items():
        if not 0 <= k < K or not 0.0 <= frac < 1.0:
            raise InputError(f"cell_samples: out_of_view {k}: {frac} (robot 0..{K - 1}, fraction in [0, 1))")
        gone = rng.permutation(m)[: int(round(frac * m))]
        observed[k, gone] = False
    B[~observed] = np.nan
    C[~observed] = np.nan
    return CellData(A, B, C, observed, A_true, B_true, C_true, X, Y, Z)
