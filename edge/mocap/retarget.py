"""Retarget a BVH onto the 24-joint body model: `load_motion(path) -> Motion` at 60 Hz, in metres, Y up.

Method (per file, constant over time):
1. Map names (edge.mocap.joint_map). A missing non-essential joint is made up: a leaf at its parent's
   End Site if the file has one, otherwise on its parent; either way it rotates with its parent.
2. Axes: the BVH rest pose (every channel zero) gives "up" (pelvis -> head) and "left" (right -> left
   hip and shoulder); the nearest axis-aligned rotation `rot_body_world_from_bvh_world` takes them to
   +Y and +X (SMPL's world: facing +Z). A rig whose toes then point to -Z is mirrored and is refused.
3. Units: the conversion's metres per unit (joint_map.UNIT_M); for other rigs the unit among m, cm, mm,
   inch and the CMU unit that makes the rest skeleton's head-to-ankle height closest to 1.45 m.
4. Rest correction C_j (the "decide and justify" part): body joint j's world rotation is the mapped BVH
   joint's world rotation times C_j, where C_j turns the body model's TEMPLATE_DIRECTIONS of j's child
   bones onto the BVH's child bone directions **in the BVH rest pose (all channels zero)**: a weighted
   Kabsch fit over the children (children at zero distance ignored; one usable direction -> the
   minimal rotation; none -> the parent's C). Using the zero-channel rest rather than cgspeed's frame-0
   T-pose: it exists in every BVH (the ASF/AMC and 3dsMax conversions and users' files have no T-pose
   frame), and it gives the same C_j for every joint with two or more children and the same child
   positions for all (a Kabsch fit is equivariant under rotating all target directions); the reference
   pose only chooses the twist about a single-child bone, and the zero-channel pose is the skeleton's
   own definition pose (CMU's ASF rest pose: arms out, legs down and 20 deg apart). With this choice
   Hahne's frame-0 T-pose comes out within a few degrees of the body model's rest pose.
5. Shape = the distances between the rest positions of the mapped (or made-up) joints, in metres; root
   = the pelvis position. cgspeed's zero-length thorax and wrist stay zero (a shape difference; see
   ../shared/data/mocap/README.md), Daz files are one fixed figure (`shape_is_subjects_own` False).
6. cgspeed MB and Daz files start with Hahne's added T-pose: frame 0 is dropped when the conversion is
   one of those (by the manifest's `format`, else by the joint names) *and* frame 0 is a T-pose (thighs,
   shanks, upper arms, forearms within `TPOSE_TOLERANCE_DEG` of their rest directions), so a re-saved
   file whose T-pose was already cut keeps its first frame.
7. Resample to `target_fps` (60): slerp of every local rotation, linear root; the source rate is
   `fps_override`, else the manifest's `fps`, else the header's Frame Time.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from edge.body.fk import forward_kinematics, local_from_global
from edge.body.rotations import matrix_to_quat, quat_to_matrix
from edge.body.shape import MEAN_BODY, TEMPLATE_DIRECTIONS, BodyShape
from edge.body.skeleton import JOINT_INDEX, N_JOINTS, PARENTS
from edge.errors import SiposeError
from edge.mocap.bvh import BvhFile, read_bvh
from edge.mocap.joint_map import (
    CMU_UNIT_M,
    MANIFEST_FORMATS,
    SUBJECTS_OWN_SHAPE,
    TPOSE_FRAME0_CONVERSIONS,
    UNIT_M,
    JointMapError,
    JointMapping,
    map_joints,
)
from edge.mocap.manifest import find_entry
from edge.pods.resample import slerp_wxyz

TARGET_FPS = 60.0
TPOSE_TOLERANCE_DEG = 35.0  # Daz's T-pose thighs are 21-26 deg off the template; arms down are ~80
# The limb bones (by child joint) that must point their rest direction for frame 0 to be a T-pose:
# thighs, shanks, upper arms, forearms.
TPOSE_CHECK_BONES = tuple(JOINT_INDEX[n] for n in ("L_Knee", "R_Knee", "L_Ankle", "R_Ankle", "L_Elbow",
                                                    "R_Elbow", "L_Wrist", "R_Wrist"))  # fmt: skip
# Rest-pose head-to-ankle height a generic rig's unit is chosen for (an adult's is about 1.35-1.6 m).
GENERIC_HEIGHT_M = 1.45
GENERIC_UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": CMU_UNIT_M}
_MIN_BONE_M = 1e-4


class RetargetError(SiposeError):
    """A BVH cannot be retargeted (mirrored rig, implausible size, bad frame rate)."""


@dataclass(frozen=True)
class Motion:
    """One mocap sequence on the body model, at `fps` (60) frames per second, world Y up."""

    name: str  # trial, e.g. "16_15"
    subject: str  # e.g. "16"; "" if unknown
    source: str  # conversion: a joint_map.CONVERSIONS key or "generic"
    fps: float
    rot_local: np.ndarray  # (T, 24, 3, 3) relative to the T-pose rest
    root_pos_m: np.ndarray  # (T, 3) pelvis, world
    shape: BodyShape
    shape_is_subjects_own: bool
    unmapped_joints: list[str]  # body joints the file lacks (made up from their parents)
    fps_source: float  # the capture rate the file was resampled from
    path: str = ""
    retarget_error_m: float = float("nan")  # mean FK-vs-BVH joint distance at the source rate

    @property
    def n_frames(self) -> int:
        return int(self.rot_local.shape[0])

    @cached_property
    def _fk(self) -> tuple[np.ndarray, np.ndarray]:
        return forward_kinematics(self.rot_local, self.shape, self.root_pos_m)

    @property
    def pos_world_m(self) -> np.ndarray:
        """(T, 24, 3) joint positions, FK of rot_local, shape and root (computed once)."""
        return self._fk[0]

    @property
    def rot_world_from_joint(self) -> np.ndarray:
        """(T, 24, 3, 3) joint world rotations (computed once)."""
        return self._fk[1]


@dataclass(frozen=True)
class Retargeted:
    """A whole BVH on the body model at its own frame rate, with the file's own FK for comparison."""

    rot_local: np.ndarray  # (T, 24, 3, 3)
    root_pos_m: np.ndarray  # (T, 3)
    shape: BodyShape
    target_pos_m: np.ndarray  # (T, 24, 3) the BVH's own FK of the mapped / made-up joints, body world
    rot_body_world_from_bvh_world: np.ndarray  # (3, 3)
    unit_m: float  # metres per file unit
    mapping: JointMapping

    def joint_error_m(self) -> np.ndarray:
        """(T, 24) distance between body-model FK and the BVH's own FK of each joint."""
        pos_m, _ = forward_kinematics(self.rot_local, self.shape, self.root_pos_m)
        return np.linalg.norm(pos_m - self.target_pos_m, axis=-1)


def _children(joint: int) -> list[int]:
    return [k for k in range(N_JOINTS) if PARENTS[k] == joint]


def _minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a to unit vector b."""
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        perp /= np.linalg.norm(perp)
        return 2.0 * np.outer(perp, perp) - np.eye(3)  # half turn about a perpendicular axis
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    angle = np.arctan2(s, c)
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def rest_correction(template_dirs: np.ndarray, bvh_vectors: np.ndarray) -> np.ndarray | None:
    """Rotation C with C @ template_dirs[k] ~ unit(bvh_vectors[k]), weighted by |bvh_vectors[k]|.

    template_dirs (K, 3) unit, bvh_vectors (K, 3). None if no vector is longer than `_MIN_BONE_M`.
    """
    lengths = np.linalg.norm(bvh_vectors, axis=1)
    keep = lengths > _MIN_BONE_M
    if not np.any(keep):
        return None
    t, w = template_dirs[keep], lengths[keep]
    v = bvh_vectors[keep] / w[:, None]
    h = (w[:, None] * v).T @ t  # (3, 3) sum of w v t^T
    u, sing, vt = np.linalg.svd(h)
    if sing[1] < 1e-6 * sing[0]:
        # One direction (or several collinear): the fit leaves the twist free; take the minimal rotation.
        t_mean, v_mean = w @ t, w @ v
        return _minimal_rotation(t_mean / np.linalg.norm(t_mean), v_mean / np.linalg.norm(v_mean))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _axis_fix(rest: np.ndarray, source: str) -> np.ndarray:
    """Nearest signed-permutation rotation taking the rest skeleton's up to +Y and left to +X."""
    j = JOINT_INDEX
    up = rest[j["Head"]] - rest[j["Pelvis"]]
    left = rest[j["L_Hip"]] - rest[j["R_Hip"]] + rest[j["L_Shoulder"]] - rest[j["R_Shoulder"]]
    x = left / np.linalg.norm(left)
    y = up - np.dot(up, x) * x
    y /= np.linalg.norm(y)
    rot_bvh_from_body = np.stack([x, y, np.cross(x, y)], axis=1)
    rot = rot_bvh_from_body.T
    best, best_score = np.eye(3), -np.inf
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        for signs in np.ndindex(2, 2, 2):
            cand = np.zeros((3, 3))
            for row, col in enumerate(perm):
                cand[row, col] = 1.0 if signs[row] else -1.0
            if np.linalg.det(cand) > 0 and np.sum(cand * rot) > best_score:
                best, best_score = cand, float(np.sum(cand * rot))
    toe = rest[j["L_Foot"]] - rest[j["L_Ankle"]]
    if np.linalg.norm(toe) > _MIN_BONE_M and (best @ toe)[2] < -0.5 * np.linalg.norm(toe):
        raise RetargetError(
            f"{source}: with left = +X and up = +Y the toes point backwards (-Z): the rig is mirrored "
            "or its Left/Right names are swapped"
        )
    return best


def _generic_unit_m(rest: np.ndarray, source: str) -> float:
    j = JOINT_INDEX
    up = rest[j["Head"]] - rest[j["Pelvis"]]
    up /= np.linalg.norm(up)
    height = float(rest[j["Head"]] @ up - min(rest[j["L_Ankle"]] @ up, rest[j["R_Ankle"]] @ up))
    if not height > 0:
        raise RetargetError(f"{source}: the rest skeleton's head is not above its ankles (height {height})")
    unit = min(GENERIC_UNITS_M.values(), key=lambda u: abs(np.log(u * height / GENERIC_HEIGHT_M)))
    if not 0.9 < unit * height < 2.2:
        raise RetargetError(
            f"{source}: rest head-to-ankle height {height:.4g} file units fits no unit "
            "(m, cm, mm, inch, CMU) as 0.9-2.2 m"
        )
    return unit


def retarget(bvh: BvhFile, mapping: JointMapping, unit_m: float | None = None) -> Retargeted:
    """Retarget every frame of `bvh` (see the module docstring); `unit_m` None infers the unit."""
    index = {name: i for i, name in enumerate(bvh.names)}
    rest_bvh = bvh.rest_positions()  # (J, 3)
    pos_bvh, rot_bvh = bvh.forward_kinematics()  # (T, J, 3), (T, J, 3, 3)
    n_frames = bvh.n_frames

    rest = np.zeros((N_JOINTS, 3))  # file units and axes
    pos = np.zeros((n_frames, N_JOINTS, 3))
    rot_src = np.zeros((n_frames, N_JOINTS, 3, 3))  # BVH world rotation that carries body joint j
    for joint, entry in enumerate(mapping.sources):
        parent = PARENTS[joint]
        if isinstance(entry, str):
            b = index[entry]
            rest[joint], pos[:, joint], rot_src[:, joint] = rest_bvh[b], pos_bvh[:, b], rot_bvh[:, b]
        elif entry is not None:
            b, to, fraction = index[entry[0]], index[entry[1]], entry[2]
            if bvh.joints[to].parent != b:
                raise JointMapError(f"{bvh.path}: {entry[1]!r} is not a child of {entry[0]!r} ({entry})")
            rest[joint] = rest_bvh[b] + fraction * (rest_bvh[to] - rest_bvh[b])
            pos[:, joint] = pos_bvh[:, b] + fraction * (pos_bvh[:, to] - pos_bvh[:, b])
            rot_src[:, joint] = rot_bvh[:, b]
        elif parent < 0:
            raise JointMapError(f"{bvh.path}: the root joint is unmapped")
        else:
            rest[joint], pos[:, joint], rot_src[:, joint] = rest[parent], pos[:, parent], rot_src[:, parent]
            parent_entry = mapping.sources[parent]
            if not _children(joint) and isinstance(parent_entry, str):
                end_site = bvh.joints[index[parent_entry]].end_site
                if end_site is not None:
                    rest[joint] = rest[parent] + end_site
                    pos[:, joint] = pos[:, parent] + rot_src[:, parent] @ end_site

    rot_fix = _axis_fix(rest, bvh.path)
    unit = _generic_unit_m(rest, bvh.path) if unit_m is None else unit_m
    rest_m = unit * rest @ rot_fix.T  # (24, 3)
    target_pos_m = unit * pos @ rot_fix.T  # (T, 24, 3)
    rot_world_src = rot_fix @ rot_src @ rot_fix.T  # (T, 24, 3, 3) in the body model's world

    correction = np.zeros((N_JOINTS, 3, 3))
    for joint in range(N_JOINTS):
        kids = _children(joint)
        fit = None
        if kids:
            fit = rest_correction(TEMPLATE_DIRECTIONS[np.array(kids) - 1], rest_m[kids] - rest_m[joint])
        correction[joint] = fit if fit is not None else (correction[PARENTS[joint]] if joint else np.eye(3))
    rot_world = rot_world_src @ correction  # (T, 24, 3, 3)

    lengths_m = np.linalg.norm(rest_m[1:] - rest_m[list(PARENTS[1:])], axis=1)  # (23,)
    return Retargeted(
        rot_local=local_from_global(rot_world),
        root_pos_m=target_pos_m[:, 0].copy(),
        shape=BodyShape(lengths_m),
        target_pos_m=target_pos_m,
        rot_body_world_from_bvh_world=rot_fix,
        unit_m=unit,
        mapping=mapping,
    )


def is_tpose(rot_local: np.ndarray, tolerance_deg: float = TPOSE_TOLERANCE_DEG) -> bool:
    """Whether one frame's local rotations (24, 3, 3) put the limbs within `tolerance_deg` of the T-pose.

    Compares the directions of the thighs, shanks, upper arms and forearms in the pelvis frame with the
    rest directions (twist and collar rotations do not matter; Daz's T-pose bends its collars).
    """
    _, rot_world = forward_kinematics(rot_local[None], MEAN_BODY)  # (1, 24, 3, 3)
    rot_pelvis_from_joint = rot_world[0, 0].T @ rot_world[0]  # (24, 3, 3)
    for child in TPOSE_CHECK_BONES:
        rest_dir = TEMPLATE_DIRECTIONS[child - 1]
        now_dir = rot_pelvis_from_joint[PARENTS[child]] @ rest_dir
        if np.degrees(np.arccos(np.clip(now_dir @ rest_dir, -1.0, 1.0))) > tolerance_deg:
            return False
    return True


def resample(
    rot_local: np.ndarray, root_pos_m: np.ndarray, fps_source: float, fps_target: float = TARGET_FPS
) -> tuple[np.ndarray, np.ndarray]:
    """Resample (T, 24, 3, 3) local rotations (slerp) and (T, 3) root (linear) from one rate to another.

    Output frame k is at time k / fps_target, up to the last source frame's time (never extrapolated).
    """
    n_src = rot_local.shape[0]
    if fps_source == fps_target or n_src < 2:
        return rot_local.copy(), root_pos_m.copy()
    duration_s = (n_src - 1) / fps_source
    t_target_s = np.arange(int(np.floor(duration_s * fps_target + 1e-9)) + 1) / fps_target
    position = t_target_s * fps_source
    lower = np.minimum(np.floor(position + 1e-9).astype(int), n_src - 2)
    frac = np.clip(position - lower, 0.0, 1.0)  # (M,)
    quat = matrix_to_quat(rot_local)  # (T, 24, 4)
    n_out = t_target_s.size
    q0 = quat[lower].reshape(-1, 4)
    q1 = quat[lower + 1].reshape(-1, 4)
    q = slerp_wxyz(q0, q1, np.repeat(frac, N_JOINTS)).reshape(n_out, N_JOINTS, 4)
    root = root_pos_m[lower] * (1 - frac)[:, None] + root_pos_m[lower + 1] * frac[:, None]
    return quat_to_matrix(q), root


def load_motion(
    path: str | Path,
    fps_override: float | None = None,
    target_fps: float = TARGET_FPS,
    conversion: str | None = None,
) -> Motion:
    """Load a .bvh / .bvh.gz onto the body model (see the module docstring for every step).

    `conversion` forces a joint_map.CONVERSIONS table (or "generic"); None takes the manifest's
    `format` if a manifest lists the file, else detects it from the joint names.
    """
    path = Path(path)
    bvh = read_bvh(path)
    entry = find_entry(path)
    if conversion is None and entry is not None:
        conversion = MANIFEST_FORMATS.get(entry.format)
    mapping = map_joints(bvh.names, conversion, source=str(path))
    result = retarget(bvh, mapping, UNIT_M.get(mapping.conversion))

    rot_local, root_pos_m = result.rot_local, result.root_pos_m
    error_m = result.joint_error_m()  # (T, 24)
    if mapping.conversion in TPOSE_FRAME0_CONVERSIONS and bvh.n_frames > 1 and is_tpose(rot_local[0]):
        rot_local, root_pos_m, error_m = rot_local[1:], root_pos_m[1:], error_m[1:]

    if fps_override is not None:
        fps_source = float(fps_override)
    elif entry is not None:
        fps_source = entry.fps
    else:
        fps_source = 1.0 / bvh.frame_time_s
    if not 1.0 <= fps_source <= 2000.0:
        raise RetargetError(f"{path}: source frame rate {fps_source} fps is implausible; expected 1-2000")
    rot_local, root_pos_m = resample(rot_local, root_pos_m, fps_source, target_fps)

    stem = path.name.split(".")[0]
    return Motion(
        name=entry.trial if entry is not None else stem,
        subject=entry.subject if entry is not None else "",
        source=mapping.conversion,
        fps=float(target_fps),
        rot_local=rot_local,
        root_pos_m=root_pos_m,
        shape=result.shape,
        shape_is_subjects_own=mapping.conversion in SUBJECTS_OWN_SHAPE,
        unmapped_joints=mapping.unmapped,
        fps_source=fps_source,
        path=str(path),
        retarget_error_m=float(np.mean(error_m[:, [n is not None for n in mapping.sources]])),
    )
