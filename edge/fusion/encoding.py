"""The fusion network's input and output encoding, defined once (training, export metadata and runtime).

Pure numpy, vectorised over any leading dims (`...` below: a frame, a sequence (T,), a batch (B, T)).
Paper: "Stereo-Inertial Poser", Sec. III-C; TransPose for the IMU normalisation.

Input x (..., N_INPUT), float32, blocks in this order (`X_SLICES`):

- `imu_rot`       5 x 6D   bone orientations of the five non-pelvis pods relative to the pelvis,
                           R_root^T R_i (IMU_SITE_ORDER[1:]); 6D = first two matrix columns (Zhou et al.)
- `imu_root_cam`  6D       the pelvis orientation in the CAMERA frame, R_camera_from_world R_root
- `imu_acc`       6 x 3 x 8  PE of the accelerations in the pelvis frame / ACC_SCALE_MPS2, mapped from
                           [-1, 1] to [0, 1]: the pelvis's own R_root^T a_root, the others relative to it,
                           R_root^T (a_i - a_root) (TransPose's normalisation)
- `trunk`         9 x (3 x 8 + 1)  TransNet's input: COCO_TRUNK9 keypoints of p_C scaled to [0, 1] by the
                           fixed camera-frame box P_C_LO_M..P_C_HI_M, PE, then the confidence
- `kp`            17 x (3 x 8 + 1) KENet's input: root-relative p_R normalised per frame and per axis to
                           [0, 1] by the min and max over the seen keypoints, PE, then the confidence
- `shape`         23       bone lengths / MEAN_BODY bone lengths - 1 (zeros = the mean body; SHAPE_SCALE_M)

PE (NeRF, width PE_WIDTH = 4): u in [0, 1] -> [sin(2^k pi u) for k < 4] + [cos(2^k pi u) for k < 4]. A
keypoint with confidence 0 has all its PE values 0 (not the PE of a meaningless 0 m), so "not seen" is one
unambiguous input. u outside [0, 1] is not clipped: the k = 0 pair is unique on [-0.5, 1.5), so a subject
up to half a box beyond the box still encodes unambiguously.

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

from edge.body.rotations import matrix_to_6d, sixd_to_matrix
from edge.body.shape import MEAN_BODY
from edge.body.skeleton import COCO_TRUNK9, IMU_SITE_ORDER, N_BONES, N_JOINTS
from edge.fusion import FusionError

ENCODING_VERSION = 1
"""Bump when any constant or block below changes meaning: stored in checkpoints and NAME.json."""

ACC_SCALE_MPS2 = 30.0
"""Accelerations are divided by this (TransPose's acc_scale)."""
PE_WIDTH = 4
"""NeRF positional-encoding frequencies 2^0..2^3: 2 * PE_WIDTH values per scalar."""
PE_VALUES = 2 * PE_WIDTH

# The fixed camera-frame box that scales p_C into [0, 1] (metres, OpenCV axes). The synthesised camera stands
# 2-6 m from the subject's mean pelvis at 1-1.5 m height (edge.synth.stereo.CameraPlacement), the subjects
# walk a few metres, and the OAK-D sees +-0.73 z sideways: x +-5 m, y (down) +-3 m, z 0-12 m hold them all.
P_C_LO_M = np.array([-5.0, -3.0, 0.0])
P_C_HI_M = np.array([5.0, 3.0, 12.0])
# The output T is scaled into about [-1, 1] by the same box; dT per second by a walking speed.
T_CENTRE_M = 0.5 * (P_C_LO_M + P_C_HI_M)
T_HALF_RANGE_M = 0.5 * (P_C_HI_M - P_C_LO_M)
VEL_SCALE_MPS = 2.0

# Shape = bone lengths / MEAN_BODY lengths - 1, i.e. (l - mean) / mean; the two collar bones have mean
# length 0 (the mocap puts the collar joints on the neck), so their divisor is floored at 5 cm.
SHAPE_SCALE_M = np.maximum(MEAN_BODY.bone_lengths_m, 0.05)

N_IMU = len(IMU_SITE_ORDER)  # 6, pelvis first
N_KP = 17
N_TRUNK = len(COCO_TRUNK9)
_MIN_SPAN_M = 1e-3  # per-axis span below which p_R normalisation maps the axis to 0.5


def _build_slices(blocks: list[tuple[str, int]]) -> tuple[dict[str, slice], int]:
    slices, start = {}, 0
    for name, width in blocks:
        slices[name] = slice(start, start + width)
        start += width
    return slices, start


X_SLICES, N_INPUT = _build_slices(
    [
        ("imu_rot", (N_IMU - 1) * 6),
        ("imu_root_cam", 6),
        ("imu_acc", N_IMU * 3 * PE_VALUES),
        ("trunk", N_TRUNK * (3 * PE_VALUES + 1)),
        ("kp", N_KP * (3 * PE_VALUES + 1)),
        ("shape", N_BONES),
    ]
)
# The trunk and kp blocks, adjacent in x: everything a camera frame alone gives (encode_keypoints).
KEYPOINT_SLICE = slice(X_SLICES["trunk"].start, X_SLICES["kp"].stop)
N_KEYPOINT_INPUTS = KEYPOINT_SLICE.stop - KEYPOINT_SLICE.start
Y_SLICES, N_OUTPUT = _build_slices(
    [("rot6d", (N_JOINTS - 1) * 6), ("root_pos", 3), ("root_vel", 3), ("contact_logit", 2)]
)


@dataclass(frozen=True)
class FrameInputs:
    """What the runtime has per frame; every field may carry the same leading dims (...).

    imu_rot_world_from_bone (..., 6, 3, 3): sensor orientation x calibrated mounting^T, IMU_SITE_ORDER.
    imu_acc_world_mps2 (..., 6, 3): gravity-free sensor accelerations, world.
    rot_camera_from_world (..., 3, 3): the camera alignment (p_cam = R p_world + t).
    p_c_m (..., 17, 3): lifted COCO-17 keypoints, camera frame; p_r_m (..., 17, 3): root-relative ones.
    conf (..., 17): keypoint confidence, 0 = not seen. bone_lengths_m (..., 23): the body shape.
    keypoint_inputs (..., N_KEYPOINT_INPUTS), optional: `encode_keypoints` of p_c_m, p_r_m and conf,
    already computed (the live pipeline encodes a camera frame on the camera's thread, as it arrives).
    """

    imu_rot_world_from_bone: np.ndarray
    imu_acc_world_mps2: np.ndarray
    rot_camera_from_world: np.ndarray
    p_c_m: np.ndarray
    p_r_m: np.ndarray
    conf: np.ndarray
    bone_lengths_m: np.ndarray
    keypoint_inputs: np.ndarray | None = None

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
        if self.keypoint_inputs is not None:
            expected["keypoint_inputs"] = (N_KEYPOINT_INPUTS,)
        for name, tail in expected.items():
            shape = np.shape(getattr(self, name))
            # Broadcastable leading dims are fine (e.g. one camera pose or one shape for a whole sequence).
            if shape[len(shape) - len(tail) :] != tail or len(shape) - len(tail) > len(lead):
                raise FusionError(f"{name} has shape {shape}, expected {lead + tail} (leading dims {lead})")
        return lead


@dataclass(frozen=True)
class FrameOutputs:
    """The decoded network output (leading dims ... as y's)."""

    rot_local: np.ndarray  # (..., 24, 3, 3); joint 0 = R_camera_from_root (from the pelvis IMU)
    root_pos_camera_m: np.ndarray  # (..., 3) T
    root_vel_camera_mps: np.ndarray  # (..., 3) dT per second
    contact_prob: np.ndarray  # (..., 2) left, right


_PE_FREQS = np.pi * 2.0 ** np.arange(PE_WIDTH)  # (4,)


def positional_encoding(u: np.ndarray) -> np.ndarray:
    """(..., D) values in about [0, 1] -> (..., D, 8): sin(2^k pi u) for k < 4, then cos(2^k pi u)."""
    arg = np.asarray(u, dtype=np.float64)[..., None] * _PE_FREQS  # (..., D, 4)
    return np.concatenate([np.sin(arg), np.cos(arg)], axis=-1)


def imu_rot_world_from_bone(
    rot_world_from_sensor: np.ndarray, rot_bone_from_sensor: np.ndarray
) -> np.ndarray:
    """Sensor orientations (..., 6, 3, 3) x calibrated mounting^T (6, 3, 3) -> bone ones (..., 6, 3, 3)."""
    return np.asarray(rot_world_from_sensor) @ np.swapaxes(np.asarray(rot_bone_from_sensor), -1, -2)


def root_rotation_camera(inputs: FrameInputs) -> np.ndarray:
    """(..., 3, 3) R_camera_from_root from the pelvis IMU: the root orientation `decode` puts at joint 0."""
    return np.asarray(inputs.rot_camera_from_world) @ np.asarray(inputs.imu_rot_world_from_bone)[..., 0, :, :]


def normalise_root_relative(p_r_m: np.ndarray, conf: np.ndarray) -> np.ndarray:
    """p_R (..., 17, 3) -> [0, 1] per frame and axis by the min and max over the seen keypoints (paper)."""
    seen = (conf > 0)[..., None]  # (..., 17, 1)
    lo = np.min(np.where(seen, p_r_m, np.inf), axis=-2, keepdims=True)  # (..., 1, 3)
    hi = np.max(np.where(seen, p_r_m, -np.inf), axis=-2, keepdims=True)
    any_seen = np.any(seen, axis=-2, keepdims=True)
    lo = np.where(any_seen, lo, 0.0)
    span = np.where(any_seen, hi - lo, 0.0)
    wide = span > _MIN_SPAN_M
    u = np.where(wide, (p_r_m - lo) / np.where(wide, span, 1.0), 0.5)
    return np.where(seen, u, 0.0)


_TRUNK = list(COCO_TRUNK9)
_MEAN_BONES_M = MEAN_BODY.bone_lengths_m


def _with_lead(value: np.ndarray, lead: tuple[int, ...], tail: tuple[int, ...]) -> np.ndarray:
    """`value` as float64 with the leading dims `lead` (broadcast only when it has fewer)."""
    arr = np.asarray(value, np.float64)
    return arr if arr.shape == lead + tail else np.broadcast_to(arr, lead + tail)


def encode_keypoints(p_c_m: np.ndarray, p_r_m: np.ndarray, conf: np.ndarray) -> np.ndarray:
    """The trunk and kp blocks of x (..., N_KEYPOINT_INPUTS) from one camera frame's p_C (..., 17, 3),
    p_R (..., 17, 3) and confidences (..., 17): per keypoint [PE (24), 0 if unseen] + [conf]."""
    p_c, p_r, conf = (
        np.asarray(p_c_m, np.float64),
        np.asarray(p_r_m, np.float64),
        np.asarray(conf, np.float64),
    )
    lead = np.broadcast_shapes(p_c.shape[:-2], p_r.shape[:-2], conf.shape[:-1])
    p_c, p_r = np.broadcast_to(p_c, lead + (N_KP, 3)), np.broadcast_to(p_r, lead + (N_KP, 3))
    conf = np.broadcast_to(conf, lead + (N_KP,))
    u_c = (p_c[..., _TRUNK, :] - P_C_LO_M) / (P_C_HI_M - P_C_LO_M)  # (..., 9, 3)
    u_r = normalise_root_relative(p_r, conf)  # (..., 17, 3)
    # One sin/cos call for all 26 keypoints; a keypoint with confidence 0 has PE 0.
    pe = positional_encoding(np.concatenate([u_c, u_r], -2))  # (..., 26, 3, 8)
    kp_conf = np.concatenate([conf[..., _TRUNK], conf], -1)  # (..., 26)
    pe = np.where((kp_conf > 0)[..., None, None], pe, 0.0).reshape(lead + (N_TRUNK + N_KP, 3 * PE_VALUES))
    return np.concatenate([pe, kp_conf[..., None]], -1).reshape(lead + (-1,))  # (..., 26 * 25)


def encode(inputs: FrameInputs, use_shape: bool = True) -> np.ndarray:
    """FrameInputs with leading dims (...) -> x (..., N_INPUT) float32 (blocks in the module docstring)."""
    lead = inputs.leading_shape()
    rot = _with_lead(inputs.imu_rot_world_from_bone, lead, (N_IMU, 3, 3))
    acc = _with_lead(inputs.imu_acc_world_mps2, lead, (N_IMU, 3))
    rot_cw = _with_lead(inputs.rot_camera_from_world, lead, (3, 3))

    rot_root = rot[..., 0, :, :]  # (..., 3, 3) world_from_root
    rot_root_t = np.swapaxes(rot_root, -1, -2)
    rel = rot_root_t[..., None, :, :] @ rot[..., 1:, :, :]  # (..., 5, 3, 3)
    imu_rot = matrix_to_6d(rel).reshape(lead + (-1,))  # (..., 30)
    imu_root_cam = matrix_to_6d(rot_cw @ rot_root)  # (..., 6)
    acc_rel = acc - acc[..., :1, :]
    acc_rel[..., 0, :] = acc[..., 0, :]  # (..., 6, 3): the pelvis's own, the others relative to it
    acc_root = (rot_root_t[..., None, :, :] @ acc_rel[..., None])[..., 0] / ACC_SCALE_MPS2  # about [-1, 1]
    imu_acc = positional_encoding(0.5 * (acc_root + 1.0)).reshape(lead + (-1,))  # (..., 144)

    if inputs.keypoint_inputs is not None:
        keypoints = _with_lead(inputs.keypoint_inputs, lead, (N_KEYPOINT_INPUTS,))
    else:
        keypoints = encode_keypoints(
            _with_lead(inputs.p_c_m, lead, (N_KP, 3)),
            _with_lead(inputs.p_r_m, lead, (N_KP, 3)),
            _with_lead(inputs.conf, lead, (N_KP,)),
        )  # (..., 650)
    if use_shape:
        bones = _with_lead(inputs.bone_lengths_m, lead, (N_BONES,))
        shape = (bones - _MEAN_BONES_M) / SHAPE_SCALE_M  # (..., 23)
    else:
        shape = np.zeros(lead + (N_BONES,))
    x = np.concatenate([imu_rot, imu_root_cam, imu_acc, keypoints, shape], axis=-1, dtype=np.float32)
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
        "pe_width": PE_WIDTH,
        "p_c_lo_m": P_C_LO_M.tolist(),
        "p_c_hi_m": P_C_HI_M.tolist(),
        "t_centre_m": T_CENTRE_M.tolist(),
        "t_half_range_m": T_HALF_RANGE_M.tolist(),
        "vel_scale_mps": VEL_SCALE_MPS,
        "mean_bone_lengths_m": MEAN_BODY.bone_lengths_m.tolist(),
        "shape_scale_m": SHAPE_SCALE_M.tolist(),
        "imu_site_order": list(IMU_SITE_ORDER),
        "trunk_keypoints": list(COCO_TRUNK9),
        "n_input": N_INPUT,
        "n_output": N_OUTPUT,
        "x_slices": {k: [s.start, s.stop] for k, s in X_SLICES.items()},
        "y_slices": {k: [s.start, s.stop] for k, s in Y_SLICES.items()},
    }
