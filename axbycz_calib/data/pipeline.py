"""The data path from raw poses to a calibration, shared unchanged by the node and the replay.

`Pipeline.add_pose` checks each pose (drops NaN/inf, zero or far-from-unit quaternions,
wrong frame ids, counting each reason; normalizes slightly non-unit quaternions), feeds
it to the `sync.Synchronizer`, hands the triplets to the `capture.CapturePolicy` and
appends captured samples to the `store.SampleStore` (flushed to disk before they count).
`Pipeline.capture` takes a sample on request and says why not when it cannot (`Capture`).
`Pipeline.solve` copies the samples under the lock, then outside it runs the
conventions check and `calibrate`. After every capture (and `remove_last`) the
`guidance.Guide` runs outside the lock, and the capture's log line carries its result
(issue 12: `guidance`, `guidance_rows`, `sample_lines`). Every public method is thread-safe (one lock), so the
node may take messages on one thread while a solve runs on another.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from axbycz_calib.core.errors import CalibrationError, NotEnoughSamplesError
from axbycz_calib.core.time_offset import TRACKER_COLS, calibrate_with_offset
from axbycz_calib.data import conventions
from axbycz_calib.data.candidate_poses import CandidatePoses, candidate_poses_of
from axbycz_calib.data.capture import ANCHOR_PERIOD, CapturePolicy
from axbycz_calib.data.guidance import Guidance, Guide, sample_lines
from axbycz_calib.data.msgs import PoseInput
from axbycz_calib.data.params import Settings, ransac_kwargs, solver_kwargs
from axbycz_calib.data.store import Sample, Samples, SampleStore, with_samples
from axbycz_calib.data.sync import MAX_WINDOW, Synchronizer
from axbycz_calib.data.tf_streams import TfStreams

__all__ = ["Pipeline", "Outcome", "Capture", "Samples", "DROP_REASONS", "QUAT_NORM_TOLERANCE"]

#: A quaternion whose norm is off 1 by more than this is refused, not normalized. Float32
#: storage and sloppy drivers give 1e-7 .. 1e-4; a wrong field order or a scaled vector
#: gives far more.
QUAT_NORM_TOLERANCE = 0.01

#: The node's guidance thread runs at most once per this many seconds (issue 12).
GUIDE_GAP = 0.25

#: Reasons a single pose is dropped (per stream, in counters as "dropped.<S>.<reason>").
DROP_REASONS = ("malformed", "non_finite", "zero_quaternion", "non_unit_quaternion", "frame_id", "duplicate", "late")

_INDEX = {"A": 0, "B": 1, "C": 2}
#: issue 11: marks a sample from a moving triplet until its tracker window is attached.
_PENDING = np.zeros((0, TRACKER_COLS))
#: issue 11: the tracker window reaches this far (s) beyond +-max_time_offset.
_WINDOW_MARGIN = 0.05
_LO2 = (1.0 - QUAT_NORM_TOLERANCE) ** 2
_HI2 = (1.0 + QUAT_NORM_TOLERANCE) ** 2
_UNIT_LO, _UNIT_HI = 1.0 - 1e-12, 1.0 + 1e-12


class Outcome(NamedTuple):
    """What `Pipeline.solve` returns: the solver's CalibrationResult, and the conventions
    check's sentence when A, B or C look inverted (else None)."""

    result: Any
    convention_warning: str | None


@dataclass(frozen=True)
class Capture:
    """What `Pipeline.capture` did: `ok` (also the truth value), the new sample's `index`,
    and when nothing was kept the one-line `reason` (it is logged too)."""

    ok: bool
    index: int | None = None
    reason: str = ""

    def __bool__(self) -> bool:
        return self.ok


class Pipeline:
    """Raw poses in, samples and a calibration out. See the module docstring."""

    def __init__(
        self,
        settings: Settings,
        store: SampleStore | None = None,
        log: Callable[[str, str], None] | None = None,
        *,
        guide_thread: bool = False,
        poses: CandidatePoses | None = None,
    ) -> None:
        self._lock = threading.Lock()
        self._log = log
        self.settings = settings
        self.store = store if store is not None else SampleStore(None, settings.max_samples)
        self._policy = CapturePolicy(log=log, tracker_of=self._tracker_of, **self._policy_args(settings))
        # issue 11: the offset removed from the tracker's stamps, and the samples taken from a
        # moving triplet that wait for the tracker poses after them (`_release`)
        self._offset = settings.time_offset
        self._waiting: deque[Sample] = deque()
        # A time jump clears the sync windows; the motion history is then meaningless too.
        self._sync = Synchronizer(
            settings.reference_stream, settings.max_interpolation_gap, settings.sync_tolerance,
            log=log, on_clear=self._on_sync_clear,
        )
        self._sync_add = self._sync.add
        self._policy.set_last(self.store.last())
        self._frames = [settings.sensor_robot_frame_id, settings.tracker_frame_id, settings.marker_robot_frame_id]
        self._zero_counters()
        self._full_warned = False
        # issue 12: guidance after each capture, computed outside the lock
        # `poses`: the candidate_poses_file read already (before the samples file is opened)
        self._guide = Guide(poses if poses is not None else candidate_poses_of(settings))
        self._guide_lock = threading.Lock()
        self._new: list[tuple[int, float]] = []  # captures not yet logged with their guidance
        self._guidance: Guidance | None = None
        self._guidance_rows: list[dict[str, Any]] = []
        # The node runs the guidance in a thread of its own (intake never waits for it;
        # captures arriving meanwhile are guided together); the replay runs it in line.
        self._guide_wake: threading.Event | None = None
        self._guide_stop = False
        if guide_thread:
            self._guide_wake = threading.Event()
            threading.Thread(target=self._guide_loop, name="axbycz_guidance", daemon=True).start()
        self._run_guide(self.store.samples(), settings, row=False)  # of the reloaded samples, if any
        self.tf = self._tf_streams(settings)

    def _tf_streams(self, s: Settings) -> TfStreams | None:
        """issue 8: the streams whose source is tf, fed by `add_tf` (None when there are none)."""
        if not s.tf_chains:
            return None
        return TfStreams(s.tf_chains, self.add_pose, horizon=s.tf_buffer_s,
                         max_interpolation_gap=s.max_interpolation_gap, sync_tolerance=s.sync_tolerance,
                         log=self._log, ignore=s.output_edges)

    def add_tf(self, transforms: Any, static: bool = False) -> None:
        """issue 8: the transforms of one /tf (static: /tf_static) message, as
        `tf_streams.Transform` tuples; the tf streams' poses come back through `add_pose`."""
        if self.tf is not None:
            self.tf.add(transforms, static)

    @staticmethod
    def _policy_args(s: Settings) -> dict[str, Any]:
        return {
            "mode": s.capture_mode, "still_rot": s.still_rot_rad_s, "still_trans": s.still_trans_m_s,
            "velocity_window": s.velocity_window, "settle_time": s.settle_time,
            "min_rotation": s.min_rotation_rad, "min_translation": s.min_translation_m,
            # the time offset estimated: the samples' moments must not follow the tracker's stream
            "anchor_period": ANCHOR_PERIOD if s.estimate_time_offset else 0.0,
        }

    def _zero_counters(self) -> None:
        self._msgs = [0, 0, 0]
        self._drops = [dict.fromkeys(DROP_REASONS, 0) for _ in range(3)]
        self._captured = 0
        self._refused_full = 0
        self._write_errors = 0
        self._sync.reset_counters()

    def _emit(self, level: str, msg: str) -> None:
        if self._log is not None:
            self._log(level, msg)

    # --- intake ------------------------------------------------------------------------------
    def add_pose(self, stream: str, pose: PoseInput | None) -> None:
        """Take one pose of stream "A", "B" or "C" (thread-safe; bad poses, and None for an
        undecodable message, are counted)."""
        i = _INDEX.get(stream)
        if i is None:
            raise CalibrationError(f"unknown stream {stream!r}: use 'A', 'B' or 'C'")
        try:
            stamp, frame_id, (x, y, z), (qx, qy, qz, qw) = pose
        except (TypeError, ValueError):
            self._malformed(i)
            return
        self._add(i, stamp, frame_id, x, y, z, qx, qy, qz, qw)

    def add_msg(self, stream: str, msg: Any) -> None:
        """Take a PoseStamped-like message directly (rclpy or rosbags); the same as
        ``add_pose(stream, pose_input_from_msg(msg))``, bit for bit and counter for counter,
        minus building the PoseInput (~0.5 us a message): use it in hot loops."""
        i = _INDEX.get(stream)
        if i is None:
            raise CalibrationError(f"unknown stream {stream!r}: use 'A', 'B' or 'C'")
        try:
            h = msg.header
            st = h.stamp
            pose = msg.pose
            p = pose.position
            o = pose.orientation
            stamp = st.sec + st.nanosec * 1e-9  # the expression of msgs.pose_input_from_msg
            frame_id = h.frame_id
            x, y, z, qx, qy, qz, qw = p.x, p.y, p.z, o.x, o.y, o.z, o.w
        except (AttributeError, TypeError):
            self._malformed(i)
            return
        self._add(i, stamp, frame_id, x, y, z, qx, qy, qz, qw)

    def _malformed(self, i: int) -> None:
        with self._lock:
            self._msgs[i] += 1
            self._drops[i]["malformed"] += 1

    def _on_sync_clear(self) -> None:
        # A time jump emptied the windows: the waiting samples are kept without theirs
        # (static for the offset estimate) rather than lost.
        while self._waiting:  # set before the synchronizer that calls this exists
            self._keep(self._waiting.popleft()._replace(tracker=None, offset=self._offset))
        self._policy.reset_motion()

    def _tracker_of(self, tr: Any) -> Any:
        """Issue 11: a sample taken from a moving triplet gets its tracker window later."""
        return _PENDING

    def _window_half(self) -> float:
        # the window must hold the brackets of every offset the estimate may try
        return self.settings.max_time_offset + _WINDOW_MARGIN

    def _take(self, sample: Sample) -> Capture:
        """Keep a captured sample, or (from a moving triplet) queue it for its tracker window."""
        if sample.tracker is _PENDING:
            self._waiting.append(sample)
            return self._release(False) or Capture(True, reason="waiting for the tracker poses after it")
        return self._keep(sample)

    def _window_now(self, smp: Sample) -> Sample:
        rows = self._sync.tracker_window(smp.stamp, self._window_half())
        win = np.array([(tau, *p) for tau, p in rows], dtype=float).reshape(-1, TRACKER_COLS)
        return smp._replace(tracker=win if len(win) >= 2 else None, offset=self._offset)

    def release_waiting(self) -> None:
        """Issue 11: keep the samples still waiting for the tracker poses after them, with the
        windows there are (the node's shutdown, the end of a replay: no more poses come)."""
        with self._lock:
            self._release(True)
        if self._new:
            self._after_capture()

    def _release(self, force: bool) -> Capture | None:
        """Keep the waiting samples whose tracker window is complete (all when `force`): its
        poses up to the sample's stamp + half the window can no longer change, so the live
        node and a replay store the same window."""
        half = self._window_half()
        out = None
        while self._waiting and (force or self._sync.tracker_final(self._waiting[0].stamp + half)):
            out = self._keep(self._window_now(self._waiting.popleft()))
        return out

    def _add(self, i: int, stamp, frame_id, x, y, z, qx, qy, qz, qw) -> None:
        if i == 1 and self._offset:
            # issue 11: the tracker's stamps are late by time_offset (a bad stamp is counted below)
            with contextlib.suppress(TypeError):
                stamp = stamp - self._offset
        lock = self._lock
        lock.acquire()
        try:
            # Fast path for the common case (8 messages of 9 at 250/250/60 Hz): a good pose
            # of a non-reference stream, in order, that completes no triplet. It does
            # exactly what `_add_locked` + `Synchronizer.add` do for that case, and
            # anything else goes the general way.
            sync = self._sync
            if i != sync.ref:
                ts = sync._t[i]
                try:
                    total = stamp + x + y + z + qx + qy + qz + qw
                    n2 = qx * qx + qy * qy + qz * qz + qw * qw
                    fast = (
                        (not ts or stamp > ts[-1])
                        and total - total == 0.0
                        and _UNIT_LO <= n2 <= _UNIT_HI
                        and len(ts) < MAX_WINDOW
                    )
                except TypeError:
                    fast = False
                if fast:
                    want = self._frames[i]
                    pt = sync._pending_t
                    if (not want or frame_id == want) and (not pt or stamp < pt[0] or not sync._reached(i, stamp)):
                        self._msgs[i] += 1
                        ts.append(stamp)
                        sync._p[i].append((x, y, z, qx, qy, qz, qw))
                        return
            self._add_locked(i, stamp, frame_id, x, y, z, qx, qy, qz, qw)
        finally:
            lock.release()
        if self._new:
            self._after_capture()

    def _add_locked(self, i: int, stamp, frame_id, x, y, z, qx, qy, qz, qw) -> None:
        # Runs once per message: plain float arithmetic, no numpy (its per-call overhead
        # would cost more than all of this).
        self._msgs[i] += 1
        try:
            # One sum is NaN or inf exactly when some term is (or the sum overflows,
            # which only absurd values do): a cheap all-finite test.
            total = stamp + x + y + z + qx + qy + qz + qw
            n2 = qx * qx + qy * qy + qz * qz + qw * qw
        except TypeError:
            self._drops[i]["malformed"] += 1
            return
        if total - total != 0.0:
            self._drops[i]["non_finite"] += 1
            return
        if n2 > _HI2 or n2 < _LO2:
            self._drops[i]["zero_quaternion" if n2 < 1e-12 else "non_unit_quaternion"] += 1
            return
        want = self._frames[i]
        if want and frame_id != want:
            self._drops[i]["frame_id"] += 1
            return
        if n2 > _UNIT_HI or n2 < _UNIT_LO:
            # Only real drift is normalized; a few ulps off 1 (any float unit
            # quaternion) is left as it is: every consumer renormalizes anyway.
            n = math.sqrt(n2)
            qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
        trips = self._sync_add(i, stamp, (x, y, z, qx, qy, qz, qw))
        if trips:
            for tr in trips:
                sample = self._policy.add(tr)
                if sample is not None:
                    self._take(sample)
            if self._waiting:
                self._release(False)

    def _keep(self, sample: Sample) -> Capture:
        """Store a captured sample (under the lock); `ok` when it counts."""
        try:
            idx = self.store.append(sample)
        except CalibrationError as exc:
            self._write_errors += 1
            self._emit("error", str(exc))
            return Capture(False, reason=str(exc))
        if idx is None:
            self._refused_full += 1
            reason = f"max_samples ({self.store.max_samples}) reached: further captures are refused"
            if not self._full_warned:
                self._full_warned = True
                self._emit("warn", reason)
            return Capture(False, reason=reason)
        self._captured += 1
        self._new.append((idx, float(sample.stamp)))  # logged with its guidance by _after_capture
        return Capture(True, index=idx)

    def _after_capture(self) -> None:
        """The guidance of the samples so far (outside the lock), then the capture lines;
        with the guidance thread, only wakes it."""
        if self._guide_wake is not None:
            self._guide_wake.set()
            return
        self._guide_new()

    def _guide_loop(self) -> None:
        wake = self._guide_wake
        assert wake is not None
        last = -math.inf
        while True:
            wake.wait()
            # At most one guidance per GUIDE_GAP s: captures arriving faster (a continuous
            # flood) are guided together, and the intake keeps the CPU.
            pause = last + GUIDE_GAP - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            wake.clear()
            if self._guide_stop:
                return
            last = time.monotonic()
            self._guide_new()

    def stop_guidance(self) -> None:
        """End the guidance thread (the node's shutdown)."""
        self._guide_stop = True
        if self._guide_wake is not None:
            self._guide_wake.set()

    def _guide_new(self) -> None:
        with self._guide_lock:
            with self._lock:
                new, self._new = self._new, []
                smp = self.store.samples()
                s = self.settings
            if not new:
                return
            g = self._run_guide(smp, s)
            for k, (idx, stamp) in enumerate(new):
                line = f"sample {idx} captured at t = {stamp:.3f} s ({len(smp)} in total)"
                if g is not None and k == len(new) - 1:
                    line += "; " + g.log_text()
                self._emit("info", line)

    def _run_guide(self, smp: Samples, s: Settings, row: bool = True) -> Guidance | None:
        try:
            g = self._guide.update(smp, s)
        except Exception as exc:  # never let the guidance break the intake
            self._emit("warn", f"guidance failed: {type(exc).__name__}: {exc}")
            return None
        with self._lock:
            self._guidance = g
            if row:
                self._guidance_rows.append(g.row())
        return g

    def add_sample(self, sample: Sample) -> Capture:
        """Keep an already captured sample (a samples file replayed), as a capture: stored,
        guided and logged the same way."""
        with self._lock:
            got = self._keep(sample)
        if self._new:
            self._after_capture()
        return got

    def flush(self) -> None:
        """Decide the reference poses still waiting for the other streams (end of a bag).

        The live node never does this, so a replay that must equal the live node's
        samples should not either; it matters only for the last WAIT s of data.
        """
        with self._lock:
            for tr in self._sync.flush():
                sample = self._policy.add(tr)
                if sample is not None:
                    self._take(sample)
            self._release(True)
        if self._new:
            self._after_capture()

    def capture(self) -> Capture:
        """Capture now (manual mode; works in every mode). Not `ok`, with the reason, when
        there is nothing to take or the sample cannot be kept."""
        got = self._capture()
        if self._new:
            self._after_capture()
        return got

    def _capture(self) -> Capture:
        with self._lock:
            latest = self._policy.latest
            if latest is None:
                reason = "capture refused: no synchronized triplet yet"
            elif self._sync.latest - latest.stamp > 1.0:
                reason = (f"capture refused: the newest synchronized triplet is "
                          f"{self._sync.latest - latest.stamp:.1f} s old (is one stream missing?)")
            else:
                sample = self._policy.capture_now()
                if sample is None:
                    return Capture(False, reason="nothing to capture")
                if sample.tracker is _PENDING:  # on request: the tracker window there is now
                    self._waiting.append(sample)
                    return self._release(True) or Capture(False, reason="nothing to capture")
                return self._keep(sample)
            self._emit("warn", reason)
            return Capture(False, reason=reason)

    # --- views ---------------------------------------------------------------------------------
    def samples(self) -> Samples:
        """Every captured sample (copies); issue 11: those still waiting for their tracker
        window last, with the window there is now."""
        with self._lock:
            return with_samples(self.store.samples(), [self._window_now(s) for s in self._waiting])

    def __len__(self) -> int:
        return len(self.store) + len(self._waiting)

    def counters(self) -> dict[str, int]:
        """Messages, drops per stream and reason, triplets, samples (flat name -> int)."""
        with self._lock:
            s = self._sync
            out: dict[str, int] = {}
            for k, name in enumerate("ABC"):
                out[f"messages.{name}"] = self._msgs[k]
            for k, name in enumerate("ABC"):
                d = self._drops[k]
                d["duplicate"] = s.duplicates[k]
                d["late"] = s.late[k]
                for r in DROP_REASONS:
                    out[f"dropped.{name}.{r}"] = d[r]
            for k, name in enumerate("ABC"):
                out[f"out_of_order.{name}"] = s.out_of_order[k]
            out["triplets.formed"] = s.triplets
            out["triplets.dropped"] = s.dropped_triplets
            for k, name in enumerate("ABC"):
                if k != s.ref:
                    out[f"triplets.missing.{name}"] = s.missing[k]
            out["time_jumps"] = s.time_jumps
            out["samples.captured"] = self._captured
            out["samples.stored"] = len(self.store)
            out["samples.refused_full"] = self._refused_full
            out["samples.write_errors"] = self._write_errors
        if self.tf is not None:  # outside the lock: the tf streams call add_pose under theirs
            out.update(self.tf.counters())
        return out

    def status(self) -> dict[str, Any]:
        """Capture state for diagnostics: mode, whether still and for how long."""
        with self._lock:
            p = self._policy
            return {
                "capture_mode": p.mode,
                "still": not p.moving,
                "still_for": p.still_for,
                "latest_stamp": self._sync.latest,
                "pending": self._sync.pending(),
            }

    # --- issue 12: guidance and sample management ----------------------------------------
    def guidance(self) -> Guidance | None:
        """The guidance after the newest capture or removal (None before the first)."""
        with self._lock:
            return self._guidance

    def guidance_rows(self) -> list[dict[str, Any]]:
        """One `Guidance.row` per capture or removal, in order (the offline table)."""
        with self._lock:
            return list(self._guidance_rows)

    def sample_lines(self) -> list[str]:
        """``~/list_samples``: one line per sample (`guidance.sample_lines`)."""
        with self._lock:
            smp = self.store.samples()
            g = self._guidance
        return sample_lines(smp, g)

    def remove_last(self) -> str:
        """Remove the newest sample (persisted as a removal record); one line saying what
        was done. Raises CalibrationError when the samples file cannot be written."""
        with self._guide_lock:
            with self._lock:
                n = len(self.store)
                gone = self.store.remove_last()
                if gone is None:
                    return "no sample to remove"
                self._policy.set_last(self.store.last())
                smp = self.store.samples()
                s = self.settings
            if not len(smp):
                self._guide.reset()
            g = self._run_guide(smp, s)
        line = f"removed sample {n - 1} (t = {gone.stamp:.3f} s); {len(smp)} samples left"
        if g is not None and len(smp):
            line += f"; {g.sigma_text()}; next: {g.hint}"
        self._emit("info", line)
        return line

    # --- control -----------------------------------------------------------------------------
    def update_settings(self, settings: Settings) -> None:
        """Apply run-time changes (the dynamic parameters); state is kept where it stays valid."""
        with self._lock:
            self.settings = settings
            self._sync.configure(settings.reference_stream, settings.max_interpolation_gap, settings.sync_tolerance)
            self._policy.configure(**self._policy_args(settings))
            self._frames = [settings.sensor_robot_frame_id, settings.tracker_frame_id, settings.marker_robot_frame_id]
        if self.tf is not None:  # outside the lock, as everywhere (the tf streams call add_pose)
            self.tf.configure(settings.max_interpolation_gap, settings.sync_tolerance)

    def reset(self) -> None:
        """Forget every sample (the file is moved to .bak), window and counter."""
        with self._guide_lock, self._lock:  # the guidance thread's order: guide, then data
            self.store.clear()
            self._waiting.clear()
            self._sync.reset()
            self._policy.reset()
            self._zero_counters()
            self._full_warned = False
            self._guide.reset()
            self._guidance = self._guide.update(self.store.samples(), self.settings)
            self._guidance_rows = []
            self._new = []
        if self.tf is not None:
            self.tf.reset()

    def solve(self) -> Outcome:
        """Calibrate from the samples so far.

        Raises NotEnoughSamplesError below `min_samples`, and whatever `calibrate` raises
        (DegenerateDataError, ConvergenceError, ...); when the conventions check found a
        stream that looks inverted its sentence is appended to that error's message.
        """
        with self._lock:
            smp = with_samples(self.store.samples(), [self._window_now(w) for w in self._waiting])
            s = self.settings
        m = len(smp)
        if m < s.min_samples:
            hint = ""
            if s.capture_mode == "auto":
                hint = (
                    f": move the robots to a new configuration (at least {s.min_rotation_deg:g} deg or "
                    f"{s.min_translation_mm:g} mm away) and hold both still for {s.settle_time:g} s per sample"
                )
            elif s.capture_mode == "manual":
                hint = ": call ~/capture with the robots still at each new configuration"
            raise NotEnoughSamplesError(f"{m} samples captured, at least {s.min_samples} needed (min_samples){hint}")
        kwargs = solver_kwargs(s)
        warning = None
        if s.check_conventions:
            try:
                warning = conventions.check(smp.A, smp.B, smp.C, seed=kwargs["seed"])
            except CalibrationError as exc:  # never let the hint break the solve
                self._emit("warn", f"conventions check skipped: {exc}")
            if warning:
                self._emit("warn", warning)
        ransac_options = ransac_kwargs(s) if kwargs["robust"] else None
        try:
            result = calibrate_with_offset(
                smp.A, smp.B, smp.C, smp.tracker, smp.offsets, time_offset=s.time_offset,
                estimate_offset=s.estimate_time_offset, max_offset=s.max_time_offset,
                **kwargs, ransac_options=ransac_options,
            )
        except CalibrationError as exc:
            if warning:
                exc.args = (f"{exc.args[0] if exc.args else exc}; also, {warning}",) + tuple(exc.args[1:])
                exc.convention_warning = warning  # type: ignore[attr-defined]
            raise
        return Outcome(result, warning)

