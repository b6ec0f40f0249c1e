//! The RP2350 boot ROM's IMAGE_DEF check.
//!
//! The RP2350 ROM only boots a flash image that has a "block" (PICOBIN_BLOCK_MARKER_START ...
//! PICOBIN_BLOCK_MARKER_END) containing an IMAGE_TYPE item within its first 4 KiB (RP2350
//! datasheet, section 5.9.5 "Minimum viable image metadata"). embassy-rp places one in the
//! `.start_block` section; a memory.x that forgets to keep that section yields an image the ROM
//! ignores, so the converter refuses it.

use crate::Error;

/// Start marker word of a block.
pub const BLOCK_MARKER_START: u32 = 0xffff_ded3;
/// End marker word of a block.
pub const BLOCK_MARKER_END: u32 = 0xab12_3579;
/// The ROM searches this many bytes from the start of flash.
pub const SEARCH_WINDOW: usize = 4096;

const ITEM_IMAGE_TYPE: u8 = 0x42;
const ITEM_LAST: u8 = 0xff;
/// Item types whose size field is two bytes wide (the "2BS" items of picobin.h).
const TWO_BYTE_SIZE_ITEMS: [u8; 5] = [0x06, 0x0a, 0x47, 0xfe, 0xff];
const IMAGE_TYPE_EXE: u16 = 0x0001;
const IMAGE_TYPE_MASK: u16 = 0x000f;
const CHIP_MASK: u16 = 0x7000;
const CHIP_RP2350: u16 = 0x1000;

fn word_at(image: &[u8], offset: usize) -> Option<u32> {
    let bytes = image.get(offset..offset + 4)?;
    Some(u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]))
}

/// Check that `image` (flash contents from 0x10000000) starts with a valid RP2350 EXE IMAGE_DEF.
pub fn check_image_def(image: &[u8]) -> Result<(), Error> {
    let window = image.len().min(SEARCH_WINDOW);
    let mut last_reason = "no block start marker";
    for start in (0..window.saturating_sub(3)).step_by(4) {
        if word_at(image, start) != Some(BLOCK_MARKER_START) {
            continue;
        }
        match check_block(image, start) {
            Ok(()) => return Ok(()),
            Err(reason) => last_reason = reason,
        }
    }
    Err(Error::MissingImageDef {
        reason: last_reason,
    })
}

/// Walk the items of the block whose start marker is at `start`.
fn check_block(image: &[u8], start: usize) -> Result<(), &'static str> {
    let mut offset = start + 4;
    let mut item_words = 0usize;
    let mut exe_for_rp2350 = false;
    loop {
        let header = word_at(image, offset).ok_or("block runs past the image")?;
        let [item_type, size_lo, size_hi, top] = header.to_le_bytes();
        let size_words = if TWO_BYTE_SIZE_ITEMS.contains(&item_type) {
            usize::from(u16::from_le_bytes([size_lo, size_hi]))
        } else {
            usize::from(size_lo)
        };
        if item_type == ITEM_LAST {
            if size_words != item_words {
                return Err("LAST item size does not match the items");
            }
            // LAST, then the link to the next block, then the end marker.
            if word_at(image, offset + 8) != Some(BLOCK_MARKER_END) {
                return Err("no block end marker after the LAST item");
            }
            return if exe_for_rp2350 {
                Ok(())
            } else {
                Err("block has no RP2350 EXE IMAGE_TYPE item")
            };
        }
        if size_words == 0 {
            return Err("zero-sized block item");
        }
        if item_type == ITEM_IMAGE_TYPE {
            // A 1BS item keeps its value in the upper half-word.
            let flags = u16::from_le_bytes([size_hi, top]);
            exe_for_rp2350 =
                flags & IMAGE_TYPE_MASK == IMAGE_TYPE_EXE && flags & CHIP_MASK == CHIP_RP2350;
        }
        item_words += size_words;
        offset += size_words * 4;
        if offset >= start + SEARCH_WINDOW {
            return Err("block larger than the search window");
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The IMAGE_DEF embassy-rp emits for a secure Arm EXE: start, IMAGE_TYPE, LAST(1), link, end.
    pub(crate) fn image_def_words() -> [u32; 5] {
        let image_type_flags: u32 = 0x0001 | 0x0020 | 0x1000; // EXE, secure, chip RP2350, Arm
        [
            BLOCK_MARKER_START,
            0x42 | (1 << 8) | (image_type_flags << 16),
            0xff | (1 << 8),
            0,
            BLOCK_MARKER_END,
        ]
    }

    fn image_with_def_at(offset: usize) -> Vec<u8> {
        let mut image = vec![0u8; 8192];
        for (index, word) in image_def_words().iter().enumerate() {
            image[offset + index * 4..offset + index * 4 + 4].copy_from_slice(&word.to_le_bytes());
        }
        image
    }

    #[test]
    fn accepts_an_image_def_after_the_vector_table() {
        assert_eq!(check_image_def(&image_with_def_at(0x110)), Ok(()));
    }

    #[test]
    fn rejects_an_image_def_past_4_kib() {
        assert!(matches!(
            check_image_def(&image_with_def_at(4096)),
            Err(Error::MissingImageDef { .. })
        ));
    }

    #[test]
    fn rejects_a_missing_end_marker_or_wrong_chip() {
        let mut image = image_with_def_at(0x110);
        image[0x110 + 16] ^= 1;
        assert_eq!(
            check_image_def(&image),
            Err(Error::MissingImageDef {
                reason: "no block end marker after the LAST item"
            })
        );
        let mut image = image_with_def_at(0x110);
        image[0x110 + 7] = 0x00; // chip field -> RP2040
        assert_eq!(
            check_image_def(&image),
            Err(Error::MissingImageDef {
                reason: "block has no RP2350 EXE IMAGE_TYPE item"
            })
        );
        assert_eq!(
            check_image_def(&[0u8; 4096]),
            Err(Error::MissingImageDef {
                reason: "no block start marker"
            })
        );
    }
}
