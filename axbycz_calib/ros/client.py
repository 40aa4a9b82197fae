"""The calling side of the node: run it (or any of our programs) as a child process, and
talk to it over ROS 2. Shared by the demo, the node tests and tools/bench_node.py.

`Proc` is a child process with its output in a log file: wait for a line, tail the log,
stop it with SIGINT (or SIGTERM) and get its exit code. `start_node` starts
``python -m axbycz_calib.ros.node`` on a params file. `RosClient` is rclpy in the calling
process, on a context and node of its own: std_srvs/Trigger calls (re-sent when discovery
lost the first request), run-time parameter sets, late-joining subscriptions to latched
topics, and the node's /diagnostics.

Importing this module needs no rclpy: `RosClient` imports it when created, so a test
module can import these helpers where ROS is missing and have its ros tests skipped.

The pip ROS wheels re-execute every Python process once at start-up to set
LD_LIBRARY_PATH (ros_wheels_bootstrapper, `os.execve`: the same pid), so a signal sent to
a child's pid reaches the re-executed interpreter; a SIGINT before the node installed its
handlers still ends it (KeyboardInterrupt), only not with exit code 0.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from signal import SIGINT
from typing import IO, Any

from axbycz_calib.data.params import NODE_NAME

__all__ = ["NODE_MODULE", "Proc", "start_node", "RosClient", "diagnostics_values", "latched_qos"]

#: What `start_node` runs: ``python -m axbycz_calib.ros.node`` (the console script's module).
NODE_MODULE = "axbycz_calib.ros"  # what `calibration_node` runs (ros/__main__.py)


def _child_env(env: Mapping[str, str] | None) -> dict[str, str]:
    """A copy of `env` (default os.environ) with unbuffered Python output and DDS
    discovery kept on this host."""
    e = dict(os.environ if env is None else env)
    e["PYTHONUNBUFFERED"] = "1"
    e["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return e


class Proc:
    """A child process whose stdout and stderr go to `log_path` (read with `log`, `tail`)."""

    def __init__(self, args: Sequence[str], log_path: str | os.PathLike, env: Mapping[str, str] | None = None,
                 cwd: str | os.PathLike | None = None, name: str | None = None) -> None:
        self.args = [str(a) for a in args]
        self.log_path = Path(log_path)
        self.name = name or self.log_path.stem
        self._f: IO[bytes] = open(self.log_path, "wb")  # noqa: SIM115 - the child's output until stop()
        self.p = subprocess.Popen(self.args, stdout=self._f, stderr=subprocess.STDOUT, env=_child_env(env),
                                  cwd=None if cwd is None else str(cwd))

    @property
    def pid(self) -> int:
        return self.p.pid

    @property
    def returncode(self) -> int | None:
        """The exit code, or None while it runs."""
        return self.p.poll()

    def log(self) -> str:
        """Everything it printed so far."""
        if not self._f.closed:
            self._f.flush()
        return self.log_path.read_text(errors="replace")

    def tail(self, n: int = 15, indent: str = "    ") -> str:
        """Its last `n` log lines, each indented."""
        return "\n".join(indent + line for line in self.log().splitlines()[-n:])

    def _gone(self, what: str) -> str:
        return f"{self.name} ({' '.join(self.args[:4])}) {what}; its log ends:\n{self.tail(40)}"

    def wait_for_line(self, text: str, timeout: float = 60.0) -> None:
        """Until `text` appears in the log. ChildProcessError when the process ends first,
        TimeoutError after `timeout` s."""
        end = time.monotonic() + timeout
        while text not in self.log():
            if self.p.poll() is not None:
                raise ChildProcessError(self._gone(f"exited with {self.p.returncode} before printing {text!r}"))
            if time.monotonic() > end:
                raise TimeoutError(self._gone(f"did not print {text!r} within {timeout:g} s"))
            time.sleep(0.02)

    def wait(self, timeout: float) -> int:
        """Its exit code; TimeoutError when it still runs after `timeout` s."""
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            raise TimeoutError(self._gone(f"did not exit within {timeout:g} s")) from None

    def signal(self, sig: int) -> None:
        """Send `sig` unless it has exited."""
        if self.p.poll() is None:
            self.p.send_signal(sig)

    def stop(self, timeout: float = 10.0, sig: int = SIGINT) -> int:
        """`sig` (SIGINT: what Ctrl-C sends), then SIGKILL if it has not exited after
        `timeout` s; closes the log. The exit code (negative: the signal that ended it)."""
        if self.p.poll() is None:
            self.p.send_signal(sig)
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


def start_node(params_file: str | os.PathLike, log_path: str | os.PathLike, env: Mapping[str, str] | None = None,
               *, cwd: str | os.PathLike | None = None, namespace: str | None = None,
               extra_args: Sequence[str] = (), name: str = "node") -> Proc:
    """``python -m axbycz_calib.ros.node [extra_args] --ros-args [-r __ns:=/NS] --params-file FILE``.

    `extra_args` are the node's own flags (``--executor multi``). In a `namespace` the
    params file's section must match the node there (``/**/axbycz_calibration:``).
    """
    ros = ["--ros-args"] + (["-r", f"__ns:=/{namespace.strip('/')}"] if namespace else [])
    args = [sys.executable, "-m", NODE_MODULE, *extra_args, *ros, "--params-file", str(params_file)]
    return Proc(args, log_path, env, cwd=cwd, name=name)


def latched_qos(depth: int = 1) -> Any:
    """Transient local, reliable: what /tf_static and the node's result topics use."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)


def diagnostics_values(arr: Any, name: str = NODE_NAME) -> dict[str, str]:
    """Key -> value of the node's DiagnosticStatus in a DiagnosticArray ({} when absent)."""
    for st in arr.status:
        if st.name.startswith(name):
            return {kv.key: kv.value for kv in st.values}
    return {}


class RosClient:
    """rclpy in the calling process: service calls, parameter sets, late-joining
    subscriptions. One context per instance (domain from ROS_DOMAIN_ID); it spins only
    inside its own calls."""

    def __init__(self, name: str = "axbycz_client") -> None:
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
        """Serve this client's callbacks for `seconds`."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def _client(self, service: str) -> Any:
        from std_srvs.srv import Trigger

        if service not in self._clients:
            self._clients[service] = self.node.create_client(Trigger, service)
        return self._clients[service]

    def wait_for_service(self, service: str, timeout: float = 30.0, proc: Proc | None = None) -> None:
        """Until `service` is discovered. ChildProcessError when `proc` (the server) exits
        first, TimeoutError after `timeout` s."""
        cl = self._client(service)
        end = time.monotonic() + timeout
        while not cl.service_is_ready():
            if proc is not None and proc.p.poll() is not None:
                raise ChildProcessError(proc._gone(f"exited with {proc.p.returncode} before {service} appeared"))
            if time.monotonic() > end:
                raise TimeoutError(f"{service} did not appear within {timeout:g} s")
            self.spin(0.1)

    def call_async(self, service: str) -> Any:
        """Send one std_srvs/Trigger request (a future; see `wait_future`)."""
        from std_srvs.srv import Trigger

        return self._client(service).call_async(Trigger.Request())

    def wait_future(self, future: Any, timeout: float = 60.0) -> Any:
        """The future's result, spinning until it is done; TimeoutError after `timeout` s."""
        end = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > end:
                raise TimeoutError(f"no answer within {timeout:g} s")
            self.executor.spin_once(timeout_sec=0.05)
        return future.result()

    def call(self, service: str, timeout: float = 60.0, retry_after: float = 3.0,
             proc: Proc | None = None) -> tuple[bool, str]:
        """(success, message) of a std_srvs/Trigger call.

        A request sent before discovery has matched the server's endpoints both ways (or
        to a server SIGKILLed moments ago, whose ghost DDS still lists) is lost without an
        error; so after `retry_after` s without an answer the request is sent again. A
        "busy" answer to a retry means the first request is being served: keep waiting."""
        self.wait_for_service(service, timeout, proc)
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
        raise TimeoutError(f"{service}: no answer within {timeout:g} s")

    def set_parameter(self, node: str, name: str, value: Any, timeout: float = 10.0) -> tuple[bool, str]:
        """(successful, reason) of setting parameter `name` of node `node` (its full name,
        e.g. "/axbycz_calibration") to `value`."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        cl = self.node.create_client(SetParameters, f"{node}/set_parameters")
        try:
            if not cl.wait_for_service(timeout):
                raise TimeoutError(f"{node}/set_parameters did not appear within {timeout:g} s")
            req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
            res = self.wait_future(cl.call_async(req), timeout).results[0]
        finally:
            self.node.destroy_client(cl)
        return bool(res.successful), str(res.reason)

    def latched(self, msg_type: Any, topic: str, timeout: float = 10.0, count: int = 1) -> list:
        """Messages of a transient-local topic, subscribing now (a late joiner): until
        `count` arrived or `timeout` s passed."""
        got: list = []
        sub = self.node.create_subscription(msg_type, topic, got.append, latched_qos(max(10, count)))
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

    def diagnostics(self, seconds: float = 2.5, name: str = NODE_NAME) -> dict[str, str]:
        """Key -> value of the newest /diagnostics status of node `name` within `seconds`
        ({} when none came)."""
        from diagnostic_msgs.msg import DiagnosticArray

        got: list = []
        sub = self.node.create_subscription(DiagnosticArray, "/diagnostics", got.append, 10)
        try:
            end = time.monotonic() + seconds
            while time.monotonic() < end and not any(diagnostics_values(a, name) for a in got):
                self.executor.spin_once(timeout_sec=0.05)
        finally:
            self.node.destroy_subscription(sub)
        for a in reversed(got):
            values = diagnostics_values(a, name)
            if values:
                return values
        return {}
