"""``axbycz_publish`` of a cell result over real DDS: X once and every marker robot's Y and Z
latched on /tf_static (for a late joiner) and on the per-robot result topics; the
second-parent check covers every robot's frames."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib import calibrate_cell
from axbycz_calib.io.cell_result import cell_record, read_cell_result, write_cell_result
from axbycz_calib.sim.cell import cell_samples
from axbycz_calib.sim.paper import noise_model

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_helpers
from test_publish import _latched_tf, _run_publish

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def client():
    with ros_helpers.RosClient("axbycz_publish_cell_client") as c:
        yield c


@pytest.fixture(scope="module")
def cell_file(tmp_path_factory):
    d = cell_samples(np.random.default_rng(31), 60, 2, "medium", gaussian=True)
    res = calibrate_cell(d.A, d.B, d.C, noise=noise_model("medium"), names=["pc_left", "pc_right"])
    path = tmp_path_factory.mktemp("cellpub") / "cell.yaml"
    write_cell_result(path, cell_record(res))
    return path


def test_cell_result_latched_on_tf_static_and_topics(tmp_path, client, ros_env, cell_file):
    from geometry_msgs.msg import PoseWithCovarianceStamped

    rec = read_cell_result(cell_file)
    node = ros_helpers.Proc([sys.executable, "-m", "axbycz_calib.ros.publish", "--ros-args", "-r", "__ns:=/pc",
                             "-p", f"result:={cell_file}", "-p", "tf_check_time:=1.0"],
                            tmp_path / "publish.log", ros_env)
    try:
        node.wait_for_line("published on /tf_static", 60)
        want = {"tracker": rec.robots["pc_left"].transforms["X"]}
        for name in ("pc_left", "pc_right"):
            want[f"{name}_base"] = rec.robots[name].transforms["Y"]
            want[f"{name}_marker"] = rec.robots[name].transforms["Z"]
        got = _latched_tf(client, set(want))
        assert set(want) <= set(got), sorted(got)
        for child, tr in want.items():
            t = got[child]
            assert t.header.frame_id == tr.parent
            np.testing.assert_allclose(ros_helpers.matrix_of(t.transform.translation, t.transform.rotation),
                                       tr.matrix, atol=1e-12)
        pose = client.latched(PoseWithCovarianceStamped, "/pc/axbycz_publish/pc_right/robot_robot", 10)[0]
        assert pose.header.frame_id == "sensor_base"
        p = pose.pose.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], want["pc_right_base"].matrix[:3, 3], atol=1e-12)
    finally:
        assert node.stop() == 0


def test_cell_marker_frame_rename_refused_in_one_line(cell_file, ros_env):
    r = _run_publish(["-p", f"result:={cell_file}", "-p", "tool_frame:=other"], ros_env)
    err = r.stderr.strip()
    assert r.returncode == 2 and len(err.splitlines()) == 1
    assert "parameter 'tool_frame': a cell result names each marker robot's frames itself" in err
