"""Benchmark of the collection guidance (issue 12, parts 1-4): its cost per capture, and
how many samples following its hints saves against random poses.

    python -m axbycz_calib.apps.bench_guidance [--runs 50] [--seed 0] [--ms 100,200,300,400,500]
                                               [--target-deg 0.1] [--target-mm 1.0] [--max-samples 200]
                                               [--reach puma|ideal|pool] [--pool 500] [--sections timing,hints]
                                               [--json out.json]

Prints the figures (nothing is asserted):

* ``timing``: `data.guidance.Guide.update` after a capture for m = 100 .. 500 samples
  (paper protocol, Table II medium noise, the previous estimate kept as the start, as the
  pipeline runs it), median and max of 7 captures per m, with the candidate motions and
  with ``--pool`` candidate poses (random reachable PUMA pairs). Goal: <= 20 ms.
* ``hints``: the PUMA 560 pair of `sim.paper` (random joint configurations within the
  joint limits, the marker in the tracker's view, Table I truth) with the paper's high
  noise (Table II, drawn Gaussian with the model's covariance so the guidance is given the
  true noise model). From the same random first sample, each run adds samples until every
  predicted 1-sigma of X, Y, Z is below the target: (a) following the hint, the next pose
  being the closest reachable pose to the recommended motion (bounded least-squares
  inverse kinematics from the current joints and two random starts, the marker kept in
  view by a penalty; the next-best candidate when that fails, after three a random pose),
  (b) random reachable poses (`sim.paper.sample_joint_pairs`). The median count over the
  runs, and the ratio (goal: <= 0.6). A run stops at ``--max-samples`` (counted as that
  many). ``--reach ideal`` takes the hint's motion exactly (no joint limits, no view):
  the ceiling of the hints themselves. ``--reach pool``: the guide is given ``--pool``
  candidate poses (random reachable pairs of the same sampler, drawn once per run, as a
  ``candidate_poses_file`` of the cell would list them) and the next pose is the one it
  names.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from axbycz_calib.core import guidance as core_guidance
from axbycz_calib.core.lie import log_so3
from axbycz_calib.core.residuals import b_from
from axbycz_calib.data.candidate_poses import CandidatePoses
from axbycz_calib.data.guidance import Guide
from axbycz_calib.data.params import Settings
from axbycz_calib.data.store import Samples
from axbycz_calib.sim import paper
from axbycz_calib.sim.puma import PUMA560_QLIM, puma560_fk

__all__ = ["main", "bench_timing", "bench_hints", "section_guidance"]

_VIEW = paper.ViewLimits()
_IK_SCALE = 0.3  # m per rad in the IK residual
#: Candidates tried (best first) before a random pose is taken.
_TRIES = 3
_IK_STARTS = 2


def _settings(level: str | None, target_deg: float = 0.0, target_mm: float = 0.0) -> Settings:
    params: dict[str, Any] = {"samples_file": "", "target_sigma_deg": target_deg, "target_sigma_mm": target_mm}
    if level is not None:
        nm = paper.noise_model(level)
        params.update({
            "noise_rot_a_deg": math.degrees(nm.rot_a), "noise_trans_a_mm": nm.trans_a * 1e3,
            "noise_rot_b_deg": math.degrees(nm.rot_b), "noise_trans_b_mm": nm.trans_b * 1e3,
            "noise_rot_c_deg": math.degrees(nm.rot_c), "noise_trans_c_mm": nm.trans_c * 1e3,
        })
    return Settings.from_params(params)


def _pool(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, CandidatePoses]:
    """n random reachable PUMA pairs in view: joints (n, 6) twice and the candidate poses."""
    qa, qc = paper.sample_joint_pairs(rng, n)
    return qa, qc, CandidatePoses(puma560_fk(qa), puma560_fk(qc), tuple(f"p{i}" for i in range(n)))


def bench_timing(ms: Sequence[int], seed: int, pool: int = 0) -> list[dict[str, float]]:
    """Guide.update time after one capture at each m (ms): median and max of 7; with `pool`
    candidate poses when > 0."""
    d = paper.paper_samples(np.random.default_rng(seed), max(ms) + 8, "medium", gaussian=True)
    s = _settings(None)
    poses = _pool(np.random.default_rng([seed, 9]), pool)[2] if pool else None
    out = []
    for m in ms:
        g = Guide(poses)
        g.update(Samples(d.A[: m - 1], d.B[: m - 1], d.C[: m - 1], np.arange(m - 1.0)), s)
        ts = []
        for k in range(7):  # seven successive captures m .. m + 6
            n = m + k
            smp = Samples(d.A[:n], d.B[:n], d.C[:n], np.arange(float(n)))
            t0 = time.perf_counter()
            g.update(smp, s)
            ts.append(time.perf_counter() - t0)
        out.append({"m": m, "median_ms": float(np.median(ts)) * 1e3, "max_ms": float(np.max(ts)) * 1e3})
        print(f"  m = {m:4d}: {out[-1]['median_ms']:6.1f} ms median, {out[-1]['max_ms']:6.1f} ms max", flush=True)
    return out


class _Run:
    """One collection: true joints and poses, the noisy samples, the guide."""

    def __init__(self, rng: np.random.Generator, qa: np.ndarray, qc: np.ndarray, level: paper.NoiseLevel,
                 settings: Settings, pool: tuple[np.ndarray, np.ndarray, CandidatePoses] | None = None) -> None:
        self.rng, self.level, self.settings = rng, level, settings
        self.X, self.Y, self.Z = (np.array(T) for T in paper.TRUTH_TABLE_I)
        self.qa, self.qc = [qa], [qc]
        self.A, self.B, self.C = [], [], []
        self.pool = pool
        self.guide = Guide(pool[2] if pool is not None else None)
        self.followed = self.fallback = 0
        self.At: list[np.ndarray] = []
        self.Ct: list[np.ndarray] = []
        self._measure(puma560_fk(qa[None]), puma560_fk(qc[None]))

    def _measure(self, At: np.ndarray, Ct: np.ndarray) -> None:
        self.At.append(At[0])
        self.Ct.append(Ct[0])
        Bt = b_from(At, Ct, self.X, self.Y, self.Z)
        lv = self.level
        self.A.append(paper.add_noise(self.rng, At, lv.rot_a, lv.trans_a, True)[0])
        self.B.append(paper.add_noise(self.rng, Bt, lv.rot_b, lv.trans_b, True)[0])
        self.C.append(paper.add_noise(self.rng, Ct, lv.rot_c, lv.trans_c, True)[0])

    def add(self, qa: np.ndarray, qc: np.ndarray) -> None:
        self.qa.append(qa)
        self.qc.append(qc)
        self._measure(puma560_fk(qa[None]), puma560_fk(qc[None]))

    def add_poses(self, At: np.ndarray, Ct: np.ndarray) -> None:
        """A sample at true poses At, Ct (4, 4), reachable or not (``--reach ideal``)."""
        self._measure(At[None], Ct[None])

    def guidance(self) -> Any:
        n = len(self.A)
        return self.guide.update(Samples(np.array(self.A), np.array(self.B), np.array(self.C),
                                         np.arange(float(n))), self.settings)

    def in_view(self, qa: np.ndarray, qc: np.ndarray) -> bool:
        B = b_from(puma560_fk(qa[None]), puma560_fk(qc[None]), self.X, self.Y, self.Z)
        return bool(paper.in_view(B, _VIEW)[0])


def _view_violation(B: np.ndarray) -> np.ndarray:
    """How far (m-like) the marker in the tracker frame, B (n, 4, 4), is outside `_VIEW`
    (0 inside, with a 5 deg / 5 cm margin): the penalty of the inverse kinematics."""
    p = B[:, :3, 3]
    r = np.linalg.norm(p, axis=1)
    ang = np.arccos(np.clip(p[:, 2] / np.maximum(r, 1e-9), -1.0, 1.0))
    half = math.radians(_VIEW.fov_deg) / 2.0 - math.radians(5.0)
    out: np.ndarray = (np.maximum(ang - half, 0.0) * r + np.maximum(_VIEW.min_range + 0.05 - r, 0.0)
                       + np.maximum(r - _VIEW.max_range + 0.05, 0.0))
    return out


def _ik(run: _Run, goals: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
    """The closest reachable pose to the goal flange pose(s) `goals` ("A" and / or "C"):
    joints within the limits and the marker in the tracker's view (a penalty), the other
    robot where it is; bounded least squares from the current joints and `_IK_STARTS`
    random starts. (qa, qc, the remaining view violation)."""
    lo, hi = PUMA560_QLIM[:, 0], PUMA560_QLIM[:, 1]
    q_now = {"A": run.qa[-1], "C": run.qc[-1]}
    moving = sorted(goals)

    def joints(x: np.ndarray) -> dict[str, np.ndarray]:
        q = dict(q_now)
        for k, r in enumerate(moving):
            q[r] = x[6 * k : 6 * k + 6]
        return q

    def res(x: np.ndarray) -> np.ndarray:
        q = joints(x)
        T = {r: puma560_fk(q[r][None])[0] for r in "AC"}
        parts = []
        for r in moving:
            G_ = goals[r]
            parts.append(log_so3((G_[:3, :3].T @ T[r][:3, :3])[None])[0] * _IK_SCALE)
            parts.append(T[r][:3, 3] - G_[:3, 3])
        B = b_from(T["A"][None], T["C"][None], run.X, run.Y, run.Z)
        parts.append(_view_violation(B) * 10.0)
        return np.concatenate(parts)

    lo_x, hi_x = np.tile(lo, len(moving)), np.tile(hi, len(moving))
    x0 = np.concatenate([q_now[r] for r in moving])
    starts = [np.clip(x0, lo_x + 1e-9, hi_x - 1e-9)] + [lo_x + (hi_x - lo_x) * run.rng.random(x0.size)
                                                         for _ in range(_IK_STARTS)]
    best, best_cost = x0, math.inf
    for start in starts:
        sol = least_squares(res, start, bounds=(lo_x, hi_x), xtol=1e-6, ftol=1e-6, max_nfev=60)
        if sol.cost < best_cost:
            best, best_cost = sol.x, float(sol.cost)
        if best_cost < 1e-8:
            break
    q = joints(best)
    B = b_from(puma560_fk(q["A"][None]), puma560_fk(q["C"][None]), run.X, run.Y, run.Z)
    return q["A"], q["C"], float(_view_violation(B)[0])


def _ranked(g: Any, targets: tuple[float, float]) -> list[core_guidance.Motion]:
    """The candidates best first (the hint's own ranking), or the Lemma turns."""
    motions = core_guidance.candidate_motions()
    if g.predicted is None:
        first = g.motion
        step = core_guidance.STEP_ROTATION
        rest = [core_guidance.Motion(first.robot, "rotate", a, step) for a in range(3) if a != first.axis]
        other = "C" if first.robot == "A" else "A"
        return [first, *rest, *(core_guidance.Motion(other, "rotate", a, step) for a in range(3))]
    tgt = np.array(targets)[None, :]
    score = (g.predicted / np.where(tgt > 0, tgt, 1.0)).reshape(len(motions), -1).max(axis=1)
    return [motions[i] for i in np.argsort(score, kind="stable")]


def _follow_hint(run: _Run, g: Any, targets: tuple[float, float]) -> None:
    """The next sample: the closest reachable pose (in view) to the best motion; the next
    best when it cannot keep the marker in view, a random pose when none of `_TRIES` can."""
    for motion in _ranked(g, targets)[:_TRIES]:
        goals = {}
        for mo in motion.parts():
            q = run.qa[-1] if mo.robot == "A" else run.qc[-1]
            goals[mo.robot] = puma560_fk(q[None])[0] @ mo.delta()
        qa_n, qc_n, violation = _ik(run, goals)
        if violation == 0.0 and run.in_view(qa_n, qc_n):
            run.add(qa_n, qc_n)
            run.followed += 1
            return
    qa_r, qc_r = paper.sample_joint_pairs(run.rng, 1)  # nothing reachable: a random pose
    run.add(qa_r[0], qc_r[0])
    run.fallback += 1


def _count(run: _Run, strategy: str, targets: tuple[float, float], max_samples: int, reach: str) -> int:
    while True:
        g = run.guidance()
        n = len(run.A)
        if g.enough or n >= max_samples:
            return n
        if strategy == "hint" and g.pose is not None and run.pool is not None:  # the named candidate pose
            run.add(run.pool[0][g.pose], run.pool[1][g.pose])
            run.followed += 1
        elif strategy == "hint" and reach == "ideal":  # the motion exactly, no joint limits or view
            At, Ct = run.At[-1], run.Ct[-1]
            for mo in g.motion.parts():
                if mo.robot == "A":
                    At = At @ mo.delta()
                else:
                    Ct = Ct @ mo.delta()
            run.add_poses(At, Ct)
            run.followed += 1
        elif strategy == "hint":
            _follow_hint(run, g, targets)
        else:
            qa, qc = paper.sample_joint_pairs(run.rng, 1)
            run.add(qa[0], qc[0])


def bench_hints(runs: int, seed: int, target_deg: float, target_mm: float, max_samples: int,
                reach: str = "puma", pool: int = 500) -> dict[str, Any]:
    """Samples to reach the target, hint against random, `runs` runs. ``reach="ideal"``:
    the hint's motion is taken exactly (no joint limits, no view: the hints' own ceiling);
    ``reach="pool"``: the guide names one of `pool` candidate poses drawn per run."""
    level = paper.resolve_level("high")
    assert level is not None
    s = _settings("high", target_deg, target_mm)
    targets = (math.radians(target_deg), target_mm * 1e-3)
    counts: dict[str, list[int]] = {"hint": [], "random": []}
    followed = fallback = 0
    t0 = time.perf_counter()
    for r in range(runs):
        start = np.random.default_rng([seed, r])
        qa, qc = paper.sample_joint_pairs(start, 1)
        poses = _pool(np.random.default_rng([seed, r, 3]), pool) if reach == "pool" else None
        for strategy in ("hint", "random"):
            run = _Run(np.random.default_rng([seed, r, 1 if strategy == "hint" else 2]), qa[0], qc[0], level, s,
                       poses if strategy == "hint" else None)
            counts[strategy].append(_count(run, strategy, targets, max_samples, reach))
            followed, fallback = followed + run.followed, fallback + run.fallback
        print(f"  run {r + 1:3d}/{runs}: hint {counts['hint'][-1]:4d}, random {counts['random'][-1]:4d} samples "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    med = {k: float(np.median(v)) for k, v in counts.items()}
    out = {"runs": runs, "reach": reach, "pool": pool if reach == "pool" else 0, "target_deg": target_deg,
           "target_mm": target_mm, "max_samples": max_samples,
           "median_hint": med["hint"], "median_random": med["random"], "ratio": med["hint"] / med["random"],
           "counts": counts, "hints_followed": followed, "random_fallbacks": fallback,
           "capped": {k: int(sum(c >= max_samples for c in v)) for k, v in counts.items()}}
    print(f"  median samples to reach {target_deg:g} deg / {target_mm:g} mm: hint {med['hint']:.1f}, random "
          f"{med['random']:.1f}: ratio {out['ratio']:.2f} (goal <= 0.6); runs capped at {max_samples}: "
          f"hint {out['capped']['hint']}, random {out['capped']['random']}; hint samples that followed a "
          f"recommended motion {followed}, random ones when none was reachable {fallback}", flush=True)
    return out


def section_guidance(cfg: Any, cache: dict, out: Path) -> tuple[dict, str]:
    """The `axbycz_benchmark` section (issue 12): the time per capture with the candidate
    motions and with 500 candidate poses, and the samples to reach 0.1 deg / 1 mm following
    the hint (named candidate poses, and the motions taken exactly) against random poses,
    50 runs (quick: 3). The PUMA closest-reachable row takes half an hour: `main` only."""
    quick = bool(getattr(cfg, "quick", False))
    seed = int(getattr(cfg, "seed", 0))
    runs, ms = (3, [100, 500]) if quick else (50, [100, 200, 300, 400, 500])
    fig: dict[str, Any] = {"timing": bench_timing(ms, seed), "timing_pool": bench_timing(ms, seed, 500)}
    md = ["## Guidance while collecting (issue 12)", "",
          "Time per capture (`Guide.update`, paper protocol, medium noise), median / max of 7 captures (ms):", "",
          "| m | candidate motions | 500 candidate poses |", "| --- | --- | --- |"]
    for t, tp in zip(fig["timing"], fig["timing_pool"]):
        md.append(f"| {t['m']} | {t['median_ms']:.1f} / {t['max_ms']:.1f} "
                  f"| {tp['median_ms']:.1f} / {tp['max_ms']:.1f} |")
    md += ["", f"Samples to reach 0.1 deg / 1 mm, PUMA 560 pair, high noise, {runs} runs (median; goal <= 0.6x):", "",
           "| hint poses | hint | random | ratio |", "| --- | --- | --- | --- |"]
    for reach, words in (("pool", "the named one of 500 reachable candidate poses"),
                         ("ideal", "the recommended motion taken exactly")):
        h = bench_hints(runs, seed, 0.1, 1.0, 200, reach, 500)
        fig[f"hints_{reach}"] = h
        md.append(f"| {words} | {h['median_hint']:.1f} | {h['median_random']:.1f} | {h['ratio']:.2f} |")
    return fig, "\n".join(md)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_guidance", description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ms", default="100,200,300,400,500", help="sample counts of the timing section")
    p.add_argument("--target-deg", type=float, default=0.1, help="target 1-sigma of every rotation [deg]")
    p.add_argument("--target-mm", type=float, default=1.0, help="target 1-sigma of every translation [mm]")
    p.add_argument("--max-samples", type=int, default=200)
    p.add_argument("--reach", choices=("puma", "ideal", "pool"), default="puma",
                   help="hint poses: the closest reachable PUMA pose with the marker in view (default), "
                   "the recommended motion exactly (no joint limits, no view), or the candidate pose the "
                   "guide names among --pool reachable ones")
    p.add_argument("--pool", type=int, default=500, help="candidate poses per run (--reach pool) and of the "
                   "second timing table (0: none)")
    p.add_argument("--sections", default="timing,hints")
    p.add_argument("--json", help="also write the figures here")
    a = p.parse_args(argv)
    out: dict[str, Any] = {}
    sections = [x.strip() for x in a.sections.split(",") if x.strip()]
    if "timing" in sections:
        print("Guidance per capture (Guide.update), paper protocol, medium noise:", flush=True)
        out["timing"] = bench_timing([int(x) for x in a.ms.split(",")], a.seed)
        if a.pool:
            print(f"... with {a.pool} candidate poses:", flush=True)
            out["timing_pool"] = bench_timing([int(x) for x in a.ms.split(",")], a.seed, a.pool)
    if "hints" in sections:
        print(f"Samples to reach the target, PUMA 560 pair, high noise, {a.runs} runs, hint poses {a.reach}:",
              flush=True)
        out["hints"] = bench_hints(a.runs, a.seed, a.target_deg, a.target_mm, a.max_samples, a.reach, a.pool)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
