"""Candidate poses (issue 12): the file (round trip, every refusal in one line naming the
file and the entry), `axbycz_simulate --candidate-poses`, the guide naming the pose to go
to next (never one already visited, the motions once all are), its markers, the offline
replay with the parameter, and what it buys against random poses."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from axbycz_calib.apps import bench_guidance
from axbycz_calib.core import guidance as core_guidance
from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.core.residuals import b_from
from axbycz_calib.data import markers
from axbycz_calib.data.candidate_poses import CandidatePoses, read_candidate_poses, write_candidate_poses
from axbycz_calib.data.guidance import ENOUGH, VISIT_ROT, VISIT_TRANS, Guide
from axbycz_calib.data.params import Settings, noise_model
from axbycz_calib.data.store import Samples
from axbycz_calib.sim import paper

X, Y, Z = paper.TRUTH_TABLE_I
NOISE = {"noise_rot_a_deg": 0.05, "noise_trans_a_mm": 0.3, "noise_rot_b_deg": 0.1, "noise_trans_b_mm": 0.5,
         "noise_rot_c_deg": 0.05, "noise_trans_c_mm": 0.3}


def _pool(n: int, seed: int) -> CandidatePoses:
    return bench_guidance._pool(np.random.default_rng(seed), n)[2]  # the benchmark's: random reachable PUMA pairs


def _samples(A, C):
    A, C = np.array(A), np.array(C)
    return Samples(A, b_from(A, C, X, Y, Z), C, np.arange(len(A), dtype=float))


def test_file_round_trip(tmp_path):
    pool = _pool(7, 1)
    path = tmp_path / "poses.yaml"
    write_candidate_poses(path, pool.A, pool.C, ["home", *pool.names[1:]])
    back = read_candidate_poses(path)
    assert back.names == ("home", *pool.names[1:]) and len(back) == 7
    assert np.max(np.abs(back.A - pool.A)) < 1e-12 and np.max(np.abs(back.C - pool.C)) < 1e-12
    path.write_text("candidate_poses:\n  - sensor_robot: [0, 0, 1, 0, 0, 0, 1]\n"
                    "    marker_robot: [1, 0, 0, 0, 0, 0.7071068, 0.7071068]\n")
    one = read_candidate_poses(path)
    assert one.names == ("#0",) and np.allclose(one.C[0, :3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)


GOOD = "[0, 0, 1, 0, 0, 0, 1]"


@pytest.mark.parametrize("body, words", [
    (None, "cannot read the candidate poses"),
    ("candidate_poses: [\n", "not valid YAML at line"),
    ("poses: []\n", "expected a non-empty list under 'candidate_poses:'"),
    (f"candidate_poses:\n  - sensor_robot: {GOOD}\n", "candidate_poses[0] must have 'sensor_robot' and 'marker_robot'"),
    (f"candidate_poses:\n  - {{sensor_robot: {GOOD}, marker_robot: {GOOD}}}\n"
     f"  - {{sensor_robot: {GOOD}, marker_robot: [0, 0, 1, 0, 0, 1]}}\n",
     "candidate_poses[1].marker_robot must be [x, y, z, qx, qy, qz, qw] (7 finite numbers)"),
    (f"candidate_poses:\n  - {{sensor_robot: [0, .nan, 1, 0, 0, 0, 1], marker_robot: {GOOD}}}\n",
     "candidate_poses[0].sensor_robot must be [x, y, z, qx, qy, qz, qw]"),
    (f"candidate_poses:\n  - {{sensor_robot: [0, 0, 1, 0, 0, 0, 2], marker_robot: {GOOD}}}\n",
     "candidate_poses[0].sensor_robot: the quaternion [qx, qy, qz, qw] has norm 2, not 1"),
    (f"candidate_poses:\n  - {{name: a, sensor_robot: {GOOD}, marker_robot: {GOOD}}}\n"
     f"  - {{name: b, sensor_robot: {GOOD}, marker_robot: {GOOD}}}\n"
     f"  - {{name: a, sensor_robot: {GOOD}, marker_robot: {GOOD}}}\n",
     "candidate_poses[2] has the name 'a' of candidate_poses[0]"),
])
def test_bad_files_are_refused_in_one_line_naming_the_entry(tmp_path, body, words):
    path = tmp_path / "poses.yaml"
    if body is not None:
        path.write_text(body)
    with pytest.raises(CalibrationError) as err:
        read_candidate_poses(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and words in msg and "\n" not in msg, msg


def test_simulate_writes_reachable_poses_in_view(tmp_path):
    path = tmp_path / "poses.yaml"
    r = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--candidate-poses", str(path),
                        "--candidate-count", "40", "--seed", "3"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert f"candidate poses: {path} (40 pose pairs" in r.stdout
    pool = read_candidate_poses(path)
    assert len(pool) == 40 and len({tuple(np.round(T[:3, 3], 6)) for T in pool.A}) == 40
    assert paper.in_view(b_from(pool.A, pool.C, X, Y, Z), paper.ViewLimits()).all()
    again = subprocess.run([sys.executable, "-m", "axbycz_calib.apps.simulate", "--candidate-poses", str(path)],
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and again.stderr.strip().endswith("exists (give --force to overwrite)")


def test_guide_names_unvisited_poses_then_falls_back_to_motions():
    pool = _pool(12, 2)
    s = Settings.from_params({"samples_file": "", **NOISE})
    guide = Guide(pool)
    A, C = [pool.A[0]], [pool.C[0]]  # the first sample at p0
    seen = []
    for _ in range(len(pool) - 1):
        g = guide.update(_samples(A, C), s)
        assert g.pose is not None and g.motion is None, g.hint
        assert g.hint.startswith(f"go to candidate pose {pool.names[g.pose]}"), g.hint
        assert g.pose not in seen and g.pose != 0
        assert np.array_equal(g.target[0], pool.A[g.pose]) and np.array_equal(g.target[1], pool.C[g.pose])
        if g.estimate is not None:
            assert ": the predicted sigma of " in g.hint
        seen.append(g.pose)
        A.append(pool.A[g.pose])
        C.append(pool.C[g.pose])
    assert sorted(seen) == list(range(1, 12))
    g = guide.update(_samples(A, C), s)
    assert g.pose is None and g.motion is not None and g.hint.startswith("every candidate pose has a sample; "), g.hint


def test_the_recommended_pose_is_the_best_unvisited_one_and_before_an_estimate_the_farthest():
    pool = _pool(60, 4)
    s = Settings.from_params({"samples_file": "", **NOISE, "target_sigma_deg": 0.01, "target_sigma_mm": 0.1})
    d = paper.puma_samples(np.random.default_rng(5), 8, None)
    guide = Guide(pool)
    # three samples: no estimate yet; the pose farthest in rotation from all three
    g3 = guide.update(_samples(d.A[:3], d.C[:3]), s)
    far = core_guidance.farthest_rotation(pool.A, pool.C, d.A[:3], d.C[:3])
    assert g3.pose == int(np.argmax(far)) and "a first estimate needs 5 samples" in g3.hint
    # eight samples and two of the pool's: the largest sigma relative to its target is lowest
    A = np.concatenate([d.A, pool.A[[3, 9]]])
    C = np.concatenate([d.C, pool.C[[3, 9]]])
    g = guide.update(_samples(A, C), s)
    assert g.estimate is not None and g.pose not in (3, 9)
    H = core_guidance.information(A, b_from(A, C, X, Y, Z), C, X, Y, Z, noise_model(s))
    free = np.flatnonzero(~core_guidance.visited(pool.A, pool.C, A, C, VISIT_ROT, VISIT_TRANS))
    assert 3 not in free and 9 not in free and free.size == 58
    Jc = core_guidance.pose_jacobians(pool.A[free], pool.C[free], X, Y, Z, noise_model(s))
    score, _, _ = core_guidance.rank_candidates(H, Jc, 1.0, (math.radians(0.01), 1e-4))
    assert g.pose == int(free[np.argmin(score)])
    assert np.min(score) < 0.9 * np.median(score)  # the choice matters


def test_markers_point_from_the_newest_flanges_to_the_recommended_pose():
    pool = _pool(20, 6)
    d = paper.puma_samples(np.random.default_rng(7), 12, "low")
    smp = Samples(d.A, d.B, d.C, np.arange(12.0))
    g = Guide(pool).update(smp, Settings.from_params({"samples_file": "", **NOISE}))
    assert g.pose is not None
    arrows = [x for x in markers.sample_markers(smp, g, "sensor_base", "marker_base") if x.ns == "next_motion"]
    assert [(a.id, a.frame) for a in arrows] == [(0, "sensor_base"), (1, "marker_base")]
    for a, T_now, T_next in zip(arrows, (d.A[-1], d.C[-1]), (pool.A[g.pose], pool.C[g.pose])):
        assert np.allclose(a.points, [T_now[:3, 3], T_next[:3, 3]])


def test_enough_is_said_with_candidate_poses_too():
    pool = _pool(10, 8)
    d = paper.puma_samples(np.random.default_rng(9), 40, "low")
    s = Settings.from_params({"samples_file": "", **NOISE, "target_sigma_deg": 5.0, "target_sigma_mm": 50.0})
    g = Guide(pool).update(Samples(d.A, d.B, d.C, np.arange(40.0)), s)
    assert g.enough and g.hint == ENOUGH and g.pose is None


def test_following_the_named_poses_needs_fewer_samples_than_random_poses():
    """The benchmark's pool section, three runs: the hint's median against random poses."""
    out = bench_guidance.bench_hints(3, 0, 0.1, 1.0, 200, reach="pool", pool=300)
    assert out["capped"] == {"hint": 0, "random": 0} and out["random_fallbacks"] == 0
    assert out["ratio"] <= 0.75, out



def test_offline_replay_names_candidate_poses_and_refuses_a_bad_file(tmp_path, capsys):
    from axbycz_calib.apps import offline
    from axbycz_calib.data.store import write_samples_file

    pool = _pool(50, 10)
    poses = tmp_path / "poses.yaml"
    write_candidate_poses(poses, pool.A, pool.C)
    d = paper.puma_samples(np.random.default_rng(12), 12, "low")
    smp = tmp_path / "samples.jsonl"
    write_samples_file(smp, Samples(d.A, d.B, d.C, np.arange(12.0)))
    rc = offline.main([str(smp), "--output", str(tmp_path / "r.yaml"), "--set", "samples_file=''",
                       "--set", f"candidate_poses_file={poses}"])
    text = capsys.readouterr().out
    assert rc == 0
    rows = [ln for ln in text.splitlines() if "go to candidate pose p" in ln]
    assert len(rows) == 12 and sum(": the predicted sigma of " in ln for ln in rows) == 8, text
    bad = tmp_path / "bad.yaml"
    bad.write_text("candidate_poses: []\n")
    rc = offline.main([str(smp), "--output", str(tmp_path / "r2.yaml"), "--set", "samples_file=''",
                       "--set", f"candidate_poses_file={bad}"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err == f"axbycz_offline: error: {bad}: expected a non-empty list under 'candidate_poses:' " \
        "(see docs/ROS.md)", err


def test_visited_matches_the_pairwise_definition():
    """`visited` (one product over all pairs, the rest over the near ones) against every pair
    checked one by one, with samples at, just inside and just outside the tolerances."""
    from axbycz_calib.core.lie import exp_so3, rotation_angle

    pool = _pool(30, 13)
    A, C = [], []
    for k in range(30):
        a, c = pool.A[k].copy(), pool.C[k].copy()
        which = k % 5  # 0: exact, 1: rotated a bit less than the tolerance, 2: a bit more, 3: moved, 4: far
        if which == 1:
            c[:3, :3] = c[:3, :3] @ exp_so3(np.array([0.0, 0.0, 0.9 * VISIT_ROT]))
        elif which == 2:
            a[:3, :3] = a[:3, :3] @ exp_so3(np.array([1.1 * VISIT_ROT, 0.0, 0.0]))
        elif which == 3:
            c[:3, 3] += [0.0, 1.2 * VISIT_TRANS, 0.0] if k % 2 else [0.0, 0.8 * VISIT_TRANS, 0.0]
        elif which == 4:
            a, c = _pool(1, 100 + k).A[0], _pool(1, 200 + k).C[0]
        A.append(a)
        C.append(c)
    A, C = np.array(A), np.array(C)
    got = core_guidance.visited(pool.A, pool.C, A, C, VISIT_ROT, VISIT_TRANS)
    want = np.zeros(30, dtype=bool)
    for i in range(30):
        for j in range(30):
            want[i] |= all(float(rotation_angle(P[i, :3, :3].T @ T[j, :3, :3])) <= VISIT_ROT
                           and np.linalg.norm(P[i, :3, 3] - T[j, :3, 3]) <= VISIT_TRANS
                           for P, T in ((pool.A, A), (pool.C, C)))
    assert np.array_equal(got, want)
    assert 10 <= int(got.sum()) <= 20 and got[0] and got[1] and not got[2]
