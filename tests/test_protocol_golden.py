"""The Rust golden vectors (firmware/golden/reports.json, written by `cargo test -p pod-core`), decoded here.

Every vector is decoded by the Python side and every field the Rust side recorded is compared exactly
(f32 values bit for bit), then re-encoded and compared byte for byte with the Rust bytes.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from pathlib import Path
from typing import Any

import pytest

from edge.paths import FIRMWARE_DIR
from edge.pods.framing import Channel, FrameDecoder, encode_frame
from edge.pods.protocol import (
    PROTOCOL_VERSION,
    CommandReport,
    CommandResultReport,
    InfoReport,
    SampleReport,
    decode_report,
)

GOLDEN_PATH = FIRMWARE_DIR / "golden" / "reports.json"
KINDS = ("sample", "info", "command", "command_result", "frame", "calib")
REPORT_CLASSES = {
    "sample": SampleReport,
    "info": InfoReport,
    "command": CommandReport,
    "command_result": CommandResultReport,
}


def load_golden(path: Path = GOLDEN_PATH) -> dict[str, Any]:
    # Not a skip: the vectors are committed with the firmware, so a missing file is a broken checkout.
    assert path.exists(), f"{path} is missing; `cd firmware && cargo test -p pod-core` writes it"
    document = json.loads(path.read_text())
    assert document["protocol_version"] == PROTOCOL_VERSION
    return document


def vectors() -> list[dict[str, Any]]:
    if not GOLDEN_PATH.exists():
        return [{"name": "missing", "kind": "missing", "hex": "", "fields": {}}]
    return list(load_golden()["vectors"])


def as_f32(value: float) -> float:
    (rounded,) = struct.unpack("<f", struct.pack("<f", value))
    return float(rounded)


def _norm_name(name: str) -> str:
    return name.replace("_", "").replace("-", "").lower()


def assert_same(actual: Any, expected: Any, where: str) -> None:
    """Compare one decoded value with the JSON the Rust side wrote, exactly, whatever JSON shape it took."""
    if isinstance(actual, IntFlag):
        if isinstance(expected, list):
            names = {_norm_name(str(n)) for n in expected}
            assert {_norm_name(m.name or "") for m in type(actual) if m in actual} == names, where
        else:
            assert int(actual) == expected, f"{where}: {int(actual)} != {expected}"
    elif isinstance(actual, IntEnum):
        if isinstance(expected, str):
            assert _norm_name(actual.name) == _norm_name(expected), f"{where}: {actual.name} != {expected}"
        else:
            assert int(actual) == expected, f"{where}: {int(actual)} != {expected}"
    elif isinstance(actual, bool):
        assert actual is bool(expected), where
    elif isinstance(actual, float):
        assert isinstance(expected, (int, float)), f"{where}: expected a number, got {expected!r}"
        assert math.isfinite(actual) and actual == as_f32(expected), (
            f"{where}: {actual!r} != f32({expected!r})"
        )
    elif isinstance(actual, bytes):
        expected_bytes = bytes.fromhex(expected) if isinstance(expected, str) else bytes(expected)
        assert actual == expected_bytes.ljust(len(actual), b"\0"), f"{where}: {actual.hex()} != {expected!r}"
    elif isinstance(actual, str):
        expected_str = expected if isinstance(expected, str) else bytes(expected).hex()
        assert actual.upper() == expected_str.upper(), f"{where}: {actual} != {expected!r}"
    elif isinstance(actual, tuple):
        if isinstance(expected, str):  # a version written as "0.1.0"
            expected = [int(p) for p in expected.split(".")]
        assert len(actual) == len(expected), f"{where}: {actual} != {expected}"
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            assert_same(a, e, f"{where}[{i}]")
    else:
        assert actual == expected, f"{where}: {actual!r} != {expected!r}"


def compare_fields(decoded: Any, data: bytes, fields: dict[str, Any], name: str) -> None:
    for key, expected in fields.items():
        where = f"{name}.{key}"
        if key == "report_id":
            assert_same(type(decoded).report_id, expected, where)
        elif key == "protocol_version":
            assert data[1] == expected, where
        elif key == "temperature_cdeg":
            assert round(decoded.temperature_c * 100) == expected, where
        elif key == "temperature_c":
            # Derived, not on the wire: Rust divides in f32, Python in f64; they agree once rounded to f32.
            assert as_f32(decoded.temperature_c) == as_f32(expected), f"{where}: {decoded.temperature_c}"
        elif key == "crc16":
            assert struct.unpack_from("<H", data, 62)[0] == expected, where
        else:
            assert hasattr(decoded, key), f"{where}: the Python record has no field {key!r}"
            assert_same(getattr(decoded, key), expected, where)


# --- the calibration record (pod flash, not on the wire) ---------------------------------------------

CALIB_MAGIC = 0x43504953
CALIB_VERSION = 1
CALIB_LENGTH = 52
_CALIB = struct.Struct("<IHHBBH3f3f3fI")


@dataclass(frozen=True)
class CalibRecord:
    """PROTOCOL.md's calibration record, decoded independently of the Rust side (zlib.crc32)."""

    magic: int
    version: int
    length: int
    body_location: int
    flags: int
    report_rate_hz: int
    gyro_bias_rps: tuple[float, float, float]
    acc_scale: tuple[float, float, float]
    acc_bias_mps2: tuple[float, float, float]
    crc32: int

    @classmethod
    def decode(cls, data: bytes) -> CalibRecord | None:
        """The record, or None when the pod must reject it (blank, wrong magic/version/length, torn)."""
        if len(data) < CALIB_LENGTH:
            return None
        fields = _CALIB.unpack_from(data)
        magic, version, length, location, flags, rate = fields[:6]
        crc = fields[-1]
        if magic != CALIB_MAGIC or version != CALIB_VERSION or length != CALIB_LENGTH:
            return None
        if crc != zlib.crc32(data[:48]):
            return None
        return cls(
            magic, version, length, location, flags, rate, fields[6:9], fields[9:12], fields[12:15], crc
        )

    def encode(self) -> bytes:
        body = struct.pack(
            "<IHHBBH3f3f3f",
            self.magic,
            self.version,
            self.length,
            self.body_location,
            self.flags,
            self.report_rate_hz,
            *self.gyro_bias_rps,
            *self.acc_scale,
            *self.acc_bias_mps2,
        )
        return body + struct.pack("<I", zlib.crc32(body))


def check_calib(data: bytes, fields: dict[str, Any], name: str) -> None:
    record = CalibRecord.decode(data)
    valid = fields.get("valid", True)
    if not valid:
        assert record is None, f"{name}: a record the Rust side rejects was accepted"
        return
    assert record is not None, f"{name}: rejected"
    compare_fields(record, data, {k: v for k, v in fields.items() if k != "valid"}, name)
    assert record.encode() == data[:CALIB_LENGTH], name


def check_frame(data: bytes, fields: dict[str, Any], name: str) -> None:
    decoder = FrameDecoder()
    frames = decoder.feed(data)
    assert decoder.bad_frame_count == 0 and len(frames) == 1, (
        f"{name}: {frames}, bad {decoder.bad_frame_count}"
    )
    channel, body = frames[0]
    for key, expected in fields.items():
        if key == "channel":
            assert_same(channel, expected, f"{name}.channel")
        elif key == "body":
            assert_same(body, expected, f"{name}.body")
        elif key == "body_len":
            assert len(body) == expected, f"{name}.body_len"
        else:
            raise AssertionError(f"{name}: unknown frame field {key!r}")
    assert encode_frame(Channel(channel), body) == data, name


@pytest.mark.parametrize("vector", vectors(), ids=lambda v: f"{v['kind']}-{v['name']}")
def test_golden_vector(vector: dict[str, Any]) -> None:
    load_golden()
    kind, name, fields = vector["kind"], vector["name"], vector["fields"]
    data = bytes.fromhex(vector["hex"])
    assert kind in KINDS, f"{name}: unknown kind {kind!r}"
    if kind == "calib":
        check_calib(data, fields, name)
        return
    if kind == "frame":
        check_frame(data, fields, name)
        return
    decoded = REPORT_CLASSES[kind].decode(data)
    if kind != "command":  # COMMAND is host -> pod; decode_report reads what pods send
        assert decode_report(data) == decoded
    compare_fields(decoded, data, fields, name)
    assert decoded.encode() == data, f"{name}: re-encoded bytes differ"


def test_golden_file_covers_every_kind() -> None:
    kinds = {v["kind"] for v in load_golden()["vectors"]}
    assert {"sample", "info", "command", "command_result", "frame"} <= kinds, kinds
