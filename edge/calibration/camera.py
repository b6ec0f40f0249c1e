"""IMU-to-camera alignment and body shape from the held T-pose seen by the stereo camera.

The camera has no gravity sensor of its own here, and the pods have no idea where the camera is; the
T-pose ties them together. The shape fit (edge.body.shape_fit.fit_shape_tpose) gives the bone lengths;
the body in the camera frame is then the rest (T-) pose of that shape, rigidly fitted (weighted Kabsch)
to the time-averaged keypoints: rot_camera_from_body and the pelvis's position. Hips and shoulders fix
the heading, the whole skeleton the tilt, and the rigid rest pose is the same assumption the IMU
calibration makes (every segment at its rest orientation); the shape fit's own root rotation trades off
against its free near-T-pose joint angles, so it is a few degrees less certain. The calibrated pelvis
pod gives the pelvis in the model world (gravity's Y up, heading the T-pose's facing):
rot_model_from_pelvis. Then

    rot_camera_from_world = rot_camera_from_body @ rot_model_from_pelvis^T
    t_camera_from_world_m = root_pos_camera_m - rot_camera_from_world @ p_pelvis_world_m

The model world's origin is put on the floor below the T-pose's pelvis: p_pelvis_world_m = (0, h, 0),
h the fitted body's pelvis height above its foot joints (the floor within a few cm). Only the rotation
reaches the networks (FrameInputs.rot_camera_from_world); the translation places the world for the
tracker and the recordings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.body.fk import forward_kinematics
from edge.body.keypoints import coco17_from_body
from edge.body.shape import BodyShape
from edge.body.shape_fit import DEFAULT_SHAPE_FIT_SETTINGS, ShapeFitError, ShapeFitSettings, fit_shape_tpose
from edge.body.skeleton import FOOT_JOINTS, N_JOINTS
from edge.calibration import CalibrationError, CalibrationRefused


@dataclass(frozen=True)
class CameraAlignmentSettings:
    """`max_fit_residual_m`: time-averaged keypoints further (RMS) from the best-fitting T-pose body are
    refused: not a T-pose, two people, or a bad lift. 5 cm is several times the averaged stereo noise of a
    3 s hold (the per-frame residual, 10-20 cm at 3-4 m on an OAK-D, is mostly that noise, so it is
    reported but not gated)."""

    max_fit_residual_m: float = 0.05
    shape_fit: ShapeFitSettings = DEFAULT_SHAPE_FIT_SETTINGS

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_fit_residual_m) and self.max_fit_residual_m > 0):
            raise CalibrationError(f"max_fit_residual_m = {self.max_fit_residual_m!r}, expected > 0 metres")


DEFAULT_CAMERA_ALIGNMENT_SETTINGS = CameraAlignmentSettings()


@dataclass(frozen=True)
class CameraAlignment:
    """Where the camera is in the model world (p_camera = R p_world + t), and the subject's shape."""

    rot_camera_from_world: np.ndarray  # (3, 3)
    t_camera_from_world_m: np.ndarray  # (3,)
    shape: BodyShape
    shape_fit_residual_m: float  # RMS keypoint distance of the fit over all frames, confidence-weighted
    mean_keypoint_residual_m: float  # RMS distance of the time-averaged keypoints from the rigid rest pose
    pelvis_height_m: float  # pelvis joint above the foot joints: the world origin's depth below it
    fit_time_s: float

    def camera_position_world_m(self) -> np.ndarray:
        """The left optical centre in the model world (3,)."""
        return -self.rot_camera_from_world.T @ self.t_camera_from_world_m


def pelvis_height_m(shape: BodyShape) -> float:
    """Rest-pose height of the pelvis joint above the lower foot joint."""
    return float(-shape.rest_positions_m()[list(FOOT_JOINTS), 1].min())


def rigid_fit(
    model_m: np.ndarray, observed_m: np.ndarray, weight: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted Kabsch on (K, 3) points: R (3, 3), t (3,) minimising sum w ||R model + t - observed||^2."""
    w = weight / weight.sum()
    cm, co = w @ model_m, w @ observed_m
    u, _, vt = np.linalg.svd(((observed_m - co) * w[:, None]).T @ (model_m - cm))
    rot = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return rot, co - rot @ cm


def mean_keypoints_m(p_c_m: np.ndarray, conf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Confidence-weighted time average of keypoints (T, 17, 3) -> ((17, 3), total weight (17,))."""
    c = np.where(np.all(np.isfinite(p_c_m), axis=-1), np.asarray(conf, dtype=np.float64), 0.0)
    weight = c.sum(axis=0)
    mean = np.einsum("tk,tki->ki", c, np.nan_to_num(np.asarray(p_c_m, dtype=np.float64)))
    return mean / np.maximum(weight, 1e-12)[:, None], weight


def rest_keypoints_m(shape: BodyShape) -> np.ndarray:
    """(17, 3) COCO-17 keypoints of the rest (T-) pose, body frame, pelvis at the origin."""
    pos, rot = forward_kinematics(np.tile(np.eye(3), (1, N_JOINTS, 1, 1)), shape)
    return coco17_from_body(pos, rot)[0]


def align_camera(
    p_c_m: np.ndarray,
    conf: np.ndarray,
    rot_model_from_pelvis: np.ndarray,
    settings: CameraAlignmentSettings = DEFAULT_CAMERA_ALIGNMENT_SETTINGS,
) -> CameraAlignment:
    """The camera alignment and body shape from T-pose keypoints p_c_m (T, 17, 3), conf (T, 17), and the
    pelvis's model-world orientation over the same window (3, 3), as the calibrated pelvis pod gives it."""
    rot_mp = np.asarray(rot_model_from_pelvis, dtype=np.float64)
    if rot_mp.shape != (3, 3) or not np.allclose(rot_mp @ rot_mp.T, np.eye(3), atol=1e-6):
        raise CalibrationError(f"rot_model_from_pelvis must be a (3, 3) rotation, got shape {rot_mp.shape}")
    try:
        fit = fit_shape_tpose(p_c_m, conf, settings=settings.shape_fit)
    except ShapeFitError as exc:
        raise CalibrationRefused(
            "shape_fit", f"the camera does not see the T-pose well enough: {exc}"
        ) from None
    mean_m, weight = mean_keypoints_m(p_c_m, conf)
    seen = weight > 0
    model_m = rest_keypoints_m(fit.shape)
    rot_cb, root_cam_m = rigid_fit(model_m[seen], mean_m[seen], weight[seen])
    gap_m = mean_m[seen] - (model_m[seen] @ rot_cb.T + root_cam_m)  # rigid rest pose vs averaged keypoints
    mean_residual_m = float(np.sqrt(np.mean(np.sum(gap_m**2, axis=-1))))
    if mean_residual_m > settings.max_fit_residual_m:
        raise CalibrationRefused(
            "shape_fit",
            f"the averaged keypoints fit a T-pose body only to {100 * mean_residual_m:.1f} cm RMS "
            f"(limit {100 * settings.max_fit_residual_m:.1f} cm): not a clean T-pose in view",
        )
    rot_cw = rot_cb @ rot_mp.T
    height_m = pelvis_height_m(fit.shape)
    t_cw = root_cam_m - rot_cw @ np.array([0.0, height_m, 0.0])
    return CameraAlignment(
        rot_camera_from_world=rot_cw,
        t_camera_from_world_m=t_cw,
        shape=fit.shape,
        shape_fit_residual_m=float(fit.residual_m),
        mean_keypoint_residual_m=mean_residual_m,
        pelvis_height_m=height_m,
        fit_time_s=float(fit.fit_time_s),
    )
