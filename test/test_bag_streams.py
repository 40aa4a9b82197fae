"""A stream the input makes unusable is named as the input's fault (exit 2), never as the
robots' motion: every message of a stream rejected (quaternions of norm 2 or 0, NaN, the
reason and count said), or streams whose clocks are an hour apart or whose stamps are
zero. Bags written by rosbags' Writer, run as a user runs `axbycz_offline`."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_bag
from test_bag import make_messages
from test_offline import error_line, run_cli


def _bag(tmp_path: Path, how: str) -> Path:
    msgs = []
    for key, stamp, log, frame, p, q in make_messages(900, seed=21):
        if key == "B":
            if how == "norm2":
                q = 2 * np.asarray(q)
            elif how == "norm0":
                q = np.zeros(4)
            elif how == "offset":
                stamp += 3600 * 10**9
            elif how == "zero":
                stamp = 0
        if key == "C" and how == "nan":
            p = np.array([np.nan, 0.0, 0.0])
        msgs.append((key, stamp, log, frame, p, q))
    return test_bag.write_rosbags(tmp_path / how, msgs, "mcap")


@pytest.mark.parametrize(("how", "pattern"), [
    ("norm2", r"every message of stream B tracker \(/tracker/marker_pose\) was rejected: 225 of 225 "
              r"\(quaternion norm far from 1 225\)"),
    ("norm0", r"every message of stream B tracker \(/tracker/marker_pose\) was rejected: 225 of 225 "
              r"\(quaternion norm far from 1 225\)"),
    ("nan", r"every message of stream C marker robot \(/marker_robot/flange_pose\) was rejected: 900 of 900 "
            r"\(values not finite or absurd 900\)"),
    ("offset", r"stream B tracker \(/tracker/marker_pose\) is stamped 3600\.0 s later than the others"),
    ("zero", r"stream B tracker \(/tracker/marker_pose\) has stamps near zero"),
])
def test_a_stream_the_input_makes_unusable_exits_2_naming_it(tmp_path, how, pattern):
    import re

    code, _, stderr = run_cli(_bag(tmp_path, how), "--quiet")
    line = error_line(stderr)
    assert code == 2, stderr
    assert re.search(pattern, line), line
    assert "the input, not the motion, is at fault" in line and "move the robots" not in line


def _info(*bags):
    code, stdout, stderr = run_cli("--info", *bags)
    assert "Traceback" not in stderr, stderr
    return code, stdout


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_info_on_a_damaged_bag_lists_what_can_be_read_and_says_what_could_not(tmp_path, storage):
    msgs = make_messages(3000, seed=22)
    bag = test_bag.write_rosbags(tmp_path / "calib", msgs, storage)
    f = next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    with open(f, "r+b") as fh:
        fh.truncate(f.stat().st_size * 3 // 4)
    code, out = _info(bag)
    assert code == 0, out
    import re

    counts = {m.group(1): int(m.group(2)) for m in re.finditer(r"^  (/\S+)\s+geometry_msgs/msg/PoseStamped\s+(\d+)",
                                                               out, re.M)}
    assert set(counts) == set(test_bag.TOPICS.values()), out
    assert len(msgs) // 2 < sum(counts.values()) < len(msgs), out
    assert re.search(r"^Could not be read: .*" + re.escape(f.name), out, re.M), out


def test_info_on_an_empty_bag_says_it_is_empty_and_exits_0(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(tmp_path / "empty", version=9, storage_plugin=StoragePlugin.MCAP):
        pass
    code, out = _info(tmp_path / "empty")
    assert code == 0 and "empty: 0 messages" in out and "Topics: none (the bag is empty)" in out, out


def test_info_names_a_file_the_metadata_does_not_list(tmp_path):
    bag = test_bag.write_rosbags(tmp_path / "calib", make_messages(300, seed=1), "mcap")
    other = test_bag.write_rosbags(tmp_path / "take2", make_messages(300, seed=2), "mcap")
    (bag / "take2.mcap").write_bytes(next(other.glob("*.mcap")).read_bytes())
    code, out = _info(bag)
    assert code == 0 and f"Not part of the recording (not in metadata.yaml, not read): {bag / 'take2.mcap'}" in out, out
    assert "calib: 675 messages" in out, out
