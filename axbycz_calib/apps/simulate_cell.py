"""The cell of ``axbycz_simulate --marker-robots N``: its truth file, and its live mode.

Owns `write_cell_truth` (the simulation truth as a cell result: one section per marker
robot) and `run_live_cell` (``--live --marker-robots N``): every robot's streams of
`sim.cell_streams` (A on today's topic, each robot's flange and tracker topics) published
with rclpy as PoseStamped in one merged time order (with ``--tf``: every arm as a
robot_state_publisher tree on /tf, the fixed links on /tf_static first,
`sim.cell_streams.cell_tf_payloads`), paced by time.monotonic against
absolute due times at ``--rate`` x real time (stamps: simulated time starting at the wall
clock, as `simulate_live`'s), after ``--wait-subscribers`` subscribers matched on every
topic; with ``--record`` (or ``--out``) the published bytes are also written to a bag, at
their simulated log times (as a recorder on simulated time would: at ``--rate`` > 1 the
wall clock would drift from the stamps, which a replay takes for damage).
One pass; no ``--loop`` or ``--clock`` here.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from axbycz_calib.apps.simulate_args import PROG, check_outputs, say, truth_target
from axbycz_calib.apps.simulate_live import Stop, wait_for_subscribers
from axbycz_calib.core.errors import UsageError
from axbycz_calib.io.bag_writer import BagWriter, _qos_static
from axbycz_calib.io.cdr import POSE_STAMPED, TF_MESSAGE
from axbycz_calib.io.cell_result import CellRecord, write_cell_result
from axbycz_calib.io.result import from_transforms
from axbycz_calib.sim.cell_streams import CellRobot, cell_static_message, cell_streams, encode_cell
from axbycz_calib.sim.settings import StreamSettings

__all__ = ["write_cell_truth", "run_live_cell"]


def write_cell_truth(path: Path, settings: StreamSettings, robots: Sequence[CellRobot], bag: str | None) -> None:
    """The simulation truth of the cell as a cell result file (`io.cell_result`)."""
    X = np.asarray(settings.truth[0], dtype=float)
    inputs = [str(bag)] if bag else []
    record = CellRecord([r.name for r in robots], {
        r.name: from_transforms(X, r.Y, r.Z, {**settings.frames, **r.frames}, source="simulation truth",
                                input_bags=inputs)
        for r in robots}, source="simulation truth")
    write_cell_result(path, record)


def run_live_cell(args: argparse.Namespace, settings: StreamSettings) -> int:
    """Publish the cell's streams live; see the module docstring."""
    if args.loop or args.clock:
        raise UsageError("--live --marker-robots: one pass (no --loop or --clock)")
    stop = Stop()
    record = args.record or args.out
    truth = truth_target(args, record)
    check_outputs(args, record, truth)
    plans, robots, streams = cell_streams(settings, args.marker_robots, args.out_of_view)
    topics = ["/tf"] * len(streams) if args.tf else [topic for topic, _, _ in streams]
    trees = (plans, robots) if args.tf else None

    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("axbycz_simulator")
    recorder = None
    try:
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=args.qos_depth,
            reliability=(ReliabilityPolicy.RELIABLE if args.qos_reliability == "reliable"
                         else ReliabilityPolicy.BEST_EFFORT),
            durability=DurabilityPolicy.VOLATILE)
        static_pub = None
        if args.tf:  # every arm's tree on /tf (sim.cell_streams.cell_tf_payloads), the fixed links latched
            from tf2_msgs.msg import TFMessage

            tf_pub = node.create_publisher(TFMessage, "/tf", qos)
            pubs = [tf_pub] * len(streams)
            static_pub = node.create_publisher(TFMessage, "/tf_static", QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL))
            waited = [("/tf", tf_pub), ("/tf_static", static_pub)]
        else:
            pubs = [node.create_publisher(PoseStamped, t, qos) for t in topics]
            waited = list(zip(topics, pubs))
        if not wait_for_subscribers(args, stop, waited):
            return 1
        lead = 0.2  # s: the encoding happens before the first due time
        if args.tf:  # six joints per tick take longer: timed once, or the first second goes out in one burst
            t_enc = time.monotonic()
            encode_cell(streams, 0, trees)
            lead += 1.5 * (time.monotonic() - t_enc)
        start_ns = time.time_ns() + int(lead * 1e9)
        t0 = time.monotonic() + lead
        payloads, log_ns, sid, idx = encode_cell(streams, start_ns, trees)
        if record:
            recorder = BagWriter(record, args.storage, overwrite=args.force)
            conns = [recorder.connection(t, TF_MESSAGE if args.tf else POSE_STAMPED) for t in topics]
        if static_pub is not None:
            # The fixed links first, acknowledged before the first /tf, as a cell's
            # robot_state_publisher has them out long before anyone calibrates.
            static = cell_static_message(plans, robots, start_ns)
            static_pub.publish(static)
            with contextlib.suppress(Exception):  # best effort, as for the linger below
                static_pub.wait_for_all_acked(Duration(seconds=2.0))
            if recorder is not None:
                recorder.write(recorder.connection("/tf_static", TF_MESSAGE, qos=_qos_static()), start_ns - 1,
                               static)
        if truth is not None:
            write_cell_truth(truth, settings, robots, record)
        n_msgs = int(log_ns.size)
        say(args, f"live: {n_msgs} messages of {len(robots)} marker robots over {plans[0].duration:.1f} s of "
                  f"simulated time at {args.rate:g}x; topics {', '.join(dict.fromkeys(topics))}; "
                  f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}")
        due = log_ns.astype(np.float64) / (1e9 * args.rate)
        sid_l, idx_l = sid.tolist(), idx.tolist()
        i = 0
        while i < n_msgs and not stop:
            now = time.monotonic() - t0
            if due[i] > now:
                stop.sleep(min(due[i] - now, 0.05))
                continue
            j = int(np.searchsorted(due, now, side="right"))
            for m in range(i, j):
                raw = payloads[sid_l[m]][idx_l[m]].tobytes()
                pubs[sid_l[m]].publish(raw)
                if recorder is not None:
                    recorder.write(conns[sid_l[m]], start_ns + int(log_ns[m]), raw)
            i = j
        if not stop:
            for pb in pubs:
                with contextlib.suppress(Exception):  # best effort
                    pb.wait_for_all_acked(Duration(seconds=args.linger))
        if recorder is not None:
            recorder.close()
            recorder = None
        why = " (interrupted)" if stop else ""
        print(f"{PROG}: published {i} of {n_msgs} messages of {len(robots)} marker robots{why}"
              + (f"; recorded to {record}" if record else ""), flush=True)
        return 0
    finally:
        if recorder is not None:  # interrupted or failed mid-way: keep what was published
            recorder.close_or_abort()
        node.destroy_node()
        rclpy.try_shutdown()
