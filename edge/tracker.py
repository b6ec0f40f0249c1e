"""The root tracker: a Kalman filter on the root's position and velocity in the CAMERA frame.

DESIGN.md "Tracker and camera dropout". A pure state machine (STYLE.md practice 5): `RootTracker(settings)`,
`.reset(...)`, `.update(...)` once per frame, the state in `.root_pos_camera_m` / `.root_vel_camera_mps`;
no I/O, no clock. Frame: the OpenCV left camera (x right, y down, z forward), metres, seconds.

State x = [p (3), v (3)]. Each frame, in this order:

1. Predict with constant acceleration over `dt_s`: p += v dt + a dt^2 / 2, v += a dt, where a is the tracked
   point's gravity-free acceleration in the camera frame. edge.fusion.step tracks the pelvis pod's point
   (whose acceleration the pod measures) and moves the root's measurements there by the pod's lever arm.
   Process noise: white acceleration of std `acc_noise_mps2` (what the pod's acceleration does not
   explain: noise, bias, gravity leaking through a tilt error).
2. Velocity measurement: the network's dT (per second), std `vel_noise_mps`.
3. Foot contact (max(contact_prob) > `contact_threshold`): a zero-velocity pseudo-measurement of the
   contact foot. With `foot_vel_root_rel_camera_mps` (2, 3) given (d/dt of foot minus root, in the camera
   frame, from the network's pose by FK), the foot standing still means v_root = -v_foot_rel; without it
   the simpler form is used: the network's dT again, with the tighter std `contact_vel_noise_mps` (a
   planted foot makes the network's velocity more trustworthy). Std `contact_vel_noise_mps` either way.
4. Position measurement: the network's T, std `pos_noise_m / conf_mean` (so R grows as 1 / conf^2 as the
   mean trunk keypoint confidence falls); NO update when conf_mean < `dropout_conf`: camera dropout,
   the filter carries the root on the IMU (steps 1-3).

The filter steps are filterpy's (DESIGN.md) written out for this model. Every noise is isotropic (the same
on x, y and z), F acts on each axis alone and H picks the position or the velocity block, so the 6 x 6
covariance is always kron(P_axis, I3): the three axes share one 2 x 2 covariance P_axis = [[pp, pv], [pv,
vv]], and the filter is three 2-state filters with one covariance, in plain floats. The same numbers as
filterpy's 6-state filter (tests/test_tracker.py runs filterpy beside it, so filterpy is a test dependency
only); one frame went 150 -> 25 us.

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

Vec3 = tuple[float, float, float]
AxisCov = tuple[float, float, float]  # (pp, pv, vv): the covariance of one axis's (position, velocity)
POS, VEL = 0, 1  # the state's blocks; a measurement observes one of them


def kf_predict(
    pos: Vec3, vel: Vec3, cov: AxisCov, acc: Vec3, dt_s: float, acc_noise_mps2: float
) -> tuple[Vec3, Vec3, AxisCov]:
    """Constant-acceleration predict of (p, v) over dt_s with acceleration `acc` and white acceleration
    noise: x = F x + B a, P = F P F^T + Q with F = [[1, dt], [0, 1]], B = [dt^2 / 2, dt], Q = B B^T sigma^2
    (filterpy's predict, per axis)."""
    half_dt2 = 0.5 * dt_s * dt_s
    pos = tuple(p + v * dt_s + a * half_dt2 for p, v, a in zip(pos, vel, acc, strict=True))  # type: ignore[assignment]
    vel = tuple(v + a * dt_s for v, a in zip(vel, acc, strict=True))  # type: ignore[assignment]
    pp, pv, vv = cov
    q = acc_noise_mps2 * acc_noise_mps2
    cov = (
        pp + 2.0 * dt_s * pv + dt_s * dt_s * vv + half_dt2 * half_dt2 * q,
        pv + dt_s * vv + half_dt2 * dt_s * q,
        vv + dt_s * dt_s * q,
    )
    return pos, vel, cov


def kf_update(
    pos: Vec3, vel: Vec3, cov: AxisCov, z: Vec3, var: float, block: int
) -> tuple[Vec3, Vec3, AxisCov]:
    """Update with z observing the position (block POS) or the velocity (VEL) with noise var per axis:
    filterpy's update in Joseph form, P = (I - K H) P (I - K H)^T + K R K^T, per axis."""
    pp, pv, vv = cov
    # o: the observed component's variance, c: the covariance, u: the unobserved one's variance
    o, u = (pp, vv) if block == POS else (vv, pp)
    s = o + var
    k_obs, k_other = o / s, pv / s
    observed, other = (pos, vel) if block == POS else (vel, pos)
    innovation = [zi - xi for zi, xi in zip(z, observed, strict=True)]
    observed = tuple(xi + k_obs * e for xi, e in zip(observed, innovation, strict=True))  # type: ignore[assignment]
    other = tuple(xi + k_other * e for xi, e in zip(other, innovation, strict=True))  # type: ignore[assignment]
    o_new = (1.0 - k_obs) ** 2 * o + var * k_obs * k_obs
    c_new = (1.0 - k_obs) * (pv - o * k_other) + var * k_obs * k_other
    u_new = u - 2.0 * k_other * pv + k_other * k_other * (o + var)
    if block == POS:
        return observed, other, (o_new, c_new, u_new)
    return other, observed, (u_new, c_new, o_new)


class TrackerError(SiposeError):
    """Bad tracker settings or inputs of the wrong shape / not finite."""


@dataclass(frozen=True)
class TrackerSettings:
    """Noise figures and thresholds of the root tracker; units in the names."""

    # The noise figures and max_correction_mps were tuned on 8 validation files (subjects 02, 39, 94;
    # stereo, dropout): TE 6.9 / 14.3 cm, against 48 / 56 cm with the first guesses (0.05, 0.15, 0.05, 1.0).
    # Trusting dT or the foot contact more during a camera dropout only made the drift worse (0.1-0.3).
    # acc_noise_mps2 was 1.0 while the pod's acceleration was taken as the root's; 0.1 since (models/
    # README.md, "The 2 s camera dropout"): TE with the camera / during a 2 s dropout 6.04 / 21.6 -> 4.45 /
    # 17.8 cm on the validation subjects, 5.14 / 30.4 -> 3.95 / 18.4 cm on training subjects 01, 16, 60.
    acc_noise_mps2: float = 0.1  # process noise: white acceleration std not explained by the pelvis IMU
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


def _vec3(name: str, value: object) -> Vec3:
    """3 finite floats from an array-like (the tracker's inputs), or TrackerError."""
    try:
        x, y, z = (float(v) for v in np.asarray(value, dtype=np.float64).reshape(-1).tolist())
    except (ValueError, TypeError):
        raise TrackerError(f"{name} = {np.asarray(value).tolist()!r}, expected 3 finite numbers") from None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)) or np.ndim(value) != 1:
        raise TrackerError(f"{name} = {np.asarray(value).tolist()!r}, expected 3 finite numbers")
    return x, y, z


class RootTracker:
    """Kalman filter on root position + velocity (camera frame); see the module docstring."""

    def __init__(self, settings: TrackerSettings = DEFAULT_TRACKER_SETTINGS) -> None:
        self.settings = settings
        self.reset()

    # --- state ----------------------------------------------------------------------------------------

    def reset(
        self, root_pos_camera_m: np.ndarray | None = None, root_vel_camera_mps: np.ndarray | None = None
    ) -> None:
        """Forget everything; start from a known root state, or (None) from the first frame's network T."""
        s = self.settings
        self._pos: Vec3 = (0.0, 0.0, 0.0)
        self._vel: Vec3 = (0.0, 0.0, 0.0)
        self._cov: AxisCov = (s.initial_pos_std_m**2, 0.0, s.initial_vel_std_mps**2)
        self._initialised = root_pos_camera_m is not None
        if root_pos_camera_m is not None:
            self._pos = _vec3("root_pos_camera_m", root_pos_camera_m)
        if root_vel_camera_mps is not None:
            self._vel = _vec3("root_vel_camera_mps", root_vel_camera_mps)
        self._dropout_s = 0.0  # how long the camera has been out (0 while it sees the subject)
        self._since_return_s = math.inf  # time since the camera came back after a dropout
        self.last_pos_correction_m = 0.0  # |position change| applied by the last T update (diagnostic)

    @property
    def root_pos_camera_m(self) -> np.ndarray:
        """(3,) the filtered root position, camera frame."""
        return np.array(self._pos)

    @property
    def root_vel_camera_mps(self) -> np.ndarray:
        """(3,) the filtered root velocity, camera frame."""
        return np.array(self._vel)

    @property
    def covariance(self) -> np.ndarray:
        """(6, 6) the state covariance of [p, v] (kron(P_axis, I3); see the module docstring)."""
        pp, pv, vv = self._cov
        return np.kron(np.array([[pp, pv], [pv, vv]]), np.eye(3))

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
        contact = np.asarray(contact_prob, dtype=np.float64)
        if contact.shape != (2,):
            raise TrackerError(f"contact_prob has shape {contact.shape}, expected (2,)")
        contact_l, contact_r = contact.tolist()
        conf_mean = float(conf_mean) if math.isfinite(conf_mean) else 0.0
        camera_sees = conf_mean >= s.dropout_conf

        if not self._initialised:
            self._pos, self._vel = t_net, dt_net
            self._initialised = True

        # 1. predict (constant acceleration over dt)
        pos, vel, cov = kf_predict(self._pos, self._vel, self._cov, acc, dt_s, s.acc_noise_mps2)

        # 2. the network's velocity
        pos, vel, cov = kf_update(pos, vel, cov, dt_net, s.vel_noise_mps**2, VEL)

        # 3. foot contact: zero-velocity pseudo-measurement of the planted foot
        if max(contact_l, contact_r) > s.contact_threshold:
            z_vel: Vec3 | None = dt_net
            if foot_vel_root_rel_camera_mps is not None:
                foot_vel = np.asarray(foot_vel_root_rel_camera_mps, dtype=np.float64)
                if foot_vel.shape != (2, 3):
                    raise TrackerError(
                        f"foot_vel_root_rel_camera_mps has shape {foot_vel.shape}, expected (2, 3)"
                    )
                planted = foot_vel[0 if contact_l >= contact_r else 1].tolist()
                z_vel = (-planted[0], -planted[1], -planted[2]) if all(map(math.isfinite, planted)) else None
            if z_vel is not None:
                pos, vel, cov = kf_update(pos, vel, cov, z_vel, s.contact_vel_noise_mps**2, VEL)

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
            pos_before, vel_before = pos, vel
            pos, vel, cov = kf_update(pos, vel, cov, t_net, var_m2, POS)
            step_m = math.dist(pos, pos_before)
            limit_m = s.max_correction_mps * dt_s
            if step_m > limit_m:  # the whole state correction scaled down with the position's
                scale = limit_m / step_m
                pos = tuple(b + (a - b) * scale for a, b in zip(pos, pos_before, strict=True))  # type: ignore[assignment]
                vel = tuple(b + (a - b) * scale for a, b in zip(vel, vel_before, strict=True))  # type: ignore[assignment]
                step_m = limit_m
            self.last_pos_correction_m = step_m
            self._since_return_s += dt_s
        else:
            self._dropout_s += dt_s
        self._pos, self._vel, self._cov = pos, vel, cov
        return np.array(pos)
