"""Body-shape estimation from a held T-pose seen by the stereo camera (paper Sec. III-B-2, adapted).

Unknowns: the bone lengths, a near-T-pose pose Phi (small local rotations of the joints that move a
keypoint), and the rigid camera-from-body transform M = [R | t]. Energy, minimised with
scipy.optimize.least_squares over all T frames of the held pose at once:

    E = lambda_skel * sum_t sum_i c_ti ||J_ti - Jhat_i||^2 / T          (skeleton, COCO-17 keypoints)
      + lambda_phi  * ||Phi||^2                                          (pose prior, rad^2)
      + lambda_beta * sum_b (d_b / s_b)^2                                (shape prior)
      + lambda_cd   * Chamfer(points, capsule proxy surface)             (only when a point cloud is given)

Shape parameterisation: length_b = prior_b * exp(g + d_b). The overall size g is free (people differ
in size far more than in proportions); the per-bone deviation d_b is held by the prior, scaled by
the relative spread s_b of real adults (mean_body.json's std / mean), so the prior is a MAP Gaussian
in log-length and lambda_beta is the squared keypoint noise (m^2) it is balanced against.

Which bones the keypoints observe (COCO-17 has no spine, collar, hand or foot point):
- directly, both ends a keypoint: thighs (bones 4, 5), shanks (7, 8), upper arms (18, 19), forearms (20, 21);
- in combination: hip width (pelvis->hip, 1, 2), shoulder width (collar 13, 14 with collar->shoulder
  16, 17), torso height (spine 3, 6, 9 with the vertical parts of the above), and, through the face
  points, neck + head (12, 15);
- not at all: feet (10, 11), hands (22, 23). Bones not fully observed keep the prior's proportions
  and scale with the observed ones (d_b -> 0, only g moves them); a combination is split in the
  prior's proportions.
The T frames of a held pose average: the skeleton term equals the same term on the confidence-weighted
mean keypoints (plus a constant), which is what the solver sees.

No SMPL mesh here, so the Chamfer term uses a body-surface proxy: one capsule (fixed radius,
`CAPSULE_RADII_M`) around each bone. Both directions: point -> nearest capsule surface (signed), and
points sampled on the capsules -> nearest cloud point. The solver's Jacobian is by forward
differences, evaluated as one batch through the vectorised FK.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from edge.body.fk import forward_kinematics
from edge.body.keypoints import coco17_from_body
from edge.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from edge.body.shape import MEAN_BODY, STD_BONE_LENGTHS_M, TEMPLATE_DIRECTIONS, BodyShape, ShapeError
from edge.body.skeleton import N_BONES, N_JOINTS, PARENTS

# Joints whose local rotation is fitted: everything that moves a COCO keypoint. Ankles, feet, wrists
# and hands only move unobserved bones, so they stay at the rest pose.
POSE_JOINTS: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19)
DIRECT_BONES: tuple[int, ...] = (4, 5, 7, 8, 18, 19, 20, 21)  # bone numbers (= child joint)
UNOBSERVED_BONES: tuple[int, ...] = (10, 11, 22, 23)

# Capsule radius per bone (bone b at entry b - 1), metres: a rough adult girth, not fitted.
CAPSULE_RADII_M: np.ndarray = np.array(
    [
        0.09, 0.09, 0.12,  # pelvis->hips, pelvis->Spine1
        0.075, 0.075, 0.12,  # thighs, Spine1->Spine2
        0.05, 0.05, 0.12,  # shanks, Spine2->Spine3
        0.04, 0.04, 0.05,  # feet, neck
        0.06, 0.06, 0.09,  # collars, head
        0.05, 0.05, 0.045, 0.045,  # shoulders, upper arms
        0.035, 0.035, 0.03, 0.03,  # forearms, hands
    ]
)  # fmt: skip
CAPSULE_RADII_M.setflags(write=False)


def _relative_spread(mean: BodyShape, std_m: np.ndarray) -> np.ndarray:
    """(23,) std / mean per bone; 1 for a zero-length bone (its length stays 0 under any scaling)."""
    lengths = mean.bone_lengths_m
    return np.where(lengths > 0, std_m / np.maximum(lengths, 1e-12), 1.0)


class ShapeFitError(ShapeError):
    """The shape fit cannot start: malformed input or too few confident keypoints."""


@dataclass(frozen=True)
class ShapeFitSettings:
    """Weights and solver limits; `DEFAULT_SHAPE_FIT_SETTINGS` is the documented default."""

    lambda_skel: float = 1.0  # on m^2 per keypoint (confidence-weighted)
    lambda_phi: float = 1e-3  # on rad^2: holds twists the keypoints cannot see
    lambda_beta: float = 1e-5  # on (d / s)^2; ~ (3 mm)^2, the noise of averaged T-pose keypoints
    lambda_cd: float = 15.0  # on m^2 (mean squared Chamfer distance), the paper's weight
    prior: BodyShape = MEAN_BODY
    prior_rel_std: np.ndarray = field(default_factory=lambda: _relative_spread(MEAN_BODY, STD_BONE_LENGTHS_M))
    max_nfev: int = 60
    surface_samples_per_bone: int = 48  # Chamfer: points sampled on each capsule
    min_keypoints: int = 6  # keypoints with any confidence needed to place the body at all

    def __post_init__(self) -> None:
        for name in ("lambda_skel", "lambda_phi", "lambda_beta", "lambda_cd"):
            if getattr(self, name) < 0:
                raise ShapeFitError(f"ShapeFitSettings.{name} = {getattr(self, name)}, expected >= 0")
        if np.shape(self.prior_rel_std) != (N_BONES,) or np.any(np.asarray(self.prior_rel_std) <= 0):
            raise ShapeFitError(f"ShapeFitSettings.prior_rel_std must be ({N_BONES},) and > 0")


DEFAULT_SHAPE_FIT_SETTINGS = ShapeFitSettings()


@dataclass(frozen=True)
class ShapeFit:
    """The fitted body in the keypoints' (camera) frame; the root's rotation is `rot_camera_from_body`."""

    shape: BodyShape
    rot_local: np.ndarray  # (24, 3, 3), row 0 identity
    root_pos_m: np.ndarray  # (3,) pelvis in the camera frame
    rot_camera_from_body: np.ndarray  # (3, 3)
    keypoints_fit_m: np.ndarray  # (17, 3) model keypoints, camera frame
    residual_m: float  # RMS keypoint distance over all frames, confidence-weighted
    iterations: int  # residual evaluations of the solver
    fit_time_s: float


def _kabsch(model: np.ndarray, observed: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted rotation R and scale s minimising sum w ||s R (model - cm) - (observed - co)||^2."""
    w = weight / weight.sum()
    cm = w @ model
    co = w @ observed
    a, b = model - cm, observed - co
    u, sing, vt = np.linalg.svd((b * w[:, None]).T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, 1.0, d]) @ vt
    scale = float((sing * np.array([1.0, 1.0, d])).sum() / (w @ np.sum(a * a, axis=1)))
    return rot, scale


def _perpendicular_frames() -> np.ndarray:
    """(23, 2, 3) two unit vectors perpendicular to each rest bone direction."""
    frames = np.zeros((N_BONES, 2, 3))
    for b, direction in enumerate(TEMPLATE_DIRECTIONS):
        helper = np.array([1.0, 0, 0]) if abs(direction[0]) < 0.9 else np.array([0, 1.0, 0])
        e1 = np.cross(direction, helper)
        e1 /= np.linalg.norm(e1)
        frames[b] = (e1, np.cross(direction, e1))
    return frames


def sample_proxy_surface(pos_m: np.ndarray, rng: np.random.Generator, n_points: int) -> np.ndarray:
    """(n_points, 3) points uniform over the side walls of the bones' capsules, for joints pos_m (24, 3).

    The surface the Chamfer term fits; used to make synthetic point clouds.
    """
    pos_m = np.asarray(pos_m, dtype=np.float64)
    a = pos_m[list(PARENTS[1:])]  # (23, 3)
    seg = pos_m[1:] - a
    length = np.linalg.norm(seg, axis=1)
    area = 2 * np.pi * CAPSULE_RADII_M * length
    bone = rng.choice(N_BONES, size=n_points, p=area / area.sum())
    axis = seg[bone] / np.maximum(length[bone], 1e-12)[:, None]
    helper = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(axis, e1)
    theta = rng.uniform(0, 2 * np.pi, n_points)[:, None]
    u = rng.uniform(0, 1, n_points)[:, None]
    radial = np.cos(theta) * e1 + np.sin(theta) * e2
    return a[bone] + u * seg[bone] + CAPSULE_RADII_M[bone][:, None] * radial


class _Problem:
    """Parameter packing and batched residuals of one fit."""

    def __init__(
        self,
        kp_mean_m: np.ndarray,  # (17, 3)
        kp_weight: np.ndarray,  # (17,)
        points_m: np.ndarray | None,  # (P, 3)
        settings: ShapeFitSettings,
        rot0: np.ndarray,  # (3, 3) initial camera-from-body
    ) -> None:
        self.kp_mean_m = kp_mean_m
        self.kp_weight = kp_weight
        self.settings = settings
        self.rot0 = rot0
        self.n_pose = 3 * len(POSE_JOINTS)
        self.n = 1 + N_BONES + self.n_pose + 6  # g, d (23), Phi, omega (3), t (3)
        self.prior_len = settings.prior.bone_lengths_m
        self.rel_std = np.asarray(settings.prior_rel_std, dtype=np.float64)
        self.points_m = points_m
        if points_m is not None:
            self.tree = cKDTree(points_m)
            k = settings.surface_samples_per_bone
            n_u = max(2, int(np.sqrt(k / 2)))
            n_theta = max(3, k // n_u)
            u, theta = np.meshgrid((np.arange(n_u) + 0.5) / n_u, 2 * np.pi * np.arange(n_theta) / n_theta)
            self.surf_u = u.ravel()  # (K,)
            self.surf_cs = np.stack([np.cos(theta.ravel()), np.sin(theta.ravel())], axis=1)  # (K, 2)
            self.perp = _perpendicular_frames()

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(B, n) -> lengths (B, 23), rot_local (B, 24, 3, 3), root (B, 3), d (B, 23)."""
        g, d = x[:, :1], x[:, 1 : 1 + N_BONES]
        lengths = self.prior_len * np.exp(g + d)
        i = 1 + N_BONES
        phi = x[:, i : i + self.n_pose].reshape(-1, len(POSE_JOINTS), 3)
        omega, t = x[:, i + self.n_pose : i + self.n_pose + 3], x[:, i + self.n_pose + 3 :]
        rot_local = np.tile(np.eye(3), (x.shape[0], N_JOINTS, 1, 1))
        rot_local[:, list(POSE_JOINTS)] = axis_angle_to_matrix(phi)
        rot_local[:, 0] = axis_angle_to_matrix(omega) @ self.rot0
        return lengths, rot_local, t, d

    def body(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(B, n) -> joints (B, 24, 3) and their rotations (B, 24, 3, 3), camera frame; lengths, d (B, 23)."""
        lengths, rot_local, t, d = self.unpack(x)
        offsets = np.zeros((x.shape[0], N_JOINTS, 3))
        offsets[:, 1:] = TEMPLATE_DIRECTIONS * lengths[:, :, None]
        pos, rot_world = forward_kinematics(rot_local, offsets, t)
        return pos, rot_world, lengths, d

    def residuals(self, x: np.ndarray, capsule_of_point: np.ndarray | None = None) -> np.ndarray:
        """(B, n) parameter vectors -> (B, m) residuals (see `chamfer_residuals` for `capsule_of_point`)."""
        s = self.settings
        pos, rot_world, _, d = self.body(x)
        kp = coco17_from_body(pos, rot_world)  # (B, 17, 3)
        w = np.sqrt(s.lambda_skel * self.kp_weight)[None, :, None]
        parts = [(w * (kp - self.kp_mean_m)).reshape(x.shape[0], -1)]
        i = 1 + N_BONES
        parts.append(np.sqrt(s.lambda_phi) * x[:, i : i + self.n_pose])
        parts.append(np.sqrt(s.lambda_beta) * d / self.rel_std)
        if self.points_m is not None:
            parts.append(self.chamfer_residuals(pos, rot_world, capsule_of_point))
        return np.concatenate(parts, axis=1)

    def nearest_capsule(self, x: np.ndarray) -> np.ndarray:
        """(P,) index of the capsule whose surface is nearest each cloud point, for one parameter vector."""
        pos, _, _, _ = self.body(x[None])
        return np.argmin(self._capsule_distances(pos, self.points_m[None, :, None, :])[0], axis=1)

    @staticmethod
    def _capsule_distances(
        pos: np.ndarray, points: np.ndarray, bones: np.ndarray | None = None
    ) -> np.ndarray:
        """Signed distance of points (B|1, P, C|1, 3) to capsule surfaces; bones (P,) picks one per point."""
        parents = np.array(PARENTS[1:])
        if bones is None:
            a, b, radius = pos[:, None, parents], pos[:, None, 1:], CAPSULE_RADII_M  # (B, 1, 23, 3)
        else:
            a, b, radius = (
                pos[:, parents[bones]][:, :, None],
                pos[:, bones + 1][:, :, None],
                CAPSULE_RADII_M[bones][:, None],
            )
        seg = b - a
        rel = points - a
        u = np.clip(np.sum(rel * seg, axis=-1) / np.maximum(np.sum(seg * seg, axis=-1), 1e-12), 0.0, 1.0)
        return np.linalg.norm(rel - u[..., None] * seg, axis=-1) - radius

    def chamfer_residuals(
        self, pos: np.ndarray, rot_world: np.ndarray, capsule_of_point: np.ndarray | None
    ) -> np.ndarray:
        """Both Chamfer directions as residuals. `capsule_of_point` (P,) fixes each point's capsule (the
        Jacobian's small steps do not change it, and it saves a factor 23); None searches all."""
        s = self.settings
        parents = list(PARENTS[1:])
        a = pos[:, parents]  # (B, 23, 3) bone starts
        seg = pos[:, 1:] - a  # (B, 23, 3)
        # Cloud -> proxy: signed distance to the nearest capsule surface.
        points = self.points_m[None, :, None, :]  # (1, P, 1, 3)
        dist = self._capsule_distances(pos, points, capsule_of_point)  # (B, P, 23 or 1)
        to_surface = dist.min(axis=2) * np.sqrt(s.lambda_cd / len(self.points_m))  # (B, P)
        # Proxy -> cloud: capsule sample points, perpendicular frames carried by the parent's rotation.
        perp_world = np.einsum("bkij,kmj->bkmi", rot_world[:, parents], self.perp)  # (B, 23, 2, 3)
        radial = np.einsum("qm,bkmi->bkqi", self.surf_cs, perp_world)  # (B, 23, K, 3)
        surf = (
            a[:, :, None]
            + self.surf_u[None, None, :, None] * seg[:, :, None]
            + CAPSULE_RADII_M[None, :, None, None] * radial
        ).reshape(pos.shape[0], -1, 3)  # (B, 23 K, 3)
        _, nearest = self.tree.query(surf.reshape(-1, 3))
        gap = np.linalg.norm(surf - self.points_m[nearest].reshape(surf.shape), axis=-1)  # (B, 23 K)
        return np.concatenate([to_surface, gap * np.sqrt(s.lambda_cd / surf.shape[1])], axis=1)


def fit_shape_tpose(
    keypoints_m: np.ndarray,
    conf: np.ndarray,
    points_m: np.ndarray | None = None,
    settings: ShapeFitSettings = DEFAULT_SHAPE_FIT_SETTINGS,
) -> ShapeFit:
    """Fit bone lengths, a near-T-pose and the camera-from-body transform to a held T-pose.

    keypoints_m (T, 17, 3): lifted COCO-17 keypoints in the camera frame (edge.perception.lifting p_C);
    conf (T, 17) in [0, 1]; points_m (P, 3): the subject's point cloud in the same frame, or None.
    """
    t_start = time.perf_counter()
    keypoints_m = np.asarray(keypoints_m, dtype=np.float64)
    conf = np.asarray(conf, dtype=np.float64)
    if keypoints_m.ndim != 3 or keypoints_m.shape[1:] != (17, 3):
        raise ShapeFitError(f"keypoints_m has shape {keypoints_m.shape}, expected (T, 17, 3)")
    if conf.shape != keypoints_m.shape[:2]:
        raise ShapeFitError(f"conf has shape {conf.shape}, expected {keypoints_m.shape[:2]}")
    conf = np.where(np.isfinite(keypoints_m).all(axis=-1), np.clip(conf, 0.0, 1.0), 0.0)
    if points_m is not None:
        points_m = np.asarray(points_m, dtype=np.float64)
        if points_m.ndim != 2 or points_m.shape[1] != 3 or len(points_m) == 0:
            raise ShapeFitError(f"points_m has shape {points_m.shape}, expected (P, 3) with P > 0")

    n_frames = keypoints_m.shape[0]
    conf_sum = conf.sum(axis=0)  # (17,)
    kp_filled = np.where(conf[..., None] > 0, keypoints_m, 0.0)
    kp_mean_m = (conf[..., None] * kp_filled).sum(axis=0) / np.maximum(conf_sum, 1e-12)[:, None]  # (17, 3)
    kp_weight = conf_sum / n_frames  # (17,)

    usable = kp_weight > 0
    if usable.sum() < settings.min_keypoints:
        raise ShapeFitError(
            f"only {int(usable.sum())} keypoints have any confidence; "
            f"the T-pose fit needs {settings.min_keypoints}"
        )

    # Initial guess: the prior body in its rest pose, aligned to the keypoints (rotation + size).
    rest = np.zeros((1, N_JOINTS, 3, 3)) + np.eye(3)
    pos0, rot0_world = forward_kinematics(rest, settings.prior)
    model_kp = coco17_from_body(pos0, rot0_world)[0]  # (17, 3)
    rot0, scale0 = _kabsch(model_kp[usable], kp_mean_m[usable], kp_weight[usable])
    w = kp_weight[usable] / kp_weight[usable].sum()
    t0 = w @ kp_mean_m[usable] - scale0 * rot0 @ (w @ model_kp[usable])
    problem = _Problem(kp_mean_m, kp_weight, points_m, settings, rot0)
    x0 = np.zeros(problem.n)
    x0[0] = np.log(max(scale0, 1e-3))
    x0[-3:] = t0

    # Forward-difference step for every parameter: log-lengths, rad and m are all O(0.01-1) here, and
    # 1e-6 sits near sqrt(float64 eps) times that, where truncation and rounding errors balance.
    step = 1e-6

    def fun(x: np.ndarray) -> np.ndarray:
        return problem.residuals(x[None])[0]

    def jac(x: np.ndarray) -> np.ndarray:
        capsules = problem.nearest_capsule(x) if points_m is not None else None
        xs = np.tile(x, (problem.n + 1, 1))
        xs[np.arange(1, problem.n + 1), np.arange(problem.n)] += step
        f = problem.residuals(xs, capsules)  # (n + 1, m): row 0 unperturbed, row k + 1 steps parameter k
        return ((f[1:] - f[0]) / step).T

    result = least_squares(fun, x0, jac=jac, method="lm", x_scale="jac", max_nfev=settings.max_nfev)
    x = result.x
    pos, rot_world, lengths, _ = problem.body(x[None])
    _, rot_local, root, _ = problem.unpack(x[None])
    kp_fit = coco17_from_body(pos, rot_world)[0]
    err2 = np.sum((keypoints_m - kp_fit) ** 2, axis=-1)  # (T, 17)
    residual = float(np.sqrt(np.sum(conf * np.where(conf > 0, err2, 0.0)) / max(conf.sum(), 1e-12)))
    rot_cam = rot_local[0, 0].copy()
    body_local = rot_local[0].copy()
    body_local[0] = np.eye(3)
    return ShapeFit(
        shape=BodyShape(lengths[0]),
        rot_local=body_local,
        root_pos_m=root[0],
        rot_camera_from_body=rot_cam,
        keypoints_fit_m=kp_fit,
        residual_m=residual,
        iterations=int(result.nfev),
        fit_time_s=time.perf_counter() - t_start,
    )


def pose_angles_deg(fit: ShapeFit) -> np.ndarray:
    """(24,) angle of each fitted local rotation from the T-pose, degrees (a check that the pose was held)."""
    return np.degrees(np.linalg.norm(matrix_to_axis_angle(fit.rot_local), axis=-1))
