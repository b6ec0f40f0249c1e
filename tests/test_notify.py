"""edge.service.notify against real AF_UNIX datagram sockets, as systemd's notify socket receives them."""

from __future__ import annotations

import logging
import os
import socket
import struct
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from edge.service.notify import SystemdNotifier, feed_interval_s

REPO = Path(__file__).resolve().parent.parent


def _bound_socket(address: str | bytes) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(5.0)
    return sock


@pytest.fixture
def notify_socket(tmp_path: Path):
    path = tmp_path / "notify"
    with _bound_socket(str(path)) as sock:
        yield str(path), sock


def test_messages_reach_a_path_socket(notify_socket) -> None:
    path, sock = notify_socket
    notifier = SystemdNotifier({"NOTIFY_SOCKET": path})
    assert notifier.enabled

    notifier.ready("waiting for pods")
    assert sock.recv(4096) == b"READY=1\nSTATUS=waiting for pods"
    notifier.ready()
    assert sock.recv(4096) == b"READY=1"
    notifier.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    notifier.status("capturing\n6 pods")  # one line: a newline would start a new assignment
    assert sock.recv(4096) == b"STATUS=capturing 6 pods"
    notifier.stopping()
    assert sock.recv(4096) == b"STOPPING=1"
    notifier.watchdog_trigger()
    assert sock.recv(4096) == b"WATCHDOG=trigger"
    assert notifier.send_errors == 0


def test_abstract_namespace_socket() -> None:
    name = f"sipose-test-{uuid.uuid4().hex}"
    with _bound_socket(b"\0" + name.encode()) as sock:
        notifier = SystemdNotifier({"NOTIFY_SOCKET": f"@{name}"})
        notifier.ready("up")
        assert sock.recv(4096) == b"READY=1\nSTATUS=up"
        notifier.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
    assert notifier.send_errors == 0


def test_disabled_without_notify_socket(tmp_path: Path) -> None:
    notifier = SystemdNotifier({"WATCHDOG_USEC": "10000000"})
    assert not notifier.enabled
    assert notifier.watchdog_interval_s is None  # nobody to feed
    for call in (notifier.ready, notifier.watchdog, notifier.stopping, notifier.watchdog_trigger):
        call()
    notifier.status("x")
    assert notifier.send_errors == 0
    relative = SystemdNotifier({"NOTIFY_SOCKET": "vsock:2:1234"})  # not an AF_UNIX socket: off
    assert not relative.enabled


def test_watchdog_interval_from_the_environment(notify_socket) -> None:
    path, _ = notify_socket
    base = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "10000000"}
    assert SystemdNotifier(base).watchdog_interval_s == 10.0
    assert SystemdNotifier({**base, "WATCHDOG_PID": str(os.getpid())}).watchdog_interval_s == 10.0
    # Meant for another process (we inherited it): not ours to feed.
    assert SystemdNotifier({**base, "WATCHDOG_PID": str(os.getpid() + 1)}).watchdog_interval_s is None
    assert SystemdNotifier({**base, "WATCHDOG_USEC": "0"}).watchdog_interval_s is None
    assert SystemdNotifier({**base, "WATCHDOG_USEC": "ten"}).watchdog_interval_s is None
    assert SystemdNotifier({"NOTIFY_SOCKET": path}).watchdog_interval_s is None
    assert feed_interval_s(10.0) == 5.0
    assert feed_interval_s(None) is None


def test_a_vanished_socket_is_counted_and_logged_once(tmp_path: Path, caplog) -> None:
    path = tmp_path / "notify"
    sock = _bound_socket(str(path))
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(path)})
    notifier.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    sock.close()  # systemd went away: the path exists but nobody listens
    with caplog.at_level(logging.WARNING, logger="edge.service.notify"):
        notifier.watchdog()
        path.unlink()  # and now the path is gone too
        notifier.status("still capturing")
        notifier.ready()
    assert notifier.send_errors == 3
    assert len([r for r in caplog.records if r.name == "edge.service.notify"]) == 1


def test_a_real_subprocess_notifies_with_its_own_pid(notify_socket) -> None:
    """What systemd checks for NotifyAccess=main: the datagram's sender credentials are the main pid."""
    path, sock = notify_socket
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
    code = (
        "from edge.service.notify import SystemdNotifier, feed_interval_s\n"
        "n = SystemdNotifier()\n"
        "print(n.enabled, n.watchdog_interval_s, feed_interval_s(n.watchdog_interval_s))\n"
        "n.ready('capturing'); n.watchdog(); n.stopping()\n"
    )
    env = {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000"}
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        env=env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    received: list[tuple[bytes, int]] = []
    creds_size = struct.calcsize("3i")
    for _ in range(3):
        data, ancillary, _flags, _addr = sock.recvmsg(4096, socket.CMSG_SPACE(creds_size))
        (level, kind, creds) = ancillary[0]
        assert (level, kind) == (socket.SOL_SOCKET, socket.SCM_CREDENTIALS)
        received.append((data, struct.unpack("3i", creds[:creds_size])[0]))
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert out.split() == ["True", "4.0", "2.0"]
    assert received == [
        (b"READY=1\nSTATUS=capturing", proc.pid),
        (b"WATCHDOG=1", proc.pid),
        (b"STOPPING=1", proc.pid),
    ]
