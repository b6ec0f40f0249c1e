"""edge.body.fk: a hand-computed chain, a scipy-composed oracle, and the local<->global inverse."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from edge.body.fk import forward_kinematics, local_from_global
from edge.body.shape import MEAN_BODY, ShapeError
from edge.body.skeleton import N_JOINTS, PARENTS


def _identity_pose(n_frames: int) -> np.ndarray:
    return np.tile(np.eye(3), (n_frames, N_JOINTS, 1, 1))


def test_hand_computed_leg_chain() -> None:
    # Pelvis -> L_Hip (1) -> L_Knee (4) -> L_Ankle (7), every other offset zero.
    offsets = np.zeros((N_JOINTS, 3))
    offsets[1] = [0.1, 0.0, 0.0]
    offsets[4] = [0.0, -0.4, 0.0]
    offsets[7] = [0.0, -0.5, 0.0]
    rot = _identity_pose(1)
    rot[0, 0] = Rotation.from_euler("Y", 90, degrees=True).as_matrix()  # root turns to face +X
    rot[0, 1] = Rotation.from_euler("X", -90, degrees=True).as_matrix()  # hip flexes the thigh forward
    root = np.array([[1.0, 2.0, 3.0]])
    pos, rot_world = forward_kinematics(rot, offsets, root)
    # Root yaw +90 about Y maps x -> -z, z -> x. Hip at root + Ry(90)(0.1, 0, 0) = root + (0, 0, -0.1).
    np.testing.assert_allclose(pos[0, 1], [1.0, 2.0, 2.9], atol=1e-12)
    # Thigh rotated -90 about X: (0, -0.4, 0) -> (0, 0, 0.4) in the hip's parent frame,
    # then yawed -> (0.4, 0, 0).
    np.testing.assert_allclose(pos[0, 4], [1.4, 2.0, 2.9], atol=1e-12)
    # The knee has no rotation of its own: the shank continues along the thigh.
    np.testing.assert_allclose(pos[0, 7], [1.9, 2.0, 2.9], atol=1e-12)
    np.testing.assert_allclose(rot_world[0, 7], rot[0, 0] @ rot[0, 1], atol=1e-12)


def test_rest_pose_is_offsets_summed() -> None:
    pos, rot_world = forward_kinematics(_identity_pose(3), MEAN_BODY, np.zeros((3, 3)))
    np.testing.assert_allclose(pos[1], MEAN_BODY.rest_positions_m(), atol=1e-15)
    np.testing.assert_allclose(rot_world, _identity_pose(3))
    # The T-pose: wrists level with the shoulders and outward, ankles below the hips.
    rest = pos[0]
    assert rest[20, 0] - rest[16, 0] > 0.4 and rest[21, 0] - rest[17, 0] < -0.4
    assert rest[7, 1] < rest[4, 1] < rest[1, 1]


def test_matches_scipy_composed_recursion() -> None:
    rng = np.random.default_rng(5)
    n_frames = 7
    rot_local_r = Rotation.random(n_frames * N_JOINTS, random_state=rng)
    rot_local = rot_local_r.as_matrix().reshape(n_frames, N_JOINTS, 3, 3)
    root = rng.normal(size=(n_frames, 3))
    offsets = MEAN_BODY.offsets_m()
    pos, rot_world = forward_kinematics(rot_local, MEAN_BODY, root)
    for t in range(n_frames):
        world: list[Rotation] = []
        points: list[np.ndarray] = []
        for j in range(N_JOINTS):
            local = rot_local_r[t * N_JOINTS + j]
            if PARENTS[j] < 0:
                world.append(local)
                points.append(root[t])
            else:
                p = PARENTS[j]
                world.append(world[p] * local)
                points.append(points[p] + world[p].apply(offsets[j]))
        np.testing.assert_allclose(pos[t], np.array(points), atol=1e-12)
        np.testing.assert_allclose(rot_world[t], Rotation.concatenate(world).as_matrix(), atol=1e-12)


def test_bone_lengths_preserved_under_any_pose() -> None:
    rng = np.random.default_rng(9)
    rot = Rotation.random(5 * N_JOINTS, random_state=rng).as_matrix().reshape(5, N_JOINTS, 3, 3)
    pos, _ = forward_kinematics(rot, MEAN_BODY)
    lengths = np.linalg.norm(pos[:, 1:] - pos[:, list(PARENTS[1:])], axis=-1)  # (5, 23)
    np.testing.assert_allclose(lengths, np.broadcast_to(MEAN_BODY.bone_lengths_m, lengths.shape), atol=1e-12)


def test_local_from_global_inverts_fk() -> None:
    rng = np.random.default_rng(11)
    rot = Rotation.random(4 * N_JOINTS, random_state=rng).as_matrix().reshape(4, N_JOINTS, 3, 3)
    _, rot_world = forward_kinematics(rot, MEAN_BODY)
    np.testing.assert_allclose(local_from_global(rot_world), rot, atol=1e-12)


def test_bad_shapes_raise() -> None:
    with pytest.raises(ShapeError, match=r"\(3, 23, 3, 3\)"):
        forward_kinematics(np.zeros((3, 23, 3, 3)), MEAN_BODY)
    with pytest.raises(ShapeError, match="root_pos_m"):
        forward_kinematics(_identity_pose(3), MEAN_BODY, np.zeros((2, 3)))
    with pytest.raises(ShapeError, match="offsets_m"):
        forward_kinematics(_identity_pose(1), np.zeros((23, 3)))


def test_a_subset_of_joints_matches_the_full_fk() -> None:
    rng = np.random.default_rng(5)
    rot = Rotation.random(4 * N_JOINTS, random_state=rng).as_matrix().reshape(4, N_JOINTS, 3, 3)
    full_pos, full_rot = forward_kinematics(rot, MEAN_BODY)
    feet = (10, 11)
    pos, rot_world = forward_kinematics(rot, MEAN_BODY, joints=feet)
    chain = [0, 1, 2, 4, 5, 7, 8, 10, 11]  # the feet and their ancestors
    np.testing.assert_allclose(pos[:, chain], full_pos[:, chain], atol=1e-12)
    np.testing.assert_allclose(rot_world[:, chain], full_rot[:, chain], atol=1e-12)
    others = [j for j in range(N_JOINTS) if j not in chain]
    assert np.all(np.isnan(pos[:, others]))
