"""IMU calibration at capture time: R_MI per pod from a heading reference, R_SB per pod from a T-pose.

Frames and names (DESIGN.md "Calibration at capture time"):

- I, each pod's own world: Z up (VQF), heading arbitrary and different per pod (6-axis fusion has no
  north). The pod reports rot_imu_from_sensor R_IS (as a wxyz quaternion) and the gravity-free
  acceleration a_I in that world.
- M, the model world: the body model's, Y up, +Z = the way the subject faces in the T-pose, so the
  T-pose's bone orientations are the rest pose's, R_bone(T-pose) = I (TransPose's convention).
- R_MI = rot_model_from_imu: the fixed Z-up -> Y-up axis permutation (`ROT_ZUP_FROM_YUP`^T) times a
  rotation about the pod world's vertical: gravity fixes both worlds' tilt, so only the heading is free.
- R_SB = rot_sensor_from_bone = (R_MI R_IS)^T R_bone(T-pose), from the held T-pose.
- At run time R_MB = R_MI R_IS R_SB and a_M = R_MI a_I (`apply_imu_calibration`), which are FrameInputs'
  imu_rot_world_from_bone and imu_acc_world_mps2.

How the per-pod headings are reconciled. A single still pose cannot separate a pod's world heading from
its mounting on the segment: any heading error is absorbed into R_SB and then shows up as wrong joint
axes once the subject moves. So the heading comes from a pose whose sensor orientations are known:

- "reference" (exact; the default): the pods lie still in a known common orientation before they are
  strapped on, by default flat, face up, in a row, arrows (sensor +x) pointing the way the subject
  will face in the T-pose (`FLAT_FORWARD_ROT_MODEL_FROM_SENSOR`); TransPose's step 1 for all pods at
  once. Each pod's heading is then exact up to how well the row matches the subject's facing; the gyro
  carries it onto the body (6-axis heading drift is a fraction of a degree per minute).
- "tpose_nominal" (fallback, when no reference was taken): the T-pose itself with the nominal strap-on
  mounting of each site (edge.synth.imu.SENSOR_SITES). The part of a pod's mounting error about the
  vertical becomes a heading error of the same size that R_SB cannot see; good only for pods strapped
  close to their nominal orientation.

Checks (`ImuCalibrationSettings`, units in the names): steady = orientation spread and acceleration
spread over the window below thresholds (no gyro needed); level = each segment's up axis, through its
nominal mounting, within `max_segment_tilt_deg` of vertical (every bone points its rest direction in a
T-pose, so a bowed trunk or lowered arms fail). A failed check raises CalibrationRefused with a reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from edge.body.rotations import quat_to_matrix, rotation_about, rotation_angle_deg
from edge.body.sensor_sites import ROT_ZUP_FROM_YUP, SENSOR_SITES
from edge.body.skeleton import IMU_SITE_ORDER
from edge.calibration import CalibrationError, CalibrationRefused
from edge.fusion.encoding import imu_rot_world_from_bone

N_SITES = len(IMU_SITE_ORDER)
ROT_MODEL_FROM_ZUP = ROT_ZUP_FROM_YUP.T  # the model world (Y up) from a Z-up world of the same heading
UP_ZUP = np.array([0.0, 0.0, 1.0])

FLAT_FORWARD_ROT_MODEL_FROM_SENSOR = np.tile(ROT_MODEL_FROM_ZUP, (N_SITES, 1, 1))
"""(6, 3, 3) the default heading reference: every pod flat, face (sensor +z) up, sensor +x pointing
model +Z (the subject's facing); sensor +y then points model +X (the subject's left)."""
FLAT_FORWARD_ROT_MODEL_FROM_SENSOR.flags.writeable = False

TPOSE_ROT_MODEL_FROM_BONE = np.tile(np.eye(3), (N_SITES, 1, 1))
"""(6, 3, 3) the segments' orientations in the T-pose: the rest pose, in the model world it defines."""
TPOSE_ROT_MODEL_FROM_BONE.flags.writeable = False

HEADING_SOURCES: tuple[str, ...] = ("reference", "tpose_nominal")


@dataclass(frozen=True)
class ImuCalibrationSettings:
    """Acceptance thresholds; `DEFAULT_IMU_CALIBRATION_SETTINGS` is the documented default.

    The spreads allow a held pose's natural sway (a degree or two) and the fusion's noise; the tilt
    allows the strap's mounting tolerance (up to about 20 deg) plus a loosely held pose (15 deg)."""

    min_window_s: float = 1.0  # a shorter window is refused: too little to average
    max_rotation_spread_deg: float = 5.0  # any sample's angle from the window's mean orientation, per pod
    max_acc_spread_mps2: float = 0.4  # norm of the per-axis standard deviation of a_I, per pod
    max_acc_mean_mps2: float = 1.0  # norm of the mean a_I, per pod (a still pod reads 0)
    max_segment_tilt_deg: float = 35.0  # segment's up axis (nominal mounting) off vertical, T-pose only
    max_dropped_fraction: float = 0.2  # non-finite samples are dropped and counted; more than this refuses

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise CalibrationError(f"ImuCalibrationSettings.{f.name} = {value!r}, expected a number")
            if value <= 0:
                raise CalibrationError(f"ImuCalibrationSettings.{f.name} = {value!r}, expected > 0")


DEFAULT_IMU_CALIBRATION_SETTINGS = ImuCalibrationSettings()


@dataclass(frozen=True)
class PodWindow:
    """N samples of the six pods on one time base (IMU_SITE_ORDER), each in its own pod world (Z up)."""

    t_s: np.ndarray  # (N,) increasing
    quat_imu_from_sensor: np.ndarray  # (N, 6, 4) w, x, y, z
    acc_imu_mps2: np.ndarray  # (N, 6, 3) gravity removed

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=np.float64)
        n = t.shape[0] if t.ndim == 1 else -1
        expected = {"t_s": (n,), "quat_imu_from_sensor": (n, N_SITES, 4), "acc_imu_mps2": (n, N_SITES, 3)}
        for name, shape in expected.items():
            got = np.shape(getattr(self, name))
            if n < 2 or got != shape:
                raise CalibrationError(
                    f"PodWindow.{name} has shape {got}, expected {shape if n >= 2 else '(N >= 2, ...)'}"
                )
        if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
            raise CalibrationError("PodWindow.t_s must be finite and strictly increasing")

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def select(self, t_start_s: float, t_end_s: float) -> PodWindow:
        """The samples with t_start_s <= t <= t_end_s."""
        keep = (self.t_s >= t_start_s) & (self.t_s <= t_end_s)
        return PodWindow(self.t_s[keep], self.quat_imu_from_sensor[keep], self.acc_imu_mps2[keep])


@dataclass(frozen=True)
class WindowStats:
    """What the steadiness check measured, per pod (IMU_SITE_ORDER)."""

    duration_s: float
    n_used: int
    n_dropped: int  # samples with a non-finite value in any pod
    rot_imu_from_sensor_mean: np.ndarray  # (6, 3, 3)
    rotation_spread_deg: np.ndarray  # (6,) largest angle of a sample from the mean
    acc_spread_mps2: np.ndarray  # (6,)
    acc_mean_mps2: np.ndarray  # (6,)


@dataclass(frozen=True)
class ImuCalibration:
    """The IMU half of a calibration (IMU_SITE_ORDER)."""

    rot_model_from_imu: np.ndarray  # (6, 3, 3) R_MI
    rot_sensor_from_bone: np.ndarray  # (6, 3, 3) R_SB
    rot_model_from_bone_tpose: np.ndarray  # (6, 3, 3) the T-pose the R_SB were solved for
    heading_source: str  # one of HEADING_SOURCES
    tpose_stats: WindowStats
    segment_tilt_deg: np.ndarray  # (6,) at the T-pose

    def rot_bone_from_sensor(self) -> np.ndarray:
        """(6, 3, 3) R_SB^T: the calibrated mounting as FrameInputs / ImuSeq name it."""
        return np.swapaxes(self.rot_sensor_from_bone, -1, -2)


# --- pure math ---------------------------------------------------------------------------------------


def mean_rotation(rot: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of rotations (N, ..., 3, 3) over axis 0: the SVD projection of the mean matrix."""
    u, _, vt = np.linalg.svd(np.mean(np.asarray(rot, dtype=np.float64), axis=0))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ _diag_det(d) @ vt


def _diag_det(d: np.ndarray) -> np.ndarray:
    """(..., 3, 3) diag(1, 1, d): keeps the SVD projection a proper rotation."""
    out = np.zeros(np.shape(d) + (3, 3))
    out[..., 0, 0] = 1.0
    out[..., 1, 1] = 1.0
    out[..., 2, 2] = d
    return out


def heading_only_zup(rot: np.ndarray) -> np.ndarray:
    """The rotation about z (..., 3, 3) closest (Frobenius) to rot (..., 3, 3)."""
    m = np.asarray(rot, dtype=np.float64)
    return rotation_about("Z", np.arctan2(m[..., 1, 0] - m[..., 0, 1], m[..., 0, 0] + m[..., 1, 1]))


def rot_model_from_imu_from_known(
    rot_model_from_sensor_known: np.ndarray, rot_imu_from_sensor: np.ndarray
) -> np.ndarray:
    """R_MI (..., 3, 3) of pods whose orientation in the model world is known (..., 3, 3) and measured in
    their own worlds (..., 3, 3): ROT_MODEL_FROM_ZUP Rz(psi), psi the heading that best maps one onto
    the other (the tilt is gravity's in both worlds, so any residual tilt mismatch is not fitted)."""
    target_zup = ROT_ZUP_FROM_YUP @ np.asarray(rot_model_from_sensor_known, dtype=np.float64)
    return ROT_MODEL_FROM_ZUP @ heading_only_zup(target_zup @ np.swapaxes(rot_imu_from_sensor, -1, -2))


def nominal_rot_bone_from_sensor() -> np.ndarray:
    """(6, 3, 3) the strap-on mounting of each site (edge.synth.imu.SENSOR_SITES), IMU_SITE_ORDER."""
    return np.stack([site.nominal_rot_bone_from_sensor() for site in SENSOR_SITES])


def segment_tilt_deg(rot_imu_from_sensor: np.ndarray) -> np.ndarray:
    """(..., 6) angle of each segment's up axis (bone +Y through the nominal mounting) from vertical, deg.

    rot_imu_from_sensor (..., 6, 3, 3). In the T-pose every segment's +Y points up."""
    up_sensor = np.swapaxes(nominal_rot_bone_from_sensor(), -1, -2)[..., :, 1]  # (6, 3) bone +Y, sensor
    up_imu = np.einsum("...sij,sj->...si", rot_imu_from_sensor, up_sensor)  # (..., 6, 3)
    return np.degrees(np.arccos(np.clip(up_imu @ UP_ZUP, -1.0, 1.0)))


def sensor_from_bone(
    rot_model_from_imu: np.ndarray, rot_imu_from_sensor: np.ndarray, rot_model_from_bone: np.ndarray
) -> np.ndarray:
    """R_SB = (R_MI R_IS)^T R_bone (..., 3, 3), DESIGN.md step 2."""
    rot_model_from_sensor = np.asarray(rot_model_from_imu) @ np.asarray(rot_imu_from_sensor)
    return np.swapaxes(rot_model_from_sensor, -1, -2) @ np.asarray(rot_model_from_bone)


def apply_imu_calibration(
    quat_imu_from_sensor: np.ndarray,
    acc_imu_mps2: np.ndarray,
    rot_model_from_imu: np.ndarray,
    rot_sensor_from_bone: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Run-time step 3: pod samples (..., 6, 4), (..., 6, 3) -> (R_MB (..., 6, 3, 3), a_M (..., 6, 3)).

    R_MB = R_MI R_IS R_SB and a_M = R_MI a_I: FrameInputs' imu_rot_world_from_bone and
    imu_acc_world_mps2."""
    rot_mi = np.asarray(rot_model_from_imu, dtype=np.float64)
    rot_model_from_sensor = rot_mi @ quat_to_matrix(quat_imu_from_sensor)  # (..., 6, 3, 3)
    rot_mb = imu_rot_world_from_bone(rot_model_from_sensor, np.swapaxes(rot_sensor_from_bone, -1, -2))
    acc_m = (rot_mi @ np.asarray(acc_imu_mps2, dtype=np.float64)[..., None])[..., 0]  # (..., 6, 3)
    return rot_mb, acc_m


# --- checks ------------------------------------------------------------------------------------------


def window_stats(window: PodWindow) -> WindowStats:
    """Orientation and acceleration spread of each pod over the window; non-finite samples dropped."""
    quat = np.asarray(window.quat_imu_from_sensor, dtype=np.float64)
    acc = np.asarray(window.acc_imu_mps2, dtype=np.float64)
    finite = np.all(np.isfinite(quat), axis=(1, 2)) & np.all(np.isfinite(acc), axis=(1, 2))
    finite &= np.all(np.linalg.norm(np.where(np.isfinite(quat), quat, 0.0), axis=-1) > 0.5, axis=1)
    t = window.t_s[finite]
    if t.size < 2:
        n_drop = int(np.count_nonzero(~finite))
        raise CalibrationRefused(
            "steady", f"only {t.size} usable pod samples ({n_drop} dropped as non-finite)"
        )
    rot = quat_to_matrix(quat[finite])  # (N, 6, 3, 3)
    mean = mean_rotation(rot)  # (6, 3, 3)
    spread = rotation_angle_deg(rot, mean[None]).max(axis=0)  # (6,)
    acc = acc[finite]
    return WindowStats(
        duration_s=float(t[-1] - t[0]),
        n_used=int(t.size),
        n_dropped=int(np.count_nonzero(~finite)),
        rot_imu_from_sensor_mean=mean,
        rotation_spread_deg=spread,
        acc_spread_mps2=np.linalg.norm(acc.std(axis=0), axis=-1),
        acc_mean_mps2=np.linalg.norm(acc.mean(axis=0), axis=-1),
    )


def check_steady(stats: WindowStats, settings: ImuCalibrationSettings, what: str) -> None:
    """Refuse a window that is too short, too gappy or not still; `what` names it in the reason."""
    s = settings
    if stats.duration_s < s.min_window_s:
        raise CalibrationRefused(
            "steady", f"{what}: {stats.duration_s:.2f} s of samples, need {s.min_window_s} s"
        )
    dropped = stats.n_dropped / (stats.n_used + stats.n_dropped)
    if dropped > s.max_dropped_fraction:
        raise CalibrationRefused(
            "steady",
            f"{what}: {stats.n_dropped} samples dropped ({dropped:.0%}), limit {s.max_dropped_fraction:.0%}",
        )
    for values, limit, label, unit in (
        (stats.rotation_spread_deg, s.max_rotation_spread_deg, "turned", "deg"),
        (stats.acc_spread_mps2, s.max_acc_spread_mps2, "acceleration spread", "m/s^2"),
        (stats.acc_mean_mps2, s.max_acc_mean_mps2, "mean acceleration", "m/s^2"),
    ):
        worst = int(np.argmax(values))
        if values[worst] > limit:
            raise CalibrationRefused(
                "steady",
                f"{what}: not held still, {IMU_SITE_ORDER[worst]} pod {label} {values[worst]:.2f} {unit} "
                f"(limit {limit} {unit})",
            )


def check_level(tilt_deg: np.ndarray, settings: ImuCalibrationSettings) -> None:
    """Refuse a T-pose whose segments are not where a T-pose puts them (tilt_deg (6,), segment_tilt_deg);
    the reason names every segment over the limit, so a bowed trunk reads differently from lowered arms."""
    off = [i for i in range(N_SITES) if tilt_deg[i] > settings.max_segment_tilt_deg]
    if not off:
        return
    names = {IMU_SITE_ORDER[i] for i in off}
    if names & {"pelvis", "head"}:
        hint = "stand upright"
    elif any("forearm" in n for n in names):
        hint = "arms straight out sideways"
    else:
        hint = "legs straight"
    listed = ", ".join(f"{IMU_SITE_ORDER[i].replace('_', ' ')} {tilt_deg[i]:.0f} deg" for i in off)
    raise CalibrationRefused(
        "level",
        f"not a T-pose ({hint}): {listed} off the T-pose orientation "
        f"(limit {settings.max_segment_tilt_deg:.0f} deg)",
    )


# --- the two calibration steps -----------------------------------------------------------------------


def headings_from_reference(
    window: PodWindow,
    rot_model_from_sensor_ref: np.ndarray = FLAT_FORWARD_ROT_MODEL_FROM_SENSOR,
    settings: ImuCalibrationSettings = DEFAULT_IMU_CALIBRATION_SETTINGS,
) -> np.ndarray:
    """Step 1: R_MI (6, 3, 3) from the pods held still in the known orientations (6, 3, 3)."""
    stats = window_stats(window)
    check_steady(stats, settings, "heading reference")
    return rot_model_from_imu_from_known(
        np.asarray(rot_model_from_sensor_ref), stats.rot_imu_from_sensor_mean
    )


def headings_from_tpose_nominal(
    rot_imu_from_sensor_tpose: np.ndarray, rot_model_from_bone_tpose: np.ndarray = TPOSE_ROT_MODEL_FROM_BONE
) -> np.ndarray:
    """Fallback step 1: R_MI (6, 3, 3) from the T-pose, taking every pod to sit at its nominal mounting."""
    known = np.asarray(rot_model_from_bone_tpose) @ nominal_rot_bone_from_sensor()
    return rot_model_from_imu_from_known(known, rot_imu_from_sensor_tpose)


def calibrate_imu(
    tpose: PodWindow,
    reference: PodWindow | None = None,
    rot_model_from_sensor_ref: np.ndarray = FLAT_FORWARD_ROT_MODEL_FROM_SENSOR,
    rot_model_from_bone_tpose: np.ndarray = TPOSE_ROT_MODEL_FROM_BONE,
    settings: ImuCalibrationSettings = DEFAULT_IMU_CALIBRATION_SETTINGS,
) -> ImuCalibration:
    """Both steps: headings from `reference` (or, if None, from the T-pose's nominal mountings), then
    R_SB from the held T-pose. Raises CalibrationRefused when a window is not steady or not level."""
    stats = window_stats(tpose)
    check_steady(stats, settings, "T-pose")
    tilt_deg = segment_tilt_deg(stats.rot_imu_from_sensor_mean)
    check_level(tilt_deg, settings)
    if reference is not None:
        rot_mi = headings_from_reference(reference, rot_model_from_sensor_ref, settings)
        source = "reference"
    else:
        rot_mi = headings_from_tpose_nominal(stats.rot_imu_from_sensor_mean, rot_model_from_bone_tpose)
        source = "tpose_nominal"
    rot_bone = np.array(rot_model_from_bone_tpose, dtype=np.float64)
    return ImuCalibration(
        rot_model_from_imu=rot_mi,
        rot_sensor_from_bone=sensor_from_bone(rot_mi, stats.rot_imu_from_sensor_mean, rot_bone),
        rot_model_from_bone_tpose=rot_bone,
        heading_source=source,
        tpose_stats=stats,
        segment_tilt_deg=tilt_deg,
    )
