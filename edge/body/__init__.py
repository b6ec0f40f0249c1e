"""The body model: SMPL's 24-joint topology, rotations, bone-length shape, forward kinematics, shape fit."""
