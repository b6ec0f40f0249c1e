"""edge.calibration: capture-time calibration recovered from synthesised sessions, refusals, the T-pose
detector on a T-pose and on real walks, the calibration store, and `sipose calibrate --sim`.

The synthetic sessions come from edge.cli_calibrate.simulate_capture, i.e. the project's own synthesis
(edge.synth.imu's random mountings and error model, edge.synth.stereo's camera, detector noise and
lifting); each pod reports in its own Z-up world with a random heading. The subject is CMU subject 16
(its own bone lengths, from the shared mocap), and the shape prior is the mean of the other subjects.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from edge.body.fk import forward_kinematics
from edge.body.rotations import matrix_to_quat, rotation_about, rotation_angle_deg
from edge.body.shape import MEAN_BODY, MEAN_BODY_PATH, BodyShape
from edge.body.shape_fit import DIRECT_BONES
from edge.calibration import CalibrationError, CalibrationRefused
from edge.calibration.camera import rest_keypoints_m
from edge.calibration.imu import (
    PodWindow,
    apply_imu_calibration,
    calibrate_imu,
    nominal_rot_bone_from_sensor,
    window_stats,
)
from edge.calibration.session import calibrate_capture
from edge.calibration.store import (
    CalibrationStoreError,
    calibration_path,
    list_subjects,
    load_calibration,
    save_calibration,
)
from edge.calibration.tpose import TPoseDetector, TPoseState, tpose_violation
from edge.cli import CliError
from edge.cli_calibrate import register, simulate_capture
from edge.mocap.retarget import load_motion
from edge.paths import shared_data_dir
from edge.synth.imu import ROT_ZUP_FROM_YUP, SENSOR_SITES, central_difference_acc, sensor_points_world_m
from edge.synth.stereo import OAK_D, synthesize_keypoints

DIRECT = [b - 1 for b in DIRECT_BONES]
SUBJECT16 = "cmu_asfamc/16/16_22.bvh.gz"


@pytest.fixture(scope="module")
def walk16():
    return load_motion(shared_data_dir() / "mocap" / SUBJECT16)


@pytest.fixture(scope="module")
def prior_without_16() -> BodyShape:
    """Mean bone lengths of the mocap subjects other than 16 (mean_body.json's per-subject table)."""
    subjects = json.loads(MEAN_BODY_PATH.read_text())["subjects"]
    lengths = np.array([s["bone_lengths_m"] for s in subjects if s["subject"] != "16"])
    votes = (lengths > 1e-3) | ~(lengths > 1e-3).any(axis=0)  # cgspeed's zero thorax/wrist are no vote
    assert len(lengths) == len(subjects) - 1 >= 10
    return BodyShape(np.where(votes, lengths, 0.0).sum(axis=0) / votes.sum(axis=0))


def _session(seed: int, walk16, prior, **kwargs):
    capture = simulate_capture(np.random.default_rng(seed), walk16.shape.bone_lengths_m, **kwargs)
    return capture, calibrate_capture(capture, f"s{seed}", shape_prior=prior)


# --- recovery ----------------------------------------------------------------------------------------


def test_exact_session_recovers_mountings_shape_and_camera(walk16, prior_without_16) -> None:
    capture, result = _session(1, walk16, prior_without_16, imu_noise=False, pose_jitter_rad=0.0)
    cal, truth = result.calibration, capture.truth
    # The test has teeth: mountings well off nominal, pod headings all different, subject not facing +Z.
    nominal_err_deg = rotation_angle_deg(
        np.swapaxes(truth.rot_sensor_from_bone, -1, -2), nominal_rot_bone_from_sensor()
    )
    assert nominal_err_deg.mean() > 5.0
    assert np.ptp(np.degrees(truth.heading_rad)) > 30.0
    err_deg = rotation_angle_deg(cal.rot_sensor_from_bone, truth.rot_sensor_from_bone)
    assert err_deg.max() < 0.5, err_deg
    assert cal.heading_source == "reference"

    bone_err_m = np.abs(cal.bone_lengths_m - truth.bone_lengths_m)[DIRECT]
    prior_err_m = np.abs(prior_without_16.bone_lengths_m - truth.bone_lengths_m)[DIRECT]
    assert bone_err_m.mean() < 0.015 and bone_err_m.max() < 0.03, bone_err_m
    assert bone_err_m.mean() < 0.5 * prior_err_m.mean()
    assert 0.03 < cal.residuals["shape_fit_residual_m"] < 0.2  # per-frame stereo noise at 3 m
    assert cal.residuals["mean_keypoint_residual_m"] < 0.03

    assert rotation_angle_deg(cal.rot_camera_from_world, truth.rot_camera_from_model()) < 1.0
    position_m = -cal.rot_camera_from_world.T @ cal.t_camera_from_world_m
    assert np.linalg.norm(position_m - truth.camera_position_model_m()) < 0.05
    assert 3.0 <= result.detected_at_s - result.hold_start_s < 3.1


def test_without_reference_headings_follow_the_nominal_mounting(walk16, prior_without_16) -> None:
    capture = simulate_capture(
        np.random.default_rng(2), walk16.shape.bone_lengths_m, imu_noise=False, pose_jitter_rad=0.0
    )
    with_ref = calibrate_capture(capture, "a", shape_prior=prior_without_16).calibration
    nominal = calibrate_capture(capture, "b", use_reference=False, shape_prior=prior_without_16).calibration
    truth = capture.truth.rot_sensor_from_bone
    assert nominal.heading_source == "tpose_nominal"
    # The mounting's part about the vertical becomes a heading error the T-pose alone cannot see.
    assert (
        rotation_angle_deg(nominal.rot_sensor_from_bone, truth).mean()
        > 2 * rotation_angle_deg(with_ref.rot_sensor_from_bone, truth).mean()
    )


def test_noisy_imus_recover_within_a_few_degrees(walk16, prior_without_16) -> None:
    errors = []
    for seed in (3, 4, 5):
        capture, result = _session(seed, walk16, prior_without_16, imu_noise=True, pose_jitter_rad=0.0)
        errors.append(
            rotation_angle_deg(result.calibration.rot_sensor_from_bone, capture.truth.rot_sensor_from_bone)
        )
    errors = np.array(errors)
    assert errors.mean() < 3.0 and errors.max() < 6.0, errors
    assert errors.max() > 0.2  # the noise is on


def test_calibration_applies_to_a_real_walk(walk16, prior_without_16) -> None:
    capture, result = _session(6, walk16, prior_without_16, imu_noise=False, pose_jitter_rad=0.0)
    cal, truth = result.calibration, capture.truth
    # The same pods (true mountings, their own world headings) on subject 16's real walk.
    joints = [site.joint for site in SENSOR_SITES]
    pos_m, rot_world = forward_kinematics(walk16.rot_local, walk16.shape, walk16.root_pos_m)
    rot_world_bone = rot_world[:, joints]  # (T, 6, 3, 3)
    rot_world_sensor = rot_world_bone @ np.swapaxes(truth.rot_sensor_from_bone, -1, -2)
    acc_world = central_difference_acc(
        sensor_points_world_m(pos_m, rot_world, walk16.shape.offsets_m()), 60.0
    )
    rot_imu_from_world = rotation_about("Z", truth.heading_rad) @ ROT_ZUP_FROM_YUP  # (6, 3, 3)
    quat = matrix_to_quat(rot_imu_from_world @ rot_world_sensor)
    acc_imu = np.einsum("sij,tsj->tsi", rot_imu_from_world, acc_world)

    rot_mb, acc_m = apply_imu_calibration(quat, acc_imu, cal.rot_model_from_imu, cal.rot_sensor_from_bone)
    rot_model_from_world = truth.rot_world_from_model().T
    assert rotation_angle_deg(rot_mb, rot_model_from_world @ rot_world_bone).max() < 0.5
    np.testing.assert_allclose(acc_m, np.einsum("ij,tsj->tsi", rot_model_from_world, acc_world), atol=1e-3)
    assert np.abs(acc_world).max() > 5.0  # a real walk, not a still pose


# --- refusals ----------------------------------------------------------------------------------------


def _refusal(pose: str, seed: int = 7) -> CalibrationRefused:
    capture = simulate_capture(np.random.default_rng(seed), pose=pose)
    with pytest.raises(CalibrationRefused) as info:
        calibrate_imu(capture.pods.select(1.0, 4.0), capture.reference)
    return info.value


def test_refuses_a_moving_subject() -> None:
    refusal = _refusal("moving")
    assert refusal.check == "steady" and "not held still" in refusal.reason


def test_refuses_a_bowed_trunk() -> None:
    refusal = _refusal("bowed")
    assert refusal.check == "level" and "stand upright" in refusal.reason and "pelvis" in refusal.reason


def test_refuses_arms_down_from_the_pods_and_the_camera() -> None:
    refusal = _refusal("arms-down")
    assert refusal.check == "level" and "arms straight out" in refusal.reason and "forearm" in refusal.reason
    assert "pelvis" not in refusal.reason
    capture = simulate_capture(np.random.default_rng(8), pose="arms-down")
    with pytest.raises(CalibrationRefused, match="arm not straight out") as info:
        calibrate_capture(capture, "x")
    assert info.value.check == "tpose"


def test_refuses_a_short_or_broken_window_and_counts_dropped_samples() -> None:
    capture = simulate_capture(np.random.default_rng(9))
    with pytest.raises(CalibrationRefused, match="need 1.0 s"):
        calibrate_imu(capture.pods.select(1.0, 1.5), capture.reference)
    pods = capture.pods.select(1.0, 4.0)
    quat = pods.quat_imu_from_sensor.copy()
    quat[::10, 2] = np.nan  # every tenth sample of one pod lost
    stats = window_stats(PodWindow(pods.t_s, quat, pods.acc_imu_mps2))
    assert (
        stats.n_dropped == math.ceil(len(pods.t_s) / 10) and stats.n_used == len(pods.t_s) - stats.n_dropped
    )
    with pytest.raises(CalibrationError, match=r"quat_imu_from_sensor has shape \(\d+, 5, 4\)"):
        PodWindow(pods.t_s, quat[:, :5], pods.acc_imu_mps2)


# --- T-pose detector ---------------------------------------------------------------------------------


def _run_detector(t_s, p_c_m, conf, detector=None) -> list:
    detector = detector or TPoseDetector()
    return [detector.update(t, p, c) for t, p, c in zip(t_s, p_c_m, conf, strict=True)]


def test_detector_fires_after_the_hold_on_a_tpose() -> None:
    capture = simulate_capture(np.random.default_rng(10), distance_m=3.5)
    statuses = _run_detector(capture.t_s, capture.p_c_m, capture.conf)
    ready = [s for s in statuses if s.state is TPoseState.READY]
    assert ready, statuses[-1].message()
    first = ready[0]
    assert 3.0 <= first.held_s < 3.1 and first.hold_start_s < 1.0
    t_ready = capture.t_s[statuses.index(first)]
    assert t_ready >= 3.0 and not any(s.state is TPoseState.READY for s in statuses[: statuses.index(first)])
    assert first.message().startswith("ready")


def test_detector_does_not_fire_on_real_walks() -> None:
    rng = np.random.default_rng(11)
    detector, t0_s, longest_hold_s, reasons = TPoseDetector(), 0.0, 0.0, set()
    for trial in ("16_15", "16_16", "16_22", "16_32"):
        motion = load_motion(shared_data_dir() / "mocap" / "cmu_asfamc" / "16" / f"{trial}.bvh.gz")
        for condition in ("ideal", "stereo"):
            obs = synthesize_keypoints(motion, OAK_D, rng, condition)
            t_s = t0_s + np.arange(motion.n_frames) / motion.fps
            statuses = _run_detector(t_s, obs.p_c_m, obs.conf, detector)
            t0_s = t_s[-1] + 1.0 / motion.fps
            assert not any(s.state is TPoseState.READY for s in statuses), trial
            longest_hold_s = max([longest_hold_s] + [s.held_s for s in statuses])
            reasons |= {s.reason.split(":")[0] for s in statuses if s.state is TPoseState.NOT_TPOSE}
    assert t0_s > 25.0  # about 30 s of walking, long enough to fire ten times over
    assert longest_hold_s < 0.5
    assert any("arm not straight out" in r for r in reasons), reasons


def test_detector_restarts_after_a_gap_and_rejects_bad_shapes() -> None:
    capture = simulate_capture(np.random.default_rng(12))
    detector = TPoseDetector()
    statuses = _run_detector(capture.t_s[:120], capture.p_c_m[:120], capture.conf[:120], detector)
    assert statuses[-1].state is TPoseState.HOLDING and statuses[-1].held_s > 1.0
    after_gap = detector.update(capture.t_s[120] + 1.0, capture.p_c_m[120], capture.conf[120])
    assert after_gap.held_s == 0.0
    blind = detector.update(capture.t_s[120] + 1.5, capture.p_c_m[121], np.zeros(17))
    assert blind.state is TPoseState.NO_PERSON
    with pytest.raises(CalibrationError, match=r"\(17, 2\)"):
        detector.update(10.0, np.zeros((17, 2)), np.ones(17))


def test_tpose_violation_on_exact_poses() -> None:
    facing_camera = np.diag([1.0, -1.0, -1.0])  # body +X left -> camera +x, +Y up -> camera -y
    tpose_m = rest_keypoints_m(MEAN_BODY) @ facing_camera.T + np.array([0.0, 0.0, 3.0])
    assert tpose_violation(tpose_m) is None
    leaning_m = tpose_m @ rotation_about("X", math.radians(40)).T
    assert "not upright" in tpose_violation(leaning_m)


# --- store and CLI -----------------------------------------------------------------------------------


def test_store_round_trip_and_clear_errors(tmp_path, walk16, prior_without_16) -> None:
    _, result = _session(13, walk16, prior_without_16)
    cal = result.calibration
    path = save_calibration(cal, tmp_path)
    assert path == calibration_path(cal.subject, tmp_path) and list_subjects(tmp_path) == [cal.subject]
    back = load_calibration(cal.subject, tmp_path)
    arrays = ("rot_model_from_imu", "rot_sensor_from_bone", "rot_camera_from_world", "t_camera_from_world_m")
    for name in arrays + ("bone_lengths_m",):
        np.testing.assert_array_equal(getattr(back, name), getattr(cal, name))
    assert back.residuals == cal.residuals and back.created_unix_s == cal.created_unix_s
    assert back.heading_source == cal.heading_source and back.software_version == cal.software_version

    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(CalibrationStoreError, match=f"cannot read calibration file {path}"):
        load_calibration(cal.subject, tmp_path)
    document = json.loads(text)
    path.write_text(json.dumps({**document, "version": 99}))
    with pytest.raises(CalibrationStoreError, match="version 99"):
        load_calibration(cal.subject, tmp_path)
    bad = np.array(document["rot_sensor_from_bone"])
    bad[0] *= 2.0
    path.write_text(json.dumps({**document, "rot_sensor_from_bone": bad.tolist()}))
    with pytest.raises(CalibrationStoreError, match="rot_sensor_from_bone is not a rotation"):
        load_calibration(cal.subject, tmp_path)
    with pytest.raises(CalibrationStoreError, match="no calibration for subject 'nobody'"):
        load_calibration("nobody", tmp_path)
    with pytest.raises(CalibrationStoreError, match="subject name"):
        calibration_path("../etc/passwd", tmp_path)


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="sipose")
    register(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_sim_calibrates_saves_and_reports_refusals(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("SIPOSE_STATE_DIR", str(tmp_path))
    assert _cli(["calibrate", "--subject", "sim-1", "--sim", "--seed", "4"]) == 0
    out = capsys.readouterr().out
    assert "saved" in out and "R_SB error deg" in out
    cal = load_calibration("sim-1")  # from the state folder the env names
    assert (tmp_path / "calibrations" / "sim-1.json").exists() and cal.subject == "sim-1"
    with pytest.raises(CliError, match="not held still"):
        _cli(["calibrate", "--subject", "sim-2", "--sim", "--sim-pose", "moving"])
    with pytest.raises(CliError, match="use --sim"):
        _cli(["calibrate", "--subject", "live"])
    assert not (tmp_path / "calibrations" / "sim-2.json").exists()
