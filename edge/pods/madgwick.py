"""A simple Madgwick-style IMU-only orientation filter: the baseline the pod's VQF fusion is compared with.

This is the gradient-descent filter of S. O. H. Madgwick, "An efficient orientation filter for inertial and
inertial/magnetic sensor arrays" (report, University of Bristol, 2010), in its 6-axis (gyro + accelerometer)
form: integrate the gyro, then step against the gradient of the error between the measured and the predicted
gravity direction, with step size `beta` (rad/s). No bias estimation, no rest detection, no magnetometer: it
is the textbook filter that many open-source trackers ship, which is what makes it a useful baseline.

Convention (same as the wire protocol): `quat_world_from_sensor` (w, x, y, z) rotates sensor-frame vectors
into a z-up world frame whose heading is whatever the start gave. Pure Python floats in the per-sample loop
(no numpy per step: numpy scalar overhead would make it ~10x slower).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Madgwick's reference implementation ships `betaDef = 0.1f`; it is the value most trackers leave in place.
DEFAULT_BETA = 0.1


@dataclass(frozen=True)
class MadgwickSettings:
    """Filter settings. `beta` is the gradient step gain in rad/s (Madgwick 2010, eq. 33: sqrt(3/4) * the
    gyro measurement error); `init_from_first_acc` starts the tilt from the first accelerometer sample
    instead of the identity, so the filter does not spend its first seconds converging from a wrong tilt."""

    beta: float = DEFAULT_BETA
    init_from_first_acc: bool = True


def quat_from_gravity(acc_sensor_mps2: tuple[float, float, float]) -> tuple[float, float, float, float]:
    """The tilt-only `quat_world_from_sensor` (zero heading) that maps the measured up direction to +z."""
    ax, ay, az = acc_sensor_mps2
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    if norm == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    ux, uy, uz = ax / norm, ay / norm, az / norm
    # Shortest rotation taking the sensor-frame up vector u to world z: axis u x z, angle acos(u . z).
    w = 1.0 + uz
    if w < 1e-9:  # upside down: rotate 180 deg about x
        return (0.0, 1.0, 0.0, 0.0)
    x, y, z = uy, -ux, 0.0
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


class Madgwick:
    """The filter as a pure state machine: `update(gyr, acc, dt_s)` then read `quat_world_from_sensor`."""

    def __init__(self, settings: MadgwickSettings | None = None) -> None:
        self.settings = settings or MadgwickSettings()
        self.quat_world_from_sensor: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self._started = False

    def update(
        self,
        gyr_sensor_rps: tuple[float, float, float],
        acc_sensor_mps2: tuple[float, float, float],
        dt_s: float,
    ) -> tuple[float, float, float, float]:
        """One filter step; returns the new `quat_world_from_sensor` (w, x, y, z)."""
        if not self._started:
            self._started = True
            if self.settings.init_from_first_acc:
                self.quat_world_from_sensor = quat_from_gravity(acc_sensor_mps2)
        w, x, y, z = self.quat_world_from_sensor
        gx, gy, gz = gyr_sensor_rps
        # Rate of change from the gyro: q_dot = 0.5 * q (x) (0, omega_sensor).
        dw = 0.5 * (-x * gx - y * gy - z * gz)
        dx = 0.5 * (w * gx + y * gz - z * gy)
        dy = 0.5 * (w * gy - x * gz + z * gx)
        dz = 0.5 * (w * gz + x * gy - y * gx)
        ax, ay, az = acc_sensor_mps2
        a_norm = math.sqrt(ax * ax + ay * ay + az * az)
        if a_norm > 0.0:
            ax, ay, az = ax / a_norm, ay / a_norm, az / a_norm
            # f = R(q)^T e_z - a: predicted minus measured up direction in the sensor frame.
            f1 = 2.0 * (x * z - w * y) - ax
            f2 = 2.0 * (w * x + y * z) - ay
            f3 = 1.0 - 2.0 * (x * x + y * y) - az
            # Gradient J^T f, J = d f / d(w, x, y, z).
            sw = -2.0 * y * f1 + 2.0 * x * f2
            sx = 2.0 * z * f1 + 2.0 * w * f2 - 4.0 * x * f3
            sy = -2.0 * w * f1 + 2.0 * z * f2 - 4.0 * y * f3
            sz = 2.0 * x * f1 + 2.0 * y * f2
            s_norm = math.sqrt(sw * sw + sx * sx + sy * sy + sz * sz)
            if s_norm > 0.0:
                beta = self.settings.beta
                dw -= beta * sw / s_norm
                dx -= beta * sx / s_norm
                dy -= beta * sy / s_norm
                dz -= beta * sz / s_norm
        w, x, y, z = w + dw * dt_s, x + dx * dt_s, y + dy * dt_s, z + dz * dt_s
        n = math.sqrt(w * w + x * x + y * y + z * z)
        self.quat_world_from_sensor = (w / n, x / n, y / n, z / n)
        return self.quat_world_from_sensor


def madgwick_batch(
    gyr_sensor_rps: np.ndarray,
    acc_sensor_mps2: np.ndarray,
    rate_hz: float,
    settings: MadgwickSettings | None = None,
) -> np.ndarray:
    """Run the filter over (N, 3) gyro (rad/s) and accelerometer (m/s^2) arrays sampled at `rate_hz`;
    returns the (N, 4) `quat_world_from_sensor` (w, x, y, z) after each sample."""
    filt = Madgwick(settings)
    dt_s = 1.0 / rate_hz
    out = np.empty((len(gyr_sensor_rps), 4))
    gyr = gyr_sensor_rps.tolist()
    acc = acc_sensor_mps2.tolist()
    for i in range(len(gyr)):
        out[i] = filt.update(gyr[i], acc[i], dt_s)
    return out
