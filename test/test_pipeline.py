"""pipeline (and msgs): bad poses dropped and counted per reason without touching the
samples, add_msg == add_pose on real rosbags and rclpy messages, solve, the conventions
warning, thread safety, reset, run-time settings, resume from the samples file."""

from __future__ import annotations

import math
import os
import threading

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore
from test_capture import run, scenario  # the synthetic dwell-and-move streams

from axbycz_calib.core.errors import CalibrationError, NotEnoughSamplesError
from axbycz_calib.core.lie import invert, pose_from_pq, pq_from_pose
from axbycz_calib.data.msgs import PoseInput, pose_input_from_msg
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import DROP_REASONS, Pipeline
from axbycz_calib.data.store import SampleStore


def settings(**kw) -> Settings:
    return Settings.from_params({"samples_file": "", **kw})


def same_samples(a, b) -> bool:
    def same(x, y) -> bool:  # issue 11's optional fields (tracker windows, offsets) may be None
        return x is y if x is None or y is None else x.tobytes() == y.tobytes()

    return all(same(x, y) for x, y in zip(a, b)) and len(a) == len(b)


def bad_messages(sc):
    """(stream, pose, reason) of bad poses at times inside the scenario (between others)."""
    good = sc.msgs[len(sc.msgs) // 3][1]
    t = good.stamp + 1e-4
    p, q = good.position, good.quaternion
    nan, inf = float("nan"), float("inf")
    return [
        ("A", PoseInput(t, "", (nan, 0.0, 0.0), q), "non_finite"),
        ("B", PoseInput(t, "", p, (0.0, inf, 0.0, 1.0)), "non_finite"),
        ("C", PoseInput(nan, "", p, q), "non_finite"),
        ("C", PoseInput(t, "", p, (0.0, 0.0, 0.0, 0.0)), "zero_quaternion"),
        ("A", PoseInput(t, "", p, tuple(2.0 * x for x in q)), "non_unit_quaternion"),
        ("B", PoseInput(t, "", (1.0, 2.0), q), "malformed"),
        ("A", PoseInput(t, "", p, ("x", 0.0, 0.0, 1.0)), "malformed"),
        ("B", PoseInput(t, "world", p, q), "frame_id"),
    ]


def test_bad_poses_dropped_per_reason_samples_untouched():
    sc = scenario(n=4, seed=21)
    params = {"tracker_frame_id": ""}
    clean = run(sc, **params).samples()
    pl = Pipeline(settings(tracker_frame_id="cam"))
    bad = bad_messages(sc)
    k_bad = len(sc.msgs) // 3 + 1
    for j, (stream, pose) in enumerate(sc.msgs):
        if stream == "B":
            pose = pose._replace(frame_id="cam")
        pl.add_pose(stream, pose)
        if j == k_bad:
            for s, p, _ in bad:
                pl.add_pose(s, p)
        if j == k_bad + 50:
            pl.add_pose(stream, pose)  # a duplicate
    c = pl.counters()
    want = {(s, r): 0 for s in "ABC" for r in DROP_REASONS}
    for s, _, r in bad:
        want[s, r] += 1
    want[sc.msgs[k_bad + 50][0], "duplicate"] += 1
    got = {(s, r): c[f"dropped.{s}.{r}"] for s in "ABC" for r in DROP_REASONS}
    assert got == want
    n = {s: sum(1 for m in sc.msgs if m[0] == s) for s in "ABC"}
    for s in "ABC":
        assert c[f"messages.{s}"] == n[s] + sum(1 for b in bad if b[0] == s) + (sc.msgs[k_bad + 50][0] == s)
    assert same_samples(pl.samples(), clean)  # no bad pose reached a sample
    with pytest.raises(CalibrationError, match="unknown stream 'D'"):
        pl.add_pose("D", sc.msgs[0][1])


def test_slightly_non_unit_quaternions_normalized():
    sc = scenario(n=4, seed=22)
    clean = run(sc).samples()
    pl = Pipeline(settings())
    for stream, pose in sc.msgs:
        pl.add_pose(stream, pose._replace(quaternion=tuple(x * (1.0 + 3e-3) for x in pose.quaternion)))
    smp = pl.samples()
    assert len(smp) == len(clean) == 4
    assert np.abs(smp.A - clean.A).max() < 1e-12 and np.abs(smp.B - clean.B).max() < 1e-12
    assert sum(v for k, v in pl.counters().items() if k.startswith("dropped.")) == 0


def _rosbags_msgs(sc, bad):
    T = get_typestore(Stores.ROS2_JAZZY).types
    PS, H, Tm = T["geometry_msgs/msg/PoseStamped"], T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Po, Pt, Q = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]

    def mk(pose: PoseInput):
        sec = int(math.floor(pose.stamp)) if math.isfinite(pose.stamp) else 0
        nsec = int(round((pose.stamp - sec) * 1e9)) if math.isfinite(pose.stamp) else 0
        (x, y, z), (a, b, c, d) = pose.position, pose.quaternion
        return PS(header=H(stamp=Tm(sec=sec + 100, nanosec=min(nsec, 999_999_999)), frame_id=pose.frame_id),
                  pose=Po(position=Pt(x=x, y=y, z=z), orientation=Q(x=a, y=b, z=c, w=d)))

    out = [(s, mk(p)) for s, p in sc.msgs]
    k = len(out) // 3
    extra = [(s, mk(p)) for s, p, r in bad if r not in ("malformed",)]
    return out[:k] + extra + out[k:]


def test_add_msg_equals_add_pose_on_rosbags_messages():
    sc = scenario(n=4, seed=23, jitter=1e-4)
    msgs = _rosbags_msgs(sc, bad_messages(sc))
    p1, p2 = Pipeline(settings()), Pipeline(settings())
    for s, m in msgs:
        p1.add_msg(s, m)
        p2.add_pose(s, pose_input_from_msg(m))
    assert len(p1.samples()) == 4
    assert same_samples(p1.samples(), p2.samples())
    assert p1.counters() == p2.counters()
    assert p1.counters()["dropped.A.non_finite"] == 1


def test_pose_input_from_rclpy_message():
    rclpy_msgs = pytest.importorskip("geometry_msgs.msg")
    m = rclpy_msgs.PoseStamped()
    m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_000, 250_000_000
    m.header.frame_id = "tracker"
    m.pose.position.x, m.pose.position.y, m.pose.position.z = 0.1, -0.2, 1.5
    m.pose.orientation.x, m.pose.orientation.w = math.sqrt(0.5), math.sqrt(0.5)
    p = pose_input_from_msg(m)
    assert p.stamp == 1_700_000_000 + 0.25 and p.frame_id == "tracker"
    assert p.position == (0.1, -0.2, 1.5) and p.quaternion_xyzw == (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
    pl = Pipeline(settings())
    pl.add_msg("B", m)
    pl.add_pose("B", p)  # the same stamp: a duplicate, so both routes agree
    assert pl.counters()["messages.B"] == 2 and pl.counters()["dropped.B.duplicate"] == 1


def test_solve_recovers_truth_and_refuses_too_few():
    sc = scenario(n=12, seed=24)
    pl = run(sc)
    assert len(pl.samples()) == 12
    out = pl.solve()
    r = out.result
    err = max(np.abs(r.X - sc.X).max(), np.abs(r.Y - sc.Y).max(), np.abs(r.Z - sc.Z).max())
    print(f"solve on 12 auto-captured noise-free samples: max |X, Y, Z - truth| = {err:.1e}")
    assert err < 1e-8 and out.convention_warning is None
    few = run(scenario(n=4, seed=25))
    with pytest.raises(NotEnoughSamplesError,
                       match=r"4 samples captured, at least 10 needed \(min_samples\): move the robots"):
        few.solve()


def test_solve_says_tracker_inverted():
    sc = scenario(n=12, seed=26)
    pl = Pipeline(settings())
    for s, p in sc.msgs:
        if s == "B":  # publish T_marker_tracker instead of T_tracker_marker
            T = invert(np.array(_pose_matrix(p)))
            pos, q = pq_from_pose(T)
            p = p._replace(position=tuple(pos.tolist()), quaternion=tuple(q.tolist()))
        pl.add_pose(s, p)
    assert len(pl.samples()) == 12
    try:
        out = pl.solve()
        warning = out.convention_warning
    except CalibrationError as exc:  # the solver may refuse such data: the hint rides along
        warning = getattr(exc, "convention_warning", None)
        assert warning and warning in str(exc)
    assert warning.startswith("the tracker pose B looks inverted")


def _pose_matrix(p: PoseInput):
    return pose_from_pq(np.array(p.position), np.array(p.quaternion))


def test_thread_safe_concurrent_intake_and_views():
    sc = scenario(n=4, seed=27)
    ref = run(sc)
    pl = Pipeline(settings())
    by = {s: [p for t, p in sc.msgs if t == s] for s in "ABC"}
    errors = []
    done = threading.Event()

    def feed(stream):
        try:
            for p in by[stream]:
                pl.add_pose(stream, p)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    def watch():
        while not done.is_set():
            pl.counters()
            pl.samples()
            pl.status()

    threads = [threading.Thread(target=feed, args=(s,)) for s in "ABC"]
    w = threading.Thread(target=watch)
    w.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    done.set()
    w.join()
    assert not errors
    c = pl.counters()
    assert [c[f"messages.{s}"] for s in "ABC"] == [len(by[s]) for s in "ABC"]
    # streams raced each other: interleaving is arbitrary, yet no message is lost and the
    # counts add up (triplets decided = tracker messages not dropped or still waiting)
    assert c["triplets.formed"] + c["triplets.dropped"] + pl.status()["pending"] == len(by["B"]) - c["dropped.B.late"]
    assert ref.counters()["triplets.formed"] >= c["triplets.formed"]


def test_reset_and_update_settings():
    sc = scenario(n=4, seed=28)
    pl = run(sc)
    assert len(pl.samples()) == 4
    pl.reset()
    assert len(pl.samples()) == 0 and pl.counters()["messages.A"] == 0
    pl.update_settings(settings(capture_mode="continuous"))
    for s, p in sc.msgs:
        pl.add_pose(s, p)
    assert len(pl.samples()) > 4 and pl.status()["capture_mode"] == "continuous"


def test_time_jump_loop_through_pipeline(caplog):
    sc = scenario(n=3, seed=29)
    pl = Pipeline(settings())
    for _ in range(2):  # the bag loops
        for s, p in sc.msgs:
            pl.add_pose(s, p)
    c = pl.counters()
    assert c["time_jumps"] >= 1 and any("time jumped back" in r.getMessage() for r in caplog.records)
    assert len(pl.samples()) == 6  # each pass: one per dwell (pass 2 starts where pass 1 did not end)


def test_resume_from_samples_file(tmp_path):
    path = tmp_path / "samples.jsonl"
    sc = scenario(n=5, seed=30)
    half = len(sc.msgs) // 2
    st = SampleStore(path, 100)
    pl = Pipeline(settings(samples_file=str(path)), store=st)
    for s, p in sc.msgs[:half]:
        pl.add_pose(s, p)
    n1 = len(pl.samples())
    before = pl.samples()
    st.close()  # as after a crash: the file is all that is left
    st2 = SampleStore(path, 100, resume=True)
    pl2 = Pipeline(settings(samples_file=str(path), resume=True), store=st2)
    assert same_samples(pl2.samples()[:3], before[:3]) and len(pl2.samples()) == n1
    for s, p in sc.msgs[half - 2000:]:  # the streams resume a little before where they were
        pl2.add_pose(s, p)
    st2.close()
    full = run(sc).samples()
    # the dwell being captured at the restart is not captured twice
    assert len(pl2.samples()) == len(full) == 5
    assert np.abs(pl2.samples().A - full.A).max() < 1e-12


def test_capture_says_why_it_refuses(tmp_path, caplog):
    sc = scenario(n=2, seed=31)
    pl = Pipeline(settings(capture_mode="manual", max_samples=3))
    got = pl.capture()
    assert not got and got.ok is False and got.index is None
    assert got.reason == "capture refused: no synchronized triplet yet"
    assert (caplog.records[-1].levelname, caplog.records[-1].getMessage()) == ("WARNING", got.reason)  # logged too
    for s, p in sc.msgs:
        pl.add_pose(s, p)
    taken = [pl.capture() for _ in range(3)]
    assert [(c.ok, c.index, c.reason) for c in taken] == [(True, 0, ""), (True, 1, ""), (True, 2, "")]
    full = pl.capture()
    assert not full and full.reason == "max_samples (3) reached: further captures are refused"
    assert pl.capture().reason == full.reason  # every time, though the log warns once
    assert [r.getMessage() for r in caplog.records].count(full.reason) == 1
    # The tracker stops, the robots go on: the newest triplet ages.
    pl = Pipeline(settings(capture_mode="manual"))
    for s, p in sc.msgs:
        pl.add_pose(s, p)
    last = sc.msgs[-1][1].stamp
    for j in range(1, 400):
        for stream, k in (("A", 0), ("C", 1)):
            pl.add_pose(stream, PoseInput(last + j / 250.0, "", sc.msgs[k][1].position, sc.msgs[k][1].quaternion))
    stale = pl.capture()
    assert not stale and stale.reason.startswith("capture refused: the newest synchronized triplet is "), stale
    assert stale.reason.endswith(" s old (is one stream missing?)")


def test_capture_reports_a_write_error(tmp_path, monkeypatch):
    sc = scenario(n=1, seed=32)
    pl = Pipeline(settings(capture_mode="manual"), store=SampleStore(tmp_path / "s.jsonl", 10))
    for s, p in sc.msgs:
        pl.add_pose(s, p)

    def disk_full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)
    got = pl.capture()
    assert not got and got.reason.endswith("cannot append sample 0: No space left on device"), got
    assert pl.counters()["samples.write_errors"] == 1 and len(pl) == 0
