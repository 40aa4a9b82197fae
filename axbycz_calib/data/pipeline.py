"""The data path from raw poses to a calibration, shared unchanged by the node and the replay.

Owns: the one lock and the order of the steps. `Pipeline.add_pose` (and `add_msg`,
`add_tf`) runs each pose through the `intake.Intake` (checks and counters) into the
`sync.Synchronizer`, hands the triplets to the `capture.CapturePolicy`, and stores the
samples it takes in the `store.SampleStore` (flushed to disk before they count) -- a
sample taken while moving after its tracker window is complete
(`tracker_windows.TrackerWindows`). After every capture (and `remove_last`) the
`guide_runner.GuideRunner` runs the guidance outside the lock (or later, when asked) and
logs the capture with its result. `Pipeline.capture` takes a sample on request and says
why not when it cannot (`Capture`). `Pipeline.solve` copies the samples under the lock, then outside it runs
`solve.solve`. Every public method is thread-safe, so the node may take messages on one
thread while a solve runs on another. Messages go to `logging` (logger
``axbycz_calib.data.*``).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.data.candidate_poses import CandidatePoses, candidate_poses_of
from axbycz_calib.data.capture import ANCHOR_PERIOD, CapturePolicy
from axbycz_calib.data.guidance import Guidance, Guide, sample_lines
from axbycz_calib.data.guide_runner import GuideRunner
from axbycz_calib.data.intake import DROP_REASONS, QUAT_NORM_TOLERANCE, Intake
from axbycz_calib.data.msgs import PoseInput
from axbycz_calib.data.params import Settings
from axbycz_calib.data.point_guidance import PointGuide
from axbycz_calib.data.solve import Outcome, solve
from axbycz_calib.data.store import Sample, Samples, SampleStore, with_samples
from axbycz_calib.data.sync import Synchronizer, Triplet
from axbycz_calib.data.tf_streams import TfStreams
from axbycz_calib.data.tracker_windows import PENDING, TrackerWindows

__all__ = ["Pipeline", "Outcome", "Capture", "Samples", "DROP_REASONS", "QUAT_NORM_TOLERANCE"]

_log = logging.getLogger(__name__)
_INDEX = {"A": 0, "B": 1, "C": 2}


@dataclass(frozen=True)
class Capture:
    """What `Pipeline.capture` did: `ok` (also the truth value), the new sample's `index`,
    and when nothing was kept the one-line `reason` (it is logged too)."""

    ok: bool
    index: int | None = None
    reason: str = ""

    def __bool__(self) -> bool:
        return self.ok


def _frames(s: Settings) -> list[str]:
    return [s.sensor_robot_frame_id, s.tracker_frame_id, s.marker_robot_frame_id]


class Pipeline:
    """Raw poses in, samples and a calibration out. See the module docstring."""

    def __init__(
        self,
        settings: Settings,
        store: SampleStore | None = None,
        *,
        guide_thread: bool = False,
        guide_later: bool = False,
        poses: CandidatePoses | None = None,
        label: str = "",
    ) -> None:
        """`guide_thread`: guide in a thread of its own (the node) rather than in line (the
        replay); `guide_later`: guide each capture only when the guidance is asked for
        (`guidance_rows`, `guidance`, `sample_lines`; a replay that does not log its
        captures as it goes: the same rows and lines, none of the cost if never asked);
        `poses`: the candidate_poses_file read already (before the samples file
        is opened), else read from the settings; `label`: the name its capture and tf
        chain log lines give (a cell's marker robot)."""
        self._lock = threading.Lock()
        self.settings = settings
        self.store = store if store is not None else SampleStore(None, settings.max_samples)
        # A time jump clears the sync windows; the motion history is then meaningless too.
        self._sync = Synchronizer(settings.reference_stream, settings.max_interpolation_gap,
                                  settings.sync_tolerance, on_clear=self._on_sync_clear)
        self._windows = TrackerWindows(self._sync, settings.time_offset, settings.max_time_offset)
        self._hold_tracker(settings)
        self._policy = CapturePolicy(tracker_of=self._windows.tracker_of, **self._policy_args(settings))
        self._policy.set_last(self.store.last())
        self._intake = Intake(self._lock, self._sync, _frames(settings), settings.time_offset, self._triplets)
        self._zero_counters()
        self._full_warned = False
        poses = poses if poses is not None else candidate_poses_of(settings)
        guide = PointGuide(poses) if settings.tracker_type == "point" else Guide(poses)
        self._label = label
        self._guide = GuideRunner(guide, self._lock, self._view, guide_thread, label, guide_later)
        self._guide.run(self.store.samples(), settings, row=False)  # of the reloaded samples, if any
        self.tf = self._tf_streams(settings)

    def _view(self, n: int | None) -> tuple[Samples, Settings]:
        return self.store.samples(n), self.settings

    def _tf_streams(self, s: Settings) -> TfStreams | None:
        """The streams whose source is tf, fed by `add_tf` (None when there are none)."""
        if not s.tf_chains:
            return None
        sink = self._add_tracker_origin if s.tracker_type == "point" else self.add_pose
        return TfStreams(s.tf_chains, sink, horizon=s.tf_buffer_s,
                         max_interpolation_gap=s.max_interpolation_gap, sync_tolerance=s.sync_tolerance,
                         ignore=s.output_edges, label=self._label)

    def _add_tracker_origin(self, stream: str, pose: PoseInput) -> None:
        """A tf pose with a point tracker: the tracker's is the origin of its child frame
        (the identity rotation, as a PointStamped gives it), so the samples and the capture
        decisions are those of the PointStamped topic."""
        if stream == "B":
            pose = PoseInput(pose.stamp, pose.frame_id, pose.position, (0.0, 0.0, 0.0, 1.0))
        self.add_pose(stream, pose)

    def add_tf(self, transforms: Any, static: bool = False) -> None:
        """The transforms of one /tf (static: /tf_static) message, as `msgs.Transform`
        tuples; the tf streams' poses come back through `add_pose`."""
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
        self._intake.reset_counters()
        self._captured = 0
        self._refused_full = 0
        self._write_errors = 0
        self._sync.reset_counters()

    # --- intake ------------------------------------------------------------------------------
    def add_pose(self, stream: str, pose: PoseInput | None) -> None:
        """Take one pose of stream "A", "B" or "C" (thread-safe; bad poses, and None for an
        undecodable message, are counted)."""
        i = _INDEX.get(stream)
        if i is None:
            raise CalibrationError(f"unknown stream {stream!r}: use 'A', 'B' or 'C'")
        try:
            stamp, frame_id, (x, y, z), (qx, qy, qz, qw) = pose  # type: ignore[misc]
        except (TypeError, ValueError):
            self._intake.malformed(i)
            return
        self._intake.add(i, stamp, frame_id, x, y, z, qx, qy, qz, qw)
        if self._guide.new:
            self._guide.after_capture()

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
            self._intake.malformed(i)
            return
        self._intake.add(i, stamp, frame_id, x, y, z, qx, qy, qz, qw)
        if self._guide.new:
            self._guide.after_capture()

    def _hold_tracker(self, s: Settings) -> None:
        # a robot's stamps define the moments: the tracker's dropouts must not move them
        held = s.estimate_time_offset and s.capture_mode == "continuous" and s.reference_stream != "B"
        self._sync.tracker_hold = self._windows.half if held else 0.0

    def _triplets(self, trips: Sequence[Triplet]) -> None:
        for tr in trips:
            sample = self._policy.add(tr)
            if sample is not None:
                self._take(sample)
        self._release(False)

    def _on_sync_clear(self) -> None:
        # A time jump emptied the windows: the waiting samples are kept without theirs
        # (static for the offset estimate) rather than lost.
        for smp in self._windows.windowless():
            self._keep(smp)
        self._policy.reset_motion()

    def _take(self, sample: Sample, force: bool = False) -> Capture:
        """Keep a captured sample, or (taken while moving, its window not complete) queue it
        for its tracker window; `force`: with the window there is now."""
        if sample.tracker is None:
            return self._keep(sample)
        if sample.tracker is not PENDING:
            return self._keep(self._windows.with_window(sample, sample.tracker))
        self._windows.wait(sample)
        if force:
            return self._release(True) or Capture(False, reason="nothing to capture")
        return self._release(False) or Capture(True, reason="waiting for the tracker poses after it")

    def _release(self, force: bool) -> Capture | None:
        """Keep the waiting samples whose tracker window is complete (all when `force`)."""
        out = None
        for smp in self._windows.ready(force):
            out = self._keep(smp)
        return out

    def release_waiting(self) -> None:
        """Keep the samples still waiting for the tracker poses after them, with the windows
        there are (the node's shutdown, the end of a replay: no more poses come)."""
        with self._lock:
            self._release(True)
        if self._guide.new:
            self._guide.after_capture()

    def _keep(self, sample: Sample) -> Capture:
        """Store a captured sample (under the lock); `ok` when it counts."""
        try:
            idx = self.store.append(sample)
        except CalibrationError as exc:
            self._write_errors += 1
            _log.error(str(exc))
            return Capture(False, reason=str(exc))
        if idx is None:
            self._refused_full += 1
            reason = f"max_samples ({self.store.max_samples}) reached: further captures are refused"
            if not self._full_warned:
                self._full_warned = True
                _log.warning(reason)
            return Capture(False, reason=reason)
        self._captured += 1
        self._guide.captured(idx, float(sample.stamp))
        return Capture(True, index=idx)

    def add_sample(self, sample: Sample) -> Capture:
        """Keep an already captured sample (a samples file replayed), as a capture: stored,
        guided and logged the same way."""
        with self._lock:
            got = self._keep(sample)
        if self._guide.new:
            self._guide.after_capture()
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
        if self._guide.new:
            self._guide.after_capture()

    def capture(self) -> Capture:
        """Capture now (manual mode; works in every mode). Not `ok`, with the reason, when
        there is nothing to take or the sample cannot be kept."""
        got = self._capture()
        if self._guide.new:
            self._guide.after_capture()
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
                return self._take(sample, force=True)  # on request: the tracker window there is now
            _log.warning(reason)
            return Capture(False, reason=reason)

    # --- views ---------------------------------------------------------------------------------
    def samples(self) -> Samples:
        """Every captured sample (copies); those still waiting for their tracker window
        last, with the window there is now."""
        with self._lock:
            return with_samples(self.store.samples(), self._windows.now())

    def __len__(self) -> int:
        return len(self.store) + len(self._windows)

    def counters(self) -> dict[str, int]:
        """Messages, drops per stream and reason, triplets, samples (flat name -> int)."""
        with self._lock:
            s = self._sync
            c = self._intake
            out: dict[str, int] = {}
            for k, name in enumerate("ABC"):
                out[f"messages.{name}"] = c.messages[k]
            for k, name in enumerate("ABC"):
                d = {**c.drops[k], "duplicate": s.duplicates[k], "late": s.late[k]}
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

    # --- guidance and sample management ------------------------------------------------------
    def guidance(self) -> Guidance | None:
        """The guidance after the newest capture or removal (None before the first)."""
        self._guide.settle()
        with self._lock:
            return self._guide.guidance

    def guidance_rows(self) -> list[dict[str, Any]]:
        """One `Guidance.row` per capture or removal, in order (the offline table)."""
        self._guide.settle()
        with self._lock:
            return list(self._guide.rows)

    def sample_lines(self, page: slice = slice(None)) -> list[str]:
        """``~/list_samples``: one line per sample of `page`, a slice of the sample indices
        (`guidance.sample_lines`)."""
        self._guide.settle()
        with self._lock:
            stamps = self.store.stamps()
            g = self._guide.guidance
        return sample_lines(stamps, g, page)

    def stop_guidance(self) -> None:
        """End the guidance thread (the node's shutdown)."""
        self._guide.stop()

    def remove_last(self) -> str:
        """Remove the newest sample (persisted as a removal record); one line saying what
        was done. Raises CalibrationError when the samples file cannot be written."""
        self._guide.settle()  # guided later: each capture on the samples it had
        with self._guide.lock:
            with self._lock:
                n = len(self.store)
                gone = self.store.remove_last()
                if gone is None:
                    return "no sample to remove"
                self._policy.set_last(self.store.last())
                smp = self.store.samples()
                s = self.settings
            if not len(smp):
                self._guide.guide.reset()
            g = self._guide.run(smp, s)
        line = f"removed sample {n - 1} (t = {gone.stamp:.3f} s); {len(smp)} samples left"
        if g is not None and len(smp):
            line += f"; {g.sigma_text()}; next: {g.hint}"
        _log.info(line)
        return line

    # --- control -----------------------------------------------------------------------------
    def update_settings(self, settings: Settings) -> None:
        """Apply run-time changes (the dynamic parameters); state is kept where it stays valid."""
        self._guide.settle()  # guided later: each capture with the settings it had
        with self._lock:
            self.settings = settings
            self._sync.configure(settings.reference_stream, settings.max_interpolation_gap, settings.sync_tolerance)
            self._policy.configure(**self._policy_args(settings))
            self._intake.frames = _frames(settings)
            self._windows.configure(settings.max_time_offset)
            self._hold_tracker(settings)
        if self.tf is not None:  # outside the lock, as everywhere (the tf streams call add_pose)
            self.tf.configure(settings.max_interpolation_gap, settings.sync_tolerance)

    def reset(self) -> None:
        """Forget every sample (the file is moved to .bak), window and counter."""
        self._guide.settle()  # guided later: the captures' lines logged as in line
        with self._guide.lock, self._lock:  # the guidance thread's order: guide, then data
            self.store.clear()
            self._windows.clear()
            self._sync.reset()
            self._policy.reset()
            self._zero_counters()
            self._full_warned = False
            self._guide.restart(self.store.samples(), self.settings)
        if self.tf is not None:
            self.tf.reset()

    def solve(self, run: Callable[[Samples, Settings, str | None], Outcome] = solve) -> Outcome:
        """Calibrate from the samples so far (`solve.solve`: raises NotEnoughSamplesError
        below `min_samples`, and whatever the solver raises, its message then also saying
        the conventions check's warning); `run`: what runs `solve.solve` (the node's
        `solve_process.ProcessSolve`)."""
        with self._lock:
            smp = with_samples(self.store.samples(), self._windows.now())
            s = self.settings
        if self.tf is not None:  # a static edge changed: only the samples with its newest value
            smp, split = self.tf.split(smp)
            if split:
                _log.warning(split)
        return run(smp, s, self._sync.gap_note())
