"""A cell whose marker robots' flange and tracker streams come from tf: the per-robot
parameters ``<robot>.<key>`` (`param_table.ROBOT_KEYS`), `axbycz_simulate --marker-robots N
--tf` (every arm as a robot_state_publisher tree), and the offline replay of that tf bag
giving the samples and the result of the same recording as pose topics."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from axbycz_calib.core.errors import InputError
from axbycz_calib.data.cell_pairs import cell_frames, cell_names, robot_settings
from axbycz_calib.data.cell_store import read_cell_samples
from axbycz_calib.data.params import Settings, load_params_file
from axbycz_calib.io.cell_result import read_cell_result

_SIM = ["--marker-robots", "3", "--configurations", "16", "--seed", "5", "--noise", "medium", "--dwell-time", "1.5",
        "--move-time", "1.5", "--out-of-view", "0.25", "--quiet"]
_TF = {"sensor_robot_source": "tf", "marker_robot_source": "tf", "tracker_source": "tf"}


def _run(module, *args, timeout=300):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("AXBYCZ_DEBUG", None)
    p = subprocess.run([sys.executable, "-m", module, *map(str, args)], capture_output=True, text=True, env=env,
                       timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def _params(path, lines):
    path.write_text("axbycz_calibration:\n  ros__parameters:\n" + "".join(f"    {x}\n" for x in lines))
    return path


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("cell_tf")
    for name, extra in (("topics", []), ("tf", ["--tf"])):
        code, _, err = _run("axbycz_calib.apps.simulate", "--out", d / f"{name}.mcap", *_SIM, *extra)
        assert code == 0, err
    _params(d / "topics.yaml", ["marker_robots: 'marker_robot_1, marker_robot_2'"])
    # the tf sources once for all: every robot's chains follow them (the defaults of ROBOT_KEYS)
    _params(d / "tf.yaml", ["marker_robots: 'marker_robot_1, marker_robot_2'",
                            *(f"{k}: {v}" for k, v in _TF.items())])
    return d


def test_the_tf_bag_holds_every_arm_as_a_tree(bags):
    with AnyReader([bags / "tf.mcap"]) as reader:  # rosbags, not our reader
        assert {c.topic for c in reader.connections} == {"/tf", "/tf_static"}
        edges = set()
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            edges |= {(t.header.frame_id, t.child_frame_id) for t in msg.transforms}
    for arm, base, flange, marker in (("marker", "marker_base", "marker_flange", "marker_tracked"),
                                      ("marker_robot_2", "marker_robot_2_base", "marker_robot_2_flange",
                                       "marker_robot_2_marker_tracked")):
        assert (base, f"{arm}_base_link") in edges and (f"{arm}_link6", flange) in edges
        assert (f"{arm}_link5", f"{arm}_link6") in edges and ("tracker", marker) in edges


def test_offline_replay_of_the_tf_bag_equals_the_topic_bags(bags):
    for name in ("topics", "tf"):
        code, _, err = _run("axbycz_calib.apps.offline", bags / f"{name}.mcap", "--params", bags / f"{name}.yaml",
                            "-o", bags / f"{name}_result.yaml", "--samples", bags / f"{name}_samples.jsonl")
        assert code == 0, err
    a, b = read_cell_samples(bags / "topics_samples.jsonl"), read_cell_samples(bags / "tf_samples.jsonl")
    assert a.names == b.names == ["marker_robot", "marker_robot_1", "marker_robot_2"]
    np.testing.assert_array_equal(a.observed, b.observed)
    assert a.observed.sum(axis=1).min() < a.A.shape[0]  # a marker out of view at some samples
    np.testing.assert_array_equal(a.stamps, b.stamps)
    for key in "ABC":  # the chains composed, to rounding
        np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=0, atol=1e-12)
    ra, rb = read_cell_result(bags / "topics_result.yaml"), read_cell_result(bags / "tf_result.yaml")
    assert list(rb.robots) == a.names and not rb.not_solved
    for name in a.names:
        for key in "XYZ":
            ta, tb = ra.robots[name].transforms[key], rb.robots[name].transforms[key]
            assert (ta.parent, ta.child) == (tb.parent, tb.child)
            np.testing.assert_allclose(tb.matrix, ta.matrix, rtol=0, atol=1e-9)
    z2 = rb.robots["marker_robot_2"].transforms["Z"]
    assert (z2.parent, z2.child) == ("marker_robot_2_flange", "marker_robot_2_marker")


def test_a_robots_chain_that_is_not_in_the_bag_is_one_line_naming_the_robot(bags):
    # nested, as rcl reads it: marker_robot_1.tracker_tf_child
    pfile = bags / "bad.yaml"
    pfile.write_text((bags / "tf.yaml").read_text() + "    marker_robot_1:\n      tracker_tf_child: nowhere\n")
    code, _, err = _run("axbycz_calib.apps.offline", bags / "tf.mcap", "--params", pfile, "-q")
    assert code == 2
    line = err.strip()
    assert "\n" not in line and line.startswith("axbycz_offline: error: ")
    assert "marker robot marker_robot_1, stream B (source tf): no transform from 'tracker' to 'nowhere'" in line, line


def test_per_robot_parameters_nested_or_dotted_and_their_defaults(tmp_path):
    pfile = _params(tmp_path / "p.yaml", ["marker_robots: 'left, right'", "marker_robot_source: tf",
                                          "left:", "  tracker_source: tf", "  tracker_tf_child: left_tag",
                                          "  marker_robot_tf_child: left_tool0",
                                          "right.marker_robot_source: topic", "right.tool_frame: right_pen"])
    s = Settings.from_params(load_params_file(pfile))
    assert s.robot_params == {"left": {"tracker_source": "tf", "tracker_tf_child": "left_tag",
                                       "marker_robot_tf_child": "left_tool0"},
                              "right": {"marker_robot_source": "topic", "tool_frame": "right_pen"}}
    left, right = robot_settings(s, "left"), robot_settings(s, "right")
    assert left.tf_chains == {"B": ("tracker", "left_tag"), "C": ("left_base", "left_tool0")}
    assert right.tf_chains == {} and right.topics["C"] == "/right/flange_pose"
    assert cell_frames(s)["left"] == {"marker_base_frame": "left_base", "marker_flange_frame": "left_tool0",
                                      "tool_frame": "left_marker"}
    assert cell_frames(s)["right"]["tool_frame"] == "right_pen"
    assert s.replace(min_samples=12).robot_params == s.robot_params  # a run-time set keeps them
    assert cell_names(s) == ["marker_robot", "left", "right"]


@pytest.mark.parametrize("params, needle", [
    ({"marker_robots": "left", "lefty.tracker_source": "tf"}, "lefty.tracker_source: 'lefty' is not one of "
                                                               "marker_robots (left)"),
    ({"marker_robots": "left", "left.tracker_source": "tf", "left.tracker_tf_child": "tracker"},
     "marker robot left: tracker_tf_parent and tracker_tf_child are both 'tracker': a pose needs two frames"),
])
def test_per_robot_parameters_that_do_not_fit_are_one_line(params, needle):
    with pytest.raises(InputError) as err:
        cell_names(Settings.from_params(params))
    assert needle in str(err.value) and "\n" not in str(err.value)
