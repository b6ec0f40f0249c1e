"""Capture-time calibration (DESIGN.md "Calibration at capture time"; TransPose's live demo, per pod).

The steps, each a module with pure functions over plain arrays:

1. `imu`: the pods held still in a known orientation (the heading reference) give each pod's
   IMU-world -> model-world rotation R_MI; a held T-pose gives each sensor -> bone rotation
   R_SB = (R_MI R_IS)^T R_bone(T-pose). Both windows are checked: steady and level, or refused.
2. `camera`: the stereo T-pose keypoints give the body shape (edge.body.shape_fit) and, with the pelvis
   pod's calibrated orientation, the IMU-to-camera alignment rot_camera_from_world (and translation).
3. `tpose`: a small stateful detector that says, from the lifted keypoints alone, when a T-pose has been
   held long enough, so a headless appliance calibrates by itself.
4. `store`: the `Calibration` record, saved per subject as JSON under the state folder.

Frames: the pods' worlds are Z up with an arbitrary heading each (VQF, 6-axis); the model world is the
body model's (Y up) with +Z the way the subject faces in the T-pose; the camera frame is OpenCV's.
"""

from __future__ import annotations

from edge.errors import SiposeError


class CalibrationError(SiposeError):
    """Malformed calibration input (shapes, times, settings) or an unreadable calibration file."""


class CalibrationRefused(CalibrationError):
    """The capture was well-formed but not good enough to calibrate from; `reason` says why, for the user.

    `check` names the test that failed (e.g. "steady", "level", "shape_fit"), so callers can react
    (ask the subject to hold still, to raise the arms) without parsing the message.
    """

    def __init__(self, check: str, reason: str) -> None:
        super().__init__(f"calibration refused ({check}): {reason}")
        self.check = check
        self.reason = reason
