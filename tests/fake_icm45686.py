"""A faithful fake of an ICM-45686 on an I2C bus, behind smbus2's `SMBus` method signatures.

What it models (DS-000577 register map, AN-000478 FIFO and start-up behaviour; the same model as the
firmware's `pod-core/src/sim_bus.rs`, so host and firmware drivers are tested against one chip):
- a 128-byte register file of user bank 0 with reset values, read-only WHO_AM_I = 0xE9, auto-incrementing
  block reads except at FIFO_DATA, which streams bytes out of the FIFO (an empty FIFO reads 0x80);
- MISC2.SOFT_RST: every register back to its reset value, FIFO emptied, no answer (NACK) for 1 ms, then
  RESET_DONE in INT1_STATUS0 (clear-on-read; other status bits only where INT1_CONFIG0 enables them);
- the FIFO, filling in real time at the configured ODR times (1 + clock_ppm) (the chip's RC oscillator
  is not exact) from a motion, once both sensors are in low-noise mode and FIFO_CONFIG3 enables accel,
  gyro and FIFO; 16-byte little-endian packets (header 0x68, accel, gyro, 8-bit temperature, 16-bit
  ODR-locked timestamp); the gyro reads "no data" (all axes 0x8000) for its start-up time; when full,
  stop-on-full mode drops new samples and stream mode the oldest; FIFO_FULL is raised as it becomes
  full; FLUSH empties it;
- faults: `fail_next(n)` NACKs the next n transactions and `fail_for(seconds)` every transaction for a
  while, raising `OSError(EREMOTEIO)` as smbus2 does when the Linux adapter reports a NACK; `brown_out()`
  silently resets the register file (the chip keeps answering but stops producing data); a transaction to
  another address NACKs. Block reads longer than 32 bytes raise ValueError, as smbus2 does.

Motions give the true orientation, gyro and specific force as functions of real time, so a test can
compare a filter's output with the truth.
"""

from __future__ import annotations

import errno
import math
import os
import random
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edge.body.rotations import quat_mul

WHO_AM_I = 0xE9
REG_PWR_MGMT0 = 0x10
REG_INT1_CONFIG0 = 0x16
REG_FIFO_COUNT_0 = 0x12
REG_FIFO_COUNT_1 = 0x13
REG_FIFO_DATA = 0x14
REG_INT1_STATUS0 = 0x19
REG_ACCEL_CONFIG0 = 0x1B
REG_GYRO_CONFIG0 = 0x1C
REG_FIFO_CONFIG0 = 0x1D
REG_FIFO_CONFIG2 = 0x20
REG_FIFO_CONFIG3 = 0x21
REG_WHO_AM_I = 0x72
REG_MISC2 = 0x7F

INT1_RESET_DONE = 0x80
INT1_FIFO_FULL = 0x01
# Reset values (sensors off, FIFO in bypass with 2 KiB depth, 800 Hz at max full scale, RESET_DONE enabled).
RESET_VALUES = {
    REG_ACCEL_CONFIG0: 0x06,
    REG_GYRO_CONFIG0: 0x06,
    REG_FIFO_CONFIG0: 0x07,
    REG_INT1_CONFIG0: INT1_RESET_DONE,
    REG_WHO_AM_I: WHO_AM_I,
}
READ_ONLY = {REG_WHO_AM_I, REG_FIFO_COUNT_0, REG_FIFO_COUNT_1, REG_FIFO_DATA, REG_INT1_STATUS0}
ODR_HZ_BY_CODE = {0x3: 6400, 0x4: 3200, 0x5: 1600, 0x6: 800, 0x7: 400, 0x8: 200, 0x9: 100, 0xA: 50, 0xB: 25}
FIFO_BYTES = 2048
PACKET_LEN = 16
FIFO_CAPACITY_PACKETS = FIFO_BYTES // PACKET_LEN
SOFT_RESET_BUSY_S = 0.001
GYRO_STARTUP_S = 0.035  # the gyro's start-up: its FIFO axes read "no data" until then
I2C_SMBUS_BLOCK_MAX = 32
G_MPS2 = 9.80665
ACC_FS_G = (32, 16, 8, 4, 2)  # by ACCEL_UI_FS_SEL
GYR_FS_DPS = (4000, 2000, 1000, 500, 250, 125, 62.5, 31.25, 15.625)  # by GYRO_UI_FS_SEL
NO_DATA = -32768


# --- motions: truth as a function of time ------------------------------------------------------------


def _rotate_inverse(q: np.ndarray, v_world: np.ndarray) -> np.ndarray:
    """R(q)^T v: a world vector expressed in the sensor frame."""
    w, x, y, z = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return r.T @ v_world


@dataclass(frozen=True)
class ConstantRotation:
    """Rotation at a constant sensor-frame rate about a fixed sensor axis, about the sensor's origin (no
    linear acceleration), starting from `quat0_world_from_sensor`. `rate_rps` = 0 is a still pod."""

    axis_sensor: tuple[float, float, float] = (0.0, 0.0, 1.0)
    rate_rps: float = 0.0
    quat0_world_from_sensor: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def quat_world_from_sensor(self, t_s: float) -> np.ndarray:
        axis = np.asarray(self.axis_sensor, dtype=float)
        axis = axis / np.linalg.norm(axis)
        half = 0.5 * self.rate_rps * t_s
        step = np.concatenate([[math.cos(half)], math.sin(half) * axis])
        return quat_mul(np.asarray(self.quat0_world_from_sensor, dtype=float), step)

    def gyr_sensor_rps(self, t_s: float) -> np.ndarray:
        axis = np.asarray(self.axis_sensor, dtype=float)
        return self.rate_rps * axis / np.linalg.norm(axis)

    def acc_sensor_mps2(self, t_s: float) -> np.ndarray:
        return _rotate_inverse(self.quat_world_from_sensor(t_s), np.array([0.0, 0.0, G_MPS2]))


def _nack() -> OSError:
    return OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))


class FakeIcm45686Bus:
    """An I2C bus with one fake ICM-45686 on it; the smbus2 `SMBus` methods the driver calls."""

    def __init__(
        self,
        address: int = 0x68,
        motion: ConstantRotation | None = None,
        clock_ppm: float = 0.0,
        gyr_bias_rps: tuple[float, float, float] = (0.0, 0.0, 0.0),
        gyr_noise_rps: float = 0.0,
        acc_noise_mps2: float = 0.0,
        temperature_c: float = 31.5,
        seed: int = 1,
        who_am_i: int = WHO_AM_I,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.address = address
        self.who_am_i = who_am_i  # another value models a different chip at the address
        self.motion = motion or ConstantRotation()
        self.clock_ppm = clock_ppm
        self.gyr_bias_rps = np.asarray(gyr_bias_rps, dtype=float)
        self.gyr_noise_rps = gyr_noise_rps
        self.acc_noise_mps2 = acc_noise_mps2
        self.temperature_c = temperature_c
        self._rng = random.Random(seed)
        self._clock_ns = clock_ns
        self.t0_ns = clock_ns()  # motion time zero
        self._lock = threading.Lock()
        self._fail_next = 0
        self._fail_until_ns = 0
        self._busy_until_ns = 0
        self.transaction_count = 0
        self.nack_count = 0
        self.closed = False
        self._reset_registers()

    # --- fault injection ---
    def fail_next(self, count: int) -> None:
        """NACK the next `count` transactions."""
        with self._lock:
            self._fail_next += count

    def fail_for(self, seconds: float) -> None:
        """NACK every transaction for `seconds`."""
        with self._lock:
            self._fail_until_ns = self._clock_ns() + int(seconds * 1e9)

    def brown_out(self) -> None:
        """A supply dip: registers back to reset values without any bus error."""
        with self._lock:
            self._reset_registers()

    def truth_quat(self, t_host_ns: int) -> np.ndarray:
        """True `quat_world_from_sensor` at CLOCK_MONOTONIC time `t_host_ns`."""
        return self.motion.quat_world_from_sensor((t_host_ns - self.t0_ns) * 1e-9)

    # --- smbus2 API ---
    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        with self._lock:
            self._transaction(i2c_addr)
            return self._read_register(register)

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        with self._lock:
            self._transaction(i2c_addr)
            self._write_register(register, value & 0xFF)

    def read_i2c_block_data(
        self, i2c_addr: int, register: int, length: int, force: bool | None = None
    ) -> list[int]:
        if length > I2C_SMBUS_BLOCK_MAX:
            raise ValueError(f"Desired block length over {I2C_SMBUS_BLOCK_MAX} bytes")
        with self._lock:
            self._transaction(i2c_addr)
            if register == REG_FIFO_DATA:
                return [self._pop_fifo_byte() for _ in range(length)]
            return [self._read_register((register + i) & 0x7F) for i in range(length)]

    def close(self) -> None:
        self.closed = True

    # --- internals (lock held) ---
    def _transaction(self, i2c_addr: int) -> None:
        if self.closed:
            raise OSError(errno.EBADF, os.strerror(errno.EBADF))
        self.transaction_count += 1
        now = self._clock_ns()
        nack = i2c_addr != self.address or now < self._busy_until_ns or now < self._fail_until_ns
        if self._fail_next > 0:
            self._fail_next -= 1
            nack = True
        if nack:
            self.nack_count += 1
            raise _nack()
        self._advance(now)

    def _reset_registers(self) -> None:
        self.regs = bytearray(128)
        for reg, value in RESET_VALUES.items():
            self.regs[reg] = value
        self.regs[REG_WHO_AM_I] = self.who_am_i
        self.fifo = bytearray()
        self._status_pending = INT1_RESET_DONE
        self._running_since_ns: int | None = None
        self._produced = 0
        self._timestamp_ticks = 0
        self.lost_samples = 0

    def _sensors_streaming(self) -> bool:
        pwr = self.regs[REG_PWR_MGMT0]
        fifo3 = self.regs[REG_FIFO_CONFIG3]
        fifo_mode = self.regs[REG_FIFO_CONFIG0] >> 6
        return (pwr & 0x3) == 0x3 and (pwr >> 2) & 0x3 == 0x3 and fifo3 & 0x7 == 0x7 and fifo_mode != 0

    def _odr_hz(self) -> float:
        return ODR_HZ_BY_CODE.get(self.regs[REG_GYRO_CONFIG0] & 0x0F, 800) * (1.0 + self.clock_ppm * 1e-6)

    def _advance(self, now_ns: int) -> None:
        """Produce the packets the chip would have written into the FIFO up to `now_ns`."""
        if not self._sensors_streaming():
            self._running_since_ns = None
            return
        if self._running_since_ns is None:
            self._running_since_ns = now_ns
            self._produced = 0
            return
        odr_hz = self._odr_hz()
        due = int((now_ns - self._running_since_ns) * 1e-9 * odr_hz)
        while self._produced < due:
            self._produced += 1
            t_ns = self._running_since_ns + int(self._produced / odr_hz * 1e9)
            self._produce(t_ns)

    def _produce(self, t_ns: int) -> None:
        nominal_hz = ODR_HZ_BY_CODE.get(self.regs[REG_GYRO_CONFIG0] & 0x0F, 800)
        # The FIFO timestamp is ODR-locked: a fixed step per sample, in nominal microseconds.
        self._timestamp_ticks = (self._timestamp_ticks + int(1e6 / nominal_hz)) & 0xFFFF
        if len(self.fifo) // PACKET_LEN >= FIFO_CAPACITY_PACKETS:
            self.lost_samples += 1
            if self.regs[REG_FIFO_CONFIG0] >> 6 != 1:
                return  # stop-on-full: the new sample is lost
            del self.fifo[:PACKET_LEN]  # stream mode: the oldest one is
        self.fifo += self._packet(t_ns)
        if len(self.fifo) // PACKET_LEN == FIFO_CAPACITY_PACKETS:
            self._status_pending |= INT1_FIFO_FULL  # an event: raised as the FIFO becomes full

    def _packet(self, t_ns: int) -> bytes:
        t_s = (t_ns - self.t0_ns) * 1e-9
        gyr = self.motion.gyr_sensor_rps(t_s) + self.gyr_bias_rps
        acc = self.motion.acc_sensor_mps2(t_s)
        gyr = gyr + np.array([self._rng.gauss(0.0, self.gyr_noise_rps) for _ in range(3)])
        acc = acc + np.array([self._rng.gauss(0.0, self.acc_noise_mps2) for _ in range(3)])
        assert self._running_since_ns is not None
        gyro_ready = t_ns - self._running_since_ns >= GYRO_STARTUP_S * 1e9
        acc_fs = ACC_FS_G[min((self.regs[REG_ACCEL_CONFIG0] >> 4) & 0x7, 4)]
        gyr_fs = GYR_FS_DPS[min(self.regs[REG_GYRO_CONFIG0] >> 4, 8)]
        # Saturation shows as +-32767; -32768 on all three axes is reserved for "no data".
        acc16 = [self._quantize(a / G_MPS2 * 32768.0 / acc_fs) for a in acc]
        gyr16 = (
            [self._quantize(math.degrees(g) * 32768.0 / gyr_fs) for g in gyr] if gyro_ready else [NO_DATA] * 3
        )
        temp8 = max(-128, min(127, round((self.temperature_c - 25.0) * 2.0)))
        return struct.pack("<B3h3hbH", 0x68, *acc16, *gyr16, temp8, self._timestamp_ticks)

    @staticmethod
    def _quantize(value: float) -> int:
        return max(-32767, min(32767, int(round(value))))

    def _pop_fifo_byte(self) -> int:
        if not self.fifo:
            return 0x80  # reading an empty FIFO returns the "no data" pattern
        value = self.fifo[0]
        del self.fifo[0]
        return value

    def _read_register(self, register: int) -> int:
        count = len(self.fifo) // PACKET_LEN
        if register == REG_FIFO_COUNT_0:
            return count & 0xFF
        if register == REG_FIFO_COUNT_1:
            return count >> 8
        if register == REG_FIFO_DATA:
            return self._pop_fifo_byte()
        if register == REG_INT1_STATUS0:
            value = self._status_pending & (self.regs[REG_INT1_CONFIG0] | INT1_RESET_DONE)
            self._status_pending = 0
            return value
        return self.regs[register]

    def _write_register(self, register: int, value: int) -> None:
        if register == REG_MISC2 and value & 0x02:
            self._reset_registers()
            self._busy_until_ns = self._clock_ns() + int(SOFT_RESET_BUSY_S * 1e9)
            return
        if register == REG_FIFO_CONFIG2 and value & 0x80:
            self.fifo.clear()
            value &= 0x7F
        if register in READ_ONLY:
            return
        self.regs[register] = value
