"""The benchmark's cell section: one solve for three robots against the pairwise chain.

A cell of three PUMA 560 arms (the sensor robot and two marker robots, `sim.cell`), m =
100, Gaussian noise of Table II's high covariance (the Cramér-Rao bound's model), one data
set per trial. Reported: the joint solve's RMS errors against the bound
(`core.cell_model.cell_fisher_covariance` at each trial's true poses), the arm-to-arm
transform between the two marker robots (`CellResult.between`) and X against the pairwise
chain of Section V-F (`method="pairwise"`), on the simulator's cell (markers kept in view),
on the paper's generator for every robot, and with the second marker out of view at half
of the samples; K = 1 against `calibrate`; and the K = 2 solve's time against today's
two-robot solve, timed in the same run on the same data.
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np

from axbycz_calib.apps.bench_trials import Config, _log, _md_table, _rng
from axbycz_calib.core.cell import between_covariance, calibrate_cell
from axbycz_calib.core.cell_model import cell_fisher_covariance
from axbycz_calib.core.lie import invert, pose_error
from axbycz_calib.core.residuals import fisher_covariance
from axbycz_calib.core.solver import calibrate
from axbycz_calib.sim import paper as sim
from axbycz_calib.sim.cell import CellData, cell_samples

__all__ = ["section_cell", "UNKNOWNS"]

#: the unknowns reported, each with its rotation and translation RMS
UNKNOWNS = ("X", "Y_0", "Z_0", "Y_1", "Z_1", "T_01")
_M = 100
_SCENARIOS = (
    ("puma", "PUMA 560 cell, markers in view", {"generator": "puma"}),
    ("paper", "paper's generator for every robot", {"generator": "paper"}),
    ("half", "PUMA 560 cell, marker 1 out of view at half the samples", {"generator": "puma", "out_of_view": {1: 0.5}}),
)


def _block_traces(cov: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(rotation deg^2, translation mm^2) traces of every unknown of `UNKNOWNS`, (6, 2),
    from a cell covariance of K = 2 (T_01 propagated from Y_0, Y_1)."""
    out = np.empty((6, 2))
    starts = (0, 6, 12, 18, 24)
    for j, s in enumerate(starts):
        out[j] = np.trace(cov[s : s + 3, s : s + 3]), np.trace(cov[s + 3 : s + 6, s + 3 : s + 6])
    idx = np.r_[6:12, 18:24]
    tb = between_covariance(Y[0], Y[1], cov[np.ix_(idx, idx)])
    out[5] = np.trace(tb[:3, :3]), np.trace(tb[3:, 3:])
    return out * np.array([math.degrees(1.0) ** 2, 1e6])


def _errors(X: np.ndarray, Y: np.ndarray, Z: np.ndarray, T01: np.ndarray, d: CellData) -> np.ndarray:
    """Errors (deg, mm) of `UNKNOWNS`, (6, 2)."""
    est = np.stack([X, Y[0], Z[0], Y[1], Z[1], T01])
    ref = np.stack([d.X, d.Y[0], d.Z[0], d.Y[1], d.Z[1], invert(d.Y[0]) @ d.Y[1]])
    rot, tr = pose_error(est, ref)
    return np.stack([np.degrees(rot), 1e3 * tr], axis=1)


def _pair_bound(d: CellData, nm: Any) -> np.ndarray:
    """The pairs' own bounds (each pair alone, their correlation through A ignored):
    traces (6, 2) of X (mean of the two pairs') and of the chain T_01 (from the two Y
    blocks); the other rows NaN."""
    covs = []
    for k in range(2):
        seen = d.observed[k]
        covs.append(fisher_covariance(d.A_true[seen], d.B_true[k][seen], d.C_true[k][seen], d.X, d.Y[k], d.Z[k], nm))
    out = np.full((6, 2), np.nan)
    out[0] = [np.mean([np.trace(c[:3, :3]) for c in covs]), np.mean([np.trace(c[3:6, 3:6]) for c in covs])]
    cy = np.zeros((12, 12))
    cy[:6, :6], cy[6:, 6:] = covs[0][6:12, 6:12], covs[1][6:12, 6:12]
    tb = between_covariance(d.Y[0], d.Y[1], cy)
    out[5] = np.trace(tb[:3, :3]), np.trace(tb[3:, 3:])
    return out * np.array([math.degrees(1.0) ** 2, 1e6])


def _scenario(cfg: Config, index: int, kwargs: dict[str, Any], trials: int) -> dict[str, Any]:
    nm = sim.noise_model("high")
    sq: dict[str, list[np.ndarray]] = {"joint": [], "pairwise": [], "pairwise X": []}
    bound, pair_bound = [], []
    failures = {"joint": 0, "pairwise": 0}
    first_error = ""
    for t in range(trials):
        d = cell_samples(_rng(cfg, "cell", index, t), _M, 2, "high", gaussian=True, **kwargs)
        use = d.observed
        bound.append(_block_traces(
            cell_fisher_covariance(d.A_true, d.B_true, d.C_true, d.X, d.Y, d.Z, [nm, nm], use), d.Y))
        pair_bound.append(_pair_bound(d, nm))
        for method in ("joint", "pairwise"):
            try:
                res = calibrate_cell(d.A, d.B, d.C, d.observed, noise=nm, method=method)
                if res.failed:
                    raise RuntimeError(res.failure_line())
            except Exception as exc:  # recorded as a failure, never hidden
                failures[method] += 1
                first_error = first_error or f"{method}: {type(exc).__name__}: {exc}"
                continue
            e = _errors(res.X, res.Y, res.Z, res.between(0, 1)[0], d)
            sq[method].append(e**2)
            if method == "pairwise":
                for p in res.pairs:
                    assert p is not None
                    rot, tr = pose_error(p.X, d.X)
                    sq["pairwise X"].append(np.array([math.degrees(float(rot)), 1e3 * float(tr)]) ** 2)
    rms = {n: np.sqrt(np.mean(v, axis=0)) if v else np.full((6, 2), np.nan) for n, v in sq.items()}
    pair_x = rms["pairwise X"]
    crb = np.sqrt(np.mean(bound, axis=0))
    pcrb = np.sqrt(np.mean(pair_bound, axis=0))
    joint, pairwise = rms["joint"], rms["pairwise"]
    out: dict[str, Any] = {
        "trials": trials,
        "failures": failures,
        "first_error": first_error,
        "rms": {u: {"joint": joint[i].tolist(), "pairwise": pairwise[i].tolist(), "bound": crb[i].tolist()}
                for i, u in enumerate(UNKNOWNS)},
        "ratio_to_bound": {u: (joint[i] / crb[i]).tolist() for i, u in enumerate(UNKNOWNS)},
        "pairwise_x_rms": pair_x.tolist(),
        "joint_over_pairwise": {
            "T_01": (joint[5] / pairwise[5]).tolist(),
            "X": (joint[0] / pair_x).tolist(),
        },
        "bound_ratio": {"T_01": (crb[5] / pcrb[5]).tolist(), "X": (crb[0] / pcrb[0]).tolist()},
    }
    return out


def _k1(cfg: Config, trials: int) -> dict[str, Any]:
    """K = 1 against `calibrate` on the same data: the largest difference of X, Y, Z."""
    nm = sim.noise_model("high")
    worst = 0.0
    for t in range(trials):
        d = cell_samples(_rng(cfg, "cell", 9, t), _M, 1, "high", gaussian=True)
        a = calibrate_cell(d.A, d.B, d.C, noise=nm)
        b = calibrate(d.A, d.B[0], d.C[0], noise=nm)
        worst = max(worst, float(max(np.abs(a.X - b.X).max(), np.abs(a.Y[0] - b.Y).max(), np.abs(a.Z[0] - b.Z).max())))
    return {"trials": trials, "max_difference": worst}


def _timing(cfg: Config, sets: int, repeats: int) -> dict[str, Any]:
    """The K = 2 joint solve against today's two-robot solve (robot 0's pair) at m = 100,
    interleaved on the same data sets; per data set the fastest of ``repeats`` of each, in
    wall time and in this process's CPU time (which other processes on a shared machine do
    not inflate); the ratio is the median over the sets of the per-set ratios."""
    nm = sim.noise_model("high")
    rows = []
    for t in range(sets):
        d = cell_samples(_rng(cfg, "cell", 10, t), _M, 2, "high", gaussian=True)
        best = np.full(4, np.inf)  # cell wall, pair wall, cell cpu, pair cpu
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            calibrate_cell(d.A, d.B, d.C, noise=nm)
            w1, c1 = time.perf_counter(), time.process_time()
            calibrate(d.A, d.B[0], d.C[0], noise=nm)
            w2, c2 = time.perf_counter(), time.process_time()
            best = np.minimum(best, [w1 - w0, w2 - w1, c1 - c0, c2 - c1])
        rows.append(best)
    r = np.array(rows)
    return {"sets": sets, "repeats": repeats, "cell_ms": 1e3 * float(np.median(r[:, 0])),
            "pair_ms": 1e3 * float(np.median(r[:, 1])), "ratio": float(np.median(r[:, 0] / r[:, 1])),
            "cell_cpu_ms": 1e3 * float(np.median(r[:, 2])), "pair_cpu_ms": 1e3 * float(np.median(r[:, 3])),
            "cpu_ratio": float(np.median(r[:, 2] / np.maximum(r[:, 3], 1e-9))), "load": os.getloadavg()[0]}


def section_cell(cfg: Config) -> tuple[dict, str]:
    trials = cfg.trials
    _log(f"[cell] K = 2 marker robots, m = {_M}, Gaussian high noise, {trials} trials per scenario")
    t0 = time.perf_counter()
    res: dict[str, Any] = {}
    md = [
        f"## A cell of three robots: one solve against the pairwise chain (m = {_M}, {trials} trials)",
        "",
        "Three PUMA 560 arms (`sim.cell`: the sensor robot with the tracker, marker robots 0 and 1), Gaussian "
        "noise of Table II's high covariance. Joint: `calibrate_cell` (maximum likelihood over X, Y_k, Z_k, A's "
        "noise shared by the robots); pairwise: each pair alone with `calibrate`, chained as Section V-F "
        "(T_01 = Y_0^-1 Y_1; X: both pairs' X pooled). Bound: the cell's Cramér-Rao bound at each trial's true "
        "poses, RMS = sqrt(mean trace). RMS errors in deg / mm.",
        "",
    ]
    for index, (key, title, kwargs) in enumerate(_SCENARIOS):
        r = _scenario(cfg, index, kwargs, trials)
        res[key] = r
        _log(f"  {key}: ratio to bound {r['ratio_to_bound']}, joint/pairwise {r['joint_over_pairwise']}")
        rows = []
        for u in UNKNOWNS:
            s = r["rms"][u]
            rows.append([u, s["joint"][0], s["bound"][0], r["ratio_to_bound"][u][0], s["pairwise"][0],
                         s["joint"][1], s["bound"][1], r["ratio_to_bound"][u][1], s["pairwise"][1]])
        md += [f"### {title}", "",
               _md_table(["unknown", "R joint", "R bound", "R joint/bound", "R pairwise",
                          "t joint", "t bound", "t joint/bound", "t pairwise"], rows), ""]
        jp, br = r["joint_over_pairwise"], r["bound_ratio"]
        md.append(
            f"- joint / pairwise RMS: T_01 rotation {jp['T_01'][0]:.3f}, translation {jp['T_01'][1]:.3f}; "
            f"X rotation {jp['X'][0]:.3f}, translation {jp['X'][1]:.3f} (pairwise X RMS {r['pairwise_x_rms'][0]:.4f} "
            f"deg, {r['pairwise_x_rms'][1]:.4f} mm)")
        md.append(
            f"- the bounds' ratio (the cell's bound / the pairs' own bounds, their correlation through A ignored): "
            f"T_01 {br['T_01'][0]:.3f} / {br['T_01'][1]:.3f}, X {br['X'][0]:.3f} / {br['X'][1]:.3f}")
        worst = max(max(v) for v in r["ratio_to_bound"].values())
        md.append(f"- every unknown within 1.05x its bound: {'yes' if worst <= 1.05 else 'NO'} (largest {worst:.3f})")
        if r["failures"]["joint"] or r["failures"]["pairwise"]:
            md.append(f"- failures: {r['failures']}, first: `{r['first_error']}`")
        md.append("")
    k1 = _k1(cfg, min(trials, 100))
    res["k1"] = k1
    md.append(f"### K = 1 against `calibrate` ({k1['trials']} trials)\n\nlargest difference of any entry of X, Y, Z: "
              f"{k1['max_difference']:.3g}\n")
    tm = _timing(cfg, 5 if cfg.quick else 30, 3 if cfg.quick else 5)
    res["timing"] = tm
    md.append(
        f"### Time per solve, m = {_M} (same run, same data, fastest of {tm['repeats']} per data set, medians over "
        f"{tm['sets']} sets, load {tm['load']:.1f})\n\nK = 2 joint `calibrate_cell` {tm['cell_ms']:.2f} ms wall / "
        f"{tm['cell_cpu_ms']:.2f} ms CPU, today's two-robot `calibrate` {tm['pair_ms']:.2f} ms wall / "
        f"{tm['pair_cpu_ms']:.2f} ms CPU: ratio {tm['ratio']:.2f} wall, {tm['cpu_ratio']:.2f} CPU\n")
    res["seconds"] = time.perf_counter() - t0
    return res, "\n".join(md)
