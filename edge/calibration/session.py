"""A calibration session on recorded data: the T-pose detector picks the held window, then the IMU
calibration (edge.calibration.imu) and the camera alignment with the body shape (edge.calibration.camera)
run on it. `sipose calibrate --sim` and the live pipeline (`sipose demo`, `sipose run`) both call
`calibrate_capture` on the frames they collected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.body.shape import BodyShape
from edge.calibration.imu import PodWindow
from edge.calibration.store import Calibration


@dataclass(frozen=True)
class Capture:
    """One calibration session's raw data: the heading reference, then the T-pose (pods and camera)."""

    reference: PodWindow  # the pods in the heading reference
    pods: PodWindow  # the pods over the T-pose session, on the camera's clock
    t_s: np.ndarray  # (T,) camera frame times
    p_c_m: np.ndarray  # (T, 17, 3) lifted keypoints
    conf: np.ndarray  # (T, 17)
    truth: object | None = None  # the simulator's truth (edge.cli_calibrate.SimTruth), if any


@dataclass(frozen=True)
class SessionResult:
    calibration: Calibration
    detected_at_s: float  # when the detector said ready
    hold_start_s: float


def calibrate_capture(
    capture: Capture, subject: str, use_reference: bool = True, shape_prior: BodyShape | None = None
) -> SessionResult:
    """The session's logic on recorded data: the T-pose detector picks the held window, then the IMU
    calibration and the camera alignment run on it. Raises CalibrationRefused with the reason."""
    from edge.body.shape_fit import ShapeFitSettings
    from edge.calibration import CalibrationRefused
    from edge.calibration.camera import (
        DEFAULT_CAMERA_ALIGNMENT_SETTINGS,
        CameraAlignmentSettings,
        align_camera,
    )
    from edge.calibration.imu import apply_imu_calibration, calibrate_imu, mean_rotation
    from edge.calibration.store import make_calibration
    from edge.calibration.tpose import TPoseDetector, TPoseState

    detector = TPoseDetector()
    status, t_end_s = None, float("nan")
    for t_s, p, c in zip(capture.t_s, capture.p_c_m, capture.conf, strict=True):
        status, t_end_s = detector.update(float(t_s), p, c), float(t_s)
        if status.state is TPoseState.READY:
            break
    if status is None or status.state is not TPoseState.READY or status.hold_start_s is None:
        reason = "no frames" if status is None else status.message()
        raise CalibrationRefused("tpose", f"no T-pose held for {detector.settings.hold_s:.0f} s: {reason}")
    t_start_s = status.hold_start_s
    pods = capture.pods.select(t_start_s, t_end_s)
    imu = calibrate_imu(pods, capture.reference if use_reference else None)
    rot_mb, _ = apply_imu_calibration(
        pods.quat_imu_from_sensor, pods.acc_imu_mps2, imu.rot_model_from_imu, imu.rot_sensor_from_bone
    )
    in_window = (capture.t_s >= t_start_s) & (capture.t_s <= t_end_s)
    pelvis_ok = np.all(np.isfinite(rot_mb[:, 0]), axis=(-2, -1))  # a live pod may miss a tick (NaN)
    settings = DEFAULT_CAMERA_ALIGNMENT_SETTINGS
    if shape_prior is not None:
        settings = CameraAlignmentSettings(shape_fit=ShapeFitSettings(prior=shape_prior))
    camera = align_camera(
        capture.p_c_m[in_window], capture.conf[in_window], mean_rotation(rot_mb[pelvis_ok, 0]), settings
    )
    extra = {"tpose_detected_after_s": t_end_s - float(capture.t_s[0])}
    return SessionResult(make_calibration(subject, imu, camera, extra), t_end_s, t_start_s)
