"""tfbuffer: multi-hop lookups against composed truth, the stream interpolation rule per
edge, the bounded horizon, and every refusal with its one line and its counter."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from axbycz_calib.core.lie import exp_so3, invert, pose_from_pq, pq_from_pose
from axbycz_calib.data.sync import window_lookup
from axbycz_calib.data.tf_streams import TfStreams
from axbycz_calib.data.tfbuffer import REASONS, TfBuffer, TfLookupError, compose7, invert7


def _pose7(T):
    p, q = pq_from_pose(T)
    return (*map(float, p), *map(float, q))


def _mat(p7):
    return pose_from_pq(np.array(p7[:3]), np.array(p7[3:]))


def _random_T(rng):
    T = np.eye(4)
    T[:3, :3] = exp_so3(rng.normal(size=3))
    T[:3, 3] = rng.normal(size=3)
    return T


def test_compose_and_invert_match_matrices():
    rng = np.random.default_rng(1)
    for _ in range(20):
        A, B = _random_T(rng), _random_T(rng)
        np.testing.assert_allclose(_mat(compose7(_pose7(A), _pose7(B))), A @ B, atol=1e-14)
        np.testing.assert_allclose(_mat(invert7(_pose7(A))), invert(A), atol=1e-14)


def _tree(rng):
    """world -> a -> b -> c (static, dynamic, dynamic) and world -> d -> e (dynamic, static)."""
    edges = {("world", "a"): True, ("a", "b"): False, ("b", "c"): False, ("world", "d"): False, ("d", "e"): True}
    return {e: _random_T(rng) for e in edges}, edges


def test_multi_hop_lookups_both_directions_against_composed_truth():
    rng = np.random.default_rng(2)
    T, static = _tree(rng)
    buf = TfBuffer()
    for (p, c), st in static.items():
        buf.add(p, c, 0.0 if st else 1.0, _pose7(T[p, c]), static=st)
    truth = {
        ("world", "c"): T["world", "a"] @ T["a", "b"] @ T["b", "c"],
        ("a", "c"): T["a", "b"] @ T["b", "c"],
        ("c", "e"): invert(T["world", "a"] @ T["a", "b"] @ T["b", "c"]) @ T["world", "d"] @ T["d", "e"],
        ("b", "d"): invert(T["world", "a"] @ T["a", "b"]) @ T["world", "d"],
    }
    for (p, c), M in truth.items():
        got = buf.lookup(p, c, 1.0)
        np.testing.assert_allclose(_mat(got), M, atol=1e-12)
        back = buf.lookup(c, p, 1.0)
        np.testing.assert_allclose(_mat(back), invert(M), atol=1e-12)
    assert len(buf.chain("c", "e").edges) == 5
    assert sum(buf.refused.values()) == 0


def test_every_dynamic_edge_interpolated_with_the_stream_rule():
    """Each edge at t is exactly what sync.window_lookup gives for that edge's window,
    composed; and a stamp beyond the data by more than sync_tolerance is refused."""
    rng = np.random.default_rng(3)
    buf = TfBuffer(max_interpolation_gap=0.05, sync_tolerance=0.01)
    poses = {"a": [], "b": []}
    stamps = {"a": [0.0, 0.02, 0.04, 0.06], "b": [0.005, 0.025, 0.09, 0.1]}  # b: a 65 ms gap
    for f, parent in (("a", "world"), ("b", "a")):
        for t in stamps[f]:
            p = _pose7(_random_T(rng))
            poses[f].append(p)
            assert buf.add(parent, f, t, p)
    for t in (0.01, 0.013, 0.021, 0.03):
        ea = window_lookup(stamps["a"], poses["a"], t, 0.05, 0.01)
        eb = window_lookup(stamps["b"], poses["b"], t, 0.05, 0.01)
        assert buf.lookup("world", "b", t) == compose7(ea, eb)
    # t = 0.05: edge b's bracket (0.025, 0.09) is 65 ms wide and both ends farther than 10 ms
    assert buf.lookup("world", "b", 0.05) is None and buf.refused["gap"] == 1
    # beyond the newest of edge a by 15 ms: no extrapolation
    assert buf.lookup("world", "b", 0.075) is None and buf.refused["extrapolation"] == 1
    # within sync_tolerance of the newest: the nearest, as for a topic stream
    assert buf.lookup("world", "a", 0.065) == poses["a"][-1]


def test_horizon_bounds_each_dynamic_edge():
    buf = TfBuffer(horizon=1.0)
    for i in range(5000):
        buf.add("w", "x", i * 0.001, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    ts = buf._ts["x"]
    assert ts[-1] - ts[0] <= 1.5 + 1e-9 and len(ts) < 1600
    assert buf.edges() == [("w", "x", False, 5000, pytest.approx(1000.0))]


def _lines(caplog):
    """What the package logs from now on, as (level, text) pairs (a call reads them)."""
    caplog.set_level(logging.INFO, logger="axbycz_calib")
    names = {"INFO": "info", "WARNING": "warn", "ERROR": "error"}
    return lambda: [(names[r.levelname], r.getMessage()) for r in caplog.records]


def test_unknown_frame_names_the_frames_seen():
    buf = TfBuffer()
    buf.add("world", "ur_base", 0.0, (0, 0, 0, 0, 0, 0, 1.0), static=True)
    buf.add("ur_base", "link1", 0.0, (0, 0, 0, 0, 0, 0, 1.0))
    with pytest.raises(TfLookupError) as err:
        buf.chain("ur_base", "tool0")
    assert str(err.value) == ("no transform from 'ur_base' to 'tool0' in /tf: 'tool0' never appeared; "
                              "frames seen: link1, ur_base, world")
    assert err.value.reason == "unknown_frame"
    assert buf.lookup("ur_base", "tool0", 0.0) is None and buf.refused["unknown_frame"] == 1


def test_disconnected_trees():
    buf = TfBuffer()
    buf.add("r1", "a", 0.0, (0, 0, 0, 0, 0, 0, 1.0))
    buf.add("r2", "b", 0.0, (0, 0, 0, 0, 0, 0, 1.0))
    with pytest.raises(TfLookupError) as err:
        buf.chain("a", "b")
    assert str(err.value) == ("no transform from 'a' to 'b' in /tf: they are in two disconnected trees "
                              "(roots 'r1' and 'r2')")
    assert buf.lookup("a", "b", 0.0) is None and buf.refused["disconnected"] == 1


@pytest.mark.parametrize("case", ["two_parents", "loop", "back_in_time", "non_finite", "bad_quaternion",
                                  "own_output", "static_and_dynamic"])
def test_refusals_one_line_and_counter(case, caplog):
    lines = _lines(caplog)
    buf = TfBuffer(ignore=[("marker_flange", "marker")])
    one = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    buf.add("world", "a", 1.0, one)
    buf.add("a", "b", 1.0, one)
    reason = case
    if case == "two_parents":
        ok = buf.add("other", "b", 1.1, one)
        want = "frame 'b' has two parents: 'a' (first) and 'other' on /tf: 'other' -> 'b' is ignored"
    elif case == "loop":
        ok = buf.add("b", "world", 1.1, one)
        want = "'b' -> 'world' on /tf would close a loop ('world' is already an ancestor of 'b'): ignored"
    elif case == "back_in_time":
        buf.add("a", "b", 1.2, one)
        ok = buf.add("a", "b", 1.1, one)
        want = "'a' -> 'b' on /tf went back in time (1.100000 s after 1.200000 s): dropped, and further ones counted"
    elif case == "non_finite":
        ok = buf.add("a", "b", 1.1, (math.nan, 0, 0, 0, 0, 0, 1.0))
        want = "NaN or inf in 'a' -> 'b' on /tf at t = 1.1: dropped"
    elif case == "bad_quaternion":
        ok = buf.add("a", "b", 1.1, (0, 0, 0, 0, 0, 0, 0.0))
        want = "'a' -> 'b' on /tf at t = 1.1: quaternion norm 0 (zero or far from 1): dropped"
    elif case == "own_output":
        ok = buf.add("marker_flange", "marker", 1.1, one, static=True)
        want = None
    else:
        reason = "two_parents"
        ok = buf.add("a", "b", 1.1, one, static=True, topic="/tf_static")
        want = "'a' -> 'b' is on both /tf and /tf_static: the /tf_static one is ignored"
    assert ok is None  # refused (a taken transform gives its child frame)
    assert buf.refused[reason] == 1
    assert sum(buf.refused.values()) == 1
    if want is None:
        assert lines() == []
    else:
        assert lines() == [("warn", want)]
        # a second one is counted, not said again
        if case != "back_in_time":
            assert buf.refused[reason] == 1
    assert set(buf.refused) == set(REASONS)


def test_time_jump_back_clears_the_buffer(caplog):
    lines = _lines(caplog)
    buf = TfBuffer()
    one = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    for t in (10.0, 10.1, 10.2):
        buf.add("w", "x", t, one)
    assert buf.add("w", "x", 2.0, one)
    assert buf.time_jumps == 1 and buf._ts["x"] == [2.0]
    assert lines() and "time jumped back 8.200 s" in lines()[0][1]


def test_streams_compose_at_the_chain_stamps_and_wait_for_lagging_edges():
    """Two publishers on one chain: a pose at every stamp of either, once both reached it."""
    got = []
    rng = np.random.default_rng(4)
    tfs = TfStreams({"A": ("base", "tool")}, lambda k, p: got.append((k, p)))
    Tb = _random_T(rng)
    tfs.add([(0.0, "base", "link", *_pose7(Tb))], static=True)
    seq_a = [(t, _pose7(_random_T(rng))) for t in (1.0, 1.01, 1.02, 1.03)]
    seq_b = [(t, _pose7(_random_T(rng))) for t in (1.005, 1.025, 1.045)]
    arrivals = sorted([(t, "link", "mid", *p) for t, p in seq_a] + [(t, "mid", "tool", *p) for t, p in seq_b])
    tfs.add([arrivals[0]])
    assert got == []  # 'mid' -> 'tool' not known yet: 1.0 is held
    for tr in arrivals[1:]:
        tfs.add([tr])
    stamps = [p.stamp for _, p in got]
    # every stamp of either edge once both reached it (1.0 came before the chain existed:
    # held, then decided with mid -> tool's nearest, 5 ms away; 1.045 waits for the
    # link -> mid edge to reach it)
    assert stamps == [1.0, 1.005, 1.01, 1.02, 1.025, 1.03]
    assert tfs.counters()["tf.refused.unknown_frame"] == 0
    buf = tfs.buffer
    for _, pose in got:
        want = compose7(compose7(compose7((0, 0, 0, 0, 0, 0, 1.0), _pose7(Tb)),
                                 window_lookup([t for t, _ in seq_a], [p for _, p in seq_a], pose.stamp, 0.05, 0.01)),
                        window_lookup([t for t, _ in seq_b], [p for _, p in seq_b], pose.stamp, 0.05, 0.01))
        assert (*pose.position, *pose.quaternion) == want
        assert pose.frame_id == "base"
    assert buf.refused["extrapolation"] == 0


def test_a_lasting_chain_problem_is_said_once_after_a_second(caplog):
    lines = _lines(caplog)
    tfs = TfStreams({"A": ("base", "tool0")}, lambda k, p: None)
    one = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    for i in range(20):  # 0.5 s apart: the problem lasts 9.5 s of stamps
        tfs.add([(100.0 + 0.5 * i, "base", "link1", *one)])
    errors = [t for lv, t in lines() if lv == "error"]
    assert errors == ["stream A: no transform from 'base' to 'tool0' in /tf: 'tool0' never appeared; "
                      "frames seen: base, link1"]
    c = tfs.counters()
    # each stamp is held WAIT = 5 s, then refused: 100.0 .. 104.0 (104.5 + 5 is the newest)
    assert c["tf.refused.unknown_frame"] == 9 and c["tf.refused.A"] == 9 and c["tf.poses.A"] == 0


def test_a_chain_completed_late_is_said_as_late_and_a_replay_says_no_never_appeared(caplog):
    """/tf_static 'link' -> 'tool' comes 9.75 s of stamps after the first 'base' -> 'link':
    live, the lasting problem is said after 1 s (the frame has not appeared so far), and its
    end is said when the edge comes: when, how many of the chain's stamps made no pose, how
    many held ones are looked up; a replay (`live` False) says only the latter (the frame
    did appear). The poses are the same either way."""
    lines = _lines(caplog)
    one = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    late = ("stream A: 'base' -> 'tool' (2 edges, 1 dynamic) could not be looked up from t = 100.000 s until "
            "/tf_static 'link' -> 'tool' came late, at t = 109.750 s (9.8 s later; the newest /tf stamp then): 19 "
            "of the chain's 40 stamps before it made no pose (they waited 5 s at most), the 21 held since "
            "t = 104.750 s are looked up now")
    got: dict[bool, list[float]] = {}
    for live in (True, False):
        caplog.clear()
        got[live] = []
        tfs = TfStreams({"A": ("base", "tool")}, lambda k, p, live=live: got[live].append(p.stamp))
        tfs.live = live
        for i in range(40):
            tfs.add([(100.0 + 0.25 * i, "base", "link", *one)])
        tfs.add([(0.0, "link", "tool", *one)], static=True)
        tfs.add([(110.0, "base", "link", *one)])
        said = [(lv, t) for lv, t in lines() if t.startswith("stream A: ") and "from tf" not in t]
        never = [("error", "stream A: no transform from 'base' to 'tool' in /tf: 'tool' never appeared; "
                  "frames seen: base, link")]
        assert said == (never if live else []) + [("warn", late)], said
        assert tfs.counters()["tf.refused.A"] == 19 and tfs.problems() == {}
    assert got[True] == got[False] == [104.75 + 0.25 * i for i in range(21)] + [110.0]


def test_the_example_params_file_for_a_real_cell_loads():
    from pathlib import Path

    from axbycz_calib.data.params import Settings, load_params_file

    s = Settings.from_params(load_params_file(Path(__file__).resolve().parent.parent / "config" / "tf_cell.yaml"))
    assert s.tf_chains == {"A": ("left_base_link", "left_tool0"), "B": ("camera_link", "tag36h11:0"),
                           "C": ("right_base_link", "right_tool0")}
    assert s.tool_frame != s.tracker_tf_child


def test_reset_keeps_the_static_tree_and_tolerances_follow_the_settings():
    """~/reset forgets the dynamic poses but keeps /tf_static (it comes once); a run-time
    change of max_interpolation_gap reaches the tf buffer too."""
    from axbycz_calib.data.params import Settings
    from axbycz_calib.data.pipeline import Pipeline

    s = Settings.from_params({"sensor_robot_source": "tf", "samples_file": ""})
    # what the ready line and /diagnostics name each stream by
    assert s.inputs == {"A": "tf 'sensor_base' -> 'sensor_hand'", "B": "/tracker/marker_pose",
                        "C": "/marker_robot/flange_pose"}
    pipe = Pipeline(s)
    one = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    pipe.add_tf([(0.0, "sensor_base", "link", *one), (0.0, "link6", "sensor_hand", *one)], static=True)
    pipe.add_tf([(1.0, "link", "link6", *one)])
    assert pipe.counters()["tf.poses.A"] == 1
    pipe.reset()
    assert pipe.tf.buffer._ts["link6"] == []
    pipe.add_tf([(2.0, "link", "link6", *one)])
    assert pipe.counters()["tf.poses.A"] == 1  # the static edges are still there (counters zeroed)
    pipe.update_settings(s.replace(max_interpolation_gap=0.2, sync_tolerance=0.02))
    assert (pipe.tf.buffer.max_gap, pipe.tf.buffer.tol) == (0.2, 0.02)


def test_leading_slash_stripped_once_at_the_input_and_counted(caplog):
    """A ROS 1 tree ('/base' -> '/link', ...): the chain named without '/' gets its poses,
    the '/' is stripped with one warning and counted per transform (it got none: stamps
    were kept under '/link', streams looked up under 'link')."""
    lines = _lines(caplog)
    got = []
    tfs = TfStreams({"A": ("base", "tool")}, lambda k, p: got.append(p))
    rng = np.random.default_rng(6)
    tfs.add([(0.0, "/link", "/tool", *_pose7(_random_T(rng)))], static=True)
    for i in range(5):
        tfs.add([(1.0 + 0.01 * i, "/base", "/link", *_pose7(_random_T(rng)))])
    assert [p.stamp for p in got] == [1.0, 1.01, 1.02, 1.03, 1.04]
    assert all(p.frame_id == "base" for p in got)
    c = tfs.counters()
    assert c["tf.stripped_slash"] == 6 and c["tf.poses.A"] == 5
    said = [t for lv, t in lines() if "leading '/'" in t]
    assert len(said) == 1 and "'/link' -> '/tool'" in said[0] and "stripped, as tf2 does" in said[0]
    assert tfs.buffer.frames() == ["base", "link", "tool"]


def test_several_transforms_of_one_edge_in_one_message_all_become_poses():
    """A tag detector publishing its marker in batches: 296 messages of 2 transforms each
    (two stamps of one edge) give 592 poses, none lost."""
    got = []
    tfs = TfStreams({"B": ("camera", "tag")}, lambda k, p: got.append(p))
    rng = np.random.default_rng(7)
    poses = [_pose7(_random_T(rng)) for _ in range(592)]
    for i in range(296):
        tfs.add([(1.0 + 0.02 * i, "camera", "tag", *poses[2 * i]),
                 (1.01 + 0.02 * i, "camera", "tag", *poses[2 * i + 1])])
    c = tfs.counters()
    assert c["tf.transforms"] == 592 and c["tf.taken"] == 592
    assert c["tf.poses.B"] == len(got) == 592  # the last WAIT s too: each stamp is its edge's own
    assert [(*p.position, *p.quaternion) for p in got] == poses


def test_a_chain_resolving_on_a_stamp_held_for_it_emits_that_pose_once():
    """robot_state_publisher stamps every joint alike: stream A's chain is not complete when
    its first stamp (1.0) comes with stream C's joint (held for A); the message completing
    A's chain brings 1.0 again. One pose at 1.0, not two (the second was a spurious
    'duplicate' drop in the synchronizer)."""
    got = []
    tfs = TfStreams({"A": ("abase", "atool"), "C": ("cbase", "ctool")}, lambda k, p: got.append((k, p.stamp)))
    one = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    tfs.add([(1.0, "cbase", "ctool", *one), (1.0, "abase", "alink", *one)])  # A: 'atool' unknown, 1.0 held
    tfs.add([(1.0, "alink", "atool", *one)])  # A's chain resolves, with 1.0 again
    for t in (1.01, 1.02):
        tfs.add([(t, "cbase", "ctool", *one), (t, "abase", "alink", *one), (t, "alink", "atool", *one)])
    a = [t for k, t in got if k == "A"]
    assert a == [1.0, 1.01, 1.02]
    assert tfs.counters()["tf.poses.A"] == 3


def test_a_static_edge_republished_with_a_new_value_is_said_and_splits_the_poses(caplog):
    """/tf_static republished mid-recording: one warning naming the edge, both values and
    the time; the poses after it carry the new value, and `split` keeps the samples that
    used the new value only, saying which used which."""
    from axbycz_calib.data.store import Samples

    lines = _lines(caplog)
    got = []
    tfs = TfStreams({"A": ("base", "tool")}, lambda k, p: got.append(p))
    one = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    v1 = (0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    v2 = (0.1, 0.158, 0.0, 0.0, 0.0, math.sin(math.radians(4.7) / 2), math.cos(math.radians(4.7) / 2))
    tfs.add([(0.0, "link", "tool", *v1)], static=True)
    for i in range(10):
        tfs.add([(1.0 + 0.1 * i, "base", "link", *one)])
    tfs.add([(0.0, "link", "tool", *v1)], static=True)  # the same value again: nothing to say
    tfs.add([(0.5, "link", "tool", *v2)], static=True)
    for i in range(10, 20):
        tfs.add([(1.0 + 0.1 * i, "base", "link", *one)])
    said = [t for lv, t in lines() if "republished" in t]
    assert len(said) == 1, lines()
    assert said[0].startswith("/tf_static 'link' -> 'tool' republished with a new value at t = 1.900 s "
                              "(its stamp 0.500 s): was [100.0, 0.0, 0.0] mm")
    assert "now [100.0, 158.0, 0.0] mm" in said[0] and "(4.7 deg and 158 mm apart)" in said[0]
    assert [p.position[1] for p in got] == [0.0] * 10 + [0.158] * 10
    assert tfs.counters()["tf.static_changes"] == 1
    stamps = np.round(1.05 + 0.1 * np.arange(19), 6)  # samples between the poses
    smp = Samples(*(np.broadcast_to(np.eye(4), (19, 4, 4)).copy() for _ in range(3)), stamps)
    kept, line = tfs.split(smp)
    assert kept.stamps.tolist() == stamps[10:].tolist()
    assert line.endswith("stream A's poses from t = 2.000 s on use the new value; 10 of the 19 samples (from "
                         "sample 0, t = 1.050 s) are before it (the old value) and are left out: solving with "
                         "the 9 after it")
