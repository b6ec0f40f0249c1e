"""Host driver for a TDK ICM-45686 6-axis IMU on the edge computer's I2C bus, read through smbus2.

It makes the same register choices as the firmware's driver (`firmware/pod-core/src/icm45686.rs`): both
sensors in low-noise mode at 400 Hz, the FIFO in stream mode with 20-byte high-resolution packets
(accelerometer and gyro, 20-bit, at the fixed +-32 g / +-4000 dps full scale that hi-res FIFO data uses).
References: TDK DS-000577 "ICM-45686 datasheet" (register map of user bank 0, section 14/15) and
AN-000478 "ICM-45605/ICM-45686 user guide" (FIFO packet layout, soft reset, start-up).

The bus object is anything with smbus2's `SMBus` methods `read_byte_data`, `write_byte_data` and
`read_i2c_block_data` (which reads at most 32 bytes per call, so the FIFO is read one packet per call).
Bus failures (a NACK is an `OSError`, e.g. errno 121 EREMOTEIO) are raised as `ImuBusError` naming the
register; the caller decides whether to re-initialise.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

from edge.pods.errors import PodError

# --- register map, user bank 0 (DS-000577) ----------------------------------------------------------
REG_ACCEL_DATA_X1_UI = 0x00
REG_TEMP_DATA1_UI = 0x0C
REG_PWR_MGMT0 = 0x10
REG_FIFO_COUNT_0 = 0x12  # FIFO_COUNT_0 (low byte) then FIFO_COUNT_1: packets in the FIFO
REG_FIFO_DATA = 0x14
REG_INT1_STATUS0 = 0x19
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
PWR_MGMT0_GYRO_LN = 0b11 << 2
PWR_MGMT0_ACCEL_LN = 0b11
# ACCEL_CONFIG0 / GYRO_CONFIG0: UI_FS_SEL in bits 7:4 (0 = +-32 g / +-4000 dps), ODR in bits 3:0.
FS_SEL_MAX = 0
ODR_CODE_BY_HZ = {6400: 0x3, 3200: 0x4, 1600: 0x5, 800: 0x6, 400: 0x7, 200: 0x8, 100: 0x9, 50: 0xA, 25: 0xB}
ODR_HZ_BY_CODE = {code: hz for hz, code in ODR_CODE_BY_HZ.items()} | {0xC: 12.5, 0xD: 6.25}
# FIFO_CONFIG0: FIFO_MODE bits 7:6 (0 bypass, 1 stream, 2 stop-on-full), FIFO_DEPTH bits 5:0 (0x07 = 2 KiB).
FIFO_MODE_STREAM = 1 << 6
FIFO_DEPTH_2K = 0x07
# FIFO_CONFIG2: bit 7 flushes the FIFO (self-clearing).
FIFO_CONFIG2_FLUSH = 1 << 7
# FIFO_CONFIG3: bit 3 hi-res (20-bit) packets, bit 2 gyro, bit 1 accel, bit 0 FIFO enable.
FIFO_CONFIG3_HIRES_EN = 1 << 3
FIFO_CONFIG3_GYRO_EN = 1 << 2
FIFO_CONFIG3_ACCEL_EN = 1 << 1
FIFO_CONFIG3_IF_EN = 1 << 0
# MISC2: bit 1 SOFT_RST (self-clearing); the user guide asks for >= 1 ms before the next access.
MISC2_SOFT_RST = 1 << 1
SOFT_RESET_WAIT_S = 0.003
# INT1_STATUS0: bit 0 FIFO full (clears on read).
INT1_STATUS0_FIFO_FULL = 1 << 0

# --- FIFO packets (AN-000478): header, accel xyz i16 LE, gyro xyz i16 LE, temp i16, timestamp u16, 3 x
# (accel low nibble << 4 | gyro low nibble) --------------------------------------------------------------
FIFO_PACKET_SIZE_HIRES = 20
FIFO_PACKET_SIZE_16BIT = 16
FIFO_HEADER_EXT = 1 << 7
FIFO_HEADER_ACCEL = 1 << 6
FIFO_HEADER_GYRO = 1 << 5
FIFO_HEADER_HIRES = 1 << 4
FIFO_CAPACITY_PACKETS_HIRES = 104  # 2 KiB FIFO in hi-res mode
FIFO_NO_DATA = -32768  # the 16-bit part of an axis that has no sample yet (sensor still starting)

STANDARD_GRAVITY_MPS2 = 9.80665
ACC_LSB_PER_G_HIRES = 16384.0  # 20-bit at +-32 g
GYR_LSB_PER_DPS_HIRES = 131.072  # 20-bit at +-4000 dps
HIRES_MAX = (1 << 19) - 1
HIRES_MIN = -(1 << 19)
TEMP_LSB_PER_C = 128.0  # 16-bit temperature: T = raw / 128 + 25 degC
TEMP_OFFSET_C = 25.0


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
    """The IMU did not behave: a bus failure, a wrong WHO_AM_I, a malformed FIFO packet."""


class ImuBusError(ImuError):
    """An I2C transaction failed (NACK, arbitration loss, adapter timeout); `errno` as the OS gave it."""

    def __init__(self, what: str, err: OSError) -> None:
        super().__init__(f"I2C {what} failed: {err}")
        self.errno = err.errno


class ImuNotFound(ImuError):
    """WHO_AM_I did not read 0xE9: no ICM-45686 at that address, or a different chip."""

    def __init__(self, address: int, who_am_i: int) -> None:
        super().__init__(
            f"WHO_AM_I at 0x{address:02X} reads 0x{who_am_i:02X}, expected 0x{WHO_AM_I_ICM45686:02X}"
        )
        self.who_am_i = who_am_i


class FifoFormatError(ImuError):
    """A FIFO packet whose header is not the configured hi-res accel + gyro format."""


@dataclass(frozen=True)
class Icm45686Config:
    """What `Icm45686.init` programs. The defaults are the pod's: 400 Hz, hi-res FIFO, max full scale."""

    odr_hz: int = 400
    soft_reset_wait_s: float = SOFT_RESET_WAIT_S

    def __post_init__(self) -> None:
        if self.odr_hz not in ODR_CODE_BY_HZ:
            raise ValueError(f"odr_hz {self.odr_hz} is not one of {sorted(ODR_CODE_BY_HZ)}")


@dataclass(frozen=True)
class FifoSample:
    """One decoded FIFO packet, in SI units in the sensor frame."""

    gyr_sensor_rps: tuple[float, float, float]
    acc_sensor_mps2: tuple[float, float, float]  # specific force: +1 g up at rest
    temperature_c: float
    timestamp_ticks: int  # the packet's 16-bit timestamp field, raw
    acc_over_range: bool
    gyr_over_range: bool


def _i16(lo: int, hi: int) -> int:
    value = lo | (hi << 8)
    return value - 0x10000 if value & 0x8000 else value


def decode_fifo_packet(packet: bytes | list[int]) -> FifoSample | None:
    """Decode one 20-byte hi-res packet; None when an axis has no data yet (sensor start-up)."""
    if len(packet) != FIFO_PACKET_SIZE_HIRES:
        raise FifoFormatError(f"FIFO packet of {len(packet)} bytes, expected {FIFO_PACKET_SIZE_HIRES}")
    header = packet[0]
    wanted = FIFO_HEADER_ACCEL | FIFO_HEADER_GYRO | FIFO_HEADER_HIRES
    if header & FIFO_HEADER_EXT or header & wanted != wanted:
        raise FifoFormatError(f"FIFO header 0x{header:02X}, expected accel + gyro + hi-res (0x{wanted:02X})")
    acc_raw = []
    gyr_raw = []
    for axis in range(3):
        acc16 = _i16(packet[1 + 2 * axis], packet[2 + 2 * axis])
        gyr16 = _i16(packet[7 + 2 * axis], packet[8 + 2 * axis])
        if acc16 == FIFO_NO_DATA or gyr16 == FIFO_NO_DATA:
            return None
        ext = packet[17 + axis]
        acc_raw.append((acc16 << 4) | (ext >> 4))
        gyr_raw.append((gyr16 << 4) | (ext & 0x0F))
    temp_raw = _i16(packet[13], packet[14])
    timestamp = packet[15] | (packet[16] << 8)
    acc_scale = STANDARD_GRAVITY_MPS2 / ACC_LSB_PER_G_HIRES
    gyr_scale = math.radians(1.0) / GYR_LSB_PER_DPS_HIRES
    return FifoSample(
        gyr_sensor_rps=(gyr_raw[0] * gyr_scale, gyr_raw[1] * gyr_scale, gyr_raw[2] * gyr_scale),
        acc_sensor_mps2=(acc_raw[0] * acc_scale, acc_raw[1] * acc_scale, acc_raw[2] * acc_scale),
        temperature_c=temp_raw / TEMP_LSB_PER_C + TEMP_OFFSET_C,
        timestamp_ticks=timestamp,
        acc_over_range=any(v >= HIRES_MAX or v <= HIRES_MIN for v in acc_raw),
        gyr_over_range=any(v >= HIRES_MAX or v <= HIRES_MIN for v in gyr_raw),
    )


class Icm45686:
    """Register-level access to one chip. Not thread-safe: one owner (the I2C pod's worker) drives it."""

    def __init__(
        self, bus: SMBusLike, address: int = I2C_ADDRESS_DEFAULT, config: Icm45686Config | None = None
    ):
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

    def soft_reset(self) -> None:
        """Reset every register to its default; the chip does not answer for about 1 ms after."""
        self._write(REG_MISC2, MISC2_SOFT_RST)
        time.sleep(self.config.soft_reset_wait_s)

    def init(self) -> int:
        """Soft reset, check WHO_AM_I, configure sensors and FIFO; returns WHO_AM_I. Raises ImuError."""
        self.soft_reset()
        who = self.who_am_i()
        if who != WHO_AM_I_ICM45686:
            raise ImuNotFound(self.address, who)
        odr = ODR_CODE_BY_HZ[self.config.odr_hz]
        self._write(REG_ACCEL_CONFIG0, (FS_SEL_MAX << 4) | odr)
        self._write(REG_GYRO_CONFIG0, (FS_SEL_MAX << 4) | odr)
        self._write(REG_FIFO_CONFIG0, FIFO_MODE_STREAM | FIFO_DEPTH_2K)
        self._write(
            REG_FIFO_CONFIG3,
            FIFO_CONFIG3_HIRES_EN | FIFO_CONFIG3_GYRO_EN | FIFO_CONFIG3_ACCEL_EN | FIFO_CONFIG3_IF_EN,
        )
        self._write(REG_PWR_MGMT0, PWR_MGMT0_GYRO_LN | PWR_MGMT0_ACCEL_LN)
        self.flush_fifo()
        return who

    def config_intact(self) -> bool:
        """Whether the sensors are still on as `init` left them (a brown-out resets them silently)."""
        return self._read(REG_PWR_MGMT0) == PWR_MGMT0_GYRO_LN | PWR_MGMT0_ACCEL_LN

    def flush_fifo(self) -> None:
        self._write(REG_FIFO_CONFIG2, FIFO_CONFIG2_FLUSH)

    def fifo_count(self) -> int:
        """Complete packets waiting in the FIFO."""
        lo, hi = self._read_block(REG_FIFO_COUNT_0, 2)
        return lo | (hi << 8)

    def read_fifo_packet(self) -> FifoSample | None:
        """Pop one packet; None for a packet still marked "no data" (start-up)."""
        return decode_fifo_packet(self._read_block(REG_FIFO_DATA, FIFO_PACKET_SIZE_HIRES))

    def read_fifo(self, max_packets: int) -> tuple[list[FifoSample | None], int]:
        """Read up to `max_packets` packets; returns them (None entries: no data yet) and the FIFO count
        seen before reading, which tells an overflow (count at capacity) from a normal backlog."""
        count = self.fifo_count()
        return [self.read_fifo_packet() for _ in range(min(count, max_packets))], count
