#!/usr/bin/env python3
"""Intake micro-benchmark: `Pipeline.add_pose` alone on ready-made PoseInputs (prints, asserts nothing).

N poses (default 300 000: robots A and C at 250 Hz, tracker B at 60 Hz, 3 s dwell and 1.5 s
smooth move between random configurations, as tools/bench_pipeline.py), built once as
`msgs.PoseInput` tuples, then fed to a fresh Pipeline R times; prints the best CPU time
of this process as poses/s and us/pose, and what the pipeline made of them. Only the
public API is used, so the same script times another checkout of the package
(``PYTHONPATH=/that/checkout python tools/bench_add_pose.py``).

    python tools/bench_add_pose.py [--messages N] [--mode auto|continuous|manual] [--repeat R]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

import axbycz_calib
from axbycz_calib.data.msgs import PoseInput
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline


def poses(n: int) -> list[tuple[str, PoseInput]]:
    """(stream, PoseInput) in stamp order, about n of them."""
    duration = n / (250.0 + 250.0 + 60.0)
    rng = np.random.default_rng(0)
    out: list[tuple[float, str, PoseInput]] = []
    for name, rate, frame in (("A", 250.0, "sensor_base"), ("C", 250.0, "marker_base"), ("B", 60.0, "tracker")):
        t = np.arange(0.0, duration, 1.0 / rate)
        k = (t // 4.5).astype(int)
        s = np.clip((t - 4.5 * k - 3.0) / 1.5, 0.0, 1.0)
        s = 0.5 - 0.5 * np.cos(np.pi * s)
        nconf = int(k.max()) + 2
        rv = rng.normal(0.0, 1.0, (nconf, 3))
        tr = rng.uniform(-0.5, 0.5, (nconf, 3))
        q = Rotation.from_rotvec(rv[k] * (1 - s)[:, None] + rv[k + 1] * s[:, None]).as_quat()
        p = tr[k] * (1 - s)[:, None] + tr[k + 1] * s[:, None] + rng.normal(0.0, 1e-4, (len(t), 3))
        stamps = (t + 1_700_000_000.0).tolist()
        for j, (pj, qj) in enumerate(zip(p.tolist(), q.tolist())):
            out.append((stamps[j], name, PoseInput(stamps[j], frame, tuple(pj), tuple(qj))))
    out.sort(key=lambda m: m[0])
    return [(name, pose) for _, name, pose in out]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=300_000)
    ap.add_argument("--mode", default="auto", choices=("auto", "continuous", "manual"),
                    help="manual captures nothing: the intake alone (checks, sync, capture policy)")
    ap.add_argument("--repeat", type=int, default=5, help="best of R runs")
    args = ap.parse_args()
    rows = poses(args.messages)
    settings = Settings.from_params({"capture_mode": args.mode, "samples_file": "", "max_samples": 1_000_000})
    best, pl = float("inf"), None
    for _ in range(args.repeat):
        p = Pipeline(settings)
        add = p.add_pose
        t = time.process_time()
        for name, pose in rows:
            add(name, pose)
        dt = time.process_time() - t
        if dt < best:
            best, pl = dt, p
    assert pl is not None
    c = pl.counters()
    n = len(rows)
    print(f"Pipeline.add_pose ({axbycz_calib.__file__.rsplit('/', 2)[0]}): {n / best:9.0f} poses/s "
          f"({best / n * 1e6:.3f} us/pose, CPU, best of {args.repeat}; mode {args.mode}: "
          f"{c['triplets.formed']} triplets, {c['samples.captured']} samples)")


if __name__ == "__main__":
    main()
