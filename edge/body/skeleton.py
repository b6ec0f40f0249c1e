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

# Left <-> right: MIRROR_JOINTS[i] is the joint that i becomes when the body is mirrored through x = 0.
MIRROR_JOINTS: tuple[int, ...] = (
    0,
    2,
    1,
    3,
    5,
    4,
    6,
    8,
    7,
    9,
    11,
    10,
    12,
    14,
    13,
    15,
    17,
    16,
    19,
    18,
    21,
    20,
    23,
    22,
)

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
COCO17_MIRROR: tuple[int, ...] = (0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15)

# The COCO keypoints that sit on a body joint: COCO index -> joint index. The five face points (nose,
# eyes, ears) have no joint; edge.synth.keypoints places them from the head joint and its frame.
COCO17_BODY_JOINTS: dict[int, int] = {
    5: 16,  # left_shoulder  -> L_Shoulder
    6: 17,  # right_shoulder -> R_Shoulder
    7: 18,  # left_elbow     -> L_Elbow
    8: 19,  # right_elbow    -> R_Elbow
    9: 20,  # left_wrist     -> L_Wrist
    10: 21,  # right_wrist   -> R_Wrist
    11: 1,  # left_hip       -> L_Hip
    12: 2,  # right_hip      -> R_Hip
    13: 4,  # left_knee      -> L_Knee
    14: 5,  # right_knee     -> R_Knee
    15: 7,  # left_ankle     -> L_Ankle
    16: 8,  # right_ankle    -> R_Ankle
}
COCO17_FACE: tuple[int, ...] = (0, 1, 2, 3, 4)

# TransNet's input (paper Sec. III-C-1): "the nose, eyes, ears, shoulders, and hips", 9 COCO indices in
# COCO order; the head and trunk move with the root, the limbs do not.
COCO_TRUNK9: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 11, 12)
