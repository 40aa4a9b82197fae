"""A result into the cell's own robot description: the composition with the cell frame and
the two files that accompany every result file.

Dual-arm cells keep both arms in one URDF under a frame such as ``world``; publishing
``sensor_base -> marker_base`` would give marker_base a second parent there. With
``y_parent_frame`` set, `with_y_parent` adds ``T_yparent_markerbase = T_yparent_sensorbase * Y``
to the record (key ``Y_parent``; `add_y_parent` is the parameters' step around it, shared by
the node and the replay). `write_result_files` writes the result YAML and next to it

- ``<stem>.xacro``: ``<xacro:property>`` for the xyz (m) and rpy (rad, fixed X-Y-Z as URDF)
  of each transform, and its parent and child frames: ``axbycz_X_xyz``, ``axbycz_X_rpy``,
  ``axbycz_X_parent``, ``axbycz_X_child``, ... ``axbycz_Y_parent_xyz`` (`xacro_properties`);
- ``<stem>.urdf``: a ``<robot>`` holding one fixed joint per transform with its ``<origin>``
  (`result_text.urdf_joint_snippet`), to paste or to check against.

Numbers are written with Python's shortest round-trip repr, so the files parse back to the
result's values (rpy through its rotation to ~1e-16).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from axbycz_calib.core.lie import pose_from_pq
from axbycz_calib.data.params import parse_pose7
from axbycz_calib.data.yaml_file import write_text_atomic
from axbycz_calib.io.result import (
    KEYS,
    Y_PARENT,
    ResultRecord,
    TransformRecord,
    rpy_deg,
    write_result,
)
from axbycz_calib.io.result_text import origin_xyz_rpy, urdf_joint_snippet

__all__ = ["XACRO_NS", "PREFIX", "add_y_parent", "with_y_parent", "pose7_matrix", "xacro_properties", "urdf_origins",
           "export_paths", "write_result_files"]

XACRO_NS = "http://www.ros.org/wiki/xacro"
PREFIX = "axbycz_"


def pose7_matrix(v: Sequence[float]) -> np.ndarray:
    """4x4 of [x, y, z, qx, qy, qz, qw] (m; quaternion x, y, z, w)."""
    p = np.asarray(v, dtype=float)
    return pose_from_pq(p[:3], p[3:] / np.linalg.norm(p[3:]))


def with_y_parent(record: ResultRecord, parent_frame: str, T_parent_sensorbase: np.ndarray,
                  source: str) -> ResultRecord:
    """`record` with ``Y_parent`` = T_parent_sensorbase * Y (parent_frame -> Y's child) added,
    and where the sensor base placement came from in ``extra['y_parent']``."""
    Y = record.transforms["Y"]
    T = np.asarray(T_parent_sensorbase, dtype=float) @ Y.matrix
    record.transforms[Y_PARENT] = TransformRecord(Y_PARENT, parent_frame, Y.child, T)
    p = T_parent_sensorbase[:3, 3]
    record.extra["y_parent"] = {"frame": parent_frame, "sensor_base_frame": Y.parent, "source": source,
                                "T_parent_sensor_base": {"translation": [float(x) for x in p],
                                                         "rpy_deg": [float(x) for x in rpy_deg(T_parent_sensorbase)]}}
    return record


def add_y_parent(record: ResultRecord, frame: str, transform_text: str,
                 lookup: Callable[[str, str], np.ndarray | None] | None = None) -> tuple[bool, str]:
    """The y_parent_frame step of the node and the replay: with `frame` set (and not Y's
    parent), Y_parent added to `record`, the sensor base placement taken from
    `transform_text` ('x y z qx qy qz qw', the y_parent_transform parameter), else from
    `lookup(frame, sensor_base)` (the node's tf). (added, note): the note says what was
    composed, or why nothing was ('' when there is nothing to do)."""
    base = record.transforms["Y"].parent
    if not frame or frame == base:
        return False, ""
    T: np.ndarray | None
    if transform_text:
        T, source = pose7_matrix(parse_pose7(transform_text)), "parameter y_parent_transform"
    elif lookup is not None:
        T, source = lookup(frame, base), "tf"
    else:
        T, source = None, ""
    if T is None:
        where = "heard on /tf or /tf_static, and y_parent_transform is not set" if lookup else \
            "given: set y_parent_transform"
        return False, f"y_parent_frame '{frame}': no transform {frame} -> {base} {where}; the result carries Y only"
    with_y_parent(record, frame, T, source)
    return True, f"{frame} -> {record.transforms['Y'].child} composed with {frame} -> {base} from {source}"


def _keys(record: ResultRecord) -> list[str]:
    return [k for k in (*KEYS, Y_PARENT) if k in record.transforms]


def xacro_properties(record: ResultRecord, source: str = "") -> str:
    """The xacro properties file of a result (see the module docstring)."""
    return xacro_text([(k, record.transforms[k]) for k in _keys(record)], record.created, source)


def xacro_text(items: Sequence[tuple[str, TransformRecord]], created: str, source: str = "") -> str:
    """The xacro properties file of named transforms (``axbycz_<name>_xyz``, ...)."""
    from xml.sax.saxutils import quoteattr  # loads urllib.request and ssl: only when a file is written

    lines = ['<?xml version="1.0"?>',
             f"<!-- generated by axbycz_calib from {source or 'a calibration result'} ({created}); ",
             '     include it: <xacro:include filename="...this file..."/>, then e.g.',
             f'     <origin xyz="${{{PREFIX}Y_parent_xyz}}" rpy="${{{PREFIX}Y_parent_rpy}}"/> -->',
             f'<robot xmlns:xacro="{XACRO_NS}">']
    for key, rec in items:
        xyz, rpy = origin_xyz_rpy(rec)
        lines.append(f"  <!-- {key} {rec.description}: T_{rec.parent}_{rec.child} -->")
        for name, value in (("xyz", xyz), ("rpy", rpy), ("parent", rec.parent), ("child", rec.child)):
            lines.append(f"  <xacro:property name={quoteattr(PREFIX + key + '_' + name)} value={quoteattr(value)}/>")
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def urdf_origins(record: ResultRecord, source: str = "") -> str:
    """A ``<robot>`` of one fixed joint (with its ``<origin>``) per transform of a result."""
    return urdf_text([(k, record.transforms[k]) for k in _keys(record)], record.created, source)


def urdf_text(items: Sequence[tuple[str, TransformRecord]], created: str, source: str = "") -> str:
    """A ``<robot>`` of one fixed joint (``axbycz_<name>_joint``) per named transform."""
    lines = ['<?xml version="1.0"?>',
             f"<!-- generated by axbycz_calib from {source or 'a calibration result'} ({created}): "
             "one fixed joint per calibrated transform; paste the joints or their origins -->",
             '<robot name="axbycz_calib_result">']
    for key, rec in items:
        lines.append(f"  <!-- {key} {rec.description} -->")
        lines += ["  " + ln for ln in urdf_joint_snippet(rec, name=f"{PREFIX}{key}_joint").splitlines()]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def export_paths(result_path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """(xacro, urdf) next to a result file: <stem>.xacro, <stem>.urdf."""
    p = Path(result_path)
    return p.with_suffix(".xacro"), p.with_suffix(".urdf")


def write_result_files(path: str | os.PathLike[str], record: ResultRecord) -> list[Path]:
    """The result YAML and its xacro properties and URDF origins files (each atomically);
    the paths written."""
    out = write_result(path, record)
    xacro, urdf = export_paths(out)
    return [out, write_text_atomic(xacro, xacro_properties(record, out.name)),
            write_text_atomic(urdf, urdf_origins(record, out.name))]
