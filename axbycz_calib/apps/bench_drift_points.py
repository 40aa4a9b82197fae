"""The drift benchmark's rows for a tracker that measures a point (`core.models.POINT`).

    python -m axbycz_calib.apps.bench_drift_points [--trials 100] [--arl 50000] [--seed 0]
    axbycz_benchmark --sections drift       (after `apps.bench_drift`'s rows)

The PUMA 560 pair of `sim.points` (the paper's configurations, robots at Table II high
noise, the tracker's point at 25 um per axis), a point calibration from 100 samples
(`calibrate_points`, the noise model given), then samples with a step at a random sample
(uniform in 20..200): the marker point z by 2 mm (random direction) or X by 0.5 deg
(random axis). Prints and returns the median detection delay (samples from the first one
after the step to the alarm, both included), the share of first alarms naming the moved
transform, the steps missed within 600 samples, the false alarms before the step, and
the alarms over samples without a change (a fresh watch after each). CPU time per sample
is printed, never asserted.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from axbycz_calib.apps import bench_drift
from axbycz_calib.apps.bench_drift import Tally, step_pose
from axbycz_calib.core.drift import DriftWatch
from axbycz_calib.core.models import POINT
from axbycz_calib.core.points import calibrate_points
from axbycz_calib.sim.paper import TRUTH_TABLE_I
from axbycz_calib.sim.points import point_noise_model, point_samples

__all__ = ["SIGMA", "STEPS", "delays", "arl", "run", "markdown", "section_drift", "main"]

#: The tracker's point sigma (m per axis): a laser tracker.
SIGMA = 25e-6
#: (label, transform, rotation rad, translation m).
STEPS = (("2 mm", "z", 0.0, 0.002), ("0.5 deg", "X", math.radians(0.5), 0.0))
_MAX_AFTER = 600
NM = point_noise_model("high", SIGMA)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _samples(rng: np.random.Generator, m: int, truth: Any = TRUTH_TABLE_I) -> tuple[np.ndarray, ...]:
    """(A, B = [I, b], C) of m point samples."""
    d = point_samples(rng, m, "high", SIGMA, truth=truth)
    B = np.tile(np.eye(4), (m, 1, 1))
    B[:, :3, 3] = d.b
    return d.A, B, d.C


def _watch(rng: np.random.Generator) -> DriftWatch:
    """A point calibration from 100 samples and the watch against it."""
    A, B, C = _samples(rng, 100)
    r = calibrate_points(A, B[:, :3, 3], C, noise=NM)
    return DriftWatch((r.X, r.Y, r.Z), r.covariance, NM, model=POINT)


def delays(seed: int, trials: int) -> dict[str, Any]:
    """The detection delays per step (see the module docstring)."""
    out: dict[str, Any] = {}
    for si, (label, key, rot, tra) in enumerate(STEPS):
        tally = Tally()
        for t in range(trials):
            rng = np.random.default_rng([seed, 21, si, t])
            w = _watch(rng)
            truth = list(TRUTH_TABLE_I)
            k = "XYz".index(key)
            truth[k] = step_pose(truth[k], rot, tra, rng)  # z: Z's translation
            before = int(rng.integers(20, 201))
            pre, post = _samples(rng, before), _samples(rng, _MAX_AFTER, tuple(truth))
            tally.score(w, *(np.concatenate([p, q]) for p, q in zip(pre, post)), before, key)
        out[f"{label} {key}"] = tally.summary(trials)
        _log(f"[drift points] {label} {key}: {out[f'{label} {key}']}")
    return out


def arl(seed: int, samples: int, calibrations: int = 10) -> dict[str, Any]:
    """Alarms over `samples` without a change, spread over `calibrations` calibrations
    (a fresh watch after each alarm)."""
    alarms, secs, per = 0, 0.0, max(1, samples // calibrations)
    for j in range(calibrations):
        rng = np.random.default_rng([seed, 21, 100, j])
        w0 = _watch(rng)
        w = w0
        left = per
        while left > 0:
            A, B, C = _samples(rng, min(10_000, left))
            left -= A.shape[0]
            i = 0
            while i < A.shape[0]:
                before = w.samples
                t0 = time.process_time()
                fired = w.update(A[i:], B[i:], C[i:])
                secs += time.process_time() - t0
                if not fired:
                    break
                alarms += 1
                i += fired[0].sample + 1 - before
                w = DriftWatch(w0.poses, w0.P, NM, model=POINT)
    done = per * calibrations
    out = {"samples": done, "calibrations": calibrations, "alarms": alarms, "arl_at_least": done / max(alarms, 1),
           "ms_per_sample": 1e3 * secs / done}
    _log(f"[drift points] ARL: {out}")
    return out


def run(seed: int = 0, trials: int = 100, arl_samples: int = 50_000) -> dict[str, Any]:
    """Both parts."""
    return {"config": {"seed": seed, "trials": trials, "arl_samples": arl_samples, "point_sigma_m": SIGMA},
            "delays": delays(seed, trials), "arl": arl(seed, arl_samples)}


def section_drift(cfg: Any) -> tuple[dict[str, Any], str]:
    """The ``drift`` section of `apps.benchmark`: `bench_drift.section_drift` and these rows
    (``points``; quick: 4 trials, 20 000 samples without a change)."""
    r, md = bench_drift.section_drift(cfg)
    r["points"] = run(cfg.seed, 4 if cfg.quick else 100, 20_000 if cfg.quick else 50_000)
    return r, md + "\n\n" + markdown(r["points"])


def _f(v: Any) -> str:
    return "-" if v is None else f"{v:.1f}"


def markdown(r: dict[str, Any]) -> str:
    """The rows' markdown (a sub-section of the drift section)."""
    cfg, a = r["config"], r["arl"]
    md = ["### A point tracker (X, Y, z)", "",
          f"The same watch over the point model (`tracker_type: point`): robots at Table II high noise, the tracker's "
          f"point at {cfg['point_sigma_m'] * 1e6:.0f} um per axis, a point calibration from 100 samples, "
          f"{cfg['trials']} trials per step (seven hypotheses: X and Y 6-dof, rotation only, translation only; z).",
          "", "| step | median delay [samples] | 90 % delay | named correctly | missed (600) | false before the step "
          "| ms/sample |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for key, v in r["delays"].items():
        named = v["named_correctly"]
        md.append(f"| {key} | {_f(v['median_delay'])} | {_f(v['p90_delay'])} | "
                  f"{'-' if named is None else f'{100 * named:.1f} %'} | {v['missed']} | {v['false_before_step']} | "
                  f"{v['ms_per_sample']:.3f} |")
    md += ["", f"No change: {a['alarms']} alarm(s) in {a['samples']} samples after {a['calibrations']} point "
           f"calibrations (average run length {'>= ' if a['alarms'] == 0 else ''}{a['arl_at_least']:.0f}), "
           f"{a['ms_per_sample']:.3f} ms/sample."]
    return "\n".join(md)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_drift_points", description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--arl", type=int, default=50_000, help="samples without a change")
    a = p.parse_args(argv)
    print(markdown(run(a.seed, a.trials, a.arl)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
