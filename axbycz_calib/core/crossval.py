"""k-fold cross-validation of a calibration by held-out residuals (Section IV-C).

Owns `cross_validate`: the samples are shuffled and split into `folds` nearly equal parts;
each part in turn is held out, X, Y, Z are calibrated on the others with
`solver.calibrate(**calibrate_kwargs)`, and the held-out samples' E_i = (A_i X B_i)
(Y C_i Z)^-1 (eq. 71) give a rotation error theta(R_Ei) (eq. 72, rad) and a translation
error |t_Ei| (eq. 73, m). Every sample is held out exactly once per repeat, so the pooled
arrays hold repeats x m errors. With `robust=` in the kwargs the outlier rejection runs
on the training folds only (it is part of `calibrate`), and every held-out sample is
scored, outliers included: the medians are the robust summary, as in the paper.

With a seed the shuffles are reproducible and every fold's `calibrate` gets its own seed
drawn from the same generator (so RANSAC inside it is reproducible too).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from axbycz_calib.core.errors import CalibrationError, DegenerateDataError, InputError, NotEnoughSamplesError
from axbycz_calib.core.residuals import residuals
from axbycz_calib.core.solver import calibrate
from axbycz_calib.core.types import FloatArray, IntArray
from axbycz_calib.core.validate import check_poses

__all__ = ["CrossValidation", "cross_validate"]


@dataclass(frozen=True)
class CrossValidation:
    """Held-out errors of `cross_validate`.

    rotation, translation: (repeats, m) held-out errors of every sample in every repeat,
    rad and m (row r, column i: sample i held out in repeat r). median_* / mean_*: over
    all of them. repeat_median_rotation / repeat_median_translation: (repeats,) medians
    per repeat. fold_of: (repeats, m) the fold each sample was held out in.
    """

    rotation: FloatArray
    translation: FloatArray
    median_rotation: float
    median_translation: float
    mean_rotation: float
    mean_translation: float
    repeat_median_rotation: FloatArray
    repeat_median_translation: FloatArray
    folds: int
    repeats: int
    fold_of: IntArray = field(repr=False)

    def summary(self) -> str:
        """One human-facing line (deg, mm)."""
        return (
            f"{self.folds}-fold x {self.repeats}: median {np.degrees(self.median_rotation):.3f} deg"
            f" / {1e3 * self.median_translation:.2f} mm, mean {np.degrees(self.mean_rotation):.3f} deg"
            f" / {1e3 * self.mean_translation:.2f} mm"
        )


def cross_validate(
    A: object,
    B: object,
    C: object,
    folds: int = 5,
    repeats: int = 20,
    seed: int | np.random.Generator | None = None,
    **calibrate_kwargs: Any,
) -> CrossValidation:
    """Repeated k-fold cross-validation of `calibrate` on A, B, C (m, 4, 4); see module doc.

    calibrate_kwargs go to `solver.calibrate` (method, init, robust, noise); its `seed` is
    set per fold from this function's generator. A fold whose calibration fails raises
    the same error type with the repeat and fold named.
    """
    if not isinstance(folds, (int, np.integer)) or isinstance(folds, bool) or folds < 2:
        raise InputError(f"cross_validate: folds must be an integer >= 2, got {folds!r}")
    if not isinstance(repeats, (int, np.integer)) or isinstance(repeats, bool) or repeats < 1:
        raise InputError(f"cross_validate: repeats must be an integer >= 1, got {repeats!r}")
    A, B, C = check_poses(A, B, C)
    m = A.shape[0]
    if m < folds:
        raise NotEnoughSamplesError(
            f"cross_validate: {m} samples cannot be split into {folds} folds"
        )
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    rot = np.empty((repeats, m))
    trans = np.empty((repeats, m))
    fold_of = np.empty((repeats, m), dtype=int)
    for r in range(repeats):
        parts = np.array_split(rng.permutation(m), folds)
        for k, test in enumerate(parts):
            train = np.ones(m, dtype=bool)
            train[test] = False
            try:
                res = calibrate(
                    A[train], B[train], C[train],
                    seed=int(rng.integers(2**63 - 1)),
                    **calibrate_kwargs,
                )
            except DegenerateDataError as exc:
                raise DegenerateDataError(
                    f"cross_validate repeat {r} fold {k}: {exc}", advice=exc.advice
                ) from None
            except CalibrationError as exc:
                raise type(exc)(f"cross_validate repeat {r} fold {k}: {exc}") from None
            er, et = residuals(A[test], B[test], C[test], res.X, res.Y, res.Z)
            rot[r, test] = er
            trans[r, test] = et
            fold_of[r, test] = k
    return CrossValidation(
        rotation=rot,
        translation=trans,
        median_rotation=float(np.median(rot)),
        median_translation=float(np.median(trans)),
        mean_rotation=float(np.mean(rot)),
        mean_translation=float(np.mean(trans)),
        repeat_median_rotation=np.median(rot, axis=1),
        repeat_median_translation=np.median(trans, axis=1),
        folds=int(folds),
        repeats=int(repeats),
        fold_of=fold_of,
    )
