"""Stereo lifting of keypoint detections to 3D: the paper's equations for p_R and p_C (Sec. III-B-1).

Pure, vectorised functions with no I/O, shared by the synthesis, the evaluation harness and the live
pipeline, so a keypoint is lifted the same way everywhere.

The stereo pair is rectified: both cameras share the intrinsics K, and the right camera is the left one
translated by +baseline along the camera x axis (OpenCV camera frame: x right, y down, z forward, origin
at the LEFT camera's optical centre). A point (X, Y, Z) in the left-camera frame then appears at
x_l = fx X / Z + cx in the left image and at x_r = fx (X - b) / Z + cx in the right one, so the disparity
d = x_l - x_r = fx b / Z is positive for every point in front of the cameras.

Conventions for points that cannot be lifted (either confidence 0, a non-finite coordinate, a disparity
<= 0, or a depth outside the depth range): their confidence c_C is 0 and their coordinates are 0 (not
NaN), so the arrays stay finite for the networks; consumers must mask by c_C > 0. This never raises
and never emits a numpy warning; only malformed arguments (shapes, K, baseline, range) raise.

One deviation from the paper: it writes the disparity as |x_r - x_l|. We use the signed x_l - x_r and
reject values <= 0, because a negative disparity is a left/right mismatch, not a point in front of the
camera.
"""

from __future__ import annotations

import numpy as np

from edge.errors import SiposeError


class LiftingError(SiposeError):
    """Malformed arguments to the lifting functions (never raised for bad data values)."""


def fusion_weight(conf_l: np.ndarray, conf_r: np.ndarray) -> np.ndarray:
    """The paper's lambda_c = c_l / (c_l + c_r) (...,), with 0.5 where both confidences are 0."""
    conf_l = np.asarray(conf_l, dtype=np.float64)
    conf_r = np.asarray(conf_r, dtype=np.float64)
    total = conf_l + conf_r
    positive = total > 0
    # Both zero: nothing prefers either image; 0.5 keeps the blend defined (the result is masked anyway).
    return np.where(positive, conf_l / np.where(positive, total, 1.0), 0.5)


def _check_pair(
    name: str,
    unit: str,
    left: np.ndarray,
    right: np.ndarray,
    conf_l: np.ndarray,
    conf_r: np.ndarray,
    dim: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The left/right points (..., N, dim) and confidences (..., N) as float64, checked to match; the
    messages name the arguments as the callers spell them (`name`_l`unit`, e.g. p2d_l_px)."""
    arrays = [np.asarray(a, dtype=np.float64) for a in (left, right, conf_l, conf_r)]
    left, right, conf_l, conf_r = arrays
    if left.shape != right.shape or left.shape[-1:] != (dim,):
        raise LiftingError(
            f"{name}_l{unit} {left.shape} and {name}_r{unit} {right.shape} must have the same shape "
            f"(..., N, {dim})"
        )
    if conf_l.shape != left.shape[:-1] or conf_r.shape != left.shape[:-1]:
        raise LiftingError(
            f"conf_l {conf_l.shape} and conf_r {conf_r.shape} must have shape {left.shape[:-1]}"
        )
    return left, right, conf_l, conf_r


def fuse_root_relative(
    p3d_l_m: np.ndarray, p3d_r_m: np.ndarray, conf_l: np.ndarray, conf_r: np.ndarray
) -> np.ndarray:
    """p_R = lambda_c p3d_l + (1 - lambda_c) p3d_r: confidence-weighted fusion of the two images'
    root-relative 3D predictions (..., N, 3), confidences (..., N). Returns p_R (..., N, 3)."""
    p3d_l_m, p3d_r_m, conf_l, conf_r = _check_pair("p3d", "_m", p3d_l_m, p3d_r_m, conf_l, conf_r, 3)
    lam = fusion_weight(conf_l, conf_r)[..., None]  # (..., N, 1)
    return lam * p3d_l_m + (1.0 - lam) * p3d_r_m


def _check_camera(intrinsics: np.ndarray, baseline_m: float, depth_range_m: tuple[float, float]) -> None:
    if intrinsics.shape != (3, 3) or not np.all(np.isfinite(intrinsics)):
        raise LiftingError(f"intrinsics must be a finite (3, 3) matrix, got shape {intrinsics.shape}")
    if not (intrinsics[0, 0] > 0 and intrinsics[1, 1] > 0):
        raise LiftingError(f"intrinsics fx, fy must be > 0, got {intrinsics[0, 0]}, {intrinsics[1, 1]}")
    if not (np.isfinite(baseline_m) and baseline_m > 0):
        raise LiftingError(f"baseline_m must be a positive finite length in metres, got {baseline_m}")
    z_min, z_max = depth_range_m
    if not (0 < z_min < z_max):
        raise LiftingError(f"depth_range_m must be (min, max) with 0 < min < max metres, got {depth_range_m}")


def depth_from_disparity(
    x_l_px: np.ndarray, x_r_px: np.ndarray, fx_px: float, baseline_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """d_z = fx b / (x_l - x_r) for (...,) image x coordinates. Returns (depth_m, disparity_px); the depth is
    0 where the disparity is not positive or not finite (never inf or a warning)."""
    with np.errstate(invalid="ignore", over="ignore"):  # inf - inf is a rejected point, not a warning
        disparity_px = np.asarray(x_l_px, dtype=np.float64) - np.asarray(x_r_px, dtype=np.float64)
        positive = np.isfinite(disparity_px) & (disparity_px > 0)
        depth_m = np.where(positive, fx_px * baseline_m / np.where(positive, disparity_px, 1.0), 0.0)
    return depth_m, disparity_px


def lift_stereo(
    p2d_l_px: np.ndarray,
    p2d_r_px: np.ndarray,
    conf_l: np.ndarray,
    conf_r: np.ndarray,
    intrinsics: np.ndarray,
    baseline_m: float,
    depth_range_m: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's p_C: metric 3D keypoints in the LEFT camera frame from a rectified pair's detections.

    p2d_l_px, p2d_r_px: (..., N, 2) pixel coordinates (x, y) in the left and right image; conf_l, conf_r:
    (..., N) in [0, 1]; intrinsics: K (3, 3), shared; baseline_m: the right camera's offset along +x;
    depth_range_m: (min, max) accepted depth. Returns (p_c_m (..., N, 3), c_c (..., N)), where
    p_C = lambda_c z K^-1 [x_l, y_l, 1] + (1 - lambda_c) (z K^-1 [x_r, y_r, 1] + [b, 0, 0]) and
    c_C = (c_l + c_r) / 2, both zeroed where the point cannot be lifted (see the module docstring).
    """
    p2d_l_px, p2d_r_px, conf_l, conf_r = _check_pair("p2d", "_px", p2d_l_px, p2d_r_px, conf_l, conf_r, 2)
    intrinsics = np.asarray(intrinsics, dtype=np.float64)
    _check_camera(intrinsics, float(baseline_m), depth_range_m)

    depth_m, _ = depth_from_disparity(p2d_l_px[..., 0], p2d_r_px[..., 0], intrinsics[0, 0], baseline_m)
    finite = np.all(np.isfinite(p2d_l_px), axis=-1) & np.all(np.isfinite(p2d_r_px), axis=-1)
    finite &= np.isfinite(conf_l) & np.isfinite(conf_r)
    # A point seen in one image only has no disparity: its depth would come from a meaningless partner.
    valid = finite & (conf_l > 0) & (conf_r > 0)
    valid &= (depth_m >= depth_range_m[0]) & (depth_m <= depth_range_m[1])

    k_inv = np.linalg.inv(intrinsics)
    safe_l = np.where(valid[..., None], p2d_l_px, 0.0)
    safe_r = np.where(valid[..., None], p2d_r_px, 0.0)
    ones = np.ones(safe_l.shape[:-1] + (1,))
    ray_l = np.concatenate([safe_l, ones], axis=-1) @ k_inv.T  # (..., N, 3), z component 1
    ray_r = np.concatenate([safe_r, ones], axis=-1) @ k_inv.T  # (..., N, 3)
    t_left_from_right_m = np.array([baseline_m, 0.0, 0.0])
    p_left_m = depth_m[..., None] * ray_l
    p_right_m = depth_m[..., None] * ray_r + t_left_from_right_m

    lam = fusion_weight(np.where(valid, conf_l, 0.0), np.where(valid, conf_r, 0.0))[..., None]
    p_c_m = np.where(valid[..., None], lam * p_left_m + (1.0 - lam) * p_right_m, 0.0)
    with np.errstate(invalid="ignore", over="ignore"):
        c_c = np.where(valid, 0.5 * (conf_l + conf_r), 0.0)
    return p_c_m, c_c
