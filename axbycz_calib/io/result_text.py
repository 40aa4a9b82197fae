"""A calibration result as text a person reads or pastes: the one-line summary of a
successful ``~/calibrate``, the ``ros2 run tf2_ros static_transform_publisher`` line and
the URDF fixed joint of a transform (the record itself is `result`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from axbycz_calib.io.result import TransformRecord, rpy_deg

__all__ = ["exact_number", "origin_xyz_rpy", "static_transform_publisher_command", "summary_line", "urdf_joint_snippet"]


def exact_number(x: float) -> str:
    """Shortest repr that round-trips (no loss pasting the line into a launch file)."""
    s = repr(float(x))
    return "0.0" if s == "-0.0" else s


def static_transform_publisher_command(rec: TransformRecord) -> str:
    """The `ros2 run tf2_ros static_transform_publisher` line publishing this transform."""
    p, q = rec.pose_pq()
    return (
        "ros2 run tf2_ros static_transform_publisher"
        f" --x {exact_number(p[0])} --y {exact_number(p[1])} --z {exact_number(p[2])}"
        f" --qx {exact_number(q[0])} --qy {exact_number(q[1])} --qz {exact_number(q[2])} --qw {exact_number(q[3])}"
        f" --frame-id {rec.parent} --child-frame-id {rec.child}"
    )


def origin_xyz_rpy(rec: TransformRecord) -> tuple[str, str]:
    """The ``xyz`` (m) and ``rpy`` (rad, fixed X-Y-Z as URDF) texts of a transform's origin."""
    rpy = np.radians(rpy_deg(rec.matrix))
    return " ".join(exact_number(v) for v in rec.matrix[:3, 3]), " ".join(exact_number(v) for v in rpy)


def urdf_joint_snippet(rec: TransformRecord, name: str | None = None) -> str:
    """A URDF fixed joint placing the child frame in the parent frame (rpy in rad)."""
    name = name or f"{rec.parent}_to_{rec.child}"
    xyz, rpy_s = origin_xyz_rpy(rec)
    return (
        f'<joint name="{name}" type="fixed">\n'
        f'  <parent link="{rec.parent}"/>\n'
        f'  <child link="{rec.child}"/>\n'
        f'  <origin xyz="{xyz}" rpy="{rpy_s}"/>\n'
        f"</joint>"
    )


def _fmt3(values: Sequence[float] | np.ndarray, fmt: str) -> str:
    return "[" + ", ".join(format(float(v), fmt) for v in values) + "]"


def summary_line(record: Any) -> str:
    """The one-line answer of a successful ``~/calibrate``: X, Y, Z in mm and deg (rpy),
    residual RMS, inliers n/m, 1-sigma."""
    parts = []
    for key in ("X", "Y", "Z"):
        tr = record.transforms[key]
        t_mm = tr.matrix[:3, 3] * 1000.0
        rpy = rpy_deg(tr.matrix)
        sig = ""
        if tr.sigma_rotation is not None and tr.sigma_translation is not None:
            sig = f" (1-sigma {tr.sigma_translation * 1000:.2f} mm, {math.degrees(tr.sigma_rotation):.3f} deg)"
        parts.append(
            f"{key} {tr.description} {tr.parent}->{tr.child}: t {_fmt3(t_mm, '.2f')} mm, "
            f"rpy {_fmt3(rpy, '.3f')} deg{sig}"
        )
    res = record.residuals
    rot = "" if "rotation_rms" not in res else f"{math.degrees(res['rotation_rms']):.3f} deg, "  # a point: none
    rms = f"residual RMS {rot}{res.get('translation_rms', float('nan')) * 1000:.2f} mm"
    return (
        f"calibrated: {'; '.join(parts)}; {rms}; inliers {record.inliers}/{record.samples_used}"
        + _time_offset_text(getattr(record, "time_offset", None))
    )


def _time_offset_text(to: Any) -> str:
    """The tracker's time offset: "; tracker time offset 41.93 +- 0.12 ms (1-sigma; stamps late by it)"."""
    if not to:
        return ""
    if to.get("sigma") is not None:
        return (f"; tracker time offset {to['value'] * 1e3:.2f} +- {to['sigma'] * 1e3:.2f} ms "
                "(1-sigma; tracker stamps late by it)")
    if to.get("value") or to.get("note"):
        note = f", {to['note']}" if to.get("note") else ""
        return f"; tracker time offset {to['value'] * 1e3:.2f} ms (given, not estimated{note})"
    return ""
