"""result.py: the result file round-trips exactly, its human fields agree with its SI
fields, the paste-able lines reproduce the transform, and --previous reports movement."""

from __future__ import annotations

import math
import shlex
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml

from axbycz_calib import calibrate
from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import exp_so3, invert, make_pose, pose_from_pq, rotation_angle
from axbycz_calib.data.params import Settings
from axbycz_calib.io import result, result_text
from axbycz_calib.io.compare import compare, format_comparison
from axbycz_calib.sim.paper import TRUTH_TABLE_I, noise_model, paper_samples


@pytest.fixture(scope="module")
def solved():
    rng = np.random.default_rng(7)
    d = paper_samples(rng, 30, "low")
    res = calibrate(d.A, d.B, d.C, noise=noise_model("low"), seed=0)
    return d, res


def _random_pose(rng, scale=1.0):
    return make_pose(exp_so3(rng.normal(size=3)), rng.normal(size=3) * scale)


def test_round_trip_is_exact_and_units_agree(tmp_path, solved):
    _, res = solved
    settings = Settings.from_params({"eye_frame": "camera_optical", "tool_frame": "probe_tip"})
    rec = result.from_calibration(res, settings, input_bags=["a.mcap"], convention_warning=None)
    path = result.write_result(tmp_path / "r.yaml", rec)
    back = result.read_result(path)
    for key, T in zip("XYZ", (res.X, res.Y, res.Z)):
        assert np.abs(back.transforms[key].matrix - T).max() < 1e-15
        s_rot, s_trans = res.sigma[key]
        assert back.transforms[key].sigma_rotation == pytest.approx(s_rot, rel=1e-12)
        assert back.transforms[key].sigma_translation == pytest.approx(s_trans, rel=1e-12)
    assert back.transforms["X"].parent == "sensor_hand" and back.transforms["X"].child == "camera_optical"
    assert back.transforms["Y"].parent == "sensor_base" and back.transforms["Y"].child == "marker_base"
    assert back.transforms["Z"].parent == "marker_flange" and back.transforms["Z"].child == "probe_tip"
    assert back.samples_used == 30 and back.inliers == res.n_inliers
    assert back.residuals["rotation_rms"] == pytest.approx(res.rms_rotation, rel=1e-12)
    assert back.input_bags == ["a.mcap"]

    doc = yaml.safe_load(path.read_text())
    assert doc["schema"] == "axbycz_calib/result" and doc["schema_version"] == 1
    assert doc["residuals"]["rotation_rms_deg"] == pytest.approx(math.degrees(res.rms_rotation), rel=1e-12)
    assert doc["residuals"]["translation_rms_mm"] == pytest.approx(res.rms_translation * 1000, rel=1e-12)
    tx = doc["transforms"]["X"]
    assert tx["sigma"]["translation_mm"] == pytest.approx(res.sigma["X"][1] * 1000, rel=1e-12)
    assert tx["sigma"]["rotation_deg"] == pytest.approx(math.degrees(res.sigma["X"][0]), rel=1e-12)
    assert np.allclose(tx["translation"], res.X[:3, 3], atol=0, rtol=0)
    # rpy_deg is the fixed-axis X-Y-Z (URDF) reading of the same rotation.
    r, p, y = np.radians(tx["rpy_deg"])
    Rx = exp_so3(np.array([r, 0, 0]))
    Ry = exp_so3(np.array([0, p, 0]))
    Rz = exp_so3(np.array([0, 0, y]))
    assert np.abs(Rz @ Ry @ Rx - res.X[:3, :3]).max() < 1e-12
    cov = np.array(tx["covariance"])
    assert cov.shape == (6, 6)
    assert math.sqrt(np.trace(cov[:3, :3])) == pytest.approx(res.sigma["X"][0], rel=1e-12)
    assert doc["observability"]["rotation_condition"] == pytest.approx(res.observability.rotation_condition)


def test_truth_record_without_sigma(tmp_path):
    X, Y, Z = TRUTH_TABLE_I
    rec = result.from_transforms(X, Y, Z, None)
    back = result.read_result(result.write_result(tmp_path / "t.yaml", rec))
    assert back.source == "simulation truth"
    assert back.transforms["Z"].sigma_rotation is None
    assert np.abs(back.transforms["Y"].matrix - Y).max() < 1e-15


def test_static_transform_publisher_line_reproduces_the_transform():
    rng = np.random.default_rng(3)
    T = _random_pose(rng)
    rec = result.TransformRecord("Y", "sensor_base", "marker_base", T)
    line = result_text.static_transform_publisher_command(rec)
    argv = shlex.split(line)
    assert argv[:4] == ["ros2", "run", "tf2_ros", "static_transform_publisher"]
    opts = dict(zip(argv[4::2], argv[5::2]))
    assert opts["--frame-id"] == "sensor_base" and opts["--child-frame-id"] == "marker_base"
    p = np.array([float(opts[k]) for k in ("--x", "--y", "--z")])
    q = np.array([float(opts[k]) for k in ("--qx", "--qy", "--qz", "--qw")])
    T2 = pose_from_pq(p, q)
    assert np.abs(T2 - T).max() < 1e-15


def test_urdf_joint_reproduces_the_transform():
    rng = np.random.default_rng(4)
    T = _random_pose(rng)
    rec = result.TransformRecord("X", "sensor_hand", "tracker", T)
    joint = ET.fromstring(result_text.urdf_joint_snippet(rec))
    assert joint.tag == "joint" and joint.get("type") == "fixed"
    assert joint.find("parent").get("link") == "sensor_hand"
    assert joint.find("child").get("link") == "tracker"
    origin = joint.find("origin")
    xyz = np.array([float(v) for v in origin.get("xyz").split()])
    r, p, y = (float(v) for v in origin.get("rpy").split())
    # URDF: rpy about fixed axes, R = Rz(y) Ry(p) Rx(r).
    R = exp_so3(np.array([0, 0, y])) @ exp_so3(np.array([0, p, 0])) @ exp_so3(np.array([r, 0, 0]))
    assert np.abs(xyz - T[:3, 3]).max() < 1e-15
    assert np.abs(R - T[:3, :3]).max() < 1e-12


def test_compare_reports_the_movement_against_sigma(solved):
    _, res = solved
    old = result.from_calibration(res, None)
    new = result.from_calibration(res, None)
    # Move Y by 2 mm along x and 0.1 deg about z; leave X and Z.
    D = make_pose(exp_so3(np.array([0.0, 0.0, math.radians(0.1)])), [0.002, 0.0, 0.0])
    new.transforms["Y"].matrix = D @ old.transforms["Y"].matrix
    moves = {m.key: m for m in compare(old, new)}
    assert moves["X"].translation == 0.0 and moves["X"].rotation < 1e-12
    my = moves["Y"]
    t_old = old.transforms["Y"].matrix[:3, 3]
    expected_dt = np.linalg.norm(D[:3, :3] @ t_old + D[:3, 3] - t_old)
    assert my.translation == pytest.approx(expected_dt, rel=1e-12)
    assert math.degrees(my.rotation) == pytest.approx(0.1, rel=1e-9)
    sr, st = res.sigma["Y"]
    assert my.sigma_translation == pytest.approx(math.sqrt(2) * st, rel=1e-12)
    assert my.translation_sigmas == pytest.approx(expected_dt / (math.sqrt(2) * st), rel=1e-9)
    lines = format_comparison(list(moves.values()), "old.yaml")
    assert lines[0] == "Change since old.yaml:"
    y_line = next(ln for ln in lines if ln.strip().startswith("Y"))
    assert f"{expected_dt * 1000:.3f} mm" in y_line and "0.1000 deg" in y_line


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("[unclosed", r"not valid YAML at line 1"),
        ("schema: something/else\n", r"not a result file"),
        ("- 1\n- 2\n", r"not a result file"),
    ],
)
def test_read_errors_name_the_file(tmp_path, text, pattern):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(InputError, match=pattern) as info:
        result.read_result(p)
    assert str(p) in str(info.value) and "\n" not in str(info.value)


def test_read_error_names_the_field(tmp_path):
    X, Y, Z = TRUTH_TABLE_I
    path = result.write_result(tmp_path / "r.yaml", result.from_transforms(X, Y, Z))
    doc = yaml.safe_load(path.read_text())
    doc["transforms"]["Z"]["quaternion"] = [0.0, 0.0, 0.0, 2.0]
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError, match=r"transforms\.Z\.quaternion has norm 2\.0+, expected 1"):
        result.read_result(path)
    del doc["transforms"]["Y"]
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError, match=r"missing transforms\.Y"):
        result.read_result(path)
    with pytest.raises(InputError, match="cannot read result file"):
        result.read_result(tmp_path / "nope.yaml")


def test_inverse_is_not_silently_equal():
    # The movement of a transform against its own inverse is large: compare() does not
    # treat T and T^-1 alike (the frame direction matters).
    rng = np.random.default_rng(5)
    T = _random_pose(rng)
    a = result.from_transforms(T, T, T)
    b = result.from_transforms(invert(T), T, T)
    m = compare(a, b)[0]
    assert m.rotation == pytest.approx(float(rotation_angle(invert(T)[:3, :3] @ T[:3, :3].T)), abs=1e-12)
    assert m.rotation > 0.1


def test_rpy_deg_matches_scipy_and_rebuilds_the_rotation():
    """rpy_deg without scipy.spatial: scipy's extrinsic xyz angles to 1e-12 deg, and at
    gimbal lock (pitch +-90 deg) angles that still rebuild the rotation."""
    from scipy.spatial.transform import Rotation

    from axbycz_calib.io.result import rpy_deg

    rots = Rotation.random(2000, random_state=3)
    for R, want in zip(rots.as_matrix(), rots.as_euler("xyz", degrees=True)):
        assert np.abs(rpy_deg(R) - want).max() < 1e-12 * 360
    for pitch in (90.0, -90.0):
        R = Rotation.from_euler("xyz", [30.0, pitch, 20.0], degrees=True).as_matrix()
        back = Rotation.from_euler("xyz", rpy_deg(R), degrees=True).as_matrix()
        assert np.abs(back - R).max() < 1e-9
