"""The root tracker: a Kalman filter on the root's position and velocity in the CAMERA frame.

DESIGN.md "Tracker and camera dropout". A pure state machine (STYLE.md practice 5): `RootTracker(settings)`,
`.reset(...)`, `.update(...)` once per frame, the state in `.root_pos_camera_m` / `.root_vel_camera_mps`;
no I/O, no clock. Frame: the OpenCV left camera (x right, y down, z forward), metres, seconds.

State x = [p (3), v (3)]. Each frame, in this order:

1. Predict with constant acceleration over `dt_s`: p += v dt + a dt^2 / 2, v += a dt, where a is the pelvis
   sensor's gravity-free acceleration rotated into the camera frame. Process noise: white acceleration
   of std `acc_noise_mps2` (what the sensor's acceleration does not explain: noise, bias, the sensor
   point sitting 10 cm off the root joint).
2. Velocity measurement: the network's dT (per second), std `vel_noise_mps`.
3. Foot contact (max(contact_prob) > `contact_threshold`): a zero-velocity pseudo-measurement of the
   contact foot. With `foot_vel_root_rel_camera_mps` (2, 3) given (d/dt of foot minus root, in the camera
   frame, from the network's pose by FK), the foot standing still means v_root = -v_foot_rel; without it
   the simpler form is used: the network's dT again, with the tighter std `contact_vel_noise_mps` (a
   planted foot makes the network's velocity more trustworthy). Std `contact_vel_noise_mps` either way.
4. Position measurement: the network's T, std `pos_noise_m / conf_mean` (so R grows as 1 / conf^2 as the
   mean trunk keypoint confidence falls); NO update when conf_mean < `dropout_conf`: camera dropout,
   the filter carries the root on the IMU (steps 1-3).

The filter steps are filterpy's (DESIGN.md) written out for this H, which only ever picks the position or
the velocity block: half the tracker's time per frame (measured 338 -> 165 us), the same numbers
(tests/test_tracker.py runs filterpy beside it, so filterpy is a test dependency only).

Return from dropout without a jump, in two layers:
- the variance of T is inflated by `return_gain` on the first frame the camera is back after a dropout of
  at least `return_after_dropout_s`, and the inflation decays geometrically to 1 over `return_ramp_s`
  (0.5 s): the filter's P, large after the dropout, would otherwise take the whole innovation at once;
- a hard limit: the position correction applied by one T update is at most `max_correction_mps * dt_s`
  (the whole state correction of that update is scaled down with it), so the root never moves by more than
  that in one frame on top of its predicted motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from edge.errors import SiposeError

_I3 = np.eye(3)
_I6 = np.eye(6)
POS, VEL = slice(0, 3), slice(3, 6)  # the state's blocks; a measurement observes one of them


def kf_predict(
    x: np.ndarray, p_cov: np.ndarray, acc: np.ndarray, dt_s: float, acc_noise_mps2: float
) -> tuple[np.ndarray, np.ndarray]:
    """Constant-acceleration predict of x = [p, v] (6,), P (6, 6) over dt_s with acceleration `acc` (3,)
    and white acceleration noise: x = F x + B a, P = F P F^T + Q, Q = B B^T sigma^2 (filterpy's predict)."""
    f_mat = _I6.copy()
    f_mat[POS, VEL] = dt_s * _I3
    b_mat = np.vstack([0.5 * dt_s**2 * _I3, dt_s * _I3])  # (6, 3)
    x = f_mat @ x + b_mat @ acc
    p_cov = f_mat @ p_cov @ f_mat.T + (b_mat @ b_mat.T) * acc_noise_mps2**2
    return x, p_cov


def kf_update(
    x: np.ndarray, p_cov: np.ndarray, z: np.ndarray, var: float, block: slice
) -> tuple[np.ndarray, np.ndarray]:
    """Update with z (3,) observing x[block] with noise var * I: filterpy's update (Joseph form) with
    H = [I 0] or [0 I], written for that H (a few 3x3 and 6x3 products instead of generic 6x6 ones)."""
    s_mat = p_cov[block, block] + var * _I3
    k_gain = p_cov[:, block] @ np.linalg.inv(s_mat)  # (6, 3)
    x = x + k_gain @ (z - x[block])
    i_kh = _I6.copy()
    i_kh[:, block] -= k_gain
    p_cov = i_kh @ p_cov @ i_kh.T + var * (k_gain @ k_gain.T)
    return x, p_cov


class TrackerError(SiposeError):
    """Bad tracker settings or inputs of the wrong shape / not finite."""


@dataclass(frozen=True)
class TrackerSettings:
    """Noise figures and thresholds of the root tracker; units in the names."""

    acc_noise_mps2: float = 1.0  # process noise: white acceleration std not explained by the pelvis IMU
    # The three noise figures and max_correction_mps were tuned on 8 validation files (subjects 02, 39, 94;
    # stereo, dropout): TE 6.9 / 14.3 cm, against 48 / 56 cm with the first guesses (0.05, 0.15, 0.05, 1.0).
    # Trusting dT or the foot contact more during a camera dropout only made the drift worse (0.1-0.3).
    pos_noise_m: float = 0.01  # std of the camera position measurement at keypoint confidence 1
    vel_noise_mps: float = 0.5  # std of the network's dT
    contact_vel_noise_mps: float = 1.0  # std of the foot-contact velocity pseudo-measurement
    contact_threshold: float = 0.5  # max(contact_prob) above this: a foot is planted
    dropout_conf: float = 0.05  # mean trunk confidence below this: no position update (dropout)
    return_after_dropout_s: float = 0.1  # a dropout at least this long ramps the camera back in
    return_ramp_s: float = 0.5  # the variance inflation of T decays to 1 over this time
    return_gain: float = 100.0  # variance inflation of T on the first frame the camera is back
    max_correction_mps: float = 10.0  # one T update moves the position by at most this x dt_s
    initial_pos_std_m: float = 0.1  # std of the initial position (reset / first T)
    initial_vel_std_mps: float = 0.2  # std of the initial velocity

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise TrackerError(f"TrackerSettings.{f.name} = {value!r}, expected a finite number")
            if value < 0:
                raise TrackerError(f"TrackerSettings.{f.name} = {value!r}, expected >= 0")
        for name in ("pos_noise_m", "vel_noise_mps", "contact_vel_noise_mps", "max_correction_mps"):
            if getattr(self, name) <= 0:
                raise TrackerError(f"TrackerSettings.{name} = {getattr(self, name)!r}, expected > 0")
        if self.return_gain < 1:
            raise TrackerError(f"TrackerSettings.return_gain = {self.return_gain!r}, expected >= 1")
        if not 0 <= self.contact_threshold <= 1 or not 0 <= self.dropout_conf <= 1:
            raise TrackerError(
                f"contact_threshold = {self.contact_threshold}, dropout_conf = {self.dropout_conf}; "
                "expected both in [0, 1]"
            )


DEFAULT_TRACKER_SETTINGS = TrackerSettings()


def _vec3(name: str, value: object) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise TrackerError(f"{name} = {arr.tolist()!r}, expected 3 finite numbers")
    return arr


class RootTracker:
    """Kalman filter on root position + velocity (camera frame); see the module docstring."""

    def __init__(self, settings: TrackerSettings = DEFAULT_TRACKER_SETTINGS) -> None:
        self.settings = settings
        self._x = np.zeros(6)
        self._p_cov = np.eye(6)
        self.reset()

    # --- state ----------------------------------------------------------------------------------------

    def reset(
        self, root_pos_camera_m: np.ndarray | None = None, root_vel_camera_mps: np.ndarray | None = None
    ) -> None:
        """Forget everything; start from a known root state, or (None) from the first frame's network T."""
        s = self.settings
        self._x = np.zeros(6)
        self._p_cov = np.diag([s.initial_pos_std_m**2] * 3 + [s.initial_vel_std_mps**2] * 3)
        self._initialised = root_pos_camera_m is not None
        if root_pos_camera_m is not None:
            self._x[POS] = _vec3("root_pos_camera_m", root_pos_camera_m)
        if root_vel_camera_mps is not None:
            self._x[VEL] = _vec3("root_vel_camera_mps", root_vel_camera_mps)
        self._dropout_s = 0.0  # how long the camera has been out (0 while it sees the subject)
        self._since_return_s = math.inf  # time since the camera came back after a dropout
        self.last_pos_correction_m = 0.0  # |position change| applied by the last T update (diagnostic)

    @property
    def root_pos_camera_m(self) -> np.ndarray:
        """(3,) the filtered root position, camera frame."""
        return self._x[POS].copy()

    @property
    def root_vel_camera_mps(self) -> np.ndarray:
        """(3,) the filtered root velocity, camera frame."""
        return self._x[VEL].copy()

    @property
    def in_dropout(self) -> bool:
        """Whether the last frame had no usable keypoints."""
        return self._dropout_s > 0

    # --- one frame ------------------------------------------------------------------------------------

    def update(
        self,
        acc_camera_mps2: np.ndarray,
        t_net: np.ndarray,
        dt_net: np.ndarray,
        conf_mean: float,
        contact_prob: np.ndarray,
        dt_s: float,
        foot_vel_root_rel_camera_mps: np.ndarray | None = None,
    ) -> np.ndarray:
        """One frame: predict over `dt_s`, fuse dT, contact and T; returns root_pos_camera_m (3,).

        acc_camera_mps2 (3,): pelvis gravity-free acceleration, camera frame. t_net (3,) m: the camera
        position measurement (edge.fusion.step.position_measurement; the network's T before), dt_net
        (3,) m/s: the network's root position and velocity, camera frame. conf_mean: mean trunk keypoint
        confidence in [0, 1]. contact_prob (2,): left / right foot. foot_vel_root_rel_camera_mps (2, 3),
        optional: the feet's velocity relative to the root, camera frame.
        """
        s = self.settings
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise TrackerError(f"dt_s = {dt_s!r}, expected a positive number of seconds")
        acc = _vec3("acc_camera_mps2", acc_camera_mps2)
        t_net = _vec3("t_net", t_net)
        dt_net = _vec3("dt_net", dt_net)
        contact_prob = np.asarray(contact_prob, dtype=np.float64)
        if contact_prob.shape != (2,):
            raise TrackerError(f"contact_prob has shape {contact_prob.shape}, expected (2,)")
        conf_mean = float(conf_mean) if math.isfinite(conf_mean) else 0.0
        camera_sees = conf_mean >= s.dropout_conf

        if not self._initialised:
            self._x[POS] = t_net
            self._x[VEL] = dt_net
            self._initialised = True

        # 1. predict (constant acceleration over dt)
        x, p_cov = kf_predict(self._x, self._p_cov, acc, dt_s, s.acc_noise_mps2)

        # 2. the network's velocity
        x, p_cov = kf_update(x, p_cov, dt_net, s.vel_noise_mps**2, VEL)

        # 3. foot contact: zero-velocity pseudo-measurement of the planted foot
        if float(np.max(contact_prob)) > s.contact_threshold:
            if foot_vel_root_rel_camera_mps is not None:
                foot_vel = np.asarray(foot_vel_root_rel_camera_mps, dtype=np.float64)
                if foot_vel.shape != (2, 3):
                    raise TrackerError(
                        f"foot_vel_root_rel_camera_mps has shape {foot_vel.shape}, expected (2, 3)"
                    )
                z_vel = -foot_vel[int(np.argmax(contact_prob))]
            else:
                z_vel = dt_net
            if np.all(np.isfinite(z_vel)):
                x, p_cov = kf_update(x, p_cov, z_vel, s.contact_vel_noise_mps**2, VEL)

        # 4. the network's position, unless the camera is out
        self.last_pos_correction_m = 0.0
        if camera_sees:
            if self._dropout_s >= s.return_after_dropout_s:
                self._since_return_s = 0.0
            self._dropout_s = 0.0
            inflation = 1.0
            if self._since_return_s < s.return_ramp_s:
                inflation = s.return_gain ** (1.0 - self._since_return_s / s.return_ramp_s)
            var_m2 = (s.pos_noise_m / max(conf_mean, 1e-3)) ** 2 * inflation
            x_before = x
            x, p_cov = kf_update(x, p_cov, t_net, var_m2, POS)
            delta = x - x_before  # (6,)
            step_m = float(np.linalg.norm(delta[POS]))
            limit_m = s.max_correction_mps * dt_s
            if step_m > limit_m:
                x = x_before + delta * (limit_m / step_m)
                step_m = limit_m
            self.last_pos_correction_m = step_m
            self._since_return_s += dt_s
        else:
            self._dropout_s += dt_s
        self._x, self._p_cov = x, p_cov
        return self.root_pos_camera_m
