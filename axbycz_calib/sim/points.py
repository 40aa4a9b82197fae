"""Simulated point-tracker samples: the paper's PUMA 560 protocol with a tracker that
measures the marker's position only (laser tracker, single marker).

Owns `point_samples`: A and C as `paper.paper_samples` draws them (orientations around
main.m's standard poses), optionally moved in position by U(-spread, spread) per axis
(``spread=0``: the paper's configurations, the marker point on a 0.1 m sphere about the
flange; ``spread=0.3``: +-0.3 m), the robots' noise of a Table II level, and the tracker's
point b = t_B + n, n ~ N(0, point_sigma^2 I). ``B`` is the same sample as a full pose (the
tracker's orientation added at the level's rot_b), for the full-pose solve on the same
samples; ``z`` is the truth (Z's translation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from axbycz_calib.core.lie import exp_so3
from axbycz_calib.core.residuals import NoiseModel, b_from
from axbycz_calib.sim.paper import TRUTH_TABLE_I, LevelLike, add_noise, noise_model, paper_samples, resolve_level

__all__ = ["PointSimData", "point_samples", "point_noise_model"]


@dataclass
class PointSimData:
    """One simulated point data set: measured A, b, C and the full-pose B of the same
    samples, their noise-free values, and the truth X, Y (4, 4) and z (3,)."""

    A: np.ndarray
    b: np.ndarray
    C: np.ndarray
    B: np.ndarray
    A_true: np.ndarray
    b_true: np.ndarray
    C_true: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    Z: np.ndarray

    @property
    def z(self) -> np.ndarray:
        return np.asarray(self.Z[:3, 3])


def point_noise_model(level: LevelLike, point_sigma: float) -> NoiseModel:
    """`paper.noise_model(level)` with the tracker's point sigma (m per axis); the full-pose
    B's translation sigma is the same point sigma."""
    nm = noise_model(level)
    return NoiseModel(nm.rot_a, nm.trans_a, nm.rot_b, point_sigma, nm.rot_c, nm.trans_c, point_b=point_sigma)


def point_samples(
    rng: np.random.Generator | int | None,
    m: int,
    level: LevelLike,
    point_sigma: float,
    spread: float = 0.0,
    gaussian: bool = True,
    truth: tuple[np.ndarray, np.ndarray, np.ndarray] = TRUTH_TABLE_I,
) -> PointSimData:
    """m samples (module docstring). Draw order: `paper_samples`' orientations, then the
    position offsets of A and C (when ``spread`` > 0), the noise of A, C, the tracker's
    point noise (m, 3) and the full-pose B's rotation noise (m, 3)."""
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    d = paper_samples(rng, m, None, truth=truth)
    A_true, C_true = d.A_true.copy(), d.C_true.copy()
    if spread > 0:
        A_true[:, :3, 3] += rng.uniform(-spread, spread, (m, 3))
        C_true[:, :3, 3] += rng.uniform(-spread, spread, (m, 3))
    B_true = b_from(A_true, C_true, d.X, d.Y, d.Z)
    lv = resolve_level(level)
    if lv is None:
        A, C = A_true.copy(), C_true.copy()
    else:
        A = add_noise(rng, A_true, lv.rot_a, lv.trans_a, gaussian)
        C = add_noise(rng, C_true, lv.rot_c, lv.trans_c, gaussian)
    b_true = B_true[:, :3, 3].copy()
    b = b_true + rng.standard_normal((m, 3)) * point_sigma
    B = B_true.copy()
    B[:, :3, 3] = b
    if lv is not None:
        B[:, :3, :3] = B_true[:, :3, :3] @ exp_so3(rng.standard_normal((m, 3)) * (lv.rot_b / 3.0))
    return PointSimData(A, b, C, B, A_true, b_true, C_true, d.X, d.Y, d.Z)
