"""The Python wire-protocol records: layout at the documented offsets, round trips, and every error reason."""

from __future__ import annotations

import math
import struct

import podkit
import pytest
from podkit import reseal

from edge.pods.errors import ProtocolError
from edge.pods.protocol import (
    REASONS,
    REPORT_SIZE,
    BodyLocation,
    CalibFlags,
    Command,
    CommandReport,
    CommandResultReport,
    CommandStatus,
    Hardware,
    InfoReport,
    LedCode,
    ReportCounters,
    SampleFlags,
    SampleReport,
    args_reboot_bootloader,
    args_time_sync,
    crc16,
    decode_report,
)

# Every field away from zero, and the extremes of the integer ones, so a misplaced offset shows.
LAYOUT_SAMPLE: dict[str, object] = dict(
    seq=0xDEADBEEF,
    t_pod_us=0x0123_4567_89AB_CDEF,
    flags=SampleFlags.AT_REST | SampleFlags.TIME_SYNCED,
    quat_world_from_sensor=(0.5, -0.5, 0.5, -0.5),
    acc_world_mps2=(-3.5, 0.125, 156.75),
    gyr_sensor_rps=(69.75, -69.75, 0.0),
    temperature_c=-12.34,
    dropped_count=65535,
    body_location=BodyLocation.RIGHT_LOWER_LEG,
)


def make_sample(**overrides: object) -> SampleReport:
    return podkit.make_sample(**{**LAYOUT_SAMPLE, **overrides})


def make_info() -> InfoReport:
    return podkit.make_info(
        fw_version=(0, 1, 2),
        hardware=Hardware.RP2040,
        body_location=BodyLocation.HEAD,
        measured_imu_rate_mhz=399_987,
        uptime_ms=123_456,
        usb_dropped_count=7,
        i2c_error_count=3,
        imu_reinit_count=1,
        fifo_overflow_count=2,
        calib_flags=CalibFlags.GYRO_BIAS_STORED | CalibFlags.LOADED_FROM_FLASH,
        status=LedCode.IDENTIFY,
        gyro_bias_rps=(0.0009765625, -0.001953125, 0.0),
        temperature_c=31.5,
    )


def test_crc16_check_value() -> None:
    assert crc16(b"123456789") == 0x29B1


def test_sample_layout_matches_protocol_md() -> None:
    b = make_sample().encode()
    assert len(b) == REPORT_SIZE
    assert b[0] == 0x01 and b[1] == 1
    assert struct.unpack_from("<H", b, 2)[0] == 0b100_0001
    assert b[4:8] == (0xDEADBEEF).to_bytes(4, "little")
    assert b[8:16] == (0x0123_4567_89AB_CDEF).to_bytes(8, "little")
    assert struct.unpack_from("<4f", b, 16) == (0.5, -0.5, 0.5, -0.5)
    assert struct.unpack_from("<3f", b, 32) == (-3.5, 0.125, 156.75)
    assert struct.unpack_from("<3f", b, 44) == (69.75, -69.75, 0.0)
    assert struct.unpack_from("<h", b, 56)[0] == -1234
    assert struct.unpack_from("<H", b, 58)[0] == 65535
    assert b[60] == 6 and b[61] == 0
    assert struct.unpack_from("<H", b, 62)[0] == crc16(b[:62])


def test_sample_round_trip() -> None:
    sample = make_sample()
    decoded = decode_report(sample.encode())
    assert decoded == sample
    assert isinstance(decoded, SampleReport)
    assert decoded.body_location is BodyLocation.RIGHT_LOWER_LEG
    assert SampleFlags.TIME_SYNCED in decoded.flags


def test_info_layout_and_round_trip() -> None:
    info = make_info()
    b = info.encode()
    assert b[0] == 0x02 and b[1] == 1
    assert b[2:5] == bytes([0, 1, 2]) and b[5] == 2
    assert b[6:14] == bytes.fromhex("E6613852834A2B2F")
    assert b[14] == 2 and b[15] == 0xE9
    assert struct.unpack_from("<HHIIIIHHBB", b, 16) == (200, 400, 399_987, 123_456, 7, 3, 1, 2, 0b101, 5)
    assert struct.unpack_from("<3fh", b, 42) == (0.0009765625, -0.001953125, 0.0, 3150)
    assert b[56:62] == bytes(6)
    assert decode_report(b) == info
    assert info.fw_version_str == "0.1.2"


def test_command_and_result_round_trip() -> None:
    command = CommandReport(Command.TIME_SYNC, token=42, args=args_time_sync(1_700_000_000_000_000))
    b = command.encode()
    assert b[:3] == bytes([0x03, 7, 42])
    assert struct.unpack_from("<Q", b, 3)[0] == 1_700_000_000_000_000
    assert b[11:62] == bytes(51)
    assert CommandReport.decode(b) == command
    assert struct.unpack_from("<I", args_reboot_bootloader())[0] == 0xB007100D

    result = CommandResultReport(4, 9, CommandStatus.OK, 55, struct.pack("<3f", 1.0, 2.0, -3.0))
    rb = result.encode()
    assert rb[:4] == bytes([0x04, 4, 9, 0])
    assert struct.unpack_from("<Q", rb, 4)[0] == 55
    decoded = decode_report(rb)
    assert decoded == result
    assert isinstance(decoded, CommandResultReport)
    assert decoded.payload_vec3() == (1.0, 2.0, -3.0)


def test_result_keeps_a_command_byte_outside_the_enum() -> None:
    # An UNKNOWN_COMMAND answer echoes the byte the pod got; the host must still be able to read it.
    result = CommandResultReport(0xEE, 3, CommandStatus.UNKNOWN_COMMAND, 1)
    assert decode_report(result.encode()) == result


def reason_of(data: bytes) -> str:
    with pytest.raises(ProtocolError) as info:
        decode_report(data)
    assert info.value.reason in REASONS
    return info.value.reason


def test_every_reason_is_raised_where_documented() -> None:
    good = bytearray(make_sample().encode())
    assert reason_of(bytes(good[:63])) == "short"
    assert reason_of(bytes(good) + b"\0") == "long"
    flipped = bytearray(good)
    flipped[20] ^= 0x10
    assert reason_of(bytes(flipped)) == "crc"
    assert reason_of(reseal(bytes([0x09]) + good[1:])) == "report_id"
    assert reason_of(reseal(bytes([0x03]) + good[1:])) == "report_id"  # COMMAND is host -> pod only
    assert reason_of(reseal(good[:1] + bytes([2]) + good[2:])) == "version"
    assert reason_of(reseal(good[:60] + bytes([7]) + good[61:])) == "enum"
    assert reason_of(reseal(good[:16] + struct.pack("<f", math.nan) + good[20:])) == "nonfinite"
    assert reason_of(reseal(good[:36] + struct.pack("<f", math.inf) + good[40:])) == "nonfinite"
    assert reason_of(reseal(good[:16] + struct.pack("<f", 0.9) + good[20:])) == "quat_norm"

    info = bytearray(make_info().encode())
    assert reason_of(reseal(info[:5] + bytes([9]) + info[6:])) == "enum"  # hardware
    assert reason_of(reseal(info[:41] + bytes([7]) + info[42:])) == "enum"  # LED code
    assert reason_of(reseal(info[:42] + struct.pack("<f", math.nan) + info[46:])) == "nonfinite"
    result = bytearray(CommandResultReport(1, 1, CommandStatus.OK, 0).encode())
    assert reason_of(reseal(result[:3] + bytes([9]) + result[4:])) == "enum"


def test_reserved_bytes_are_ignored_on_receipt() -> None:
    good = make_sample().encode()
    assert decode_report(reseal(good[:61] + b"\xaa" + good[62:])) == make_sample()


def test_counters_count_good_and_bad_by_reason() -> None:
    counters = ReportCounters()
    good = make_sample().encode()
    assert counters.decode(good) == make_sample()
    assert counters.decode(good[:10]) is None
    assert counters.decode(good[:-1] + bytes([good[-1] ^ 1])) is None
    assert counters.good_count == 1
    assert dict(counters.bad_counts) == {"short": 1, "crc": 1}
    assert counters.total_count == 3


def test_body_location_parse() -> None:
    assert BodyLocation.parse("left-forearm") is BodyLocation.LEFT_FOREARM
    assert BodyLocation.parse("PELVIS") is BodyLocation.PELVIS
    assert BodyLocation.parse("6") is BodyLocation.RIGHT_LOWER_LEG
    assert BodyLocation.HEAD.smpl_joint == 15
    with pytest.raises(ValueError, match="pelvis"):
        BodyLocation.parse("tail")


def test_oversized_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="59"):
        CommandReport(Command.IDENTIFY, 1, bytes(60))
