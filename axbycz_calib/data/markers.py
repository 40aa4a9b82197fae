"""The RViz view of the collection, as plain data: what ``~/samples_markers`` shows.

`sample_markers` turns the samples and the latest `Guidance` into `MarkerSpec`s, which
`ros.markers` copies into a visualization_msgs/MarkerArray (latched):

* namespace ``sensor_hand``, id i: sample i's sensor-hand pose A_i as small axes (a line
  list x, y, z from the hand's origin) in the sensor base frame;
* namespace ``marker_flange``, id i: sample i's marker-flange pose C_i the same way in the
  marker base frame;
* both coloured by the sample's residual at the running estimate: green within 1 sigma of
  the noise model (chi-square(6) at 68.27 %), yellow beyond, red an outlier (99.9 %), grey
  before there is an estimate;
* namespace ``next_motion``, ids 0 (and 1): the recommended motion as an arrow at each
  moving robot's newest pose: along the flange axis to turn about, or along the axis to
  move along (absent when there is no recommendation); for a recommended candidate pose,
  from each robot's newest flange position to the pose's (a robot that stays has none).

The array starts with a DELETEALL so a removed sample's axes disappear. At most the newest
`MAX_SHOWN` samples are drawn (a long continuous run would make RViz crawl).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from axbycz_calib.data.guidance import Guidance
from axbycz_calib.data.store import Samples

__all__ = ["MarkerSpec", "sample_markers", "COLORS", "AXIS_LENGTH", "ARROW_LENGTH", "MAX_SHOWN"]

#: RGBA per residual status.
COLORS = {
    "ok": (0.1, 0.8, 0.1, 1.0),
    "high": (0.95, 0.8, 0.1, 1.0),
    "outlier": (0.9, 0.1, 0.1, 1.0),
    "n/a": (0.6, 0.6, 0.6, 1.0),
    "motion": (0.2, 0.4, 1.0, 1.0),
}
#: Length of each sample's axes (m) and of the motion arrow (m).
AXIS_LENGTH = 0.05
ARROW_LENGTH = 0.15
#: The newest this many samples are drawn (building the message costs about 28 us per
#: sample: 6 ms here for 200).
MAX_SHOWN = 200


@dataclass(frozen=True)
class MarkerSpec:
    """One marker: ``kind`` "axes" (a line list: points pairs) or "arrow" (points: start,
    end), "delete_all"; ``points`` (n, 3) m in ``frame``; one RGBA ``color``; ``status`` the
    residual status it shows ("ok", "high", "outlier", "n/a"; "motion" for the arrow)."""

    ns: str
    id: int
    kind: str
    frame: str
    points: np.ndarray
    color: tuple[float, float, float, float]
    status: str


def _axes(T: np.ndarray, length: float) -> np.ndarray:
    """Line list of the axes of poses T (m, 4, 4): (m, 6, 3), origin-x, origin-y, origin-z."""
    o = T[:, :3, 3]
    pts = np.empty((T.shape[0], 6, 3))
    for k in range(3):
        pts[:, 2 * k] = o
        pts[:, 2 * k + 1] = o + length * T[:, :3, k]
    return pts


def sample_markers(samples: Samples, guidance: Guidance | None, sensor_base_frame: str,
                   marker_base_frame: str) -> list[MarkerSpec]:
    """The marker content for `samples` and their `guidance` (see the module docstring)."""
    m = len(samples)
    out = [MarkerSpec("", 0, "delete_all", sensor_base_frame, np.zeros((0, 3)), COLORS["n/a"], "")]
    fresh = guidance is not None and guidance.n == m
    first = max(0, m - MAX_SHOWN)  # the samples shown
    status = [guidance.status(i) if fresh and guidance is not None else "n/a" for i in range(first, m)]
    for ns, T, frame in (("sensor_hand", samples.A, sensor_base_frame),
                         ("marker_flange", samples.C, marker_base_frame)):
        pts = _axes(T[first:], AXIS_LENGTH)
        for i in range(first, m):
            st = status[i - first]
            out.append(MarkerSpec(ns, i, "axes", frame, pts[i - first], COLORS[st], st))
    if fresh and guidance is not None and guidance.motion is not None and m:
        for k, mo in enumerate(guidance.motion.parts()):  # one arrow per robot that moves
            T = samples.A[-1] if mo.robot == "A" else samples.C[-1]
            frame = sensor_base_frame if mo.robot == "A" else marker_base_frame
            start = T[:3, 3]
            length = ARROW_LENGTH if mo.kind == "rotate" else mo.amount
            end = start + length * T[:3, mo.axis]
            out.append(MarkerSpec("next_motion", k, "arrow", frame, np.stack([start, end]), COLORS["motion"], "motion"))
    if fresh and guidance is not None and guidance.target is not None and m:
        k = 0
        for T_now, T_next, frame in ((samples.A[-1], guidance.target[0], sensor_base_frame),
                                     (samples.C[-1], guidance.target[1], marker_base_frame)):
            if np.linalg.norm(T_next[:3, 3] - T_now[:3, 3]) > 1e-3:
                out.append(MarkerSpec("next_motion", k, "arrow", frame, np.stack([T_now[:3, 3], T_next[:3, 3]]),
                                      COLORS["motion"], "motion"))
                k += 1
    return out
