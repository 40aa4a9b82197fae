"""Issue 11: the tracker's time offset as a 19th unknown (core.time_offset), its parameters,
its path through the samples (the tracker windows of sync, the store, the pipeline), the
result file, the report, the simulator's comanipulation scenario and the live node."""

from __future__ import annotations

import time

import numpy as np
import pytest

from axbycz_calib.core.errors import DegenerateDataError, InputError
from axbycz_calib.core.lie import exp_so3, invert, make_pose, pose_error, quat_xyzw_from_matrix
from axbycz_calib.core.time_offset import TRACKER_COLS, Windows, calibrate_with_offset, shift_b
from axbycz_calib.sim.paper import TRUTH_TABLE_I, paper_samples

X0, Y0, Z0 = TRUTH_TABLE_I


def _window(Ri, ti, w, v, qw, qv, taus):
    """Tracker window rows [tau, x, y, z, qx, qy, qz, qw] of R(tau) = Ri Exp(tau w + tau^2 qw),
    t(tau) = ti + tau v + tau^2 qv."""
    R = Ri @ exp_so3(taus[:, None] * w + (taus**2)[:, None] * qw)
    t = ti + taus[:, None] * v + (taus**2)[:, None] * qv
    return np.concatenate([taus[:, None], t, quat_xyzw_from_matrix(R)], axis=1)


def _moving_data(m: int, delta: float, seed: int = 3, applied: float = 0.0, uniform: bool = False,
                 scale: float = 1.0):
    """Noise-free samples of a tracker late by `delta`: each sample's tracker window (60 Hz,
    +-0.25 s) follows a random motion (up to ~30 deg/s and 0.2 m/s); the tracker pose at the
    robots' time is that window interpolated at delta - applied, and C closes AXB = YCZ on it."""
    rng = np.random.default_rng(seed)
    d = paper_samples(rng, m, None)
    taus = np.arange(-15, 16) / 60.0
    wins = []
    w0 = rng.uniform(-0.3, 0.3, 3)
    for i in range(m):
        if uniform:  # one body rate for all, no translation rate, no acceleration
            w, v, qw, qv = w0, np.zeros(3), np.zeros(3), np.zeros(3)
        else:
            w, v = scale * rng.uniform(-0.3, 0.3, 3), scale * rng.uniform(-0.12, 0.12, 3)
            qw, qv = scale * rng.uniform(-0.3, 0.3, 3), scale * rng.uniform(-0.2, 0.2, 3)
        wins.append(_window(d.B[i, :3, :3], d.B[i, :3, 3], w, v, qw, qv, taus))
    W = np.stack(wins)
    win = Windows(W, np.full(m, applied), m)
    B = np.stack([make_pose(d.B[i, :3, :3], d.B[i, :3, 3]) for i in range(m)])
    Bt = shift_b(B, win, delta)  # the tracker pose at the robots' time
    C = invert(Y0) @ d.A @ X0 @ Bt @ invert(Z0)
    return d.A, B, C, W, np.full(m, applied), Bt


def test_shift_b_takes_the_window_at_the_robots_time():
    A, B, C, W, d, Bt = _moving_data(20, 0.05)
    win = Windows(W, d, 20)
    assert np.abs(shift_b(B, win, 0.0) - B).max() == 0.0  # B itself, exactly
    # between two window poses: the synchronizer's slerp
    from axbycz_calib.data.sync import interpolate_pose

    k = int(np.searchsorted(W[0, :, 0], 0.05)) - 1
    u = (0.05 - W[0, k, 0]) / (W[0, k + 1, 0] - W[0, k, 0])
    p = interpolate_pose(u, W[0, k, 1:], W[0, k + 1, 1:])
    from axbycz_calib.core.lie import pose_from_pq

    assert np.abs(Bt[0] - pose_from_pq(p[:3], p[3:])).max() < 1e-12
    assert np.abs(Bt - B).max() > 1e-3


@pytest.mark.parametrize("delta", [0.063, -0.0417])
def test_noise_free_moving_data_recover_delta_and_xyz(delta):
    A, B, C, W, d, _ = _moving_data(60, delta)
    res = calibrate_with_offset(A, B, C, W, d, estimate_offset=True, max_offset=0.2)
    to = res.time_offset
    assert to is not None and to.estimated and to.observable
    assert abs(to.value - delta) < 1e-6
    for T, T0 in zip((res.X, res.Y, res.Z), TRUTH_TABLE_I):
        er, et = pose_error(T, T0)
        assert er < 1e-9 and et < 1e-9
    assert res.joint_covariance is not None and res.joint_covariance.shape == (19, 19)
    assert to.grid is not None and to.cost is not None and to.grid.size == to.cost.size
    # the profile's lowest grid point is next to the truth
    assert abs(to.grid[int(np.argmin(to.cost))] - delta) <= 0.02


def test_offset_already_removed_at_the_source_is_accounted_for():
    A, B, C, W, d, _ = _moving_data(60, 0.07, applied=0.05)
    res = calibrate_with_offset(A, B, C, W, d, time_offset=0.05, estimate_offset=True, max_offset=0.2)
    assert abs(res.time_offset.value - 0.07) < 1e-6


def test_static_samples_leave_delta_fixed_and_say_unobservable():
    d = paper_samples(np.random.default_rng(5), 40, None)
    W = np.full((40, 1, TRACKER_COLS), np.nan)  # still-window averages carry no tracker window
    res = calibrate_with_offset(d.A, d.B, d.C, W, None, time_offset=0.031, estimate_offset=True)
    to = res.time_offset
    assert to.value == 0.031 and to.sigma is None and not to.estimated and not to.observable
    assert "unobservable" in to.note
    assert any("unobservable" in w for w in res.warnings)
    for T, T0 in zip((res.X, res.Y, res.Z), TRUTH_TABLE_I):
        assert pose_error(T, T0)[0] < 1e-9


def test_uniform_motion_is_degenerate_in_plain_words():
    # One constant body rate of B for every sample: the shift is a constant right factor
    # of B, which Z absorbs: the offset is not determined.
    A, B, C, W, d, _ = _moving_data(60, 0.0, uniform=True)
    with pytest.raises(DegenerateDataError) as ei:
        calibrate_with_offset(A, B, C, W, d, estimate_offset=True, max_offset=0.2)
    assert "time offset" in str(ei.value) and "faster" in ei.value.advice
    assert "\n" not in str(ei.value)


def test_slow_motion_is_degenerate_in_plain_words():
    # ~1 deg/s and 0.4 mm/s: with the paper's medium noise the offset's 1-sigma is far above
    # 5 % of max_time_offset (10 ms)
    from axbycz_calib.sim.paper import noise_model

    A, B, C, W, d, _ = _moving_data(30, 0.02, scale=0.05)
    with pytest.raises(DegenerateDataError, match="does not determine the tracker's time offset") as ei:
        calibrate_with_offset(A, B, C, W, d, estimate_offset=True, max_offset=0.2, noise=noise_model("medium"))
    assert "move both robots faster" in ei.value.advice
    # the same motion 20x faster determines it
    A, B, C, W, d, _ = _moving_data(30, 0.02)
    res = calibrate_with_offset(A, B, C, W, d, estimate_offset=True, max_offset=0.2, noise=noise_model("medium"))
    assert res.time_offset.sigma < 0.01 and abs(res.time_offset.value - 0.02) < 1e-6


def test_windows_of_wrong_shape_are_refused():
    A, B, C, W, d, _ = _moving_data(10, 0.0)
    with pytest.raises(InputError, match="tracker windows have shape"):
        calibrate_with_offset(A, B, C, W[:, :, :5], d, estimate_offset=True)
    with pytest.raises(InputError, match="tracker offsets"):
        calibrate_with_offset(A, B, C, W, d[:3], estimate_offset=True)


# --- parameters ----------------------------------------------------------------------------

def test_bad_values_of_the_offset_parameters_are_refused_with_their_reason():
    from axbycz_calib.core.errors import CalibrationError
    from axbycz_calib.data.params import Settings, check_change

    s = Settings.from_params({})
    assert (s.time_offset, s.estimate_time_offset, s.max_time_offset) == (0.0, False, 0.2)
    with pytest.raises(CalibrationError, match=r"'time_offset' must be in \[-1, 1\], got 5.0"):
        Settings.from_params({"time_offset": 5.0})
    assert check_change(s, {"max_time_offset": 0.0}) == "'max_time_offset' must be in [0.001, 0.5], got 0.0"
    assert "must be finite" in check_change(s, {"max_time_offset": float("nan")})
    assert "must be a boolean" in check_change(s, {"estimate_time_offset": "yes"})
    assert "cannot change while the node runs" in check_change(s, {"time_offset": 0.01})
    assert check_change(s, {"estimate_time_offset": True}) is None
    why = check_change(s, {"estimate_time_offset": True, "method": "paper"})
    assert "estimate_time_offset needs method 'joint'" in why
    with pytest.raises(CalibrationError, match="estimate_time_offset needs method 'joint'"):
        Settings.from_params({"estimate_time_offset": True, "method": "paper"})


# --- the data path: simulated comanipulation through the pipeline -----------------------

def _feed(pl, settings, streams):
    from axbycz_calib.sim.streams import merge_order

    _, sid, idx = merge_order(streams)
    for i, j in zip(sid, idx):
        key = "ABC"[i]
        a = streams[key]
        pl.add_pose(key, (a.stamp_ns[j] * 1e-9 + settings.start_time, settings.frame_id(key),
                          tuple(a.position[j]), tuple(a.quaternion[j])))


def _comanipulation(delta: float, seed: int = 4, duration: float = 25.0):
    from axbycz_calib.sim.settings import StreamSettings
    from axbycz_calib.sim.streams import generate

    s = StreamSettings(configurations=60, scenario="comanipulation", duration=duration, noise=None,
                       robot_jitter_rot=0.0, robot_jitter_trans=0.0, tracker_jitter_rot=0.0,
                       tracker_jitter_trans=0.0, time_offset=delta, seed=seed)
    return s, generate(s)[1]


def test_continuous_capture_while_moving_estimates_the_offset_and_resume_gives_the_same(tmp_path):
    from axbycz_calib.data.params import Settings
    from axbycz_calib.data.pipeline import Pipeline
    from axbycz_calib.data.store import SampleStore, read_samples_file

    delta = 0.047
    sim, streams = _comanipulation(delta)
    path = tmp_path / "s.jsonl"
    params = {"capture_mode": "continuous", "estimate_time_offset": True, "samples_file": str(path),
              "check_conventions": False, "time_offset": 0.01}
    st = Settings.from_params(params)
    pl = Pipeline(st, SampleStore(path, st.max_samples))
    _feed(pl, sim, streams)
    first = pl.solve().result
    again = pl.solve().result  # ~/calibrate again and again: the same samples, the same answer
    assert again.time_offset.value == first.time_offset.value
    smp = pl.samples()
    assert len(smp) > 40 and smp.tracker is not None and np.all(smp.offsets == 0.01)
    # every window spans the offsets the estimate may try (+-max_time_offset around 10 ms) but
    # the last one's, whose tracker poses after it never came (the fit leaves it out)
    spans = (np.nanmax(smp.tracker[:, :, 0], axis=1) > 0.2) & (np.nanmin(smp.tracker[:, :, 0], axis=1) < -0.2)
    assert spans[:-1].all()
    to = first.time_offset
    assert to.estimated and abs(to.value - delta) < 1e-5, to
    for T, T0 in zip((first.X, first.Y, first.Z), sim.truth):
        er, et = pose_error(T, T0)
        assert er < 1e-4 and et < 1e-4  # noise-free streams: interpolation of 250 Hz robots only
    # the samples file holds all of it: a resumed pipeline (and an offline solve) agree bit for bit
    n_all = len(pl)
    assert n_all == len(smp) and len(pl.store) <= n_all  # a solve counts those still waiting too
    pl.release_waiting()  # what the node does when it stops
    assert len(pl.store) == n_all
    pl.store.close()
    back = read_samples_file(path)
    assert back.tracker.shape == smp.tracker.shape and np.array_equal(back.tracker, smp.tracker, equal_nan=True)
    pl2 = Pipeline(st, SampleStore(path, st.max_samples, resume=True))
    res2 = pl2.solve().result
    pl2.store.close()
    assert res2.time_offset.value == to.value and np.array_equal(res2.X, first.X)
    # the same recording with the offset removed at the source, estimation off
    sim0, streams0 = _comanipulation(0.0)
    st0 = Settings.from_params({**params, "estimate_time_offset": False, "time_offset": 0.0, "samples_file": ""})
    pl0 = Pipeline(st0)
    _feed(pl0, sim0, streams0)
    r0 = pl0.solve().result
    assert r0.time_offset.value == 0.0 and r0.time_offset.sigma is None
    assert pose_error(r0.X, sim.truth[0])[0] < 1e-4


def test_auto_mode_samples_are_static_the_offset_stays_given():
    from axbycz_calib.data.params import Settings
    from axbycz_calib.data.pipeline import Pipeline
    from axbycz_calib.sim.settings import StreamSettings
    from axbycz_calib.sim.streams import generate

    sim = StreamSettings(configurations=14, noise=None, time_offset=0.03, seed=2)
    streams = generate(sim)[1]
    st = Settings.from_params({"estimate_time_offset": True, "time_offset": 0.02, "samples_file": ""})
    pl = Pipeline(st)
    _feed(pl, sim, streams)
    res = pl.solve().result
    assert pl.samples().tracker is None  # still-window averages carry no window
    to = res.time_offset
    assert to.value == 0.02 and not to.estimated and not to.observable and "unobservable" in to.note


def test_result_file_and_summary_line_give_the_offset_with_its_sigma(tmp_path):
    from axbycz_calib.io import result as result_io
    from axbycz_calib.io.result_text import summary_line

    A, B, C, W, d, _ = _moving_data(40, 0.0325)
    res = calibrate_with_offset(A, B, C, W, d, estimate_offset=True)
    rec = result_io.from_calibration(res)
    line = summary_line(rec)
    assert "tracker time offset 32.50 +- " in line and "ms (1-sigma; tracker stamps late by it)" in line
    path = result_io.write_result(tmp_path / "r.yaml", rec)
    doc = result_io.to_dict(result_io.read_result(path))
    to = doc["time_offset"]
    assert abs(to["value_ms"] - 32.5) < 1e-3 and to["sigma_ms"] >= 0 and to["estimated"] and to["observable"]
    assert "measured at t - delta" in to["convention"]
    bad = dict(doc, time_offset={"value_ms": "soon"})
    with pytest.raises(InputError, match="time_offset needs value_ms"):
        result_io.from_dict(bad, "r.yaml")


def test_report_plots_the_cost_against_the_offset(tmp_path):
    pytest.importorskip("matplotlib")
    from axbycz_calib.io import result as result_io
    from axbycz_calib.io.report import write_report

    A, B, C, W, d, _ = _moving_data(40, -0.021)
    res = calibrate_with_offset(A, B, C, W, d, estimate_offset=True)
    plain = calibrate_with_offset(A, B, C, W, d)
    big = write_report(tmp_path / "r.png", A, B, C, res, record=result_io.from_calibration(res))
    small = write_report(tmp_path / "p.png", A, B, C, plain, record=result_io.from_calibration(plain))
    from PIL import Image

    assert Image.open(big).size[1] > Image.open(small).size[1]  # the extra panel


# --- the simulator's comanipulation scenario ---------------------------------------------

def test_comanipulation_scenario_moves_continuously_within_the_speed_limits():
    from axbycz_calib.apps.simulate_args import build_parser, settings_from_args
    from axbycz_calib.core.lie import matrix_from_quat_xyzw, rotation_angle
    from axbycz_calib.sim.paper import PAPER_NOISE
    from axbycz_calib.sim.streams import generate

    s = settings_from_args(build_parser().parse_args(
        ["--scenario", "comanipulation", "--duration", "20", "--configurations", "40", "--seed", "5"]))
    assert s.noise == PAPER_NOISE["high"] and s.tracker_rate == 60.0
    assert 0.0 < abs(s.time_offset) <= 0.08  # drawn from the seed
    ideal = settings_from_args(build_parser().parse_args(
        ["--scenario", "comanipulation", "--duration", "20", "--configurations", "40", "--seed", "5", "--ideal"]))
    plan, streams, _ = generate(ideal)
    assert abs(plan.duration - 20.0) < 1e-9
    for key in ("A", "C"):
        a = streams[key]
        dt = np.diff(a.true_time)
        v = np.linalg.norm(np.diff(a.position, axis=0), axis=1) / dt
        R = matrix_from_quat_xyzw(a.quaternion)
        w = rotation_angle(np.swapaxes(R[:-1], 1, 2) @ R[1:]) / dt
        assert v.max() <= 0.2 * 1.01 and np.degrees(w.max()) <= 30.0 * 1.01, (key, v.max(), np.degrees(w.max()))
        # no dwell: away from the two ends (spline at rest there) the flange never stands still
        inner = (a.true_time[1:] > 1.0) & (a.true_time[1:] < 19.0)
        assert (np.maximum(v / 0.2, np.degrees(w) / 30.0)[inner] > 0.02).all()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--scenario", "dance"])


# --- the live node (real rclpy over DDS) --------------------------------------------------

@pytest.mark.ros
def test_live_node_answers_the_offset_with_its_sigma_and_equals_the_replay(tmp_path, ros_env):
    """`axbycz_simulate --live --scenario comanipulation` -> the node (continuous, estimating),
    ~/calibrate twice while and after it runs, then `axbycz_offline` on the recorded bag."""
    import subprocess
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import ros_helpers

    from axbycz_calib.io import result as result_io
    from axbycz_calib.sim.settings import comanipulation_offset

    env = dict(ros_env, PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    ns = "t_offset"
    params = {"capture_mode": "continuous", "estimate_time_offset": True, "use_sim_time": True,
              "check_conventions": False, "qos_depth": 5000, "publish_tf": False,
              "samples_file": str(tmp_path / "live.jsonl"), "output_file": str(tmp_path / "live.yaml")}
    node = ros_helpers.start_node(tmp_path, params, env, namespace=ns)
    svc = f"/{ns}/axbycz_calibration/calibrate"
    with ros_helpers.RosClient("t_offset_client") as client:
        try:
            client.wait_for_service(svc, proc=node)
            sim = ros_helpers.Proc([sys.executable, "-m", "axbycz_calib.apps.simulate", "--live", "--clock",
                    "--rate", "2",
                          "--scenario", "comanipulation", "--duration", "24", "--configurations", "40",
                          "--seed", "3", "--record", str(tmp_path / "live.mcap"), "--wait-subscribers", "1",
                          "--qos-depth", "5000", "--quiet"], tmp_path / "sim.log", env, cwd=tmp_path)
            # while collecting (the node has written a few samples): callable again and again
            samples, until = tmp_path / "live.jsonl", time.monotonic() + 120
            while (sim.p.poll() is None and time.monotonic() < until
                   and (not samples.exists() or samples.read_text().count('"index"') < 5)):
                client.spin(0.2)
            assert samples.exists() and samples.read_text().count('"index"') >= 5, sim.log()
            early = client.call(svc)
            end = time.monotonic() + 180
            while sim.p.poll() is None and time.monotonic() < end:
                client.spin(0.2)
            assert sim.wait(10) == 0, sim.log()
            # the node may still be working through its queue: the offline replay of the
            # recorded bag says how many samples there are; wait until the node has them
            r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.offline", str(tmp_path / "live.mcap"),
                                "--quiet", "--params", str(tmp_path / "node_params.yaml"), "--samples",
                                str(tmp_path / "off.jsonl"), "--output", str(tmp_path / "off.yaml")],
                               capture_output=True, text=True, env=env, timeout=300)
            assert r.returncode == 0, r.stdout + r.stderr
            n_off = (tmp_path / "off.jsonl").read_text().count('"index"')
            until = time.monotonic() + 240
            # (the last one or two wait in the node for the tracker poses after them)
            while samples.read_text().count('"index"') < n_off - 2 and time.monotonic() < until:
                client.spin(0.2)
            ok, message = client.call(svc)
        finally:
            node.stop()
    assert early[0] or "too few samples" in early[1], early
    assert ok, message
    delta = comanipulation_offset(3)
    assert "tracker time offset " in message and " ms (1-sigma; tracker stamps late by it)" in message
    live = result_io.read_result(tmp_path / "live.yaml")
    to = live.time_offset
    assert to["estimated"] and abs(to["value"] - delta) < 5 * to["sigma"] and to["sigma"] < 1e-3, (to, delta)
    off = result_io.read_result(tmp_path / "off.yaml")
    assert off.time_offset == to
    for k in "XYZ":
        assert np.array_equal(off.transforms[k].matrix, live.transforms[k].matrix)


def test_offline_replay_of_a_comanipulation_bag_estimates_the_offset(tmp_path):
    """`axbycz_simulate --scenario comanipulation` writes a real bag, `axbycz_offline
    --capture-mode continuous --set estimate_time_offset=true` replays it."""
    import subprocess
    import sys

    from axbycz_calib.io import result as result_io

    bag = tmp_path / "comanip"
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--scenario", "comanipulation",
                        "--duration", "20", "--configurations", "40", "--seed", "2", "--time-offset", "0.0375",
                        "--out", str(bag), "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.offline", str(bag), "--capture-mode", "continuous",
                        "--set", "estimate_time_offset=true", "--output", str(tmp_path / "r.yaml")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Tracker time offset (stamps late by it): " in r.stdout and "(1-sigma, estimated)" in r.stdout
    to = result_io.read_result(tmp_path / "r.yaml").time_offset
    assert abs(to["value"] - 0.0375) < 4 * to["sigma"] and to["sigma"] < 1e-3, to


# --- equivariance and an honest sigma on correlated samples ------------------------------

def _offset_of(sim, streams) -> tuple[float, float]:
    from axbycz_calib.apps import bench_offset as bo
    from axbycz_calib.data.pipeline import Pipeline

    pl = Pipeline(bo.settings_for())
    bo.feed(pl, sim, streams)
    to = pl.solve().result.time_offset
    return to.value, to.sigma


def test_a_shift_of_the_tracker_stamps_shifts_the_estimate_by_as_much():
    # The same recording (robots' errors smooth along the motion, high noise, the marker
    # leaving the view now and then) with the tracker's stamps 45 ms later: the samples'
    # moments must not follow the tracker's stream, so the estimate moves by 45 ms to
    # 1 us (the goal is 0.1 ms; with samples at the tracker's stamps this one missed 45 ms by
    # 18 us, others by 60 us).
    from axbycz_calib.apps.bench_offset import session, shifted

    sim, streams = session(2, 30.0, "continuous")
    d0, _ = _offset_of(*shifted(sim, streams, 0.0))
    d45, _ = _offset_of(*shifted(sim, streams, 0.045))
    assert abs((d45 - d0) - 0.045) < 1e-6, (d0, d45, (d45 - d0) - 0.045)


def test_a_shift_of_the_tracker_stamps_across_its_dropouts_shifts_the_estimate_by_as_much():
    # Moves between dwells, the marker out of the tracker's view for about a second in most
    # moves: where the tracker's stream stops and resumes moves with its stamps, and that
    # must move no sample's moment nor choose which samples the fit keeps. With the
    # triplets dropped where the tracker had no pose at the robot's stamp this recording's
    # estimate missed the -80 ms shift by 0.24 ms (the goal is 0.1 ms).
    from axbycz_calib.apps.bench_offset import session, shifted

    sim, streams = session(0, 30.0, "dwell")
    d0, _ = _offset_of(*shifted(sim, streams, 0.0))
    d80, _ = _offset_of(*shifted(sim, streams, -0.080))
    assert abs((d80 - d0) + 0.080) < 1e-5, (d0, d80, (d80 - d0) + 0.080)


def test_the_synchronizer_holds_the_tracker_across_a_dropout_at_every_robot_stamp():
    # A robot as reference with the tracker held: every robot stamp gives a triplet, B the
    # tracker's nearest pose while two lie within the hold, else NO_POSE (never a sample).
    from axbycz_calib.data.sync import NO_POSE, Synchronizer

    sync = Synchronizer("A", 0.0, 0.01)
    sync.tracker_hold = 0.25
    p = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    ta = [k / 200.0 for k in range(800)]
    tb = [k / 60.0 for k in range(240) if not 1.0 <= k / 60.0 < 2.5]  # out of view 1.0-2.5 s
    msgs = sorted([(t, 0) for t in ta] + [(t, 2) for t in ta] + [(t, 1) for t in tb])
    out = [tr for t, i in msgs for tr in sync.add(i, t, p)] + sync.flush()
    assert [tr.stamp for tr in out] == [t for t in ta if t >= tb[0]]
    gap = [tr for tr in out if 1.0 < tr.stamp < 2.5]
    none = [tr.stamp for tr in gap if tr.B is NO_POSE]
    # two poses within 0.25 s up to 0.967 + 0.25 s and from 2.517 - 0.25 s
    assert none and min(none) > 1.2 and max(none) < 2.3, (min(none), max(none))
    assert {tr.B for tr in out if tr.stamp not in none} == {p}


def _dense_samples(seed: int, duration: float, every: float):
    """Samples every `every` s of a comanipulation recording with kinematic robot errors:
    A at its own stamps, C and B interpolated there by the synchronizer's rule, B's window
    of tracker poses within +-0.25 s (a Python loop: test data, not a hot path)."""
    from axbycz_calib.data.sync import window_lookup
    from axbycz_calib.sim.paper import PAPER_NOISE
    from axbycz_calib.sim.settings import StreamSettings
    from axbycz_calib.sim.streams import generate

    delta = 0.03
    s = StreamSettings(configurations=int(duration) + 10, scenario="comanipulation", duration=duration,
                       noise=PAPER_NOISE["high"], robot_rate=200.0, robot_error="kinematic", time_offset=delta,
                       seed=seed)
    st = generate(s)[1]
    pose7 = {k: np.concatenate([st[k].position, st[k].quaternion], axis=1) for k in "ABC"}
    ts = {k: (st[k].stamp_ns * 1e-9).tolist() for k in "ABC"}
    ps = {k: [tuple(p) for p in pose7[k].tolist()] for k in "ABC"}
    A, B, C, W = [], [], [], []
    step = max(1, int(round(every * s.robot_rate)))
    tb = np.asarray(ts["B"])
    for j in range(step, len(ts["A"]) - step, step):
        t = ts["A"][j]
        c, b = window_lookup(ts["C"], ps["C"], t, 0.03, 0.0), window_lookup(ts["B"], ps["B"], t, 0.05, 0.0)
        k0, k1 = np.searchsorted(tb, [t - 0.25, t + 0.25])
        if c is None or b is None or k1 - k0 < 25 or np.diff(tb[k0:k1]).max() > 0.05:
            continue
        A.append(make_pose(_rot(pose7["A"][j]), pose7["A"][j][:3]))
        C.append(make_pose(_rot(c), c[:3]))
        B.append(make_pose(_rot(b), b[:3]))
        W.append(np.column_stack([tb[k0:k1] - t, pose7["B"][k0:k1]]))
    from axbycz_calib.core.time_offset import stack_windows

    return np.array(A), np.array(B), np.array(C), stack_windows(W), delta


def _rot(p):
    from axbycz_calib.core.lie import matrix_from_quat_xyzw

    return matrix_from_quat_xyzw(np.asarray(p[3:7], dtype=float))


def test_the_offsets_sigma_covers_its_error_on_correlated_samples():
    # Samples every 0.1 s of one smooth motion whose robot errors are a smooth function of
    # the joints: neighbours share their errors. Over 16 recordings the truth must lie
    # within 3 reported sigmas in at least 14 (a sigma 5x too small covers ~45 % of them;
    # the independent-sample figure, without the correlation, covered 11 of 16).
    # The warning that a 1-sigma is rough tells recordings apart: not said for most of these
    # (said for 5 of 16: 24 s of one motion hold about 10 independent looks at the offset).
    inside, rough = [], []
    for seed in range(16):
        A, B, C, W, delta = _dense_samples(seed, 24.0, 0.1)
        to = calibrate_with_offset(A, B, C, W, estimate_offset=True, max_offset=0.1).time_offset
        inside.append(abs(to.value - delta) <= 3.0 * to.sigma)
        rough.append("rough figure" in to.note)
    assert sum(inside) >= 14, inside
    assert sum(rough) <= 7, rough


def test_a_short_motion_covers_its_error_or_says_its_sigma_is_rough():
    # 8 s of one smooth motion (samples every 0.1 s, robot errors a smooth function of the
    # joints): a few independent looks at the offset only, so the sandwich is short and
    # uncertain itself. With its small-sample terms the truth lies within 3 reported sigmas
    # in 21 of 24 (without them 17 of 24); and where the data cannot pin the offset down
    # that well (a sandwich of fewer than 10 degrees of freedom) the result says so: every
    # recording here is within 3 sigma or carries the warning that its 1-sigma is rough
    # (without it, 5 of the 7 outside said nothing).
    inside, said = [], []
    for seed in range(24):
        A, B, C, W, delta = _dense_samples(seed, 8.0, 0.1)
        res = calibrate_with_offset(A, B, C, W, estimate_offset=True, max_offset=0.1)
        to = res.time_offset
        inside.append(abs(to.value - delta) <= 3.0 * to.sigma)
        said.append("rough figure" in to.note and any("rough figure" in w for w in res.warnings))
    assert sum(inside) >= 20, inside
    assert all(i or s for i, s in zip(inside, said)), list(zip(inside, said))
