"""COCO-17 keypoints on the 24-joint body, and their root-relative form (what a detector predicts).

Where a keypoint sits on the body is a body-model fact, shared by every stage that places or reads
keypoints (the synthesis, the shape fit, the evaluation baselines), so it lives here.

The twelve limb and trunk keypoints (shoulders, elbows, wrists, hips, knees, ankles) are the body joints
named in `edge.body.skeleton.COCO17_BODY_JOINTS`, without offsets. COCO's annotated hips sit a few cm
more lateral and higher than the SMPL hip joint centres (and its shoulders slightly higher); we do not
model that, so that the keypoints, the shape fit and the networks all use one definition: a keypoint IS
its joint.

The five face points have no joint: they sit at fixed offsets from the Head joint (15), in the head's
frame (the head joint's world rotation; in the rest pose its axes are the body's: +X left, +Y up, +Z
forward). The offsets (`FACE_OFFSETS_HEAD_M`, metres) are adult averages with the head joint at the top of
the neck, about level with the ear canals and 17-19 cm below the crown (the CMU head joint):
nose tip 1.5 cm above and 11 cm in front, eyes 6 cm above, 8.5 cm in front and 3.2 cm to each side
(6.4 cm between the pupils), ear canals (tragi) 4.5 cm above and 7.5 cm to each side. The same offsets
are used for every body size: head size varies far less between adults than bone lengths do.

Root-relative keypoints follow BlazePose's "world landmarks": metres, origin at the hip centre (the mid
point of the two COCO hips, which are the hip joints here, not the SMPL pelvis joint, which sits higher).
"""

from __future__ import annotations

import numpy as np

from edge.body.skeleton import COCO17_BODY_JOINTS, COCO17_INDEX, COCO17_NAMES, JOINT_INDEX, N_JOINTS
from edge.errors import SiposeError

HEAD_JOINT = JOINT_INDEX["Head"]
"""The SMPL Head joint, the anchor of the face points."""

N_KEYPOINTS = len(COCO17_NAMES)

FACE_OFFSETS_HEAD_M: dict[int, tuple[float, float, float]] = {
    COCO17_INDEX["nose"]: (0.0, 0.015, 0.11),
    COCO17_INDEX["left_eye"]: (0.032, 0.06, 0.085),
    COCO17_INDEX["right_eye"]: (-0.032, 0.06, 0.085),
    COCO17_INDEX["left_ear"]: (0.075, 0.045, 0.0),
    COCO17_INDEX["right_ear"]: (-0.075, 0.045, 0.0),
}
"""COCO index -> (x left, y up, z forward) offset from the Head joint in the head frame, metres."""

HIP_KEYPOINTS: tuple[int, int] = (COCO17_INDEX["left_hip"], COCO17_INDEX["right_hip"])


class KeypointError(SiposeError):
    """Joint or keypoint arrays of the wrong shape."""


def coco17_from_body(pos_world_m: np.ndarray, rot_world_from_joint: np.ndarray) -> np.ndarray:
    """COCO-17 keypoints (T, 17, 3) in the world frame from joint positions (T, 24, 3) and the joints'
    world rotations (T, 24, 3, 3) (only the head's is used)."""
    pos_world_m = np.asarray(pos_world_m, dtype=np.float64)
    rot_world_from_joint = np.asarray(rot_world_from_joint, dtype=np.float64)
    if pos_world_m.ndim != 3 or pos_world_m.shape[1:] != (N_JOINTS, 3):
        raise KeypointError(f"pos_world_m has shape {pos_world_m.shape}, expected (T, {N_JOINTS}, 3)")
    if rot_world_from_joint.shape != pos_world_m.shape[:2] + (3, 3):
        raise KeypointError(
            f"rot_world_from_joint has shape {rot_world_from_joint.shape}, "
            f"expected {pos_world_m.shape[:2] + (3, 3)}"
        )
    n_frames = pos_world_m.shape[0]
    keypoints_m = np.empty((n_frames, N_KEYPOINTS, 3))  # (T, 17, 3)
    for coco, joint in COCO17_BODY_JOINTS.items():
        keypoints_m[:, coco] = pos_world_m[:, joint]
    face = list(FACE_OFFSETS_HEAD_M)
    offsets_head_m = np.array([FACE_OFFSETS_HEAD_M[k] for k in face])  # (5, 3)
    rot_world_from_head = rot_world_from_joint[:, HEAD_JOINT]  # (T, 3, 3)
    keypoints_m[:, face] = pos_world_m[:, None, HEAD_JOINT] + np.einsum(
        "tij,kj->tki", rot_world_from_head, offsets_head_m
    )
    return keypoints_m


def hip_centre(keypoints_m: np.ndarray) -> np.ndarray:
    """Mid point of the two COCO hips (..., 3) of keypoints (..., 17, 3)."""
    keypoints_m = np.asarray(keypoints_m, dtype=np.float64)
    return 0.5 * (keypoints_m[..., HIP_KEYPOINTS[0], :] + keypoints_m[..., HIP_KEYPOINTS[1], :])


def root_relative(keypoints_m: np.ndarray) -> np.ndarray:
    """Keypoints (..., 17, 3) relative to their hip centre, same axes (BlazePose-style world landmarks)."""
    keypoints_m = np.asarray(keypoints_m, dtype=np.float64)
    if keypoints_m.shape[-2:] != (N_KEYPOINTS, 3):
        raise KeypointError(f"keypoints_m has shape {keypoints_m.shape}, expected (..., {N_KEYPOINTS}, 3)")
    return keypoints_m - hip_centre(keypoints_m)[..., None, :]


def hip_centre_to_pelvis_body_m(shape) -> np.ndarray:
    """(3,) the pelvis joint minus the midpoint of the two hip joints, in the rest-pose pelvis frame, for a
    edge.body.shape.BodyShape: what turns the lifted hip keypoints into the root position."""
    offsets = shape.offsets_m()
    return -0.5 * (offsets[JOINT_INDEX["L_Hip"]] + offsets[JOINT_INDEX["R_Hip"]])


def root_from_hips_m(
    p_m: np.ndarray, conf: np.ndarray, rot_frame_from_pelvis: np.ndarray, shape
) -> tuple[np.ndarray, np.ndarray]:
    """The root position from the two hip keypoints and the pelvis orientation (from the pelvis pod), in
    the keypoints' frame: (root (..., 3), valid (...), both hips seen). p_m (..., 17, 3), conf (..., 17),
    rot_frame_from_pelvis (..., 3, 3); shape: the subject's BodyShape (the hip-to-pelvis offset)."""
    p_m = np.asarray(p_m, dtype=np.float64)
    conf = np.asarray(conf, dtype=np.float64)
    offset = np.asarray(rot_frame_from_pelvis, dtype=np.float64) @ hip_centre_to_pelvis_body_m(shape)
    root = hip_centre(p_m) + offset
    valid = np.all(conf[..., list(HIP_KEYPOINTS)] > 0, axis=-1) & np.all(np.isfinite(root), axis=-1)
    return np.where(valid[..., None], root, 0.0), valid
