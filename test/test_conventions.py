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
