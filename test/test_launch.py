"""calibrate.launch.py and the node's params files through the real ``ros2 launch`` and
``ros2 run`` of a colcon install: a missing params file refused in one line (with and without
a namespace), errors naming the user's file (not launch's copy), the frames / sources /
calibration_name arguments reaching the node, the rviz config following the namespace and
fixed frame, a shared bringup file, and the warning for a file with no section for the node.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import deploy_helpers

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    base = dict(os.environ, PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    tmp = tmp_path_factory.mktemp("launch_env")
    out = deploy_helpers.with_install(deploy_helpers.ros2_env(base, tmp), deploy_helpers.colcon_build(tmp_path_factory))
    out["ROS_HOME"] = str(tmp / "home")
    return out


def _refused(cmd: list[str], env: dict[str, str], cwd: Path) -> tuple[int, str]:
    """Run a start that must be refused: (exit code, its output); the node never got ready."""
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd, timeout=deploy_helpers.PROCESS_TIMEOUT_S)
    out = r.stdout + r.stderr
    assert "ready:" not in out and "Traceback" not in out, out
    return r.returncode, out


def _launch(args: list[str], env: dict[str, str], tmp_path: Path, until: str) -> tuple[subprocess.Popen, Path]:
    log = tmp_path / "launch.log"
    with open(log, "wb") as out:
        p = subprocess.Popen([deploy_helpers.ros2(env), "launch", "axbycz_calib", "calibrate.launch.py", *args],
                stdout=out,
                             stderr=subprocess.STDOUT, env=env, cwd=tmp_path, start_new_session=True)
    end = time.monotonic() + 90
    while until not in log.read_text(errors="replace"):
        assert p.poll() is None and time.monotonic() < end, log.read_text()[-3000:]
        time.sleep(0.1)
    return p, log


def _stop(p: subprocess.Popen) -> int:
    deploy_helpers.burst(p.pid, [2], gap=0.0, group=True)  # Ctrl-C
    try:
        return p.wait(30)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, 9)
            p.wait(10)


@pytest.mark.parametrize("namespace", ["", "cell1"])
def test_missing_params_file_is_refused_in_one_line(env, tmp_path, namespace):
    missing = tmp_path / "nonexistent.yaml"
    rc, out = _refused([deploy_helpers.ros2(env), "launch", "axbycz_calib", "calibrate.launch.py",
            f"params_file:={missing}",
                        *([f"namespace:={namespace}"] if namespace else [])], env, tmp_path)
    errors = [ln for ln in out.splitlines() if "[ERROR]" in ln]
    assert rc != 0 and len(errors) == 1, out
    assert errors[0].endswith(f"{missing}: cannot read params file: No such file or directory"), out


@pytest.mark.parametrize("namespace", ["", "cell1"])
@pytest.mark.parametrize("line, needle", [
    ("qos_depht: 7", "section '{section}': unknown parameter 'qos_depht' (did you mean 'qos_depth'?)"),  # launch
    ("settle_time: 10", "parameter 'settle_time' must be a double (write 10.0, not 10)"),  # the node (rcl)
])
def test_params_file_errors_name_the_users_file(env, tmp_path, namespace, line, needle):
    """Refused by the launch file or by the node: the one error line names the user's file,
    never launch's copies of it (axbycz_params_*, launch_params_*)."""
    f = tmp_path / "cell.yaml"
    f.write_text(f"axbycz_calibration:\n  ros__parameters:\n    capture_mode: continuous\n    {line}\n")
    rc, out = _refused([deploy_helpers.ros2(env), "launch", "axbycz_calib", "calibrate.launch.py", f"params_file:={f}",
                        *([f"namespace:={namespace}"] if namespace else [])], env, tmp_path)
    needle = needle.format(section="axbycz_calibration")  # as the user wrote it
    errors = [ln for ln in out.splitlines() if needle in ln]
    assert len(errors) == 1 and f"{f}: {needle}" in errors[0], out
    assert "launch_params_" not in errors[0] and "axbycz_params_" not in errors[0], out
    if "unknown" in needle:  # refused by the launch file itself: nothing started, launch fails
        assert rc != 0 and "process started" not in out, out


def test_arguments_reach_the_node(env, tmp_path):
    """calibration_name, a source and its frames as launch arguments override the file; the
    output frames follow the tf chain ends."""
    ros2 = deploy_helpers.ros2(env)
    f = tmp_path / "cell.yaml"
    f.write_text(f"axbycz_calibration:\n  ros__parameters:\n    calibration_name: from_file\n"
                 f"    samples_file: {tmp_path / 's.jsonl'}\n")
    p, log = _launch([f"params_file:={f}", "namespace:=la", "calibration_name:=from_arg", "tracker_source:=tf",
                      "tracker_tf_parent:=cam_optical", "tracker_tf_child:=tag_3"], env, tmp_path, "ready:")
    try:
        assert "B <- tf 'cam_optical' -> 'tag_3'" in log.read_text(), log.read_text()[-3000:]

        def get(name: str) -> str:
            r = subprocess.run([ros2, "param", "get", "--no-daemon", "--timeout", "5", "/la/axbycz_calibration", name],
                               capture_output=True, text=True, env=env, timeout=60)
            return r.stdout.strip()

        assert get("calibration_name") == "String value is: from_arg"
        assert get("tracker_tf_child") == "String value is: tag_3"
    finally:
        rc = _stop(p)
    assert rc == 0, log.read_text()[-3000:]


def test_rviz_config_follows_namespace_and_fixed_frame(env, tmp_path):
    share = Path(env["AMENT_PREFIX_PATH"].split(os.pathsep)[0]) / "share" / "axbycz_calib"
    spec = importlib.util.spec_from_file_location("calibrate_launch", share / "launch" / "calibrate.launch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = Path(mod.rviz_config(str(share / "rviz" / "calibration.rviz"), "/cell1/axbycz_calibration",
                                "ur_base")).read_text()
    topics = [ln.split("Value: ")[1] for ln in text.splitlines() if "Value: /" in ln]
    assert topics == ["/cell1/axbycz_calibration/samples_markers", "/cell1/axbycz_calibration/robot_robot",
                      "/cell1/axbycz_calibration/hand_eye", "/cell1/axbycz_calibration/tool_flange"]
    assert "    Fixed Frame: ur_base\n" in text
    r = subprocess.run([deploy_helpers.ros2(env), "launch", "--show-args", "axbycz_calib", "calibrate.launch.py"],
                       capture_output=True, text=True, env=env, timeout=60)
    for arg in ("'rviz':", "'calibration_name':", "'tracker_source':", "'sensor_robot_tf_parent':"):
        assert arg in r.stdout, r.stdout


BRINGUP = """
/**:
  ros__parameters:
    use_sim_time: false
    robot_description: "<robot name='cell'/>"
/**/axbycz_calibration:
  ros__parameters:
    capture_mode: continuous
robot_state_publisher:
  ros__parameters:
    publish_frequency: 50.0
"""


def test_ros2_run_with_a_shared_bringup_file(env, tmp_path):
    """A '/**' section with another node's key and another node's section: the node starts
    (the key ignored); a typo in its own section is refused with the closest name."""
    ros2 = deploy_helpers.ros2(env)
    f = tmp_path / "bringup.yaml"
    f.write_text(BRINGUP.replace("continuous", f"continuous\n    samples_file: {tmp_path / 's.jsonl'}"))
    log = tmp_path / "run.log"
    with open(log, "wb") as out:
        p = subprocess.Popen([ros2, "run", "axbycz_calib", "calibration_node", "--ros-args", "-r", "__ns:=/cellb",
                              "--params-file", str(f)], stdout=out, stderr=subprocess.STDOUT, env=env, cwd=tmp_path,
                             start_new_session=True)
    end = time.monotonic() + 60
    while "ready:" not in log.read_text(errors="replace"):
        assert p.poll() is None and time.monotonic() < end, log.read_text()[-3000:]
        time.sleep(0.1)
    assert "capture_mode continuous" in log.read_text()
    assert _stop(p) == 0
    f.write_text(BRINGUP.replace("capture_mode: continuous", "capture_mod: continuous"))
    rc, out = _refused([ros2, "run", "axbycz_calib", "calibration_node", "--ros-args", "-r", "__ns:=/cellb",
                        "--params-file", str(f)], env, tmp_path)
    assert rc == 2 and (f"calibration_node: error: {f}: section '/**/axbycz_calibration': unknown parameter "
                        "'capture_mod' (did you mean 'capture_mode'?)") in out.splitlines(), out


def test_ros2_run_warns_of_a_file_with_no_section_for_the_node(env, tmp_path):
    """A root-level section and a namespace: rcl applies none of the file; the node says so."""
    f = tmp_path / "root.yaml"
    f.write_text(f"axbycz_calibration:\n  ros__parameters:\n    samples_file: {tmp_path / 's.jsonl'}\n")
    log = tmp_path / "run.log"
    with open(log, "wb") as out:
        p = subprocess.Popen([deploy_helpers.ros2(env), "run", "axbycz_calib", "calibration_node", "--ros-args",
                              "-r", "__ns:=/cellw", "--params-file", str(f)], stdout=out, stderr=subprocess.STDOUT,
                             env=env, cwd=tmp_path, start_new_session=True)
    end = time.monotonic() + 60
    while "ready:" not in log.read_text(errors="replace"):
        assert p.poll() is None and time.monotonic() < end, log.read_text()[-3000:]
        time.sleep(0.1)
    assert _stop(p) == 0
    # the file's samples_file did not apply: the default, under $ROS_HOME, not the current folder
    default = Path(env["ROS_HOME"]) / "axbycz_calib" / "axbycz_calibration" / "axbycz_samples.jsonl"
    assert f"samples file {default} (0 samples)" in log.read_text() and default.is_file()
    assert not (tmp_path / "axbycz_samples.jsonl").exists()
    assert (f"{f}: no section applies to node /cellw/axbycz_calibration (sections: 'axbycz_calibration'): none of "
            "its parameters are used; name the node '/cellw/axbycz_calibration:' or '/**/axbycz_calibration:'"
            in log.read_text()), log.read_text()[-3000:]


def test_ros2_run_refuses_an_output_frame_contradicting_its_tf_chain(env, tmp_path):
    rc, out = _refused([deploy_helpers.ros2(env), "run", "axbycz_calib", "calibration_node", "--ros-args",
                        "-p", "sensor_robot_source:=tf", "-p", "sensor_robot_tf_parent:=ur_base",
                        "-p", "sensor_base_frame:=robot_base"], env, tmp_path)
    assert rc == 2 and ("calibration_node: error: parameters: sensor_base_frame 'robot_base' contradicts "
                        "sensor_robot_tf_parent 'ur_base' (sensor_robot_source is tf): leave sensor_base_frame "
                        "unset or make them equal") in out.splitlines(), out
