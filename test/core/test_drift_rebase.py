"""After an alarm the drift watch names the moved transform at the change point that best
explains the samples near the alarm's (not the alarm's first guess), and goes on from
what every sample so far says of the poses after the change (the joint posterior of the
calibration's error and the step; inside a still run, the step's own still-robot
regressor from the change on): a step that was found is not found again, and one inside
a still run is sized right."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from axbycz_calib.apps.bench_drift import step_pose
from axbycz_calib.core.drift import DriftWatch
from axbycz_calib.core.lie import exp_so3, invert, make_pose, pose_error
from axbycz_calib.core.models import POINT
from axbycz_calib.core.solver import calibrate
from axbycz_calib.sim import paper as sim
from axbycz_calib.sim.paper import TRUTH_TABLE_I

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_drift_points import HALF, NM, _stream


def _x_turned(seed: int):
    """A point calibration, then 150 + 300 samples with X turned by 1 deg (random axis) from HALF on."""
    rng = np.random.default_rng([seed, 99])
    ax = rng.normal(size=3)
    X, Y, Z = TRUTH_TABLE_I
    Xn = make_pose(exp_so3(math.radians(1.0) * ax / np.linalg.norm(ax)) @ X[:3, :3], X[:3, 3])
    r, A, B, C = _stream(seed, (Xn, Y, Z), n=3 * HALF)
    return r, A, B, C, Xn


def test_a_found_step_is_not_found_again():
    # Seed 18: the alarm at the first sample after the change guessed it 2 samples early;
    # named there, the watch rebased 0.39 deg from the new X (its sigma 0.04 deg) and
    # alarmed again 14 samples later.
    r, A, B, C, Xn = _x_turned(18)
    w = DriftWatch((r.X, r.Y, r.Z), r.covariance, NM, model=POINT)
    for i in range(0, A.shape[0], 7):  # in pieces: the naming crosses them
        w.update(A[i : i + 7], B[i : i + 7], C[i : i + 7])
    assert [(a.transform, a.change) for a in w.alarms] == [("X", HALF)], [(a.sample, a.change) for a in w.alarms]
    er, et = pose_error(w.poses[0], Xn)  # the watch's X after the rebase, against the new truth
    sig = np.sqrt(np.diag(w.P))
    assert float(er) < 4 * float(np.linalg.norm(sig[:3])) and float(et) < 4 * float(np.linalg.norm(sig[3:6]))


def _z_step_in_still_run(seed: int):
    """A pose calibration, then C still in runs of 60 (its error drawn once per run) and Z
    turned by 0.5 deg from sample 150 on, the middle of the third run."""
    from test_drift import NM as POSE_NM
    from test_drift import TRUTH, _still_c_stream

    rng = np.random.default_rng([seed, 7])
    cal = sim.puma_samples(rng, 100, "high", gaussian=True)
    res = calibrate(cal.A, cal.B, cal.C, noise=POSE_NM)
    A, B, C = _still_c_stream(rng, 5, 60)
    Zn = step_pose(TRUTH[2], math.radians(0.5), 0.0, rng)
    X, Y, Z = TRUTH
    s = slice(150, None)
    noise_b = B[s] @ invert(invert(X) @ invert(A[s]) @ Y @ C[s] @ Z)  # the tracker's noise of each sample
    B = B.copy()
    B[s] = noise_b @ invert(X) @ invert(A[s]) @ Y @ C[s] @ Zn
    return res, POSE_NM, A, B, C


def test_a_step_inside_a_still_run_is_sized_and_found_once():
    # The step's regressor inside a still run starts at the change (the run's earlier samples
    # did not see it): its size comes out about 0.5 deg (before: 2.6-4.6 deg, and a second
    # alarm in every trial). With C still, a rotation of Y and one of Z are the same offset
    # until C moves: either may be named; named Z, nothing is found again.
    sizes, again = [], []
    for seed in range(10):
        res, nm, A, B, C = _z_step_in_still_run(seed)
        w = DriftWatch((res.X, res.Y, res.Z), res.covariance, nm)
        w.update(A, B, C)
        after = [a for a in w.alarms if a.sample >= 150]
        assert after and after[0].sample <= 160 and after[0].transform in "YZ", (seed, after)
        sizes.append(math.degrees(after[0].rotation))
        if after[0].transform == "Z":
            again.append(len(after) - 1)
    assert max(abs(x - 0.5) for x in sizes) < 0.15, sizes
    assert len(again) >= 5 and sum(again) == 0, again
