"""A cell's samples file (version 2) through `axbycz_offline` as a user runs it: every
marker robot solved in one run, the cell result file with one section per robot, a robot
never in view named in one line (exit 3) while the others are solved and written."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from axbycz_calib import calibrate_cell
from axbycz_calib.core.lie import invert, pose_error, pose_from_pq
from axbycz_calib.data.cell_store import CellSamples, read_cell_samples, write_cell_samples
from axbycz_calib.data.errors import StoreError
from axbycz_calib.data.store import Sample, SampleStore
from axbycz_calib.io.cell_result import read_cell_result
from axbycz_calib.io.result import from_dict
from axbycz_calib.sim.cell import cell_samples

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_offline import error_line, run_cli  # the CLI as a user runs it, one copy

NAMES = ["left", "right"]


@pytest.fixture(scope="module")
def cell():
    d = cell_samples(np.random.default_rng(21), 60, 2, "medium", gaussian=True, out_of_view={1: 0.3})
    return d, CellSamples(NAMES, d.A, d.B, d.C, d.observed, np.arange(60.0))


def test_samples_file_round_trip(cell, tmp_path):
    d, cs = cell
    path = write_cell_samples(tmp_path / "cell.jsonl", cs)
    back = read_cell_samples(path)
    assert back.names == NAMES
    assert np.array_equal(back.A, cs.A) and np.array_equal(back.observed, cs.observed)
    seen = cs.observed
    assert np.array_equal(back.B[seen], cs.B[seen]) and np.isnan(back.B[~seen]).all()
    rec = json.loads(path.read_text().splitlines()[1 + int(np.argmin(seen[1]))])
    assert rec["robots"]["right"] is None and set(rec["robots"]["left"]) == {"B", "C"}


def test_version_1_files_still_read(tmp_path):
    d = cell_samples(np.random.default_rng(2), 12, 1, None, generator="paper")
    with SampleStore(tmp_path / "v1.jsonl", 100) as store:
        for i in range(12):
            store.append(Sample(float(i), d.A[i], d.B[0, i], d.C[0, i]))
    cs = read_cell_samples(tmp_path / "v1.jsonl", ["only"])
    assert cs.names == ["only"] and cs.B.shape == (1, 12, 4, 4) and cs.observed.all()
    assert np.array_equal(cs.C[0], d.C[0])


def test_bad_record_names_line_and_robot(cell, tmp_path):
    _, cs = cell
    path = write_cell_samples(tmp_path / "cell.jsonl", cs)
    lines = path.read_text().splitlines()
    rec = json.loads(lines[3])
    rec["robots"]["left"]["C"] = [[1.0, 0.0], [0.0, 1.0]]
    lines[3] = json.dumps(rec)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(StoreError, match=r"cell.jsonl: line 4: robot 'left' 'C' has shape \(2, 2\), expected"):
        read_cell_samples(path)


def test_offline_solves_every_robot_and_writes_one_section_each(cell, tmp_path):
    d, cs = cell
    path = write_cell_samples(tmp_path / "cell.jsonl", cs)
    out = tmp_path / "cell_result.yaml"
    code, stdout, stderr = run_cli(path, "--output", out)
    assert code == 0, stderr
    assert out.with_suffix(".urdf").exists() and "axbycz_right_Y_xyz" in out.with_suffix(".xacro").read_text()
    assert "left in view at 60, right in view at 42" in stdout and "left->right (base to base)" in stdout
    rec = read_cell_result(out)
    assert rec.names == NAMES and not rec.not_solved
    lib = calibrate_cell(cs.A, cs.B, cs.C, cs.observed, noise=None, names=NAMES, seed=0)
    for k, name in enumerate(NAMES):
        r = rec.robots[name]
        assert r.transforms["Y"].child == f"{name}_base"
        rot, tr = pose_error(r.transforms["Y"].matrix, d.Y[k])
        assert rot < np.radians(0.2) and tr < 2e-3
        # the file holds the library's answer on the same samples
        assert np.abs(r.transforms["Z"].matrix - lib.Z[k]).max() < 1e-6
        assert r.samples_used == int(cs.observed[k].sum())
    assert np.array_equal(rec.robots["left"].transforms["X"].matrix, rec.robots["right"].transforms["X"].matrix)
    doc = yaml.safe_load(out.read_text())
    between = doc["between"]["left->right"]
    T = pose_from_pq(between["translation"], between["quaternion"])
    assert pose_error(T, invert(d.Y[0]) @ d.Y[1])[1] < 3e-3
    assert from_dict(doc["robots"]["right"]).transforms["Z"].child == "right_marker"


def test_robot_never_in_view_named_in_one_line_exit_3_others_written(cell, tmp_path):
    d, cs = cell
    seen = cs.observed.copy()
    seen[1] = False
    B = cs.B.copy()
    B[1] = np.nan
    path = write_cell_samples(tmp_path / "cell.jsonl", cs._replace(B=B, observed=seen))
    out = tmp_path / "cell_result.yaml"
    code, stdout, stderr = run_cli(path, "--output", out)
    assert code == 3
    assert error_line(stderr) == "axbycz_offline: error: right not solved: never in view (0 of 60 samples)"
    rec = read_cell_result(out)
    assert list(rec.robots) == ["left"] and "right" in rec.not_solved
    assert pose_error(rec.robots["left"].transforms["Y"].matrix, d.Y[0])[1] < 2e-3


def test_robot_below_min_samples_named(cell, tmp_path):
    _, cs = cell
    seen = cs.observed.copy()
    seen[1, 8:] = False
    path = write_cell_samples(tmp_path / "cell.jsonl", cs._replace(observed=seen))
    n = int(seen[1].sum())
    code, _, stderr = run_cli(path, "--set", "min_samples=10")
    assert code == 3 and n < 10
    assert error_line(stderr) == (f"axbycz_offline: error: right not solved: in view at {n} of 60 samples, at least "
                                  "10 needed (min_samples)")
