"""Test-only helpers for the node tests over real DDS: dwell plans of pose streams and the
publisher process that plays them, and `start_node` writing the test's params file. The
node process, the service client and the latched-topic listener are the package's own
(`axbycz_calib.ros.client`: Proc, RosClient), shared with the demo and the benchmark.

Also a script: ``python test/ros_helpers.py publish PLAN.npz`` is the publisher process. A
plan is an .npz of messages in publication order (see `write_plan`); it is paced by
time.monotonic against absolute due times.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.core.lie import pose_from_pq, pq_from_pose
from axbycz_calib.data.params import write_params_file
from axbycz_calib.ros import client
from axbycz_calib.ros.client import Proc, RosClient, diagnostics_values, latched_qos
from axbycz_calib.sim import settings as sim_settings

__all__ = ["Proc", "RosClient", "diagnostics_values", "latched_qos", "FAST_CAPTURE", "Plan", "dwell_plan",
           "pose7", "start_node", "start_publisher", "matrix_of"]

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
STREAMS = ("A", "B", "C")
DEFAULT_TOPICS = dict(sim_settings.DEFAULT_TOPICS)  # the node's parameter defaults


#: Pipeline settings that make a test dwell short: still 0.15 s after a jump, capture after
#: 0.3 s of stillness (stamp time).
FAST_CAPTURE = {
    "velocity_window": 0.1,
    "settle_time": 0.3,
    "min_rotation_deg": 5.0,
    "min_translation_mm": 20.0,
}


# --------------------------------------------------------------------------- plans

@dataclass
class Plan:
    """Messages in publication order. wall: due time (s from start); stream: 0 A, 1 B, 2 C;
    stamp: header stamp (s, float64); frame: index into frames; pose: (n, 7) x y z qx qy qz qw."""

    wall: np.ndarray
    stream: np.ndarray
    stamp: np.ndarray
    frame: np.ndarray
    pose: np.ndarray
    frames: list[str]
    topics: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_TOPICS))

    def __len__(self) -> int:
        return int(self.wall.shape[0])

    def concat(self, other: Plan, gap: float = 0.0) -> Plan:
        """This plan followed by `other` (its wall times shifted to start `gap` after ours)."""
        frames = list(self.frames)
        remap = []
        for f in other.frames:
            if f not in frames:
                frames.append(f)
            remap.append(frames.index(f))
        start = (self.wall[-1] if len(self) else 0.0) + gap
        return Plan(
            np.concatenate([self.wall, other.wall + start]),
            np.concatenate([self.stream, other.stream]),
            np.concatenate([self.stamp, other.stamp]),
            np.concatenate([self.frame, np.asarray(remap, int)[other.frame]]),
            np.concatenate([self.pose, other.pose]),
            frames,
            dict(self.topics),
        )


def pose7(T: np.ndarray) -> np.ndarray:
    """(m, 4, 4) -> (m, 7) [x y z qx qy qz qw]."""
    p, q = pq_from_pose(np.asarray(T, float))
    return np.concatenate([p, q], axis=-1)


def dwell_plan(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    *,
    dwell: float = 0.6,
    robot_rate: float = 50.0,
    tracker_rate: float = 20.0,
    speedup: float = 4.0,
    t0: float = 1.7e9,
    frames: Sequence[str] = ("sensor_base", "tracker", "marker_base"),
) -> Plan:
    """Each configuration i held still for `dwell` s of stamp time: A_i and C_i at
    robot_rate, B_i at tracker_rate, then a jump to the next (no motion in between).
    Wall time runs `speedup` times slower than stamps."""
    A, B, C = (np.asarray(x, float) for x in (A, B, C))
    m = A.shape[0]
    nr = max(2, int(round(dwell * robot_rate)))
    nt = max(1, int(round(dwell * tracker_rate)))
    st, sm, pz = [], [], []
    P = {"A": pose7(A), "B": pose7(B), "C": pose7(C)}
    for i in range(m):
        base = t0 + i * dwell
        tr = base + np.arange(nr) / robot_rate
        # Tracker stamps inside the robot window, so they are bracketed by robot stamps.
        tt = base + (np.arange(nt) + 0.5) * (dwell / nt)
        for k, stamps in ((0, tr), (2, tr), (1, tt)):
            st.append(stamps)
            sm.append(np.full(stamps.shape, k))
            pz.append(np.repeat(P[STREAMS[k]][i : i + 1], stamps.shape[0], axis=0))
    stamp = np.concatenate(st)
    stream = np.concatenate(sm)
    pose = np.concatenate(pz)
    order = np.lexsort((stream, stamp))
    stamp, stream, pose = stamp[order], stream[order], pose[order]
    wall = (stamp - t0) / speedup
    frame = np.array([0, 1, 2])[stream]
    return Plan(wall, stream, stamp, frame, pose, list(frames))


def write_plan(path: Path, plan: Plan) -> Path:
    np.savez(
        path, wall=plan.wall, stream=plan.stream, stamp=plan.stamp, frame=plan.frame, pose=plan.pose,
        frames=np.array(plan.frames), topics=np.array([plan.topics[s] for s in STREAMS]),
    )
    return path


def read_plan(path: Path) -> Plan:
    d = np.load(path)
    return Plan(d["wall"], d["stream"], d["stamp"], d["frame"], d["pose"], [str(f) for f in d["frames"]],
                dict(zip(STREAMS, (str(t) for t in d["topics"]))))


# --------------------------------------------------------------------------- processes

def start_node(tmp: Path, params: dict[str, Any], env: dict[str, str] | None = None, *,
               name: str = "node", namespace: str | None = None, extra_args: Sequence[str] = ()) -> Proc:
    """The node as a subprocess (cwd tmp) with a params file written from `params`, in
    `namespace` when given (the params file then says '/**/axbycz_calibration:', which
    matches the node in any namespace)."""
    key = "/**/axbycz_calibration" if namespace else "axbycz_calibration"
    pfile = write_params_file(tmp / f"{name}_params.yaml", params, node=key)
    return client.start_node(pfile, tmp / f"{name}.log", env, cwd=tmp, namespace=namespace,
                             extra_args=extra_args, name=name)


def node_env() -> dict[str, str]:
    """The environment of a test's node and simulator: output unbuffered, DDS discovery on
    this machine only."""
    return dict(os.environ, PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")


def start_live_sim(tmp: Path, env: dict[str, str], *scenario: str) -> Proc:
    """`axbycz_simulate --live --clock` at 8x with the live tests' quick timing (robots 50 Hz,
    tracker 30 Hz, short moves, settles and dwells), recording tmp/live.mcap with
    tmp/truth.yaml and the node's tmp/node_params.yaml; `scenario`: its other flags."""
    return Proc([sys.executable, "-m", "axbycz_calib.apps.simulate", "--live", "--rate", "8", "--clock", *scenario,
                 "--robot-rate", "50", "--tracker-rate", "30", "--move-time", "0.6", "--max-joint-speed", "1000",
                 "--settle-time", "0.3", "--dwell-time", "1.2", "--record", str(tmp / "live.mcap"),
                 "--truth-out", str(tmp / "truth.yaml"), "--params", str(tmp / "node_params.yaml"),
                 "--wait-subscribers", "1", "--quiet"], tmp / "sim.log", env, cwd=tmp)


def spin_until_exit(rc: RosClient, proc: Proc, seconds: float) -> None:
    """Spin `rc` while `proc` runs (at most `seconds`); it must then exit 0."""
    end = time.monotonic() + seconds
    while proc.p.poll() is None and time.monotonic() < end:
        rc.spin(0.1)
    assert proc.wait(10) == 0, proc.log()


def diagnostics_until_exit(rc: RosClient, proc: Proc, seconds: float, out: dict) -> None:
    """`spin_until_exit` hearing /diagnostics, and 1 s more (the last samples through the
    node and one more report): out["diagnostics"] their key/values, out["levels"] their
    first status's level."""
    from diagnostic_msgs.msg import DiagnosticArray

    diags: list = []
    sub = rc.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 100)
    spin_until_exit(rc, proc, seconds)
    rc.spin(1.0)
    rc.node.destroy_subscription(sub)
    out["diagnostics"] = [diagnostics_values(a) for a in diags]
    out["levels"] = [a.status[0].level for a in diags if a.status]


def replay_offline(bag: Path, params: Path, samples: Path, output: Path, env: dict[str, str]) -> None:
    """`axbycz_offline` of `bag` with the node's `params` (a subprocess), writing `samples`
    and `output`; it must exit 0."""
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.offline", str(bag), "--quiet", "--params",
                        str(params), "--samples", str(samples), "--output", str(output)],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def start_publisher(tmp: Path, plan: Plan, env: dict[str, str] | None = None, *, name: str = "pub",
                    wait_subscribers: int = 1) -> Proc:
    path = write_plan(tmp / f"{name}_plan.npz", plan)
    args = [sys.executable, str(Path(__file__).resolve()), "publish", str(path),
            "--wait-subscribers", str(wait_subscribers)]
    return Proc(args, tmp / f"{name}.log", env, cwd=tmp)


def matrix_of(position: Any, orientation: Any) -> np.ndarray:
    """4x4 of a geometry_msgs position and orientation."""
    return pose_from_pq(np.array([position.x, position.y, position.z]),
                        np.array([orientation.x, orientation.y, orientation.z, orientation.w]))


# --------------------------------------------------------------------------- publisher process

def publish_main(argv: Sequence[str]) -> int:
    ap = argparse.ArgumentParser(prog="ros_helpers.py publish")
    ap.add_argument("plan")
    ap.add_argument("--wait-subscribers", type=int, default=1)
    ap.add_argument("--wait-timeout", type=float, default=30.0)
    ap.add_argument("--depth", type=int, default=20000)
    a = ap.parse_args(argv)
    plan = read_plan(Path(a.plan))

    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    rclpy.init()
    node = rclpy.create_node("axbycz_test_publisher")
    qos = QoSProfile(depth=a.depth, reliability=ReliabilityPolicy.RELIABLE)
    pubs = [node.create_publisher(PoseStamped, plan.topics[s], qos) for s in STREAMS]
    end = time.monotonic() + a.wait_timeout
    while any(p.get_subscription_count() < a.wait_subscribers for p in pubs):
        if time.monotonic() > end:
            print("publisher: no subscribers", flush=True)
            return 1
        time.sleep(0.05)
    msgs = []
    sec = np.floor(plan.stamp).astype(np.int64)
    nsec = np.round((plan.stamp - sec) * 1e9).astype(np.int64)
    carry = nsec >= 1_000_000_000
    sec[carry] += 1
    nsec[carry] -= 1_000_000_000
    for i in range(len(plan)):
        m = PoseStamped()
        m.header.stamp.sec = int(sec[i])
        m.header.stamp.nanosec = int(nsec[i])
        m.header.frame_id = plan.frames[int(plan.frame[i])]
        x, y, z, qx, qy, qz, qw = (float(v) for v in plan.pose[i])
        m.pose.position.x, m.pose.position.y, m.pose.position.z = x, y, z
        o = m.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        msgs.append(m)
    streams = plan.stream.tolist()
    wall = plan.wall.tolist()
    # The messages up to the first of every stream, at once; once the subscribers acknowledged
    # them (reliable) they have matched every writer, and the rest keeps pace with no repair
    # burst. "started" is then the plan's time zero (less those first few ms).
    first = max(streams.index(s) for s in set(streams)) + 1 if msgs else 0
    for i in range(first):
        pubs[streams[i]].publish(msgs[i])
    for s in set(streams):
        if not pubs[s].wait_for_all_acked(rclpy.duration.Duration(seconds=a.wait_timeout)):
            print(f"publisher: the first message on {plan.topics[s]} was not acknowledged", flush=True)
            return 1
    t0 = time.monotonic() - (wall[first - 1] if first else 0.0)
    print("publisher: started", flush=True)
    for i in range(first, len(msgs)):
        due = t0 + wall[i]
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        pubs[streams[i]].publish(msgs[i])
    for p in pubs:
        p.wait_for_all_acked(rclpy.duration.Duration(seconds=5))
    print(f"publisher: {len(msgs)} messages in {time.monotonic() - t0:.2f} s", flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "publish":
        sys.exit(publish_main(sys.argv[2:]))
    print("usage: ros_helpers.py publish PLAN.npz", file=sys.stderr)
    sys.exit(2)
