"""``~/samples_markers``: the `data.markers` content as a visualization_msgs/MarkerArray.

No math here: `data.markers.sample_markers` decides every point and colour; this module
only copies `MarkerSpec`s into Marker messages (LINE_LIST for a sample's axes, ARROW for
the recommended motion, a leading DELETEALL).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from axbycz_calib.data.markers import MarkerSpec

__all__ = ["marker_array", "LINE_WIDTH", "ARROW_SCALE"]

#: Line width of a sample's axes (m).
LINE_WIDTH = 0.004
#: Arrow shaft diameter, head diameter, head length (m).
ARROW_SCALE = (0.01, 0.02, 0.03)


def _marker(spec: MarkerSpec, stamp: Any) -> Marker:
    m = Marker()
    m.header.frame_id = spec.frame
    m.header.stamp = stamp
    m.ns = spec.ns
    m.id = spec.id
    if spec.kind == "delete_all":
        m.action = Marker.DELETEALL
        return m
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.frame_locked = True
    if spec.kind == "axes":
        m.type = Marker.LINE_LIST
        m.scale.x = LINE_WIDTH
    else:
        m.type = Marker.ARROW
        m.scale.x, m.scale.y, m.scale.z = ARROW_SCALE
    m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in spec.points]
    r, g, b, a = spec.color
    m.color = ColorRGBA(r=float(r), g=float(g), b=float(b), a=float(a))
    return m


def marker_array(specs: Sequence[MarkerSpec], stamp: Any) -> MarkerArray:
    """The MarkerArray of `specs`, every marker stamped `stamp`."""
    return MarkerArray(markers=[_marker(s, stamp) for s in specs])
