"""The root tracker: a Kalman filter on position, velocity and acceleration bias in the CAMERA frame.

DESIGN.md "Tracker and camera dropout". A pure state machine (STYLE.md practice 5): `RootTracker(settings)`,
`.reset(...)`, `.update(...)` once per frame, the state in `.root_pos_camera_m` / `.root_vel_camera_mps` /
`.acc_bias_camera_mps2`; no I/O, no clock. Frame: the OpenCV left camera (x right, y down, z forward),
metres, seconds.

State x = [p (3), v (3), b (3)]: position, velocity, and the bias of the measured acceleration. Each frame,
in this order:

1. Predict with constant acceleration over `dt_s`: p += v dt + (a - b) dt^2 / 2, v += (a - b) dt, where a
   is the tracked point's gravity-free acceleration as measured, in the camera frame. edge.fusion.step
   tracks the pelvis pod's point (whose acceleration the pod measures) and moves the root's measurements
   there by the pod's lever arm. Process noise: white acceleration of std `acc_noise_mps2` (the
   accelerometer's noise), and a random walk of the bias, `acc_bias_walk_mps2_per_sqrt_s`: gravity leaking
   through the pod's slowly wandering tilt error (0.5 deg is 0.09 m/s^2). While the camera sees the
   subject, the position updates learn the bias; during a dropout the prediction takes it out.
2. Velocity measurement: the network's dT (per second), std `vel_noise_mps`.
3. Foot contact (max(contact_prob) > `contact_threshold`): a zero-velocity pseudo-measurement of the
   contact foot. With `foot_vel_root_rel_camera_mps` (2, 3) given (d/dt of foot minus root, in the camera
   frame, from the network's pose by FK), the foot standing still means v_root = -v_foot_rel; without it
   the simpler form is used: the network's dT again, with the tighter std `contact_vel_noise_mps` (a
   planted foot makes the network's velocity more trustworthy). Std `contact_vel_noise_mps` either way.
4. Position measurement: the network's T, std `pos_noise_m / conf_mean` (so R grows as 1 / conf^2 as the
   mean trunk keypoint confidence falls); NO update when conf_mean < `dropout_conf`: camera dropout,
   the filter carries the root on the IMU (steps 1-3).

5. Physics, after the updates: the frame's whole correction (everything the updates moved the position
   beyond the prediction) is at most `max_correction_mps * dt_s` (`return_max_correction_mps` while the
   camera returns after a dropout); the speed at most `max_speed_mps` (and an
   input acceleration beyond `max_acc_mps2` is clipped); with a floor (`set_floor`) and the feet's
   positions given, the planted foot is pulled to the floor's height (`floor_gain_per_s`) and no foot
   goes below it. So bad IMU input or a long dropout never ends in a free fall, and a camera that returns
   after a long dropout pulls the root back over some frames.

The filter steps are filterpy's (DESIGN.md) written out for this model. Every noise is isotropic (the same
on x, y and z), F acts on each axis alone and H picks the position or the velocity block, so the 9 x 9
covariance is always kron(P_axis, I3): the three axes share one 3 x 3 covariance P_axis of (p, v, b), and
the filter is three 3-state filters with one covariance, in plain floats. The same numbers as filterpy's
9-state filter (tests/test_tracker.py runs filterpy beside it, so filterpy is a test dependency only).

6. The output: with a planted foot (the same foot as the frame before) and the feet's positions given,
   the root is hung from that foot, which stays where it was planted and moves at most
   `contact_slide_mps * dt_s` a frame toward where the filter's position puts it (a foot lock), so the
   frame-to-frame noise of the pose and the camera does not make the feet slide. The filter itself is
   not changed (`filter_pos_camera_m`): it keeps the camera's full weight. The output is continuous: a
   newly planted foot is anchored where the output has it, and without a lock the output returns to the
   filter at that same rate.

After a long dropout the position's std (`position_std_m`) has grown; past `uncertain_std_m` the state
says so (`root_uncertain`, sent as PoseFlags.ROOT_UNCERTAIN).

Return from dropout without a jump, in two layers:
- the variance of T is inflated by `return_gain` on the first frame the camera is back after a dropout of
  at least `return_after_dropout_s`, and the inflation decays geometrically to 1 over `return_ramp_s`
  (0.5 s): the filter's P, large after the dropout, would otherwise take the whole innovation at once;
- a hard limit (step 5): from the return until the first frame whose whole correction fits under
  `return_max_correction_mps * dt_s`, the correction is scaled down to that, so the root never moves by
  more than that in one frame on top of its predicted motion; T then updates the position alone (a velocity
  learnt from the catch-up would carry the root past the truth). Otherwise the limit is
  `max_correction_mps`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from edge.errors import SiposeError

Vec3 = tuple[float, float, float]
State = tuple[Vec3, Vec3, Vec3]  # (p, v, b), each over the x, y, z axes
# The 3 x 3 covariance of one axis's (p, v, b), shared by the axes: its upper triangle, row by row
AxisCov = tuple[float, float, float, float, float, float]  # (pp, pv, pb, vv, vb, bb)
POS, VEL, BIAS = 0, 1, 2  # the state's blocks; a measurement observes POS or VEL
_ENTRIES = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # AxisCov's (row, column)
_INDEX = ((0, 1, 2), (1, 3, 4), (2, 4, 5))  # (row, column) -> AxisCov's position


def axis_cov_matrix(cov: AxisCov) -> np.ndarray:
    """The (3, 3) matrix of an AxisCov."""
    return np.array([[cov[_INDEX[i][j]] for j in range(3)] for i in range(3)])


def kf_predict(
    x: State, cov: AxisCov, acc: Vec3, dt_s: float, acc_noise_mps2: float, bias_walk_mps2_per_sqrt_s: float
) -> tuple[State, AxisCov]:
    """Constant-acceleration predict over dt_s with the measured acceleration `acc` less the bias:
    x = F x + B a, P = F P F^T + Q, F = [[1, dt, -dt^2/2], [0, 1, -dt], [0, 0, 1]], B = [dt^2/2, dt, 0],
    Q = B B^T sigma_a^2 + diag(0, 0, sigma_b^2 dt) (filterpy's predict, per axis; F P F^T written out)."""
    pos, vel, bias = x
    h = 0.5 * dt_s * dt_s
    acc_free = [a - b for a, b in zip(acc, bias, strict=True)]
    pos = tuple(p + v * dt_s + a * h for p, v, a in zip(pos, vel, acc_free, strict=True))  # type: ignore[assignment]
    vel = tuple(v + a * dt_s for v, a in zip(vel, acc_free, strict=True))  # type: ignore[assignment]
    pp, pv, pb, vv, vb, bb = cov
    # rows of F P
    fp00, fp01, fp02 = pp + dt_s * pv - h * pb, pv + dt_s * vv - h * vb, pb + dt_s * vb - h * bb
    fp11, fp12 = vv - dt_s * vb, vb - dt_s * bb
    q = acc_noise_mps2 * acc_noise_mps2
    cov = (
        fp00 + dt_s * fp01 - h * fp02 + h * h * q,
        fp01 - dt_s * fp02 + h * dt_s * q,
        fp02,
        fp11 - dt_s * fp12 + dt_s * dt_s * q,
        fp12,
        bb + bias_walk_mps2_per_sqrt_s * bias_walk_mps2_per_sqrt_s * dt_s,
    )
    return (pos, vel, bias), cov


def kf_update(
    x: State, cov: AxisCov, z: Vec3, var: float, block: int, observed_only: bool = False
) -> tuple[State, AxisCov]:
    """Update with z observing the position (block POS) or the velocity (VEL) with noise var per axis:
    filterpy's update in Joseph form, P = (I - K H) P (I - K H)^T + K R K^T, per axis. With c = P H^T (the
    observed column) and s = H P H^T + R, K = c / s and that form is P - K c^T - c K^T + s K K^T.
    `observed_only`: the gain only on the observed block (the others' rows of K zero); the Joseph form
    stays exact for any gain, so P is still the covariance of the state it gives."""
    c = tuple(cov[_INDEX[i][block]] for i in range(3))
    s = c[block] + var
    k = tuple(ci / s if not observed_only or i == block else 0.0 for i, ci in enumerate(c))
    innovation = [zi - xi for zi, xi in zip(z, x[block], strict=True)]
    x = tuple(tuple(xi + kj * e for xi, e in zip(x[j], innovation, strict=True)) for j, kj in enumerate(k))  # type: ignore[assignment]
    cov = tuple(
        p - k[i] * c[j] - c[i] * k[j] + s * k[i] * k[j] for p, (i, j) in zip(cov, _ENTRIES, strict=True)
    )  # type: ignore[assignment]
    return x, cov


def _limit_correction(before: State, after: State, limit_m: float) -> State:
    """`after`, with the whole state change from `before` scaled down so the position moves <= limit_m."""
    step_m = math.dist(after[POS], before[POS])
    if step_m <= limit_m:
        return after
    scale = limit_m / step_m
    return tuple(
        tuple(b + (a - b) * scale for a, b in zip(block, block_before, strict=True))
        for block, block_before in zip(after, before, strict=True)
    )  # type: ignore[return-value]


def _limit_speed(x: State, max_speed_mps: float) -> State:
    """The state with its velocity scaled down to at most max_speed_mps."""
    speed = math.hypot(*x[VEL])
    if speed <= max_speed_mps:
        return x
    return (x[POS], tuple(v * max_speed_mps / speed for v in x[VEL]), x[BIAS])  # type: ignore[return-value]


def _on_floor(
    x: State,
    floor: tuple[Vec3, float],
    feet_rel_m: np.ndarray,
    planted: int | None,
    gain: float,
    max_lift_m: float = math.inf,
) -> State:
    """The floor as physics: the planted foot's height pulled toward the floor by `gain` (of the gap, this
    frame), then no foot below it (the position raised, a downward velocity stopped). feet_rel_m (2, 3):
    the feet relative to the tracked point; floor (up, offset): up . p = offset on the floor."""
    up, offset = floor
    pos, vel, bias = x
    feet = np.asarray(feet_rel_m, dtype=np.float64).reshape(2, 3)
    if not np.all(np.isfinite(feet)):
        return x
    base = sum(u * p for u, p in zip(up, pos, strict=True)) - offset
    heights = [base + float(np.dot(up, f)) for f in feet]  # each foot above the floor, m
    lift = 0.0
    if planted is not None:
        lift = -gain * heights[planted]
    lift = max(lift, -min(heights))  # after it, the lowest foot is at or above the floor...
    lift = min(
        lift, max_lift_m
    )  # ...or rises toward it by at most max_lift_m: a wrong pose must not throw it
    if lift == 0.0:
        return x
    pos = tuple(p + lift * u for p, u in zip(pos, up, strict=True))  # type: ignore[assignment]
    v_up = sum(v * u for v, u in zip(vel, up, strict=True))
    if lift > 0 and v_up < 0:  # stopped by the floor
        vel = tuple(v - v_up * u for v, u in zip(vel, up, strict=True))  # type: ignore[assignment]
    return (pos, vel, bias)  # type: ignore[return-value]


class TrackerError(SiposeError):
    """Bad tracker settings or inputs of the wrong shape / not finite."""


@dataclass(frozen=True)
class TrackerSettings:
    """Noise figures and thresholds of the root tracker; units in the names."""

    # The noise figures and max_correction_mps were tuned on 8 validation files (subjects 02, 39, 94;
    # stereo, dropout): TE 6.9 / 14.3 cm, against 48 / 56 cm with the first guesses (0.05, 0.15, 0.05, 1.0).
    # Trusting dT or the foot contact more during a camera dropout only made the drift worse (0.1-0.3).
    # The acceleration terms (models/README.md, "The 2 s camera dropout": TE with the camera / during a 2 s
    # dropout on the validation subjects): 1.0 m/s^2 while the pod's acceleration was taken as the root's
    # (6.04 / 21.6 cm); 0.1 on the pod's point (4.45 / 17.8 cm); 0.05 with the bias state (3.62 / 11.4 cm).
    # With the network of encoding v2, whose contact output works (F1 about 0.8), the contact terms were
    # tuned on the TRAINING subjects 01, 16, 60 (stereo / dropout, 10 s a file): the contact std 1.0 -> 0.15
    # m/s took the dropout TE from 35.7 to 10.5 cm (15 s a file); the foot lock's contact_slide_mps 0 / 0.2 /
    # 0.5 / 1.0 m/s gave stereo TE 5.6 / 8.1 / 5.9 / 5.6 cm against FS 19.7 / 9.1 / 12.1 / 15.6 mm. Trusting
    # the camera less (pos_noise_m 0.02) cost TE (9.0 cm) for no FS.
    acc_noise_mps2: float = 0.05  # process noise: white acceleration std not explained by the pelvis IMU
    # The acceleration's bias (the tilt error's gravity): its prior std and its random walk. 0 and 0: none.
    acc_bias_std_mps2: float = 0.1
    acc_bias_walk_mps2_per_sqrt_s: float = 0.001
    pos_noise_m: float = 0.01  # std of the camera position measurement at keypoint confidence 1
    vel_noise_mps: float = 0.5  # std of the network's dT
    contact_vel_noise_mps: float = 0.15  # std of the foot-contact velocity pseudo-measurement
    contact_threshold: float = 0.5  # max(contact_prob) above this: a foot is planted
    dropout_conf: float = 0.05  # mean trunk confidence below this: no position update (dropout)
    return_after_dropout_s: float = 0.1  # a dropout at least this long ramps the camera back in
    return_ramp_s: float = 0.5  # the variance inflation of T decays to 1 over this time
    return_gain: float = 100.0  # variance inflation of T on the first frame the camera is back
    # A frame's updates (dT, contact, T) move the position by at most this x dt_s beyond the prediction.
    max_correction_mps: float = 10.0
    # ... and by at most this while the camera returns after a dropout, until the first frame whose
    # correction fits under it: 1.5 m/s is 2.5 cm a frame at 60 Hz, so the root walks back over some
    # frames, never jumps (the plain limit let it move 1.22 m in 9 frames after a 12 s dropout).
    return_max_correction_mps: float = 1.5
    # Physics: the body's point moves slower than this, and an acceleration input beyond this is a bad
    # IMU sample (clipped to it), so bad input cannot throw the root into a free fall at 27 m/s.
    max_speed_mps: float = 6.0
    max_acc_mps2: float = 40.0
    # The floor (set_floor): a planted foot's height is pulled to the floor at this rate (1/s; the part of
    # the gap closed per second), and no foot goes below it. 0: no pull, the hard limit only.
    floor_gain_per_s: float = 0.0  # 0: a subject may stand on a box or a stair (CMU subject 01 does)
    # The planted foot stays put: while a foot is planted (the same foot as the frame before), it moves at
    # most this fast in the camera frame, and the root follows the pose from it (a foot lock). So the feet do
    # not slide with the frame-to-frame noise of the pose and the camera; the filter's pull is felt at this
    # rate. 0: no lock, the default: with today's pose noise the root hung from the planted foot jumps by up
    # to 10 cm a frame (the validation subjects' largest step beyond the true motion: 9-21 cm at 0.5 m/s).
    contact_slide_mps: float = 0.0
    # Past this position std (per axis, m) the root is uncertain (`root_uncertain`; PoseFlags.ROOT_UNCERTAIN):
    # a long dropout's state, honest about itself.
    uncertain_std_m: float = 0.2
    initial_pos_std_m: float = 0.1  # std of the initial position (reset / first T)
    initial_vel_std_mps: float = 0.2  # std of the initial velocity

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise TrackerError(f"TrackerSettings.{f.name} = {value!r}, expected a finite number")
            if value < 0:
                raise TrackerError(f"TrackerSettings.{f.name} = {value!r}, expected >= 0")
        for name in (
            "pos_noise_m",
            "vel_noise_mps",
            "contact_vel_noise_mps",
            "max_correction_mps",
            "return_max_correction_mps",
            "max_speed_mps",
            "max_acc_mps2",
            "uncertain_std_m",
        ):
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
    """Kalman filter on position, velocity and acceleration bias (camera frame); see the module docstring."""

    def __init__(self, settings: TrackerSettings = DEFAULT_TRACKER_SETTINGS) -> None:
        self.settings = settings
        self._floor: tuple[Vec3, float] | None = None  # (up, offset): up . p = offset on the floor
        self.reset()

    def set_floor(self, up_camera: np.ndarray | None, floor_m: float = 0.0) -> None:
        """The calibrated floor in the camera frame: the points p on it have up_camera . p = floor_m
        (up_camera: the world's unit up vector, camera frame); None: no floor. Kept over `reset`."""
        if up_camera is None:
            self._floor = None
            return
        up = np.asarray(_vec3("up_camera", up_camera))
        norm = float(np.linalg.norm(up))
        if not 0.5 < norm < 2.0 or not math.isfinite(floor_m):
            raise TrackerError(f"set_floor: up {up.tolist()} is not a unit vector or floor_m is {floor_m}")
        self._floor = (tuple((up / norm).tolist()), float(floor_m))  # type: ignore[assignment]

    # --- state ----------------------------------------------------------------------------------------

    def reset(
        self, root_pos_camera_m: np.ndarray | None = None, root_vel_camera_mps: np.ndarray | None = None
    ) -> None:
        """Forget everything; start from a known root state, or (None) from the first frame's network T."""
        s = self.settings
        zero: Vec3 = (0.0, 0.0, 0.0)
        pos, vel = zero, zero
        self._cov: AxisCov = (
            s.initial_pos_std_m**2,
            0.0,
            0.0,
            s.initial_vel_std_mps**2,
            0.0,
            s.acc_bias_std_mps2**2,
        )
        self._initialised = root_pos_camera_m is not None
        if root_pos_camera_m is not None:
            pos = _vec3("root_pos_camera_m", root_pos_camera_m)
        if root_vel_camera_mps is not None:
            vel = _vec3("root_vel_camera_mps", root_vel_camera_mps)
        self._x: State = (pos, vel, zero)
        self._out: Vec3 = pos  # the output position (the foot lock's)
        self._dropout_s = 0.0  # how long the camera has been out (0 while it sees the subject)
        self._since_return_s = math.inf  # time since the camera came back after a dropout
        self._returning = False  # the camera is back after a dropout and the root not yet caught up
        self._anchor: tuple[int, Vec3] | None = None  # (foot, its position, camera frame) while planted
        self._offset: Vec3 = zero  # the output minus the filter's position (the foot lock's)
        self.last_pos_correction_m = 0.0  # |position change| applied by the last frame's updates (diagnostic)

    @property
    def root_pos_camera_m(self) -> np.ndarray:
        """(3,) the tracked position, camera frame: the filter's, or with a planted foot the foot lock's
        (what `update` returned)."""
        return np.array(self._out)

    @property
    def filter_pos_camera_m(self) -> np.ndarray:
        """(3,) the filter's own position estimate, camera frame (before the foot lock)."""
        return np.array(self._x[POS])

    @property
    def root_vel_camera_mps(self) -> np.ndarray:
        """(3,) the filtered root velocity, camera frame."""
        return np.array(self._x[VEL])

    @property
    def acc_bias_camera_mps2(self) -> np.ndarray:
        """(3,) the estimated bias of the measured acceleration, camera frame."""
        return np.array(self._x[BIAS])

    @property
    def covariance(self) -> np.ndarray:
        """(9, 9) the state covariance of [p, v, b] (kron(P_axis, I3); see the module docstring)."""
        return np.kron(axis_cov_matrix(self._cov), np.eye(3))

    @property
    def position_std_m(self) -> float:
        """The position's standard deviation per axis (m): how far the estimate may be off."""
        return math.sqrt(max(self._cov[0], 0.0))

    @property
    def root_uncertain(self) -> bool:
        """Whether the position std exceeds `uncertain_std_m` (after a long dropout)."""
        return self.position_std_m > self.settings.uncertain_std_m

    @property
    def in_dropout(self) -> bool:
        """Whether the last frame had no usable keypoints."""
        return self._dropout_s > 0

    # --- one frame ------------------------------------------------------------------------------------

    def _foot_lock(
        self, pos_filter: Vec3, feet_rel_m: np.ndarray, contact_l: float, contact_r: float, slide_m: float
    ) -> Vec3:
        """The output position, the filter's plus an offset that keeps the output continuous: while a foot
        stays planted it is held where it was planted, moving at most slide_m this frame toward where the
        filter's position puts it, and the root hangs from it; otherwise (and from one planted foot to the
        other) the offset shrinks by at most slide_m a frame. The filter itself is not changed, so it keeps
        the camera's full weight."""
        s = self.settings
        feet = np.asarray(feet_rel_m, dtype=np.float64).reshape(2, 3)
        planted: int | None = None
        if max(contact_l, contact_r) > s.contact_threshold and np.all(np.isfinite(feet)):
            planted = 0 if contact_l >= contact_r else 1
            # hysteresis: keep the anchored foot while it is still planted
            if self._anchor is not None and (contact_l, contact_r)[self._anchor[0]] > s.contact_threshold:
                planted = self._anchor[0]
        offset = self._offset
        if planted is not None and self._anchor is not None and self._anchor[0] == planted:
            rel = feet[planted].tolist()
            anchor = self._anchor[1]
            step = [
                p + r - a for p, r, a in zip(pos_filter, rel, anchor, strict=True)
            ]  # toward the filter's foot
            norm = math.hypot(*step)
            if norm > slide_m:
                step = [d * slide_m / norm for d in step]
            out = tuple(a + d - r for a, d, r in zip(anchor, step, rel, strict=True))
            offset = tuple(o - p for o, p in zip(out, pos_filter, strict=True))
        else:  # no lock this frame: the offset shrinks toward the filter, by at most slide_m
            norm = math.hypot(*offset)
            if norm > 0:
                offset = tuple(o * max(0.0, 1.0 - slide_m / norm) for o in offset)
        self._offset = offset  # type: ignore[assignment]
        out = tuple(p + o for p, o in zip(pos_filter, offset, strict=True))
        # a newly planted foot is anchored where the output puts it, so the output does not jump
        self._anchor = (
            None
            if planted is None
            else (planted, tuple(o + r for o, r in zip(out, feet[planted].tolist(), strict=True)))
        )  # type: ignore[assignment]
        return out  # type: ignore[return-value]

    def update(
        self,
        acc_camera_mps2: np.ndarray,
        t_net: np.ndarray,
        dt_net: np.ndarray,
        conf_mean: float,
        contact_prob: np.ndarray,
        dt_s: float,
        foot_vel_root_rel_camera_mps: np.ndarray | None = None,
        feet_rel_camera_m: np.ndarray | None = None,
    ) -> np.ndarray:
        """One frame: predict over `dt_s`, fuse dT, contact and T, hold it to physics; returns
        root_pos_camera_m (3,).

        acc_camera_mps2 (3,): pelvis gravity-free acceleration, camera frame. t_net (3,) m: the camera
        position measurement (edge.fusion.step.position_measurement; the network's T before), dt_net
        (3,) m/s: the network's root position and velocity, camera frame. conf_mean: mean trunk keypoint
        confidence in [0, 1]. contact_prob (2,): left / right foot. foot_vel_root_rel_camera_mps (2, 3),
        optional: the feet's velocity relative to the root, camera frame. feet_rel_camera_m (2, 3), optional:
        the feet's positions relative to the tracked point, camera frame, for the floor (set_floor).
        """
        s = self.settings
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise TrackerError(f"dt_s = {dt_s!r}, expected a positive number of seconds")
        acc = _vec3("acc_camera_mps2", acc_camera_mps2)
        acc_norm = math.hypot(*acc)
        if acc_norm > s.max_acc_mps2:  # a bad IMU sample: clipped, not integrated as it is
            acc = tuple(a * s.max_acc_mps2 / acc_norm for a in acc)  # type: ignore[assignment]
        t_net = _vec3("t_net", t_net)
        dt_net = _vec3("dt_net", dt_net)
        contact = np.asarray(contact_prob, dtype=np.float64)
        if contact.shape != (2,):
            raise TrackerError(f"contact_prob has shape {contact.shape}, expected (2,)")
        contact_l, contact_r = contact.tolist()
        conf_mean = float(conf_mean) if math.isfinite(conf_mean) else 0.0
        camera_sees = conf_mean >= s.dropout_conf

        if not self._initialised:
            self._x = (t_net, dt_net, self._x[BIAS])
            self._initialised = True

        # 1. predict (constant acceleration over dt)
        x, cov = kf_predict(self._x, self._cov, acc, dt_s, s.acc_noise_mps2, s.acc_bias_walk_mps2_per_sqrt_s)
        predicted = x

        # 2. the network's velocity
        x, cov = kf_update(x, cov, dt_net, s.vel_noise_mps**2, VEL)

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
                x, cov = kf_update(x, cov, z_vel, s.contact_vel_noise_mps**2, VEL)

        # 4. the camera's position, unless the camera is out
        limit_m = (s.return_max_correction_mps if self._returning else s.max_correction_mps) * dt_s
        if camera_sees:
            if self._dropout_s >= s.return_after_dropout_s:
                self._since_return_s = 0.0
                self._returning = True
                limit_m = s.return_max_correction_mps * dt_s
            self._dropout_s = 0.0
            inflation = 1.0
            if self._since_return_s < s.return_ramp_s:
                inflation = s.return_gain ** (1.0 - self._since_return_s / s.return_ramp_s)
            var_m2 = (s.pos_noise_m / max(conf_mean, 1e-3)) ** 2 * inflation
            x_full, cov_full = kf_update(x, cov, t_net, var_m2, POS)
            if math.dist(x_full[POS], predicted[POS]) <= limit_m:
                x, cov = x_full, cov_full
                self._returning = False  # caught up
            elif self._returning:  # catching up: on the position alone, or v learns the catch-up
                x, cov = kf_update(x, cov, t_net, var_m2, POS, observed_only=True)
            else:
                x, cov = x_full, cov_full
            self._since_return_s += dt_s
        else:
            self._dropout_s += dt_s

        # 5. physics: the frame's correction bounded, the speed bounded, the feet on or above the floor
        x = _limit_correction(predicted, x, limit_m)
        self.last_pos_correction_m = math.dist(x[POS], predicted[POS])
        if feet_rel_camera_m is not None and self._floor is not None:
            planted = None
            if max(contact_l, contact_r) > s.contact_threshold:
                planted = 0 if contact_l >= contact_r else 1
            # raised by at most this frame's own fall plus the return limit: the feet come from the network's
            # pose, which can be wrong by a metre (a kneel seen as a standing pose) and must not throw the
            # root up in one frame, while a root that falls (bad IMU input) is stopped at once
            up = self._floor[0]
            fall_m = max(0.0, sum(u * (a - b) for u, a, b in zip(up, self._x[POS], x[POS], strict=True)))
            x = _on_floor(
                x,
                self._floor,
                feet_rel_camera_m,
                planted,
                min(1.0, s.floor_gain_per_s * dt_s),
                fall_m + s.return_max_correction_mps * dt_s,
            )
        out = x[POS]
        if feet_rel_camera_m is not None and s.contact_slide_mps > 0:
            out = self._foot_lock(x[POS], feet_rel_camera_m, contact_l, contact_r, s.contact_slide_mps * dt_s)
        x = _limit_speed(x, s.max_speed_mps)
        self._x, self._cov = x, cov
        self._out = out
        return np.array(out)
