"""The capture policy: which synchronized triplets become calibration samples.

- ``auto``: a triplet is *still* when, over the last `velocity_window` s, every one of
  A, B, C moved slower than `still_trans_mm_s` and turned slower than `still_rot_deg_s`.
  Once all three have been still for `settle_time` s the sample is the average of that
  still window: chordal L2 mean of the rotations (the dominant eigenvector of
  sum q q^T, Markley et al. 2007 — equal to projecting the mean rotation matrix onto
  SO(3)) and the mean translation, after leaving out poses far from the window's median.
  Averaging a still window removes what a moving robot makes of latency and tracker time
  offsets (up to `velocity_window`), and averages the per-message noise down.
  A tracker pose that jumps while both robots are still is a gross outlier of the
  tracker, not motion: it is left out of the window (counted in `outliers_skipped`)
  unless the jump lasts `velocity_window` s, which is motion.
- ``continuous``: every synchronized triplet, as it is. With an ``anchor_period`` (the
  pipeline sets one when the tracker's time offset is estimated) the samples' moments
  must not depend on where a stream started or dropped out (a shift of the tracker's
  stamps moves both): the comparison with the last sample restarts at the first triplet
  of every period of the stamps (a whole multiple of it), which is taken when it differs
  enough from the last sample, else only becomes the pose the next ones are compared
  with; from the first triplet on, and after a gap in the triplets (longer than
  `GAP_FACTOR` x their spacing), nothing is taken until such a restart.
- ``manual``: only on `capture_now()` (the node's ~/capture service): the average of the
  current still window when there is one, else the newest triplet.

In ``auto`` and ``continuous`` a sample is taken only when the configuration changed
since the last sample: A (sensor robot) or C (marker robot) rotated by at least
`min_rotation_deg` or moved by at least `min_translation_mm`. B is not compared: given
X, Y, Z it is a function of A and C, so it says nothing new about the configuration. A
configuration held still for a long time thus gives exactly one sample, and so does a
sequence of tiny moves (jitter, creep) below the thresholds.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

from axbycz_calib.core.lie import pose_from_pq, quat_xyzw_from_matrix
from axbycz_calib.data.params import CaptureMode
from axbycz_calib.data.store import Sample
from axbycz_calib.data.sync import Pose7, Triplet

__all__ = ["ANCHOR_PERIOD", "CapturePolicy", "average_poses", "pose7_to_matrix"]

_log = logging.getLogger(__name__)

#: Cap on the triplets kept for one still window (60 Hz x 10 min); the window's start
#: time is remembered separately, so a longer dwell still counts as one.
MAX_STILL = 36000
#: s, the period the continuous capture restarts its comparison at when the tracker's time
#: offset is estimated (see the module docstring).
ANCHOR_PERIOD = 1.0
#: ... and a step between two triplets this many times the previous one is a gap.
GAP_FACTOR = 2.5

MOVING, STILL, SKIP, UNKNOWN = 0, 1, 2, 3


def _moved(now: Sequence[float], old: Sequence[float], vmax2: float, cmin: float) -> bool:
    """Did the pose move more than sqrt(vmax2) or turn more than 2 acos(cmin)?"""
    dx, dy, dz = now[0] - old[0], now[1] - old[1], now[2] - old[2]
    if dx * dx + dy * dy + dz * dz > vmax2:
        return True
    return abs(now[3] * old[3] + now[4] * old[4] + now[5] * old[5] + now[6] * old[6]) < cmin


def pose7_to_matrix(p: Sequence[float]) -> np.ndarray:
    """(x, y, z, qx, qy, qz, qw) -> 4x4 float64."""
    return pose_from_pq(np.asarray(p[:3], dtype=float), np.asarray(p[3:7], dtype=float))


def average_poses(P: np.ndarray, robust: bool = True) -> np.ndarray:
    """4x4 mean of poses (n, 7) [x y z qx qy qz qw]: mean translation, chordal L2 mean rotation.

    The rotation maximizing sum_i (q_i . q)^2 (the eigenvector of the largest eigenvalue
    of sum q_i q_i^T) minimizes sum ||R_i - R||_F^2; q_i and -q_i contribute alike, so the
    quaternions' signs do not matter. `robust`: first leave out poses farther from the
    median than 4x the median distance (in translation or rotation), so that a gross
    outlier the stillness test let through does not shift the mean; Gaussian jitter is
    essentially never cut (4x the median distance is ~6 sigma in 3-D).
    """
    P = np.asarray(P, dtype=float)
    T = P[:, :3]
    Q = P[:, 3:7]
    if robust and len(P) >= 3:
        sign = np.where(Q @ Q[0] < 0.0, -1.0, 1.0)
        Qa = Q * sign[:, None]
        t_med = np.median(T, axis=0)
        q_med = np.median(Qa, axis=0)
        q_med /= np.linalg.norm(q_med)
        dt = np.linalg.norm(T - t_med, axis=1)
        dq = np.linalg.norm(Qa - q_med, axis=1)  # chord: monotone in the angle
        keep = (dt <= 4.0 * np.median(dt) + 1e-12) & (dq <= 4.0 * np.median(dq) + 1e-12)
        if keep.any():
            T, Q = T[keep], Q[keep]
    t = T.mean(axis=0)
    _, V = np.linalg.eigh(Q.T @ Q)
    return pose_from_pq(t, V[:, -1])


def _changed(a_now: Pose7, c_now: Pose7, a_last: Pose7, c_last: Pose7, cos_half: float, trans2: float) -> bool:
    # Per still triplet: squared distances and |q . q_last| <= cos(min_rot / 2) (the same
    # test as angle >= min_rot) keep sqrt and atan2 out of it.
    for now, last in ((a_now, a_last), (c_now, c_last)):
        dx, dy, dz = now[0] - last[0], now[1] - last[1], now[2] - last[2]
        if dx * dx + dy * dy + dz * dz >= trans2:
            return True
        if abs(now[3] * last[3] + now[4] * last[4] + now[5] * last[5] + now[6] * last[6]) <= cos_half:
            return True
    return False


def _pose7_of_matrix(T: np.ndarray) -> Pose7:
    q = quat_xyzw_from_matrix(np.asarray(T)[:3, :3])
    return (float(T[0, 3]), float(T[1, 3]), float(T[2, 3]), float(q[0]), float(q[1]), float(q[2]), float(q[3]))


class CapturePolicy:
    """Turns the stream of triplets into samples; see the module docstring.

    `add(triplet)` returns a Sample to store, or None. Not thread-safe: the pipeline
    holds its lock around it. SI units: rad, m, s.
    """

    def __init__(
        self,
        mode: CaptureMode = "auto",
        still_rot: float = math.radians(1.0),
        still_trans: float = 0.005,
        velocity_window: float = 0.25,
        settle_time: float = 1.0,
        min_rotation: float = math.radians(10.0),
        min_translation: float = 0.05,
        tracker_of: Callable[[Triplet], np.ndarray | None] | None = None,
        anchor_period: float = 0.0,
    ) -> None:
        self._tracker_of = tracker_of  # marks a sample taken from a moving triplet
        self.configure(mode, still_rot, still_trans, velocity_window, settle_time, min_rotation, min_translation,
                       anchor_period)
        self._last: tuple[Pose7, Pose7] | None = None  # (A7, C7) of the last sample
        # (A7, C7) the next continuous triplets are compared with (see `_anchored`)
        self._anchor: tuple[Pose7, Pose7] | None = None
        self.outliers_skipped = 0  # tracker poses left out of still windows as gross outliers
        self.reset_motion()

    def configure(
        self, mode: CaptureMode, still_rot: float, still_trans: float, velocity_window: float,
        settle_time: float, min_rotation: float, min_translation: float, anchor_period: float = 0.0,
    ) -> None:
        if mode not in ("auto", "continuous", "manual"):
            raise ValueError(f"capture mode {mode!r}")
        changed_mode = getattr(self, "mode", mode) != mode
        self.mode = mode
        self.still_rot = float(still_rot)
        self.still_trans = float(still_trans)
        self.window = float(velocity_window)
        self.settle = float(settle_time)
        self.min_rot = float(min_rotation)
        self.min_trans = float(min_translation)
        self.anchor_period = float(anchor_period)
        self._cos_half = math.cos(0.5 * self.min_rot)
        self._trans2 = self.min_trans * self.min_trans
        # A gap in the triplets longer than this ends a still window: the robots may have
        # moved while the tracker did not see the marker.
        self.max_gap = max(self.settle, 2.0 * self.window)
        if changed_mode:
            self.reset_motion()

    # --- state -------------------------------------------------------------------------
    def reset_motion(self) -> None:
        """Forget the motion history and the current still window (time jumped, reset)."""
        self._hist: deque[Triplet] = deque()
        self._still: deque[Triplet] = deque(maxlen=MAX_STILL)
        self._still_start = math.nan
        self.latest: Triplet | None = None
        self.moving = True
        self._b_fail_since = math.nan
        self._forget_anchor()

    def _forget_anchor(self) -> None:
        # stamp and step of the newest triplet, its anchor period, whether the comparison
        # waits for the next period and restarts at this triplet (`_anchored`)
        self._prev_t = self._step = self._period_index = math.nan
        self._waiting_anchor = True
        self._restart = False

    def reset(self) -> None:
        """Forget everything, the last sample included."""
        self._last = self._anchor = None
        self._forget_anchor()
        self.reset_motion()

    def set_last(self, sample: Sample | None) -> None:
        """The last sample so far (after a resume): the next must differ from it enough."""
        if sample is None:
            self._last = None
        else:
            self._last = (_pose7_of_matrix(sample.A), _pose7_of_matrix(sample.C))
        self._anchor = self._last

    @property
    def still_for(self) -> float:
        """How long (s) all streams have been still up to the newest triplet (0 if moving)."""
        if self.moving or self.latest is None or math.isnan(self._still_start):
            return 0.0
        return self.latest.stamp - self._still_start

    # --- per triplet ------------------------------------------------------------------
    def _motion(self, tr: Triplet) -> int:
        """MOVING, STILL, SKIP (an isolated tracker outlier) or UNKNOWN (too little history)."""
        h = self._hist
        t = tr.stamp
        if h and t <= h[-1].stamp:
            # Triplets come in stamp order; anything else means time was reset.
            self.reset_motion()
            h = self._hist
        if h and t - h[-1].stamp > self.max_gap:
            h.clear()
        # The reference is the newest accepted triplet at least `window` old (1 ns of slack:
        # stamps like k/60 do not subtract exactly).
        tw = t - self.window + 1e-9
        while len(h) > 1 and h[1].stamp <= tw:
            h.popleft()
        if not h or h[0].stamp > tw:
            h.append(tr)
            self._b_fail_since = math.nan
            return UNKNOWN
        ref = h[0]
        dt = t - ref.stamp
        vmax = self.still_trans * dt
        vmax2 = vmax * vmax
        cmin = math.cos(0.5 * self.still_rot * dt)  # |q . q_ref| below this: turned too fast
        for now, old in ((tr.A, ref.A), (tr.C, ref.C)):
            if _moved(now, old, vmax2, cmin):
                h.append(tr)
                self._b_fail_since = math.nan
                return MOVING
        if _moved(tr.B, ref.B, vmax2, cmin):
            # The robots are still but the tracker jumped: a gross outlier of the tracker
            # (leave it out) unless it lasts, which is motion (or the reference was the
            # outlier: start the history afresh from here).
            if math.isnan(self._b_fail_since):
                self._b_fail_since = t
            if t - self._b_fail_since < self.window:
                return SKIP
            h.clear()
            h.append(tr)
            self._b_fail_since = math.nan
            return MOVING
        self._b_fail_since = math.nan
        h.append(tr)
        return STILL

    def add(self, tr: Triplet) -> Sample | None:
        """Feed one triplet (in stamp order); a Sample when one is captured."""
        if self.mode == "continuous":
            self.latest = tr
            ref = self._last
            if self.anchor_period > 0.0:
                if not self._anchored(tr.stamp):
                    return None
                if self._restart:
                    self._restart = False
                    if ref is not None and not _changed(tr.A, tr.C, ref[0], ref[1], self._cos_half, self._trans2):
                        self._anchor = (tr.A, tr.C)
                        return None
                    return self._take_triplet(tr)
                ref = self._anchor
            if ref is None or _changed(tr.A, tr.C, ref[0], ref[1], self._cos_half, self._trans2):
                return self._take_triplet(tr)
            return None
        state = self._motion(tr)
        if state == SKIP:
            self.outliers_skipped += 1
            return None
        self.latest = tr
        if state != STILL:
            self.moving = True
            self._still.clear()
            self._still_start = math.nan
            return None
        if self.moving:
            self.moving = False
            self._still.clear()
            self._still_start = tr.stamp
        self._still.append(tr)
        if self.mode != "auto":
            self._trim_still(tr.stamp)
            return None
        if tr.stamp - self._still_start < self.settle:
            return None
        last = self._last
        if last is not None and not _changed(tr.A, tr.C, last[0], last[1], self._cos_half, self._trans2):
            self._trim_still(tr.stamp)  # same configuration as the last sample: keep waiting
            return None
        sample = self._take_window()
        # A fresh window for whatever comes next (it will need the configuration to change).
        self._still.clear()
        self._still_start = tr.stamp
        return sample

    def _anchored(self, t: float) -> bool:
        """Continuous with an anchor period: may the triplet at t be compared at all? (False
        from the first triplet and after a gap until the next period starts; sets
        `_restart` at the first triplet of a period.)"""
        prev, self._prev_t = self._prev_t, t
        if math.isnan(prev) or t <= prev:
            self._waiting_anchor, self._step = True, math.nan
            self._period_index = math.floor(t / self.anchor_period)
            return False
        step = t - prev
        if step > GAP_FACTOR * self._step:
            self._waiting_anchor = True
            self._period_index = math.floor(t / self.anchor_period)
            return False
        self._step = step
        k = math.floor(t / self.anchor_period)
        if k != self._period_index:
            self._period_index = k
            self._waiting_anchor = False
            self._restart = True
        return not self._waiting_anchor

    def _trim_still(self, t: float) -> None:
        s = self._still
        keep = t - max(self.settle, self.window)
        while len(s) > 1 and s[0].stamp < keep:
            s.popleft()

    def _take_triplet(self, tr: Triplet) -> Sample:
        self._last = self._anchor = (tr.A, tr.C)
        tracker = self._tracker_of(tr) if self._tracker_of is not None else None
        return Sample(tr.stamp, pose7_to_matrix(tr.A), pose7_to_matrix(tr.B), pose7_to_matrix(tr.C), tracker)

    def _take_window(self) -> Sample:
        win = list(self._still)
        P = np.array([tr.A + tr.B + tr.C for tr in win], dtype=float)  # (n, 21)
        A = average_poses(P[:, 0:7])
        B = average_poses(P[:, 7:14])
        C = average_poses(P[:, 14:21])
        stamp = float(np.mean([tr.stamp for tr in win]))
        self._last = self._anchor = (_pose7_of_matrix(A), _pose7_of_matrix(C))
        return Sample(stamp, A, B, C)

    def capture_now(self) -> Sample | None:
        """Manual capture: the still window's average, else the newest triplet; None without data."""
        if self.latest is None:
            return None
        if not self.moving and self._still:
            return self._take_window()
        _log.warning("manual capture while the streams are moving: taking the newest triplet as it is")
        return self._take_triplet(self.latest)
