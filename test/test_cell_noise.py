"""A cell whose marker robots have noises of their own: ``<robot>.noise_*`` (B's and C's
sigmas; A's is the sensor robot's, one for the cell) carried into the one solve, the cell
result file and the offline replay."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import pose_error
from axbycz_calib.data.cell_pairs import cell_noises
from axbycz_calib.data.cell_solve import solve_cell
from axbycz_calib.data.cell_store import CellSamples, write_cell_samples
from axbycz_calib.data.params import Settings
from axbycz_calib.io.cell_result import read_cell_result
from axbycz_calib.sim.cell import cell_samples
from axbycz_calib.sim.paper import PAPER_NOISE, add_noise, noise_model

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_offline import error_line, run_cli  # the CLI as a user runs it, one copy

RATIO = 5.0  # robot 2's tracker noise over robot 1's
NAMES = ["marker_robot", "arm2"]
_NM = noise_model("high")
SHARED = {"noise_rot_a_deg": math.degrees(_NM.rot_a), "noise_trans_a_mm": 1e3 * _NM.trans_a,
          "noise_rot_b_deg": math.degrees(_NM.rot_b), "noise_trans_b_mm": 1e3 * _NM.trans_b,
          "noise_rot_c_deg": math.degrees(_NM.rot_c), "noise_trans_c_mm": 1e3 * _NM.trans_c}
OWN = {**SHARED, "arm2.noise_rot_b_deg": RATIO * SHARED["noise_rot_b_deg"],
       "arm2.noise_trans_b_mm": RATIO * SHARED["noise_trans_b_mm"]}


def _settings(values):
    return Settings.from_params({"marker_robots": "arm2", "samples_file": "", "output_file": "", **values})


def _cell(seed, m=40):
    """A two-robot cell (Table II high noise, Gaussian) whose second tracker pose is RATIO x noisier."""
    d = cell_samples(seed, m, 2, "high", gaussian=True)
    lv = PAPER_NOISE["high"]
    d.B[1] = add_noise(np.random.default_rng(100 + seed), d.B_true[1], RATIO * lv.rot_b, RATIO * lv.trans_b, True)
    return d, CellSamples(NAMES, d.A, d.B, d.C, d.observed, np.arange(float(m)))


def test_a_robots_own_noise_keys_reach_its_noise_model():
    own, shared = cell_noises(_settings(OWN), NAMES), cell_noises(_settings(SHARED), NAMES)
    assert own is not None and shared is not None
    assert own[0] == shared[0] == shared[1] and own[0].trans_b == pytest.approx(_NM.trans_b)
    assert own[1].trans_b == pytest.approx(RATIO * _NM.trans_b) and own[1].rot_b == pytest.approx(RATIO * _NM.rot_b)
    assert (own[1].rot_a, own[1].trans_c) == (own[0].rot_a, own[0].trans_c)  # A's shared, C's the params'
    assert cell_noises(_settings({}), NAMES) is None  # none given: estimated


@pytest.mark.parametrize("values, needle", [
    ({"arm2.noise_trans_b_mm": 1.0}, "marker robot arm2: noise sigmas must be given all six or none"),
    ({**SHARED, "arm3.noise_trans_b_mm": 1.0}, "arm3.noise_trans_b_mm: 'arm3' is not one of the cell's marker "
                                               "robots (marker_robot, arm2)"),
])
def test_a_robots_noise_that_does_not_fit_is_one_line(values, needle):
    with pytest.raises(InputError) as err:
        cell_noises(_settings(values), NAMES)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_the_robots_own_noise_weighs_the_solve_and_its_covariance():
    """Over 8 seeds: with robot 2's own (5x) tracker noise, X is closer to the truth than
    with the noise shared, and robot 2's reported Z sigma follows its real error."""
    own_s, shared_s = _settings(OWN), _settings(SHARED)
    err = {"own": [], "shared": []}
    sig = {"own": [], "shared": []}
    for seed in range(8):
        d, cs = _cell(seed)
        for key, s in (("own", own_s), ("shared", shared_s)):
            r = solve_cell(cs, s)
            err[key].append([*pose_error(r.X, d.X), *pose_error(r.Z[1], d.Z[1])])
            sig[key].append(r.robot(1).sigma["Z"])
    rms = {k: np.sqrt(np.mean(np.square(v), axis=0)) for k, v in err.items()}  # X rot, X trans, Z1 rot, Z1 trans
    z1 = {k: np.mean(v, axis=0) for k, v in sig.items()}
    print(f"X error RMS own {math.degrees(rms['own'][0]):.4f} deg {1e3 * rms['own'][1]:.3f} mm, shared "
          f"{math.degrees(rms['shared'][0]):.4f} deg {1e3 * rms['shared'][1]:.3f} mm; arm2 Z rotation error RMS "
          f"{math.degrees(rms['own'][2]):.3f} deg, reported sigma own {math.degrees(z1['own'][0]):.3f}, "
          f"shared {math.degrees(z1['shared'][0]):.3f} deg")
    assert rms["own"][1] < 0.7 * rms["shared"][1] and rms["own"][0] < rms["shared"][0]
    assert z1["own"][0] > 3.0 * z1["shared"][0]
    assert 0.6 < z1["own"][0] / rms["own"][2] < 1.6  # the sigma stands for the real error
    assert z1["shared"][0] / rms["shared"][2] < 0.4  # a shared noise claims 5x less than it is


def test_the_offline_replay_and_the_cell_result_file_carry_each_robots_noise(tmp_path):
    d, cs = _cell(3)
    path = write_cell_samples(tmp_path / "cell.jsonl", cs)
    pfile = tmp_path / "p.yaml"
    pfile.write_text("axbycz_calibration:\n  ros__parameters:\n"
                     + "".join(f"    {k}: {v!r}\n" for k, v in OWN.items()))
    out = tmp_path / "cell_result.yaml"
    code, _, stderr = run_cli(path, "--params", pfile, "--output", out)
    assert code == 0, stderr
    rec = read_cell_result(out)
    lib = solve_cell(cs, _settings(OWN))
    for k, name in enumerate(NAMES):
        noise = rec.robots[name].noise
        assert noise is not None and not noise["estimated"]
        assert noise["trans_b"] == pytest.approx((RATIO if k else 1.0) * _NM.trans_b)
        assert noise["rot_a"] == pytest.approx(_NM.rot_a)
        assert np.abs(rec.robots[name].transforms["Z"].matrix - lib.Z[k]).max() < 1e-9
    pfile.write_text(pfile.read_text() + "    arm3.noise_rot_b_deg: 1.0\n")
    code, _, stderr = run_cli(path, "--params", pfile)
    assert code != 0 and "'arm3' is not one of the cell's marker robots" in error_line(stderr)


def test_the_replay_of_a_cells_bag_carries_each_robots_noise(tmp_path):
    """`axbycz_offline BAG --marker-robots` with the per-robot noise nested in the params file."""
    import os
    import subprocess

    bag = tmp_path / "cell.mcap"
    p = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--out", str(bag), "--marker-robots", "2",
                        "--configurations", "14", "--seed", "5", "--noise", "medium", "--quiet"],
                       capture_output=True, text=True, env=dict(os.environ), timeout=300)
    assert p.returncode == 0, p.stderr
    pfile = tmp_path / "p.yaml"
    pfile.write_text("axbycz_calibration:\n  ros__parameters:\n"
                     + "".join(f"    {k}: {v!r}\n" for k, v in SHARED.items())
                     + "    marker_robot_1:\n      noise_trans_b_mm: 2.5\n      noise_rot_b_deg: 0.5\n")
    out = tmp_path / "r.yaml"
    code, _, stderr = run_cli(bag, "--marker-robots", "marker_robot_1", "--params", pfile, "-o", out)
    assert code == 0, stderr
    rec = read_cell_result(out)
    assert rec.robots["marker_robot_1"].noise["trans_b"] == pytest.approx(2.5e-3)
    assert rec.robots["marker_robot_1"].noise["rot_b"] == pytest.approx(math.radians(0.5))
    assert rec.robots["marker_robot"].noise["trans_b"] == pytest.approx(_NM.trans_b)
