"""What a solve's result says of its residuals, shared by the pose and the point solvers' results.

Owns `ResidualStats`: the sample and inlier counts and the RMS and median of the inliers'
rotation and translation residuals, read from a result's ``inliers``,
``rotation_residuals`` and ``translation_residuals``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from axbycz_calib.core.types import BoolArray, FloatArray

__all__ = ["ResidualStats"]


class ResidualStats:
    """n_samples, n_inliers and the inliers' RMS / median residuals (rad, m) of a result."""

    if TYPE_CHECKING:
        inliers: BoolArray

        @property
        def rotation_residuals(self) -> FloatArray: ...

        @property
        def translation_residuals(self) -> FloatArray: ...

    @property
    def n_samples(self) -> int:
        return int(self.inliers.size)

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())

    @property
    def rms_rotation(self) -> float:
        return float(np.sqrt(np.mean(self.rotation_residuals[self.inliers] ** 2)))

    @property
    def rms_translation(self) -> float:
        return float(np.sqrt(np.mean(self.translation_residuals[self.inliers] ** 2)))

    @property
    def median_rotation(self) -> float:
        return float(np.median(self.rotation_residuals[self.inliers]))

    @property
    def median_translation(self) -> float:
        return float(np.median(self.translation_residuals[self.inliers]))
