"""data.solve_process: the solve in a child process gives what `solve.solve` gives in this
one (result, exceptions, log lines), and a child that died is replaced."""

from __future__ import annotations

import logging
import os
import signal

import numpy as np
import pytest

from axbycz_calib.core.errors import CalibrationError, DegenerateDataError, NotEnoughSamplesError
from axbycz_calib.data.params import Settings
from axbycz_calib.data.solve import solve
from axbycz_calib.data.solve_process import ProcessSolve
from axbycz_calib.data.store import Samples
from axbycz_calib.sim.paper import paper_samples


def _samples(m: int, seed: int = 2) -> Samples:
    d = paper_samples(np.random.default_rng(seed), m, "medium")
    return Samples(d.A, d.B, d.C, np.arange(m, dtype=float))


@pytest.fixture(scope="module")
def child():
    ps = ProcessSolve()
    yield ps
    ps.close()


def test_same_result_as_in_this_process(child):
    smp, s = _samples(200), Settings.from_params({"robust": "ransac"})
    here, there = solve(smp, s), child(smp, s)
    for k in "XYZ":
        assert np.array_equal(getattr(here.result, k), getattr(there.result, k))
    assert np.array_equal(here.result.inliers, there.result.inliers)
    assert np.array_equal(here.result.covariance, there.result.covariance)
    assert here.result.warnings == there.result.warnings and here.convention_warning == there.convention_warning


def test_errors_and_log_lines_come_back(child, caplog):
    s = Settings.from_params({})
    with pytest.raises(NotEnoughSamplesError, match="3 samples captured, at least 10 needed"):
        child(_samples(3), s)
    smp = _samples(40)
    flat = Samples(smp.A, smp.B, smp.C.copy(), smp.stamps)
    flat.C[:, :3, :3] = np.eye(3)  # the marker robot never rotates: Lemma 1
    with pytest.raises(DegenerateDataError) as exc:
        child(flat, s)
    assert exc.value.advice and "marker robot" in str(exc.value) + exc.value.advice
    inverted = Samples(np.linalg.inv(smp.A), smp.B, smp.C, smp.stamps)  # A given the other way round
    with caplog.at_level(logging.WARNING, logger="axbycz_calib"):
        try:
            out = child(inverted, s)
        except CalibrationError as e:
            assert "sensor robot" in str(e) or "A" in str(e)
        else:
            assert out.convention_warning
    assert any("invert" in r.getMessage() for r in caplog.records), [r.getMessage() for r in caplog.records]


def test_a_dead_child_is_replaced(child):
    s = Settings.from_params({})
    os.kill(child.pid, signal.SIGKILL)
    smp = _samples(50)
    try:
        out = child(smp, s)  # the dead child noticed before or during the call
    except CalibrationError as exc:
        assert "ended during the solve" in str(exc)
        out = child(smp, s)
    assert np.array_equal(out.result.X, solve(smp, s).result.X)


def test_closed_means_no_solve():
    ps = ProcessSolve()
    ps.close()
    with pytest.raises(CalibrationError, match="closed"):
        ps(_samples(20), Settings.from_params({}))
