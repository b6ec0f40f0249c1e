"""The sd_notify protocol, client side: tell systemd we are ready, alive, stopping, or what we are doing.

The protocol (sd_notify(3)) is one datagram of `KEY=VALUE` lines sent to the AF_UNIX socket named by
`$NOTIFY_SOCKET`; a leading `@` names a socket in the abstract namespace. systemd sets it for units with
`Type=notify` (deploy/sipose.service) and, with `WatchdogSec=`, sets `WATCHDOG_USEC` (and `WATCHDOG_PID`):
the service must send `WATCHDOG=1` more often than that, and systemd recommends every half interval
(`feed_interval_s`).

Outside systemd (`NOTIFY_SOCKET` unset) every call is a no-op. A failed send is counted in `send_errors`
and logged once, never raised: capture must not die because systemd's socket went away.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
from collections.abc import Mapping

log = logging.getLogger(__name__)


def feed_interval_s(watchdog_interval_s: float | None) -> float | None:
    """How often to send `WATCHDOG=1`: half the watchdog interval (sd_watchdog_enabled(3)); None if off."""
    return None if watchdog_interval_s is None else watchdog_interval_s / 2.0


def _socket_address(value: str) -> bytes | None:
    """The sendto() address for `$NOTIFY_SOCKET`: a path, or `@name` -> b"\\0name"; None when unusable."""
    if value.startswith("@") and len(value) > 1:
        return b"\0" + os.fsencode(value[1:])
    if value.startswith("/"):
        return os.fsencode(value)
    if value:
        # vsock: and other transports (systemd >= 253) are for VMs; the appliance runs on the host.
        log.warning("NOTIFY_SOCKET=%r is not an AF_UNIX socket path; systemd notifications are off", value)
    return None


def _watchdog_interval_s(environ: Mapping[str, str]) -> float | None:
    """`WATCHDOG_USEC` in seconds, if it is meant for this process (`WATCHDOG_PID` unset or our pid)."""
    try:
        interval_us = int(environ.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    if interval_us <= 0:
        return None
    pid = environ.get("WATCHDOG_PID")
    # A child that inherited the variables must not feed its parent's watchdog.
    if pid is not None and pid != str(os.getpid()):
        return None
    return interval_us / 1e6


class SystemdNotifier:
    """sd_notify client: `ready`, `watchdog`, `status`, `stopping`, `watchdog_trigger`; thread-safe."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self._socket_name = env.get("NOTIFY_SOCKET", "")
        self._address = _socket_address(self._socket_name)
        self.enabled: bool = self._address is not None
        self.watchdog_interval_s: float | None = _watchdog_interval_s(env) if self.enabled else None
        self.send_errors = 0
        self._lock = threading.Lock()

    def ready(self, status: str = "") -> None:
        """Start-up is done (`READY=1`): systemd marks the unit started and units ordered after it start."""
        self._send("READY=1", *([f"STATUS={_one_line(status)}"] if status else []))

    def watchdog(self) -> None:
        """`WATCHDOG=1`: we are alive; call it every `feed_interval_s(watchdog_interval_s)` while healthy."""
        self._send("WATCHDOG=1")

    def status(self, text: str) -> None:
        """`STATUS=...`: one line shown by `systemctl status sipose`."""
        self._send(f"STATUS={_one_line(text)}")

    def stopping(self) -> None:
        """`STOPPING=1`: shutting down on purpose (the watchdog no longer applies)."""
        self._send("STOPPING=1")

    def watchdog_trigger(self) -> None:
        """`WATCHDOG=trigger`: ask systemd to act now as if the watchdog had expired (restart us)."""
        self._send("WATCHDOG=trigger")

    def _send(self, *lines: str) -> None:
        if self._address is None:
            return
        message = "\n".join(lines).encode()
        try:
            # A socket per message, as libsystemd does: nothing to keep open or to close, safe across threads.
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
                sock.sendto(message, self._address)
        except OSError as exc:
            with self._lock:
                self.send_errors += 1
                first = self.send_errors == 1
            if first:
                log.warning(
                    "cannot notify systemd at %s (%s); later failures are only counted",
                    self._socket_name,
                    exc,
                )


def _one_line(text: str) -> str:
    """A newline would start a new KEY=VALUE assignment: keep user text on its one line."""
    return " ".join(text.splitlines())
