"""`axbycz_offline INPUT --verify RESULT [--repair --output NEW.yaml]` with a point tracker
(``tracker_type: point``): recordings of `axbycz_simulate --tracker point` (PointStamped),
one whose marker point z moves by 3 mm (``--step-at --step-z``), one unchanged; the
calibration from a third. Exit 4 with z named (its change in mm only), the repaired z near
the new truth, exit 0 unchanged; a pose tracker's result for point samples (and the
reverse) one line and exit 2."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from axbycz_calib.apps import offline, simulate
from axbycz_calib.io.result import read_result
from axbycz_calib.io.result_text import summary_line
from axbycz_calib.sim.truth import load_truth

#: The simulator's default noise (Table II medium, uniform: sigma = amplitude / sqrt(3)),
#: the tracker's point at its translation sigma plus the jitter.
POINT = ["--set", "tracker_type=point"]
NOISE = [f"--set=noise_{k}={v}" for k, v in (("rot_a_deg", 0.0333), ("trans_a_mm", 0.1667), ("rot_c_deg", 0.0333),
                                             ("trans_c_mm", 0.1667), ("point_b_mm", 0.34))]
STEP_AT = 150.0
DZ_MM = (3.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    d = tmp_path_factory.mktemp("pverify")
    sim = ["--tracker", "point", "--quiet"]
    assert simulate.main(["--out", str(d / "cal.mcap"), "--configurations", "50", "--seed", "1", *sim]) == 0
    tZ = load_truth(d / "cal_truth.yaml")[2]
    z_new = tZ[:3, 3] + np.array(DZ_MM) * 1e-3
    step = ",".join(f"{v:.9g}" for v in (*(z_new * 1e3), 0.0, 0.0, 0.0))
    assert simulate.main(["--out", str(d / "moved.mcap"), "--configurations", "60", "--seed", "2",
                          "--step-at", str(STEP_AT), "--step-z", step, *sim]) == 0
    assert simulate.main(["--out", str(d / "same.mcap"), "--configurations", "40", "--seed", "3", *sim]) == 0
    assert simulate.main(["--out", str(d / "pose.mcap"), "--configurations", "30", "--seed", "4", "--quiet"]) == 0
    assert offline.main([str(d / "cal.mcap"), "-q", "-o", str(d / "res.yaml"), *POINT, *NOISE]) == 0
    assert offline.main([str(d / "pose.mcap"), "-q", "-o", str(d / "pose.yaml")]) == 0
    return {"dir": d, "z_new": z_new, "truth": load_truth(d / "cal_truth.yaml")}


def test_point_result_holds_what_a_verification_needs(rec):
    doc = yaml.safe_load((rec["dir"] / "res.yaml").read_text())
    assert np.shape(doc["joint_covariance"]) == (15, 15)
    assert doc["noise"]["point_b_mm"] == pytest.approx(0.34)
    assert doc["transforms"]["Z"]["rotation_calibrated"] is False


def test_z_moved_3mm_exits_4_names_z_and_repairs_it(rec, capsys):
    d = rec["dir"]
    new = d / "new.yaml"
    rc = offline.main([str(d / "moved.mcap"), "--verify", str(d / "res.yaml"), "--repair", "-o", str(new),
                       *POINT, *NOISE])
    text = capsys.readouterr().out
    assert rc == 4, text
    assert "NOT consistent" in text and "z moved by" in text and "Repaired z from the" in text
    doc = yaml.safe_load(new.read_text())
    v = doc["verify"]
    assert v["consistent"] is False and v["moved"] == "z" and v["p_value"] < 1e-6
    assert v["rotation_deg"] is None and v["rotation_sigma_deg"] is None  # z: a translation only
    assert v["translation_mm"] == pytest.approx(3.0, abs=max(4 * v["translation_sigma_mm"], 0.5))
    alarms = doc["drift"]["alarms"]
    assert len(alarms) == 1
    a = alarms[0]
    assert a["transform"] == "z" and a["rotation_deg"] is None
    assert STEP_AT <= a["stamp"] - 1.7e9 <= STEP_AT + 40  # a few dwells after the step
    assert a["translation_mm"] == pytest.approx(3.0, abs=1.0)
    out = read_result(new)
    z = out.transforms["Z"]
    assert np.linalg.norm(z.matrix[:3, 3] - rec["z_new"]) < 2e-3
    assert not z.rotation_calibrated and np.array_equal(z.matrix[:3, :3], np.eye(3))
    assert doc["transforms"]["Z"]["rotation_calibrated"] is False and doc["transforms"]["Z"]["sigma"]["rotation_deg"] \
        is None
    old = read_result(d / "res.yaml")
    for key in "XY":
        np.testing.assert_array_equal(out.transforms[key].matrix, old.transforms[key].matrix)
    assert out.covariance is not None and out.covariance.shape == (15, 15)
    assert out.extra["repair"]["transform"] == "z" and "rotation_rms_deg" not in doc["residuals"]
    assert "nan" not in summary_line(out) and "residual RMS " in summary_line(out)  # the ~/repair answer
    # the repaired result is a reference of its own: the samples after the step agree with it
    assert offline.main([str(d / "moved.mcap"), "--start", str(STEP_AT + 15), "--verify", str(new), "-q",
                         *POINT, *NOISE]) == 0


def test_unchanged_stream_exits_0_without_alarm(rec, capsys, tmp_path):
    d = rec["dir"]
    out = tmp_path / "v.yaml"
    rc = offline.main([str(d / "same.mcap"), "--verify", str(d / "res.yaml"), "-o", str(out), *POINT, *NOISE])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "consistent: " in text and "no alarm" in text
    doc = yaml.safe_load(out.read_text())
    assert doc["verify"]["consistent"] is True and doc["verify"]["moved"] is None and doc["drift"]["alarms"] == []
    # without noise parameters the result's own noise model (with its point sigma) is used
    assert offline.main([str(d / "same.mcap"), "--verify", str(d / "res.yaml"), "-q", *POINT]) == 0


@pytest.mark.parametrize("case", ["pose_result_point_samples", "point_result_pose_samples"])
def test_other_tracker_types_result_is_one_line_and_exit_2(rec, capsys, case):
    d = rec["dir"]
    if case == "pose_result_point_samples":
        args = [str(d / "same.mcap"), "--verify", str(d / "pose.yaml"), *POINT]
        want = "a pose tracker's calibration (tracker_type pose), but tracker_type is point here"
    else:
        args = [str(d / "pose.mcap"), "--verify", str(d / "res.yaml")]
        want = "a point tracker's calibration (tracker_type point), but tracker_type is pose here"
    rc = offline.main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("axbycz_offline: error: ") and want in err[0], err
