"""The serial transport (`sim://` over TCP, `serial://` over a pty) and PodClient, against a minimal pod peer.

The peer (`podkit.PodPeer`) is a faithful stand-in for the hardware we lack: it speaks the serial framing
of PROTOCOL.md on a real socket or pseudo-terminal and answers commands the way the pod documents them.
The pod-sim binary test lives in test_transport_sim.py.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Iterator

import pytest
from podkit import PEER_GYRO_BIAS_RPS as GYRO_BIAS_RPS
from podkit import PEER_SERIAL as SERIAL
from podkit import PodPeer, read_samples

from edge.pods.client import PodClient
from edge.pods.errors import CommandFailed, PodDisconnected, PodError, PodTimeout
from edge.pods.protocol import BodyLocation, Command, CommandReport, Hardware, ReportId, args_set_rate
from edge.pods.transport import open_pod
from edge.pods.transport_serial import SerialPodTransport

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
