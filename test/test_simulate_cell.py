"""`axbycz_simulate --marker-robots N` as a user runs it: one bag with every robot's streams,
a truth file with one section per marker robot; each extra robot's pair calibrates with
today's `axbycz_offline` on its own topics, and the cell's own replay solves them all."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from axbycz_calib.core.lie import pose_error
from axbycz_calib.io.cell_result import read_cell_result
from axbycz_calib.io.result import read_result


def _run(module, *args, timeout=300):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("AXBYCZ_DEBUG", None)
    p = subprocess.run([sys.executable, "-m", module, *map(str, args)], capture_output=True, text=True, env=env,
                       timeout=timeout)
    return p.returncode, p.stdout, p.stderr


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    d = tmp_path_factory.mktemp("cell")
    code, out, err = _run("axbycz_calib.apps.simulate", "--out", d / "cell.mcap", "--marker-robots", "3",
                          "--configurations", "30", "--seed", "4", "--noise", "medium", "--dwell-time", "1.5",
                          "--move-time", "1.5", "--out-of-view", "0.25", "--quiet")
    assert code == 0, err
    return d


def test_bag_holds_every_robots_streams_and_truth_one_section_each(cell):
    with AnyReader([cell / "cell.mcap"]) as reader:  # rosbags, not our reader
        topics = {c.topic: c.msgcount for c in reader.connections}
        frames = {}
        for conn, _, raw in reader.messages():
            if conn.topic not in frames:
                frames[conn.topic] = reader.deserialize(raw, conn.msgtype).header.frame_id
    assert set(topics) == {"/sensor_robot/flange_pose", "/marker_robot/flange_pose", "/tracker/marker_pose",
                           "/marker_robot_1/flange_pose", "/tracker/marker_robot_1/marker_pose",
                           "/marker_robot_2/flange_pose", "/tracker/marker_robot_2/marker_pose"}
    assert frames["/marker_robot_2/flange_pose"] == "marker_robot_2_base"
    assert frames["/tracker/marker_robot_1/marker_pose"] == "tracker"
    # an extra marker out of view at a quarter of the dwells publishes clearly fewer tracker poses
    assert topics["/tracker/marker_robot_1/marker_pose"] < 0.9 * topics["/tracker/marker_pose"]
    truth = read_cell_result(cell / "cell_truth.yaml")
    assert truth.names == ["marker_robot", "marker_robot_1", "marker_robot_2"]
    Y = [truth.robots[n].transforms["Y"] for n in truth.names]
    assert [y.child for y in Y] == ["marker_base", "marker_robot_1_base", "marker_robot_2_base"]
    assert np.linalg.norm(Y[1].matrix[:3, 3] - Y[2].matrix[:3, 3]) > 1.0  # distinct robots


def test_an_extra_robots_pair_calibrates_with_todays_offline(cell):
    code, _, err = _run("axbycz_calib.apps.offline", cell / "cell.mcap",
                        "--set", "marker_robot_pose_topic=/marker_robot_2/flange_pose",
                        "--set", "tracker_pose_topic=/tracker/marker_robot_2/marker_pose",
                        "--set", "marker_base_frame=marker_robot_2_base", "--output", cell / "pair2.yaml")
    assert code == 0, err
    got = read_result(cell / "pair2.yaml")
    truth = read_cell_result(cell / "cell_truth.yaml").robots["marker_robot_2"]
    for key in "XYZ":
        rot, tr = pose_error(got.transforms[key].matrix, truth.transforms[key].matrix)
        assert rot < np.radians(0.2) and tr < 3e-3, (key, rot, tr)


def test_offline_solves_the_cell_from_the_bag_and_its_samples_file_gives_the_same(cell):
    code, out, err = _run("axbycz_calib.apps.offline", cell / "cell.mcap", "--marker-robots",
                          "marker_robot_1,marker_robot_2", "--output", cell / "cell.yaml",
                          "--samples", cell / "cell.jsonl")
    assert code == 0, err
    got = read_cell_result(cell / "cell.yaml")
    truth = read_cell_result(cell / "cell_truth.yaml")
    assert got.names == truth.names and not got.not_solved
    for name in truth.names:  # the frames the recording used
        assert got.robots[name].transforms["Y"].child == truth.robots[name].transforms["Y"].child
    for name in truth.names:
        for key in "XYZ":
            rot, tr = pose_error(got.robots[name].transforms[key].matrix, truth.robots[name].transforms[key].matrix)
            assert rot < np.radians(0.2) and tr < 2e-3, (name, key, rot, tr)
    seen = [int(x) for x in out.split("in view at ")[1:] for x in [x.split(",")[0].split()[0]]]
    assert seen[0] == 30 and 0 < seen[1] < 30 and 0 < seen[2] < 30  # extra markers out of view at some dwells
    code, _, err = _run("axbycz_calib.apps.offline", cell / "cell.jsonl", "--output", cell / "again.yaml")
    assert code == 0, err
    again = read_cell_result(cell / "again.yaml")
    for name in truth.names:
        for key in "XYZ":
            assert np.array_equal(again.robots[name].transforms[key].matrix, got.robots[name].transforms[key].matrix)


def test_marker_robots_flag_checks():
    code, _, err = _run("axbycz_calib.apps.simulate", "--out", "/tmp/never.mcap", "--marker-robots", "5")
    assert code == 2 and "1 to 4 marker robots" in err and "Traceback" not in err
