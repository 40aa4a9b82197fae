"""data.drift_watch.Watch, the node's and the replay's drift watch: its log lines and
diagnostics values, the refusals of a repair, and the rule of drift_action: repair."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from axbycz_calib.apps.bench_drift import step_pose
from axbycz_calib.core.errors import CalibrationError, NotEnoughSamplesError
from axbycz_calib.core.solver import calibrate
from axbycz_calib.data.drift_watch import AUTO_REPAIR_SAMPLES, Watch, verdict_line
from axbycz_calib.sim import paper as sim

NM = sim.noise_model("high")


@pytest.fixture(scope="module")
def cell():
    rng = np.random.default_rng(60)
    d = sim.puma_samples(rng, 100, "high")
    res = calibrate(d.A, d.B, d.C, noise=NM)
    T = sim.TRUTH_TABLE_I
    Zn = step_pose(T[2], math.radians(1.0), 0.003, rng)
    return (res.X, res.Y, res.Z), res.covariance, sim.puma_samples(rng, 60, "high", truth=(T[0], T[1], Zn)), \
        sim.puma_samples(rng, 40, "high")


def _feed_from(w, d, start, stop):
    lines = []
    for i in range(start, stop):
        lines += w.add(d.A[i : i + 1], d.B[i : i + 1], d.C[i : i + 1], np.array([float(i)]))
    return lines


def test_unchanged_samples_nothing_to_repair(cell):
    poses, P, _, same = cell
    w = Watch(poses, P, NM, first=7)
    assert not any("MOVED" in ln for ln in _feed_from(w, same, 0, 40))
    assert w.level == 0 and dict(w.values())["drift.state"] in ("ok", "suspect")
    assert verdict_line(w.verify()).startswith("consistent: 40 samples")
    with pytest.raises(CalibrationError, match="nothing moved"):
        w.repair()


def test_moved_z_lines_values_and_the_auto_repair_rule(cell):
    poses, P, moved, _ = cell
    w = Watch(poses, P, NM, first=100)
    lines = _feed_from(w, moved, 0, 2)
    assert not w.ready_to_repair(0.0, 0.0)
    lines += _feed_from(w, moved, 2, 60)
    moved_lines = [ln for ln in lines if "MOVED" in ln]
    assert moved_lines and "Z moved by" in moved_lines[-1] and "at sample 100" in moved_lines[-1]
    values = dict(w.values())
    assert values["drift.state"] == "moved" and values["drift.transform"] == "Z" and w.level == 2
    assert w.status.samples_since_change >= AUTO_REPAIR_SAMPLES
    assert w.ready_to_repair(0.0, 0.0)
    assert w.ready_to_repair(0.5, 5.0)  # the repaired Z's predicted sigma is far below these
    assert not w.ready_to_repair(0.001, 0.001)
    got = w.repair()
    assert got.repair.key == "Z" and got.first == 100 and got.repair.samples == 60


def test_repair_right_after_the_alarm_says_how_many_are_missing(cell):
    poses, P, moved, _ = cell
    w = Watch(poses, P, NM)
    for i in range(60):
        w.add(moved.A[i : i + 1], moved.B[i : i + 1], moved.C[i : i + 1], np.array([float(i)]))
        if w.alarms:
            break
    a = w.alarms[0]
    n_after = len(w) - a.change
    assert n_after == 2  # a 1 deg step at high noise: the alarm on the second sample after it
    with pytest.raises(NotEnoughSamplesError, match="2 samples since Z moved: 1 more needed to refit it"):
        w.repair()


@pytest.fixture(scope="module")
def point_cell():
    """A point tracker's calibration (Table II high, tracker 25 um), 30 samples, then 40
    whose marker point z has moved by 3 mm."""
    from axbycz_calib.core.lie import make_pose
    from axbycz_calib.core.points import calibrate_points
    from axbycz_calib.sim.points import point_noise_model, point_samples

    nm = point_noise_model("high", 25e-6)
    rng = np.random.default_rng(61)
    cal = point_samples(rng, 100, "high", 25e-6)
    r = calibrate_points(cal.A, cal.b, cal.C, noise=nm)
    X, Y, Z = sim.TRUTH_TABLE_I
    pre = point_samples(rng, 30, "high", 25e-6)
    post = point_samples(rng, 40, "high", 25e-6, truth=(X, Y, make_pose(Z[:3, :3], Z[:3, 3] + [0.0, 0.003, 0.0])))
    A, B, C = (np.concatenate([getattr(pre, k), getattr(post, k)]) for k in "ABC")
    B[:, :3, :3] = np.eye(3)  # what a point tracker's samples hold: B = [I, b]
    return (r.X, r.Y, r.Z), r.covariance, nm, SimpleNamespace(A=A, B=B, C=C)


def test_point_watch_names_z_in_mm_only(point_cell):
    from axbycz_calib.core.models import POINT

    poses, P, nm, moved = point_cell
    w = Watch(poses, P, nm, first=100, model=POINT)
    lines = _feed_from(w, moved, 0, 70)
    moved_lines = [ln for ln in lines if "MOVED" in ln]
    assert len(moved_lines) == 1 and "MOVED: z moved by " in moved_lines[0] and " deg" not in moved_lines[0]
    assert "at sample 130 " in moved_lines[0]
    values = dict(w.values())
    assert values["drift.state"] == "moved" and values["drift.transform"] == "z"
    assert values["drift.rotation_deg"] == "" and float(values["drift.translation_mm"]) == pytest.approx(3.0, abs=0.6)
    line = verdict_line(w.verify())
    assert "NOT consistent" in line and "z moved by" in line and " deg" not in line
    assert w.ready_to_repair(0.0, 0.0) and w.ready_to_repair(0.0, 1.0) and not w.ready_to_repair(0.0, 0.001)
    got = w.repair()
    assert got.repair.key == "z" and got.first == 100 + w.alarms[0].change
    rot, trans = got.residuals
    assert rot is None and trans.shape == (got.repair.samples,)
    n = got.repair.samples
    before = POINT.residual_sizes(moved.A[-n:], moved.B[-n:], moved.C[-n:], poses)[1]
    assert np.median(trans) < 0.8 * np.median(before)  # the repaired z fits the samples after the change
    assert np.linalg.norm(got.repair.poses[2][:3, 3] - (sim.TRUTH_TABLE_I[2][:3, 3] + [0.0, 0.003, 0.0])) < 1e-3
