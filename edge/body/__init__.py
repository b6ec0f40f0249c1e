"""The body model: SMPL's 24-joint topology, rotations, bone-length shape, forward kinematics, COCO-17
keypoints on the body, shape fit."""
