"""Input checks for pose arrays: the one place that turns bad input into a one-line error.

`check_poses` accepts A, B, C as array-likes of shape (m, 4, 4), rejects what is not a
rigid transform (naming the array and sample index), and re-orthonormalizes rotation
blocks whose drift from SO(3) is tiny (float32 round trips, quaternion round-off).
"""

from __future__ import annotations

import numpy as np

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import project_to_so3
from axbycz_calib.core.types import BoolArray, FloatArray

__all__ = ["ROTATION_TOLERANCE", "check_poses", "check_pose_array"]

#: Largest accepted max|R^T R - I| (and |det R - 1|) before a block is refused; smaller
#: drift is projected back onto SO(3). 1e-3 admits float32-rounded and slightly
#: non-unit-quaternion data, and refuses scaled or sheared matrices.
ROTATION_TOLERANCE = 1e-3
_BOTTOM_TOLERANCE = 1e-9


def _as_pose_array(T: object, name: str, m: int | None) -> FloatArray:
    try:
        arr = np.asarray(T, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} is not a numeric array of 4x4 poses ({exc})") from None
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise InputError(f"{name} has shape {arr.shape}, expected (m, 4, 4)")
    if m is not None and arr.shape[0] != m:
        raise InputError(f"{name} has {arr.shape[0]} samples but A has {m}: A, B, C must pair up")
    return arr


def _check_values(arr: FloatArray, names: tuple[str, ...]) -> FloatArray:
    """Numeric checks of stacked pose arrays (n, m, 4, 4), the first failure (in array
    order, then sample order) raised; tiny rotation drift re-orthonormalized."""
    def first(bad: BoolArray | np.bool_) -> tuple[str, int]:
        j, i = np.unravel_index(int(np.argmax(bad)), bad.shape)
        return names[j], int(i)

    if not np.isfinite(arr).all():  # the per-sample test only when it fails
        bad = ~np.isfinite(arr).all(axis=(2, 3))
        name, i = first(bad)
        raise InputError(f"{name}[{i}] contains NaN or inf")
    if arr.shape[1] == 0:
        return arr
    rows = arr[:, :, 3, :]
    if np.abs(rows[..., :3]).max() > _BOTTOM_TOLERANCE or np.abs(rows[..., 3] - 1.0).max() > _BOTTOM_TOLERANCE:
        bottom = np.abs(rows - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=2) > _BOTTOM_TOLERANCE
        name, i = first(bottom)
        row = np.array2string(arr[names.index(name), i, 3], precision=6, separator=", ")
        raise InputError(f"{name}[{i}] bottom row is {row}, expected [0, 0, 0, 1]")
    # Entries of all rotation blocks, one contiguous row per entry: e[i, j] = R[..., i, j].
    e = np.ascontiguousarray(arr.transpose(2, 3, 0, 1)[:3, :3]).reshape(3, 3, -1)
    cols = [(e[0, j], e[1, j], e[2, j]) for j in range(3)]

    def dot(u: tuple[FloatArray, ...], v: tuple[FloatArray, ...]) -> FloatArray:
        out: FloatArray = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
        return out

    # max|R^T R - I| from the six distinct entries of the columns' Gram matrix, and det
    # as the triple product c0 . (c1 x c2): element-wise, far cheaper than 3x3 products.
    c0, c1, c2 = cols
    orth = np.abs(dot(c0, c0) - 1.0)
    for g in (dot(c1, c1) - 1.0, dot(c2, c2) - 1.0, dot(c0, c1), dot(c0, c2), dot(c1, c2)):
        np.maximum(orth, np.abs(g), out=orth)
    cross = (c1[1] * c2[2] - c1[2] * c2[1], c1[2] * c2[0] - c1[0] * c2[2], c1[0] * c2[1] - c1[1] * c2[0])
    det = dot(c0, cross)
    err = np.maximum(orth, np.abs(det - 1.0)).reshape(arr.shape[:2])
    if (err > ROTATION_TOLERANCE).any():
        name, i = first(err > ROTATION_TOLERANCE)
        k = names.index(name) * arr.shape[1] + i
        raise InputError(
            f"{name}[{i}] rotation block is not a rotation (max|R^T R - I| = {orth[k]:.3g}, "
            f"det = {det[k]:.6g}; tolerance {ROTATION_TOLERANCE:g})"
        )
    drift = err > 1e-12
    if drift.any():
        arr = arr.copy()
        arr[drift, :3, :3] = project_to_so3(arr[drift, :3, :3])
    return arr


def check_pose_array(T: object, name: str, m: int | None = None) -> FloatArray:
    """Return `T` as a float64 (m, 4, 4) array of rigid transforms or raise InputError."""
    checked: FloatArray = _check_values(_as_pose_array(T, name, m)[None], (name,))[0]
    return checked


def check_poses(A: object, B: object, C: object) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Validate the three pose arrays of AXB = YCZ together (same length, rigid transforms)."""
    A = _as_pose_array(A, "A", None)
    m = A.shape[0]
    stacked = np.stack([A, _as_pose_array(B, "B", m), _as_pose_array(C, "C", m)])
    checked = _check_values(stacked, ("A", "B", "C"))
    return checked[0], checked[1], checked[2]
