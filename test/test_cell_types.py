"""A cell's extra marker robots take the pose types robot 0 takes (PoseStamped,
TransformStamped, PoseWithCovarianceStamped), offline and live through the same code; a
topic of another type is one line naming the topic, its type and the robot."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from axbycz_calib.data.cell_store import read_cell_samples
from axbycz_calib.io.bag_writer import BagWriter
from axbycz_calib.io.cdr import POINT_STAMPED, POSE_WITH_COVARIANCE_STAMPED, TRANSFORM_STAMPED, typestore

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_offline import error_line, run_cli  # the CLI as a user runs it, one copy

EXTRA = "marker_robot_1"
#: the extra robot's topics and the type each is rewritten as
RETYPE = {f"/{EXTRA}/flange_pose": TRANSFORM_STAMPED, f"/tracker/{EXTRA}/marker_pose": POSE_WITH_COVARIANCE_STAMPED}
_SIM = ["--marker-robots", "2", "--configurations", "14", "--seed", "5", "--noise", "medium", "--dwell-time", "1.5",
        "--move-time", "1.5", "--out-of-view", "0.2", "--quiet"]


def _retyped(src: Path, dst: Path, retype: dict[str, str]) -> None:
    """``src`` with each topic of ``retype`` rewritten as that type (same stamps, frames, poses)."""
    store = typestore()
    T = store.types
    with AnyReader([src]) as reader, BagWriter(dst, "mcap") as w:
        for conn in reader.connections:
            w.connection(conn.topic, retype.get(conn.topic, conn.msgtype))
        for conn, t, raw in reader.messages():
            kind = retype.get(conn.topic)
            if kind is None:
                w.add_raw(conn.topic, conn.msgtype, t, raw)
                continue
            m = reader.deserialize(raw, conn.msgtype)
            p, q = m.pose.position, m.pose.orientation
            if kind == TRANSFORM_STAMPED:
                msg = T[kind](header=m.header, child_frame_id="flange", transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](x=p.x, y=p.y, z=p.z), rotation=q))
            elif kind == POSE_WITH_COVARIANCE_STAMPED:
                msg = T[kind](header=m.header, pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=m.pose, covariance=np.eye(6).ravel() * 1e-6))
            else:
                msg = T[kind](header=m.header, point=p)
            w.add_message(conn.topic, kind, t, msg)


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("cell_types")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--out", str(d / "poses.mcap"), *_SIM],
                       capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    _retyped(d / "poses.mcap", d / "types.mcap", RETYPE)
    _retyped(d / "poses.mcap", d / "wrong.mcap", {f"/tracker/{EXTRA}/marker_pose": POINT_STAMPED})
    return d


def _replay(bags, name):
    smp = bags / f"{name}_cell.jsonl"
    code, _, stderr = run_cli(bags / name, "--marker-robots", EXTRA, "--samples", smp, "-q")
    assert code == 0, stderr
    return read_cell_samples(smp)


def test_offline_an_extra_robots_other_pose_types_give_the_same_cell_samples(bags):
    ref, got = _replay(bags, "poses.mcap"), _replay(bags, "types.mcap")
    assert ref.names == got.names == ["marker_robot", EXTRA] and ref.A.shape[0] >= 10
    assert ref.observed[1].sum() >= 8 and np.array_equal(ref.observed, got.observed)
    np.testing.assert_array_equal(ref.stamps, got.stamps)
    seen = ref.observed
    for key in "BC":
        a, b = getattr(ref, key)[seen], getattr(got, key)[seen]
        assert np.abs(a - b).max() < 1e-12, key


def test_offline_an_extra_robots_topic_of_another_type_is_one_line_naming_the_robot(bags):
    code, _, stderr = run_cli(bags / "wrong.mcap", "--marker-robots", EXTRA)
    assert code == 2
    line = error_line(stderr)
    assert (f"topic /tracker/{EXTRA}/marker_pose (tracker_pose_topic of marker robot {EXTRA}) has type "
            f"{POINT_STAMPED}, expected geometry_msgs/msg/PoseStamped or ") in line, line
