"""The serial transport (`sim://` over TCP, `serial://` over a pty) and PodClient, against a minimal pod peer.

The peer is a faithful stand-in for the hardware we lack: it speaks the serial framing of PROTOCOL.md on a
real socket or pseudo-terminal, streams SAMPLE reports at 200 Hz, answers GET_FEATURE for INFO and
COMMAND_RESULT, and handles commands the way the pod documents them (PENDING while calibrating, BAD_ARGUMENT,
UNKNOWN_COMMAND). The pod-sim binary test lives in test_transport_sim.py.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import threading
import time
from collections.abc import Iterator

import pytest

from edge.pods.client import PodClient
from edge.pods.errors import CommandFailed, PodDisconnected, PodError, PodTimeout
from edge.pods.framing import Channel, FrameDecoder, encode_frame
from edge.pods.protocol import (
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
    args_set_rate,
    decode_report,
)
from edge.pods.transport import open_pod
from edge.pods.transport_serial import SerialPodTransport

SERIAL = "E6613852834A2B2F"
GYRO_BIAS_RPS = (0.001, -0.002, 0.0005)


class PodPeer:
    """The pod end of a byte stream (any fd: socket or pty master), run on its own thread."""

    def __init__(self, fd: int, rate_hz: int = 200, answer_features: bool = True) -> None:
        self.fd = fd
        self.period_s = 1.0 / rate_hz
        self.answer_features = answer_features
        self.garbage_every = 0  # inject a broken frame after every Nth sample
        self.calibration_polls = 3  # COMMAND_RESULT reads answered PENDING before a calibration ends
        self.seq = 0
        self.location = BodyLocation.UNASSIGNED
        self.report_rate_hz = rate_hz
        self.result = CommandResultReport(0, 0, CommandStatus.NO_COMMAND, 0)
        self._pending_polls = 0
        self._decoder = FrameDecoder()
        self._stop = threading.Event()
        self._t0_ns = time.monotonic_ns()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def now_us(self) -> int:
        return (time.monotonic_ns() - self._t0_ns) // 1000

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)

    def _run(self) -> None:
        next_sample_s = time.monotonic()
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
                    self._send_sample()
            except OSError:
                return  # the host end went away

    def _send_sample(self) -> None:
        sample = SampleReport(
            seq=self.seq,
            t_pod_us=self.now_us(),
            flags=SampleFlags.AT_REST,
            quat_world_from_sensor=(1.0, 0.0, 0.0, 0.0),
            acc_world_mps2=(0.0, 0.0, 0.01),
            gyr_sensor_rps=(0.0, 0.0, 0.0),
            temperature_c=31.25,
            dropped_count=0,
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
            return InfoReport(
                fw_version=(0, 1, 0),
                hardware=Hardware.SIMULATOR,
                serial=SERIAL,
                body_location=self.location,
                imu_who_am_i=0xE9,
                report_rate_hz=self.report_rate_hz,
                fusion_rate_hz=400,
                measured_imu_rate_mhz=400_000,
                uptime_ms=self.now_us() // 1000,
                usb_dropped_count=0,
                i2c_error_count=0,
                imu_reinit_count=0,
                fifo_overflow_count=0,
                calib_flags=CalibFlags(0),
                status=LedCode.OK,
                gyro_bias_rps=GYRO_BIAS_RPS,
                temperature_c=31.25,
            ).encode()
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
                self.location = BodyLocation(args[0])
            else:
                status = CommandStatus.BAD_ARGUMENT
        elif command.command == Command.SET_RATE:
            (rate_hz,) = struct.unpack_from("<H", args)
            if rate_hz in (25, 50, 100, 200):
                self.report_rate_hz = rate_hz
            else:
                status = CommandStatus.BAD_ARGUMENT
        elif command.command == Command.CALIBRATE_GYRO:
            payload = struct.pack("<3f", *GYRO_BIAS_RPS)
            self._pending_polls = self.calibration_polls
        elif command.command == Command.TIME_SYNC:
            payload = struct.pack("<Q", now_us)
        self.result = CommandResultReport(command.command, token, status, now_us, payload)


TcpPod = tuple[str, PodPeer, socket.socket, SerialPodTransport]


@pytest.fixture
def tcp_pod() -> Iterator[TcpPod]:
    """A listening socket; the peer starts on the first connection. Yields (URL, peer, conn, transport)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    holder: dict[str, object] = {}

    def accept() -> None:
        conn, _ = server.accept()
        holder["conn"] = conn
        holder["peer"] = PodPeer(conn.fileno())

    acceptor = threading.Thread(target=accept, daemon=True)
    acceptor.start()
    url = f"sim://127.0.0.1:{port}"
    transport = open_pod(url)
    acceptor.join(timeout=5)
    peer = holder["peer"]
    conn = holder["conn"]
    assert isinstance(peer, PodPeer) and isinstance(conn, socket.socket)
    try:
        assert isinstance(transport, SerialPodTransport)
        yield url, peer, conn, transport
    finally:
        transport.close()
        peer.stop()
        conn.close()
        server.close()


def read_samples(transport: SerialPodTransport, duration_s: float) -> list[SampleReport]:
    samples = []
    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:
        data = transport.read_report(0.2)
        if data is not None:
            report = decode_report(data)
            assert isinstance(report, SampleReport)
            samples.append(report)
    return samples


def test_samples_stream_in_order(tcp_pod: TcpPod) -> None:
    _, peer, _, transport = tcp_pod
    samples = read_samples(transport, 0.5)
    assert len(samples) >= 20
    seqs = [s.seq for s in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert transport.bad_frame_count == 0
    assert transport.url.startswith("sim://127.0.0.1:")


def test_info_and_commands_while_samples_flow(tcp_pod: TcpPod) -> None:
    _, peer, _, transport = tcp_pod
    client = PodClient(transport)
    info = client.info()
    assert info.serial == SERIAL and info.hardware is Hardware.SIMULATOR

    client.set_body_location(BodyLocation.LEFT_FOREARM)
    assert client.info().body_location is BodyLocation.LEFT_FOREARM
    # Samples sent while the commands ran were buffered, not lost, and carry the new location after it.
    # (pyserial's socket:// empties its input once when it connects, so the first seen seq may be > 0.)
    samples = read_samples(transport, 0.3)
    seqs = [s.seq for s in samples]
    assert seqs[0] < 10
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert samples[-1].body_location is BodyLocation.LEFT_FOREARM

    assert client.calibrate_gyro(duration_ms=500) == pytest.approx(GYRO_BIAS_RPS, abs=1e-7)
    assert client.time_sync() >= 0
    client.set_rate(100)
    assert client.info().report_rate_hz == 100


def test_non_ok_status_raises_command_failed(tcp_pod: TcpPod) -> None:
    _, _, _, transport = tcp_pod
    client = PodClient(transport)
    with pytest.raises(CommandFailed, match="BAD_ARGUMENT"):
        client.command(Command.SET_RATE, args_set_rate(123))
    with pytest.raises(ValueError, match="123"):
        client.set_rate(123)


def test_broken_frames_are_counted_and_reports_keep_flowing(tcp_pod: TcpPod) -> None:
    _, peer, _, transport = tcp_pod
    peer.garbage_every = 5
    samples = read_samples(transport, 0.5)
    assert len(samples) >= 20
    assert transport.bad_frame_count >= 3


def test_unanswered_feature_times_out(tcp_pod: TcpPod) -> None:
    _, peer, _, transport = tcp_pod
    transport.feature_timeout_s = 0.2
    with pytest.raises(PodTimeout, match="0x07"):
        transport.get_feature(0x07)
    peer.answer_features = False
    with pytest.raises(PodTimeout, match="SET_BODY_LOCATION"):
        PodClient(transport).command(Command.SET_BODY_LOCATION, b"\x01", timeout_s=0.5)
    # The link still works once the pod answers again.
    peer.answer_features = True
    assert PodClient(transport).info().serial == SERIAL


def test_closed_link_raises_disconnected_after_buffered_reports(tcp_pod: TcpPod) -> None:
    _, peer, conn, transport = tcp_pod
    time.sleep(0.2)
    peer.stop()
    conn.shutdown(socket.SHUT_RDWR)
    conn.close()
    delivered = 0
    with pytest.raises(PodDisconnected, match="sim://"):
        for _ in range(10_000):
            if transport.read_report(1.0) is not None:
                delivered += 1
    assert delivered >= 10  # the reports received before the close were not thrown away
    with pytest.raises(PodDisconnected):
        transport.get_feature(ReportId.INFO)
    with pytest.raises(PodDisconnected):
        transport.set_feature(CommandReport(Command.IDENTIFY, 1).encode())


def test_nothing_listening_raises_pod_error() -> None:
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # bound then closed: nothing listens on it
    with pytest.raises(PodError, match=str(port)):
        open_pod(f"sim://127.0.0.1:{port}")


def test_serial_url_over_a_pty() -> None:
    master_fd, slave_fd = os.openpty()
    slave_path = os.ttyname(slave_fd)
    peer = PodPeer(master_fd)
    transport = open_pod(f"serial://{slave_path}")
    try:
        assert isinstance(transport, SerialPodTransport)
        samples = read_samples(transport, 0.3)
        assert len(samples) >= 10
        seqs = [s.seq for s in samples]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        client = PodClient(transport)
        client.set_body_location(BodyLocation.PELVIS)
        assert client.info().body_location is BodyLocation.PELVIS
    finally:
        transport.close()
        peer.stop()
        os.close(master_fd)
        os.close(slave_fd)


def test_bad_urls_name_the_problem() -> None:
    with pytest.raises(PodError, match="sim://HOST:PORT"):
        open_pod("sim://localhost")
    with pytest.raises(PodError, match="tcp://"):
        open_pod("tcp://127.0.0.1:5")
    with pytest.raises(PodError, match="/dev/does-not-exist"):
        open_pod("serial:///dev/does-not-exist")
