"""Serial framing of pod reports: COBS frames with a channel byte, each ended by one 0x00 (PROTOCOL.md).

Used on UART, USB CDC and the simulator's TCP link. `FrameDecoder` is a streaming decoder: it takes bytes as
they arrive, returns the complete frames, and drops and counts broken ones, resynchronising at the next 0x00.
This module knows nothing of report contents; their CRC is checked by `protocol`.
"""

from __future__ import annotations

from enum import IntEnum

from edge.pods.protocol import REPORT_SIZE

DELIMITER = 0x00
# Longest body is one report; COBS adds one byte per 254 plus the code byte.
MAX_DECODED_SIZE = 1 + REPORT_SIZE
MAX_ENCODED_SIZE = MAX_DECODED_SIZE + MAX_DECODED_SIZE // 254 + 1


class Channel(IntEnum):
    INPUT = 0x00  # pod -> host: a 64-byte input report (SAMPLE)
    GET_FEATURE = 0x01  # host -> pod: 1 byte, the report id wanted
    SET_FEATURE = 0x02  # host -> pod: a 64-byte feature report (COMMAND)
    FEATURE = 0x03  # pod -> host: a 64-byte feature report, the answer to GET_FEATURE


BODY_SIZE = {
    Channel.INPUT: REPORT_SIZE,
    Channel.GET_FEATURE: 1,
    Channel.SET_FEATURE: REPORT_SIZE,
    Channel.FEATURE: REPORT_SIZE,
}


class CobsError(ValueError):
    """Bytes between two delimiters that are not a valid COBS encoding (internal to this module)."""


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode `data` (no delimiter appended); the result contains no 0x00."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(encoded: bytes) -> bytes:
    """Invert cobs_encode; raises CobsError on a zero byte or a code that runs past the end."""
    out = bytearray()
    i = 0
    n = len(encoded)
    while i < n:
        code = encoded[i]
        if code == 0:
            raise CobsError(f"zero byte at offset {i}")
        end = i + code
        if end > n:
            raise CobsError(f"code {code} at offset {i} runs past the end ({n} bytes)")
        block = encoded[i + 1 : end]
        if 0 in block:
            raise CobsError(f"zero byte inside the block at offset {i}")
        out += block
        i = end
        # A full block (255) carries no implied zero; neither does the last block.
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


def encode_frame(channel: Channel, body: bytes) -> bytes:
    """One wire frame: COBS(channel byte + body) followed by the 0x00 delimiter."""
    expected = BODY_SIZE[Channel(channel)]
    if len(body) != expected:
        raise ValueError(f"channel {Channel(channel).name} carries {expected} bytes, got {len(body)}")
    return cobs_encode(bytes([channel]) + bytes(body)) + bytes([DELIMITER])


class FrameDecoder:
    """Streaming frame decoder; broken frames are dropped and counted in `bad_frame_count`."""

    def __init__(self) -> None:
        self._pending = bytearray()
        self._overlong = False  # dropping bytes until the next delimiter
        self.bad_frame_count = 0
        self.good_frame_count = 0

    def feed(self, data: bytes) -> list[tuple[Channel, bytes]]:
        """Take the next bytes of the stream; return the frames they completed, in order."""
        frames: list[tuple[Channel, bytes]] = []
        start = 0
        while True:
            end = data.find(DELIMITER, start)
            if end < 0:
                self._accumulate(data[start:])
                return frames
            self._accumulate(data[start:end])
            frame = self._finish()
            if frame is not None:
                frames.append(frame)
            start = end + 1

    def _accumulate(self, chunk: bytes) -> None:
        if self._overlong:
            return
        self._pending += chunk
        if len(self._pending) > MAX_ENCODED_SIZE:
            # Never buffer without bound: a stream without delimiters is garbage; count it once.
            self._pending.clear()
            self._overlong = True
            self.bad_frame_count += 1

    def _finish(self) -> tuple[Channel, bytes] | None:
        encoded = bytes(self._pending)
        self._pending.clear()
        if self._overlong:
            self._overlong = False
            return None
        if not encoded:
            # Back-to-back delimiters are legal padding (a sender may flush with a 0x00 first).
            return None
        try:
            decoded = cobs_decode(encoded)
        except CobsError:
            self.bad_frame_count += 1
            return None
        if not decoded or decoded[0] not in Channel._value2member_map_:
            self.bad_frame_count += 1
            return None
        channel = Channel(decoded[0])
        body = decoded[1:]
        if len(body) != BODY_SIZE[channel]:
            self.bad_frame_count += 1
            return None
        self.good_frame_count += 1
        return channel, body
