"""The PUMA 560 arm of the paper's simulation (Section III): Corke's standard-DH model
``mdl_puma560`` (the paper's ref. [38]), its joint limits, the authors' "standard" joint
configurations, vectorized forward kinematics and the elementary rotations."""

from __future__ import annotations

import numpy as np

from axbycz_calib.core.errors import InputError

__all__ = ["PUMA560_DH", "PUMA560_QLIM", "Q_A_STANDARD", "Q_C_STANDARD", "puma560_fk", "rot_x", "rot_y", "rot_z"]

# --------------------------------------------------------------------------------------
# PUMA 560, standard Denavit-Hartenberg (Corke, Robotics Toolbox for MATLAB, mdl_puma560;
# the parameters of "A search for consensus among model parameters reported for the
# PUMA 560 robot", Corke & Armstrong-Helouvry 1994, the paper's ref. [38]).
# Columns: a [m], d [m], alpha [rad]; joint offsets are 0, base and tool are identity
# (mdl_puma560 has d1 = 0: the base frame is at the shoulder, unlike the newer Python
# toolbox model that adds a 0.672 m pedestal).
# --------------------------------------------------------------------------------------
PUMA560_DH = np.array(
    [
        [0.0, 0.0, np.pi / 2],
        [0.4318, 0.0, 0.0],
        [0.0203, 0.15005, -np.pi / 2],
        [0.0, 0.4318, np.pi / 2],
        [0.0, 0.0, -np.pi / 2],
        [0.0, 0.0, 0.0],
    ]
)

#: Joint limits of mdl_puma560 (Wang & Chen 1991), rad, shape (6, 2): [min, max] per joint.
PUMA560_QLIM = np.deg2rad(
    np.array(
        [
            [-160.0, 160.0],
            [-45.0, 225.0],
            [-225.0, 45.0],
            [-110.0, 170.0],
            [-100.0, 100.0],
            [-266.0, 266.0],
        ]
    )
)

#: The authors' "standard" joint configurations (main.m): the sensor robot's hand and the
#: marker robot's flange orientations are drawn around fkine(p560, q) at these.
Q_A_STANDARD = np.array([0.0, np.pi / 3, -5 * np.pi / 6, 0.0, -np.pi / 4, 0.0])
Q_C_STANDARD = np.array([0.0, -np.pi / 3, -np.pi / 6, 0.0, np.pi / 4, 0.0])


def puma560_fk(q: np.ndarray) -> np.ndarray:
    """Forward kinematics of the PUMA 560 (standard DH), (n, 6) or (6,) rad -> (n, 4, 4) / (4, 4) m.

    Each link is T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i); the product runs over the
    six links, vectorized over n configurations.
    """
    q = np.asarray(q, dtype=float)
    single = q.ndim == 1
    q2 = np.atleast_2d(q)
    if q2.shape[-1] != 6 or q2.ndim != 2:
        raise InputError(f"puma560_fk: joint array must have shape (n, 6) or (6,), got {q.shape}")
    n = q2.shape[0]
    T = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    for i in range(6):  # 6 links, not samples: the sample axis stays vectorized
        a, d, alpha = PUMA560_DH[i]
        ct, st = np.cos(q2[:, i]), np.sin(q2[:, i])
        ca, sa = np.cos(alpha), np.sin(alpha)
        L = np.zeros((n, 4, 4))
        L[:, 0, 0] = ct
        L[:, 0, 1] = -st * ca
        L[:, 0, 2] = st * sa
        L[:, 0, 3] = a * ct
        L[:, 1, 0] = st
        L[:, 1, 1] = ct * ca
        L[:, 1, 2] = -ct * sa
        L[:, 1, 3] = a * st
        L[:, 2, 1] = sa
        L[:, 2, 2] = ca
        L[:, 2, 3] = d
        L[:, 3, 3] = 1.0
        T = T @ L
    # Exact zeros where cos/sin of pi/2 leave 1e-17 dust: keeps printed poses clean.
    T[np.abs(T) < 1e-15] = 0.0
    return T[0] if single else T


def _elementary(axis: int, angle: np.ndarray) -> np.ndarray:
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def rot_x(angle: np.ndarray | float) -> np.ndarray:
    """Rot(x, angle), vectorized: (...) -> (..., 3, 3)."""
    return _elementary(0, angle)


def rot_y(angle: np.ndarray | float) -> np.ndarray:
    """Rot(y, angle), vectorized: (...) -> (..., 3, 3)."""
    return _elementary(1, angle)


def rot_z(angle: np.ndarray | float) -> np.ndarray:
    """Rot(z, angle), vectorized: (...) -> (..., 3, 3)."""
    return _elementary(2, angle)
