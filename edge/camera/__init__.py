"""Stereo camera sources: one interface (`source`), chosen by URL with `open_camera`, plus calibration.

Modules: `source` (the types, rectification and the URL factory), `depthai_source` (Luxonis OAK-D),
`uvc` (side-by-side UVC cameras and videos through OpenCV), `replay` (recorded frames and keypoints),
`calibrate` (checkerboard stereo calibration). Backends are imported only when their URL is opened, so
importing this package needs neither depthai nor a camera.
"""

from edge.camera.source import (
    CalibrationError,
    CameraConfig,
    CameraError,
    CameraNotFound,
    CameraSource,
    Rectifier,
    StereoCalibration,
    StereoFrame,
    StereoKeypoints,
    open_camera,
    rectify_raw_pair,
)

__all__ = [
    "CalibrationError",
    "CameraConfig",
    "CameraError",
    "CameraNotFound",
    "CameraSource",
    "Rectifier",
    "StereoCalibration",
    "StereoFrame",
    "StereoKeypoints",
    "open_camera",
    "rectify_raw_pair",
]
