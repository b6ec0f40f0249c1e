//! The firmware version: the numbers INFO reports and the marker tools find in the image.
//!
//! `edge/uf2.py` reads the version of a UF2 image before it is flashed by searching its payload
//! for the ASCII marker `SIPOSE_FW:MAJOR.MINOR.PATCH\0`; `#[used]` keeps the marker in the image
//! although no code reads it.

/// The marker text, from the crate version in Cargo.toml.
const MARKER: &str = concat!("SIPOSE_FW:", env!("CARGO_PKG_VERSION"), "\0");

const fn marker_bytes() -> [u8; MARKER.len()] {
    let text = MARKER.as_bytes();
    let mut out = [0u8; MARKER.len()];
    let mut index = 0;
    while index < text.len() {
        out[index] = text[index];
        index += 1;
    }
    out
}

/// The version marker kept in flash (`SIPOSE_FW:0.1.0\0`).
#[used]
static FW_VERSION_MARKER: [u8; MARKER.len()] = marker_bytes();

const fn parse_decimal(text: &str) -> u8 {
    let digits = text.as_bytes();
    let mut value: u32 = 0;
    let mut index = 0;
    while index < digits.len() {
        assert!(
            digits[index].is_ascii_digit(),
            "version component is not a number"
        );
        value = value * 10 + (digits[index] - b'0') as u32;
        index += 1;
    }
    assert!(value <= 255, "version component does not fit the INFO byte");
    value as u8
}

/// Firmware version major, minor, patch as INFO sends it.
pub const FW_VERSION: [u8; 3] = [
    parse_decimal(env!("CARGO_PKG_VERSION_MAJOR")),
    parse_decimal(env!("CARGO_PKG_VERSION_MINOR")),
    parse_decimal(env!("CARGO_PKG_VERSION_PATCH")),
];
