"""Read and validate UF2 firmware images before they are copied to a pod's bootloader drive.

A UF2 file is a run of 512-byte blocks (https://github.com/microsoft/uf2): magicStart0,
magicStart1, flags, targetAddr, payloadSize, blockNo, numBlocks, familyID, 476 data bytes,
magicEnd, all little-endian u32. The RP2040 and RP2350 boot ROMs take 256-byte payloads at
page-aligned flash addresses and drop blocks of another family without a word, so a wrong image
"flashes" fine and then never boots. `validate_uf2` refuses such files up front, and also checks
what each ROM needs to boot the image: the RP2040's boot2 stage with its CRC, the RP2350's IMAGE_DEF
block in the first 4 KiB. It reports the family, flash range, size and the firmware version found
from the `SIPOSE_FW:MAJOR.MINOR.PATCH\\0` marker the pod firmware embeds.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path

from edge.errors import SiposeError

BLOCK_SIZE = 512
PAYLOAD_SIZE = 256
DATA_AREA_SIZE = 476
MAGIC_START0 = 0x0A324655
MAGIC_START1 = 0x9E5D5157
MAGIC_END = 0x0AB16F30
FLAG_NOT_MAIN_FLASH = 0x0000_0001
FLAG_FILE_CONTAINER = 0x0000_1000
FLAG_FAMILY_ID_PRESENT = 0x0000_2000
FLAG_MD5_PRESENT = 0x0000_4000
FLAG_EXTENSION_TAGS = 0x0000_8000
FLASH_BASE = 0x1000_0000

FAMILY_IDS: dict[str, int] = {"rp2040": 0xE48BFF56, "rp2350": 0xE48BFF59}
# The XIP flash window: 16 MiB on RP2040, 32 MiB (two chip selects) on RP2350.
FLASH_WINDOW_BYTES: dict[str, int] = {"rp2040": 16 << 20, "rp2350": 32 << 20}
# The pod's calibration sector (firmware/PROTOCOL.md): an image reaching it would erase the calibration.
CALIB_SECTOR_ADDRESS = 0x101FF000

_HEADER = struct.Struct("<8I")
_VERSION_MARKER = re.compile(rb"SIPOSE_FW:(\d{1,3})\.(\d{1,3})\.(\d{1,3})\x00")
_BOOT2_SIZE = 256
_PICOBIN_BLOCK_START = 0xFFFFDED3
_PICOBIN_BLOCK_END = 0xAB123579
_PICOBIN_SEARCH_BYTES = 4096
_PICOBIN_ITEM_IMAGE_TYPE = 0x42
_PICOBIN_ITEM_LAST = 0xFF
_PICOBIN_TWO_BYTE_SIZE_ITEMS = frozenset({0x06, 0x0A, 0x47, 0xFE, 0xFF})


class Uf2Error(SiposeError):
    """A UF2 file that a pod's boot ROM would reject or not boot; the message names what is wrong."""

    def __init__(self, reason: str, detail: str, block_index: int | None = None) -> None:
        where = f"block {block_index}: " if block_index is not None else ""
        super().__init__(f"{where}{reason}: {detail}")
        self.reason = reason
        self.block_index = block_index


@dataclass(frozen=True)
class Uf2Block:
    """One decoded 512-byte block."""

    flags: int
    target_address: int
    block_no: int
    block_count: int
    family_id: int
    payload: bytes

    @classmethod
    def decode(cls, data: bytes, index: int) -> Uf2Block:
        """Decode one block, checking its three magic words and the payload size field."""
        if len(data) != BLOCK_SIZE:
            raise Uf2Error("truncated", f"block is {len(data)} bytes, expected {BLOCK_SIZE}", index)
        start0, start1, flags, address, payload_size, block_no, block_count, family_id = _HEADER.unpack_from(
            data
        )
        (end,) = struct.unpack_from("<I", data, BLOCK_SIZE - 4)
        if start0 != MAGIC_START0 or start1 != MAGIC_START1:
            raise Uf2Error(
                "bad_magic",
                f"start magic {start0:#010x} {start1:#010x}, "
                f"expected {MAGIC_START0:#010x} {MAGIC_START1:#010x}",
                index,
            )
        if end != MAGIC_END:
            raise Uf2Error("bad_magic", f"end magic {end:#010x}, expected {MAGIC_END:#010x}", index)
        if payload_size > DATA_AREA_SIZE:
            raise Uf2Error(
                "bad_payload_size",
                f"payload size {payload_size} exceeds the {DATA_AREA_SIZE}-byte data area",
                index,
            )
        payload = data[_HEADER.size : _HEADER.size + payload_size]
        return cls(flags, address, block_no, block_count, family_id, payload)

    def encode(self) -> bytes:
        """The 512 bytes of this block (unused data area zero)."""
        header = _HEADER.pack(
            MAGIC_START0,
            MAGIC_START1,
            self.flags,
            self.target_address,
            len(self.payload),
            self.block_no,
            self.block_count,
            self.family_id,
        )
        data = self.payload.ljust(DATA_AREA_SIZE, b"\x00")
        return header + data + struct.pack("<I", MAGIC_END)


@dataclass(frozen=True)
class Uf2Image:
    """What a valid image writes: family, flash range, sizes and the firmware version it carries."""

    family: str
    family_id: int
    flash_start: int
    flash_end: int
    block_count: int
    payload_bytes: int
    firmware_version: tuple[int, int, int] | None

    @property
    def image_size(self) -> int:
        """Bytes of flash from the first to one past the last written address."""
        return self.flash_end - self.flash_start

    @property
    def version_string(self) -> str | None:
        """The firmware version as `MAJOR.MINOR.PATCH`, None without a marker."""
        return None if self.firmware_version is None else ".".join(map(str, self.firmware_version))


def parse_blocks(data: bytes) -> list[Uf2Block]:
    """Split a UF2 file into blocks, checking size, magics and payload sizes only."""
    if not data:
        raise Uf2Error("truncated", "file is empty")
    if len(data) % BLOCK_SIZE:
        raise Uf2Error(
            "truncated",
            f"file size {len(data)} is not a multiple of {BLOCK_SIZE} "
            f"({len(data) % BLOCK_SIZE} bytes of a partial block at the end)",
        )
    return [
        Uf2Block.decode(data[i : i + BLOCK_SIZE], i // BLOCK_SIZE) for i in range(0, len(data), BLOCK_SIZE)
    ]


def crc32_mpeg2(data: bytes) -> int:
    """CRC-32/MPEG-2 (poly 0x04C11DB7, init 0xFFFFFFFF, not reflected): the RP2040 boot2 checksum."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte << 24
        for _ in range(8):
            crc = ((crc << 1) ^ 0x04C11DB7) if crc & 0x80000000 else (crc << 1)
            crc &= 0xFFFFFFFF
    return crc


def _check_rp2040_boot2(blocks: list[Uf2Block]) -> None:
    first = blocks[0]
    if first.target_address != FLASH_BASE:
        raise Uf2Error(
            "no_boot2",
            f"first block writes {first.target_address:#010x}, the RP2040 boots from {FLASH_BASE:#010x}",
        )
    boot2 = first.payload[:_BOOT2_SIZE]
    (stored,) = struct.unpack_from("<I", boot2, _BOOT2_SIZE - 4)
    computed = crc32_mpeg2(boot2[: _BOOT2_SIZE - 4])
    if stored != computed:
        raise Uf2Error(
            "no_boot2", f"boot2 CRC {stored:#010x} does not match its contents ({computed:#010x})", 0
        )


def _picobin_block_ok(flash: bytes, start: int) -> bool:
    """Walk one RP2350 block from its start marker: items, LAST, link, end marker, an EXE IMAGE_TYPE."""
    offset, item_words, exe_for_rp2350 = start + 4, 0, False
    while offset + 4 <= len(flash) and offset < start + _PICOBIN_SEARCH_BYTES:
        item_type, size_lo, size_hi, top = flash[offset : offset + 4]
        size = size_lo | (size_hi << 8) if item_type in _PICOBIN_TWO_BYTE_SIZE_ITEMS else size_lo
        if item_type == _PICOBIN_ITEM_LAST:
            end_marker = flash[offset + 8 : offset + 12]
            return (
                size == item_words
                and len(end_marker) == 4
                and struct.unpack("<I", end_marker)[0] == _PICOBIN_BLOCK_END
                and exe_for_rp2350
            )
        if size == 0:
            return False
        if item_type == _PICOBIN_ITEM_IMAGE_TYPE:
            image_type = size_hi | (top << 8)
            exe_for_rp2350 = image_type & 0x000F == 0x0001 and image_type & 0x7000 == 0x1000
        item_words += size
        offset += 4 * size
    return False


def _check_rp2350_image_def(blocks: list[Uf2Block]) -> None:
    flash = bytearray(b"\xff" * _PICOBIN_SEARCH_BYTES)
    for block in blocks:
        offset = block.target_address - FLASH_BASE
        if offset >= _PICOBIN_SEARCH_BYTES:
            break
        flash[offset : offset + len(block.payload)] = block.payload[: _PICOBIN_SEARCH_BYTES - offset]
    for start in range(0, _PICOBIN_SEARCH_BYTES - 3, 4):
        if struct.unpack_from("<I", flash, start)[0] == _PICOBIN_BLOCK_START and _picobin_block_ok(
            bytes(flash), start
        ):
            return
    raise Uf2Error("no_image_def", "no valid RP2350 IMAGE_DEF block in the first 4 KiB of flash")


def validate_uf2(data: bytes, expected_family: str | None = None) -> Uf2Image:
    """Check a whole UF2 file and describe it; raises Uf2Error naming the first problem found.

    :param expected_family: "rp2040" or "rp2350" to also require that family, None to accept either.
    """
    if expected_family is not None and expected_family not in FAMILY_IDS:
        raise ValueError(f"expected_family {expected_family!r} is not one of {sorted(FAMILY_IDS)}")
    blocks = parse_blocks(data)
    families = {family_id: name for name, family_id in FAMILY_IDS.items()}
    family_id = blocks[0].family_id
    previous_end = FLASH_BASE
    for index, block in enumerate(blocks):
        if not block.flags & FLAG_FAMILY_ID_PRESENT:
            raise Uf2Error("bad_flags", f"flags {block.flags:#010x} lack family-id-present (0x2000)", index)
        if block.flags & (FLAG_NOT_MAIN_FLASH | FLAG_FILE_CONTAINER):
            raise Uf2Error(
                "bad_flags", f"flags {block.flags:#010x} mark a non-flash or file-container block", index
            )
        if block.family_id not in families:
            raise Uf2Error(
                "wrong_family",
                f"family id {block.family_id:#010x} is neither rp2040 (0xe48bff56) nor rp2350 (0xe48bff59)",
                index,
            )
        if block.family_id != family_id:
            raise Uf2Error(
                "wrong_family",
                f"family id {block.family_id:#010x} differs from block 0's {family_id:#010x}",
                index,
            )
        if block.block_no != index:
            raise Uf2Error("bad_block_number", f"block number {block.block_no}, expected {index}", index)
        if len(block.payload) != PAYLOAD_SIZE:
            raise Uf2Error(
                "bad_payload_size", f"payload size {len(block.payload)}, expected {PAYLOAD_SIZE}", index
            )
        if block.target_address % PAYLOAD_SIZE:
            raise Uf2Error(
                "bad_address", f"address {block.target_address:#010x} is not 256-byte aligned", index
            )
        if block.target_address < FLASH_BASE:
            raise Uf2Error(
                "bad_address",
                f"address {block.target_address:#010x} is outside the flash window ({FLASH_BASE:#010x}..)",
                index,
            )
        if block.target_address < previous_end:
            raise Uf2Error(
                "bad_address",
                f"address {block.target_address:#010x} is below the end of the previous block "
                f"({previous_end:#010x}): addresses must ascend without overlap",
                index,
            )
        previous_end = block.target_address + PAYLOAD_SIZE
    # After the numbering pass, so a missing block is named as a gap rather than a count mismatch.
    for index, block in enumerate(blocks):
        if block.block_count != len(blocks):
            raise Uf2Error(
                "bad_block_count",
                f"block count {block.block_count}, but the file holds {len(blocks)} blocks",
                index,
            )

    family = families[family_id]
    if expected_family is not None and family != expected_family:
        raise Uf2Error(
            "wrong_family", f"image is for {family} ({family_id:#010x}), expected {expected_family}"
        )
    window_end = FLASH_BASE + FLASH_WINDOW_BYTES[family]
    if previous_end > window_end:
        raise Uf2Error(
            "bad_address",
            f"image ends at {previous_end:#010x}, past the {family} flash window end {window_end:#010x}",
        )
    if family == "rp2040":
        _check_rp2040_boot2(blocks)
    else:
        _check_rp2350_image_def(blocks)

    contents = b"".join(block.payload for block in blocks)
    marker = _VERSION_MARKER.search(contents)
    version = None if marker is None else (int(marker[1]), int(marker[2]), int(marker[3]))
    return Uf2Image(
        family=family,
        family_id=family_id,
        flash_start=blocks[0].target_address,
        flash_end=previous_end,
        block_count=len(blocks),
        payload_bytes=len(contents),
        firmware_version=version,
    )


def read_uf2(path: str | Path, expected_family: str | None = None) -> Uf2Image:
    """Validate the UF2 file at `path` (see `validate_uf2`)."""
    return validate_uf2(Path(path).read_bytes(), expected_family)
