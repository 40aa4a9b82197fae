"""The benchmark's configuration and its trial loop: every method solved on the same
simulated data (the authors' protocol of Section III), errors of eq. (69)-(70), and the
statistics and markdown tables the sections report. Used by `apps.bench_sections`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.core import baselines as bl
from axbycz_calib.core.closed_form import paper_initial
from axbycz_calib.core.lie import make_pose, pose_error
from axbycz_calib.core.residuals import fisher_covariance
from axbycz_calib.core.solver import calibrate
from axbycz_calib.sim import paper as sim

__all__ = [
    "KEYS",
    "PAPER_TABLE_V",
    "CRB_REFERENCE",
    "NAO_REFERENCE",
    "LEVELS",
    "SECTIONS",
    "NAO_DIR",
    "Config",
    "xyz_errors",
    "run_trials",
]

KEYS = ("R_X", "R_Y", "R_Z", "t_X", "t_Y", "t_Z")
#: Table V, "Proposed Algorithm": mean errors over 500 trials, m = 100, high noise (deg, mm).
PAPER_TABLE_V = dict(zip(KEYS, (0.042644, 0.047902, 0.042055, 0.395381, 0.715399, 0.337169)))
#: A teammate's study: the bound's expected mean errors at m = 100, high noise (deg, mm).
CRB_REFERENCE = dict(zip(KEYS, (0.023, 0.041, 0.038, 0.29, 0.61, 0.28)))
#: The authors' code on the NAO data here: median held-out E_i errors (deg, mm).
NAO_REFERENCE = {"rotation_deg": 0.674, "translation_mm": 5.11}
LEVELS = ("low", "medium", "high")
#: the sections of `axbycz_benchmark`, in the order they run
SECTIONS = ("table5", "curves", "convergence", "crb", "timing", "ransac", "nao", "offset", "guidance", "point",
            "cell", "drift", "reference")
#: ../shared/data/nao relative to the repository (override: AXBYCZ_NAO_DIR or --nao-dir).
NAO_DIR = Path(os.environ.get("AXBYCZ_NAO_DIR", Path(__file__).resolve().parents[3] / "shared" / "data" / "nao"))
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
    nm = sim.noise_model(level)
    runs = {name: _MethodRuns() for name in methods}
    for name in baselines or {}:
        runs[name] = _MethodRuns()
    if with_init:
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
                e = xyz_errors(
                    make_pose(RX, np.zeros(3)), make_pose(RY, np.zeros(3)), make_pose(RZ, np.zeros(3)), truth
                )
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
        out["raw_sq"] = {name: (np.array(r.errors).reshape(-1, 6) ** 2) for name, r in runs.items() if name in methods}
    return out


def _crb_trial(d: sim.SimData, nm: Any, rng: np.random.Generator, draws: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """Cramér-Rao bound of one trial's geometry: (E|e|^2 (6,), E|e| (6,)) in deg^2 / mm^2, deg / mm."""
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
