"""Helpers for the node tests over real DDS: start the node as a subprocess, publish pose
streams from a separate publisher process, call Trigger services and listen to latched
topics from the test process with real rclpy.

Also a script: ``python test/ros_helpers.py publish PLAN.npz`` is the publisher process. A
plan is an .npz of messages in publication order (see `write_plan`); it is paced by
time.monotonic against absolute due times.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
STREAMS = ("A", "B", "C")
DEFAULT_TOPICS = {"A": "/sensor_robot/flange_pose", "B": "/tracker/marker_pose", "C": "/marker_robot/flange_pose"}


# --------------------------------------------------------------------------- params files

def _yaml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    return '"' + str(v) + '"'


def write_params(path: Path, values: dict[str, Any], node: str = "axbycz_calibration") -> Path:
    """A ROS params file for the node (doubles keep their '.': ROS refuses 10 for a double)."""
    lines = [f"{node}:", "  ros__parameters:"]
    lines += [f"    {k}: {_yaml_value(v)}" for k, v in values.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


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
    from axbycz_calib.core.lie import pq_from_pose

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

def _env(env: dict[str, str] | None) -> dict[str, str]:
    e = dict(os.environ if env is None else env)
    e["PYTHONUNBUFFERED"] = "1"
    e["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return e


class Proc:
    """A subprocess with its output in a log file (read it with `.log()`)."""

    def __init__(self, args: Sequence[str], log_path: Path, env: dict[str, str] | None = None,
                 cwd: Path | None = None) -> None:
        self.args = list(args)
        self.log_path = Path(log_path)
        self._f = open(self.log_path, "wb")
        self.p = subprocess.Popen(self.args, stdout=self._f, stderr=subprocess.STDOUT, env=_env(env),
                                  cwd=str(cwd) if cwd else None)

    def log(self) -> str:
        if not self._f.closed:
            self._f.flush()
        return self.log_path.read_text(errors="replace")

    def wait_for_line(self, text: str, timeout: float = 60.0) -> None:
        """Until `text` appears in the output (or the process ends)."""
        end = time.monotonic() + timeout
        while text not in self.log():
            if self.p.poll() is not None or time.monotonic() > end:
                raise AssertionError(f"{text!r} not printed; log:\n{self.log()[-3000:]}")
            time.sleep(0.02)

    def wait(self, timeout: float) -> int:
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.args[:4]} did not exit within {timeout} s; log:\n{self.log()[-3000:]}")

    def signal(self, sig: int) -> None:
        if self.p.poll() is None:
            self.p.send_signal(sig)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL if it does not exit. The exit code."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._f.close()
        return self.p.returncode

    def __enter__(self) -> Proc:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_node(tmp: Path, params: dict[str, Any], env: dict[str, str] | None = None, *,
               name: str = "node", namespace: str | None = None, extra_args: Sequence[str] = ()) -> Proc:
    """The node as a subprocess (cwd tmp) with a params file written from `params`, in
    `namespace` when given (the params file then says '/**/axbycz_calibration:', which
    matches the node in any namespace)."""
    key = "/**/axbycz_calibration" if namespace else "axbycz_calibration"
    pfile = write_params(tmp / f"{name}_params.yaml", params, node=key)
    ros = ["--ros-args"] + (["-r", f"__ns:=/{namespace.strip('/')}"] if namespace else [])
    args = [sys.executable, "-m", "axbycz_calib.ros.node", *extra_args, *ros, "--params-file", str(pfile)]
    return Proc(args, tmp / f"{name}.log", env, cwd=tmp)


def latched_qos(depth: int = 1):
    """Transient local, reliable: what /tf_static and the node's result topics use."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)


def start_publisher(tmp: Path, plan: Plan, env: dict[str, str] | None = None, *, name: str = "pub",
                    wait_subscribers: int = 1) -> Proc:
    path = write_plan(tmp / f"{name}_plan.npz", plan)
    args = [sys.executable, str(Path(__file__).resolve()), "publish", str(path),
            "--wait-subscribers", str(wait_subscribers)]
    return Proc(args, tmp / f"{name}.log", env, cwd=tmp)


# --------------------------------------------------------------------------- the test's own rclpy

class RosClient:
    """rclpy in the test process: service calls and late-joining subscriptions.

    One context per instance (domain from ROS_DOMAIN_ID); spins only inside its calls.
    """

    def __init__(self, name: str = "axbycz_test_client") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: dict[str, Any] = {}

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)

    def __enter__(self) -> RosClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def _client(self, service: str):
        from std_srvs.srv import Trigger

        if service not in self._clients:
            self._clients[service] = self.node.create_client(Trigger, service)
        return self._clients[service]

    def wait_for_service(self, service: str, timeout: float = 30.0, proc: Proc | None = None) -> None:
        cl = self._client(service)
        end = time.monotonic() + timeout
        while not cl.service_is_ready():
            if proc is not None and proc.p.poll() is not None:
                raise AssertionError(f"node exited with {proc.p.returncode} before {service} appeared; log:\n"
                                     f"{proc.log()[-3000:]}")
            if time.monotonic() > end:
                raise AssertionError(f"{service} not available after {timeout} s")
            self.spin(0.1)

    def call_async(self, service: str):
        from std_srvs.srv import Trigger

        return self._client(service).call_async(Trigger.Request())

    def wait_future(self, future: Any, timeout: float = 60.0) -> Any:
        end = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > end:
                raise AssertionError(f"no answer within {timeout} s")
            self.executor.spin_once(timeout_sec=0.05)
        return future.result()

    def call(self, service: str, timeout: float = 60.0, retry_after: float = 3.0) -> tuple[bool, str]:
        """(success, message) of a std_srvs/Trigger call.

        A request sent before discovery has matched the server's endpoints both ways (or
        to a server SIGKILLed moments ago, whose ghost DDS still lists) is lost without an
        error; so after `retry_after` s without an answer the request is sent again. A
        "busy" answer to a retry means the first request is being served: keep waiting."""
        self.wait_for_service(service, timeout)
        end = time.monotonic() + timeout
        futures = [self.call_async(service)]
        last_send = time.monotonic()
        while time.monotonic() < end:
            for f in futures:
                if f.done():
                    r = f.result()
                    if len(futures) > 1 and not r.success and r.message.startswith("busy"):
                        futures.remove(f)
                        break
                    return bool(r.success), str(r.message)
            if time.monotonic() - last_send > retry_after:
                futures.append(self.call_async(service))
                last_send = time.monotonic()
            self.executor.spin_once(timeout_sec=0.05)
        raise AssertionError(f"{service}: no answer within {timeout} s")

    def latched(self, msg_type: Any, topic: str, timeout: float = 10.0, count: int = 1) -> list:
        """Messages of a transient-local topic, subscribing now (late joiner)."""
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        qos = QoSProfile(depth=max(10, count), durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
        got: list = []
        sub = self.node.create_subscription(msg_type, topic, got.append, qos)
        try:
            end = time.monotonic() + timeout
            while len(got) < count and time.monotonic() < end:
                self.executor.spin_once(timeout_sec=0.05)
        finally:
            self.node.destroy_subscription(sub)
        return got

    def collect(self, msg_type: Any, topic: str, seconds: float) -> list:
        """Messages of a volatile topic over `seconds`."""
        got: list = []
        sub = self.node.create_subscription(msg_type, topic, got.append, 50)
        try:
            self.spin(seconds)
        finally:
            self.node.destroy_subscription(sub)
        return got


def diagnostics_values(arr: Any) -> dict[str, str]:
    """Key -> value of the node's DiagnosticStatus in a DiagnosticArray."""
    for st in arr.status:
        if st.name.startswith("axbycz_calibration"):
            return {kv.key: kv.value for kv in st.values}
    return {}


def matrix_of(position: Any, orientation: Any) -> np.ndarray:
    from axbycz_calib.core.lie import pose_from_pq

    return pose_from_pq(np.array([position.x, position.y, position.z]),
                        np.array([orientation.x, orientation.y, orientation.z, orientation.w]))


# --------------------------------------------------------------------------- publisher process

def publish_main(argv: Sequence[str]) -> int:
    import argparse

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
    time.sleep(1.0)  # let discovery of the reverse direction settle (reliable handshake)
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
    t0 = time.monotonic()
    print("publisher: started", flush=True)
    for i, m in enumerate(msgs):
        due = t0 + wall[i]
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        pubs[streams[i]].publish(m)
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
