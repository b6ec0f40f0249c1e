"""edge.body.ik: swing and fraction against scipy, keypoint_ik on exact inputs, and its eval method."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from edge.body.fk import forward_kinematics
from edge.body.ik import fraction, keypoint_ik, swing
from edge.body.keypoints import coco17_from_body
from edge.body.shape import MEAN_BODY, BodyShape
from edge.body.skeleton import IMU_JOINTS, IMU_SITE_ORDER, JOINT_INDEX, N_BONES, N_JOINTS, PARENTS
from edge.eval.harness import EvalSettings, evaluate
from edge.mocap.retarget import Motion, load_motion
from edge.paths import shared_data_dir

J = JOINT_INDEX
REAL_FILE = "cmu_asfamc/16/16_22.bvh.gz"  # a 2.5 s walk with the subject's own bone lengths
POD_JOINTS: list[int] = [IMU_JOINTS[site] for site in IMU_SITE_ORDER]
HIPS_KNEES = [J["L_Hip"], J["R_Hip"], J["L_Knee"], J["R_Knee"]]
SHOULDERS_ELBOWS = [J["L_Shoulder"], J["R_Shoulder"], J["L_Elbow"], J["R_Elbow"]]
# (joint, child): thighs and upper arms, whose direction the keypoints fix exactly
SEGMENTS = [(J["L_Hip"], J["L_Knee"]), (J["R_Hip"], J["R_Knee"])]
SEGMENTS += [(J["L_Shoulder"], J["L_Elbow"]), (J["R_Shoulder"], J["R_Elbow"])]
# what the camera shapes when everything is seen: trunk, collars, and the limb chains
SEEN_JOINTS = {J[n] for n in ("Spine1", "Spine2", "Spine3", "L_Collar", "R_Collar")}
SEEN_JOINTS |= set(HIPS_KNEES) | set(SHOULDERS_ELBOWS)
# an arbitrary camera: p_frame = ROT_FRAME_FROM_WORLD p_world + T_FRAME_FROM_WORLD_M
ROT_FRAME_FROM_WORLD = Rotation.from_rotvec([0.4, -1.2, 2.0]).as_matrix()
T_FRAME_FROM_WORLD_M = np.array([0.3, -0.2, 3.5])


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def angle_rad(rot: np.ndarray) -> np.ndarray:
    return np.linalg.norm(Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec(), axis=-1)


# --- swing and fraction ----------------------------------------------------------------------------


def test_swing_takes_a_to_b_by_the_smallest_rotation() -> None:
    rng = np.random.default_rng(0)
    a, b = unit(rng.normal(size=(200, 3))), unit(rng.normal(size=(200, 3)))
    rot = swing(a, b)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", rot, a), b, atol=1e-12)
    np.testing.assert_allclose(
        rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    # smallest: its angle is the angle between a and b (any other rotation taking a to b turns more)
    rotvec = Rotation.from_matrix(rot).as_rotvec()
    between = np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))
    np.testing.assert_allclose(np.linalg.norm(rotvec, axis=-1), between, atol=1e-9)
    # ... about an axis perpendicular to both
    axis = unit(rotvec)
    np.testing.assert_allclose(np.sum(axis * a, axis=-1), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.sum(axis * b, axis=-1), 0.0, atol=1e-9)


def test_swing_of_equal_and_opposite_vectors() -> None:
    rng = np.random.default_rng(1)
    # the axes themselves hit both branches of the perpendicular fallback (|a_x| < 0.9 or not)
    a = np.concatenate([np.eye(3), -np.eye(3), unit(rng.normal(size=(20, 3)))])
    np.testing.assert_allclose(swing(a, a), np.broadcast_to(np.eye(3), (len(a), 3, 3)), atol=1e-12)
    rot = swing(a, -a)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", rot, a), -a, atol=1e-12)
    rotvec = Rotation.from_matrix(rot).as_rotvec()
    np.testing.assert_allclose(np.linalg.norm(rotvec, axis=-1), np.pi, atol=1e-9)
    np.testing.assert_allclose(np.sum(unit(rotvec) * a, axis=-1), 0.0, atol=1e-9)  # a half turn, not a twist
    # one batch mixing equal, opposite and generic pairs gives each its own answer
    b = np.stack([a[0], -a[1], a[7]])
    mixed = swing(np.stack([a[0], a[1], a[6]]), b)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", mixed, np.stack([a[0], a[1], a[6]])), b, atol=1e-12)


def test_fraction_half_applied_twice_is_the_rotation() -> None:
    rot = Rotation.random(300, random_state=2).as_matrix()  # angles up to pi
    half = fraction(rot, 0.5)
    np.testing.assert_allclose(half @ half, rot, atol=1e-9)
    np.testing.assert_allclose(angle_rad(half), 0.5 * angle_rad(rot), atol=1e-9)
    third = fraction(rot, 1.0 / 3.0)
    np.testing.assert_allclose(third @ third @ third, rot, atol=1e-9)
    np.testing.assert_allclose(fraction(rot, 0.0), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)


# --- keypoint_ik on exact inputs ----------------------------------------------------------------------


def exact_inputs(
    rot_local: np.ndarray, shape: BodyShape, root_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What a perfect camera and perfect pods would report, in the arbitrary camera frame:
    (keypoints (T, 17, 3), conf (T, 17), pods (T, 6, 3, 3), true joints relative to the root (T, 24, 3),
    true global rotations (T, 24, 3, 3))."""
    pos_m, rot_world = forward_kinematics(rot_local, shape, root_m)
    rot_fw = ROT_FRAME_FROM_WORLD
    keypoints_m = coco17_from_body(pos_m, rot_world) @ rot_fw.T + T_FRAME_FROM_WORLD_M
    rot_frame = rot_fw @ rot_world
    joints_m = (pos_m - pos_m[:, :1]) @ rot_fw.T
    return keypoints_m, np.ones(keypoints_m.shape[:2]), rot_frame[:, POD_JOINTS], joints_m, rot_frame


def random_pose(rng: np.random.Generator, n_frames: int, trunk_at_rest: bool) -> np.ndarray:
    """(T, 24, 3, 3): any pelvis orientation, limbs and head turned by tens of degrees; the spine and
    collars at rest when `trunk_at_rest` (the trunk keypoint_ik models exactly)."""
    rot_local = Rotation.from_rotvec(rng.normal(0.0, 0.5, (n_frames * N_JOINTS, 3))).as_matrix()
    rot_local = rot_local.reshape(n_frames, N_JOINTS, 3, 3)
    rot_local[:, 0] = Rotation.random(n_frames, random_state=rng).as_matrix()
    if trunk_at_rest:
        rot_local[:, [J["Spine1"], J["Spine2"], J["Spine3"], J["L_Collar"], J["R_Collar"]]] = np.eye(3)
    return rot_local


@pytest.fixture(scope="module")
def odd_shape() -> BodyShape:
    # every bone its own length, so a solver that used the mean body would miss
    return MEAN_BODY.scaled(np.random.default_rng(7).uniform(0.85, 1.15, N_BONES))


@pytest.fixture(scope="module")
def motion() -> Motion:
    path = shared_data_dir() / "mocap" / REAL_FILE
    assert path.is_file(), f"{path} missing: set SIPOSE_DATA to the shared data folder"
    return load_motion(path)


def test_exact_inputs_of_a_rest_trunk_pose_recover_the_limb_joints(odd_shape: BodyShape) -> None:
    rng = np.random.default_rng(3)
    rot_local = random_pose(rng, 40, trunk_at_rest=True)
    keypoints_m, conf, pods, joints_m, _ = exact_inputs(rot_local, odd_shape, rng.normal(0, 1, (40, 3)))
    # the trunk's fixed point converged (the shipped single step starts from the pods' guess)
    local, seen = keypoint_ik(keypoints_m, conf, pods, odd_shape, trunk_iterations=30)
    pos_m, _ = forward_kinematics(local, odd_shape)
    limbs = HIPS_KNEES + SHOULDERS_ELBOWS
    np.testing.assert_allclose(pos_m[:, limbs], joints_m[:, limbs], atol=1e-6)  # 1 um
    np.testing.assert_array_equal(np.flatnonzero(seen.all(axis=0)), sorted(SEEN_JOINTS))
    assert not seen[:, sorted(set(range(N_JOINTS)) - SEEN_JOINTS)].any()


def test_exact_inputs_of_real_mocap_recover_the_limb_joints(motion: Motion) -> None:
    keypoints_m, conf, pods, joints_m, _ = exact_inputs(motion.rot_local, motion.shape, motion.root_pos_m)
    local, seen = keypoint_ik(keypoints_m, conf, pods, motion.shape)
    pos_m, _ = forward_kinematics(local, motion.shape)
    # hips hang off the pelvis pod and the thighs point at the knee keypoints: exact
    np.testing.assert_allclose(pos_m[:, HIPS_KNEES], joints_m[:, HIPS_KNEES], atol=1e-6)
    # every thigh and upper arm points exactly the true way, with its true length
    for joint, child in SEGMENTS:
        np.testing.assert_allclose(
            pos_m[:, child] - pos_m[:, joint], joints_m[:, child] - joints_m[:, joint], atol=1e-9
        )
    # the shoulders hang off the solved spine, which bends evenly where the mocap's does not: measured
    # 25.2 mm at most on this walk (so the elbows too, their upper arms being exact)
    error_mm = np.linalg.norm(pos_m - joints_m, axis=-1) * 1000.0
    assert error_mm[:, SHOULDERS_ELBOWS].max() < 40.0
    assert error_mm[:, SHOULDERS_ELBOWS].mean() < 15.0
    assert seen[:, sorted(SEEN_JOINTS)].all()


def test_pods_are_reproduced_exactly_as_global_rotations(motion: Motion) -> None:
    keypoints_m, conf, pods, _, _ = exact_inputs(motion.rot_local, motion.shape, motion.root_pos_m)
    local, _ = keypoint_ik(keypoints_m, conf, pods, motion.shape)
    _, rot_global = forward_kinematics(local, motion.shape)
    pelvis, head = IMU_SITE_ORDER.index("pelvis"), IMU_SITE_ORDER.index("head")
    np.testing.assert_allclose(rot_global[:, 0], pods[:, pelvis], atol=1e-12)
    np.testing.assert_allclose(rot_global[:, J["Head"]], pods[:, head], atol=1e-12)
    # the limb pods too: exact keypoints agree with them, so nothing turns them
    np.testing.assert_allclose(rot_global[:, POD_JOINTS], pods, atol=1e-9)


def test_unseen_keypoints_leave_the_limbs_to_the_pods(odd_shape: BodyShape) -> None:
    rng = np.random.default_rng(4)
    rot_local = random_pose(rng, 10, trunk_at_rest=False)
    keypoints_m, _, pods, _, _ = exact_inputs(rot_local, odd_shape, rng.normal(0, 1, (10, 3)))
    unseen = np.zeros(keypoints_m.shape[:2])
    local, seen = keypoint_ik(keypoints_m, unseen, pods, odd_shape)
    assert not seen.any()
    # a straight knee and elbow: the thigh and upper arm turn with the pod below them
    hinges = [J["L_Knee"], J["R_Knee"], J["L_Elbow"], J["R_Elbow"]]
    np.testing.assert_allclose(local[:, hinges], np.broadcast_to(np.eye(3), (10, 4, 3, 3)), atol=1e-12)
    # the keypoints of confidence 0 are not read at all: garbage there gives the same pose
    garbage_m = rng.normal(0, 5, keypoints_m.shape)
    again, _ = keypoint_ik(garbage_m, unseen, pods, odd_shape)
    np.testing.assert_allclose(again, local, atol=1e-12)
    # the pods still hold: pelvis, head and the four limb segments
    _, rot_global = forward_kinematics(local, odd_shape)
    np.testing.assert_allclose(rot_global[:, POD_JOINTS], pods, atol=1e-12)


def test_one_unseen_knee_drops_only_that_leg(odd_shape: BodyShape) -> None:
    rng = np.random.default_rng(5)
    rot_local = random_pose(rng, 10, trunk_at_rest=True)
    keypoints_m, conf, pods, joints_m, _ = exact_inputs(rot_local, odd_shape, np.zeros((10, 3)))
    conf[:, 13] = 0.0  # left_knee
    local, seen = keypoint_ik(keypoints_m, conf, pods, odd_shape, trunk_iterations=30)
    assert not seen[:, [J["L_Hip"], J["L_Knee"]]].any() and seen[:, [J["R_Hip"], J["R_Knee"]]].all()
    np.testing.assert_allclose(local[:, J["L_Knee"]], np.broadcast_to(np.eye(3), (10, 3, 3)), atol=1e-12)
    pos_m, _ = forward_kinematics(local, odd_shape)
    right = [J["R_Knee"], J["L_Elbow"], J["R_Elbow"]]
    np.testing.assert_allclose(pos_m[:, right], joints_m[:, right], atol=1e-6)
    # the random knees bend, so a straight one misses the true knee
    assert np.linalg.norm(pos_m[:, J["L_Knee"]] - joints_m[:, J["L_Knee"]], axis=-1).mean() > 0.02


def test_local_rotations_do_not_depend_on_the_frame(motion: Motion) -> None:
    keypoints_m, conf, pods, _, _ = exact_inputs(motion.rot_local, motion.shape, motion.root_pos_m)
    # noisy keypoints, so the solver works on inputs that do not agree with the pods
    keypoints_m = keypoints_m + np.random.default_rng(6).normal(0, 0.03, keypoints_m.shape)
    local, seen = keypoint_ik(keypoints_m, conf, pods, motion.shape)
    turn = Rotation.from_rotvec([-2.0, 0.7, 0.3]).as_matrix()
    local_turned, seen_turned = keypoint_ik(
        keypoints_m @ turn.T + [5.0, -1.0, 2.0], conf, turn @ pods, motion.shape
    )
    np.testing.assert_allclose(local_turned[:, 1:], local[:, 1:], atol=1e-9)
    np.testing.assert_allclose(local_turned[:, 0], turn @ local[:, 0], atol=1e-9)
    np.testing.assert_array_equal(seen_turned, seen)


def test_leading_dims(odd_shape: BodyShape) -> None:
    rng = np.random.default_rng(8)
    rot_local = random_pose(rng, 6, trunk_at_rest=False)
    keypoints_m, conf, pods, _, _ = exact_inputs(rot_local, odd_shape, rng.normal(0, 1, (6, 3)))
    conf[:, [3, 9, 14]] = 0.0  # some chains unseen, so both branches are taken
    local, seen = keypoint_ik(keypoints_m, conf, pods, odd_shape)
    assert local.shape == (6, N_JOINTS, 3, 3) and seen.shape == (6, N_JOINTS)
    for t in range(6):
        one, one_seen = keypoint_ik(keypoints_m[t], conf[t], pods[t], odd_shape)
        assert one.shape == (N_JOINTS, 3, 3)
        np.testing.assert_allclose(one, local[t], atol=1e-12)
        np.testing.assert_array_equal(one_seen, seen[t])
    grid, grid_seen = keypoint_ik(
        keypoints_m.reshape(2, 3, 17, 3), conf.reshape(2, 3, 17), pods.reshape(2, 3, 6, 3, 3), odd_shape
    )
    np.testing.assert_allclose(grid.reshape(local.shape), local, atol=1e-12)
    np.testing.assert_array_equal(grid_seen.reshape(seen.shape), seen)


def test_local_rotations_are_rotations_of_the_skeleton(motion: Motion) -> None:
    keypoints_m, conf, pods, _, _ = exact_inputs(motion.rot_local, motion.shape, motion.root_pos_m)
    local, _ = keypoint_ik(keypoints_m, conf, pods, motion.shape)
    eye = np.broadcast_to(np.eye(3), local.shape)
    np.testing.assert_allclose(local @ np.swapaxes(local, -1, -2), eye, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(local), 1.0, atol=1e-9)
    # nothing tells the ankles, feet, wrists and hands: they turn with their parents
    for name in ("L_Ankle", "R_Ankle", "L_Foot", "R_Foot", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand"):
        np.testing.assert_allclose(local[:, J[name]], eye[:, 0], atol=1e-12)
    assert PARENTS[J["L_Ankle"]] == J["L_Knee"]


# --- the keypoint_ik eval method ------------------------------------------------------------------


def test_keypoint_ik_method_on_real_mocap(motion: Motion) -> None:
    path = shared_data_dir() / "mocap" / REAL_FILE  # present: the motion fixture loaded it
    settings = EvalSettings(conditions=("ideal",), methods=("keypoint_ik", "rest_pose"), seconds_per_file=4)
    rows = evaluate([path], settings, progress=False)["conditions"]["ideal"]["methods"]
    ik, rest = rows["keypoint_ik"], rows["rest_pose"]
    # measured on this walk: JPE 18.5 mm (17-38 mm over seeds 0-4: the pods' noise), rest pose 232 mm
    assert ik["jpe_mm"] < 45.0
    assert ik["jpe_mm"] < 0.2 * rest["jpe_mm"]
    assert ik["angle_deg"] < 10.0  # measured 5.7
    assert ik["te_cm"] < 2.0  # measured 0.5: ideal hips and the pelvis pod
    # contact from its own feet, measured F1 0.86 (0.84-0.86 over seeds), precision 1.0
    assert ik["contact_f1"] > 0.8 and ik["contact_precision"] > 0.9
    assert rest["contact_f1"] is None  # the rest pose has no contact to score
    assert len(ik["per_joint_mm"]) == N_JOINTS
    assert np.mean(ik["per_joint_mm"]) == pytest.approx(ik["jpe_mm"], abs=0.01)


def test_an_evenly_bent_spine_is_found_by_the_trunks_fixed_point(odd_shape: BodyShape) -> None:
    """Spine1-3 each bent 10 deg forward and 5 deg sideways (the even bend keypoint_ik models): converged,
    the steps find each joint's bend and put the shoulders on their keypoints; a single step (the shipped
    setting) already cuts the error of its starting guess (the pods' pelvis-to-head turn)."""
    rng = np.random.default_rng(8)
    rot_local = random_pose(rng, 20, trunk_at_rest=True)
    bend = Rotation.from_rotvec([np.deg2rad(10.0), 0.0, np.deg2rad(5.0)]).as_matrix()
    rot_local[:, [J["Spine1"], J["Spine2"], J["Spine3"]]] = bend
    keypoints_m, conf, pods, joints_m, _ = exact_inputs(rot_local, odd_shape, np.zeros((20, 3)))
    spine = [J["Spine1"], J["Spine2"], J["Spine3"]]

    def spine_error_deg(iterations: int) -> float:
        local, _ = keypoint_ik(keypoints_m, conf, pods, odd_shape, trunk_iterations=iterations)
        diff = np.swapaxes(local[:, spine], -1, -2) @ rot_local[:, spine]
        return float(np.rad2deg(angle_rad(diff)).max())

    converged, _ = keypoint_ik(keypoints_m, conf, pods, odd_shape, trunk_iterations=40)
    pos_m, _ = forward_kinematics(converged, odd_shape)
    np.testing.assert_allclose(pos_m[:, SHOULDERS_ELBOWS], joints_m[:, SHOULDERS_ELBOWS], atol=1e-6)
    assert spine_error_deg(40) < 1e-4
    assert spine_error_deg(1) < 0.6 * spine_error_deg(0)
