#!/usr/bin/env python3
"""Benchmark of the live node: prints figures, asserts nothing.

1. Intake: ``axbycz_simulate --live`` publishes the robots at 500 Hz and the tracker at
   100 Hz for --duration s (real time); the node's CPU use (utime + stime of its process
   over the streaming window, from /proc) and what was lost: messages published but not
   received, poses dropped by reason, triplets dropped (targets: < 50 % of one core, none
   dropped).
2. ``~/calibrate`` latency (service round trip, measured by the caller) with 1 000 stored
   samples (a samples file reloaded with resume: true), robust none and ransac
   (target < 200 ms), next to the in-process solve time of the same samples.

3. With --tf (issue 8): the same intake with the three streams from tf, as
   ``axbycz_simulate --live --tf`` publishes them (two 6-joint trees at 500 Hz on /tf,
   fixed links on /tf_static, the marker at 100 Hz): node CPU and /tf messages lost.

4. With --services M: M stored samples (high noise, 10 % outliers): each service's round
   trip idle, ``~/calibrate`` with robust none and ransac, and every service called while a
   ransac solve runs (goal: every answer within 100 ms, before the solve's own).

Usage: tools/bench_node.py [--duration 60] [--executor single|multi|both] [--samples 1000]
       tools/bench_node.py --tf [--only-tf] [--duration 60]
       tools/bench_node.py --services 30000 [--repeats 5]
(with tools/env.sh sourced so /tf_static can be published; the bench works without too;
--tf needs it).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from axbycz_calib import calibrate
from axbycz_calib.data.params import NODE_NAME, write_params_file
from axbycz_calib.data.store import FORMAT, VERSION, Sample, SampleStore
from axbycz_calib.ros import client as ros_client
from axbycz_calib.ros.client import Proc, RosClient
from axbycz_calib.ros.domain import claim_domain
from axbycz_calib.sim.paper import paper_samples

NODE = NODE_NAME
CLK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK


def start_node(tmp: Path, params: dict, env: dict, executor: str, name: str) -> Proc:
    pfile = write_params_file(tmp / f"{name}.yaml", params)
    return ros_client.start_node(pfile, tmp / f"{name}.log", env, cwd=tmp, extra_args=["--executor", executor],
                                 name=name)


def timed_call(client: RosClient, service: str, timeout: float = 60.0) -> tuple[bool, str, float]:
    """(success, message, round trip s) of one ~/calibrate-like call, discovery excluded."""
    client.wait_for_service(service, timeout)
    t = time.perf_counter()
    ok, msg = client.call(service, timeout)
    return ok, msg, time.perf_counter() - t


TF_SOURCES = {"sensor_robot_source": "tf", "marker_robot_source": "tf", "tracker_source": "tf"}


def bench_intake(tmp: Path, env: dict, client: RosClient, executor: str, duration: float, tf: bool = False) -> None:
    conf = max(2, int(round(duration / 4.6)))  # ~4.6 s per configuration with these flags
    params = {"samples_file": "", "output_file": "", "qos_depth": 1000, **(TF_SOURCES if tf else {})}
    node = start_node(tmp, params, env, executor, f"intake_{executor}{'_tf' if tf else ''}")
    sim = None
    try:
        client.call(f"/{NODE}/reset")  # wait until it serves
        sim = Proc([sys.executable, "-m", "axbycz_calib.apps.simulate", "--live", "--rate", "1",
                    "--robot-rate", "500", "--tracker-rate", "100", "--configurations", str(conf),
                    "--noise", "medium", "--move-time", "2.0", "--settle-time", "0.5",
                    "--dwell-time", "2.0", "--seed", "3", "--wait-subscribers", "1", "--quiet",
                    *(["--tf", "--qos-depth", "1000"] if tf else [])],
                   tmp / f"sim_{executor}.log", env, cwd=tmp, name="simulator")
        # Measure from the first message to the last (the simulator waits for the node).
        while client.diagnostics(1.5).get("messages.A", "0") == "0":
            if sim.returncode is not None:
                raise RuntimeError(sim.log())
        c0, t0 = cpu_seconds(node.pid), time.monotonic()
        sim_cpu0 = cpu_seconds(sim.pid)
        peak = 0.0
        last_c, last_t = c0, t0
        while sim.returncode is None:
            time.sleep(1.0)
            try:
                c, t = cpu_seconds(node.pid), time.monotonic()
                s_cpu = cpu_seconds(sim.pid)
            except FileNotFoundError:
                break
            peak = max(peak, (c - last_c) / (t - last_t))
            last_c, last_t = c, t
            sim_last = s_cpu
        c1, t1 = last_c, last_t
        client.spin(1.0)
        d = client.diagnostics()
    finally:
        node.stop(15)
        if sim is not None:
            sim.stop(15)
    published = None
    for line in sim.log().splitlines():
        if "published" in line and "messages" in line:
            with contextlib.suppress(ValueError):
                published = int(line.split("published", 1)[1].split("messages")[0])
    received = sum(int(d.get(f"messages.{s}", 0)) for s in "ABC")
    if tf:  # the /tf messages (the one /tf_static message is not in the simulator's count)
        received = int(d.get("tf.messages", 0)) - 1
    dropped = {k: v for k, v in d.items() if (k.startswith("dropped.") or (k.startswith("tf.refused.")
                                                                            and len(k) > 13)) and v != "0"}
    cpu = (c1 - c0) / (t1 - t0)
    what = ("tf: two 6-joint trees at 500 Hz + marker 100 Hz on /tf" if tf
            else "robots 500 Hz x 2 + tracker 100 Hz")
    print(f"intake, {executor} executor, {what} for {t1 - t0:.0f} s "
          f"({received / (t1 - t0):.0f} msg/s" + (f", {int(d.get('tf.transforms', 0)) / (t1 - t0):.0f} "
                                                  "transforms/s)" if tf else ")"))
    print(f"  node CPU: {100 * cpu:.1f} % of one core on average, {100 * peak:.1f} % peak (1 s windows); "
          f"simulator CPU {100 * (sim_last - sim_cpu0) / (t1 - t0):.1f} %")
    print(f"  messages: published {published}, received {received}"
          + (f" (lost {published - received})" if published is not None else ""))
    print(f"  triplets formed {d.get('triplets.formed')}, dropped {d.get('triplets.dropped')} "
          f"(missing A {d.get('triplets.missing.A')}, C {d.get('triplets.missing.C')}); "
          f"poses dropped: {dropped or 'none'}; samples captured {d.get('samples.captured')}")


def bench_calibrate(tmp: Path, env: dict, client: RosClient, m: int, repeats: int) -> None:
    d = paper_samples(np.random.default_rng(1), m, "medium")
    path = tmp / "bench_samples.jsonl"
    with SampleStore(str(path), m) as st:
        for i in range(m):
            st.append(Sample(float(i), d.A[i], d.B[i], d.C[i]))
    node = start_node(tmp, {"samples_file": str(path), "resume": True, "max_samples": m + 10,
                            "output_file": str(tmp / "bench_result.yaml")}, env, "single", "calibrate")
    try:
        for robust in ("none", "ransac"):
            if robust != "none":
                ok, reason = client.set_parameter(f"/{NODE}", "robust", robust)
                assert ok, reason
            times, msg = [], ""
            for _ in range(repeats):
                ok, msg, dt = timed_call(client, f"/{NODE}/calibrate")
                if not ok:
                    raise RuntimeError(msg)
                times.append(dt)
            t = time.perf_counter()
            calibrate(d.A, d.B, d.C, robust=None if robust == "none" else robust, seed=0)
            direct = time.perf_counter() - t
            inl = msg.split("inliers ")[1].split(";")[0]
            print(f"~/calibrate with {m} stored samples, robust={robust}: round trip median "
                  f"{1000 * statistics.median(times):.0f} ms (min {1000 * min(times):.0f}, "
                  f"max {1000 * max(times):.0f}, {repeats} calls; inliers {inl}); "
                  f"calibrate() in-process {1000 * direct:.0f} ms")
    finally:
        node.stop(15)


def _write_samples(path: Path, m: int, outliers: float, seed: int = 4) -> None:
    """A samples file of `m` high-noise paper samples, `outliers` of them with a gross
    error on B (written in one go, without the store's fsync per sample)."""
    rng = np.random.default_rng(seed)
    d = paper_samples(rng, m, "high")
    bad = rng.random(m) < outliers
    d.B[bad, :3, 3] += rng.normal(0.0, 0.05, (int(bad.sum()), 3))
    lines = [json.dumps({"format": FORMAT, "version": VERSION})]
    lines += [json.dumps({"index": i, "stamp": float(i), "A": d.A[i].tolist(), "B": d.B[i].tolist(),
                          "C": d.C[i].tolist()}) for i in range(m)]
    path.write_text("\n".join(lines) + "\n")


def _ms(times: list[float]) -> str:
    return (f"median {1000 * statistics.median(times):.0f} ms (min {1000 * min(times):.0f}, "
            f"max {1000 * max(times):.0f}, {len(times)} calls)")


def bench_services(tmp: Path, env: dict, client: RosClient, m: int, repeats: int, executor: str = "single") -> None:
    """Section 4: with `m` stored samples (high noise, 10 % outliers): each service's round
    trip idle, ~/calibrate default and robust ransac, and every service called while a
    ransac solve runs (answered before the solve's own answer or not)."""
    path = tmp / "services_samples.jsonl"
    _write_samples(path, m, 0.10)
    node = start_node(tmp, {"samples_file": str(path), "resume": True, "max_samples": m + 1000,
                            "capture_mode": "manual", "output_file": str(tmp / "services_result.yaml")},
                      env, executor, f"services_{executor}")
    svc = {k: f"/{NODE}/{k}" for k in ("calibrate", "suggest", "list_samples", "remove_last", "save", "capture")}
    print(f"services, {executor} executor, {m} stored samples (high noise, 10 % outliers on B); load average "
          f"{os.getloadavg()[0]:.2f} at the start")
    try:
        client.wait_for_service(svc["remove_last"], 300, proc=node)
        for k in svc:
            client.wait_for_service(svc[k], 60)
        paged, why = client.set_parameter(f"/{NODE}", "list_samples_range", "-20:")
        names = ["suggest", "list_samples", "save", "remove_last"]
        for k in names:
            times = []
            for _ in range(repeats):
                _, msg, dt = timed_call(client, svc[k])
                times.append(dt)
            lines = msg.count("\n") + 1
            print(f"  idle ~/{k}" + (f" ({lines} lines, list_samples_range '-20:')" if k == "list_samples" and paged
                                       else f" ({lines} lines)" if k == "list_samples" else "") + f": {_ms(times)}")
        if paged:
            client.set_parameter(f"/{NODE}", "list_samples_range", "")
            _, msg, dt = timed_call(client, svc["list_samples"])
            print(f"  idle ~/list_samples, every sample ({msg.count(chr(10)) + 1} lines): {1000 * dt:.0f} ms")
            client.set_parameter(f"/{NODE}", "list_samples_range", "-20:")  # paged during the solve
        for robust in ("none", "ransac"):
            client.set_parameter(f"/{NODE}", "robust", robust)
            times = []
            for _ in range(repeats):
                ok, msg, dt = timed_call(client, svc["calibrate"], 600)
                if not ok:
                    raise RuntimeError(msg)
                times.append(dt)
            print(f"  ~/calibrate robust={robust}: {_ms(times)}; {msg.split(';')[0][:60]}")
        # every service while a ransac solve runs
        solving = node.log().count("~/calibrate: solving with")
        first = client.call_async(svc["calibrate"])
        t0 = time.perf_counter()
        while node.log().count("~/calibrate: solving with") <= solving and not first.done():
            client.spin(0.005)
        t_start = time.perf_counter() - t0
        rows = []
        for k in ["suggest", "list_samples", "save", "remove_last", "capture", "calibrate"]:
            t = time.perf_counter()
            r = client.wait_future(client.call_async(svc[k]), 600)
            rows.append((k, time.perf_counter() - t, first.done(), r.message.split("\n")[0][:50]))
        client.wait_future(first, 600)
        t_solve = time.perf_counter() - t0
        print(f"  during a ransac ~/calibrate (its answer {t_solve:.2f} s after the call, the solve logged at "
              f"{t_start:.2f} s; load average {os.getloadavg()[0]:.2f}):")
        for k, dt, late, msg in rows:
            print(f"    ~/{k:<13} {1000 * dt:7.0f} ms  {'AFTER the solve answered' if late else 'during the solve'}"
                  f"  ({msg})")
    finally:
        node.stop(30)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="intake streaming time, s (default 60)")
    ap.add_argument("--executor", choices=("single", "multi", "events", "both"), default="single",
                    help="the node's executor; both: single and events")
    ap.add_argument("--samples", type=int, default=1000, help="stored samples for the latency figure")
    ap.add_argument("--repeats", type=int, default=5, help="~/calibrate calls per setting")
    ap.add_argument("--skip-intake", action="store_true")
    ap.add_argument("--tf", action="store_true", help="also the intake with the three streams from tf (issue 8)")
    ap.add_argument("--only-tf", action="store_true", help="only the tf intake")
    ap.add_argument("--services", type=int, default=0, metavar="M",
                    help="only section 4: the services with M stored samples (e.g. 30000)")
    a = ap.parse_args()
    domain, _lock = claim_domain(range(102, 150))
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    print(f"bench_node: ROS_DOMAIN_ID={domain}, {os.cpu_count()} CPUs, {sys.executable}")
    with tempfile.TemporaryDirectory(prefix="axbycz_bench_node_") as tmpdir:
        tmp = Path(tmpdir)
        client = RosClient("axbycz_bench_client")
        try:
            if a.services:
                for ex in ("single", "events") if a.executor == "both" else (a.executor,):
                    bench_services(tmp, env, client, a.services, a.repeats, ex)
                return 0
            executors = ("single", "events") if a.executor == "both" else (a.executor,)
            if not a.skip_intake and not a.only_tf:
                for ex in executors:
                    bench_intake(tmp, env, client, ex, a.duration)
            if a.tf or a.only_tf:
                for ex in executors:
                    bench_intake(tmp, env, client, ex, a.duration, tf=True)
            if not a.only_tf:
                bench_calibrate(tmp, env, client, a.samples, a.repeats)
        finally:
            client.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
