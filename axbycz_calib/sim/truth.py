"""The simulator's ground-truth file: X, Y, Z in the result schema (`io.result`, source
"simulation truth"), with the simulator settings, the stream counts and, per
configuration, its dwell window and the true A, B, C in ``extra``; and reading X, Y, Z
back from such a file (or any result file).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.core.lie import pq_from_pose
from axbycz_calib.core.residuals import b_from
from axbycz_calib.io import result
from axbycz_calib.sim.puma import puma560_fk
from axbycz_calib.sim.settings import STREAMS, StreamSettings
from axbycz_calib.sim.streams import Plan

__all__ = [
    "MAX_CONFIG_RECORDS",
    "truth_path_for",
    "settings_dict",
    "truth_record",
    "write_truth",
    "load_truth",
]

#: Per-configuration records are written up to this many configurations (YAML size).
MAX_CONFIG_RECORDS = 1000


def truth_path_for(bag: str | os.PathLike[str]) -> Path:
    """``sim.mcap`` -> ``sim_truth.yaml`` (beside the bag; a directory bag ``sim/`` ->
    ``sim_truth.yaml``)."""
    p = Path(bag)
    stem = p.stem if p.suffix.lower() in (".mcap", ".db3") else p.name
    return p.with_name(f"{stem}_truth.yaml")


def _pq(T: np.ndarray) -> list[list[float]]:
    p, q = pq_from_pose(T)
    return np.concatenate([p, q], axis=-1).tolist()


def settings_dict(s: StreamSettings, seed: int) -> dict[str, Any]:
    """The simulator settings in file units (the names say them)."""
    lv = s.noise
    noise: dict[str, Any] = {"level": (lv.name or "custom") if lv else "none",
                             "distribution": "gaussian" if s.gaussian else "uniform (Table II)"}
    if lv is not None:
        noise["amplitude"] = {k: {"rotation_deg": math.degrees(r), "translation_mm": t * 1000}
                              for k, r, t in (("A", lv.rot_a, lv.trans_a), ("B", lv.rot_b, lv.trans_b),
                                              ("C", lv.rot_c, lv.trans_c))}
        # Per-axis 1-sigma (simulate.noise_model): amplitude / 3 for both distributions.
        noise["sigma_per_axis"] = {k: {"rotation_deg": math.degrees(r) / 3, "translation_mm": t * 1000 / 3}
                                   for k, r, t in (("A", lv.rot_a, lv.trans_a), ("B", lv.rot_b, lv.trans_b),
                                                   ("C", lv.rot_c, lv.trans_c))}
    return {
        "seed": int(seed),
        "configurations": int(s.configurations),
        "robot_rate_hz": s.robot_rate,
        "tracker_rate_hz": s.tracker_rate,
        "move_time_s": s.move_time,
        "max_joint_speed_deg_s": math.degrees(s.max_joint_speed),
        "settle_time_s": s.settle_time,
        "dwell_time_s": s.dwell_time,
        "settle_amplitude_deg": math.degrees(s.settle_amplitude),
        "settle_frequency_hz": s.settle_frequency,
        "noise": noise,
        "jitter_per_axis": {
            "robot_rotation_deg": math.degrees(s.robot_jitter_rot),
            "robot_translation_mm": s.robot_jitter_trans * 1000,
            "tracker_rotation_deg": math.degrees(s.tracker_jitter_rot),
            "tracker_translation_mm": s.tracker_jitter_trans * 1000,
        },
        "dropout": s.dropout,
        "dropout_burst_s": s.dropout_burst,
        "outliers": s.outliers,
        "spikes": s.spikes,
        "time_offset_s": s.time_offset,
        "scenario": s.scenario,
        "stamp_jitter_s": s.stamp_jitter,
        "start_time_s": s.start_time,
        "view": asdict(s.view),
        "topics": {k: s.topics[k] for k in STREAMS},
        "frame_ids": {k: s.frame_id(k) for k in STREAMS},
        "max_messages": s.max_messages,
    }


def truth_record(plan: Plan, summary: Mapping[str, Any] | None = None, source_bag: str | None = None):
    """The ground truth as a ``result.ResultRecord`` (source "simulation truth"): X, Y, Z
    with the configured frames, and in ``extra`` the simulator settings, the stream counts
    and, per configuration, its dwell window and the true A, B, C ([x, y, z, qx, qy, qz, qw],
    m) there, plus whether it is a gross outlier."""
    s = plan.settings
    X, Y, Z = (np.asarray(T, dtype=float) for T in s.truth)
    extra: dict[str, Any] = {"simulator": settings_dict(s, plan.seed)}
    if summary is not None:
        extra["streams"] = dict(summary)
    n = plan.n
    if n <= MAX_CONFIG_RECORDS:
        A = puma560_fk(plan.q["A"])
        C = puma560_fk(plan.q["C"])
        B = b_from(A, C, X, Y, Z)
        d0, d1 = plan.dwell_window(np.arange(n))
        extra["configurations"] = {
            "fields": "index, dwell [start, end] s since start_time, outlier, A_true, B_true, C_true "
                      "as [x, y, z, qx, qy, qz, qw] (m), q_sensor, q_marker (rad)",
            "dwell": np.stack([d0, d1], axis=1).tolist(),
            "outlier": plan.outlier.tolist(),
            "A_true": _pq(A),
            "B_true": _pq(B),
            "C_true": _pq(C),
            "q_sensor": plan.q["A"].tolist(),
            "q_marker": plan.q["C"].tolist(),
        }
    return result.from_transforms(X, Y, Z, dict(s.frames), source="simulation truth",
                                  input_bags=[source_bag] if source_bag else [], extra=extra)


def write_truth(path: str | os.PathLike[str], plan: Plan, summary: Mapping[str, Any] | None = None,
                source_bag: str | None = None) -> Path:
    """Write the ground-truth YAML (atomic, via ``result.write_result``)."""
    return result.write_result(path, truth_record(plan, summary, source_bag))


def load_truth(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """X, Y, Z (4x4, m) of a result-schema YAML or JSON file (a truth file this module
    wrote, or any calibration result); InputError naming the file otherwise."""
    rec = result.read_result(path)
    return tuple(rec.transforms[k].matrix.copy() for k in ("X", "Y", "Z"))  # type: ignore[return-value]
