"""Baselines (Section II-B): exact recovery, agreement with OpenCV, degenerate and bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from axbycz_calib.core import baselines as bl
from axbycz_calib.core.errors import DegenerateDataError, InputError, NotEnoughSamplesError
from axbycz_calib.core.lie import exp_so3, invert, make_pose, pose_error, rotation_angle
from axbycz_calib.core.residuals import b_from
from axbycz_calib.sim.paper import paper_nonsimultaneous


def _random_poses(rng, n=None, rot=1.5, trans=0.5):
    shape = () if n is None else (n,)
    return make_pose(
        exp_so3(rng.normal(size=shape + (3,)) * rot), rng.normal(size=shape + (3,)) * trans
    )


def _perturb(rng, T, rot=1e-3, trans=1e-3):
    n = T.shape[0]
    return make_pose(exp_so3(rng.normal(size=(n, 3)) * rot), rng.normal(size=(n, 3)) * trans) @ T


def _err(P, Q):
    rot, trans = pose_error(P, Q)
    return float(rot), float(trans)


@pytest.fixture(scope="module")
def scene():
    """Truth and two noise-free non-simultaneous acquisitions (Section III-B protocol)."""
    rng = np.random.default_rng(20240611)
    X, Y, Z = _random_poses(rng), _random_poses(rng), _random_poses(rng)
    m = 20
    A1 = _random_poses(rng, m)
    C1 = np.repeat(_random_poses(rng)[None], m, axis=0)  # marker robot still
    B1 = b_from(A1, C1, X, Y, Z)
    A2 = np.repeat(_random_poses(rng)[None], m, axis=0)  # sensor robot still
    C2 = _random_poses(rng, m)
    B2 = b_from(A2, C2, X, Y, Z)
    return {"X": X, "Y": Y, "Z": Z, "set1": (A1, B1, C1), "set2": (A2, B2, C2), "rng": rng}


@pytest.mark.parametrize("method", ["park", "horaud"])
@pytest.mark.parametrize("pairs", ["all", "consecutive", "reference"])
def test_axxb_exact(scene, method, pairs):
    A1, B1, _ = scene["set1"]
    X = bl.hand_eye_axxb(*bl.relative_motions(A1, B1, pairs), method=method)
    r, t = _err(X, scene["X"])
    assert r < 1e-9 and t < 1e-9


@pytest.mark.parametrize("method", ["shah", "li"])
@pytest.mark.parametrize("refine", [False, True])
def test_axyb_exact(scene, method, refine):
    A2, B2, C2 = scene["set2"]
    W, Y = bl.robot_world_axyb(A2 @ scene["X"] @ B2, C2, method=method, refine=refine)
    for est, true in ((W, invert(scene["Z"])), (Y, scene["Y"])):
        r, t = _err(est, true)
        assert r < 1e-9 and t < 1e-9


@pytest.mark.parametrize(
    "pipeline,kw",
    [
        (bl.two_step, {}),
        (bl.two_step, {"axxb": "horaud", "axyb": "li"}),
        (bl.two_step, {"refine": True, "pairs": "consecutive"}),
        (bl.three_step, {}),
        (bl.three_step, {"axxb": "horaud", "pairs": "reference"}),
    ],
)
def test_pipelines_exact(scene, pipeline, kw):
    X, Y, Z = pipeline(scene["set1"], scene["set2"], **kw)
    for est, true in zip((X, Y, Z), (scene["X"], scene["Y"], scene["Z"])):
        r, t = _err(est, true)
        assert r < 1e-9 and t < 1e-9


def test_pipelines_accept_objects_with_abc(scene):
    class Data:
        def __init__(self, A, B, C):
            self.A, self.B, self.C = A, B, C

    X, Y, Z = bl.three_step(Data(*scene["set1"]), Data(*scene["set2"]))
    assert _err(Y, scene["Y"])[0] < 1e-9


@pytest.mark.parametrize(
    "method,cv_method",
    [("park", cv2.CALIB_HAND_EYE_PARK), ("horaud", cv2.CALIB_HAND_EYE_HORAUD)],
)
def test_axxb_agrees_with_opencv(method, cv_method):
    # Moderate motions (all pairwise angles < 120 deg): OpenCV's Horaud takes quaternion
    # signs from its branchy rot2quat, which only matches w >= 0 below that.
    rng = np.random.default_rng(7)
    X, K = _random_poses(rng), _random_poses(rng)
    G = _random_poses(rng, 25, rot=0.35)  # gripper2base = A of set 1
    H = invert(G @ X) @ K  # target2cam = B of set 1, G_i X H_i = K
    G, H = _perturb(rng, G, 2e-3, 2e-3), _perturb(rng, H, 4e-3, 4e-3)
    R, t = cv2.calibrateHandEye(
        list(G[:, :3, :3]), list(G[:, :3, 3:4]), list(H[:, :3, :3]), list(H[:, :3, 3:4]),
        method=cv_method,
    )
    ours = bl.hand_eye_axxb(*bl.relative_motions(G, H), method=method)
    r_cv, t_cv = _err(ours, make_pose(R, t.ravel()))
    r_true, _ = _err(ours, X)
    assert r_true > 1e-5  # the data really is noisy: agreement is not just both exact
    assert r_cv < 1e-10 and t_cv < 1e-10


@pytest.mark.parametrize(
    "method,cv_method",
    [("shah", cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH), ("li", cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI)],
)
def test_axyb_agrees_with_opencv(method, cv_method):
    rng = np.random.default_rng(11)
    X, Y = _random_poses(rng), _random_poses(rng)
    B = _random_poses(rng, 30)  # base2gripper
    A = Y @ B @ invert(X)  # world2cam, A_i X = Y B_i
    A, B = _perturb(rng, A, 2e-3, 2e-3), _perturb(rng, B, 2e-3, 2e-3)
    R1, t1, R2, t2 = cv2.calibrateRobotWorldHandEye(
        list(A[:, :3, :3]), list(A[:, :3, 3:4]), list(B[:, :3, :3]), list(B[:, :3, 3:4]),
        method=cv_method,
    )
    Xe, Ye = bl.robot_world_axyb(A, B, method=method)
    assert _err(Xe, X)[0] > 1e-5
    for est, cv in ((Xe, make_pose(R1, t1.ravel())), (Ye, make_pose(R2, t2.ravel()))):
        r, t = _err(est, cv)
        assert r < 1e-10 and t < 1e-10


def test_refine_lowers_cost_and_is_init_independent():
    rng = np.random.default_rng(3)
    X, Y = _random_poses(rng), _random_poses(rng)
    B = _random_poses(rng, 40)
    A = _perturb(rng, Y @ B @ invert(X), 3e-3, 3e-3)

    def cost(Xe, Ye):
        E = A @ Xe @ invert(Ye @ B)
        return np.sum(rotation_angle(E[:, :3, :3]) ** 2 / 1e-6 + np.sum(E[:, :3, 3] ** 2, 1) / 1e-6)

    X0, Y0 = bl.robot_world_axyb(A, B, "li")
    Xs, Ys = bl.robot_world_axyb(A, B, "shah", refine=True)
    Xl, Yl = bl.robot_world_axyb(A, B, "li", refine=True)
    assert cost(Xs, Ys) < cost(X0, Y0)
    assert _err(Xs, Xl)[0] < 1e-9 and _err(Ys, Yl)[1] < 1e-9


def _one_axis(rng, m=10):
    A = make_pose(exp_so3(rng.uniform(-2, 2, (m, 1)) * np.array([0.0, 0.0, 1.0])), rng.normal(size=(m, 3)))
    X, Y = _random_poses(rng), _random_poses(rng)
    return A, X, Y


@pytest.mark.parametrize("method", ["park", "horaud"])
def test_axxb_one_axis_is_degenerate(method):
    A, X, _ = _one_axis(np.random.default_rng(5))
    with pytest.raises(DegenerateDataError, match="one axis"):
        bl.hand_eye_axxb(A, invert(X) @ A @ X, method=method)


@pytest.mark.parametrize("method", ["shah", "li"])
def test_axyb_one_axis_is_degenerate(method):
    A, X, Y = _one_axis(np.random.default_rng(6))
    with pytest.raises(DegenerateDataError):
        bl.robot_world_axyb(A, invert(Y) @ A @ X, method=method)


def test_bad_input_messages(scene):
    A1, B1, C1 = scene["set1"]
    with pytest.raises(InputError, match=r"shape \(\d+, 3, 4\), expected \(m, 4, 4\)"):
        bl.hand_eye_axxb(A1[:, :3], B1)
    bad = A1.copy()
    bad[4, 0, 3] = np.nan
    with pytest.raises(InputError, match=r"A\[4\] contains NaN or inf"):
        bl.two_step((bad, B1, C1), scene["set2"])
    with pytest.raises(NotEnoughSamplesError, match="at least 3"):
        bl.robot_world_axyb(A1[:2], B1[:2])
    with pytest.raises(InputError, match="different lengths"):
        bl.hand_eye_axxb(A1, B1[:-1])
    with pytest.raises(InputError, match="method"):
        bl.hand_eye_axxb(A1, B1, method="tsai")
    with pytest.raises(InputError, match="pairs"):
        bl.relative_motions(A1, B1, pairs="some")


def test_groups_keep_pairs_within_each_acquisition(scene):
    """Two set-1 acquisitions with the marker robot still at different poses."""
    rng = np.random.default_rng(8)
    X, Y, Z = scene["X"], scene["Y"], scene["Z"]
    A1, B1, C1 = scene["set1"]
    C1b = np.repeat(_random_poses(rng)[None], 15, axis=0)
    A1b = _random_poses(rng, 15)
    B1b = b_from(A1b, C1b, X, Y, Z)
    set1 = (np.concatenate([A1, A1b]), np.concatenate([B1, B1b]), np.concatenate([C1, C1b]))
    groups = np.r_[np.zeros(len(A1), int), np.ones(15, int)]
    Xg, Yg, Zg = bl.two_step(set1, scene["set2"], groups1=groups)
    assert max(_err(Xg, X)) < 1e-9 and max(_err(Zg, Z)) < 1e-9
    Xa, _, _ = bl.two_step(set1, scene["set2"])  # pairs across acquisitions are wrong
    assert max(_err(Xa, X)) > 1e-3
    Xt, Yt, Zt = bl.three_step(set1, scene["set2"], groups1=groups, pairs="consecutive")
    assert max(_err(Yt, Y)) < 1e-9


def test_li_reports_collapse_on_orientation_only_motion():
    """The authors' protocol holds the flange position: Li's joint linear system collapses."""
    s1, s2 = paper_nonsimultaneous(np.random.default_rng(0), 30, "high")
    with pytest.raises(DegenerateDataError, match="shah"):
        bl.two_step(s1, s2, axyb="li")
    X, Y, Z = bl.two_step(s1, s2)
    assert _err(Y, s1.Y)[0] < np.radians(0.5)
