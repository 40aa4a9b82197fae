"""A plain numpy implementation of the paper's method, and the benchmark section that times
`calibrate` against it.

`paper_reference(A, B, C)` is Wu et al. 2016, Section II-C, written straight from the
equations with nothing of this package's machinery (no input checks, observability,
covariance, noise model or warnings): the closed-form rotations of eq. (4)-(20) from the
first ``k`` = 10 samples with all 2^(k-1) sign patterns of Appendix A (one batched
eigen-decomposition; of the five patterns with the smallest eigenvalue the one with the
smallest rotation residual, as the authors' code), q_Y and q_Z from q_YZ by a rank-1 SVD
(the paper's sign-of-products rule flips R_Z when a component is near zero), Gauss-Newton
on F~ dr = c~ (eq. 25-37, normal equations (36), stop at |dr| < 1e-10 or 100 iterations),
then the translations by eq. (38)-(45). It is the yardstick of `section_reference`: the
default `calibrate` at m = 100 and m = 10 000 against it, CPU time (median of repeats), and
both estimators' RMS errors against the Cramér-Rao bound on Gaussian noise.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import time
from typing import Any

import numpy as np

from axbycz_calib.apps.bench_trials import KEYS, Config, _crb_trial, _log, _md_table, _rng, xyz_errors
from axbycz_calib.core.solver import calibrate
from axbycz_calib.sim import paper as sim

__all__ = ["paper_reference", "section_reference"]


def _quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions [w, x, y, z] of rotations (m, 3, 3) (Shepperd: the largest pivot)."""
    tr = np.trace(R, axis1=1, axis2=2)
    piv = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(piv, axis=1)
    q = np.empty((R.shape[0], 4))
    r = lambda i, j: R[:, i, j]  # noqa: E731
    cands = [
        np.stack([1 + tr, r(2, 1) - r(1, 2), r(0, 2) - r(2, 0), r(1, 0) - r(0, 1)], 1),
        np.stack([r(2, 1) - r(1, 2), 1 + 2 * r(0, 0) - tr, r(0, 1) + r(1, 0), r(0, 2) + r(2, 0)], 1),
        np.stack([r(0, 2) - r(2, 0), r(0, 1) + r(1, 0), 1 + 2 * r(1, 1) - tr, r(1, 2) + r(2, 1)], 1),
        np.stack([r(1, 0) - r(0, 1), r(0, 2) + r(2, 0), r(1, 2) + r(2, 1), 1 + 2 * r(2, 2) - tr], 1),
    ]
    for i, c in enumerate(cands):
        q[k == i] = c[k == i]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion [w, x, y, z] (normalized here)."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


@functools.lru_cache(maxsize=1)
def _product() -> np.ndarray:
    """P[k, i, j] with (a o b)_k = sum_ij P[k, i, j] a_i b_j (Hamilton product)."""
    P = np.zeros((4, 4, 4))
    for i, j in itertools.product(range(4), range(4)):
        a, b = np.eye(4)[i], np.eye(4)[j]
        P[0, i, j] = a[0] * b[0] - a[1:] @ b[1:]
        P[1:, i, j] = a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:])
    return P


def _hat(v: np.ndarray) -> np.ndarray:
    """Skew matrices [v]^ of eq. (22) for vectors (..., 3)."""
    S = np.zeros(v.shape + (3,))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def _exp(r: np.ndarray) -> np.ndarray:
    """Exp([r]^) (eq. 21)."""
    th = float(np.linalg.norm(r))
    K = _hat(r)
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th**2 * (K @ K)


def _closed_form(RA: np.ndarray, RB: np.ndarray, RC: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (4)-(20) on the given samples with every sign pattern (Appendix A)."""
    k = RA.shape[0]
    P = _product()
    qA, qB, qC = _quat(RA), _quat(RB), _quat(RC)
    # q_A o q_X o q_B = W_AB q_X (eq. 5-7); q_Y o q_C o q_Z = W_C (q_Y (x) q_Z) (eq. 8-9).
    W_AB = np.einsum("kln,lij,mi,mn->mkj", P, P, qA, qB)
    W_C = np.einsum("klj,lin,mn->mkij", P, P, qC).reshape(k, 4, 16)
    signs = np.array([(1.0, *s) for s in itertools.product((1.0, -1.0), repeat=k - 1)])
    W = np.concatenate(
        [np.broadcast_to(W_AB, (len(signs), k, 4, 4)), -signs[:, :, None, None] * W_C], axis=3
    ).reshape(len(signs), 4 * k, 20)  # W~_ABC of eq. (10)-(13), (19)-(20)
    evals, evecs = np.linalg.eigh(np.swapaxes(W, 1, 2) @ W)  # eq. (14)-(15)
    best, cost = None, math.inf
    for p in np.argsort(evals[:, 0])[:5]:
        v = evecs[p, :, 0]
        U, _, Vt = np.linalg.svd(v[4:].reshape(4, 4))  # q_Y q_Z^T (eq. 16-18)
        RX, RY, RZ = _rot(v[:4]), _rot(U[:, 0]), _rot(Vt[0])
        E = RA @ RX @ RB @ np.swapaxes(RY @ RC @ RZ, 1, 2)
        c = float(np.arccos(np.clip((np.trace(E, axis1=1, axis2=2) - 1) / 2, -1, 1)).sum())
        if c < cost:
            best, cost = (RX, RY, RZ), c
    assert best is not None
    return best


def paper_reference(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, k: int = 10, tol: float = 1e-10, max_iter: int = 100
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(X, Y, Z, iterations) of A_i X B_i = Y C_i Z by the paper's method (module docstring)."""
    RA, RB, RC = A[:, :3, :3], B[:, :3, :3], C[:, :3, :3]
    n = min(k, A.shape[0])
    RX, RY, RZ = _closed_form(RA[:n], RB[:n], RC[:n])
    it = 0
    while it < max_iter:
        XB = RX @ RB
        YCZ = RY @ RC @ RZ
        YC = RY @ RC
        # F (eq. 32), one 3x9 row block per column i of eq. (27): (m, i, 3, 9)
        F = np.concatenate([
            -RA[:, None] @ _hat(np.swapaxes(XB, 1, 2)),
            _hat(np.swapaxes(YCZ, 1, 2)),
            YC[:, None] @ _hat(RZ.T)[None],
        ], axis=3).reshape(-1, 9)
        c = np.swapaxes(YCZ - RA @ XB, 1, 2).reshape(-1)  # eq. (31), column by column
        dr = np.linalg.solve(F.T @ F, F.T @ c)  # eq. (36)
        RX, RY, RZ = _exp(dr[0:3]) @ RX, _exp(dr[3:6]) @ RY, _exp(dr[6:9]) @ RZ  # eq. (37)
        it += 1
        if np.linalg.norm(dr) < tol:
            break
    m = A.shape[0]
    # J t = p (eq. 38-45): J = [R_A, -I, -R_Y R_C], p = -t_A - R_A R_X t_B + R_Y t_C
    J = np.concatenate([RA, -np.broadcast_to(np.eye(3), (m, 3, 3)), -RY @ RC], axis=2).reshape(-1, 9)
    p = (-A[:, :3, 3] - (RA @ RX @ B[:, :3, 3:])[..., 0] + C[:, :3, 3] @ RY.T).reshape(-1)
    t = np.linalg.solve(J.T @ J, J.T @ p)
    out = []
    for R, tt in ((RX, t[0:3]), (RY, t[3:6]), (RZ, t[6:9])):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, tt
        out.append(T)
    return out[0], out[1], out[2], it


def _cpu_median(fn: Any, repeats: int) -> float:
    fn()  # warm-up
    cpu = []
    for _ in range(repeats):
        c = time.process_time()
        fn()
        cpu.append(time.process_time() - c)
    return float(np.median(cpu))


def section_reference(cfg: Config) -> tuple[dict, str]:
    """CPU time of `calibrate` (default) and `paper_reference` at m = 100 and 10 000, and their
    RMS errors over the Cramér-Rao bound (Gaussian high noise, m = 100, cfg.trials trials)."""
    _log("[reference] calibrate (default) against a plain numpy implementation of the paper's method")
    res: dict[str, Any] = {"timing": {}}
    rows = []
    for m, repeats in ((100, 7 if cfg.quick else 41), (10_000, 3 if cfg.quick else 9)):
        d = sim.paper_samples(_rng(cfg, "timing", m, 7), m, "high")
        ours = _cpu_median(functools.partial(calibrate, d.A, d.B, d.C), repeats)
        ref = _cpu_median(functools.partial(paper_reference, d.A, d.B, d.C), repeats)
        res["timing"][m] = {"calibrate_cpu_s": ours, "reference_cpu_s": ref, "ratio": ours / ref}
        rows.append([m, 1e3 * ours, 1e3 * ref, ours / ref, repeats])
        _log(f"  m={m}: calibrate {1e3 * ours:.2f} ms CPU, reference {1e3 * ref:.2f} ms CPU, ratio {ours / ref:.3f}")
    load = os.getloadavg()
    res["loadavg_1_5_15"] = list(load)
    nm = sim.noise_model("high")
    sq: dict[str, list[np.ndarray]] = {"calibrate": [], "reference": []}
    bound = []
    for k in range(cfg.trials):
        rng = _rng(cfg, "crb", 100, 2, k, 1)
        d = sim.paper_samples(rng, 100, "high", gaussian=True)
        truth = (d.X, d.Y, d.Z)
        r = calibrate(d.A, d.B, d.C, noise=nm)
        sq["calibrate"].append(xyz_errors(r.X, r.Y, r.Z, truth) ** 2)
        X, Y, Z, _ = paper_reference(d.A, d.B, d.C)
        sq["reference"].append(xyz_errors(X, Y, Z, truth) ** 2)
        bound.append(_crb_trial(d, nm, rng, draws=10)[0])
    b = np.sqrt(np.mean(bound, axis=0))
    ratios = {name: dict(zip(KEYS, map(float, np.sqrt(np.mean(v, axis=0)) / b))) for name, v in sq.items()}
    res["crb_ratio"] = ratios
    md = [
        "## Against a plain numpy implementation of the paper's method (`apps.bench_reference`)",
        "",
        f"CPU time per solve (median of the repeats, one thread), high noise; load average "
        f"{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} on {os.cpu_count()} cores.",
        "",
        _md_table(["m", "calibrate CPU ms", "reference CPU ms", "ratio", "repeats"], rows),
        "",
        f"RMS error / Cramér-Rao bound RMS (Gaussian high noise, m = 100, {cfg.trials} trials):",
        "",
        _md_table(["", *KEYS], [[name, *(r[k] for k in KEYS)] for name, r in ratios.items()]),
    ]
    return res, "\n".join(md)
