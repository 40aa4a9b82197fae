"""The end-to-end demo (``make demo`` = ``python -m axbycz_calib.apps.demo --out demo_out``).

Owns the story, not the parts: it starts the live node (``calibration_node``) and the live
simulator (``axbycz_simulate --live``: two PUMA 560 arms, a tracker on one, a marker on
the other, high noise, tracker dropouts) recording what it publishes to MCAP, asks the
node's ``~/calibrate`` over ROS 2, prints X, Y, Z next to the simulator's ground truth
with their errors and 1-sigma, writes the report PNG from the node's samples, replays the
recorded bag with ``axbycz_offline`` and shows that the replay gives the live samples and
result. The node's guidance (issue 12) is given the cell's reachable poses
(``axbycz_simulate --candidate-poses``) and a target 1-sigma; after the recording the demo
asks ``~/suggest`` which pose to go to next and ``~/list_samples`` for the samples. Then
(issue 8; ``--no-tf`` skips it) the same story with the cell as real robots publish it:
``axbycz_simulate --live --tf`` sends robot_state_publisher-style trees (six joint
transforms per arm on /tf, fixed links on /tf_static, the marker on /tf) and the node reads
A, B, C from tf (``<stream>_source: tf``); its files go to ``<out>/tf/``. Every ROS
part is a separate process on a domain id of its own (localhost-only discovery). Exit code 0
when the story holds, 1 when a check fails.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.core.lie import pose_error
from axbycz_calib.data.params import NODE_NAME, Settings, load_params_file, write_params_file
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.store import SampleStore, read_samples_file
from axbycz_calib.io import result
from axbycz_calib.io.report import write_report
from axbycz_calib.io.result import rpy_deg
from axbycz_calib.ros.client import Proc, RosClient, start_node
from axbycz_calib.ros.domain import claim_domain

PROG = "axbycz_calib.apps.demo"

#: Simulator flags of the story: 30 configurations, the default 250 Hz robots and 60 Hz
#: tracker, Table II "high" noise, 30 % tracker dropouts in bursts, played 4x real time.
SIM_FLAGS = ["--configurations", "30", "--noise", "high", "--dropout", "0.3", "--dropout-burst", "0.15",
             "--seed", "2016", "--move-time", "1.5", "--settle-time", "0.5", "--dwell-time", "2.0"]
#: Node parameters of the story (everything else: config/calibration.yaml defaults); the
#: guidance's target (issue 12) is the bench_guidance one.
NODE_PARAMS = {"min_samples": 10, "target_sigma_deg": 0.1, "target_sigma_mm": 1.0}
#: issue 12: reachable pose pairs of the simulated cell the guidance picks the next one from.
CANDIDATES = 200
#: issue 8: the tf story's sources (frames: the defaults, which are the simulator's tree).
TF_PARAMS = {"sensor_robot_source": "tf", "marker_robot_source": "tf", "tracker_source": "tf"}


def _say(text: str = "") -> None:
    print(text, flush=True)


def _err(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    rot, trans = pose_error(T, T_true)
    return float(np.degrees(rot)), float(trans) * 1000.0


def _table(live: Any, truth: Any) -> list[str]:
    lines = [f"{'':22} {'':12} {'x':>9} {'y':>9} {'z':>9}   {'error':>9}  {'1-sigma':>9}"]
    worst = 0.0
    for key in ("X", "Y", "Z"):
        est, tru = live.transforms[key], truth.transforms[key]
        e_rot, e_tr = _err(est.matrix, tru.matrix)
        s_rot = math.degrees(est.sigma_rotation) if est.sigma_rotation is not None else float("nan")
        s_tr = est.sigma_translation * 1000.0 if est.sigma_translation is not None else float("nan")
        worst = max(worst, e_rot / s_rot if s_rot else 0.0, e_tr / s_tr if s_tr else 0.0)
        head = f"{key} {est.description} ({est.parent} -> {est.child})"
        lines.append(head)
        t_true, t_est = tru.matrix[:3, 3] * 1000, est.matrix[:3, 3] * 1000
        r_true, r_est = rpy_deg(tru.matrix), rpy_deg(est.matrix)
        lines.append(f"{'':4}{'translation mm':<18} {'truth':>12}" + "".join(f" {v:9.2f}" for v in t_true))
        lines.append(f"{'':22} {'live':>12}" + "".join(f" {v:9.2f}" for v in t_est)
                     + f"   {e_tr:7.2f} mm {s_tr:7.2f} mm")
        lines.append(f"{'':4}{'rpy deg':<18} {'truth':>12}" + "".join(f" {v:9.3f}" for v in r_true))
        lines.append(f"{'':22} {'live':>12}" + "".join(f" {v:9.3f}" for v in r_est)
                     + f"   {e_rot:6.3f} deg {s_rot:6.3f} deg")
    lines.append(f"(error = distance to the truth: rotation angle, translation norm; 1-sigma = the solver's RMS of "
                 f"that norm; worst error / 1-sigma here: {worst:.1f})")
    return lines


def run(out: Path, domain: int | None, rate: float, quick: bool, tf: bool = False) -> int:
    t_start = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()  # the child processes run in `out`: every path they get is absolute
    for name in ("live.mcap", "truth.yaml", "samples.jsonl", "samples.jsonl.bak", "result.yaml", "report.png",
                 "offline_result.yaml", "offline_samples.jsonl", "offline_tf.mcap", "candidate_poses.yaml"):
        (out / name).unlink(missing_ok=True)
    domain_id, _lock = claim_domain(forced=domain)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    os.environ.update(ROS_DOMAIN_ID=env["ROS_DOMAIN_ID"], ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")

    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--candidate-poses",
                        str(out / "candidate_poses.yaml"), "--candidate-count", str(CANDIDATES), "--seed", "2016",
                        "--quiet"], capture_output=True, text=True, env=env, timeout=120)
    if r.returncode != 0:
        _say(f"   axbycz_simulate --candidate-poses failed (exit {r.returncode}): {r.stderr.strip()[-800:]}")
        return 1
    params = write_params_file(out / "demo_params.yaml", dict(
        NODE_PARAMS, **(TF_PARAMS if tf else {}), samples_file=str(out / "samples.jsonl"),
        output_file=str(out / "result.yaml"), candidate_poses_file=str(out / "candidate_poses.yaml")))
    settings_values = load_params_file(params)  # the very file both the node and the replay read

    sim_flags = list(SIM_FLAGS)
    if quick:
        sim_flags[sim_flags.index("--configurations") + 1] = "14"
    if tf:
        sim_flags.append("--tf")
        _say("")
        _say("== the same from tf trees: A, B, C looked up in /tf and /tf_static, as robot_state_publisher and a "
             "tag detector publish them")
    else:
        _say("== axbycz_calib demo: AXB = YCZ calibration of two robots, live over ROS 2, then replayed offline")
    _say(f"   ROS_DOMAIN_ID={domain_id} (localhost only); everything goes to {out}/")
    _say(f"1. starting the node:  calibration_node --ros-args --params-file {params}")
    node = start_node(params, out / "node.log", env, cwd=out)
    procs = [node]
    try:
        with RosClient("axbycz_demo") as client:
            ok, msg = client.call(f"/{NODE_NAME}/calibrate", 30, proc=node)
            _say(f"   ~/calibrate before any data answers: success={ok}: {msg}")
            n_conf = sim_flags[sim_flags.index("--configurations") + 1]
            _say(f"2. starting the live simulator: two PUMA 560 arms, {n_conf} configurations, Table II high noise, "
                 f"30 % tracker dropouts,\n   robots 250 Hz, tracker 60 Hz, played {rate:g}x real time, recorded to "
                 f"{out / 'live.mcap'}")
            if tf:
                _say("   as tf trees: per arm six joint transforms on /tf and a fixed base and flange link on "
                     "/tf_static,\n   the marker on /tf (tracker -> marker_tracked); the node looks up "
                     "sensor_base -> sensor_hand, marker_base -> marker_flange, tracker -> marker_tracked")
            sim = Proc([sys.executable, "-m", "axbycz_calib.apps.simulate", "--live", "--rate", str(rate),
                        *sim_flags, "--record", str(out / "live.mcap"), "--truth-out", str(out / "truth.yaml"),
                        "--params", str(params), "--wait-subscribers", "1", "--quiet"],
                       out / "simulator.log", env, cwd=out, name="simulator")
            procs.append(sim)
            seen, t_sim, tty = 0, time.monotonic(), sys.stdout.isatty()
            while sim.p.poll() is None:
                client.spin(0.2)
                n = node.log().count(" captured at t = ")
                if n != seen:
                    seen = n
                    progress = f"   samples captured by the node: {n:3d}   ({time.monotonic() - t_sim:4.0f} s)"
                    if tty:
                        print("\r" + progress, end="", flush=True)
                    elif n % 5 == 0:
                        _say(progress)
                if time.monotonic() - t_sim > 240:
                    raise TimeoutError("the simulator did not finish within 240 s")
            if tty:
                _say()
            if sim.p.returncode != 0:
                _say(f"   simulator failed (exit {sim.p.returncode}):\n{sim.tail()}")
                return 1
            summary = sim.log().strip().splitlines()[-1]
            _say("   " + summary.replace("; ", ";\n     "))
            _say(f"   guidance (issue 12), {CANDIDATES} reachable candidate poses, target 1-sigma 0.1 deg / 1 mm:")
            ok, msg = client.call(f"/{NODE_NAME}/list_samples", 30)
            lines = msg.splitlines()
            _say(f"   ~/list_samples: {len(lines)} samples; the newest: {lines[-1] if lines else 'none'}")
            ok, msg = client.call(f"/{NODE_NAME}/suggest", 30)
            _say(f"   ~/suggest: {msg}")
            if not ok or not msg:
                return 1

            _say("3. ros2 service call /axbycz_calibration/calibrate std_srvs/srv/Trigger")
            t = time.monotonic()
            ok, msg = client.call(f"/{NODE_NAME}/calibrate", 120)
            _say(f"   answered in {time.monotonic() - t:.2f} s, success={ok}:")
            for part in msg.split("; "):
                _say(f"     {part}")
            if not ok:
                _say(f"   node log:\n{node.tail()}")
                return 1
            try:
                from tf2_msgs.msg import TFMessage

                tf = client.latched(TFMessage, "/tf_static", 10)
                if tf:
                    _say("   /tf_static (late joiner) holds: " + ", ".join(
                        f"{t.header.frame_id} -> {t.child_frame_id}" for t in tf[-1].transforms))
            except ImportError:
                _say("   (tf2_msgs not importable here: /tf_static not checked)")
    finally:
        codes = {p.name: p.stop() for p in reversed(procs)}
    if codes.get("node") not in (0, None):
        _say(f"   the node exited with {codes['node']}:\n{node.tail()}")
        return 1

    live = result.read_result(out / "result.yaml")
    truth = result.read_result(out / "truth.yaml")
    _say("")
    _say(f"4. live result ({live.samples_used} samples, {live.inliers} inliers) against the simulator's ground truth:")
    for ln in _table(live, truth):
        _say("   " + ln)

    # The report PNG from the node's own samples, through the same Pipeline.solve the node ran.
    settings = Settings.from_params(settings_values)
    live_samples = read_samples_file(out / "samples.jsonl")
    pipe = Pipeline(settings, SampleStore(None, settings.max_samples))
    pipe.store.extend(live_samples)
    outcome = pipe.solve()
    rec = result.from_calibration(outcome.result, settings, source="live",
                                  convention_warning=outcome.convention_warning)
    same_as_node = max(float(np.abs(rec.transforms[k].matrix - live.transforms[k].matrix).max()) for k in "XYZ")
    write_report(out / "report.png", live_samples.A, live_samples.B, live_samples.C, outcome.result, record=rec,
                 title="axbycz_calib demo: live node result")
    _say(f"   report written: {out / 'report.png'} (re-solved from the node's samples file: "
         f"max |difference| to the node's X, Y, Z = {same_as_node:.1e})")

    _say("")
    _say(f"5. offline replay of the recording:  axbycz_offline {out / 'live.mcap'} --params {params}")
    t = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.offline", str(out / "live.mcap"),
                        "--params", str(params), "--output", str(out / "offline_result.yaml"),
                        "--samples", str(out / "offline_samples.jsonl"), "--tf-bag", str(out / "offline_tf.mcap"),
                        "--quiet"],
                       capture_output=True, text=True, env=env, timeout=300)
    (out / "offline.log").write_text(r.stdout + r.stderr)
    if r.returncode != 0:
        _say(f"   axbycz_offline failed (exit {r.returncode}): {(r.stderr or r.stdout).strip()[-800:]}")
        return 1
    offline = result.read_result(out / "offline_result.yaml")
    off_samples = read_samples_file(out / "offline_samples.jsonl")
    same_n = len(off_samples) == len(live_samples)
    d_samples = (max(float(np.abs(getattr(off_samples, k) - getattr(live_samples, k)).max()) for k in "ABC")
                 if same_n and len(live_samples) else float("inf"))
    d_xyz = {k: float(np.abs(offline.transforms[k].matrix - live.transforms[k].matrix).max()) for k in "XYZ"}
    _say(f"   replayed in {time.monotonic() - t:.1f} s: {len(off_samples)} samples (live: {len(live_samples)}), "
         f"max |sample difference| = {d_samples:.1e}")
    _say("   max |offline - live| of the 4x4 matrices: " + ", ".join(f"{k} {v:.1e}" for k, v in d_xyz.items()))
    equal = same_n and d_samples == 0.0 and max(d_xyz.values()) <= 1e-9
    _say("   => the offline replay " + ("EQUALS the live node" if equal else "DIFFERS from the live node"))

    _say("")
    _say(f"Done in {time.monotonic() - t_start:.0f} s. Files in {out}/:")
    for name, what in (("demo_params.yaml", "the node's params file (the replay reads the same)"),
                       ("live.mcap", "the recorded streams (rosbag2 MCAP)"),
                       ("truth.yaml", "the simulator's ground truth (result schema)"),
                       ("candidate_poses.yaml", "the cell's reachable poses the guidance picks from"),
                       ("samples.jsonl", "the node's captured samples"),
                       ("result.yaml", "the node's result"),
                       ("report.png", "residuals, histograms, relative rotation axes"),
                       ("offline_result.yaml", "the replay's result"),
                       ("offline_samples.jsonl", "the replay's samples"),
                       ("offline_tf.mcap", "/tf_static with X, Y, Z, to open beside live.mcap"),
                       ("node.log, simulator.log, offline.log", "what each process printed")):
        _say(f"   {name:<40} {what}")
    return 0 if equal and same_as_node <= 1e-12 else 1


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    ap.add_argument("--domain-id", type=int, default=None,
                    help="ROS_DOMAIN_ID to use [default: a free one in 1..101]")
    ap.add_argument("--rate", type=float, default=4.0, help="simulator speed-up (default: 4)")
    ap.add_argument("--quick", action="store_true", help="14 configurations instead of 30")
    ap.add_argument("--no-tf", action="store_true", help="skip the second story, from tf trees (issue 8)")
    ap.add_argument("--only-tf", action="store_true", help="only the story from tf trees")
    a = ap.parse_args(argv)
    try:
        code = 0 if a.only_tf else run(Path(a.out), a.domain_id, a.rate, a.quick)
        if code == 0 and not a.no_tf:
            code = run(Path(a.out) / "tf", a.domain_id, a.rate, a.quick, tf=True)
        return code
    except KeyboardInterrupt:
        _say("\ninterrupted")
        return 130
    except (TimeoutError, OSError) as exc:
        _say(f"{PROG}: error: {exc}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
