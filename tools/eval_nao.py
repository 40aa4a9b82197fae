#!/usr/bin/env python3
"""Cross-validated evaluation on the real NAO data (Section IV-C protocol).

Reads the three .mat files of ../shared/data/nao at run time (GPL-3.0 data: never copied
into this repository). A = headTf (robot 1 base -> head with the camera), B = tagTf
(camera -> tag), C = handTf (robot 2 base -> hand holding the tag); metres.

The 298 triplets are six trials recorded one after another, each with one robot held
still; their boundaries are found by matching the unified file against the per-trial
files (fixA: robot 1 / A still, fixC: robot 2 / C still), which gives
  A still: 0-48, 49-98, 99-148;  C still: 149-197, 198-247, 248-297.

For each configuration (method joint / paper, without and with RANSAC; the baselines
two-step / three-step on the same folds, trained on the training triplets of the C-still
trials as set 1 and the A-still trials as set 2), 5-fold cross-validation repeated 20
times: held-out E_i errors (eq. 71-73) pooled over folds and repeats, their medians
overall and per trial set. Reference: the authors' code, measured here on the same
protocol, gave median 0.674 deg and 5.11 mm.

Measured here (seed 0, 5 x 20): joint 0.671 deg / 5.07 mm, paper 0.675 / 5.11,
joint + RANSAC (chi2, scale estimated) 0.669 / 5.07, joint + RANSAC with the paper's fixed
1.5 deg / 6 mm 0.682 / 5.23, two-step 0.922 / 7.43, three-step 0.941 / 7.81; trial set
C still 2 (198-247) is the worst, about 1.19 deg / 6.3 mm, for every simultaneous method.

Usage: python tools/eval_nao.py [--data DIR] [--folds 5] [--repeats 20] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.io import loadmat

from axbycz_calib.apps.bench_practice import load_nao
from axbycz_calib.apps.bench_trials import NAO_DIR, NAO_REFERENCE
from axbycz_calib.core import baselines
from axbycz_calib.core.crossval import cross_validate
from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.core.residuals import residuals

REFERENCE = (NAO_REFERENCE["rotation_deg"], NAO_REFERENCE["translation_mm"])


def _cells(cell_array) -> np.ndarray:
    return np.stack([np.asarray(c, dtype=float) for c in np.ravel(cell_array)])


def load(data_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[str, int, int]]]:
    """(A, B, C) of all 298 triplets and the trial sets [(label, start, stop)]."""
    data = load_nao(data_dir)
    if data is None:
        sys.exit(f"eval_nao: {data_dir / 'transform_ABC_unified.mat'} not found (pass --data DIR)")
    A, B, C = data
    sets: list[tuple[str, int, int]] = []
    for fname, var, still in (("fixA", "headTf1", "A"), ("fixC", "headTf2", "C")):
        f = data_dir / f"transform_ABC_unified_{fname}.mat"
        if not f.is_file():
            continue
        trials = np.ravel(loadmat(f)[var])
        for k, trial in enumerate(trials):
            T = _cells(trial)
            # each trial is a contiguous run of the unified file: locate its first triplet
            start = int(np.argmin(np.abs(A - T[0]).sum(axis=(1, 2))))
            stop = start + T.shape[0]
            if stop > A.shape[0] or not np.allclose(A[start:stop], T, atol=1e-12):
                sys.exit(f"eval_nao: trial {k} of {f.name} is not a contiguous run of the unified file")
            sets.append((f"{still} still {k + 1}", start, stop))
    sets.sort(key=lambda s: s[1])
    return A, B, C, sets


def baseline_cv(A, B, C, sets, fold_of, pipeline) -> tuple[np.ndarray, np.ndarray]:
    """Held-out errors of a two/three-step pipeline on the folds `fold_of` (repeats, m)."""
    m = A.shape[0]
    still_c = np.zeros(m, dtype=bool)
    trial = np.zeros(m, dtype=int)
    for t, (label, a, b) in enumerate(sets):
        still_c[a:b] = label.startswith("C")
        trial[a:b] = t
    rot = np.empty(fold_of.shape)
    trans = np.empty(fold_of.shape)
    for r in range(fold_of.shape[0]):
        for k in range(fold_of[r].max() + 1):
            test = fold_of[r] == k
            tr1, tr2 = ~test & still_c, ~test & ~still_c  # set 1: C still, set 2: A still
            # the still robot stood elsewhere in each trial: relative motions within trials
            groups = {"groups1": trial[tr1]}
            if pipeline is baselines.three_step:
                groups["groups2"] = trial[tr2]
            X, Y, Z = pipeline((A[tr1], B[tr1], C[tr1]), (A[tr2], B[tr2], C[tr2]), **groups)
            rot[r, test], trans[r, test] = residuals(A[test], B[test], C[test], X, Y, Z)
    return rot, trans


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=NAO_DIR, help="folder with the NAO .mat files")
    p.add_argument("--folds", type=int, default=5)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-ransac", action="store_true", help="skip the (slower) RANSAC rows")
    args = p.parse_args(argv)

    A, B, C, sets = load(args.data)
    m = A.shape[0]
    print(f"NAO data: {m} triplets from {args.data}")
    print("trial sets: " + ", ".join(f"{lab} = {a}-{b - 1}" for lab, a, b in sets))
    print(f"{args.folds}-fold cross-validation x {args.repeats} repeats, seed {args.seed}; "
          f"held-out E_i errors (eq. 71-73); reference (authors' code): "
          f"median {REFERENCE[0]:.3f} deg / {REFERENCE[1]:.2f} mm\n")

    configs: list[tuple[str, dict]] = [
        ("joint", {"method": "joint"}),
        ("paper", {"method": "paper"}),
    ]
    if not args.no_ransac:
        configs += [
            ("joint + ransac (chi2)", {"method": "joint", "robust": "ransac"}),
            ("paper + ransac (chi2)", {"method": "paper", "robust": "ransac"}),
            ("joint + ransac (fixed 1.5 deg / 6 mm)",
             {"method": "joint", "robust": "ransac", "ransac_options": {"threshold": "fixed"}}),
        ]
    rows = []
    fold_of = None
    for name, kw in configs:
        t0 = time.perf_counter()
        try:
            cv = cross_validate(A, B, C, folds=args.folds, repeats=args.repeats, seed=args.seed, **kw)
        except CalibrationError as exc:
            print(f"{name}: failed: {exc}")
            continue
        fold_of = cv.fold_of if fold_of is None else fold_of
        rows.append((name, cv.rotation, cv.translation, time.perf_counter() - t0))
    if fold_of is not None:
        for name, fn in (("two-step (Park + Shah)", baselines.two_step), ("three-step (Park)", baselines.three_step)):
            if not any(lab.startswith("A") for lab, _, _ in sets) or not any(lab.startswith("C") for lab, _, _ in sets):
                break
            t0 = time.perf_counter()
            try:
                rot, trans = baseline_cv(A, B, C, sets, fold_of, fn)
            except CalibrationError as exc:
                print(f"{name}: failed: {exc}")
                continue
            rows.append((name, rot, trans, time.perf_counter() - t0))

    head = f"| {'configuration':38s} | median deg | median mm | mean deg | mean mm | " + " | ".join(
        f"{lab} {a}-{b - 1}: deg / mm" for lab, a, b in sets
    ) + " | time s |"
    print(head)
    print("|" + "|".join("-" * (len(c)) for c in head.split("|")[1:-1]) + "|")
    for name, rot, trans, dt in rows:
        per = " | ".join(
            f"{np.degrees(np.median(rot[:, a:b])):>10.3f} / {1e3 * np.median(trans[:, a:b]):5.2f}".rjust(
                len(f"{lab} {a}-{b - 1}: deg / mm")
            )
            for lab, a, b in sets
        )
        print(f"| {name:38s} | {np.degrees(np.median(rot)):10.3f} | {1e3 * np.median(trans):9.2f} | "
              f"{np.degrees(np.mean(rot)):8.3f} | {1e3 * np.mean(trans):7.2f} | {per} | {dt:6.1f} |")
    best = min(rows, key=lambda r: np.median(r[2])) if rows else None
    if best is not None:
        print(f"\nlowest median translation: {best[0]} "
              f"({np.degrees(np.median(best[1])):.3f} deg / {1e3 * np.median(best[2]):.2f} mm; "
              f"reference {REFERENCE[0]:.3f} deg / {REFERENCE[1]:.2f} mm)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
