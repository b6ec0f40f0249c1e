"""`sipose calibrate`: calibrate one subject and save it under the state folder (edge.calibration).

    sipose calibrate --subject NAME --sim [--sim-pose tpose|arms-down|bowed|moving] [--seed N]
                     [--rig oak-d|zed2] [--distance-m D] [--no-reference]

The session: the pods lie still in the heading reference (flat, face up, arrows the way the subject will
face), then the subject holds a T-pose facing about that way in view of the camera. The T-pose detector
watches the keypoints until the pose has been held for 3 s; the IMU and camera calibrations run on that
window; the result is printed and saved, or the refusal's reason is printed and nothing is saved.

`--sim` synthesises the whole session through the project's own synthesis (edge.synth.imu's error model
and random mountings, each pod with its own heading, edge.synth.stereo's camera, detector noise and
lifting), so it runs without hardware and prints the errors against the synthetic truth. Live capture
from pods and camera is wired by the capture pipeline, not here.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from edge.cli import EXIT_OK, CliError

if TYPE_CHECKING:
    from edge.calibration.session import Capture
    from edge.synth.stereo import CameraPose

SIM_POSES: tuple[str, ...] = ("tpose", "arms-down", "bowed", "moving")


@dataclass(frozen=True)
class SimTruth:
    """What the synthetic session was made from."""

    rot_sensor_from_bone: np.ndarray  # (6, 3, 3) the true R_SB
    heading_rad: np.ndarray  # (6,) each pod world's heading about its z axis
    facing_rad: float  # the subject's facing about the synthesis world's Y (0 = +Z)
    camera: CameraPose  # in the synthesis world
    model_origin_world_m: (
        np.ndarray
    )  # (3,) the calibrated world's origin: floor (foot joints) below the pelvis
    bone_lengths_m: np.ndarray  # (23,)

    def rot_world_from_model(self) -> np.ndarray:
        from edge.body.rotations import rotation_about

        return rotation_about("Y", self.facing_rad)

    def rot_camera_from_model(self) -> np.ndarray:
        return self.camera.rot_camera_from_world @ self.rot_world_from_model()

    def camera_position_model_m(self) -> np.ndarray:
        pos_world_m = self.camera.position_world_m()
        return self.rot_world_from_model().T @ (pos_world_m - self.model_origin_world_m)


def simulate_capture(
    rng: np.random.Generator,
    bone_lengths_m: np.ndarray | None = None,
    pose: str = "tpose",
    seconds: float = 5.0,
    rig_name: str = "oak-d",
    distance_m: float = 3.0,
    imu_noise: bool = True,
    pose_jitter_rad: float = 0.02,
    reference_heading_error_deg: float = 1.0,
    reference_s: float = 1.5,
) -> Capture:
    """A synthetic session: the heading reference, then `pose` held for `seconds` (IMU_SITE_ORDER pods).

    `bone_lengths_m` (23,) is the subject's shape (None: the mean body randomly resized and reproportioned).

    `imu_noise` False turns every IMU error of the synthesis off (mountings stay random); pose_jitter_rad
    is the held pose's fixed deviation and sway per joint (axis-angle std, rad); the reference row points
    `reference_heading_error_deg` (std) off the subject's facing."""
    from edge.body.fk import forward_kinematics
    from edge.body.rotations import axis_angle_to_matrix, matrix_to_quat, rotation_about
    from edge.body.shape import MEAN_BODY, BodyShape
    from edge.body.skeleton import JOINT_INDEX, N_JOINTS
    from edge.calibration import CalibrationError
    from edge.calibration.camera import pelvis_height_m
    from edge.calibration.imu import FLAT_FORWARD_ROT_MODEL_FROM_SENSOR, N_SITES, PodWindow
    from edge.calibration.session import Capture
    from edge.mocap.retarget import Motion
    from edge.synth.imu import (
        DEFAULT_IMU_SYNTH_SETTINGS,
        ROT_ZUP_FROM_YUP,
        ImuSynthSettings,
        orientation_error_world,
        synthesize_imu,
    )
    from edge.synth.stereo import RIGS, look_at, observe_body

    if pose not in SIM_POSES:
        raise CalibrationError(f"simulated pose {pose!r} unknown; expected one of {SIM_POSES}")
    fps = 60.0
    n_frames = round(seconds * fps)
    if bone_lengths_m is None:  # a made-up adult: overall size and per-bone proportions off the mean
        bone_lengths_m = MEAN_BODY.bone_lengths_m * rng.uniform(0.9, 1.1) * np.exp(rng.normal(0, 0.04, 23))
    shape = BodyShape(bone_lengths_m)
    t_s = np.arange(n_frames) / fps
    facing_rad = float(rng.uniform(-math.pi, math.pi))

    # The held pose: rest (T-pose) + a small fixed deviation and sway, then the variant's changes.
    sway = np.sin(2 * np.pi * 0.3 * t_s)[:, None, None]
    pose_aa = rng.normal(0, pose_jitter_rad, (1, N_JOINTS, 3)) + sway * rng.normal(
        0, 0.25 * pose_jitter_rad, (1, N_JOINTS, 3)
    )
    j = JOINT_INDEX
    if pose == "arms-down":
        pose_aa[..., j["L_Shoulder"], 2] -= math.radians(80)
        pose_aa[..., j["R_Shoulder"], 2] += math.radians(80)
    elif pose == "bowed":
        pose_aa[..., j["Pelvis"], 0] += math.radians(45)
        pose_aa[..., [j["L_Hip"], j["R_Hip"]], 0] -= math.radians(45)
    elif pose == "moving":
        wave = np.sin(2 * np.pi * 0.6 * t_s)
        pose_aa = np.broadcast_to(pose_aa, (n_frames, N_JOINTS, 3)).copy()
        pose_aa[:, j["Pelvis"], 1] += math.radians(15) * wave
        pose_aa[:, [j["L_Shoulder"], j["R_Shoulder"]], 2] += math.radians(12) * wave[:, None]
    rot_local = np.tile(np.eye(3), (n_frames, N_JOINTS, 1, 1))
    rot_local[:] = axis_angle_to_matrix(np.broadcast_to(pose_aa, (n_frames, N_JOINTS, 3)))
    rot_local[:, 0] = rotation_about("Y", facing_rad) @ rot_local[:, 0]
    height_m = pelvis_height_m(shape)
    root_m = np.array([rng.uniform(-1, 1), height_m + 0.05, rng.uniform(-1, 1)])  # foot joints 5 cm up
    motion = Motion(
        name=f"sim_{pose}", subject="sim", source="generic", fps=fps, rot_local=rot_local,
        root_pos_m=np.tile(root_m, (n_frames, 1)), shape=shape, shape_is_subjects_own=True,
        unmapped_joints=[], fps_source=fps,
    )  # fmt: skip

    # Camera: distance_m in front of the subject (within 15 deg), optical centre 1.2 m above the floor.
    azimuth_rad = facing_rad + math.radians(rng.uniform(-15, 15))
    camera_pos_m = root_m + distance_m * np.array([math.sin(azimuth_rad), 0.0, math.cos(azimuth_rad)])
    camera_pos_m[1] = 1.2
    camera = look_at(camera_pos_m, root_m)
    pos_m, rot_world = forward_kinematics(rot_local, shape, motion.root_pos_m)
    obs = observe_body(pos_m, rot_world, RIGS[rig_name], camera, rng, "stereo", fps)

    # Pods: the synthesis's error model in the synthesis world, then each pod's own Z-up world.
    if imu_noise:
        settings = DEFAULT_IMU_SYNTH_SETTINGS
    else:
        settings = ImuSynthSettings(
            orientation_noise_deg=0.0, tilt_wander_deg=0.0, yaw_drift_deg_per_min=0.0,
            yaw_random_walk_deg_per_sqrt_s=0.0, heading_alignment_error_deg=0.0, acc_noise_mps2=0.0,
            acc_bias_mps2=0.0, acc_bias_random_walk_mps2_per_sqrt_s=0.0,
        )  # fmt: skip
        reference_heading_error_deg = 0.0
    imu = synthesize_imu(motion, rng, settings, mode="model")
    heading_rad = rng.uniform(-math.pi, math.pi, N_SITES)
    rot_imu_from_world = rotation_about("Z", heading_rad) @ ROT_ZUP_FROM_YUP  # (6, 3, 3)

    def pod_window(times_s: np.ndarray, rot_world_from_sensor: np.ndarray, acc_world_mps2: np.ndarray):
        quat = matrix_to_quat(rot_imu_from_world @ rot_world_from_sensor)
        acc = np.einsum("sij,tsj->tsi", rot_imu_from_world, acc_world_mps2)
        return PodWindow(times_s, quat, acc)

    n_ref = round(reference_s * fps)
    row_rad = facing_rad + math.radians(rng.normal(0, 1) * reference_heading_error_deg)
    rot_ref = rotation_about("Y", row_rad) @ FLAT_FORWARD_ROT_MODEL_FROM_SENSOR  # (6, 3, 3)
    rot_ref = orientation_error_world(rng, n_ref, N_SITES, fps, settings) @ rot_ref  # (n_ref, 6, 3, 3)
    acc_ref = rng.normal(0, settings.acc_noise_mps2, (n_ref, N_SITES, 3))
    truth = SimTruth(
        rot_sensor_from_bone=np.swapaxes(imu.rot_bone_from_sensor, -1, -2),
        heading_rad=heading_rad,
        facing_rad=facing_rad,
        camera=camera,
        model_origin_world_m=root_m - np.array([0.0, height_m, 0.0]),
        bone_lengths_m=shape.bone_lengths_m,
    )
    return Capture(
        reference=pod_window(np.arange(n_ref) / fps, rot_ref, acc_ref),
        pods=pod_window(t_s, imu.rot_world_from_sensor, imu.acc_world_mps2),
        t_s=t_s,
        p_c_m=obs.p_c_m,
        conf=obs.conf,
        truth=truth,
    )


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from edge.synth.stereo import RIGS

    p = groups.add_parser(
        "calibrate", help="calibrate a subject (pods' headings and mountings, camera, shape)"
    )
    p.add_argument("--subject", required=True, help="the subject's name (the calibration file's name)")
    p.add_argument("--sim", action="store_true", help="synthesise the session instead of capturing it")
    p.add_argument("--sim-pose", choices=SIM_POSES, default="tpose", help="what the synthetic subject holds")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic session (default 0)")
    p.add_argument("--rig", choices=sorted(RIGS), default="oak-d", help="synthetic stereo rig")
    p.add_argument("--distance-m", type=float, default=3.0, help="synthetic camera distance (default 3 m)")
    p.add_argument(
        "--no-reference", action="store_true", help="no heading reference: headings from nominal mountings"
    )
    p.set_defaults(func=cmd_calibrate)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from edge.body.rotations import rotation_angle_deg
    from edge.body.skeleton import IMU_SITE_ORDER
    from edge.calibration import CalibrationError
    from edge.calibration.session import calibrate_capture
    from edge.calibration.store import check_subject, save_calibration

    if not args.sim:
        raise CliError(
            "live calibration needs the capture pipeline (pods + camera), not wired yet; use --sim"
        )
    if not (1.0 <= args.distance_m <= 10.0):
        raise CliError(f"--distance-m {args.distance_m} is outside 1-10 m")
    try:
        check_subject(args.subject)
        capture = simulate_capture(
            np.random.default_rng(args.seed),
            pose=args.sim_pose,
            rig_name=args.rig,
            distance_m=args.distance_m,
        )
        result = calibrate_capture(capture, args.subject, use_reference=not args.no_reference)
    except CalibrationError as exc:
        raise CliError(str(exc)) from None
    cal = result.calibration
    path = save_calibration(cal)
    print(f"subject {cal.subject}: T-pose held {result.detected_at_s - result.hold_start_s:.1f} s, "
          f"ready at {result.detected_at_s:.1f} s; headings from {cal.heading_source}")  # fmt: skip
    position = -cal.rot_camera_from_world.T @ cal.t_camera_from_world_m
    print(f"camera at {np.round(position, 2).tolist()} m in the model world; "
          f"shape fit residual {100 * cal.residuals['shape_fit_residual_m']:.1f} cm")  # fmt: skip
    truth = capture.truth
    if truth is not None:
        err_deg = rotation_angle_deg(cal.rot_sensor_from_bone, truth.rot_sensor_from_bone)
        per_pod = ", ".join(f"{name} {e:.1f}" for name, e in zip(IMU_SITE_ORDER, err_deg, strict=True))
        print(f"vs truth: R_SB error deg: {per_pod}")
        cam_deg = float(rotation_angle_deg(cal.rot_camera_from_world, truth.rot_camera_from_model()))
        cam_m = float(np.linalg.norm(position - truth.camera_position_model_m()))
        bone_mm = 1000 * np.abs(cal.bone_lengths_m - truth.bone_lengths_m)
        print(f"vs truth: camera {cam_deg:.2f} deg, {100 * cam_m:.1f} cm; bone lengths mean "
              f"{bone_mm.mean():.0f} mm, max {bone_mm.max():.0f} mm")  # fmt: skip
    print(f"saved {path}")
    return EXIT_OK
