"""The simulated recording as robot_state_publisher-style tf trees (``--tf``).

Per PUMA 560 arm: a fixed base link on /tf_static (``<base> -> <arm>_base_link``), its six
joint transforms on /tf at the robot rate, one TFMessage per tick with all six stamped
alike (``<arm>_base_link -> <arm>_link1 -> ... -> <arm>_link6``), and a fixed flange link
on /tf_static (``<arm>_link6 -> <flange>``); the tracker's marker on /tf at the tracker
rate (``<eye> -> marker_tracked``, the default ``tracker_tf_child``, a frame apart from
the node's own Z child ``tool_frame``).

The joints are the URDF split of the standard DH links of `puma`: joint i is
F_{i-1} Rz(theta_i) with F_i = Tz(d_i) Tx(a_i) Rx(alpha_i) (F_0 = I, F_6 the flange link),
so the chain composes to ``puma560_fk(q)``. The measurement error of the topic mode
(per-configuration error and jitter, eq. 67-68) is carried by the last joint: it is
``(J_1 ... J_5)^-1 A F_6^-1`` for the very pose A the topic mode publishes, so the chain
base -> flange is that A (to rounding): the same recording, with the same noise, dropouts
and offsets, as trees instead of pose topics.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from axbycz_calib.core.lie import pose_from_pq, quat_xyzw_from_matrix
from axbycz_calib.io.cdr import encode_tf_message, encode_tf_message_array
from axbycz_calib.sim.puma import PUMA560_DH
from axbycz_calib.sim.settings import StreamSettings
from axbycz_calib.sim.streams import Plan, StreamArrays, joint_state

__all__ = ["MARKER_FRAME", "arm_frames", "tf_edges", "static_message", "tf_payloads", "joint_matrices"]

#: The tracked marker frame the simulated tracker publishes (the tracker_tf_child default).
MARKER_FRAME = "marker_tracked"
_ARM = {"A": "sensor", "C": "marker"}
_BASE = {"A": "sensor_base_frame", "C": "marker_base_frame"}
_FLANGE = {"A": "sensor_hand_frame", "C": "marker_flange_frame"}


def arm_frames(settings: StreamSettings, key: str, arm: str | None = None) -> list[str]:
    """Frames of arm "A" or "C" from base to flange: base, base_link, link1..link6, flange
    (``arm``: the links' prefix, "sensor" / "marker" by default)."""
    arm = arm or _ARM[key]
    return ([settings.frames[_BASE[key]], f"{arm}_base_link"] + [f"{arm}_link{i}" for i in range(1, 7)]
            + [settings.frames[_FLANGE[key]]])


def tf_edges(settings: StreamSettings, arm: str | None = None,
             marker: str = MARKER_FRAME) -> dict[str, list[tuple[str, str]]]:
    """(parent, child) of the dynamic edges per stream: six joints for A and C, one for B
    (``arm``: the marker robot's link prefix; ``marker``: the tracked marker frame)."""
    out = {}
    for key in ("A", "C"):
        f = arm_frames(settings, key, arm if key == "C" else None)
        out[key] = [(f[i], f[i + 1]) for i in range(1, 7)]
    out["B"] = [(settings.frames["eye_frame"], marker)]
    return out


def _fixed(i: int) -> np.ndarray:
    """F_i = Tz(d_i) Tx(a_i) Rx(alpha_i) of DH link i (1-based); F_0 = I."""
    F = np.eye(4)
    if i == 0:
        return F
    a, d, alpha = PUMA560_DH[i - 1]
    c, s = np.cos(alpha), np.sin(alpha)
    F[:3, :3] = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
    F[:3, 3] = [a, 0.0, d]
    return F


def joint_matrices(q: np.ndarray) -> np.ndarray:
    """(n, 6, 4, 4): joint i's transform F_{i-1} Rz(q_i), whose product is puma560_fk(q)."""
    n = q.shape[0]
    J = np.zeros((n, 6, 4, 4))
    for i in range(6):  # 6 joints, not samples: the sample axis stays vectorized
        c, s = np.cos(q[:, i]), np.sin(q[:, i])
        Rz = np.zeros((n, 4, 4))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1] = c, -s, s, c
        Rz[:, 2, 2] = Rz[:, 3, 3] = 1.0
        J[:, i] = _fixed(i) @ Rz
    return J


def _arm_values(plan: Plan, key: str, arr: StreamArrays) -> np.ndarray:
    """(n, 6, 7) joint poses (x y z qx qy qz qw) whose chain with the static links is the
    published pose A (or C) of each message."""
    q = joint_state(plan, key, arr.true_time)
    J = joint_matrices(q)
    head = np.broadcast_to(np.eye(4), (len(arr), 4, 4)).copy()
    for i in range(5):
        head = head @ J[:, i]
    target = pose_from_pq(arr.position, arr.quaternion) @ np.linalg.inv(_fixed(6))
    R = np.swapaxes(head[:, :3, :3], 1, 2)
    last = np.zeros_like(head)
    last[:, :3, :3] = R @ target[:, :3, :3]
    last[:, :3, 3] = np.einsum("nij,nj->ni", R, target[:, :3, 3] - head[:, :3, 3])
    last[:, 3, 3] = 1.0
    J[:, 5] = last
    vals = np.empty((len(arr), 6, 7))
    vals[..., :3] = J[..., :3, 3]
    vals[..., 3:] = quat_xyzw_from_matrix(J[..., :3, :3].reshape(-1, 3, 3)).reshape(len(arr), 6, 4)
    return vals


def tf_payloads(plan: Plan, streams: Mapping[str, StreamArrays], settings: StreamSettings,
                start_ns: int, keys: str = "ABC", arm: str | None = None,
                marker: str = MARKER_FRAME) -> list[np.ndarray]:
    """The /tf messages of each stream of ``keys`` (in that order) as (n, size) uint8 CDR
    arrays (``arm``, ``marker``: as `tf_edges`)."""
    edges = tf_edges(settings, arm, marker)
    out = []
    for key in keys:
        arr = streams[key]
        if key == "B":
            vals = np.concatenate([arr.position, arr.quaternion], axis=1)[:, None, :]
        else:
            vals = _arm_values(plan, key, arr)
        out.append(encode_tf_message_array(arr.stamp_ns + start_ns, edges[key], vals))
    return out


def static_message(settings: StreamSettings, stamp_ns: int, arms: Sequence[tuple[StreamSettings, str]] = ()
                   ) -> bytes:
    """The one /tf_static TFMessage: per arm its fixed base link and fixed flange link
    (``arms``: more marker robots, (their settings, their link prefix), as `tf_edges`)."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    items = []
    for st, key, arm in [(settings, "A", None), (settings, "C", None), *((s, "C", a) for s, a in arms)]:
        f = arm_frames(st, key, arm)
        F6 = _fixed(6)
        q6 = quat_xyzw_from_matrix(F6[:3, :3])
        items.append((sec, nsec, f[0], f[1], (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)))
        items.append((sec, nsec, f[7], f[8], (*map(float, F6[:3, 3]), *map(float, q6))))
    return encode_tf_message(items)
