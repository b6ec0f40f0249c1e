"""Body shape = the subject's 23 bone lengths; with the fixed rest directions they give the rest offsets.

`BodyShape.bone_lengths_m` (23,) is THE shape vector: the networks take it as input, FK consumes it
(through `offsets_m()`), shape estimation (edge.body.shape_fit) produces it. Entry b - 1 is bone b,
the segment from joint b to its parent (edge.body.skeleton).

`TEMPLATE_DIRECTIONS` (23, 3) are the unit directions of the bones in the rest pose (T-pose: legs
straight down, arms straight out sideways, palms down; Y up, facing +Z, +X = left), shared by every
body. They and `MEAN_BODY` come from the committed `mean_body.json`, which
`python -m edge.body.make_mean_body --mocap ../shared/data/mocap` writes from the real mocap
(see that module for the method and the subjects used).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.body.skeleton import JOINT_INDEX, MIRROR_JOINTS, N_BONES, N_JOINTS, PARENTS
from edge.errors import SiposeError

MEAN_BODY_PATH = Path(__file__).with_name("mean_body.json")

# Bone b-1 of the mirrored body is bone MIRROR_BONES[b-1] of the original (bones indexed by child joint).
MIRROR_BONES: tuple[int, ...] = tuple(MIRROR_JOINTS[b] - 1 for b in range(1, N_JOINTS))


class ShapeError(SiposeError):
    """A shape vector, offset table or mean-body file is malformed."""


@dataclass(frozen=True)
class BodyShape:
    """A body's 23 bone lengths in metres (entry b - 1 = bone from joint b to its parent)."""

    bone_lengths_m: np.ndarray  # (23,)

    def __post_init__(self) -> None:
        lengths = np.array(self.bone_lengths_m, dtype=np.float64)  # a private copy: frozen means frozen
        if lengths.shape != (N_BONES,):
            raise ShapeError(f"bone_lengths_m has shape {lengths.shape}, expected ({N_BONES},)")
        if not np.all(np.isfinite(lengths)) or np.any(lengths < 0):
            raise ShapeError(f"bone_lengths_m must be finite and >= 0, got {lengths.tolist()}")
        lengths.setflags(write=False)
        object.__setattr__(self, "bone_lengths_m", lengths)

    def offsets_m(self) -> np.ndarray:
        """(24, 3) rest offsets of each joint in its parent's frame; row 0 (the root) is zeros."""
        offsets = np.zeros((N_JOINTS, 3))
        offsets[1:] = TEMPLATE_DIRECTIONS * self.bone_lengths_m[:, None]
        return offsets

    def rest_positions_m(self) -> np.ndarray:
        """(24, 3) joint positions in the rest pose, pelvis at the origin."""
        offsets = self.offsets_m()
        pos = np.zeros((N_JOINTS, 3))
        for joint in range(1, N_JOINTS):
            pos[joint] = pos[PARENTS[joint]] + offsets[joint]
        return pos

    def height_m(self) -> float:
        """Rest-pose vertical distance from the mean of the foot joints (10, 11) up to the head joint (15).

        A joint-to-joint height: for the neutral SMPL it is about 1.50 m; a person's stature adds the
        skull above the head joint and the sole below the foot joint.
        """
        pos = self.rest_positions_m()
        feet_y = 0.5 * (pos[JOINT_INDEX["L_Foot"], 1] + pos[JOINT_INDEX["R_Foot"], 1])
        return float(pos[JOINT_INDEX["Head"], 1] - feet_y)

    def scaled(self, factors: float | np.ndarray) -> BodyShape:
        """Bone lengths times a scalar or a (23,) per-bone factor."""
        f = np.asarray(factors, dtype=np.float64)
        if f.shape not in ((), (N_BONES,)):
            raise ShapeError(f"scale factors have shape {f.shape}, expected () or ({N_BONES},)")
        return BodyShape(self.bone_lengths_m * f)

    def mirrored(self) -> BodyShape:
        """The left-right mirror image: each left bone takes its right partner's length and vice versa."""
        return BodyShape(self.bone_lengths_m[list(MIRROR_BONES)])

    def to_vector(self) -> np.ndarray:
        """(23,) float64 copy of the bone lengths (the network input)."""
        return np.array(self.bone_lengths_m)

    @classmethod
    def from_vector(cls, vector: np.ndarray) -> BodyShape:
        """Inverse of `to_vector`."""
        return cls(np.asarray(vector, dtype=np.float64))


@dataclass(frozen=True)
class MeanBodyFile:
    """The contents of mean_body.json that code uses (the file also records its provenance)."""

    template_directions: np.ndarray  # (23, 3) unit
    mean_bone_lengths_m: np.ndarray  # (23,)
    std_bone_lengths_m: np.ndarray  # (23,) across subjects; the spread of real adults


def load_mean_body_file(path: Path = MEAN_BODY_PATH) -> MeanBodyFile:
    """Read and check mean_body.json."""
    data = json.loads(Path(path).read_text())
    dirs = np.asarray(data["template_directions"], dtype=np.float64)
    mean = np.asarray(data["mean_bone_lengths_m"], dtype=np.float64)
    std = np.asarray(data["std_bone_lengths_m"], dtype=np.float64)
    if dirs.shape != (N_BONES, 3) or mean.shape != (N_BONES,) or std.shape != (N_BONES,):
        raise ShapeError(
            f"{path}: template_directions {dirs.shape}, mean_bone_lengths_m {mean.shape}, std_bone_lengths_m "
            f"{std.shape}; expected ({N_BONES}, 3), ({N_BONES},), ({N_BONES},)"
        )
    norms = np.linalg.norm(dirs, axis=1)
    if not np.allclose(norms, 1.0, atol=1e-6):
        raise ShapeError(f"{path}: template_directions must be unit vectors, norms {norms.round(6).tolist()}")
    return MeanBodyFile(dirs, mean, std)


_MEAN_FILE = load_mean_body_file()
TEMPLATE_DIRECTIONS: np.ndarray = _MEAN_FILE.template_directions  # (23, 3)
TEMPLATE_DIRECTIONS.setflags(write=False)
MEAN_BODY = BodyShape(_MEAN_FILE.mean_bone_lengths_m)
STD_BONE_LENGTHS_M: np.ndarray = _MEAN_FILE.std_bone_lengths_m  # (23,)
STD_BONE_LENGTHS_M.setflags(write=False)
