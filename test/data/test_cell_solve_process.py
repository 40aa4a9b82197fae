"""The cell's solve in the solve's own process (`ProcessSolve.run` of `cell_solve.solve_cell`),
as the node runs it: the same result as in this process, a robot not solved named the
same, the errors raised here, and the child's pid not this one."""

from __future__ import annotations

import os

import numpy as np
import pytest

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.data.cell_solve import solve_cell
from axbycz_calib.data.cell_store import CellSamples
from axbycz_calib.data.params import Settings
from axbycz_calib.data.solve_process import ProcessSolve
from axbycz_calib.sim.cell import cell_samples


@pytest.fixture(scope="module")
def child():
    ps = ProcessSolve()
    yield ps
    ps.close()


def _cell(m: int, K: int, out: dict[int, float], seed: int = 21) -> CellSamples:
    d = cell_samples(np.random.default_rng(seed), m, K, "medium", gaussian=True, out_of_view=out)
    return CellSamples([f"r{k}" for k in range(K)], d.A, d.B, d.C, d.observed, np.arange(float(m)))


def test_the_cell_solve_in_the_child_equals_the_one_here(child):
    cs, s = _cell(60, 3, {1: 0.3, 2: 0.95}), Settings.from_params({"min_samples": 10})
    here, there = solve_cell(cs, s), child.run(solve_cell, cs, s)
    assert child.pid is not None and child.pid != os.getpid()
    assert there.failed == here.failed and "r2" in there.failed  # seen at 3 of 60: not solved, named
    assert there.solved == here.solved == [0, 1]
    for key in ("X", "Y", "Z", "covariance", "rotation_residuals", "translation_residuals"):
        np.testing.assert_array_equal(getattr(there, key), getattr(here, key))
    assert there.failure_line() == here.failure_line()


def test_the_childs_errors_are_raised_here(child):
    cs = _cell(8, 2, {})  # fewer than min_samples for every robot
    with pytest.raises(CalibrationError) as here:
        solve_cell(cs, Settings.from_params({}))
    with pytest.raises(CalibrationError) as there:
        child.run(solve_cell, cs, Settings.from_params({}))
    assert type(there.value) is type(here.value) and str(there.value) == str(here.value)
    assert str(there.value).startswith("no marker robot could be solved: r0 not solved: in view at 8 of 8 samples")
