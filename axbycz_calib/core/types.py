"""Array type names of the math layer, defined once: float64 pose and vector arrays,
boolean masks and index arrays (annotations only; nothing here runs on the hot path)."""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

__all__ = ["FloatArray", "BoolArray", "IntArray", "Rotations", "Poses"]

#: Any float64 array: poses (..., 4, 4), rotations (..., 3, 3), vectors, matrices.
FloatArray: TypeAlias = NDArray[np.float64]
#: A per-sample mask such as the RANSAC inliers.
BoolArray: TypeAlias = NDArray[np.bool_]
#: Sample indices.
IntArray: TypeAlias = NDArray[np.intp]
#: (R_X, R_Y, R_Z), three 3x3 rotations.
Rotations: TypeAlias = tuple[FloatArray, FloatArray, FloatArray]
#: (X, Y, Z), three 4x4 poses.
Poses: TypeAlias = tuple[FloatArray, FloatArray, FloatArray]
