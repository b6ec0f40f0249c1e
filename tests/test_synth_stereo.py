"""The virtual stereo camera (edge.synth.stereo, keypoints, conditions): depth noise that grows as
z^2 / (f b), projection against cv2, out-of-view and self-occluded points, dropout segments, the
Gaussian conditions, seeded determinism, and a real mocap take."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from edge.body.fk import forward_kinematics
from edge.body.keypoints import (
    FACE_OFFSETS_HEAD_M,
    KeypointError,
    coco17_from_body,
    hip_centre,
    root_relative,
)
from edge.body.shape import MEAN_BODY
from edge.body.skeleton import COCO17_BODY_JOINTS, COCO17_INDEX, JOINT_INDEX
from edge.mocap.retarget import Motion, load_motion
from edge.paths import shared_data_dir
from edge.synth import SynthError
from edge.synth.conditions import (
    CONDITION_NAMES,
    DropoutSettings,
    UnknownConditionError,
    dropout_segments,
    parse_condition,
    segments_to_mask,
)
from edge.synth.stereo import (
    OAK_D,
    ZED2,
    DetectorSettings,
    look_at,
    observe_body,
    place_camera,
    synthesize_keypoints,
)

PELVIS_HEIGHT_M = 0.95
# Fixed confidence 1: the expected disparity noise is then exactly sqrt(2) * sigma_unshared_px.
CONF_ONE = DetectorSettings(conf_visible_range=(1.0, 1.0), conf_jitter=0.0)


def static_body(n_frames: int, fps: float = 60.0) -> Motion:
    """The mean body standing still in the T-pose, pelvis PELVIS_HEIGHT_M above the origin."""
    return Motion(
        name="static",
        subject="",
        source="generic",
        fps=fps,
        rot_local=np.tile(np.eye(3), (n_frames, 24, 1, 1)),
        root_pos_m=np.tile([0.0, PELVIS_HEIGHT_M, 0.0], (n_frames, 1)),
        shape=MEAN_BODY,
        shape_is_subjects_own=False,
        unmapped_joints=[],
        fps_source=fps,
    )


def camera_in_front(distance_m: float, side_m: float = 0.0) -> object:
    """The T-pose faces +Z: a camera at +Z looks at it face on."""
    return look_at(np.array([side_m, 1.2, distance_m]), np.array([side_m, PELVIS_HEIGHT_M, 0.0]))


def depth_std_m(body: Motion, distance_m: float, settings: DetectorSettings, seed: int) -> np.ndarray:
    """Per-keypoint std (17,) of the lifted depth of a static subject; and its true depths."""
    obs = observe_body(
        body.pos_world_m, body.rot_world_from_joint, OAK_D, camera_in_front(distance_m),
        np.random.default_rng(seed), "stereo", settings=settings,
    )  # fmt: skip
    assert (obs.conf > 0).all()
    return np.std(obs.p_c_m[..., 2] - obs.p_c_true_m[..., 2], axis=0), obs.p_c_true_m[0, :, 2]


def test_depth_noise_grows_as_z_squared_over_f_b() -> None:
    body = static_body(600)
    sigma_disp_px = float(CONF_ONE.disparity_sigma_px(1.0))
    assert sigma_disp_px == pytest.approx(np.sqrt(2) * CONF_ONE.sigma_unshared_px)
    measured = {}
    for distance_m in (2.0, 4.0, 6.0):
        std_m, z_true_m = depth_std_m(body, distance_m, CONF_ONE, seed=int(distance_m))
        expected_m = sigma_disp_px * z_true_m**2 / (OAK_D.fx_px * OAK_D.baseline_m)
        np.testing.assert_allclose(std_m / expected_m, 1.0, atol=0.2)
        measured[distance_m] = float(np.sqrt(np.mean(std_m**2)))
    assert measured[4.0] / measured[2.0] == pytest.approx(4.0, rel=0.2)
    assert measured[6.0] / measured[2.0] == pytest.approx(9.0, rel=0.2)
    # The design note's scale: ~0.7 px of disparity noise is a few cm at 2 m and tens of cm at 6 m.
    assert 0.03 < measured[2.0] < 0.06 and 0.3 < measured[6.0] < 0.5


def test_depth_noise_with_default_detector_follows_z_squared_and_confidence_gain() -> None:
    body = static_body(600)
    settings = DetectorSettings()
    std2, z2 = depth_std_m(body, 2.0, settings, seed=11)
    std6, z6 = depth_std_m(body, 6.0, settings, seed=12)
    assert np.mean(std6 / z6**2) / np.mean(std2 / z2**2) == pytest.approx(1.0, rel=0.2)
    # Confidences uniform in [0.8, 1.0]: the noise gain 1 + g (1 - c) averages about 1 + 0.1 g (RMS).
    gain_rms = np.sqrt(np.mean(settings.noise_gain(np.linspace(0.8, 1.0, 1001)) ** 2))
    expected = float(settings.disparity_sigma_px(1.0)) * gain_rms * z2**2 / (OAK_D.fx_px * OAK_D.baseline_m)
    np.testing.assert_allclose(np.mean(std2 / expected), 1.0, atol=0.15)


def test_out_of_view_points_get_zero_confidence() -> None:
    body = static_body(30)
    # 2 m away, 1.1 m to the subject's right: the left elbow and hand leave both images.
    camera = camera_in_front(2.0, side_m=-1.1)
    obs = observe_body(
        body.pos_world_m, body.rot_world_from_joint, OAK_D, camera, np.random.default_rng(0), "stereo"
    )
    k = OAK_D.intrinsics()
    images = (
        (np.zeros(3), obs.p2d_l_px, obs.conf_l),
        (np.array([-OAK_D.baseline_m, 0, 0]), obs.p2d_r_px, obs.conf_r),
    )
    for tvec, p2d, conf in images:
        uv, _ = cv2.projectPoints(obs.p_c_true_m[0].reshape(-1, 1, 3), np.zeros(3), tvec, k, None)
        uv = uv.reshape(17, 2)
        in_view = (
            (uv[:, 0] >= 0) & (uv[:, 0] < OAK_D.width_px) & (uv[:, 1] >= 0) & (uv[:, 1] < OAK_D.height_px)
        )
        assert (~in_view).sum() >= 2  # the set-up really puts points out of view
        np.testing.assert_array_equal(conf[:, ~in_view], 0.0)
        np.testing.assert_array_equal(p2d[:, ~in_view], 0.0)
        assert (conf[:, in_view] > 0).all()
        # The noisy detections scatter around cv2's projection by a few pixels.
        err_px = np.linalg.norm(p2d[:, in_view] - uv[in_view], axis=-1)
        assert 0.5 < np.median(err_px) < 6.0
    wrist = COCO17_INDEX["left_wrist"]
    assert (obs.conf[:, wrist] == 0).all() and (obs.p_c_m[:, wrist] == 0).all()


def test_rig_project_matches_cv2_project_points() -> None:
    rng = np.random.default_rng(5)
    p_m = np.stack([rng.uniform(-2, 2, 200), rng.uniform(-1, 1, 200), rng.uniform(0.5, 8, 200)], axis=-1)
    for rig in (OAK_D, ZED2):
        left, right, _, _ = rig.project(p_m)
        k = rig.intrinsics()
        for ours, tvec in ((left, np.zeros(3)), (right, np.array([-rig.baseline_m, 0.0, 0.0]))):
            uv, _ = cv2.projectPoints(p_m.reshape(-1, 1, 3), np.zeros(3), tvec, k, None)
            np.testing.assert_allclose(ours, uv.reshape(-1, 2), atol=1e-9)


def side_observation(camera_x_m: float, camera_z_m: float) -> tuple[np.ndarray, np.ndarray]:
    body = static_body(20)
    camera = look_at(np.array([camera_x_m, 1.2, camera_z_m]), np.array([0.0, PELVIS_HEIGHT_M, 0.0]))
    obs = observe_body(
        body.pos_world_m, body.rot_world_from_joint, OAK_D, camera, np.random.default_rng(1), "stereo"
    )
    return obs.conf_l, obs.conf_r


def test_self_occluded_points_get_low_confidence() -> None:
    settings = DetectorSettings()
    lo_occ, hi_occ = settings.conf_occluded_range
    lo_vis = settings.conf_visible_range[0]
    jitter = 4 * settings.conf_jitter
    # Camera at the subject's left (+X): the right side is behind the torso and the head.
    conf_l, conf_r = side_observation(3.0, 0.0)
    hidden = [
        COCO17_INDEX[n] for n in ("right_shoulder", "right_hip", "right_ear", "right_wrist", "right_elbow")
    ]
    seen = [
        COCO17_INDEX[n] for n in ("left_shoulder", "left_hip", "left_ear", "left_wrist", "nose", "left_eye")
    ]
    for conf in (conf_l, conf_r):
        assert (conf[:, hidden] <= hi_occ + jitter).all() and (conf[:, hidden] >= 0.01).all()
        assert (conf[:, seen] >= lo_vis - jitter).all()
    # From behind: the face is hidden, the ears are not.
    conf_l, _ = side_observation(0.0, -3.0)
    face = [COCO17_INDEX[n] for n in ("nose", "left_eye", "right_eye")]
    assert (conf_l[:, face] <= hi_occ + jitter).all()
    assert (conf_l[:, [COCO17_INDEX["left_ear"], COCO17_INDEX["right_ear"]]] >= lo_vis - jitter).all()
    # Face on: nothing is occluded.
    conf_l, _ = side_observation(0.0, 3.0)
    assert (conf_l >= lo_vis - jitter).all()
    assert lo_occ < hi_occ < lo_vis


def test_dropout_segments_lengths_fraction_and_determinism() -> None:
    fps = 60.0
    settings = DropoutSettings()
    for seed in range(20):
        n_frames = int(fps * 120)
        segments = dropout_segments(np.random.default_rng(seed), n_frames, fps)
        lengths_s = (segments[:, 1] - segments[:, 0]) / fps
        assert len(segments) >= 1
        assert (lengths_s >= settings.min_s - 1e-9).all() and (lengths_s <= settings.max_s + 1e-9).all()
        assert segments[0, 0] >= 0 and segments[-1, 1] <= n_frames
        assert (segments[1:, 0] > segments[:-1, 1]).all()  # sorted, never touching
        fraction = segments_to_mask(segments, n_frames).mean()
        lo, hi = settings.fraction_range
        assert lo - 0.01 <= fraction <= hi + 0.01
        np.testing.assert_array_equal(segments, dropout_segments(np.random.default_rng(seed), n_frames, fps))
    # Too short for even one 0.1 s segment at the drawn fraction: none.
    assert dropout_segments(np.random.default_rng(0), 20, fps).shape == (0, 2)
    with pytest.raises(SynthError, match="min_s"):
        DropoutSettings(min_s=2.0, max_s=1.0)


def test_dropout_condition_zeroes_the_camera_inside_segments() -> None:
    body = static_body(1200)
    obs = observe_body(
        body.pos_world_m, body.rot_world_from_joint, OAK_D, camera_in_front(3.0),
        np.random.default_rng(4), "dropout",
    )  # fmt: skip
    dropped = obs.camera_dropped
    assert 0.1 < dropped.mean() < 0.3
    for arr in (obs.conf, obs.conf_l, obs.conf_r, obs.p_c_m, obs.p_r_m, obs.p2d_l_px):
        assert (arr[dropped] == 0).all()
    assert (obs.conf[~dropped] > 0).all()


def test_gaussian_and_ideal_conditions() -> None:
    body = static_body(2000)
    camera = camera_in_front(3.0)
    ideal = observe_body(
        body.pos_world_m, body.rot_world_from_joint, OAK_D, camera, np.random.default_rng(0), "ideal"
    )
    np.testing.assert_array_equal(ideal.p_c_m, ideal.p_c_true_m)
    np.testing.assert_array_equal(ideal.conf, 1.0)
    for name, sigma_m in (("noise5", 0.05), ("noise15", 0.15)):
        obs = observe_body(
            body.pos_world_m, body.rot_world_from_joint, OAK_D, camera, np.random.default_rng(1), name
        )
        err = (obs.p_c_m - obs.p_c_true_m).reshape(-1, 3)
        np.testing.assert_allclose(err.std(axis=0), sigma_m, rtol=0.03)
        np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=0.01 * sigma_m * 3)
        np.testing.assert_array_equal(obs.p_r_m, obs.p_r_true_m)
    assert set(CONDITION_NAMES) == {"ideal", "noise5", "noise15", "stereo", "dropout"}
    with pytest.raises(UnknownConditionError, match="noise10.*ideal"):
        parse_condition("noise10")


def test_face_keypoints_follow_the_head_frame() -> None:
    rot_local = np.tile(np.eye(3), (1, 24, 1, 1))
    turn = Rotation.from_euler("y", 90, degrees=True)  # head turned to the body's left (+Z -> +X)
    rot_local[0, JOINT_INDEX["Head"]] = turn.as_matrix()
    pos, rot_world = forward_kinematics(rot_local, MEAN_BODY)
    kp = coco17_from_body(pos, rot_world)
    head = pos[0, JOINT_INDEX["Head"]]
    for coco, offset_m in FACE_OFFSETS_HEAD_M.items():
        np.testing.assert_allclose(kp[0, coco], head + turn.apply(offset_m), atol=1e-12)
    assert kp[0, COCO17_INDEX["nose"], 0] - head[0] == pytest.approx(0.11)  # the nose now points +X
    for coco, joint in COCO17_BODY_JOINTS.items():
        np.testing.assert_array_equal(kp[0, coco], pos[0, joint])
    rel = root_relative(kp)
    np.testing.assert_allclose(hip_centre(rel), 0.0, atol=1e-15)


def test_place_camera_in_front_at_range_and_looking_at_subject() -> None:
    body = static_body(10)
    floor_y = body.pos_world_m[:, [10, 11], 1].min()
    for seed in range(30):
        camera = place_camera(np.random.default_rng(seed), body)
        centre = camera.position_world_m()
        distance = np.hypot(centre[0], centre[2])
        assert 2.0 <= distance <= 6.0
        assert 1.0 <= centre[1] - floor_y <= 1.5
        azimuth_deg = np.degrees(np.arctan2(centre[0], centre[2]))  # 0 = straight in front (+Z)
        assert abs(azimuth_deg) <= 45.0 + 1e-9
        pelvis_cam = camera.to_camera(body.pos_world_m[0, 0])
        np.testing.assert_allclose(pelvis_cam[:2], 0.0, atol=1e-9)  # on the optical axis
        np.testing.assert_allclose(
            camera.rot_camera_from_world @ camera.rot_camera_from_world.T, np.eye(3), atol=1e-12
        )
        assert camera.rot_camera_from_world[1] @ np.array([0.0, 1.0, 0.0]) < 0  # image y points down


def test_seeded_determinism() -> None:
    body = static_body(120)
    a = synthesize_keypoints(body, OAK_D, np.random.default_rng(9), "dropout")
    b = synthesize_keypoints(body, OAK_D, np.random.default_rng(9), "dropout")
    c = synthesize_keypoints(body, OAK_D, np.random.default_rng(10), "dropout")
    for field in ("p_c_m", "p_r_m", "conf", "p2d_l_px", "p2d_r_px", "camera_dropped"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.p_c_m, c.p_c_m)


def test_real_mocap_walk_through_the_stereo_model() -> None:
    path = shared_data_dir() / "mocap" / "cmu_mb" / "08" / "08_01.bvh"
    motion = load_motion(path)
    assert motion.fps == 60.0
    for rig in (OAK_D, ZED2):
        obs = synthesize_keypoints(motion, rig, np.random.default_rng(21), "stereo")
        assert obs.p_c_m.shape == (motion.n_frames, 17, 3)
        valid = obs.conf > 0
        assert valid.mean() > 0.5
        z = obs.p_c_true_m[..., 2]
        err_z = np.abs(obs.p_c_m[..., 2] - z)[valid]
        sigma_z = (
            float(DetectorSettings().disparity_sigma_px(0.9)) * z[valid] ** 2 / (rig.fx_px * rig.baseline_m)
        )
        # Occluded points are noisier; the bulk must follow the model (median |e| ~ 0.67 sigma).
        assert np.median(err_z / sigma_z) < 1.2
        xy_err = np.linalg.norm((obs.p_c_m - obs.p_c_true_m)[..., :2], axis=-1)[valid]
        assert np.median(xy_err) < 0.05
        rr_err = np.linalg.norm(obs.p_r_m - obs.p_r_true_m, axis=-1)
        assert 0.01 < np.median(rr_err) < 0.12
        # Each image's prediction is hip-centred; the per-keypoint fusion weights keep it so to ~mm.
        assert np.abs(hip_centre(obs.p_r_m)).max() < 0.01


def test_settings_are_frozen_and_validated() -> None:
    with pytest.raises(SynthError, match="baseline"):
        replace(OAK_D, baseline_m=0.0)
    with pytest.raises(KeypointError, match=r"\(T, 24, 3\)"):
        coco17_from_body(np.zeros((5, 23, 3)), np.zeros((5, 23, 3, 3)))
