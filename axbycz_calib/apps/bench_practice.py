"""The benchmark's practical sections: solve timing, RANSAC (Section IV-B) against gross
outliers, and the real NAO data (Section V-D, k-fold cross-validation). Each returns
(figures, markdown); `apps.benchmark` runs them and writes the report.
"""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.io import loadmat

from axbycz_calib.apps.bench_trials import (
    KEYS,
    NAO_DIR,
    NAO_REFERENCE,
    Config,
    _log,
    _md_table,
    _rng,
    xyz_errors,
)
from axbycz_calib.core.crossval import cross_validate
from axbycz_calib.core.lie import exp_so3, make_pose
from axbycz_calib.core.solver import calibrate
from axbycz_calib.sim import paper as sim


def _time_call(fn: Callable[[], Any], budget: float) -> tuple[float, float, int]:
    """Median wall and CPU time of fn over repeats chosen to fit `budget` s (3..200 repeats).

    The CPU time (process_time, one thread) is what the solve itself costs; the wall time
    also holds waiting for the CPU when other work shares the machine.
    """
    t = time.perf_counter()
    fn()  # warm-up, also sizes the repeat count
    one = time.perf_counter() - t
    n = int(min(200, max(3, budget / max(one, 1e-6))))
    wall, cpu = [], []
    for _ in range(n):
        t, c = time.perf_counter(), time.process_time()
        fn()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - t)
    return float(np.median(wall)), float(np.median(cpu)), n


def section_timing(cfg: Config, out: Path) -> tuple[dict, str]:
    _log(f"[timing] m = {list(cfg.timing_ms)}")
    result: dict[str, Any] = {"m": list(cfg.timing_ms)}
    rows = []
    for label, kw in (("default", {}), ("paper", {"method": "paper"})):
        ts, cs = [], []
        for m in cfg.timing_ms:
            d = sim.paper_samples(_rng(cfg, "timing", m), m, "high")
            try:
                med, cpu, n = _time_call(functools.partial(calibrate, d.A, d.B, d.C, **kw), cfg.timing_budget_s)
            except Exception as exc:
                _log(f"  {label} m={m}: failed: {type(exc).__name__}: {exc}")
                med, cpu, n = float("nan"), float("nan"), 0
            ts.append(med)
            cs.append(cpu)
            rows.append([label, m, 1e3 * med, 1e3 * cpu, n])
            _log(f"  {label} m={m}: {1e3 * med:.3f} ms wall, {1e3 * cpu:.3f} ms CPU (median of {n})")
        result[label] = ts
        result[f"{label}_cpu"] = cs
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    result["loadavg_1_5_15"] = list(load)
    md = [
        "## Time per solve (median wall time, this machine)",
        "",
        f"Load average at the end of this section: {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} "
        f"(1/5/15 min) on {os.cpu_count()} cores: timings from a busy machine are inflated.",
        "",
        _md_table(["method", "m", "wall ms", "CPU ms", "repeats"], rows),
    ]
    targets = []
    ms = list(cfg.timing_ms)
    if 100 in ms:
        i = ms.index(100)
        targets.append(
            f"- default at m = 100: {1e3 * result['default'][i]:.2f} ms wall, "
            f"{1e3 * result['default_cpu'][i]:.2f} ms CPU (target <= 3 ms)"
        )
        targets.append(
            f"- paper at m = 100: {1e3 * result['paper'][i]:.2f} ms wall, "
            f"{1e3 * result['paper_cpu'][i]:.2f} ms CPU (target <= 5 ms)"
        )
    if 100_000 in ms:
        i = ms.index(100_000)
        targets.append(
            f"- default at m = 100 000: {result['default'][i]:.3f} s wall, "
            f"{result['default_cpu'][i]:.3f} s CPU (target <= 1 s)"
        )
    md += ["", *targets]
    _plot_timing(out / "timing.png", result)
    return result, "\n".join(md)


def _plot_timing(path: Path, result: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    for label in ("default", "paper"):
        ax.loglog(result["m"], 1e3 * np.array(result[label], dtype=float), "o-", label=label)
    ax.set_xlabel("m"), ax.set_ylabel("ms per solve"), ax.grid(True, which="both", alpha=0.3), ax.legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def gross_outliers(rng: np.random.Generator, d: sim.SimData, fraction: float) -> np.ndarray:
    """Corrupt B of round(fraction * m) samples (tracker misdetections); returns the mask.

    Each corrupted B is right-multiplied by a pose with a rotation of 5-60 deg about a
    random axis and a translation of 50-500 mm in a random direction.
    """
    m = len(d)
    n = int(round(fraction * m))
    idx = rng.choice(m, size=n, replace=False)
    ax = rng.standard_normal((n, 3))
    ax /= np.linalg.norm(ax, axis=1, keepdims=True)
    ang = np.deg2rad(rng.uniform(5, 60, n))
    dirs = rng.standard_normal((n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    G = make_pose(exp_so3(ax * ang[:, None]), dirs * rng.uniform(0.05, 0.5, n)[:, None])
    d.B[idx] = d.B[idx] @ G
    mask = np.zeros(m, dtype=bool)
    mask[idx] = True
    return mask


def section_ransac(cfg: Config) -> tuple[dict, str]:
    m, frac = cfg.ransac_m, cfg.ransac_outlier_fraction
    _log(f"[ransac] m = {m}, {100 * frac:.0f}% gross outliers, {cfg.ransac_repeats} runs")
    nm = sim.noise_model("high")
    times, cpus, recall, false_in, errs = [], [], [], [], []
    first_error = ""
    for k in range(cfg.ransac_repeats):
        rng = _rng(cfg, "ransac", k)
        d = sim.paper_samples(rng, m, "high")
        bad = gross_outliers(rng, d, frac)
        t, c = time.perf_counter(), time.process_time()
        try:
            res = calibrate(d.A, d.B, d.C, robust="ransac", noise=nm, seed=k)
        except Exception as exc:
            first_error = first_error or f"{type(exc).__name__}: {exc}"
            continue
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        inl = np.asarray(res.inliers, dtype=bool)
        recall.append(float(inl[~bad].mean()))  # good samples kept
        false_in.append(float(inl[bad].mean()))  # outliers wrongly kept
        errs.append(xyz_errors(res.X, res.Y, res.Z, (d.X, d.Y, d.Z)))
    result: dict[str, Any] = {"m": m, "outlier_fraction": frac, "runs": len(times)}
    if times:
        e = np.array(errs)
        result.update(
            median_ms=1e3 * float(np.median(times)),
            median_cpu_ms=1e3 * float(np.median(cpus)),
            max_ms=1e3 * float(np.max(times)),
            inlier_recall=float(np.mean(recall)),
            outliers_accepted=float(np.mean(false_in)),
            mean_errors=dict(zip(KEYS, map(float, e.mean(axis=0)))),
        )
    if first_error:
        result["first_error"] = first_error
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    result["loadavg_1_5_15"] = list(load)
    md = [f"## RANSAC: m = {m}, {100 * frac:.0f}% gross outliers on B, high noise, {cfg.ransac_repeats} runs", ""]
    md += [
        f"Load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}; "
        "noise-aware (chi2) inlier test with the true noise model.",
        "",
    ]
    if times:
        md.append(
            _md_table(
                [
                    "median wall [ms]",
                    "median CPU [ms]",
                    "max wall [ms]",
                    "good samples kept",
                    "outliers accepted",
                    *KEYS,
                ],
                [
                    [
                        result["median_ms"],
                        result["median_cpu_ms"],
                        result["max_ms"],
                        result["inlier_recall"],
                        result["outliers_accepted"],
                        *[result["mean_errors"][k] for k in KEYS],
                    ]
                ],
            )
        )
        md.append("")
        md.append(
            f"- target: median <= 100 ms; measured {result['median_ms']:.1f} ms wall, "
            f"{result['median_cpu_ms']:.1f} ms CPU"
        )
    else:
        md.append(f"RANSAC did not run: {first_error}")
    _log(f"  ransac: {result.get('median_ms', float('nan')):.1f} ms median")
    return result, "\n".join(md)


#: NAO trial sets as stored in transform_ABC_unified.mat (0-based [start, stop)): three
#: trials with robot 1 (A) still, then three with robot 2 (C) still.
NAO_TRIAL_SETS = ((0, 49), (49, 99), (99, 149), (149, 198), (198, 248), (248, 298))


def load_nao(folder: Path = NAO_DIR) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(A, B, C) = (headTf, tagTf, handTf) of the 298 NAO triplets, or None if absent."""
    f = Path(folder) / "transform_ABC_unified.mat"
    if not f.is_file():
        return None
    d = loadmat(str(f))

    def stack(key: str) -> np.ndarray:
        return np.stack([np.asarray(x, dtype=float) for x in d[key][0]])

    return stack("headTf"), stack("tagTf"), stack("handTf")


def section_nao(cfg: Config) -> tuple[dict, str]:
    data = load_nao(Path(cfg.nao_dir))
    if data is None:
        msg = f"NAO data folder {cfg.nao_dir} is missing: real-data section skipped"
        _log(f"[nao] {msg}")
        return {"skipped": msg}, "## Real data (NAO)\n\n" + msg
    A, B, C = data
    _log(f"[nao] {len(A)} triplets, {cfg.nao_folds}-fold cross-validation x {cfg.nao_repeats}")
    result: dict[str, Any] = {
        "triplets": len(A),
        "folds": cfg.nao_folds,
        "repeats": cfg.nao_repeats,
        "reference": NAO_REFERENCE,
    }
    rows = [["authors' code (reference)", NAO_REFERENCE["rotation_deg"], NAO_REFERENCE["translation_mm"], "", "", "-"]]
    set_rows = []
    variants: list[tuple[str, dict]] = [("joint", {}), ("paper", {"method": "paper"})]
    if cfg.nao_ransac:
        variants += [
            ("joint + ransac (chi2)", {"robust": "ransac"}),
            ("joint + ransac (fixed 1.5 deg / 6 mm)", {"robust": "ransac", "ransac_options": {"threshold": "fixed"}}),
        ]
    notes = []
    if not cfg.nao_ransac:
        notes.append("RANSAC variants skipped in --quick mode (each fold runs a full RANSAC).")
    for label, kw in variants:
        t = time.perf_counter()
        try:
            cv = cross_validate(A, B, C, folds=cfg.nao_folds, repeats=cfg.nao_repeats, seed=cfg.seed, **kw)
        except Exception as exc:
            _log(f"  {label}: failed: {type(exc).__name__}: {exc}")
            result[label] = {"error": f"{type(exc).__name__}: {exc}"}
            notes.append(f"{label}: failed: `{type(exc).__name__}: {exc}`")
            continue
        secs = time.perf_counter() - t
        rot = np.asarray(cv.rotation)  # (repeats, m): column i is sample i held out
        tra = np.asarray(cv.translation)
        r: dict[str, Any] = {
            "median_rotation_deg": math.degrees(cv.median_rotation),
            "median_translation_mm": 1e3 * cv.median_translation,
            "mean_rotation_deg": math.degrees(cv.mean_rotation),
            "mean_translation_mm": 1e3 * cv.mean_translation,
            "seconds": secs,
        }
        # Per trial set: medians of the held-out errors of the samples of that set.
        per = []
        for s, e in NAO_TRIAL_SETS:
            pr, pt = math.degrees(float(np.median(rot[:, s:e]))), 1e3 * float(np.median(tra[:, s:e]))
            per.append({"triplets": f"{s + 1}-{e}", "median_rotation_deg": pr, "median_translation_mm": pt})
            set_rows.append([label, f"{s + 1}-{e}", pr, pt])
        r["per_trial_set"] = per
        result[label] = r
        rows.append(
            [
                label,
                r["median_rotation_deg"],
                r["median_translation_mm"],
                r["mean_rotation_deg"],
                r["mean_translation_mm"],
                f"{secs:.1f}",
            ]
        )
        _log(
            f"  {label}: median held-out {r['median_rotation_deg']:.3f} deg, "
            f"{r['median_translation_mm']:.2f} mm ({secs:.1f} s)"
        )
    md = [
        f"## Real data: NAO robots (298 triplets, {cfg.nao_folds}-fold cross-validation x {cfg.nao_repeats})",
        "",
        "Held-out errors of E_i (eq. 71-73), every sample scored once per repeat (outliers included). "
        "Data: ../shared/data/nao (GPL, read at run time only).",
        "",
        _md_table(
            [
                "",
                "median rotation [deg]",
                "median translation [mm]",
                "mean rotation [deg]",
                "mean translation [mm]",
                "seconds",
            ],
            rows,
        ),
    ]
    if set_rows:
        md += [
            "",
            "Per trial set (1-based triplet numbers; 1-149: robot A held still, 150-298: robot C held still):",
            "",
            _md_table(["", "triplets", "median rotation [deg]", "median translation [mm]"], set_rows),
        ]
    if notes:
        md += [""] + [f"- {n}" for n in notes]
    return result, "\n".join(md)
