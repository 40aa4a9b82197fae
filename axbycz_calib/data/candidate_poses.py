"""The candidate poses file (issue 12): flange poses the cell is known to reach with the
marker in the tracker's view, from which the guidance recommends the next sample.

Parameter ``candidate_poses_file``. A YAML file::

    # [x, y, z, qx, qy, qz, qw]: metres, quaternion x, y, z, w (ROS order)
    candidate_poses:
      - name: p0                                 # optional; default "#<index>"
        sensor_robot: [x, y, z, qx, qy, qz, qw]  # A = T_sensorbase_hand
        marker_robot: [x, y, z, qx, qy, qz, qw]  # C = T_markerbase_flange

A robot program, a motion planner or `axbycz_simulate --candidate-poses` writes it
(`write_candidate_poses`); `read_candidate_poses` checks every entry and names the file
and the entry of the first bad one.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.core.lie import pose_from_pq, pq_from_pose
from axbycz_calib.data.params import Settings
from axbycz_calib.data.yaml_file import read_yaml, write_text_atomic

__all__ = ["CandidatePoses", "candidate_poses_of", "read_candidate_poses", "write_candidate_poses", "KEY", "ROBOT_KEYS"]

KEY = "candidate_poses"
#: The entry key of each robot's flange pose: A and C.
ROBOT_KEYS = ("sensor_robot", "marker_robot")
_QUAT_TOL = 1e-3


@dataclass(frozen=True)
class CandidatePoses:
    """k reachable pose pairs: A, C (k, 4, 4) and a name for each."""

    A: np.ndarray
    C: np.ndarray
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)


def _pose(path: str, i: int, key: str, value: Any) -> np.ndarray:
    where = f"{path}: {KEY}[{i}].{key}"
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (7,) or not np.all(np.isfinite(v)):
        raise CalibrationError(f"{where} must be [x, y, z, qx, qy, qz, qw] (7 finite numbers), got {value!r}")
    norm = float(np.linalg.norm(v[3:]))
    if abs(norm - 1.0) > _QUAT_TOL:
        raise CalibrationError(f"{where}: the quaternion [qx, qy, qz, qw] has norm {norm:.6g}, not 1")
    return pose_from_pq(v[:3], v[3:] / norm)


def read_candidate_poses(path: str | os.PathLike[str]) -> CandidatePoses:
    """The poses of a candidate poses file; CalibrationError naming the file and entry."""
    path = os.fspath(path)
    doc = read_yaml(path, "the candidate poses")
    entries = doc.get(KEY) if isinstance(doc, dict) else None
    if not isinstance(entries, list) or not entries:
        raise CalibrationError(f"{path}: expected a non-empty list under '{KEY}:' (see docs/ROS.md)")
    A: list[np.ndarray] = []
    C: list[np.ndarray] = []
    names: list[str] = []
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or any(k not in e for k in ROBOT_KEYS):
            raise CalibrationError(f"{path}: {KEY}[{i}] must have '{ROBOT_KEYS[0]}' and '{ROBOT_KEYS[1]}', got {e!r}")
        A.append(_pose(path, i, ROBOT_KEYS[0], e[ROBOT_KEYS[0]]))
        C.append(_pose(path, i, ROBOT_KEYS[1], e[ROBOT_KEYS[1]]))
        name = str(e.get("name", f"#{i}"))
        if name in names:
            raise CalibrationError(f"{path}: {KEY}[{i}] has the name '{name}' of {KEY}[{names.index(name)}]: "
                                   "the hint names a pose, so each name must be its own")
        names.append(name)
    return CandidatePoses(np.array(A), np.array(C), tuple(names))


def candidate_poses_of(settings: Settings) -> CandidatePoses | None:
    """The poses of `settings.candidate_poses_file`, None when it is ''."""
    path = settings.candidate_poses_file
    return read_candidate_poses(path) if path else None


def write_candidate_poses(path: str | os.PathLike[str], A: np.ndarray, C: np.ndarray,
                          names: Sequence[str] | None = None) -> None:
    """Write poses A, C (k, 4, 4) as a candidate poses file (atomically)."""
    entries = []
    for i in range(A.shape[0]):
        e: dict[str, Any] = {"name": names[i] if names is not None else f"p{i}"}
        for key, T in zip(ROBOT_KEYS, (A[i], C[i])):
            p, q = pq_from_pose(T)
            e[key] = [float(x) for x in np.r_[p, q]]
        entries.append(e)
    text = ("# axbycz_calib candidate poses: [x, y, z, qx, qy, qz, qw], metres, quaternion x, y, z, w\n"
            "# sensor_robot: A = T_sensorbase_hand, marker_robot: C = T_markerbase_flange\n"
            + yaml.safe_dump({KEY: entries}, sort_keys=False, default_flow_style=None))
    write_text_atomic(path, text)
