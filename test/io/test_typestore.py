"""The standard type hashes the struct codecs are checked against: rosbags' ROS 2 Jazzy
store's own, and a replay of a bag that carries its type definitions never builds that
store (about 0.1 s of a replay's start-up); a bag without definitions still reads (the
"empty schema text" and ROS 1 cases of test/test_bag_faults.py)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from rosbags.typesys import Stores, get_typestore

from axbycz_calib.io import cdr


def test_the_standard_hashes_are_the_jazzy_stores():
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    assert set(cdr._STANDARD_RIHS01) >= {*cdr.POSE_TYPES, cdr.POINT_STAMPED, cdr.TF_MESSAGE}
    for typ, digest in cdr._STANDARD_RIHS01.items():
        assert digest == jazzy.hash_rihs01(typ), typ
        assert cdr.standard_rihs01(typ) == digest
    assert cdr.standard_rihs01("std_msgs/msg/Header") == jazzy.hash_rihs01("std_msgs/msg/Header")
    with pytest.raises(KeyError):
        cdr.standard_rihs01("tf/msg/tfMessage")  # ROS 1's: no standard ROS 2 definition


_REPLAY = """
import sys
from pathlib import Path
from axbycz_calib.data.params import Settings
from axbycz_calib.io import cdr
from axbycz_calib.io.bag import PoseBagReader
with PoseBagReader([Path(sys.argv[1])], Settings.from_params({}).topics, poses=True) as r:
    n = sum(1 for _ in r)
print(n, cdr.typestore.cache_info().currsize)
"""


def test_a_replay_of_a_bag_with_its_definitions_does_not_build_the_jazzy_store(tmp_path):
    bag = tmp_path / "sim.mcap"
    subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--out", str(bag), "--configurations", "3",
                    "--seed", "2", "--quiet"], check=True, timeout=300)
    out = subprocess.run([sys.executable, "-c", _REPLAY, str(bag)], capture_output=True, text=True, check=True,
                         cwd=tmp_path, timeout=300).stdout.split()
    assert int(out[0]) > 1000 and out[1] == "0", out
