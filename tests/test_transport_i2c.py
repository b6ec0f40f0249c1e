"""The host-side I2C pod: ICM-45686 driver, FIFO decoding, fusion, commands and fault recovery.

The chip is `fake_icm45686.FakeIcm45686Bus` (register map, real-time FIFO, NACKs); everything above it is
the real code: `open_i2c_pod` with the fake bus injected, the worker thread, VQF, the protocol encoder.
"""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from fake_icm45686 import ConstantRotation, FakeIcm45686Bus
from podkit import read_samples, reseal

from edge.body.rotations import quat_conj, quat_mul
from edge.pods import icm45686
from edge.pods.errors import PodDisconnected, PodError, ProtocolError
from edge.pods.protocol import (
    BodyLocation,
    Command,
    CommandReport,
    CommandResultReport,
    CommandStatus,
    Hardware,
    InfoReport,
    LedCode,
    ReportId,
    SampleFlags,
    SampleReport,
    args_duration,
    args_set_body_location,
    args_set_rate,
    args_time_sync,
    decode_report,
)
from edge.pods.transport_i2c import I2cPodSettings, I2cPodTransport, open_i2c_pod, parse_i2c_url

URL = "i2c://1/0x68"
# A pod lying tilted by 30 deg about x, still.
TILTED = (math.cos(math.radians(15)), math.sin(math.radians(15)), 0.0, 0.0)


def info(transport: I2cPodTransport) -> InfoReport:
    report = decode_report(transport.get_feature(ReportId.INFO))
    assert isinstance(report, InfoReport)
    return report


def command(transport: I2cPodTransport, cmd: int, args: bytes, token: int, timeout_s: float = 15.0):
    """Send a COMMAND and poll COMMAND_RESULT until it is no longer PENDING (what PodClient does)."""
    transport.set_feature(CommandReport(Command(cmd), token, args).encode())
    deadline = time.monotonic() + timeout_s
    while True:
        result = decode_report(transport.get_feature(ReportId.COMMAND_RESULT))
        assert isinstance(result, CommandResultReport)
        if result.token == token and result.status != CommandStatus.PENDING:
            return result
        assert time.monotonic() < deadline, f"command {cmd} still pending"
        transport.read_report(0.05)  # keep the queue drained while waiting


def angle_between_deg(q1: np.ndarray, q2: np.ndarray) -> float:
    return math.degrees(2.0 * math.acos(min(1.0, abs(float(np.dot(q1, q2))))))


def gravity_in_sensor(q: np.ndarray) -> np.ndarray:
    """R(q)^T e_z: the third row of R(q)."""
    w, x, y, z = q
    return np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])


def inclination_error_deg(q_est: np.ndarray, q_true: np.ndarray) -> float:
    cos = float(np.dot(gravity_in_sensor(q_est), gravity_in_sensor(q_true)))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def truth(fake: FakeIcm45686Bus, transport: I2cPodTransport, report: SampleReport) -> np.ndarray:
    return fake.truth_quat(transport.boot_monotonic_ns + report.t_pod_us * 1000)


@pytest.fixture
def opened():
    transports: list[I2cPodTransport] = []

    def _open(fake: FakeIcm45686Bus, **settings) -> I2cPodTransport:
        transport = open_i2c_pod(URL, bus=fake, settings=I2cPodSettings(**settings))
        transports.append(transport)
        return transport

    yield _open
    for transport in transports:
        transport.close()


# --- driver ----------------------------------------------------------------------------------------


def packet(
    acc: list[int], gyr: list[int], temp_half_c: int = 10, ticks: int = 1234, header: int = 0x68
) -> bytes:
    return struct.pack("<B3h3hbH", header, *acc, *gyr, temp_half_c, ticks)


def test_decode_hand_built_packet():
    # +1 g on x (1024 LSB at +-32 g), -0.5 g on z; 100 dps on gyro y (819.2 -> 819 LSB at +-4000 dps).
    sample = icm45686.decode_fifo_packet(packet([1024, 0, -512], [0, 819, -1], temp_half_c=10))
    assert sample.valid
    assert sample.acc_sensor_mps2 == pytest.approx((9.80665, 0.0, -9.80665 / 2))
    assert sample.gyr_sensor_rps[1] == pytest.approx(math.radians(819 / 8.192))
    assert sample.gyr_sensor_rps[2] == pytest.approx(math.radians(-1 / 8.192))
    assert sample.temperature_c == pytest.approx(30.0)
    assert sample.timestamp_ticks == 1234
    assert not sample.acc_over_range and not sample.gyr_over_range
    assert icm45686.decode_fifo_packet(packet([32767, 0, 0], [0, 0, 0])).acc_over_range
    assert icm45686.decode_fifo_packet(packet([0, 0, 0], [0, -32767, 0])).gyr_over_range
    starting = icm45686.decode_fifo_packet(packet([0, 0, 1024], [-32768] * 3))
    assert starting.acc_valid and not starting.gyr_valid and not starting.valid
    assert icm45686.decode_fifo_packet(packet([0, 0, 0], [0, 0, 0], header=0x6B)).valid  # ODR/FSYNC bits
    with pytest.raises(icm45686.FifoFormatError):
        icm45686.decode_fifo_packet(bytes([0x80] * 16))  # what an empty FIFO reads as


def test_init_programs_the_chip_and_reads_gravity():
    fake = FakeIcm45686Bus(motion=ConstantRotation(quat0_world_from_sensor=TILTED))
    imu = icm45686.Icm45686(fake, 0x68)
    assert imu.init() == icm45686.WHO_AM_I_ICM45686
    # The firmware driver's choices (pod-core/src/icm45686.rs), register by register.
    assert fake.regs[icm45686.REG_PWR_MGMT0] == 0x0F  # gyro and accel low-noise
    assert fake.regs[icm45686.REG_ACCEL_CONFIG0] == 0x07  # +-32 g, 400 Hz
    assert fake.regs[icm45686.REG_GYRO_CONFIG0] == 0x07  # +-4000 dps, 400 Hz
    assert fake.regs[icm45686.REG_FIFO_CONFIG0] == 0x87  # stop-on-full, 2 KiB
    assert fake.regs[icm45686.REG_FIFO_CONFIG3] == 0x07  # accel, gyro, FIFO on; 16-byte packets
    assert fake.regs[icm45686.REG_INT1_CONFIG0] == 0x81  # RESET_DONE and FIFO_FULL status
    time.sleep(0.1)
    samples = imu.read_fifo(200).samples
    assert len(samples) >= 20
    valid = [s for s in samples if s.valid]
    assert 10 <= len(valid) < len(samples)  # the gyro's start-up packets say "no data"
    acc = np.mean([s.acc_sensor_mps2 for s in valid], axis=0)
    # Tilted 30 deg about x: gravity in the sensor frame is (0, sin 30, cos 30) g, to 16-bit resolution.
    assert acc == pytest.approx([0.0, 9.80665 * 0.5, 9.80665 * math.cos(math.radians(30))], abs=0.01)


def test_fifo_overflow_is_reported_and_flushed():
    fake = FakeIcm45686Bus()
    imu = icm45686.Icm45686(fake, 0x68)
    imu.init()
    time.sleep(0.45)  # 128 packets fill the 2 KiB FIFO in 320 ms at 400 Hz
    with pytest.raises(icm45686.FifoOverflow):
        imu.read_fifo(200)
    assert fake.lost_samples > 0
    time.sleep(0.05)
    assert 5 <= len(imu.read_fifo(200).samples) < 128  # flushed, filling again


def test_soft_reset_nacks_for_a_moment():
    fake = FakeIcm45686Bus()
    fake.write_byte_data(0x68, icm45686.REG_MISC2, icm45686.SOFT_RST)
    with pytest.raises(OSError) as err:
        fake.read_byte_data(0x68, icm45686.REG_WHO_AM_I)
    assert err.value.errno == 121
    time.sleep(0.002)
    assert fake.read_byte_data(0x68, icm45686.REG_INT1_STATUS0) & icm45686.INT1_RESET_DONE
    assert fake.read_byte_data(0x68, icm45686.REG_INT1_STATUS0) == 0  # clear on read
    assert fake.read_byte_data(0x68, icm45686.REG_WHO_AM_I) == 0xE9
    with pytest.raises(ValueError):
        fake.read_i2c_block_data(0x68, icm45686.REG_FIFO_DATA, 33)  # smbus2's own limit


def test_open_fails_cleanly():
    with pytest.raises(PodDisconnected):
        open_i2c_pod("i2c://1/0x69", bus=FakeIcm45686Bus(address=0x68))
    with pytest.raises(icm45686.ImuNotFound):
        open_i2c_pod(URL, bus=FakeIcm45686Bus(who_am_i=0x47))
    assert parse_i2c_url("i2c://7/0x69") == (7, 0x69)
    assert parse_i2c_url("i2c://0/104") == (0, 0x68)
    for bad in ("i2c://1", "i2c://x/0x68", "i2c://1/0x80", "i2c://1/zz"):
        with pytest.raises(PodError):
            parse_i2c_url(bad)


# --- the pod on the host ----------------------------------------------------------------------------


def test_samples_follow_the_fake_motion(opened):
    true_odr_hz = 400 * (1 + 8000e-6)
    fake = FakeIcm45686Bus(
        motion=ConstantRotation(axis_sensor=(1.0, 0.5, 0.2), rate_rps=1.0, quat0_world_from_sensor=TILTED),
        clock_ppm=8000,
        gyr_noise_rps=0.002,
        acc_noise_mps2=0.02,
    )
    transport = opened(fake)
    reports = read_samples(transport, 3.0)
    assert len(reports) > 200
    seqs = [r.seq for r in reports]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    t_us = np.array([r.t_pod_us for r in reports])
    assert np.all(np.diff(t_us) > 0)
    assert np.median(np.diff(t_us)) == pytest.approx(5000, rel=0.05)  # 200 Hz reports
    for report in reports:
        q = np.array(report.quat_world_from_sensor)
        assert inclination_error_deg(q, truth(fake, transport, report)) < 2.0
        assert np.linalg.norm(report.acc_world_mps2) < 0.5  # pure rotation: no linear acceleration
    # Heading is free in 6D fusion, so compare the rotation between the first and the last report.
    first, last = reports[0], reports[-1]
    est_rel = _quat_rel(np.array(first.quat_world_from_sensor), np.array(last.quat_world_from_sensor))
    true_rel = _quat_rel(truth(fake, transport, first), truth(fake, transport, last))
    assert angle_between_deg(est_rel, true_rel) < 2.0
    assert angle_between_deg(true_rel, np.array([1.0, 0, 0, 0])) > 90  # it really turned
    pod_info = info(transport)
    assert pod_info.hardware == Hardware.HOST_I2C
    assert pod_info.serial == "12C0000000010068"
    assert pod_info.imu_who_am_i == 0xE9
    assert pod_info.fusion_rate_hz == 400
    assert pod_info.status == LedCode.OK
    # The real output rate is measured (0.8 % fast here), not assumed.
    assert pod_info.measured_imu_rate_hz == pytest.approx(true_odr_hz, rel=2.5e-3)
    assert pod_info.i2c_error_count == 0 and pod_info.imu_reinit_count == 0


def _quat_rel(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """qa^-1 (x) qb."""
    return quat_mul(quat_conj(qa), qb)


def test_i2c_fault_is_counted_and_recovered(opened):
    fake = FakeIcm45686Bus(motion=ConstantRotation(quat0_world_from_sensor=TILTED))
    transport = opened(fake)
    before = read_samples(transport, 0.5)
    assert before and info(transport).i2c_error_count == 0
    fake.fail_next(3)
    after = read_samples(transport, 1.0)
    pod_info = info(transport)
    assert pod_info.i2c_error_count >= 1
    assert pod_info.imu_reinit_count >= 1
    assert any(r.flags & SampleFlags.IMU_ERROR for r in after)
    assert len(after) > 100  # streaming again
    assert not after[-1].flags & SampleFlags.IMU_ERROR
    assert after[-1].seq == before[-1].seq + len(after)  # nothing lost between pod and reader
    for report in after[-50:]:
        q = np.array(report.quat_world_from_sensor)
        assert inclination_error_deg(q, truth(fake, transport, report)) < 1.0
    assert pod_info.status == LedCode.OK


def test_brown_out_is_noticed_and_reinitialised(opened):
    fake = FakeIcm45686Bus(motion=ConstantRotation(quat0_world_from_sensor=TILTED))
    transport = opened(fake)
    read_samples(transport, 0.3)
    fake.brown_out()  # no bus error at all: the chip just stops producing data
    after = read_samples(transport, 1.0)
    pod_info = info(transport)
    assert pod_info.imu_reinit_count >= 1
    assert pod_info.i2c_error_count == 0
    assert any(r.flags & SampleFlags.IMU_ERROR for r in after)
    assert len(after) > 100


def test_long_outage_then_gone(opened):
    fake = FakeIcm45686Bus()
    transport = opened(fake, gone_after_s=0.5)
    read_samples(transport, 0.2)
    fake.fail_for(0.3)  # shorter than gone_after_s: recovered
    read_samples(transport, 0.8)
    pod_info = info(transport)
    assert pod_info.i2c_error_count >= 2 and pod_info.imu_reinit_count >= 1
    fake.fail_for(60.0)
    with pytest.raises(PodDisconnected):
        read_samples(transport, 3.0)


def test_commands(opened):
    fake = FakeIcm45686Bus(motion=ConstantRotation(quat0_world_from_sensor=TILTED))
    transport = opened(fake)
    first = decode_report(transport.get_feature(ReportId.COMMAND_RESULT))
    assert isinstance(first, CommandResultReport) and first.status == CommandStatus.NO_COMMAND

    result = command(transport, Command.SET_BODY_LOCATION, args_set_body_location(BodyLocation.HEAD), 1)
    assert result.status == CommandStatus.OK
    assert info(transport).body_location == BodyLocation.HEAD
    assert command(transport, Command.SET_BODY_LOCATION, bytes([42]), 2).status == CommandStatus.BAD_ARGUMENT

    assert command(transport, Command.SET_RATE, args_set_rate(50), 3).status == CommandStatus.OK
    assert command(transport, Command.SET_RATE, args_set_rate(60), 4).status == CommandStatus.BAD_ARGUMENT
    read_samples(transport, 0.1)  # reports made before the change
    reports = read_samples(transport, 0.6)
    assert all(r.body_location == BodyLocation.HEAD for r in reports)
    assert np.median(np.diff([r.t_pod_us for r in reports])) == pytest.approx(20000, rel=0.05)
    assert info(transport).report_rate_hz == 50

    host_us = time.monotonic_ns() // 1000
    result = command(transport, Command.TIME_SYNC, args_time_sync(host_us), 5)
    assert result.status == CommandStatus.OK
    pod_us = result.payload_u64()
    assert abs(pod_us - (host_us - transport.boot_monotonic_ns // 1000)) < 1_000_000
    assert read_samples(transport, 0.2)[-1].flags & SampleFlags.TIME_SYNCED

    for unsupported in (Command.IDENTIFY, Command.SAVE_CALIBRATION, Command.REBOOT_BOOTLOADER):
        assert command(transport, unsupported, b"", 6).status == CommandStatus.UNKNOWN_COMMAND
    raw = bytearray(CommandReport(Command.SET_RATE, 7, args_set_rate(100)).encode())
    raw[1] = 0xEE  # no such command; resealed so only the command is wrong
    transport.set_feature(reseal(raw))
    result = decode_report(transport.get_feature(ReportId.COMMAND_RESULT))
    assert (result.command, result.token, result.status) == (0xEE, 7, CommandStatus.UNKNOWN_COMMAND)
    bad_crc = bytearray(reseal(raw))
    bad_crc[10] ^= 0xFF  # now the CRC is wrong
    transport.set_feature(bytes(bad_crc))
    result = decode_report(transport.get_feature(ReportId.COMMAND_RESULT))
    assert result.status == CommandStatus.BAD_CRC
    with pytest.raises(ProtocolError):
        transport.set_feature(b"\x03" * 10)
    with pytest.raises(PodError):
        transport.get_feature(0x07)


def test_calibrate_gyro(opened):
    bias_rps = (0.01, -0.02, 0.005)
    fake = FakeIcm45686Bus(
        motion=ConstantRotation(quat0_world_from_sensor=TILTED), gyr_bias_rps=bias_rps, gyr_noise_rps=0.003
    )
    transport = opened(fake)
    result = command(transport, Command.CALIBRATE_GYRO, args_duration(500), 9)
    assert result.status == CommandStatus.OK
    assert result.payload_vec3() == pytest.approx(bias_rps, abs=1e-3)
    assert (
        command(transport, Command.CALIBRATE_GYRO, args_duration(100), 10).status
        == CommandStatus.BAD_ARGUMENT
    )
    reports = read_samples(transport, 0.3)
    assert all(r.flags & SampleFlags.GYRO_CALIBRATED for r in reports)
    # Bias removed, to within one LSB at +-4000 dps (0.122 deg/s = 2.1e-3 rad/s).
    assert np.abs(np.mean([r.gyr_sensor_rps for r in reports], axis=0)).max() < 2.1e-3
    assert info(transport).gyro_bias_rps == pytest.approx(bias_rps, abs=1e-3)

    # Turning about a horizontal axis: the gyro is steady, but gravity swings through the sensor frame.
    moving = FakeIcm45686Bus(motion=ConstantRotation(axis_sensor=(1, 0, 0), rate_rps=0.5))
    result = command(opened(moving), Command.CALIBRATE_GYRO, args_duration(500), 11)
    assert result.status == CommandStatus.NOT_AT_REST


def test_reports_not_read_are_dropped_and_counted(opened):
    fake = FakeIcm45686Bus()
    transport = opened(fake, queue_reports=16)
    read_samples(transport, 0.2)
    time.sleep(0.5)  # the reader stalls: 100 reports made, 16 fit in the queue
    reports = read_samples(transport, 0.3)
    pod_info = info(transport)
    assert pod_info.usb_dropped_count > 0
    flagged = [r for r in reports if r.flags & SampleFlags.SAMPLES_DROPPED]
    assert flagged
    # The seq gap is exactly what dropped_count says the pod dropped (the protocol's rule).
    for prev, cur in zip(reports, reports[1:], strict=False):
        assert cur.seq - prev.seq - 1 == cur.dropped_count - prev.dropped_count


def test_stalled_host_overflows_the_fifo_and_recovers(opened):
    fake = FakeIcm45686Bus(motion=ConstantRotation(quat0_world_from_sensor=TILTED))
    transport = opened(fake)
    read_samples(transport, 0.3)
    with transport._lock:  # the host stalls (a long GC pause, a busy core): nobody reads the FIFO
        time.sleep(0.5)
    after = read_samples(transport, 0.5)
    pod_info = info(transport)
    assert pod_info.fifo_overflow_count >= 1
    assert pod_info.i2c_error_count == 0 and pod_info.imu_reinit_count == 0
    assert len(after) > 50
    assert np.all(np.diff([r.t_pod_us for r in after]) > 0)
