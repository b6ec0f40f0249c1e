"""The pod wire protocol, version 1: one typed record per 64-byte report, encode and decode side by side.

`firmware/PROTOCOL.md` is the single definition of the bytes; this module follows it field by field and is
held byte-compatible with the Rust `pod-core` by the golden vectors in `firmware/golden/reports.json`.
Every decode failure is a `ProtocolError` whose `reason` is one of `REASONS`, so a receiver can count them.
"""

from __future__ import annotations

import binascii
import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

from edge.pods.errors import ProtocolError

PROTOCOL_VERSION = 1
REPORT_SIZE = 64
CRC_OFFSET = 62
# Only a badly broken fusion state produces a norm this far from 1; f32 rounding stays near 1e-6.
QUAT_NORM_TOLERANCE = 1e-2
TEMPERATURE_CDEG_PER_C = 100
REBOOT_BOOTLOADER_MAGIC = 0xB007100D
COMMAND_ARGS_SIZE = 59
RESULT_PAYLOAD_SIZE = 50
# SET_RATE accepts only these; CALIBRATE_GYRO / CALIBRATE_ACCEL durations lie in this range (inclusive).
REPORT_RATES_HZ = (25, 50, 100, 200)
CALIBRATION_DURATION_MS = (500, 10000)
# USB identity: pid.codes VID, a test-range PID until a real one is assigned.
POD_USB_VID = 0x1209
POD_USB_PID = 0x000A

# The stable `ProtocolError.reason` keys this module raises.
REASONS = ("short", "long", "crc", "report_id", "version", "enum", "nonfinite", "quat_norm")


class ReportId(IntEnum):
    SAMPLE = 0x01
    INFO = 0x02
    COMMAND = 0x03
    COMMAND_RESULT = 0x04


class SampleFlags(IntFlag):
    AT_REST = 1 << 0
    GYRO_CALIBRATED = 1 << 1
    IMU_ERROR = 1 << 2
    SAMPLES_DROPPED = 1 << 3
    ACC_OVER_RANGE = 1 << 4
    GYR_OVER_RANGE = 1 << 5
    TIME_SYNCED = 1 << 6
    IDENTIFYING = 1 << 7
    BIAS_CONVERGED = 1 << 8


class CalibFlags(IntFlag):
    GYRO_BIAS_STORED = 1 << 0
    ACCEL_CALIBRATION_STORED = 1 << 1
    LOADED_FROM_FLASH = 1 << 2
    STORED_RECORD_INVALID = 1 << 3


class BodyLocation(IntEnum):
    UNASSIGNED = 0
    PELVIS = 1
    HEAD = 2
    LEFT_FOREARM = 3
    RIGHT_FOREARM = 4
    LEFT_LOWER_LEG = 5
    RIGHT_LOWER_LEG = 6

    @property
    def smpl_joint(self) -> int | None:
        """The SMPL joint index of the segment the pod is strapped to (None when unassigned)."""
        return _SMPL_JOINT_OF_LOCATION[self]

    @classmethod
    def parse(cls, text: str) -> BodyLocation:
        """`pelvis`, `left-forearm`, `LEFT_FOREARM` or `3` -> BodyLocation; ValueError names the choices."""
        key = text.strip().upper().replace("-", "_")
        if key.isdigit() and int(key) in cls._value2member_map_:
            return cls(int(key))
        if key in cls.__members__:
            return cls[key]
        choices = ", ".join(m.name.lower() for m in cls)
        raise ValueError(f"unknown body location {text!r}; expected one of {choices}")


_SMPL_JOINT_OF_LOCATION = {
    BodyLocation.UNASSIGNED: None,
    BodyLocation.PELVIS: 0,
    BodyLocation.HEAD: 15,
    BodyLocation.LEFT_FOREARM: 18,
    BodyLocation.RIGHT_FOREARM: 19,
    BodyLocation.LEFT_LOWER_LEG: 4,
    BodyLocation.RIGHT_LOWER_LEG: 5,
}


class Hardware(IntEnum):
    RP2350 = 1
    RP2040 = 2
    SIMULATOR = 3
    HOST_I2C = 4


class LedCode(IntEnum):
    BOOT = 0
    OK = 1
    NO_HOST = 2
    IMU_ERROR = 3
    CALIBRATING = 4
    IDENTIFY = 5
    BOOTLOADER = 6


class Command(IntEnum):
    SET_BODY_LOCATION = 1
    SET_RATE = 2
    IDENTIFY = 3
    CALIBRATE_GYRO = 4
    CALIBRATE_ACCEL = 5
    SAVE_CALIBRATION = 6
    TIME_SYNC = 7
    REBOOT_BOOTLOADER = 8
    RESET_COUNTERS = 9


class CommandStatus(IntEnum):
    OK = 0
    PENDING = 1
    UNKNOWN_COMMAND = 2
    BAD_ARGUMENT = 3
    BAD_CRC = 4
    NOT_AT_REST = 5
    FLASH_ERROR = 6
    BUSY = 7
    NO_COMMAND = 8


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor)."""
    return binascii.crc_hqx(data, 0xFFFF)


Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


# --- helpers shared by the records -------------------------------------------------------------------


def _seal(body: bytearray) -> bytes:
    """Append the crc16 of bytes 0..62 to a 62-byte body."""
    assert len(body) == CRC_OFFSET, len(body)
    return bytes(body) + struct.pack("<H", crc16(bytes(body)))


def _check_length_crc(data: bytes) -> None:
    """Length and CRC: the checks every report shares, before any field is trusted."""
    if len(data) < REPORT_SIZE:
        raise ProtocolError("short", f"{len(data)} bytes, a report is {REPORT_SIZE}")
    if len(data) > REPORT_SIZE:
        raise ProtocolError("long", f"{len(data)} bytes, a report is {REPORT_SIZE}")
    (crc_sent,) = struct.unpack_from("<H", data, CRC_OFFSET)
    crc_computed = crc16(bytes(data[:CRC_OFFSET]))
    if crc_sent != crc_computed:
        raise ProtocolError("crc", f"crc16 0x{crc_sent:04X} sent, 0x{crc_computed:04X} computed")


def _check_frame(data: bytes, expected_id: ReportId) -> None:
    _check_length_crc(data)
    if data[0] != expected_id:
        raise ProtocolError("report_id", f"report id 0x{data[0]:02X}, expected 0x{int(expected_id):02X}")


def _check_version(data: bytes, offset: int = 1) -> None:
    if data[offset] != PROTOCOL_VERSION:
        raise ProtocolError("version", f"protocol version {data[offset]}, expected {PROTOCOL_VERSION}")


def _enum(kind: type[IntEnum], value: int, what: str) -> IntEnum:
    try:
        return kind(value)
    except ValueError:
        raise ProtocolError("enum", f"{what} {value} is not a {kind.__name__}") from None


def _finite(values: tuple[float, ...], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ProtocolError("nonfinite", f"{what} {values} is not finite")


def _zero_padded(data: bytes, size: int, what: str) -> bytes:
    """`data` padded with zeros to the fixed `size` of its field; ValueError when it does not fit."""
    if len(data) > size:
        raise ValueError(f"{what}: {len(data)} bytes, at most {size}")
    return bytes(data).ljust(size, b"\0")


def _temperature_cdeg(temperature_c: float) -> int:
    return max(-32768, min(32767, round(temperature_c * TEMPERATURE_CDEG_PER_C)))


# --- SAMPLE (0x01) -----------------------------------------------------------------------------------

_SAMPLE = struct.Struct("<BBHIQ4f3f3fhHBx")


@dataclass(frozen=True)
class SampleReport:
    """One fused IMU sample, pod -> host, 200 Hz by default."""

    seq: int
    t_pod_us: int
    flags: SampleFlags
    quat_world_from_sensor: Quat  # w, x, y, z
    acc_world_mps2: Vec3  # gravity removed
    gyr_sensor_rps: Vec3  # bias-corrected
    temperature_c: float  # carried as 0.01 degC
    dropped_count: int  # cumulative, wraps at 65536
    body_location: BodyLocation

    report_id = ReportId.SAMPLE

    def encode(self) -> bytes:
        body = bytearray(
            _SAMPLE.pack(
                ReportId.SAMPLE,
                PROTOCOL_VERSION,
                int(self.flags),
                self.seq,
                self.t_pod_us,
                *self.quat_world_from_sensor,
                *self.acc_world_mps2,
                *self.gyr_sensor_rps,
                _temperature_cdeg(self.temperature_c),
                self.dropped_count,
                self.body_location,
            )
        )
        return _seal(body)

    @classmethod
    def decode(cls, data: bytes) -> SampleReport:
        _check_frame(data, ReportId.SAMPLE)
        _check_version(data)
        (_, _, flags, seq, t_pod_us, qw, qx, qy, qz, ax, ay, az, gx, gy, gz, temp_cdeg, dropped, location) = (
            _SAMPLE.unpack_from(data)
        )
        body_location = _enum(BodyLocation, location, "body_location")
        quat = (qw, qx, qy, qz)
        acc = (ax, ay, az)
        gyr = (gx, gy, gz)
        _finite(quat, "quat_world_from_sensor")
        _finite(acc, "acc_world_mps2")
        _finite(gyr, "gyr_sensor_rps")
        norm = math.sqrt(sum(q * q for q in quat))
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            detail = f"quaternion norm {norm:.6f}, expected 1 +- {QUAT_NORM_TOLERANCE}"
            raise ProtocolError("quat_norm", detail)
        return cls(
            seq=seq,
            t_pod_us=t_pod_us,
            flags=SampleFlags(flags),
            quat_world_from_sensor=quat,
            acc_world_mps2=acc,
            gyr_sensor_rps=gyr,
            temperature_c=temp_cdeg / TEMPERATURE_CDEG_PER_C,
            dropped_count=dropped,
            body_location=body_location,  # type: ignore[arg-type]
        )


# --- INFO (0x02) -------------------------------------------------------------------------------------

_INFO = struct.Struct("<BB3sB8sBBHHIIIIHHBB3fh6x")


@dataclass(frozen=True)
class InfoReport:
    """Device information and counters, read with GET_REPORT(feature)."""

    fw_version: tuple[int, int, int]
    hardware: Hardware
    serial: str  # 16 upper-case hex digits, as in the USB serial string
    body_location: BodyLocation
    imu_who_am_i: int
    report_rate_hz: int
    fusion_rate_hz: int
    measured_imu_rate_mhz: int
    uptime_ms: int
    usb_dropped_count: int
    i2c_error_count: int
    imu_reinit_count: int
    fifo_overflow_count: int
    calib_flags: CalibFlags
    status: LedCode
    gyro_bias_rps: Vec3
    temperature_c: float  # carried as 0.01 degC

    report_id = ReportId.INFO

    @property
    def fw_version_str(self) -> str:
        return ".".join(str(v) for v in self.fw_version)

    @property
    def measured_imu_rate_hz(self) -> float:
        return self.measured_imu_rate_mhz / 1000.0

    def encode(self) -> bytes:
        serial_bytes = bytes.fromhex(self.serial)
        if len(serial_bytes) != 8:
            raise ValueError(f"serial {self.serial!r} must be 16 hex digits")
        body = bytearray(
            _INFO.pack(
                ReportId.INFO,
                PROTOCOL_VERSION,
                bytes(self.fw_version),
                self.hardware,
                serial_bytes,
                self.body_location,
                self.imu_who_am_i,
                self.report_rate_hz,
                self.fusion_rate_hz,
                self.measured_imu_rate_mhz,
                self.uptime_ms,
                self.usb_dropped_count,
                self.i2c_error_count,
                self.imu_reinit_count,
                self.fifo_overflow_count,
                int(self.calib_flags),
                self.status,
                *self.gyro_bias_rps,
                _temperature_cdeg(self.temperature_c),
            )
        )
        return _seal(body)

    @classmethod
    def decode(cls, data: bytes) -> InfoReport:
        _check_frame(data, ReportId.INFO)
        _check_version(data)
        (
            _,
            _,
            fw_version,
            hardware,
            serial_bytes,
            location,
            who_am_i,
            report_rate_hz,
            fusion_rate_hz,
            measured_mhz,
            uptime_ms,
            usb_dropped,
            i2c_errors,
            reinits,
            fifo_overflows,
            calib_flags,
            status,
            bx,
            by,
            bz,
            temp_cdeg,
        ) = _INFO.unpack_from(data)
        bias = (bx, by, bz)
        _finite(bias, "gyro_bias_rps")
        return cls(
            fw_version=(fw_version[0], fw_version[1], fw_version[2]),
            hardware=_enum(Hardware, hardware, "hardware"),  # type: ignore[arg-type]
            serial=serial_bytes.hex().upper(),
            body_location=_enum(BodyLocation, location, "body_location"),  # type: ignore[arg-type]
            imu_who_am_i=who_am_i,
            report_rate_hz=report_rate_hz,
            fusion_rate_hz=fusion_rate_hz,
            measured_imu_rate_mhz=measured_mhz,
            uptime_ms=uptime_ms,
            usb_dropped_count=usb_dropped,
            i2c_error_count=i2c_errors,
            imu_reinit_count=reinits,
            fifo_overflow_count=fifo_overflows,
            calib_flags=CalibFlags(calib_flags),
            status=_enum(LedCode, status, "status"),  # type: ignore[arg-type]
            gyro_bias_rps=bias,
            temperature_c=temp_cdeg / TEMPERATURE_CDEG_PER_C,
        )


# --- COMMAND (0x03) ----------------------------------------------------------------------------------

_COMMAND = struct.Struct(f"<BBB{COMMAND_ARGS_SIZE}s")


@dataclass(frozen=True)
class CommandReport:
    """A command, host -> pod with SET_REPORT(feature); `args` is zero-padded to 59 bytes."""

    command: Command
    token: int
    args: bytes = b""

    report_id = ReportId.COMMAND

    def __post_init__(self) -> None:
        # Pad here so a built report equals its own decode.
        object.__setattr__(self, "args", _zero_padded(self.args, COMMAND_ARGS_SIZE, "command arguments"))

    def encode(self) -> bytes:
        return _seal(bytearray(_COMMAND.pack(ReportId.COMMAND, self.command, self.token, self.args)))

    @classmethod
    def decode(cls, data: bytes) -> CommandReport:
        _check_frame(data, ReportId.COMMAND)
        _, command, token, args = _COMMAND.unpack_from(data)
        return cls(command=_enum(Command, command, "command"), token=token, args=args)  # type: ignore[arg-type]


def args_set_body_location(location: BodyLocation) -> bytes:
    return struct.pack("<B", location)


def args_set_rate(report_rate_hz: int) -> bytes:
    return struct.pack("<H", report_rate_hz)


def args_duration(duration_ms: int) -> bytes:
    """IDENTIFY, CALIBRATE_GYRO and CALIBRATE_ACCEL take one u16 duration."""
    return struct.pack("<H", duration_ms)


def args_time_sync(host_time_us: int) -> bytes:
    return struct.pack("<Q", host_time_us)


def args_reboot_bootloader() -> bytes:
    return struct.pack("<I", REBOOT_BOOTLOADER_MAGIC)


# --- COMMAND_RESULT (0x04) ---------------------------------------------------------------------------

_COMMAND_RESULT = struct.Struct(f"<BBBBQ{RESULT_PAYLOAD_SIZE}s")


@dataclass(frozen=True)
class CommandResultReport:
    """The result of the last COMMAND, read with GET_REPORT(feature).

    `command` stays a plain int: the pod echoes whatever byte it received (UNKNOWN_COMMAND answers carry
    values outside `Command`, and NO_COMMAND answers carry 0).
    """

    command: int
    token: int
    status: CommandStatus
    t_pod_us: int
    payload: bytes = b""  # zero-padded to 50 bytes on the wire

    report_id = ReportId.COMMAND_RESULT

    def __post_init__(self) -> None:
        object.__setattr__(self, "payload", _zero_padded(self.payload, RESULT_PAYLOAD_SIZE, "result payload"))

    def encode(self) -> bytes:
        packed = _COMMAND_RESULT.pack(
            ReportId.COMMAND_RESULT, self.command, self.token, self.status, self.t_pod_us, self.payload
        )
        return _seal(bytearray(packed))

    @classmethod
    def decode(cls, data: bytes) -> CommandResultReport:
        _check_frame(data, ReportId.COMMAND_RESULT)
        _, command, token, status, t_pod_us, payload = _COMMAND_RESULT.unpack_from(data)
        return cls(
            command=command,
            token=token,
            status=_enum(CommandStatus, status, "status"),  # type: ignore[arg-type]
            t_pod_us=t_pod_us,
            payload=payload,
        )

    def payload_vec3(self) -> Vec3:
        """CALIBRATE_GYRO (gyro_bias_rps) and CALIBRATE_ACCEL (acc_scale) results."""
        x, y, z = struct.unpack_from("<3f", self.payload)
        return (x, y, z)

    def payload_u64(self) -> int:
        """TIME_SYNC result: the pod time in us at which the command was received."""
        (value,) = struct.unpack_from("<Q", self.payload)
        return int(value)


# --- dispatch and counting ---------------------------------------------------------------------------

Report = SampleReport | InfoReport | CommandResultReport

_POD_TO_HOST: dict[int, type[SampleReport] | type[InfoReport] | type[CommandResultReport]] = {
    ReportId.SAMPLE: SampleReport,
    ReportId.INFO: InfoReport,
    ReportId.COMMAND_RESULT: CommandResultReport,
}


def decode_report(data: bytes) -> Report:
    """Decode any report a pod sends; raises only ProtocolError (reason in REASONS)."""
    data = bytes(data)
    if len(data) < REPORT_SIZE:
        raise ProtocolError("short", f"{len(data)} bytes, a report is {REPORT_SIZE}")
    kind = _POD_TO_HOST.get(data[0])
    if kind is None:
        # Length and CRC first, so a corrupted id is counted as "crc" like any other corruption.
        _check_length_crc(data)
        raise ProtocolError("report_id", f"report id 0x{data[0]:02X} is not one a pod sends")
    return kind.decode(data)


@dataclass
class ReportCounters:
    """Good reports, and bad ones per ProtocolError reason."""

    good_count: int = 0
    bad_counts: Counter[str] = field(default_factory=Counter)

    @property
    def bad_count(self) -> int:
        return sum(self.bad_counts.values())

    @property
    def total_count(self) -> int:
        return self.good_count + self.bad_count

    def decode(self, data: bytes) -> Report | None:
        """decode_report, counted: the report, or None when it was bad."""
        try:
            report = decode_report(data)
        except ProtocolError as err:
            self.bad_counts[err.reason] += 1
            return None
        self.good_count += 1
        return report
