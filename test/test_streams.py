"""Tests of the time-series simulator (sim.streams, sim.recording, sim.truth) and its MCAP output.

Real bags written by rosbags and read back by rosbags' AnyReader (and the independent
``mcap`` reader for the on-disk message order); no fakes.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import log_so3, pose_from_pq, rotation_angle
from axbycz_calib.core.residuals import b_from, residuals
from axbycz_calib.io import bag_writer, result
from axbycz_calib.io.cdr import encode_pose_stamped_array
from axbycz_calib.sim import streams as st
from axbycz_calib.sim.paper import PAPER_NOISE, TRUTH_TABLE_I, ViewLimits, in_view, sample_joint_pairs
from axbycz_calib.sim.puma import puma560_fk
from axbycz_calib.sim.recording import write_bag
from axbycz_calib.sim.settings import StreamSettings
from axbycz_calib.sim.truth import load_truth, write_truth

IDEAL = {"noise": None, "robot_jitter_rot": 0.0, "robot_jitter_trans": 0.0,
         "tracker_jitter_rot": 0.0, "tracker_jitter_trans": 0.0}
FAST = {"move_time": 0.6, "settle_time": 0.3, "dwell_time": 0.6, "max_joint_speed": 20.0}


def _read(path: Path) -> dict[str, list]:
    """topic -> list of (log_ns, stamp_ns, frame_id, position (3,), quaternion (4,), raw bytes)."""
    out: dict[str, list] = {}
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, log_ns, raw in reader.messages():
            assert conn.msgtype == "geometry_msgs/msg/PoseStamped"
            m = reader.deserialize(raw, conn.msgtype)
            p, o = m.pose.position, m.pose.orientation
            out.setdefault(conn.topic, []).append(
                (log_ns, m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, m.header.frame_id,
                 np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]), bytes(raw)))
    return out


def _poses(rows: list) -> np.ndarray:
    return pose_from_pq(np.array([r[3] for r in rows]), np.array([r[4] for r in rows]))


def _stamps(rows: list) -> np.ndarray:
    return np.array([r[1] for r in rows], dtype=np.int64)


def _in_dwell(rows: list, start_ns: int, window: tuple[float, float], offset: float = 0.0) -> list:
    t = (_stamps(rows) - start_ns) / 1e9 - offset
    return [r for r, ti in zip(rows, t) if window[0] <= ti < window[1]]


@pytest.fixture(scope="module")
def ideal_bag(tmp_path_factory):
    """A noise-free bag (6 configurations) with its plan."""
    path = tmp_path_factory.mktemp("ideal") / "ideal.mcap"
    s = StreamSettings(configurations=6, seed=3, **IDEAL, **FAST)
    plan, summary = write_bag(path, s)
    return path, plan, summary, _read(path)


def test_cdr_is_byte_identical_to_rosbags():
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    rng = np.random.default_rng(0)
    for fid in ["", "a", "ab", "eye", "tracker", "sensor_base", "marker_flange_xyz"]:
        n = 5
        stamps = rng.integers(0, 2**31 - 1, n) * 1_000_000_000 + rng.integers(0, 1_000_000_000, n)
        pos = rng.normal(size=(n, 3))
        quat = rng.normal(size=(n, 4))
        buf = encode_pose_stamped_array(stamps, fid, pos, quat)
        for i in range(n):
            sec, nsec = divmod(int(stamps[i]), 1_000_000_000)
            msg = T["geometry_msgs/msg/PoseStamped"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                                frame_id=fid),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=pos[i, 0], y=pos[i, 1], z=pos[i, 2]),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=quat[i, 0], y=quat[i, 1], z=quat[i, 2],
                                                                  w=quat[i, 3])))
            assert buf[i].tobytes() == bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped")), fid


def test_counts_rates_stamps_and_frames(ideal_bag):
    path, plan, summary, msgs = ideal_bag
    s = plan.settings
    topics = s.topics
    assert set(msgs) == {topics["A"], topics["B"], topics["C"]}
    T = plan.duration
    # Every robot sample instant (i + phase) / rate in [0, T) is published exactly once.
    expect_a = math.ceil(T * s.robot_rate - 0.0)
    expect_c = math.ceil(T * s.robot_rate - 0.5)
    expect_b_instants = math.ceil(T * s.tracker_rate - 0.25)
    assert len(msgs[topics["A"]]) == expect_a == summary.messages["A"]
    assert len(msgs[topics["C"]]) == expect_c == summary.messages["C"]
    assert summary.tracker_samples == expect_b_instants
    assert len(msgs[topics["B"]]) == expect_b_instants - summary.lost_out_of_view - summary.lost_dropout
    assert summary.lost_dropout == 0
    start_ns = int(round(s.start_time * 1e9))
    for key, rate, phase in (("A", s.robot_rate, 0.0), ("C", s.robot_rate, 0.5), ("B", s.tracker_rate, 0.25)):
        rows = msgs[topics[key]]
        stamps = _stamps(rows)
        assert np.all(np.diff(stamps) > 0), key
        assert {r[2] for r in rows} == {s.frame_id(key)}
        # Stamps sit on the stream's own clock: (i + phase) / rate.
        k = (stamps - start_ns) / 1e9 * rate - phase
        assert np.abs(k - np.rint(k)).max() < 1e-5, key
        if key != "B":
            assert np.all(np.diff(np.rint(k)) == 1), key  # no gap: robots never drop
    assert [r[2] for r in msgs[topics["B"]]][0] == "tracker"  # the node's default eye_frame


def test_noise_free_dwell_poses_close_the_loop(ideal_bag):
    path, plan, summary, msgs = ideal_bag
    s = plan.settings
    X, Y, Z = TRUTH_TABLE_I
    start_ns = int(round(s.start_time * 1e9))
    d0, d1 = plan.dwell_window(np.arange(plan.n))
    for k in range(plan.n):
        got = {key: _poses(_in_dwell(msgs[s.topics[key]], start_ns, (d0[k], d1[k]))) for key in "ABC"}
        assert len(got["A"]) == pytest.approx(s.dwell_time * s.robot_rate, abs=1)
        assert len(got["B"]) == pytest.approx(s.dwell_time * s.tracker_rate, abs=1)
        A, B, C = got["A"][0], got["B"], got["C"][0]
        # Still: every pose of the dwell is the same; A X B = Y C Z to rounding.
        assert np.abs(got["A"] - A).max() < 1e-12 and np.abs(got["C"] - C).max() < 1e-12
        err = np.abs(A @ X @ B - Y @ C @ Z).max()
        assert err < 1e-9, (k, err)


def test_truth_file_round_trip_and_configurations(ideal_bag, tmp_path):
    path, plan, summary, msgs = ideal_bag
    truth = tmp_path / "t.yaml"
    write_truth(truth, plan, {"note": "x"}, source_bag=str(path))
    X, Y, Z = load_truth(truth)
    for got, want in zip((X, Y, Z), TRUTH_TABLE_I):
        assert np.abs(got - want).max() < 1e-12
    rec = result.read_result(truth)
    assert rec.source == "simulation truth"
    assert (rec.transforms["X"].parent, rec.transforms["X"].child) == ("sensor_hand", "tracker")
    assert (rec.transforms["Y"].parent, rec.transforms["Y"].child) == ("sensor_base", "marker_base")
    assert (rec.transforms["Z"].parent, rec.transforms["Z"].child) == ("marker_flange", "marker")
    cfg = rec.extra["configurations"]
    assert len(cfg["A_true"]) == plan.n
    # The recorded true A of each configuration is what the bag shows during its dwell.
    s = plan.settings
    start_ns = int(round(s.start_time * 1e9))
    for k in (0, plan.n - 1):
        rows = _in_dwell(msgs[s.topics["A"]], start_ns, tuple(cfg["dwell"][k]))
        a = np.array(cfg["A_true"][k])
        assert np.abs(rows[0][3] - a[:3]).max() < 1e-12
        assert abs(abs(np.dot(rows[0][4], a[3:])) - 1) < 1e-12
    assert rec.extra["simulator"]["seed"] == 3
    assert rec.extra["simulator"]["noise"]["level"] == "none"


def test_custom_truth_is_used(tmp_path):
    q = np.array([0.1, 0.2, 0.3, 0.9])
    X = pose_from_pq(np.array([0.01, -0.02, 0.15]), q / np.linalg.norm(q))
    truth = (X, TRUTH_TABLE_I[1], TRUTH_TABLE_I[2])
    s = StreamSettings(configurations=2, seed=1, truth=truth, **IDEAL, **FAST)
    plan, streams, _ = st.generate(s)
    d0, d1 = plan.dwell_window(1)
    pick = {k: (v.true_time >= d0) & (v.true_time < d1) for k, v in streams.items()}
    A, B, C = (pose_from_pq(streams[k].position[pick[k]][0], streams[k].quaternion[pick[k]][0]) for k in "ABC")
    assert np.abs(A @ X @ B - truth[1] @ C @ truth[2]).max() < 1e-9
    path = tmp_path / "t.json"
    write_truth(tmp_path / "t.yaml", plan)
    # JSON is YAML: a truth file converted to JSON loads the same.
    path.write_text(json.dumps(yaml.safe_load((tmp_path / "t.yaml").read_text())))
    assert np.abs(load_truth(path)[0] - X).max() < 1e-12


def test_noise_is_per_configuration_and_at_the_injected_level():
    # Same seed with and without noise: the same configurations (draw order), so the
    # difference is exactly the injected error.
    base = dict(configurations=40, seed=11, **FAST)
    lv = PAPER_NOISE["high"]
    plan0, clean, _ = st.generate(StreamSettings(**base, **IDEAL))
    plan1, noisy, _ = st.generate(StreamSettings(**base, noise=lv))
    assert np.array_equal(plan0.q["A"], plan1.q["A"])
    s = plan1.settings
    d0, d1 = plan1.dwell_window(np.arange(plan1.n))
    for key, amp_r, amp_t, jit_r in (("A", lv.rot_a, lv.trans_a, s.robot_jitter_rot),
                                     ("B", lv.rot_b, lv.trans_b, s.tracker_jitter_rot),
                                     ("C", lv.rot_c, lv.trans_c, s.robot_jitter_rot)):
        mean_rot, mean_trans, spread = [], [], []
        for k in range(plan1.n):
            m0 = (clean[key].true_time >= d0[k]) & (clean[key].true_time < d1[k])
            m1 = (noisy[key].true_time >= d0[k]) & (noisy[key].true_time < d1[k])
            assert np.array_equal(clean[key].true_time[m0], noisy[key].true_time[m1])
            T0 = pose_from_pq(clean[key].position[m0], clean[key].quaternion[m0])
            T1 = pose_from_pq(noisy[key].position[m1], noisy[key].quaternion[m1])
            # Error in the paper's form: R_noisy = R Exp(w) (eq. 67), t_noisy = t + v (eq. 68).
            Rerr = np.swapaxes(T0[:, :3, :3], 1, 2) @ T1[:, :3, :3]
            w = log_so3(Rerr)
            v = T1[:, :3, 3] - T0[:, :3, 3]
            # The error of a still window averages to the configuration's error, not to zero.
            mean_rot.append(np.linalg.norm(w.mean(axis=0)))
            mean_trans.append(np.linalg.norm(v.mean(axis=0)))
            spread.append(np.std(w - w.mean(axis=0), axis=0).max())
        mean_rot, mean_trans = np.array(mean_rot), np.array(mean_trans)
        # Table II: angle ~ U(0, amp) => RMS amp / sqrt(3); bounded by amp (+ averaged jitter).
        assert mean_rot.max() <= amp_r * 1.02, key
        assert mean_trans.max() <= amp_t * 1.02, key
        assert 0.4 * amp_r < np.sqrt(np.mean(mean_rot**2)) < 0.75 * amp_r, key
        assert 0.4 * amp_t < np.sqrt(np.mean(mean_trans**2)) < 0.75 * amp_t, key
        # Within a dwell only the per-message jitter varies.
        assert max(spread) < 1.5 * jit_r, key


def test_dwell_closure_residual_matches_noise_level():
    lv = PAPER_NOISE["medium"]
    s = StreamSettings(configurations=20, seed=5, noise=lv, **FAST)
    plan, S, _ = st.generate(s)
    X, Y, Z = TRUTH_TABLE_I
    d0, d1 = plan.dwell_window(np.arange(plan.n))
    rot = []
    for k in range(plan.n):
        T = {}
        for key in "ABC":
            m = (S[key].true_time >= d0[k]) & (S[key].true_time < d1[k])
            T[key] = pose_from_pq(S[key].position[m][0], S[key].quaternion[m][0])
        rot.append(float(residuals(T["A"][None], T["B"][None], T["C"][None], X, Y, Z)[0][0]))
    rot = np.array(rot)
    bound = lv.rot_a + lv.rot_b + lv.rot_c + 6 * (2 * s.robot_jitter_rot + s.tracker_jitter_rot)
    assert rot.max() <= bound
    assert rot.mean() > 0.2 * (lv.rot_b)  # noise is really there


def test_time_offset_and_stamp_jitter(tmp_path):
    s = StreamSettings(configurations=3, seed=2, time_offset=0.05, stamp_jitter=0.002, **IDEAL, **FAST)
    plan, S, _ = st.generate(s)
    B = S["B"]
    d = B.stamp_ns / 1e9 - B.true_time
    assert abs(np.mean(d) - 0.05) < 0.0005
    assert 0.0015 < np.std(d) < 0.0025
    assert np.abs(d - 0.05).max() <= 0.45 / s.tracker_rate + 1e-9
    assert np.all(np.diff(B.stamp_ns) > 0)
    assert np.all(B.log_ns >= B.stamp_ns)  # never published before its stamp
    # Robot stamps are exact.
    assert np.abs(S["A"].stamp_ns / 1e9 - S["A"].true_time).max() < 1e-9


def test_carry_over_keeps_log_order_across_blocks(tmp_path):
    from mcap.reader import make_reader

    # 70 configurations = 3 blocks; a 0.3 s offset publishes tracker messages after a block's end.
    s = StreamSettings(configurations=70, seed=4, robot_rate=20.0, tracker_rate=15.0, time_offset=0.3,
                          **IDEAL, **FAST)
    path = tmp_path / "o.mcap"
    plan, summary = write_bag(path, s)
    _, S, counts = st.generate(s)
    assert summary.messages == {k: len(S[k]) for k in "ABC"}
    logs = []
    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(log_time_order=False):
            logs.append(message.log_time)
    assert len(logs) == summary.total
    assert np.all(np.diff(np.array(logs)) >= 0)


def test_dropouts_independent_and_bursts():
    s = StreamSettings(configurations=30, seed=6, dropout=0.4, **IDEAL, **FAST)
    _, _, c = st.generate(s)
    visible = c["tracker_samples"] - c["lost_out_of_view"]
    assert abs(c["lost_dropout"] / visible - 0.4) < 0.03
    s = replace(s, dropout_burst=0.3, configurations=60)
    plan, S, c = st.generate(s)
    visible = c["tracker_samples"] - c["lost_out_of_view"]
    assert abs(c["lost_dropout"] / visible - 0.4) < 0.1
    # Bursts: gaps between published tracker instants are long (mean lost span ~0.3 s),
    # not single missing samples.
    i = np.rint(S["B"].true_time * s.tracker_rate - 0.25).astype(int)
    gaps = np.diff(i) - 1
    gaps = gaps[gaps > 0]
    assert np.mean(gaps) / s.tracker_rate > 0.15


def test_outlier_configurations():
    base = dict(configurations=20, seed=8, **IDEAL, **FAST)
    plan0, clean, _ = st.generate(StreamSettings(**base))
    plan1, dirty, c = st.generate(StreamSettings(**base, outliers=0.25))
    assert plan1.outlier.sum() == 5
    d0, d1 = plan1.dwell_window(np.arange(plan1.n))
    for k in range(plan1.n):
        m0 = (clean["B"].true_time >= d0[k]) & (clean["B"].true_time < d1[k])
        m1 = (dirty["B"].true_time >= d0[k]) & (dirty["B"].true_time < d1[k])
        T0 = pose_from_pq(clean["B"].position[m0], clean["B"].quaternion[m0])
        T1 = pose_from_pq(dirty["B"].position[m1], dirty["B"].quaternion[m1])
        ang = rotation_angle(np.swapaxes(T0[:, :3, :3], 1, 2) @ T1[:, :3, :3])
        dt = np.linalg.norm(T1[:, :3, 3] - T0[:, :3, 3], axis=1)
        if plan1.outlier[k]:
            assert ang.min() >= math.radians(3.0) - 1e-9 and dt.min() >= 0.015 - 1e-9
            assert np.ptp(ang) < 1e-9  # constant over the dwell, like a real mis-detection
        else:
            assert ang.max() < 1e-9 and dt.max() < 1e-9
    assert c["outlier_messages"] > 0


def test_deterministic_by_seed_and_blocks_match_generate(tmp_path):
    s = StreamSettings(configurations=40, seed=9, dropout=0.2, spikes=0.01, **FAST)
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    write_bag(a, s)
    write_bag(b, s)
    write_bag(c, replace(s, seed=10))
    ra, rb, rc = _read(a), _read(b), _read(c)
    for topic in ra:
        assert [r[5] for r in ra[topic]] == [r[5] for r in rb[topic]]
    assert [r[5] for r in ra[s.topics["A"]]] != [r[5] for r in rc[s.topics["A"]]]
    # The in-memory generator yields the very messages the bag holds.
    _, S, _ = st.generate(s)
    assert np.array_equal(_stamps(ra[s.topics["B"]]), S["B"].stamp_ns + int(s.start_time * 1e9))


def test_max_messages_and_other_storages(tmp_path):
    s = StreamSettings(configurations=5, seed=1, max_messages=1234, **FAST)
    plan, summary = write_bag(tmp_path / "m.mcap", s)
    assert summary.total == 1234 and summary.truncated
    assert sum(len(v) for v in _read(tmp_path / "m.mcap").values()) == 1234
    s = replace(s, max_messages=None, configurations=2)
    _, sd = write_bag(tmp_path / "s.db3", s)
    _, dd = write_bag(tmp_path / "dirbag", s)
    assert (tmp_path / "dirbag" / "metadata.yaml").exists()
    a, b = _read(tmp_path / "s.db3"), _read(tmp_path / "dirbag")
    for topic in a:
        assert [r[5] for r in a[topic]] == [r[5] for r in b[topic]]
    assert sd.total == dd.total == sum(len(v) for v in a.values())


def test_existing_output_refused_and_nothing_left_on_error(tmp_path):
    s = StreamSettings(configurations=2, seed=1, **FAST)
    write_bag(tmp_path / "x.mcap", s)
    with pytest.raises(InputError, match="exists already"):
        write_bag(tmp_path / "x.mcap", s)
    with pytest.raises(InputError, match="dropout"):
        write_bag(tmp_path / "y.mcap", replace(s, dropout=1.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.mcap"]


def test_view_rejection_and_unreachable_view():
    s = StreamSettings(configurations=10, seed=1, **IDEAL, **FAST)
    plan = st.make_plan(s)
    B = b_from(puma560_fk(plan.q["A"]), puma560_fk(plan.q["C"]), *TRUTH_TABLE_I)
    assert in_view(B, s.view).all()
    p = B[:, :3, 3]
    r = np.linalg.norm(p, axis=1)
    assert np.all(np.degrees(np.arccos(p[:, 2] / r)) <= 45.0 + 1e-9)
    with pytest.raises(InputError, match="view"):
        sample_joint_pairs(np.random.default_rng(0), 5, TRUTH_TABLE_I,
                              ViewLimits(fov_deg=1.0, min_range=2.9, max_range=2.9001), max_draws=4096)


def test_bulk_writer_reproduces_rosbags_writer_byte_for_byte(tmp_path):
    # Several MCAP chunks (1 MiB each) and two blocks with carried-over tracker messages.
    s = StreamSettings(configurations=40, seed=12, robot_rate=500.0, dropout=0.3, time_offset=0.05, **FAST)
    (tmp_path / "bulk").mkdir()
    (tmp_path / "ref").mkdir()
    _, a = write_bag(tmp_path / "bulk" / "sim.mcap", s, bulk=True)
    _, b = write_bag(tmp_path / "ref" / "sim.mcap", s, bulk=False)
    assert a.bytes > 4 * 2**20
    assert (tmp_path / "bulk" / "sim.mcap").read_bytes() == (tmp_path / "ref" / "sim.mcap").read_bytes()


def test_other_rosbags_version_falls_back_to_the_public_writer(tmp_path, monkeypatch):
    # The fast path patches private rosbags internals: on any rosbags release but the one
    # it was written against, every message goes through the public Writer.write instead.
    s = StreamSettings(configurations=40, seed=12, robot_rate=500.0, dropout=0.3, time_offset=0.05, **FAST)
    if bag_writer.ROSBAGS_VERSION == bag_writer.FAST_PATH_ROSBAGS:
        with bag_writer.BagWriter(tmp_path / "probe_fast.mcap") as w:
            assert w.fast
    _, fast = write_bag(tmp_path / "fast" / "sim.mcap", s)
    monkeypatch.setattr(bag_writer, "ROSBAGS_VERSION", "0.12.0")
    with bag_writer.BagWriter(tmp_path / "probe_public.mcap") as w:
        assert not w.fast

    def no_fast_path(*args, **kwargs):
        raise AssertionError("fast path used on another rosbags version")

    monkeypatch.setattr(bag_writer, "_fast_close_chunk", no_fast_path)
    _, public = write_bag(tmp_path / "public" / "sim.mcap", s)
    assert public.messages == fast.messages and fast.bytes > 2**20  # more than one chunk

    def rows(path):
        return {topic: [(log, stamp, frame, p.tolist(), q.tolist(), raw) for log, stamp, frame, p, q, raw in msgs]
                for topic, msgs in _read(path).items()}

    assert rows(public.path) == rows(fast.path)
