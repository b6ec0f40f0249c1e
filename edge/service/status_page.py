"""The appliance's status page: a small HTTP server on loopback that shows what `sipose service` is doing.

Routes: `/` the page (`status.html` beside this file: HTML, inline CSS and JS, no external resources, so it
works with no network), `/status.json` the latest snapshot (`Cache-Control: no-store`), `/healthz` 200
"ok"; anything else is 404. The page polls `/status.json` every 500 ms. A `snapshot()` that raises (or
returns something JSON cannot hold) answers 500 with the error text; the server goes on serving.

The snapshot contract (the service builds this dict; the page reads it; every panel may be absent, `pods`
may be empty and `pose` may be null, and the page shows "not reported" / "no pose yet" for those):

    {"service": {"state": "capturing", "uptime_s": 12.3, "version": "0.1.0", "error": ""},
     "pods": [{"serial": "5A1B...", "location": "pelvis", "connected": true, "rate_hz": 200.1,
               "missing_samples": 0, "bad_reports": 0, "reconnects": 0, "temperature_c": 31.5,
               "last_seen_s": 0.01}],
     "expected_locations": ["pelvis", "head", "left_forearm", "right_forearm", "left_lower_leg",
                            "right_lower_leg"],
     "camera": {"url": "oakd://", "state": "streaming", "frames": 700, "fps": 59.8, "errors": 0,
                "seen": true},
     "calibration": {"state": "calibrated", "subject": "default", "detail": "T-pose at 12:03:04"},
     "recording": {"state": "recording", "file": "/var/lib/sipose/recordings/sipose-...-000.mcap",
                   "bytes": 1234567, "free_bytes": 12345678901, "messages": 3400, "dropped": 0,
                   "error": ""},
     "pose": {"t_s": 123.4, "joints_m": [[0, 0.95, 0], ...], "parents": [-1, 0, 0, 0, 1, ...],
              "root_pos_m": [0, 0.95, 0], "flags": 0}}

- `calibration.state`: waiting | collecting | calibrated | reused | refused.
- `recording.state`: recording | stopped_disk_full | stopped_error | off | closed
  (edge.recording.writer's STATE_* plus "off" when no recorder is configured).
- `pose.joints_m`: 24 world joint positions (metres, Y up); `pose.parents`: 24 ints, -1 for the root
  (edge.body.skeleton.PARENTS, sent with every pose so the page does not keep its own copy).
- `last_seen_s`: seconds since the pod's last report; `bytes` / `free_bytes`: the current file's size and
  the free space on the card.

Non-finite floats (NaN fps before the first frame) are sent as null, and numpy arrays/scalars as lists and
numbers, so the service may hand over what it has. `snapshot()` is called on the server's request threads:
it must be cheap and thread-safe (return the latest dict the service built, not build one under a lock
held by the capture loop).
"""

from __future__ import annotations

import ipaddress
import json
import logging
import math
import socket
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from edge.errors import SiposeError

LOG = logging.getLogger(__name__)

PAGE_PATH = Path(__file__).with_name("status.html")
LOOPBACK_HOST = "127.0.0.1"
DEFAULT_ADDRESS = "127.0.0.1:8080"
_JOIN_TIMEOUT_S = 5.0


class StatusPageError(SiposeError):
    """The status page's address is malformed, or it cannot be served there."""


def parse_address(text: str) -> tuple[str, int]:
    """`"127.0.0.1:8080"`, `"[::1]:8080"` or `":8080"` (loopback) -> (host, port); port 0 picks a free one."""
    text = text.strip()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        raise StatusPageError(
            f"status address {text!r} has no port; expected HOST:PORT, [IPV6]:PORT or :PORT"
        )
    if host.startswith("[") or host.endswith("]"):
        if not (host.startswith("[") and host.endswith("]")):
            raise StatusPageError(f"status address {text!r} has an unclosed bracket; expected [IPV6]:PORT")
        host = host[1:-1]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise StatusPageError(f"status address {text!r}: {host!r} is not an IPv6 address") from None
    elif ":" in host:
        raise StatusPageError(f"status address {text!r}: write an IPv6 host in brackets, as [::1]:8080")
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise StatusPageError(f"status address {text!r}: port {port_text!r} is not a number in 0..65535")
    return host or LOOPBACK_HOST, int(port_text)


def _jsonable(value: Any) -> Any:
    """`value` with numpy arrays/scalars made plain and non-finite floats made None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if hasattr(value, "tolist"):  # numpy array or scalar, without importing numpy here
        return _jsonable(value.tolist())
    return value


class _Server(ThreadingHTTPServer):
    daemon_threads = True  # a stuck browser must not keep the service from exiting
    page_bytes: bytes
    snapshot: Callable[[], dict]

    def handle_error(self, request: Any, client_address: Any) -> None:
        # socketserver prints these (a browser closing mid-reply) to stderr; they belong in the log.
        LOG.debug("status page request from %s failed", client_address, exc_info=True)


class _Server6(_Server):
    address_family = socket.AF_INET6


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    server_version = "sipose-status"

    def do_GET(self) -> None:
        path = urlsplit(self.path).path
        if path in ("/", "/index.html"):
            self._send(HTTPStatus.OK, "text/html; charset=utf-8", self.server.page_bytes)
        elif path == "/status.json":
            self._send_status()
        elif path == "/healthz":
            self._send(HTTPStatus.OK, "text/plain; charset=utf-8", b"ok\n")
        else:
            self._send(HTTPStatus.NOT_FOUND, "text/plain; charset=utf-8", f"not found: {path}\n".encode())

    def _send_status(self) -> None:
        try:
            body = json.dumps(_jsonable(self.server.snapshot()), allow_nan=False).encode()
        except Exception as exc:  # any fault of the snapshot is reported, never kills the server
            LOG.warning("status snapshot failed", exc_info=True)
            text = f"status snapshot failed: {type(exc).__name__}: {exc}\n"
            self._send(HTTPStatus.INTERNAL_SERVER_ERROR, "text/plain; charset=utf-8", text.encode())
            return
        self._send(HTTPStatus.OK, "application/json", body)

    def _send(self, status: HTTPStatus, content_type: str, body: bytes) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")  # every poll must see the live state
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: Any) -> None:
        # http.server writes every request to stderr; the service's journal gets them at DEBUG instead.
        LOG.debug("%s %s", self.address_string(), format % args)

    def log_error(self, format: str, *args: Any) -> None:
        LOG.warning("%s %s", self.address_string(), format % args)


class StatusServer:
    """Serves the status page for `snapshot` at `address` (see `parse_address`) on a daemon thread."""

    def __init__(self, address: str, snapshot: Callable[[], dict]) -> None:
        self._host, self._port = parse_address(address or DEFAULT_ADDRESS)
        self._snapshot = snapshot
        try:
            self._page_bytes = PAGE_PATH.read_bytes()
        except OSError as exc:
            raise StatusPageError(f"the status page {PAGE_PATH} is missing from the install: {exc}") from exc
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """`http://HOST:PORT/`, with the bound port once started (so port 0 shows the one picked)."""
        port = self._server.server_address[1] if self._server is not None else self._port
        host = f"[{self._host}]" if ":" in self._host else self._host
        return f"http://{host}:{port}/"

    def start(self) -> StatusServer:
        """Binds and starts serving; StatusPageError when the address cannot be bound (in use, bad host)."""
        if self._server is not None:
            return self
        server_class = _Server6 if ":" in self._host else _Server
        try:
            server = server_class((self._host, self._port), _Handler)
        except OSError as exc:
            raise StatusPageError(
                f"cannot serve the status page on {self._host}:{self._port}: {exc}"
            ) from exc
        server.page_bytes = self._page_bytes
        server.snapshot = self._snapshot
        self._server = server
        self._thread = threading.Thread(target=server.serve_forever, name="sipose-status", daemon=True)
        self._thread.start()
        LOG.info("status page at %s", self.url)
        return self

    def stop(self) -> None:
        """Stops serving and closes the socket; safe to call twice or before start."""
        server, self._server = self._server, None
        if server is None:
            return
        server.shutdown()
        server.server_close()
        if self._thread is not None:
            self._thread.join(_JOIN_TIMEOUT_S)
            self._thread = None

    def __enter__(self) -> StatusServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
