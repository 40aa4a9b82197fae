"""The result file of a cell: one section per marker robot, each a whole result document.

Schema (version 1)::

    schema: axbycz_calib/cell_result
    schema_version: 1
    source: offline
    package_version: 0.1.0
    created: 2025-01-01T12:00:00Z
    method: joint | pairwise
    marker_robots: [left, right]
    robots:
      left:  {...}     # the `io.result` document of the pair (sensor robot, left): X, Y_left, Z_left
      right: {...}     #   with their 1-sigma, residuals of its samples in view, observability,
                       #   and the robot's own noise model (A's shared, B's and C's its own)
    not_solved: {}     # robot name -> the one line saying why it was not solved
    between:           # T_basej_basek = Y_j^-1 Y_k of every solved pair j before k, with covariance
      left->right: {parent_frame, child_frame, translation, quaternion, rpy_deg, sigma, covariance}

X is the same in every section (one solve). Beside the file, ``<stem>.xacro`` and
``<stem>.urdf`` (`io.urdf`) carry X and every robot's Y and Z (``axbycz_<robot>_Y_xyz``,
...). Each robot's frames are its own (`robot_frames`): the sensor robot's frames are
shared, a robot's base, flange and tool (marker) frames default to ``<name>_base``,
``<name>_flange``, ``<name>_marker`` (the names `axbycz_simulate --marker-robots` uses).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from axbycz_calib.core.errors import InputError
from axbycz_calib.data.yaml_file import read_yaml, write_text_atomic
from axbycz_calib.io.result import (
    ResultRecord,
    TransformRecord,
    frame_names,
    from_calibration,
    from_dict,
    package_version,
    to_dict,
)
from axbycz_calib.io.urdf import export_paths, urdf_text, xacro_text

__all__ = ["CELL_SCHEMA", "CellRecord", "robot_frames", "cell_record", "cell_to_dict", "cell_transforms",
           "write_cell_result", "read_cell_result", "is_cell_result"]

CELL_SCHEMA = "axbycz_calib/cell_result"
_VERSION = 1


def robot_frames(name: str, settings: Any = None, own: Mapping[str, str] | None = None) -> dict[str, str]:
    """The six frame names of the pair (sensor robot, marker robot ``name``): the sensor
    robot's from ``settings`` (or the defaults), the marker robot's from ``own`` or
    ``<name>_base``, ``<name>_flange``, ``<name>_marker`` (spaces made underscores)."""
    frames = frame_names(settings)
    stem = name.replace(" ", "_")
    defaults = {"marker_base_frame": f"{stem}_base", "marker_flange_frame": f"{stem}_flange",
                "tool_frame": f"{stem}_marker"}
    frames.update(defaults)
    frames.update({k: v for k, v in (own or {}).items() if k in defaults and v})
    return frames


@dataclass
class CellRecord:
    """A cell result: per solved robot its `ResultRecord`, the robots not solved (name ->
    line), the transforms between robots' bases, and the file's header fields."""

    names: list[str]
    robots: dict[str, ResultRecord]
    not_solved: dict[str, str] = field(default_factory=dict)
    between: dict[str, TransformRecord] = field(default_factory=dict)
    source: str = "offline"
    method: str | None = None
    created: str = field(default_factory=lambda: datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"))
    package_version: str = field(default_factory=package_version)


def cell_record(
    result: Any, settings: Any = None, frames: Mapping[str, Mapping[str, str]] | None = None, *,
    source: str = "offline", inputs: Sequence[str] = (),
) -> CellRecord:
    """The record of a `core.cell.CellResult` (frames per robot: `robot_frames`)."""
    robots: dict[str, ResultRecord] = {}
    all_frames = {n: robot_frames(n, settings, (frames or {}).get(n)) for n in result.names}
    for k in result.solved:
        name = result.names[k]
        robots[name] = from_calibration(result.robot(k), all_frames[name], source=source, input_bags=inputs,
                                        noise_given=bool(getattr(result, "noise_given", False)))
    between: dict[str, TransformRecord] = {}
    solved = result.solved
    for a in solved:
        for b in solved:
            if b <= a:
                continue
            T, cov = result.between(a, b)
            na, nb = result.names[a], result.names[b]
            rec = TransformRecord("between", all_frames[na]["marker_base_frame"], all_frames[nb]["marker_base_frame"],
                                  np.array(T, dtype=float))
            if cov is not None and np.all(np.isfinite(cov)):
                d = np.diag(cov)
                rec.sigma_rotation = float(np.sqrt(d[:3].sum()))
                rec.sigma_translation = float(np.sqrt(d[3:].sum()))
                rec.covariance = np.array(cov, dtype=float)
            between[f"{na}->{nb}"] = rec
    return CellRecord(list(result.names), robots, dict(result.failed), between, source=source,
                      method=result.method)


def cell_to_dict(record: CellRecord) -> dict[str, Any]:
    """The YAML document of a cell record (the schema of the module docstring)."""
    between = {}
    for key, rec in record.between.items():
        # A transform's fields as in a result file (its `transforms` entries).
        one = ResultRecord({"X": rec})
        between[key] = to_dict(one)["transforms"]["X"]
        between[key]["description"] = "between marker robots' bases"
    return {
        "schema": CELL_SCHEMA,
        "schema_version": _VERSION,
        "source": record.source,
        "package_version": record.package_version,
        "created": record.created,
        "method": record.method,
        "marker_robots": list(record.names),
        "robots": {n: to_dict(r) for n, r in record.robots.items()},
        "not_solved": dict(record.not_solved),
        "between": between,
    }


def cell_transforms(record: CellRecord) -> list[tuple[str, TransformRecord]]:
    """X once, then every solved robot's Y and Z, named ``X``, ``<robot>_Y``, ``<robot>_Z``
    (the names of the xacro properties and URDF joints)."""
    items: list[tuple[str, TransformRecord]] = []
    for name, rec in record.robots.items():
        if not items:
            items.append(("X", rec.transforms["X"]))
        stem = name.replace(" ", "_")
        items += [(f"{stem}_Y", rec.transforms["Y"]), (f"{stem}_Z", rec.transforms["Z"])]
    return items


def write_cell_result(path: str | os.PathLike[str], record: CellRecord) -> list[Path]:
    """Write the cell result YAML and next to it <stem>.xacro and <stem>.urdf (`io.urdf`:
    X and every robot's Y, Z), each atomically; the paths written."""
    text = "# axbycz_calib cell calibration result: one section per marker robot\n" + yaml.safe_dump(
        cell_to_dict(record), sort_keys=False, default_flow_style=None, width=100)
    out = write_text_atomic(Path(path), text)
    xacro, urdf = export_paths(out)
    items = cell_transforms(record)
    return [out, write_text_atomic(xacro, xacro_text(items, record.created, out.name)),
            write_text_atomic(urdf, urdf_text(items, record.created, out.name))]


def is_cell_result(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` holds a cell result (its schema line), without a full read."""
    try:
        with open(path, encoding="utf-8") as f:
            head = f.read(4096)
    except (OSError, UnicodeDecodeError):
        return False
    return any(line.strip() == f"schema: {CELL_SCHEMA}" for line in head.splitlines())


def read_cell_result(path: str | os.PathLike[str]) -> CellRecord:
    """Read a cell result file; InputError (one line, naming the file and section) when bad."""
    where = str(path)
    doc = read_yaml(path, "cell result file", InputError)
    if not isinstance(doc, dict) or doc.get("schema") != CELL_SCHEMA:
        raise InputError(f"{where}: not an axbycz cell result (schema {CELL_SCHEMA!r} expected)")
    if doc.get("schema_version") != _VERSION:
        raise InputError(f"{where}: cell result schema_version {doc.get('schema_version')!r}, this reader knows "
                         f"{_VERSION}")
    names = doc.get("marker_robots")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise InputError(f"{where}: 'marker_robots' must be a list of names")
    robots_doc = doc.get("robots") or {}
    if not isinstance(robots_doc, dict):
        raise InputError(f"{where}: 'robots' must be a mapping of robot name -> result")
    robots = {}
    for name, sub in robots_doc.items():
        if name not in names:
            raise InputError(f"{where}: robots: {name!r} is not in marker_robots")
        robots[name] = from_dict(sub, f"{where}: robots: {name}")
    not_solved = {str(k): str(v) for k, v in (doc.get("not_solved") or {}).items()}
    return CellRecord(list(names), robots, not_solved, {}, source=str(doc.get("source", "")),
                      method=doc.get("method"), created=str(doc.get("created", "")),
                      package_version=str(doc.get("package_version", "")))
