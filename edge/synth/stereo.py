"""A virtual stereo camera watching a moving body: placement, projection, detector noise, lifting.

The rig is a RECTIFIED pair with shared intrinsics; camera frame = OpenCV (x right, y down, z forward),
origin at the LEFT camera's optical centre; the right camera is the left one moved by +baseline along x.
`synthesize_keypoints` turns a motion into what the runtime would see under one of the conditions of
edge.synth.conditions; in the `stereo` and `dropout` conditions the 3D keypoints come out of the
runtime's own lifting (edge.perception.lifting), so their depth noise grows as z^2 / (f b) the way a real
stereo camera's does.

Noise model of the simulated 2D detector (DESIGN.md "Sensor synthesis"; defaults in `DetectorSettings`):

- Pixel noise in image pixels (independent of distance), with a SHARED part, the same in both images
  (same network, nearly the same view: it moves the point but not the disparity), low-pass in time (AR(1),
  `shared_tau_s`), and an UNSHARED white part, independent per image, which alone moves the disparity:
  sigma_disparity = sqrt(2) * sigma_unshared_px. Defaults 2.0 px shared (a few px is a keypoint
  detector's error on a 1280-px image) and 0.5 px unshared, so sigma_disparity = 0.71 px at full
  confidence: depth noise sigma_z = sigma_disparity z^2 / (f b) is then 4.3 / 17 / 39 cm at 2 / 4 / 6 m
  on the OAK-D (f = 880 px, b = 7.5 cm; 1 px of disparity is 6 / 24 / 55 cm there), and 3.4-13.6 cm at
  2-4 m on the paper's ZED 2, in line with the paper's "typical depth noise ... less than 10 cm".
  Both parts are scaled per keypoint by 1 + `low_conf_gain` * (1 - c): a detector is less precise where
  it is less sure (about x1.15 for the default visible confidences, x2.3 for occluded points).
- Confidence: visible points draw c from `conf_visible_range`, self-occluded ones from
  `conf_occluded_range` (a detector still guesses them), with a small independent jitter per image.
  A point outside an image (or behind or too near the camera) has c = 0 in that image, and an image with
  fewer than `min_keypoints_in_view` points in view reports no person at all (all c = 0).
- Self-occlusion, tested per camera by casting the ray from the optical centre to the keypoint against
  two solids: a torso box (hips to shoulders, 85 % of the shoulder width, `torso_half_depth_m` deep each
  way) and a head sphere. A keypoint is occluded when the ray runs inside a solid, before reaching the
  point, for longer than that solid's `*_occlusion_depth_m`; the thresholds let points on or just inside
  a solid's surface (the near hip, the near ear) stay visible while those behind it do not. Limbs do not
  occlude (not modelled).
- Root-relative 3D (p_R): each image's simulated detector predicts the true root-relative keypoints in
  the camera's orientation plus noise (a shared part, larger along the depth axis as monocular 3D pose
  is, and an unshared part), re-centred on its hip centre; the two are fused by the paper's confidence
  weights (fuse_root_relative).

Values whose confidence is 0 are 0 (the 2D points, p_C, p_R in a dropout), so every array is finite.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from edge.body.keypoints import HEAD_JOINT, N_KEYPOINTS, coco17_from_body, root_relative
from edge.body.skeleton import COCO17_INDEX, FOOT_JOINTS, JOINT_INDEX, N_JOINTS
from edge.perception.lifting import fuse_root_relative, lift_stereo
from edge.synth import SynthError
from edge.synth.conditions import (
    GAUSSIAN_SIGMA_M,
    Condition,
    DropoutSettings,
    dropout_segments,
    parse_condition,
    segments_to_mask,
)
from edge.synth.noise import gauss_markov


class MotionLike(Protocol):
    """What the synthesis needs of an edge.mocap.retarget.Motion (its cached forward kinematics)."""

    @property
    def fps(self) -> float: ...

    @property
    def pos_world_m(self) -> np.ndarray: ...  # (T, 24, 3)

    @property
    def rot_world_from_joint(self) -> np.ndarray: ...  # (T, 24, 3, 3)


@dataclass(frozen=True)
class StereoRig:
    """A rectified stereo pair: shared pinhole intrinsics (pixels), baseline, image size, accepted depths."""

    name: str
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    baseline_m: float
    width_px: int
    height_px: int
    depth_range_m: tuple[float, float]
    fps: float = 60.0

    def __post_init__(self) -> None:
        if not (self.fx_px > 0 and self.fy_px > 0 and self.baseline_m > 0):
            raise SynthError(
                f"rig {self.name!r}: focal lengths and baseline must be > 0, got fx={self.fx_px} px, "
                f"fy={self.fy_px} px, b={self.baseline_m} m"
            )
        if not (self.width_px > 0 and self.height_px > 0):
            raise SynthError(
                f"rig {self.name!r}: image size must be > 0, got {self.width_px}x{self.height_px}"
            )
        if not (0 < self.depth_range_m[0] < self.depth_range_m[1]):
            raise SynthError(
                f"rig {self.name!r}: depth_range_m must be 0 < min < max, got {self.depth_range_m}"
            )

    def intrinsics(self) -> np.ndarray:
        """K (3, 3) of both (rectified) images."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    def project(self, p_camera_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Project left-camera-frame points (..., 3) into both images.

        Returns (p2d_l_px (..., 2), p2d_r_px (..., 2), in_view_l (...), in_view_r (...)); points at or
        behind `NEAR_LIMIT_M` are not in view and their pixel coordinates are 0.
        """
        p = np.asarray(p_camera_m, dtype=np.float64)
        z = p[..., 2]
        ahead = z > NEAR_LIMIT_M
        z_safe = np.where(ahead, z, 1.0)
        y_px = np.where(ahead, self.fy_px * p[..., 1] / z_safe + self.cy_px, 0.0)
        out: list[np.ndarray] = []
        for x_offset_m in (0.0, self.baseline_m):
            x_px = np.where(ahead, self.fx_px * (p[..., 0] - x_offset_m) / z_safe + self.cx_px, 0.0)
            out.append(np.stack([x_px, y_px], axis=-1))
        in_view = [
            ahead
            & (q[..., 0] >= 0)
            & (q[..., 0] < self.width_px)
            & (q[..., 1] >= 0)
            & (q[..., 1] < self.height_px)
            for q in out
        ]
        return out[0], out[1], in_view[0], in_view[1]


NEAR_LIMIT_M = 0.1
"""Closer than this to the camera plane a point is not imaged (and no detector would find it)."""

OAK_D = StereoRig(
    name="oak-d",
    fx_px=880.0,
    fy_px=880.0,
    cx_px=640.0,
    cy_px=400.0,
    baseline_m=0.075,
    width_px=1280,
    height_px=800,
    depth_range_m=(0.3, 15.0),
)
"""Luxonis OAK-D mono pair at 1280x800 (f = 880 px and b = 7.5 cm as in DESIGN.md). The depth range is our
plausibility gate, not a vendor figure: beyond 15 m one pixel of disparity is more than 3 m of depth."""

ZED2 = StereoRig(
    name="zed2",
    fx_px=700.0,
    fy_px=700.0,
    cx_px=640.0,
    cy_px=360.0,
    baseline_m=0.12,
    width_px=1280,
    height_px=720,
    depth_range_m=(0.3, 20.0),
)
"""Stereolabs ZED 2 at HD720 (the paper's camera: 720p, 60 Hz). f from a factory calibration file posted
on the Stereolabs forum (community.stereolabs.com, topic 3904: [LEFT_CAM_HD] fx = 701.88, fy = 701.7,
[STEREO] Baseline = 119.978 mm), rounded; principal point at the image centre after rectification.
Depth range 0.3-20 m as Stereolabs specifies for the ZED 2."""

RIGS: dict[str, StereoRig] = {rig.name: rig for rig in (OAK_D, ZED2)}


class CameraPose(NamedTuple):
    """Where the (left) camera is: p_camera = rot_camera_from_world @ p_world + t_camera_from_world_m."""

    rot_camera_from_world: np.ndarray  # (3, 3)
    t_camera_from_world_m: np.ndarray  # (3,)

    def to_camera(self, p_world_m: np.ndarray) -> np.ndarray:
        """World points (..., 3) in the left-camera frame (..., 3)."""
        return (
            np.asarray(p_world_m, dtype=np.float64) @ self.rot_camera_from_world.T
            + self.t_camera_from_world_m
        )

    def position_world_m(self) -> np.ndarray:
        """The left optical centre in the world frame (3,)."""
        return -self.rot_camera_from_world.T @ self.t_camera_from_world_m


@dataclass(frozen=True)
class PlacementSettings:
    """Random camera placement in front of the subject (distances and heights in metres)."""

    distance_range_m: tuple[float, float] = (2.0, 6.0)
    """Horizontal distance from the subject's mean pelvis position."""
    height_range_m: tuple[float, float] = (1.0, 1.5)
    """Height of the optical centre above the lowest foot joint of the sequence (about the floor)."""
    azimuth_spread_deg: float = 45.0
    """The camera sits within this angle either side of straight in front of the subject's mean heading."""


def look_at(camera_pos_world_m: np.ndarray, target_world_m: np.ndarray) -> CameraPose:
    """An upright camera (no roll; world +Y up) at `camera_pos_world_m` looking at `target_world_m`."""
    camera_pos_world_m = np.asarray(camera_pos_world_m, dtype=np.float64)
    z_cam = np.asarray(target_world_m, dtype=np.float64) - camera_pos_world_m
    norm = np.linalg.norm(z_cam)
    up = np.array([0.0, 1.0, 0.0])
    if norm < 1e-9 or np.linalg.norm(np.cross(z_cam / norm, up)) < 1e-6:
        raise SynthError(f"look_at: target {target_world_m} is on the vertical through {camera_pos_world_m}")
    z_cam /= norm
    x_cam = np.cross(z_cam, up)  # image right
    x_cam /= np.linalg.norm(x_cam)
    y_cam = np.cross(z_cam, x_cam)  # image down
    rot = np.stack([x_cam, y_cam, z_cam])
    return CameraPose(rot, -rot @ camera_pos_world_m)


def body_forward_world(pos_world_m: np.ndarray) -> np.ndarray:
    """Horizontal unit facing direction (T, 3) from the hips and shoulders of joints (T, 24, 3)."""
    j = JOINT_INDEX
    left = (pos_world_m[:, j["L_Hip"]] - pos_world_m[:, j["R_Hip"]]) + (
        pos_world_m[:, j["L_Shoulder"]] - pos_world_m[:, j["R_Shoulder"]]
    )
    forward = np.cross(left, np.array([0.0, 1.0, 0.0]))  # +X left, +Y up -> +Z forward
    forward[:, 1] = 0.0
    return forward / np.maximum(np.linalg.norm(forward, axis=1, keepdims=True), 1e-9)


def place_camera(
    rng: np.random.Generator, motion: MotionLike | np.ndarray, settings: PlacementSettings | None = None
) -> CameraPose:
    """A random camera 2-6 m in front of the subject at 1-1.5 m height, looking at its mean pelvis.

    `motion` is a Motion (its FK positions are used) or joint positions (T, 24, 3). "In front" is the mean
    heading over the sequence (the first frame's when the subject turns so much that the mean vanishes).
    """
    settings = settings or PlacementSettings()
    pos_world_m = _positions(motion)
    forward = body_forward_world(pos_world_m)  # (T, 3)
    mean_forward = forward.mean(axis=0)
    if np.linalg.norm(mean_forward) < 0.2:
        mean_forward = forward[0]
    heading_rad = np.arctan2(mean_forward[0], mean_forward[2])
    heading_rad += np.deg2rad(rng.uniform(-settings.azimuth_spread_deg, settings.azimuth_spread_deg))
    distance_m = rng.uniform(*settings.distance_range_m)
    height_m = rng.uniform(*settings.height_range_m)
    target_world_m = pos_world_m[:, JOINT_INDEX["Pelvis"]].mean(axis=0)  # (3,)
    floor_y_m = pos_world_m[:, list(FOOT_JOINTS), 1].min()
    camera_pos_world_m = np.array(
        [
            target_world_m[0] + distance_m * np.sin(heading_rad),
            floor_y_m + height_m,
            target_world_m[2] + distance_m * np.cos(heading_rad),
        ]
    )
    return look_at(camera_pos_world_m, target_world_m)


@dataclass(frozen=True)
class DetectorSettings:
    """The simulated keypoint detector and self-occlusion model (see the module docstring)."""

    sigma_shared_px: float = 2.0  # px, per image axis, the same in both images
    sigma_unshared_px: float = 0.5  # px, per image axis, independent per image (moves the disparity)
    shared_tau_s: float = 0.1  # s, time constant of the shared errors (consecutive frames look alike)
    low_conf_gain: float = 1.5  # sigmas are multiplied by 1 + gain * (1 - c)
    conf_visible_range: tuple[float, float] = (0.8, 1.0)  # confidence of a visible point, uniform
    conf_occluded_range: tuple[float, float] = (0.05, 0.3)  # confidence of a self-occluded point
    conf_jitter: float = 0.02  # std of the per-image confidence difference
    min_keypoints_in_view: int = 5  # fewer in an image: the detector finds no person there
    torso_width_fraction: float = 0.85  # torso box width / shoulder-joint distance
    torso_half_depth_m: float = 0.10  # m, half the front-to-back depth of the torso box
    torso_occlusion_depth_m: float = 0.15  # m of ray inside the torso before the point that hide it
    head_centre_head_m: tuple[float, float, float] = (0.0, 0.05, 0.03)  # m, head frame, from the Head joint
    head_radius_m: float = 0.09  # m
    head_occlusion_depth_m: float = 0.09  # m of ray inside the head sphere before the point that hide it
    root_relative_sigma_m: tuple[float, float, float] = (0.02, 0.02, 0.05)
    """m, shared p_R error per camera axis (x, y, depth z): monocular 3D is worst along the viewing ray."""
    root_relative_unshared_sigma_m: float = 0.01  # m, per axis, independent per image
    dropout: DropoutSettings = field(default_factory=DropoutSettings)

    def noise_gain(self, conf: np.ndarray) -> np.ndarray:
        """Factor (...,) on the noise sigmas of keypoints with confidence `conf` (...,)."""
        return 1.0 + self.low_conf_gain * (1.0 - np.asarray(conf, dtype=np.float64))

    def disparity_sigma_px(self, conf: np.ndarray | float = 1.0) -> np.ndarray:
        """Standard deviation of the disparity error, pixels, at confidence `conf` (both images)."""
        return np.sqrt(2.0) * self.sigma_unshared_px * self.noise_gain(conf)


@dataclass(frozen=True)
class StereoObs:
    """What the camera side delivers for one sequence (T frames), plus the truth it was made from."""

    condition: Condition
    rig: StereoRig
    camera: CameraPose
    fps: float
    p_c_m: np.ndarray  # (T, 17, 3) lifted keypoints, left-camera frame (0 where conf is 0)
    p_r_m: np.ndarray  # (T, 17, 3) root-relative keypoints, camera axes, origin at the hip centre
    conf: np.ndarray  # (T, 17) c_C in [0, 1]
    p2d_l_px: np.ndarray  # (T, 17, 2) left-image detections (0 where conf_l is 0)
    p2d_r_px: np.ndarray  # (T, 17, 2) right-image detections
    conf_l: np.ndarray  # (T, 17)
    conf_r: np.ndarray  # (T, 17)
    p_c_true_m: np.ndarray  # (T, 17, 3) ground-truth keypoints, left-camera frame
    p_r_true_m: np.ndarray  # (T, 17, 3) ground-truth root-relative keypoints, camera axes
    camera_dropped: np.ndarray  # (T,) bool, inside a dropout segment


def _positions(motion: MotionLike | np.ndarray) -> np.ndarray:
    pos = np.asarray(motion if isinstance(motion, np.ndarray) else motion.pos_world_m, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[1:] != (N_JOINTS, 3) or pos.shape[0] == 0:
        raise SynthError(f"joint positions have shape {pos.shape}, expected (T>0, {N_JOINTS}, 3)")
    return pos


def _ray_box_depth_m(
    origin: np.ndarray, points: np.ndarray, centre: np.ndarray, axes: np.ndarray, half: np.ndarray
) -> np.ndarray:
    """Length (T, K) of the segment origin (3,) -> points (T, K, 3) inside oriented boxes (centre (T, 3),
    rows of `axes` (T, 3, 3) = box axes, half extents (T, 3)), before the point; 0 if it misses."""
    o_box = np.einsum("tij,tj->ti", axes, origin - centre)[:, None, :]  # (T, 1, 3)
    d_box = np.einsum("tij,tkj->tki", axes, points - origin)  # (T, K, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half[:, None, :] - o_box) / d_box
        t2 = (half[:, None, :] - o_box) / d_box
    t_in = np.max(np.fmin(t1, t2), axis=-1)
    t_out = np.min(np.fmax(t1, t2), axis=-1)
    inside = np.clip(np.fmin(t_out, 1.0), 0.0, None) - np.clip(t_in, 0.0, None)
    inside = np.where(np.isfinite(inside), np.clip(inside, 0.0, None), 0.0)
    return inside * np.linalg.norm(points - origin, axis=-1)


def _ray_sphere_depth_m(
    origin: np.ndarray, points: np.ndarray, centre: np.ndarray, radius: float
) -> np.ndarray:
    """Like `_ray_box_depth_m` for spheres (centre (T, 3), one radius)."""
    d = points - origin  # (T, K, 3)
    m = (origin - centre)[:, None, :]  # (T, 1, 3)
    a = np.sum(d * d, axis=-1)
    b = 2.0 * np.sum(d * m, axis=-1)
    c = np.sum(m * m, axis=-1) - radius**2
    disc = b * b - 4.0 * a * c
    hit = (disc > 0) & (a > 0)
    root = np.sqrt(np.where(hit, disc, 0.0))
    a_safe = np.where(hit, a, 1.0)
    s0 = (-b - root) / (2.0 * a_safe)
    s1 = (-b + root) / (2.0 * a_safe)
    inside = np.clip(np.minimum(s1, 1.0) - np.maximum(s0, 0.0), 0.0, None)
    return np.where(hit, inside, 0.0) * np.sqrt(a)


def self_occluded(
    keypoints_camera_m: np.ndarray,
    head_centre_camera_m: np.ndarray,
    origin_camera_m: np.ndarray,
    settings: DetectorSettings,
) -> np.ndarray:
    """(T, 17) bool: keypoints (T, 17, 3) hidden behind the torso box or the head sphere (centre (T, 3))
    as seen from an optical centre at `origin_camera_m` (3,); everything in the left-camera frame."""
    kp = keypoints_camera_m
    i = COCO17_INDEX
    mid_hip = 0.5 * (kp[:, i["left_hip"]] + kp[:, i["right_hip"]])
    mid_shoulder = 0.5 * (kp[:, i["left_shoulder"]] + kp[:, i["right_shoulder"]])
    shoulder_width_m = np.linalg.norm(kp[:, i["left_shoulder"]] - kp[:, i["right_shoulder"]], axis=-1)
    x_axis = (kp[:, i["left_shoulder"]] - kp[:, i["right_shoulder"]]) + (
        kp[:, i["left_hip"]] - kp[:, i["right_hip"]]
    )
    x_axis /= np.maximum(np.linalg.norm(x_axis, axis=-1, keepdims=True), 1e-9)
    spine = mid_shoulder - mid_hip
    y_axis = spine - np.sum(spine * x_axis, axis=-1, keepdims=True) * x_axis
    half_height_m = 0.5 * np.linalg.norm(y_axis, axis=-1)
    y_axis /= np.maximum(2.0 * half_height_m[:, None], 1e-9)
    z_axis = np.cross(x_axis, y_axis)
    axes = np.stack([x_axis, y_axis, z_axis], axis=1)  # (T, 3, 3) rows: body left, up, forward
    half = np.stack(
        [
            0.5 * settings.torso_width_fraction * shoulder_width_m,
            half_height_m,
            np.full_like(half_height_m, settings.torso_half_depth_m),
        ],
        axis=-1,
    )  # (T, 3)
    torso_depth_m = _ray_box_depth_m(origin_camera_m, kp, 0.5 * (mid_hip + mid_shoulder), axes, half)
    head_depth_m = _ray_sphere_depth_m(origin_camera_m, kp, head_centre_camera_m, settings.head_radius_m)
    return (torso_depth_m > settings.torso_occlusion_depth_m) | (
        head_depth_m > settings.head_occlusion_depth_m
    )


def _detector_confidence(
    rng: np.random.Generator, occluded: np.ndarray, base_draw: np.ndarray, settings: DetectorSettings
) -> np.ndarray:
    lo = np.where(occluded, settings.conf_occluded_range[0], settings.conf_visible_range[0])
    hi = np.where(occluded, settings.conf_occluded_range[1], settings.conf_visible_range[1])
    conf = lo + base_draw * (hi - lo) + settings.conf_jitter * rng.standard_normal(occluded.shape)
    return np.clip(conf, 0.01, 1.0)


def observe_body(
    pos_world_m: np.ndarray,
    rot_world_from_joint: np.ndarray,
    rig: StereoRig,
    camera: CameraPose,
    rng: np.random.Generator,
    condition: Condition | str,
    fps: float = 60.0,
    settings: DetectorSettings | None = None,
) -> StereoObs:
    """The camera observations of a body, joints (T, 24, 3) and their world rotations (T, 24, 3, 3),
    seen by `rig` at `camera`, under `condition`."""
    condition = parse_condition(condition)
    settings = settings or DetectorSettings()
    keypoints_world_m = coco17_from_body(pos_world_m, rot_world_from_joint)  # (T, 17, 3)
    n_frames = keypoints_world_m.shape[0]
    p_true_m = camera.to_camera(keypoints_world_m)  # (T, 17, 3)
    p_r_true_m = root_relative(p_true_m)  # (T, 17, 3)
    p2d_l_true, p2d_r_true, in_view_l, in_view_r = rig.project(p_true_m)
    ones = np.ones((n_frames, N_KEYPOINTS))
    no_dropout = np.zeros(n_frames, dtype=bool)

    if condition in (Condition.IDEAL, Condition.NOISE5, Condition.NOISE15):
        sigma_m = GAUSSIAN_SIGMA_M.get(condition, 0.0)
        p_c_m = p_true_m + sigma_m * rng.standard_normal(p_true_m.shape)
        return StereoObs(
            condition, rig, camera, fps, p_c_m, p_r_true_m.copy(), ones.copy(), p2d_l_true, p2d_r_true,
            ones.copy(), ones.copy(), p_true_m, p_r_true_m, no_dropout,
        )  # fmt: skip

    # Stereo: confidences from visibility, then pixel noise, then the runtime's lifting.
    rot_camera_from_head = camera.rot_camera_from_world @ np.asarray(rot_world_from_joint)[:, HEAD_JOINT]
    head_centre_camera_m = camera.to_camera(np.asarray(pos_world_m)[:, HEAD_JOINT]) + (
        rot_camera_from_head @ np.asarray(settings.head_centre_head_m)
    )  # (T, 3)
    base_draw = rng.uniform(size=(n_frames, N_KEYPOINTS))  # shared: both images see the point alike
    confs: list[np.ndarray] = []
    for origin_x_m, in_view in ((0.0, in_view_l), (rig.baseline_m, in_view_r)):
        origin_m = np.array([origin_x_m, 0.0, 0.0])
        occluded = self_occluded(p_true_m, head_centre_camera_m, origin_m, settings)
        conf = _detector_confidence(rng, occluded, base_draw, settings)
        person_found = in_view.sum(axis=1, keepdims=True) >= settings.min_keypoints_in_view
        confs.append(np.where(in_view & person_found, conf, 0.0))
    conf_l, conf_r = confs
    # The shared error's size follows the mean confidence (a point found with difficulty in both images).
    gain_shared = settings.noise_gain(0.5 * (conf_l + conf_r))[..., None]  # (T, 17, 1)
    tau_s = settings.shared_tau_s
    shared_px = gauss_markov(rng, n_frames, (N_KEYPOINTS, 2), settings.sigma_shared_px, tau_s, fps)
    shared_rr_m = gauss_markov(rng, n_frames, (N_KEYPOINTS, 3), 1.0, tau_s, fps) * np.asarray(
        settings.root_relative_sigma_m
    )
    p2d: list[np.ndarray] = []
    p3d: list[np.ndarray] = []
    for p2d_true, conf in ((p2d_l_true, conf_l), (p2d_r_true, conf_r)):
        gain = settings.noise_gain(conf)[..., None]  # (T, 17, 1)
        unshared_px = settings.sigma_unshared_px * rng.standard_normal((n_frames, N_KEYPOINTS, 2))
        p2d.append(
            np.where(conf[..., None] > 0, p2d_true + gain_shared * shared_px + gain * unshared_px, 0.0)
        )
        unshared_m = settings.root_relative_unshared_sigma_m * rng.standard_normal((n_frames, N_KEYPOINTS, 3))
        p3d.append(root_relative(p_r_true_m + gain_shared * shared_rr_m + gain * unshared_m))
    p2d_l_px, p2d_r_px = p2d
    # An image that found no person contributes nothing to p_R; the tiny weight makes a keypoint with
    # c = 0 in both images follow the image that did find the person instead of a 50/50 blend.
    found_l = np.any(conf_l > 0, axis=1, keepdims=True)  # (T, 1)
    found_r = np.any(conf_r > 0, axis=1, keepdims=True)
    p_r_m = fuse_root_relative(p3d[0], p3d[1], conf_l + 1e-9 * found_l, conf_r + 1e-9 * found_r)
    p_r_m = np.where((found_l | found_r)[..., None], p_r_m, 0.0)

    camera_dropped = no_dropout
    if condition is Condition.DROPOUT:
        camera_dropped = segments_to_mask(dropout_segments(rng, n_frames, fps, settings.dropout), n_frames)
        seen = ~camera_dropped[:, None]  # (T, 1)
        conf_l, conf_r = np.where(seen, conf_l, 0.0), np.where(seen, conf_r, 0.0)
        p2d_l_px = np.where(seen[..., None], p2d_l_px, 0.0)
        p2d_r_px = np.where(seen[..., None], p2d_r_px, 0.0)
        p_r_m = np.where(seen[..., None], p_r_m, 0.0)

    p_c_m, c_c = lift_stereo(
        p2d_l_px, p2d_r_px, conf_l, conf_r, rig.intrinsics(), rig.baseline_m, rig.depth_range_m
    )
    return StereoObs(
        condition, rig, camera, fps, p_c_m, p_r_m, c_c, p2d_l_px, p2d_r_px, conf_l, conf_r,
        p_true_m, p_r_true_m, camera_dropped,
    )  # fmt: skip


def synthesize_keypoints(
    motion: MotionLike,
    rig: StereoRig,
    rng: np.random.Generator,
    condition: Condition | str,
    camera: CameraPose | None = None,
    settings: DetectorSettings | None = None,
    placement: PlacementSettings | None = None,
) -> StereoObs:
    """The camera observations of a motion (an edge.mocap Motion): COCO-17 from its joints, a random camera
    from `rng` (unless `camera` is given), then `observe_body` under `condition`. Seeded: the same rng
    state gives the same observations."""
    if camera is None:
        camera = place_camera(rng, motion.pos_world_m, placement)
    return observe_body(
        motion.pos_world_m, motion.rot_world_from_joint, rig, camera, rng, condition, motion.fps, settings
    )
