"""Tests of axbycz_calib.apps.benchmark: a tiny --quick run writes finite tables, JSON and plots.

Timing numbers are only checked to be finite and positive, never against a limit.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.apps import bench_practice, bench_trials
from axbycz_calib.apps import benchmark as bm
from axbycz_calib.core.lie import exp_so3, make_pose
from axbycz_calib.sim import paper as sim


def _finite_numbers(obj) -> list[float]:
    if isinstance(obj, dict):
        return [x for v in obj.values() for x in _finite_numbers(v)]
    if isinstance(obj, list):
        return [x for v in obj for x in _finite_numbers(v)]
    if isinstance(obj, (int, float)) and not isinstance(obj, bool):
        return [float(obj)]
    return []


def test_xyz_errors_units():
    X, Y, Z = sim.TRUTH_TABLE_I
    assert np.all(bench_trials.xyz_errors(X, Y, Z, (X, Y, Z)) == 0.0)
    Xe = make_pose(exp_so3(np.array([0.0, np.radians(0.5), 0.0])) @ X[:3, :3], X[:3, 3] + [0.001, 0, 0])
    e = bench_trials.xyz_errors(Xe, Y, Z, (X, Y, Z))
    assert e[0] == pytest.approx(0.5, abs=1e-9)  # deg
    assert e[3] == pytest.approx(1.0, abs=1e-9)  # mm
    assert np.all(e[[1, 2, 4, 5]] == 0.0)


def test_gross_outliers_corrupt_the_requested_fraction():
    d = sim.paper_samples(0, 40, None)
    B0 = d.B.copy()
    mask = bench_practice.gross_outliers(np.random.default_rng(1), d, 0.25)
    assert mask.sum() == 10
    changed = np.abs(d.B - B0).reshape(40, -1).max(axis=1) > 0.04  # >= 5 cm or 5 deg
    assert np.array_equal(changed, mask)


def test_quick_run_writes_finite_results(tmp_path):
    out = tmp_path / "bench"
    rc = bm.main(
        ["--out", str(out), "--quick", "--trials", "3", "--curve-ms", "10,20", "--timing-ms", "10,100", "--seed", "3"]
    )
    assert rc == 0
    md = (out / "benchmark.md").read_text()
    for heading in ("Table V", "Figs. 3-5", "Fig. 9", "Cramér-Rao", "Time per solve", "RANSAC",
                    "Guidance while collecting"):
        assert heading in md
    res = json.loads((out / "benchmark.json").read_text())
    # Table V: the simultaneous methods ran on every trial with finite, small errors.
    # ... and so did the sequential baselines the paper compares against (Section II-B).
    for name in ("paper", "joint", "two-step", "three-step"):
        s = res["table5"]["methods"][name]
        assert s["n"] == 3 and s["failures"] == 0
        vals = [s["mean"][k] for k in bench_trials.KEYS]
        assert all(math.isfinite(v) and 0 < v < 5.0 for v in vals), (name, vals)
    # Curves, convergence, CRB, timing, RANSAC: finite numbers where expected.
    assert res["curves"]["high"]["m"] == [10, 20]
    assert all(math.isfinite(v) for v in res["curves"]["high"]["mean"]["joint"]["t_Y"])
    assert res["convergence"]["paper/closed-form"]["rate"][-1] == 1.0
    crb = res["crb"]["crb"]
    assert all(0 < crb["rms"][k] < 5 for k in bench_trials.KEYS)
    assert all(t > 0 for t in res["timing"]["default"] + res["timing"]["paper"])
    assert res["ransac"]["runs"] == 3 and res["ransac"]["median_ms"] > 0
    assert res["ransac"]["outliers_accepted"] < 0.05
    # issue 12: three runs each; the named candidate poses and the exact motions beat random ones
    g = res["guidance"]
    assert [t["m"] for t in g["timing"]] == [100, 500] and all(t["median_ms"] > 0 for t in g["timing_pool"])
    assert g["hints_pool"]["runs"] == 3 and g["hints_pool"]["ratio"] < 0.8 and g["hints_ideal"]["ratio"] < 0.8
    nums = _finite_numbers(res)
    assert len(nums) > 100 and all(math.isfinite(x) for x in nums)
    for png in ("fig3_low.png", "fig4_medium.png", "fig5_high.png", "fig9_convergence.png", "timing.png"):
        p = out / png
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The data sit beside the checkout (../shared/data/nao) here and in CI: the section must find them.
    shared_nao = Path(__file__).resolve().parents[2] / "shared" / "data" / "nao"
    if shared_nao.is_dir():
        assert bench_trials.NAO_DIR.resolve() == shared_nao.resolve()
        assert bench_practice.load_nao(bench_trials.NAO_DIR) is not None
    if bench_practice.load_nao(bench_trials.NAO_DIR) is not None:
        r = res["nao"]["joint"]
        assert 0.1 < r["median_rotation_deg"] < 3.0 and 1.0 < r["median_translation_mm"] < 20.0
        assert len(r["per_trial_set"]) == 6
        # the baselines on the same folds (what tools/eval_nao.py printed): worse than joint
        for name in ("two-step (Park + Shah)", "three-step (Park)"):
            assert res["nao"][name]["median_translation_mm"] > 1.2 * r["median_translation_mm"], name
    # the time offset, every session at 0, 45 and -80 ms: the histogram holds every estimate
    for kind in ("continuous", "dwell"):
        o = res["offset"][kind]
        assert o["sessions"] == 3 and sum(o["histogram_error_over_sigma"]["counts"]) == o["estimated"] > 0
        assert set(o["equivariance_ms"]) == {"45", "-80"}
    assert "Calibrating while moving" in md


def test_offset_summary_measures_the_equivariance_and_the_coverage():
    from axbycz_calib.apps import bench_offset as bo

    rows = []
    for seed, (e0, sig) in enumerate(((0.0004, 0.0002), (-0.001, 0.0002))):
        for off, extra in zip(bo.OFFSETS, (0.0, 0.0003, -0.00002)):
            rows.append({"seed": seed, "true_delta": off, "samples": 100, "delta": off + e0 + extra, "sigma": sig,
                         "solve_s": 0.1, **dict.fromkeys("XYZ", (0.01, 0.2))})
    fig, md = bo.summarize(rows, "continuous", 60.0)
    assert abs(fig["equivariance_ms"]["45"]["max"] - 0.3) < 1e-9 and fig["equivariance_ms"]["45"]["within_0.1ms"] == 0
    assert abs(fig["equivariance_ms"]["-80"]["max"] - 0.02) < 1e-9
    # errors / sigma: 2, 3.5, 1.9 (seed 0) and -5, -3.5, -5.1 (seed 1): two of six within 3 sigma
    assert abs(fig["within_3_sigma"] - 2 / 6) < 1e-9
    assert fig["histogram_error_over_sigma"]["counts"] == [3, 0, 0, 0, 0, 1, 1, 1]
    assert "Histogram of error / reported sigma" in md


def test_missing_nao_folder_is_skipped_with_a_note(tmp_path):
    cfg = bench_trials.Config.quick_config(2)
    cfg.sections = ("nao",)
    cfg.nao_dir = str(tmp_path / "nowhere")
    res = bm.run(cfg, tmp_path / "out")
    assert "missing" in res["nao"]["skipped"]
    assert "skipped" in (tmp_path / "out" / "benchmark.md").read_text()


def test_cli_rejects_unknown_section(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "axbycz_calib.apps.benchmark", "--out", str(tmp_path), "--sections", "tabel5"],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2
    assert "unknown section" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("m", [10, 100])
def test_paper_reference_recovers_noise_free_data(m):
    """The yardstick of the `reference` section is the paper's method done right: it
    recovers X, Y, Z of noise-free data to 1e-9 (closed form on 10 samples, then eq. 25-45)."""
    from axbycz_calib.apps.bench_reference import paper_reference

    d = sim.paper_samples(np.random.default_rng([5, m]), m, None)
    X, Y, Z, iterations = paper_reference(d.A, d.B, d.C)
    for est, true in ((X, d.X), (Y, d.Y), (Z, d.Z)):
        assert np.abs(est - true).max() < 1e-9
    assert iterations <= 3
    # and on noisy data it lands where calibrate(method="paper") does (same method)
    from axbycz_calib.core.solver import calibrate

    n = sim.paper_samples(np.random.default_rng([6, m]), m, "high")
    X, Y, Z, _ = paper_reference(n.A, n.B, n.C)
    r = calibrate(n.A, n.B, n.C, method="paper")
    assert np.abs(X - r.X).max() < 1e-6 and np.abs(Z - r.Z).max() < 1e-6
