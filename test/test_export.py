"""A result into the cell's description, and named calibrations -- without ROS.

Covered: T_yparent_markerbase = T_yparent_sensorbase * Y against the simulator's ground
truth (after a real solve), carried through the result YAML; the xacro properties file and
the URDF origins parsed back with Python's xml parser equal the result; tf lookups composed
along the tree heard; the named-calibration store (atomic, .prev.yaml kept, names resolved
under $ROS_HOME); the ``publish`` parameter's values; the offline replay's
y_parent_transform.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from axbycz_calib.core.lie import exp_so3, make_pose, pose_error
from axbycz_calib.core.solver import calibrate
from axbycz_calib.data.heard_tree import HeardTree
from axbycz_calib.data.params import Settings
from axbycz_calib.io import named, urdf
from axbycz_calib.io import result as result_io
from axbycz_calib.sim.paper import paper_samples

XACRO = "{" + urdf.XACRO_NS + "}property"


def _world_T_sensorbase() -> np.ndarray:
    return make_pose(exp_so3(np.array([0.1, -0.2, 1.3])), np.array([1.25, -0.4, 0.82]))


@pytest.fixture(scope="module")
def solved():
    """A real solve of simulated samples, its record with Y_parent, and the truth."""
    d = paper_samples(np.random.default_rng(21), 30, "low")
    res = calibrate(d.A, d.B, d.C)
    record = result_io.from_calibration(res, Settings.from_params({}))
    urdf.with_y_parent(record, "world", _world_T_sensorbase(), "test")
    return record, d


def test_y_parent_composition_matches_the_ground_truth(solved):
    record, d = solved
    truth = _world_T_sensorbase() @ d.Y
    yp = record.transforms[result_io.Y_PARENT]
    assert (yp.parent, yp.child) == ("world", "marker_base")
    rot, trans = pose_error(yp.matrix, truth)
    assert float(rot) < math.radians(0.05) and float(trans) < 1e-3  # within the solve's accuracy
    # Exactly the composition of the solved Y.
    np.testing.assert_allclose(yp.matrix, _world_T_sensorbase() @ record.transforms["Y"].matrix, atol=1e-15)


def test_y_parent_survives_the_result_file(tmp_path, solved):
    record, _ = solved
    back = result_io.read_result(urdf.write_result_files(tmp_path / "r.yaml", record)[0])
    np.testing.assert_allclose(back.transforms[result_io.Y_PARENT].matrix, record.transforms[result_io.Y_PARENT].matrix,
                               atol=1e-15)
    assert back.extra["y_parent"]["frame"] == "world"
    plain = result_io.from_transforms(np.eye(4), np.eye(4), np.eye(4))
    assert result_io.Y_PARENT not in result_io.read_result(result_io.write_result(tmp_path / "p.yaml",
            plain)).transforms


def _matrix(xyz: str, rpy: str) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [float(v) for v in rpy.split()]).as_matrix()
    T[:3, 3] = [float(v) for v in xyz.split()]
    return T


def test_xacro_and_urdf_files_parse_back_to_the_result(tmp_path, solved):
    record, _ = solved
    paths = urdf.write_result_files(tmp_path / "cell.yaml", record)
    assert [p.name for p in paths] == ["cell.yaml", "cell.xacro", "cell.urdf"]
    props = {e.get("name"): e.get("value") for e in ET.parse(paths[1]).getroot().iter(XACRO)}
    assert len(props) == 4 * 4
    joints = {j.get("name"): j for j in ET.parse(paths[2]).getroot().iter("joint")}
    assert len(joints) == 4
    for key in ("X", "Y", "Z", result_io.Y_PARENT):
        rec = record.transforms[key]
        p = f"axbycz_{key}_"
        assert (props[p + "parent"], props[p + "child"]) == (rec.parent, rec.child)
        xyz = [float(v) for v in props[p + "xyz"].split()]
        assert xyz == [float(v) for v in rec.matrix[:3, 3]]  # repr round trip: bit for bit
        rot, trans = pose_error(_matrix(props[p + "xyz"], props[p + "rpy"]), rec.matrix)
        assert float(rot) < 1e-12 and float(trans) == 0.0
        j = joints[f"axbycz_{key}_joint"]
        assert j.get("type") == "fixed"
        assert (j.find("parent").get("link"), j.find("child").get("link")) == (rec.parent, rec.child)
        o = j.find("origin")
        rot, trans = pose_error(_matrix(o.get("xyz"), o.get("rpy")), rec.matrix)
        assert float(rot) < 1e-12 and float(trans) == 0.0


def test_tf_lookup_composes_along_the_heard_tree():
    def tf(parent, child, T):
        t = SimpleNamespace(header=SimpleNamespace(frame_id=parent), child_frame_id=child)
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        t.transform = SimpleNamespace(translation=SimpleNamespace(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                                      rotation=SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3]))
        return t

    A = make_pose(exp_so3(np.array([0.0, 0.0, 0.7])), np.array([1.0, 2.0, 0.0]))
    B = make_pose(exp_so3(np.array([0.3, 0.0, 0.0])), np.array([0.0, 0.5, 0.25]))
    tree = HeardTree()
    tree.add([tf("world", "pedestal", A), tf("pedestal", "sensor_base", B)], "/tf_static")
    np.testing.assert_allclose(tree.lookup("world", "sensor_base"), A @ B, atol=1e-12)
    np.testing.assert_allclose(tree.lookup("pedestal", "sensor_base"), B, atol=1e-12)
    assert tree.lookup("sensor_base", "world") is None and tree.lookup("nowhere", "sensor_base") is None


def test_named_calibrations_atomic_with_prev_kept(tmp_path):
    env = {"ROS_HOME": str(tmp_path / "roshome")}
    first = result_io.from_transforms(np.eye(4), make_pose(np.eye(3), np.array([1.0, 0, 0])), np.eye(4))
    second = result_io.from_transforms(np.eye(4), make_pose(np.eye(3), np.array([2.0, 0, 0])), np.eye(4))
    path = named.store_named("cell_a", first, env)
    assert path == tmp_path / "roshome" / "axbycz_calib" / "cell_a.yaml"
    assert not path.with_name("cell_a.prev.yaml").exists()
    named.store_named("cell_a", second, env)
    assert result_io.read_result(path).transforms["Y"].matrix[0, 3] == 2.0
    assert result_io.read_result(path.with_name("cell_a.prev.yaml")).transforms["Y"].matrix[0, 3] == 1.0
    assert path.with_name("cell_a.xacro").exists() and path.with_name("cell_a.urdf").exists()
    assert sorted(p.name for p in path.parent.iterdir() if p.name.startswith(".")) == []  # no temp left
    assert named.resolve("cell_a", env) == path
    assert named.resolve(str(tmp_path / "x.yaml"), env) == tmp_path / "x.yaml"
    assert named.resolve("result.yaml", env).name == "result.yaml"
    assert named.ros_home({}).name == ".ros"
    with pytest.raises(ValueError, match="calibration name"):
        named.store_named("../evil", first, env)


def test_publish_parameter_values():
    pytest.importorskip("rclpy")
    from axbycz_calib.ros.publish import parse_publish

    assert parse_publish("XYZ") == ("Y", "X", "Z")
    assert parse_publish("x,z") == ("X", "Z")
    assert parse_publish("") == ()
    for bad in ("XW", "XX"):
        with pytest.raises(ValueError, match="parameter 'publish'"):
            parse_publish(bad)


def test_y_parent_parameters_are_checked():
    s = Settings.from_params({"y_parent_frame": "world", "y_parent_transform": "1 2 3 0 0 0.6 0.8"})
    assert s.y_parent_frame == "world"
    with pytest.raises(Exception, match="y_parent_transform"):
        Settings.from_params({"y_parent_transform": "1 2 3 0 0 0 2"})
    with pytest.raises(Exception, match="calibration_name"):
        Settings.from_params({"calibration_name": "a/b"})


def test_offline_replay_takes_y_parent_from_the_parameter(solved):
    from axbycz_calib.apps.offline import _add_y_parent

    record, d = solved
    plain = result_io.from_transforms(d.X, d.Y, d.Z)
    p, q = result_io.TransformRecord("Y", "world", "sensor_base", _world_T_sensorbase()).pose_pq()
    text = " ".join(repr(float(v)) for v in [*p, *q])
    warned: list[str] = []
    console = SimpleNamespace(warn=warned.append)
    _add_y_parent(plain, Settings.from_params({"y_parent_frame": "world", "y_parent_transform": text}), console)
    np.testing.assert_allclose(plain.transforms[result_io.Y_PARENT].matrix, _world_T_sensorbase() @ d.Y, atol=1e-12)
    only_frame = result_io.from_transforms(d.X, d.Y, d.Z)
    _add_y_parent(only_frame, Settings.from_params({"y_parent_frame": "world"}), console)
    assert result_io.Y_PARENT not in only_frame.transforms
    assert warned == ["y_parent_frame 'world': no transform world -> sensor_base given: set y_parent_transform; "
                      "the result carries Y only"]
