"""A minimal OSC 1.0 codec: messages with int32 / float32 / string / blob arguments, and bundles.

Pure functions, no I/O (opensoundcontrol.org, "The Open Sound Control 1.0 Specification"):
- every field is big-endian and padded with NULs to a multiple of 4 bytes;
- OSC-string: the bytes, then 1..4 NULs (strings are encoded as UTF-8, a superset of the spec's ASCII);
- message: address pattern (an OSC-string starting with '/'), type tag string (',' + one tag per
  argument: i int32, f float32, s string, b blob = int32 size + bytes + padding), the arguments;
- bundle: the OSC-string "#bundle", a 64-bit NTP time tag (seconds since 1900 in the high 32 bits, the
  fraction in the low 32; the value 1 means "immediately"), then elements, each an int32 size and a
  message or bundle of that many bytes.
"""

from __future__ import annotations

import math
import numbers
import struct
from dataclasses import dataclass

from edge.output import OutputError

OscArg = int | float | str | bytes

TIMETAG_IMMEDIATELY = 1
BUNDLE_TAG = b"#bundle\0"
NTP_UNIX_OFFSET_S = 2_208_988_800  # seconds from 1900-01-01 (NTP epoch) to 1970-01-01 (Unix epoch)
_INT32 = struct.Struct(">i")
_FLOAT32 = struct.Struct(">f")
_TIMETAG = struct.Struct(">Q")


class OscError(OutputError):
    """An OSC packet or message is malformed; the message says where and what was expected."""


@dataclass(frozen=True)
class OscMessage:
    address: str  # starts with '/'
    args: tuple[OscArg, ...] = ()


@dataclass(frozen=True)
class OscBundle:
    timetag: int  # NTP 64-bit fixed point; TIMETAG_IMMEDIATELY = 1
    elements: tuple[OscMessage | OscBundle, ...] = ()


OscPacket = OscMessage | OscBundle


def _pad(data: bytes) -> bytes:
    return data + b"\0" * (-len(data) % 4)


def _osc_string(text: str) -> bytes:
    raw = text.encode("utf-8")
    if b"\0" in raw:
        raise OscError(f"OSC string {text!r} contains a NUL")
    return raw + b"\0" * (4 - len(raw) % 4)  # at least one NUL


def _encode_arg(arg: object) -> tuple[bytes, bytes]:
    """(type tag, encoded bytes) of one argument."""
    if isinstance(arg, bool):  # bool is an int in Python; OSC 1.0 has no bool, so refuse the ambiguity
        raise OscError(f"OSC 1.0 has no bool argument; pass int({arg}) instead")
    if isinstance(arg, numbers.Integral):
        value = int(arg)
        if not -(2**31) <= value < 2**31:
            raise OscError(f"int argument {value} does not fit OSC int32")
        return b"i", _INT32.pack(value)
    if isinstance(arg, numbers.Real):
        return b"f", _FLOAT32.pack(float(arg))  # overflow to inf is the float32 meaning of a huge value
    if isinstance(arg, str):
        return b"s", _osc_string(arg)
    if isinstance(arg, (bytes, bytearray)):
        return b"b", _INT32.pack(len(arg)) + _pad(bytes(arg))
    raise OscError(
        f"argument {arg!r} of type {type(arg).__name__} has no OSC 1.0 type (int, float, str, bytes)"
    )


def encode_message(msg: OscMessage) -> bytes:
    """The bytes of one message (a multiple of 4 long)."""
    if not msg.address.startswith("/"):
        raise OscError(f"OSC address {msg.address!r} must start with '/'")
    tags, data = [b","], []
    for arg in msg.args:
        tag, encoded = _encode_arg(arg)
        tags.append(tag)
        data.append(encoded)
    return _osc_string(msg.address) + _osc_string(b"".join(tags).decode()) + b"".join(data)


def encode_bundle(bundle: OscBundle) -> bytes:
    """The bytes of a bundle; its elements are encoded recursively, each behind its int32 size."""
    return bundle_from_encoded(bundle.timetag, [encode_packet(element) for element in bundle.elements])


def bundle_from_encoded(timetag: int, encoded_elements: list[bytes]) -> bytes:
    """A bundle of already-encoded messages / bundles (so a packer can size them once)."""
    if not 0 <= timetag < 2**64:
        raise OscError(f"OSC time tag {timetag} is outside 0..2^64-1")
    parts = [BUNDLE_TAG, _TIMETAG.pack(timetag)]
    for encoded in encoded_elements:
        if len(encoded) % 4:
            raise OscError(f"bundle element of {len(encoded)} bytes is not a multiple of 4")
        parts += [_INT32.pack(len(encoded)), encoded]
    return b"".join(parts)


def encode_packet(packet: OscPacket) -> bytes:
    return encode_bundle(packet) if isinstance(packet, OscBundle) else encode_message(packet)


def _read_string(data: bytes, pos: int, what: str) -> tuple[str, int]:
    end = data.find(b"\0", pos)
    if end < 0:
        raise OscError(f"{what} at byte {pos} has no NUL terminator")
    nxt = end + 1 + (-(end + 1) % 4)
    if nxt > len(data):
        raise OscError(f"{what} at byte {pos} is not padded to 4 bytes")
    try:
        return data[pos:end].decode("utf-8"), nxt
    except UnicodeDecodeError:
        raise OscError(f"{what} at byte {pos} is not UTF-8") from None


def _need(data: bytes, pos: int, size: int, what: str) -> None:
    if pos + size > len(data):
        raise OscError(f"{what} at byte {pos} needs {size} bytes, only {len(data) - pos} left")


def decode_message(data: bytes) -> OscMessage:
    if len(data) % 4:
        raise OscError(f"OSC message of {len(data)} bytes is not a multiple of 4")
    address, pos = _read_string(data, 0, "address")
    if not address.startswith("/"):
        raise OscError(f"OSC address {address!r} does not start with '/'")
    if pos >= len(data):  # OSC 1.0 allows a message without a type tag string (old implementations)
        return OscMessage(address)
    tags, pos = _read_string(data, pos, "type tag string")
    if not tags.startswith(","):
        raise OscError(f"type tag string {tags!r} of {address} does not start with ','")
    args: list[OscArg] = []
    for tag in tags[1:]:
        if tag == "i":
            _need(data, pos, 4, f"int argument of {address}")
            args.append(_INT32.unpack_from(data, pos)[0])
            pos += 4
        elif tag == "f":
            _need(data, pos, 4, f"float argument of {address}")
            args.append(_FLOAT32.unpack_from(data, pos)[0])
            pos += 4
        elif tag == "s":
            text, pos = _read_string(data, pos, f"string argument of {address}")
            args.append(text)
        elif tag == "b":
            _need(data, pos, 4, f"blob size of {address}")
            (size,) = _INT32.unpack_from(data, pos)
            if size < 0:
                raise OscError(f"blob of {address} has negative size {size}")
            _need(data, pos + 4, size, f"blob of {address}")
            args.append(bytes(data[pos + 4 : pos + 4 + size]))
            pos += 4 + size + (-size % 4)
        else:
            raise OscError(f"type tag {tag!r} of {address} is not one of i, f, s, b")
    if pos != len(data):
        raise OscError(f"message {address} has {len(data) - pos} bytes after its arguments")
    return OscMessage(address, tuple(args))


MAX_BUNDLE_DEPTH = 8  # nested bundles deeper than this are refused, not recursed into


def decode_bundle(data: bytes, _depth: int = 0) -> OscBundle:
    if _depth >= MAX_BUNDLE_DEPTH:
        raise OscError(f"OSC bundles nested deeper than {MAX_BUNDLE_DEPTH}")
    if not data.startswith(BUNDLE_TAG):
        raise OscError("OSC bundle does not start with '#bundle'")
    _need(data, 8, 8, "bundle time tag")
    (timetag,) = _TIMETAG.unpack_from(data, 8)
    pos, elements = 16, []
    while pos < len(data):
        _need(data, pos, 4, "bundle element size")
        (size,) = _INT32.unpack_from(data, pos)
        if size <= 0 or size % 4:
            raise OscError(f"bundle element at byte {pos} has size {size}, expected a positive multiple of 4")
        _need(data, pos + 4, size, "bundle element")
        elements.append(decode_packet(data[pos + 4 : pos + 4 + size], _depth + 1))
        pos += 4 + size
    return OscBundle(timetag, tuple(elements))


def decode_packet(data: bytes, _depth: int = 0) -> OscPacket:
    """A message or a bundle (by its first byte: '/' or '#'), refusing anything malformed."""
    data = bytes(data)
    if data[:1] == b"#":
        return decode_bundle(data, _depth)
    if data[:1] == b"/":
        return decode_message(data)
    raise OscError(f"OSC packet starts with {data[:1]!r}, expected '/' (message) or '#' (bundle)")


def timetag_from_unix_s(t_unix_s: float) -> int:
    """Unix time (s since 1970) -> the NTP 64-bit time tag."""
    if not math.isfinite(t_unix_s) or t_unix_s + NTP_UNIX_OFFSET_S < 0:
        raise OscError(f"unix time {t_unix_s} has no NTP time tag")
    return min(round((t_unix_s + NTP_UNIX_OFFSET_S) * 2**32), 2**64 - 1)


def unix_s_from_timetag(timetag: int) -> float:
    return timetag / 2**32 - NTP_UNIX_OFFSET_S


def flatten_messages(packet: OscPacket) -> list[OscMessage]:
    """Every message of a packet, bundles opened recursively, in order."""
    if isinstance(packet, OscMessage):
        return [packet]
    return [msg for element in packet.elements for msg in flatten_messages(element)]
