"""edge.body.shape and the committed mean body, checked against the real mocap it is made from."""

import json

import numpy as np
import pytest

from edge.body.make_mean_body import asf_files, build_mean_body, first_trials, parse_asf, tpose_joints_m
from edge.body.shape import (
    MEAN_BODY,
    MEAN_BODY_PATH,
    MIRROR_BONES,
    TEMPLATE_DIRECTIONS,
    BodyShape,
    ShapeError,
)
from edge.body.skeleton import JOINT_INDEX, MIRROR_JOINTS, PARENTS
from edge.paths import shared_data_dir


def test_offsets_are_directions_times_lengths() -> None:
    shape = BodyShape(np.arange(1, 24) / 100.0)
    offsets = shape.offsets_m()
    assert offsets.shape == (24, 3)
    np.testing.assert_array_equal(offsets[0], 0.0)
    np.testing.assert_allclose(
        np.linalg.norm(offsets[1:], axis=1), shape.bone_lengths_m * (shape.bone_lengths_m > 0)
    )
    np.testing.assert_allclose(offsets[4] / 0.04, TEMPLATE_DIRECTIONS[3])


def test_vector_round_trip_scaled_and_immutable() -> None:
    vec = MEAN_BODY.to_vector()
    np.testing.assert_array_equal(BodyShape.from_vector(vec).bone_lengths_m, MEAN_BODY.bone_lengths_m)
    vec[0] = 99.0  # to_vector is a copy
    assert MEAN_BODY.bone_lengths_m[0] != 99.0
    with pytest.raises(ValueError):
        MEAN_BODY.bone_lengths_m[0] = 1.0
    np.testing.assert_allclose(MEAN_BODY.scaled(1.1).height_m(), 1.1 * MEAN_BODY.height_m())
    with pytest.raises(ShapeError, match=r"\(22,\)"):
        BodyShape(np.ones(22))
    with pytest.raises(ShapeError, match=">= 0"):
        BodyShape(-np.ones(23))


def test_mirrored_swaps_left_and_right() -> None:
    lengths = np.arange(23, dtype=float)
    mirrored = BodyShape(lengths).mirrored().bone_lengths_m
    assert mirrored[JOINT_INDEX["L_Knee"] - 1] == lengths[JOINT_INDEX["R_Knee"] - 1]
    assert mirrored[JOINT_INDEX["Spine2"] - 1] == lengths[JOINT_INDEX["Spine2"] - 1]
    np.testing.assert_array_equal(BodyShape(lengths).mirrored().mirrored().bone_lengths_m, lengths)
    assert all(MIRROR_BONES[b] == MIRROR_JOINTS[b + 1] - 1 for b in range(23))


def test_template_is_a_symmetric_tpose() -> None:
    dirs = TEMPLATE_DIRECTIONS
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-7)
    np.testing.assert_allclose(dirs[list(MIRROR_BONES)] * [-1, 1, 1], dirs, atol=1e-7)
    for knee_or_ankle in ("L_Knee", "L_Ankle"):  # legs straight down
        np.testing.assert_allclose(dirs[JOINT_INDEX[knee_or_ankle] - 1], [0, -1, 0], atol=1e-6)
    for arm in ("L_Elbow", "L_Wrist"):  # arms straight out to the left (+X)
        np.testing.assert_allclose(dirs[JOINT_INDEX[arm] - 1], [1, 0, 0], atol=1e-6)
    assert dirs[JOINT_INDEX["L_Foot"] - 1][2] > 0.9  # toes forward (+Z)
    assert dirs[JOINT_INDEX["L_Hip"] - 1][0] > 0.5  # the left hip is on the +X side


def test_mean_body_is_a_real_adult() -> None:
    # Head joint to foot joint: neutral SMPL ~1.50 m; CMU adults (1.6-1.9 m tall) 1.35-1.6 m.
    assert 1.35 < MEAN_BODY.height_m() < 1.6
    thigh, shank = MEAN_BODY.bone_lengths_m[3], MEAN_BODY.bone_lengths_m[6]
    assert 0.35 < thigh < 0.45 and 0.37 < shank < 0.47


def test_committed_mean_body_is_what_the_command_makes() -> None:
    mocap = shared_data_dir() / "mocap"
    doc = build_mean_body(asf_files(mocap), first_trials(mocap))
    committed = json.loads(MEAN_BODY_PATH.read_text())
    np.testing.assert_allclose(doc["template_directions"], committed["template_directions"], atol=1e-7)
    np.testing.assert_allclose(doc["mean_bone_lengths_m"], committed["mean_bone_lengths_m"], atol=1e-6)
    assert len(doc["subjects"]) == len({s["subject"] for s in doc["subjects"]}) >= 10  # one vote per subject


def test_asf_tpose_matches_the_readme_facts() -> None:
    # README: subject 16 (CMU's 16.asf): thigh 0.397 m, shank 0.439 m; a T-pose puts the knee under the hip.
    joints = tpose_joints_m(parse_asf(shared_data_dir() / "mocap/cmu_asfamc/source_asfamc/16/16.asf.gz"))
    bones = np.linalg.norm(joints[1:] - joints[list(PARENTS[1:])], axis=1)
    assert bones[JOINT_INDEX["L_Knee"] - 1] == pytest.approx(0.397, abs=1e-3)
    assert bones[JOINT_INDEX["L_Ankle"] - 1] == pytest.approx(0.439, abs=1e-3)
    np.testing.assert_allclose(
        joints[JOINT_INDEX["L_Knee"], [0, 2]], joints[JOINT_INDEX["L_Hip"], [0, 2]], atol=1e-9
    )
