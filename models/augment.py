"""Data augmentation of mocap `Motion`s: left-right mirroring, bone-length scaling, random heading.

Pure functions: each returns a new Motion (same fps), the input is untouched.

- `mirror`: reflect through the x = 0 plane (x is the body's left) and swap left and right joints.
  A rotation R becomes M R M with M = diag(-1, 1, 1) (a reflection conjugates rotations into
  rotations); the root's x flips; the shape swaps left and right bone lengths. Exact when the
  template directions are mirror-symmetric (edge.body.make_mean_body makes them so).
- `scale_bones`: bone lengths times a whole-body factor and a per-segment-group factor, the same on
  the left and right. Ranges (`ScaleRanges`): whole body 0.88-1.12 (about 1.50-1.90 m stature around
  a 1.70 m mean: the 5th-95th percentile of adults of either sex), per group 0.94-1.06 (adult segment
  proportions vary by about +-5 % at fixed stature). The root trajectory is scaled by the change in leg
  length about the first frame's floor point, so the feet stay on the floor and stride length follows
  leg length.
- `random_heading`: rotate the whole motion about +Y (world vertical) through the first frame's root.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from edge.body.rotations import rotation_about
from edge.body.shape import MIRROR_BONES, BodyShape
from edge.body.skeleton import ANKLE_JOINTS, FOOT_JOINTS, JOINT_INDEX, JOINT_NAMES, MIRROR_JOINTS, N_BONES
from edge.errors import SiposeError
from edge.mocap.retarget import Motion

REFLECT_X = np.diag([-1.0, 1.0, 1.0])


class AugmentError(SiposeError):
    """An augmentation parameter is out of range."""


def mirror(motion: Motion) -> Motion:
    """The left-right mirror image of `motion` (mirroring twice gives the original back)."""
    swapped = motion.rot_local[:, list(MIRROR_JOINTS)]  # (T, 24, 3, 3)
    rot_local = REFLECT_X @ swapped @ REFLECT_X
    unmapped = sorted(
        (JOINT_NAMES[MIRROR_JOINTS[JOINT_INDEX[n]]] for n in motion.unmapped_joints), key=JOINT_INDEX.get
    )
    return dataclasses.replace(
        motion,
        name=f"{motion.name}+mirror",
        rot_local=rot_local,
        root_pos_m=motion.root_pos_m @ REFLECT_X,
        shape=motion.shape.mirrored(),
        unmapped_joints=unmapped,
    )


# Bone groups scaled together (bone b-1 = bone from joint b to its parent); left and right together.
SCALE_GROUPS: dict[str, tuple[str, ...]] = {
    "hips": ("L_Hip", "R_Hip"),
    "thighs": ("L_Knee", "R_Knee"),
    "shanks": ("L_Ankle", "R_Ankle"),
    "feet": ("L_Foot", "R_Foot"),
    "spine": ("Spine1", "Spine2", "Spine3"),
    "neck_head": ("Neck", "Head"),
    "shoulders": ("L_Collar", "R_Collar", "L_Shoulder", "R_Shoulder"),
    "upper_arms": ("L_Elbow", "R_Elbow"),
    "forearms": ("L_Wrist", "R_Wrist"),
    "hands": ("L_Hand", "R_Hand"),
}


@dataclass(frozen=True)
class ScaleRanges:
    """Uniform ranges of the scale factors (see the module docstring for where they come from)."""

    whole_body: tuple[float, float] = (0.88, 1.12)
    per_group: tuple[float, float] = (0.94, 1.06)


def sample_bone_factors(rng: np.random.Generator, ranges: ScaleRanges = ScaleRanges()) -> np.ndarray:
    """(23,) per-bone factors: one whole-body factor times one factor per `SCALE_GROUPS` group."""
    factors = np.full(N_BONES, rng.uniform(*ranges.whole_body))
    for joints in SCALE_GROUPS.values():
        group = rng.uniform(*ranges.per_group)
        for name in joints:
            factors[JOINT_INDEX[name] - 1] *= group
    return factors


def _leg_length_m(shape: BodyShape) -> float:
    rest = shape.rest_positions_m()
    return float(-np.mean(rest[list(FOOT_JOINTS), 1]))


def scale_bones(motion: Motion, factors: np.ndarray) -> Motion:
    """`motion` with bone lengths times `factors` (23,); must be left-right symmetric and positive."""
    factors = np.asarray(factors, dtype=np.float64)
    if factors.shape != (N_BONES,) or not np.all(factors > 0):
        raise AugmentError(f"bone factors must be (23,) and > 0, got shape {factors.shape}")
    if not np.allclose(factors, factors[list(MIRROR_BONES)]):
        raise AugmentError(f"bone factors must be left-right symmetric, got {np.round(factors, 3).tolist()}")
    shape = motion.shape.scaled(factors)
    leg_ratio = _leg_length_m(shape) / _leg_length_m(motion.shape)
    pos = motion.pos_world_m
    floor_y = float(np.min(pos[:, list(FOOT_JOINTS + ANKLE_JOINTS), 1]))
    pivot = np.array([motion.root_pos_m[0, 0], floor_y, motion.root_pos_m[0, 2]])
    root = pivot + leg_ratio * (motion.root_pos_m - pivot)
    return dataclasses.replace(motion, name=f"{motion.name}+scale", shape=shape, root_pos_m=root)


def random_scale(motion: Motion, rng: np.random.Generator, ranges: ScaleRanges = ScaleRanges()) -> Motion:
    """`scale_bones` with factors drawn by `sample_bone_factors`."""
    return scale_bones(motion, sample_bone_factors(rng, ranges))


def rotate_heading(motion: Motion, angle_rad: float) -> Motion:
    """`motion` turned by `angle_rad` about +Y through the first frame's root (pelvis and root rotate)."""
    rot = rotation_about("Y", angle_rad)  # (3, 3)
    pivot = motion.root_pos_m[0] * np.array([1.0, 0.0, 1.0])
    rot_local = motion.rot_local.copy()
    rot_local[:, 0] = rot @ rot_local[:, 0]
    root = pivot + (motion.root_pos_m - pivot) @ rot.T
    return dataclasses.replace(motion, name=f"{motion.name}+heading", rot_local=rot_local, root_pos_m=root)


def random_heading(motion: Motion, rng: np.random.Generator) -> Motion:
    """`rotate_heading` by a uniform angle in [0, 2 pi)."""
    return rotate_heading(motion, float(rng.uniform(0.0, 2.0 * np.pi)))
