"""The methods the harness judges: a `Method` protocol, a registry by name, and the model-free baselines.

A method sees only what the live system would have (`EvalInputs`: the synthesised IMU and stereo
keypoints, the subject's shape, the camera's calibrated pose, and the initial root state that a tracker
is started from) and returns a `Prediction`. Frames: every `Prediction.root_pos_m` is in the body
model's WORLD frame (Y up, metres), the frame of the ground truth; a camera-based method maps its
camera-frame estimate to the world through `EvalInputs.rot_camera_from_world` / `t_camera_from_world_m`
(the calibration's camera alignment). TE is unchanged by that rigid map, so this is the paper's TE "in
the camera/world frame".

Baselines that need no trained model:

- `camera_only`: root from the lifted hip keypoints alone: the midpoint of `left_hip`/`right_hip` of
  p_C plus the subject's constant hip-centre-to-pelvis offset (from `EvalInputs.shape`, turned by the
  heading the two hips give); frames where either hip has confidence 0 hold the last value. No pose.
  Even on ideal keypoints its TE is not 0 (about 2 cm on CMU): the offset (about 10 cm up and 4.5 cm
  back) turns with the pelvis's pitch, which two hip points cannot see (CMU pelvises pitch about 10 deg
  from the rest pose on average). Its roll they could see, but a 17-cm hip line under the Gaussian
  conditions' noise tilts it by tens of degrees, which costs more than it gains (see `camera_only_root`).
- `imu_dead_reckoning`: root by integrating the pelvis sensor's gravity-free world acceleration twice
  from the TRUE initial position and velocity. Nothing corrects it, so its error grows without bound
  (quadratically in the accelerometer bias): it shows why IMU-only translation drifts.
- `rest_pose`: every frame the T-pose, no root: the floor of the pose metrics that any method using
  the sensors must beat.
- `keypoint_ik`: the pose solved per frame from the root-relative keypoints, the pods' bone orientations
  and the subject's bone lengths alone (edge.body.ik, closed form, no training, no temporal state); root
  from the hips and the pelvis pod (edge.body.keypoints.root_from_hips_m); contact where its own foot
  joints move slower than the labeller's threshold. The geometric floor the trained fusion must beat.

Trained methods plug in with `register_method(method)` under their own name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from edge.body.keypoints import HIP_KEYPOINTS, hip_centre, hip_centre_to_pelvis_body_m, root_from_hips_m
from edge.body.shape import MEAN_BODY, BodyShape
from edge.body.skeleton import IMU_SITE_ORDER, N_JOINTS
from edge.errors import SiposeError

if TYPE_CHECKING:
    from edge.synth.imu import ImuSeq
    from edge.synth.stereo import StereoObs

NEEDS_IMU = "imu"
NEEDS_KEYPOINTS = "keypoints"
ALL_NEEDS = frozenset({NEEDS_IMU, NEEDS_KEYPOINTS})


class MethodError(SiposeError):
    """A method name is unknown or taken, or a method was given inputs it cannot use."""


@dataclass(frozen=True)
class EvalInputs:
    """What one evaluated sequence offers a method (T frames at `fps`)."""

    fps: float
    n_frames: int
    shape: BodyShape  # the subject's bone lengths (the harness gives the true ones)
    imu: ImuSeq | None  # six sites in IMU_SITE_ORDER, world = body-model world
    stereo: StereoObs | None  # lifted keypoints in the left-camera frame
    rot_camera_from_world: np.ndarray  # (3, 3)
    t_camera_from_world_m: np.ndarray  # (3,): p_camera = R p_world + t
    root_pos0_m: np.ndarray  # (3,) true root position at frame 0, world
    root_vel0_mps: np.ndarray  # (3,) true root velocity at frame 0, world
    floor_y_m: float | None = None  # the floor's world height (foot joints standing), as a calibration has it


@dataclass(frozen=True)
class Prediction:
    """A method's output; None for what it does not estimate."""

    rot_local: np.ndarray | None = None  # (T, 24, 3, 3) local joint rotations
    root_pos_m: np.ndarray | None = None  # (T, 3) world frame
    contact: np.ndarray | None = None  # (T, 2) bool, left / right foot


class Method(Protocol):
    """Anything with a name, the inputs it needs (`NEEDS_IMU`, `NEEDS_KEYPOINTS`) and a `run`."""

    name: str
    needs: frozenset[str]

    def run(self, inputs: EvalInputs) -> Prediction: ...


@dataclass(frozen=True)
class FunctionMethod:
    """A `Method` made from a plain function."""

    name: str
    needs: frozenset[str]
    fn: Callable[[EvalInputs], Prediction]
    doc: str = ""

    def run(self, inputs: EvalInputs) -> Prediction:
        return self.fn(inputs)


METHODS: dict[str, Method] = {}


def register_method(method: Method, replace: bool = False) -> Method:
    """Add `method` to `METHODS` under `method.name`; a taken name is an error unless `replace`."""
    unknown = set(method.needs) - ALL_NEEDS
    if unknown:
        raise MethodError(
            f"method {method.name!r} needs {sorted(unknown)}; expected a subset of {sorted(ALL_NEEDS)}"
        )
    if method.name in METHODS and not replace:
        raise MethodError(f"method name {method.name!r} is already registered")
    METHODS[method.name] = method
    return method


def get_method(name: str) -> Method:
    """The registered method called `name`."""
    try:
        return METHODS[name]
    except KeyError:
        raise MethodError(f"unknown method {name!r}; registered: {', '.join(sorted(METHODS))}") from None


def available(method: Method, inputs: EvalInputs) -> bool:
    """Whether `inputs` carry everything `method` needs."""
    return (NEEDS_IMU not in method.needs or inputs.imu is not None) and (
        NEEDS_KEYPOINTS not in method.needs or inputs.stereo is not None
    )


def hold_last_valid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(T, ...) values with each invalid row replaced by the last valid one before it.

    Rows before the first valid one take the first valid one; with no valid row at all, everything is NaN.
    """
    values = np.asarray(values, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if not valid.any():
        return np.full(values.shape, np.nan)
    idx = np.where(valid, np.arange(valid.size), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = int(np.argmax(valid))
    return values[idx]


def camera_only_root(
    p_c_m: np.ndarray,
    conf: np.ndarray,
    rot_camera_from_world: np.ndarray,
    t_camera_from_world_m: np.ndarray,
    shape: BodyShape = MEAN_BODY,
) -> np.ndarray:
    """Root (T, 3) in the world from lifted keypoints p_C (T, 17, 3) camera frame and conf (T, 17)."""
    left, right = HIP_KEYPOINTS
    rot_camera_from_world = np.asarray(rot_camera_from_world, dtype=np.float64)
    # p_world = R^T (p_camera - t), written for row vectors.
    p_world_m = (np.asarray(p_c_m, dtype=np.float64) - t_camera_from_world_m) @ rot_camera_from_world
    # The body's heading from the hips (+X is the body's left), in a level frame. Taking the hip line's
    # roll as well would be exact for the roll but lets keypoint noise tilt the mostly vertical offset:
    # on cmu_asfamc it lowers TE under `ideal` by 0.3 cm and raises it under noise5 / noise15 by 0.8 cm.
    up = np.array([0.0, 1.0, 0.0])
    lateral = p_world_m[:, left] - p_world_m[:, right]  # (T, 3)
    lateral[:, 1] = 0.0
    norm = np.linalg.norm(lateral, axis=1, keepdims=True)
    lateral = np.where(norm > 1e-9, lateral / np.maximum(norm, 1e-12), np.array([1.0, 0.0, 0.0]))
    forward = np.cross(lateral, up)
    rot_world_from_heading = np.stack([lateral, np.broadcast_to(up, lateral.shape), forward], axis=-1)
    root_m = hip_centre(p_world_m) + rot_world_from_heading @ hip_centre_to_pelvis_body_m(shape)
    conf = np.asarray(conf)
    valid = (conf[:, left] > 0) & (conf[:, right] > 0) & np.all(np.isfinite(root_m), axis=1)
    return hold_last_valid(root_m, valid)


def dead_reckoning_root(
    acc_world_mps2: np.ndarray, fps: float, root_pos0_m: np.ndarray, root_vel0_mps: np.ndarray
) -> np.ndarray:
    """Root (T, 3) by integrating (T, 3) world accelerations twice (constant acceleration per step)."""
    acc = np.asarray(acc_world_mps2, dtype=np.float64)
    dt_s = 1.0 / fps
    vel_mps = np.asarray(root_vel0_mps, dtype=np.float64) + np.concatenate(
        [np.zeros((1, 3)), np.cumsum(acc[:-1], axis=0) * dt_s]
    )  # (T, 3): v[t] = v0 + sum_{k<t} a[k] dt
    step_m = vel_mps[:-1] * dt_s + 0.5 * acc[:-1] * dt_s**2
    return np.asarray(root_pos0_m, dtype=np.float64) + np.concatenate(
        [np.zeros((1, 3)), np.cumsum(step_m, axis=0)]
    )


def _camera_only(inputs: EvalInputs) -> Prediction:
    if inputs.stereo is None:
        raise MethodError("camera_only needs stereo keypoints, got none")
    root_m = camera_only_root(
        inputs.stereo.p_c_m,
        inputs.stereo.conf,
        inputs.rot_camera_from_world,
        inputs.t_camera_from_world_m,
        inputs.shape,
    )
    return Prediction(root_pos_m=root_m)


def _imu_dead_reckoning(inputs: EvalInputs) -> Prediction:
    if inputs.imu is None:
        raise MethodError("imu_dead_reckoning needs IMU data, got none")
    pelvis = IMU_SITE_ORDER.index("pelvis")
    acc = inputs.imu.acc_world_mps2[:, pelvis]
    return Prediction(
        root_pos_m=dead_reckoning_root(acc, inputs.fps, inputs.root_pos0_m, inputs.root_vel0_mps)
    )


def _keypoint_ik(inputs: EvalInputs) -> Prediction:
    from edge.body.fk import forward_kinematics
    from edge.body.ik import keypoint_ik
    from edge.synth.contact import foot_contact

    if inputs.imu is None or inputs.stereo is None:
        raise MethodError("keypoint_ik needs IMU data and stereo keypoints")
    rot_cw = np.asarray(inputs.rot_camera_from_world, dtype=np.float64)
    rot_world_from_bone = inputs.imu.rot_world_from_bone()  # (T, 6, 3, 3)
    # the pose from the root-relative keypoints (a few cm of noise), not from p_C (whose depth is 17 cm
    # off at 4 m on the OAK-D): the limbs' directions do not need the body's distance
    rot_local, _ = keypoint_ik(
        inputs.stereo.p_r_m, inputs.stereo.conf, rot_cw @ rot_world_from_bone, inputs.shape
    )
    rot_world_from_pelvis = rot_world_from_bone[:, IMU_SITE_ORDER.index("pelvis")]
    rot_local[:, 0] = rot_world_from_pelvis
    # the root from the hips and the pelvis pod (edge.fusion.step's camera measurement), in the world
    root_cam_m, valid = root_from_hips_m(
        inputs.stereo.p_c_m, inputs.stereo.conf, rot_cw @ rot_world_from_pelvis, inputs.shape
    )
    root_m = hold_last_valid((root_cam_m - inputs.t_camera_from_world_m) @ rot_cw, valid)
    pos_m, _ = forward_kinematics(rot_local, inputs.shape, root_m)
    return Prediction(rot_local=rot_local, root_pos_m=root_m, contact=foot_contact(pos_m, inputs.fps))


def _rest_pose(inputs: EvalInputs) -> Prediction:
    return Prediction(rot_local=np.broadcast_to(np.eye(3), (inputs.n_frames, N_JOINTS, 3, 3)).copy())


register_method(
    FunctionMethod("camera_only", frozenset({NEEDS_KEYPOINTS}), _camera_only, "root from the lifted hips")
)
register_method(
    FunctionMethod(
        "imu_dead_reckoning",
        frozenset({NEEDS_IMU}),
        _imu_dead_reckoning,
        "root from the pelvis accel, twice integrated",
    )
)
register_method(
    FunctionMethod(
        "keypoint_ik",
        frozenset({NEEDS_IMU, NEEDS_KEYPOINTS}),
        _keypoint_ik,
        "pose from keypoints, pods and bone lengths by geometry (no training)",
    )
)
register_method(FunctionMethod("rest_pose", frozenset(), _rest_pose, "T-pose every frame: the pose floor"))
