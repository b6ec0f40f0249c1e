"""A whole capture session on simulated hardware, built from a real motion clip (the demo's world).

Timeline (seconds from the pods' boot), the way a user runs the kit:
    pods' own still pre-roll          pod_raw_streams' `calibration_still_s` (the pods lie in the box)
    REFERENCE  `reference_s`         the pods lie flat, face up, arrows towards where the subject will face
                                     (edge.calibration.imu's heading reference); nobody in view
    STRAP ON   `strap_s`             each pod turns from the table to its place on the body; nobody in view
    T-POSE     `tpose_s`             the subject stands in a T-pose facing +Z (the model world it defines)
    BLEND      `blend_s`             from the T-pose into the clip's first frame
    CLIP                             the real motion, with one camera dropout of `dropout_s` in the middle

World = the body model's (Y up), origin on the floor below the T-pose pelvis, +Z the T-pose facing: the
clip is turned and moved so that its first frame stands there. The pods' raw gyro/accel come from
edge.synth.imu (`pod_raw_streams`: noise, bias, the chip's LSBs) for the six sites on the body with a
random mounting; the camera's 2D detections from edge.synth.stereo (`observe_body`, stereo condition).
Everything is seeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.body.fk import forward_kinematics
from edge.body.rotations import matrix_to_quat, quat_to_matrix, rotation_about
from edge.body.shape import BodyShape
from edge.body.skeleton import N_JOINTS
from edge.calibration.imu import FLAT_FORWARD_ROT_MODEL_FROM_SENSOR
from edge.pods.resample import slerp_wxyz
from edge.synth.imu import (
    SENSOR_SITES,
    ImuSynthSettings,
    PodRawStreams,
    central_difference_acc,
    pod_raw_streams,
    random_mountings,
    sensor_points_world_m,
)
from edge.synth.stereo import OAK_D, CameraPose, StereoObs, StereoRig, look_at, observe_body


@dataclass(frozen=True)
class SceneSettings:
    reference_s: float = 1.5
    strap_s: float = 1.0
    tpose_s: float = 4.5  # the T-pose detector needs about 3 s of hold
    blend_s: float = 1.0
    dropout_s: float = 2.0  # one camera dropout, centred in the clip
    camera_distance_m: float = 2.5
    camera_height_m: float = 1.2
    mounting_range_deg: float = 15.0
    imu: ImuSynthSettings = ImuSynthSettings(calibration_still_s=1.0, calibration_window_s=0.5)


@dataclass(frozen=True)
class Scene:
    """The session per frame (T at `fps`, pods' raw clock `t_s`): the truth and what the sensors see."""

    fps: float
    t_s: np.ndarray  # (T,) frame times on the pods' raw clock (0 = boot)
    rot_local: np.ndarray  # (T, 24, 3, 3) the subject's pose (meaningful from the T-pose on)
    root_pos_m: np.ndarray  # (T, 3)
    shape: BodyShape
    phase: np.ndarray  # (T,) str: "reference", "strap", "tpose", "blend", "clip"
    streams: PodRawStreams  # the six pods' raw samples (edge.synth.imu)
    rot_bone_from_sensor: np.ndarray  # (6, 3, 3) true mountings
    rig: StereoRig
    camera: CameraPose
    obs: StereoObs  # the camera's 2D detections per frame (confidence 0 where nobody is in view)
    camera_dropout: np.ndarray  # (T,) bool, the clip's camera dropout

    def window(self, phase: str) -> tuple[float, float]:
        """(first, last) frame time of a phase, raw clock."""
        t = self.t_s[self.phase == phase]
        return float(t[0]), float(t[-1])

    @property
    def pos_world_m(self) -> np.ndarray:
        return forward_kinematics(self.rot_local, self.shape, self.root_pos_m)[0]


def _heading_rad(rot: np.ndarray) -> float:
    """Heading (about +Y) of a root rotation: where its +Z points, projected on the floor."""
    forward = rot @ np.array([0.0, 0.0, 1.0])
    return math.atan2(forward[0], forward[2])


def _slerp_rot(rot_a: np.ndarray, rot_b: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """(K, ..., 3, 3) rotations from rot_a (..., 3, 3) to rot_b at fractions (K,)."""
    qa, qb = matrix_to_quat(rot_a), matrix_to_quat(rot_b)
    out = [quat_to_matrix(slerp_wxyz(qa, qb, np.full(qa.shape[:-1], f))) for f in fraction]
    return np.stack(out)


def build_scene(clip, rng: np.random.Generator, settings: SceneSettings = SceneSettings()) -> Scene:
    """The session for `clip` (anything Motion-like at 60 Hz: rot_local, root_pos_m, shape, fps)."""
    fps = float(clip.fps)
    s = settings
    n_ref, n_strap = round(s.reference_s * fps), round(s.strap_s * fps)
    n_tpose, n_blend = round(s.tpose_s * fps), round(s.blend_s * fps)
    n_clip = clip.rot_local.shape[0]

    # The clip turned and moved so its first frame stands at the origin facing +Z.
    turn = rotation_about("Y", -_heading_rad(clip.rot_local[0, 0]))
    clip_rot = clip.rot_local.copy()
    clip_rot[:, 0] = turn @ clip_rot[:, 0]
    clip_root = (clip.root_pos_m - clip.root_pos_m[0]) @ turn.T
    floor_y_m = forward_kinematics(clip_rot, clip.shape, clip_root)[0][..., 1].min()
    clip_root[:, 1] -= floor_y_m  # the floor at y = 0 (the lowest joint of the clip)
    tpose_rot = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    rest_m = clip.shape.rest_positions_m()
    tpose_root = np.array([0.0, rest_m[0, 1] - rest_m[:, 1].min(), 0.0])  # lowest joint on the floor

    blend_rot = _slerp_rot(tpose_rot, clip_rot[0], (np.arange(n_blend) + 0.5) / n_blend)
    blend_root = tpose_root + np.outer((np.arange(n_blend) + 0.5) / n_blend, clip_root[0] - tpose_root)
    n_pre = n_ref + n_strap
    rot_local = np.concatenate([np.tile(tpose_rot, (n_pre + n_tpose, 1, 1, 1)), blend_rot, clip_rot])
    root_pos_m = np.concatenate([np.tile(tpose_root, (n_pre + n_tpose, 1)), blend_root, clip_root])
    phase = np.array(["reference"] * n_ref + ["strap"] * n_strap + ["tpose"] * n_tpose + ["blend"] * n_blend
                     + ["clip"] * n_clip)  # fmt: skip
    n = rot_local.shape[0]

    # Pods: on the table (flat, arrows +Z) for the reference, turned onto the body while strapped on.
    pos_m, rot_world = forward_kinematics(rot_local, clip.shape, root_pos_m)
    mounting = random_mountings(rng, s.mounting_range_deg)  # (6, 3, 3) rot_bone_from_sensor
    joints = [site.joint for site in SENSOR_SITES]
    rot_ws = rot_world[:, joints] @ mounting  # (T, 6, 3, 3)
    rot_ws[:n_ref] = FLAT_FORWARD_ROT_MODEL_FROM_SENSOR
    rot_ws[n_ref:n_pre] = _slerp_rot(
        FLAT_FORWARD_ROT_MODEL_FROM_SENSOR, rot_ws[n_pre], (np.arange(n_strap) + 0.5) / n_strap
    )
    acc_ws = central_difference_acc(
        sensor_points_world_m(pos_m, rot_world, clip.shape.offsets_m()), fps, s.imu.acc_smoothing_frames
    )
    acc_ws[:n_pre] = 0.0  # on the table and while being strapped on: no translation worth modelling
    streams = pod_raw_streams(rng, rot_ws, acc_ws, fps, s.imu)

    # Camera: in front of the T-pose, looking at the pelvis; nobody in view until the T-pose.
    target = np.array([0.0, tpose_root[1], 0.0])
    camera = look_at(np.array([0.0, s.camera_height_m, s.camera_distance_m]), target)
    obs = observe_body(pos_m, rot_world, OAK_D, camera, rng, "stereo", fps)
    dropout = np.zeros(n, dtype=bool)
    clip_start = n_pre + n_tpose + n_blend
    mid = clip_start + n_clip // 2
    half = round(0.5 * s.dropout_s * fps)
    dropout[max(clip_start, mid - half) : mid + half] = True
    hidden = (np.arange(n) < n_pre) | dropout  # (T,)
    for name in ("conf_l", "conf_r", "conf"):
        getattr(obs, name)[hidden] = 0.0
    return Scene(
        fps=fps, t_s=streams.t_frames_s, rot_local=rot_local, root_pos_m=root_pos_m, shape=clip.shape,
        phase=phase, streams=streams, rot_bone_from_sensor=mounting, rig=OAK_D, camera=camera, obs=obs,
        camera_dropout=dropout,
    )  # fmt: skip
