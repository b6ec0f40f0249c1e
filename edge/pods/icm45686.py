"""Host driver for a TDK ICM-45686 6-axis IMU on the edge computer's I2C bus, read through smbus2.

It makes the same register choices as the firmware's driver (`firmware/pod-core/src/icm45686.rs`):
accelerometer +-32 g and gyro +-4000 dps (the widest ranges), both in low-noise mode at ODR 400 Hz, the
FIFO in stop-on-full mode with 16-byte packets (accel + gyro + 8-bit temperature + 16-bit timestamp), and
the same init sequence (check WHO_AM_I, soft reset, poll RESET_DONE, configure, read one register back).
References: TDK DS-000577 "ICM-45686 datasheet" sections 12-14 (register map of user bank 0, FIFO packet
structure) and AN-000478 "ICM-45605/ICM-45686 user guide". Data and FIFO are little-endian by default.

The bus object is anything with smbus2's `SMBus` methods `read_byte_data`, `write_byte_data` and
`read_i2c_block_data`; the last reads at most 32 bytes per call, so the FIFO is read two packets at a
time. Bus failures (a NACK is an `OSError`, e.g. errno 121 EREMOTEIO) are raised as `ImuBusError` naming
the register; the caller decides whether to re-initialise.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

from edge.pods.errors import PodError

# --- register map, user bank 0 (DS-000577 section 14), values as in icm45686.rs ----------------------
REG_TEMP_DATA1_UI = 0x0C  # 16-bit temperature, T = raw / 128 + 25 degC
REG_PWR_MGMT0 = 0x10
REG_FIFO_COUNT_0 = 0x12  # FIFO_COUNT_0 (low byte) then FIFO_COUNT_1: packets in the FIFO
REG_FIFO_DATA = 0x14
REG_INT1_CONFIG0 = 0x16
REG_INT1_STATUS0 = 0x19  # clears on read
REG_ACCEL_CONFIG0 = 0x1B
REG_GYRO_CONFIG0 = 0x1C
REG_FIFO_CONFIG0 = 0x1D
REG_FIFO_CONFIG2 = 0x20
REG_FIFO_CONFIG3 = 0x21
REG_WHO_AM_I = 0x72
REG_MISC2 = 0x7F

WHO_AM_I_ICM45686 = 0xE9
I2C_ADDRESS_DEFAULT = 0x68  # AP_AD0 low; 0x69 with AD0 high

# PWR_MGMT0: GYRO_MODE bits 3:2, ACCEL_MODE bits 1:0; 0b11 = low-noise mode.
PWR_MGMT0_GYRO_ACCEL_LN = (0b11 << 2) | 0b11
# INT1_CONFIG0 / INT1_STATUS0: bit 7 reset done, bit 0 FIFO full.
INT1_RESET_DONE = 1 << 7
INT1_FIFO_FULL = 1 << 0
# ACCEL_CONFIG0 / GYRO_CONFIG0: UI_FS_SEL in the high bits (0 = +-32 g / +-4000 dps), ODR in bits 3:0.
ACCEL_FS_32G = 0x0
GYRO_FS_4000DPS = 0x0
ODR_CODE_BY_HZ = {6400: 0x3, 3200: 0x4, 1600: 0x5, 800: 0x6, 400: 0x7, 200: 0x8, 100: 0x9, 50: 0xA, 25: 0xB}
# FIFO_CONFIG0: FIFO_MODE bits 7:6 (0 bypass, 1 stream, 2 stop-on-full), FIFO_DEPTH bits 5:0 (0x07 = 2 KiB).
FIFO_MODE_STOP_ON_FULL = 0b10 << 6
FIFO_DEPTH_2K = 0x07
# FIFO_CONFIG2: bit 7 flushes the FIFO (self-clearing).
FIFO_FLUSH = 1 << 7
# FIFO_CONFIG3: bit 2 gyro, bit 1 accel, bit 0 FIFO enable (bit 3, hi-res, stays off).
FIFO_CONFIG3_ACCEL_GYRO = 0b0111
# MISC2: bit 1 SOFT_RST (self-clearing); RESET_DONE is polled 1 ms apart, as the firmware does.
SOFT_RST = 1 << 1
RESET_POLLS = 20
RESET_POLL_INTERVAL_S = 0.001

# --- FIFO packets: header, accel xyz i16 LE, gyro xyz i16 LE, temperature i8, timestamp u16 LE ----------
FIFO_PACKET_LEN = 16
FIFO_CAPACITY_PACKETS = 2048 // FIFO_PACKET_LEN
PACKETS_PER_READ = 2  # smbus2 block reads stop at 32 bytes
HEADER_EXT = 1 << 7
HEADER_ACCEL = 1 << 6
HEADER_GYRO = 1 << 5
HEADER_HIRES = 1 << 4
HEADER_TMST = 1 << 3
INVALID_SAMPLE = -32768  # all three axes at this value: the sensor has no data (yet)

STANDARD_GRAVITY_MPS2 = 9.80665
ACC_LSB_PER_G = 1024.0  # 16-bit at +-32 g
GYR_LSB_PER_DPS = 8.192  # 16-bit at +-4000 dps


class SMBusLike(Protocol):
    """The part of `smbus2.SMBus` the driver uses."""

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int: ...

    def write_byte_data(
        self, i2c_addr: int, register: int, value: int, force: bool | None = None
    ) -> None: ...

    def read_i2c_block_data(
        self, i2c_addr: int, register: int, length: int, force: bool | None = None
    ) -> list[int]: ...


class ImuError(PodError):
    """The IMU did not behave: a bus failure, a wrong WHO_AM_I, a reset that never finished, a config
    that did not stick, a FIFO overflow or a malformed FIFO packet."""


class ImuBusError(ImuError):
    """An I2C transaction failed (NACK, arbitration loss, adapter timeout); `errno` as the OS gave it."""

    def __init__(self, what: str, err: OSError) -> None:
        super().__init__(f"I2C {what} failed: {err}")
        self.errno = err.errno


class ImuNotFound(ImuError):
    """WHO_AM_I did not read 0xE9: a different chip at that address, or a bus returning garbage."""

    def __init__(self, address: int, who_am_i: int) -> None:
        super().__init__(
            f"WHO_AM_I at 0x{address:02X} reads 0x{who_am_i:02X}, expected 0x{WHO_AM_I_ICM45686:02X}"
        )
        self.who_am_i = who_am_i


class ImuResetTimeout(ImuError):
    """The soft reset did not report RESET_DONE within RESET_POLLS polls."""


class ImuConfigMismatch(ImuError):
    """A configuration register did not read back what was written (a chip that acks but ignores)."""


class FifoOverflow(ImuError):
    """The FIFO filled (stop-on-full): later samples were lost, so the FIFO was flushed."""


class FifoFormatError(ImuError):
    """A FIFO packet header this driver did not configure; the FIFO was flushed."""


@dataclass(frozen=True)
class Icm45686Config:
    """What `Icm45686.init` programs: the ODR (the pod's 400 Hz by default)."""

    odr_hz: int = 400

    def __post_init__(self) -> None:
        if self.odr_hz not in ODR_CODE_BY_HZ:
            raise ValueError(f"odr_hz {self.odr_hz} is not one of {sorted(ODR_CODE_BY_HZ)}")


@dataclass(frozen=True)
class FifoSample:
    """One decoded FIFO packet, in SI units in the sensor frame (zeros where `*_valid` is false)."""

    gyr_sensor_rps: tuple[float, float, float]
    acc_sensor_mps2: tuple[float, float, float]  # specific force: +1 g up at rest
    temperature_c: float
    timestamp_ticks: int  # the packet's 16-bit timestamp field, raw (ODR-locked, not a clock)
    acc_valid: bool
    gyr_valid: bool
    acc_over_range: bool
    gyr_over_range: bool

    @property
    def valid(self) -> bool:
        return self.acc_valid and self.gyr_valid


def _axes(packet: bytes | list[int], offset: int) -> tuple[int, int, int]:
    values = []
    for axis in range(3):
        raw = packet[offset + 2 * axis] | (packet[offset + 2 * axis + 1] << 8)
        values.append(raw - 0x10000 if raw & 0x8000 else raw)
    return (values[0], values[1], values[2])


def _scaled(raw: tuple[int, int, int], scale: float) -> tuple[float, float, float]:
    return (raw[0] * scale, raw[1] * scale, raw[2] * scale)


def decode_fifo_packet(packet: bytes | list[int]) -> FifoSample:
    """Decode one 16-byte packet; FifoFormatError for a header other than accel + gyro + timestamp."""
    if len(packet) != FIFO_PACKET_LEN:
        raise FifoFormatError(f"FIFO packet of {len(packet)} bytes, expected {FIFO_PACKET_LEN}")
    header = packet[0]
    wanted = HEADER_ACCEL | HEADER_GYRO | HEADER_TMST
    # Bits 1:0 flag an ODR change and bit 2 an FSYNC tag: harmless here.
    if header & 0xF8 != wanted:
        raise FifoFormatError(
            f"FIFO header 0x{header:02X}, expected 0x{wanted:02X} (accel + gyro + timestamp)"
        )
    acc_raw = _axes(packet, 1)
    gyr_raw = _axes(packet, 7)
    acc_valid = not all(v == INVALID_SAMPLE for v in acc_raw)
    gyr_valid = not all(v == INVALID_SAMPLE for v in gyr_raw)
    acc_scale = STANDARD_GRAVITY_MPS2 / ACC_LSB_PER_G
    gyr_scale = math.radians(1.0) / GYR_LSB_PER_DPS
    temp_raw = packet[13] - 0x100 if packet[13] & 0x80 else packet[13]
    # Full scale shows as +32767 or -32767/-32768 on an axis.
    return FifoSample(
        gyr_sensor_rps=_scaled(gyr_raw, gyr_scale if gyr_valid else 0.0),
        acc_sensor_mps2=_scaled(acc_raw, acc_scale if acc_valid else 0.0),
        temperature_c=temp_raw / 2.0 + 25.0,
        timestamp_ticks=packet[14] | (packet[15] << 8),
        acc_valid=acc_valid,
        gyr_valid=gyr_valid,
        acc_over_range=acc_valid and any(abs(v) >= 32767 for v in acc_raw),
        gyr_over_range=gyr_valid and any(abs(v) >= 32767 for v in gyr_raw),
    )


@dataclass(frozen=True)
class FifoBatch:
    """What one FIFO read returned, and when: every sample in it was written before `count_ns`
    (CLOCK_MONOTONIC just after FIFO_COUNT was read), which is what timestamps them."""

    samples: list[FifoSample]
    count_ns: int


class Icm45686:
    """Register-level access to one chip. Not thread-safe: one owner (the I2C pod's worker) drives it."""

    def __init__(
        self, bus: SMBusLike, address: int = I2C_ADDRESS_DEFAULT, config: Icm45686Config | None = None
    ) -> None:
        self.bus = bus
        self.address = address
        self.config = config or Icm45686Config()

    # -- raw access, every OSError wrapped with the register it hit --
    def _read(self, register: int) -> int:
        try:
            return int(self.bus.read_byte_data(self.address, register))
        except OSError as err:
            raise ImuBusError(f"read of register 0x{register:02X} at 0x{self.address:02X}", err) from err

    def _write(self, register: int, value: int) -> None:
        try:
            self.bus.write_byte_data(self.address, register, value)
        except OSError as err:
            raise ImuBusError(f"write of register 0x{register:02X} at 0x{self.address:02X}", err) from err

    def _read_block(self, register: int, length: int) -> list[int]:
        try:
            return list(self.bus.read_i2c_block_data(self.address, register, length))
        except OSError as err:
            what = f"{length}-byte read from register 0x{register:02X} at 0x{self.address:02X}"
            raise ImuBusError(what, err) from err

    # -- operations --
    def who_am_i(self) -> int:
        return self._read(REG_WHO_AM_I)

    def init(self) -> int:
        """Check WHO_AM_I, soft reset, configure ranges, ODR and FIFO; returns WHO_AM_I. Safe to call
        again at any time to recover: the reset puts the chip in a known state. Raises ImuError."""
        who = self.who_am_i()
        if who != WHO_AM_I_ICM45686:
            raise ImuNotFound(self.address, who)
        self._write(REG_MISC2, SOFT_RST)
        for _ in range(RESET_POLLS):
            time.sleep(RESET_POLL_INTERVAL_S)
            try:
                done = self._read(REG_INT1_STATUS0) & INT1_RESET_DONE
            except ImuBusError:
                continue  # the chip may not answer while it resets
            if done:
                break
        else:
            raise ImuResetTimeout(f"no RESET_DONE from 0x{self.address:02X} after {RESET_POLLS} polls")
        odr = ODR_CODE_BY_HZ[self.config.odr_hz]
        self._write(REG_INT1_CONFIG0, INT1_RESET_DONE | INT1_FIFO_FULL)
        self._write(REG_ACCEL_CONFIG0, (ACCEL_FS_32G << 4) | odr)
        self._write(REG_GYRO_CONFIG0, (GYRO_FS_4000DPS << 4) | odr)
        self._write(REG_FIFO_CONFIG0, FIFO_MODE_STOP_ON_FULL | FIFO_DEPTH_2K)
        self._write(REG_FIFO_CONFIG3, FIFO_CONFIG3_ACCEL_GYRO)
        self._write(REG_PWR_MGMT0, PWR_MGMT0_GYRO_ACCEL_LN)
        gyro_config0 = (GYRO_FS_4000DPS << 4) | odr
        check = self._read(REG_GYRO_CONFIG0)
        if check != gyro_config0:
            raise ImuConfigMismatch(f"GYRO_CONFIG0 reads 0x{check:02X} after writing 0x{gyro_config0:02X}")
        return who

    def config_intact(self) -> bool:
        """Whether the sensors are still on as `init` left them (a brown-out resets them silently)."""
        return self._read(REG_PWR_MGMT0) == PWR_MGMT0_GYRO_ACCEL_LN

    def flush_fifo(self) -> None:
        self._write(REG_FIFO_CONFIG2, FIFO_FLUSH)

    def read_temperature_c(self) -> float:
        lo, hi = self._read_block(REG_TEMP_DATA1_UI, 2)
        raw = lo | (hi << 8)
        return (raw - 0x10000 if raw & 0x8000 else raw) / 128.0 + 25.0

    def read_fifo(self, max_packets: int) -> FifoBatch:
        """Up to `max_packets` samples, oldest first. FifoOverflow (FIFO flushed) when it had filled."""
        if self._read(REG_INT1_STATUS0) & INT1_FIFO_FULL:
            self.flush_fifo()
            raise FifoOverflow(f"FIFO of the IMU at 0x{self.address:02X} filled; samples were lost")
        lo, hi = self._read_block(REG_FIFO_COUNT_0, 2)
        count_ns = time.monotonic_ns()
        wanted = min(lo | (hi << 8), max_packets)
        samples: list[FifoSample] = []
        while len(samples) < wanted:
            n = min(wanted - len(samples), PACKETS_PER_READ)
            data = self._read_block(REG_FIFO_DATA, n * FIFO_PACKET_LEN)
            for k in range(n):
                try:
                    samples.append(decode_fifo_packet(data[k * FIFO_PACKET_LEN : (k + 1) * FIFO_PACKET_LEN]))
                except FifoFormatError:
                    self.flush_fifo()
                    raise
        return FifoBatch(samples, count_ns)
