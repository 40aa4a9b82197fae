"""The measurement models a stored calibration is scored with: what `verify` and `drift` need.

Owns `Model` and `Block`, and the two models: `POSE` (a tracker that measures a pose:
A_i X B_i = Y C_i Z, 6-dim residual, blocks X[6] Y[6] Z[6]) and `POINT` (a tracker that
measures a point: A_i X [b_i; 1] = Y C_i [z; 1], 3-dim residual, blocks X[6] Y[6] z[3]).
A model gives, per sample, the whitened residual y_i = L_i^-1 r_i and Jacobian
G_i = L_i^-1 J_i (S_i = L_i L_i^T) as [G_i | y_i]^T [G_i | y_i] (`Model.sample_information`)
, their sums H = sum G_i^T G_i, g = sum G_i^T y_i, sum |y_i|^2 in one pass
(`Model.normal_equations`), and the retraction of a parameter step. Both keep the calibration as poses (X, Y, Z); a
point model's Z is [I, z] (its rotation not calibrated) and b_i is B_i's translation.

A block's step is [phi, rho] (rad, m: rotation then translation) when it has 6
parameters, rho alone (a translation, m) when it has 3 (`Block.rotation` is then None).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from axbycz_calib.core.lie import make_pose
from axbycz_calib.core.points import (
    point_normal_equations,
    point_residual_vectors,
    point_retract,
    point_sample_information,
)
from axbycz_calib.core.refine import retract
from axbycz_calib.core.residuals import NoiseModel, normal_equations, residuals, sample_information
from axbycz_calib.core.types import FloatArray, Poses

__all__ = ["Block", "Model", "POSE", "POINT", "model_of", "split_step"]


@dataclass(frozen=True)
class Block:
    """One unknown of the model: its `name`, the result file's transform it is of (`key`),
    its first index in the parameter vector and its size (6: a pose, 3: a translation)."""

    name: str
    key: str
    start: int
    size: int

    @property
    def span(self) -> slice:
        return slice(self.start, self.start + self.size)

    @property
    def rotation(self) -> slice | None:
        """The rotation part within the block's step (None: not estimated)."""
        return slice(0, 3) if self.size == 6 else None

    @property
    def translation(self) -> slice:
        """The translation part within the block's step."""
        return slice(self.size - 3, self.size)


def split_step(step: FloatArray) -> tuple[FloatArray | None, FloatArray]:
    """A block's step as (rotation or None, translation): [phi, rho] (6) or rho (3)."""
    return (step[:3], step[3:]) if step.size == 6 else (None, step)


SampleInformation = Callable[[FloatArray, FloatArray, FloatArray, Poses, NoiseModel], FloatArray]
NormalSums = Callable[[FloatArray, FloatArray, FloatArray, Poses, NoiseModel], tuple[FloatArray, FloatArray, float]]


@dataclass(frozen=True)
class Model:
    """A measurement model (see the module docstring): its `name`, its blocks, the
    residual's dimension, [G_i | y_i]^T [G_i | y_i] per sample (m, n+1, n+1), the sums
    (H, g, d2), the retraction of an n-vector step, and `min_samples`: the samples whose
    equations determine a block's step (translation only, rotation only, both) given the
    others (a pose: one each; a point: 1, 2, 3 -- a rotation about one point's lever arm,
    or about the line through two points, is left free); `residual_sizes`: per sample the
    residual's rotation (rad; None for a point) and translation (m)."""

    name: str
    blocks: tuple[Block, ...]
    residual_dim: int
    sample_information: SampleInformation
    normal_equations: NormalSums
    retract: Callable[[Poses, FloatArray], Poses]
    min_samples: tuple[int, int, int]
    residual_sizes: Callable[[FloatArray, FloatArray, FloatArray, Poses], tuple[FloatArray | None, FloatArray]]

    @property
    def dim(self) -> int:
        """The number of parameters n."""
        return sum(b.size for b in self.blocks)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.blocks)

    def block(self, name: str) -> Block:
        return self.blocks[self.names.index(name)]

    def samples_needed(self, rotation: bool, translation: bool) -> int:
        """The samples that determine a step with a rotation and / or a translation."""
        return self.min_samples[2 if rotation and translation else 1 if rotation else 0]


def _pose_information(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, noise: NoiseModel) -> FloatArray:
    return sample_information(A, B, C, *poses, noise)


def _pose_sums(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses,
               noise: NoiseModel) -> tuple[FloatArray, FloatArray, float]:
    ne = normal_equations(A, B, C, *poses, noise)
    assert ne.H is not None
    return ne.H, ne.g, float(ne.d2.sum())


def _pose_sizes(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses) -> tuple[FloatArray | None, FloatArray]:
    return residuals(A, B, C, *poses)


def _pose_retract(poses: Poses, d: FloatArray) -> Poses:
    return retract(*poses, d)


def _point_information(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses, noise: NoiseModel) -> FloatArray:
    X, Y, Z = poses
    return point_sample_information(A, B[:, :3, 3], C, X, Y, Z[:3, 3], noise)


def _point_sums(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses,
                noise: NoiseModel) -> tuple[FloatArray, FloatArray, float]:
    X, Y, Z = poses
    ne = point_normal_equations(A, B[:, :3, 3], C, X, Y, Z[:3, 3], noise)
    return ne.H, ne.g, float(ne.d2.sum())


def _point_sizes(A: FloatArray, B: FloatArray, C: FloatArray, poses: Poses) -> tuple[FloatArray | None, FloatArray]:
    X, Y, Z = poses
    r: FloatArray = np.linalg.norm(point_residual_vectors(A, B[:, :3, 3], C, X, Y, Z[:3, 3]), axis=1)
    return None, r


def _point_retract(poses: Poses, d: FloatArray) -> Poses:
    X, Y, z = point_retract(poses[0], poses[1], poses[2][:3, 3], d)
    return X, Y, make_pose(np.eye(3), z)


POSE = Model("pose", (Block("X", "X", 0, 6), Block("Y", "Y", 6, 6), Block("Z", "Z", 12, 6)), 6,
             _pose_information, _pose_sums, _pose_retract, (1, 1, 1),
             _pose_sizes)
POINT = Model("point", (Block("X", "X", 0, 6), Block("Y", "Y", 6, 6), Block("z", "Z", 12, 3)), 3,
              _point_information, _point_sums, _point_retract, (1, 2, 3),
              _point_sizes)


def model_of(tracker_type: str) -> Model:
    """The model of a ``tracker_type`` (pose or point)."""
    return POINT if tracker_type == "point" else POSE
