"""capture: auto (one averaged sample per dwell, robust to time offsets, jitter, tracker
outliers and dropouts), continuous (thinned by the minimum change), manual, and the
minimum-change rule. Synthetic streams generated here: robots at 250 Hz dwelling at
configurations and moving between them, the tracker at 60 Hz."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from axbycz_calib.core.lie import invert, make_pose, pq_from_pose, rotation_angle
from axbycz_calib.data.capture import CapturePolicy, average_poses
from axbycz_calib.data.msgs import PoseInput
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.store import Sample


def rand_pose(rng, tscale):
    return make_pose(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-tscale, tscale, 3))


def trajectory(cfgs, t, dwell, move):
    """Poses at times t of a robot dwelling `dwell` s at each configuration, then moving
    `move` s to the next along a smooth (cosine) profile; it stays at the last one."""
    period = dwell + move
    k = np.minimum((t // period).astype(int), len(cfgs) - 1)
    s = np.clip((t - k * period - dwell) / move, 0.0, 1.0)
    s = np.where(k == len(cfgs) - 1, 0.0, 0.5 - 0.5 * np.cos(np.pi * s))
    out = np.empty((len(t), 4, 4))
    for a in np.unique(k):
        m = k == a
        T0, T1 = cfgs[a], cfgs[min(a + 1, len(cfgs) - 1)]
        R = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))(s[m]).as_matrix()
        out[m] = make_pose(R, T0[:3, 3] + s[m, None] * (T1[:3, 3] - T0[:3, 3]))
    return out


@dataclass
class Scenario:
    X: np.ndarray
    Y: np.ndarray
    Z: np.ndarray
    cA: list  # noqa: N815 - configurations of A and C, the paper's letters
    cC: list  # noqa: N815
    dwell: float
    move: float
    msgs: list  # (stream, PoseInput) in arrival order

    @property
    def n(self) -> int:
        return len(self.cA)

    def dwell_of(self, stamp: float) -> int:
        return int(stamp // (self.dwell + self.move))


def scenario(
    n=6, dwell=3.0, move=1.5, seed=1, b_offset=0.0, jitter=0.0, outliers=0.0, dropouts=0.0,
    cA=None, cC=None, rate=250.0, b_rate=60.0,
) -> Scenario:
    """Robots A and C dwell at n configurations; the tracker B = X^-1 A^-1 Y C Z, with its
    stamps `b_offset` s late, per-message Gaussian `jitter` (m) on its translation,
    a fraction `outliers` displaced by ~50 mm and a fraction `dropouts` missing."""
    rng = np.random.default_rng(seed)
    X, Y, Z = rand_pose(rng, 0.1), rand_pose(rng, 1.0), rand_pose(rng, 0.1)
    cA = cA if cA is not None else [rand_pose(rng, 0.5) for _ in range(n)]
    cC = cC if cC is not None else [rand_pose(rng, 0.5) for _ in range(n)]
    T = len(cA) * (dwell + move)
    tr = np.arange(0.0, T, 1.0 / rate)
    tb = np.arange(0.0, T, 1.0 / b_rate)
    A = trajectory(cA, tr, dwell, move)
    C = trajectory(cC, tr, dwell, move)
    Bt = invert(X) @ invert(trajectory(cA, tb, dwell, move)) @ Y @ trajectory(cC, tb, dwell, move) @ Z
    msgs = []
    for name, ts, P in (("A", tr, A), ("C", tr, C), ("B", tb + b_offset, Bt)):
        p, q = pq_from_pose(P)
        keep = np.ones(len(ts), bool)
        if name == "B":
            p = p + rng.normal(0.0, jitter, p.shape) if jitter else p
            bad = rng.random(len(ts)) < outliers
            p[bad] += rng.normal(0.0, 0.05, (int(bad.sum()), 3))
            keep = rng.random(len(ts)) >= dropouts
        for k in np.flatnonzero(keep):
            msgs.append((float(ts[k]), name, PoseInput(float(ts[k]), "", tuple(p[k].tolist()), tuple(q[k].tolist()))))
    msgs.sort(key=lambda m: (m[0], m[1]))
    return Scenario(X, Y, Z, cA, cC, dwell, move, [(s, p) for _, s, p in msgs])


def run(sc: Scenario, **params) -> Pipeline:
    pl = Pipeline(Settings.from_params({"samples_file": "", **params}))
    for stream, pose in sc.msgs:
        pl.add_pose(stream, pose)
    return pl


def fit_error(sc: Scenario, smp) -> float:
    """RMS translation (m) of A X B - Y C Z over the samples (0 for perfect samples)."""
    E = smp.A @ sc.X @ smp.B - sc.Y @ smp.C @ sc.Z
    return float(np.sqrt(np.mean(np.sum(E[:, :3, 3] ** 2, axis=1))))


def test_auto_one_averaged_sample_per_dwell():
    sc = scenario(n=6)
    pl = run(sc)
    smp = pl.samples()
    assert len(smp) == sc.n
    assert [sc.dwell_of(t) for t in smp.stamps] == list(range(sc.n))
    for k in range(sc.n):
        assert np.abs(smp.A[k] - sc.cA[k]).max() < 1e-12
        assert np.abs(smp.C[k] - sc.cC[k]).max() < 1e-12
    assert fit_error(sc, smp) < 1e-12
    c = pl.counters()
    assert c["samples.captured"] == sc.n and c["triplets.dropped"] == 0


def test_auto_long_dwell_still_one_sample():
    sc = scenario(n=3, dwell=30.0, move=2.0)
    pl = run(sc)
    assert len(pl.samples()) == 3
    assert len(pl._policy._still) < 2 * 60  # the still window is trimmed to settle_time


def test_time_offset_barely_changes_auto_but_corrupts_continuous():
    figs = {}
    for mode in ("auto", "continuous"):
        for off in (0.0, 0.05):
            sc = scenario(n=6, b_offset=off, jitter=1e-4, seed=3)
            smp = run(sc, capture_mode=mode).samples()
            figs[mode, off] = (len(smp), fit_error(sc, smp))
    print("fit error RMS [mm] (samples):",
          {f"{m} {o * 1e3:.0f} ms": f"{e * 1e3:.4f} ({n})" for (m, o), (n, e) in figs.items()})
    assert figs["auto", 0.0][0] == figs["auto", 0.05][0] == 6
    assert figs["auto", 0.05][1] <= 1.2 * figs["auto", 0.0][1]
    assert figs["continuous", 0.05][1] > 10 * figs["auto", 0.05][1]
    assert figs["continuous", 0.05][1] > 5 * figs["continuous", 0.0][1]


def test_offset_noise_free_auto_samples_identical():
    a = run(scenario(n=5, seed=4)).samples()
    b = run(scenario(n=5, seed=4, b_offset=0.05)).samples()
    assert len(a) == len(b) == 5
    print(f"50 ms offset, noise-free: auto samples differ by {np.abs(a.B - b.B).max():.1e} (B), "
          f"{np.abs(a.A - b.A).max():.1e} (A)")
    assert np.abs(a.A - b.A).max() < 1e-12 and np.abs(a.B - b.B).max() < 1e-12


def test_averaging_reduces_jitter():
    sigma = 2e-4
    sc = scenario(n=5, jitter=sigma, seed=5)
    smp = run(sc).samples()
    err = fit_error(sc, smp)
    # a still window of 1 s holds ~60 tracker poses: the error of a mean is ~sigma*sqrt(3)/sqrt(60)
    print(f"jitter {sigma * 1e3:.2f} mm per axis -> averaged sample error {err * 1e3:.4f} mm")
    assert len(smp) == 5 and err < sigma * math.sqrt(3) / 3


def test_outliers_and_dropouts_in_tracker():
    sc = scenario(n=6, jitter=1e-4, outliers=0.2, dropouts=0.5, seed=6)
    pl = run(sc)
    smp = pl.samples()
    err = fit_error(sc, smp)
    print(f"20% tracker outliers + 50% dropouts: {len(smp)} samples, error {err * 1e3:.4f} mm, "
          f"{pl._policy.outliers_skipped} tracker poses skipped as outliers")
    assert len(smp) == 6
    assert err < 1e-4  # the 50 mm outliers never reach a sample
    assert pl._policy.outliers_skipped > 0


def test_min_change_rule():
    rng = np.random.default_rng(7)
    base = rand_pose(rng, 0.5)
    small = base.copy()
    small[:3, 3] += [0.02, 0.0, 0.0]  # 20 mm: less than min_translation_mm (50)
    turn = base.copy()
    turn[:3, :3] = Rotation.from_rotvec([0.0, 0.0, math.radians(12.0)]).as_matrix() @ base[:3, :3]
    fixed = rand_pose(rng, 0.5)
    # C stays put; A: base, small move (skipped), 12 deg turn (taken), back to base (taken: vs the last)
    cA = [base, small, turn, base]
    sc = scenario(cA=cA, cC=[fixed] * 4, seed=7)
    smp = run(sc).samples()
    assert [sc.dwell_of(t) for t in smp.stamps] == [0, 2, 3]
    # with 0 thresholds every still window of settle_time is a sample
    smp0 = run(sc, min_rotation_deg=0.0, min_translation_mm=0.0, settle_time=1.0).samples()
    assert len(smp0) >= 4 * 2


def test_continuous_thinned_by_minimum_change():
    sc = scenario(n=4, seed=8)
    smp = run(sc, capture_mode="continuous").samples()
    assert len(smp) > 4
    rotA = rotation_angle(np.swapaxes(smp.A[:-1, :3, :3], 1, 2) @ smp.A[1:, :3, :3])
    rotC = rotation_angle(np.swapaxes(smp.C[:-1, :3, :3], 1, 2) @ smp.C[1:, :3, :3])
    dA = np.linalg.norm(smp.A[1:, :3, 3] - smp.A[:-1, :3, 3], axis=1)
    dC = np.linalg.norm(smp.C[1:, :3, 3] - smp.C[:-1, :3, 3], axis=1)
    changed = (np.maximum(rotA, rotC) >= math.radians(10.0) - 1e-9) | (np.maximum(dA, dC) >= 0.05 - 1e-12)
    assert changed.all()


def test_manual_mode():
    sc = scenario(n=3, seed=9)
    pl = Pipeline(Settings.from_params({"samples_file": "", "capture_mode": "manual"}))
    assert pl.capture().ok is False  # nothing yet
    period = sc.dwell + sc.move
    taken = []
    for stream, pose in sc.msgs:
        pl.add_pose(stream, pose)
        k = sc.dwell_of(pose.stamp)
        # press the button 2.5 s into each dwell
        if stream == "B" and k not in taken and pose.stamp - k * period >= 2.5:
            assert pl.capture().ok is True
            taken.append(k)
    smp = pl.samples()
    assert len(smp) == 3
    for k in range(3):
        assert np.abs(smp.A[k] - sc.cA[k]).max() < 1e-12
    # the tracker stops: after 1 s without a triplet, capture refuses
    last = sc.msgs[-1][1].stamp
    for j in range(1, 400):
        t = last + j / 250.0
        pl.add_pose("A", PoseInput(t, "", sc.msgs[0][1].position, sc.msgs[0][1].quaternion))
        pl.add_pose("C", PoseInput(t, "", sc.msgs[1][1].position, sc.msgs[1][1].quaternion))
    assert pl.capture().ok is False and len(pl.samples()) == 3


def test_set_last_after_resume():
    sc = scenario(n=2, seed=10)
    T0 = sc.cA[0]
    pol = CapturePolicy()
    B0 = invert(sc.X) @ invert(T0) @ sc.Y @ sc.cC[0] @ sc.Z
    pol.set_last(Sample(0.0, T0, B0, sc.cC[0]))
    pl = Pipeline(Settings.from_params({"samples_file": ""}))
    pl._policy.set_last(Sample(0.0, T0, B0, sc.cC[0]))
    for stream, pose in sc.msgs:
        pl.add_pose(stream, pose)
    # the first dwell is where the last (reloaded) sample was: not captured again
    assert [sc.dwell_of(t) for t in pl.samples().stamps] == [1]


def test_average_poses_chordal_mean_and_robust():
    rng = np.random.default_rng(11)
    R0 = Rotation.random(random_state=rng)
    t0 = np.array([0.3, -0.2, 1.0])
    n = 200
    dR = Rotation.from_rotvec(rng.normal(0.0, 1e-3, (n, 3)))
    q = (dR * R0).as_quat()
    q[::2] *= -1.0  # q and -q are the same rotation
    P = np.hstack([t0 + rng.normal(0.0, 1e-4, (n, 3)), q])
    P[5, :3] += 0.05  # one gross outlier
    P[9, 3:] = Rotation.random(random_state=rng).as_quat()
    T = average_poses(P)
    ang = rotation_angle(T[:3, :3].T @ R0.as_matrix())
    assert np.linalg.norm(T[:3, 3] - t0) < 3e-5 and ang < 3e-4
    plain = average_poses(P, robust=False)
    assert np.linalg.norm(plain[:3, 3] - t0) > 1e-4  # the outlier does pull a plain mean
