"""The cell solve: one sensor robot, K marker robots (`calibrate_cell`, `core.cell_model`)."""

from __future__ import annotations

import numpy as np
import pytest

from axbycz_calib import CalibrationError, InputError, calibrate, calibrate_cell
from axbycz_calib.core.cell import between_covariance
from axbycz_calib.core.cell_model import cell_equations, cell_fisher_covariance
from axbycz_calib.core.lie import exp_so3, invert, log_so3, pose_error
from axbycz_calib.core.residuals import b_from, fisher_covariance, residual_covariances, residual_vectors
from axbycz_calib.sim.cell import cell_samples
from axbycz_calib.sim.paper import noise_model
from axbycz_calib.sim.puma import rot_z

NM = noise_model("high")


def _max_error(res, d):
    errs = [pose_error(res.X, d.X)] + [pose_error(res.Y[k], d.Y[k]) for k in range(d.Y.shape[0])]
    errs += [pose_error(res.Z[k], d.Z[k]) for k in range(d.Z.shape[0])]
    return max(max(float(r), float(t)) for r, t in errs)


@pytest.mark.parametrize("K", [1, 2, 3])
@pytest.mark.parametrize("generator", ["puma", "paper"])
def test_noise_free_recovery(K, generator):
    d = cell_samples(np.random.default_rng(K), 40, K, None, generator=generator)
    res = calibrate_cell(d.A, d.B, d.C, noise=NM)
    assert res.converged and not res.failed
    assert _max_error(res, d) < 1e-9


def test_noise_free_recovery_with_markers_out_of_view():
    d = cell_samples(np.random.default_rng(5), 60, 3, None, out_of_view={1: 0.5, 2: 0.3})
    assert np.isnan(d.B[1][~d.observed[1]]).all()
    res = calibrate_cell(d.A, d.B, d.C, d.observed, noise=NM)
    assert _max_error(res, d) < 1e-9
    assert np.isnan(res.rotation_residuals[1][~d.observed[1]]).all()
    assert not res.inliers[1][~d.observed[1]].any()


@pytest.mark.parametrize("noise", [NM, None])
def test_one_robot_is_todays_calibrate(noise):
    d = cell_samples(np.random.default_rng(3), 80, 1, "high", gaussian=True)
    cell = calibrate_cell(d.A, d.B, d.C, noise=noise)
    pair = calibrate(d.A, d.B[0], d.C[0], noise=noise)
    for a, b in ((cell.X, pair.X), (cell.Y[0], pair.Y), (cell.Z[0], pair.Z), (cell.covariance, pair.covariance)):
        assert np.abs(a - b).max() < 1e-9
    assert np.abs(cell.rotation_residuals[0] - pair.rotation_residuals).max() < 1e-12
    robot = cell.robot(0)
    assert np.abs(robot.covariance - pair.covariance).max() < 1e-9


def test_joint_model_of_one_robot_is_the_pairs():
    """K = 1: the cell's normal equations are the pair's (covariance, Fisher bound)."""
    d = cell_samples(np.random.default_rng(4), 50, 1, "high", gaussian=True)
    use = np.ones((1, 50), dtype=bool)
    cov = cell_fisher_covariance(d.A_true, d.B_true, d.C_true, d.X, d.Y, d.Z, [NM], use)
    ref = fisher_covariance(d.A_true, d.B_true[0], d.C_true[0], d.X, d.Y[0], d.Z[0], NM)
    assert np.abs(cov - ref).max() < 1e-9 * np.abs(ref).max()


def test_cross_covariance_of_two_robots_matches_monte_carlo():
    """The residuals of two robots at one sample share A's noise: their cross covariance
    (the off-diagonal block of the cell's S) against 40 000 noisy draws of A."""
    d = cell_samples(np.random.default_rng(6), 3, 2, None, generator="paper")
    i, n = 1, 40_000
    rng = np.random.default_rng(0)
    A = np.repeat(d.A[i : i + 1], n, axis=0)
    A[:, :3, :3] = A[:, :3, :3] @ exp_so3(rng.standard_normal((n, 3)) * NM.rot_a)
    A[:, :3, 3] += rng.standard_normal((n, 3)) * NM.trans_a
    r = [residual_vectors(A, np.repeat(d.B[k, i : i + 1], n, 0), np.repeat(d.C[k, i : i + 1], n, 0),
                          d.X, d.Y[k], d.Z[k]) for k in range(2)]
    empirical = r[0].T @ r[1] / n
    # model: the cell's S at this sample, through its Cholesky factor
    eq = cell_equations(d.A[i : i + 1], d.B[:, i : i + 1], d.C[:, i : i + 1], d.X, d.Y, d.Z, [NM, NM],
                        np.ones((2, 1), dtype=bool))
    S = eq.L[0] @ eq.L[0].T
    scale = np.abs(S[:6, 6:]).max()
    assert np.abs(S[:6, 6:] - empirical).max() < 0.03 * scale
    for k in range(2):
        own = residual_covariances(d.A[i : i + 1], d.B[k, i : i + 1], d.C[k, i : i + 1], d.X, d.Y[k], d.Z[k], NM)[0]
        assert np.abs(S[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] - own).max() < 1e-12 * np.abs(own).max()


def test_between_and_its_covariance():
    d = cell_samples(np.random.default_rng(8), 100, 2, "high", gaussian=True)
    res = calibrate_cell(d.A, d.B, d.C, noise=NM)
    T, cov = res.between(0, 1)
    truth = invert(d.Y[0]) @ d.Y[1]
    rot, tr = pose_error(T, truth)
    assert rot < np.radians(0.1) and tr < 2e-3
    assert np.abs(T - invert(res.Y[0]) @ res.Y[1]).max() < 1e-15
    # first-order propagation against perturbed Y_j, Y_k drawn from a 12x12 covariance
    rng = np.random.default_rng(1)
    Yj, Yk = res.Y[0], res.Y[1]
    G = rng.standard_normal((12, 12)) * 1e-4
    cov12 = G @ G.T
    draws = rng.multivariate_normal(np.zeros(12), cov12, size=2000)
    out = []
    for dv in draws:  # 2000 draws, one pose pair each: a test, not a hot path
        Pj, Pk = Yj.copy(), Yk.copy()
        Pj[:3, :3] = exp_so3(dv[0:3]) @ Yj[:3, :3]
        Pj[:3, 3] += dv[3:6]
        Pk[:3, :3] = exp_so3(dv[6:9]) @ Yk[:3, :3]
        Pk[:3, 3] += dv[9:12]
        Tn = invert(Pj) @ Pk
        T0 = invert(Yj) @ Yk
        out.append(np.concatenate([log_so3(Tn[:3, :3] @ T0[:3, :3].T), Tn[:3, 3] - T0[:3, 3]]))
    emp = np.cov(np.array(out).T)
    model = between_covariance(Yj, Yk, cov12)
    assert np.abs(emp - model).max() < 0.1 * np.abs(model).max()
    assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_joint_beats_pairwise_on_x_and_between_over_trials():
    """The goal of the cell solve in miniature: over 20 trials of the PUMA cell the joint
    X and arm-to-arm transform have smaller RMS errors than the pairwise chain's."""
    sq = {"joint": np.zeros(4), "pairwise": np.zeros(4)}
    for t in range(20):
        d = cell_samples(np.random.default_rng(100 + t), 60, 2, "high", gaussian=True)
        truth = invert(d.Y[0]) @ d.Y[1]
        for method in sq:
            res = calibrate_cell(d.A, d.B, d.C, noise=NM, method=method)
            xs = [res.X] if method == "joint" else [p.X for p in res.pairs]
            ex = np.array([pose_error(X, d.X) for X in xs])
            eb = np.array(pose_error(res.between(0, 1)[0], truth))
            sq[method] += np.concatenate([(ex**2).mean(axis=0), eb**2])
    ratio = np.sqrt(sq["joint"] / sq["pairwise"])
    assert ratio.max() < 0.95, ratio


def test_robot_never_in_view_is_named_and_the_others_solved():
    d = cell_samples(np.random.default_rng(9), 40, 3, "high", gaussian=True)
    seen = d.observed.copy()
    seen[1] = False
    B = d.B.copy()
    B[1] = np.nan
    res = calibrate_cell(d.A, B, d.C, seen, noise=NM, names=["left", "right", "third"])
    assert list(res.failed) == ["right"]
    line = res.failure_line()
    assert line == "right not solved: never in view (0 of 40 samples)" and "\n" not in line
    assert res.solved == [0, 2] and np.isnan(res.Y[1]).all()
    assert np.isnan(res.covariance[18:30]).all() and np.isfinite(res.covariance[np.ix_([0, 6, 30], [0, 6, 30])]).all()
    assert pose_error(res.Y[2], d.Y[2])[1] < 5e-3
    with pytest.raises(CalibrationError, match="right"):
        res.between(0, 1)
    # too few samples: the pair's own message, naming the robot
    seen[1, :2] = True
    B[1, :2] = d.B[1, :2]
    res = calibrate_cell(d.A, B, d.C, seen, noise=NM, names=["left", "right", "third"])
    assert res.failed["right"].startswith("right not solved: 2 samples: at least 3 are needed")


def test_one_robot_that_cannot_be_solved_raises_todays_error():
    d = cell_samples(np.random.default_rng(10), 4, 1, "high")
    with pytest.raises(CalibrationError) as cell_err:
        calibrate_cell(d.A, d.B, d.C)
    with pytest.raises(CalibrationError) as pair_err:
        calibrate(d.A, d.B[0], d.C[0])
    assert str(cell_err.value) == str(pair_err.value)


def test_degenerate_robot_named_in_user_words():
    """A marker robot that only turns about one axis (Lemmas 1-4) is named."""
    d = cell_samples(np.random.default_rng(11), 30, 2, None, generator="paper")
    C = d.C.copy()
    C[1, :, :3, :3] = C[1, :1, :3, :3] @ rot_z(np.linspace(0, 2, 30))
    B = d.B.copy()
    B[1] = b_from(d.A, C[1], d.X, d.Y[1], d.Z[1])
    res = calibrate_cell(d.A, B, C, names=["left", "right"])
    assert list(res.failed) == ["right"]
    assert "right not solved: degenerate data" in res.failed["right"] and "about one axis" in res.failed["right"]


def test_ransac_per_robot():
    d = cell_samples(np.random.default_rng(12), 80, 2, "medium", gaussian=True)
    B = d.B.copy()
    bad = np.array([3, 17, 40, 41, 60])
    B[1, bad, :3, 3] += 0.05
    res = calibrate_cell(d.A, B, d.C, noise=noise_model("medium"), robust="ransac", seed=1)
    assert res.inliers[0].all()
    assert set(np.nonzero(~res.inliers[1])[0]) == set(bad)
    assert pose_error(res.Y[1], d.Y[1])[1] < 3e-3


def test_input_errors_are_one_line():
    d = cell_samples(np.random.default_rng(13), 20, 2, None, generator="paper")
    with pytest.raises(InputError, match=r"B has shape \(20, 4, 4\), expected \(K, 20, 4, 4\)"):
        calibrate_cell(d.A, d.B[0], d.C)
    B = d.B.copy()
    B[1, 7] = np.nan
    with pytest.raises(InputError, match=r"marker robot 1: B\[7\] contains NaN or inf"):
        calibrate_cell(d.A, B, d.C)
    seen = np.ones((2, 20), dtype=bool)
    seen[1, 7] = False
    calibrate_cell(d.A, B, d.C, seen)  # the same NaN, out of view: ignored
    with pytest.raises(InputError, match="observed must be a bool array of shape"):
        calibrate_cell(d.A, d.B, d.C, np.ones((2, 19), dtype=bool))
    with pytest.raises(InputError, match="method='chain'"):
        calibrate_cell(d.A, d.B, d.C, method="chain")


def test_benchmark_cell_section_quick():
    """`axbycz_benchmark --sections cell` in miniature: every figure the issue's goals name
    is there and finite, K = 1 equals `calibrate`."""
    from axbycz_calib.apps.bench_cell import UNKNOWNS, section_cell
    from axbycz_calib.apps.bench_trials import Config

    res, md = section_cell(Config.quick_config(4))
    for key in ("puma", "paper", "half"):
        r = res[key]
        assert r["failures"] == {"joint": 0, "pairwise": 0}
        assert set(r["ratio_to_bound"]) == set(UNKNOWNS)
        assert all(0.2 < v < 5 for u in UNKNOWNS for v in r["ratio_to_bound"][u])
        assert all(0 < v < 2 for v in r["joint_over_pairwise"]["T_01"] + r["joint_over_pairwise"]["X"])
    assert res["k1"]["max_difference"] < 1e-9
    assert res["timing"]["cell_cpu_ms"] > 0 and res["timing"]["cpu_ratio"] > 1
    assert "joint / pairwise RMS: T_01 rotation" in md and "ratio" in md
