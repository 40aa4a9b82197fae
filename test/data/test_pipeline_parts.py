"""The parts Pipeline is made of, each on its own: the tracker windows of samples taken
while moving, the solve's error when the conventions check warned, the Literal mode types
against the parameter table, and the library's log records reaching an rclpy logger."""

from __future__ import annotations

import subprocess
import sys
import typing

import numpy as np
import pytest

from axbycz_calib.core.errors import DegenerateDataError
from axbycz_calib.core.lie import exp_so3, invert, make_pose
from axbycz_calib.core.residuals import b_from
from axbycz_calib.data import conventions, params
from axbycz_calib.data.param_table import PARAMS_BY_NAME
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.store import Sample, Samples
from axbycz_calib.data.sync import Synchronizer, Triplet
from axbycz_calib.data.tracker_windows import PENDING, WINDOW_MARGIN, TrackerWindows

ONE = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def _sync_with_tracker(reference: str, until: float) -> Synchronizer:
    s = Synchronizer(reference)
    for k in range(int(until * 100) + 1):  # the tracker at 100 Hz, x = its stamp
        s.add(1, k / 100, (k / 100, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    return s


def _triplet(t: float) -> Triplet:
    return Triplet(t, ONE, ONE, ONE)


def test_a_window_complete_already_is_attached_at_once():
    # A as reference: the tracker may be ahead; at t = 1.0 its poses reach 2.0 > 1.0 + half
    sync = _sync_with_tracker("A", until=2.0)
    w = TrackerWindows(sync, offset=0.01, max_offset=0.2)
    win = w.tracker_of(_triplet(1.0))
    assert win is not PENDING
    half = 0.2 + WINDOW_MARGIN
    np.testing.assert_allclose(win[:, 0], np.arange(-25, 26) / 100, atol=1e-12)  # tau = stamp - t
    np.testing.assert_allclose(win[:, 1], 1.0 + win[:, 0], atol=1e-12)  # the poses there
    assert abs(win[:, 0]).max() <= half
    smp = w.with_window(Sample(1.0, np.eye(4), np.eye(4), np.eye(4), win), win)
    assert smp.offset == 0.01 and smp.tracker is win
    # not complete yet (the tracker reached 2.0 only): pending, then complete once it is
    assert w.tracker_of(_triplet(1.9)) is PENDING


def test_a_sample_waits_behind_an_earlier_one():
    sync = _sync_with_tracker("A", until=2.0)
    w = TrackerWindows(sync, offset=0.0, max_offset=0.2)
    w.wait(Sample(1.9, np.eye(4), np.eye(4), np.eye(4), PENDING))
    # complete itself, but an earlier sample waits: kept in capture order, so pending
    assert w.tracker_of(_triplet(1.0)) is PENDING
    assert list(w.ready(False)) == [] and len(w) == 1
    for k in range(201, 230):
        sync.add(1, k / 100, (k / 100, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    (got,) = w.ready(False)
    assert got.stamp == 1.9 and got.tracker is not None and len(got.tracker) == 51 and len(w) == 0


def _degenerate_with_inverted_b() -> Samples:
    """C rotates about one axis (the solver refuses it) and B is given inverted."""
    rng = np.random.default_rng(4)
    X, Y, Z = (make_pose(exp_so3(rng.normal(size=3)), rng.uniform(-0.5, 0.5, 3)) for _ in range(3))
    m = 20
    A = make_pose(exp_so3(rng.normal(size=(m, 3))), rng.uniform(-0.5, 0.5, (m, 3)))
    C = make_pose(exp_so3(np.outer(rng.uniform(0.3, 1.5, m), [0.0, 0.0, 1.0])) @ exp_so3(rng.normal(size=3)),
                  rng.uniform(-0.5, 0.5, (m, 3)))
    return Samples(A, invert(b_from(A, C, X, Y, Z)), C, np.arange(float(m)))


def test_a_failed_solve_says_the_conventions_warning_and_leaves_the_solvers_error(monkeypatch):
    warning = "the tracker pose B looks inverted"
    monkeypatch.setattr(conventions, "check", lambda *a, **k: warning)
    pl = Pipeline(params.Settings.from_params({"samples_file": "", "min_samples": 5}))
    pl.store.extend(_degenerate_with_inverted_b())
    with pytest.raises(DegenerateDataError) as err:
        pl.solve()
    raised, original = err.value, err.value.__cause__
    assert str(raised).endswith(f"; also, {warning}")
    # the solver's own error is left as it was raised, and chained
    assert isinstance(original, DegenerateDataError) and original is not raised
    assert str(original) == str(raised)[: -len(f"; also, {warning}")] and "also" not in str(original)
    # the input is at fault, not the motion: the advice is the conventions sentence
    assert raised.advice == warning and "about one axis" in original.advice


def test_mode_literals_are_the_parameter_choices():
    for name, alias in (("capture_mode", params.CaptureMode), ("robust", params.Robust),
                        ("qos_reliability", params.QosReliability), ("sync_reference", params.SyncReference),
                        ("ransac_threshold", params.RansacThreshold), ("method", params.Method),
                        ("init", params.Init)):
        assert typing.get_args(alias) == PARAMS_BY_NAME[name].choices, name
        assert typing.get_type_hints(params.Settings)[name] == alias


_BRIDGE = """
import logging
import rclpy.logging
from axbycz_calib.ros import log_bridge
log_bridge.forward_to(rclpy.logging.get_logger("bridge_first"))
log_bridge.forward_to(rclpy.logging.get_logger("bridge_test"))  # replaces the first
lib = logging.getLogger("axbycz_calib.data.pipeline")
lib.warning("w-line")
lib.info("i-line")
lib.error("e-line")
lib.debug("d-line")
logging.getLogger("other").warning("not ours")
"""


@pytest.mark.ros
def test_the_library_log_reaches_the_rclpy_logger(ros_env):
    p = subprocess.run([sys.executable, "-c", _BRIDGE], capture_output=True, text=True, env=ros_env, timeout=60)
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in (p.stdout + p.stderr).splitlines() if "-line" in ln]
    assert len(lines) == 3, lines  # once each (one handler), no debug
    for level, text in (("WARN", "w-line"), ("INFO", "i-line"), ("ERROR", "e-line")):
        (ln,) = [ln for ln in lines if text in ln]
        assert f"[{level}]" in ln and "[bridge_test]" in ln, ln
