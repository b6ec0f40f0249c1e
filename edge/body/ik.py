"""The pose solved from geometry alone: lifted keypoints + the pods' bone orientations + the bone lengths.

No training, no temporal state: every frame is solved on its own, in closed form, vectorised over any
leading dims. This is the `keypoint_ik` method of `sipose eval` (the floor a network must beat) and an
input of the fusion network (edge.fusion.encoding), so the network corrects a geometric pose instead of
learning geometry from 40 minutes of mocap.

All rotations are global (`rot_frame_from_joint`) in ONE frame, the keypoints' (the camera's, for the
runtime); the result is local rotations (..., 24, 3, 3), joint 0 the pelvis pod's. How each chain is solved:

- Pelvis (0), head (15), forearms (18, 19), lower legs (4, 5): the pods' bone orientations as they are.
- Thighs (1, 2) and upper arms (16, 17): the segment must point from its keypoint to the next one (hip ->
  knee, shoulder -> elbow). Its twist about that direction is not seen, so it is taken from the pod below:
  the lower leg's (forearm's) orientation turned by the smallest rotation that makes the segment point the
  observed way. For a hinge joint (knee, elbow) that smallest turn is about the hinge axis, so the hinge
  stays a hinge and the twist is the pod's.
- Spine (3, 6, 9): bent evenly over the three joints, by the turn that puts the shoulders' frame (lateral
  axis: right to left shoulder; up axis: the root to their midpoint) where the keypoints have it, starting
  from the pods' guess (the pelvis-to-head turn, spread).
- Collars (13, 14): the smallest turn that puts the shoulder joint where its keypoint is, seen from the
  collar joint (a shrug).
- Neck (12) and head: the head pod's orientation relative to spine3, split evenly over the two.
- Ankles, feet, wrists, hands (7, 8, 10, 11, 20-23): identity (no keypoint or pod tells them; the
  evaluation ignores them too).

A chain whose keypoints are not seen (confidence 0) falls back to the pods alone: a straight knee or elbow
(the segment turns with the pod below) and, without both shoulders, the trunk bent evenly from the pelvis
pod to the head pod. `seen` says, per joint, whether the camera shaped it.
"""

from __future__ import annotations

import numpy as np

from edge.body.keypoints import root_from_hips_m
from edge.body.rotations import matrix_to_quat, quat_to_matrix
from edge.body.shape import BodyShape
from edge.body.skeleton import COCO17_INDEX, IMU_JOINTS, IMU_SITE_ORDER, JOINT_INDEX, N_JOINTS, PARENTS

_J = JOINT_INDEX
_K = COCO17_INDEX
# (joint, child joint, pod site of the child segment, keypoint at the joint, keypoint at the child)
LIMB_CHAINS: tuple[tuple[int, int, int, int, int], ...] = (
    (_J["L_Hip"], _J["L_Knee"], IMU_SITE_ORDER.index("left_lower_leg"), _K["left_hip"], _K["left_knee"]),
    (_J["R_Hip"], _J["R_Knee"], IMU_SITE_ORDER.index("right_lower_leg"), _K["right_hip"], _K["right_knee"]),
    (
        _J["L_Shoulder"],
        _J["L_Elbow"],
        IMU_SITE_ORDER.index("left_forearm"),
        _K["left_shoulder"],
        _K["left_elbow"],
    ),
    (
        _J["R_Shoulder"],
        _J["R_Elbow"],
        IMU_SITE_ORDER.index("right_forearm"),
        _K["right_shoulder"],
        _K["right_elbow"],
    ),
)
# (joint, child joint, keypoint at the joint, keypoint at the child): the pods' own segments, whose
# direction the keypoints also see (the pod keeps the twist)
POD_CHAINS: tuple[tuple[int, int, int, int], ...] = (
    (_J["L_Knee"], _J["L_Ankle"], _K["left_knee"], _K["left_ankle"]),
    (_J["R_Knee"], _J["R_Ankle"], _K["right_knee"], _K["right_ankle"]),
    (_J["L_Elbow"], _J["L_Wrist"], _K["left_elbow"], _K["left_wrist"]),
    (_J["R_Elbow"], _J["R_Wrist"], _K["right_elbow"], _K["right_wrist"]),
)
POD_CHAIN_MIN_CONF = 0.5
"""The pods' segments are turned only by keypoints this sure: a pod's direction is better than a detector's
guess of a hidden point (a 3D guess of a self-occluded point is 2.3 times noisier), while a thigh or upper
arm has nothing better than that guess."""
SPINE_JOINTS: tuple[int, int, int] = (_J["Spine1"], _J["Spine2"], _J["Spine3"])
COLLARS: tuple[tuple[int, int, int], ...] = (
    (_J["L_Collar"], _J["L_Shoulder"], _K["left_shoulder"]),
    (_J["R_Collar"], _J["R_Shoulder"], _K["right_shoulder"]),
)
# The tables as index arrays, so each kind of chain is solved in one vectorised step.
_SITE_OF_JOINT = {joint: IMU_SITE_ORDER.index(site) for site, joint in IMU_JOINTS.items()}
_POD_CHAIN_SITES = [_SITE_OF_JOINT[c[0]] for c in POD_CHAINS]
_POD_CHAIN_CHILDREN = [c[1] for c in POD_CHAINS]
_POD_CHAIN_KP = ([c[2] for c in POD_CHAINS], [c[3] for c in POD_CHAINS])
_LIMB_JOINTS, _LIMB_CHILDREN = [c[0] for c in LIMB_CHAINS], [c[1] for c in LIMB_CHAINS]
_LIMB_SITES = [c[2] for c in LIMB_CHAINS]
_LIMB_KP = ([c[3] for c in LIMB_CHAINS], [c[4] for c in LIMB_CHAINS])
_COLLAR_JOINTS, _COLLAR_SHOULDERS = [c[0] for c in COLLARS], [c[1] for c in COLLARS]
_COLLAR_KP = [c[2] for c in COLLARS]
_SHOULDER_KP = (_K["left_shoulder"], _K["right_shoulder"])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (np.cross is ten times slower on the small arrays of one frame)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(v / |v|, |v| > 1e-9) over the last axis; a zero vector gives (0, False)."""
    n = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    ok = n[..., 0] > 1e-9
    return np.where(ok[..., None], v / np.maximum(n, 1e-12), 0.0), ok


_EYE = np.eye(3)


def swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (..., 3, 3) taking unit vectors a (..., 3) to b (..., 3).

    With v = a x b and c = a . b it is I + [v]x + [v]x^2 / (1 + c) (Rodrigues without the trigonometry);
    opposite vectors turn by pi about an axis perpendicular to a."""
    v = _cross(a, b)
    c = np.sum(a * b, axis=-1)
    zero = np.zeros_like(c)
    skew = np.stack(
        [
            np.stack([zero, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], zero, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], zero], -1),
        ],
        axis=-2,
    )
    opposite = c < -1.0 + 1e-9
    rot = _EYE + skew + (skew @ skew) / np.where(opposite, 1.0, 1.0 + c)[..., None, None]
    # a half turn about a x (1,0,0) or a x (0,1,0): 2 u u^T - I
    u, _ = _unit(_cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])))
    half = 2.0 * u[..., :, None] * u[..., None, :] - _EYE
    return np.where(opposite[..., None, None], half, rot)


def fraction(rot: np.ndarray, f: float) -> np.ndarray:
    """rot^f (..., 3, 3): the same axis, f times the angle (by the quaternion with w >= 0: the shorter
    way, angles up to pi)."""
    q = matrix_to_quat(rot)  # (..., 4), w = cos(angle / 2) >= 0
    half = np.arctan2(np.sqrt(np.sum(q[..., 1:] * q[..., 1:], axis=-1)), q[..., 0])  # angle / 2
    scale = np.where(half > 1e-12, np.sin(f * half) / np.where(half > 1e-12, np.sin(half), 1.0), f)
    return quat_to_matrix(np.concatenate([np.cos(f * half)[..., None], q[..., 1:] * scale[..., None]], -1))


def _frame(up: np.ndarray, lateral: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An orthonormal frame (..., 3, 3), columns (lateral', up, forward), from an up and a lateral vector."""
    e_up, ok_up = _unit(up)
    e_lat, ok_lat = _unit(lateral - np.sum(lateral * e_up, -1, keepdims=True) * e_up)
    return np.stack([e_lat, e_up, _cross(e_lat, e_up)], axis=-1), ok_up & ok_lat


TRUNK_ITERATIONS = 1
"""Fixed-point steps of the trunk's turn from the pods' guess. Each cuts the error of an exact input by about
2.5, but also follows the keypoints' noise: on subject 02 (20 s per file) 1 / 2 / 4 steps gave JPE 26.9 /
25.9 / 25.5 mm on ideal keypoints and 61.7 / 62.4 / 64.0 mm on stereo ones (the head 53 / 65 / 85 mm)."""


def _shoulders_m(
    pelvis: np.ndarray, spine3: np.ndarray, offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The shoulder joints (left, right (..., 3)) from the root, for the spine bent evenly from the pelvis
    to `spine3` and the collars at rest."""
    bend = fraction(np.swapaxes(pelvis, -1, -2) @ spine3, 1.0 / 3.0)
    spine1 = pelvis @ bend
    spine2 = spine1 @ bend
    spine3_m = (
        pelvis @ offsets[_J["Spine1"]] + spine1 @ offsets[_J["Spine2"]] + spine2 @ offsets[_J["Spine3"]]
    )
    return tuple(spine3_m + spine3 @ (offsets[collar] + offsets[shoulder]) for collar, shoulder, _ in COLLARS)  # type: ignore[return-value]


def keypoint_ik(
    p_m: np.ndarray,
    conf: np.ndarray,
    rot_frame_from_bone: np.ndarray,
    shape: BodyShape,
    trunk_iterations: int = TRUNK_ITERATIONS,
) -> tuple[np.ndarray, np.ndarray]:
    """Solve the pose of each frame (module docstring).

    p_m (..., 17, 3) COCO-17 keypoints and conf (..., 17), in some frame (the camera's); rot_frame_from_bone
    (..., 6, 3, 3) the pods' bone orientations in the same frame, IMU_SITE_ORDER; shape: the bone lengths.
    Returns (rot_local (..., 24, 3, 3) with joint 0 = the pelvis pod's orientation in that frame,
    seen (..., 24) bool: whether the keypoints shaped that joint's rotation). `trunk_iterations`: the trunk's
    fixed-point steps (TRUNK_ITERATIONS; more converge on exact keypoints and follow noisy ones).
    """
    p = np.asarray(p_m, dtype=np.float64)
    conf = np.asarray(conf, dtype=np.float64)
    seen_kp = conf > 0
    sure_kp = conf >= POD_CHAIN_MIN_CONF
    pods = np.asarray(rot_frame_from_bone, dtype=np.float64).copy()
    lead = np.broadcast_shapes(p.shape[:-2], seen_kp.shape[:-1], pods.shape[:-3])
    p, seen_kp = np.broadcast_to(p, lead + (17, 3)), np.broadcast_to(seen_kp, lead + (17,))
    pods = np.broadcast_to(pods, lead + pods.shape[-3:]).copy()
    offsets = shape.offsets_m()  # (24, 3), each joint in its parent's frame
    # The pods' segments turned to point at the keypoint below them, where it is seen.
    sites, kp_a, kp_b = _POD_CHAIN_SITES, _POD_CHAIN_KP[0], _POD_CHAIN_KP[1]
    obs_dir, ok_dir = _unit(p[..., kp_b, :] - p[..., kp_a, :])  # (..., 4, 3)
    ok = ok_dir & sure_kp[..., kp_a] & sure_kp[..., kp_b]
    pod = pods[..., sites, :, :]  # (..., 4, 3, 3)
    rest_dir, _ = _unit(offsets[_POD_CHAIN_CHILDREN])  # (4, 3)
    turned = swing((pod @ rest_dir[:, :, None])[..., 0], obs_dir) @ pod
    pods[..., sites, :, :] = np.where(ok[..., None, None], turned, pod)
    glob = np.broadcast_to(np.eye(3), lead + (N_JOINTS, 3, 3)).copy()  # rot_frame_from_joint
    seen = np.zeros(lead + (N_JOINTS,), dtype=bool)
    for site, joint in IMU_JOINTS.items():
        glob[..., joint, :, :] = pods[..., IMU_SITE_ORDER.index(site), :, :]
    pelvis, head = glob[..., 0, :, :], glob[..., _J["Head"], :, :]

    # Trunk: spine3's orientation from the shoulders and the root, the pelvis pod's where they are unseen.
    root_m, root_ok = root_from_hips_m(p, seen_kp, pelvis, shape)
    sh_l, sh_r = _SHOULDER_KP
    mid = 0.5 * (p[..., sh_l, :] + p[..., sh_r, :])
    frame_obs, ok_obs = _frame(mid - root_m, p[..., sh_l, :] - p[..., sh_r, :])
    trunk_ok = ok_obs & root_ok & seen_kp[..., sh_l] & seen_kp[..., sh_r]
    pelvis_t = np.swapaxes(pelvis, -1, -2)
    # start: the pelvis-to-head turn spread over the five joints between them (3 spine, neck, head); that
    # is also the answer where the shoulders are unseen
    spine3 = pelvis @ fraction(pelvis_t @ head, 3.0 / 5.0)
    # Seen: turn spine3 so that the bent chain puts the shoulders' frame (up: root -> their midpoint,
    # lateral: right -> left) where the keypoints have it. The bend moves that frame less than spine3 turns
    # (the first spine bone does not tilt with it), so the turn is a fixed-point step (TRUNK_ITERATIONS).
    for _ in range(trunk_iterations):
        pred_l, pred_r = _shoulders_m(pelvis, spine3, offsets)
        frame_pred, ok_pred = _frame(0.5 * (pred_l + pred_r), pred_l - pred_r)
        turned = frame_obs @ np.swapaxes(frame_pred, -1, -2) @ spine3
        spine3 = np.where((trunk_ok & ok_pred)[..., None, None], turned, spine3)
    bend = fraction(pelvis_t @ spine3, 1.0 / 3.0)  # the local rotation of each spine joint
    for k, joint in enumerate(SPINE_JOINTS):
        glob[..., joint, :, :] = spine3 if k == 2 else glob[..., PARENTS[joint], :, :] @ bend
        seen[..., joint] = trunk_ok
    glob[..., _J["Neck"], :, :] = spine3 @ fraction(np.swapaxes(spine3, -1, -2) @ head, 0.5)

    # Collars: a shrug that puts each shoulder joint on its keypoint, seen from the collar joint.
    spine3_m = root_m
    for joint in SPINE_JOINTS:
        spine3_m = spine3_m + (glob[..., PARENTS[joint], :, :] @ offsets[joint][:, None])[..., 0]
    collars, shoulders, kp = _COLLAR_JOINTS, _COLLAR_SHOULDERS, _COLLAR_KP
    collar_m = spine3_m[..., None, :] + (spine3[..., None, :, :] @ offsets[collars][..., None])[..., 0]
    obs_dir, ok_dir = _unit(p[..., kp, :] - collar_m)  # (..., 2, 3)
    rest_dir, ok_rest = _unit(offsets[shoulders])  # (2, 3)
    ok = trunk_ok[..., None] & ok_dir & ok_rest
    spine3_2 = spine3[..., None, :, :]
    turned = swing((spine3_2 @ rest_dir[:, :, None])[..., 0], obs_dir) @ spine3_2
    glob[..., collars, :, :] = np.where(ok[..., None, None], turned, spine3_2)
    seen[..., collars] = ok

    # Limbs: thigh / upper arm from the pod below, turned to point at the next keypoint.
    joints, children, sites = _LIMB_JOINTS, _LIMB_CHILDREN, _LIMB_SITES
    kp_a, kp_b = _LIMB_KP
    below = pods[..., sites, :, :]  # (..., 4, 3, 3)
    rest_dir, _ = _unit(offsets[children])
    obs_dir, ok_dir = _unit(p[..., kp_b, :] - p[..., kp_a, :])
    ok = ok_dir & seen_kp[..., kp_a] & seen_kp[..., kp_b]
    turned = swing((below @ rest_dir[:, :, None])[..., 0], obs_dir) @ below
    glob[..., joints, :, :] = np.where(ok[..., None, None], turned, below)
    seen[..., joints] = ok
    seen[..., children] = ok  # the hinge below it is the pod's relative to this segment

    # Joints without a keypoint or pod turn with their parent (local identity).
    for joint in (_J["L_Ankle"], _J["R_Ankle"], _J["L_Foot"], _J["R_Foot"]):
        glob[..., joint, :, :] = glob[..., PARENTS[joint], :, :]
    for joint in (_J["L_Wrist"], _J["R_Wrist"], _J["L_Hand"], _J["R_Hand"]):
        glob[..., joint, :, :] = glob[..., PARENTS[joint], :, :]

    local = np.empty_like(glob)
    local[..., 0, :, :] = glob[..., 0, :, :]
    parents = list(PARENTS[1:])
    local[..., 1:, :, :] = np.swapaxes(glob[..., parents, :, :], -1, -2) @ glob[..., 1:, :, :]
    return local, seen
