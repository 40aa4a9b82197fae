"""The node's services over every marker robot of a cell, as plain data
(`data.cell_pairs.CellPipelines`): ``~/capture`` takes every robot in view,
``~/list_samples`` and ``~/remove_last`` cover the cell's samples (which robots were
observed at each moment), one ``/diagnostics`` line per robot, the markers per robot. Fed a
simulated cell from tf (`axbycz_simulate --marker-robots 2 --tf`), message by message as
the node's subscriptions feed it."""

from __future__ import annotations

import logging
import os
import subprocess
import sys

import pytest

from axbycz_calib.apps.bag_info import TF_KEYS
from axbycz_calib.data.cell_pairs import CellPipelines
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.io.bag import PoseBagReader

_TF = {"sensor_robot_source": "tf", "marker_robot_source": "tf", "tracker_source": "tf", "samples_file": "",
       "output_file": "", "settle_time": 0.5}


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("cell_services")
    env = dict(os.environ)
    env.pop("AXBYCZ_DEBUG", None)
    p = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--out", d / "tf.mcap", "--tf",
                        "--marker-robots", "2", "--configurations", "12", "--seed", "6", "--noise", "low",
                        "--dwell-time", "1.5", "--move-time", "1.5", "--out-of-view", "0.3", "--quiet"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    return d / "tf.mcap"


def _cell(marker_robots: str, **params) -> CellPipelines:
    s = Settings.from_params({**_TF, "marker_robots": marker_robots, **params})
    return CellPipelines(s, ["marker_robot", *[n.strip() for n in marker_robots.split(",")]], Pipeline(s))


def _feed(cell: CellPipelines, bag, every: float | None = None):
    """Every /tf message into robot 0's Pipeline and the cell's; with ``every``, ~/capture each
    ``every`` s of stamps. Returns the capture answers."""
    answers = []
    next_t = None
    with PoseBagReader([bag], TF_KEYS, optional=["tf_static"], poses=True) as reader:
        for key, item, _ in reader:
            static = key == "tf_static"
            cell.first.add_tf(item, static)
            cell.add_tf(item, static)
            if every is None or static or not item:
                continue
            t = item[0][0]
            next_t = t + every if next_t is None else next_t
            if t >= next_t:
                answers.append(cell.capture())
                next_t += every
    for p in cell.pipelines:
        p.release_waiting()
    return answers


def test_list_samples_remove_last_diagnostics_and_markers_cover_every_robot(bag):
    cell = _cell("marker_robot_1")
    _feed(cell, bag)
    cs = cell.samples()
    m, seen = cs.A.shape[0], cs.observed.sum(axis=1)
    assert m == 12 and seen[0] == 12 and 0 < seen[1] < 12, seen
    lines = cell.sample_lines()
    assert len(lines) == m == len(cell)
    out = [i for i in range(m) if not cs.observed[1, i]]
    assert all("marker_robot_1 not in view" in lines[i] for i in out)
    assert all("marker_robot_1 #" in lines[i] for i in range(m) if i not in out)
    assert lines[0].startswith("0: t = ") and "marker_robot #0 " in lines[0]
    values = dict(cell.status_values())
    assert list(values) == ["robot marker_robot", "robot marker_robot_1"]
    assert values["robot marker_robot_1"].startswith(f"{seen[1]} samples, in view at {seen[1]} of {m} cell samples")
    markers = cell.markers()
    ns = {(x.ns, x.frame) for x in markers}
    assert ("marker_robot_1/marker_flange", "marker_robot_1_base") in ns and ("marker_flange", "marker_base") in ns
    assert sum(x.ns == "marker_robot_1/marker_flange" for x in markers) == seen[1]
    assert cell.markers() is None  # nothing changed since
    n0, n1 = len(cell.first), len(cell.extra[0])
    ok, line = cell.remove_last()
    assert ok and line.startswith(f"removed cell sample {m - 1}: marker_robot's sample {n0 - 1}")
    assert len(cell) == m - 1 and len(cell.first) == n0 - 1
    assert len(cell.extra[0]) == n1 - bool(cs.observed[1, -1])
    assert cell.markers() is not None  # the removal changed the guidance


def test_capture_takes_every_robot_in_view_and_names_the_one_that_is_not(bag):
    cell = _cell("marker_robot_1, marker_robot_3", capture_mode="manual")  # robot 3: no streams at all
    answers = _feed(cell, bag, every=2.0)
    assert len(answers) > 10
    for ok, line in answers:  # every robot named: its sample, or why it was not captured
        for name in ("marker_robot", "marker_robot_1"):
            assert f"{name} sample " in line or f"{name} not captured (capture refused: " in line, line
        assert "; marker_robot_3 not captured (capture refused: no synchronized triplet yet)" in line, line
        assert ok == line.startswith("cell sample captured: ")
    for k, name in enumerate(cell.names):
        assert len(cell.pipelines[k]) == sum(f"{name} sample " in line for _, line in answers)
    assert 0 < len(cell.extra[0]) < len(cell.first) and len(cell.extra[1]) == 0  # robot 1 out of view at some
    values = dict(cell.status_values())
    assert values["robot marker_robot_3"] == (f"0 samples, in view at 0 of {len(cell)} cell samples; "
                                              "tracker: NOT in view (0 poses since the last report)")


def test_a_run_time_parameter_change_reaches_every_robots_pipeline():
    cell = _cell("marker_robot_1")
    s = cell.settings.replace(min_rotation_deg=25.0, settle_time=2.0)
    cell.update_settings(s)
    p = cell.extra[0].settings
    assert (p.min_rotation_deg, p.settle_time) == (25.0, 2.0)
    assert p.tf_chains["C"] == ("marker_robot_1_base", "marker_robot_1_flange")  # its own streams kept
    assert cell.settings.settle_time == 2.0  # the merge window


def test_auto_calibrate_waits_for_every_robot_in_view_and_names_those_not_ready(bag):
    """Robot 0 and marker_robot_1 in view (robot 1 at fewer moments), marker_robot_3 never:
    ready once both in view are; min_samples between their counts holds robot 1 back, named."""
    loose = {"target_sigma_deg": 5.0, "target_sigma_mm": 50.0}
    cell = _cell("marker_robot_1, marker_robot_3", **loose, min_samples=4)
    _feed(cell, bag)
    n0, n1 = len(cell.first), len(cell.extra[0])
    assert 4 <= n1 < n0 and len(cell.extra[1]) == 0
    assert cell.auto_ready() == (True, "every marker robot in view has its predicted sigmas below their targets: "
                                       f"marker_robot ({n0} samples), marker_robot_1 ({n1} samples); "
                                       "marker_robot_3 never in view")
    cell.update_settings(cell.settings.replace(min_samples=n1 + 1))
    assert cell.auto_ready() == (False, f"ready: marker_robot ({n0} samples); not ready: marker_robot_1 ({n1} "
                                        f"samples, min_samples {n1 + 1}); marker_robot_3 never in view")
    tight = _cell("marker_robot_1", target_sigma_deg=1e-6, target_sigma_mm=1e-6, min_samples=4)
    _feed(tight, bag)
    ready, line = tight.auto_ready()
    assert not ready and line.startswith("not ready: marker_robot (") and "a predicted sigma above its target" in line


def test_a_robots_live_chain_error_names_the_robot(bag, caplog):
    cell = _cell("marker_robot_1, marker_robot_3")  # robot 3's chains are in no tree of the bag
    with caplog.at_level(logging.INFO, logger="axbycz_calib.data.tf_streams"):
        _feed(cell, bag)
    lines = [r.getMessage() for r in caplog.records if r.name == "axbycz_calib.data.tf_streams"]
    assert any(ln.startswith("marker robot marker_robot_3, stream C: no transform from 'marker_robot_3_base' to "
                             "'marker_robot_3_flange' in /tf: ") for ln in lines), lines
    assert any(ln.startswith("marker robot marker_robot_1, stream B from tf: ") for ln in lines), lines
    named = [ln for ln in lines if "marker_robot_3" in ln or "marker_robot_1" in ln]
    assert named and all(ln.startswith("marker robot ") for ln in named), named
