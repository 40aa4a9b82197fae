"""Guidance while collecting (issue 12): Lemma hints, hint-following to full rank, the
newest sample's outlier flag, the predicted sigma against the solver's own covariance."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from axbycz_calib.core import guidance as core_guidance
from axbycz_calib.core.errors import CalibrationError, DegenerateDataError
from axbycz_calib.core.fit import check_samples, checked_fit
from axbycz_calib.core.lie import exp_so3
from axbycz_calib.core.observability import check_motion
from axbycz_calib.core.residuals import b_from
from axbycz_calib.core.solver import calibrate
from axbycz_calib.data.diagnostics import diagnose
from axbycz_calib.data.guidance import ENOUGH, Guide
from axbycz_calib.data.params import Settings, noise_model
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.store import Sample, Samples
from axbycz_calib.sim import paper
from axbycz_calib.sim.puma import Q_A_STANDARD, Q_C_STANDARD, puma560_fk

X, Y, Z = paper.TRUTH_TABLE_I
NOISE = {"noise_rot_a_deg": 0.05, "noise_trans_a_mm": 0.3, "noise_rot_b_deg": 0.1, "noise_trans_b_mm": 0.5,
         "noise_rot_c_deg": 0.05, "noise_trans_c_mm": 0.3}


def paper_sample(d, i):
    return Sample(float(i), d.A[i], d.B[i], d.C[i])


def _settings(**kw):
    return Settings.from_params({"samples_file": "", **NOISE, **kw})


def _samples(A, C, B=None):
    A, C = np.array(A), np.array(C)
    return Samples(A, b_from(A, C, X, Y, Z) if B is None else B, C, np.arange(len(A), dtype=float))


def _follow(guide, settings, A, C, n):
    """Follow the hints for n captures (noise-free): the guidance after each."""
    A, C = list(A), list(C)
    out = []
    for _ in range(n):
        g = guide.update(_samples(A, C), settings)
        out.append(g)
        if g.motion is None:
            break
        a, c = A[-1], C[-1]
        for mo in g.motion.parts():
            if mo.robot == "A":
                a = a @ mo.delta()
            else:
                c = c @ mo.delta()
        A.append(a)
        C.append(c)
    return out, np.array(A), np.array(C)


def test_lemma1_hint_names_the_sensor_robot_and_another_axis():
    # The sensor robot turns only about its own x axis (Lemma 1); the marker robot freely.
    rng = np.random.default_rng(3)
    A0 = puma560_fk(Q_A_STANDARD[None])[0]
    C0 = puma560_fk(Q_C_STANDARD[None])[0]
    A, C = [], []
    for k in range(8):
        D = np.eye(4)
        D[:3, :3] = exp_so3(np.array([0.2 * k - 0.5, 0.0, 0.0]))
        A.append(A0 @ D)
        E = np.eye(4)
        E[:3, :3] = exp_so3(rng.normal(0, 0.4, 3))
        C.append(C0 @ E)
    smp = _samples(A, C)
    with pytest.raises(DegenerateDataError):  # the solver refuses these samples
        check_motion(smp.A, smp.B, smp.C)
    g = Guide().update(smp, _settings())
    assert g.degenerate and g.sigma is None
    assert "sensor robot" in g.hint and "marker robot" not in g.hint, g.hint
    axis = re.search(r"about its own ([xyz]) axis", g.hint).group(1)
    assert axis != "x", g.hint
    assert "sensor robot's rotations so far are all about one axis (its own x axis" in g.observability
    # Taking the hint lifts the degeneracy: the solver accepts the samples.
    A.append(A[-1] @ g.motion.delta())
    C.append(C[-1])
    smp = _samples(A, C)
    check_motion(smp.A, smp.B, smp.C)
    assert not Guide().update(smp, _settings()).degenerate


def test_following_hints_reaches_full_rank_in_the_fewest_samples():
    # The first estimate needs the closed form's 5 samples (fit.py), and each robot two
    # relative rotations about different axes (Lemmas 1-4): following the hints, the 5th
    # sample gives full rank and the estimate, and no prefix before does.
    A0 = puma560_fk(Q_A_STANDARD[None])
    C0 = puma560_fk(Q_C_STANDARD[None])
    out, A, C = _follow(Guide(), _settings(), A0, C0, 6)
    for m in range(1, 5):  # the solver refuses every prefix shorter than 5
        smp = _samples(A[:m], C[:m])
        with pytest.raises(CalibrationError):  # too few (m < 3) or degenerate (Lemmas 1-4)
            check_samples(smp.A, smp.B, smp.C)
        assert out[m - 1].degenerate and out[m - 1].sigma is None
    smp = _samples(A[:5], C[:5])
    f, obs = checked_fit(smp.A, smp.B, smp.C, "joint", "auto", noise_model(_settings()))  # full rank
    assert obs.rotation_condition < 1e3 and obs.translation_condition < 1e3
    assert np.abs(f.X - X).max() < 1e-6 and np.abs(f.Z - Z).max() < 1e-6
    g5 = out[4]
    assert not g5.degenerate and np.all(np.isfinite(g5.sigma))
    assert g5.estimate is not None and np.abs(g5.estimate[1] - Y).max() < 1e-6


def test_enough_samples_once_every_sigma_is_below_target():
    A0 = puma560_fk(Q_A_STANDARD[None])
    C0 = puma560_fk(Q_C_STANDARD[None])
    s = _settings(target_sigma_deg=0.1, target_sigma_mm=1.0)
    out, _, _ = _follow(Guide(), s, A0, C0, 60)
    last = out[-1]
    assert last.enough and last.hint == ENOUGH and last.motion is None
    assert np.all(last.sigma[:, 0] <= math.radians(0.1)) and np.all(last.sigma[:, 1] <= 1e-3)
    before = out[-2]
    assert not before.enough and (np.any(before.sigma[:, 0] > math.radians(0.1)) or np.any(before.sigma[:, 1] > 1e-3))
    # each hint names its quantity and says how far the predicted sigma drops
    m = re.search(r"predicted sigma of ([XYZ])'s (rotation|translation) drops from ([\d.]+) (deg|mm) to ([\d.]+)",
                  before.hint)
    assert m and float(m.group(5)) < float(m.group(3)), before.hint


def test_predicted_sigma_matches_the_solvers_covariance_and_flags_an_outlier():
    rng = np.random.default_rng(7)
    d = paper.paper_samples(rng, 40, "medium", gaussian=True)
    s = Settings.from_params({"samples_file": ""})  # noise unknown: a posteriori
    smp = Samples(d.A, d.B, d.C, np.arange(40.0))
    g = Guide().update(smp, s)
    assert g.noise_source == "a posteriori" and not g.newest_outlier
    res = calibrate(d.A, d.B, d.C)
    for j, k in enumerate("XYZ"):
        rot, trans = res.sigma[k]
        assert g.sigma[j, 0] == pytest.approx(rot, rel=0.05)
        assert g.sigma[j, 1] == pytest.approx(trans, rel=0.05)
    # a newest sample 5 mm off is an outlier at 99.9 %
    B = d.B.copy()
    B[-1, :3, 3] += [0.005, 0.0, 0.0]
    g2 = Guide().update(Samples(d.A, B, d.C, np.arange(40.0)), s)
    assert g2.newest_outlier and g2.status(39) == "outlier" and int(np.argmax(g2.d2)) == 39
    assert "OUTLIER" in g2.log_text()


def test_candidates_are_each_robots_own_axes():
    ms = core_guidance.candidate_motions()
    single = [m for m in ms if m.also is None]
    assert {(m.robot, m.kind, m.axis, round(math.degrees(m.amount)) if m.kind == "rotate" else m.amount)
            for m in single} == {(r, "rotate", a, t) for r in "AC" for a in range(3) for t in (30, 90, 180)} | {
            (r, "move", a, d) for r in "AC" for a in range(3) for d in (0.1, -0.1, 0.3, -0.3, 0.5, -0.5)}
    pairs = [m for m in ms if m.also is not None]
    assert len(single) == 54 and len(pairs) == 81 and all(m.robot == "A" and m.also.robot == "C" for m in pairs)
    assert pairs[0].sentence() == ("rotate the sensor robot's flange about its own x axis by about 30 deg, and "
                                   "rotate the marker robot's flange about its own x axis by about 30 deg")
    T = puma560_fk(Q_A_STANDARD[None])[0]
    A, C = core_guidance.moved(T, T, ms)
    rot_x = next(i for i, m in enumerate(ms) if (m.robot, m.kind, m.axis) == ("C", "rotate", 0))
    R = T[:3, :3].T @ C[rot_x, :3, :3]  # in the flange's own frame: about x by 30 deg
    assert np.allclose(R[:, 0], [1, 0, 0]) and math.degrees(math.acos(R[1, 1])) == pytest.approx(30.0)
    assert np.allclose(A[rot_x], T)
    mv = next(i for i, m in enumerate(ms) if (m.robot, m.kind, m.axis, m.amount) == ("A", "move", 2, -0.3))
    assert np.allclose(A[mv, :3, 3] - T[:3, 3], -0.3 * T[:3, 2])
    assert ms[mv].sentence() == "move the sensor robot's flange by about 300 mm along its own -z axis"


def test_diagnostics_carry_predicted_sigma_and_hint():
    d = paper.paper_samples(np.random.default_rng(2), 12, "low", gaussian=True)
    s = _settings(target_sigma_deg=0.01, target_sigma_mm=0.1)
    p = Pipeline(s)
    for i in range(12):
        p.add_sample(paper_sample(d, i))
    g = p.guidance()
    r = diagnose(1.0, p.counters(), p.status(), s, guidance=g)
    v = dict(r.values)
    for j, k in enumerate("XYZ"):
        assert float(v[f"predicted_sigma.{k}_deg"]) == pytest.approx(math.degrees(g.sigma[j, 0]), rel=1e-2)
        assert float(v[f"predicted_sigma.{k}_mm"]) == pytest.approx(g.sigma[j, 1] * 1000, rel=1e-2)
    assert v["hint"] == g.hint and v["hint"].startswith(("rotate ", "move "))
    assert v["enough"] == "False"


def test_predicted_sigmas_of_a_regular_and_a_rank_deficient_information():
    d = paper.paper_samples(np.random.default_rng(8), 20, "medium", gaussian=True)
    H = core_guidance.information(d.A, d.B, d.C, X, Y, Z, noise_model(_settings()))
    cov = np.linalg.inv(H) * 2.0
    want = np.sqrt(np.diag(cov).reshape(3, 2, 3).sum(axis=2))
    assert np.allclose(core_guidance.predicted_sigmas(H, 2.0), want, rtol=1e-9)
    # a direction of Z's translation the samples do not see: that sigma alone is infinite
    P = np.eye(18)
    P[15, 15] = 0.0
    s = core_guidance.predicted_sigmas(P @ H @ P, 2.0)
    assert np.isinf(s[2, 1]) and np.all(np.isfinite(s[:2])) and np.isfinite(s[2, 0])


def test_sigmas_with_a_candidate_are_the_inverse_of_the_summed_information():
    """`sigmas_with` (the rank-6 update of H's inverse) against predicted_sigmas of H + J^T J,
    for a regular H and, through its fallback, for one that misses a direction."""
    d = paper.paper_samples(np.random.default_rng(9), 30, "medium", gaussian=True)
    model = noise_model(_settings())
    H = core_guidance.information(d.A[:20], d.B[:20], d.C[:20], X, Y, Z, model)
    J = core_guidance.whitened_jacobians(d.A[20:], d.B[20:], d.C[20:], X, Y, Z, model)
    want = core_guidance.predicted_sigmas(H[None] + np.einsum("kai,kaj->kij", J, J), 2.0)
    got = core_guidance.sigmas_with(H, J, 2.0)
    assert got.shape == (10, 3, 2) and np.max(np.abs(got / want - 1.0)) < 1e-10
    assert np.all(got < core_guidance.predicted_sigmas(H, 2.0)[None])  # every sample adds information
    P = np.eye(18)
    P[15, 15] = 0.0  # Z's translation along one axis unseen by H, seen by each candidate
    Hd = P @ H @ P
    want = core_guidance.predicted_sigmas(Hd[None] + np.einsum("kai,kaj->kij", J, J), 2.0)
    assert np.array_equal(core_guidance.sigmas_with(Hd, J, 2.0), want) and np.all(np.isfinite(want))


def test_beyond_full_up_to_the_newest_sample_is_added_at_the_kept_estimate():
    """Past FULL_UP_TO samples, every other capture adds the newest sample's information at
    the estimate kept instead of refitting: the same sigma and residuals, to what the
    estimate moves by one sample."""
    from axbycz_calib.data.guidance import FULL_UP_TO

    m = FULL_UP_TO + 3  # 503: 503 % (503 // 250) == 1 -> the incremental branch
    d = paper.paper_samples(np.random.default_rng(21), m, "medium", gaussian=True)
    s = _settings()
    guide = Guide()
    guide.update(Samples(d.A[: m - 1], d.B[: m - 1], d.C[: m - 1], np.arange(m - 1.0)), s)
    kept = guide._kept
    g = guide.update(Samples(d.A, d.B, d.C, np.arange(float(m))), s)
    assert g.estimate[0] is kept.X  # not refitted
    fresh = Guide().update(Samples(d.A, d.B, d.C, np.arange(float(m))), s)
    assert fresh.estimate[0] is not kept.X
    assert np.allclose(g.sigma, fresh.sigma, rtol=2e-3)
    assert np.allclose(g.trans_residuals, fresh.trans_residuals, atol=1e-4)  # 0.1 mm of 2.5 mm
    assert g.d2.shape == (m,) and g.rot_residuals.shape == (m,)


def test_beyond_full_up_to_a_removal_takes_the_sample_away_at_the_kept_estimate(monkeypatch):
    """Past FULL_UP_TO samples, a removal (~/remove_last) takes the newest sample's
    information away at the estimate kept instead of refitting all samples: the guidance
    after a capture and its removal is the one before the capture; a second removal goes on
    from there."""
    from axbycz_calib.data import guidance as guidance_mod

    m = guidance_mod.FULL_UP_TO + 10  # 510, then 511 (incremental: 511 % 2 == 1)
    d = paper.paper_samples(np.random.default_rng(22), m + 1, "medium", gaussian=True)
    s = _settings()

    def smp(n: int) -> Samples:
        return Samples(d.A[:n], d.B[:n], d.C[:n], np.arange(float(n)))

    guide = Guide()
    before = guide.update(smp(m), s)
    guide.update(smp(m + 1), s)
    fits = []
    real = guidance_mod.fit
    monkeypatch.setattr(guidance_mod, "fit", lambda *a, **k: fits.append(1) or real(*a, **k))
    after = guide.update(smp(m), s)
    assert fits == []  # was a refit of all samples
    assert after.estimate[0] is before.estimate[0]
    assert np.allclose(after.sigma, before.sigma, rtol=1e-9, atol=0)
    assert np.array_equal(after.d2, before.d2) and after.hint == before.hint
    again = guide.update(smp(m - 1), s)  # a second removal
    assert fits == [] and again.d2.shape == (m - 1,)
    fresh = Guide().update(smp(m - 1), s)
    assert np.allclose(again.sigma, fresh.sigma, rtol=2e-3)


def test_from_step_from_a_refit_is_one_gauss_newton_step_from_the_kept_estimate(monkeypatch):
    """From STEP_FROM samples on, a refit capture takes one Gauss-Newton step from the kept
    estimate instead of a full fit: the same estimate and sigmas as a fresh guidance."""
    from axbycz_calib.data import guidance as guidance_mod

    n = guidance_mod.STEP_FROM  # 2000: 2000 % (2000 // 250) == 0 -> a refit capture
    assert n % max(1, n // guidance_mod.REFIT_EVERY) == 0
    d = paper.paper_samples(np.random.default_rng(23), n, "high", gaussian=True)
    s = _settings()

    def smp(k: int) -> Samples:
        return Samples(d.A[:k], d.B[:k], d.C[:k], np.arange(float(k)))

    guide = Guide()
    kept = guide.update(smp(n - 1), s)
    fits = []
    real = guidance_mod.fit
    monkeypatch.setattr(guidance_mod, "fit", lambda *a, **k: fits.append(1) or real(*a, **k))
    g = guide.update(smp(n), s)
    assert fits == []  # was a full fit of all samples
    assert g.estimate[0] is not kept.estimate[0]  # moved by the step
    monkeypatch.setattr(guidance_mod, "fit", real)
    fresh = Guide().update(smp(n), s)
    for T, F in zip(g.estimate, fresh.estimate):
        assert np.allclose(T, F, rtol=0, atol=1e-8)
    assert np.allclose(g.sigma, fresh.sigma, rtol=1e-6)
    assert np.allclose(g.rot_residuals, fresh.rot_residuals, rtol=0, atol=1e-9)
    assert g.hint == fresh.hint
