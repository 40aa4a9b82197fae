"""`axbycz_offline --info BAG` and the replay's inputs per source.

Owns: which topics the replay reads for the settings (`replay_topics`: each "topic"
stream's pose topic with its pinned type, plus /tf and /tf_static when a stream's source is
"tf"), and the listing of a bag for a user choosing the A, B and C frames (`info_lines`):
every topic with its type, message count and rate, and the tf tree found on /tf and
/tf_static (parent -> child, static or dynamic, rate), read through the one tf buffer
(`data.tfbuffer`), so the tree listed is the tree the replay sees.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from axbycz_calib.data.tfbuffer import TfBuffer
from axbycz_calib.io.bag import PoseBagReader
from axbycz_calib.io.bag_files import Db3Recovery, one_line, storage_files, unlisted_files
from axbycz_calib.io.bag_stream import BagSummary
from axbycz_calib.io.mcap_read import McapFile

__all__ = ["replay_topics", "feeder", "info_lines", "TF_KEYS"]

TF_KEYS = {"tf": "/tf", "tf_static": "/tf_static"}
_LABELS = {"A": "sensor_robot_pose_topic", "B": "tracker_pose_topic", "C": "marker_robot_pose_topic",
           "tf": "a stream's source is tf", "tf_static": "a stream's source is tf"}


def replay_topics(settings: Any) -> tuple[dict[str, str], dict[str, str], dict[str, str], list[str]]:
    """(key -> topic, key -> pinned msg type, key -> label, optional keys) for the reader."""
    topics = {k: t for k, t in settings.topics.items() if settings.sources[k] == "topic"}
    types = {k: settings.msg_types[k] for k in topics}
    optional: list[str] = []
    if settings.tf_chains:
        topics.update(TF_KEYS)
        optional.append("tf_static")  # a tree may have no static edge
    return topics, types, {k: _LABELS[k] for k in topics}, optional


def feeder(pipeline: Any, topics: Any) -> Callable[[str, Any], None]:
    """What takes the reader's (key, item) for `pipeline`: /tf and /tf_static to its tf
    streams (`Pipeline.add_tf`), a pose to `Pipeline.add_pose` (as the node's subscriptions do)."""
    add_pose, add_tf = pipeline.add_pose, pipeline.add_tf
    if "tf" not in topics:
        return add_pose  # type: ignore[no-any-return]

    def mixed(key: str, item: Any) -> None:
        if key == "tf":
            add_tf(item)
        elif key == "tf_static":
            add_tf(item, True)
        else:
            add_pose(key, item)

    return mixed


def _rate(count: int, span_ns: int | None) -> str:
    if not span_ns or count < 2:
        return "-"
    return f"{(count - 1) / (span_ns * 1e-9):.1f} Hz"


def _readable(summary: BagSummary, topics: dict[str, tuple[str, int]], span: list[int],
              problems: list[str]) -> None:
    """What a damaged source (no usable index) holds, counted by reading what is intact:
    its topics into ``topics``, its log-time range into ``span``, its damage into ``problems``."""
    def add(topic: str, typ: str, t_ns: int) -> None:
        topics[topic] = (typ, topics.get(topic, (typ, 0))[1] + 1)
        span[0], span[1] = min(span[0], t_ns), max(span[1], t_ns)

    for f in storage_files(summary.source or summary.path):
        if f.suffix == ".mcap":
            m = McapFile(f)
            for topic, t_ns, _ in m.messages(lambda topic, typ: True):
                add(topic, dict(m.channels.values()).get(topic, "unknown type"), t_ns)
            problems += [f"{f}: byte {loss.offset} of {m.size}: {loss.reason}" for loss in m.losses]
        else:
            rec = Db3Recovery(f)
            types = dict(rec.db.topics.values())
            for topic, t_ns, _ in rec.messages(lambda name, typ: True):
                add(topic, types.get(topic, "unknown type"), t_ns)
            why = f"stopped at {one_line(rec.error)}" if rec.error is not None else "cut short or corrupted"
            problems.append(f"{f}: damaged sqlite file ({why}): only its intact rows are counted above, "
                            f"from its {rec.db.pages} whole pages of {rec.db.page_size} bytes")


def info_lines(bags: Sequence[str], warn: Callable[[str], None]) -> list[str]:
    """The listing of `axbycz_offline --info`: topics, then the tf tree. A damaged source is
    listed from what of it can be read, with what could not; an empty bag as empty."""
    reader = PoseBagReader(bags, TF_KEYS, optional=list(TF_KEYS), warn=warn, poses=True, census=True)
    lines: list[str] = []
    with reader:
        topics: dict[str, tuple[str, int]] = {}
        starts = [b.start_ns for b in reader.bags if b.start_ns is not None]
        ends = [b.end_ns for b in reader.bags if b.end_ns is not None]
        problems: list[str] = []
        for b in reader.bags:
            if b.recovering:
                found = [2**63, -(2**63)]
                _readable(b, topics, found, problems)
                if found[0] <= found[1]:
                    starts.append(found[0])
                    ends.append(found[1])
                continue
            for name, (typ, n) in b.topics.items():
                old = topics.get(name, (typ, 0))
                topics[name] = (typ, old[1] + n)
        span = (max(ends) - min(starts)) if starts and ends else None
        where = ", ".join(str(p) for p in reader.paths)
        lines.append(f"{where}: {sum(n for _, n in topics.values())} messages"
                     + (f" over {span * 1e-9:.1f} s" if span else "")
                     + (" readable (damaged: see below)" if problems else ""))
        lines += [f"Not part of the recording (not in metadata.yaml, not read): {p}"
                  for b in reader.bags if b.path.is_dir() for p in unlisted_files(b.path)]
        lines += [f"Missing from the recording: {g}" for g in reader.gaps]
        lines.append("Topics (type, messages, rate):" if topics else "Topics: none (the bag is empty)")
        width = max((len(n) for n in topics), default=0)
        for name, (typ, n) in sorted(topics.items()):
            lines.append(f"  {name:<{width}}  {typ}  {n}  {_rate(n, span)}")
        buf = TfBuffer(horizon=1.0)
        for key, item, _ in reader:
            static = key == "tf_static"
            for stamp, parent, child, *pose in item:
                buf.add(parent, child, stamp, pose, static, TF_KEYS[key])
    lines += [f"Could not be read: {p}" for p in problems]
    edges = buf.edges()
    if not edges:
        lines.append("tf tree: no /tf or /tf_static transforms in the bag")
        return lines
    lines.append("tf tree (parent -> child, kind, transforms, rate):")
    children: dict[str, list[tuple[Any, ...]]] = {}
    for e in edges:
        children.setdefault(e[0], []).append(e)
    roots = sorted({p for p, *_ in edges} - {c for _, c, *_ in edges})

    def walk(frame: str, depth: int) -> None:
        for parent, child, static, n, rate in children.get(frame, []):
            kind = "static" if static else "dynamic"
            hz = "" if static or rate is None else f", {rate:.1f} Hz"
            lines.append(f"  {'  ' * depth}{parent} -> {child}  ({kind}, {n}{hz})")
            walk(child, depth + 1)

    for r in roots:
        walk(r, 0)
    refused = {k: v for k, v in buf.refused.items() if v}
    if refused:
        lines.append("tf refused: " + ", ".join(f"{k} {v}" for k, v in refused.items()))
    lines.append("Pick A, B, C: <stream>_source: tf with <stream>_tf_parent / <stream>_tf_child "
                 "(sensor_robot, tracker, marker_robot); the lookup goes over as many hops as it takes")
    return lines
