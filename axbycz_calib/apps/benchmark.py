"""The paper benchmark: Table V, Figs. 3-5 and 9, the Cramér-Rao bound, timing, real data.

Console script ``axbycz_benchmark`` (also ``python -m axbycz_calib.apps.benchmark``)::

    axbycz_benchmark --out DIR [--quick] [--trials N] [--seed S] [--sections a,b,...]

writes DIR/benchmark.md (markdown tables), DIR/benchmark.json (every number) and PNG plots.
All simulated data come from `axbycz_calib.sim.paper` (the authors' protocol of Section III:
PUMA 560 poses, Table I truth, Table II noise); errors are eq. (69)-(70):
theta(R_hat R_true^-1) in deg and |t_hat - t_true| in mm. Timing is printed and recorded,
never asserted. Each trial draws its data from its own seed (seed, section, m, level,
trial), so methods are compared on identical data and a run is reproducible.

Sections (``--sections``, default all): table5, curves, convergence, crb, timing, ransac,
nao. The real-data section reads ../shared/data/nao (GPL data: read at run time only,
never copied) and is skipped with a note when the folder is missing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.core.lie import exp_so3, make_pose, pose_error
from axbycz_calib.sim import paper as sim

__all__ = ["Config", "run", "main", "xyz_errors", "PAPER_TABLE_V", "CRB_REFERENCE"]

KEYS = ("R_X", "R_Y", "R_Z", "t_X", "t_Y", "t_Z")
#: Table V, "Proposed Algorithm": mean errors over 500 trials, m = 100, high noise (deg, mm).
PAPER_TABLE_V = dict(zip(KEYS, (0.042644, 0.047902, 0.042055, 0.395381, 0.715399, 0.337169)))
#: A teammate's study: the bound's expected mean errors at m = 100, high noise (deg, mm).
CRB_REFERENCE = dict(zip(KEYS, (0.023, 0.041, 0.038, 0.29, 0.61, 0.28)))
#: The authors' code on the NAO data here: median held-out E_i errors (deg, mm).
NAO_REFERENCE = {"rotation_deg": 0.674, "translation_mm": 5.11}
LEVELS = ("low", "medium", "high")
SECTIONS = ("table5", "curves", "convergence", "crb", "timing", "ransac", "nao")
#: ../shared/data/nao relative to the repository (override: AXBYCZ_NAO_DIR or --nao-dir).
NAO_DIR = Path(os.environ.get("AXBYCZ_NAO_DIR", Path(__file__).resolve().parents[2] / "shared" / "data" / "nao"))
_SECTION_ID = {name: i for i, name in enumerate(SECTIONS)}


@dataclass
class Config:
    """Sizes of every section; `Config.full()` is the paper's setting, `quick()` < 1 min."""

    trials: int = 500  # Table V, CRB trials
    table5_paper_trials: int = 5000  # the paper method alone, for its population mean
    curve_trials: int = 500  # per (m, level) of Figs. 3-5
    curve_ms: tuple[int, ...] = tuple(range(10, 101, 10))
    conv_trials: int = 500
    conv_ms: tuple[int, ...] = (10, 20, 50, 100)
    conv_threshold_deg: float = 1.0
    timing_ms: tuple[int, ...] = (10, 30, 100, 1000, 10_000, 100_000)
    timing_budget_s: float = 1.5  # per (method, m): repeats = budget / one solve, 3..200
    ransac_m: int = 300
    ransac_outlier_fraction: float = 0.25
    ransac_repeats: int = 20
    nao_folds: int = 5
    nao_repeats: int = 20
    nao_ransac: bool = True
    nao_dir: str = str(NAO_DIR)
    seed: int = 0
    quick: bool = False
    sections: tuple[str, ...] = SECTIONS

    @classmethod
    def full(cls, trials: int | None = None, seed: int = 0) -> Config:
        t = 500 if trials is None else trials
        return cls(trials=t, table5_paper_trials=10 * t, curve_trials=t, conv_trials=t, seed=seed)

    @classmethod
    def quick_config(cls, trials: int | None = None, seed: int = 0) -> Config:
        t = 10 if trials is None else trials
        return cls(
            trials=t,
            table5_paper_trials=0,
            curve_trials=max(2, t // 2),
            curve_ms=(10, 50, 100),
            conv_trials=max(2, t // 2),
            conv_ms=(20, 100),
            timing_ms=(10, 100, 1000, 10_000),
            timing_budget_s=0.15,
            ransac_repeats=3,
            nao_repeats=2,
            nao_ransac=False,
            seed=seed,
            quick=True,
        )


# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------
def _log(msg: str) -> None:
    print(msg, flush=True)


def _rng(cfg: Config, section: str, *ints: int) -> np.random.Generator:
    return np.random.default_rng([cfg.seed, _SECTION_ID[section], *[int(i) for i in ints]])


def xyz_errors(X: np.ndarray, Y: np.ndarray, Z: np.ndarray, truth: Sequence[np.ndarray]) -> np.ndarray:
    """Errors of eq. (69)-(70): [R_X, R_Y, R_Z] in deg, [t_X, t_Y, t_Z] in mm, shape (6,)."""
    rot, tra = pose_error(np.stack((X, Y, Z)), np.stack(truth))
    return np.concatenate([np.degrees(rot), 1e3 * tra])


def _calibrate() -> Callable[..., Any]:
    try:
        from axbycz_calib import calibrate  # type: ignore[attr-defined]
    except ImportError:
        from axbycz_calib.core.solver import calibrate
    return calibrate


def _optional(module: str) -> Any | None:
    import importlib

    try:
        return importlib.import_module(f"axbycz_calib.{module}")
    except ImportError as exc:  # the module is a teammate's and may not exist yet
        _log(f"  note: axbycz_calib.{module} is not available ({exc}); its rows are skipped")
        return None


def _stats(errs: np.ndarray) -> dict[str, Any]:
    """Mean / RMS / median per column over the finite rows of errs (n, 6)."""
    ok = np.all(np.isfinite(errs), axis=1)
    e = errs[ok]
    out: dict[str, Any] = {"n": int(ok.sum()), "failures": int((~ok).sum())}
    if e.shape[0] == 0:
        for stat in ("mean", "rms", "median", "std"):
            out[stat] = {k: float("nan") for k in KEYS}
        return out
    out["mean"] = dict(zip(KEYS, map(float, e.mean(axis=0))))
    out["rms"] = dict(zip(KEYS, map(float, np.sqrt((e**2).mean(axis=0)))))
    out["median"] = dict(zip(KEYS, map(float, np.median(e, axis=0))))
    out["std"] = dict(zip(KEYS, map(float, e.std(axis=0))))
    return out


def _md_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def fmt(v: Any) -> str:
        if isinstance(v, (float, np.floating)):
            if not np.isfinite(v):
                return "n/a"
            a = abs(float(v))
            if a != 0 and (a < 1e-3 or a >= 1e5):
                return f"{float(v):.3e}"
            return f"{float(v):.4g}" if a >= 100 else f"{float(v):.6f}".rstrip("0").rstrip(".")
        return str(v)

    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(" --- " for _ in headers) + "|"]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


# --------------------------------------------------------------------------------------
# Trials: every method on the same data
# --------------------------------------------------------------------------------------
@dataclass
class _MethodRuns:
    errors: list[np.ndarray] = field(default_factory=list)
    iterations: list[float] = field(default_factory=list)
    first_error: str = ""

    def add(self, err: np.ndarray, iterations: float = float("nan")) -> None:
        self.errors.append(err)
        self.iterations.append(iterations)

    def fail(self, exc: BaseException) -> None:
        self.errors.append(np.full(6, np.nan))
        self.iterations.append(float("nan"))
        if not self.first_error:
            self.first_error = f"{type(exc).__name__}: {exc}"

    def summary(self) -> dict[str, Any]:
        s = _stats(np.array(self.errors).reshape(-1, 6))
        it = np.array(self.iterations, dtype=float)
        s["mean_iterations"] = float(np.nanmean(it)) if np.isfinite(it).any() else float("nan")
        if self.first_error:
            s["first_error"] = self.first_error
        return s


def _baseline_fns(include_defaults: bool) -> dict[str, Callable[[Any, Any], tuple]]:
    bl = _optional("baselines")
    if bl is None:
        return {}
    # The paper used Horaud & Dornaika for AX = XB and Li et al. for AX = YB. Li's linear
    # solve needs the AX = YB "B" (here C of set 2) to vary in translation, and the
    # authors' protocol holds each arm's position fixed (only its orientation is drawn),
    # so Li's rotation collapses on this data (baselines raises DegenerateDataError);
    # Shah's Kronecker solve is used for AX = YB instead.
    fns: dict[str, Callable[[Any, Any], tuple]] = {
        "two-step": lambda s1, s2: bl.two_step(s1, s2, axxb="horaud", axyb="shah"),
        "three-step": lambda s1, s2: bl.three_step(s1, s2, axxb="horaud"),
    }
    if include_defaults:
        fns["two-step (Park+Shah)"] = lambda s1, s2: bl.two_step(s1, s2)
        fns["three-step (Park)"] = lambda s1, s2: bl.three_step(s1, s2)
    return fns


def run_trials(
    cfg: Config,
    section: str,
    m: int,
    level: str,
    trials: int,
    methods: Sequence[str] = ("paper", "joint"),
    baselines: dict[str, Callable[[Any, Any], tuple]] | None = None,
    gaussian: bool = False,
    with_init: bool = False,
    fisher: bool = False,
) -> dict[str, Any]:
    """`trials` data sets at (m, level); every method solved on each; summaries per method."""
    calibrate = _calibrate()
    nm = sim.noise_model(level)
    runs = {name: _MethodRuns() for name in methods}
    for name in baselines or {}:
        runs[name] = _MethodRuns()
    if with_init:
        from axbycz_calib.core.closed_form import paper_initial

        runs["paper init (first 10)"] = _MethodRuns()
    crb_trace = []
    crb_mean = []
    li = LEVELS.index(level)
    for k in range(trials):
        rng = _rng(cfg, section, m, li, k, int(gaussian))
        d = sim.paper_samples(rng, m, level, gaussian=gaussian)
        truth = (d.X, d.Y, d.Z)
        for name in methods:
            try:
                res = calibrate(d.A, d.B, d.C, method=name, noise=nm)
                runs[name].add(xyz_errors(res.X, res.Y, res.Z, truth), float(res.iterations))
            except Exception as exc:  # recorded as a failure, never hidden
                runs[name].fail(exc)
        if with_init:
            n0 = min(10, m)
            try:
                RX, RY, RZ = paper_initial(d.A[:n0, :3, :3], d.B[:n0, :3, :3], d.C[:n0, :3, :3])
                e = xyz_errors(make_pose(RX, np.zeros(3)), make_pose(RY, np.zeros(3)), make_pose(RZ, np.zeros(3)), truth)
                e[3:] = np.nan  # rotations only (the paper plots only their rotation errors)
                runs["paper init (first 10)"].errors.append(e)
                runs["paper init (first 10)"].iterations.append(float("nan"))
            except Exception as exc:
                runs["paper init (first 10)"].fail(exc)
        if baselines:
            s1, s2 = sim.paper_nonsimultaneous(rng, m, level, gaussian=gaussian)
            for name, fn in baselines.items():
                try:
                    X, Y, Z = fn(s1, s2)
                    runs[name].add(xyz_errors(X, Y, Z, truth))
                except Exception as exc:
                    runs[name].fail(exc)
        if fisher:
            tr, mn = _crb_trial(d, nm, rng)
            crb_trace.append(tr)
            crb_mean.append(mn)
    out: dict[str, Any] = {"m": m, "level": level, "trials": trials, "gaussian": gaussian}
    summaries = {}
    for name, r in runs.items():
        if name == "paper init (first 10)":
            e = np.array(r.errors).reshape(-1, 6)[:, :3]
            ok = np.all(np.isfinite(e), axis=1)
            s = {"n": int(ok.sum()), "failures": int((~ok).sum())}
            s["mean"] = {**dict(zip(KEYS[:3], map(float, e[ok].mean(axis=0)))), **{k: float("nan") for k in KEYS[3:]}}
            summaries[name] = s
        else:
            summaries[name] = r.summary()
    out["methods"] = summaries
    if fisher:
        tr = np.array(crb_trace)
        out["crb"] = {
            # E|e|^2 averaged over the trials' geometries -> RMS error of an efficient estimator.
            "rms": dict(zip(KEYS, map(float, np.sqrt(tr.mean(axis=0))))),
            "mean": dict(zip(KEYS, map(float, np.mean(crb_mean, axis=0)))),
        }
        # Raw per-trial squared errors let us give a standard error of the measured RMS.
        out["raw_sq"] = {
            name: (np.array(r.errors).reshape(-1, 6) ** 2) for name, r in runs.items() if name in methods
        }
    return out


def _crb_trial(d: sim.SimData, nm: Any, rng: np.random.Generator, draws: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """Cramér-Rao bound of one trial's geometry: (E|e|^2 (6,), E|e| (6,)) in deg^2 / mm^2, deg / mm."""
    from axbycz_calib.core.residuals import fisher_covariance

    cov = np.asarray(fisher_covariance(d.A_true, d.B_true, d.C_true, d.X, d.Y, d.Z, nm), dtype=float)
    # Order [phi_X, rho_X, phi_Y, rho_Y, phi_Z, rho_Z] with the solver's documented
    # perturbation (Exp(phi) R, t + rho): phi's norm is eq. (69)'s angle, rho's eq. (70)'s.
    covs = [cov[6 * j : 6 * j + 3, 6 * j : 6 * j + 3] * math.degrees(1.0) ** 2 for j in range(3)]
    covs += [cov[6 * j + 3 : 6 * j + 6, 6 * j + 3 : 6 * j + 6] * 1e6 for j in range(3)]
    trace = np.array([np.trace(c) for c in covs])
    # E|e| of a zero-mean 3-D Gaussian has no closed form for unequal variances: sample it.
    z = rng.standard_normal((draws, 3))
    mean = []
    for c in covs:
        w, V = np.linalg.eigh(0.5 * (c + c.T))
        L = V * np.sqrt(np.clip(w, 0.0, None))
        mean.append(float(np.linalg.norm(z @ L.T, axis=1).mean()))
    return trace, np.array(mean)


# --------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------
def section_table5(cfg: Config, cache: dict) -> tuple[dict, str]:
    _log(f"[table5] m = 100, high noise, {cfg.trials} trials")
    t0 = time.perf_counter()
    res = run_trials(cfg, "table5", 100, "high", cfg.trials, baselines=_baseline_fns(True))
    cache[(100, "high")] = res
    rows = []
    for name, s in res["methods"].items():
        rows.append([name] + [s["mean"][k] for k in KEYS] + [s["failures"]])
    md = ["## Table V: mean errors, m = 100, high noise, %d trials" % cfg.trials, ""]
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
                + [f"{100 * (s[k] / PAPER_TABLE_V[k] - 1):+.1f}% ± {100 * sd[k] / math.sqrt(n) / PAPER_TABLE_V[k]:.1f}%" for k in KEYS]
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
            + [f"{100 * (sb['mean'][k] / PAPER_TABLE_V[k] - 1):+.1f}% ± {100 * sb['std'][k] / math.sqrt(max(sb['n'], 1)) / PAPER_TABLE_V[k]:.1f}%" for k in KEYS]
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
    errs = [f"- {n}: {s['failures']} failures, first: `{s['first_error']}`" for n, s in res["methods"].items() if s.get("first_error")]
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
    md = ["## Figs. 3-5: mean error vs m (%d trials per point)" % cfg.curve_trials, ""]
    for level in LEVELS:
        per_m = []
        for m in cfg.curve_ms:
            key = (m, level, "curve")
            if key not in cache:
                cache[key] = run_trials(cfg, "curves", m, level, cfg.curve_trials, baselines=base, with_init=True)
            per_m.append(cache[key])
            _log(f"  {level} m={m}: " + ", ".join(f"{n} R_Y {s['mean']['R_Y']:.4f}" for n, s in cache[key]["methods"].items()))
        names = list(per_m[0]["methods"])
        curves = {n: {k: [r["methods"][n]["mean"][k] for r in per_m] for k in KEYS} for n in names}
        result[level] = {"m": list(cfg.curve_ms), "mean": curves, "failures": {n: [r["methods"][n]["failures"] for r in per_m] for n in names}}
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


def section_convergence(cfg: Config) -> tuple[dict, str]:
    _log(f"[convergence] m = {list(cfg.conv_ms)}, {cfg.conv_trials} trials, closed-form vs random init")
    from scipy.spatial.transform import Rotation

    calibrate = _calibrate()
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
        "## Fig. 9: convergence from the closed-form vs a random initial value (high noise, %d trials)" % cfg.conv_trials,
        "",
        f"Converged = all three final rotation errors below {cfg.conv_threshold_deg} deg; iterations averaged "
        "over the converged trials; `converged flag` is the solver's own `converged`.",
        "",
        _md_table(["method", "init", "m", "converged [%]", "converged flag [%]", "mean iterations"], rows),
    ]
    _plot_convergence(cfg, result)
    result["seconds"] = time.perf_counter() - t0
    return result, "\n".join(md)


_OUT: Path | None = None


def _plot_convergence(cfg: Config, result: dict) -> None:
    if _OUT is None:
        return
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
        style = dict(color="C0" if init == "closed-form" else "C3", ls="-" if method == "paper" else "--",
                     marker="o" if method == "paper" else "s", mfc="none" if method == "joint" else None, ms=7 if method == "joint" else 5)
        a1.plot(result["m"], 100 * np.array(v["rate"]), label=key, **style)
        a2.plot(result["m"], v["mean_iterations"], label=key, **style)
    a1.set_xlabel("m"), a1.set_ylabel("convergence rate [%]"), a1.set_ylim(0, 105), a1.grid(alpha=0.3)
    a2.set_xlabel("m"), a2.set_ylabel("mean iterations (converged)"), a2.grid(alpha=0.3)
    a1.legend(fontsize=8)
    fig.suptitle("Closed-form vs random initial value (high noise)")
    fig.savefig(_OUT / "fig9_convergence.png", dpi=110)
    plt.close(fig)


def section_crb(cfg: Config) -> tuple[dict, str]:
    _log(f"[crb] Gaussian noise of Table II's high covariance, m = 100, {cfg.trials} trials")
    t0 = time.perf_counter()
    res = run_trials(cfg, "crb", 100, "high", cfg.trials, gaussian=True, fisher=True)
    bound = res["crb"]
    rows = [["bound (expected mean)"] + [bound["mean"][k] for k in KEYS], ["teammate's reference (mean)"] + [CRB_REFERENCE[k] for k in KEYS]]
    rows.append(["bound (RMS)"] + [bound["rms"][k] for k in KEYS])
    checks: dict[str, Any] = {}
    for name, s in res["methods"].items():
        rows.append([f"{name} (mean)"] + [s["mean"][k] for k in KEYS])
        rows.append([f"{name} (RMS)"] + [s["rms"][k] for k in KEYS])
        sq = res["raw_sq"][name]
        sq = sq[np.all(np.isfinite(sq), axis=1)]
        ratio = {k: s["rms"][k] / bound["rms"][k] for k in KEYS}
        # Standard error of an RMS from n squared errors: se(mean sq) / (2 rms).
        se = {k: float(sq[:, i].std(ddof=1) / math.sqrt(max(len(sq), 1)) / (2 * s["rms"][k]) / bound["rms"][k]) if len(sq) > 1 else float("nan") for i, k in enumerate(KEYS)}
        rows.append([f"{name} RMS / bound RMS"] + [f"{ratio[k]:.3f} ± {se[k]:.3f}" for k in KEYS])
        checks[name] = {"ratio": ratio, "ratio_se": se, "within_5pct": {k: bool(ratio[k] <= 1.05) for k in KEYS}}
    del res["raw_sq"]
    res["checks"] = checks
    md = [
        "## Optimality: Cramér-Rao bound vs measured errors (Gaussian noise, m = 100, %d trials)" % cfg.trials,
        "",
        "Bound: `solver.fisher_covariance` at each trial's true poses; RMS = sqrt(mean over trials of the "
        "trace of the 3x3 block); expected mean error of the 3-D Gaussian by sampling its covariance. "
        "`± ` is one standard error of the measured RMS (finite trials).",
        "",
        _md_table(["", *KEYS], rows),
    ]
    for name, c in checks.items():
        md.append("")
        md.append(f"- {name} RMS within 5% of the bound: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in c["within_5pct"].items()))
    res["seconds"] = time.perf_counter() - t0
    return res, "\n".join(md)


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
    calibrate = _calibrate()
    result: dict[str, Any] = {"m": list(cfg.timing_ms)}
    rows = []
    for label, kw in (("default", {}), ("paper", {"method": "paper"})):
        ts, cs = [], []
        for m in cfg.timing_ms:
            d = sim.paper_samples(_rng(cfg, "timing", m), m, "high")
            try:
                med, cpu, n = _time_call(lambda: calibrate(d.A, d.B, d.C, **kw), cfg.timing_budget_s)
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
        targets.append(f"- default at m = 100: {1e3 * result['default'][i]:.2f} ms wall, {1e3 * result['default_cpu'][i]:.2f} ms CPU (target <= 3 ms)")
        targets.append(f"- paper at m = 100: {1e3 * result['paper'][i]:.2f} ms wall, {1e3 * result['paper_cpu'][i]:.2f} ms CPU (target <= 5 ms)")
    if 100_000 in ms:
        i = ms.index(100_000)
        targets.append(f"- default at m = 100 000: {result['default'][i]:.3f} s wall, {result['default_cpu'][i]:.3f} s CPU (target <= 1 s)")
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
    calibrate = _calibrate()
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
    md += [f"Load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}; noise-aware (chi2) inlier test with the true noise model.", ""]
    if times:
        md.append(
            _md_table(
                ["median wall [ms]", "median CPU [ms]", "max wall [ms]", "good samples kept", "outliers accepted", *KEYS],
                [[result["median_ms"], result["median_cpu_ms"], result["max_ms"], result["inlier_recall"], result["outliers_accepted"], *[result["mean_errors"][k] for k in KEYS]]],
            )
        )
        md.append("")
        md.append(f"- target: median <= 100 ms; measured {result['median_ms']:.1f} ms wall, {result['median_cpu_ms']:.1f} ms CPU")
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
    from scipy.io import loadmat

    d = loadmat(str(f))
    stack = lambda key: np.stack([np.asarray(x, dtype=float) for x in d[key][0]])  # noqa: E731
    return stack("headTf"), stack("tagTf"), stack("handTf")


def section_nao(cfg: Config) -> tuple[dict, str]:
    data = load_nao(Path(cfg.nao_dir))
    if data is None:
        msg = f"NAO data folder {cfg.nao_dir} is missing: real-data section skipped"
        _log(f"[nao] {msg}")
        return {"skipped": msg}, "## Real data (NAO)\n\n" + msg
    A, B, C = data
    _log(f"[nao] {len(A)} triplets, {cfg.nao_folds}-fold cross-validation x {cfg.nao_repeats}")
    try:
        from axbycz_calib import cross_validate
    except ImportError as exc:
        msg = f"axbycz_calib.cross_validate is not available ({exc}): real-data section skipped"
        _log(f"  note: {msg}")
        return {"skipped": msg}, "## Real data (NAO)\n\n" + msg
    result: dict[str, Any] = {"triplets": len(A), "folds": cfg.nao_folds, "repeats": cfg.nao_repeats, "reference": NAO_REFERENCE}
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
        rows.append([label, r["median_rotation_deg"], r["median_translation_mm"], r["mean_rotation_deg"], r["mean_translation_mm"], f"{secs:.1f}"])
        _log(f"  {label}: median held-out {r['median_rotation_deg']:.3f} deg, {r['median_translation_mm']:.2f} mm ({secs:.1f} s)")
    md = [
        "## Real data: NAO robots (298 triplets, %d-fold cross-validation x %d)" % (cfg.nao_folds, cfg.nao_repeats),
        "",
        "Held-out errors of E_i (eq. 71-73), every sample scored once per repeat (outliers included). "
        "Data: ../shared/data/nao (GPL, read at run time only).",
        "",
        _md_table(["", "median rotation [deg]", "median translation [mm]", "mean rotation [deg]", "mean translation [mm]", "seconds"], rows),
    ]
    if set_rows:
        md += ["", "Per trial set (1-based triplet numbers; 1-149: robot A held still, 150-298: robot C held still):", "",
               _md_table(["", "triplets", "median rotation [deg]", "median translation [mm]"], set_rows)]
    if notes:
        md += [""] + [f"- {n}" for n in notes]
    return result, "\n".join(md)


# --------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------
def run(cfg: Config, out: Path) -> dict[str, Any]:
    """Run the selected sections, write benchmark.md / benchmark.json / PNGs into out."""
    global _OUT
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _OUT = out
    t0 = time.perf_counter()
    results: dict[str, Any] = {"config": asdict(cfg)}
    md = [
        "# axbycz_calib benchmark" + (" (quick)" if cfg.quick else ""),
        "",
        f"Seed {cfg.seed}; simulation: the authors' protocol (PUMA 560 poses around main.m's standard "
        "configurations, Table I truth, Table II uniform noise) unless stated. Errors: eq. (69)-(70), deg and mm.",
        "",
    ]
    cache: dict = {}
    for name in cfg.sections:
        ts = time.perf_counter()
        if name == "table5":
            r, text = section_table5(cfg, cache)
        elif name == "curves":
            r, text = section_curves(cfg, cache, out)
        elif name == "convergence":
            r, text = section_convergence(cfg)
        elif name == "crb":
            r, text = section_crb(cfg)
        elif name == "timing":
            r, text = section_timing(cfg, out)
        elif name == "ransac":
            r, text = section_ransac(cfg)
        elif name == "nao":
            r, text = section_nao(cfg)
        else:
            raise ValueError(f"unknown section {name!r}; choose from {', '.join(SECTIONS)}")
        results[name] = r
        md += [text, ""]
        _log(text)
        _log(f"[{name}] done in {time.perf_counter() - ts:.1f} s\n")
        # Written after every section so a long run leaves partial results behind.
        (out / "benchmark.json").write_text(json.dumps(_jsonable(results), indent=1))
        (out / "benchmark.md").write_text("\n".join(md) + "\n")
    results["seconds"] = time.perf_counter() - t0
    md.append(f"Total time: {results['seconds']:.1f} s")
    (out / "benchmark.json").write_text(json.dumps(_jsonable(results), indent=1))
    (out / "benchmark.md").write_text("\n".join(md) + "\n")
    _log(f"wrote {out / 'benchmark.md'}, {out / 'benchmark.json'} ({results['seconds']:.1f} s)")
    return results


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="axbycz_benchmark", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    p.add_argument("--quick", action="store_true", help="small sizes: finishes in under a minute")
    p.add_argument("--trials", type=int, default=None, help="trials per setting (default 500, quick 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sections", default=",".join(SECTIONS), help="comma-separated subset of: " + ", ".join(SECTIONS))
    p.add_argument("--curve-ms", default=None, help="comma-separated m values for Figs. 3-5")
    p.add_argument("--timing-ms", default=None, help="comma-separated m values for the timing section")
    p.add_argument("--nao-dir", default=None, help=f"folder of the NAO .mat files (default {NAO_DIR})")
    a = p.parse_args(argv)
    if a.trials is not None and a.trials < 1:
        p.error("--trials must be >= 1")
    cfg = Config.quick_config(a.trials, a.seed) if a.quick else Config.full(a.trials, a.seed)
    sections = tuple(s.strip() for s in a.sections.split(",") if s.strip())
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        p.error(f"unknown section(s) {', '.join(bad)}; choose from {', '.join(SECTIONS)}")
    cfg.sections = sections
    if a.nao_dir:
        cfg.nao_dir = a.nao_dir
    try:
        if a.curve_ms:
            cfg.curve_ms = tuple(int(x) for x in a.curve_ms.split(","))
        if a.timing_ms:
            cfg.timing_ms = tuple(int(x) for x in a.timing_ms.split(","))
    except ValueError:
        p.error("--curve-ms / --timing-ms take comma-separated integers")
    run(cfg, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
