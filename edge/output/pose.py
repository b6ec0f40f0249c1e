"""`PoseFrame`: one frame of the pipeline's result, as every live-output sink sends it.

Frames: the WORLD frame of the body model (Y up, metres; edge.body.skeleton), not the camera frame the
network works in (the pipeline converts the root; joint 0 comes from the pelvis pod, already in the
world). `rot_local[0]` is the pelvis's global orientation
(rot_world_from_pelvis), `rot_local[j]` for j > 0 the rotation of joint j relative to its parent
(rot_parent_from_joint), SMPL's pose parameters as matrices. Times: `t_pose_s` is when the frame's data
was sampled, on the pipeline (pod) clock; `t_host_s` when the frame was produced, on the host's clock.
"""

from __future__ import annotations

import copy
import enum
import math
from dataclasses import dataclass

import numpy as np

from edge.body.rotations import matrix_to_quat, quat_to_matrix
from edge.body.skeleton import N_JOINTS
from edge.output import OutputError

_ORTHO_TOL = 1e-3  # |R^T R - I| above this is not a rotation (float32 round trips stay below 1e-6)


class PoseFlags(enum.IntFlag):
    """Per-frame status bits; the wire formats carry them as they are (FORMAT.md)."""

    NONE = 0
    CAMERA_DROPOUT = 1  # keypoint confidence too low: translation carried on IMU and foot contact
    ROOT_UNCERTAIN = 2  # the root position's std is past the tracker's uncertain_std_m (a long dropout)


KNOWN_FLAGS = PoseFlags.CAMERA_DROPOUT | PoseFlags.ROOT_UNCERTAIN


@dataclass(frozen=True)
class PoseFrame:
    """One output frame; arrays are private float64 copies, checked for shape and finiteness."""

    seq: int  # frame counter, from 0, +1 per pipeline tick (a gap = frames the sink never got)
    t_pose_s: float  # sample time of the frame, pipeline clock
    t_host_s: float  # when the frame was produced, host clock
    rot_local: np.ndarray  # (24, 3, 3) joint 0 world-from-pelvis, joint j parent-from-joint
    root_pos_m: np.ndarray  # (3,) pelvis joint, world
    root_vel_mps: np.ndarray  # (3,) pelvis velocity, world
    contact: np.ndarray  # (2,) foot contact probability, left then right, 0..1
    confidence: float  # camera keypoint confidence 0..1 (0 = the camera does not see the subject)
    flags: PoseFlags = PoseFlags.NONE
    latency_ms: float = 0.0  # t_host_s minus the capture time of the newest input, in ms

    def __post_init__(self) -> None:
        if isinstance(self.seq, bool) or not isinstance(self.seq, (int, np.integer)) or self.seq < 0:
            raise OutputError(f"seq must be an int >= 0, got {self.seq!r}")
        object.__setattr__(self, "seq", int(self.seq))
        for name in ("t_pose_s", "t_host_s", "confidence", "latency_ms"):
            value = getattr(self, name)
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise OutputError(f"{name} must be a number, got {value!r}") from None
            if not math.isfinite(number):
                raise OutputError(f"{name} must be finite, got {number}")
            object.__setattr__(self, name, number)
        rot = _array("rot_local", self.rot_local, (N_JOINTS, 3, 3))
        err = np.abs(np.swapaxes(rot, -1, -2) @ rot - np.eye(3)).max()
        if err > _ORTHO_TOL or np.any(np.linalg.det(rot) <= 0):
            raise OutputError(f"rot_local is not 24 rotation matrices (|R^T R - I| = {err:.2g})")
        object.__setattr__(self, "rot_local", rot)
        object.__setattr__(self, "root_pos_m", _array("root_pos_m", self.root_pos_m, (3,)))
        object.__setattr__(self, "root_vel_mps", _array("root_vel_mps", self.root_vel_mps, (3,)))
        object.__setattr__(self, "contact", _array("contact", self.contact, (2,)))
        object.__setattr__(self, "flags", PoseFlags(int(self.flags)) & KNOWN_FLAGS)

    def stamped(self, t_host_s: float, latency_ms: float) -> PoseFrame:
        """This frame with its production time and latency set, the rest as it is (not checked again): the
        pipeline stamps a frame once it is built and checked, so that its latency includes the checks
        (0.1-0.2 ms of a live tick)."""
        frame = copy.copy(self)
        for name, value in (("t_host_s", t_host_s), ("latency_ms", latency_ms)):
            number = float(value)
            if not math.isfinite(number):
                raise OutputError(f"{name} must be finite, got {number}")
            object.__setattr__(frame, name, number)
        return frame

    @property
    def camera_dropout(self) -> bool:
        """The camera does not see the subject well enough; the root translation is IMU-only."""
        return bool(self.flags & PoseFlags.CAMERA_DROPOUT)

    def quat_local_wxyz(self) -> np.ndarray:
        """(24, 4) unit quaternions (w, x, y, z), w >= 0, of `rot_local`; read-only, computed once (the UDP
        stream and the recorder both ask, every frame)."""
        quat = self.__dict__.get("_quat_local_wxyz")
        if quat is None:
            quat = matrix_to_quat(self.rot_local)
            quat.setflags(write=False)
            object.__setattr__(self, "_quat_local_wxyz", quat)
        return quat

    @classmethod
    def from_quat(cls, quat_local_wxyz: np.ndarray, **fields: object) -> PoseFrame:
        """A frame from (24, 4) wxyz quaternions (normalised here) instead of matrices."""
        quat = _array("quat_local_wxyz", quat_local_wxyz, (N_JOINTS, 4))
        norms = np.linalg.norm(quat, axis=-1)
        if np.any(norms < 1e-6):
            raise OutputError(f"quat_local_wxyz has a zero quaternion at joint {int(np.argmin(norms))}")
        return cls(rot_local=quat_to_matrix(quat), **fields)  # type: ignore[arg-type]


def _array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise OutputError(
            f"{name} must be a numeric array of shape {shape}, got {type(value).__name__}"
        ) from None
    if arr.shape != shape:
        raise OutputError(f"{name} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise OutputError(f"{name} has non-finite values")
    arr.setflags(write=False)
    return arr
