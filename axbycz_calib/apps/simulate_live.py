"""Live mode of ``axbycz_simulate`` (``--live``): publishing the simulated streams over ROS 2
with rclpy (imported only here, only in live mode) in real time or ``--rate`` times faster,
optionally recording exactly the published bytes to a bag (``--record``).

Time in live mode: stamps are simulated time, which starts at the wall clock and runs
``--rate`` times faster than it (at --rate 1 stamps are the wall clock); durations,
speeds and the tracker time offset keep their meaning in stamp time, so a capture policy
tuned in seconds works at any rate. ``--clock`` also publishes /clock with that time for
nodes run with use_sim_time. Publication is paced by time.monotonic against absolute
due times, so there is no drift however long it runs.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np

from axbycz_calib.apps.simulate_args import PROG, check_outputs, say, truth_target
from axbycz_calib.io.bag_writer import BagWriter, _qos_static
from axbycz_calib.io.cdr import TF_MESSAGE
from axbycz_calib.sim.recording import serialize_streams
from axbycz_calib.sim.settings import STREAMS, StreamSettings
from axbycz_calib.sim.streams import generate, merge_order
from axbycz_calib.sim.tf_tree import static_message
from axbycz_calib.sim.truth import write_truth

__all__ = ["run_live", "wait_for_subscribers", "Stop"]


class Stop:
    """SIGINT / SIGTERM set a flag; the publishing loop checks it and finishes cleanly."""

    def __init__(self) -> None:
        self.signal: int | None = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: Any) -> None:
        self.signal = signum

    def __bool__(self) -> bool:
        return self.signal is not None

    def sleep(self, seconds: float) -> None:
        if seconds > 0 and self.signal is None:
            time.sleep(seconds)


def wait_for_subscribers(args: argparse.Namespace, stop: Stop, publishers: list[tuple[str, Any]]) -> bool:
    """With ``--wait-subscribers N``: until every (topic, publisher) has N subscribers; False
    (said in one line) after ``--wait-timeout``."""
    if args.wait_subscribers <= 0:
        return True
    deadline = time.monotonic() + args.wait_timeout
    while not stop:
        missing = sorted({t for t, pb in publishers if pb.get_subscription_count() < args.wait_subscribers})
        if not missing:
            break
        if time.monotonic() > deadline:
            print(f"{PROG}: error: no {args.wait_subscribers} subscriber(s) on "
                  f"{', '.join(missing)} after {args.wait_timeout:g} s "
                  f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})", file=sys.stderr)
            return False
        stop.sleep(0.05)
    # The publisher has matched; let the subscribers' side of discovery finish too, or the
    # first messages (the first dwell: the stream starts still) are lost and a live node's
    # first sample differs from the recording's replay (seen once in CI with 0.2 s).
    stop.sleep(1.0)
    return True


def run_live(args: argparse.Namespace, settings: StreamSettings) -> int:
    """Publish the streams with rclpy at ``--rate`` x real time; see the module docstring."""
    stop = Stop()  # before rclpy: Ctrl-C during start-up is clean too
    record = args.record or args.out
    truth = truth_target(args, record)
    check_outputs(args, record, truth)

    plan, streams, counts = generate(settings)
    log_ns, sid, idx = merge_order(streams)
    n_msgs = int(log_ns.size)
    due = log_ns.astype(np.float64) / (1e9 * args.rate)  # wall seconds after the start
    sid_l, idx_l = sid.tolist(), idx.tolist()
    period_sim_ns = int(round(plan.duration * 1e9)) + int(round(1.0 * 1e9))  # 1 s pause between loops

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
        if args.tf:  # the trees of sim.tf_tree, all three streams on /tf
            from tf2_msgs.msg import TFMessage

            tf_pub = node.create_publisher(TFMessage, "/tf", qos)
            pubs = [tf_pub] * len(STREAMS)
            static_pub = node.create_publisher(TFMessage, "/tf_static", QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL))
            topic_names = dict.fromkeys(STREAMS, "/tf")
        else:
            from geometry_msgs.msg import PointStamped

            pubs = [node.create_publisher(PointStamped if settings.msgtype(k).endswith("PointStamped") else PoseStamped,
                                          settings.topics[k], qos) for k in STREAMS]
            topic_names = dict(settings.topics)
        clock_pub = None
        if args.clock:
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, "/clock", 10)

        waited = [(topic_names[k], pb) for k, pb in zip(STREAMS, pubs)]
        if args.tf:
            waited.append(("/tf_static", static_pub))
        if not wait_for_subscribers(args, stop, waited):
            return 1

        if record:
            recorder = BagWriter(record, args.storage, overwrite=args.force)
            if args.tf:
                rec_conns = [recorder.connection("/tf", TF_MESSAGE)] * len(STREAMS)
            else:
                rec_conns = [recorder.connection(settings.topics[k], settings.msgtype(k)) for k in STREAMS]

        lead = 0.1  # s: serialization happens before the first due time
        if args.tf:
            # The trees take far longer to serialize (six joints per tick): time it once, or
            # the first second is published in one burst, past a subscriber's history.
            t_ser = time.monotonic()
            serialize_streams(streams, settings, 0, plan)
            lead += 1.5 * (time.monotonic() - t_ser)
        start_epoch_ns = time.time_ns() + int(lead * 1e9)
        t0 = time.monotonic() + lead
        plan.settings = replace(settings, start_time=start_epoch_ns / 1e9)  # the truth file's clock
        if truth is not None:
            write_truth(truth, plan, {"mode": "live", "rate": args.rate, "loop": bool(args.loop),
                                      "start_time_ns": start_epoch_ns,
                                      "messages_per_pass": {k: len(streams[k]) for k in STREAMS},
                                      "tracker_lost_dropout": counts["lost_dropout"],
                                      "tracker_lost_out_of_view": counts["lost_out_of_view"],
                                      "record": str(record) if record else None},
                        source_bag=str(record) if record else None)
        say(args, f"live: {n_msgs} messages per pass over {plan.duration:.1f} s of simulated time "
                   f"at {args.rate:g}x ({plan.duration / args.rate:.1f} s wall), {plan.n} configurations; "
                   f"topics {', '.join(sorted(set(topic_names.values())))}; "
                   f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}")

        published = 0
        late = np.zeros(n_msgs)
        first_pub = [math.inf] * 3
        last_pub = [0.0] * 3
        count_pub = [0] * 3
        passes = 0
        clock_step_ns = 10_000_000  # 100 Hz of simulated time
        pass_wall = period_sim_ns / 1e9 / args.rate
        clock_msg = None
        if clock_pub is not None:
            from rosgraph_msgs.msg import Clock

            clock_msg = Clock()
        next_clock = 0  # ns of simulated time since start_epoch_ns

        def clock_tick(now_wall: float) -> float:
            """Publish /clock when due; returns the wall seconds until the next tick."""
            nonlocal next_clock
            if clock_pub is None:
                return math.inf
            sim_ns = int((now_wall - t0) * args.rate * 1e9)
            if sim_ns >= next_clock:
                clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(start_epoch_ns + sim_ns, 1_000_000_000)
                clock_pub.publish(clock_msg)
                next_clock = (sim_ns // clock_step_ns + 1) * clock_step_ns
            return max(t0 + next_clock / 1e9 / args.rate - now_wall, 0.0)

        while not stop:
            start_ns = start_epoch_ns + passes * period_sim_ns
            t_pass = t0 + passes * pass_wall
            data = serialize_streams(streams, settings, start_ns, plan if args.tf else None)
            if args.tf and passes == 0:
                # The fixed links first, acknowledged before the first /tf, as a cell's
                # robot_state_publisher has them out long before anyone calibrates.
                static = static_message(settings, start_ns)
                static_pub.publish(static)
                with contextlib.suppress(Exception):  # best effort, as for the linger below
                    static_pub.wait_for_all_acked(Duration(seconds=2.0))
                if recorder is not None:
                    recorder.write(recorder.connection("/tf_static", TF_MESSAGE, qos=_qos_static()),
                                   time.time_ns(), static)
            sizes = [len(data[i]) // max(len(streams[k]), 1) for i, k in enumerate(STREAMS)]
            i = 0
            while i < n_msgs and not stop:
                mono = time.monotonic()
                to_clock = clock_tick(mono)
                now = mono - t_pass
                if due[i] > now:
                    stop.sleep(min(due[i] - now, to_clock, 0.05))
                    continue
                j = int(np.searchsorted(due, now, side="right"))
                for m in range(i, j):
                    si, ix = sid_l[m], idx_l[m]
                    sz = sizes[si]
                    raw = data[si][ix * sz:(ix + 1) * sz]
                    pubs[si].publish(raw)
                    if passes == 0:
                        tp = time.monotonic() - t_pass
                        late[m] = tp - due[m]
                        first_pub[si] = min(first_pub[si], tp)
                        last_pub[si] = tp
                        count_pub[si] += 1
                    if recorder is not None:
                        recorder.write(rec_conns[si], time.time_ns(), raw)
                published += j - i
                i = j
            passes += 1
            if not args.loop:
                break
            # The pause before the next pass (stamps keep increasing; /clock keeps ticking).
            while not stop:
                mono = time.monotonic()
                left = t0 + passes * pass_wall - mono
                if left <= 0:
                    break
                stop.sleep(min(left, clock_tick(mono), 0.05))

        if not stop:
            for pb in pubs:
                with contextlib.suppress(Exception):  # best effort: the publisher may not support it
                    pb.wait_for_all_acked(Duration(seconds=args.linger))
        if recorder is not None:
            recorder.close()
            recorder = None
        n_first = min(published, n_msgs)
        lat = late[:n_first] * 1000.0
        rates = []
        for key, si in (("A", 0), ("C", 2), ("B", 1)):
            span = last_pub[si] - first_pub[si]
            hz = (count_pub[si] - 1) / span if count_pub[si] > 1 and span > 0 else float("nan")
            rates.append(f"{settings.topics[key] if not args.tf else key + ' /tf'} {hz:.1f} Hz")  # first pass
        why = " (interrupted)" if stop else ""
        print(f"{PROG}: published {published} messages in {passes} pass(es){why}; "
              f"publish lateness mean {lat.mean() if lat.size else 0:.2f} ms, "
              f"p99 {np.percentile(lat, 99) if lat.size else 0:.2f} ms, "
              f"max {lat.max() if lat.size else 0:.2f} ms; wall rates {', '.join(rates)}"
              + (f"; recorded to {record}" if record else ""), flush=True)
        return 0
    finally:
        if recorder is not None:  # interrupted or failed mid-way: keep what was published
            recorder.close_or_abort()
        node.destroy_node()
        rclpy.try_shutdown()
