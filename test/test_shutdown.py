"""A clean stop of the calibration node however many SIGINT/SIGTERM arrive and whenever: idle,
capturing from a live stream, and with a solve running. Sent directly (six signals 2 ms
apart), and through the real ``ros2 launch`` of the installed calibrate.launch.py with
Ctrl-C as a terminal sends it (SIGINT to the whole process group, launch then signals the
node again). Every run must exit 0 without a traceback, with the samples file complete
(every line parses, as many samples as the node reported captured).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.data.params import write_params_file
from axbycz_calib.data.store import Samples, read_samples_file, write_samples_file
from axbycz_calib.sim.paper import paper_samples

sys.path.insert(0, str(Path(__file__).resolve().parent))
import deploy_helpers
import ros_helpers

pytestmark = pytest.mark.ros

STATES = ("idle", "capturing", "solving")
# Enough samples that a RANSAC solve takes most of a second here: the signals, sent as soon
# as the node says it is solving, land inside it.
SOLVE_SAMPLES = 6000


@pytest.fixture(scope="module")
def client():
    with ros_helpers.RosClient("axbycz_shutdown_client") as c:
        yield c


def _params(tmp: Path, state: str) -> dict:
    params = dict(ros_helpers.FAST_CAPTURE, samples_file=str(tmp / "s.jsonl"), output_file=str(tmp / "r.yaml"),
                  min_samples=5)
    if state == "solving":
        d = paper_samples(np.random.default_rng(3), SOLVE_SAMPLES, "medium")
        write_samples_file(tmp / "s.jsonl", Samples(d.A, d.B, d.C, np.arange(SOLVE_SAMPLES, dtype=float)))
        params.update(resume=True, robust="ransac", max_samples=10000)
    return params


def _plan() -> ros_helpers.Plan:
    d = paper_samples(np.random.default_rng(5), 40, "medium")
    return ros_helpers.dwell_plan(d.A, d.B, d.C, dwell=0.5, robot_rate=50, tracker_rate=20, speedup=2.0)


def _reach(state: str, log, client: ros_helpers.RosClient, calibrate: str, tmp: Path, env: dict) -> list:
    """Bring the node to `state`; the processes to stop afterwards."""
    others = []
    if state == "capturing":
        others.append(ros_helpers.start_publisher(tmp, _plan(), env, name="pub"))
        end = time.monotonic() + 60
        while log().count("captured at t") < 3 and time.monotonic() < end:
            client.spin(0.1)
        assert log().count("captured at t") >= 3, log()[-2000:]
    elif state == "solving":
        client.call_async(calibrate)
        end = time.monotonic() + 30
        while "~/calibrate: solving" not in log() and time.monotonic() < end:
            client.spin(0.01)
        assert "~/calibrate: solving" in log(), log()[-2000:]
    return others


def _check_stopped(tmp: Path, state: str, log: str, caplog: pytest.LogCaptureFixture) -> None:
    assert "Traceback" not in log and "KeyboardInterrupt" not in log, log[-3000:]
    assert "stopped:" in log, log[-2000:]
    caplog.clear()
    samples = read_samples_file(tmp / "s.jsonl")
    assert caplog.records == []  # no torn line
    expected = SOLVE_SAMPLES if state == "solving" else log.count("captured at t")
    assert len(samples) == expected
    assert f"stopped: {expected} samples kept in" in log
    if state == "solving":  # stopped inside the solve: no answer, nothing published after
        assert "~/calibrate: solving" in log and "~/calibrate: calibrated" not in log, log[-2000:]
        assert "result written" not in log and "published on /tf_static" not in log
    if state == "capturing":
        assert expected >= 3


@pytest.mark.parametrize("state", STATES)
def test_rapid_repeated_signals_stop_the_node_cleanly(tmp_path, client, ros_env, state, caplog):
    ns = f"t_sig_{state}"
    node = ros_helpers.start_node(tmp_path, _params(tmp_path, state), ros_env, namespace=ns)
    others = []
    try:
        # Up: the service is seen while the node is still being built; "ready:" ends that.
        node.wait_for_line("ready:")
        client.wait_for_service(f"/{ns}/axbycz_calibration/calibrate", proc=node)
        others = _reach(state, node.log, client, f"/{ns}/axbycz_calibration/calibrate", tmp_path, ros_env)
        sent = deploy_helpers.burst(node.pid)
        rc = node.wait(20)
    finally:
        node.stop()
        for p in others:
            p.stop()
    print(f"direct {state}: {sent} signals, exit {rc}")
    assert sent >= 2
    assert rc == 0, node.tail(30)
    _check_stopped(tmp_path, state, node.log(), caplog)


# Ctrl-C pressed again and again during a solve, to the node's process group as a terminal
# sends it: the first 0.3 s after the solve started (the old node segfaulted in destroy_node
# there now and then: 3 of 66 runs, the solve thread still in numpy).
GROUP_RUNS = int(os.environ.get("AXBYCZ_GROUP_RUNS", "6"))
GROUP_SIGNALS = (2, 2, 15, 2, 2)  # SIGINT, SIGINT, SIGTERM, SIGINT, SIGINT
GROUP_SAMPLES = 20000


def test_repeated_ctrl_c_to_the_group_during_a_solve_joins_it_first(tmp_path, client, ros_env):
    d = paper_samples(np.random.default_rng(3), GROUP_SAMPLES, "medium")
    codes, logs = [], []
    for run in range(GROUP_RUNS):
        tmp = tmp_path / f"run{run}"
        tmp.mkdir()
        write_samples_file(tmp / "s.jsonl", Samples(d.A, d.B, d.C, np.arange(GROUP_SAMPLES, dtype=float)))
        params = {"samples_file": str(tmp / "s.jsonl"), "output_file": str(tmp / "r.yaml"), "resume": True,
                  "robust": "ransac", "max_samples": 50000, "capture_mode": "manual"}
        ns = f"t_group_{run}"
        pfile = write_params_file(tmp / "params.yaml", params, node="/**/axbycz_calibration")
        with deploy_helpers.Group([sys.executable, "-m", "axbycz_calib.ros", "--ros-args", "-r", f"__ns:=/{ns}",
                      "--params-file", str(pfile)], tmp / "node.log", ros_env, tmp) as node:
            client.wait_for_service(f"/{ns}/axbycz_calibration/calibrate", timeout=120)
            client.call_async(f"/{ns}/axbycz_calibration/calibrate")
            node.wait_for("~/calibrate: solving")
            node.ctrl_c(signals=GROUP_SIGNALS, gap=0.3)
            codes.append(node.wait(60))
        logs.append(node.log())
    print(f"{GROUP_RUNS} runs of {GROUP_SAMPLES} samples: exit codes {codes}")
    assert codes == [0] * GROUP_RUNS, [lg[-1500:] for lg, c in zip(logs, codes) if c != 0][0]
    for text in logs:
        assert "Traceback" not in text and "Segmentation" not in text, text[-2000:]
        # the solve ended before the node's entities were destroyed, and published nothing
        waiting, ended, stopped = (text.find(s) for s in (
            "stopping: waiting for the calibration", "stopping: the calibration ended", "stopped:"))
        assert -1 < waiting < ended < stopped, text[-2000:]
        assert "~/calibrate: calibrated" not in text and "result written" not in text


EXECUTOR_AFTER_SHUTDOWN = r"""
import gc, rclpy
from axbycz_calib.ros import run
rclpy.init()
rclpy.shutdown()  # what a signal does while the executor is being built
for make in (lambda: run._Single(), lambda: run._Multi(num_threads=2)):
    try:
        make()
    except Exception as exc:
        print("refused:", type(exc).__name__)
    gc.collect()
"""


def test_an_executor_built_after_a_signal_leaves_no_traceback(ros_env):
    # rclpy's Executor.__del__ reads an attribute its stopped constructor never set: in CI an
    # "Exception ignored ... AttributeError" traceback followed a clean stop of the node.
    r = subprocess.run([sys.executable, "-c", EXECUTOR_AFTER_SHUTDOWN], env=ros_env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.count("refused:") == 2, r.stdout  # both constructors still fail: the case is real
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr, r.stderr[-2000:]


# --------------------------------------------------------------------------- through ros2 launch

@pytest.fixture(scope="module")
def launch_env(tmp_path_factory, ros_env_module):
    tmp = tmp_path_factory.mktemp("launch_env")
    env = deploy_helpers.ros2_env(ros_env_module, tmp)
    return deploy_helpers.with_install(env, deploy_helpers.colcon_build(tmp_path_factory))


@pytest.fixture(scope="module")
def ros_env_module():
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


# Per run: the state, and how many Ctrl-C the user presses (each reaches launch and the node).
LAUNCH_RUNS = [("idle", 1), ("idle", 3), ("capturing", 1), ("capturing", 2), ("solving", 1), ("solving", 2)]


@pytest.mark.parametrize("state, presses", LAUNCH_RUNS)
def test_ctrl_c_on_ros2_launch_stops_the_node_cleanly(tmp_path, client, launch_env, state, presses, caplog):
    ns = f"t_launch_{state}_{presses}"
    pfile = write_params_file(tmp_path / "params.yaml", _params(tmp_path, state))
    with deploy_helpers.Group([deploy_helpers.ros2(launch_env), "launch", "axbycz_calib", "calibrate.launch.py",
            f"params_file:={pfile}",
                  f"namespace:={ns}"], tmp_path / "launch.log", launch_env, tmp_path) as launch:
        others = []
        try:
            launch.wait_for("ready:")
            client.wait_for_service(f"/{ns}/axbycz_calibration/calibrate")
            others = _reach(state, launch.log, client, f"/{ns}/axbycz_calibration/calibrate", tmp_path, launch_env)
            launch.ctrl_c(presses)
            rc = launch.wait(30)
        finally:
            for p in others:
                p.stop()
    text = launch.log()
    print(f"ros2 launch {state}: {presses} Ctrl-C, exit {rc}")
    assert rc == 0, text[-3000:]
    assert "process has finished cleanly" in text, text[-3000:]
    assert "process has died" not in text, text[-3000:]
    _check_stopped(tmp_path, state, text, caplog)
