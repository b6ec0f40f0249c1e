"""The evaluation metrics on cases with known answers, with scipy's Rotation as the rotation oracle."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from edge.body.skeleton import FOOT_JOINTS, JOINT_INDEX, N_JOINTS, PARENTS
from edge.eval import metrics
from edge.eval.metrics import (
    MetricInputError,
    angle_deg,
    contact_counts,
    contact_scores,
    fs_mm,
    jerk_km_s3,
    joint_errors_mm,
    jpe_mm,
    per_joint_mm,
    pose_jerk_km_s3,
    sip_deg,
    te_cm,
)
from edge.synth.contact import foot_contact


def toy_offsets_m(seed: int = 0) -> np.ndarray:
    """Hand-made rest offsets (24, 3): random but fixed, so no test depends on the mean body."""
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-0.3, 0.3, (N_JOINTS, 3))
    offsets[0] = 0.0
    return offsets


def rest_pose(n_frames: int) -> np.ndarray:
    return np.broadcast_to(np.eye(3), (n_frames, N_JOINTS, 3, 3)).copy()


def with_joint_rotated(n_frames: int, joint: int, rotvec: list[float]) -> np.ndarray:
    pose = rest_pose(n_frames)
    pose[:, joint] = Rotation.from_rotvec(rotvec).as_matrix()
    return pose


def test_jpe_of_a_90_degree_knee_rotation_matches_hand_computation() -> None:
    offsets = toy_offsets_m()
    rot = Rotation.from_rotvec([np.pi / 2, 0.0, 0.0]).as_matrix()
    knee, ankle, foot = 4, 7, 10
    assert PARENTS[ankle] == knee and PARENTS[foot] == ankle
    # Only the ankle and the foot below the rotated knee move; the ankle's own rotation is masked anyway.
    err_ankle = np.linalg.norm(rot @ offsets[ankle] - offsets[ankle])
    chain = offsets[ankle] + offsets[foot]
    err_foot = np.linalg.norm(rot @ chain - chain)
    expected_mm = (err_ankle + err_foot) / N_JOINTS * 1000.0
    pred = with_joint_rotated(5, knee, [np.pi / 2, 0.0, 0.0])
    assert jpe_mm(pred, rest_pose(5), offsets) == pytest.approx(expected_mm, rel=1e-12)
    assert expected_mm > 1.0


def test_jpe_ignores_the_masked_joints_and_the_root() -> None:
    offsets = toy_offsets_m()
    for joint in metrics.IGNORED_JOINTS:
        pred = with_joint_rotated(3, joint, [0.3, -1.0, 0.5])
        assert jpe_mm(pred, rest_pose(3), offsets) == pytest.approx(0.0, abs=1e-12)
        assert angle_deg(pred, rest_pose(3)) == pytest.approx(0.0, abs=1e-9)
    # ... and an unmasked joint does count.
    assert jpe_mm(with_joint_rotated(3, 1, [0.0, 0.0, 1.0]), rest_pose(3), offsets) > 1.0


def test_angle_and_sip_of_a_90_degree_shoulder_rotation() -> None:
    shoulder = 16
    pred = with_joint_rotated(4, shoulder, [0.0, 0.0, np.pi / 2])
    # Global error 90 deg at the shoulder and everything below it: elbow 18, wrist 20, hand 22.
    assert angle_deg(pred, rest_pose(4)) == pytest.approx(4 * 90.0 / N_JOINTS, rel=1e-9)
    assert sip_deg(pred, rest_pose(4)) == pytest.approx(90.0 / 4, rel=1e-9)


def test_angle_matches_scipy_on_random_poses() -> None:
    rng = np.random.default_rng(3)
    n = 6
    pred = Rotation.random(n * N_JOINTS, random_state=rng).as_matrix().reshape(n, N_JOINTS, 3, 3)
    true = Rotation.random(n * N_JOINTS, random_state=rng).as_matrix().reshape(n, N_JOINTS, 3, 3)

    def global_rotations(pose: np.ndarray) -> list[list[Rotation]]:
        out = []
        for frame in pose:
            frame = frame.copy()
            frame[list(metrics.IGNORED_JOINTS)] = np.eye(3)
            glob: list[Rotation] = []
            for j in range(N_JOINTS):
                local = Rotation.from_matrix(frame[j])
                glob.append(local if PARENTS[j] < 0 else glob[PARENTS[j]] * local)
            out.append(glob)
        return out

    gp, gt = global_rotations(pred), global_rotations(true)
    errors = np.array(
        [[np.degrees((gp[t][j].inv() * gt[t][j]).magnitude()) for j in range(N_JOINTS)] for t in range(n)]
    )
    assert angle_deg(pred, true) == pytest.approx(errors.mean(), rel=1e-9)
    assert sip_deg(pred, true) == pytest.approx(errors[:, list(metrics.SIP_JOINTS)].mean(), rel=1e-9)


def test_te_of_a_constant_10_cm_offset_is_10_cm() -> None:
    rng = np.random.default_rng(1)
    root_true_m = rng.normal(0, 2, (50, 3))
    direction = np.array([2.0, -1.0, 2.0]) / 3.0
    assert te_cm(root_true_m + 0.10 * direction, root_true_m) == pytest.approx(10.0, rel=1e-12)
    assert te_cm(root_true_m, root_true_m) == 0.0


def test_jerk_of_a_cubic_trajectory() -> None:
    fps = 60.0
    t_s = np.arange(100) / fps
    c_mps3 = 2500.0  # x = c t^3 has jerk 6 c = 15 km/s^3
    pos_m = np.zeros((100, 2, 3))
    pos_m[:, 0, 0] = c_mps3 * t_s**3
    pos_m[:, 1, 2] = -c_mps3 * t_s**3 + 3.0 * t_s**2 - t_s  # lower orders add no jerk
    assert jerk_km_s3(pos_m, fps) == pytest.approx(6 * c_mps3 / 1000.0, rel=1e-6)
    # A straight line at constant speed has none.
    assert jerk_km_s3(np.cumsum(np.ones((10, 1, 3)), axis=0), fps) == pytest.approx(0.0, abs=1e-6)


def test_pose_jerk_of_a_still_pose_is_zero_and_of_a_moving_one_positive() -> None:
    offsets = toy_offsets_m()
    assert pose_jerk_km_s3(rest_pose(10), offsets, 60.0) == pytest.approx(0.0, abs=1e-12)
    moving = rest_pose(10)
    moving[:, 1] = Rotation.from_rotvec(np.outer(np.arange(10) ** 3 * 1e-3, [1.0, 0, 0])).as_matrix()
    assert pose_jerk_km_s3(moving, offsets, 60.0) > 0.01


def test_foot_skating_of_a_sliding_foot() -> None:
    n = 30
    pos_m = np.zeros((n, N_JOINTS, 3))
    left, right = FOOT_JOINTS
    pos_m[:, left, 0] = 0.004 * np.arange(n)  # slides 4 mm per frame
    pos_m[:, right, 2] = 0.5 * np.arange(n)  # swings fast, but never in contact
    contact = np.zeros((n, 2), dtype=bool)
    contact[5:20, 0] = True
    assert fs_mm(pos_m, contact) == pytest.approx(4.0, rel=1e-9)
    # A planted foot does not skate; no contact at all gives nothing to average.
    assert fs_mm(np.zeros((n, N_JOINTS, 3)), contact) == 0.0
    assert np.isnan(fs_mm(pos_m, np.zeros((n, 2), dtype=bool)))


def test_foot_skating_against_contact_labels_from_the_true_motion() -> None:
    # Truth: the left foot stands still for 1 s, then walks off at 1 m/s; the right one always swings.
    fps, n = 60.0, 120
    left, right = FOOT_JOINTS
    pos_true_m = np.zeros((n, N_JOINTS, 3))
    pos_true_m[60:, left, 2] = (np.arange(60) + 1) / fps
    pos_true_m[:, right, 0] = np.arange(n) / fps
    contact = foot_contact(pos_true_m, fps)
    assert contact[:55, 0].all() and not contact[65:, 0].any() and not contact[:, 1].any()
    # Prediction: that planted foot slides 3 mm per frame.
    pos_pred_m = pos_true_m.copy()
    pos_pred_m[:60, left, 0] = 0.003 * np.arange(60)
    assert fs_mm(pos_pred_m, contact) == pytest.approx(3.0, rel=1e-9)
    assert fs_mm(pos_true_m, contact) == pytest.approx(0.0, abs=1e-9)


def test_bad_shapes_name_the_value_and_the_expected_shape() -> None:
    with pytest.raises(MetricInputError, match=r"\(T, 24, 3, 3\)"):
        jpe_mm(np.zeros((3, 23, 3, 3)), rest_pose(3), toy_offsets_m())
    with pytest.raises(MetricInputError, match="rot_local_true"):
        angle_deg(rest_pose(3), rest_pose(4))
    with pytest.raises(MetricInputError, match="positive frame rate"):
        jerk_km_s3(np.zeros((5, 1, 3)), 0.0)
    with pytest.raises(MetricInputError, match=r"\(5, 2\)"):
        fs_mm(np.zeros((5, N_JOINTS, 3)), np.zeros((4, 2), dtype=bool))


def test_metrics_on_real_mocap() -> None:
    from edge.mocap.retarget import load_motion
    from edge.paths import shared_data_dir

    motion = load_motion(shared_data_dir() / "mocap" / "cmu_asfamc/16/16_22.bvh.gz")
    truth = motion.rot_local
    assert jpe_mm(truth, truth, motion.shape) == 0.0
    # The root's own rotation is masked: turning the whole body does not count.
    turned = truth.copy()
    turned[:, 0] = Rotation.from_euler("Y", 1.0).as_matrix() @ truth[:, 0]
    assert angle_deg(turned, truth) == pytest.approx(0.0, abs=1e-6)
    # The true feet, measured against their own contact labels, move less than the 0.25 m/s threshold
    # allows per frame (4.2 mm at 60 Hz), but not zero: a walking foot rolls.
    contact = foot_contact(motion.pos_world_m, motion.fps)
    assert 0.3 < contact.mean() < 0.8
    assert 0.0 < fs_mm(motion.pos_world_m, contact) < 0.25 / motion.fps * 1000.0
    # Walking is smooth: its pose jerk is a few km/s^3 at most, far below a jittery estimate's.
    assert 0.05 < pose_jerk_km_s3(truth, motion.shape, motion.fps) < 5.0
    rng = np.random.default_rng(0)
    jittery = truth @ Rotation.from_rotvec(
        rng.normal(0, 0.02, truth.shape[:2] + (3,)).reshape(-1, 3)
    ).as_matrix().reshape(truth.shape)
    assert pose_jerk_km_s3(jittery, motion.shape, motion.fps) > 3 * pose_jerk_km_s3(
        truth, motion.shape, motion.fps
    )


def test_per_joint_errors_average_to_the_jpe() -> None:
    offsets = toy_offsets_m(2)
    rng = np.random.default_rng(4)
    n = 7
    pred = Rotation.random(n * N_JOINTS, random_state=rng).as_matrix().reshape(n, N_JOINTS, 3, 3)
    true = Rotation.random(n * N_JOINTS, random_state=rng).as_matrix().reshape(n, N_JOINTS, 3, 3)
    errors = joint_errors_mm(pred, true, offsets)
    assert errors.shape == (n, N_JOINTS)
    per_joint = per_joint_mm(errors)
    assert per_joint.shape == (N_JOINTS,)
    np.testing.assert_allclose(per_joint, errors.mean(axis=0), rtol=1e-12)
    assert per_joint.mean() == pytest.approx(jpe_mm(pred, true, offsets), rel=1e-12)
    assert jpe_mm(pred, true, offsets) > 10.0
    # no frames: nothing to average, but still one value per joint
    empty = per_joint_mm(np.zeros((0, N_JOINTS)))
    assert empty.shape == (N_JOINTS,) and np.isnan(empty).all()


def test_a_joint_error_shows_on_that_joint_only() -> None:
    # The head is a leaf: turning the neck moves it and nothing else.
    offsets = toy_offsets_m()
    neck, head = JOINT_INDEX["Neck"], JOINT_INDEX["Head"]
    assert PARENTS[head] == neck and head not in PARENTS
    rotvec = [0.2, -0.9, 0.4]
    n = 5
    pred = with_joint_rotated(n, neck, rotvec)
    pred[:3, neck] = np.eye(3)  # wrong in 2 of the 5 frames only
    moved = Rotation.from_rotvec(rotvec).as_matrix() @ offsets[head] - offsets[head]
    expected = np.zeros(N_JOINTS)
    expected[head] = np.linalg.norm(moved) * 1000.0 * 2 / n
    assert expected[head] > 10.0
    np.testing.assert_allclose(
        per_joint_mm(joint_errors_mm(pred, rest_pose(n), offsets)), expected, atol=1e-9
    )


def test_contact_counts_and_scores_of_a_hand_made_case() -> None:
    pred = np.array([[1, 0], [1, 1], [0, 1], [0, 0], [1, 0], [1, 1]], dtype=bool)
    true = np.array([[1, 0], [0, 1], [1, 1], [0, 0], [1, 1], [0, 0]], dtype=bool)
    # TP: (0,L) (1,R) (2,R) (4,L) = 4; FP: (1,L) (5,L) (5,R) = 3; FN: (2,L) (4,R) = 2
    assert contact_counts(pred, true) == (4, 3, 2)
    precision, recall, f1 = contact_scores(4, 3, 2)
    assert precision == pytest.approx(4 / 7) and recall == pytest.approx(4 / 6)
    assert f1 == pytest.approx(2 * precision * recall / (precision + recall), rel=1e-12)
    assert contact_scores(*contact_counts(true, true)) == (1.0, 1.0, 1.0)


def test_contact_scores_are_nan_where_there_is_nothing_to_count() -> None:
    assert all(np.isnan(v) for v in contact_scores(0, 0, 0))
    # nothing predicted: no precision, but the missed contacts give recall and F1 of 0
    precision, recall, f1 = contact_scores(*contact_counts(np.zeros((4, 2), bool), np.ones((4, 2), bool)))
    assert np.isnan(precision) and recall == 0.0 and f1 == 0.0
    # nothing true: no recall, and every prediction is a false positive
    precision, recall, f1 = contact_scores(*contact_counts(np.ones((4, 2), bool), np.zeros((4, 2), bool)))
    assert precision == 0.0 and np.isnan(recall) and f1 == 0.0


def test_new_metrics_refuse_bad_shapes() -> None:
    with pytest.raises(MetricInputError, match=r"expected \(T, 2\)"):
        contact_counts(np.zeros((5, 2), bool), np.zeros((4, 2), bool))
    with pytest.raises(MetricInputError, match=r"expected \(T, 2\)"):
        contact_counts(np.zeros((5, 3), bool), np.zeros((5, 3), bool))
    with pytest.raises(MetricInputError, match=r"expected \(T, 2\)"):
        contact_counts(np.zeros(5, bool), np.zeros(5, bool))
    with pytest.raises(MetricInputError, match="rot_local_true"):
        joint_errors_mm(rest_pose(3), rest_pose(4), toy_offsets_m())
    with pytest.raises(MetricInputError, match=r"\(T, 24, 3, 3\)"):
        joint_errors_mm(np.zeros((3, 23, 3, 3)), rest_pose(3), toy_offsets_m())
