"""~/samples_markers (issue 12): the MarkerArray's contents match the samples. The content
(data.markers) is checked point by point, then its messages (ros.markers): no DDS."""

from __future__ import annotations

import numpy as np
import pytest

from axbycz_calib.data import markers
from axbycz_calib.data.guidance import Guide
from axbycz_calib.data.params import Settings
from axbycz_calib.data.store import Samples
from axbycz_calib.sim import paper


def _case():
    d = paper.paper_samples(np.random.default_rng(11), 20, "low", gaussian=True)
    d.B[7, :3, 3] += [0.01, 0.0, 0.0]  # sample 7: 10 mm off, an outlier
    smp = Samples(d.A, d.B, d.C, np.arange(20.0))
    s = Settings.from_params({"samples_file": "", "noise_rot_a_deg": 0.02, "noise_trans_a_mm": 0.1,
                              "noise_rot_b_deg": 0.03, "noise_trans_b_mm": 0.15,
                              "noise_rot_c_deg": 0.02, "noise_trans_c_mm": 0.1})
    return smp, Guide().update(smp, s)


def test_marker_content_matches_the_samples():
    smp, g = _case()
    specs = markers.sample_markers(smp, g, "sensor_base", "marker_base")
    assert specs[0].kind == "delete_all"
    for ns, T, frame in (("sensor_hand", smp.A, "sensor_base"), ("marker_flange", smp.C, "marker_base")):
        axes = [s for s in specs if s.ns == ns]
        assert [s.id for s in axes] == list(range(20)) and {s.frame for s in axes} == {frame}
        for i, s in enumerate(axes):
            o = T[i, :3, 3]
            assert s.points.shape == (6, 3)
            for k in range(3):
                assert np.allclose(s.points[2 * k], o)
                assert np.allclose(s.points[2 * k + 1], o + markers.AXIS_LENGTH * T[i, :3, k])
            assert s.status == g.status(i) and s.color == markers.COLORS[s.status]
        assert axes[7].status == "outlier" and axes[7].color == markers.COLORS["outlier"]
        assert sum(s.status == "outlier" for s in axes) == int(g.outliers.sum())
        assert sum(s.status == "ok" for s in axes) >= 8  # about 68 % within 1 sigma
    arrows = [s for s in specs if s.ns == "next_motion"]
    assert g.motion is not None and len(arrows) == len(g.motion.parts())
    for arrow, mo in zip(arrows, g.motion.parts()):
        T = smp.A[-1] if mo.robot == "A" else smp.C[-1]
        assert arrow.frame == ("sensor_base" if mo.robot == "A" else "marker_base")
        assert np.allclose(arrow.points[0], T[:3, 3])
        direction = arrow.points[1] - arrow.points[0]
        sign = -1.0 if mo.kind == "move" and mo.amount < 0 else 1.0
        assert np.allclose(direction / np.linalg.norm(direction), sign * T[:3, mo.axis])
    # no guidance for these samples: grey, no arrow
    grey = markers.sample_markers(smp, None, "sensor_base", "marker_base")
    assert {s.status for s in grey[1:]} == {"n/a"} and not [s for s in grey if s.ns == "next_motion"]


@pytest.mark.ros
def test_marker_array_messages():
    from builtin_interfaces.msg import Time
    from visualization_msgs.msg import Marker

    from axbycz_calib.ros.markers import marker_array

    smp, g = _case()
    specs = markers.sample_markers(smp, g, "sensor_base", "marker_base")
    arr = marker_array(specs, Time(sec=5))
    assert len(arr.markers) == len(specs) == 1 + 2 * 20 + len(g.motion.parts())
    assert arr.markers[0].action == Marker.DELETEALL
    for spec, msg in zip(specs[1:], arr.markers[1:]):
        assert (msg.ns, msg.id, msg.header.frame_id, msg.header.stamp.sec) == (spec.ns, spec.id, spec.frame, 5)
        assert msg.type == (Marker.LINE_LIST if spec.kind == "axes" else Marker.ARROW)
        pts = np.array([[p.x, p.y, p.z] for p in msg.points])
        assert np.array_equal(pts, spec.points)
        assert (msg.color.r, msg.color.g, msg.color.b, msg.color.a) == pytest.approx(spec.color)
