"""The benchmark's practical sections: solve timing, RANSAC (Section IV-B) against gross
outliers, and the real NAO data (Section V-D, k-fold cross-validation, with the two- and
three-step baselines on the same folds). Each returns (figures, markdown);
`apps.benchmark` runs them and writes the report. Two of them also run on their own:

    python -m axbycz_calib.apps.bench_practice solver [--rounds 3] [--repeats 15] [--ms 100,1000,10000]
    python -m axbycz_calib.apps.bench_practice nao [--folds 5] [--repeats 20] [--seed 0] [--data DIR]

``solver``: the median wall and CPU time of ``--repeats`` solves (``--ransac-repeats`` for
RANSAC) per m of `sim.paper.paper_samples` data (``--level``, one data set per m from
``--seed``) of ``default`` (``calibrate(A, B, C)``), ``paper``, ``ransac``
(``robust="ransac", seed=0``) and ``warm`` (``init=`` the default answer on the same samples
minus the newest one: the per-capture running estimate); ``--rounds`` repeats the table and
keeps each cell's lowest median (a shared machine's load comes and goes). To time another
checkout, put its package first on the path from outside the repository. ``nao``: the
`section_nao` table. Run with ``OMP_NUM_THREADS=1``; timing is printed, never asserted.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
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
from axbycz_calib.core import baselines
from axbycz_calib.core.crossval import cross_validate
from axbycz_calib.core.lie import exp_so3, make_pose
from axbycz_calib.core.residuals import residuals
from axbycz_calib.core.solver import calibrate
from axbycz_calib.sim import paper as sim


def _time_call(fn: Callable[[], Any], budget: float, repeats: int | None = None) -> tuple[float, float, int]:
    """Median wall and CPU time of fn over repeats chosen to fit `budget` s (3..200 repeats;
    exactly `repeats` when given).

    The CPU time (process_time, one thread) is what the solve itself costs; the wall time
    also holds waiting for the CPU when other work shares the machine.
    """
    t = time.perf_counter()
    fn()  # warm-up, also sizes the repeat count
    one = time.perf_counter() - t
    n = repeats if repeats is not None else int(min(200, max(3, budget / max(one, 1e-6))))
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


#: `solver_timing`'s methods: calibrate's keyword arguments (warm: see the module docstring).
SOLVER_METHODS: dict[str, dict[str, Any]] = {
    "default": {}, "paper": {"method": "paper"}, "ransac": {"robust": "ransac", "seed": 0}, "warm": {}}


def solver_timing(ms: Sequence[int], methods: Sequence[str] = tuple(SOLVER_METHODS), repeats: int = 15,
                  ransac_repeats: int = 5, level: str = "high", seed: int = 0, rounds: int = 1) -> str:
    """The markdown table of `solver` (see the module docstring), with the load average."""
    cells: dict[tuple[str, int], list[tuple[float, float, int]]] = {}
    for _ in range(rounds):
        for name in methods:
            for m in ms:
                d = sim.paper_samples(np.random.default_rng([seed, m]), m, level)
                kw = dict(SOLVER_METHODS[name])
                if name == "warm":
                    prev = calibrate(d.A[:-1], d.B[:-1], d.C[:-1])
                    kw = {"init": (prev.X, prev.Y, prev.Z)}
                n = ransac_repeats if name == "ransac" else repeats
                cells.setdefault((name, m), []).append(
                    _time_call(functools.partial(calibrate, d.A, d.B, d.C, **kw), 0.0, n))
    label = f"lowest of {rounds} rounds' medians" if rounds > 1 else "median"
    lines = [f"| method | m | wall ms ({label}) | CPU ms ({label}) | repeats |", "| --- | --- | --- | --- | --- |"]
    for (name, m), runs in cells.items():
        lines.append(f"| {name} | {m} | {1e3 * min(r[0] for r in runs):.1f} | {1e3 * min(r[1] for r in runs):.1f} "
                     f"| {runs[0][2]} x {len(runs)} |")
    return "\n".join(lines)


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


def nao_baseline(A: np.ndarray, B: np.ndarray, C: np.ndarray, fold_of: np.ndarray,
                 pipeline: Callable[..., Any]) -> tuple[np.ndarray, np.ndarray]:
    """Held-out errors (repeats, m) of a two- or three-step pipeline (`core.baselines`) on the
    folds `fold_of` of the joint fit: set 1 the training triplets of the C-still trials, set 2
    those of the A-still trials, relative motions within a trial only (the still robot stood
    elsewhere in each)."""
    m = A.shape[0]
    still_c = np.zeros(m, dtype=bool)
    trial = np.zeros(m, dtype=int)
    for t, (a, b) in enumerate(NAO_TRIAL_SETS):
        still_c[a:b] = a >= NAO_TRIAL_SETS[3][0]
        trial[a:b] = t
    rot = np.empty(fold_of.shape)
    trans = np.empty(fold_of.shape)
    for r in range(fold_of.shape[0]):
        for k in range(fold_of[r].max() + 1):
            test = fold_of[r] == k
            tr1, tr2 = ~test & still_c, ~test & ~still_c
            groups = {"groups1": trial[tr1]}
            if pipeline is baselines.three_step:
                groups["groups2"] = trial[tr2]
            X, Y, Z = pipeline((A[tr1], B[tr1], C[tr1]), (A[tr2], B[tr2], C[tr2]), **groups)
            rot[r, test], trans[r, test] = residuals(A[test], B[test], C[test], X, Y, Z)
    return rot, trans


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
            ("paper + ransac (chi2)", {"method": "paper", "robust": "ransac"}),
            ("joint + ransac (fixed 1.5 deg / 6 mm)", {"robust": "ransac", "ransac_options": {"threshold": "fixed"}}),
        ]
    notes = []
    if not cfg.nao_ransac:
        notes.append("RANSAC variants skipped in --quick mode (each fold runs a full RANSAC).")
    fold_of = None
    baseline_rows = (("two-step (Park + Shah)", baselines.two_step), ("three-step (Park)", baselines.three_step))
    for label, kw in [*variants, *baseline_rows]:
        t = time.perf_counter()
        try:
            if callable(kw):  # a baseline on the joint fit's folds
                if fold_of is None:
                    continue
                rot, tra = nao_baseline(A, B, C, fold_of, kw)
            else:
                cv = cross_validate(A, B, C, folds=cfg.nao_folds, repeats=cfg.nao_repeats, seed=cfg.seed, **kw)
                fold_of = cv.fold_of if fold_of is None else fold_of
                rot = np.asarray(cv.rotation)  # (repeats, m): column i is sample i held out
                tra = np.asarray(cv.translation)
        except Exception as exc:
            _log(f"  {label}: failed: {type(exc).__name__}: {exc}")
            result[label] = {"error": f"{type(exc).__name__}: {exc}"}
            notes.append(f"{label}: failed: `{type(exc).__name__}: {exc}`")
            continue
        secs = time.perf_counter() - t
        r: dict[str, Any] = {
            "median_rotation_deg": math.degrees(float(np.median(rot))),
            "median_translation_mm": 1e3 * float(np.median(tra)),
            "mean_rotation_deg": math.degrees(float(np.mean(rot))),
            "mean_translation_mm": 1e3 * float(np.mean(tra)),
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


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_practice", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    t = sub.add_parser("solver", help="time per solve of calibrate (the README's table)")
    t.add_argument("--ms", default="100,1000,10000", help="comma-separated sample counts")
    t.add_argument("--repeats", type=int, default=15, help="solves per (method, m); the median is printed")
    t.add_argument("--ransac-repeats", type=int, default=5, help="solves per m for ransac (slower)")
    t.add_argument("--level", default="high", choices=("low", "medium", "high"), help="noise level of Table II")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--methods", default=",".join(SOLVER_METHODS), help="comma-separated subset")
    t.add_argument("--rounds", type=int, default=1, help="repeat the table; each cell keeps its lowest median")
    n = sub.add_parser("nao", help="the NAO real-data cross-validation with the baselines")
    n.add_argument("--data", default=str(NAO_DIR), help="folder with the NAO .mat files")
    n.add_argument("--folds", type=int, default=5)
    n.add_argument("--repeats", type=int, default=20)
    n.add_argument("--seed", type=int, default=0)
    n.add_argument("--no-ransac", action="store_true", help="skip the (slower) RANSAC rows")
    a = p.parse_args(argv)
    if a.what == "solver":
        methods = [m for m in a.methods.split(",") if m]
        bad = [m for m in methods if m not in SOLVER_METHODS]
        if bad:
            p.error(f"unknown method(s) {', '.join(bad)}; choose from {', '.join(SOLVER_METHODS)}")
        try:
            ms = [int(x) for x in a.ms.split(",")]
        except ValueError:
            p.error("--ms takes comma-separated integers")
        load = " / ".join(f"{v:.2f}" for v in os.getloadavg())
        print(f"load average before: {load} on {os.cpu_count()} cores; "
              f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}", flush=True)
        print(solver_timing(ms, methods, a.repeats, a.ransac_repeats, a.level, a.seed, a.rounds))
        print(f"load average after: {' / '.join(f'{v:.2f}' for v in os.getloadavg())}")
        return 0
    cfg = Config.full(None, a.seed)
    cfg.nao_folds, cfg.nao_repeats, cfg.nao_ransac, cfg.nao_dir = a.folds, a.repeats, not a.no_ransac, a.data
    fig, md = section_nao(cfg)
    print(md)
    return 1 if "skipped" in fig else 0


if __name__ == "__main__":
    sys.exit(main())
