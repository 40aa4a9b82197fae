"""ros.messages: a result's X, Y, Z as PoseWithCovarianceStamped (covariance reordered from
the result's [r, t] to ROS' [x y z rx ry rz]) and TransformStamped, and a parameter's
ParameterDescriptor. Message objects only: no DDS."""

from __future__ import annotations

import numpy as np
import pytest

from axbycz_calib.core.lie import exp_so3, make_pose, pq_from_pose
from axbycz_calib.data.params import PARAMS_BY_NAME
from axbycz_calib.io.result import from_transforms

pytestmark = pytest.mark.ros  # skipped without rclpy (conftest): the ROS imports are inside the tests


def _record():
    Ts = [make_pose(exp_so3(np.array(w)), np.array(t)) for w, t in
          (([0.1, -0.2, 0.3], [0.01, 0.02, 0.03]), ([1.0, 0.5, -0.2], [1.5, -0.25, 0.125]),
           ([-0.3, 0.0, 2.0], [0.0, 0.0, 0.2]))]
    rec = from_transforms(*Ts)
    # A covariance whose every entry says where it came from: 10 * row + column, [r, t].
    cov = np.array([[10.0 * i + j for j in range(6)] for i in range(6)])
    rec.transforms["X"].covariance = cov
    return rec, cov


def test_covariance_block_halves_are_swapped():
    from axbycz_calib.ros import messages

    rec, cov = _record()
    out = np.array(messages.ros_covariance(cov)).reshape(6, 6)
    # ROS row/column 0..2 = translation = the block's 3..5; 3..5 = rotation = its 0..2.
    assert out[0, 0] == 33.0 and out[0, 3] == 30.0 and out[3, 0] == 3.0 and out[3, 3] == 0.0
    np.testing.assert_array_equal(out[:3, :3], cov[3:, 3:])
    np.testing.assert_array_equal(out[3:, 3:], cov[:3, :3])
    np.testing.assert_array_equal(out[:3, 3:], cov[3:, :3])
    np.testing.assert_array_equal(out[3:, :3], cov[:3, 3:])
    assert all(type(v) is float for v in messages.ros_covariance(cov))


def test_pose_with_covariance_of_a_result():
    from builtin_interfaces.msg import Time

    from axbycz_calib.ros import messages

    rec, cov = _record()
    stamp = Time(sec=12, nanosec=345)
    msg = messages.pose_with_covariance(rec.transforms["X"], stamp)
    tr = rec.transforms["X"]
    assert msg.header.frame_id == tr.parent and msg.header.stamp == stamp
    p, q = pq_from_pose(tr.matrix)
    pp, o = msg.pose.pose.position, msg.pose.pose.orientation
    assert [pp.x, pp.y, pp.z] == p.tolist() and [o.x, o.y, o.z, o.w] == q.tolist()
    np.testing.assert_array_equal(np.array(msg.pose.covariance).reshape(6, 6)[:3, :3], cov[3:, 3:])
    # No covariance: the message's zeros.
    y = messages.pose_with_covariance(rec.transforms["Y"], stamp)
    assert not np.any(np.array(y.pose.covariance))


def test_result_transforms_y_x_z_with_frames():
    from builtin_interfaces.msg import Time

    from axbycz_calib.ros import messages

    rec, _ = _record()
    ts = messages.result_transforms(rec, Time(sec=1))
    assert [(t.header.frame_id, t.child_frame_id) for t in ts] == [
        (rec.transforms[k].parent, rec.transforms[k].child) for k in ("Y", "X", "Z")]
    t = ts[1]
    p, q = pq_from_pose(rec.transforms["X"].matrix)
    tt, r = t.transform.translation, t.transform.rotation
    assert [tt.x, tt.y, tt.z, r.x, r.y, r.z, r.w] == p.tolist() + q.tolist()


def test_parameter_descriptor():
    from rcl_interfaces.msg import ParameterType

    from axbycz_calib.ros import messages

    d = messages.parameter_descriptor(PARAMS_BY_NAME["settle_time"])
    assert d.type == ParameterType.PARAMETER_DOUBLE and not d.read_only
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == (0.0, 600.0)
    q = messages.parameter_descriptor(PARAMS_BY_NAME["qos_depth"])
    assert q.read_only and q.type == ParameterType.PARAMETER_INTEGER
    assert (q.integer_range[0].from_value, q.integer_range[0].to_value, q.integer_range[0].step) == (1, 100000, 1)
    assert q.additional_constraints == "read only while the node runs (set it in the params file)"
    c = messages.parameter_descriptor(PARAMS_BY_NAME["capture_mode"])
    assert c.additional_constraints == "one of auto, continuous, manual" and c.type == ParameterType.PARAMETER_STRING
