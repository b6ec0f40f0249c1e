"""Helpers the pod tests share: report factories, a reader loop, CRC resealing, the pod-sim binary, and
`PodPeer`, an in-test pod at the far end of a socket or pty.

`PodPeer` is a faithful stand-in for hardware we lack: it speaks the serial framing of PROTOCOL.md on a
real file descriptor, sends SAMPLE reports at the report rate (generated, or exactly a given script),
answers GET_FEATURE for INFO and COMMAND_RESULT, and handles commands the way the pod documents them
(PENDING while calibrating, BAD_ARGUMENT, UNKNOWN_COMMAND). The transports and the manager under test run
unchanged on top of it.
"""

from __future__ import annotations

import dataclasses
import os
import select
import struct
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import pytest

from edge.pods.errors import PodError
from edge.pods.framing import Channel, FrameDecoder, encode_frame
from edge.pods.protocol import (
    REPORT_RATES_HZ,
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
    ReportId,
    SampleFlags,
    SampleReport,
    crc16,
    decode_report,
)
from edge.pods.simulator import SimulatorError, require_binary
from edge.pods.transport import PodTransport

PEER_SERIAL = "E6613852834A2B2F"
PEER_GYRO_BIAS_RPS = (0.001, -0.002, 0.0005)


def make_sample(**overrides: object) -> SampleReport:
    """A SAMPLE report of a pod lying still and level; any field can be overridden."""
    fields: dict[str, object] = dict(
        seq=0,
        t_pod_us=0,
        flags=SampleFlags(0),
        quat_world_from_sensor=(1.0, 0.0, 0.0, 0.0),
        acc_world_mps2=(0.0, 0.0, 0.0),
        gyr_sensor_rps=(0.0, 0.0, 0.0),
        temperature_c=25.0,
        dropped_count=0,
        body_location=BodyLocation.UNASSIGNED,
    )
    fields.update(overrides)
    return SampleReport(**fields)  # type: ignore[arg-type]


def make_info(**overrides: object) -> InfoReport:
    """INFO of a healthy simulated pod at 200 Hz with fresh counters; any field can be overridden."""
    fields: dict[str, object] = dict(
        fw_version=(0, 1, 0),
        hardware=Hardware.SIMULATOR,
        serial=PEER_SERIAL,
        body_location=BodyLocation.UNASSIGNED,
        imu_who_am_i=0xE9,
        report_rate_hz=200,
        fusion_rate_hz=400,
        measured_imu_rate_mhz=400_000,
        uptime_ms=0,
        usb_dropped_count=0,
        i2c_error_count=0,
        imu_reinit_count=0,
        fifo_overflow_count=0,
        calib_flags=CalibFlags(0),
        status=LedCode.OK,
        gyro_bias_rps=(0.0, 0.0, 0.0),
        temperature_c=25.0,
    )
    fields.update(overrides)
    return InfoReport(**fields)  # type: ignore[arg-type]


def reseal(data: bytes | bytearray) -> bytes:
    """Bytes 0..62 of `data` with a fresh crc16, so only the deliberately broken field is wrong."""
    body = bytes(data[:62])
    return body + struct.pack("<H", crc16(body))


def read_samples(transport: PodTransport, duration_s: float) -> list[SampleReport]:
    """Every input report for `duration_s`, each of which must decode as a SAMPLE."""
    samples: list[SampleReport] = []
    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:
        data = transport.read_report(0.2)
        if data is not None:
            report = decode_report(data)
            assert isinstance(report, SampleReport)
            samples.append(report)
    return samples


def pod_sim_binary_or_fail() -> Path:
    """The built pod-sim binary. CI builds it before pytest, so a missing one fails, naming the build."""
    try:
        return require_binary()
    except SimulatorError as err:
        pytest.fail(str(err))


class PodPeer:
    """The pod end of a byte stream (any fd: socket or pty master), run on its own thread.

    Without `script` it generates a still pod's SAMPLE reports with consecutive seq. With `script` it sends
    those input reports instead, one per report period after `script_delay_s` (a 64-byte report is
    framed, anything else is sent as raw bytes, e.g. a broken frame), then sets `script_done`.
    """

    def __init__(
        self,
        fd: int,
        rate_hz: int = 200,
        *,
        info: InfoReport | None = None,
        script: Sequence[bytes] | None = None,
        script_delay_s: float = 0.0,
    ) -> None:
        self.fd = fd
        self.period_s = 1.0 / rate_hz
        self.info = info or make_info(report_rate_hz=rate_hz, gyro_bias_rps=PEER_GYRO_BIAS_RPS)
        self.answer_features = True
        self.garbage_every = 0  # inject a broken frame after every Nth generated sample
        self.calibration_polls = 3  # COMMAND_RESULT reads answered PENDING before a calibration ends
        self.seq = 0
        self.result = CommandResultReport(0, 0, CommandStatus.NO_COMMAND, 0)
        self.script_done = threading.Event()
        self._script = list(script) if script is not None else None
        self._script_delay_s = script_delay_s
        self._pending_polls = 0
        self._decoder = FrameDecoder()
        self._stop = threading.Event()
        self._t0_ns = time.monotonic_ns()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @property
    def location(self) -> BodyLocation:
        return self.info.body_location

    def now_us(self) -> int:
        return (time.monotonic_ns() - self._t0_ns) // 1000

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)

    def _run(self) -> None:
        next_sample_s = time.monotonic() + self._script_delay_s
        while not self._stop.is_set():
            timeout_s = max(0.0, next_sample_s - time.monotonic())
            readable, _, _ = select.select([self.fd], [], [], timeout_s)
            try:
                if readable:
                    data = os.read(self.fd, 4096)
                    if not data:
                        return
                    for channel, body in self._decoder.feed(data):
                        self._on_frame(channel, body)
                if time.monotonic() >= next_sample_s:
                    next_sample_s += self.period_s
                    self._send_next()
            except OSError:
                return  # the host end went away

    def _send_next(self) -> None:
        if self._script is None:
            self._send_generated()
        elif self._script:
            report = self._script.pop(0)
            os.write(self.fd, encode_frame(Channel.INPUT, report) if len(report) == REPORT_SIZE else report)
        else:
            self.script_done.set()

    def _send_generated(self) -> None:
        sample = make_sample(
            seq=self.seq,
            t_pod_us=self.now_us(),
            flags=SampleFlags.AT_REST,
            acc_world_mps2=(0.0, 0.0, 0.01),
            temperature_c=self.info.temperature_c,
            body_location=self.location,
        )
        self.seq += 1
        frame = encode_frame(Channel.INPUT, sample.encode())
        if self.garbage_every and self.seq % self.garbage_every == 0:
            frame += b"\x05\x01\x02\x00"  # a COBS frame of the wrong length
        os.write(self.fd, frame)

    def _on_frame(self, channel: Channel, body: bytes) -> None:
        if channel == Channel.GET_FEATURE:
            answer = self._feature(body[0])
            if answer is not None and self.answer_features:
                os.write(self.fd, encode_frame(Channel.FEATURE, answer))
        elif channel == Channel.SET_FEATURE:
            self._on_command(body)

    def _feature(self, report_id: int) -> bytes | None:
        if report_id == ReportId.INFO:
            return dataclasses.replace(self.info, uptime_ms=self.now_us() // 1000).encode()
        if report_id == ReportId.COMMAND_RESULT:
            result = self.result
            if self._pending_polls > 0:
                self._pending_polls -= 1
                result = CommandResultReport(
                    result.command, result.token, CommandStatus.PENDING, self.now_us()
                )
            return result.encode()
        return None  # like a USB device stalling an unknown GET_REPORT: no answer

    def _on_command(self, body: bytes) -> None:
        raw_command, token = body[1], body[2]
        now_us = self.now_us()
        try:
            command = CommandReport.decode(body)
        except PodError:
            self.result = CommandResultReport(raw_command, token, CommandStatus.UNKNOWN_COMMAND, now_us)
            return
        status = CommandStatus.OK
        payload = b""
        args = command.args
        if command.command == Command.SET_BODY_LOCATION:
            if args[0] in BodyLocation._value2member_map_:
                self.info = dataclasses.replace(self.info, body_location=BodyLocation(args[0]))
            else:
                status = CommandStatus.BAD_ARGUMENT
        elif command.command == Command.SET_RATE:
            (rate_hz,) = struct.unpack_from("<H", args)
            if rate_hz in REPORT_RATES_HZ:
                self.info = dataclasses.replace(self.info, report_rate_hz=rate_hz)
            else:
                status = CommandStatus.BAD_ARGUMENT
        elif command.command == Command.CALIBRATE_GYRO:
            payload = struct.pack("<3f", *self.info.gyro_bias_rps)
            self._pending_polls = self.calibration_polls
        elif command.command == Command.TIME_SYNC:
            payload = struct.pack("<Q", now_us)
        self.result = CommandResultReport(command.command, token, status, now_us, payload)
