"""Benchmark of calibrating while moving with the tracker's time offset estimated: its
accuracy, whether its 1-sigma is honest, and whether it follows a shift of the stamps.

    python -m axbycz_calib.apps.bench_offset [--sessions 100] [--dwell-sessions 100]
        [--duration 60] [--seed 0] [--live N] [--out DIR]
    axbycz_benchmark --out DIR --sections offset      # the same, as a benchmark section

Session r (seed + r) of a kind: ``continuous`` (the simulator's comanipulation scenario:
both arms moving continuously, <= 30 deg/s and 0.2 m/s at the flanges) or ``dwell`` (move,
settle, dwell, of about the same duration); robots at 200 Hz, tracker at 60 Hz, the
paper's high noise (Table II) with the robots' error a smooth function of their joint
configuration (``robot_error="kinematic"``: neighbouring samples of one motion share most
of it, as a real arm's kinematic error). Each session is recorded once and replayed with
its tracker stamps late by each of `OFFSETS` (the same poses, only the tracker's stamps
shifted; a pose stamped t was measured at t - delta), every one fed in publication order
to the very pipeline the node and the replay use (`data.pipeline.Pipeline`,
capture_mode continuous, estimate_time_offset true, delta unknown).

It prints (and writes to DIR/bench_offset.md and .json), per kind: |delta error| median,
95th percentile and max per offset; the share of estimates within 3 reported sigmas and a
histogram of error / sigma; the equivariance (estimate at offset s minus estimate at 0,
minus s: the same recording, stamps shifted by s); and the X, Y, Z errors (eq. 69-70, deg
and mm) of the offset sessions against the 0 ms sessions. ``--live N`` also plays N
recordings through the live node (`axbycz_simulate --live` and the calibration node, real
rclpy over DDS) and compares its ~/calibrate answer with the offline one. Timing is
printed, never asserted.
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
from dataclasses import replace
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
from axbycz_calib.sim.settings import StreamSettings, comanipulation_offset
from axbycz_calib.sim.streams import StreamArrays, generate, merge_order

__all__ = ["KINDS", "OFFSETS", "session", "shifted", "solve", "run", "live_check", "main", "section_offset"]

KINDS = ("continuous", "dwell")
#: The tracker offsets (s, stamps late) every session is replayed with.
OFFSETS = (0.0, 0.045, -0.080)
_KEYS = ("X", "Y", "Z")
#: Histogram of error / sigma: bin edges (outer bins open).
_EDGES = (-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0)


def session(seed: int, duration: float, kind: str, robot_rate: float = 200.0,
            robot_error: str = "kinematic") -> tuple[StreamSettings, dict[str, StreamArrays]]:
    """The simulated streams of session `seed` of a kind, tracker stamps not shifted."""
    if kind == "dwell":
        s = StreamSettings(configurations=max(2, int(duration / 4.5) + 1), noise=PAPER_NOISE["high"],
                           robot_rate=robot_rate, robot_error=robot_error, seed=seed)
    else:
        s = StreamSettings(configurations=int(duration) + 10, scenario="comanipulation", duration=duration,
                           noise=PAPER_NOISE["high"], robot_rate=robot_rate, robot_error=robot_error, seed=seed)
    return s, generate(s)[1]


def shifted(sim: StreamSettings, streams: dict[str, StreamArrays], delta: float
            ) -> tuple[StreamSettings, dict[str, StreamArrays]]:
    """The same recording with the tracker's stamps late by `delta` more (s): the poses and
    the robots' stamps unchanged; a message is published at its stamp at the earliest."""
    b = streams["B"]
    stamp = b.stamp_ns + int(round(delta * 1e9))
    log = np.maximum(np.rint(b.true_time * 1e9).astype(np.int64), stamp)
    out = dict(streams, B=StreamArrays(stamp, log, b.position, b.quaternion, b.true_time))
    return replace(sim, time_offset=sim.time_offset + delta), out


def settings_for() -> Settings:
    """The node parameters of every session (samples kept in memory; the conventions check
    off: the simulator's conventions are right, and it would only cost time)."""
    return Settings.from_params({"samples_file": "", "check_conventions": False, "max_samples": 100000,
                                 "capture_mode": "continuous", "estimate_time_offset": True})


def feed(pl: Pipeline, sim: StreamSettings, streams: dict[str, StreamArrays]) -> None:
    """Every message to the pipeline in publication (log) order, as the node receives them."""
    _, sid, idx = merge_order(streams)
    frames = {k: sim.frame_id(k) for k in "ABC"}
    for i, j in zip(sid.tolist(), idx.tolist()):
        key = "ABC"[i]
        a = streams[key]
        pl.add_pose(key, (int(a.stamp_ns[j]) * 1e-9 + sim.start_time, frames[key],
                          tuple(a.position[j].tolist()), tuple(a.quaternion[j].tolist())))


def solve(sim: StreamSettings, streams: dict[str, StreamArrays]) -> dict[str, Any]:
    """One replay: the X, Y, Z errors, delta and its sigma, sample count, solve time."""
    pl = Pipeline(settings_for())
    feed(pl, sim, streams)
    row: dict[str, Any] = {"seed": sim.seed, "samples": len(pl), "true_delta": sim.time_offset}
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
    if to is not None and to.sigma is not None:
        row["delta"] = to.value
        row["sigma"] = to.sigma
        row["note"] = to.note
    return row


def _med(rows: list[dict], key: str, i: int) -> float:
    vals = [r[key][i] for r in rows if key in r]
    return float(np.median(vals)) if vals else math.nan


def _pct(x: np.ndarray, q: float) -> float | None:
    return float(np.percentile(x, q)) if x.size else None


def summarize(rows: list[dict], kind: str, duration: float) -> tuple[dict[str, Any], str]:
    """Figures and the markdown of one kind's rows (every offset of every session)."""
    est = [r for r in rows if r.get("sigma") is not None]
    seeds = sorted({r["seed"] for r in rows})
    fig: dict[str, Any] = {"kind": kind, "sessions": len(seeds), "duration_s": duration,
                           "solves": len(rows), "estimated": len(est),
                           "failures": [f"seed {r['seed']}, {1e3 * r['true_delta']:+g} ms: {r['error']}"
                                        for r in rows if "error" in r]}
    per: dict[str, Any] = {}
    for off in OFFSETS:
        e = np.array([abs(r["delta"] - r["true_delta"]) for r in est if r["true_delta"] == off]) * 1e3
        per[f"{1e3 * off:g}"] = {"median": _pct(e, 50), "p95": _pct(e, 95), "max": float(e.max()) if e.size else None,
                                  "n": int(e.size)}
    err = np.array([abs(r["delta"] - r["true_delta"]) for r in est]) * 1e3
    z = np.array([(r["delta"] - r["true_delta"]) / r["sigma"] for r in est])
    sig = np.array([r["sigma"] for r in est]) * 1e3
    fig["delta_abs_error_ms"] = {"median": _pct(err, 50), "p95": _pct(err, 95),
                                 "max": float(err.max()) if err.size else None, "per_offset": per}
    fig["sigma_ms_median"] = _pct(sig, 50)
    fig["within_3_sigma"] = float(np.mean(np.abs(z) <= 3.0)) if z.size else None
    fig["within_1_sigma"] = float(np.mean(np.abs(z) <= 1.0)) if z.size else None
    fig["error_over_sigma_sd"] = float(np.std(z)) if z.size else None
    edges = np.array([-np.inf, *_EDGES, np.inf])
    hist = np.histogram(z, bins=edges)[0] if z.size else np.zeros(len(edges) - 1, dtype=int)
    fig["histogram_error_over_sigma"] = {"edges": list(_EDGES), "counts": [int(c) for c in hist]}
    fig["warned_correlated"] = int(sum(bool(r.get("note")) for r in est))
    # equivariance: the same recording, stamps shifted by s
    by = {(r["seed"], r["true_delta"]): r for r in est}
    eqv = {}
    for off in OFFSETS[1:]:
        d = np.array([abs((by[(sd, off)]["delta"] - by[(sd, 0.0)]["delta"]) - off) for sd in seeds
                      if (sd, off) in by and (sd, 0.0) in by]) * 1e3
        eqv[f"{1e3 * off:g}"] = {"max": float(d.max()) if d.size else None, "p95": _pct(d, 95),
                                 "within_0.1ms": float(np.mean(d <= 0.1)) if d.size else None, "n": int(d.size)}
    fig["equivariance_ms"] = eqv
    zero = [r for r in rows if r["true_delta"] == 0.0]
    me = {f"{1e3 * off:g}": {k: [_med([r for r in rows if r["true_delta"] == off], k, i) for i in (0, 1)]
                              for k in _KEYS} for off in OFFSETS}
    fig["median_errors"] = me
    ratio = max(me[f"{1e3 * off:g}"][k][i] / me["0"][k][i] for off in OFFSETS[1:] for k in _KEYS for i in (0, 1))
    fig["xyz_ratio_worst"] = ratio
    fig["median_samples"] = float(np.median([r["samples"] for r in zero])) if zero else None
    ts = [r["solve_s"] for r in rows if "solve_s" in r]
    fig["median_solve_s"] = float(np.median(ts)) if ts else None
    d = fig["delta_abs_error_ms"]
    lines = [
        f"### {kind}: {len(seeds)} sessions of {duration:g} s (seeds {seeds[0]}..{seeds[-1]}) x offsets "
        f"{', '.join(f'{1e3 * o:g}' for o in OFFSETS)} ms; estimated in {len(est)} of {len(rows)} replays, "
        f"{fig['median_samples']:g} samples and {fig['median_solve_s']:.2f} s per solve (medians)",
        "",
        f"- |delta error|: median **{d['median']:.3f} ms**, 95th percentile **{d['p95']:.3f} ms**, max "
        f"{d['max']:.3f} ms (goal: median < 0.5 ms, 95 % < 2 ms); reported 1-sigma median "
        f"{fig['sigma_ms_median']:.3f} ms",
        f"- within 3 reported sigmas: **{100 * fig['within_3_sigma']:.1f} %** (goal >= 95 %); within 1 sigma "
        f"{100 * fig['within_1_sigma']:.1f} % (68 % if Gaussian); sd of error / sigma "
        f"{fig['error_over_sigma_sd']:.2f}; "
        f"correlated-samples warning in {fig['warned_correlated']} of {len(est)}",
        "- equivariance, |(estimate at s) - (estimate at 0) - s| on the same recording: "
        + "; ".join(f"s = {k} ms: max **{v['max']:.4f} ms**, {100 * v['within_0.1ms']:.0f} % within 0.1 ms"
                    for k, v in eqv.items() if v["max"] is not None) + " (goal: within 0.1 ms)",
        f"- X, Y, Z error of the offset sessions / the 0 ms sessions (medians): worst ratio **{ratio:.3f}x** "
        "(goal <= 1.2x)",
        "",
        "| offset ms | |error| median ms | 95 % ms | max ms | X deg | X mm | Y deg | Y mm | Z deg | Z mm |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for key, v in per.items():
        cells = " | ".join(f"{me[key][k][0]:.4f} | {me[key][k][1]:.3f}" for k in _KEYS)
        lines.append(f"| {key} | {v['median']:.3f} | {v['p95']:.3f} | {v['max']:.3f} | {cells} |"
                     if v["n"] else f"| {key} | - | - | - | {cells} |")
    labels = ["< -3"] + [f"{a:g} .. {b:g}" for a, b in zip(_EDGES[:-1], _EDGES[1:])] + ["> 3"]
    lines += ["", "Histogram of error / reported sigma:", "",
              "| error / sigma | " + " | ".join(labels) + " |", "| --- |" + " --- |" * len(labels),
              "| estimates | " + " | ".join(str(c) for c in fig["histogram_error_over_sigma"]["counts"]) + " |"]
    if fig["failures"]:
        lines += ["", f"Failed solves ({len(fig['failures'])}): " + "; ".join(fig["failures"][:5])]
    return fig, "\n".join(lines)


def run(sessions: int, duration: float, seed: int, dwell_sessions: int | None = None,
        log: Any = print) -> tuple[dict[str, Any], str, list]:
    """Every offset of every session of each kind; (figures, markdown, rows)."""
    rows: list[dict] = []
    figs: dict[str, Any] = {}
    md: list[str] = []
    t0 = time.perf_counter()
    for kind, n in (("continuous", sessions), ("dwell", sessions if dwell_sessions is None else dwell_sessions)):
        krows = []
        for r in range(n):
            sim, streams = session(seed + r, duration, kind)
            for off in OFFSETS:
                row = solve(*shifted(sim, streams, off))
                row["kind"] = kind
                krows.append(row)
            e = krows[-len(OFFSETS):]
            log(f"[offset] {kind} {r + 1}/{n}: " + ", ".join(
                f"{1e3 * x['true_delta']:+g} -> {1e3 * x['delta']:+.3f} +- {1e3 * x['sigma']:.3f}" if "delta" in x
                else f"{1e3 * x['true_delta']:+g}: {x.get('error')}" for x in e)
                + f" ms ({time.perf_counter() - t0:.0f} s)")
        if n:
            figs[kind], text = summarize(krows, kind, duration)
            md.append(text)
        rows += krows
    figs["total_s"] = time.perf_counter() - t0
    return figs, "\n\n".join(md), rows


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
            params = {**settings_for().as_params(), "samples_file": str(tmp / "live.jsonl"),
                      "output_file": str(tmp / "live.yaml"), "use_sim_time": True, "publish_tf": False,
                      "qos_depth": 5000}  # a shared machine: no message lost behind a slow moment
            pfile = write_params_file(tmp / "node.yaml", params)
            node = start_node(pfile, tmp / "node.log", env, cwd=tmp)
            row: dict[str, Any] = {"seed": sd}
            try:
                client.wait_for_service("/axbycz_calibration/calibrate", proc=node)
                sim = Proc([sys.executable, "-m", "axbycz_calib.apps.simulate", "--live", "--clock",
                            "--rate", str(rate), "--scenario", "comanipulation", "--duration", str(duration),
                            "--robot-rate", "200", "--robot-error", "kinematic",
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
            mine = solve(*shifted(*session(sd, duration, "continuous"), comanipulation_offset(sd)))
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
    """The benchmark section: 100 sessions of 60 s of each kind (quick: 3 of 20 s)."""
    n, dur = (3, 20.0) if getattr(cfg, "quick", False) else (100, 60.0)
    fig, md, _ = run(n, dur, int(getattr(cfg, "seed", 0)))
    return fig, "## Calibrating while moving: the time offset estimated\n\n" + md


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_offset", description=__doc__.split("\n")[0])
    p.add_argument("--sessions", type=int, default=100, help="continuous sessions (seeds seed..)")
    p.add_argument("--dwell-sessions", type=int, default=None, help="dwell sessions [default: --sessions]")
    p.add_argument("--duration", type=float, default=60.0, help="s per session")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--live", type=int, default=0, metavar="N",
                   help="also play the first N continuous sessions through the live node and compare")
    p.add_argument("--rate", type=float, default=4.0, help="--live: playback speed factor")
    p.add_argument("--out", type=Path, default=None, help="write bench_offset.md / .json here")
    a = p.parse_args(argv)
    if a.sessions < 0 or (a.dwell_sessions or 0) < 0 or not a.duration > 0:
        p.error("--sessions, --dwell-sessions >= 0 and --duration > 0")
    fig, md, rows = run(a.sessions, a.duration, a.seed, a.dwell_sessions)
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
