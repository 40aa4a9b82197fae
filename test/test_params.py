"""params: the parameter list, Settings validation, params files, config/calibration.yaml."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from axbycz_calib import calibrate
from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.data import params
from axbycz_calib.sim.paper import paper_samples

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config" / "calibration.yaml"


def test_config_file_lists_exactly_params_with_defaults():
    doc = yaml.safe_load(CONFIG.read_text())
    values = doc[params.NODE_NAME]["ros__parameters"]
    assert list(values) == [p.name for p in params.PARAMS]
    for p in params.PARAMS:
        v = values[p.name]
        assert type(v) is p.type, (p.name, v)  # 10.0 not 10: ROS refuses an int for a double
        assert v == p.default, p.name
    # Generated text and file agree to the character (comments = the descriptions).
    assert CONFIG.read_text() == params.params_yaml()


def test_every_param_documented_and_valid_default():
    text = CONFIG.read_text().splitlines()
    for p in params.PARAMS:
        assert p.description and p.type in (str, int, float, bool)
        k = next(i for i, line in enumerate(text) if line.strip().startswith(p.name + ":"))
        assert text[k - 1].strip().startswith("#"), p.name
        assert params.validate_param(p.name, p.default) is None, p.name
        if p.choices:
            assert p.default in p.choices
    # the named defaults
    s = params.Settings.from_params({})
    assert (s.sensor_robot_pose_topic, s.marker_robot_pose_topic, s.tracker_pose_topic) == (
        "/sensor_robot/flange_pose", "/marker_robot/flange_pose", "/tracker/marker_pose")
    assert (s.min_rotation_deg, s.sync_tolerance, s.max_interpolation_gap) == (10.0, 0.01, 0.0)
    assert (s.ransac_rot_threshold_deg, s.ransac_trans_threshold_mm, s.capture_mode) == (1.5, 6.0, "auto")
    assert s.reference_stream == "B"


def test_settings_fields_are_the_params():
    # and a cell's per-robot parameters <robot>.<key>, by robot
    assert [f.name for f in dataclasses.fields(params.Settings)] == [p.name for p in params.PARAMS] + ["robot_params"]


def test_every_method_and_init_choice_solves():
    """The choices the params offer for method and init are what the solver takes: each solves."""
    d = paper_samples(np.random.default_rng(3), 12, None)
    for method in params.PARAMS_BY_NAME["method"].choices:
        for init in params.PARAMS_BY_NAME["init"].choices:
            kw = params.solver_kwargs(params.Settings.from_params({"method": method, "init": init}))
            res = calibrate(d.A, d.B, d.C, **kw)
            assert np.abs(res.X - d.X).max() < 1e-6, (method, init)


@pytest.mark.parametrize(
    "name, value, words",
    [
        ("min_rotation_deg", -1.0, "[0, 180]"),
        ("capture_mode", "sometimes", "auto, continuous, manual"),
        ("qos_depth", 1.5, "an integer"),
        ("publish_tf", 1, "boolean"),
        ("still_trans_mm_s", float("nan"), "finite"),
        ("tracker_pose_topic", "", "empty"),
        ("no_such_param", 1, "unknown parameter"),
        ("robust", "lmeds", "none, ransac"),
    ],
)
def test_validate_param_refusals(name, value, words):
    reason = params.validate_param(name, value)
    assert reason is not None and words in reason
    assert "\n" not in reason


def test_validate_param_accepts():
    assert params.validate_param("min_rotation_deg", 5) is None  # an int is fine for a double
    assert params.validate_param("seed", -1) is None
    assert params.validate_param("qos_reliability", "best_effort") is None


def test_settings_from_params_and_si_views():
    s = params.Settings.from_params({"min_rotation_deg": 20, "still_trans_mm_s": 3.0, "seed": -1})
    assert isinstance(s.min_rotation_deg, float) and s.min_rotation_deg == 20.0
    assert s.min_rotation_rad == pytest.approx(math.radians(20))
    assert s.still_trans_m_s == pytest.approx(0.003)
    with pytest.raises(CalibrationError, match=r"unknown parameter 'min_rotation'.*did you mean 'min_rotation_deg'"):
        params.Settings.from_params({"min_rotation": 3.0})
    with pytest.raises(CalibrationError, match="noise sigmas must be given all six or none"):
        params.Settings.from_params({"noise_rot_a_deg": 0.1})
    r = s.replace(capture_mode="manual")
    assert r.capture_mode == "manual" and s.capture_mode == "auto"
    with pytest.raises(CalibrationError, match="capture_mode"):
        s.replace(capture_mode="x")


def test_solver_kwargs_and_noise_model():
    s = params.Settings.from_params({})
    kw = params.solver_kwargs(s)
    assert kw == {"method": "joint", "init": "auto", "robust": None, "noise": None, "seed": 0}
    noisy = params.Settings.from_params({
        "robust": "ransac", "seed": -1,
        "noise_rot_a_deg": 0.1, "noise_trans_a_mm": 0.5, "noise_rot_b_deg": 0.2,
        "noise_trans_b_mm": 1.0, "noise_rot_c_deg": 0.3, "noise_trans_c_mm": 2.0,
    })
    kw = params.solver_kwargs(noisy)
    assert kw["robust"] == "ransac" and kw["seed"] is None
    n = kw["noise"]
    assert n.rot_a == pytest.approx(math.radians(0.1)) and n.trans_c == pytest.approx(0.002)
    assert n.rot_b == pytest.approx(math.radians(0.2)) and n.trans_b == pytest.approx(0.001)
    rk = params.ransac_kwargs(noisy)
    assert rk == {"threshold": "chi2", "rot_threshold": pytest.approx(math.radians(1.5)),
                  "trans_threshold": pytest.approx(0.006)}


def _write(tmp_path, text, name="p.yaml"):
    f = tmp_path / name
    f.write_text(text)
    return f


def test_load_params_file_sections(tmp_path):
    f = _write(tmp_path, """
/**:
  ros__parameters:
    use_sim_time: true
    min_samples: 20
    capture_mode: continuous
other_node:
  ros__parameters:
    whatever: 1
axbycz_calibration:
  ros__parameters:
    capture_mode: manual
    sync_tolerance: 0.02
""")
    d = params.load_params_file(f)
    assert d == {"min_samples": 20, "capture_mode": "manual", "sync_tolerance": 0.02}
    s = params.Settings.from_params(d)
    assert (s.min_samples, s.capture_mode, s.sync_tolerance) == (20, "manual", 0.02)
    # the shipped file loads to the defaults
    assert params.Settings.from_params(params.load_params_file(CONFIG)) == params.Settings.from_params({})
    # a namespaced node name matches too
    g = _write(tmp_path, "/robots/axbycz_calibration:\n  ros__parameters:\n    qos_depth: 7\n", "g.yaml")
    assert params.load_params_file(g) == {"qos_depth": 7}


@pytest.mark.parametrize(
    "text, words",
    [
        ("axbycz_calibration:\n  ros__parameters:\n    min_rotation: 3.0\n", "unknown parameter 'min_rotation'"),
        ("axbycz_calibration:\n  ros__parameters:\n    qos_depth: many\n", "parameter 'qos_depth' must be an integer"),
        ("axbycz_calibration:\n  ros__parameters:\n    capture_mode: [auto\n", "not valid YAML at line"),
        ("some_node:\n  ros__parameters:\n    a: 1\n", "no section applies to node /axbycz_calibration"),
        ("axbycz_calibration:\n  min_samples: 3\n", "has no 'ros__parameters:'"),
        ("- 1\n- 2\n", "expected a mapping"),
        ("axbycz_calibration:\n  ros__parameters:\n    noise_rot_a_deg: 0.1\n", "all six or none"),
    ],
)
def test_load_params_file_errors_name_file_key_reason(tmp_path, text, words):
    f = _write(tmp_path, text)
    with pytest.raises(CalibrationError) as ei:
        params.load_params_file(f)
    msg = str(ei.value)
    assert str(f) in msg and words in msg, msg
    assert "\n" not in msg


def test_load_params_file_missing(tmp_path):
    with pytest.raises(CalibrationError, match="cannot read params file"):
        params.load_params_file(tmp_path / "nope.yaml")


def test_pipeline_doc_table_is_params():
    doc = (REPO / "docs" / "PIPELINE.md").read_text()
    assert params.params_markdown() in doc
    assert doc.count("\n| `") >= len(params.PARAMS)


def test_write_params_file_round_trip(tmp_path):
    values = {
        "min_samples": 12, "settle_time": 10.0, "still_rot_deg_s": 1e-05, "sync_tolerance": 0.02,
        "check_conventions": False, "capture_mode": "manual", "seed": -1,
        "samples_file": str(tmp_path / 'dir with "quotes" and \\ back' / "s.jsonl"), "output_file": "",
    }
    f = params.write_params_file(tmp_path / "p.yaml", values)
    back = params.load_params_file(f)
    assert back == values
    assert all(type(back[k]) is type(v) for k, v in values.items())  # 10.0 stays a double
    assert "settle_time: 10.0" in f.read_text() and "still_rot_deg_s: 1.0e-05" in f.read_text()
    # Built-ins pass through; a section key for any namespace matches the node too.
    g = params.write_params_file(tmp_path / "g.yaml", {"use_sim_time": True, "qos_depth": 7},
            node="/**/axbycz_calibration")
    assert g.read_text().startswith("/**/axbycz_calibration:\n  ros__parameters:\n")
    assert params.load_params_file(g) == {"qos_depth": 7}
    # Every default written and read back gives the default settings.
    defaults = params.Settings.from_params({}).as_params()
    assert params.Settings.from_params(params.load_params_file(params.write_params_file(tmp_path / "d.yaml",
            defaults))) == \
        params.Settings.from_params({})
    with pytest.raises(TypeError, match="parameter 'seed'"):
        params.write_params_file(tmp_path / "bad.yaml", {"seed": [1, 2]})


def test_suggest_names_the_closest_parameter():
    assert params.suggest("settle_tme") == " (did you mean 'settle_time'?)"
    assert params.suggest("zzzzzz") == ""


def test_check_change_refuses_with_the_nodes_reasons():
    s = params.Settings.from_params({})
    assert params.check_change(s, {"robust": "ransac", "settle_time": 2.0, "use_sim_time": True}) is None
    assert params.check_change(s, {"nope": 1}) == "unknown parameter 'nope'"
    assert params.check_change(s, {"max_samples": 50}) == (
        "'max_samples' cannot change while the node runs: set it in the params file and restart")
    assert params.check_change(s, {"capture_mode": "sometimes"}) == (
        "'capture_mode' must be one of auto, continuous, manual; got 'sometimes'")
    assert "all six or none" in params.check_change(s, {"noise_rot_a_deg": 0.1})
    # the first refusal in the order given
    assert params.check_change(s, {"settle_time": 1.0, "nope": 1, "max_samples": 50}) == "unknown parameter 'nope'"


# --- shared bringup files, resolved as rcl does --------------------------------------------

BRINGUP = """
/**:
  ros__parameters:
    use_sim_time: true
    robot_description: "<robot/>"
    min_samples: 12
/cell1/axbycz_calibration:
  ros__parameters:
    qos_depth: 7
    capture_mode: continuous
/cell2/axbycz_calibration:
  ros__parameters:
    qos_depth: 9
/cell1/*:
  ros__parameters:
    publish_rate: 50.0
robot_state_publisher:
  ros__parameters:
    frame_prefix: "x/"
"""


def test_bringup_file_sections_for_this_node_only(tmp_path):
    """A shared bringup file: '/**' with use_sim_time and other nodes' keys, a section per
    cell, another node's section. Each cell gets its own section plus '/**' (other nodes'
    keys ignored); without a namespace the file is refused naming both cells."""
    f = _write(tmp_path, BRINGUP)
    assert params.load_params_file(f, "/cell1/axbycz_calibration") == {"min_samples": 12, "qos_depth": 7,
                                                                 "capture_mode": "continuous"}
    assert params.load_params_file(f, "/cell2/axbycz_calibration") == {"min_samples": 12, "qos_depth": 9}
    values, foreign, applies = params.read_params_file(f, "/cell1/axbycz_calibration")
    assert foreign == {"robot_description", "publish_rate"} and applies
    with pytest.raises(params.ParamsError) as ei:
        params.load_params_file(f)
    assert str(ei.value) == (f"{f}: sections for 2 nodes (/cell1/axbycz_calibration, /cell2/axbycz_calibration): "
                             "say which one with --namespace")
    # only wildcards: the root node, other nodes' keys ignored
    g = _write(tmp_path, "/**:\n  ros__parameters:\n    use_sim_time: true\n    robot_description: x\n", "g.yaml")
    assert params.load_params_file(g) == {}


def test_unknown_key_in_own_section_is_refused_with_closest_name(tmp_path):
    f = _write(tmp_path, BRINGUP.replace("    qos_depth: 7\n", "    qos_dept: 7\n"))
    with pytest.raises(params.ParamsError) as ei:
        params.load_params_file(f, "/cell1/axbycz_calibration")
    assert str(ei.value) == (f"{f}: section '/cell1/axbycz_calibration': unknown parameter 'qos_dept' "
                             "(did you mean 'qos_depth'?)")
    # the other cell's typo is not this node's business
    assert params.load_params_file(f, "/cell2/axbycz_calibration")["qos_depth"] == 9


@pytest.mark.ros
def test_section_resolution_is_rclpys(tmp_path):
    """read_params_file against rclpy's own resolution of the same file (file order, later
    sections win; '/**', '/*', '/**/name', the root-level name) for four nodes."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    doc = {
        "/**": {"ros__parameters": {"min_samples": 11, "seed": 1}},
        "axbycz_calibration": {"ros__parameters": {"qos_depth": 2, "seed": 2}},
        "/**/axbycz_calibration": {"ros__parameters": {"settle_time": 3.0}},
        "/cell1/*": {"ros__parameters": {"max_samples": 44}},
        "/*/axbycz_calibration": {"ros__parameters": {"sync_tolerance": 0.5}},
        "/cell1/axbycz_calibration": {"ros__parameters": {"velocity_window": 0.5, "seed": 3}},
        "/cell1/**": {"ros__parameters": {"min_rotation_deg": 7.0}},
        "/a/**": {"ros__parameters": {"seed": 4}},
    }
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(doc, sort_keys=False))
    ctx = Context()
    rclpy.init(args=["x", "--ros-args", "--params-file", str(f)], context=ctx)
    try:
        for ns in ("", "/cell1", "/cell2", "/a/b"):
            node = Node(params.NODE_NAME, namespace=ns, context=ctx,
                    automatically_declare_parameters_from_overrides=True)
            theirs = {k: v.value for k, v in node.get_parameters_by_prefix("").items() if k in params.PARAMS_BY_NAME}
            mine, _, applies = params.read_params_file(f, node.get_fully_qualified_name())
            node.destroy_node()
            assert applies and mine == theirs, (ns, mine, theirs)
    finally:
        rclpy.shutdown(context=ctx)


# --- output frames in tf mode, data folder -------------------------------------------------

def test_tf_mode_output_frames_default_to_the_chain_ends():
    s = params.Settings.from_params({
        "sensor_robot_source": "tf", "sensor_robot_tf_parent": "ur_base", "sensor_robot_tf_child": "ur_tool0",
        "marker_robot_source": "tf", "marker_robot_tf_parent": "panda_link0", "marker_robot_tf_child": "panda_hand",
        "tracker_source": "tf", "tracker_tf_parent": "camera", "tracker_tf_child": "tag_7"})
    assert s.output_edges == [("ur_base", "panda_link0"), ("ur_tool0", "camera"), ("panda_hand", "marker")]
    # topic mode: the names as given
    assert params.Settings.from_params({}).output_edges[0] == ("sensor_base", "marker_base")
    # a frame set to the chain end is fine; another name is refused naming both parameters
    params.Settings.from_params({"tracker_source": "tf", "eye_frame": "cam", "tracker_tf_parent": "cam"})
    with pytest.raises(params.ParamsError) as ei:
        params.Settings.from_params({"sensor_robot_source": "tf", "sensor_robot_tf_parent": "ur_base",
                                "sensor_base_frame": "robot_base"}, source="cell.yaml")
    assert str(ei.value) == ("cell.yaml: sensor_base_frame 'robot_base' contradicts sensor_robot_tf_parent "
                             "'ur_base' (sensor_robot_source is tf): leave sensor_base_frame unset or make them equal")


def test_samples_and_result_default_under_ros_home(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_HOME", str(tmp_path / "rh"))
    s = params.Settings.from_params({})
    assert s.samples_file == str(tmp_path / "rh" / "axbycz_calib" / "axbycz_calibration" / "axbycz_samples.jsonl")
    assert s.output_file == str(tmp_path / "rh" / "axbycz_calib" / "axbycz_calibration" / "axbycz_result.yaml")
    s = params.Settings.from_params({"calibration_name": "cell_3", "output_file": "r.yaml"}, node_name="calib_b")
    assert s.output_file == str(tmp_path / "rh" / "axbycz_calib" / "cell_3" / "r.yaml")
    assert params.Settings.from_params({}, node_name="calib_b").samples_file.startswith(
        str(tmp_path / "rh" / "axbycz_calib" / "calib_b" / ""))
    absolute = str(tmp_path / "s.jsonl")
    assert params.Settings.from_params({"samples_file": absolute, "output_file": ""}).samples_file == absolute
    assert params.Settings.from_params({"output_file": ""}).output_file == ""  # '' = not written
    assert s.replace(min_samples=20).output_file == s.output_file  # resolved once


# --- the launch file's params file ---------------------------------------------------------

def test_launch_params_file_copy_names_the_users_file(tmp_path):
    f = _write(tmp_path, "axbycz_calibration:\n  ros__parameters:\n    qos_depth: 7\n", "cell.yaml")
    assert params.launch_params_file(str(f))[0] == str(f)  # root namespace: the file itself
    copy, s = params.launch_params_file(str(f), "cell1", {"calibration_name": "c1"})
    assert (s.qos_depth, s.calibration_name) == (7, "c1")
    assert copy != str(f) and params.user_path(copy) == str(f)
    assert params.load_params_file(copy, "/cell1/axbycz_calibration") == {"qos_depth": 7}
    bad = _write(tmp_path, "axbycz_calibration:\n  ros__parameters:\n    qos_depht: 7\n", "bad.yaml")
    for ns in ("", "cell1"):
        with pytest.raises(params.ParamsError) as ei:
            params.launch_params_file(str(bad), ns)
        assert str(ei.value).startswith(f"{bad}: section '") and "(did you mean 'qos_depth'?)" in str(ei.value)
    with pytest.raises(params.ParamsError) as ei:
        params.launch_params_file(str(tmp_path / "nope.yaml"), "cell1")
    assert str(ei.value) == f"{tmp_path / 'nope.yaml'}: cannot read params file: No such file or directory"


def test_params_and_store_errors_have_their_own_class(tmp_path):
    from axbycz_calib.data.store import read_samples_file

    with pytest.raises(params.ParamsError):
        params.load_params_file(_write(tmp_path, "- 1\n"))
    bad = tmp_path / "s.jsonl"
    bad.write_text("not json\n")
    with pytest.raises(CalibrationError) as ei:
        read_samples_file(bad)
    assert type(ei.value).__name__ == "StoreError" and not isinstance(ei.value, params.ParamsError)


def test_offline_namespace_picks_the_section(tmp_path):
    """axbycz_offline --namespace: the section rcl would give /cell2/axbycz_calibration."""
    import subprocess
    import sys

    f = _write(tmp_path, BRINGUP.replace("qos_depth: 9", "qos_depth: 9\n    capture_mode: manual"))
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.offline", "x.mcap", "--params", str(f),
                        "--namespace", "cell2"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().endswith(
        "capture_mode 'manual' needs the node's ~/capture service; use auto or continuous offline"), r.stderr
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.offline", "x.mcap", "--params", str(f)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "say which one with --namespace" in r.stderr, r.stderr
