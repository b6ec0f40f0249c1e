"""Write motion on the body model as BVH: the subject's own skeleton, metres, Y up, 60 Hz as given.

The hierarchy is the 24-joint body model (edge.body.skeleton) with each joint's rest offset from the
subject's bone lengths (edge.body.shape.BodyShape.offsets_m), so the rest pose is the body model's
T-pose and a frame's joint rotations are `rot_local` unchanged: BVH and the body model's FK compose the
same way (global_j = global_parent @ local_j, pos_j = pos_parent + global_parent @ offset_j). Channels:
the root has Xposition Yposition Zposition Zrotation Xrotation Yrotation, every other joint
Zrotation Xrotation Yrotation (R = Rz Rx Ry, the order Blender and MotionBuilder expect). The leaves
(feet, head, hands) end in an End Site continuing their bone. edge.mocap.joint_map's `sipose` table reads
the file back (tests/test_bvh_write.py: same joint positions).
"""

from __future__ import annotations

from pathlib import Path
from typing import TextIO

import numpy as np
from scipy.spatial.transform import Rotation

from edge.body.shape import BodyShape
from edge.body.skeleton import JOINT_NAMES, N_JOINTS, PARENTS
from edge.errors import SiposeError

END_SITE_M = 0.05  # how far the End Site of a leaf continues its bone
EULER_ORDER = "ZXY"  # intrinsic: R = Rz @ Rx @ Ry, matching the channel order below


class BvhWriteError(SiposeError):
    """The motion handed to the writer is malformed (shapes, non-finite values, frame rate)."""


def _children(joint: int) -> list[int]:
    return [j for j in range(N_JOINTS) if PARENTS[j] == joint]


def hierarchy_text(shape: BodyShape) -> str:
    """The HIERARCHY section for `shape` (joints in body-model order, depth first)."""
    offsets = shape.offsets_m()
    lines: list[str] = ["HIERARCHY"]

    def emit(joint: int, depth: int) -> None:
        pad = "  " * depth
        keyword = "ROOT" if joint == 0 else "JOINT"
        lines.append(f"{pad}{keyword} {JOINT_NAMES[joint]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in offsets[joint])}")
        if joint == 0:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
        else:
            lines.append(f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation")
        children = _children(joint)
        for child in children:
            emit(child, depth + 1)
        if not children:
            bone = offsets[joint]
            norm = float(np.linalg.norm(bone))
            end = bone / norm * END_SITE_M if norm > 0 else np.array([0.0, END_SITE_M, 0.0])
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET {' '.join(f'{v:.6f}' for v in end)}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    return "\n".join(lines) + "\n"


def _file_order() -> list[int]:
    """Body joints in the order their channels appear in the file (depth first from the root)."""
    order: list[int] = []

    def visit(joint: int) -> None:
        order.append(joint)
        for child in _children(joint):
            visit(child)

    visit(0)
    return order


def motion_rows(rot_local: np.ndarray, root_pos_m: np.ndarray) -> np.ndarray:
    """(T, 3 + 3 * 24) channel values: root position (m), then Z X Y Euler degrees per joint."""
    n = rot_local.shape[0]
    order = _file_order()
    rot = Rotation.from_matrix(rot_local[:, order].reshape(-1, 3, 3))
    euler_deg = rot.as_euler(EULER_ORDER, degrees=True)
    return np.concatenate([root_pos_m, euler_deg.reshape(n, 3 * N_JOINTS)], axis=1)


def _check(rot_local: np.ndarray, root_pos_m: np.ndarray, fps: float) -> None:
    if rot_local.ndim != 4 or rot_local.shape[1:] != (N_JOINTS, 3, 3):
        raise BvhWriteError(f"rot_local has shape {rot_local.shape}, expected (T, {N_JOINTS}, 3, 3)")
    if root_pos_m.shape != (rot_local.shape[0], 3):
        raise BvhWriteError(f"root_pos_m has shape {root_pos_m.shape}, expected ({rot_local.shape[0]}, 3)")
    if not (np.all(np.isfinite(rot_local)) and np.all(np.isfinite(root_pos_m))):
        raise BvhWriteError("the motion holds non-finite values; fill or cut them before writing BVH")
    if not fps > 0:
        raise BvhWriteError(f"fps must be > 0, got {fps}")


class BvhWriter:
    """Streams frames into a BVH file: header first, frames as they come, the frame count patched at close.

    For long recordings (export with a progress bar) and for the demo, which writes as it runs.
    """

    _COUNT_WIDTH = 10  # the "Frames:" count is written padded so close() can patch it in place

    def __init__(self, path: str | Path, shape: BodyShape, fps: float) -> None:
        if not fps > 0:
            raise BvhWriteError(f"fps must be > 0, got {fps}")
        self.path = Path(path)
        self.frames = 0
        self._file: TextIO = self.path.open("w", newline="\n")
        self._file.write(hierarchy_text(shape))
        self._file.write("MOTION\n")
        self._count_at = self._file.tell() + len("Frames: ")
        self._file.write(f"Frames: {0:<{self._COUNT_WIDTH}d}\n")
        self._file.write(f"Frame Time: {1.0 / fps:.8f}\n")

    def write(self, rot_local: np.ndarray, root_pos_m: np.ndarray) -> None:
        """Append frames: rot_local (T, 24, 3, 3) or (24, 3, 3), root_pos_m (T, 3) or (3,)."""
        rot_local = np.asarray(rot_local, dtype=np.float64)
        root_pos_m = np.asarray(root_pos_m, dtype=np.float64)
        if rot_local.ndim == 3:
            rot_local, root_pos_m = rot_local[None], root_pos_m[None]
        _check(rot_local, root_pos_m, 1.0)
        for row in motion_rows(rot_local, root_pos_m):
            self._file.write(" ".join(f"{v:.6f}" for v in row) + "\n")
        self.frames += rot_local.shape[0]

    def close(self) -> None:
        if self._file.closed:
            return
        self._file.seek(self._count_at)
        self._file.write(f"{self.frames:<{self._COUNT_WIDTH}d}")
        self._file.close()

    def __enter__(self) -> BvhWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_bvh(
    path: str | Path, rot_local: np.ndarray, root_pos_m: np.ndarray, shape: BodyShape, fps: float
) -> Path:
    """Write a whole motion (rot_local (T, 24, 3, 3) relative to the T-pose, root_pos_m (T, 3) world)."""
    rot_local = np.asarray(rot_local, dtype=np.float64)
    root_pos_m = np.asarray(root_pos_m, dtype=np.float64)
    _check(rot_local, root_pos_m, fps)
    with BvhWriter(path, shape, fps) as writer:
        writer.write(rot_local, root_pos_m)
    return Path(path)
