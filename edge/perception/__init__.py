"""Perception: from 2D keypoint detections in the two stereo images to metric 3D keypoints (p_C, p_R, c_C)."""
