"""IMU synthesis: the six pods on a moving body, as the runtime sees them after the capture-time calibration.

Geometry. Each pod sits on a body segment (`IMU_SITE_ORDER` on `IMU_JOINTS`) at a point on the skin, not on
the joint (`SENSOR_SITES`: shank front 40 % down from the knee, back of the forearm 60 % towards the wrist,
sacrum, forehead). Its orientation is the segment's global rotation times a mounting rotation
`rot_bone_from_sensor`, drawn at random within `mounting_range_deg` of a nominal strap-on mounting.
Accelerations of the sensor points come from central differences over +-n frames (TransPose/PIP n = 4,
RobustCap n = 2), `a_t = (p_{t-n} + p_{t+n} - 2 p_t) * fps^2 / n^2`; the first and last n frames repeat
the nearest full-stencil value.

Two modes, both ending in the body model's world (Y up) at the motion's 60 Hz:

- `"model"`: a GlobalPose-style error model on top of the truth: per sensor a world-frame orientation
  error (white noise, a bounded slow tilt wander, a heading error that drifts because 6-axis fusion has no
  north) and accelerometer white noise plus a bias random walk in the sensor frame. The world acceleration
  is formed the way the pod forms it, `R_est f_sensor - g`, so orientation errors leak gravity into it.
- `"pod_sim"`: raw gyro and accelerometer at 400 Hz (IMU noise, a residual gyro bias, the chip's
  quantisation) run through the firmware's own fusion (`pod-sim --raw ... --offline`), so the orientation
  errors are the firmware's. Each pod's world is Z up with an arbitrary heading; the capture-time
  calibration (DESIGN.md) is emulated: a still pre-roll holding the first frame, then a heading-only
  alignment of each pod's world to the model world from that still pose. Reports at 200 Hz are resampled
  to the motion's frame times (`edge.pods.resample`).

Both modes also leave the capture-time sensor-to-bone calibration imperfect: `rot_bone_from_sensor_calibrated`
is the true mounting times a residual error (`calibration_mounting_error_deg`), and
`ImuSeq.rot_world_from_bone()` applies it the way the runtime does (R_MB = R_MS R_SB).
"""

from __future__ import annotations

import math
import subprocess
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from edge.body.fk import forward_kinematics
from edge.body.rotations import axis_angle_to_matrix, matrix_to_quat, quat_to_matrix, rotation_about
from edge.body.sensor_sites import ROT_ZUP_FROM_YUP, SENSOR_SITES
from edge.body.skeleton import IMU_SITE_ORDER
from edge.pods.fusion_eval import RAW_CSV_HEADER
from edge.pods.icm45686 import ACC_LSB_PER_G, GYR_LSB_PER_DPS, STANDARD_GRAVITY_MPS2
from edge.pods.protocol import REPORT_SIZE, SampleReport
from edge.pods.resample import PodSeries, resample
from edge.pods.simulator import SimulatorError, require_binary
from edge.synth import SynthError
from edge.synth.noise import gauss_markov

if TYPE_CHECKING:
    from edge.mocap.retarget import Motion

Mode = Literal["model", "pod_sim"]
MODES: tuple[str, ...] = ("model", "pod_sim")
N_SITES = len(IMU_SITE_ORDER)

GRAVITY_UP_MODEL_MPS2 = np.array([0.0, STANDARD_GRAVITY_MPS2, 0.0])  # what an accelerometer at rest reads
GRAVITY_UP_MODEL_MPS2.flags.writeable = False
GRAVITY_UP_POD_MPS2 = ROT_ZUP_FROM_YUP @ GRAVITY_UP_MODEL_MPS2
GRAVITY_UP_POD_MPS2.flags.writeable = False


class ImuSynthError(SynthError):
    """Bad input or settings for IMU synthesis, or a pod simulator run that failed."""


# --- settings ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuSynthSettings:
    """Every knob of the synthesis, units in the names; a 0 turns that error off.

    Defaults: accelerometer figures from DESIGN.md (0.05 m/s^2 white noise); the orientation figures are
    those of a good 6-axis fusion on a strapped pod (sub-degree noise, tilt held by gravity to under a
    degree, heading drifting about a degree per minute: a little worse than the firmware, which on the test
    exercise holds tilt to 0.7-0.9 deg rms and drifts 0.1-0.4 deg/min); the raw IMU figures are the
    ICM-45686's, as in pod-sim's own walk model, with the gyro bias left after the stored gyro calibration.
    """

    acc_smoothing_frames: int = 4  # n of the central difference (TransPose/PIP 4, RobustCap 2)
    mounting_range_deg: float = 20.0  # true mounting: uniform angle in [0, range] about a random axis
    calibration_mounting_error_deg: float = 3.0  # residual of the T-pose sensor-to-bone step, per axis std
    heading_alignment_error_deg: float = 1.0  # residual of each pod's heading alignment, std
    # model mode only: orientation errors of the fusion (world frame)
    orientation_noise_deg: float = 0.3  # white, per frame, per axis std
    tilt_wander_deg: float = 0.5  # slow tilt error, stationary std per horizontal axis
    tilt_wander_time_constant_s: float = 10.0
    yaw_drift_deg_per_min: float = 1.0  # per-sensor constant heading drift rate, std
    yaw_random_walk_deg_per_sqrt_s: float = 0.02
    # accelerometer (both modes; in pod_sim mode per raw sample)
    acc_noise_mps2: float = 0.05  # white, per axis std
    acc_bias_mps2: float = 0.02  # turn-on bias, per axis std, sensor frame
    acc_bias_random_walk_mps2_per_sqrt_s: float = 0.002
    # pod_sim mode only
    raw_rate_hz: float = 400.0  # the pod's IMU output data rate
    report_rate_hz: int = 200  # pod-sim's offline report rate (PROTOCOL.md: 25, 50, 100 or 200)
    gyro_noise_dps: float = 0.054  # white, per raw sample, per axis std
    gyro_bias_dps: float = 0.1  # turn-on bias, uniform in +-this per axis
    quantise_like_imu: bool = True  # round to the chip's 16-bit LSBs (the firmware fuses those)
    calibration_still_s: float = 3.0  # still pre-roll before the motion (the calibration pose)
    calibration_window_s: float = 1.0  # the last part of the pre-roll used for the heading alignment

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("int", "bool"):
                expected = bool if f.type == "bool" else int
                if type(value) is not expected:
                    raise ImuSynthError(f"ImuSynthSettings.{f.name} = {value!r}, expected a {f.type}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ImuSynthError(f"ImuSynthSettings.{f.name} = {value!r}, expected a finite number")
            if value < 0:
                raise ImuSynthError(f"ImuSynthSettings.{f.name} = {value!r}, expected >= 0")
        if self.acc_smoothing_frames < 1:
            raise ImuSynthError(f"acc_smoothing_frames = {self.acc_smoothing_frames}, expected >= 1")
        if self.report_rate_hz not in (25, 50, 100, 200):
            raise ImuSynthError(f"report_rate_hz = {self.report_rate_hz}, expected 25, 50, 100 or 200")
        if self.raw_rate_hz < 2 * self.report_rate_hz:
            raise ImuSynthError(f"raw_rate_hz = {self.raw_rate_hz}, expected >= 2 x report_rate_hz")
        if not 0 < self.calibration_window_s <= self.calibration_still_s:
            raise ImuSynthError(
                f"calibration_window_s = {self.calibration_window_s}, expected in "
                f"(0, calibration_still_s = {self.calibration_still_s}]"
            )

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ImuSynthSettings:
        """Settings from a config mapping; unknown keys are refused by name."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ImuSynthError(f"unknown ImuSynthSettings keys {unknown}; expected some of {sorted(known)}")
        return cls(**values)


DEFAULT_IMU_SYNTH_SETTINGS = ImuSynthSettings()


# --- the result --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuSeq:
    """Six synthesised pods over T frames at `fps`, sites in IMU_SITE_ORDER, world = body model's (Y up)."""

    mode: str
    fps: float
    rot_world_from_sensor: np.ndarray  # (T, 6, 3, 3) measured, after the heading alignment
    acc_world_mps2: np.ndarray  # (T, 6, 3) measured, gravity removed
    rot_bone_from_sensor: np.ndarray  # (6, 3, 3) true mounting
    rot_bone_from_sensor_calibrated: np.ndarray  # (6, 3, 3) what the T-pose calibration estimated
    rot_world_from_sensor_true: np.ndarray  # (T, 6, 3, 3)
    acc_world_true_mps2: np.ndarray  # (T, 6, 3) central differences of the sensor points
    pos_sensor_world_m: np.ndarray  # (T, 6, 3) the sensor points
    site_names: tuple[str, ...] = IMU_SITE_ORDER

    def __post_init__(self) -> None:
        n = self.rot_world_from_sensor.shape[0]
        expected = {
            "rot_world_from_sensor": (n, N_SITES, 3, 3),
            "acc_world_mps2": (n, N_SITES, 3),
            "rot_bone_from_sensor": (N_SITES, 3, 3),
            "rot_bone_from_sensor_calibrated": (N_SITES, 3, 3),
            "rot_world_from_sensor_true": (n, N_SITES, 3, 3),
            "acc_world_true_mps2": (n, N_SITES, 3),
            "pos_sensor_world_m": (n, N_SITES, 3),
        }
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ImuSynthError(f"ImuSeq.{name} has shape {getattr(self, name).shape}, expected {shape}")

    @property
    def n_frames(self) -> int:
        return self.rot_world_from_sensor.shape[0]

    def rot_world_from_bone(self) -> np.ndarray:
        """(T, 6, 3, 3) segment orientations as the runtime computes them: R_WS (R_BS calibrated)^T."""
        return self.rot_world_from_sensor @ np.swapaxes(self.rot_bone_from_sensor_calibrated, -1, -2)


# --- pure math ---------------------------------------------------------------------------------------


def central_difference_acc(pos_m: np.ndarray, fps: float, n: int = 4) -> np.ndarray:
    """Second derivative by central differences over +-n frames: (T, ..., 3) positions -> (T, ..., 3).

    Exact for quadratics; a sinusoid of angular frequency w comes out scaled by
    2 (1 - cos(w h)) / (w h)^2 with h = n / fps (about 1 - (w h)^2 / 12), which is the smoothing that
    TransPose wants. The first and last n frames repeat the nearest full-stencil value; a sequence
    shorter than 2n + 1 frames uses the widest stencil that fits."""
    pos_m = np.asarray(pos_m, dtype=np.float64)
    n_frames = pos_m.shape[0]
    if n_frames < 3:
        raise ImuSynthError(f"{n_frames} frames, central differences need at least 3")
    if n < 1 or fps <= 0:
        raise ImuSynthError(f"central difference with n = {n}, fps = {fps}; expected n >= 1 and fps > 0")
    n = min(n, (n_frames - 1) // 2)
    inner = (pos_m[: n_frames - 2 * n] + pos_m[2 * n :] - 2.0 * pos_m[n : n_frames - n]) * (fps / n) ** 2
    acc = np.empty_like(pos_m)
    acc[n : n_frames - n] = inner
    acc[:n] = inner[0]
    acc[n_frames - n :] = inner[-1]
    return acc


def sensor_points_world_m(
    pos_world_m: np.ndarray, rot_world_from_joint: np.ndarray, offsets_m: np.ndarray
) -> np.ndarray:
    """Sensor points (T, 6, 3) from joints (T, 24, 3), their rotations (T, 24, 3, 3), rest offsets (24, 3)."""
    joints = [site.joint for site in SENSOR_SITES]
    point_bone_m = np.stack([site.point_in_bone_m(offsets_m) for site in SENSOR_SITES])  # (6, 3)
    return pos_world_m[:, joints] + np.einsum("tsij,sj->tsi", rot_world_from_joint[:, joints], point_bone_m)


def _small_rotations(rng: np.random.Generator, shape: tuple[int, ...], std_deg: float) -> np.ndarray:
    """Rotations (*shape, 3, 3) whose rotation vectors are N(0, std^2) per axis."""
    return axis_angle_to_matrix(rng.standard_normal(shape + (3,)) * math.radians(std_deg))


def random_mountings(rng: np.random.Generator, range_deg: float) -> np.ndarray:
    """True rot_bone_from_sensor (6, 3, 3): nominal mounting times a rotation of angle U[0, range]."""
    axis = rng.standard_normal((N_SITES, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle_rad = rng.uniform(0.0, math.radians(range_deg), N_SITES)
    nominal = np.stack([site.nominal_rot_bone_from_sensor() for site in SENSOR_SITES])
    return nominal @ axis_angle_to_matrix(axis * angle_rad[:, None])


def _random_walk(
    rng: np.random.Generator, n_frames: int, shape: tuple[int, ...], step_std: float
) -> np.ndarray:
    """Gaussian random walk (T, *shape) starting at 0 at frame 0."""
    if step_std == 0:
        return np.zeros((n_frames,) + shape)
    steps = rng.standard_normal((n_frames,) + shape) * step_std
    steps[0] = 0.0
    return np.cumsum(steps, axis=0)


def orientation_error_world(
    rng: np.random.Generator, n_frames: int, n_sensors: int, fps: float, settings: ImuSynthSettings
) -> np.ndarray:
    """Model-mode fusion errors (T, S, 3, 3), left-multiplied: R_measured = E @ R_true (model world, Y up).

    E = Ry(heading error) @ tilt wander @ white noise. The heading error starts at the alignment residual
    and drifts at a per-sensor constant rate plus a random walk; the tilt wander (rotation about the two
    horizontal axes) is a stationary Gauss-Markov process: gravity keeps a 6-axis fusion's tilt bounded."""
    t_s = np.arange(n_frames) / fps
    shape = (n_sensors,)
    heading0_rad = rng.standard_normal(shape) * math.radians(settings.heading_alignment_error_deg)
    rate_rps = rng.standard_normal(shape) * math.radians(settings.yaw_drift_deg_per_min) / 60.0
    walk_step_rad = math.radians(settings.yaw_random_walk_deg_per_sqrt_s) / math.sqrt(fps)
    heading_rad = heading0_rad + rate_rps * t_s[:, None] + _random_walk(rng, n_frames, shape, walk_step_rad)
    tilt_std_rad = math.radians(settings.tilt_wander_deg)
    tilt_xz_rad = gauss_markov(
        rng, n_frames, shape + (2,), tilt_std_rad, settings.tilt_wander_time_constant_s, fps
    )
    tilt_vec = np.zeros((n_frames, n_sensors, 3))
    tilt_vec[..., 0], tilt_vec[..., 2] = tilt_xz_rad[..., 0], tilt_xz_rad[..., 1]
    noise = _small_rotations(rng, (n_frames, n_sensors), settings.orientation_noise_deg)
    return rotation_about("Y", heading_rad) @ axis_angle_to_matrix(tilt_vec) @ noise


def acc_bias_sensor_mps2(
    rng: np.random.Generator, n_frames: int, n_sensors: int, rate_hz: float, settings: ImuSynthSettings
) -> np.ndarray:
    """Accelerometer bias (T, S, 3) in the sensor frame: a turn-on value plus a random walk."""
    start = rng.standard_normal((n_sensors, 3)) * settings.acc_bias_mps2
    step = settings.acc_bias_random_walk_mps2_per_sqrt_s / math.sqrt(rate_hz)
    return start + _random_walk(rng, n_frames, (n_sensors, 3), step)


# --- synthesis ---------------------------------------------------------------------------------------


def synthesize_imu(
    motion: Motion,
    rng: np.random.Generator,
    settings: ImuSynthSettings = DEFAULT_IMU_SYNTH_SETTINGS,
    mode: Mode = "model",
) -> ImuSeq:
    """Six pods on `motion` (anything with `rot_local` (T, 24, 3, 3), `root_pos_m` (T, 3), `shape`, `fps`)."""
    if mode not in MODES:
        raise ImuSynthError(f"mode {mode!r} unknown; expected one of {MODES}")
    fps = float(motion.fps)
    offsets_m = motion.shape.offsets_m()  # (24, 3)
    pos_world_m, rot_world_from_joint = forward_kinematics(motion.rot_local, offsets_m, motion.root_pos_m)
    pos_sensor_m = sensor_points_world_m(pos_world_m, rot_world_from_joint, offsets_m)  # (T, 6, 3)
    acc_true_mps2 = central_difference_acc(pos_sensor_m, fps, settings.acc_smoothing_frames)  # (T, 6, 3)

    rot_bone_from_sensor = random_mountings(rng, settings.mounting_range_deg)  # (6, 3, 3)
    rot_bone_from_sensor_cal = rot_bone_from_sensor @ _small_rotations(
        rng, (N_SITES,), settings.calibration_mounting_error_deg
    )
    joints = [site.joint for site in SENSOR_SITES]
    rot_ws_true = rot_world_from_joint[:, joints] @ rot_bone_from_sensor  # (T, 6, 3, 3)

    if mode == "model":
        rot_ws, acc_world = _measure_model(rng, rot_ws_true, acc_true_mps2, fps, settings)
    else:
        rot_ws, acc_world = _measure_pod_sim(rng, rot_ws_true, acc_true_mps2, fps, settings)
    return ImuSeq(
        mode=mode,
        fps=fps,
        rot_world_from_sensor=rot_ws,
        acc_world_mps2=acc_world,
        rot_bone_from_sensor=rot_bone_from_sensor,
        rot_bone_from_sensor_calibrated=rot_bone_from_sensor_cal,
        rot_world_from_sensor_true=rot_ws_true,
        acc_world_true_mps2=acc_true_mps2,
        pos_sensor_world_m=pos_sensor_m,
    )


def _measure_model(
    rng: np.random.Generator,
    rot_ws_true: np.ndarray,
    acc_true_mps2: np.ndarray,
    fps: float,
    settings: ImuSynthSettings,
) -> tuple[np.ndarray, np.ndarray]:
    """The error model applied to the truth: (rot_world_from_sensor (T, 6, 3, 3), acc_world (T, 6, 3))."""
    n_frames = rot_ws_true.shape[0]
    err_world = orientation_error_world(rng, n_frames, N_SITES, fps, settings)  # (T, 6, 3, 3)
    rot_ws = err_world @ rot_ws_true
    acc_sensor_err = acc_bias_sensor_mps2(rng, n_frames, N_SITES, fps, settings)
    acc_sensor_err = acc_sensor_err + rng.standard_normal((n_frames, N_SITES, 3)) * settings.acc_noise_mps2
    # The pod computes R_est f - g with f = R_true^T (a + g) + errors: orientation errors tilt gravity in.
    specific_force_world = acc_true_mps2 + GRAVITY_UP_MODEL_MPS2
    acc_world = (
        np.einsum("tsij,tsj->tsi", err_world, specific_force_world)
        + np.einsum("tsij,tsj->tsi", rot_ws, acc_sensor_err)
        - GRAVITY_UP_MODEL_MPS2
    )
    return rot_ws, acc_world


def _heading_only(rot_pod: np.ndarray) -> np.ndarray:
    """The rotation about the pod world's z axis closest (Frobenius) to the mean of rot_pod (K, 3, 3)."""
    mean = rot_pod.mean(axis=0)
    return rotation_about("Z", math.atan2(mean[1, 0] - mean[0, 1], mean[0, 0] + mean[1, 1]))


def raw_imu_samples(
    t_key_s: np.ndarray, rot_world_from_sensor: np.ndarray, acc_world_mps2: np.ndarray, raw_rate_hz: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Error-free raw IMU samples of one sensor from its keyed motion in a Z-up world.

    Keys: times (K,), rotations (K, 3, 3), gravity-free accelerations (K, 3). Returns the raw times (N,)
    at `raw_rate_hz` from t_key_s[0], the interpolated rotations (N, 3, 3), the gyro (N, 3) in rad/s and
    the accelerometer's specific force (N, 3) in m/s^2, both in the sensor frame. Rotations follow a C2
    rotation spline (scipy's RotationSpline: cubic rotation vectors between keys); its derivative is the
    body-frame angular rate, exactly what a gyro strapped to the sensor measures, so integrating the gyro
    gives back the keyed rotations. Accelerations are interpolated linearly: they are already smoothed by
    the central difference, and a spline would ring at the still pre-roll's step."""
    from scipy.spatial.transform import Rotation, RotationSpline  # not at the top: ~0.3 s to import

    n_raw = math.floor((t_key_s[-1] - t_key_s[0]) * raw_rate_hz) + 1
    t_raw_s = t_key_s[0] + np.arange(n_raw) / raw_rate_hz
    spline = RotationSpline(t_key_s, Rotation.from_matrix(rot_world_from_sensor))
    rot_raw = spline(t_raw_s).as_matrix()  # (N, 3, 3)
    gyr_rps = spline(t_raw_s, 1)  # (N, 3)
    acc_raw = np.stack([np.interp(t_raw_s, t_key_s, acc_world_mps2[:, k]) for k in range(3)], axis=-1)
    f_sensor_mps2 = np.einsum("nji,nj->ni", rot_raw, acc_raw + GRAVITY_UP_POD_MPS2)  # R^T (a + g)
    return t_raw_s, rot_raw, gyr_rps, f_sensor_mps2


def _quantise(value: np.ndarray, lsb: float) -> np.ndarray:
    return np.round(value / lsb) * lsb


@dataclass(frozen=True)
class PodRawStreams:
    """Raw IMU samples of the six pods for one motion, as their chips would deliver them.

    The motion is padded with a still pre-roll (`pre_frames`, the calibration pose = the first frame)
    and a short still tail; `t_frames_s` are the motion frames' times on the raw clock. Each pod's world
    is Z up with its own random heading: pod-world = rot_pod_from_model @ model-world.
    """

    raws: list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # per site (t_s (N,), gyr_rps (N, 3), acc_mps2)
    rot_pod_from_model: np.ndarray  # (6, 3, 3)
    t_frames_s: np.ndarray  # (T,)
    pre_frames: int


def pod_raw_streams(
    rng: np.random.Generator,
    rot_ws_true: np.ndarray,
    acc_true_mps2: np.ndarray,
    fps: float,
    settings: ImuSynthSettings,
) -> PodRawStreams:
    """Raw gyro/accel of each site (IMU noise, residual gyro bias, accel bias, the chip's LSBs)."""
    n_frames = rot_ws_true.shape[0]
    pre_frames = round(settings.calibration_still_s * fps)
    post_frames = max(2, round(0.1 * fps))  # so the last motion frame lies inside the reports
    # Still pre-roll (the calibration pose = the first frame) and tail: pose held, zero acceleration.
    rot_pad = np.concatenate(
        [np.repeat(rot_ws_true[:1], pre_frames, 0), rot_ws_true, np.repeat(rot_ws_true[-1:], post_frames, 0)]
    )  # (Tp, 6, 3, 3)
    acc_pad = np.concatenate(
        [np.zeros((pre_frames, N_SITES, 3)), acc_true_mps2, np.zeros((post_frames, N_SITES, 3))]
    )  # (Tp, 6, 3)
    t_key_s = np.arange(rot_pad.shape[0]) / fps
    t_frames_s = t_key_s[pre_frames : pre_frames + n_frames]
    heading_rad = rng.uniform(0.0, 2.0 * math.pi, N_SITES)  # each pod boots with its own heading
    rot_pod_from_model = rotation_about("Z", heading_rad) @ ROT_ZUP_FROM_YUP  # (6, 3, 3)
    gyro_bias_rps = rng.uniform(-1.0, 1.0, (N_SITES, 3)) * math.radians(settings.gyro_bias_dps)

    raws = []
    for s in range(N_SITES):
        t_raw_s, _, gyr_rps, f_mps2 = raw_imu_samples(
            t_key_s, rot_pod_from_model[s] @ rot_pad[:, s], acc_pad[:, s] @ rot_pod_from_model[s].T,
            settings.raw_rate_hz,
        )  # fmt: skip
        n_raw = t_raw_s.size
        f_mps2 = f_mps2 + acc_bias_sensor_mps2(rng, n_raw, 1, settings.raw_rate_hz, settings)[:, 0]
        f_mps2 = f_mps2 + rng.standard_normal((n_raw, 3)) * settings.acc_noise_mps2
        gyr_rps = gyr_rps + gyro_bias_rps[s]
        gyr_rps = gyr_rps + rng.standard_normal((n_raw, 3)) * math.radians(settings.gyro_noise_dps)
        if settings.quantise_like_imu:
            f_mps2 = _quantise(f_mps2, STANDARD_GRAVITY_MPS2 / ACC_LSB_PER_G)
            gyr_rps = _quantise(gyr_rps, math.radians(1.0 / GYR_LSB_PER_DPS))
        raws.append((t_raw_s, gyr_rps, f_mps2))
    return PodRawStreams(raws, rot_pod_from_model, t_frames_s, pre_frames)


def write_raw_csv(path: Path, t_s: np.ndarray, gyr_rps: np.ndarray, acc_mps2: np.ndarray) -> Path:
    """One pod's raw samples in pod-sim's raw CSV format (`--raw` offline, `--motion FILE` live)."""
    table = np.column_stack([t_s, gyr_rps, acc_mps2])
    np.savetxt(path, table, delimiter=",", header=RAW_CSV_HEADER, comments="", fmt="%.9g")
    return Path(path)


def _measure_pod_sim(
    rng: np.random.Generator,
    rot_ws_true: np.ndarray,
    acc_true_mps2: np.ndarray,
    fps: float,
    settings: ImuSynthSettings,
) -> tuple[np.ndarray, np.ndarray]:
    """Raw IMU samples through pod-sim, calibrated back into the model world and resampled to `fps`."""
    try:
        binary = require_binary()
    except SimulatorError as exc:
        raise ImuSynthError(str(exc)) from None
    n_frames = rot_ws_true.shape[0]
    streams = pod_raw_streams(rng, rot_ws_true, acc_true_mps2, fps, settings)
    raws, t_frames_s = streams.raws, streams.t_frames_s
    reports = _run_pod_sim(binary, raws, settings.report_rate_hz)

    rot_ws = np.empty((n_frames, N_SITES, 3, 3))
    acc_world = np.empty((n_frames, N_SITES, 3))
    for s, (t_rep_s, quat_rep, acc_rep, gyr_rep) in enumerate(reports):
        rot_rep = quat_to_matrix(quat_rep)  # (R, 3, 3) pod world (its own heading) from sensor
        # Capture-time calibration (R_MI): the known still pose gives this pod's heading offset; the tilt
        # is the pod's own (both worlds are level), so only the heading is aligned.
        window_start_s = settings.calibration_still_s - settings.calibration_window_s
        in_window = (t_rep_s >= window_start_s) & (t_rep_s < settings.calibration_still_s)
        known = ROT_ZUP_FROM_YUP @ rot_ws_true[0, s]  # (3, 3) the still pose, Z up, model heading
        heading = _heading_only(known @ np.swapaxes(rot_rep[in_window], -1, -2))
        residual_rad = rng.standard_normal() * math.radians(settings.heading_alignment_error_deg)
        rot_model_from_pod = ROT_ZUP_FROM_YUP.T @ rotation_about("Z", residual_rad) @ heading
        series = PodSeries(
            t_rep_s, matrix_to_quat(rot_model_from_pod @ rot_rep), acc_rep @ rot_model_from_pod.T, gyr_rep
        )
        at_frames = resample(series, t_frames_s)
        if not np.all(at_frames.valid):
            bad = int(np.count_nonzero(~at_frames.valid))
            raise ImuSynthError(f"pod-sim reports leave {bad} of {n_frames} frames of site {s} uncovered")
        rot_ws[:, s] = quat_to_matrix(at_frames.quat_world_from_sensor)
        acc_world[:, s] = at_frames.acc_world_mps2
    return rot_ws, acc_world


def _run_pod_sim(
    binary: Path, raws: list[tuple[np.ndarray, np.ndarray, np.ndarray]], report_rate_hz: int
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """One `pod-sim --raw --offline` per site (t_s, gyro, accel), run side by side; returns per site the
    report times (s, on the raw clock), quat_world_from_sensor (R, 4), acc_world_mps2 (R, 3), gyr (R, 3)."""
    with tempfile.TemporaryDirectory(prefix="sipose-imu-") as tmp:
        procs = []
        for s, (t_raw_s, gyr_rps, acc_mps2) in enumerate(raws):
            raw_csv, out_bin = Path(tmp) / f"site{s}.csv", Path(tmp) / f"site{s}.bin"
            write_raw_csv(raw_csv, t_raw_s, gyr_rps, acc_mps2)
            cmd = [str(binary), "--raw", str(raw_csv), "--offline", "--out", str(out_bin),
                   "--report-rate-hz", str(report_rate_hz)]  # fmt: skip
            procs.append(
                (
                    cmd,
                    out_bin,
                    t_raw_s[0],
                    subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE),
                )
            )
        results = []
        for cmd, out_bin, t0_s, proc in procs:
            _, stderr = proc.communicate()
            if proc.returncode != 0:
                raise ImuSynthError(f"{' '.join(cmd)} exited {proc.returncode}: {stderr.decode()[-2000:]}")
            results.append(_decode_reports(out_bin.read_bytes(), t0_s))
    return results


def _decode_reports(data: bytes, t0_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if not data or len(data) % REPORT_SIZE != 0:
        raise ImuSynthError(f"pod-sim wrote {len(data)} bytes, expected a non-zero multiple of {REPORT_SIZE}")
    reports = [SampleReport.decode(data[off : off + REPORT_SIZE]) for off in range(0, len(data), REPORT_SIZE)]
    # Offline, t_pod_us counts from the raw file's first sample.
    t_s = t0_s + np.array([r.t_pod_us for r in reports], dtype=np.float64) * 1e-6
    quat = np.array([r.quat_world_from_sensor for r in reports], dtype=np.float64)
    acc = np.array([r.acc_world_mps2 for r in reports], dtype=np.float64)
    gyr = np.array([r.gyr_sensor_rps for r in reports], dtype=np.float64)
    return t_s, quat, acc, gyr
