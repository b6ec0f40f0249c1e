"""edge.body.shape_fit: recover bone lengths from synthetic T-pose keypoints of made-up and real subjects."""

import numpy as np
import pytest

from edge.body.fk import forward_kinematics
from edge.body.keypoints import coco17_from_body
from edge.body.make_mean_body import first_trials, subject_shapes
from edge.body.rotations import axis_angle_to_matrix, rotation_angle_deg
from edge.body.shape import MEAN_BODY, BodyShape
from edge.body.shape_fit import (
    DIRECT_BONES,
    ShapeFitError,
    ShapeFitSettings,
    fit_shape_tpose,
    sample_proxy_surface,
)
from edge.body.skeleton import N_JOINTS
from edge.mocap.retarget import Motion
from edge.paths import shared_data_dir
from edge.synth.stereo import OAK_D, PlacementSettings, synthesize_keypoints

DIRECT = [b - 1 for b in DIRECT_BONES]
# The subject faces the camera 3 m away: body +X (left) -> camera +x, +Y (up) -> camera -y, +Z -> camera -z.
ROT_CAMERA_FROM_FACING = np.diag([1.0, -1.0, -1.0])


def _tpose_scene(
    shape: BodyShape,
    rng: np.random.Generator,
    n_frames: int = 90,
    noise_m: float = 0.0,
    pose_rad: float = 0.08,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A held, roughly-T pose seen from the camera: keypoints (T, 17, 3), conf (T, 17), the true
    camera-from-body rotation, joints (24, 3)."""
    rot = np.tile(np.eye(3), (1, N_JOINTS, 1, 1))
    rot[0, 1:] = axis_angle_to_matrix(rng.normal(0, pose_rad, (N_JOINTS - 1, 3)))
    rot_camera_from_body = ROT_CAMERA_FROM_FACING @ axis_angle_to_matrix(rng.normal(0, 0.2, 3))
    rot[0, 0] = rot_camera_from_body
    pos, rot_world = forward_kinematics(rot, shape, np.array([[0.2, -0.1, 3.0]]))
    keypoints = np.repeat(coco17_from_body(pos, rot_world), n_frames, axis=0)
    keypoints = keypoints + rng.normal(0, noise_m, keypoints.shape)
    return keypoints, np.ones(keypoints.shape[:2]), rot_camera_from_body, pos[0]


def _odd_body(rng: np.random.Generator) -> BodyShape:
    return MEAN_BODY.scaled(1.08 * np.exp(rng.normal(0, 0.06, 23)))


def test_exact_keypoints_recover_the_observed_bones() -> None:
    rng = np.random.default_rng(0)
    true = _odd_body(rng)
    keypoints, conf, rot_true, _ = _tpose_scene(true, rng)
    fit = fit_shape_tpose(keypoints, conf)
    err_m = np.abs(fit.shape.bone_lengths_m - true.bone_lengths_m)
    assert err_m[DIRECT].max() < 0.01
    assert np.abs(MEAN_BODY.bone_lengths_m - true.bone_lengths_m)[DIRECT].mean() > 0.02  # the test has teeth
    assert fit.residual_m < 0.005
    assert rotation_angle_deg(fit.rot_camera_from_body, rot_true) < 10.0
    assert fit.rot_local.shape == (24, 3, 3) and fit.root_pos_m.shape == (3,)


def test_noisy_keypoints_recover_within_three_cm() -> None:
    rng = np.random.default_rng(1)
    true = _odd_body(rng)
    keypoints, conf, _, _ = _tpose_scene(true, rng, noise_m=0.02)
    fit = fit_shape_tpose(keypoints, conf)
    err_m = np.abs(fit.shape.bone_lengths_m - true.bone_lengths_m)
    assert err_m[DIRECT].max() < 0.03
    assert err_m[DIRECT].mean() < 0.015
    assert 0.02 < fit.residual_m < 0.05  # ~ sqrt(3) x 2 cm of per-frame noise: the residual reports it


def test_low_confidence_frames_are_ignored() -> None:
    rng = np.random.default_rng(2)
    true = _odd_body(rng)
    keypoints, conf, _, _ = _tpose_scene(true, rng, n_frames=40)
    keypoints[:10] += rng.normal(0, 0.5, keypoints[:10].shape)  # garbage, but reported with confidence 0
    conf[:10] = 0.0
    keypoints[10, 3] = np.nan  # a lost keypoint
    fit = fit_shape_tpose(keypoints, conf)
    assert np.abs(fit.shape.bone_lengths_m - true.bone_lengths_m)[DIRECT].max() < 0.01


def test_refuses_too_few_keypoints_and_bad_shapes() -> None:
    with pytest.raises(ShapeFitError, match=r"\(10, 17, 2\)"):
        fit_shape_tpose(np.zeros((10, 17, 2)), np.ones((10, 17)))
    with pytest.raises(ShapeFitError, match="only 0 keypoints"):
        fit_shape_tpose(np.zeros((10, 17, 3)), np.zeros((10, 17)))


@pytest.fixture(scope="module")
def real_shapes() -> list[tuple[str, str, np.ndarray]]:
    """(subject, file, (23,) bone lengths) of every subject with its own skeleton (edge.mocap.retarget)."""
    return subject_shapes(first_trials(shared_data_dir() / "mocap"))


def _leave_one_out_prior(lengths: np.ndarray, k: int) -> BodyShape:
    """The mean of all subjects' bone lengths (S, 23) but subject k's, so that k is held back from it."""
    others = np.delete(lengths, k, axis=0)
    # Leave out the cgspeed conversions' zero thorax/wrist votes, as make_mean_body does.
    votes = (others > 1e-3) | ~(others > 1e-3).any(axis=0)
    return BodyShape(np.where(votes, others, 0.0).sum(axis=0) / votes.sum(axis=0))


def test_held_back_real_subjects_beat_the_mean_body(real_shapes: list[tuple[str, str, np.ndarray]]) -> None:
    shapes = real_shapes
    lengths = np.array([s[2] for s in shapes])  # (S, 23)
    rng = np.random.default_rng(3)
    fit_err, mean_err = [], []
    for k in range(len(shapes)):
        prior = _leave_one_out_prior(lengths, k)
        true = BodyShape(lengths[k])
        keypoints, conf, _, _ = _tpose_scene(true, rng, noise_m=0.01)
        fit = fit_shape_tpose(keypoints, conf, settings=ShapeFitSettings(prior=prior))
        fit_err.append(np.abs(fit.shape.bone_lengths_m - true.bone_lengths_m)[DIRECT])
        mean_err.append(np.abs(prior.bone_lengths_m - true.bone_lengths_m)[DIRECT])
    fit_mm, mean_mm = 1000 * np.mean(fit_err), 1000 * np.mean(mean_err)
    assert len(shapes) >= 10
    assert fit_mm < 0.3 * mean_mm, (fit_mm, mean_mm)
    assert fit_mm < 6.0


def test_point_cloud_keeps_or_improves_the_fit() -> None:
    rng = np.random.default_rng(4)
    true = _odd_body(rng)
    keypoints, conf, _, joints = _tpose_scene(true, rng, n_frames=30, noise_m=0.03)
    points = sample_proxy_surface(joints, rng, 1500) + rng.normal(0, 0.005, (1500, 3))
    without = fit_shape_tpose(keypoints, conf)
    with_cloud = fit_shape_tpose(keypoints, conf, points)
    err_without = np.abs(without.shape.bone_lengths_m - true.bone_lengths_m)[DIRECT].mean()
    err_with = np.abs(with_cloud.shape.bone_lengths_m - true.bone_lengths_m)[DIRECT].mean()
    assert err_with <= err_without + 0.002, (err_with, err_without)


def test_held_back_subjects_from_synthesised_stereo_tpose(
    real_shapes: list[tuple[str, str, np.ndarray]],
) -> None:
    # The test: each real subject of cmu_asfamc (its own bone lengths from its skeleton) holds a
    # T-pose for 3 s in front of a virtual OAK-D 2.5-3.5 m away; the runtime's lifting gives p_C, which is
    # all the fit sees. The prior is the mean of the OTHER subjects (leave-one-out).
    shapes = real_shapes
    lengths = np.array([s[2] for s in shapes])  # (S, 23)
    held_back = [k for k, (_, path, _) in enumerate(shapes) if "cmu_asfamc" in path]
    fps, n_frames = 60.0, 180
    placement = PlacementSettings(distance_range_m=(2.5, 3.5), azimuth_spread_deg=15.0)
    rng = np.random.default_rng(5)
    fit_err, mean_err = [], []
    for k in held_back:
        true = BodyShape(lengths[k])
        # A held pose is not a frozen one: a small fixed deviation from the template plus a slow sway.
        rot_local = np.tile(np.eye(3), (n_frames, N_JOINTS, 1, 1))
        sway = np.sin(2 * np.pi * 0.3 * np.arange(n_frames) / fps)[:, None, None]  # (T, 1, 1)
        offset_rad = rng.normal(0, 0.04, (1, N_JOINTS - 1, 3))
        sway_rad = rng.normal(0, 0.02, (1, N_JOINTS - 1, 3))
        pose = offset_rad + sway * sway_rad  # (T, 23, 3) axis-angle
        rot_local[:, 1:] = axis_angle_to_matrix(pose)
        pelvis_height_m = -true.rest_positions_m()[:, 1].min() + 0.05  # foot joints ~5 cm above the floor
        motion = Motion(
            name=f"tpose_{shapes[k][0]}",
            subject=shapes[k][0],
            source="generic",
            fps=fps,
            rot_local=rot_local,
            root_pos_m=np.tile([0.0, pelvis_height_m, 0.0], (n_frames, 1)),
            shape=true,
            shape_is_subjects_own=True,
            unmapped_joints=[],
            fps_source=fps,
        )
        obs = synthesize_keypoints(motion, OAK_D, rng, "stereo", placement=placement)
        prior = _leave_one_out_prior(lengths, k)
        fit = fit_shape_tpose(obs.p_c_m, obs.conf, settings=ShapeFitSettings(prior=prior))
        fit_err.append(np.abs(fit.shape.bone_lengths_m - true.bone_lengths_m)[DIRECT])
        mean_err.append(np.abs(prior.bone_lengths_m - true.bone_lengths_m)[DIRECT])
    fit_mm, mean_mm = 1000 * np.mean(fit_err), 1000 * np.mean(mean_err)
    print(f"{len(held_back)} subjects, observed bones: fit {fit_mm:.1f} mm, mean body {mean_mm:.1f} mm")
    assert len(held_back) >= 8
    assert fit_mm < 0.4 * mean_mm, (fit_mm, mean_mm)
    assert fit_mm < 8.0
