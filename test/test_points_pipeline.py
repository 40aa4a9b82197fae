"""A tracker that measures a point through the data path: `axbycz_simulate --tracker point`
(PointStamped), the PointStamped CDR codec, `tracker_type: point` in the replay (samples
file with b, result file, summary), and the one-line refusal of a topic of the other kind.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from axbycz_calib.apps import offline, simulate
from axbycz_calib.core.lie import pose_error
from axbycz_calib.core.points import calibrate_points
from axbycz_calib.core.residuals import NoiseModel
from axbycz_calib.data.msgs import POINT_STAMPED, pose_input_from_point_msg
from axbycz_calib.data.params import ParamsError, Settings, noise_model
from axbycz_calib.data.point_guidance import PointGuide
from axbycz_calib.data.solve import solve_points
from axbycz_calib.data.store import Samples, read_samples_file
from axbycz_calib.io.cdr import encode_point_stamped, encode_point_stamped_array, pose_input_from_point_cdr, typestore
from axbycz_calib.io.result import read_result
from axbycz_calib.sim.points import point_samples
from axbycz_calib.sim.truth import load_truth


def test_point_stamped_codec_is_rosbags_bit_for_bit():
    ts = typestore()
    stamps = np.array([5_000_000_123, 6_250_000_000])
    pts = np.array([[0.1, -0.2, 1.5], [1e-9, 2.0, -3.0]])
    rows = encode_point_stamped_array(stamps, "laser_tracker", pts)
    for i in range(2):
        raw = rows[i].tobytes()
        assert raw == encode_point_stamped(*divmod(int(stamps[i]), 1_000_000_000), "laser_tracker", pts[i])
        msg = ts.deserialize_cdr(raw, POINT_STAMPED)
        assert bytes(ts.serialize_cdr(msg, POINT_STAMPED)) == raw
        p = pose_input_from_point_cdr(raw)
        assert p == pose_input_from_point_msg(msg) and p.quaternion == (0.0, 0.0, 0.0, 1.0)
        assert p.position == tuple(pts[i]) and p.frame_id == "laser_tracker"
    assert pose_input_from_point_cdr(rows[0].tobytes()[:-8]) is None  # truncated: the message path


def test_tracker_type_is_checked():
    assert Settings.from_params({"tracker_type": "point"}).msg_types["B"] == "PointStamped"
    with pytest.raises(ParamsError, match="tracker_type"):
        Settings.from_params({"tracker_type": "points"})


def test_point_noise_needs_the_point_sigma_not_the_tracker_rotation():
    """tracker_type point: the robots' four sigmas and noise_point_b_mm, all or none; the
    tracker's rotation (and pose translation) sigma is not asked for, and the point sigma
    is what the solve uses."""
    robots = {"noise_rot_a_deg": 0.05, "noise_trans_a_mm": 0.3, "noise_rot_c_deg": 0.05, "noise_trans_c_mm": 0.3}
    s = Settings.from_params({"tracker_type": "point", **robots, "noise_point_b_mm": 0.025})
    nm = noise_model(s)
    assert nm is not None and nm.point_b == pytest.approx(25e-6) and nm.rot_b == 0.0
    assert nm.trans_a == pytest.approx(3e-4) and nm.rot_c == pytest.approx(np.radians(0.05))
    with pytest.raises(ParamsError) as e:
        Settings.from_params({"tracker_type": "point", **robots, "noise_trans_b_mm": 0.025})
    assert "\n" not in str(e.value) and str(e.value).endswith("zero: noise_point_b_mm")
    assert "all five or none" in str(e.value)
    # a pose tracker still needs its six (the point sigma is not one of them)
    with pytest.raises(ParamsError, match="all six or none .*zero: noise_rot_b_deg, noise_trans_b_mm$"):
        Settings.from_params({**robots, "noise_point_b_mm": 0.025})
    # the solve weighs the point by noise_point_b_mm: the covariance of the core solve given that sigma
    d = point_samples(0, 40, "high", 25e-6)
    for mm in (0.025, 2.5):
        r = solve_points(_samples(d), Settings.from_params({"tracker_type": "point", **robots, "noise_point_b_mm": mm}))
        ref = calibrate_points(d.A, d.b, d.C, noise=NoiseModel(nm.rot_a, nm.trans_a, 0.0, 0.0, nm.rot_c, nm.trans_c,
                                                                 point_b=mm * 1e-3))
        np.testing.assert_allclose(r.covariance, ref.covariance, rtol=1e-9, atol=0)
    assert r.sigma_z > 3 * solve_points(_samples(d), s).sigma_z


@pytest.fixture(scope="module")
def point_bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("point")
    bag = d / "point.mcap"
    assert simulate.main(["--out", str(bag), "--tracker", "point", "--configurations", "30", "--quiet"]) == 0
    return bag


def test_point_bag_calibrates_offline_and_the_samples_replay_identically(point_bag, tmp_path, capsys):
    out, smp = tmp_path / "r.yaml", tmp_path / "s.jsonl"
    rc = offline.main([str(point_bag), "--set", "tracker_type=point", "--output", str(out), "--samples", str(smp)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "Solver: method point" in text and "(not calibrated: a point tracker)" in text
    tX, tY, tZ = load_truth(point_bag.with_name("point_truth.yaml"))
    rec = read_result(out)
    for key, T in (("X", tX), ("Y", tY)):
        rot, tra = pose_error(rec.transforms[key].matrix, T)
        assert np.degrees(rot) < 0.2 and tra < 2e-3, key
    z = rec.transforms["Z"]
    assert np.linalg.norm(z.matrix[:3, 3] - tZ[:3, 3]) < 2e-3
    assert np.allclose(z.matrix[:3, :3], np.eye(3)) and not z.rotation_calibrated and z.sigma_rotation is None
    doc = yaml.safe_load(out.read_text())
    assert doc["transforms"]["Z"]["rotation_calibrated"] is False and doc["extra"]["tracker_type"] == "point"
    assert "rotation_rms_deg" not in doc["residuals"]
    lines = [json.loads(x) for x in smp.read_text().splitlines()[1:]]
    assert lines and all("b" in r and "B" not in r for r in lines)
    back = read_samples_file(smp)
    assert np.array_equal(back.B[:, :3, :3], np.broadcast_to(np.eye(3), back.B[:, :3, :3].shape))
    out2 = tmp_path / "r2.yaml"
    assert offline.main([str(smp), "--set", "tracker_type=point", "--quiet", "--output", str(out2)]) == 0
    assert yaml.safe_load(out2.read_text())["transforms"] == doc["transforms"]


def test_point_tracker_from_tf_gives_the_topic_samples_and_the_truth(point_bag, tmp_path, capsys):
    """`tracker_type: point` with every stream from tf (`axbycz_simulate --tf --tracker point`):
    the tracker's point is the origin of its tf child frame, whose rotation (published,
    not measured) takes no part: the very samples of the PointStamped recording."""
    tf_bag = tmp_path / "point_tf.mcap"
    assert simulate.main(["--out", str(tf_bag), "--tracker", "point", "--tf", "--configurations", "30",
                          "--quiet"]) == 0
    runs = {}
    for name, bag, extra in (("topic", point_bag, []), ("tf", tf_bag, [
            f"--set={k}_source=tf" for k in ("sensor_robot", "tracker", "marker_robot")])):
        out, smp = tmp_path / f"{name}.yaml", tmp_path / f"{name}.jsonl"
        rc = offline.main([str(bag), "--set", "tracker_type=point", *extra, "--quiet", "--output", str(out),
                           "--samples", str(smp)])
        assert rc == 0, capsys.readouterr().err
        runs[name] = read_samples_file(smp), read_result(out)
    (s0, r0), (s1, r1) = runs["topic"], runs["tf"]
    assert len(s1.A) == len(s0.A) >= 25
    np.testing.assert_array_equal(s1.stamps, s0.stamps)
    for k in "ABC":
        assert np.abs(getattr(s1, k) - getattr(s0, k)).max() < 1e-12, k
    tX, tY, tZ = load_truth(tf_bag.with_name("point_tf_truth.yaml"))
    for key, T in (("X", tX), ("Y", tY)):
        rot, tra = pose_error(r1.transforms[key].matrix, T)
        assert np.degrees(rot) < 0.2 and tra < 2e-3, key
        assert np.abs(r1.transforms[key].matrix - r0.transforms[key].matrix).max() < 1e-9, key
    z = r1.transforms["Z"]
    assert np.linalg.norm(z.matrix[:3, 3] - tZ[:3, 3]) < 2e-3 and not z.rotation_calibrated
    assert np.abs(z.matrix - r0.transforms["Z"].matrix).max() < 1e-9


def test_point_topic_with_tracker_type_pose_is_refused_in_one_line(point_bag, capsys):
    assert offline.main([str(point_bag), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert "topic /tracker/marker_pose" in err and "has type geometry_msgs/msg/PointStamped" in err
    assert "set tracker_type: point" in err


def test_pose_topic_with_tracker_type_point_is_refused_in_one_line(tmp_path, capsys):
    bag = tmp_path / "pose.mcap"
    assert simulate.main(["--out", str(bag), "--configurations", "3", "--quiet"]) == 0
    capsys.readouterr()
    assert offline.main([str(bag), "--set", "tracker_type=point", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert "topic /tracker/marker_pose" in err and "has type geometry_msgs/msg/PoseStamped" in err
    assert "expected geometry_msgs/msg/PointStamped (tracker_type: point)" in err


def _samples(d):
    B = np.broadcast_to(np.eye(4), d.A.shape).copy()
    B[:, :3, 3] = d.b
    return Samples(d.A, B, d.C, np.arange(len(d.b), dtype=float), None, None)


def test_point_guidance_predicts_the_15_sigmas_and_says_y_rotation_is_weak_on_the_paper_sphere():
    s = Settings.from_params({"tracker_type": "point"})
    guide = PointGuide()
    g = guide.update(_samples(point_samples(0, 10, "high", 25e-6)), s)
    assert g.sigma is None and "needs 17 samples" in g.hint
    for spread, weak in ((0.0, True), (0.3, False)):
        guide.reset()
        d = point_samples(0, 60, "high", 25e-6, spread)
        g = guide.update(_samples(d), s)
        assert g.sigma is not None and g.sigma.shape == (3, 2) and np.isnan(g.sigma[2, 0])
        r = calibrate_points(d.A, d.b, d.C)
        cov = r.covariance
        assert np.isclose(g.sigma[1, 1], np.sqrt(np.trace(cov[9:12, 9:12])))  # t_Y, as the solve says
        assert np.isclose(g.sigma[2, 1], r.sigma_z)
        assert ("Y's rotation is weakly determined" in g.hint) is weak, g.hint
        assert "n/a" in g.sigma_text()  # Z's rotation: not estimated
    # a robot that does not rotate: the hint names it and the unknown it leaves open
    d = point_samples(0, 30, "high", 25e-6)
    d.C[:, :3, :3] = d.C[0, :3, :3]
    g = guide.update(_samples(d), s)
    assert g.degenerate and "marker robot's flange" in g.hint and "marker point z" in g.hint


def test_point_report_shows_the_position_residuals_only_and_says_z_rotation_is_not_calibrated(tmp_path):
    """The report of a point solve: no rotation-residual panels (a point tracker has none),
    the position residuals |A_i X b_i - Y C_i z| across both residual columns, their RMS and
    "Z's rotation is not calibrated" in the summary."""
    from axbycz_calib.io.report import report_figure, write_report
    from axbycz_calib.io.result import from_calibration

    d = point_samples(0, 40, "high", 25e-6)
    r = calibrate_points(d.A, d.b, d.C)
    rec = from_calibration(r, Settings.from_params({"tracker_type": "point"}))
    fig = report_figure(d.A, d.C, r, record=rec)
    titles = [ax.get_title() for ax in fig.axes]
    assert not [t for t in titles if "rotation residual" in t], titles
    (per_sample,) = [ax for ax in fig.axes if ax.get_title().startswith("position residual per sample")]
    (hist,) = [ax for ax in fig.axes if ax.get_title() == "position residuals"]
    np.testing.assert_allclose(per_sample.lines[0].get_ydata(), r.residuals * 1e3, rtol=1e-12)
    assert sum(p.get_height() for p in hist.patches) == len(r.residuals)
    axes_panel = next(ax for ax in fig.axes if ax.get_title().startswith("sensor robot: axes"))
    for ax in (per_sample, hist):  # the two residual columns' width, no empty one beside them
        assert ax.get_position().width > 1.8 * axes_panel.get_position().width
    text = "\n".join(t.get_text() for ax in fig.axes for t in ax.texts)
    assert f"position residual RMS {r.rms * 1e3:.3f} mm (inliers)" in text
    assert "Z's rotation is not calibrated" in text
    png = write_report(tmp_path / "r.png", d.A, d.B, d.C, r, record=rec)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_point_guide_ranks_the_candidate_poses_by_the_sigmas_of_the_15_unknowns():
    """With candidate poses the point guide names one, as the pose guide does: before an
    estimate the one whose rotations differ most, then the one whose sample most lowers the
    largest predicted sigma (against its target); its prediction is the covariance of the
    solve with that sample added, and a pose with a sample is not named again."""
    from axbycz_calib.data.candidate_poses import CandidatePoses
    from axbycz_calib.sim.points import point_noise_model

    nm = point_noise_model("high", 25e-6)
    params = {"tracker_type": "point", "noise_rot_a_deg": np.degrees(nm.rot_a), "noise_trans_a_mm": nm.trans_a * 1e3,
              "noise_rot_c_deg": np.degrees(nm.rot_c), "noise_trans_c_mm": nm.trans_c * 1e3,
              "noise_point_b_mm": 25e-3, "target_sigma_deg": 0.01, "target_sigma_mm": 0.2}
    s = Settings.from_params(params)
    pool = point_samples(1, 12, "high", 25e-6, 0.3)
    poses = CandidatePoses(pool.A, pool.C, tuple(f"c{i}" for i in range(12)))
    d = point_samples(0, 30, "high", 25e-6)
    guide = PointGuide(poses)
    g = guide.update(_samples(point_samples(0, 10, "high", 25e-6)), s)
    assert g.pose is not None and g.hint.startswith(f"go to candidate pose c{g.pose}, the one whose rotations")
    guide.reset()
    g = guide.update(_samples(d), s)
    assert g.pose is not None and g.predicted is not None and g.predicted.shape == (12, 3, 2)
    assert g.hint.startswith(f"go to candidate pose c{g.pose}: the predicted sigma of ")
    assert "Y's rotation is weakly determined" in g.hint  # the paper's sphere, said beside the pose
    # each candidate's prediction: the solve with its sample added (b where the estimate puts it)
    noise = noise_model(s)
    X, Y, Z = g.estimate
    tgt = np.array([np.radians(0.01), 0.2e-3])
    scores = []
    for k in range(12):
        bk = (np.linalg.inv(X) @ np.linalg.inv(pool.A[k]) @ Y @ pool.C[k] @ Z)[:3, 3]
        r = calibrate_points(np.r_[d.A, pool.A[k:k + 1]], np.r_[d.b, bk[None]], np.r_[d.C, pool.C[k:k + 1]],
                             noise=noise, init=(X, Y, Z[:3, 3]))
        sig = r.sigma
        got = np.array([[sig["X"][0], sig["X"][1]], [sig["Y"][0], sig["Y"][1]], [np.nan, sig["Z"][1]]])
        np.testing.assert_allclose(g.predicted[k], got, rtol=2e-3)
        scores.append(np.nanmax(got / tgt))
    assert g.pose == int(np.argmin(scores)) and min(scores) < 0.9 * np.median(scores)
    # that pose sampled: not named again
    best = g.pose
    more = _samples(d)
    Bk = np.eye(4)
    Bk[:3, 3] = pool.b[best]
    more = Samples(np.r_[more.A, pool.A[best:best + 1]], np.r_[more.B, Bk[None]], np.r_[more.C, pool.C[best:best + 1]],
                   np.arange(31, dtype=float), None, None)
    g2 = guide.update(more, s)
    assert g2.pose is not None and g2.pose != best and g2.predicted.shape == (11, 3, 2)
