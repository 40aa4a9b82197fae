"""The drift watch, the verification and the repair of a point tracker's calibration
(`core.models.POINT`: X, Y and the marker point z): the PUMA 560 pair at Table II high
noise, the tracker at 25 um per axis, a calibration from 100 samples, then a stream in
which z moves by 3 mm, or X turns by 1 deg, halfway; or nothing moves."""

from __future__ import annotations

import math

import numpy as np
import pytest

from axbycz_calib.core.drift import DriftWatch
from axbycz_calib.core.errors import NotEnoughSamplesError
from axbycz_calib.core.lie import exp_so3, make_pose, pose_error
from axbycz_calib.core.models import POINT, POSE
from axbycz_calib.core.points import calibrate_points, point_fisher_covariance
from axbycz_calib.core.verify import min_repair_samples, repair, verify
from axbycz_calib.sim.paper import TRUTH_TABLE_I
from axbycz_calib.sim.points import point_noise_model, point_samples

NM = point_noise_model("high", 25e-6)
HALF = 150


def _B(b):
    B = np.tile(np.eye(4), (b.shape[0], 1, 1))
    B[:, :3, 3] = b
    return B


def _stream(seed, moved=None, n=2 * HALF):
    """A calibration from 100 samples, and `n` samples after it whose second half (from
    HALF on) sees `moved` (X, Y, Z) instead of the truth."""
    rng = np.random.default_rng(seed)
    cal = point_samples(rng, 100, "high", 25e-6)
    r = calibrate_points(cal.A, cal.b, cal.C, noise=NM)
    parts = [point_samples(rng, HALF if moved is not None else n, "high", 25e-6)]
    if moved is not None:
        parts.append(point_samples(rng, n - HALF, "high", 25e-6, truth=moved))
    A = np.concatenate([p.A for p in parts])
    B = np.concatenate([_B(p.b) for p in parts])
    C = np.concatenate([p.C for p in parts])
    return r, A, B, C


def _z_moved(dz):
    X, Y, Z = TRUTH_TABLE_I
    return X, Y, make_pose(Z[:3, :3], Z[:3, 3] + dz)


def test_z_moved_3mm_is_named_z_within_a_few_samples_and_repaired():
    dz = np.array([0.003, -0.001, 0.0015]) * 3.0 / math.sqrt(9 + 1 + 2.25)  # 3 mm
    truth = _z_moved(dz)
    r, A, B, C = _stream(1, truth)
    w = DriftWatch((r.X, r.Y, r.Z), r.covariance, NM, model=POINT)
    w.update(A, B, C)
    assert len(w.alarms) == 1
    a = w.alarms[0]
    assert a.transform == "z" and a.rotation is None
    assert HALF <= a.sample <= HALF + 4  # 3 mm against ~0.2 mm of noise: at once
    assert abs(a.change - HALF) <= 2
    assert a.translation * 1e3 == pytest.approx(3.0, abs=0.6)
    st = w.status
    assert st.state == "moved" and st.transform == "z" and st.rotation is None
    # the verification of the samples after the change names z, its change in mm only
    v = verify(A[a.change:], B[a.change:], C[a.change:], (r.X, r.Y, r.Z), r.covariance, NM, model=POINT)
    assert not v.consistent and v.moved == "z" and v.rotation is None and v.rotation_sigma is None
    assert v.translation is not None and v.translation_sigma is not None
    assert abs(v.translation - 0.003) < 4 * v.translation_sigma
    # z refitted from the 20 samples after the change, X and Y held: near the new truth
    sl = slice(a.change, a.change + 20)
    rep = repair(A[sl], B[sl], C[sl], (r.X, r.Y, r.Z), r.covariance, NM, "z", POINT)
    assert rep.converged and rep.samples == 20 and rep.covariance.shape == (15, 15)
    err = np.linalg.norm(rep.poses[2][:3, 3] - truth[2][:3, 3])
    sig = math.sqrt(np.trace(rep.covariance[12:, 12:]))
    assert err < 4 * sig and sig < 0.5e-3
    np.testing.assert_array_equal(rep.poses[0], r.X)
    np.testing.assert_array_equal(rep.poses[2][:3, :3], np.eye(3))  # z's rotation: not calibrated


def test_x_turned_1deg_is_named_x():
    X, Y, Z = TRUTH_TABLE_I
    Xn = make_pose(exp_so3(np.radians([0.6, -0.8, 0.0])) @ X[:3, :3], X[:3, 3])  # 1 deg
    r, A, B, C = _stream(2, (Xn, Y, Z))
    w = DriftWatch((r.X, r.Y, r.Z), r.covariance, NM, model=POINT)
    w.update(A, B, C)
    a = w.alarms[0]  # the first alarm (a later one would be of the rebased watch)
    assert a.transform == "X" and HALF <= a.sample <= HALF + 6
    assert a.rotation is not None and math.degrees(a.rotation) == pytest.approx(1.0, abs=0.25)
    sl = slice(a.change, a.change + 30)
    rep = repair(A[sl], B[sl], C[sl], (r.X, r.Y, r.Z), r.covariance, NM, "X", POINT)
    er, _ = pose_error(rep.poses[0], Xn)
    assert math.degrees(float(er)) < 0.1


def test_unchanged_stream_gives_no_alarm_over_thousands_of_samples():
    r, A, B, C = _stream(3, None, n=3000)
    w = DriftWatch((r.X, r.Y, r.Z), r.covariance, NM, model=POINT)
    w.update(A, B, C)
    assert w.alarms == [] and w.samples == 3000 and w.status.state != "moved"
    v = verify(A[:300], B[:300], C[:300], (r.X, r.Y, r.Z), r.covariance, NM, model=POINT)
    assert v.consistent and v.moved is None and v.dof == 900


def test_one_at_a_time_gives_the_alarms_of_a_batch():
    r, A, B, C = _stream(4, _z_moved(np.array([0.0, 0.002, 0.0])), n=HALF + 30)
    batch = DriftWatch((r.X, r.Y, r.Z), r.covariance, NM, model=POINT)
    batch.update(A, B, C)
    one = DriftWatch((r.X, r.Y, r.Z), r.covariance, NM, model=POINT)
    for i in range(A.shape[0]):
        one.update(A[i : i + 1], B[i : i + 1], C[i : i + 1])
    assert len(batch.alarms) == 1
    assert [(a.sample, a.change, a.transform) for a in one.alarms] == \
        [(a.sample, a.change, a.transform) for a in batch.alarms]
    np.testing.assert_allclose(one.alarms[0].step, batch.alarms[0].step, rtol=1e-9, atol=1e-12)


def test_point_model_information_is_the_point_solvers():
    """The model's per-sample terms sum to `point_normal_equations` (one copy of the model);
    its inverse at the truth is the Cramér-Rao bound of `core.points`."""
    d = point_samples(5, 40, "high", 25e-6)
    poses = (d.X, d.Y, d.Z)
    H = POINT.sample_information(d.A, _B(d.b), d.C, poses, NM)
    assert H.shape == (40, 16, 16)
    Hs, g, d2 = POINT.normal_equations(d.A, _B(d.b), d.C, poses, NM)
    np.testing.assert_allclose(H.sum(axis=0)[:15, :15], Hs, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(H.sum(axis=0)[:15, 15], g, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.linalg.inv(Hs), point_fisher_covariance(d.A, d.b, d.C, d.X, d.Y, d.z, NM),
                               rtol=1e-9)


def test_repair_needs_the_samples_that_determine_the_transform():
    assert min_repair_samples(POSE, "Z") == 3
    assert min_repair_samples(POINT, "z") == 3
    assert min_repair_samples(POINT, "X") == 5  # two points leave a rotation about their line free
    r, A, B, C = _stream(6, None, n=10)
    with pytest.raises(NotEnoughSamplesError, match="4 samples after the change: 1 more needed to refit X"):
        repair(A[:4], B[:4], C[:4], (r.X, r.Y, r.Z), r.covariance, NM, "X", POINT)
    with pytest.raises(Exception, match=r"unknown transform 'Z' \(X, Y or z\)"):
        repair(A, B, C, (r.X, r.Y, r.Z), r.covariance, NM, "Z", POINT)
