"""Forward kinematics of the 24-joint skeleton over whole sequences, and its inverse for rotations.

`rot_local[t, i]` is joint i's rotation relative to its parent (`rot_parent_from_joint`), identity in
the rest pose (T-pose). Joint i sits at `offsets_m[i]` in its parent's frame. Vectorised over T and over
the joints of one depth in the tree: the only Python loop is over the tree's 9 levels (4 to the feet).
"""

from __future__ import annotations

from functools import lru_cache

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


def _index(joints: list[int]) -> slice | np.ndarray:
    """Joint indices as a slice where they allow one (a view, not a copy: most of FK's time on one frame)."""
    if all(j == joints[0] for j in joints):
        return slice(joints[0], joints[0] + 1)  # broadcasts over the level
    if joints == list(range(joints[0], joints[0] + len(joints))):
        return slice(joints[0], joints[0] + len(joints))
    return np.array(joints)


@lru_cache(maxsize=32)
def _levels(joints: tuple[int, ...] | None) -> tuple[tuple[slice | np.ndarray, slice | np.ndarray], ...]:
    """The joints to compute below the root (`joints` and their ancestors; None: all), grouped by depth in
    the tree: ((joints, their parents), ...) from the root's children down, so each level needs only the
    levels above it."""
    needed: set[int] = set()
    for joint in range(N_JOINTS) if joints is None else joints:
        while joint > 0 and joint not in needed:
            needed.add(joint)
            joint = PARENTS[joint]
    depth = {0: 0}
    for joint in range(1, N_JOINTS):  # parents come before children
        depth[joint] = depth[PARENTS[joint]] + 1
    levels = []
    for d in range(1, max(depth.values()) + 1):
        level = sorted(j for j in needed if depth[j] == d)
        if level:
            levels.append((_index(level), _index([PARENTS[j] for j in level])))
    return tuple(levels)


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

    partial = joints is not None
    rot_world = np.full_like(rot_local, np.nan) if partial else np.empty_like(rot_local)  # (T, 24, 3, 3)
    pos_world_m = np.full((n_frames, N_JOINTS, 3), np.nan) if partial else np.empty((n_frames, N_JOINTS, 3))
    rot_world[:, 0] = rot_local[:, 0]
    pos_world_m[:, 0] = root_pos_m
    for level, parents in _levels(tuple(joints) if partial else None):
        rot_parent = rot_world[:, parents]  # (T, L, 3, 3)
        rot_world[:, level] = rot_parent @ rot_local[:, level]
        pos_world_m[:, level] = pos_world_m[:, parents] + (rot_parent @ offsets_col[:, level])[..., 0]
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
