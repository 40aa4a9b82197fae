"""The conventions check: does the data fit far better with A, B or C inverted?

The most common complaint about calibration tools is a transform given in the wrong
direction (T_child_parent for T_parent_child). Before solving, fit A X B = Y C Z on a
well-spread subset (<= 50 samples) of the data as given and of the 7 combinations with
A, B and/or C inverted; when one combination's residuals are more than `ratio` times
smaller than those of the data as given, say so in a plain sentence. Cheap: eight
`fit.quick_fit` fits (closed form and two rotation refinement steps) on 50 samples.

Two steps are not always enough: from a poor closed-form start (real data where one robot
is held still in part of the recording, as in the NAO trials) the data as given may still
be 40 deg off after two steps and fit at 0.8 deg after five. So a verdict is confirmed
before it is said: the data as given and the winning combination are both refined to
convergence (`CONFIRM_ITERATIONS`), and only a ratio that holds then is reported.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.core.fit import quick_fit
from axbycz_calib.core.lie import invert, log_so3
from axbycz_calib.core.residuals import residuals as default_residuals
from axbycz_calib.core.types import FloatArray, IntArray, Poses

__all__ = ["check", "spread_subset", "fit_scores"]

_WORDS = {
    "A": ("the sensor robot pose A", "sensor base -> hand", "hand -> sensor base"),
    "B": ("the tracker pose B", "tracker -> marker", "marker -> tracker"),
    "C": ("the marker robot pose C", "marker base -> flange", "flange -> marker base"),
}
#: Residual scales that make rotation and translation comparable in one score.
_ROT_SCALE = math.radians(1.0)
_TRANS_SCALE = 1e-3
#: Rotation refinement steps of the confirming fits (they stop earlier once converged).
CONFIRM_ITERATIONS = 100


#: fit(A, B, C) -> (X, Y, Z), and residuals(A, B, C, X, Y, Z) -> (rotation rad, translation m).
FitFn = Callable[[FloatArray, FloatArray, FloatArray], Poses]
ResidualFn = Callable[
    [FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray], tuple[FloatArray, FloatArray]
]


def spread_subset(A: FloatArray, C: FloatArray, k: int, seed: int | None = 0) -> IntArray:
    """Indices of <= k samples spread over the configurations (greedy farthest point).

    Features: rotation vectors (rad) and translations (in units of 0.1 m) of A and C, so
    samples where one robot stands still are not all picked together.
    """
    m = A.shape[0]
    if m <= k:
        return np.arange(m)
    F = np.concatenate(
        [log_so3(A[:, :3, :3]), A[:, :3, 3] / 0.1, log_so3(C[:, :3, :3]), C[:, :3, 3] / 0.1], axis=1
    )
    rng = np.random.default_rng(seed)
    idx = [int(rng.integers(m))]
    d = np.linalg.norm(F - F[idx[0]], axis=1)
    for _ in range(k - 1):
        j = int(np.argmax(d))
        idx.append(j)
        d = np.minimum(d, np.linalg.norm(F - F[j], axis=1))
    return np.array(sorted(idx))


def fit_scores(
    A: FloatArray, B: FloatArray, C: FloatArray, *, fit: FitFn | None = None, residuals: ResidualFn | None = None,
) -> dict[tuple[bool, bool, bool], tuple[float, float]]:
    """(invert A?, invert B?, invert C?) -> (rotation RMS rad, translation RMS m) of a quick fit.

    A combination whose fit fails scores (inf, inf).
    """
    flags = (False, True)
    return _scores(A, B, C, list(itertools.product(flags, flags, flags)), fit or quick_fit,
                   residuals or default_residuals)


def _scores(
    A: FloatArray, B: FloatArray, C: FloatArray, combos: list[tuple[bool, bool, bool]], fit: FitFn,
    residuals: ResidualFn,
) -> dict[tuple[bool, bool, bool], tuple[float, float]]:
    inv = {"A": invert(A), "B": invert(B), "C": invert(C)}
    out: dict[tuple[bool, bool, bool], tuple[float, float]] = {}
    for combo in combos:
        a = inv["A"] if combo[0] else A
        b = inv["B"] if combo[1] else B
        c = inv["C"] if combo[2] else C
        try:
            with np.errstate(all="ignore"):
                X, Y, Z = fit(a, b, c)
                rot, trans = residuals(a, b, c, X, Y, Z)
            rr = float(np.sqrt(np.mean(np.square(rot))))
            rt = float(np.sqrt(np.mean(np.square(trans))))
            if not (math.isfinite(rr) and math.isfinite(rt)):
                raise FloatingPointError
        except (CalibrationError, np.linalg.LinAlgError, FloatingPointError, ValueError):
            rr = rt = math.inf
        out[combo] = (rr, rt)
    return out


def _converged_fit(A: FloatArray, B: FloatArray, C: FloatArray) -> Poses:
    return quick_fit(A, B, C, iterations=CONFIRM_ITERATIONS)


def _score(rms: tuple[float, float]) -> float:
    return rms[0] / _ROT_SCALE + rms[1] / _TRANS_SCALE


def _join(words: list[str]) -> str:
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


def check(
    A: FloatArray, B: FloatArray, C: FloatArray, *, ratio: float = 10.0, max_subset: int = 50,
    seed: int | None = 0, fit: FitFn | None = None, residuals: ResidualFn | None = None,
) -> str | None:
    """A sentence naming the stream(s) that look inverted, or None when the data fits as given."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    if A.shape[0] < 6:
        return None  # too few samples to tell a fit from an artefact
    idx = spread_subset(A, C, max_subset, seed)
    scores = fit_scores(A[idx], B[idx], C[idx], fit=fit, residuals=residuals)
    given = scores[(False, False, False)]
    best = min((c for c in scores if any(c)), key=lambda c: _score(scores[c]))
    s_given, s_best = _score(given), _score(scores[best])
    if not math.isfinite(s_best) or not (s_best * ratio < s_given):
        return None
    if fit is None:  # confirm with both fits refined to convergence (see the module docstring)
        scores.update(_scores(A[idx], B[idx], C[idx], [(False, False, False), best], _converged_fit,
                              residuals or default_residuals))
        given = scores[(False, False, False)]
        s_given, s_best = _score(given), _score(scores[best])
        if not math.isfinite(s_best) or not (s_best * ratio < s_given):
            return None
    streams = [n for n, flag in zip("ABC", best) if flag]
    names = [_WORDS[n][0] for n in streams]
    expected = [_WORDS[n][1] for n in streams]
    got = [_WORDS[n][2] for n in streams]
    verb = "looks" if len(streams) == 1 else "look"
    it = "it" if len(streams) == 1 else "them"
    r = s_given / s_best
    better = f"{r:.0f}x" if r < 1000 else "over 1000x"
    given_txt = (
        "the data as given does not fit at all" if not math.isfinite(s_given)
        else f"{math.degrees(given[0]):.3g} deg / {given[1] * 1e3:.3g} mm as given"
    )
    return (
        f"{_join(names)} {verb} inverted: expected {_join(expected)}, got {_join(got)}? "
        f"(inverting {it} fits {better} better: residual RMS {math.degrees(scores[best][0]):.3g} deg / "
        f"{scores[best][1] * 1e3:.3g} mm, {given_txt})"
    )
