"""Augmentation: mirroring (twice = identity, FK = reflected FK), symmetric bone scaling, heading."""

from __future__ import annotations

import numpy as np
import pytest

from edge.body.rotations import rotation_about
from edge.body.shape import MIRROR_BONES
from edge.body.skeleton import FOOT_JOINTS, MIRROR_JOINTS
from edge.mocap.retarget import load_motion
from edge.paths import shared_data_dir
from models.augment import (
    REFLECT_X,
    AugmentError,
    ScaleRanges,
    mirror,
    random_heading,
    rotate_heading,
    sample_bone_factors,
    scale_bones,
)


@pytest.fixture(scope="module")
def motion():
    return load_motion(shared_data_dir() / "mocap" / "cmu_asfamc" / "16" / "16_21.bvh.gz")


def test_mirror_twice_is_identity(motion) -> None:
    back = mirror(mirror(motion))
    np.testing.assert_allclose(back.rot_local, motion.rot_local, atol=1e-12)
    np.testing.assert_allclose(back.root_pos_m, motion.root_pos_m, atol=1e-12)
    np.testing.assert_allclose(back.shape.bone_lengths_m, motion.shape.bone_lengths_m, atol=1e-12)


def test_mirrored_fk_is_the_reflected_fk(motion) -> None:
    mirrored = mirror(motion)
    expected_pos = motion.pos_world_m[:, list(MIRROR_JOINTS)] @ REFLECT_X  # (T, 24, 3)
    np.testing.assert_allclose(mirrored.pos_world_m, expected_pos, atol=1e-9)
    expected_rot = REFLECT_X @ motion.rot_world_from_joint[:, list(MIRROR_JOINTS)] @ REFLECT_X
    np.testing.assert_allclose(mirrored.rot_world_from_joint, expected_rot, atol=1e-9)
    # It is a different motion (the subject is not perfectly symmetric in motion).
    assert np.abs(mirrored.pos_world_m - motion.pos_world_m).max() > 0.05


def test_scaling_is_symmetric_in_range_and_keeps_feet_on_the_floor(motion) -> None:
    rng = np.random.default_rng(3)
    ranges = ScaleRanges()
    for _ in range(20):
        factors = sample_bone_factors(rng, ranges)
        np.testing.assert_allclose(factors, factors[list(MIRROR_BONES)])
        lo = ranges.whole_body[0] * ranges.per_group[0]
        hi = ranges.whole_body[1] * ranges.per_group[1]
        assert np.all((factors >= lo) & (factors <= hi))
    factors = sample_bone_factors(np.random.default_rng(7))
    scaled = scale_bones(motion, factors)
    np.testing.assert_allclose(scaled.shape.bone_lengths_m, motion.shape.bone_lengths_m * factors)
    np.testing.assert_array_equal(scaled.rot_local, motion.rot_local)
    floor_before = motion.pos_world_m[:, list(FOOT_JOINTS), 1].min()
    floor_after = scaled.pos_world_m[:, list(FOOT_JOINTS), 1].min()
    assert abs(floor_after - floor_before) < 0.02, (floor_before, floor_after)
    # Uniform scaling by k scales the whole trajectory about the floor point under the first root.
    uniform = scale_bones(motion, np.full(23, 1.1))
    step = np.linalg.norm(np.diff(uniform.root_pos_m[:, [0, 2]], axis=0), axis=1).sum()
    step0 = np.linalg.norm(np.diff(motion.root_pos_m[:, [0, 2]], axis=0), axis=1).sum()
    assert step == pytest.approx(1.1 * step0, rel=1e-9)
    with pytest.raises(AugmentError, match="symmetric"):
        bad = np.ones(23)
        bad[0] = 1.1  # left hip only
        scale_bones(motion, bad)


def test_heading_preserves_relative_joint_positions(motion) -> None:
    angle = 1.234
    turned = rotate_heading(motion, angle)
    rot = rotation_about("Y", angle)
    rel = motion.pos_world_m - motion.root_pos_m[:, None]
    rel_turned = turned.pos_world_m - turned.root_pos_m[:, None]
    np.testing.assert_allclose(rel_turned, rel @ rot.T, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(rel_turned, axis=-1), np.linalg.norm(rel, axis=-1), atol=1e-9)
    np.testing.assert_allclose(turned.root_pos_m[:, 1], motion.root_pos_m[:, 1], atol=1e-12)  # height kept
    np.testing.assert_allclose(turned.root_pos_m[0], motion.root_pos_m[0], atol=1e-12)  # turns about frame 0
    np.testing.assert_array_equal(turned.rot_local[:, 1:], motion.rot_local[:, 1:])
    a = random_heading(motion, np.random.default_rng(1))
    b = random_heading(motion, np.random.default_rng(1))
    np.testing.assert_array_equal(a.root_pos_m, b.root_pos_m)
