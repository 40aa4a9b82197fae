"""The calibration report: one PNG a person can read at a glance (matplotlib, Agg, no pyplot).

Panels: per-sample rotation and translation residuals of E_i (eq. 71-73) with outliers
marked, their histograms, a text summary (X, Y, Z with 1-sigma, RMS, observability), and
the spread of the relative rotation axes of each robot on an equal-area projection of the
axis hemisphere, and the angles between the two robots' motion axes (Lemma 5). Coaxial
relative rotations make the problem unsolvable (Lemmas 1-4, Remark 1): a cloud of axes
spread over the disc means well-conditioned data, axes on one spot mean the robot only
turned about one axis.

A point tracker's solve (`core.points.PointCalibrationResult`) has position residuals
|A_i X b_i - Y C_i z| only: their two panels take the width of both residual columns (no
rotation panels), and the summary says that Z's rotation is not calibrated.

When the tracker's time offset was estimated, a last panel plots the cost of the
joint fit against the offset delta (the coarse profile, X, Y, Z re-fitted at each delta;
stamps late by delta: a tracker pose stamped t was measured at t - delta), the estimate
and its 1-sigma marked.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.core.lie import log_so3
from axbycz_calib.core.points import PointCalibrationResult
from axbycz_calib.io.result import rpy_deg

__all__ = ["relative_axes", "axis_spread", "lemma5_angles", "observability_lines", "report_figure", "write_report"]

_INLIER = "#1f77b4"
_OUTLIER = "#d62728"


def relative_axes(T: np.ndarray, frame: str = "base") -> tuple[np.ndarray, np.ndarray]:
    """Unit axes (k, 3) and angles (k,) rad of the relative rotations against sample 0.

    ``frame="base"``: R_i R_0^T (A_i A_0^-1, the motion seen from the robot base, Lemmas 2-4);
    ``frame="hand"``: R_0^T R_i (seen from the hand, Lemma 1). Rotations under 0.5 deg have
    no meaningful axis and are left out.
    """
    R = np.asarray(T, dtype=float)[..., :3, :3]
    if R.shape[0] < 2:
        return np.zeros((0, 3)), np.zeros(0)
    R0 = R[0]
    rel = R[1:] @ R0.T if frame == "base" else R0.T @ R[1:]
    rv = log_so3(rel)
    ang = np.linalg.norm(rv, axis=1)
    keep = ang > math.radians(0.5)
    axes = rv[keep] / ang[keep, None]
    return axes, ang[keep]


def axis_spread(axes: np.ndarray) -> np.ndarray:
    """Eigenvalues (descending, sum 1) of mean(n n^T): 1/3 each = all directions, (1, 0, 0) = one axis."""
    if len(axes) == 0:
        return np.array([1.0, 0.0, 0.0])
    S = np.einsum("ki,kj->ij", axes, axes) / len(axes)
    return np.sort(np.linalg.eigvalsh(S))[::-1]


def _project(axes: np.ndarray) -> np.ndarray:
    """Lambert azimuthal equal-area projection of the upper hemisphere onto the unit disc.

    An axis and its opposite describe the same line, so axes are folded to z >= 0 first.
    """
    n = np.where(axes[:, 2:3] < 0, -axes, axes)
    scale = np.sqrt(1.0 / (1.0 + n[:, 2]))  # sqrt(2/(1+z)) / sqrt(2)
    return n[:, :2] * scale[:, None]


def _spread_label(ev: np.ndarray) -> str:
    if ev[1] < 0.02:
        return "one axis only: degenerate (Lemmas 1-4)"
    if ev[2] < 0.02:
        return "axes in one plane: weak"
    if ev[2] < 0.1:
        return "fair"
    return "good"


def _axes_panel(ax: Any, T: np.ndarray, title: str, frame: str) -> None:
    axes, ang = relative_axes(T, frame)
    circle = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(circle), np.sin(circle), color="0.6", lw=1)
    # Rings at 30 and 60 deg from +z (equal-area radius of colatitude c is sqrt(2) sin(c/2) / sqrt(2)).
    for c in (30, 60):
        rr = math.sqrt(2.0) * math.sin(math.radians(c) / 2) / math.sqrt(2.0)
        ax.plot(rr * np.cos(circle), rr * np.sin(circle), color="0.85", lw=0.8)
    ax.axhline(0, color="0.85", lw=0.8)
    ax.axvline(0, color="0.85", lw=0.8)
    ax.text(1.04, 0, "+x", va="center", fontsize=8, color="0.4")
    ax.text(0, 1.04, "+y", ha="center", fontsize=8, color="0.4")
    ax.text(0.03, 0.03, "+z", fontsize=8, color="0.4")
    if len(axes):
        xy = _project(axes)
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=np.degrees(ang), cmap="viridis", s=16, vmin=0,
                        vmax=max(10.0, float(np.degrees(ang).max())))
        cb = ax.figure.colorbar(sc, ax=ax, fraction=0.046, pad=0.02)
        cb.set_label("relative angle [deg]", fontsize=8)
        cb.ax.tick_params(labelsize=7)
    ev = axis_spread(axes)
    ax.set_title(title, fontsize=10)
    ax.text(
        0.0, -1.22,
        f"spread eig {ev[0]:.2f} / {ev[1]:.2f} / {ev[2]:.2f}: {_spread_label(ev)}\n"
        f"{len(axes)} relative rotations > 0.5 deg",
        ha="center", va="top", fontsize=8,
    )
    ax.set_xlim(-1.15, 1.15)
    ax.set_ylim(-1.15, 1.15)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(False)


def _axis_top(values: np.ndarray, inliers: np.ndarray) -> float:
    """Upper axis limit: the inliers' range, so that gross outliers do not flatten them."""
    if not len(values):
        return 1.0
    if inliers.any():
        top = 1.5 * float(values[inliers].max())
        return max(top, 1e-12) if float(values.max()) > top else float(values.max()) * 1.3 + 1e-12
    return float(values.max()) * 1.3 + 1e-12


def lemma5_angles(A: np.ndarray, C: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Angle (rad, folded to [0, pi/2]) between the axis of R_Ai R_A0^T and that of
    R_Ci R_C0^T rotated into the sensor base by R_Y, per sample i >= 1 where both turned
    more than 0.5 deg. Near 0 for every sample means Lemma 5's degenerate case."""
    RA = np.asarray(A, dtype=float)[:, :3, :3]
    RC = np.asarray(C, dtype=float)[:, :3, :3]
    if RA.shape[0] < 2:
        return np.zeros(0)
    ra = log_so3(RA[1:] @ RA[0].T)
    rc = log_so3(RC[1:] @ RC[0].T) @ np.asarray(Y, dtype=float)[:3, :3].T
    na, nc = np.linalg.norm(ra, axis=1), np.linalg.norm(rc, axis=1)
    keep = (na > math.radians(0.5)) & (nc > math.radians(0.5))
    cos = np.abs(np.einsum("ki,ki->k", ra[keep], rc[keep])) / (na[keep] * nc[keep])
    angles: np.ndarray = np.arccos(np.clip(cos, 0.0, 1.0))
    return angles


def _lemma5_panel(ax: Any, A: np.ndarray, C: np.ndarray, Y: np.ndarray) -> None:
    ang = np.degrees(lemma5_angles(A, C, Y))
    ax.hist(ang, bins=np.linspace(0, 90, 19), color="#2ca02c", alpha=0.85)
    ax.set_xlim(0, 90)
    ax.set_xlabel("angle between the two axes [deg] (0 = coaxial)")
    ax.set_ylabel("samples")
    ax.set_title("sensor vs marker robot motion axes\n(A_i A_0^-1 vs R_Y C_i C_0^-1 R_Y^T, Lemma 5)", fontsize=10)
    if len(ang):
        frac = float(np.mean(ang < 5.0))
        verdict = "degenerate (Lemma 5)" if frac > 0.9 else ("good" if frac < 0.3 else "weak")
        ax.text(0.5, -0.28, f"{len(ang)} samples, {100 * frac:.0f}% within 5 deg of coaxial: {verdict}",
                transform=ax.transAxes, ha="center", va="top", fontsize=8)
    ax.grid(alpha=0.3)


def _residual_panel(ax: Any, values: np.ndarray, inliers: np.ndarray, unit: str, title: str) -> None:
    idx = np.arange(len(values))
    top = _axis_top(values, inliers)
    ax.vlines(idx[inliers], 0, values[inliers], color=_INLIER, lw=1)
    ax.plot(idx[inliers], values[inliers], "o", color=_INLIER, ms=3, label="inlier")
    out = ~inliers
    if out.any():
        shown = np.minimum(values[out], top * 0.97)
        ax.plot(idx[out], shown, "x", color=_OUTLIER, ms=7, mew=2, label=f"outlier ({int(out.sum())})")
        for i, v in zip(idx[out], values[out]):
            if v > top * 0.97:  # off the scale: say how far
                ax.annotate(f"{v:.3g}", (i, top * 0.97), xytext=(3, -10), textcoords="offset points",
                            fontsize=7, color=_OUTLIER)
    if inliers.any():
        rms = float(np.sqrt(np.mean(values[inliers] ** 2)))
        ax.axhline(rms, color="k", ls="--", lw=1, label=f"RMS inliers {rms:.3g} {unit}")
    ax.set_xlabel("sample")
    ax.set_ylabel(unit)
    ax.set_title(title, fontsize=10)
    ax.set_ylim(0, top)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)


def _hist_panel(ax: Any, values: np.ndarray, inliers: np.ndarray, unit: str, title: str) -> None:
    top = _axis_top(values, inliers)
    bins = np.linspace(0, top, 25)
    clipped = np.minimum(values, bins[-1] - 1e-9 * bins[-1])  # off-scale ones in the last bin
    ax.hist(clipped[inliers], bins=bins, color=_INLIER, alpha=0.8, label="inliers")
    out = ~inliers
    if out.any():
        beyond = int((values[out] > bins[-1]).sum())
        label = "outliers" + (f" ({beyond} beyond the axis, in the last bin)" if beyond else "")
        ax.hist(clipped[out], bins=bins, color=_OUTLIER, alpha=0.8, label=label)
    ax.set_xlabel(unit)
    ax.set_ylabel("samples")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)


def _offset_panel(ax: Any, to: Any) -> None:
    """The profile cost against the time offset, the estimate +- 1-sigma."""
    grid = np.asarray(to.grid, dtype=float) * 1e3
    cost = np.asarray(to.cost, dtype=float)
    ok = np.isfinite(cost)
    ax.plot(grid[ok], cost[ok], "o-", color=_INLIER, ms=4, label="cost, X Y Z re-fitted")
    ax.axvline(to.value * 1e3, color=_OUTLIER, lw=1.2, label=f"estimate {to.value * 1e3:.2f} ms")
    if to.sigma is not None:
        ax.axvspan((to.value - to.sigma) * 1e3, (to.value + to.sigma) * 1e3, color=_OUTLIER, alpha=0.25,
                   label=f"1-sigma {to.sigma * 1e3:.2f} ms")
    ax.set_yscale("log")
    ax.set_xlabel("tracker time offset delta [ms] (stamps late by delta)")
    ax.set_ylabel("weighted cost")
    ax.set_title("cost against the tracker's time offset")
    ax.legend(fontsize=8)


def _summary_lines(record: Any, extra: Sequence[str]) -> list[str]:
    lines = []
    if record is not None:
        lines.append(
            f"method {record.method}"
            + (f", robust {record.robust}" if record.robust else "")
            + f"; samples {record.samples_used}, inliers {record.inliers}"
        )
        res = record.residuals
        if "rotation_rms" in res:
            lines.append(
                f"residual RMS {math.degrees(res['rotation_rms']):.3f} deg, "
                f"{res['translation_rms'] * 1000:.3f} mm (inliers)"
            )
        elif "translation_rms" in res:  # a point tracker
            lines.append(f"position residual RMS {res['translation_rms'] * 1000:.3f} mm (inliers)")
        lines.append("")
        for key in ("X", "Y", "Z"):
            t = record.transforms[key]
            p = t.matrix[:3, 3] * 1000
            rpy = rpy_deg(t.matrix)
            sig = ""
            if t.sigma_rotation is not None and t.sigma_translation is not None:
                sig = f"  1-sigma {t.sigma_translation * 1000:.3f} mm, {math.degrees(t.sigma_rotation):.4f} deg"
            elif not t.rotation_calibrated and t.sigma_translation is not None:  # a point tracker's Z
                sig = f"  1-sigma {t.sigma_translation * 1000:.3f} mm"
            lines.append(f"{key} {t.description}: {t.parent} -> {t.child}")
            lines.append(f"   t [mm]  {p[0]:9.2f} {p[1]:9.2f} {p[2]:9.2f}")
            lines.append(f"   rpy [deg] {rpy[0]:8.3f} {rpy[1]:8.3f} {rpy[2]:8.3f}"
                         + ("" if t.rotation_calibrated else " (not calibrated)"))
            if sig:
                lines.append("  " + sig)
        if not record.transforms["Z"].rotation_calibrated:
            lines += ["", "Z's rotation is not calibrated: a point", "tracker measures no orientation"]
        to = getattr(record, "time_offset", None)
        if to:
            sig = f" +- {to['sigma'] * 1e3:.3f} ms (1-sigma)" if to.get("sigma") is not None else " (given)"
            lines += ["", f"tracker time offset {to['value'] * 1e3:.3f} ms{sig}"]
        if record.convention_warning:
            lines += ["", "WARNING: " + record.convention_warning]
    lines += list(extra)
    return lines


def observability_lines(obs: Any) -> list[str]:
    """Scalar fields of the solver's Observability (and the smallest of each array field)."""
    if obs is None:
        return []
    if hasattr(obs, "as_dict"):
        items = list(obs.as_dict().items())
    elif hasattr(obs, "__dataclass_fields__"):
        items = [(k, getattr(obs, k)) for k in obs.__dataclass_fields__]
    elif isinstance(obs, dict):
        items = list(obs.items())
    else:
        items = list(vars(obs).items())
    lines = ["observability:"]
    for name, value in items:
        if isinstance(value, (bool, np.bool_)) or value is None:
            continue
        if isinstance(value, (int, float, np.integer, np.floating)):
            lines.append(f"  {name} {float(value):.4g}")
        else:
            try:
                arr = np.asarray(value, dtype=float).ravel()
            except (TypeError, ValueError):
                continue
            if arr.size:
                lines.append(f"  {name} min {arr.min():.4g}")
    return lines if len(lines) > 1 else []


def report_figure(
    A: np.ndarray,
    C: np.ndarray,
    result: Any,
    *,
    record: Any = None,
    title: str = "AXB = YCZ calibration",
    extra_lines: Sequence[str] = (),
) -> Any:
    """The report's matplotlib Figure (Agg canvas) of a solve: see `write_report`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rot = np.degrees(np.asarray(result.rotation_residuals, dtype=float))
    trans = np.asarray(result.translation_residuals, dtype=float) * 1000.0
    inl = np.asarray(getattr(result, "inliers", np.ones(rot.shape, bool)), dtype=bool)

    to = getattr(result, "time_offset", None)
    profile = to is not None and to.grid is not None and to.cost is not None
    fig = Figure(figsize=(15, 16.5 if profile else 12.5), dpi=100)
    FigureCanvasAgg(fig)
    if profile:
        gs = fig.add_gridspec(4, 3, height_ratios=[1, 1, 1.25, 1], hspace=0.42, wspace=0.28)
        _offset_panel(fig.add_subplot(gs[3, 0:2]), to)
    else:
        gs = fig.add_gridspec(3, 3, height_ratios=[1, 1, 1.25], hspace=0.42, wspace=0.28)
    fig.suptitle(title, fontsize=14)
    if isinstance(result, PointCalibrationResult):
        _residual_panel(fig.add_subplot(gs[0, 0:2]), trans, inl, "mm",
                        "position residual per sample |A_i X b_i - Y C_i z|")
        _hist_panel(fig.add_subplot(gs[1, 0:2]), trans, inl, "position residual [mm]", "position residuals")
    else:
        _residual_panel(fig.add_subplot(gs[0, 0]), rot, inl, "deg", "rotation residual per sample")
        _residual_panel(fig.add_subplot(gs[0, 1]), trans, inl, "mm", "translation residual per sample")
        _hist_panel(fig.add_subplot(gs[1, 0]), rot, inl, "rotation residual [deg]", "rotation residuals")
        _hist_panel(fig.add_subplot(gs[1, 1]), trans, inl, "translation residual [mm]", "translation residuals")

    text = fig.add_subplot(gs[0:2, 2])
    text.axis("off")
    obs = getattr(result, "observability", None)
    obs_lines = observability_lines(obs)
    text.text(0.0, 1.0, "\n".join(_summary_lines(record, obs_lines + list(extra_lines))),
              va="top", ha="left", family="monospace", fontsize=9, transform=text.transAxes)

    _axes_panel(fig.add_subplot(gs[2, 0]), np.asarray(A), "sensor robot: axes of A_i A_0^-1 (base)", "base")
    _axes_panel(fig.add_subplot(gs[2, 1]), np.asarray(C), "marker robot: axes of C_i C_0^-1 (base)", "base")
    _lemma5_panel(fig.add_subplot(gs[2, 2]), np.asarray(A), np.asarray(C), np.asarray(result.Y))
    return fig


def write_report(
    path: str | os.PathLike[str],
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    result: Any,
    *,
    record: Any = None,
    title: str = "AXB = YCZ calibration",
    extra_lines: Sequence[str] = (),
) -> Path:
    """Write the report PNG of a solve: ``result`` is the solver's CalibrationResult (or a
    point tracker's PointCalibrationResult), ``record`` the result.ResultRecord of it (for
    frame names and 1-sigma in the text). ``B`` is not drawn."""
    fig = report_figure(A, C, result, record=record, title=title, extra_lines=extra_lines)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path
