"""`axbycz_offline INPUT --verify RESULT [--repair --output NEW.yaml]`: a stored calibration
scored on new samples (the node's samples files, simulated on the PUMA 560 pair at the
paper's high noise): exit 4 with the alarm and the moved transform named, exit 0 on an
unchanged stream, the repaired Z near the new truth, and one line with exit 2 for a RESULT
that is missing, unreadable, of another cell's frames or without a covariance."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import yaml

from axbycz_calib.apps import offline
from axbycz_calib.apps.bench_drift import step_pose
from axbycz_calib.core.lie import pose_error
from axbycz_calib.data.store import Samples, write_samples_file
from axbycz_calib.io import named
from axbycz_calib.io.result import read_result
from axbycz_calib.sim import paper as sim

NM = sim.noise_model("high")
NOISE = [f"--set=noise_{k}={v!r}" for k, v in (
    ("rot_a_deg", math.degrees(NM.rot_a)), ("trans_a_mm", NM.trans_a * 1e3), ("rot_b_deg", math.degrees(NM.rot_b)),
    ("trans_b_mm", NM.trans_b * 1e3), ("rot_c_deg", math.degrees(NM.rot_c)), ("trans_c_mm", NM.trans_c * 1e3))]


def _write(path, A, B, C, t0=0.0):
    write_samples_file(path, Samples(A, B, C, t0 + np.arange(A.shape[0], dtype=float)))
    return str(path)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """A calibration from 100 samples, a stream whose Z moves by 1 deg / 3 mm at sample 60
    of 120, and an unchanged stream of 120."""
    d = tmp_path_factory.mktemp("verify")
    rng = np.random.default_rng(7)
    T = sim.TRUTH_TABLE_I
    cal = sim.puma_samples(rng, 100, "high")
    Zn = step_pose(T[2], math.radians(1.0), 0.003, rng)
    pre, post = sim.puma_samples(rng, 60, "high"), sim.puma_samples(rng, 60, "high", truth=(T[0], T[1], Zn))
    same = sim.puma_samples(rng, 120, "high")
    out = {"dir": d, "Zn": Zn,
           "cal": _write(d / "cal.jsonl", cal.A, cal.B, cal.C),
           "moved": _write(d / "moved.jsonl", *(np.concatenate([a, b]) for a, b in (
               (pre.A, post.A), (pre.B, post.B), (pre.C, post.C))), t0=100.0),
           "same": _write(d / "same.jsonl", same.A, same.B, same.C, t0=100.0)}
    assert offline.main([out["cal"], "-q", "-o", str(d / "res.yaml"), *NOISE]) == 0
    assert offline.main([out["cal"], "-q", "-o", str(d / "paper.yaml"), "--method", "paper", *NOISE]) == 0
    out["res"] = str(d / "res.yaml")
    return out


def test_moved_z_exits_4_names_z_and_repairs_it(cell, capsys):
    new = cell["dir"] / "new.yaml"
    rc = offline.main([cell["moved"], "--verify", cell["res"], "--repair", "-o", str(new), *NOISE])
    text = capsys.readouterr().out
    assert rc == 4
    assert "NOT consistent" in text and "Z moved by" in text
    doc = yaml.safe_load(new.read_text())
    v = doc["verify"]
    assert v["consistent"] is False and v["moved"] == "Z" and v["samples"] == 120 and v["p_value"] < 1e-6
    assert v["rotation_deg"] == pytest.approx(1.0, abs=4 * v["rotation_sigma_deg"])
    assert v["translation_mm"] == pytest.approx(3.0, abs=4 * v["translation_sigma_mm"])
    alarms = doc["drift"]["alarms"]
    assert len(alarms) == 1
    a = alarms[0]
    assert a["transform"] == "Z" and 60 <= a["sample"] <= 72  # high noise, 1 deg: a few samples
    assert a["stamp"] == 100.0 + a["sample"]
    assert set(a) >= {"sample", "stamp", "transform", "rotation_deg", "translation_mm"}
    rec = read_result(new)
    er, et = pose_error(rec.transforms["Z"].matrix, cell["Zn"])
    assert math.degrees(float(er)) < 0.2 and float(et) * 1e3 < 2.0
    old = read_result(cell["res"])
    for key in "XY":
        np.testing.assert_array_equal(rec.transforms[key].matrix, old.transforms[key].matrix)
    assert rec.covariance is not None and rec.extra["repair"]["transform"] == "Z"


def test_unchanged_stream_exits_0_without_alarm(cell, capsys, tmp_path):
    out = tmp_path / "v.yaml"
    rc = offline.main([cell["same"], "--verify", cell["res"], "-o", str(out), *NOISE])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "consistent: 120 samples" in text and "no alarm" in text
    doc = yaml.safe_load(out.read_text())
    assert doc["verify"]["consistent"] is True and doc["verify"]["moved"] is None
    assert doc["drift"]["alarms"] == []


def test_a_named_calibration_and_its_noise_model(cell, capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("ROS_HOME", str(tmp_path))
    named.store_named("cellA", read_result(cell["res"]), os.environ)
    # no noise parameters: the result's own noise model is used
    assert offline.main([cell["moved"], "--verify", "cellA", "-q"]) == 4
    assert offline.main([cell["same"], "--verify", "cellA", "-q"]) == 0


@pytest.mark.parametrize("case", ["missing", "missing_name", "unreadable", "frames", "no_covariance"])
def test_bad_result_is_one_line_and_exit_2(cell, capsys, tmp_path, case):
    args: list[str] = []
    if case == "missing":
        result, want = str(tmp_path / "nope.yaml"), "no such result file"
    elif case == "missing_name":
        result, want = "no_such_calibration", "no such stored calibration"
    elif case == "unreadable":
        bad = tmp_path / "bad.yaml"
        bad.write_text("schema: [unclosed\n")
        result, want = str(bad), "not valid YAML"
    elif case == "frames":
        result, want = cell["res"], "a calibration of other frames: X is"
        args = ["--set", "eye_frame=camera"]
    else:
        result, want = str(cell["dir"] / "paper.yaml"), "has no covariance"
    rc = offline.main([cell["same"], "--verify", result, *args, *NOISE])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("axbycz_offline: error: ") and want in err[0], err
