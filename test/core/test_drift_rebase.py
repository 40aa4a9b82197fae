"""After an alarm the drift watch names the moved transform at the change point that best
explains the samples near the alarm's (not the alarm's first guess), and goes on from
what every sample so far says of the poses after the change (the joint posterior of the
calibration's error and the step): a step that was found is not found again."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from axbycz_calib.core.drift import DriftWatch
from axbycz_calib.core.lie import exp_so3, make_pose, pose_error
from axbycz_calib.core.models import POINT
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
