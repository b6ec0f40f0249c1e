"""The built pod firmware images are valid UF2 files, and the validator catches broken copies.

The images come from `firmware/build.sh` (CI runs it before pytest). The corrupted copies are made
from the real images, one defect each, as a failed download or a wrong build would leave them.
"""

from __future__ import annotations

import re
import struct
from dataclasses import replace
from pathlib import Path

import pytest

from edge.paths import FIRMWARE_DIR
from edge.uf2 import (
    BLOCK_SIZE,
    CALIB_SECTOR_ADDRESS,
    FAMILY_IDS,
    FLASH_BASE,
    Uf2Error,
    crc32_mpeg2,
    parse_blocks,
    read_uf2,
    validate_uf2,
)

UF2_DIR = FIRMWARE_DIR / "target" / "uf2"
FAMILIES = ("rp2350", "rp2040")


def _firmware_version() -> tuple[int, int, int]:
    """The pod-fw crate version, which the image's SIPOSE_FW marker must carry."""
    manifest = (FIRMWARE_DIR / "pod-fw" / "Cargo.toml").read_text()
    match = re.search(r'^version\s*=\s*"(\d+)\.(\d+)\.(\d+)"', manifest, re.MULTILINE)
    assert match, "pod-fw/Cargo.toml has no version line"
    return int(match[1]), int(match[2]), int(match[3])


def _image_path(family: str) -> Path:
    path = UF2_DIR / f"pod-fw-{family}.uf2"
    if not path.exists():
        pytest.fail(f"{path} is missing: run firmware/build.sh first (it builds both firmware images)")
    return path


@pytest.fixture(params=FAMILIES)
def family(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def image_bytes(family: str) -> bytes:
    return _image_path(family).read_bytes()


def _rewrite(data: bytes, index: int, **changes: object) -> bytes:
    """A copy of `data` with block `index` re-encoded with some fields changed."""
    patched = replace(parse_blocks(data)[index], **changes).encode()
    return data[: index * BLOCK_SIZE] + patched + data[(index + 1) * BLOCK_SIZE :]


def test_built_image_is_valid(family: str, image_bytes: bytes) -> None:
    image = read_uf2(_image_path(family), expected_family=family)
    assert image.family == family
    assert image.family_id == FAMILY_IDS[family]
    assert image.flash_start == FLASH_BASE
    # The image must stop before the calibration sector, or flashing would erase the calibration.
    assert image.flash_end <= CALIB_SECTOR_ADDRESS
    assert image.block_count * BLOCK_SIZE == len(image_bytes)
    assert image.payload_bytes == image.block_count * 256
    assert image.firmware_version == _firmware_version()
    assert image.version_string == ".".join(map(str, _firmware_version()))
    # An embassy firmware with USB, fusion and the driver is tens of KiB; a few KiB means a stub.
    assert 20 * 1024 < image.image_size < 1024 * 1024


def test_rp2040_image_carries_boot2_with_its_crc() -> None:
    first = parse_blocks(_image_path("rp2040").read_bytes())[0]
    boot2 = first.payload
    assert struct.unpack_from("<I", boot2, 252)[0] == crc32_mpeg2(boot2[:252])


def test_crc32_mpeg2_check_value() -> None:
    # The catalogued check value of CRC-32/MPEG-2.
    assert crc32_mpeg2(b"123456789") == 0x0376E6E7


def test_rejects_the_other_family(family: str, image_bytes: bytes) -> None:
    other = next(name for name in FAMILIES if name != family)
    with pytest.raises(Uf2Error, match="expected " + other) as error:
        validate_uf2(image_bytes, expected_family=other)
    assert error.value.reason == "wrong_family"


@pytest.mark.parametrize("offset", [0, 4, BLOCK_SIZE - 4])
def test_rejects_bad_magic(image_bytes: bytes, offset: int) -> None:
    corrupted = bytearray(image_bytes)
    victim = 3 * BLOCK_SIZE + offset
    corrupted[victim] ^= 0xFF
    with pytest.raises(Uf2Error, match="magic") as error:
        validate_uf2(bytes(corrupted))
    assert error.value.reason == "bad_magic"
    assert error.value.block_index == 3


def test_rejects_wrong_or_mixed_family_id(image_bytes: bytes) -> None:
    with pytest.raises(Uf2Error, match="neither rp2040") as error:
        validate_uf2(_rewrite(image_bytes, 2, family_id=0xE48BFF57))
    assert error.value.reason == "wrong_family"
    other_id = next(i for i in FAMILY_IDS.values() if i != parse_blocks(image_bytes)[0].family_id)
    with pytest.raises(Uf2Error, match="differs from block 0") as error:
        validate_uf2(_rewrite(image_bytes, 5, family_id=other_id))
    assert error.value.block_index == 5


def test_rejects_missing_family_flag(image_bytes: bytes) -> None:
    with pytest.raises(Uf2Error, match="family-id-present") as error:
        validate_uf2(_rewrite(image_bytes, 1, flags=0))
    assert error.value.reason == "bad_flags"


def test_rejects_a_gap_in_block_numbers(image_bytes: bytes) -> None:
    # Drop block 4: block 5 now sits at index 4 with number 5.
    gapped = image_bytes[: 4 * BLOCK_SIZE] + image_bytes[5 * BLOCK_SIZE :]
    with pytest.raises(Uf2Error, match="block number 5, expected 4") as error:
        validate_uf2(gapped)
    assert error.value.reason == "bad_block_number"


def test_rejects_a_wrong_block_count(image_bytes: bytes) -> None:
    count = len(image_bytes) // BLOCK_SIZE
    with pytest.raises(Uf2Error, match=f"block count {count + 1}") as error:
        validate_uf2(_rewrite(image_bytes, 0, block_count=count + 1))
    assert error.value.reason == "bad_block_count"


@pytest.mark.parametrize("cut", [1, 200, BLOCK_SIZE - 1])
def test_rejects_a_truncated_file(image_bytes: bytes, cut: int) -> None:
    with pytest.raises(Uf2Error, match="not a multiple of 512") as error:
        validate_uf2(image_bytes[:-cut])
    assert error.value.reason == "truncated"


def test_rejects_a_file_cut_at_a_block_boundary(image_bytes: bytes) -> None:
    # Whole blocks missing at the end: the count field still says how many there should be.
    with pytest.raises(Uf2Error, match="block count") as error:
        validate_uf2(image_bytes[: -2 * BLOCK_SIZE])
    assert error.value.reason == "bad_block_count"


def test_rejects_an_empty_file() -> None:
    with pytest.raises(Uf2Error, match="empty"):
        validate_uf2(b"")


def test_rejects_bad_payload_size(image_bytes: bytes) -> None:
    block = parse_blocks(image_bytes)[2]
    with pytest.raises(Uf2Error, match="payload size 128, expected 256") as error:
        validate_uf2(_rewrite(image_bytes, 2, payload=block.payload[:128]))
    assert error.value.reason == "bad_payload_size"
    corrupted = bytearray(image_bytes)
    corrupted[2 * BLOCK_SIZE + 16 : 2 * BLOCK_SIZE + 20] = struct.pack("<I", 477)
    with pytest.raises(Uf2Error, match="exceeds"):
        validate_uf2(bytes(corrupted))


def test_rejects_misaligned_overlapping_and_out_of_flash_addresses(image_bytes: bytes) -> None:
    blocks = parse_blocks(image_bytes)
    with pytest.raises(Uf2Error, match="not 256-byte aligned"):
        validate_uf2(_rewrite(image_bytes, 3, target_address=blocks[3].target_address + 4))
    with pytest.raises(Uf2Error, match="ascend without overlap"):
        validate_uf2(_rewrite(image_bytes, 3, target_address=blocks[2].target_address))
    with pytest.raises(Uf2Error, match="outside the flash window"):
        validate_uf2(_rewrite(image_bytes, 0, target_address=FLASH_BASE - 0x100))
    last = len(blocks) - 1
    with pytest.raises(Uf2Error, match="flash window"):
        validate_uf2(_rewrite(image_bytes, last, target_address=0x1400_0000))


def test_rejects_an_image_the_rom_would_not_boot(family: str, image_bytes: bytes) -> None:
    first = parse_blocks(image_bytes)[0]
    if family == "rp2040":
        # A flipped bit in boot2: the ROM's CRC check fails and the chip stays in the bootloader.
        broken = bytearray(first.payload)
        broken[10] ^= 0x01
        with pytest.raises(Uf2Error, match="boot2 CRC") as error:
            validate_uf2(_rewrite(image_bytes, 0, payload=bytes(broken)))
    else:
        # The IMAGE_DEF marker wiped: the RP2350 ROM ignores the image.
        contents = bytearray(b"".join(block.payload for block in parse_blocks(image_bytes)[:16]))
        marker = contents.find(struct.pack("<I", 0xFFFFDED3))
        assert 0 <= marker < 4096, "the built RP2350 image has its IMAGE_DEF in the first 4 KiB"
        index, offset = divmod(marker, 256)
        block = parse_blocks(image_bytes)[index]
        payload = bytearray(block.payload)
        payload[offset : offset + 4] = b"\x00\x00\x00\x00"
        with pytest.raises(Uf2Error, match="IMAGE_DEF") as error:
            validate_uf2(_rewrite(image_bytes, index, payload=bytes(payload)))
    assert error.value.reason in {"no_boot2", "no_image_def"}


def test_reports_no_version_without_marker(image_bytes: bytes) -> None:
    blocks = parse_blocks(image_bytes)
    for block in blocks:
        at = block.payload.find(b"SIPOSE_FW:")
        if at >= 0:
            payload = block.payload[:at] + b"XXXXXX_FW:" + block.payload[at + 10 :]
            image = validate_uf2(_rewrite(image_bytes, block.block_no, payload=payload))
            assert image.firmware_version is None
            return
    pytest.fail("no block holds the whole SIPOSE_FW marker")
