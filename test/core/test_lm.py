"""core.lm's Levenberg-Marquardt driver on a small curve fit (y = exp(a x) + b, noise-free
and from far away): it reaches the answer, each stopping rule ends where it says, a
non-finite step is a ConvergenceError naming the refinement. (The cell's and the point
tracker's refinements run on it: test/test_cell.py, test/core/test_points.py.)"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from axbycz_calib.core.errors import ConvergenceError
from axbycz_calib.core.lm import levenberg_marquardt

X = np.linspace(0.0, 2.0, 25)
TRUE = np.array([0.7, -0.3])
Y = np.exp(TRUE[0] * X) + TRUE[1]


class Eq(NamedTuple):
    H: np.ndarray
    g: np.ndarray
    r: np.ndarray


def _fit(start, **kw):
    calls = []

    def equations(p):
        calls.append(p)
        e = np.exp(p[0] * X)
        r = e + p[1] - Y
        J = np.stack([X * e, np.ones_like(X)], axis=1)
        return Eq(J.T @ J, J.T @ r, r)

    fit = levenberg_marquardt(np.asarray(start, float), equations, lambda ne: float(ne.r @ ne.r),
                              lambda ne, new: float(new.r @ new.r), lambda p, d: p + d, "the curve fit",
                              kw.pop("max_iter", 100), **kw)
    return fit, calls


def test_the_tolerance_rule_reaches_the_answer_and_evaluates_it():
    fit, calls = _fit([3.0, 5.0], tol=1e-12)
    assert fit.converged and 3 < fit.iterations < 100
    assert np.abs(fit.point - TRUE).max() < 1e-10
    assert fit.equations.r is not None and np.abs(fit.equations.r).max() < 1e-9
    assert calls[-1] is fit.point  # the normal equations returned are the answer's


def test_the_final_rule_takes_its_step_without_evaluating_it():
    fit, calls = _fit([3.0, 5.0], final=lambda size, prev: size < 1e-9)
    assert fit.converged and np.abs(fit.point - TRUE).max() < 1e-9
    assert not any(c is fit.point for c in calls)  # the last step was not evaluated
    assert np.abs(calls[-1] - fit.point).max() < 1e-9


def test_without_a_stopping_rule_it_runs_out_of_iterations():
    fit, _ = _fit([3.0, 5.0], max_iter=4)
    assert not fit.converged and fit.iterations == 4


def test_a_non_finite_step_names_the_refinement():
    with pytest.raises(ConvergenceError, match="the curve fit produced non-finite values"):
        _fit([np.nan, 0.0], tol=1e-12)
