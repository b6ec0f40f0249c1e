//! ELF -> UF2 conversion for the pod firmware images.
//!
//! `elf2uf2-rs` only knows the RP2040, so the project carries this small converter: it reads the
//! loadable segments of an ELF32 image at their physical (load) addresses, cuts them into 256-byte
//! flash pages and wraps each page in a 512-byte UF2 block carrying the chip's family id.
//! For the RP2350 it also checks that the image carries the IMAGE_DEF block the boot ROM needs,
//! because without it the ROM silently refuses to boot the image after the copy.
//!
//! Modules: [`elf`] (program headers), [`block`] (the UF2 block record, encode and decode side by
//! side), [`picobin`] (the RP2350 IMAGE_DEF check), [`convert`] (segments -> pages -> blocks).

#![warn(missing_docs)]

pub mod block;
pub mod convert;
pub mod elf;
pub mod picobin;

use std::fmt;

pub use block::{Block, BLOCK_SIZE, FLAG_FAMILY_ID_PRESENT, PAYLOAD_SIZE};
pub use convert::{elf_to_uf2, segments_to_uf2, Image};

/// Start of the XIP flash window on both chips.
pub const FLASH_BASE: u32 = 0x1000_0000;

/// The chip an image is for; picks the UF2 family id and the flash window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// RP2040 (Cortex-M0+), family id 0xe48bff56.
    Rp2040,
    /// RP2350 in Arm secure mode (Cortex-M33), family id 0xe48bff59.
    Rp2350,
}

impl Family {
    /// The UF2 family id the chip's boot ROM accepts.
    pub const fn family_id(self) -> u32 {
        match self {
            Family::Rp2040 => 0xe48b_ff56,
            Family::Rp2350 => 0xe48b_ff59,
        }
    }

    /// Size of the XIP flash window in bytes: 16 MiB on RP2040, 32 MiB (two chip selects) on RP2350.
    pub const fn flash_window_bytes(self) -> u32 {
        match self {
            Family::Rp2040 => 16 * 1024 * 1024,
            Family::Rp2350 => 32 * 1024 * 1024,
        }
    }

    /// Family for a family id, if it is one of ours.
    pub const fn from_family_id(id: u32) -> Option<Family> {
        match id {
            0xe48b_ff56 => Some(Family::Rp2040),
            0xe48b_ff59 => Some(Family::Rp2350),
            _ => None,
        }
    }

    /// Parse the command-line name (`rp2040`, `rp2350`).
    pub fn from_name(name: &str) -> Option<Family> {
        match name {
            "rp2040" => Some(Family::Rp2040),
            "rp2350" => Some(Family::Rp2350),
            _ => None,
        }
    }

    /// The command-line name.
    pub const fn name(self) -> &'static str {
        match self {
            Family::Rp2040 => "rp2040",
            Family::Rp2350 => "rp2350",
        }
    }
}

/// Everything that can be wrong with an input ELF or a UF2 file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Error {
    /// The file is shorter than the structure being read at `offset` needs.
    Truncated {
        /// Byte offset of the structure that did not fit.
        offset: usize,
        /// Bytes that structure needs.
        needed: usize,
    },
    /// Not an ELF file (bad `\x7fELF` identification).
    NotElf,
    /// An ELF, but not 32-bit little-endian ARM (`what` names the field that disagrees).
    UnsupportedElf {
        /// The header field that is not what a Cortex-M image has.
        what: &'static str,
        /// Its value.
        value: u32,
    },
    /// No PT_LOAD segment with file contents.
    NoLoadableSegments,
    /// A segment's load address range is not inside the family's flash window.
    OutsideFlash {
        /// Physical start address of the segment.
        address: u32,
        /// Its length in bytes.
        len: u32,
    },
    /// Two segments load to overlapping addresses.
    Overlap {
        /// Start of the first segment.
        first: u32,
        /// Start of the second segment, which begins before the first ends.
        second: u32,
    },
    /// An RP2350 image without a valid IMAGE_DEF block in its first 4 KiB (`reason` says why).
    MissingImageDef {
        /// What the check found instead.
        reason: &'static str,
    },
    /// A UF2 block failed validation (`reason` names the field).
    BadBlock {
        /// Index of the block in the file.
        index: usize,
        /// The field that is wrong.
        reason: &'static str,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Truncated { offset, needed } => {
                write!(f, "file truncated: {needed} bytes needed at offset {offset}")
            }
            Error::NotElf => write!(f, "not an ELF file (expected \\x7fELF magic)"),
            Error::UnsupportedElf { what, value } => {
                write!(f, "unsupported ELF: {what} = {value:#x} (expected 32-bit little-endian ARM)")
            }
            Error::NoLoadableSegments => write!(f, "no PT_LOAD segment with file contents"),
            Error::OutsideFlash { address, len } => write!(
                f,
                "segment at {address:#010x} (+{len:#x} bytes) is outside the flash window starting at {FLASH_BASE:#010x}"
            ),
            Error::Overlap { first, second } => {
                write!(f, "segments at {first:#010x} and {second:#010x} overlap")
            }
            Error::MissingImageDef { reason } => {
                write!(f, "RP2350 image has no valid IMAGE_DEF block in its first 4 KiB: {reason}")
            }
            Error::BadBlock { index, reason } => write!(f, "UF2 block {index}: {reason}"),
        }
    }
}

impl std::error::Error for Error {}
