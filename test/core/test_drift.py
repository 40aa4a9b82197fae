"""The drift watch and the verification (core.drift, core.verify) on the PUMA 560 simulation:
a step in X, Y or Z is found and named, unchanged data give no alarm (also after a poor
calibration: its own error is allowed for; also when a robot stands still and repeats its
pose error; also through a burst of large residuals under Student's tails), chunked and
one-by-one feeding agree, the verification names what moved and the repair lands within
its own uncertainty."""

from __future__ import annotations

import math

import numpy as np
import pytest

from axbycz_calib.apps.bench_drift import step_pose
from axbycz_calib.core.drift import MOVED, OK, DriftConfig, DriftWatch, fit_tails
from axbycz_calib.core.errors import NotEnoughSamplesError
from axbycz_calib.core.lie import invert, pose_error
from axbycz_calib.core.residuals import residual_covariances
from axbycz_calib.core.solver import calibrate
from axbycz_calib.core.still import noise_jacobians
from axbycz_calib.core.verify import repair, verify
from axbycz_calib.sim import paper as sim

TRUTH = sim.TRUTH_TABLE_I
NM = sim.noise_model("high")


def _calibrated(seed: int, m: int = 100):
    rng = np.random.default_rng(seed)
    d = sim.puma_samples(rng, m, "high")
    res = calibrate(d.A, d.B, d.C, noise=NM)
    return rng, (res.X, res.Y, res.Z), res.covariance


def _stream(rng, before: int, after: int, k: int | None, rot: float, trans: float):
    new = list(TRUTH)
    if k is not None:
        new[k] = step_pose(TRUTH[k], rot, trans, rng)
    post = sim.puma_samples(rng, after, "high", truth=tuple(new))
    if before == 0:
        return (post.A, post.B, post.C), new
    pre = sim.puma_samples(rng, before, "high")
    return tuple(np.concatenate([a, b]) for a, b in ((pre.A, post.A), (pre.B, post.B), (pre.C, post.C))), new


@pytest.mark.parametrize("k", [0, 1, 2])
def test_a_step_in_one_transform_is_found_and_named(k):
    rng, poses, P = _calibrated(10 + k)
    (A, B, C), _ = _stream(rng, 80, 60, k, math.radians(0.5), 0.0)
    w = DriftWatch(poses, P, NM)
    w.update(A, B, C)
    assert w.alarms, "no alarm for a 0.5 deg step"
    first = w.alarms[0]
    assert first.sample >= 80, f"false alarm at sample {first.sample} before the step"
    assert first.sample - 80 + 1 <= 15  # the goal's median is 6 at this noise
    assert first.transform == "XYZ"[k]
    assert 80 - 5 <= first.change <= 80 + 5
    assert math.degrees(first.rotation) == pytest.approx(0.5, abs=0.25)
    assert w.status.state == MOVED and w.status.transform == "XYZ"[k]


@pytest.mark.parametrize("seed, m_cal", [(1, 100), (2, 100), (4, 15)])
def test_no_alarm_without_a_change(seed, m_cal):
    rng, poses, P = _calibrated(seed, m_cal)
    d = sim.puma_samples(rng, 1000, "high")
    w = DriftWatch(poses, P, NM)
    w.update(d.A, d.B, d.C)
    assert w.alarms == []
    assert w.status.state != MOVED


def test_poor_calibration_needs_its_own_error_allowed_for():
    # A calibration from 15 samples is off by several of its sigmas' worth of noise per
    # sample; with its covariance shrunk to nothing the watch alarms at once.
    rng, poses, P = _calibrated(3, 15)
    d = sim.puma_samples(rng, 300, "high")
    w = DriftWatch(poses, P * 1e-6, NM)
    w.update(d.A, d.B, d.C)
    assert w.alarms and w.alarms[0].sample < 100
    v = verify(d.A, d.B, d.C, poses, P, NM)
    assert v.consistent and v.p_value > 0.01
    assert not verify(d.A, d.B, d.C, poses, P * 1e-6, NM).consistent


def test_one_at_a_time_gives_the_same_alarms_as_a_batch():
    rng, poses, P = _calibrated(20)
    (A, B, C), _ = _stream(rng, 70, 50, 2, math.radians(1.0), 0.003)
    batch = DriftWatch(poses, P, NM)
    batch.update(A, B, C)
    single = DriftWatch(poses, P, NM)
    for i in range(A.shape[0]):
        single.update(A[i : i + 1], B[i : i + 1], C[i : i + 1])
    assert len(batch.alarms) >= 1
    assert [(a.sample, a.change, a.transform) for a in batch.alarms] == [
        (a.sample, a.change, a.transform) for a in single.alarms]
    np.testing.assert_allclose(batch.alarms[0].step, single.alarms[0].step, rtol=0, atol=1e-12)
    sb, ss = batch.status, single.status
    assert (sb.state, sb.transform, sb.samples_since_change, sb.samples) == (
        ss.state, ss.transform, ss.samples_since_change, ss.samples)
    assert sb.rotation == pytest.approx(ss.rotation, rel=1e-9)


def test_verify_names_the_moved_transform_and_its_change():
    rng, poses, P = _calibrated(30)
    (A, B, C), new = _stream(rng, 0, 60, 1, math.radians(0.3), 0.002)
    v = verify(A, B, C, poses, P, NM)
    assert not v.consistent and v.moved == "Y" and v.p_value < 1e-6
    true_rot, true_trans = pose_error(new[1], poses[1])
    assert v.rotation == pytest.approx(float(true_rot), abs=4 * v.rotation_sigma)
    assert v.translation == pytest.approx(float(true_trans), abs=4 * v.translation_sigma)
    assert v.samples == 60


def test_verify_unchanged_is_consistent_and_two_moved_are_several():
    rng, poses, P = _calibrated(31)
    d = sim.puma_samples(rng, 200, "high")
    v = verify(d.A, d.B, d.C, poses, P, NM)
    assert v.consistent and v.moved is None and v.p_value > 0.001
    step = math.radians(1.0), 0.003
    new = (step_pose(TRUTH[0], *step, rng), TRUTH[1], step_pose(TRUTH[2], *step, rng))
    d2 = sim.puma_samples(rng, 100, "high", truth=new)
    v2 = verify(d2.A, d2.B, d2.C, poses, P, NM)
    assert not v2.consistent and v2.moved == "several"


def test_repair_lands_within_its_uncertainty_and_refuses_too_few():
    rng, poses, P = _calibrated(40)
    Zn = step_pose(TRUTH[2], math.radians(1.0), 0.003, rng)
    d = sim.puma_samples(rng, 20, "high", truth=(TRUTH[0], TRUTH[1], Zn))
    rep = repair(d.A, d.B, d.C, poses, P, NM, "Z")
    assert rep.converged and rep.samples == 20
    er, et = pose_error(rep.poses[2], Zn)
    cov = rep.covariance[12:18, 12:18]
    assert float(er) < 3.5 * math.sqrt(np.trace(cov[:3, :3]))
    assert float(et) < 3.5 * math.sqrt(np.trace(cov[3:, 3:]))
    np.testing.assert_array_equal(rep.poses[0], poses[0])  # X and Y held
    np.testing.assert_allclose(rep.covariance[:12, :12], P[:12, :12], rtol=1e-12, atol=0)
    with pytest.raises(NotEnoughSamplesError, match="1 more needed"):
        repair(d.A[:2], d.B[:2], d.C[:2], poses, P, NM, "Z")


def test_status_ok_before_anything():
    _, poses, P = _calibrated(50)
    w = DriftWatch(poses, P, NM)
    assert w.status.state == OK and w.status.samples == 0


def test_per_sample_information_sums_to_the_normal_equations():
    from axbycz_calib.core.residuals import normal_equations
    from axbycz_calib.core.verify import per_sample_information

    rng, poses, _ = _calibrated(11)
    d = sim.puma_samples(rng, 30, "high")
    Hi, gi, d2 = per_sample_information(d.A, d.B, d.C, poses, NM)
    ne = normal_equations(d.A, d.B, d.C, *poses, NM)
    np.testing.assert_allclose(Hi.sum(axis=0), ne.H, rtol=1e-10, atol=1e-6 * np.abs(ne.H).max())
    np.testing.assert_allclose(gi.sum(axis=0), ne.g, rtol=1e-10, atol=1e-9 * np.abs(ne.g).max())
    np.testing.assert_allclose(d2, ne.d2, rtol=1e-10)
    assert np.allclose(Hi, np.swapaxes(Hi, 1, 2))


def test_residual_noise_recovers_the_rotation_and_translation_scales():
    """A calibration without a noise model reports the default model scaled by one factor;
    `residual_noise` scales rotation and translation apart, near the simulation's."""
    from axbycz_calib.apps.bench_drift import residual_noise

    rng = np.random.default_rng(12)
    d = sim.puma_samples(rng, 300, "high")
    res = calibrate(d.A, d.B, d.C)
    nm = residual_noise(d.A, d.B, d.C, res)

    def rot(n):
        return math.sqrt(n.rot_a**2 + n.rot_b**2 + n.rot_c**2)

    def tra(n):
        return math.sqrt(n.trans_a**2 + n.trans_b**2 + n.trans_c**2)

    assert abs(rot(nm) / rot(NM) - 1) < 0.1
    assert abs(tra(nm) / tra(NM) - 1) < 0.15  # the one-factor model: 1.26


def _still_c_stream(rng, runs: int, per: int):
    """Robot C held still for runs of `per` samples, its pose error drawn once per run (a
    robot's error is a function of its configuration), A and the tracker noisy per sample."""
    lv = sim.resolve_level("high")
    d = sim.puma_samples(rng, runs * per, "high", gaussian=True)
    Ct = np.repeat(d.C_true[::per], per, axis=0)
    Bt = invert(TRUTH[0]) @ invert(d.A_true) @ TRUTH[1] @ Ct @ TRUTH[2]
    A = sim.add_noise(rng, d.A_true, lv.rot_a, lv.trans_a, True)
    B = sim.add_noise(rng, Bt, lv.rot_b, lv.trans_b, True)
    C = np.repeat(sim.add_noise(rng, d.C_true[::per], lv.rot_c, lv.trans_c, True), per, axis=0)
    return A, B, C


def test_a_still_robot_repeating_its_error_is_not_a_move():
    # Without the shared error of a still robot modelled, each run's offset looks like a step
    # of Z: 23 alarms in 10 such streams (seeds 0-9); with it, 1.
    alarms = {True: 0, False: 0}
    for seed in range(4):
        rng = np.random.default_rng([seed, 7])
        cal = sim.puma_samples(rng, 100, "high", gaussian=True)
        res = calibrate(cal.A, cal.B, cal.C, noise=NM)
        A, B, C = _still_c_stream(rng, 5, 60)
        for still in (True, False):
            w = DriftWatch((res.X, res.Y, res.Z), res.covariance, NM, DriftConfig(still_robots=still))
            w.update(A, B, C)
            alarms[still] += len(w.alarms)
            single = DriftWatch((res.X, res.Y, res.Z), res.covariance, NM, DriftConfig(still_robots=still))
            for i in range(300):  # one at a time (the node's path): the same alarms
                single.update(A[i : i + 1], B[i : i + 1], C[i : i + 1])
            assert [(a.sample, a.transform) for a in single.alarms] == [(a.sample, a.transform) for a in w.alarms]
    assert alarms[True] == 0 and alarms[False] >= 4, alarms


def test_fit_tails_keeps_gaussian_residuals_gaussian_and_finds_heavy_tails():
    rng = np.random.default_rng(5)
    assert fit_tails((rng.standard_normal((300, 6)) ** 2).sum(axis=1), 6, 18) == (math.inf, 1.0)
    y = rng.standard_normal((300, 6)) * 0.7 / np.sqrt(rng.chisquare(4.0, 300) / 4.0)[:, None]
    nu, kappa = fit_tails((y**2).sum(axis=1), 6)
    assert 2.5 <= nu <= 7.0 and kappa == pytest.approx(0.49, rel=0.25), (nu, kappa)


def test_student_tails_bound_a_burst_of_large_residuals():
    # Noise twice the model's for 15 samples: an alarm under the Gaussian watch, none under
    # Student's t with 5 degrees of freedom (its weights shrink such samples' evidence).
    rng, poses, P = _calibrated(31)
    loud = sim.noise_model("high")
    d = sim.puma_samples(rng, 120, "high", gaussian=True)
    burst = sim.puma_samples(rng, 15, sim.resolve_level("high").scaled(2.0), gaussian=True)
    A, B, C = (np.concatenate([a[:60], b, a[60:]]) for a, b in ((d.A, burst.A), (d.B, burst.B), (d.C, burst.C)))
    gauss = DriftWatch(poses, P, loud)
    gauss.update(A, B, C)
    heavy = DriftWatch(poses, P, loud, DriftConfig(tail_dof=5.0))
    heavy.update(A, B, C)
    assert gauss.alarms and heavy.alarms == [], ([a.sample for a in gauss.alarms], [a.sample for a in heavy.alarms])


def test_noise_jacobians_carry_the_robots_part_of_the_residual_covariance():
    # S_i = K_i Sigma_AC K_i^T + the tracker's own (rot_b^2 I, trans_b^2 I): what a still run shares.
    d = sim.puma_samples(np.random.default_rng(0), 5, "high")
    K = noise_jacobians(d.A, d.B, d.C, (d.X, d.Y, d.Z))
    sig = np.diag([NM.rot_a] * 3 + [NM.trans_a] * 3 + [NM.rot_c] * 3 + [NM.trans_c] * 3) ** 2
    S = residual_covariances(d.A, d.B, d.C, d.X, d.Y, d.Z, NM)
    rest = S - K @ sig @ np.swapaxes(K, 1, 2)
    assert np.abs(rest - np.diag([NM.rot_b**2] * 3 + [NM.trans_b**2] * 3)).max() < 1e-12 * np.abs(S).max()
