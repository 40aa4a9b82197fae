"""The chi-square law's quantiles and tails: the thresholds and p-values of the residual tests.

Owns `chi2_quantile` (P^-1), `chi2_isf` (Q^-1) and `chi2_sf` (Q) of chi-square(dof), and
`gammaincc` / `gammaln` for callers that need the regularized upper incomplete gamma
function and log Gamma on arrays. All are scipy.special's (what scipy.stats.chi2
computes, without scipy.stats' import time and per-call cost), but scipy.special costs
about 0.3 s of start-up: it is imported on the first call that needs it. The levels the
modules fix (the median, 99.9 %, 1 sigma, the tails' 0.1 % test) are answered from `_KNOWN`, a
table of scipy's own values (test/core/test_chi2.py checks every entry against scipy),
so a plain solve never loads scipy.special.
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import cast

from axbycz_calib.core.types import FloatArray

__all__ = ["chi2_quantile", "chi2_isf", "chi2_sf", "gammaincc", "gammaln"]

#: (function, p, dof) -> scipy's value: 2 P^-1(dof/2, p) ("quantile") and 2 Q^-1(dof/2, p) ("isf").
_KNOWN: dict[tuple[str, float, int], float] = {
    ("quantile", 0.5, 6): 5.348120627447118,
    ("quantile", 0.999, 6): 22.457744484825323,
    ("quantile", math.erf(1.0 / math.sqrt(2.0)), 6): 7.038400923736641,
    ("quantile", 0.5, 3): 2.3659738843753377,
    ("quantile", 0.999, 3): 16.26623619623813,
    ("isf", 1e-3, 6): 22.457744484825323,
    ("isf", 1e-3, 1): 10.827566170662733,
}


def _special() -> ModuleType:
    import scipy.special

    module: ModuleType = scipy.special
    return module


def chi2_quantile(p: float, dof: int) -> float:
    """x with P(chi-square(dof) <= x) = p: 2 P^-1(dof/2, p), P the regularized lower
    incomplete gamma function (scipy.stats.chi2.ppf, bit for bit)."""
    known = _KNOWN.get(("quantile", p, dof))
    if known is not None:
        return known
    return float(2.0 * _special().gammaincinv(dof / 2.0, p))


def chi2_isf(p: float, dof: int) -> float:
    """x with P(chi-square(dof) > x) = p."""
    known = _KNOWN.get(("isf", p, dof))
    if known is not None:
        return known
    return float(2.0 * _special().gammainccinv(dof / 2.0, p))


def chi2_sf(x: float, dof: int) -> float:
    """P(chi-square(dof) > x) (scipy.stats.chi2.sf)."""
    return float(_special().gammaincc(dof / 2.0, max(x, 0.0) / 2.0))


def gammaincc(a: float | FloatArray, x: float | FloatArray) -> FloatArray:
    """scipy.special.gammaincc: the regularized upper incomplete gamma function Q(a, x)."""
    return cast(FloatArray, _special().gammaincc(a, x))


def gammaln(a: float | FloatArray) -> FloatArray:
    """scipy.special.gammaln: log |Gamma(a)|."""
    return cast(FloatArray, _special().gammaln(a))
