"""`axbycz_offline` as a user runs it (a subprocess) on real bags: a simulated recording
gives back the simulator's truth within the accuracy expected for its noise and sample
count; the same messages written by another writer or stored in sqlite3 give the same
samples and the same X, Y, Z; every bad input gives its one-line error and exit code."""

from __future__ import annotations

import json
import math
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from axbycz_calib.core.lie import exp_so3, invert, make_pose, pose_error, pq_from_pose
from axbycz_calib.core.residuals import b_from, fisher_covariance
from axbycz_calib.data.msgs import pose_input_from_msg
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.io import result as result_mod
from axbycz_calib.io import result_text
from axbycz_calib.io.bag import PoseBagReader
from axbycz_calib.io.bag_writer import BagWriter, write_tf_static
from axbycz_calib.io.compare import compare
from axbycz_calib.sim.paper import TRUTH_TABLE_I, noise_model

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_bag  # the independent writer (mcap + mcap_ros2) and its hand-typed msg definition

TOPICS = {"A": "/sensor_robot/flange_pose", "B": "/tracker/marker_pose", "C": "/marker_robot/flange_pose"}
CONFIGS = 16
SEED = 5


def run_cli(*args, cwd=None, timeout=300):
    """The CLI as a user runs it; returns (exit code, stdout, stderr)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("AXBYCZ_DEBUG", None)
    p = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.offline", *map(str, args)], capture_output=True,
                       text=True, cwd=cwd, env=env, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def error_line(stderr: str) -> str:
    """The single error line (and no traceback) the CLI promises."""
    assert "Traceback" not in stderr, stderr
    errors = [ln for ln in stderr.splitlines() if ln.startswith("axbycz_offline: error:")]
    assert len(errors) == 1, stderr
    return errors[0]


def _samples_file(path: Path) -> list[dict]:
    lines = path.read_text().splitlines()
    assert json.loads(lines[0])["format"] == "axbycz_calib.samples"
    return [json.loads(ln) for ln in lines[1:]]


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """simulate -> bag -> axbycz_offline, both as a user runs them: a simulated recording
    (medium Table II noise) by `axbycz_simulate`, and the replay's answer on it."""
    d = tmp_path_factory.mktemp("sim")
    p = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--out", str(d / "sim.mcap"),
                        "--configurations", str(CONFIGS), "--seed", str(SEED), "--dwell-time", "1.5",
                        "--move-time", "1.5", "--noise", "medium", "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    truth = d / "sim_truth.yaml"
    counts = yaml.safe_load(truth.read_text())["extra"]["streams"]["messages"]
    out = {k: d / n for k, n in (("result", "result.yaml"), ("report", "report.png"), ("tf", "tf.mcap"),
                                 ("samples", "samples.jsonl"))}
    code, stdout, stderr = run_cli(d / "sim.mcap", "--output", out["result"], "--report", out["report"],
                                   "--tf-bag", out["tf"], "--samples", out["samples"], "--previous", truth)
    return dict(dir=d, bag=d / "sim.mcap", truth=truth, counts=counts, code=code, stdout=stdout,
                stderr=stderr, rewritten={}, **out)


def test_simulated_bag_recovers_the_truth(sim):
    assert sim["code"] == 0, sim["stderr"]
    rec = result_mod.read_result(sim["result"])
    samples = _samples_file(sim["samples"])
    m = len(samples)
    # One sample per dwell (auto capture), all inliers, none of them invented.
    assert CONFIGS - 2 <= m <= CONFIGS
    assert rec.samples_used == m and rec.inliers == m
    A = np.array([s["A"] for s in samples])
    B = np.array([s["B"] for s in samples])
    C = np.array([s["C"] for s in samples])
    X, Y, Z = (result_mod.read_result(sim["truth"]).transforms[k].matrix for k in "XYZ")
    assert np.allclose(X, TRUTH_TABLE_I[0], atol=1e-12)  # the simulator's default truth
    # The accuracy expected for this noise and sample count: the Cramér-Rao bound of the
    # medium Table II noise at these very configurations (the captured sample is the mean
    # of a still window, so its error is the per-configuration error the bound assumes).
    crb = fisher_covariance(A, B, C, X, Y, Z, noise_model("medium"))
    for j, (key, T) in enumerate(zip("XYZ", (X, Y, Z))):
        est = rec.transforms[key]
        rot_err, trans_err = (float(e) for e in pose_error(est.matrix, T))
        crb_rot = math.sqrt(np.trace(crb[6 * j : 6 * j + 3, 6 * j : 6 * j + 3]))
        crb_trans = math.sqrt(np.trace(crb[6 * j + 3 : 6 * j + 6, 6 * j + 3 : 6 * j + 6]))
        # RMS-of-norm sigmas: 3 of them is a 1e-5 tail for a 3-D Gaussian error.
        assert rot_err < 3 * crb_rot, (key, math.degrees(rot_err), math.degrees(crb_rot))
        assert trans_err < 3 * crb_trans, (key, trans_err * 1e3, crb_trans * 1e3)
        # ... and the reported 1-sigma is that accuracy, not wishful thinking.
        assert 0.5 * crb_rot < est.sigma_rotation < 2.0 * crb_rot, key
        assert 0.5 * crb_trans < est.sigma_translation < 2.0 * crb_trans, key


def test_summary_names_every_required_figure(sim):
    out = sim["stdout"]
    n_msgs = sim["counts"]
    for key, topic in TOPICS.items():
        assert f"{topic:<32} {n_msgs[key]}" in out
    assert "Dropped per reason:" in out and "Samples captured:" in out and "Inliers:" in out
    assert "Residual RMS (inliers):" in out and "Observability: condition number" in out
    rec = result_mod.read_result(sim["result"])
    for key in "XYZ":
        t = rec.transforms[key]
        assert f"+- {t.sigma_translation * 1000:.3f} mm" in out
        assert result_text.static_transform_publisher_command(t) in out
        assert f'<joint name="{t.parent}_to_{t.child}" type="fixed">' in out
    # --previous against the truth: the movement is the estimation error, in sigmas.
    assert f"Change since {sim['truth']}:" in out
    moves = {mv.key: mv for mv in compare(result_mod.read_result(sim["truth"]), rec)}
    assert f"X (hand-eye) moved {moves['X'].translation * 1000:.3f} mm" in out
    assert f"Written: result {sim['result']}; report {sim['report']}; tf bag {sim['tf']}" in out


def test_result_file_schema(sim):
    doc = yaml.safe_load(sim["result"].read_text())
    assert doc["schema"] == "axbycz_calib/result" and doc["source"] == "offline"
    assert doc["input_bags"] == [str(sim["bag"])]
    assert doc["method"] == "joint" and doc["package_version"]
    tx = doc["transforms"]["X"]
    assert (tx["parent_frame"], tx["child_frame"]) == ("sensor_hand", "tracker")
    tf = doc["transforms"]
    assert (tf["Y"]["parent_frame"], tf["Y"]["child_frame"]) == ("sensor_base", "marker_base")
    assert (tf["Z"]["parent_frame"], tf["Z"]["child_frame"]) == ("marker_flange", "marker")
    assert doc["extra"]["replay"]["messages"] == sim["counts"]
    assert set(doc["residuals"]) >= {"rotation_rms_deg", "translation_rms_mm"}


def test_tf_bag_holds_the_result(sim):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rec = result_mod.read_result(sim["result"])
    with open(sim["tf"], "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert len(decoded) == 1
    schema, channel, message, msg = decoded[0]
    assert channel.topic == "/tf_static" and schema.name == "tf2_msgs/msg/TFMessage"
    with PoseBagReader([sim["bag"]], TOPICS) as r:
        assert message.log_time == r.start_ns  # at the start of the replayed bag
    by_child = {t.child_frame_id: t for t in msg.transforms}
    assert len(by_child) == 3
    for key in "XYZ":
        t = rec.transforms[key]
        tf = by_child[t.child]
        assert tf.header.frame_id == t.parent
        p, q = pq_from_pose(t.matrix)
        assert np.allclose([tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z], p,
                           rtol=0, atol=1e-15)
        assert np.allclose([tf.transform.rotation.x, tf.transform.rotation.y, tf.transform.rotation.z,
                            tf.transform.rotation.w], q, rtol=0, atol=1e-15)


def test_report_png(sim):
    data = sim["report"].read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    assert (width, height) == (1500, 1250)
    assert len(data) > 50_000  # six populated panels, not an empty canvas


# --- the same messages through other writers and storage -------------------------------

def _rewritten(sim, how: str) -> Path:
    """The simulated bag re-written by `how`, made once per module."""
    if how not in sim["rewritten"]:
        dst = sim["dir"] / ("other.mcap" if how == "mcap_ros2" else "other_db3")
        sim["rewritten"][how] = _rewrite(sim["bag"], dst, how)
    return sim["rewritten"][how]


def _rewrite(src: Path, dst: Path, how: str) -> Path:
    """Every message of `src` re-written by mcap_ros2's writer (how="mcap_ros2") or by
    rosbags into sqlite3 (how="db3"), same topics, stamps, values and log times."""
    rows = []
    with AnyReader([src]) as r:
        for conn, t, raw in r.messages(r.connections):
            rows.append((conn.topic, t, r.deserialize(raw, conn.msgtype)))
    if how == "db3":
        with BagWriter(dst, storage="sqlite3") as w:
            for topic, t, m in rows:
                p, o = m.pose.position, m.pose.orientation
                w.add(topic, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.header.frame_id,
                      (p.x, p.y, p.z), (o.x, o.y, o.z, o.w), t)
        return dst
    msgs = []
    key_of = {v: k for k, v in TOPICS.items()}
    for topic, t, m in rows:
        p, o = m.pose.position, m.pose.orientation
        stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        msgs.append((key_of[topic], stamp, t, m.header.frame_id, (p.x, p.y, p.z), (o.x, o.y, o.z, o.w)))
    return test_bag.write_mcap_ros2(dst, msgs)


@pytest.mark.parametrize("how", ["mcap_ros2", "db3"])
def test_other_writer_and_storage_give_identical_samples_and_result(sim, tmp_path, how):
    bag = _rewritten(sim, how)
    code, _, stderr = run_cli(bag, "--output", tmp_path / "r.yaml", "--samples", tmp_path / "s.jsonl", "-q")
    assert code == 0, stderr
    assert _samples_file(tmp_path / "s.jsonl") == _samples_file(sim["samples"])  # bit for bit
    a = yaml.safe_load((tmp_path / "r.yaml").read_text())["transforms"]
    b = yaml.safe_load(sim["result"].read_text())["transforms"]
    for key in "XYZ":
        assert a[key]["translation"] == b[key]["translation"]
        assert a[key]["quaternion"] == b[key]["quaternion"]


def test_fast_path_feeds_the_pipeline_exactly_like_rosbags_messages(sim):
    """The replay's struct decoder (bytes -> PoseInput) against rosbags' messages through
    msgs.pose_input_from_msg, as the node converts its rclpy messages: same samples."""
    def replay(**kw):
        pipe = Pipeline(Settings.from_params({}))
        with PoseBagReader([sim["bag"]], TOPICS, **kw) as r:
            for key, item, _ in r:
                pipe.add_pose(key, item if kw.get("poses") else pose_input_from_msg(item))
        return pipe.samples()

    ref = replay(fast_decode=False)
    assert len(ref.A) >= CONFIGS - 2
    for kw in ({"poses": True}, {"poses": True, "fast_decode": False}, {"fast_decode": True}):
        got = replay(**kw)
        for name in ("A", "B", "C", "stamps"):
            assert np.array_equal(getattr(got, name), getattr(ref, name)), (kw, name)


# --- bad input: one line, the documented exit code --------------------------------------

def test_missing_topic(sim):
    code, _, err = run_cli(sim["bag"], "--set", "tracker_pose_topic=/camera/marker")
    line = error_line(err)
    assert code == 2
    assert "no topic /camera/marker (tracker_pose_topic) in the bag; it has:" in line
    for topic in TOPICS.values():
        assert f"{topic} [geometry_msgs/msg/PoseStamped" in line


def test_wrong_message_type(tmp_path):
    path = tmp_path / "wrong"
    with BagWriter(path) as w:
        w.add(TOPICS["A"], 10**18, "sensor_base", (0, 0, 0), (0, 0, 0, 1))
        w.add(TOPICS["C"], 10**18, "marker_base", (0, 0, 0), (0, 0, 0, 1))
        w.add_raw(TOPICS["B"], "geometry_msgs/msg/PointStamped", 10**18, b"")
    code, _, err = run_cli(path)
    assert code == 2
    # issue 8: TransformStamped and PoseWithCovarianceStamped are accepted too (test_tf_inputs)
    assert (f"topic {TOPICS['B']} (tracker_pose_topic) has type geometry_msgs/msg/PointStamped, "
            "expected geometry_msgs/msg/PoseStamped or geometry_msgs/msg/TransformStamped or "
            "geometry_msgs/msg/PoseWithCovarianceStamped") in error_line(err)


def test_empty_bag(tmp_path):
    path = tmp_path / "empty"
    with BagWriter(path) as w:
        for topic in TOPICS.values():
            w.connection(topic)
    code, _, err = run_cli(path)
    assert code == 2 and f"{path}: the bag is empty (no messages)" in error_line(err)


def test_mcap_cut_at_half_replays_up_to_the_damage(sim, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = sim["bag"].read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    code, out, err = run_cli(cut, "--set", "min_samples=4", "--samples", tmp_path / "s.jsonl")
    assert "Traceback" not in err
    assert code == 0, err
    warn = [ln for ln in err.splitlines() if "stopped at byte" in ln]
    assert len(warn) == 1 and str(cut) in warn[0] and f"of {len(data) // 2}" in warn[0]
    half = _samples_file(tmp_path / "s.jsonl")
    full = _samples_file(sim["samples"])
    # What was replayed is the start of the recording: the same first samples.
    assert 4 <= len(half) < len(full)
    assert [s["A"] for s in half[:-1]] == [s["A"] for s in full[: len(half) - 1]]


def test_db3_cut_at_half_replays_the_intact_part(sim, tmp_path):
    src = _rewritten(sim, "db3")
    bag = tmp_path / "db"
    bag.mkdir()
    for f in src.iterdir():
        (bag / f.name).write_bytes(f.read_bytes())
    db = next(bag.glob("*.db3"))
    with open(db, "r+b") as f:
        f.truncate(db.stat().st_size // 2)
    code, _, err = run_cli(bag, "--set", "min_samples=4", "--samples", tmp_path / "s.jsonl")
    assert "Traceback" not in err
    assert code == 0, err
    warn = [ln for ln in err.splitlines() if "damaged sqlite file: replayed the" in ln]
    assert len(warn) == 1 and str(db) in warn[0]
    half = _samples_file(tmp_path / "s.jsonl")
    full = _samples_file(sim["samples"])
    assert 4 <= len(half) < len(full)
    # The replayed part is the recording's first half: its samples are the full run's.
    assert [s["A"] for s in half[:-1]] == [s["A"] for s in full[: len(half) - 1]]


def test_db3_damaged_beyond_repair_fails_naming_the_file(sim, tmp_path):
    src = _rewritten(sim, "db3")
    bag = tmp_path / "db"
    bag.mkdir()
    for f in src.iterdir():
        (bag / f.name).write_bytes(f.read_bytes()[:1000] if f.suffix == ".db3" else f.read_bytes())
    db = next(bag.glob("*.db3"))
    code, _, err = run_cli(bag)
    line = error_line(err)
    assert code == 2 and str(db) in line and "truncated or corrupted sqlite file" in line


@pytest.mark.parametrize(
    "args, pattern",
    [
        (["/nonexistent/bag.mcap"], r"/nonexistent/bag\.mcap: no such file or directory"),
        (["BAG", "--start", "20", "--end", "10"], r"--end 10\.0 must be after --start 20\.0"),
        (["BAG", "--output", "/nonexistent/dir/r.yaml"],
         r"--output /nonexistent/dir/r\.yaml: folder /nonexistent/dir does not exist"),
        (["BAG", "--set", "min_samples=two"], r"parameter 'min_samples' must be an integer"),
        (["BAG", "--set", "capture_mode=manual"], r"capture_mode 'manual' needs the node's ~/capture service"),
        (["BAG", "--previous", "PREV"], r"not valid YAML"),
        (["BAG", "--params", "PARAMS"],
         r"params\.yaml: section 'axbycz_calibration': unknown parameter 'sync_tolerence' "
         r"\(did you mean 'sync_tolerance'\?\)"),
    ],
)
def test_bad_usage_exits_2_with_one_line(sim, tmp_path, args, pattern):
    (tmp_path / "prev.yaml").write_text("[broken")
    (tmp_path / "params.yaml").write_text("axbycz_calibration:\n  ros__parameters:\n    sync_tolerence: 0.02\n")
    subst = {"BAG": sim["bag"], "PREV": tmp_path / "prev.yaml", "PARAMS": tmp_path / "params.yaml"}
    code, _, err = run_cli(*[subst.get(a, a) for a in args])
    assert code == 2
    assert re.search(pattern, error_line(err)), err


def test_argparse_usage_errors_exit_2():
    code, _, err = run_cli()
    assert code == 2 and "the following arguments are required: BAG" in err and "Traceback" not in err


def test_not_enough_samples_exits_3(sim):
    code, out, err = run_cli(sim["bag"], "--end", "8")
    assert code == 3
    line = error_line(err)
    assert "samples captured, at least 10 needed (min_samples)" in line
    assert "Samples captured:" in out  # the intake summary still says what was seen


def _dwell_bag(path: Path, A, B, C, dwell=1.4, robot_rate=100.0, tracker_rate=30.0) -> Path:
    """Poses held still for `dwell` s at each configuration (jumps between them)."""
    t0 = 1_700_000_000 * 10**9
    rows = []
    for i in range(len(A)):
        start = t0 + int(i * (dwell + 0.3) * 1e9)
        for key, T, rate, frame in (("A", A[i], robot_rate, "sensor_base"), ("C", C[i], robot_rate, "marker_base"),
                                    ("B", B[i], tracker_rate, "tracker")):
            p, q = pq_from_pose(T)
            for k in range(int(dwell * rate)):
                rows.append((start + int(k * 1e9 / rate) + (7 if key == "B" else 0), key, frame, p, q))
    rows.sort(key=lambda r: r[0])
    with BagWriter(path) as w:
        for t, key, frame, p, q in rows:
            w.add(TOPICS[key], t, frame, p, q)
    return path


def test_degenerate_data_exits_3_with_the_advice(tmp_path):
    rng = np.random.default_rng(2)
    X, Y, Z = TRUTH_TABLE_I
    m = 12
    A = make_pose(exp_so3(rng.normal(size=(m, 3))), rng.normal(size=(m, 3)) * 0.3)
    # The marker robot only ever turns about its flange's z axis (Lemma 1 for C).
    angles = np.linspace(-2.0, 2.0, m)
    C = make_pose(exp_so3(np.c_[np.zeros(m), np.zeros(m), angles]), rng.normal(size=(m, 3)) * 0.3)
    B = b_from(A, C, X, Y, Z)
    bag = _dwell_bag(tmp_path / "degenerate", A, B, C)
    code, out, err = run_cli(bag)
    line = error_line(err)
    assert code == 3, err
    assert "degenerate" in line and "marker robot" in line and "one axis" in line
    assert f"Samples captured: {m}" in out


# --- the capture policy and RANSAC, end to end ---------------------------------------

def _simulate(path: Path, *flags: str, configurations: int = 24, seed: int = 11) -> Path:
    p = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--out", str(path),
                        "--configurations", str(configurations), "--seed", str(seed), "--dwell-time", "1.5",
                        "--move-time", "1.5", "--noise", "medium", "--quiet", *flags],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return path


def _errors(result_file: Path, truth_file: Path) -> tuple[float, float]:
    """RMS over X, Y, Z of the rotation (deg) and translation (mm) errors against the truth."""
    est, truth = result_mod.read_result(result_file), result_mod.read_result(truth_file)
    rot, trans = pose_error(*(np.stack([r.transforms[k].matrix for k in "XYZ"]) for r in (est, truth)))
    return math.degrees(float(np.sqrt(np.mean(rot**2)))), 1000 * float(np.sqrt(np.mean(trans**2)))


@pytest.fixture(scope="module")
def clean24(tmp_path_factory):
    d = tmp_path_factory.mktemp("clean24")
    bag = _simulate(d / "clean.mcap")
    code, _, err = run_cli(bag, "-q", "-o", d / "r.yaml")
    assert code == 0, err
    return bag, _errors(d / "r.yaml", d / "clean_truth.yaml")


def test_time_offset_auto_stays_put_continuous_does_not(tmp_path, clean24):
    """A 50 ms tracker time offset: auto capture averages still windows, where the offset
    does not matter; continuous capture takes triplets during motion, where it does."""
    _, clean = clean24
    bag = _simulate(tmp_path / "offset.mcap", "--time-offset", "0.05")
    errs = {}
    for mode in ("auto", "continuous"):
        code, _, err = run_cli(bag, "-q", "-o", tmp_path / f"{mode}.yaml", "--capture-mode", mode)
        assert code == 0, err
        errs[mode] = _errors(tmp_path / f"{mode}.yaml", tmp_path / "offset_truth.yaml")
    print(f"50 ms offset: rot/trans RMS error [deg, mm] clean auto {clean}, auto {errs['auto']}, "
          f"continuous {errs['continuous']}")
    for i in (0, 1):
        assert errs["auto"][i] <= 1.2 * clean[i]
        assert errs["continuous"][i] > 5 * errs["auto"][i]


def test_dropouts_and_outliers_with_ransac_stay_near_clean(tmp_path, clean24):
    """50% tracker dropouts and 20% gross-outlier configurations: --robust ransac stays
    within 1.5x of the clean recording's error; without it the answer is far off."""
    _, clean = clean24
    bag = _simulate(tmp_path / "dirty.mcap", "--dropout", "0.5", "--outliers", "0.2")
    code, _, err = run_cli(bag, "-q", "-o", tmp_path / "ransac.yaml", "--robust", "ransac")
    assert code == 0, err
    code, _, err = run_cli(bag, "-q", "-o", tmp_path / "plain.yaml", "--robust", "none")
    assert code == 0, err
    robust = _errors(tmp_path / "ransac.yaml", tmp_path / "dirty_truth.yaml")
    plain = _errors(tmp_path / "plain.yaml", tmp_path / "dirty_truth.yaml")
    rec = result_mod.read_result(tmp_path / "ransac.yaml")
    print(f"50% dropouts + 20% outliers: rot/trans RMS error [deg, mm] clean {clean}, ransac {robust} "
          f"({rec.inliers}/{rec.samples_used} inliers), no ransac {plain}")
    assert rec.inliers < rec.samples_used
    for i in (0, 1):
        assert robust[i] <= 1.5 * clean[i]
        assert plain[i] > 3 * clean[i]


def test_inverted_tracker_pose_is_called_out(tmp_path):
    """B recorded as marker -> tracker: the summary and the result file say so."""
    rng = np.random.default_rng(8)
    X, Y, Z = TRUTH_TABLE_I
    m = 14
    A = make_pose(exp_so3(rng.normal(size=(m, 3))), rng.normal(size=(m, 3)) * 0.3)
    C = make_pose(exp_so3(rng.normal(size=(m, 3))), rng.normal(size=(m, 3)) * 0.3)
    B = b_from(A, C, X, Y, Z)
    bag = _dwell_bag(tmp_path / "inverted", A, invert(B), C)
    code, out, err = run_cli(bag, "-o", tmp_path / "r.yaml")
    assert code == 0 and "Traceback" not in err, err
    warn = [ln for ln in out.splitlines() if ln.startswith("WARNING (conventions):")]
    assert len(warn) == 1 and "tracker pose B looks inverted" in warn[0], out + err
    doc = yaml.safe_load((tmp_path / "r.yaml").read_text())
    assert "tracker pose B looks inverted" in doc["convention_warning"]
    # The fit of the data as given is visibly bad: residuals far above noise-free zero.
    assert doc["residuals"]["translation_rms_mm"] > 10


# --- damaged or unreadable input: the line names the input, never the motion -------------------

def _chunk_offsets(path: Path) -> list[int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return sorted(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)


def test_damaged_chunk_is_skipped_and_the_summary_says_how_much_was_lost(sim, tmp_path):
    offsets = _chunk_offsets(sim["bag"])
    data = bytearray(sim["bag"].read_bytes())
    target = offsets[len(offsets) // 2]
    data[target + 5000 : target + 5000 + 4096] = bytes(4096)  # 4 KB zeroed in one chunk
    bad = tmp_path / "zeroed.mcap"
    bad.write_bytes(bytes(data))
    code, out, err = run_cli(bad, "--output", tmp_path / "r.yaml")
    assert code == 0, err
    total = sum(sim["counts"].values())
    m = re.search(rf"Lost to damage: (\d+) of the {total} pose messages the bags list", out)
    assert m and 0 < int(m.group(1)) < total // 4, out
    assert any(f"damaged at byte {target}" in ln for ln in err.splitlines()), err
    # The rest of the recording is replayed: X, Y, Z stay near the undamaged result.
    moved = compare(result_mod.read_result(sim["result"]), result_mod.read_result(tmp_path / "r.yaml"))
    for m in moved:
        assert m.translation < 2e-3 and m.rotation < math.radians(0.2), moved


def test_calibration_failing_on_what_a_damaged_bag_left_names_the_damage(sim, tmp_path):
    offsets = _chunk_offsets(sim["bag"])
    data = bytearray(sim["bag"].read_bytes())
    for off, nxt in zip(offsets[1:-1], offsets[2:]):  # most chunks, whole: far too few samples remain
        data[off + 100 : nxt - 100] = bytes(nxt - off - 200)
    bad = tmp_path / "ruined.mcap"
    bad.write_bytes(bytes(data))
    code, _, err = run_cli(bad)
    line = error_line(err)
    assert code == 2, err
    assert f"{bad}: the bag is damaged (" in line and "could not be read" in line
    assert "samples captured" in line and "move the robots" not in line  # the gist, no motion advice


def test_undecodable_messages_exit_2_naming_the_input(tmp_path):
    from mcap.writer import Writer as McapWriter

    path = tmp_path / "garbled.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("geometry_msgs/msg/PoseStamped", "ros2msg", test_bag.POSE_STAMPED_MSGDEF.encode())
        chans = [w.register_channel(t, "cdr", sid) for t in TOPICS.values()]
        for i in range(300):
            w.add_message(chans[i % 3], log_time=10**18 + i * 10**7, publish_time=0, data=b"\x00\x01\x00\x00junk")
        w.finish()
    code, _, err = run_cli(path)
    line = error_line(err)
    assert code == 2 and f"{path}: none of the 300 messages on the pose topics decodes" in line


def test_fifo_named_mcap_is_refused_at_once(tmp_path):
    fifo = tmp_path / "live.mcap"
    os.mkfifo(fifo)
    code, _, err = run_cli(fifo, timeout=60)
    assert code == 2 and f"{fifo}: not a regular file (a FIFO)" in error_line(err)


def _without_dac_override() -> list[str]:
    """The command prefix under which file permissions apply to this user: as root (who reads
    everything) setpriv drops CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH, so root stays the owner
    of the checkout and the venv (wherever the clone lives, /root included) but a mode-000
    file is refused to it; anyone else needs no prefix."""
    if os.geteuid() != 0:
        return []
    if not Path("/usr/bin/setpriv").exists():
        pytest.skip("needs setpriv to drop root's file-permission override")
    return ["/usr/bin/setpriv", "--inh-caps=-all", "--bounding-set=-dac_override,-dac_read_search"]


@pytest.mark.parametrize("what", ["file", "folder"])
def test_permission_denied_is_bad_input(sim, tmp_path, what):
    """A file or folder this user may not read: exit 2, one line naming the path."""
    if what == "file":
        target = tmp_path / "secret.mcap"
        target.write_bytes(sim["bag"].read_bytes())
    else:
        target = tmp_path / "bagdir"
        target.mkdir()
        (target / "b.mcap").write_bytes(sim["bag"].read_bytes())
    target.chmod(0o000)
    try:
        p = subprocess.run([*_without_dac_override(), sys.executable, "-m", "axbycz_calib.apps.offline", str(target)],
                           capture_output=True, text=True, timeout=120, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    finally:
        target.chmod(0o700)
    line = error_line(p.stderr)
    assert p.returncode == 2 and f"{target}: permission denied" in line, p.stderr


def test_y_parent_frame_from_the_bags_tf_static(sim, tmp_path):
    """y_parent_frame without y_parent_transform: the sensor base placement comes from the
    /tf_static recorded with the bag (here a second bag, world -> mount -> sensor_base, two
    hops), and the result carries T_world_markerbase = T_world_sensorbase Y."""
    rng = np.random.default_rng(4)
    T_wm = make_pose(exp_so3(rng.normal(size=3)), rng.normal(size=3))
    T_ms = make_pose(exp_so3(rng.normal(size=3)), rng.normal(size=3))
    recs = [result_mod.TransformRecord("W", "world", "mount", T_wm),
            result_mod.TransformRecord("M", "mount", "sensor_base", T_ms)]
    with PoseBagReader([sim["bag"]], TOPICS) as r:
        start = r.start_ns
    tf_bag = write_tf_static(tmp_path / "cell_tf.mcap", recs, start)
    out = tmp_path / "r.yaml"
    code, stdout, stderr = run_cli(sim["bag"], tf_bag, "--set", "y_parent_frame=world", "--output", out)
    assert code == 0, stderr
    rec = result_mod.read_result(out)
    Y = rec.transforms["Y"].matrix
    yp = rec.transforms[result_mod.Y_PARENT]
    assert (yp.parent, yp.child) == ("world", "marker_base")
    np.testing.assert_allclose(yp.matrix, T_wm @ T_ms @ Y, rtol=0, atol=1e-12)
    # Without the tf bag there is nothing to compose with: said, and Y alone is kept.
    code, _, stderr = run_cli(sim["bag"], "--set", "y_parent_frame=world", "--output", tmp_path / "r2.yaml")
    assert code == 0 and "no transform world -> sensor_base" in stderr
    assert result_mod.Y_PARENT not in result_mod.read_result(tmp_path / "r2.yaml").transforms
