"""Foot-contact labels from foot speed: contact-head targets and the foot-skating metric's mask.

A foot (joint L_Foot / R_Foot, `FOOT_JOINTS`) is in contact while its speed is below 0.25 m/s
(DESIGN.md "Metrics"). The speed criterion is chosen over "displacement below 1 cm per frame" because it
does not depend on the frame rate (1 cm per frame is 0.6 m/s at 60 Hz but 1.2 m/s at 120 Hz). Speed is the
central difference over +-1 frame (one-sided at the ends); the labels are then cleaned by a majority vote
over `smoothing_frames` frames, so that a single-frame flicker around the threshold (mocap jitter at
heel strike) does not toggle the contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import median_filter

from edge.body.skeleton import FOOT_JOINTS, N_JOINTS
from edge.synth import SynthError

CONTACT_SPEED_THRESHOLD_MPS = 0.25


class ContactError(SynthError):
    """Bad input to the contact labeller."""


@dataclass(frozen=True)
class ContactSettings:
    """Contact labelling: speed threshold (m/s) and the majority-vote window (odd frames, 1 = off)."""

    speed_threshold_mps: float = CONTACT_SPEED_THRESHOLD_MPS
    smoothing_frames: int = 5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_threshold_mps) and self.speed_threshold_mps > 0):
            raise ContactError(f"speed_threshold_mps = {self.speed_threshold_mps!r}, expected a number > 0")
        if (
            type(self.smoothing_frames) is not int
            or self.smoothing_frames < 1
            or self.smoothing_frames % 2 == 0
        ):
            raise ContactError(f"smoothing_frames = {self.smoothing_frames!r}, expected an odd int >= 1")


DEFAULT_CONTACT_SETTINGS = ContactSettings()


def foot_speed_mps(pos_world_m: np.ndarray, fps: float) -> np.ndarray:
    """Speed (T, 2) of the left and right foot joints, from joint positions (T, 24, 3)."""
    pos_world_m = np.asarray(pos_world_m, dtype=np.float64)
    if pos_world_m.ndim != 3 or pos_world_m.shape[1:] != (N_JOINTS, 3):
        raise ContactError(f"pos_world_m has shape {pos_world_m.shape}, expected (T, {N_JOINTS}, 3)")
    if not (math.isfinite(fps) and fps > 0):
        raise ContactError(f"fps = {fps!r}, expected a number > 0")
    feet_m = pos_world_m[:, list(FOOT_JOINTS)]  # (T, 2, 3)
    if feet_m.shape[0] < 2:
        return np.zeros(feet_m.shape[:2])
    vel_mps = np.gradient(feet_m, 1.0 / fps, axis=0)  # (T, 2, 3)
    return np.linalg.norm(vel_mps, axis=-1)


def foot_contact(
    pos_world_m: np.ndarray, fps: float, settings: ContactSettings = DEFAULT_CONTACT_SETTINGS
) -> np.ndarray:
    """Contact labels (T, 2) bool, (left, right), from joint positions (T, 24, 3) at `fps`."""
    slow = foot_speed_mps(pos_world_m, fps) < settings.speed_threshold_mps  # (T, 2)
    if settings.smoothing_frames == 1 or slow.shape[0] == 0:
        return slow
    # The median of booleans over an odd window is their majority vote.
    voted = median_filter(slow.astype(np.uint8), size=(settings.smoothing_frames, 1), mode="nearest")
    return voted.astype(bool)
