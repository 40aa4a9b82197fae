#!/usr/bin/env python3
"""Micro-benchmark of the data path's per-message cost (prints, asserts nothing).

Builds N PoseStamped messages (default 300 000: robots A and C at 250 Hz, tracker B at
60 Hz, dwell-and-move motion) with the rosbags typestore, CDR-serializes them in memory,
then times, on the same messages in the same run:

1. rosbags' own ``deserialize_cdr`` alone (the floor any replay pays per message);
2. deserialize + ``Pipeline.add_msg`` (what the replay does);
3. deserialize + ``pose_input_from_msg`` + ``Pipeline.add_pose`` (the PoseInput route);
4. ``Pipeline.add_pose`` alone, on the PoseInputs of 3 built beforehand (the intake's own
   rate; ``--mode manual`` captures nothing: checks, synchronizer and capture policy only);

streaming (nothing kept but 4's inputs), in CPU time of this process, and prints msgs/s and
what the pipeline adds on top of deserialization. Only the public API is used, so it times
another checkout as well (``cd /tmp && PYTHONPATH=/that/checkout python
/that/checkout/tools/bench_pipeline.py``: the line ``package:`` says which one ran).
Reading the bag file (AnyReader) costs extra on top of 1, so the real relative overhead of
a replay is smaller than printed here. Usage:
``python tools/bench_pipeline.py [--messages N] [--mode auto|continuous|manual] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

import axbycz_calib
from axbycz_calib.data.msgs import pose_input_from_msg
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline


def _messages(n: int):
    """(stream, serialized CDR) in time order, about n of them, plus the typestore."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    PoseStamped = T["geometry_msgs/msg/PoseStamped"]
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Pose, Point, Quat = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    duration = n / (250.0 + 250.0 + 60.0)
    rng = np.random.default_rng(0)
    out = []
    for name, rate, frame in (("A", 250.0, "sensor_base"), ("C", 250.0, "marker_base"), ("B", 60.0, "tracker")):
        t = np.arange(0.0, duration, 1.0 / rate)
        # 3 s dwell, 1.5 s smooth move between random configurations.
        k = (t // 4.5).astype(int)
        s = np.clip((t - 4.5 * k - 3.0) / 1.5, 0.0, 1.0)
        s = 0.5 - 0.5 * np.cos(np.pi * s)
        nconf = int(k.max()) + 2
        rv = rng.normal(0.0, 1.0, (nconf, 3))
        tr = rng.uniform(-0.5, 0.5, (nconf, 3))
        r = Rotation.from_rotvec(rv[k] * (1 - s)[:, None] + rv[k + 1] * s[:, None])
        q = r.as_quat()
        p = tr[k] * (1 - s)[:, None] + tr[k + 1] * s[:, None] + rng.normal(0.0, 1e-4, (len(t), 3))
        for j in range(len(t)):
            sec = int(math.floor(t[j] + 1_700_000_000.0))
            nsec = int(round((t[j] % 1.0) * 1e9)) % 1_000_000_000
            msg = PoseStamped(
                header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame),
                pose=Pose(
                    position=Point(x=float(p[j, 0]), y=float(p[j, 1]), z=float(p[j, 2])),
                    orientation=Quat(x=float(q[j, 0]), y=float(q[j, 1]), z=float(q[j, 2]), w=float(q[j, 3])),
                ),
            )
            out.append((t[j], name, bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))))
    out.sort(key=lambda m: m[0])
    return [(name, raw) for _, name, raw in out], ts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=300_000)
    ap.add_argument("--mode", default="auto", choices=("auto", "continuous", "manual"))
    ap.add_argument("--repeat", type=int, default=3, help="best of R runs of each timing")
    args = ap.parse_args()

    t0 = time.perf_counter()
    raws, ts = _messages(args.messages)
    n = len(raws)
    print(f"built {n} serialized PoseStamped messages in {time.perf_counter() - t0:.1f} s; "
          f"package: {os.path.dirname(os.path.dirname(axbycz_calib.__file__))}")
    typename = "geometry_msgs/msg/PoseStamped"
    settings = Settings.from_params({"capture_mode": args.mode, "samples_file": ""})

    des = ts.deserialize_cdr
    clock = time.process_time  # CPU time of this process: the machine may be shared

    # Streaming, as a replay does: nothing is kept, so the garbage collector stays idle.
    def t_deser():
        t = clock()
        for _name, raw in raws:
            des(raw, typename)
        return clock() - t, None

    def t_add_msg():
        pl = Pipeline(settings)
        add = pl.add_msg
        t = clock()
        for name, raw in raws:
            add(name, des(raw, typename))
        return clock() - t, pl

    def t_add_pose():
        pl = Pipeline(settings)
        add = pl.add_pose
        t = clock()
        for name, raw in raws:
            add(name, pose_input_from_msg(des(raw, typename)))
        return clock() - t, pl

    best_d = min(t_deser()[0] for _ in range(args.repeat))
    best_m, pl = min((t_add_msg() for _ in range(args.repeat)), key=lambda x: x[0])
    best_p, _ = min((t_add_pose() for _ in range(args.repeat)), key=lambda x: x[0])
    inputs = [(name, pose_input_from_msg(des(raw, typename))) for name, raw in raws]

    def t_pose_only():
        pl = Pipeline(settings)
        add = pl.add_pose
        t = clock()
        for name, pose in inputs:
            add(name, pose)
        return clock() - t

    best_o = min(t_pose_only() for _ in range(args.repeat))
    c = pl.counters()
    dm, dp = best_m - best_d, best_p - best_d
    print(f"rosbags deserialize_cdr                      : {n / best_d:9.0f} msg/s  ({best_d / n * 1e6:.2f} us/msg)")
    print(f"deserialize + Pipeline.add_msg               : {n / best_m:9.0f} msg/s  ({best_m / n * 1e6:.2f} us/msg)"
          f"  pipeline adds {dm / n * 1e6:.2f} us/msg = +{100 * dm / best_d:.0f}%")
    print(f"deserialize + pose_input_from_msg + add_pose : {n / best_p:9.0f} msg/s  ({best_p / n * 1e6:.2f} us/msg)"
          f"  pipeline adds {dp / n * 1e6:.2f} us/msg = +{100 * dp / best_d:.0f}%")
    print(f"Pipeline.add_pose alone (ready PoseInputs)    : {n / best_o:9.0f} msg/s  ({best_o / n * 1e6:.2f} us/msg)")
    print(f"(CPU time, best of {args.repeat}; mode {args.mode}: {c['triplets.formed']} triplets, "
          f"{c['samples.captured']} samples captured, "
          f"{sum(v for k, v in c.items() if k.startswith('dropped.'))} poses dropped)")


if __name__ == "__main__":
    main()
