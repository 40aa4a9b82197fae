"""sync: interpolation accuracy, tolerances, interleaving independence, duplicates,
out-of-order stamps, backward time jumps, bounded memory."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from axbycz_calib.data.sync import MAX_PENDING, MAX_WINDOW, WAIT, Synchronizer, interpolate_pose

A, B, C = 0, 1, 2


class Motion:
    """Constant angular velocity about a fixed axis (left-multiplied) and constant linear
    velocity: slerp and linear interpolation are exact on it."""

    def __init__(self, seed: int, w: float = 1.0, v: float = 0.2, offset=(0.0, 0.0, 0.0)):
        rng = np.random.default_rng(seed)
        axis = rng.normal(size=3)
        self.w = axis / np.linalg.norm(axis) * w
        self.R0 = Rotation.random(random_state=rng)
        self.p0 = rng.uniform(-0.5, 0.5, 3) + np.asarray(offset)
        d = rng.normal(size=3)
        self.v = d / np.linalg.norm(d) * v

    def at(self, t: np.ndarray) -> np.ndarray:
        """(n, 7) poses x y z qx qy qz qw."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        q = (Rotation.from_rotvec(np.outer(t, self.w)) * self.R0).as_quat()
        return np.hstack([self.p0 + np.outer(t, self.v), q])

    def pose(self, t: float) -> tuple:
        return tuple(float(x) for x in self.at(t)[0])


def pose_err(got, want) -> tuple[float, float]:
    got, want = np.asarray(got), np.asarray(want)
    dq = min(np.abs(got[3:] - want[3:]).max(), np.abs(got[3:] + want[3:]).max())
    return float(np.abs(got[:3] - want[:3]).max()), float(dq)


def stream(motion: Motion, stamps: np.ndarray, i: int) -> list[tuple[float, int, tuple]]:
    P = motion.at(stamps)
    return [(float(t), i, tuple(map(float, p))) for t, p in zip(stamps, P)]


def feed(sync: Synchronizer, msgs) -> list:
    out = []
    for _, i, pose in msgs:
        out.extend(sync.add(i, _, pose))
    return out


def three_streams(duration=10.0, b_offset=1.0 / 300.0, seeds=(1, 2, 3), **kw):
    mA, mB, mC = Motion(seeds[0], **kw), Motion(seeds[1], **kw), Motion(seeds[2], **kw)
    tr = np.arange(0.0, duration, 1.0 / 250.0)
    tb = np.arange(0.0, duration, 1.0 / 60.0) + b_offset
    msgs = stream(mA, tr, A) + stream(mC, tr, C) + stream(mB, tb, B)
    msgs.sort(key=lambda m: (m[0], m[1]))
    return msgs, (mA, mB, mC)


def test_interpolate_pose_exact_on_slerp_motion():
    m = Motion(7, w=3.0)
    worst = 0.0
    for t0, t1 in [(0.0, 0.004), (1.0, 1.05), (2.0, 2.5), (0.3, 0.3 + 1e-7)]:
        for u in (0.0, 0.25, 0.5, 0.9, 1.0):
            got = interpolate_pose(u, m.pose(t0), m.pose(t1))
            worst = max(worst, *pose_err(got, m.pose(t0 + u * (t1 - t0))))
    assert worst < 1e-12


def test_triplets_interpolated_to_1e9():
    msgs, (mA, mB, mC) = three_streams(w=2.0, v=0.5)
    sync = Synchronizer("B", 0.05, 0.01)
    trips = feed(sync, msgs)
    nb = sum(1 for m in msgs if m[1] == B)
    # every B but those at the very end (no A/C after them yet) became a triplet
    assert nb - len(trips) <= 1 and sync.dropped_triplets == 0
    errs = np.array([pose_err(tr.A, mA.pose(tr.stamp)) + pose_err(tr.C, mC.pose(tr.stamp)) for tr in trips])
    print(f"interpolation: {len(trips)} triplets, max position error {errs[:, [0, 2]].max():.2e} m, "
          f"max quaternion error {errs[:, [1, 3]].max():.2e}")
    assert errs.max() < 1e-9
    assert all(mB.pose(tr.stamp) == tr.B or pose_err(tr.B, mB.pose(tr.stamp))[0] == 0 for tr in trips[:5])


def test_nearest_within_tolerance_else_dropped():
    m = Motion(3)
    sync = Synchronizer("B", max_interpolation_gap=0.05, sync_tolerance=0.01)
    # A and C only every 0.1 s: too sparse to interpolate; B at 0.1 k + d.
    ta = np.arange(0.0, 2.01, 0.1)
    msgs = stream(m, ta, A) + stream(m, ta, C)
    deltas = [0.005, -0.008, 0.02, -0.03, 0.009, 0.0]
    tb = [1.0 + 0.1 * k + d for k, d in enumerate(deltas)]
    msgs += [(t, B, m.pose(t)) for t in tb]
    msgs.sort(key=lambda x: (x[0], x[1]))
    trips = feed(sync, msgs)
    got = [round(tr.stamp, 6) for tr in trips]
    want = [round(t, 6) for t, d in zip(tb, deltas) if abs(d) <= 0.01]
    assert got == want
    assert sync.missing[A] == 2 and sync.missing[C] == 2 and sync.dropped_triplets == 2
    # the nearest sample is taken as it is (not interpolated)
    for tr in trips:
        k = int(round((tr.stamp) / 0.1))
        assert m.pose(ta[k]) == tr.A


def test_interleaving_does_not_change_triplets():
    msgs, _ = three_streams(duration=4.0)
    base = feed(Synchronizer(), msgs)
    # B delivered 30 ms late, then A and C delivered 20 ms late: same per-stream order.
    for lag_stream, lag in ((B, 0.03), (A, 0.02), (C, 0.02)):
        shifted = sorted(msgs, key=lambda m: m[0] + (lag if m[1] == lag_stream else 0.0))
        assert feed(Synchronizer(), shifted) == base


def test_duplicates_dropped_and_counted():
    msgs, _ = three_streams(duration=3.0)
    base = feed(Synchronizer(), msgs)
    doubled = [m for m in msgs for _ in (0, 1)]
    s = Synchronizer()
    assert feed(s, doubled) == base
    n = [sum(1 for m in msgs if m[1] == i) for i in range(3)]
    assert s.duplicates == n


def test_out_of_order_inserted():
    msgs, (mA, _, mC) = three_streams(duration=3.0, w=2.0)
    # swap every 7th pair of consecutive A messages
    idx = [k for k, m in enumerate(msgs) if m[1] == A]
    swapped = list(msgs)
    nswap = 0
    for j in range(0, len(idx) - 1, 7):
        a, b = idx[j], idx[j + 1]
        swapped[a], swapped[b] = swapped[b], swapped[a]
        nswap += 1
    s = Synchronizer()
    trips = feed(s, swapped)
    assert s.out_of_order[A] == nswap
    assert len(trips) == len(feed(Synchronizer(), msgs))
    err = max(max(pose_err(tr.A, mA.pose(tr.stamp))) for tr in trips)
    assert err < 1e-9  # a wider bracket is still exact on this motion


def test_late_reference_dropped():
    msgs, _ = three_streams(duration=2.0)
    s = Synchronizer()
    trips = feed(s, msgs)
    t_late = trips[-5].stamp - 0.001  # its moment was decided already (and < 1 s ago: no jump)
    assert s.add(B, t_late, msgs[0][2]) == ()
    assert s.late[B] == 1


def test_backward_jump_clears_windows(caplog):
    first, _ = three_streams(duration=4.0, seeds=(1, 2, 3))
    second, (mA2, _, mC2) = three_streams(duration=4.0, seeds=(1, 2, 3), offset=(5.0, 0.0, 0.0))
    s = Synchronizer()
    t1 = feed(s, first)
    t2 = feed(s, second)  # a bag looping: time back to 0, and (to tell them apart) moved by 5 m
    assert s.time_jumps >= 1
    assert any(r.levelname == "WARNING" and "time jumped back" in r.getMessage() for r in caplog.records)
    assert len(t2) >= len(t1) - 3
    # no triplet of the second pass mixes in data of the first
    err = max(max(pose_err(tr.A, mA2.pose(tr.stamp)) + pose_err(tr.C, mC2.pose(tr.stamp))) for tr in t2)
    assert err < 1e-9


def test_bounded_memory_and_timeout():
    p0 = Motion(1).pose(0.0)
    s = Synchronizer()
    for k in range(3 * MAX_WINDOW):
        s.add(A, k * 1e-4, p0)  # 10 kHz flood of A only
    assert len(s._t[A]) <= MAX_WINDOW
    # B without any C: each waits WAIT s of newer data, then is dropped as missing C
    s2 = Synchronizer()
    n = 600
    for k in range(n):
        t = k / 60.0
        s2.add(A, t, p0)
        s2.add(B, t + 0.001, p0)
    waiting = s2.pending()
    assert waiting <= int(WAIT * 60) + 2
    assert s2.missing[C] == s2.dropped_triplets == n - waiting
    assert s2.triplets == 0
    # pending is bounded even when nothing ever resolves (no newer data on other streams)
    s3 = Synchronizer()
    for k in range(MAX_PENDING + 100):
        s3.add(B, 1000.0 + k * 1e-6, p0)  # 1 MHz burst within WAIT
    assert s3.pending() <= MAX_PENDING


def test_flush_decides_the_tail():
    msgs, _ = three_streams(duration=2.0)
    s = Synchronizer()
    feed(s, msgs)
    left = s.pending()
    tail = s.flush()
    assert s.pending() == 0 and len(tail) + s.dropped_triplets >= left


def test_reference_can_be_a_robot():
    msgs, (mA, mB, mC) = three_streams(duration=2.0, w=2.0)
    s = Synchronizer("A")
    trips = feed(s, msgs)
    assert len(trips) >= 490  # A at 250 Hz; B (60 Hz) is interpolated within 0.05 s
    tb = [m[0] for m in msgs if m[1] == B]
    inner = [tr for tr in trips if tb[0] <= tr.stamp <= tb[-1]]
    assert len(inner) >= len(trips) - 2  # before B's first stamp: B's nearest, within tolerance
    err = max(max(pose_err(tr.B, mB.pose(tr.stamp))) for tr in inner)
    assert err < 1e-9


def test_vectorized_slerp_is_the_synchronizers_rule():
    """core.lie.slerp_xyzw (the time-offset fit's) against data.sync.interpolate_pose (the
    synchronizer's, per message): the same quaternion on the short arc, tiny angles included."""
    from axbycz_calib.core.lie import slerp_xyzw
    from axbycz_calib.data.sync import interpolate_pose

    rng = np.random.default_rng(3)
    q0 = rng.normal(size=(200, 4))
    q0 /= np.linalg.norm(q0, axis=1, keepdims=True)
    q1 = rng.normal(size=(200, 4))
    q1[:50] = -q0[:50] + 1e-11 * rng.normal(size=(50, 4))  # antipodal: the same rotation, tiny angle
    q1[50:60] = q0[50:60]
    q1 /= np.linalg.norm(q1, axis=1, keepdims=True)
    u = rng.random(200)
    got = slerp_xyzw(q0, q1, u)
    want = np.array([interpolate_pose(float(u[i]), [0, 0, 0, *q0[i]], [0, 0, 0, *q1[i]])[3:] for i in range(200)])
    assert np.max(np.abs(got - want)) < 1e-14
    assert np.max(np.abs(np.abs(np.sum(got[:60] * q0[:60], axis=1)) - 1.0)) < 1e-12  # no flip to the long arc
