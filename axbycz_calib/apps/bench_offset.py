"""Benchmark of issue 11: calibrating during comanipulation with the tracker's time offset
estimated, against the offset removed at the source and against dwell calibration.

    python -m axbycz_calib.apps.bench_offset [--recordings 50] [--duration 60] [--seed 0]
        [--live N] [--out DIR]
    axbycz_benchmark --out DIR --sections offset      # the same, as a benchmark section

Per recording r (seed + r): the simulator's comanipulation scenario (both arms moving
continuously, <= 30 deg/s and 0.2 m/s at the flanges, tracker at 60 Hz, the paper's high
noise, Table II), its tracker time offset delta_r drawn in +-80 ms from the seed (stamps
late by delta: a pose stamped t was measured at t - delta). Each recording is fed to the
very pipeline the node and the replay use (`data.pipeline.Pipeline`, messages in
publication order) four ways:

- ``estimated``: capture_mode continuous, estimate_time_offset true (delta unknown);
- ``at source``: the same recording with the offset removed from the stamps (the same
  motion and noise, only the tracker stamps differ), continuous, no estimation;
- ``ignored``: the same recording, continuous, the offset neither known nor estimated;
- ``auto dwell``: a dwell recording (move, settle, dwell) of the same duration and offset,
  capture_mode auto.

It prints (and writes to DIR/bench_offset.md and .json) |delta error| median and 95th
percentile, the share of recordings whose true delta lies within 3 reported sigmas, and
the X, Y, Z errors of each way (eq. 69-70, deg and mm). ``--live N`` also plays the first N
recordings through the live node (`axbycz_simulate --live` and the calibration node, real
rclpy over DDS) and compares its ~/calibrate answer with the offline one. Timing is printed,
never asserted.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.core.lie import pose_error
from axbycz_calib.data.params import Settings, write_params_file
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.store import read_samples_file
from axbycz_calib.io import result
from axbycz_calib.ros.client import Proc, RosClient, start_node
from axbycz_calib.ros.domain import claim_domain
from axbycz_calib.sim.paper import PAPER_NOISE
from axbycz_calib.sim.settings import COMANIPULATION_OFFSET, StreamSettings, comanipulation_offset
from axbycz_calib.sim.streams import StreamArrays, generate, merge_order

__all__ = ["WAYS", "recording", "solve_way", "run", "live_check", "main", "section_offset"]

WAYS = ("estimated", "at source", "ignored", "auto dwell")
_KEYS = ("X", "Y", "Z")


def recording(seed: int, duration: float, way: str) -> tuple[StreamSettings, dict[str, StreamArrays]]:
    """The simulated streams of recording `seed` for one way (see the module docstring)."""
    delta = comanipulation_offset(seed)
    if way == "auto dwell":
        # configurations enough for `duration`, then cut to it (whole configurations)
        s = StreamSettings(configurations=max(2, int(duration / 4.5) + 1), noise=PAPER_NOISE["high"],
                           time_offset=delta, seed=seed)
        plan, streams, _ = generate(s)
        while plan.duration > duration and s.configurations > 2:
            s = StreamSettings(configurations=s.configurations - 1, noise=PAPER_NOISE["high"],
                               time_offset=delta, seed=seed)
            plan, streams, _ = generate(s)
        return s, streams
    s = StreamSettings(configurations=int(duration) + 10, scenario="comanipulation", duration=duration,
                       noise=PAPER_NOISE["high"], time_offset=0.0 if way == "at source" else delta, seed=seed)
    return s, generate(s)[1]


def settings_for(way: str) -> Settings:
    """The node parameters of a way (samples kept in memory; the conventions check off: the
    simulator's conventions are right, and it would only cost time)."""
    params: dict[str, Any] = {"samples_file": "", "check_conventions": False, "max_samples": 100000}
    if way == "auto dwell":
        params["capture_mode"] = "auto"
        params["min_samples"] = 5  # one sample per dwell: ~13 in 60 s
    else:
        params["capture_mode"] = "continuous"
        params["estimate_time_offset"] = way == "estimated"
    return Settings.from_params(params)


def feed(pl: Pipeline, sim: StreamSettings, streams: dict[str, StreamArrays]) -> None:
    """Every message to the pipeline in publication (log) order, as the node receives them."""
    _, sid, idx = merge_order(streams)
    frames = {k: sim.frame_id(k) for k in "ABC"}
    for i, j in zip(sid.tolist(), idx.tolist()):
        key = "ABC"[i]
        a = streams[key]
        pl.add_pose(key, (int(a.stamp_ns[j]) * 1e-9 + sim.start_time, frames[key],
                          tuple(a.position[j].tolist()), tuple(a.quaternion[j].tolist())))


def solve_way(seed: int, duration: float, way: str) -> dict[str, Any]:
    """One way on one recording: the errors, delta and its sigma, sample count, solve time."""
    sim, streams = recording(seed, duration, way)
    pl = Pipeline(settings_for(way))
    feed(pl, sim, streams)
    row: dict[str, Any] = {"seed": seed, "way": way, "samples": len(pl), "true_delta": sim.time_offset}
    t = time.perf_counter()
    try:
        res = pl.solve().result
    except CalibrationError as exc:
        row["error"] = str(exc)
        return row
    row["solve_s"] = time.perf_counter() - t
    for key, T, T0 in zip(_KEYS, (res.X, res.Y, res.Z), sim.truth):
        er, et = pose_error(T, T0)
        row[key] = (math.degrees(float(er)), float(et) * 1e3)
    to = res.time_offset
    if to is not None:
        row["delta"] = to.value
        row["sigma"] = to.sigma
    return row


def _med(rows: list[dict], key: str, i: int) -> float:
    vals = [r[key][i] for r in rows if key in r]
    return float(np.median(vals)) if vals else math.nan


def summarize(rows: list[dict], duration: float) -> tuple[dict[str, Any], str]:
    """Figures and the markdown of the rows of every way."""
    by = {w: [r for r in rows if r["way"] == w] for w in WAYS}
    est = [r for r in by["estimated"] if r.get("sigma") is not None]
    err = np.array([abs(r["delta"] - r["true_delta"]) for r in est]) * 1e3
    cover = np.array([abs(r["delta"] - r["true_delta"]) <= 3.0 * r["sigma"] for r in est])
    sig = np.array([r["sigma"] for r in est]) * 1e3
    n = len(by["estimated"])
    fig: dict[str, Any] = {
        "recordings": n, "duration_s": duration,
        "estimated_ok": len(est),
        "delta_abs_error_ms": {"median": float(np.median(err)) if err.size else None,
                               "p95": float(np.percentile(err, 95)) if err.size else None,
                               "max": float(err.max()) if err.size else None},
        "reported_sigma_ms_median": float(np.median(sig)) if sig.size else None,
        "within_3_sigma": float(cover.mean()) if cover.size else None,
        "failures": {w: [r.get("error") for r in by[w] if "error" in r] for w in WAYS},
        "median_errors": {w: {k: [_med(by[w], k, 0), _med(by[w], k, 1)] for k in _KEYS} for w in WAYS},
        "median_samples": {w: float(np.median([r["samples"] for r in by[w]])) if by[w] else None for w in WAYS},
        "median_solve_s": {w: float(np.median([r["solve_s"] for r in by[w] if "solve_s" in r]))
                           if any("solve_s" in r for r in by[w]) else None for w in WAYS},
    }
    me = fig["median_errors"]
    ratio = {k: [me["estimated"][k][i] / me["at source"][k][i] for i in (0, 1)] for k in _KEYS}
    fig["ratio_estimated_to_at_source"] = ratio
    worst = max(max(v) for v in ratio.values())
    fig["ratio_worst"] = worst
    d = fig["delta_abs_error_ms"]
    lines = [
        f"{n} recordings of {duration:g} s (seeds {rows[0]['seed']}..{rows[-1]['seed']}), comanipulation, "
        f"high noise, tracker offset drawn in +-{COMANIPULATION_OFFSET * 1e3:g} ms. "
        f"Estimated on {len(est)} of {n}.",
        "",
        f"- |delta error|: median **{d['median']:.3f} ms**, 95th percentile **{d['p95']:.3f} ms**, "
        f"max {d['max']:.3f} ms (goal: median < 0.5 ms, 95 % < 2 ms); reported 1-sigma median "
        f"{fig['reported_sigma_ms_median']:.3f} ms",
        f"- truth within 3 reported sigmas: **{100 * fig['within_3_sigma']:.0f} %** of recordings (goal >= 95 %)",
        f"- X, Y, Z error, estimated / at source (median over recordings): worst ratio **{worst:.2f}x** "
        "(goal <= 1.2x)",
        "",
        "| way | samples (median) | solve s (median) | X deg | X mm | Y deg | Y mm | Z deg | Z mm |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for w in WAYS:
        e = me[w]
        ts = fig["median_solve_s"][w]
        cells = " | ".join(f"{e[k][0]:.4f} | {e[k][1]:.3f}" for k in _KEYS)
        lines.append(f"| {w} | {fig['median_samples'][w]:g} | {ts:.3f} | {cells} |" if ts is not None
                     else f"| {w} | {fig['median_samples'][w]:g} | - | {cells} |")
    fails = {w: len(v) for w, v in fig["failures"].items() if v}
    if fails:
        lines += ["", "Failed solves: " + ", ".join(f"{w}: {k}" for w, k in fails.items())]
    return fig, "\n".join(lines)


def run(recordings: int, duration: float, seed: int, log: Any = print) -> tuple[dict[str, Any], str, list]:
    """Every way on every recording; (figures, markdown, rows)."""
    rows = []
    t0 = time.perf_counter()
    for r in range(recordings):
        for way in WAYS:
            rows.append(solve_way(seed + r, duration, way))
        e = rows[-4]
        if "delta" in e and e.get("sigma") is not None:
            log(f"[offset] recording {r + 1}/{recordings}: delta {1e3 * e['true_delta']:+.2f} ms, "
                f"estimated {1e3 * e['delta']:+.3f} +- {1e3 * e['sigma']:.3f} ms "
                f"({time.perf_counter() - t0:.0f} s)")
        else:
            log(f"[offset] recording {r + 1}/{recordings}: {e.get('error')}")
    fig, md = summarize(rows, duration)
    return fig, md, rows


def _same_samples(a: Any, b: Any) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if (x is None) != (y is None):
            return False
        if x is not None and not np.array_equal(x, y, equal_nan=True):
            return False
    return True


def live_check(n: int, duration: float, seed: int, rate: float, log: Any = print,
               keep: Path | None = None) -> tuple[dict[str, Any], str]:
    """The first n recordings through the live node: `axbycz_simulate --live --clock
    --scenario comanipulation` publishing (real rclpy over DDS, a ROS domain of its own) to
    the calibration node (continuous, estimate_time_offset), ~/calibrate called after the
    recording; the node's samples file and answer compared with the in-process pipeline
    fed the same recording and with `axbycz_offline` replaying the recorded bag."""
    domain, _lock = claim_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    rows = []
    with RosClient("bench_offset") as client, tempfile.TemporaryDirectory(prefix="bench_offset_") as tmpdir:
        if keep is not None:
            tmpdir = str(keep)
        for r in range(n):
            sd = seed + r
            tmp = Path(tmpdir) / f"rec{sd}"
            tmp.mkdir()
            params = {**settings_for("estimated").as_params(), "samples_file": str(tmp / "live.jsonl"),
                      "output_file": str(tmp / "live.yaml"), "use_sim_time": True, "publish_tf": False,
                      "qos_depth": 5000}  # a shared machine: no message lost behind a slow moment
            pfile = write_params_file(tmp / "node.yaml", params)
            node = start_node(pfile, tmp / "node.log", env, cwd=tmp)
            row: dict[str, Any] = {"seed": sd}
            try:
                client.wait_for_service("/axbycz_calibration/calibrate", proc=node)
                sim = Proc([sys.executable, "-m", "axbycz_calib.apps.simulate", "--live", "--clock",
                            "--rate", str(rate), "--scenario", "comanipulation", "--duration", str(duration),
                            "--configurations", str(int(duration) + 10), "--seed", str(sd),
                            "--record", str(tmp / "live.mcap"), "--wait-subscribers", "1", "--qos-depth", "5000",
                            "--quiet"],
                           tmp / "sim.log", env, cwd=tmp, name="sim")
                t0 = time.monotonic()
                while sim.p.poll() is None and time.monotonic() < t0 + 10 * duration / rate + 120:
                    client.spin(0.2)
                if sim.wait(10) != 0:
                    raise RuntimeError(f"simulator failed: {sim.tail()}")
                client.spin(2.0)  # the node may still be working through its queue
                ok, message = client.call("/axbycz_calibration/calibrate", timeout=300)
                row["answer"] = message
                row["ok"] = bool(ok)
            finally:
                node.stop()
            off = subprocess.run(
                [sys.executable, "-m", "axbycz_calib.apps.offline", str(tmp / "live.mcap"), "--quiet",
                 "--params", str(pfile), "--samples", str(tmp / "offline.jsonl"),
                 "--output", str(tmp / "offline.yaml")],
                capture_output=True, text=True, env=env, timeout=600)
            row["offline_rc"] = off.returncode
            # the in-process pipeline on the same recording (its stamps start at another epoch
            # than the live run's wall clock: equal up to rounding, not bit for bit)
            mine = solve_way(sd, duration, "estimated")
            live_s = read_samples_file(tmp / "live.jsonl")
            row["samples"] = (len(live_s), len(read_samples_file(tmp / "offline.jsonl")), mine["samples"])
            if row.get("ok") and off.returncode == 0:
                lr, orr = result.read_result(tmp / "live.yaml"), result.read_result(tmp / "offline.yaml")
                row["live_equals_offline"] = (
                    _same_samples(live_s, read_samples_file(tmp / "offline.jsonl"))
                    and lr.time_offset == orr.time_offset
                    and all(np.array_equal(lr.transforms[k].matrix, orr.transforms[k].matrix) for k in _KEYS))
                if "delta" in mine and lr.time_offset:
                    row["delta_live_minus_in_process_ms"] = 1e3 * (lr.time_offset["value"] - mine["delta"])
                lt = lr.time_offset or {}
                row["delta_live_ms"] = 1e3 * lt["value"] if "value" in lt else None
                row["sigma_live_ms"] = 1e3 * lt["sigma"] if lt.get("sigma") is not None else None
                row["true_delta_ms"] = 1e3 * comanipulation_offset(sd)
            rows.append(row)
            log(f"[offset live] recording {r + 1}/{n}: {row}")
    same = sum(bool(r.get("live_equals_offline")) for r in rows)
    md = [f"Live node (`axbycz_simulate --live --clock --rate {rate:g} --scenario comanipulation` -> calibration "
          "node, continuous + estimate_time_offset, real rclpy over DDS): "
          f"{same} of {n} recordings gave samples and a ~/calibrate answer identical bit for bit (samples file, "
          "delta, X, Y, Z) to `axbycz_offline` replaying the recorded bag.", "",
          "| seed | samples live / offline / in-process | live = offline | delta true ms | delta live ms (1-sigma) "
          "| live - in-process ms |",
          "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        dl = r.get("delta_live_ms")
        diff = r.get("delta_live_minus_in_process_ms")
        md.append(f"| {r['seed']} | {' / '.join(str(k) for k in r['samples'])} | "
                  f"{'yes' if r.get('live_equals_offline') else 'NO'} | "
                  f"{r.get('true_delta_ms', float('nan')):+.2f} | "
                  + (f"{dl:+.3f} ({r['sigma_live_ms']:.3f})" if dl is not None else str(r.get("answer")))
                  + (f" | {diff:+.2g} |" if diff is not None else " | - |"))
    return {"rows": rows, "identical": same}, "\n".join(md)


def section_offset(cfg: Any, cache: dict, out: Path) -> tuple[dict, str]:
    """The benchmark section: 50 recordings of 60 s (quick: 3 of 20 s)."""
    n, dur = (3, 20.0) if getattr(cfg, "quick", False) else (50, 60.0)
    fig, md, _ = run(n, dur, int(getattr(cfg, "seed", 0)))
    return fig, "## Comanipulation: continuous capture with time-offset estimation (issue 11)\n\n" + md


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_offset", description=__doc__.split("\n")[0])
    p.add_argument("--recordings", type=int, default=50, help="number of recordings (seeds seed..)")
    p.add_argument("--duration", type=float, default=60.0, help="s per recording")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--live", type=int, default=0, metavar="N",
                   help="also play the first N recordings through the live node and compare")
    p.add_argument("--rate", type=float, default=4.0, help="--live: playback speed factor")
    p.add_argument("--out", type=Path, default=None, help="write bench_offset.md / .json here")
    a = p.parse_args(argv)
    if a.recordings < 1 or not a.duration > 0:
        p.error("--recordings >= 1 and --duration > 0")
    fig, md, rows = run(a.recordings, a.duration, a.seed)
    print(md, flush=True)
    if a.live:
        live_fig, live_md = live_check(a.live, a.duration, a.seed, a.rate)
        fig["live"] = live_fig
        md += "\n\n" + live_md
        print(live_md, flush=True)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "bench_offset.md").write_text(md + "\n")
        (a.out / "bench_offset.json").write_text(json.dumps({"figures": fig, "rows": rows}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
