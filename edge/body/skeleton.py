"""The 24-joint SMPL-topology skeleton: joint names, parents, IMU sites, mirror map, COCO-17 layout.

Tables only, no math. Joint i > 0 has exactly one parent, and bone i (for i = 1..23) is the segment from
joint i to `PARENTS[i]`; bone index = child joint index, so arrays over bones are (23,) with entry
`b - 1` for bone b. Frame of the rest pose (SMPL's): Y up, the body faces +Z, +X is the body's LEFT.
"""

from __future__ import annotations

from edge.pods.protocol import BodyLocation

JOINT_NAMES: tuple[str, ...] = (
    "Pelvis",
    "L_Hip",
    "R_Hip",
    "Spine1",
    "L_Knee",
    "R_Knee",
    "Spine2",
    "L_Ankle",
    "R_Ankle",
    "Spine3",
    "L_Foot",
    "R_Foot",
    "Neck",
    "L_Collar",
    "R_Collar",
    "Head",
    "L_Shoulder",
    "R_Shoulder",
    "L_Elbow",
    "R_Elbow",
    "L_Wrist",
    "R_Wrist",
    "L_Hand",
    "R_Hand",
)
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
N_JOINTS = 24
N_BONES = 23
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}


def _mirror_name(name: str, left: str, right: str) -> str:
    """`name` with its `left` / `right` prefix swapped; a name with neither is its own mirror."""
    if name.startswith(left):
        return right + name[len(left) :]
    if name.startswith(right):
        return left + name[len(right) :]
    return name


# Left <-> right: MIRROR_JOINTS[i] is the joint that i becomes when the body is mirrored through x = 0.
MIRROR_JOINTS: tuple[int, ...] = tuple(JOINT_INDEX[_mirror_name(n, "L_", "R_")] for n in JOINT_NAMES)

# The six pod sites, keyed by BodyLocation name in lower case; the joint numbers are defined once, in
# edge.pods.protocol (BodyLocation.smpl_joint), and only re-keyed here.
IMU_SITE_ORDER: tuple[str, ...] = tuple(
    loc.name.lower() for loc in sorted(BodyLocation) if loc.smpl_joint is not None
)
IMU_JOINTS: dict[str, int] = {
    loc.name.lower(): loc.smpl_joint for loc in sorted(BodyLocation) if loc.smpl_joint is not None
}

# Foot-contact joints (left, right) and the ankles above them.
FOOT_JOINTS: tuple[int, int] = (10, 11)
ANKLE_JOINTS: tuple[int, int] = (7, 8)

COCO17_NAMES: tuple[str, ...] = (
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
)
COCO17_INDEX: dict[str, int] = {name: i for i, name in enumerate(COCO17_NAMES)}
COCO17_MIRROR: tuple[int, ...] = tuple(COCO17_INDEX[_mirror_name(n, "left_", "right_")] for n in COCO17_NAMES)

# The COCO keypoints that sit on a body joint: COCO index -> joint index. The five face points (nose,
# eyes, ears) have no joint; edge.body.keypoints places them from the head joint and its frame.
COCO17_BODY_JOINTS: dict[int, int] = {
    COCO17_INDEX[f"{side}_{part}"]: JOINT_INDEX[f"{side[0].upper()}_{part.capitalize()}"]
    for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
    for side in ("left", "right")
}  # left_shoulder -> L_Shoulder, ..., right_ankle -> R_Ankle, in COCO order
COCO17_FACE: tuple[int, ...] = tuple(i for i in range(len(COCO17_NAMES)) if i not in COCO17_BODY_JOINTS)

# TransNet's input (paper Sec. III-C-1): "the nose, eyes, ears, shoulders, and hips", 9 COCO indices in
# COCO order; the head and trunk move with the root, the limbs do not.
COCO_TRUNK9: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 11, 12)
