"""conventions: each of the 7 inverted combinations is named in plain words; data as
given passes; noisy data still tells; the check uses a well-spread subset."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from axbycz_calib.core.lie import exp_so3, invert, make_pose
from axbycz_calib.core.residuals import b_from
from axbycz_calib.data.conventions import check, spread_subset


def data(m=60, seed=0, rot_noise=0.0, trans_noise=0.0, hold_a=0):
    rng = np.random.default_rng(seed)

    def rp(n, ts):
        return make_pose(Rotation.random(n, random_state=rng).as_matrix(), rng.uniform(-ts, ts, (n, 3)))

    X, Y, Z = rp(1, 0.1)[0], rp(1, 1.0)[0], rp(1, 0.1)[0]
    A, C = rp(m, 0.5), rp(m, 0.5)
    A[:hold_a] = A[0]  # the sensor robot held still for the first hold_a samples
    B = b_from(A, C, X, Y, Z)

    def noisy(T):
        R = T[:, :3, :3] @ exp_so3(rng.normal(0.0, rot_noise, (m, 3)))
        return make_pose(R, T[:, :3, 3] + rng.normal(0.0, trans_noise, (m, 3)))

    if rot_noise or trans_noise:
        A, B, C = noisy(A), noisy(B), noisy(C)
    return A, B, C


WORDS = {"A": "the sensor robot pose A", "B": "the tracker pose B", "C": "the marker robot pose C"}


@pytest.mark.parametrize("noise", [(0.0, 0.0), (np.radians(0.25), 0.001)], ids=["exact", "high-noise"])
def test_every_inversion_is_named(noise):
    A, B, C = data(rot_noise=noise[0], trans_noise=noise[1])
    t = time.perf_counter()
    assert check(A, B, C) is None
    dt = time.perf_counter() - t
    for combo in itertools.product((False, True), repeat=3):
        if not any(combo):
            continue
        a, b, c = (invert(T) if f else T for T, f in zip((A, B, C), combo))
        msg = check(a, b, c)
        assert msg is not None, combo
        names = [WORDS[s] for s, f in zip("ABC", combo) if f]
        others = [WORDS[s] for s, f in zip("ABC", combo) if not f]
        assert all(n in msg for n in names) and not any(o in msg for o in others), msg
        assert ("looks inverted" if len(names) == 1 else "look inverted") in msg
        assert "\n" not in msg
    print(f"conventions check on 60 samples: {dt * 1e3:.0f} ms")


def test_tracker_sentence():
    A, B, C = data()
    msg = check(A, invert(B), C)
    assert msg.startswith("the tracker pose B looks inverted: expected tracker -> marker, got marker -> tracker?")


def test_too_few_samples_no_verdict():
    A, B, C = data(m=5)
    assert check(A, invert(B), C) is None


def test_spread_subset_prefers_spread():
    A, B, C = data(m=200, hold_a=150)
    idx = spread_subset(A, C, 50, seed=0)
    assert len(idx) == 50 and len(set(idx.tolist())) == 50
    assert (idx >= 150).sum() >= 30  # most picks come from where A moves (the first 50 would hold none)
    # and the check still works on such data
    assert "the tracker pose B" in check(A, invert(B), C)


# --- real data: the NAO trials (GPL-3.0: read from the shared folder, never copied) ---------


def _nao():
    from axbycz_calib.apps.bench_practice import load_nao
    from axbycz_calib.apps.bench_trials import NAO_DIR

    data = load_nao(NAO_DIR)
    if data is None:
        pytest.skip(f"the NAO real data are not at {NAO_DIR} (set AXBYCZ_NAO_DIR)")
    return data


#: The subset seeds whose 50 NAO samples the two-step quick fit leaves 40 deg off as given.
NAO_SEEDS = (0, 4, 14, 30, 42)


def test_nao_real_data_replayed_as_a_samples_file_gives_no_false_warning(tmp_path):
    """The 298 NAO triplets as a samples file through axbycz_offline: the calibration fits at
    0.9 deg / 7 mm as given, and nothing "looks inverted" (it said "A, B, C look inverted"
    with seed 4: two refinement steps from the hybrid start left the data as given at
    40 deg, five reach 0.8 deg)."""
    import sys
    from pathlib import Path

    from axbycz_calib.data.store import Samples, write_samples_file

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_offline import run_cli

    A, B, C = _nao()
    path = tmp_path / "nao.jsonl"
    write_samples_file(path, Samples(A, B, C, np.arange(len(A), dtype=float)))
    rc, out, err = run_cli(path, "--set", "seed=4")
    assert rc == 0, err
    assert "Read 298 samples" in out
    assert "inverted" not in out + err, out + err


def test_nao_subsets_no_false_verdict():
    """Every subset seed that made the two-step fit of the real data as given fail: no
    verdict now. (The check keeps its power on truly inverted data: the confirming fits
    run in `test_every_inversion_is_named` too, on all 7 inversions at high noise. The NAO
    trials themselves cannot name an inversion by 10x: in each, one robot is held still,
    and the head A turns 11 deg at most.)"""
    A, B, C = _nao()
    for seed in NAO_SEEDS:
        assert check(A, B, C, seed=seed) is None, seed
