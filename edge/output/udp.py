"""The sipose pose datagram (FORMAT.md): `encode_pose` / `decode_pose`, a JSON-line twin, and the sender.

One UDP datagram per frame, little-endian, fixed size (`POSE_DATAGRAM_BYTES`), versioned; see FORMAT.md
for the table. `UdpSink` is the non-blocking datagram plumbing shared with the VMC sender: a send never
blocks and never raises; what went wrong is counted in `SendStats` (no listener is normal for UDP).
"""

from __future__ import annotations

import errno
import json
import socket
import struct
from dataclasses import dataclass
from typing import Literal

import numpy as np

from edge.body.skeleton import N_JOINTS
from edge.output import OutputError
from edge.output.pose import PoseFlags, PoseFrame

POSE_MAGIC = b"SIPO"
POSE_VERSION = 1
DEFAULT_ADDRESS = "127.0.0.1:9763"
JSON_FORMAT_NAME = "sipose.pose"
MAX_UDP_PAYLOAD_BYTES = 65507  # IPv4: 65535 - 20 (IP header) - 8 (UDP header)

# magic, version, flags, seq, t_pose_s, t_host_s, latency_ms, confidence, contact (2), root_pos_m (3),
# root_vel_mps (3), then 24 quaternions w, x, y, z.
_HEADER = struct.Struct("<4sHHQddff2f3f3f")
_QUATS = struct.Struct(f"<{N_JOINTS * 4}f")
POSE_DATAGRAM_BYTES = _HEADER.size + _QUATS.size  # 456


class PoseDecodeError(OutputError):
    """A datagram is not a sipose pose datagram this code can read (magic, version, length, values)."""


def encode_pose(frame: PoseFrame) -> bytes:
    """The binary datagram of one frame (POSE_DATAGRAM_BYTES long); seq is sent modulo 2^64."""
    header = _HEADER.pack(
        POSE_MAGIC,
        POSE_VERSION,
        int(frame.flags),
        frame.seq % (1 << 64),
        frame.t_pose_s,
        frame.t_host_s,
        frame.latency_ms,
        frame.confidence,
        *frame.contact,
        *frame.root_pos_m,
        *frame.root_vel_mps,
    )
    return header + _QUATS.pack(*frame.quat_local_wxyz().ravel())


def decode_pose(data: bytes) -> PoseFrame:
    """A frame from a binary datagram; refuses a bad magic, another version or a wrong length."""
    if len(data) < 6:
        raise PoseDecodeError(f"datagram of {len(data)} bytes is too short for the 6-byte magic + version")
    if data[:4] != POSE_MAGIC:
        raise PoseDecodeError(f"bad magic {bytes(data[:4])!r}, expected {POSE_MAGIC!r}")
    (version,) = struct.unpack_from("<H", data, 4)
    if version != POSE_VERSION:
        raise PoseDecodeError(f"pose datagram version {version}, this decoder reads version {POSE_VERSION}")
    if len(data) != POSE_DATAGRAM_BYTES:
        raise PoseDecodeError(
            f"version {version} datagram is {len(data)} bytes, expected {POSE_DATAGRAM_BYTES}"
        )
    fields = _HEADER.unpack_from(data, 0)
    _, _, flags, seq, t_pose_s, t_host_s, latency_ms, confidence = fields[:8]
    values = np.array(fields[8:], dtype=np.float64)
    quat = np.array(_QUATS.unpack_from(data, _HEADER.size), dtype=np.float64).reshape(N_JOINTS, 4)
    try:
        return PoseFrame.from_quat(
            quat,
            seq=seq,
            t_pose_s=t_pose_s,
            t_host_s=t_host_s,
            root_pos_m=values[2:5],
            root_vel_mps=values[5:8],
            contact=values[0:2],
            confidence=confidence,
            flags=PoseFlags(flags),
            latency_ms=latency_ms,
        )
    except PoseDecodeError:
        raise
    except OutputError as exc:
        raise PoseDecodeError(f"pose datagram seq {seq} has bad values: {exc}") from None


def encode_pose_json(frame: PoseFrame) -> bytes:
    """The JSON-line form of one frame: one UTF-8 object and a newline (FORMAT.md), for scripting."""
    doc = {
        "format": JSON_FORMAT_NAME,
        "version": POSE_VERSION,
        "seq": frame.seq,
        "t_pose_s": frame.t_pose_s,
        "t_host_s": frame.t_host_s,
        "latency_ms": round(frame.latency_ms, 3),
        "confidence": round(frame.confidence, 6),
        "camera_dropout": frame.camera_dropout,
        "flags": int(frame.flags),
        "contact": np.round(frame.contact, 6).tolist(),
        "root_pos_m": np.round(frame.root_pos_m, 6).tolist(),
        "root_vel_mps": np.round(frame.root_vel_mps, 6).tolist(),
        "quat_local_wxyz": np.round(frame.quat_local_wxyz(), 7).tolist(),
    }
    return (json.dumps(doc, separators=(",", ":")) + "\n").encode()


def decode_pose_json(data: bytes) -> PoseFrame:
    """A frame from its JSON line; refuses another format name or version, and missing keys."""
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PoseDecodeError(f"pose JSON line does not parse: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != JSON_FORMAT_NAME:
        raise PoseDecodeError(f"not a {JSON_FORMAT_NAME!r} JSON object")
    if doc.get("version") != POSE_VERSION:
        raise PoseDecodeError(f"pose JSON version {doc.get('version')!r}, this decoder reads {POSE_VERSION}")
    keys = ("seq", "t_pose_s", "t_host_s", "latency_ms", "confidence", "flags", "contact", "root_pos_m")
    missing = [k for k in (*keys, "root_vel_mps", "quat_local_wxyz") if k not in doc]
    if missing:
        raise PoseDecodeError(f"pose JSON line lacks {missing}")
    try:
        return PoseFrame.from_quat(
            doc["quat_local_wxyz"],
            seq=doc["seq"],
            t_pose_s=doc["t_pose_s"],
            t_host_s=doc["t_host_s"],
            root_pos_m=doc["root_pos_m"],
            root_vel_mps=doc["root_vel_mps"],
            contact=doc["contact"],
            confidence=doc["confidence"],
            flags=PoseFlags(int(doc["flags"])),
            latency_ms=doc["latency_ms"],
        )
    except (OutputError, TypeError, ValueError) as exc:
        raise PoseDecodeError(f"pose JSON line has bad values: {exc}") from None


def parse_address(address: str, *, bind: bool = False) -> tuple[str, int]:
    """'host:port' or '[v6-host]:port' -> (host, port), port 1..65535 (0 too, "any free port", to bind)."""
    host, sep, port_text = address.rpartition(":")
    if not sep or not host or not port_text.isdigit():
        raise OutputError(f"address {address!r} is not HOST:PORT (e.g. 127.0.0.1:9763 or [::1]:9763)")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    port = int(port_text)
    if not (0 if bind else 1) <= port <= 65535:
        raise OutputError(f"port {port} in {address!r} is outside {0 if bind else 1}..65535")
    return host, port


@dataclass
class SendStats:
    """What a sink did since it opened; every datagram lands in exactly one count."""

    sent: int = 0  # datagrams handed to the kernel
    sent_bytes: int = 0
    refused: int = 0  # ECONNREFUSED: the receiver's port is closed (no listener); normal for UDP
    would_block: int = 0  # the socket buffer was full: dropped rather than wait
    too_big: int = 0  # larger than the sink's datagram limit or EMSGSIZE
    errors: int = 0  # any other OSError (network down, no route, ...)
    last_error: str = ""

    @property
    def dropped(self) -> int:
        return self.refused + self.would_block + self.too_big + self.errors


class UdpSink:
    """A non-blocking, connected UDP socket that counts its failures instead of raising them.

    Connected so that the kernel reports ICMP port-unreachable back as ECONNREFUSED (a count of "nobody is
    listening"); the connect is retried on each send until it succeeds, so a sink opened before the
    network is up starts sending when it is.
    """

    def __init__(
        self, address: str, *, broadcast: bool = False, max_datagram_bytes: int = MAX_UDP_PAYLOAD_BYTES
    ):
        if not 1 <= max_datagram_bytes <= MAX_UDP_PAYLOAD_BYTES:
            raise OutputError(
                f"max_datagram_bytes {max_datagram_bytes} is outside 1..{MAX_UDP_PAYLOAD_BYTES}"
            )
        host, port = parse_address(address)
        try:
            family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except (socket.gaierror, UnicodeError) as exc:
            raise OutputError(f"cannot resolve UDP address {address!r}: {exc}") from None
        self.address = address
        self.max_datagram_bytes = max_datagram_bytes
        self.stats = SendStats()
        self._sockaddr = sockaddr
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        if broadcast:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self._connected = False
        self._connect()

    def _connect(self) -> bool:
        try:
            self._sock.connect(self._sockaddr)
        except OSError as exc:
            self._count_error(exc)
            return False
        self._connected = True
        return True

    def _count_error(self, exc: OSError) -> None:
        self.stats.last_error = f"{self.address}: {exc}"
        if isinstance(exc, BlockingIOError):
            self.stats.would_block += 1
        elif isinstance(exc, ConnectionRefusedError):
            self.stats.refused += 1
        elif exc.errno == errno.EMSGSIZE:
            self.stats.too_big += 1
        else:
            self.stats.errors += 1

    def send(self, data: bytes) -> bool:
        """Hand one datagram to the kernel now; False (and a count) if it was not."""
        if self._sock.fileno() < 0:
            raise OutputError(f"UDP sink to {self.address} is closed")
        if len(data) > self.max_datagram_bytes:
            self.stats.too_big += 1
            self.stats.last_error = f"{self.address}: {len(data)} bytes > limit {self.max_datagram_bytes}"
            return False
        if not self._connected and not self._connect():
            return False
        try:
            self._sock.send(data)
        except OSError as exc:
            self._count_error(exc)
            return False
        self.stats.sent += 1
        self.stats.sent_bytes += len(data)
        return True

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> UdpSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class UdpPoseSender:
    """Sends each PoseFrame as one datagram, binary (FORMAT.md) or a JSON line; never blocks or raises."""

    def __init__(
        self,
        address: str = DEFAULT_ADDRESS,
        *,
        encoding: Literal["binary", "json"] = "binary",
        broadcast: bool = False,
    ) -> None:
        if encoding not in ("binary", "json"):
            raise OutputError(f"encoding {encoding!r} unknown; expected 'binary' or 'json'")
        self.encoding = encoding
        self._encode = encode_pose if encoding == "binary" else encode_pose_json
        self._sink = UdpSink(address, broadcast=broadcast)

    @property
    def stats(self) -> SendStats:
        return self._sink.stats

    def send(self, frame: PoseFrame) -> bool:
        """Send one frame now; False when it was dropped (counted in `stats`)."""
        return self._sink.send(self._encode(frame))

    def close(self) -> None:
        self._sink.close()

    def __enter__(self) -> UdpPoseSender:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
