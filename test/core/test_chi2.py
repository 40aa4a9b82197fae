"""core.chi2 against scipy: the table of fixed levels, the lazy functions, and that a
plain offline solve never loads scipy.special (about 0.3 s of start-up)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.special import gammaincc, gammainccinv, gammaincinv, gammaln

from axbycz_calib.core import chi2
from axbycz_calib.core.points import chi2_3_quantile
from axbycz_calib.core.residuals import CHI2_6_MEDIAN, chi2_6_quantile
from axbycz_calib.core.verify import chi2_isf as verify_isf
from axbycz_calib.core.verify import chi2_sf as verify_sf

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("key", sorted(chi2._KNOWN, key=repr), ids=repr)
def test_every_known_level_is_scipys_value(key):
    """The table answers what scipy.special computes (to the last bit with the venv's scipy;
    another scipy version may differ by an ulp of its own)."""
    fn, p, dof = key
    want = 2.0 * (gammaincinv if fn == "quantile" else gammainccinv)(dof / 2.0, p)
    got = chi2._KNOWN[key]
    assert abs(got - want) <= 2 * math.ulp(want), (key, got, want)
    assert (chi2.chi2_quantile if fn == "quantile" else chi2.chi2_isf)(p, dof) == got


@pytest.mark.parametrize("dof", [1, 2, 3, 6, 12, 21])
def test_other_levels_are_scipys_bit_for_bit(dof):
    for p in (1e-12, 1e-3, 0.05, 0.3, 0.5 + 1e-9, 0.9, 0.999 - 1e-9, 1 - 1e-12):
        assert chi2.chi2_quantile(p, dof) == 2.0 * gammaincinv(dof / 2.0, p)
        assert chi2.chi2_isf(p, dof) == 2.0 * gammainccinv(dof / 2.0, p)
    for x in (-1.0, 0.0, 1e-9, 0.7, 3.0, 20.0, 200.0, 1500.0):
        assert chi2.chi2_sf(x, dof) == gammaincc(dof / 2.0, max(x, 0.0) / 2.0)


def test_the_array_functions_and_the_public_names():
    a = np.array([[3.0], [1.5]])
    x = np.linspace(0.0, 900.0, 41)
    assert np.array_equal(chi2.gammaincc(a, x), gammaincc(a, x))
    assert np.array_equal(chi2.gammaln(a), gammaln(a))
    assert CHI2_6_MEDIAN == chi2_6_quantile(0.5) == 2.0 * gammaincinv(3.0, 0.5)
    assert chi2_3_quantile(0.999) == 2.0 * gammaincinv(1.5, 0.999)
    assert verify_sf is chi2.chi2_sf and verify_isf is chi2.chi2_isf


_SOLVES = """
import sys
from axbycz_calib.apps.offline import main
for extra in ([], ["--robust", "ransac"]):
    code = main([sys.argv[1], "-q", "-o", sys.argv[2], *extra])
    assert code == 0, (extra, code)
print(sorted(m for m in sys.modules if m.startswith(("scipy.special", "scipy.spatial"))))
"""


def test_a_plain_offline_solve_does_not_load_scipy_special(tmp_path):
    """Replay, solve (default and RANSAC), guidance table and result file: no scipy.special."""
    bag = tmp_path / "sim.mcap"
    subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--out", str(bag), "--configurations", "12",
                    "--seed", "3", "--dwell-time", "1.5", "--move-time", "1.5", "--quiet"], check=True, timeout=300)
    out = subprocess.run([sys.executable, "-c", _SOLVES, str(bag), str(tmp_path / "r.yaml")], capture_output=True,
                         text=True, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
    assert (tmp_path / "r.yaml").exists()
