"""How far X, Y, Z moved between a previous and the current result, against the 1-sigma
of that difference, and the lines the offline summary prints of it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from axbycz_calib.core.lie import pose_error
from axbycz_calib.io.result import DESCRIPTIONS, KEYS, ResultRecord

__all__ = ["Movement", "compare", "format_comparison"]


@dataclass
class Movement:
    """How far one transform moved between a previous and the current result."""

    key: str
    rotation: float  # rad, angle of R_new R_old^T
    translation: float  # m, |t_new - t_old|
    sigma_rotation: float | None  # rad, 1-sigma of the rotation difference (norm)
    sigma_translation: float | None  # m, 1-sigma of the translation difference (norm)
    frames_changed: str | None = None

    @property
    def rotation_sigmas(self) -> float | None:
        return self.rotation / self.sigma_rotation if self.sigma_rotation else None

    @property
    def translation_sigmas(self) -> float | None:
        return self.translation / self.sigma_translation if self.sigma_translation else None


def _diff_sigma(a: float | None, b: float | None) -> float | None:
    """RMS norm of the difference of two independent estimates whose error norms have RMS
    a and b (a missing one counts as exact): sqrt(a^2 + b^2)."""
    if a is None and b is None:
        return None
    var = (a or 0.0) ** 2 + (b or 0.0) ** 2
    return math.sqrt(var) if var > 0 else None


def compare(previous: ResultRecord, current: ResultRecord) -> list[Movement]:
    """Movement of each of X, Y, Z since `previous`, with the 1-sigma of that difference."""
    out = []
    for key in KEYS:
        old, new = previous.transforms[key], current.transforms[key]
        rot, trans = pose_error(new.matrix, old.matrix)
        changed = None
        if (old.parent, old.child) != (new.parent, new.child):
            changed = f"frames changed: {old.parent} -> {old.child} before, {new.parent} -> {new.child} now"
        out.append(
            Movement(
                key=key,
                rotation=float(rot),
                translation=float(trans),
                sigma_rotation=_diff_sigma(old.sigma_rotation, new.sigma_rotation),
                sigma_translation=_diff_sigma(old.sigma_translation, new.sigma_translation),
                frames_changed=changed,
            )
        )
    return out


def format_comparison(movements: Sequence[Movement], previous_name: str = "previous") -> list[str]:
    """Human lines: 'X (hand-eye) moved 0.42 mm (0.8 sigma), 0.031 deg (0.5 sigma)'."""
    lines = [f"Change since {previous_name}:"]
    for m in movements:
        def part(value: str, n: float | None) -> str:
            return f"{value} ({n:.1f} sigma)" if n is not None else f"{value} (no sigma)"

        flag = ""
        ns = [s for s in (m.rotation_sigmas, m.translation_sigmas) if s is not None]
        if ns and max(ns) > 3.0:
            flag = "  <- more than 3 sigma: the setup changed or one of the results is off"
        lines.append(
            f"  {m.key} ({DESCRIPTIONS[m.key]}) moved "
            + part(f"{m.translation * 1000:.3f} mm", m.translation_sigmas)
            + ", "
            + part(f"{math.degrees(m.rotation):.4f} deg", m.rotation_sigmas)
            + flag
        )
        if m.frames_changed:
            lines.append(f"    note: {m.frames_changed}")
    return lines
