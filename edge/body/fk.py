"""Forward kinematics of the 24-joint skeleton over whole sequences, and its inverse for rotations.

`rot_local[t, i]` is joint i's rotation relative to its parent (`rot_parent_from_joint`), identity in
the rest pose (T-pose). Joint i sits at `offsets_m[i]` in its parent's frame. Vectorised over T; the
only Python loop is over the 24 joints (parents come before children).
"""

from __future__ import annotations

import numpy as np

from edge.body.shape import BodyShape, ShapeError
from edge.body.skeleton import N_JOINTS, PARENTS


def _offsets(shape: BodyShape | np.ndarray, n_frames: int) -> np.ndarray:
    """(24, 3) shared, or (T, 24, 3) per frame (a batch of different bodies, as the shape fit uses)."""
    if isinstance(shape, BodyShape):
        return shape.offsets_m()
    offsets_m = np.asarray(shape, dtype=np.float64)
    if offsets_m.shape not in ((N_JOINTS, 3), (n_frames, N_JOINTS, 3)):
        raise ShapeError(
            f"offsets_m has shape {offsets_m.shape}, expected ({N_JOINTS}, 3) or ({n_frames}, {N_JOINTS}, 3)"
        )
    return offsets_m


def _with_ancestors(joints: tuple[int, ...]) -> frozenset[int]:
    needed: set[int] = set()
    for joint in joints:
        while joint >= 0 and joint not in needed:
            needed.add(joint)
            joint = PARENTS[joint]
    return frozenset(needed)


def forward_kinematics(
    rot_local: np.ndarray,
    shape: BodyShape | np.ndarray,
    root_pos_m: np.ndarray | None = None,
    joints: tuple[int, ...] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (T, 24, 3, 3) + shape (BodyShape, rest offsets (24, 3) or (T, 24, 3)) + root (T, 3).

    Returns (pos_world_m (T, 24, 3), rot_world_from_joint (T, 24, 3, 3)). `root_pos_m` None puts the
    pelvis at the origin. Joint 0's local rotation is the root's world rotation. `joints`: compute only
    these and their ancestors (the live step needs the feet: 9 of 24); the others are NaN.
    """
    rot_local = np.asarray(rot_local, dtype=np.float64)
    if rot_local.ndim != 4 or rot_local.shape[1:] != (N_JOINTS, 3, 3):
        raise ShapeError(f"rot_local has shape {rot_local.shape}, expected (T, {N_JOINTS}, 3, 3)")
    n_frames = rot_local.shape[0]
    offsets_m = _offsets(shape, n_frames)  # (24, 3) or (T, 24, 3)
    # (T, 24, 3, 1) either way, so the matrix product below broadcasts over frames.
    offsets_col = np.broadcast_to(offsets_m, (n_frames, N_JOINTS, 3))[..., None]
    if root_pos_m is None:
        root_pos_m = np.zeros((n_frames, 3))
    root_pos_m = np.asarray(root_pos_m, dtype=np.float64)
    if root_pos_m.shape != (n_frames, 3):
        raise ShapeError(f"root_pos_m has shape {root_pos_m.shape}, expected ({n_frames}, 3)")

    needed = _with_ancestors(tuple(joints)) if joints is not None else None
    rot_world = np.full_like(rot_local, np.nan) if needed else np.empty_like(rot_local)  # (T, 24, 3, 3)
    pos_world_m = np.full((n_frames, N_JOINTS, 3), np.nan) if needed else np.empty((n_frames, N_JOINTS, 3))
    rot_world[:, 0] = rot_local[:, 0]
    pos_world_m[:, 0] = root_pos_m
    for joint in range(1, N_JOINTS):
        if needed is not None and joint not in needed:
            continue
        parent = PARENTS[joint]
        rot_world[:, joint] = rot_world[:, parent] @ rot_local[:, joint]
        pos_world_m[:, joint] = (
            pos_world_m[:, parent] + (rot_world[:, parent] @ offsets_col[:, joint])[..., 0]
        )
    return pos_world_m, rot_world


def local_from_global(rot_global: np.ndarray) -> np.ndarray:
    """World rotations (..., 24, 3, 3) -> local rotations: R_local[i] = R_world[parent]^T R_world[i]."""
    rot_global = np.asarray(rot_global, dtype=np.float64)
    if rot_global.shape[-3:] != (N_JOINTS, 3, 3):
        raise ShapeError(f"rot_global has shape {rot_global.shape}, expected (..., {N_JOINTS}, 3, 3)")
    parents = np.array(PARENTS[1:])
    rot_local = rot_global.copy()
    rot_local[..., 1:, :, :] = np.swapaxes(rot_global[..., parents, :, :], -1, -2) @ rot_global[..., 1:, :, :]
    return rot_local
