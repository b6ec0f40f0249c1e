"""IMU synthesis: accelerations against analytic trajectories, gravity removal, site geometry, the error
model's statistics against its settings, and the pod-simulator mode against the truth and the model mode."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from edge.body.fk import forward_kinematics
from edge.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotation_angle_deg
from edge.body.shape import MEAN_BODY, BodyShape
from edge.body.skeleton import IMU_JOINTS, IMU_SITE_ORDER, JOINT_INDEX, N_JOINTS
from edge.paths import pod_sim_binary, shared_data_dir
from edge.synth.imu import (
    GRAVITY_UP_MODEL_MPS2,
    ROT_ZUP_FROM_YUP,
    SENSOR_SITES,
    ImuSynthError,
    ImuSynthSettings,
    acc_bias_sensor_mps2,
    central_difference_acc,
    orientation_error_world,
    random_mountings,
    raw_imu_samples,
    synthesize_imu,
)

if TYPE_CHECKING:
    from edge.mocap.retarget import Motion

FPS = 60.0
PELVIS, HEAD = IMU_SITE_ORDER.index("pelvis"), IMU_SITE_ORDER.index("head")

# Every error source off: what is left is geometry and central differences.
NO_ERRORS = ImuSynthSettings(
    mounting_range_deg=0.0,
    calibration_mounting_error_deg=0.0,
    heading_alignment_error_deg=0.0,
    orientation_noise_deg=0.0,
    tilt_wander_deg=0.0,
    yaw_drift_deg_per_min=0.0,
    yaw_random_walk_deg_per_sqrt_s=0.0,
    acc_noise_mps2=0.0,
    acc_bias_mps2=0.0,
    acc_bias_random_walk_mps2_per_sqrt_s=0.0,
    gyro_noise_dps=0.0,
    gyro_bias_dps=0.0,
)


@dataclass(frozen=True)
class FakeMotion:
    """The part of edge.mocap.retarget.Motion that synthesis reads."""

    rot_local: np.ndarray  # (T, 24, 3, 3)
    root_pos_m: np.ndarray  # (T, 3)
    shape: BodyShape
    fps: float = FPS


def _motion(rot_vec_local: np.ndarray, root_pos_m: np.ndarray) -> FakeMotion:
    return FakeMotion(axis_angle_to_matrix(rot_vec_local), root_pos_m, MEAN_BODY)


def _exercise(duration_s: float) -> FakeMotion:
    """A body turning, bending knees, elbows and head, and walking along a wavy line."""
    t = np.arange(round(duration_s * FPS)) / FPS
    rv = np.zeros((t.size, N_JOINTS, 3))
    rv[:, 0, 1] = 0.8 * np.sin(2 * np.pi * 0.3 * t)
    rv[:, IMU_JOINTS["left_lower_leg"], 0] = 0.7 * (1 - np.cos(2 * np.pi * 0.9 * t))
    rv[:, IMU_JOINTS["right_lower_leg"], 0] = 0.7 * (1 - np.cos(2 * np.pi * 0.9 * t + 1.0))
    rv[:, IMU_JOINTS["left_forearm"], 1] = 1.0 * np.sin(2 * np.pi * 0.5 * t)
    rv[:, IMU_JOINTS["right_forearm"], 2] = 0.8 * np.sin(2 * np.pi * 0.7 * t)
    rv[:, IMU_JOINTS["head"], 0] = 0.3 * np.sin(2 * np.pi * 0.4 * t)
    root = np.stack([np.sin(0.5 * t), 0.9 + 0.02 * np.sin(2 * np.pi * 1.8 * t), 0.5 * t], axis=-1)
    return _motion(rv, root)


# --- central differences on analytic trajectories ----------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 4])
def test_central_difference_matches_circle_within_truncation_bound(n: int) -> None:
    radius_m, omega_rps = 0.8, 2 * np.pi * 1.5  # 1.5 turns per second: a fast limb
    t = np.arange(240) / FPS
    pos = radius_m * np.stack([np.cos(omega_rps * t), np.zeros_like(t), np.sin(omega_rps * t)], -1)
    acc = central_difference_acc(pos, FPS, n)
    acc_true = -(omega_rps**2) * pos
    inner = slice(n, -n)
    wh = omega_rps * n / FPS
    # Taylor bound of the truncation: |error| <= |a| (w h)^2 / 12; for a sinusoid the ratio is exact.
    err = np.linalg.norm(acc[inner] - acc_true[inner], axis=-1)
    assert err.max() <= radius_m * omega_rps**2 * wh**2 / 12 * 1.0001
    ratio = 2 * (1 - np.cos(wh)) / wh**2
    np.testing.assert_allclose(acc[inner], ratio * acc_true[inner], atol=1e-9)
    # Ends repeat the nearest full-stencil value.
    np.testing.assert_array_equal(acc[:n], np.repeat(acc[n : n + 1], n, 0))
    np.testing.assert_array_equal(acc[-n:], np.repeat(acc[-n - 1 : -n], n, 0))


def test_central_difference_is_exact_for_a_parabola_and_refuses_tiny_input() -> None:
    t = np.arange(30) / FPS
    pos = np.stack([0.5 * 3.0 * t**2, -0.5 * 9.81 * t**2 + t, np.full_like(t, 2.0)], -1)
    np.testing.assert_allclose(
        central_difference_acc(pos, FPS, 4), np.tile([3.0, -9.81, 0.0], (30, 1)), atol=1e-8
    )
    with pytest.raises(ImuSynthError, match="2 frames"):
        central_difference_acc(pos[:2], FPS)


def test_pelvis_sensor_on_turning_body_matches_analytic_acceleration() -> None:
    """Root on a 1 m circle at 0.25 Hz, pelvis yawing at 0.6 rev/s: the sacrum sensor sits 10 cm behind."""
    t = np.arange(600) / FPS
    big_w, small_w = 2 * np.pi * 0.25, 2 * np.pi * 0.6
    rv = np.zeros((t.size, N_JOINTS, 3))
    rv[:, 0, 1] = small_w * t
    root = np.stack([np.cos(big_w * t), np.full_like(t, 1.0), np.sin(big_w * t)], -1)
    seq = synthesize_imu(_motion(rv, root), np.random.default_rng(1), NO_ERRORS)
    back_m = np.array([0.0, 0.0, -0.10])
    lever = Rotation.from_rotvec(rv[:, 0]).apply(back_m)  # (T, 3), independent of edge.body
    np.testing.assert_allclose(seq.pos_sensor_world_m[:, PELVIS], root + lever, atol=1e-12)
    acc_analytic = -(big_w**2) * (root - [0.0, 1.0, 0.0]) - small_w**2 * lever
    err = np.linalg.norm(seq.acc_world_true_mps2[4:-4, PELVIS] - acc_analytic[4:-4], axis=-1)
    bound = sum(r * w**2 * (w * 4 / FPS) ** 2 / 12 for r, w in ((1.0, big_w), (0.10, small_w)))
    assert err.max() <= bound * 1.0001
    assert err.max() < 0.01  # m/s^2, against 2.5 m/s^2 of centripetal acceleration
    # Without errors the measurement is the truth.
    np.testing.assert_allclose(seq.acc_world_mps2, seq.acc_world_true_mps2, atol=1e-12)
    np.testing.assert_allclose(seq.rot_world_from_sensor, seq.rot_world_from_sensor_true, atol=1e-12)


def test_sensor_points_sit_on_the_segment_surface_in_the_tpose() -> None:
    rest = np.tile(np.eye(3), (3, N_JOINTS, 1, 1))
    root = np.zeros((3, 3))
    seq = synthesize_imu(FakeMotion(rest, root, MEAN_BODY), np.random.default_rng(2), NO_ERRORS)
    joints_m, _ = forward_kinematics(rest, MEAN_BODY, root)
    j = JOINT_INDEX
    expected = {
        "left_lower_leg": joints_m[0, j["L_Knee"]]
        + 0.4 * (joints_m[0, j["L_Ankle"]] - joints_m[0, j["L_Knee"]])
        + [0, 0, 0.05],
        "right_forearm": joints_m[0, j["R_Elbow"]]
        + 0.6 * (joints_m[0, j["R_Wrist"]] - joints_m[0, j["R_Elbow"]])
        + [0, 0.03, 0],
        "pelvis": joints_m[0, 0] + [0, 0, -0.10],
    }
    for name, point in expected.items():
        np.testing.assert_allclose(seq.pos_sensor_world_m[0, IMU_SITE_ORDER.index(name)], point, atol=1e-12)
    # Nominal mounting: the pod's z axis leaves the skin (shank front = +Z, forearm back = +Y in T-pose).
    z_axes = seq.rot_world_from_sensor_true[0, :, :, 2]
    np.testing.assert_allclose(z_axes[IMU_SITE_ORDER.index("left_lower_leg")], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(z_axes[IMU_SITE_ORDER.index("left_forearm")], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(z_axes[PELVIS], [0, 0, -1], atol=1e-12)
    for rot in seq.rot_bone_from_sensor:
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) == pytest.approx(1.0)


def test_still_body_reads_no_acceleration_and_gravity_is_removed() -> None:
    rv = np.tile(np.random.default_rng(3).normal(0, 0.4, (1, N_JOINTS, 3)), (600, 1, 1))
    motion = _motion(rv, np.tile([0.3, 0.95, 2.0], (600, 1)))
    seq = synthesize_imu(motion, np.random.default_rng(4), NO_ERRORS)
    np.testing.assert_allclose(seq.acc_world_true_mps2, 0.0, atol=1e-9)
    np.testing.assert_allclose(seq.acc_world_mps2, 0.0, atol=1e-9)
    noisy = synthesize_imu(motion, np.random.default_rng(4))
    # Default errors: noise, bias and gravity leaking through a tilt of ~0.5 deg (9.81 * sin 0.5 deg = 0.09).
    assert np.abs(noisy.acc_world_mps2.mean(axis=0)).max() < 0.3
    assert np.abs(noisy.acc_world_mps2).mean() < 0.2


# --- the error model ---------------------------------------------------------------------------------


def _only(**on: float) -> ImuSynthSettings:
    return replace(NO_ERRORS, **on)


def test_orientation_white_noise_matches_its_setting() -> None:
    settings = _only(orientation_noise_deg=0.8)
    err = orientation_error_world(np.random.default_rng(5), 500, 200, FPS, settings)
    rotvec_deg = np.degrees(matrix_to_axis_angle(err))  # (T, S, 3)
    np.testing.assert_allclose(rotvec_deg.std(axis=(0, 1)), 0.8, rtol=0.02)
    assert np.abs(rotvec_deg.mean(axis=(0, 1))).max() < 0.01
    # Independent frame to frame.
    lag1 = np.mean(rotvec_deg[1:] * rotvec_deg[:-1]) / np.mean(rotvec_deg**2)
    assert abs(lag1) < 0.02


def test_tilt_wander_is_stationary_with_its_std_and_time_constant() -> None:
    settings = _only(tilt_wander_deg=1.0, tilt_wander_time_constant_s=2.0)
    err = orientation_error_world(np.random.default_rng(6), 600, 800, FPS, settings)
    rotvec_deg = np.degrees(matrix_to_axis_angle(err))
    assert np.abs(rotvec_deg[..., 1]).max() < 1e-9  # tilt only: no rotation about the vertical
    for frame in (0, 300, 599):  # stationary from the first frame on
        np.testing.assert_allclose(rotvec_deg[frame][:, [0, 2]].std(axis=0), 1.0, rtol=0.1)
    lag = round(2.0 * FPS)
    x = rotvec_deg[..., [0, 2]]
    corr = np.mean(x[lag:] * x[:-lag]) / np.mean(x**2)
    assert corr == pytest.approx(math.exp(-1.0), abs=0.05)


def test_heading_error_drifts_per_sensor_at_the_set_rate() -> None:
    settings = _only(yaw_drift_deg_per_min=3.0, heading_alignment_error_deg=0.5)
    n_frames = 600
    err = orientation_error_world(np.random.default_rng(7), n_frames, 2000, FPS, settings)
    rotvec_deg = np.degrees(matrix_to_axis_angle(err))
    assert np.abs(rotvec_deg[..., [0, 2]]).max() < 1e-9  # heading only
    heading_deg = rotvec_deg[..., 1]
    assert heading_deg[0].std() == pytest.approx(0.5, rel=0.05)
    rate_deg_per_min = (heading_deg[-1] - heading_deg[0]) / ((n_frames - 1) / FPS) * 60.0
    assert rate_deg_per_min.std() == pytest.approx(3.0, rel=0.05)
    # A constant rate per sensor: the heading is a straight line in time.
    t = np.arange(n_frames) / FPS
    line = heading_deg[0] + np.outer(t, rate_deg_per_min / 60.0)
    np.testing.assert_allclose(heading_deg, line, atol=1e-9)


def test_heading_random_walk_variance_grows_linearly() -> None:
    settings = _only(yaw_random_walk_deg_per_sqrt_s=0.5)
    err = orientation_error_world(np.random.default_rng(8), 601, 2000, FPS, settings)
    heading_deg = np.degrees(matrix_to_axis_angle(err))[..., 1]
    for frame in (150, 600):
        assert heading_deg[frame].var() == pytest.approx(0.25 * frame / FPS, rel=0.1)


def test_acc_bias_turn_on_and_random_walk_match_settings() -> None:
    settings = _only(acc_bias_mps2=0.03, acc_bias_random_walk_mps2_per_sqrt_s=0.01)
    bias = acc_bias_sensor_mps2(np.random.default_rng(9), 601, 3000, FPS, settings)  # (T, S, 3)
    assert bias[0].std() == pytest.approx(0.03, rel=0.05)
    drift = bias[600] - bias[0]
    assert drift.var() == pytest.approx(0.01**2 * 10.0, rel=0.05)


def test_acc_white_noise_through_synthesis_matches_its_setting() -> None:
    rv = np.zeros((3000, N_JOINTS, 3))
    seq = synthesize_imu(_motion(rv, np.tile([0, 1.0, 0], (3000, 1))), np.random.default_rng(10),
                         _only(acc_noise_mps2=0.05))  # fmt: skip
    noise = seq.acc_world_mps2 - seq.acc_world_true_mps2
    np.testing.assert_allclose(noise.std(axis=(0, 1)), 0.05, rtol=0.03)
    assert np.abs(noise.mean()) < 0.002


def test_mountings_and_calibration_residual_match_settings() -> None:
    rng = np.random.default_rng(11)
    nominal = np.stack([site.nominal_rot_bone_from_sensor() for site in SENSOR_SITES])
    angles = np.concatenate([rotation_angle_deg(random_mountings(rng, 20.0), nominal) for _ in range(300)])
    assert angles.max() <= 20.0 + 1e-9
    assert angles.mean() == pytest.approx(10.0, abs=0.5)  # uniform in [0, 20]
    rv = np.zeros((5, N_JOINTS, 3))
    motion = _motion(rv, np.zeros((5, 3)))
    residual = []
    for seed in range(200):
        seq = synthesize_imu(motion, np.random.default_rng(seed), _only(calibration_mounting_error_deg=2.0))
        residual.append(rotation_angle_deg(seq.rot_bone_from_sensor_calibrated, seq.rot_bone_from_sensor))
    rms_deg = np.sqrt(np.mean(np.square(residual)))
    assert rms_deg == pytest.approx(2.0 * math.sqrt(3.0), rel=0.05)


def test_error_model_degrades_orientation_and_runtime_bone_frame_undoes_the_mounting() -> None:
    motion = _exercise(20.0)
    seq = synthesize_imu(motion, np.random.default_rng(12))
    err_deg = rotation_angle_deg(seq.rot_world_from_sensor, seq.rot_world_from_sensor_true)
    assert 0.2 < err_deg.mean() < 5.0
    _, rot_world_from_joint = forward_kinematics(motion.rot_local, motion.shape, motion.root_pos_m)
    joints = [site.joint for site in SENSOR_SITES]
    bone_err_deg = rotation_angle_deg(seq.rot_world_from_bone(), rot_world_from_joint[:, joints])
    assert bone_err_deg.mean() < 8.0  # mounting up to 20 deg, calibrated to a few degrees
    exact = synthesize_imu(motion, np.random.default_rng(12), replace(NO_ERRORS, mounting_range_deg=20.0))
    np.testing.assert_allclose(exact.rot_world_from_bone(), rot_world_from_joint[:, joints], atol=1e-12)


def test_synthesis_is_deterministic_per_seed() -> None:
    motion = _exercise(2.0)
    a = synthesize_imu(motion, np.random.default_rng(13))
    b = synthesize_imu(motion, np.random.default_rng(13))
    c = synthesize_imu(motion, np.random.default_rng(14))
    np.testing.assert_array_equal(a.acc_world_mps2, b.acc_world_mps2)
    np.testing.assert_array_equal(a.rot_world_from_sensor, b.rot_world_from_sensor)
    assert not np.allclose(a.acc_world_mps2, c.acc_world_mps2)


def test_settings_refuse_bad_values_by_name() -> None:
    with pytest.raises(ImuSynthError, match="acc_noise_mps2 = -1"):
        ImuSynthSettings(acc_noise_mps2=-1.0)
    with pytest.raises(ImuSynthError, match="acc_smoothing_frames"):
        ImuSynthSettings(acc_smoothing_frames=2.5)  # type: ignore[arg-type]
    with pytest.raises(ImuSynthError, match="report_rate_hz"):
        ImuSynthSettings(report_rate_hz=60)
    with pytest.raises(ImuSynthError, match=r"unknown ImuSynthSettings keys \['acc_noise'\]"):
        ImuSynthSettings.from_dict({"acc_noise": 0.1})
    assert ImuSynthSettings.from_dict({"acc_smoothing_frames": 2}).acc_smoothing_frames == 2
    with pytest.raises(ImuSynthError, match="mode 'xsens'"):
        synthesize_imu(_exercise(1.0), np.random.default_rng(0), mode="xsens")  # type: ignore[arg-type]


def test_pod_world_axis_change_is_a_proper_rotation_taking_y_up_to_z_up() -> None:
    np.testing.assert_allclose(ROT_ZUP_FROM_YUP @ ROT_ZUP_FROM_YUP.T, np.eye(3))
    assert np.linalg.det(ROT_ZUP_FROM_YUP) == pytest.approx(1.0)
    np.testing.assert_array_equal(ROT_ZUP_FROM_YUP @ GRAVITY_UP_MODEL_MPS2, [0, 0, GRAVITY_UP_MODEL_MPS2[1]])


# --- pod simulator mode ------------------------------------------------------------------------------


def test_raw_gyro_integrates_back_to_the_keyed_rotations_and_accel_reads_gravity() -> None:
    t_key = np.arange(181) / FPS
    rotvec = np.stack([0.8 * np.sin(2 * np.pi * 0.7 * t_key), 0.5 * t_key, 0.3 * np.cos(3.0 * t_key)], -1)
    keys = Rotation.from_rotvec(rotvec)
    acc_world = np.stack([np.sin(t_key), np.zeros_like(t_key), np.cos(2 * t_key)], -1)
    t_raw, rot_raw, gyr, f_sensor = raw_imu_samples(t_key, keys.as_matrix(), acc_world, 400.0)
    assert t_raw[0] == 0.0 and t_raw[-1] == pytest.approx(3.0) and t_raw.size == 1201
    # Integrate the gyro (body-frame rate, exact exponential steps at the midpoint rate).
    rot = keys[0]
    for k in range(t_raw.size - 1):
        rot = rot * Rotation.from_rotvec(0.5 * (gyr[k] + gyr[k + 1]) / 400.0)
    assert (rot.inv() * keys[-1]).magnitude() < math.radians(0.05)
    np.testing.assert_allclose(rot_raw[::20], keys.as_matrix()[::3], atol=1e-9)  # passes through the keys
    acc_raw = np.stack([np.interp(t_raw, t_key, acc_world[:, k]) for k in range(3)], -1)
    expected = Rotation.from_matrix(rot_raw).inv().apply(acc_raw + [0.0, 0.0, 9.80665])
    np.testing.assert_allclose(f_sensor, expected, atol=1e-9)


def test_pod_sim_binary_is_built() -> None:
    assert pod_sim_binary() is not None, "build it: cd firmware && cargo build --release -p pod-sim"


def test_pod_sim_mode_tracks_the_truth_and_agrees_with_model_mode() -> None:
    motion = _exercise(20.0)
    seq = synthesize_imu(motion, np.random.default_rng(15), mode="pod_sim")
    assert seq.mode == "pod_sim" and seq.n_frames == 1200
    err_deg = rotation_angle_deg(seq.rot_world_from_sensor, seq.rot_world_from_sensor_true)  # (T, 6)
    assert err_deg.max() < 5.0, err_deg.max(axis=0)
    assert err_deg.mean() < 2.5, err_deg.mean(axis=0)
    # Heading aligned at the start: after the still pre-roll every pod starts within ~2 deg of the truth.
    assert err_deg[0].max() < 3.0
    # Same acceleration signal as the model mode, seen through the firmware: gravity removed, tilt leak small.
    model = synthesize_imu(motion, np.random.default_rng(15), NO_ERRORS)
    np.testing.assert_allclose(model.acc_world_true_mps2, seq.acc_world_true_mps2)
    diff = seq.acc_world_mps2[10:-10] - model.acc_world_mps2[10:-10]
    rms_diff = np.sqrt(np.mean(diff**2, axis=(0, 2)))
    rms_signal = np.sqrt(np.mean(model.acc_world_mps2**2, axis=(0, 2)))
    assert rms_diff.max() < 0.25, rms_diff
    assert (rms_diff < 0.2 * rms_signal).all()
    assert np.abs(seq.acc_world_mps2.mean(axis=0)).max() < 0.3  # no gravity left in


def test_pod_sim_still_body_and_determinism() -> None:
    rv = np.tile(np.random.default_rng(16).normal(0, 0.5, (1, N_JOINTS, 3)), (300, 1, 1))
    motion = _motion(rv, np.tile([0.0, 1.0, 3.0], (300, 1)))
    a = synthesize_imu(motion, np.random.default_rng(17), mode="pod_sim")
    b = synthesize_imu(motion, np.random.default_rng(17), mode="pod_sim")
    np.testing.assert_array_equal(a.rot_world_from_sensor, b.rot_world_from_sensor)
    assert np.sqrt(np.mean(a.acc_world_mps2**2)) < 0.2
    assert rotation_angle_deg(a.rot_world_from_sensor, a.rot_world_from_sensor_true).max() < 3.0


# --- real mocap --------------------------------------------------------------------------------------


def _real_walk() -> Motion:
    from edge.mocap.retarget import load_motion

    return load_motion(shared_data_dir() / "mocap" / "cmu_asfamc" / "16" / "16_16.bvh.gz")


def test_real_walk_sensor_points_ride_rigidly_on_their_segments() -> None:
    motion = _real_walk()
    seq = synthesize_imu(motion, np.random.default_rng(20))
    j = JOINT_INDEX
    for site, top, bottom, fraction, skin_m in (
        ("left_lower_leg", "L_Knee", "L_Ankle", 0.4, 0.05),
        ("right_forearm", "R_Elbow", "R_Wrist", 0.6, 0.03),
    ):
        point = seq.pos_sensor_world_m[:, IMU_SITE_ORDER.index(site)]
        a, b = motion.pos_world_m[:, j[top]], motion.pos_world_m[:, j[bottom]]
        length_m = np.linalg.norm(b - a, axis=-1)
        along = np.sum((point - a) * (b - a), axis=-1) / length_m
        off_line = np.linalg.norm(np.cross(point - a, b - a), axis=-1) / length_m
        np.testing.assert_allclose(along, fraction * length_m, atol=1e-9)
        np.testing.assert_allclose(off_line, skin_m, atol=1e-9)
    # A walk: the shank sensors swing much harder than the pelvis, and nothing reads gravity.
    acc_rms = np.sqrt(np.mean(seq.acc_world_true_mps2**2, axis=(0, 2)))
    assert acc_rms[IMU_SITE_ORDER.index("left_lower_leg")] > 1.5 * acc_rms[PELVIS]
    assert 0.2 < acc_rms[PELVIS] < 5.0
    assert np.abs(seq.acc_world_true_mps2[:, PELVIS].mean(axis=0)).max() < 0.5


def test_real_walk_through_the_pod_firmware() -> None:
    motion = _real_walk()
    seq = synthesize_imu(motion, np.random.default_rng(21), mode="pod_sim")
    err_deg = rotation_angle_deg(seq.rot_world_from_sensor, seq.rot_world_from_sensor_true)
    assert err_deg.max() < 5.0, err_deg.max(axis=0)
    diff = seq.acc_world_mps2 - seq.acc_world_true_mps2
    assert np.sqrt(np.mean(diff**2)) < 0.3
