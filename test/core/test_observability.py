"""core.observability: the degenerate motions of Section II-D's lemmas are refused, each
with the stream and the lemma named, and general motion passes with finite conditions."""

from __future__ import annotations

import numpy as np
import pytest

from axbycz_calib.core.errors import DegenerateDataError
from axbycz_calib.core.lie import exp_so3, make_pose
from axbycz_calib.core.observability import (
    CONDITION_TOLERANCE,
    check_motion,
    check_observability,
    observability,
    rotation_fault,
    rotation_spread,
)
from axbycz_calib.core.residuals import b_from

M = 12


def _truth(rng: np.random.Generator):
    return tuple(make_pose(exp_so3(rng.normal(size=3)), rng.uniform(-0.5, 0.5, 3)) for _ in range(3))


def _stream(rng: np.random.Generator, rotvecs: np.ndarray) -> np.ndarray:
    return make_pose(exp_so3(rotvecs), rng.uniform(-0.5, 0.5, (len(rotvecs), 3)))


def _about_one_axis(rng: np.random.Generator, R0: np.ndarray, axis: np.ndarray, base_frame: bool) -> np.ndarray:
    """Rotations R_i whose relative rotations (R_0^T R_i, or R_i R_0^T) are all about `axis`."""
    rel = exp_so3(np.outer(rng.uniform(0.3, 1.2, M), axis))
    return (rel @ R0) if base_frame else (R0 @ rel)


def test_general_motion_passes():
    rng = np.random.default_rng(0)
    X, Y, Z = _truth(rng)
    A = _stream(rng, rng.normal(size=(M, 3)))
    C = _stream(rng, rng.normal(size=(M, 3)))
    B = b_from(A, C, X, Y, Z)
    check_motion(A, B, C)
    obs = observability(A, B, C, X, Y, Z)
    check_observability(A, B, C, X, Y, Z, obs)
    assert obs.rotation_singular_values.shape == (9,) and obs.translation_singular_values.shape == (9,)
    assert obs.rotation_condition < 1.0 / CONDITION_TOLERANCE
    assert obs.translation_condition < 1.0 / CONDITION_TOLERANCE


@pytest.mark.parametrize("stream", ["A", "C"])
@pytest.mark.parametrize("base_frame", [False, True])
def test_rotations_about_one_axis_are_refused(stream, base_frame):
    # Lemma 1 (hand frame) and Lemmas 2-3 (base frame): the same test; Lemma 4 for C
    rng = np.random.default_rng(1)
    X, Y, Z = _truth(rng)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    general = _stream(rng, rng.normal(size=(M, 3)))
    degenerate = general.copy()
    degenerate[:, :3, :3] = _about_one_axis(rng, exp_so3(rng.normal(size=3)), axis, base_frame)
    A, C = (degenerate, general) if stream == "A" else (general, degenerate)
    B = b_from(A, C, X, Y, Z)
    _, spread, _ = rotation_spread(np.stack([degenerate[:, :3, :3]]))
    assert spread[0] < 1e-6  # one axis, to rounding
    with pytest.raises(DegenerateDataError) as err:
        check_motion(A, B, C)
    assert f"({stream}) are all about one axis" in str(err.value) and "Lemmas 1-4" in str(err.value)
    assert "add samples rotated about another axis" in err.value.advice


def test_a_robot_that_does_not_rotate_is_refused():
    rng = np.random.default_rng(2)
    X, Y, Z = _truth(rng)
    A = _stream(rng, rng.normal(size=(M, 3)))
    C = _stream(rng, np.tile(rng.normal(size=3), (M, 1)))  # translations only
    B = b_from(A, C, X, Y, Z)
    with pytest.raises(DegenerateDataError, match=r"\(C\) did not rotate between samples"):
        check_motion(A, B, C)


def test_coaxial_robots_at_three_samples_are_refused():
    # Lemma 5's setting (m = 3): each stream rotates about two axes (check_motion passes),
    # but seen from the sensor base the marker robot's relative rotations are coaxial with
    # the sensor robot's; the data leave directions of X, Y, Z undetermined
    rng = np.random.default_rng(3)
    X, Y, Z = _truth(rng)
    RY = Y[:3, :3]
    w = rng.normal(size=(3, 3))
    w[0] = 0.0
    A = make_pose(exp_so3(w) @ exp_so3(rng.normal(size=3)), rng.uniform(-0.5, 0.5, (3, 3)))
    C = make_pose(RY.T @ exp_so3(0.5 * w) @ RY @ exp_so3(rng.normal(size=3)), rng.uniform(-0.5, 0.5, (3, 3)))
    B = b_from(A, C, X, Y, Z)
    check_motion(A, B, C)
    obs = observability(A, B, C, X, Y, Z)
    t = obs.translation_singular_values
    assert t[-1] < 1e-9 * t[0]  # Lemma 5: the translations are unsolvable
    with pytest.raises(DegenerateDataError, match="rank-deficient"):
        check_observability(A, B, C, X, Y, Z, obs)
    # the same three samples without the coaxial marker robot are fine
    C2 = _stream(rng, rng.normal(size=(3, 3)))
    obs2 = observability(A, b_from(A, C2, X, Y, Z), C2, X, Y, Z)
    assert obs2.translation_singular_values[-1] > 1e-3 * obs2.translation_singular_values[0]


def test_rotation_fault_names_the_first_degenerate_stream_both_motion_checks_refuse():
    """The one detection `check_motion` and `core.points_observability.check_point_motion`
    share: the first stream that did not rotate (with its largest change) or turned about one
    axis only, stream by stream; the two checks refuse the same stream for the same cause."""
    from axbycz_calib.core.points_observability import check_point_motion

    rng = np.random.default_rng(4)
    good = exp_so3(rng.normal(size=(M, 3)))
    angles = np.radians(np.linspace(0.0, 40.0, M))
    one_axis = exp_so3(angles[:, None] * np.array([0.0, 0.0, 1.0]))
    still = exp_so3(np.radians(0.05) * rng.normal(size=(M, 3)) / np.sqrt(3))
    assert rotation_fault(np.stack([good, good])) is None
    assert rotation_fault(np.stack([good[:1], still[:1]])) is None  # one sample: nothing to judge
    s, is_still, biggest = rotation_fault(np.stack([good, one_axis, still]))
    assert (s, is_still) == (1, False) and np.isclose(np.degrees(biggest), 40.0)
    s, is_still, biggest = rotation_fault(np.stack([good, still, one_axis]))
    assert (s, is_still) == (1, True)
    expect = np.max(np.linalg.norm(rotation_spread(still[None])[0]))
    assert np.isclose(biggest, expect) and np.degrees(biggest) < 0.5
    A, C = make_pose(good, np.zeros(3)), make_pose(one_axis, np.zeros(3))
    with pytest.raises(DegenerateDataError, match=r"the marker robot's rotations between samples \(C\) are all "):
        check_point_motion(A, C)
    with pytest.raises(DegenerateDataError, match=r"\(C\) are all about one axis"):
        check_motion(A, make_pose(good[::-1], np.zeros(3)), C)
    with pytest.raises(DegenerateDataError, match=r"\(C\) did not rotate between samples \(largest change 0\.\d\d deg"):
        check_point_motion(A, make_pose(still, np.zeros(3)))
