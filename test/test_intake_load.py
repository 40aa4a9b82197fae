"""The node under the intake load of a cell left running (two 6-joint trees at 500 Hz and a
tag at 100 Hz on /tf; or the three pose topics at 500/500/100 Hz) for 60 s over real DDS:
not one message lost, and the samples it stores are the offline replay's of the recording
of what was published, bit for bit.

Load-sensitive by nature (2 cores shared with other sessions): the counts are compared
exactly; the node keeps up because its intake costs 8-13 % of a core (EventsExecutor,
tools/bench_node.py), not because the test waits longer. Nothing here sleeps: it waits for
the simulator to exit and for the node's counters to stop moving.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.data.store import read_samples_file

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_helpers

pytestmark = pytest.mark.ros

TF_SOURCES = {"sensor_robot_source": "tf", "marker_robot_source": "tf", "tracker_source": "tf"}


@pytest.fixture(scope="module")
def client():
    with ros_helpers.RosClient() as c:
        yield c


@pytest.mark.parametrize("mode", ["tf", "topic"])
def test_60_s_at_the_cells_rates_loses_nothing_and_equals_the_replay(tmp_path, client, ros_env, mode):
    tf = mode == "tf"
    ns = f"t_load_{mode}"
    params = {"samples_file": str(tmp_path / "live.jsonl"), "output_file": "", "qos_depth": 1000,
              **(TF_SOURCES if tf else {})}
    node = ros_helpers.start_node(tmp_path, params, ros_env, namespace=ns)
    try:
        client.wait_for_service(f"/{ns}/axbycz_calibration/reset", timeout=120, proc=node)
        sim = ros_helpers.Proc(
            [sys.executable, "-m", "axbycz_calib.apps.simulate", "--live", "--rate", "1", "--robot-rate", "500",
             "--tracker-rate", "100", "--configurations", "13", "--noise", "medium", "--move-time", "2.0",
             "--settle-time", "0.5", "--dwell-time", "2.0", "--seed", "3", "--wait-subscribers", "1", "--quiet",
             "--qos-depth", "1000", "--record", str(tmp_path / "live.mcap"), *(["--tf"] if tf else [])],
            tmp_path / "sim.log", ros_env, cwd=tmp_path, name="simulator")
        assert sim.wait(300) == 0, sim.log()
        published = int(re.search(r"published (\d+) messages", sim.log())[1])
        key = ("tf.messages",) if tf else ("messages.A", "messages.B", "messages.C")

        def received() -> int:
            d: dict[str, str] = {}
            while not d and time.monotonic() < end:  # the next /diagnostics (1 s period)
                d = client.diagnostics(1.5)
            return sum(int(d.get(k, 0)) for k in key) - (1 if tf else 0)  # tf: the /tf_static message

        end = time.monotonic() + 60
        got = received()
        while got < published and time.monotonic() < end:  # until the node's counters stop short or catch up
            now = received()
            if now == got:
                break
            got = now
    finally:
        rc = node.stop()
    assert rc == 0, node.tail()
    assert got == published, f"{published - got} of {published} messages lost"
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.offline", str(tmp_path / "live.mcap"), "--quiet",
                        "--params", str(tmp_path / "node_params.yaml"), "--namespace", ns,
                        "--samples", str(tmp_path / "offline.jsonl"), "--set", "min_samples=3"],
                       capture_output=True, text=True, env=dict(ros_env), timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    live, off = read_samples_file(tmp_path / "live.jsonl"), read_samples_file(tmp_path / "offline.jsonl")
    assert len(live) == len(off) >= 10
    for name in ("A", "B", "C", "stamps"):
        np.testing.assert_array_equal(getattr(live, name), getattr(off, name))
    assert os.path.getsize(tmp_path / "live.mcap") > 0
