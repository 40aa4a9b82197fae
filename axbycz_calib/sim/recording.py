"""A simulated recording written to a rosbag2 bag: `write_bag` runs the streams block by
block (memory stays flat for multi-gigabyte bags) into the one writer, `io.bag_writer`,
and says what it wrote (`BagSummary`); `serialize_streams` gives the CDR bytes of whole
streams for live publishing.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.io.bag_writer import BagWriter, _qos_static
from axbycz_calib.io.cdr import POINT_STAMPED, TF_MESSAGE, encode_point_stamped_array, encode_pose_stamped_array
from axbycz_calib.sim.settings import STREAMS, StreamSettings
from axbycz_calib.sim.streams import BLOCK_CONFIGS, Plan, StreamArrays, iter_blocks, make_plan, merge_order, to_ns
from axbycz_calib.sim.tf_tree import static_message, tf_payloads

__all__ = ["BagSummary", "serialize_streams", "write_bag"]


@dataclass
class BagSummary:
    """What `write_bag` wrote."""

    path: Path
    messages: dict[str, int]  # per stream key
    duration: float  # s, timeline time covered by the written messages
    configurations_completed: int  # configurations whose dwell ended within that time
    tracker_samples: int
    lost_dropout: int
    lost_out_of_view: int
    spikes: int
    outlier_messages: int
    bytes: int = 0
    truncated: bool = False

    @property
    def total(self) -> int:
        return sum(self.messages.values())


def _payloads(streams: Mapping[str, StreamArrays], settings: StreamSettings, start_ns: int) -> list[np.ndarray]:
    """CDR messages of each stream in STREAMS order, (n, size) uint8; stamps get ``start_ns``."""
    return [encode_point_stamped_array(streams[k].stamp_ns + start_ns, settings.frame_id(k), streams[k].position)
            if settings.msgtype(k) == POINT_STAMPED else
            encode_pose_stamped_array(streams[k].stamp_ns + start_ns, settings.frame_id(k),
                                      streams[k].position, streams[k].quaternion) for k in STREAMS]


def serialize_streams(streams: Mapping[str, StreamArrays], settings: StreamSettings,
                      start_ns: int, plan: Plan | None = None) -> list[bytes]:
    """CDR payloads as one contiguous bytes object per stream in STREAMS order (each
    message is a fixed-size slice of it); stamps get ``start_ns`` added. With `plan`
    (``--tf``): the /tf TFMessages of `tf_tree` instead of PoseStamped."""
    if plan is not None:
        return [p.tobytes() for p in tf_payloads(plan, streams, settings, start_ns)]
    return [p.tobytes() for p in _payloads(streams, settings, start_ns)]


def write_bag(
    path: str | os.PathLike[str],
    settings: StreamSettings | Plan,
    storage: str | None = None,
    overwrite: bool = False,
    progress: Any = None,
    bulk: bool = True,
    tf: bool = False,
) -> tuple[Plan, BagSummary]:
    """Simulate and write the recording to ``path`` (``.mcap`` file, ``.db3`` file, or a
    rosbag2 directory), block by block so memory stays flat. ``progress(done, total)`` is
    called per block. Stops after ``settings.max_messages`` messages when set.
    ``bulk=False`` sends every message through rosbags' ``Writer.write`` (the reference
    path the fast `BagWriter.write_many` must reproduce byte for byte). ``tf``:
    the streams as robot_state_publisher-style trees on /tf and /tf_static (`tf_tree`)."""
    plan = settings if isinstance(settings, Plan) else make_plan(settings)
    s = plan.settings
    start_ns = int(round(s.start_time * 1e9))
    limit = s.max_messages
    rec = BagWriter(path, storage, overwrite=overwrite)
    if tf:
        # The static links once, first (1 ns before the first /tf), latched as tf2_ros'
        # static broadcaster offers them.
        rec.write(rec.connection("/tf_static", TF_MESSAGE, qos=_qos_static()), start_ns - 1,
                  static_message(s, start_ns))
        connections = [rec.connection("/tf", TF_MESSAGE)] * len(STREAMS)
        bulk = False  # three streams on one connection: message by message
    else:
        connections = [rec.connection(s.topics[k], s.msgtype(k)) for k in STREAMS]
    counts = np.zeros(len(STREAMS), dtype=np.int64)
    written = 0
    truncated = False
    last_true = 0.0
    totals = {"tracker_samples": 0, "lost_dropout": 0, "lost_out_of_view": 0, "spikes": 0, "outlier_messages": 0}
    # A tracker message published after the next block's start (time offset) is carried
    # over and merged with that block, so log times are written in order.
    carry: dict[str, StreamArrays] | None = None
    nblocks = math.ceil(plan.n / BLOCK_CONFIGS)
    try:
        for b, block in enumerate(iter_blocks(plan)):
            for key in totals:
                totals[key] += getattr(block, key)
            streams = block.streams
            if carry is not None:
                streams = {k: StreamArrays.concatenate([carry[k], streams[k]]) for k in STREAMS}
            last = b == nblocks - 1
            if last:
                emit, carry = streams, None
            else:
                nxt = to_ns(np.array([plan.seg_start[(b + 1) * BLOCK_CONFIGS]]))[0]
                emit = {k: _take(v, v.log_ns < nxt) for k, v in streams.items()}
                carry = {k: _take(v, v.log_ns >= nxt) for k, v in streams.items()}
            payloads = tf_payloads(plan, emit, s, start_ns) if tf else _payloads(emit, s, start_ns)
            log, sid, idx = merge_order(emit)
            if limit is not None and written + log.size > limit:
                truncated = True
                cut = limit - written
                log, sid, idx = log[:cut], sid[:cut], idx[:cut]
            rec.write_many(connections, log + start_ns, sid, idx, payloads, bulk=bulk)
            counts += np.bincount(sid, minlength=len(STREAMS))
            written += log.size
            if log.size:
                last_true = max(last_true, float(emit[STREAMS[int(sid[-1])]].true_time[int(idx[-1])]))
            if progress is not None:
                progress(b + 1, nblocks)
            if limit is not None and written >= limit:
                truncated = truncated or b < nblocks - 1
                break
        out = rec.close()
    except BaseException:
        rec.abort()
        raise
    duration = plan.duration if not truncated else last_true
    _, dwell_end = plan.dwell_window(np.arange(plan.n))
    summary = BagSummary(
        path=out, messages={k: int(c) for k, c in zip(STREAMS, counts)}, duration=float(duration),
        configurations_completed=int((dwell_end <= duration + 1e-9).sum()),
        bytes=_size(out), truncated=bool(truncated), **totals,
    )
    return plan, summary


def _take(v: StreamArrays, mask: np.ndarray) -> StreamArrays:
    return StreamArrays(v.stamp_ns[mask], v.log_ns[mask], v.position[mask], v.quaternion[mask], v.true_time[mask])


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size
