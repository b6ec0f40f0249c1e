"""The perception stage: one stereo pair's 2D detections -> the network's keypoint inputs (p_C, p_R, c).

p_C is edge.perception.lifting's stereo lift in the rectified left camera's frame. p_R, the root-relative
keypoints, is p_C about its hip centre: the live detectors give 2D points only, and the stereo lift is
already metric (the paper takes p_R from a monocular 3D estimator; the network is trained with a p_R noise
of a few cm, the size of the lift's own at 2-4 m). Without both hips there is no root, so p_R and the
confidences are zeroed: a partial camera dropout for the model and the tracker.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.body.keypoints import HIP_KEYPOINTS, N_KEYPOINTS, root_relative
from edge.camera.source import StereoCalibration, StereoKeypoints
from edge.perception.lifting import lift_stereo


@dataclass(frozen=True)
class LiftedKeypoints:
    """The keypoint inputs of one camera frame, stamped with its capture time on the host clock."""

    t_capture_s: float
    p_c_m: np.ndarray  # (17, 3) left camera frame, 0 where conf is 0
    p_r_m: np.ndarray  # (17, 3) camera axes, origin at the hip centre, 0 where conf is 0
    conf: np.ndarray  # (17,) c_C in [0, 1]

    @property
    def seen(self) -> bool:
        return bool(np.any(self.conf > 0))

    @classmethod
    def unseen(cls, t_capture_s: float) -> LiftedKeypoints:
        zeros = np.zeros((N_KEYPOINTS, 3))
        return cls(t_capture_s, zeros, zeros.copy(), np.zeros(N_KEYPOINTS))


def lift_detections(detections: StereoKeypoints, calibration: StereoCalibration) -> LiftedKeypoints:
    """Stereo-lift one pair's detections (rectified pixels) with `calibration`."""
    p_c_m, conf = lift_stereo(
        detections.xy_l_px,
        detections.xy_r_px,
        detections.conf_l,
        detections.conf_r,
        calibration.intrinsics,
        calibration.baseline_m,
        calibration.depth_range_m,
    )
    if not np.all(conf[list(HIP_KEYPOINTS)] > 0):
        return LiftedKeypoints.unseen(detections.t_host_s)
    p_r_m = np.where(conf[:, None] > 0, root_relative(p_c_m), 0.0)
    return LiftedKeypoints(detections.t_host_s, p_c_m, p_r_m, conf)
