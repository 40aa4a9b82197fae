"""The one rosbag2 writer: every bag this package writes goes through `BagWriter` (rosbags).

Owns: where a bag goes (a single ``.mcap`` / ``.db3`` file, or a rosbag2 folder), written
under a temporary name and renamed into place on close, so an output that exists is
complete (`abort` removes the partial output); connections and messages (raw CDR bytes,
PoseStamped values through the `cdr` encoder, or rosbags message objects); the bulk path
`BagWriter.write_many` the simulator uses; and `write_tf_static`, the calibrated X, Y, Z
as one /tf_static message in an MCAP file.

Fast path: with rosbags' uncompressed MCAP storage, `write_many` builds the message records
with numpy and appends them to rosbags' pending chunk exactly as ``Writer.write`` would one
by one, and closes chunks with a numpy-built message index (`_fast_close_chunk`) -- same
bytes, same chunk boundaries, same indexes (a test compares the files). That patches
private rosbags internals, so it runs only on the rosbags version it was written against
(`FAST_PATH_ROSBAGS`); on any other version every message goes through the public
``Writer.write`` (a test forces that and checks the bag reads back the same).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import types
from collections import defaultdict
from collections.abc import Iterable, Sequence
from importlib.metadata import version
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode

from axbycz_calib.core.errors import InputError
from axbycz_calib.core.lie import pq_from_pose
from axbycz_calib.io.cdr import POSE_STAMPED, TF_MESSAGE, encode_pose_stamped, typestore

try:  # rosbags' private MCAP writer internals, for the fast path only
    from rosbags.rosbag2.storage_mcap import (
        McapWriter,
        PendingChunk,
        write_record,
        write_string,
        write_uint16,
        write_uint32,
        write_uint64,
    )
except ImportError:  # pragma: no cover - another rosbags layout: the fast path is off
    McapWriter = None  # type: ignore[misc,assignment]

__all__ = [
    "FAST_PATH_ROSBAGS",
    "ROSBAGS_VERSION",
    "TF_MESSAGE",
    "BagWriter",
    "storage_for",
    "write_tf_static",
]

#: The rosbags release whose private MCAP writer the fast path reproduces byte for byte.
FAST_PATH_ROSBAGS = "0.11.9"
#: The installed rosbags release (the fast path runs only when it is FAST_PATH_ROSBAGS).
ROSBAGS_VERSION = version("rosbags")
_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}
_PLUGIN = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
#: rosbags closes an MCAP chunk once it grows past this many bytes.
_CHUNK_LIMIT = 2**20


def storage_for(path: Path, storage: str | None) -> tuple[str, bool]:
    """(storage plugin name, single_file) from the output path: ``NAME.mcap`` / ``NAME.db3``
    is one file, anything else a rosbag2 folder (MCAP unless ``storage`` says sqlite3)."""
    suffix = path.suffix.lower()
    if storage is None:
        storage = "sqlite3" if suffix == ".db3" else "mcap"
    if storage not in _SUFFIX:
        raise InputError(f"storage {storage!r}: use mcap or sqlite3")
    single = suffix in (".mcap", ".db3")
    if single and suffix != _SUFFIX[storage]:
        raise InputError(f"{path}: a {storage} bag file must end in {_SUFFIX[storage]}")
    return storage, single


class BagWriter:
    """A rosbag2 bag being written (rosbags), to a single ``.mcap`` / ``.db3`` file or a bag
    folder; see the module docstring. Usable as a context manager (closes, or aborts when
    the block raises). ``single_file=True`` writes one file whatever the suffix."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        storage: str | None = None,
        *,
        overwrite: bool = False,
        single_file: bool | None = None,
    ) -> None:
        self.path = Path(path)
        if single_file:
            storage = storage or "mcap"
            if storage not in _SUFFIX:
                raise InputError(f"storage {storage!r}: use mcap or sqlite3")
            self.storage, self.single = storage, True
        else:
            self.storage, self.single = storage_for(self.path, storage)
        if self.single and self.path.is_dir():  # never replace a folder by a file
            raise InputError(f"{self.path}: is a folder, expected a file name ending in {_SUFFIX[self.storage]}")
        if self.path.exists() and not overwrite:
            raise InputError(f"{self.path}: exists already (use --force to overwrite)")
        self.overwrite = overwrite
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmpdir = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        self.bagdir = self.tmpdir / (self.path.stem if self.single else self.path.name)
        self._writer = Writer(self.bagdir, version=9, storage_plugin=_PLUGIN[self.storage])
        self._store = typestore()
        self._conns: dict[str, Any] = {}
        self._closed = False
        try:
            self._writer.open()
        except BaseException:
            shutil.rmtree(self.tmpdir, ignore_errors=True)
            raise

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # -- connections and single messages -------------------------------------------------
    def connection(self, topic: str, msgtype: str = POSE_STAMPED, qos: list[Any] | None = None) -> Any:
        """The connection of ``topic`` (created on first use, with offered QoS ``qos``)."""
        if topic not in self._conns:
            if qos is None:
                self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self._store)
            else:
                self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self._store,
                                                                 offered_qos_profiles=qos)
        return self._conns[topic]

    def write(self, connection: Any, log_time_ns: int, raw: bytes | memoryview) -> None:
        """One message's CDR bytes on a connection, at log time ``log_time_ns``."""
        self._writer.write(connection, log_time_ns, raw)

    def add(
        self,
        topic: str,
        stamp_ns: int,
        frame_id: str,
        position: Sequence[float],
        quaternion: Sequence[float],
        log_time_ns: int | None = None,
    ) -> None:
        """One PoseStamped from its values (log time = stamp unless given)."""
        raw = encode_pose_stamped(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000, frame_id, position, quaternion)
        self._writer.write(self.connection(topic), stamp_ns if log_time_ns is None else log_time_ns, raw)

    def add_raw(self, topic: str, msgtype: str, log_time_ns: int, raw: bytes) -> None:
        self._writer.write(self.connection(topic, msgtype), log_time_ns, raw)

    def add_message(self, topic: str, msgtype: str, log_time_ns: int, msg: Any) -> None:
        """A rosbags message object, serialized by rosbags."""
        self.add_raw(topic, msgtype, log_time_ns, self._store.serialize_cdr(msg, msgtype))

    # -- bulk ------------------------------------------------------------------------------
    @property
    def fast(self) -> bool:
        """Whether `write_many` takes the fast path (see the module docstring)."""
        return self._fast_storage() is not None

    def _fast_storage(self) -> Any:
        """rosbags' MCAP storage writer when the fast path applies to it, else None."""
        if ROSBAGS_VERSION != FAST_PATH_ROSBAGS or McapWriter is None:
            return None
        storage = self._writer.storage
        if not isinstance(storage, McapWriter) or self._writer.compression_mode != CompressionMode.NONE:
            return None
        if storage.compression != "":
            return None
        if not getattr(storage, "_axbycz_fast_close", False):
            # Only with the rosbags version checked above (FAST_PATH_ROSBAGS).
            setattr(storage, "close_chunk", types.MethodType(_fast_close_chunk, storage))  # noqa: B010
            setattr(storage, "_axbycz_fast_close", True)  # noqa: B010
        return storage

    def write_many(
        self,
        connections: Sequence[Any],
        log_ns: np.ndarray,
        sid: np.ndarray,
        idx: np.ndarray,
        payloads: Sequence[np.ndarray],
        bulk: bool = True,
    ) -> None:
        """Write messages in the given order: message i has log time ``log_ns[i]`` (ns), goes
        on ``connections[sid[i]]`` and is row ``idx[i]`` of ``payloads[sid[i]]`` (an (n, size)
        uint8 array of CDR messages). The fast path when it applies (and ``bulk``), else
        one ``Writer.write`` per message -- the same file either way."""
        storage = self._fast_storage() if bulk else None
        if storage is None:
            rows = [p.tobytes() for p in payloads]
            sizes = [p.shape[1] for p in payloads]
            write = self._writer.write
            for ln, si, ix in zip(log_ns.tolist(), sid.tolist(), idx.tolist()):
                sz = sizes[si]
                write(connections[si], ln, rows[si][ix * sz : (ix + 1) * sz])
            return
        writer = self._writer
        n = int(log_ns.size)
        cids = [c.id for c in connections]
        L = np.array([p.shape[1] for p in payloads], dtype=np.int64)
        R = 31 + L  # opcode 1 + length 8 + channel 2 + sequence 4 + log time 8 + publish time 8
        i = 0
        while i < n:
            chunk = storage.chunk
            pos0 = chunk.bio.tell()
            sizes = R[sid[i:]]
            ends = pos0 + np.cumsum(sizes)
            k = int(np.searchsorted(ends, _CHUNK_LIMIT, side="right"))  # first message ending past the limit
            take = min(k + 1, n - i)
            psid, pidx, plog = sid[i : i + take], idx[i : i + take], log_ns[i : i + take]
            offs = pos0 + np.concatenate([[0], np.cumsum(sizes[:take])[:-1]])
            buf = np.empty(int(ends[take - 1] - pos0), dtype=np.uint8)
            # Connections in order of first appearance: chunk.msgs (a dict) then lists
            # channels in the order Writer.write would have created them.
            present, first = np.unique(psid, return_index=True)
            for s_ in present[np.argsort(first)].tolist():
                m = psid == s_
                cnt = int(m.sum())
                if not cnt:
                    continue
                rs = int(R[s_])
                rec = np.empty((cnt, rs), dtype=np.uint8)
                rec[:, 0] = 0x05
                rec[:, 1:9] = np.frombuffer(np.array([rs - 9], "<u8").tobytes(), np.uint8)
                rec[:, 9:11] = np.frombuffer(np.array([cids[s_]], "<u2").tobytes(), np.uint8)
                rec[:, 11:15] = 0
                tsb = np.ascontiguousarray(plog[m], dtype="<u8").view(np.uint8).reshape(cnt, 8)
                rec[:, 15:23] = tsb
                rec[:, 23:31] = tsb
                rec[:, 31:] = payloads[s_][pidx[m]]
                buf[(offs[m] - pos0)[:, None] + np.arange(rs)] = rec
                chunk.msgs[cids[s_]].extend(zip(plog[m].tolist(), offs[m].tolist()))
                storage.channel_stats[cids[s_]] += cnt
                writer.counts[cids[s_]] += cnt
            chunk.bio.write(buf.data)
            lo, hi = int(plog.min()), int(plog.max())
            chunk.message_start_time = min(chunk.message_start_time, lo)
            chunk.message_end_time = max(chunk.message_end_time, hi)
            storage.message_start_time = min(storage.message_start_time, lo)
            storage.message_end_time = max(storage.message_end_time, hi)
            writer.min_timestamp = min(writer.min_timestamp, lo)
            writer.max_timestamp = max(writer.max_timestamp, hi)
            if chunk.bio.tell() > _CHUNK_LIMIT:
                storage.close_chunk()
            i += take

    # -- finish ----------------------------------------------------------------------------
    def close(self) -> Path:
        """Finish the bag and move it to its final name; returns that path."""
        if self._closed:
            return self.path
        self._writer.close()
        self._closed = True
        if self.single:
            src = next(p for p in self.bagdir.iterdir() if p.suffix == _SUFFIX[self.storage])
        else:
            src = self.bagdir
        if self.path.is_dir() and self.overwrite and not self.single:
            shutil.rmtree(self.path)
        elif self.path.exists() and self.overwrite and not self.single:
            self.path.unlink()
        os.replace(src, self.path)  # a file replaces a file atomically
        shutil.rmtree(self.tmpdir, ignore_errors=True)
        return self.path

    def close_or_abort(self) -> None:
        """The end of a recording cut short (interrupted, or failed mid-way): finish the bag,
        which keeps what was written (a valid bag), or, when even that fails, `abort`."""
        try:
            self.close()
        except Exception:
            self.abort()

    def abort(self) -> None:
        """Stop writing and remove the partial output."""
        if not self._closed:
            self._closed = True
            with contextlib.suppress(Exception):  # removing the partial output is all that matters
                self._writer.close()
        shutil.rmtree(self.tmpdir, ignore_errors=True)


def _fast_close_chunk(self: Any) -> None:
    """rosbags' ``McapWriter.close_chunk`` (uncompressed) with the message index records
    built by numpy instead of two ``write_uint64`` calls per message; same bytes."""
    chunk = self.chunk
    rec = BytesIO()
    write_uint64(rec, chunk.message_start_time)
    write_uint64(rec, chunk.message_end_time)
    write_uint64(rec, chunk.bio.tell())
    write_uint32(rec, 0)
    compressed = self.compressor(chunk.bio.getvalue())
    write_string(rec, self.compression)
    write_uint64(rec, len(compressed))
    rec.write(compressed)
    chunk_start = self.bio.tell()
    write_record(self.bio, 0x06, rec)
    chunk_end = self.bio.tell()
    offsets: list[tuple[int, int]] = []
    for cid, msgs in chunk.msgs.items():
        offsets.append((cid, self.bio.tell()))
        rec = BytesIO()
        write_uint16(rec, cid)
        write_uint32(rec, len(msgs) * 16)
        rec.write(np.asarray(msgs, dtype="<u8").reshape(-1, 2).tobytes())
        write_record(self.bio, 0x07, rec)
    rec = BytesIO()
    write_uint64(rec, chunk.message_start_time)
    write_uint64(rec, chunk.message_end_time)
    write_uint64(rec, chunk_start)
    write_uint64(rec, chunk_end - chunk_start)
    write_uint32(rec, len(offsets) * 10)
    for cid, offset in offsets:
        write_uint16(rec, cid)
        write_uint64(rec, offset)
    write_uint64(rec, self.bio.tell() - chunk_end)
    write_string(rec, self.compression)
    write_uint64(rec, len(compressed))
    write_uint64(rec, chunk.bio.tell())
    self.chunks.append(rec)
    self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


# ---------------------------------------------------------------------------------------
# /tf_static


def _qos_static() -> list[Any]:
    """QoS tf2_ros' StaticTransformBroadcaster offers: reliable, transient local, depth 1."""
    infinite = QosTime(sec=9223372036, nsec=854775807)
    return [
        Qos(
            history=QosHistory.KEEP_LAST,
            depth=1,
            reliability=QosReliability.RELIABLE,
            durability=QosDurability.TRANSIENT_LOCAL,
            deadline=infinite,
            lifespan=infinite,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=infinite,
            avoid_ros_namespace_conventions=False,
        )
    ]


def write_tf_static(
    path: str | os.PathLike[str],
    transforms: Iterable[Any],
    stamp_ns: int,
) -> Path:
    """Write one /tf_static tf2_msgs/msg/TFMessage holding ``transforms`` as a bare MCAP file.

    ``transforms`` are result.TransformRecord-like (``parent``, ``child``, ``matrix``); the
    message is stamped (header and log time) at ``stamp_ns`` — the start of the replayed
    bag — so that played beside it the frames exist from its first message on. An
    existing file is replaced.
    """
    store = typestore()
    T = store.types
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    items = []
    for rec in transforms:
        p, q = rec.pose_pq() if hasattr(rec, "pose_pq") else pq_from_pose(rec.matrix)
        items.append(
            T["geometry_msgs/msg/TransformStamped"](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                    frame_id=rec.parent,
                ),
                child_frame_id=rec.child,
                transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
                    rotation=T["geometry_msgs/msg/Quaternion"](
                        x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
                    ),
                ),
            )
        )
    msg = T[TF_MESSAGE](transforms=items)
    with BagWriter(path, "mcap", overwrite=True, single_file=True) as writer:
        writer.connection("/tf_static", TF_MESSAGE, qos=_qos_static())
        writer.add_message("/tf_static", TF_MESSAGE, int(stamp_ns), msg)
    return writer.path
