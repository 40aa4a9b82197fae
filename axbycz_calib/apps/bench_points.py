"""The benchmark's point-tracker section: `core.points.calibrate_points` against its
Cramér-Rao bound, next to the full-pose solve on the same samples, and on the NAO data
from the tag's position alone. Returns (figures, markdown); `apps.benchmark` runs it.

Simulation (`sim.points.point_samples`): the PUMA 560 pair with the paper's
configurations, m = 100, the robots at Table II high noise (Gaussian of the same
covariance, as the bound assumes), the tracker's point at sigma per axis; two motion
ranges: the paper's (positions held, the marker point on a 0.1 m sphere about the flange)
and both robots' positions also drawn over +-0.3 m per axis.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.apps.bench_practice import load_nao
from axbycz_calib.apps.bench_trials import Config, _log, _md_table, _rng
from axbycz_calib.core.lie import pose_error
from axbycz_calib.core.points import calibrate_points, point_fisher_covariance
from axbycz_calib.core.solver import calibrate
from axbycz_calib.sim.points import point_noise_model, point_samples

__all__ = ["POINT_KEYS", "section_point"]

POINT_KEYS = ("R_X", "t_X", "R_Y", "t_Y", "z")
_UNIT = {"R_X": "deg", "t_X": "mm", "R_Y": "deg", "t_Y": "mm", "z": "mm"}
_SCALE = np.array([math.degrees(1.0), 1e3, math.degrees(1.0), 1e3, 1e3])
#: (label, spread of both robots' positions per axis, m)
RANGES = (("0.1 m sphere (paper)", 0.0), ("+-0.3 m", 0.3))
SIGMAS = (25e-6, 1e-4, 5e-4)


def _errors(X: np.ndarray, Y: np.ndarray, z: np.ndarray, d: Any) -> np.ndarray:
    """(R_X, t_X, R_Y, t_Y, z) errors in deg and mm: eq. (69)-(70) and |z - z_true|."""
    rx, tx = pose_error(X, d.X)
    ry, ty = pose_error(Y, d.Y)
    return np.array([rx, tx, ry, ty, np.linalg.norm(z - d.z)]) * _SCALE


def point_trials(cfg: Config, sigma: float, spread: float, trials: int) -> dict[str, Any]:
    """`trials` data sets; the point solve, its bound and the full-pose solve on each."""
    nm = point_noise_model("high", sigma)
    pt, full, bound = [], [], []
    converged = failures = full_failures = 0
    first_error = ""
    for k in range(trials):
        d = point_samples(_rng(cfg, "point", round(sigma * 1e6), round(spread * 1e3), k), 100, "high", sigma, spread)
        cov = point_fisher_covariance(d.A_true, d.b_true, d.C_true, d.X, d.Y, d.z, nm)
        bound.append(np.sqrt([np.trace(cov[3 * j : 3 * j + 3, 3 * j : 3 * j + 3]) for j in range(5)]) * _SCALE)
        try:
            r = calibrate_points(d.A, d.b, d.C, noise=nm)
            pt.append(_errors(r.X, r.Y, r.z, d))
            converged += int(r.converged)
        except Exception as exc:  # recorded as a failure, never hidden
            failures += 1
            pt.append(np.full(5, np.nan))
            first_error = first_error or f"{type(exc).__name__}: {exc}"
        try:
            f = calibrate(d.A, d.B, d.C, noise=nm)
            full.append(_errors(f.X, f.Y, f.Z[:3, 3], d))
        except Exception:
            full_failures += 1
            full.append(np.full(5, np.nan))
    e, b, fe = np.array(pt), np.array(bound), np.array(full)
    ok = np.isfinite(e).all(axis=1)
    sq, bsq = e[ok] ** 2, b[ok] ** 2
    rms = np.sqrt(sq.mean(axis=0))
    brms = np.sqrt(bsq.mean(axis=0))
    # Standard error of the ratio from the per-trial squares (delta method on a ratio of means).
    ratio = rms / brms
    n = max(int(ok.sum()), 1)
    q = sq / sq.mean(axis=0) - bsq / bsq.mean(axis=0)
    se = 0.5 * ratio * q.std(axis=0, ddof=1) / math.sqrt(n) if n > 1 else np.full(5, np.nan)
    fok = np.isfinite(fe).all(axis=1)
    out: dict[str, Any] = {
        "sigma_mm": 1e3 * sigma, "spread_m": spread, "trials": trials, "converged": converged, "failures": failures,
        "rms": dict(zip(POINT_KEYS, rms)), "bound_rms": dict(zip(POINT_KEYS, brms)),
        "ratio": dict(zip(POINT_KEYS, ratio)), "ratio_se": dict(zip(POINT_KEYS, se)),
        "full_pose_rms": dict(zip(POINT_KEYS, np.sqrt((fe[fok] ** 2).mean(axis=0)))),
        "full_pose_failures": full_failures,
    }
    if first_error:
        out["first_error"] = first_error
    return out


def _nao(cfg: Config) -> tuple[dict[str, Any], list[str]]:
    data = load_nao(Path(cfg.nao_dir))
    if data is None:
        msg = f"NAO data folder {cfg.nao_dir} is missing: skipped"
        return {"skipped": msg}, [msg]
    A, B, C = data
    b = B[:, :3, 3]
    p = calibrate_points(A, b, C)
    f = calibrate(A, B, C)
    assert p.covariance is not None and f.covariance is not None
    rows, res = [], {}
    pairs = (("R_X", p.X, f.X, 0), ("t_X", p.X, f.X, 3), ("R_Y", p.Y, f.Y, 6), ("t_Y", p.Y, f.Y, 9))
    for key, Tp, Tf, i in pairs:
        rot, tra = pose_error(Tp, Tf)
        diff = float(rot if key[0] == "R" else tra)
        # both covariances start [phi_X, rho_X, phi_Y, rho_Y]
        sp = math.sqrt(np.trace(p.covariance[i : i + 3, i : i + 3]))
        sf = math.sqrt(np.trace(f.covariance[i : i + 3, i : i + 3]))
        res[key] = _nao_row(key, diff, sp, sf)
        rows.append(res[key]["row"])
    zd = float(np.linalg.norm(p.z - f.Z[:3, 3]))
    res["z"] = _nao_row("z", zd, math.sqrt(np.trace(p.covariance[12:15, 12:15])),
                        math.sqrt(np.trace(f.covariance[15:18, 15:18])))
    rows.append(res["z"]["row"])
    res["point"] = {"X": p.X, "Y": p.Y, "z": p.z, "rms_mm": 1e3 * p.rms, "warnings": p.warnings}
    res["full_pose"] = {"X": f.X, "Y": f.Y, "t_Z": f.Z[:3, 3]}
    md = [
        "### NAO data (298 triplets), the tag's position alone (B's translation) against the full poses",
        "",
        "Both solves with `noise=None` (the covariance scaled by the residuals); the difference is divided by the "
        "combined 1-sigma sqrt(sigma_point^2 + sigma_pose^2) (both from the same samples, so this is conservative). "
        f"Point fit: residual RMS {1e3 * p.rms:.2f} mm, {p.iterations} iterations, converged {p.converged}.",
        "",
        _md_table(["", "difference", "sigma point", "sigma pose", "difference / combined sigma"], rows),
    ]
    md += [f"- point fit warning: {w}" for w in p.warnings]
    for r in res.values():
        if isinstance(r, dict):
            r.pop("row", None)
    return res, md


def _nao_row(key: str, diff: float, sp: float, sf: float) -> dict[str, Any]:
    s = 1e3 if key[0] != "R" else math.degrees(1.0)
    u = "mm" if key[0] != "R" else "deg"
    comb = math.hypot(sp, sf)
    row = [key, f"{diff * s:.3f} {u}", f"{sp * s:.3f} {u}", f"{sf * s:.3f} {u}", f"{diff / comb:.2f}"]
    return {"difference": diff * s, "sigma_point": sp * s, "sigma_pose": sf * s, "in_sigma": diff / comb,
            "unit": u, "row": row}


def section_point(cfg: Config, cache: dict, out: Path) -> tuple[dict, str]:
    trials = cfg.trials
    _log(f"[point] point tracker, m = 100, high robot noise, {trials} trials per setting")
    t0 = time.perf_counter()
    result: dict[str, Any] = {"trials": trials}
    head = ["range", "tracker sigma", ""] + [f"{k} [{_UNIT[k]}]" for k in POINT_KEYS]
    rows_bound, rows_full = [], []
    checks: dict[str, Any] = {}
    for sigma in SIGMAS:
        for label, spread in RANGES:
            r = point_trials(cfg, sigma, spread, trials)
            key = f"{1e3 * sigma:g} mm / {label}"
            result[key] = r
            s = f"{1e6 * sigma:.0f} um"
            rows = rows_bound if sigma == SIGMAS[0] else rows_full
            rows.append([label, s, "bound RMS"] + [r["bound_rms"][k] for k in POINT_KEYS])
            rows.append([label, s, "point solve RMS"] + [r["rms"][k] for k in POINT_KEYS])
            rows.append([label, s, "RMS / bound ± 1 s.e."]
                        + [f"{r['ratio'][k]:.3f} ± {r['ratio_se'][k]:.3f}" for k in POINT_KEYS])
            if sigma != SIGMAS[0]:
                rows.append([label, s, "full-pose solve RMS (same samples)"]
                            + [r["full_pose_rms"][k] for k in POINT_KEYS])
            checks[key] = {"within_5pct": {k: bool(r["ratio"][k] <= 1.05) for k in POINT_KEYS},
                           "all_converged": r["converged"] == trials}
            _log(f"  {key}: converged {r['converged']}/{trials}, ratio "
                 + ", ".join(f"{k} {r['ratio'][k]:.3f}" for k in POINT_KEYS))
    result["checks"] = checks
    md = [
        f"## Point tracker: A X [b; 1] = Y C [z; 1] (m = 100, robots at Table II high noise, {trials} trials)",
        "",
        "`calibrate_points` (closed-form start, then the maximum-likelihood refinement) on the PUMA 560 pair with "
        "the paper's configurations (`sim.points`); robot noise Gaussian of Table II high's covariance, the tracker's "
        "point N(0, sigma^2) per axis. Errors: eq. (69)-(70) for X and Y, |z - z_true| for the marker point; RMS "
        "over the trials. Bound: `core.points.point_fisher_covariance` at each trial's truth (RMS of the trace). "
        "`± ` is one standard error of the ratio (finite trials).",
        "",
        "### Tracker sigma 25 um (laser-tracker class)",
        "",
        _md_table(head, rows_bound),
        "",
    ]
    for key, c in checks.items():
        r = result[key]
        md.append(f"- {key}: converged in {r['converged']} of {trials} trials ({r['failures']} failures); "
                  "RMS within 5% of the bound: "
                  + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in c["within_5pct"].items()))
    md += ["", "### Tracker sigma 0.1 mm and 0.5 mm, next to the full-pose solve on the same samples", "",
           "Full pose: the same samples with the tracker's orientation added at Table II high's rot_b (Gaussian), "
           "`calibrate(A, B, C)`; its z is Z's translation.", "", _md_table(head, rows_full), ""]
    nao, nao_md = _nao(cfg)
    result["nao"] = nao
    md += nao_md
    result["seconds"] = time.perf_counter() - t0
    return result, "\n".join(md)
