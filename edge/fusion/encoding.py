"""The fusion network's input and output encoding, defined once (training, export metadata and runtime).

Pure numpy, vectorised over any leading dims (`...` below: a frame, a sequence (T,), a batch (B, T)).
Paper: "Stereo-Inertial Poser", Sec. III-C; TransPose for the IMU normalisation. Version 2: everything the
pose needs is expressed in the body frame that the pelvis pod gives (heading-free, metric), and the pose
solved by geometry (edge.body.ik) is an input, which the network corrects (models/README.md has the
measurements behind this: the paper's per-frame min-max keypoints in the camera frame left the pose to the
IMUs at our data size).

Input x (..., N_INPUT), float32, blocks in this order (`X_SLICES`):

- `imu_rot`       5 x 6D   bone orientations of the five non-pelvis pods relative to the pelvis,
                           R_root^T R_i (IMU_SITE_ORDER[1:]); 6D = first two matrix columns (Zhou et al.)
- `imu_up`        3        the world's up (+Y) in the pelvis frame: the pelvis's tilt
- `imu_acc`       6 x 3    accelerations in the pelvis frame / ACC_SCALE_MPS2: the pelvis's own
                           R_root^T a_root, the others relative to it, R_root^T (a_i - a_root) (TransPose)
- `cam_root`      6D       the pelvis orientation in the CAMERA frame, R_camera_from_root (for T and dT)
- `root_meas`     3 + 1    the root from the lifted hips and the pelvis pod (edge.body.keypoints.
                           root_from_hips_m), camera frame, (T - T_CENTRE_M) / T_HALF_RANGE_M, then its
                           confidence (the mean trunk keypoint confidence; 0 and 0 without both hips)
- `kp`            17 x 3   the root-relative keypoints p_R in the pelvis frame, R_camera_from_root^T p_R,
                           metres (0 where unseen)
- `kp_conf`       17       their confidences (0 = not seen)
- `ik`            23 x 6D  the local rotations of joints 1..23 solved by edge.body.ik.keypoint_ik from
                           p_R, the pods and the bone lengths (where the camera does not see a chain, the
                           pods-only fallback of that module)
- `ik_seen`       23       1 where the keypoints shaped that joint's IK rotation, else 0
- `shape`         23       bone lengths / MEAN_BODY bone lengths - 1 (zeros = the mean body; SHAPE_SCALE_M)

Output y (..., N_OUTPUT) (`Y_SLICES`), what the network predicts:

- `rot6d`         23 x 6D  local rotations of joints 1..23 (joint 0 is NOT predicted: the root orientation is
                           the pelvis IMU's, R_camera_from_root, given to `decode`)
- `root_pos`      3        T, the root (pelvis joint) in the camera frame: (T_m - T_CENTRE_M) / T_HALF_RANGE_M
- `root_vel`      3        dT per second in the camera frame: dT_mps / VEL_SCALE_MPS
- `contact_logit` 2        foot contact (left, right) logits; `decode` applies the sigmoid

Camera frame = the OpenCV left camera (x right, y down, z forward; edge.synth.stereo).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.body.ik import POD_CHAIN_MIN_CONF, keypoint_ik
from edge.body.keypoints import root_from_hips_m
from edge.body.rotations import matrix_to_6d, sixd_to_matrix
from edge.body.shape import MEAN_BODY, BodyShape
from edge.body.skeleton import COCO_TRUNK9, IMU_SITE_ORDER, N_BONES, N_JOINTS
from edge.fusion import FusionError

ENCODING_VERSION = 2
"""Bump when any constant or block below changes meaning: stored in checkpoints and NAME.json."""

ACC_SCALE_MPS2 = 30.0
"""Accelerations are divided by this (TransPose's acc_scale)."""

# The fixed camera-frame box that scales T into about [-1, 1] (metres, OpenCV axes). The synthesised camera
# stands 2-6 m from the subject's mean pelvis at 1-1.5 m height (edge.synth.stereo.CameraPlacement), the
# subjects walk a few metres, and the OAK-D sees +-0.73 z sideways: x +-5 m, y (down) +-3 m, z 0-12 m.
P_C_LO_M = np.array([-5.0, -3.0, 0.0])
P_C_HI_M = np.array([5.0, 3.0, 12.0])
T_CENTRE_M = 0.5 * (P_C_LO_M + P_C_HI_M)
T_HALF_RANGE_M = 0.5 * (P_C_HI_M - P_C_LO_M)
VEL_SCALE_MPS = 2.0  # dT per second is scaled by a walking speed

# Shape = bone lengths / MEAN_BODY lengths - 1, i.e. (l - mean) / mean; the two collar bones have mean
# length 0 (the mocap puts the collar joints on the neck), so their divisor is floored at 5 cm.
SHAPE_SCALE_M = np.maximum(MEAN_BODY.bone_lengths_m, 0.05)

N_IMU = len(IMU_SITE_ORDER)  # 6, pelvis first
N_KP = 17
PELVIS = IMU_SITE_ORDER.index("pelvis")
TRUNK = list(COCO_TRUNK9)
_UP_WORLD = np.array([0.0, 1.0, 0.0])


def _build_slices(blocks: list[tuple[str, int]]) -> tuple[dict[str, slice], int]:
    slices, start = {}, 0
    for name, width in blocks:
        slices[name] = slice(start, start + width)
        start += width
    return slices, start


X_SLICES, N_INPUT = _build_slices(
    [
        ("imu_rot", (N_IMU - 1) * 6),
        ("imu_up", 3),
        ("imu_acc", N_IMU * 3),
        ("cam_root", 6),
        ("root_meas", 4),
        ("kp", N_KP * 3),
        ("kp_conf", N_KP),
        ("ik", (N_JOINTS - 1) * 6),
        ("ik_seen", N_JOINTS - 1),
        ("shape", N_BONES),
    ]
)
Y_SLICES, N_OUTPUT = _build_slices(
    [("rot6d", (N_JOINTS - 1) * 6), ("root_pos", 3), ("root_vel", 3), ("contact_logit", 2)]
)


def _broadcasts_to(shape: tuple[int, ...], lead: tuple[int, ...]) -> bool:
    """Whether leading dims `shape` broadcast to `lead` (fewer dims, each equal or 1)."""
    if len(shape) > len(lead):
        return False
    return all(a in (1, b) for a, b in zip(shape[::-1], lead[::-1], strict=False))


@dataclass(frozen=True)
class FrameInputs:
    """What the runtime has per frame; every field may carry the same leading dims (...).

    imu_rot_world_from_bone (..., 6, 3, 3): sensor orientation x calibrated mounting^T, IMU_SITE_ORDER.
    imu_acc_world_mps2 (..., 6, 3): gravity-free sensor accelerations, world.
    rot_camera_from_world (..., 3, 3): the camera alignment (p_cam = R p_world + t).
    p_c_m (..., 17, 3): lifted COCO-17 keypoints, camera frame; p_r_m (..., 17, 3): root-relative ones.
    conf (..., 17): keypoint confidence, 0 = not seen. bone_lengths_m (..., 23): the body shape.
    """

    imu_rot_world_from_bone: np.ndarray
    imu_acc_world_mps2: np.ndarray
    rot_camera_from_world: np.ndarray
    p_c_m: np.ndarray
    p_r_m: np.ndarray
    conf: np.ndarray
    bone_lengths_m: np.ndarray

    def leading_shape(self) -> tuple[int, ...]:
        """The leading dims, checked against every field's trailing shape."""
        lead = np.shape(self.imu_rot_world_from_bone)[:-3]
        expected = {
            "imu_rot_world_from_bone": (N_IMU, 3, 3),
            "imu_acc_world_mps2": (N_IMU, 3),
            "rot_camera_from_world": (3, 3),
            "p_c_m": (N_KP, 3),
            "p_r_m": (N_KP, 3),
            "conf": (N_KP,),
            "bone_lengths_m": (N_BONES,),
        }
        for name, tail in expected.items():
            shape = np.shape(getattr(self, name))
            # Broadcastable leading dims are fine (e.g. one camera pose or one shape for a whole sequence).
            own_lead = shape[: len(shape) - len(tail)]
            if shape[len(shape) - len(tail) :] != tail or not _broadcasts_to(own_lead, lead):
                raise FusionError(f"{name} has shape {shape}, expected {lead + tail} (leading dims {lead})")
        return lead


@dataclass(frozen=True)
class FrameOutputs:
    """The decoded network output (leading dims ... as y's)."""

    rot_local: np.ndarray  # (..., 24, 3, 3); joint 0 = R_camera_from_root (from the pelvis IMU)
    root_pos_camera_m: np.ndarray  # (..., 3) T
    root_vel_camera_mps: np.ndarray  # (..., 3) dT per second
    contact_prob: np.ndarray  # (..., 2) left, right


def imu_rot_world_from_bone(
    rot_world_from_sensor: np.ndarray, rot_bone_from_sensor: np.ndarray
) -> np.ndarray:
    """Sensor orientations (..., 6, 3, 3) x calibrated mounting^T (6, 3, 3) -> bone ones (..., 6, 3, 3)."""
    return np.asarray(rot_world_from_sensor) @ np.swapaxes(np.asarray(rot_bone_from_sensor), -1, -2)


def root_rotation_camera(inputs: FrameInputs) -> np.ndarray:
    """(..., 3, 3) R_camera_from_root from the pelvis IMU: the root orientation `decode` puts at joint 0."""
    return np.asarray(inputs.rot_camera_from_world) @ np.asarray(inputs.imu_rot_world_from_bone)[..., 0, :, :]


def root_measurement(
    p_c_m: np.ndarray, conf: np.ndarray, rot_camera_from_pelvis: np.ndarray, shape: BodyShape
) -> tuple[np.ndarray, np.ndarray]:
    """The camera's root position (..., 3) and its confidence (...,): the root from the lifted hips and the
    pelvis pod's orientation (edge.body.keypoints.root_from_hips_m), confidence = the mean trunk keypoint
    confidence; 0 (no measurement: a camera dropout) without both hips. The network's `root_meas` input
    and the tracker's position measurement (edge.fusion.step)."""
    root_m, valid = root_from_hips_m(p_c_m, conf, rot_camera_from_pelvis, shape)
    conf_mean = np.mean(np.asarray(conf, dtype=np.float64)[..., TRUNK], axis=-1)
    return root_m, np.where(valid, conf_mean, 0.0)


_MEAN_BONES_M = MEAN_BODY.bone_lengths_m


def _with_lead(value: np.ndarray, lead: tuple[int, ...], tail: tuple[int, ...]) -> np.ndarray:
    """`value` as float64 with the leading dims `lead` (broadcast only when it has fewer)."""
    arr = np.asarray(value, np.float64)
    return arr if arr.shape == lead + tail else np.broadcast_to(arr, lead + tail)


def encode(inputs: FrameInputs, use_shape: bool = True) -> np.ndarray:
    """FrameInputs with leading dims (...) -> x (..., N_INPUT) float32 (blocks in the module docstring).

    `use_shape` False: the mean body everywhere (the shape block, the IK's and the root's bone lengths):
    the no_shape ablation knows nothing of the subject's shape."""
    lead = inputs.leading_shape()
    rot = _with_lead(inputs.imu_rot_world_from_bone, lead, (N_IMU, 3, 3))
    acc = _with_lead(inputs.imu_acc_world_mps2, lead, (N_IMU, 3))
    rot_cw = _with_lead(inputs.rot_camera_from_world, lead, (3, 3))
    p_c = _with_lead(inputs.p_c_m, lead, (N_KP, 3))
    p_r = _with_lead(inputs.p_r_m, lead, (N_KP, 3))
    conf = _with_lead(inputs.conf, lead, (N_KP,))
    bones = np.asarray(inputs.bone_lengths_m, np.float64)
    if use_shape and bones.ndim > 1 and not np.all(bones == bones.reshape(-1, N_BONES)[0]):
        raise FusionError("encode takes one body shape per call (bone_lengths_m varies over the frames)")
    shape = BodyShape(bones.reshape(-1, N_BONES)[0]) if use_shape else MEAN_BODY

    rot_root = rot[..., PELVIS, :, :]  # (..., 3, 3) world_from_root
    rot_root_t = np.swapaxes(rot_root, -1, -2)
    rel = rot_root_t[..., None, :, :] @ rot[..., 1:, :, :]  # (..., 5, 3, 3)
    imu_rot = matrix_to_6d(rel).reshape(lead + (-1,))  # (..., 30)
    imu_up = rot_root_t @ _UP_WORLD  # (..., 3)
    acc_rel = acc - acc[..., :1, :]
    acc_rel[..., 0, :] = acc[..., 0, :]  # (..., 6, 3): the pelvis's own, the others relative to it
    imu_acc = (rot_root_t[..., None, :, :] @ acc_rel[..., None])[..., 0] / ACC_SCALE_MPS2  # about [-1, 1]

    rot_cam_root = rot_cw @ rot_root  # (..., 3, 3)
    cam_root = matrix_to_6d(rot_cam_root)  # (..., 6)
    root_m, root_conf = root_measurement(p_c, conf, rot_cam_root, shape)
    root_u = np.where(root_conf[..., None] > 0, (root_m - T_CENTRE_M) / T_HALF_RANGE_M, 0.0)
    seen = (conf > 0)[..., None]
    kp = np.where(seen, p_r @ rot_cam_root, 0.0)  # rows: R_camera_from_root^T p_R
    rot_cam_bone = rot_cw[..., None, :, :] @ rot  # (..., 6, 3, 3)
    ik_local, ik_seen = keypoint_ik(p_r, conf, rot_cam_bone, shape)
    ik = matrix_to_6d(ik_local[..., 1:, :, :]).reshape(lead + (-1,))  # (..., 138)
    shape_in = (shape.bone_lengths_m - _MEAN_BONES_M) / SHAPE_SCALE_M if use_shape else np.zeros(N_BONES)
    x = np.concatenate(
        [
            imu_rot,
            imu_up,
            imu_acc.reshape(lead + (-1,)),
            cam_root,
            root_u,
            root_conf[..., None],
            kp.reshape(lead + (-1,)),
            conf,
            ik,
            ik_seen[..., 1:],
            np.broadcast_to(shape_in, lead + (N_BONES,)),
        ],
        axis=-1,
        dtype=np.float32,
    )
    assert x.shape[-1] == N_INPUT
    return x


def targets(
    rot_local: np.ndarray,
    root_pos_m: np.ndarray,
    contact: np.ndarray,
    rot_camera_from_world: np.ndarray,
    t_camera_from_world_m: np.ndarray,
    fps: float,
) -> np.ndarray:
    """Training targets y (..., T, N_OUTPUT) float32 from the npz truth of a sequence (time axis -2 / -4).

    rot_local (..., T, 24, 3, 3) true local rotations; root_pos_m (..., T, 3) world; contact (..., T, 2);
    rot_camera_from_world (..., 3, 3), t_camera_from_world_m (..., 3) the camera pose. dT is the backward
    difference (T_t - T_{t-1}) * fps (frame 0 repeats frame 1), as the paper's cycle loss defines it.
    The contact target is 0/1 in the logit slot (a BCE-with-logits target).
    """
    rot_local = np.asarray(rot_local, np.float64)
    if rot_local.shape[-3:] != (N_JOINTS, 3, 3) or rot_local.ndim < 4:
        raise FusionError(f"rot_local has shape {rot_local.shape}, expected (..., T, {N_JOINTS}, 3, 3)")
    rot_cw = np.asarray(rot_camera_from_world, np.float64)[..., None, :, :]  # (..., 1, 3, 3)
    t_cw = np.asarray(t_camera_from_world_m, np.float64)[..., None, :]  # (..., 1, 3)
    root_cam_m = (rot_cw @ np.asarray(root_pos_m, np.float64)[..., None])[..., 0] + t_cw  # (..., T, 3)
    n_frames = root_cam_m.shape[-2]
    vel_mps = np.zeros_like(root_cam_m)
    if n_frames > 1:
        vel_mps[..., 1:, :] = np.diff(root_cam_m, axis=-2) * fps
        vel_mps[..., 0, :] = vel_mps[..., 1, :]
    lead = rot_local.shape[:-3]
    y = np.concatenate(
        [
            matrix_to_6d(rot_local[..., 1:, :, :]).reshape(lead + (-1,)),
            (root_cam_m - T_CENTRE_M) / T_HALF_RANGE_M,
            vel_mps / VEL_SCALE_MPS,
            np.asarray(contact, np.float64),
        ],
        axis=-1,
    )
    assert y.shape[-1] == N_OUTPUT
    return y.astype(np.float32)


def decode(y: np.ndarray, rot_camera_from_root: np.ndarray | None = None) -> FrameOutputs:
    """y (..., N_OUTPUT) -> FrameOutputs; joint 0's rotation is `rot_camera_from_root` (..., 3, 3), else I."""
    y = np.asarray(y, np.float64)
    if y.shape[-1] != N_OUTPUT:
        raise FusionError(f"y has shape {y.shape}, expected (..., {N_OUTPUT})")
    lead = y.shape[:-1]
    rot_local = np.empty(lead + (N_JOINTS, 3, 3))
    rot_local[..., 1:, :, :] = sixd_to_matrix(y[..., Y_SLICES["rot6d"]].reshape(lead + (N_JOINTS - 1, 6)))
    rot_local[..., 0, :, :] = np.eye(3) if rot_camera_from_root is None else rot_camera_from_root
    logits = y[..., Y_SLICES["contact_logit"]]
    return FrameOutputs(
        rot_local=rot_local,
        root_pos_camera_m=T_CENTRE_M + T_HALF_RANGE_M * y[..., Y_SLICES["root_pos"]],
        root_vel_camera_mps=VEL_SCALE_MPS * y[..., Y_SLICES["root_vel"]],
        contact_prob=1.0 / (1.0 + np.exp(-logits)),
    )


def encoding_constants() -> dict[str, object]:
    """Everything above as JSON, for checkpoints and the exported NAME.json."""
    return {
        "encoding_version": ENCODING_VERSION,
        "acc_scale_mps2": ACC_SCALE_MPS2,
        "p_c_lo_m": P_C_LO_M.tolist(),
        "p_c_hi_m": P_C_HI_M.tolist(),
        "t_centre_m": T_CENTRE_M.tolist(),
        "t_half_range_m": T_HALF_RANGE_M.tolist(),
        "vel_scale_mps": VEL_SCALE_MPS,
        "mean_bone_lengths_m": MEAN_BODY.bone_lengths_m.tolist(),
        "shape_scale_m": SHAPE_SCALE_M.tolist(),
        "imu_site_order": list(IMU_SITE_ORDER),
        "trunk_keypoints": list(COCO_TRUNK9),
        "ik_pod_chain_min_conf": POD_CHAIN_MIN_CONF,
        "n_input": N_INPUT,
        "n_output": N_OUTPUT,
        "x_slices": {k: [s.start, s.stop] for k, s in X_SLICES.items()},
        "y_slices": {k: [s.start, s.stop] for k, s in Y_SLICES.items()},
    }
