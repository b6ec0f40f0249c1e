"""COBS serial framing: encoding, streaming decode split anywhere, and dropping broken frames."""

from __future__ import annotations

import random

import pytest

from edge.pods.framing import Channel, FrameDecoder, cobs_decode, cobs_encode, encode_frame


@pytest.mark.parametrize(
    ("raw", "encoded"),
    [
        # Vectors from the COBS paper / Wikipedia's table.
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255)) + b"\x01"),
    ],
)
def test_cobs_known_vectors(raw: bytes, encoded: bytes) -> None:
    assert cobs_encode(raw) == encoded
    assert cobs_decode(encoded) == raw


def test_cobs_round_trip_random() -> None:
    rng = random.Random(7)
    for _ in range(500):
        raw = bytes(rng.choice((0, rng.randrange(256))) for _ in range(rng.randrange(0, 300)))
        encoded = cobs_encode(raw)
        assert 0 not in encoded
        assert cobs_decode(encoded) == raw


def report(fill: int) -> bytes:
    return bytes([1]) + bytes([fill, 0]) * 31 + bytes([fill])


def test_frames_split_at_every_byte_boundary() -> None:
    stream = encode_frame(Channel.INPUT, report(5)) + encode_frame(Channel.FEATURE, report(9))
    for split in range(len(stream) + 1):
        decoder = FrameDecoder()
        frames = decoder.feed(stream[:split]) + decoder.feed(stream[split:])
        assert frames == [(Channel.INPUT, report(5)), (Channel.FEATURE, report(9))]
        assert decoder.bad_frame_count == 0


def test_byte_by_byte_feed() -> None:
    decoder = FrameDecoder()
    frames = []
    for byte in encode_frame(Channel.GET_FEATURE, b"\x02") * 3:
        frames += decoder.feed(bytes([byte]))
    assert frames == [(Channel.GET_FEATURE, b"\x02")] * 3


def test_broken_frames_are_dropped_counted_and_resynchronised() -> None:
    good = encode_frame(Channel.INPUT, report(3))
    wrong_length = cobs_encode(bytes([Channel.INPUT]) + report(3)[:40]) + b"\0"
    unknown_channel = cobs_encode(bytes([7]) + report(3)) + b"\0"
    broken_cobs = b"\x40\x01\x02\0"  # code 0x40 runs past the end
    truncated = good[:30]  # a frame cut off mid-way, then the next one starts
    no_delimiter_garbage = bytes([0x55]) * 1000
    stream = (
        b"\0\0"
        + good
        + wrong_length
        + good
        + unknown_channel
        + broken_cobs
        + truncated
        + good
        + no_delimiter_garbage
        + b"\0"
        + good
    )
    decoder = FrameDecoder()
    frames = decoder.feed(stream)
    # `truncated + good` decodes as one frame of the wrong length: the good frame after it is lost too.
    assert frames == [(Channel.INPUT, report(3))] * 3
    assert decoder.bad_frame_count == 5
    assert decoder.good_frame_count == 3


def test_encode_frame_checks_body_size() -> None:
    with pytest.raises(ValueError, match="64"):
        encode_frame(Channel.INPUT, b"\x01" * 10)
    with pytest.raises(ValueError, match="1 bytes"):
        encode_frame(Channel.GET_FEATURE, b"\x01\x02")
