#!/usr/bin/env python3
"""Replay benchmark of `axbycz_offline` (printed, never asserted).

1. Throughput on a simulated 300 000-message MCAP bag, all measured in this one run on
   the same file: rosbags reading the raw messages; rosbags reading and deserializing
   them (the reference the replay is compared against); io.bag.PoseBagReader alone; the full
   replay (reader -> msgs.PoseInput -> pipeline.Pipeline.add_pose), once with io.cdr's
   struct decoder (what axbycz_offline does) and once with rosbags' deserializer plus
   msgs.pose_input_from_msg; the Pipeline alone (its captures guided later, as
   axbycz_offline has it); the guidance of every capture (the summary's table, not with
   -q); and the CLI end to end (process start, replay, solve, summary). Target: the
   full replay adds under 30% on top of rosbags' read-and-deserialize time.
2. Peak memory (max RSS of the `axbycz_offline` process) replaying a small bag and a
   ~1 GB one: memory must stay flat (target: under 300 MB for the 1 GB bag).
3. With --tf (issue 8): tf transforms replayed per second from a simulated tf-tree MCAP
   (`axbycz_simulate --tf`: two 6-joint arms at 500 Hz, the marker at 100 Hz): the reader
   alone, the full replay (reader + tf streams + Pipeline) and the tf streams + Pipeline
   alone (target: at least 100 000 transforms/s for the full replay), plus the peak RSS
   of `axbycz_offline` on it.

    python tools/bench_replay.py [--messages 300000] [--gb 1.0] [--skip-big] [--workdir DIR]
    python tools/bench_replay.py --tf [--tf-configurations 60] [--only-tf]
    python tools/bench_replay.py --processes [--before OTHER_CHECKOUT] [--no-bytecode-cache] [--workdir DIR]

``--processes``: only whole processes (CPU time of the child, user + system): a plain
rosbags read-and-deserialize program against `axbycz_offline` on the same bag, and with
``--before`` the same command with another checkout's package first on the path; the
children's bytecode cached as an installed package has it (``--no-bytecode-cache``: not).

Bags are written with the simulator (`axbycz_calib.sim.recording`) into --workdir (default: a
temporary folder, removed afterwards unless --keep).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rosbags.highlevel import AnyReader

from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.io.bag import PoseBagReader
from axbycz_calib.io.cdr import typestore
from axbycz_calib.sim.recording import write_bag
from axbycz_calib.sim.settings import StreamSettings, messages_per_configuration


def _settings_for(messages: int, seed: int = 1):
    base = StreamSettings(seed=seed)
    per = messages_per_configuration(base)
    configs = int(messages / per * 1.15) + 2  # out-of-view time makes a little less
    return StreamSettings(configurations=configs, seed=seed, max_messages=messages)


def make_bag(path: Path, messages: int) -> Path:
    t = time.perf_counter()
    _, summary = write_bag(path, _settings_for(messages))
    dt = time.perf_counter() - t
    print(f"  wrote {path.name}: {summary.total:,} messages, {summary.bytes / 1e6:,.1f} MB in {dt:.1f} s")
    return path


def measure(rows, repeats: int) -> dict[str, tuple[float, float]]:
    """Best (CPU s, wall s) of each row, the rows taken in turn in every round so that a
    load change on this shared machine hits them all alike. CPU time of this process is
    the figure to compare: other processes' load inflates wall time, not it."""
    best: dict[str, tuple[float, float]] = {}
    for _ in range(repeats):
        for name, fn in rows:
            c, w = time.process_time(), time.perf_counter()
            fn()
            c, w = time.process_time() - c, time.perf_counter() - w
            old = best.get(name)
            best[name] = (min(c, old[0]), min(w, old[1])) if old else (c, w)
    return best


def throughput(bag: Path, repeats: int) -> None:
    settings = Settings.from_params({"max_samples": 1_000_000})
    topics = settings.topics
    typestore()  # built once; not part of any timing
    counted = {}

    def rosbags_raw():
        n = 0
        with AnyReader([bag]) as r:
            conns = [c for c in r.connections if c.topic in topics.values()]
            for _ in r.messages(connections=conns):
                n += 1
        counted["raw"] = n

    def rosbags_deser():
        n = 0
        with AnyReader([bag]) as r:
            conns = [c for c in r.connections if c.topic in topics.values()]
            deser = r.typestore.deserialize_cdr
            for conn, _, raw in r.messages(connections=conns):
                deser(raw, conn.msgtype)
                n += 1
        counted["deser"] = n

    def reader_only(fast: bool):
        def run():
            n = 0
            with PoseBagReader([bag], topics, fast_decode=fast, poses=True) as r:
                for _ in r:
                    n += 1
            counted["reader"] = n
        return run

    def replay(fast: bool):
        # fast: what axbycz_offline does (PoseInput straight from the bytes, checked);
        # else: rosbags' message objects through msgs.pose_input_from_msg.
        def run():
            pipe = Pipeline(settings, guide_later=True)  # as axbycz_offline: guided when the summary asks
            add = pipe.add_pose
            with PoseBagReader([bag], topics, fast_decode=fast, poses=True) as r:
                for key, pose, _ in r:
                    add(key, pose)
            counted["samples"] = len(pipe)
        return run

    def pipeline_only():
        pipe = Pipeline(settings, guide_later=True)
        add = pipe.add_pose
        for key, pose in poses:
            add(key, pose)

    def guidance_of_captures():  # what the summary's table costs on top (not with -q)
        pipe = Pipeline(settings, guide_later=True)
        for smp in stored:
            pipe.add_sample(smp)
        pipe.guidance_rows()

    rows = [
        ("rosbags: read raw messages", rosbags_raw),
        ("rosbags: read + deserialize (reference)", rosbags_deser),
        ("PoseBagReader -> PoseInput, struct decoder", reader_only(True)),
        ("PoseBagReader -> PoseInput, rosbags deserializer", reader_only(False)),
        ("full replay (reader + Pipeline), struct decoder", replay(True)),
        ("full replay (reader + Pipeline), rosbags deserializer", replay(False)),
        ("Pipeline.add_pose alone (PoseInputs in memory)", pipeline_only),
        ("guidance of every capture (the summary's table)", guidance_of_captures),
    ]
    with PoseBagReader([bag], topics, poses=True) as r:
        poses = [(key, pose) for key, pose, _ in r]
    pipe = Pipeline(settings, guide_later=True)
    for key, pose in poses:
        pipe.add_pose(key, pose)
    pipe.release_waiting()
    got = pipe.samples()
    stored = [got.sample(i) for i in range(len(got))]
    load0 = os.getloadavg()[0]
    times = measure(rows, repeats)
    n = counted["deser"]
    ref = times["rosbags: read + deserialize (reference)"][0]
    print(f"\nThroughput on {bag.name} ({n:,} messages, best of {repeats} interleaved rounds; load average "
          f"{load0:.2f} -> {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores). msg/s of CPU time (wall time):")
    for name, _ in rows:
        c, w = times[name]
        print(f"  {name:<56} {n / c:>9,.0f} msg/s  ({n / w:>9,.0f} wall)  {c:5.2f} s CPU"
              f"  {100 * (c / ref - 1):+5.0f}% vs reference")
    print(f"  ({counted['samples']} samples captured by the pipeline)")

    # The CLI end to end, as a user runs it: process start, replay, solve, summary.
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "axbycz_calib.apps.offline", str(bag), "-q", "--set", "max_samples=1000000"],
                   check=True)
    dt = time.perf_counter() - t
    print(f"  {'axbycz_offline end to end (start, replay, solve)':<56} {n / dt:>10,.0f} msg/s  {dt:6.2f} s")


#: The reference of `processes`: a whole plain rosbags read-and-deserialize program.
_PLAIN_ROSBAGS = """
import sys
from pathlib import Path
from rosbags.highlevel import AnyReader
topics = set(sys.argv[2:])
with AnyReader([Path(sys.argv[1])]) as r:
    conns = [c for c in r.connections if c.topic in topics]
    deser = r.typestore.deserialize_cdr
    n = sum(1 for conn, _, raw in r.messages(connections=conns) if deser(raw, conn.msgtype) is not None)
print(n)
"""


def _cpu_of(cmd: list[str], env: dict[str, str], cwd: Path) -> tuple[float, float]:
    """(user + system CPU s, wall s) of one whole child process, started in `cwd` (not the
    repository: `-c` and `-m` put the working folder first on the path)."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(p.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{cmd[:4]} failed (exit {os.waitstatus_to_exitcode(status)})")
    return usage.ru_utime + usage.ru_stime, time.perf_counter() - t


def processes(bag: Path, repeats: int, before: Path | None, bytecode: bool = True) -> None:
    """Whole processes, as a user runs them, interleaved rounds, min and max of `repeats`: the
    plain rosbags program against `axbycz_offline` (start-up, imports, replay, solve, summary),
    and with --before the same command on another checkout (its package first on the path).

    `bytecode`: the children run as an installed package does (pip and colcon byte-compile it):
    with PYTHONDONTWRITEBYTECODE removed and a bytecode cache of their own (PYTHONPYCACHEPREFIX,
    a temporary folder), filled by one warm-up round that is not counted. Else they run as
    this environment has it (PYTHONDONTWRITEBYTECODE=1 here: every module of an editable
    checkout compiled from source in every process, about 0.1-0.2 s)."""
    env = dict(os.environ)
    cache = None
    if bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        cache = tempfile.mkdtemp(prefix="bench_replay_pyc.")
        env["PYTHONPYCACHEPREFIX"] = cache
    topics = sorted(set(Settings.from_params({}).topics.values()))
    plain = [sys.executable, "-c", _PLAIN_ROSBAGS, str(bag), *topics]
    runs = {"plain rosbags read + deserialize (reference)": (plain, env)}
    offline = [sys.executable, "-m", "axbycz_calib.apps.offline", str(bag), "-q", "--set", "max_samples=1000000"]

    def first_on_path(folder: Path) -> dict[str, str]:
        return dict(env, PYTHONPATH=os.pathsep.join(filter(None, [str(folder), env.get("PYTHONPATH", "")])))

    if before is not None:
        runs["axbycz_offline, before"] = (offline, first_on_path(before))
    runs["axbycz_offline"] = (offline, first_on_path(Path(__file__).resolve().parents[1]))  # this checkout
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in runs}
    load0 = os.getloadavg()[0]
    try:
        for r in range(repeats + bytecode):
            for name, (cmd, e) in runs.items():
                c, w = _cpu_of(cmd, e, bag.parent)
                if r or not bytecode:  # the warm-up round fills the cache
                    times[name].append((c, w))
    finally:
        if cache is not None:
            shutil.rmtree(cache, ignore_errors=True)
    ref = min(c for c, _ in times["plain rosbags read + deserialize (reference)"])
    how = "bytecode cached as installed" if bytecode else "as this environment runs them (no bytecode cache)"
    print(f"\nWhole processes on {bag.name}, {how}; {repeats} interleaved rounds (load average "
          f"{load0:.2f} -> {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores), CPU min-max, wall min:")
    for name, ts in times.items():
        cs = [c for c, _ in ts]
        print(f"  {name:<48} {min(cs):6.2f}-{max(cs):5.2f} s CPU  {min(w for _, w in ts):6.2f} s wall  "
              f"{min(cs) / ref:5.2f}x reference CPU")


_RSS_PROBE = """
import os, subprocess, sys, time
t = time.perf_counter()
p = subprocess.Popen(sys.argv[1:])
_, status, usage = os.wait4(p.pid, 0)
print(os.waitstatus_to_exitcode(status), usage.ru_maxrss, time.perf_counter() - t)
"""


def peak_rss(bag: Path) -> tuple[float, float]:
    """(max RSS in MB, wall time in s) of one `axbycz_offline` process on `bag`.

    Started from a small probe process: a child forked from this (big) benchmark process
    would count the parent's pages it shares until it execs in its max RSS.
    """
    cmd = [sys.executable, "-m", "axbycz_calib.apps.offline", str(bag), "-q",
           "--set", "max_samples=1000000", "--set", "min_samples=3"]
    out = subprocess.run([sys.executable, "-c", _RSS_PROBE, *cmd], capture_output=True, text=True, check=True)
    code, kib, dt = out.stdout.split()[-3:]
    if code != "0":
        print(f"  (axbycz_offline exited with {code})")
    return int(kib) / 1024.0, float(dt)  # Linux: ru_maxrss in KiB


_TF_PARAMS = {"sensor_robot_source": "tf", "marker_robot_source": "tf", "tracker_source": "tf",
              "max_samples": 1_000_000}


def tf_throughput(work: Path, configurations: int, repeats: int) -> None:
    """Section 3: tf transforms per second (issue 8)."""
    from axbycz_calib.apps.bag_info import replay_topics
    from axbycz_calib.data.params import write_params_file

    bag = work / f"replay_tf_{configurations}.mcap"
    if not bag.exists():
        t = time.perf_counter()
        _, summary = write_bag(bag, StreamSettings(configurations=configurations, seed=1, robot_rate=500.0,
                                                   tracker_rate=100.0), tf=True)
        print(f"  wrote {bag.name}: {summary.total:,} /tf messages, {summary.bytes / 1e6:,.1f} MB in "
              f"{time.perf_counter() - t:.1f} s")
    settings = Settings.from_params(_TF_PARAMS)
    topics, types, _, optional = replay_topics(settings)
    counted: dict[str, int] = {}

    def reader():
        n = 0
        with PoseBagReader([bag], topics, types=types, optional=optional, poses=True) as r:
            for _, item, _ in r:
                n += len(item)
        counted["transforms"] = n

    def replay():
        pipe = Pipeline(settings)
        add = pipe.add_tf
        with PoseBagReader([bag], topics, types=types, optional=optional, poses=True) as r:
            for key, item, _ in r:
                add(item, key == "tf_static")
        counted["samples"] = len(pipe)

    with PoseBagReader([bag], topics, types=types, optional=optional, poses=True) as r:
        items = [(key == "tf_static", item) for key, item, _ in r]

    def streams_only():
        pipe = Pipeline(settings)
        add = pipe.add_tf
        for static, item in items:
            add(item, static)

    rows = [("PoseBagReader -> transform tuples", reader), ("full tf replay (reader + tf streams + Pipeline)", replay),
            ("tf streams + Pipeline alone (decoded in memory)", streams_only)]
    load0 = os.getloadavg()[0]
    times = measure(rows, repeats)
    n = counted["transforms"]
    print(f"\ntf replay on {bag.name} ({n:,} transforms in {len(items):,} messages, best of {repeats}; load "
          f"average {load0:.2f} -> {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores). transforms/s of CPU "
          "time (wall time):")
    for name, _ in rows:
        c, w = times[name]
        print(f"  {name:<52} {n / c:>9,.0f} /s  ({n / w:>9,.0f} wall)  {c:5.2f} s CPU")
    print(f"  ({counted['samples']} samples captured; target: full replay >= 100,000 transforms/s)")
    params = write_params_file(work / "tf_params.yaml", _TF_PARAMS)
    cmd = [sys.executable, "-m", "axbycz_calib.apps.offline", str(bag), "-q", "--params", str(params)]
    out = subprocess.run([sys.executable, "-c", _RSS_PROBE, *cmd], capture_output=True, text=True, check=True)
    code, kib, dt = out.stdout.split()[-3:]
    print(f"  axbycz_offline end to end: {float(dt):.2f} s wall ({n / float(dt):,.0f} transforms/s), "
          f"max RSS {int(kib) / 1024:.0f} MB, exit {code}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--messages", type=int, default=300_000, help="messages of the throughput bag")
    ap.add_argument("--gb", type=float, default=1.0, help="size of the memory bag in GB")
    ap.add_argument("--skip-big", action="store_true", help="skip the ~1 GB memory run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workdir", type=Path)
    ap.add_argument("--keep", action="store_true", help="keep the bags")
    ap.add_argument("--tf", action="store_true", help="also section 3: tf transforms replayed per second")
    ap.add_argument("--only-tf", action="store_true", help="only section 3")
    ap.add_argument("--tf-configurations", type=int, default=60, help="configurations of the tf bag (~4.5 s each)")
    ap.add_argument("--processes", action="store_true",
                    help="only the whole-process comparison: plain rosbags program against axbycz_offline")
    ap.add_argument("--before", type=Path, help="with --processes: also time axbycz_offline of this checkout")
    ap.add_argument("--no-bytecode-cache", action="store_true",
                    help="with --processes: run the children as this environment has it (no bytecode cache)")
    args = ap.parse_args(argv)

    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench_replay."))
    work.mkdir(parents=True, exist_ok=True)
    try:
        if args.tf or args.only_tf:
            tf_throughput(work, args.tf_configurations, args.repeats)
            if args.only_tf:
                return 0
        print("Writing bags (simulator, medium noise):")
        small = work / f"replay_{args.messages}.mcap"
        if not small.exists():
            make_bag(small, args.messages)
        if args.processes:
            processes(small, args.repeats, args.before, not args.no_bytecode_cache)
            return 0
        throughput(small, args.repeats)

        print("\nPeak memory (max RSS of the axbycz_offline process):")
        rss, dt = peak_rss(small)
        print(f"  {small.name:<28} {small.stat().st_size / 1e6:8,.0f} MB bag: {rss:6.0f} MB RSS ({dt:.1f} s)")
        if not args.skip_big:
            # ~131 bytes per message in rosbags' uncompressed MCAP (record + index).
            n_big = int(args.gb * 1e9 / (small.stat().st_size / args.messages))
            big = work / f"replay_{args.gb:g}GB.mcap"
            if not big.exists():
                make_bag(big, n_big)
            rss_big, dt_big = peak_rss(big)
            print(f"  {big.name:<28} {big.stat().st_size / 1e6:8,.0f} MB bag: {rss_big:6.0f} MB RSS "
                  f"({dt_big:.1f} s, {n_big / dt_big:,.0f} msg/s)   target < 300 MB")
    finally:
        if not args.keep and args.workdir is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
