"""Which storage files a bag folder means, on bags written by rosbags' Writer: only the files
its metadata.yaml lists are read (another take copied into the folder is named, not
merged); a split bag with a missing or empty file is read where it can be, naming each
gap and the log time it covered; a split listed out of time order is replayed in time
order; metadata.yaml that disagrees with intact files is said, not called damage."""

from __future__ import annotations

import shutil
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_bag
from test_bag import POSE_STAMPED, TOPICS, expected_rows, make_messages, read_all

from axbycz_calib.io.cdr import encode_pose_stamped

_PLUGIN = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


def write_split(folder: Path, messages: Sequence[tuple], parts: int, storage: str = "mcap") -> Path:
    """A split rosbag2 bag as `ros2 bag record --max-bag-duration` leaves it: `parts` files,
    each written by rosbags' Writer, and one metadata.yaml listing them all (rosbags' own
    metadata of each part, merged as rosbag2 writes it)."""
    ts = test_bag._typestore()
    folder.mkdir()
    n = len(messages)
    docs = []
    for k in range(parts):
        part = folder.parent / f"{folder.name}.part{k}"
        with Writer(part, version=9, storage_plugin=_PLUGIN[storage]) as w:
            conns = {key: w.add_connection(topic, POSE_STAMPED, typestore=ts) for key, topic in TOPICS.items()}
            for key, stamp, log, frame, p, q in messages[k * n // parts : (k + 1) * n // parts]:
                w.write(conns[key], log, encode_pose_stamped(stamp // 10**9, stamp % 10**9, frame, p, q))
        docs.append(yaml.safe_load((part / "metadata.yaml").read_text())["rosbag2_bagfile_information"])
        for f in part.iterdir():
            if f.name != "metadata.yaml":
                shutil.move(f, folder / f"{folder.name}_{k}{f.suffix}")
        shutil.rmtree(part)
    merged = docs[0]
    merged["relative_file_paths"] = [f"{folder.name}_{k}{Path(d['relative_file_paths'][0]).suffix}"
                                     for k, d in enumerate(docs)]
    merged["files"] = [dict(d["files"][0], path=merged["relative_file_paths"][k]) for k, d in enumerate(docs)]
    merged["message_count"] = sum(d["message_count"] for d in docs)
    counts = {}
    for d in docs:
        for t in d["topics_with_message_count"]:
            counts[t["topic_metadata"]["name"]] = counts.get(t["topic_metadata"]["name"], 0) + t["message_count"]
    for t in merged["topics_with_message_count"]:
        t["message_count"] = counts[t["topic_metadata"]["name"]]
    start = min(d["starting_time"]["nanoseconds_since_epoch"] for d in docs)
    end = max(d["starting_time"]["nanoseconds_since_epoch"] + d["duration"]["nanoseconds"] for d in docs)
    merged["starting_time"] = {"nanoseconds_since_epoch": start}
    merged["duration"] = {"nanoseconds": end - start}
    (folder / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": merged}))
    return folder


@pytest.fixture(scope="module")
def msgs():
    return make_messages(1200, seed=11)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_file_the_metadata_does_not_list_is_named_and_not_read(tmp_path, msgs, storage):
    bag = test_bag.write_rosbags(tmp_path / "calib", msgs, storage)
    other = test_bag.write_rosbags(tmp_path / "take2", make_messages(1200, seed=12), storage)
    stray = next(p for p in other.iterdir() if p.suffix in (".mcap", ".db3"))
    shutil.copyfile(stray, bag / stray.name)
    rows, warnings = read_all(bag)
    assert rows == expected_rows(msgs)
    assert any(f"{stray.name} is not listed in its metadata.yaml: not part of this recording, not read" in w
               for w in warnings), warnings


def test_a_folder_without_metadata_still_reads_every_file_and_names_them(tmp_path, msgs):
    bag = write_split(tmp_path / "calib", msgs, 2)
    (bag / "metadata.yaml").unlink()
    rows, warnings = read_all(bag)
    assert rows == expected_rows(msgs)
    assert any("calib_0.mcap, calib_1.mcap directly" in w for w in warnings), warnings


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("gap", ["missing", "empty"])
def test_split_bag_with_a_missing_or_empty_file_reads_the_rest_and_names_the_gap(tmp_path, msgs, storage, gap):
    bag = write_split(tmp_path / "calib", msgs, 4, storage)
    doc = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    gone = bag / doc["relative_file_paths"][2]
    if gap == "missing":
        gone.unlink()
    else:
        gone.write_bytes(b"")
    warnings: list[str] = []
    from axbycz_calib.io.bag import PoseBagReader

    with PoseBagReader([bag], TOPICS, warn=warnings.append) as r:
        n = sum(1 for _ in r)
        r.check_complete()
    want = expected_rows(msgs)
    third = want[len(want) // 2 : len(want) * 3 // 4]
    assert n == len(want) - len(third)
    assert r.lost == len(third) and r.expected_total == len(want)
    kind = "missing" if gap == "missing" else "empty (0 bytes)"
    assert len(r.gaps) == 1 and r.gaps[0].startswith(f"{gone.name} ({kind}, log time "), r.gaps
    assert any(f"{gone.name} is {kind}" in w for w in warnings), warnings
    assert any(f"read {n} of the {len(want)} pose messages metadata.yaml lists: {len(third)} lost" in w
               and f"missing: {gone.name}" in w for w in warnings), warnings


def test_db3_split_listed_out_of_order_is_replayed_in_time_order(tmp_path, msgs):
    bag = write_split(tmp_path / "calib", msgs, 3, "sqlite3")
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    info = doc["rosbag2_bagfile_information"]
    info["relative_file_paths"] = info["relative_file_paths"][::-1]
    info["files"] = info["files"][::-1]
    meta.write_text(yaml.safe_dump(doc))
    rows, warnings = read_all(bag)
    assert rows == expected_rows(msgs)
    assert any("out of time order: they are merged by log time" in w for w in warnings), warnings


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("how", ["inflated counts", "wrong type"])
def test_metadata_that_disagrees_with_intact_files_is_said_and_the_files_trusted(tmp_path, msgs, storage, how):
    bag = test_bag.write_rosbags(tmp_path / "calib", msgs, storage)
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    for t in doc["rosbag2_bagfile_information"]["topics_with_message_count"]:
        if how == "inflated counts":
            t["message_count"] *= 2
        elif t["topic_metadata"]["name"] == TOPICS["B"]:
            t["topic_metadata"]["type"] = "geometry_msgs/msg/Point"
    meta.write_text(yaml.safe_dump(doc))
    from axbycz_calib.io.bag import PoseBagReader

    warnings: list[str] = []
    with PoseBagReader([bag], TOPICS, warn=warnings.append) as r:
        n = sum(1 for _ in r)
        r.check_complete()
    assert n == len(msgs) and r.lost == 0 and not r.damaged
    assert any("metadata.yaml disagrees with the bag's storage files" in w for w in warnings), warnings
    assert not any("lost" in w or "damaged" in w for w in warnings), warnings
