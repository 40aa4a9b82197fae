"""tf trees as real cells record them (test/panda_cell.py: two Panda arms through
robot_state_publisher and a tag detector, written by rosbags' writers) through
`axbycz_offline`: a ROS 1 .bag with '/' frames and tf/tfMessage gives the samples and the
answer of the same recording as a rosbag2 MCAP; a /tf_static edge republished with a new
value is said and the samples before it are left out; weak motion that does not converge
exits 3 and writes nothing."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from axbycz_calib.core.errors import DegenerateDataError
from axbycz_calib.core.lie import exp_so3, invert, log_so3, make_pose
from axbycz_calib.data.params import Settings, write_params_file
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.store import Sample, read_samples_file
from axbycz_calib.io import result as result_mod

sys.path.insert(0, str(Path(__file__).resolve().parent))
from panda_cell import READY, Cell, hand_pose, write_mcap, write_ros1_bag
from test_offline import error_line, run_cli


def _errors(res, cell: Cell) -> dict[str, tuple[float, float]]:
    """Per X, Y, Z: (rotation error deg, translation error mm) against the cell's truth."""
    out = {}
    for k in "XYZ":
        E = invert(getattr(cell, k)) @ res.transforms[k].matrix
        out[k] = (math.degrees(float(np.linalg.norm(log_so3(E[:3, :3])))), float(np.linalg.norm(E[:3, 3])) * 1e3)
    return out


def _run(tmp: Path, bag: Path, cell: Cell, *extra: str, name: str = "run"):
    params = tmp / f"{name}.yaml"
    write_params_file(params, cell.params())
    out, smp = tmp / f"{name}_result.yaml", tmp / f"{name}_samples.jsonl"
    rc, stdout, stderr = run_cli(bag, "--params", params, "-o", out, "--samples", smp, *extra)
    return rc, stdout, stderr, out, smp


def test_ros1_bag_with_slashes_and_tf_tfmessage_reads_as_its_rosbag2_twin(tmp_path):
    """The same cell as a ROS 1 .bag (tf/tfMessage, '/left_panda_link0' ...) and as an MCAP
    (tf2_msgs/msg/TFMessage, no '/'): every transform taken, the same poses, samples
    (bit for bit) and X, Y, Z; --info lists the ROS 1 type and the tree without '/'. (It was
    refused: "has type tf/msg/tfMessage, expected tf2_msgs/msg/TFMessage"; and with the
    type accepted, the '/' frames made no pose at all.)"""
    cell = Cell()
    ros1 = write_ros1_bag(tmp_path / "cell.bag", Cell(slash="/"))
    ros2 = write_mcap(tmp_path / "cell_mcap", cell)
    rc, out1, err1, res1, smp1 = _run(tmp_path, ros1, cell, name="ros1")
    assert rc == 0, err1
    rc, out2, err2, res2, smp2 = _run(tmp_path, ros2, cell, name="ros2")
    assert rc == 0, err2
    tf1 = next(ln for ln in out1.splitlines() if ln.startswith("tf: "))
    tf2 = next(ln for ln in out2.splitlines() if ln.startswith("tf: "))
    print(tf1, "|", tf2)
    # 7 joints x 2 arms x 1470 ticks + 882 tag poses + 4 static links, all taken
    assert "21466 transforms" in tf1 and "poses made A 1470, B 882, C 1470; refused: none" in tf1
    assert "21466 with a leading '/' stripped" in tf1 and "stripped" not in tf2
    warned = [ln for ln in err1.splitlines() if "leading '/'" in ln]
    assert len(warned) == 1 and "stripped, as tf2 does" in warned[0]
    a, b = read_samples_file(smp1), read_samples_file(smp2)
    assert len(a.A) == len(b.A) >= 12
    np.testing.assert_array_equal(a.stamps, b.stamps)
    for k in "ABC":
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    r1, r2 = result_mod.read_result(res1), result_mod.read_result(res2)
    for k in "XYZ":
        assert np.array_equal(r1.transforms[k].matrix, r2.transforms[k].matrix), k
    err = _errors(r1, cell)
    print("X, Y, Z errors (deg, mm):", err)
    assert all(e[0] < 0.05 and e[1] < 1.0 for e in err.values()), err
    rc, info, stderr = run_cli("--info", ros1)
    assert rc == 0, stderr
    assert any(ln.strip().startswith("/tf ") and "tf/msg/tfMessage" in ln for ln in info.splitlines())
    assert "  left_panda_link0 -> left_panda_link1  (dynamic, 1470, 50.0 Hz)" in info
    assert "/left_panda" not in info


def test_a_detector_batching_two_detections_per_message_loses_none(tmp_path):
    """The tag detector sends its 882 detections two per /tf message (each its own stamp):
    all 882 become B poses (441 did: only the last of each message), and the samples are
    those of the same detections sent one per message."""
    cell = Cell()
    one = write_mcap(tmp_path / "single", cell)
    two = write_mcap(tmp_path / "batched", Cell(tag_batch=2))
    rc, out1, err1, _, smp1 = _run(tmp_path, one, cell, name="single")
    assert rc == 0, err1
    rc, out2, err2, _, smp2 = _run(tmp_path, two, cell, name="batched")
    assert rc == 0, err2
    tf2 = next(ln for ln in out2.splitlines() if ln.startswith("tf: "))
    print(tf2)
    assert "21466 transforms" in tf2 and "poses made A 1470, B 882, C 1470; refused: none" in tf2
    a, b = read_samples_file(smp1), read_samples_file(smp2)
    assert len(a.A) >= 12
    np.testing.assert_array_equal(a.stamps, b.stamps)
    for k in "ABC":
        assert np.array_equal(getattr(a, k), getattr(b, k)), k


def test_a_static_edge_republished_mid_recording_is_said_and_not_mixed(tmp_path):
    """The left hand's fixed link published 158 mm / 4.7 deg off, then republished right
    half-way (a corrected URDF): one warning naming the edge, both values and the time;
    the samples before it are left out, said with their count, and Y is right (mixed, it
    was off by the offset's order, without a word)."""
    cell = Cell(configurations=24, republish=(21.0, (0.0, 0.158, 0.0, 4.7)))
    bag = write_mcap(tmp_path / "republished", cell)
    rc, out, err, res, _ = _run(tmp_path, bag, cell)
    assert rc == 0, err
    said = [ln for ln in err.splitlines() if "republished with a new value" in ln]
    assert len(said) == 1, err
    assert said[0].startswith("axbycz_offline: warning: /tf_static 'left_panda_link8' -> 'left_panda_hand' "
                              "republished with a new value at t = 1700000021.")
    print(said[0])
    assert "was [111.7, 111.7, 0.0] mm" in said[0] and "now [0.0, 0.0, 0.0] mm" in said[0]
    assert "(4.7 deg and 158 mm apart)" in said[0]
    split = [ln for ln in err.splitlines() if "are before it (the old value) and are left out" in ln]
    assert len(split) == 1, err
    n_all = int(split[0].split(" of the ")[1].split(" samples")[0])
    n_after = int(split[0].rsplit("solving with the ", 1)[1].split(" after")[0])
    assert 10 <= n_after < n_all
    r = result_mod.read_result(res)
    assert r.samples_used == n_after
    err_xyz = _errors(r, cell)
    print(f"samples {n_all}, used {n_after}; X, Y, Z errors (deg, mm):", err_xyz)
    assert err_xyz["Y"][0] < 0.1 and err_xyz["Y"][1] < 2.0, err_xyz


def test_weak_motion_that_does_not_converge_exits_3_and_writes_nothing(tmp_path):
    """A Panda cell whose joints move 0.3 deg between configurations, seen by a noisy tag
    detector (0.5 deg, 2 mm): the joint refinement stops after 50 iterations without
    converging. Exit 3 with the advice on the motion, no result, no ready-to-paste
    transforms (it exited 0, said "NOT converged" and wrote them)."""
    cell = Cell(configurations=10, amplitude_deg=0.3, noise_rot_deg=0.5, noise_trans_mm=2.0, seed=0)
    bag = write_mcap(tmp_path / "weak", cell)
    rc, out, err, res, smp = _run(tmp_path, bag, cell, "--set", "min_rotation_deg=0.2", "--set",
                                  "min_translation_mm=1", "--set", "still_rot_deg_s=20", "--set",
                                  "still_trans_mm_s=100", "--report", str(tmp_path / "weak.png"),
                                  "--tf-bag", str(tmp_path / "weak_tf.mcap"))
    assert rc == 3, (rc, out, err)
    line = error_line(err)
    assert "the joint refinement did not converge (50 iterations" in line
    assert line.endswith("move both robots to orientations differing by tens of degrees about different axes, "
                         "then solve again (the samples so far are kept)")
    assert not res.exists() and not (tmp_path / "weak.png").exists() and not (tmp_path / "weak_tf.mcap").exists()
    assert "static_transform_publisher" not in out and "NOT converged" not in out
    assert len(read_samples_file(smp).A) >= 10  # the samples stay


def test_the_node_and_offline_share_the_rule():
    """Pipeline.solve itself refuses the unconverged solve (the node's ~/calibrate answers
    with that error and publishes nothing): the samples stay."""
    cell = Cell()
    rng = np.random.default_rng(0)
    m = 20
    qa = READY + rng.uniform(-1, 1, (m, 7)) * np.radians(0.5)
    qc = READY + rng.uniform(-1, 1, (m, 7)) * np.radians(0.5)
    A, C = hand_pose(qa), hand_pose(qc)
    B = invert(cell.X) @ invert(A) @ cell.Y @ C @ cell.Z
    B = make_pose(B[:, :3, :3] @ exp_so3(rng.normal(0, np.radians(0.5), (m, 3))),
                  B[:, :3, 3] + rng.normal(0, 2e-3, (m, 3)))
    pipe = Pipeline(Settings.from_params({"samples_file": ""}))
    for i in range(m):
        pipe.add_sample(Sample(float(i), A[i], B[i], C[i]))
    with pytest.raises(DegenerateDataError, match="did not converge") as exc:
        pipe.solve()
    assert "tens of degrees" in exc.value.advice
    assert len(pipe) == m


def test_a_10_hz_tree_calibrates_by_default_and_a_gap_set_too_small_is_named(tmp_path):
    """robot_state_publisher at 10 Hz (its default publish_frequency in older setups) and a
    30 Hz tag: with max_interpolation_gap unset the gap follows the measured rate and the
    triplets form; set to 0.05 s, the warning names the stream and its measured rate, and
    the error says so instead of advising to hold the robots still (0 of 879 triplets formed,
    "hold both still")."""
    cell = Cell(robot_rate=10.0)
    bag = write_mcap(tmp_path / "tenhz", cell)
    rc, out, err, res, _ = _run(tmp_path, bag, cell)
    assert rc == 0, err
    formed = next(ln for ln in out.splitlines() if ln.startswith("Triplets:"))
    print(formed)
    n_ok, n_drop = int(formed.split()[1]), int(formed.split(", ")[1].split()[0])
    assert n_ok >= 0.98 * (n_ok + n_drop)
    e = _errors(result_mod.read_result(res), cell)
    assert all(v[0] < 0.1 and v[1] < 1.0 for v in e.values()), e
    rc, out, err, _, _ = _run(tmp_path, bag, cell, "--set", "max_interpolation_gap=0.05", name="small")
    assert rc == 3
    warned = [ln for ln in err.splitlines() if "is too small for stream" in ln]
    assert warned[0] == ("axbycz_offline: warning: max_interpolation_gap 0.05 s is too small for stream A: its poses "
                         "are 0.100 s apart (10.0 Hz measured), so the triplets between two of them are dropped "
                         "(1 so far); set max_interpolation_gap to 0 (from the measured rate) or at least 0.15 s")
    line = error_line(err)
    assert "max_interpolation_gap 0.05 s is too small for stream A" in line and "hold both still" not in line


def test_a_late_tf_static_is_said_as_late_with_the_poses_it_cost(tmp_path):
    """The fixed links come on /tf_static 10 s after the first /tf (a static broadcaster
    started after the recorder): the replay says, per arm, which edges came late, when, and
    that 250 of the chain's 500 stamps before them made no pose (they waited WAIT = 5 s);
    nothing says "never appeared" (it did, twice, and the run exited 0). Fixed links that
    never come are said as never appeared, once, at the end."""
    cell = Cell()
    late = write_mcap(tmp_path / "late", Cell(static_at=10.0))
    rc, out, err, _, _ = _run(tmp_path, late, cell, name="late")
    assert rc == 0, err
    assert "never appeared" not in err, err
    said = [ln for ln in err.splitlines() if "came late" in ln]
    print("\n".join(said))
    assert len(said) == 2, err
    for key, arm, first in (("A", "left", "1700000000.000"), ("C", "right", "1700000000.001")):
        line = next(ln for ln in said if ln.startswith(f"axbycz_offline: warning: stream {key}: "))
        assert line == (f"axbycz_offline: warning: stream {key}: '{arm}_panda_link0' -> '{arm}_panda_hand' (9 edges, "
                        f"7 dynamic) could not be looked up from t = {first} s until /tf_static '{arm}_panda_link7' "
                        f"-> '{arm}_panda_link8', /tf_static '{arm}_panda_link8' -> '{arm}_panda_hand' came late, "
                        "at t = 1700000009.983 s (10.0 s later; the newest /tf stamp then): 250 of the chain's 500 "
                        "stamps before it made no pose (they waited 5 s at most), the 250 held since "
                        f"t = 1700000005.{first[-3:]} s are looked up now")
    tf = next(ln for ln in out.splitlines() if ln.startswith("tf: "))
    assert "poses made A 1220, B 882, C 1220" in tf
    # fixed links that truly never come: said as never appeared, once, at the end (exit 2)
    never = write_mcap(tmp_path / "never", Cell(static_at=None))
    rc, _, err, _, _ = _run(tmp_path, never, cell, name="never")
    assert rc == 2
    assert "'left_panda_hand' never appeared" in error_line(err) and err.count("never appeared") == 1, err
    assert "came late" not in err
