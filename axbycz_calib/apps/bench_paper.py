"""The benchmark's simulated accuracy sections: Table V, Figs. 3-5 (error against m) and
Fig. 9 (convergence), and the Cramér-Rao bound. Each returns (figures, markdown);
`apps.benchmark` runs them and writes the report.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from axbycz_calib.apps.bench_trials import (
    CRB_REFERENCE,
    KEYS,
    LEVELS,
    PAPER_TABLE_V,
    Config,
    _baseline_fns,
    _log,
    _md_table,
    _rng,
    run_trials,
    xyz_errors,
)
from axbycz_calib.core.solver import calibrate
from axbycz_calib.sim import paper as sim


def section_table5(cfg: Config, cache: dict) -> tuple[dict, str]:
    _log(f"[table5] m = 100, high noise, {cfg.trials} trials")
    t0 = time.perf_counter()
    res = run_trials(cfg, "table5", 100, "high", cfg.trials, baselines=_baseline_fns(True))
    cache[(100, "high")] = res
    rows = []
    for name, s in res["methods"].items():
        rows.append([name] + [s["mean"][k] for k in KEYS] + [s["failures"]])
    md = [f"## Table V: mean errors, m = 100, high noise, {cfg.trials} trials", ""]
    md.append(_md_table(["method"] + [f"{k} [{'deg' if k[0] == 'R' else 'mm'}]" for k in KEYS] + ["failures"], rows))
    md.append("")
    rows = [["paper's Table V"] + [PAPER_TABLE_V[k] for k in KEYS]]
    checks = {}
    for name in ("paper", "joint"):
        if name in res["methods"]:
            s = res["methods"][name]["mean"]
            sd, n = res["methods"][name]["std"], max(res["methods"][name]["n"], 1)
            # The standard error says how far a finite-trial mean can fall from its
            # population value: at 500 trials it is about 2% of each mean here.
            rows.append(
                [f"{name}: relative difference ± 1 s.e."]
                + [
                    f"{100 * (s[k] / PAPER_TABLE_V[k] - 1):+.1f}% "
                    f"± {100 * sd[k] / math.sqrt(n) / PAPER_TABLE_V[k]:.1f}%"
                    for k in KEYS
                ]
            )
    md.append(_md_table(["", *KEYS], rows))
    if cfg.table5_paper_trials > cfg.trials and "paper" in res["methods"]:
        # The paper method alone (5 ms a solve) on many more trials: its population mean,
        # against which a 500-trial mean scatters by about 2% (the s.e. above).
        big = run_trials(cfg, "table5", 100, "high", cfg.table5_paper_trials, methods=("paper",))
        sb = big["methods"]["paper"]
        res["paper_many_trials"] = sb
        rows.append(
            [f"paper, {cfg.table5_paper_trials} trials (first {cfg.trials} as above) ± 1 s.e."]
            + [
                f"{100 * (sb['mean'][k] / PAPER_TABLE_V[k] - 1):+.1f}% "
                f"± {100 * sb['std'][k] / math.sqrt(max(sb['n'], 1)) / PAPER_TABLE_V[k]:.1f}%"
                for k in KEYS
            ]
        )
        md[-1] = _md_table(["", *KEYS], rows)
    if "paper" in res["methods"]:
        s = res["methods"]["paper"]["mean"]
        checks["paper_within_5pct"] = {k: bool(abs(s[k] / PAPER_TABLE_V[k] - 1) <= 0.05) for k in KEYS}
    if "paper" in res["methods"] and "joint" in res["methods"]:
        p, j = res["methods"]["paper"]["mean"], res["methods"]["joint"]["mean"]
        checks["joint_below_paper"] = {k: bool(j[k] < p[k]) for k in KEYS}
    for name, c in checks.items():
        md.append("")
        md.append(f"- {name}: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in c.items()))
    errs = [
        f"- {n}: {s['failures']} failures, first: `{s['first_error']}`"
        for n, s in res["methods"].items()
        if s.get("first_error")
    ]
    if errs:
        md += ["", *errs]
    res["checks"] = checks
    res["seconds"] = time.perf_counter() - t0
    return res, "\n".join(md)


def section_curves(cfg: Config, cache: dict, out: Path) -> tuple[dict, str]:
    _log(f"[curves] m = {list(cfg.curve_ms)}, levels {LEVELS}, {cfg.curve_trials} trials each")
    t0 = time.perf_counter()
    base = _baseline_fns(False)
    result: dict[str, Any] = {}
    md = [f"## Figs. 3-5: mean error vs m ({cfg.curve_trials} trials per point)", ""]
    for level in LEVELS:
        per_m = []
        for m in cfg.curve_ms:
            key = (m, level, "curve")
            if key not in cache:
                cache[key] = run_trials(cfg, "curves", m, level, cfg.curve_trials, baselines=base, with_init=True)
            per_m.append(cache[key])
            _log(
                f"  {level} m={m}: "
                + ", ".join(f"{n} R_Y {s['mean']['R_Y']:.4f}" for n, s in cache[key]["methods"].items())
            )
        names = list(per_m[0]["methods"])
        curves = {n: {k: [r["methods"][n]["mean"][k] for r in per_m] for k in KEYS} for n in names}
        result[level] = {
            "m": list(cfg.curve_ms),
            "mean": curves,
            "failures": {n: [r["methods"][n]["failures"] for r in per_m] for n in names},
        }
        md.append(f"### {level} noise")
        md.append("")
        rows = []
        for n in names:
            for i, m in enumerate(cfg.curve_ms):
                rows.append([n, m] + [curves[n][k][i] for k in KEYS])
        md.append(_md_table(["method", "m", *KEYS], rows))
        md.append("")
        _plot_curves(out / f"fig{3 + LEVELS.index(level)}_{level}.png", level, cfg.curve_ms, curves)
    result["seconds"] = time.perf_counter() - t0
    return result, "\n".join(md)


def _plot_curves(path: Path, level: str, ms: Sequence[int], curves: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), constrained_layout=True)
    styles = ["o-", "s--", "^-.", "p:", "d-", "x--"]
    for j, k in enumerate(KEYS):
        ax = axes[j // 3, j % 3]
        for i, (name, c) in enumerate(curves.items()):
            y = np.array(c[k], dtype=float)
            if np.isfinite(y).any():
                ax.plot(ms, y, styles[i % len(styles)], label=name, ms=4)
        ax.set_title(k)
        ax.set_xlabel("m")
        ax.set_ylabel("deg" if k[0] == "R" else "mm")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Mean error vs number of measurements, {level} noise")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def section_convergence(cfg: Config, out: Path | None = None) -> tuple[dict, str]:
    _log(f"[convergence] m = {list(cfg.conv_ms)}, {cfg.conv_trials} trials, closed-form vs random init")
    t0 = time.perf_counter()
    nm = sim.noise_model("high")
    variants = (("paper", "closed-form"), ("paper", "random"), ("joint", "closed-form"), ("joint", "random"))
    result: dict[str, Any] = {"m": list(cfg.conv_ms), "threshold_deg": cfg.conv_threshold_deg}
    rows = []
    for method, init in variants:
        rate, iters, flag_rate = [], [], []
        for m in cfg.conv_ms:
            conv, its, flags = [], [], []
            for k in range(cfg.conv_trials):
                rng = _rng(cfg, "convergence", m, k)
                d = sim.paper_samples(rng, m, "high")
                # Random initial rotations, uniform on SO(3) (the same draw for both methods).
                R0 = Rotation.random(3, random_state=np.random.default_rng([cfg.seed, 99, m, k])).as_matrix()
                try:
                    kw = {} if init == "closed-form" else {"init": (R0[0], R0[1], R0[2])}
                    res = calibrate(d.A, d.B, d.C, method=method, noise=nm, **kw)
                    e = xyz_errors(res.X, res.Y, res.Z, (d.X, d.Y, d.Z))
                    ok = bool(np.max(e[:3]) < cfg.conv_threshold_deg)
                    conv.append(ok)
                    flags.append(bool(res.converged))
                    its.append(float(res.iterations) if ok else np.nan)
                except Exception:
                    conv.append(False)
                    flags.append(False)
                    its.append(np.nan)
            rate.append(float(np.mean(conv)))
            flag_rate.append(float(np.mean(flags)))
            iters.append(float(np.nanmean(its)) if np.isfinite(its).any() else float("nan"))
            rows.append([method, init, m, 100 * rate[-1], 100 * flag_rate[-1], iters[-1]])
        result[f"{method}/{init}"] = {"rate": rate, "flag_rate": flag_rate, "mean_iterations": iters}
        _log(f"  {method}/{init}: rate {rate}, iterations {iters}")
    md = [
        f"## Fig. 9: convergence from the closed-form vs a random initial value (high noise, {cfg.conv_trials} trials)",
        "",
        f"Converged = all three final rotation errors below {cfg.conv_threshold_deg} deg; iterations averaged "
        "over the converged trials; `converged flag` is the solver's own `converged`.",
        "",
        _md_table(["method", "init", "m", "converged [%]", "converged flag [%]", "mean iterations"], rows),
    ]
    if out is not None:
        _plot_convergence(out / "fig9_convergence.png", result)
    result["seconds"] = time.perf_counter() - t0
    return result, "\n".join(md)


def _plot_convergence(path: Path, result: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for key, v in result.items():
        if not isinstance(v, dict) or "rate" not in v:
            continue
        # Colour by initial value, line and marker by method: the two closed-form curves
        # coincide at 100% and must both stay visible.
        method, init = key.split("/")
        style = {
            "color": "C0" if init == "closed-form" else "C3",
            "ls": "-" if method == "paper" else "--",
            "marker": "o" if method == "paper" else "s",
            "mfc": "none" if method == "joint" else None,
            "ms": 7 if method == "joint" else 5,
        }
        a1.plot(result["m"], 100 * np.array(v["rate"]), label=key, **style)
        a2.plot(result["m"], v["mean_iterations"], label=key, **style)
    a1.set_xlabel("m"), a1.set_ylabel("convergence rate [%]"), a1.set_ylim(0, 105), a1.grid(alpha=0.3)
    a2.set_xlabel("m"), a2.set_ylabel("mean iterations (converged)"), a2.grid(alpha=0.3)
    a1.legend(fontsize=8)
    fig.suptitle("Closed-form vs random initial value (high noise)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def section_crb(cfg: Config) -> tuple[dict, str]:
    _log(f"[crb] Gaussian noise of Table II's high covariance, m = 100, {cfg.trials} trials")
    t0 = time.perf_counter()
    res = run_trials(cfg, "crb", 100, "high", cfg.trials, gaussian=True, fisher=True)
    bound = res["crb"]
    rows = [
        ["bound (expected mean)"] + [bound["mean"][k] for k in KEYS],
        ["teammate's reference (mean)"] + [CRB_REFERENCE[k] for k in KEYS],
    ]
    rows.append(["bound (RMS)"] + [bound["rms"][k] for k in KEYS])
    checks: dict[str, Any] = {}
    for name, s in res["methods"].items():
        rows.append([f"{name} (mean)"] + [s["mean"][k] for k in KEYS])
        rows.append([f"{name} (RMS)"] + [s["rms"][k] for k in KEYS])
        sq = res["raw_sq"][name]
        sq = sq[np.all(np.isfinite(sq), axis=1)]
        ratio = {k: s["rms"][k] / bound["rms"][k] for k in KEYS}
        # Standard error of an RMS from n squared errors: se(mean sq) / (2 rms).
        se = {
            k: float(sq[:, i].std(ddof=1) / math.sqrt(max(len(sq), 1)) / (2 * s["rms"][k]) / bound["rms"][k])
            if len(sq) > 1
            else float("nan")
            for i, k in enumerate(KEYS)
        }
        rows.append([f"{name} RMS / bound RMS"] + [f"{ratio[k]:.3f} ± {se[k]:.3f}" for k in KEYS])
        checks[name] = {"ratio": ratio, "ratio_se": se, "within_5pct": {k: bool(ratio[k] <= 1.05) for k in KEYS}}
    del res["raw_sq"]
    res["checks"] = checks
    md = [
        f"## Optimality: Cramér-Rao bound vs measured errors (Gaussian noise, m = 100, {cfg.trials} trials)",
        "",
        "Bound: `core.residuals.fisher_covariance` at each trial's true poses; RMS = sqrt(mean over trials of the "
        "trace of the 3x3 block); expected mean error of the 3-D Gaussian by sampling its covariance. "
        "`± ` is one standard error of the measured RMS (finite trials).",
        "",
        _md_table(["", *KEYS], rows),
    ]
    for name, c in checks.items():
        md.append("")
        md.append(
            f"- {name} RMS within 5% of the bound: "
            + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in c["within_5pct"].items())
        )
    res["seconds"] = time.perf_counter() - t0
    return res, "\n".join(md)
