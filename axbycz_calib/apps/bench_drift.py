"""Benchmark of the drift watch (`core.drift`), the verification and the repair (`core.verify`).

    python -m axbycz_calib.apps.bench_drift [--quick] [--seed 0] [--trials 100] [--arl 200000] [--json F]
    axbycz_benchmark --sections drift

The PUMA 560 pair of `sim.paper` (random reachable configurations, Table I truth, Table II
noise: high and low), a calibration from 100 samples (the joint solver, the noise model
given), then samples at random reachable configurations with a step at a random sample
(uniform in 20..200) in one of X, Y, Z (random axis or direction). Prints and returns:

* ``delays``: median detection delay (samples from the first sample after the step to the
  alarm, that sample included) per step (0.5 deg, 2 mm, 0.25 deg, 1 mm) and noise level,
  with the share of the moved transform named correctly (within 10 samples of the alarm), the steps missed
  within 600 samples, and the false alarms before the step.
* ``arl``: alarms over ``--arl`` samples without a change (a watch restarted after each),
  after a good calibration (100 samples) and after a poor one (15 samples), high noise.
* ``repair``: a Z step of 1 deg / 3 mm; Z refitted from the 20 samples after the alarm
  (X, Y held at the calibration's values) against the Cramér-Rao bound of the Z-only
  problem for those samples (X, Y known): RMS error / sqrt(mean CRB trace).
* ``nao``: the real NAO data (../shared/data/nao, read at run time only): 5-fold, each fold
  watched (in sample order) and verified against the calibration of the other four; the
  false alarms over all 298 samples and what the watch says on set fixC2 (samples 199-248).

Timing (ms per sample of the watch) is printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.apps.bench_practice import NAO_TRIAL_SETS, load_nao
from axbycz_calib.apps.bench_trials import NAO_DIR
from axbycz_calib.core.drift import DriftConfig, DriftWatch, fit_tails
from axbycz_calib.core.lie import exp_so3, make_pose, pose_error
from axbycz_calib.core.residuals import NoiseModel, mahalanobis, normal_equations, residual_vectors
from axbycz_calib.core.solver import calibrate
from axbycz_calib.core.verify import KEYS, repair, verify
from axbycz_calib.data.drift_watch import Watch
from axbycz_calib.data.params import Settings
from axbycz_calib.data.solve import solve
from axbycz_calib.data.store import Samples
from axbycz_calib.io.reference import load_reference
from axbycz_calib.io.result import from_calibration, write_result
from axbycz_calib.sim import paper as sim

__all__ = ["STEPS", "step_pose", "Tally", "delays", "one_at_a_time", "arl", "repair_vs_crb", "residual_noise",
           "scaled_noise", "nao", "nao_product", "run", "section_drift", "main"]

#: (label, rotation rad, translation m) of the goals' steps.
STEPS = (("0.5 deg", math.radians(0.5), 0.0), ("2 mm", 0.0, 0.002), ("0.25 deg", math.radians(0.25), 0.0),
         ("1 mm", 0.0, 0.001))
#: The goals: median delay at high noise per step (low noise: 2 for all).
GOAL_HIGH = {"0.5 deg": 6, "2 mm": 13, "0.25 deg": 25, "1 mm": 60}
_MAX_AFTER = 600


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def step_pose(T: np.ndarray, rotation: float, translation: float, rng: np.random.Generator) -> np.ndarray:
    """T moved by a rotation (rad, random axis, left: Exp(w) R) and a translation (m, random
    direction): the solver's perturbation."""
    return make_pose(exp_so3(rotation * _unit(rng)) @ T[:3, :3], T[:3, 3] + translation * _unit(rng))


def _calibration(rng: np.random.Generator, level: str, m: int = 100) -> tuple[Any, NoiseModel]:
    nm = sim.noise_model(level)
    d = sim.puma_samples(rng, m, level)
    return calibrate(d.A, d.B, d.C, noise=nm), nm


class Tally:
    """The delays of a row of step trials: `score` each trial's watch, then `summary`."""

    def __init__(self) -> None:
        self.delays: list[int] = []
        self.named = self.missed = self.false = self.samples = 0
        self.secs = 0.0

    def score(self, w: DriftWatch, A: np.ndarray, B: np.ndarray, C: np.ndarray, before: int, key: str) -> None:
        """Watch one trial's samples (the step in transform `key` from sample `before` on)."""
        t0 = time.process_time()
        w.update(A, B, C)
        self.secs += time.process_time() - t0
        self.samples += w.samples
        self.false += any(a.sample < before for a in w.alarms)
        after = [a for a in w.alarms if a.sample >= before]
        if not after:
            self.missed += 1
            return
        self.delays.append(after[0].sample - before + 1)
        self.named += after[0].transform == key

    def summary(self, trials: int) -> dict[str, Any]:
        dl, det = self.delays, len(self.delays)
        return {"median_delay": float(np.median(dl)) if dl else None,
                "p90_delay": float(np.percentile(dl, 90)) if dl else None,
                "named_correctly": self.named / det if det else None,
                "detected": det, "missed": self.missed, "false_before_step": self.false, "trials": trials,
                "ms_per_sample": 1e3 * self.secs / max(self.samples, 1)}


def delays(seed: int, trials: int, levels: Sequence[str] = ("high", "low"),
           steps: Sequence[str] | None = None) -> dict[str, Any]:
    """The detection delays per step and level (see the module docstring); `steps`: only
    these labels (the same trials as in a full run)."""
    out: dict[str, Any] = {}
    for level in levels:
        li = ("high", "low").index(level)
        for si, (label, rot, tra) in enumerate(STEPS):
            if steps is not None and label not in steps:
                continue
            tally = Tally()
            for t in range(trials):
                rng = np.random.default_rng([seed, 19, li, si, t])
                res, nm = _calibration(rng, level)
                k = int(rng.integers(3))
                truth = sim.TRUTH_TABLE_I
                moved = step_pose(truth[k], rot, tra, rng)
                new = list(truth)
                new[k] = moved
                before = int(rng.integers(20, 201))
                pre = sim.puma_samples(rng, before, level)
                post = sim.puma_samples(rng, _MAX_AFTER, level, truth=tuple(new))  # type: ignore[arg-type]
                A = np.concatenate([pre.A, post.A])
                B = np.concatenate([pre.B, post.B])
                C = np.concatenate([pre.C, post.C])
                tally.score(DriftWatch((res.X, res.Y, res.Z), res.covariance, nm), A, B, C, before, KEYS[k])
            key = f"{level} {label}"
            out[key] = tally.summary(trials)
            _log(f"[drift] {key}: median delay {out[key]['median_delay']}, named {out[key]['named_correctly']}, "
                 f"missed {tally.missed}, false {tally.false}, {out[key]['ms_per_sample']:.3f} ms/sample")
    return out


def one_at_a_time(seed: int, samples: int = 500, warm: int = 400, level: str = "high") -> dict[str, Any]:
    """CPU time of the watch fed one sample at a time (the node's path), after `warm`
    samples fed at once: median and mean ms per sample over `samples` samples."""
    rng = np.random.default_rng([seed, 19, 400])
    res, nm = _calibration(rng, level)
    d = sim.puma_samples(rng, warm + samples, level)
    w = DriftWatch((res.X, res.Y, res.Z), res.covariance, nm)
    w.update(d.A[:warm], d.B[:warm], d.C[:warm])
    secs = np.empty(samples)
    for i in range(samples):
        j = warm + i
        t0 = time.process_time()
        w.update(d.A[j : j + 1], d.B[j : j + 1], d.C[j : j + 1])
        secs[i] = time.process_time() - t0
    out = {"samples": samples, "median_ms": 1e3 * float(np.median(secs)), "mean_ms": 1e3 * float(np.mean(secs))}
    _log(f"[drift] one at a time: {out}")
    return out


def _run_lengths(res: Any, nm: NoiseModel, rng: np.random.Generator, total: int, level: str) -> tuple[int, int, float]:
    """Alarms in `total` samples without a change, a fresh watch after each alarm (a renewal
    process: the mean run length is total / alarms): (alarms, 1 when the first came within
    1000 samples of the calibration, CPU s of the watch)."""
    alarms, early, secs = 0, 0, 0.0
    w = DriftWatch((res.X, res.Y, res.Z), res.covariance, nm)
    left = total
    while left > 0:
        d = sim.puma_samples(rng, min(20_000, left), level)
        left -= len(d)
        i = 0
        while i < len(d):
            before = w.samples
            t0 = time.process_time()
            fired = w.update(d.A[i:], d.B[i:], d.C[i:])
            secs += time.process_time() - t0
            if not fired:
                break
            early += alarms == 0 and fired[0].sample < 1000
            alarms += 1
            i += fired[0].sample + 1 - before
            w = DriftWatch((res.X, res.Y, res.Z), res.covariance, nm)
    return alarms, early, secs


def arl(seed: int, samples: int, cal_samples: Sequence[int] = (100, 15), level: str = "high",
        calibrations: int = 10) -> dict[str, Any]:
    """Alarms without a change: `samples` in all per calibration size, spread over
    `calibrations` calibrations (each watched from right after it: the run length depends
    on the calibration's own error, which the watch must allow for)."""
    out: dict[str, Any] = {}
    per = max(1, samples // calibrations)
    for ci, mcal in enumerate(cal_samples):
        alarms, secs, early = 0, 0.0, 0
        for j in range(calibrations):
            rng = np.random.default_rng([seed, 19, 100, ci, j])
            res, nm = _calibration(rng, level, mcal)
            a, e, t = _run_lengths(res, nm, rng, per, level)
            alarms, early, secs = alarms + a, early + e, secs + t
        done = per * calibrations
        key = f"{level}, calibration from {mcal} samples"
        out[key] = {"samples": done, "calibrations": calibrations, "alarms": alarms,
                    "alarms_in_first_1000": early, "arl_at_least": done / max(alarms, 1),
                    "ms_per_sample": 1e3 * secs / done}
        _log(f"[drift] ARL {key}: {alarms} alarms in {done} samples ({calibrations} calibrations), "
             f"{out[key]['ms_per_sample']:.3f} ms/sample")
    return out


def repair_vs_crb(seed: int, trials: int, level: str = "high", after: int = 20) -> dict[str, Any]:
    """Z repaired from the `after` samples after the alarm against the Z-only CRB."""
    err2_r, err2_t, crb_r, crb_t, used = [], [], [], [], 0
    for t in range(trials):
        rng = np.random.default_rng([seed, 19, 200, t])
        res, nm = _calibration(rng, level)
        truth = sim.TRUTH_TABLE_I
        Zn = step_pose(truth[2], math.radians(1.0), 0.003, rng)
        new = (truth[0], truth[1], Zn)
        before = int(rng.integers(20, 201))
        pre = sim.puma_samples(rng, before, level)
        post = sim.puma_samples(rng, 200, level, truth=new)
        w = DriftWatch((res.X, res.Y, res.Z), res.covariance, nm)
        alarms = w.update(np.concatenate([pre.A, post.A]), np.concatenate([pre.B, post.B]),
                          np.concatenate([pre.C, post.C]))
        alarms = [a for a in alarms if a.sample >= before and a.transform == "Z"]
        if not alarms:
            continue
        i0 = alarms[0].sample + 1 - before
        sl = slice(i0, i0 + after)
        rep = repair(post.A[sl], post.B[sl], post.C[sl], (res.X, res.Y, res.Z), res.covariance, nm, "Z")
        er, et = pose_error(rep.poses[2], Zn)
        err2_r.append(float(er) ** 2)
        err2_t.append(float(et) ** 2)
        ne = normal_equations(post.A_true[sl], post.B_true[sl], post.C_true[sl], *new, nm, exact=False)
        assert ne.H is not None
        crb = np.linalg.inv(ne.H[12:18, 12:18])
        crb_r.append(float(np.trace(crb[:3, :3])))
        crb_t.append(float(np.trace(crb[3:, 3:])))
        used += 1
    ratio_r = math.sqrt(np.mean(err2_r) / np.mean(crb_r)) if used else float("nan")
    ratio_t = math.sqrt(np.mean(err2_t) / np.mean(crb_t)) if used else float("nan")
    out = {"trials": trials, "repaired": used, "samples": after,
           "rms_error_deg": math.degrees(math.sqrt(np.mean(err2_r))) if used else None,
           "rms_error_mm": 1e3 * math.sqrt(np.mean(err2_t)) if used else None,
           "crb_deg": math.degrees(math.sqrt(np.mean(crb_r))) if used else None,
           "crb_mm": 1e3 * math.sqrt(np.mean(crb_t)) if used else None,
           "ratio_rotation": ratio_r, "ratio_translation": ratio_t}
    _log(f"[drift] repair: {out}")
    return out


def scaled_noise(n: NoiseModel, rotation: float, translation: float | None = None) -> NoiseModel:
    """`n` with its rotation sigmas times `rotation`, its translation sigmas times
    `translation` (default the same factor)."""
    ft = rotation if translation is None else translation
    return NoiseModel(n.rot_a * rotation, n.trans_a * ft, n.rot_b * rotation, n.trans_b * ft, n.rot_c * rotation,
                      n.trans_c * ft)


def residual_noise(A: np.ndarray, B: np.ndarray, C: np.ndarray, res: Any) -> NoiseModel:
    """The noise of the calibration's own samples from its residuals, rotation and
    translation apart: the rotation sigmas of the calibration's noise model scaled so that
    the rotation residuals' mean square is that of 3 dof per sample (less the 9 rotation
    parameters fitted), then the translation sigmas so that the whole chi-square is
    6m - 18 (bisection; the result reports one scale for both)."""
    n = res.noise
    poses = (res.X, res.Y, res.Z)
    m = A.shape[0]
    r = residual_vectors(A, B, C, *poses)
    fr = math.sqrt(float(np.sum(r[:, :3] ** 2)) / ((n.rot_a**2 + n.rot_b**2 + n.rot_c**2) * (3 * m - 9)))

    def model(ft: float) -> NoiseModel:
        return scaled_noise(n, fr, ft)

    lo, hi = -8.0, 8.0  # log of the translation scale
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if float(mahalanobis(A, B, C, *poses, model(math.exp(mid))).sum()) > 6 * m - 18:
            lo = mid
        else:
            hi = mid
    return model(math.exp(0.5 * (lo + hi)))


def nao(folder: str, seed: int, folds: int = 5, noise: str = "residual", tails: bool = True,
        still: bool = True) -> dict[str, Any]:
    """The NAO data, k-fold: each fold watched and verified against the other folds'
    calibration, under the noise model the calibration reports (``noise="reported"``: the
    default model scaled by one factor) or `residual_noise` of the training folds; with
    `tails`, the watch under Student's t fitted to the training folds' whitened residuals
    (`drift.fit_tails`; the verification stays Gaussian); `still`: the watch's still-robot
    model (`DriftConfig.still_robots`)."""
    data = load_nao(Path(folder))
    if data is None:
        return {"skipped": f"NAO data folder {folder} is missing"}
    A, B, C = data
    m = A.shape[0]
    rng = np.random.default_rng([seed, 19, 300])
    fold_of = rng.permutation(np.arange(m) % folds)
    s2, e2 = NAO_TRIAL_SETS[4]
    alarms_all, states, verdicts, noises = [], [], [], []
    suspect_fix = 0
    fix_n = 0
    for f in range(folds):
        test = np.nonzero(fold_of == f)[0]
        train = fold_of != f
        res = calibrate(A[train], B[train], C[train])
        assert res.noise is not None and res.covariance is not None
        nm = res.noise
        if noise == "residual":
            nm = residual_noise(A[train], B[train], C[train], res)
            res = calibrate(A[train], B[train], C[train], noise=nm)
            assert res.covariance is not None
        noises.append({"fold": f, "rotation_deg": [math.degrees(nm.rot_a), math.degrees(nm.rot_b),
                                                    math.degrees(nm.rot_c)],
                       "translation_mm": [1e3 * nm.trans_a, 1e3 * nm.trans_b, 1e3 * nm.trans_c]})
        config, wnm = DriftConfig(still_robots=still), nm
        if tails:  # Student's t fitted to the training folds' own whitened residuals
            nu, kappa = fit_tails(mahalanobis(A[train], B[train], C[train], res.X, res.Y, res.Z, nm), 6, 18)
            config, wnm = DriftConfig(tail_dof=nu, still_robots=still), scaled_noise(nm, math.sqrt(kappa))
            noises[-1].update(tail_dof=nu, tail_scale=kappa)
        w = DriftWatch((res.X, res.Y, res.Z), res.covariance, wnm, config)
        for i in test:
            for a in w.update(A[i : i + 1], B[i : i + 1], C[i : i + 1]):
                alarms_all.append({"fold": f, "sample": int(i), "transform": a.transform,
                                   "rotation_deg": math.degrees(a.rotation), "translation_mm": 1e3 * a.translation})
            st = w.status
            if s2 <= i < e2:
                fix_n += 1
                suspect_fix += st.state != "ok"
            states.append(st.state)
        v = verify(A[test], B[test], C[test], (res.X, res.Y, res.Z), res.covariance, nm)
        fix = test[(test >= s2) & (test < e2)]
        vf = verify(A[fix], B[fix], C[fix], (res.X, res.Y, res.Z), res.covariance, nm)
        verdicts.append({"fold": f, "consistent": v.consistent, "p_value": v.p_value, "moved": v.moved,
                         "fixC2_consistent": vf.consistent, "fixC2_p_value": vf.p_value, "fixC2_moved": vf.moved})
    out = {"noise": noise, "tails": tails, "still": still, "noise_models": noises, "samples": m, "folds": folds,
           "alarms": alarms_all, "false_alarms": len(alarms_all),
           "fixC2_samples": fix_n, "fixC2_not_ok": suspect_fix,
           "not_ok_elsewhere": int(sum(s != "ok" for s in states)) - suspect_fix, "verify": verdicts}
    _log(f"[drift] NAO ({noise} noise): {len(alarms_all)} alarms; {alarms_all}; fixC2 not ok {suspect_fix}/{fix_n}; "
         f"verify {verdicts}")
    return out


def nao_product(folder: str, seed: int, folds: int = 5) -> dict[str, Any]:
    """The NAO data, k-fold, through the product's path: each fold's calibration by the
    product's solve (`data.solve.solve`, default settings: the noise model estimated, the
    tails fitted to its own residuals), written to a result file and read back as the
    reference (`io.reference.load_reference`), the fold watched one sample at a time and
    verified (`data.drift_watch.Watch`), as ``axbycz_offline --verify`` and the node do."""
    data = load_nao(Path(folder))
    if data is None:
        return {"skipped": f"NAO data folder {folder} is missing"}
    A, B, C = data
    m = A.shape[0]
    fold_of = np.random.default_rng([seed, 19, 300]).permutation(np.arange(m) % folds)
    s2, e2 = NAO_TRIAL_SETS[4]
    settings = Settings.from_params({})
    alarms_all: list[dict[str, Any]] = []
    tails, verdicts, not_ok, fix_not_ok, fix_n = [], [], 0, 0, 0
    with tempfile.TemporaryDirectory() as tmp:
        for f in range(folds):
            test = np.nonzero(fold_of == f)[0]
            train = fold_of != f
            smp = Samples(A[train], B[train], C[train], np.arange(int(train.sum()), dtype=float))
            out = solve(smp, settings)
            path = write_result(Path(tmp) / f"fold{f}.yaml", from_calibration(out.result, settings, tails=out.tails))
            ref = load_reference(str(path), settings)
            tails.append({"fold": f, "tail_dof": ref.drift.tail_dof, "tail_scale": ref.drift.tail_scale})
            w = Watch(ref.poses, ref.covariance, ref.noise, config=ref.drift, model=ref.model)
            for i in test:
                before = len(w.alarms)
                w.add(A[i : i + 1], B[i : i + 1], C[i : i + 1], np.array([float(i)]))
                alarms_all += [{"fold": f, "sample": int(i), "transform": a.transform,
                                "rotation_deg": math.degrees(a.rotation or 0.0), "translation_mm": 1e3 * a.translation}
                               for a in w.alarms[before:]]
                bad = w.status.state != "ok"
                fix = bool(s2 <= i < e2)
                fix_n += fix
                fix_not_ok += bad and fix
                not_ok += bad and not fix
            v = w.verify()
            verdicts.append({"fold": f, "consistent": v.consistent, "p_value": v.p_value, "moved": v.moved})
    out_d = {"samples": m, "folds": folds, "tails": tails, "alarms": alarms_all, "false_alarms": len(alarms_all),
             "fixC2_samples": fix_n, "fixC2_not_ok": fix_not_ok, "not_ok_elsewhere": not_ok, "verify": verdicts}
    _log(f"[drift] NAO (product path): {len(alarms_all)} alarms; {alarms_all}; tails {tails}; fixC2 not ok "
         f"{fix_not_ok}/{fix_n}; verify {verdicts}")
    return out_d


def run(seed: int = 0, trials: int = 200, arl_samples: int = 200_000, repair_trials: int = 100,
        nao_dir: str | None = None, quick: bool = False) -> tuple[dict[str, Any], str]:
    """Every part; (figures, markdown)."""
    r: dict[str, Any] = {"config": {"seed": seed, "trials": trials, "arl_samples": arl_samples,
                                    "repair_trials": repair_trials, "thresholds": DriftConfig().__dict__}}
    r["delays"] = delays(seed, trials)
    r["one_at_a_time"] = one_at_a_time(seed, 100 if quick else 500)
    r["arl"] = arl(seed, arl_samples)
    r["repair"] = repair_vs_crb(seed, repair_trials)
    r["nao_product"] = nao_product(nao_dir or str(NAO_DIR), seed)
    r["nao"] = nao(nao_dir or str(NAO_DIR), seed)
    r["nao_reported_noise"] = nao(nao_dir or str(NAO_DIR), seed, noise="reported")
    return r, markdown(r, quick)


def section_drift(cfg: Any) -> tuple[dict[str, Any], str]:
    """The ``drift`` section of `apps.benchmark` (quick: 4 trials, 5 000 samples for the ARL)."""
    if cfg.quick:
        return run(cfg.seed, 4, 5_000, 4, cfg.nao_dir, quick=True)
    return run(cfg.seed, 100, 200_000, 100, cfg.nao_dir)


def _f(v: Any, nd: int = 1) -> str:
    return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def markdown(r: dict[str, Any], quick: bool = False) -> str:
    """The section's markdown: the goals' table and the figures behind it."""
    cfg = r["config"]
    md = ["## Drift watch: verify, watch, repair" + (" (quick)" if quick else ""), "",
          f"PUMA 560 pair, Table II noise, calibration from 100 samples (joint, noise given), then random "
          f"reachable configurations with a step at a random sample (20-200) in one of X, Y, Z; {cfg['trials']} "
          f"trials per step. Thresholds: suspect {cfg['thresholds']['suspect']}, moved {cfg['thresholds']['moved']} "
          "(the GLR statistic of nine hypotheses -- a 6-dof step, rotation only, translation only, in each of X, Y, "
          "Z -- as a chi-square(6) value). Delay: samples from the first one after the step to the alarm, both "
          "included.", "",
          "| step | noise | median delay [samples] | goal | 90 % delay | named correctly (within 10 samples of "
          "the alarm) | missed (600) "
          "| false before the step | ms/sample |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for key, v in r["delays"].items():
        level, label = key.split(" ", 1)
        goal = GOAL_HIGH[label] if level == "high" else 2
        named = v["named_correctly"]
        md.append(f"| {label} | {level} | {_f(v['median_delay'])} | <= {goal} | {_f(v['p90_delay'])} | "
                  f"{'-' if named is None else f'{100 * named:.1f} %'} | {v['missed']} | {v['false_before_step']} | "
                  f"{v['ms_per_sample']:.3f} |")
    oa = r["one_at_a_time"]
    md += ["", f"Fed one sample at a time (the node's path, after 400 samples): {oa['median_ms']:.3f} ms CPU per "
           f"sample (median; mean {oa['mean_ms']:.3f}) over {oa['samples']} samples (goal <= 1 ms)."]
    md += ["", "| no change | samples (calibrations) | alarms (first run under 1000 samples) | average run "
           "length (goal >= 10 000) | ms/sample |", "| --- | --- | --- | --- | --- |"]
    for key, v in r["arl"].items():
        md.append(f"| {key} | {v['samples']} ({v['calibrations']}) | {v['alarms']} ({v['alarms_in_first_1000']}) | "
                  f"{'>= ' if v['alarms'] == 0 else ''}{v['arl_at_least']:.0f} | {v['ms_per_sample']:.3f} |")
    rp = r["repair"]
    md += ["", f"Repair: Z stepped by 1 deg / 3 mm, refitted from the {rp['samples']} samples after the alarm "
           f"({rp['repaired']} of {rp['trials']} trials): RMS error {_f(rp['rms_error_deg'], 4)} deg, "
           f"{_f(rp['rms_error_mm'], 3)} mm against the Z-only Cramér-Rao bound {_f(rp['crb_deg'], 4)} deg, "
           f"{_f(rp['crb_mm'], 3)} mm: ratio {rp['ratio_rotation']:.3f} (rotation), {rp['ratio_translation']:.3f} "
           "(translation); goal <= 1.2."]
    n = r["nao_product"]
    if "skipped" not in n:
        nus = [t["tail_dof"] for t in n["tails"]]
        md += ["", f"NAO through the product's path (298 real triplets, {n['folds']}-fold: each fold's calibration by "
               "the product's solve with default settings -- the noise model estimated, Student's t fitted to its own "
               f"whitened residuals (nu {min(nus):.1f}-{max(nus):.1f}) --, written to a result file and read back as "
               "the reference, the fold watched one sample at a time and verified as `axbycz_offline --verify` and the "
               f"node do): {n['false_alarms']} alarm(s) in {n['samples']} samples (goal <= 1)"
               + "".join((": " if i == 0 else ", ") + f"{a['sample']} ({a['transform']}, {a['rotation_deg']:.2f} deg, "
                         f"{a['translation_mm']:.2f} mm)" for i, a in enumerate(n["alarms"]))
               + f"; on set fixC2 the watch was not ok at {n['fixC2_not_ok']} of {n['fixC2_samples']} samples, "
               f"elsewhere at {n['not_ok_elsewhere']}; verify: "
               + ", ".join(f"fold {v['fold']} {'consistent' if v['consistent'] else 'NOT consistent'} "
                           f"(p {v['p_value']:.3g}{'' if v['moved'] is None else ', ' + v['moved']})"
                           for v in n["verify"]) + "."]
    for key in ("nao", "nao_reported_noise"):
        n = r[key]
        if "skipped" in n:
            md += ["", f"NAO: {n['skipped']}"]
            break
        how = ("the noise of the four training folds estimated from their residuals, rotation and translation "
               "apart" if n["noise"] == "residual" else "the noise the calibration reports: the default model "
               "scaled by one factor")
        if n.get("tails"):
            nus = [m["tail_dof"] for m in n["noise_models"]]
            how += (f"; the watch under Student's t fitted to the training folds' whitened residuals (nu "
                    f"{min(nus):.1f}-{max(nus):.1f})")
        md += ["", f"NAO (298 real triplets, {n['folds']}-fold: each fold watched in sample order against the "
               f"calibration of the other four; noise model: {how}): {n['false_alarms']} alarm(s) in "
               f"{n['samples']} samples (goal <= 1)"
               + "".join((": " if i == 0 else ", ") + f"{a['sample']} ({a['transform']}, {a['rotation_deg']:.2f} deg, "
                         f"{a['translation_mm']:.2f} mm)" for i, a in enumerate(n["alarms"]))
               + f"; on set fixC2 (samples 199-248, residuals twice the others') the watch was not ok at "
               f"{n['fixC2_not_ok']} of {n['fixC2_samples']} samples, elsewhere at {n['not_ok_elsewhere']}.",
               "", "| fold | verify: consistent | p | moved | fixC2 alone: consistent | p | moved |",
               "| --- | --- | --- | --- | --- | --- | --- |"]
        for v in n["verify"]:
            md.append(f"| {v['fold']} | {v['consistent']} | {v['p_value']:.3g} | {v['moved']} | "
                      f"{v['fixC2_consistent']} | {v['fixC2_p_value']:.3g} | {v['fixC2_moved']} |")
    return "\n".join(md)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_drift", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="few trials and 20 000 samples for the ARL")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=None)
    p.add_argument("--arl", type=int, default=None, help="samples without a change (default 200 000)")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    trials = a.trials or (10 if a.quick else 100)
    r, md = run(a.seed, trials, a.arl or (20_000 if a.quick else 200_000), 10 if a.quick else 100, quick=a.quick)
    print(md)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(r, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
