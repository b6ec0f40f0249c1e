//! Segments -> 256-byte flash pages -> numbered UF2 blocks.
//!
//! Pages are page-aligned in flash; bytes of a touched page that no segment covers are zero (as
//! `elf2uf2` does), and untouched pages are not written at all, so the calibration sector at the end
//! of the first 2 MiB survives a firmware update.

use std::collections::BTreeMap;

use crate::block::{Block, FLAG_FAMILY_ID_PRESENT, PAYLOAD_SIZE};
use crate::elf::{load_segments, Segment};
use crate::picobin::{check_image_def, SEARCH_WINDOW};
use crate::{Error, Family, FLASH_BASE};

/// A flash image as the pages it writes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// The chip the image is for.
    pub family: Family,
    /// Page contents by page-aligned flash address.
    pub pages: BTreeMap<u32, [u8; PAYLOAD_SIZE]>,
}

impl Image {
    /// Lay out `segments` (sorted by address) in flash pages, checking the flash window and overlaps.
    pub fn from_segments(segments: &[Segment], family: Family) -> Result<Image, Error> {
        let window_end = u64::from(FLASH_BASE) + u64::from(family.flash_window_bytes());
        let mut previous: Option<(u32, u64)> = None;
        let mut pages: BTreeMap<u32, [u8; PAYLOAD_SIZE]> = BTreeMap::new();
        for segment in segments {
            let start = u64::from(segment.address);
            let end = start + segment.data.len() as u64;
            if segment.address < FLASH_BASE || end > window_end {
                return Err(Error::OutsideFlash {
                    address: segment.address,
                    len: segment.data.len() as u32,
                });
            }
            if let Some((previous_start, previous_end)) = previous {
                if start < previous_end {
                    return Err(Error::Overlap {
                        first: previous_start,
                        second: segment.address,
                    });
                }
            }
            previous = Some((segment.address, end));
            for (index, &byte) in segment.data.iter().enumerate() {
                let address = segment.address + index as u32;
                let page_address = address & !(PAYLOAD_SIZE as u32 - 1);
                let page = pages.entry(page_address).or_insert([0u8; PAYLOAD_SIZE]);
                page[(address - page_address) as usize] = byte;
            }
        }
        Ok(Image { family, pages })
    }

    /// First flash address written.
    pub fn start_address(&self) -> u32 {
        self.pages.keys().next().copied().unwrap_or(FLASH_BASE)
    }

    /// One past the last flash address written.
    pub fn end_address(&self) -> u32 {
        self.pages
            .keys()
            .next_back()
            .map_or(FLASH_BASE, |&page| page + PAYLOAD_SIZE as u32)
    }

    /// The first `len` bytes of flash as the image leaves them (unwritten bytes read as 0xFF).
    pub fn flash_prefix(&self, len: usize) -> Vec<u8> {
        let mut prefix = vec![0xFFu8; len];
        for (&page_address, page) in self.pages.range(FLASH_BASE..FLASH_BASE + len as u32) {
            let offset = (page_address - FLASH_BASE) as usize;
            let count = PAYLOAD_SIZE.min(len - offset);
            prefix[offset..offset + count].copy_from_slice(&page[..count]);
        }
        prefix
    }

    /// The UF2 file: one block per page, numbered from 0, family id flag set.
    pub fn to_uf2(&self) -> Vec<u8> {
        let block_count = self.pages.len() as u32;
        let mut out = Vec::with_capacity(self.pages.len() * crate::BLOCK_SIZE);
        for (block_no, (&target_address, page)) in self.pages.iter().enumerate() {
            let block = Block {
                flags: FLAG_FAMILY_ID_PRESENT,
                target_address,
                block_no: block_no as u32,
                block_count,
                family_id: self.family.family_id(),
                payload: page.to_vec(),
            };
            out.extend_from_slice(&block.encode());
        }
        out
    }
}

/// Convert raw segments to a UF2 file, with the RP2350 IMAGE_DEF check.
pub fn segments_to_uf2(segments: &[Segment], family: Family) -> Result<(Image, Vec<u8>), Error> {
    let image = Image::from_segments(segments, family)?;
    if family == Family::Rp2350 {
        check_image_def(&image.flash_prefix(SEARCH_WINDOW))?;
    }
    let uf2 = image.to_uf2();
    Ok((image, uf2))
}

/// Convert an ELF file's bytes to a UF2 file for `family`.
pub fn elf_to_uf2(elf: &[u8], family: Family) -> Result<(Image, Vec<u8>), Error> {
    segments_to_uf2(&load_segments(elf)?, family)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::block::decode_file;
    use crate::elf::tests::build_elf;
    use crate::picobin::tests::image_def_words;

    fn segment(address: u32, data: Vec<u8>) -> Segment {
        Segment { address, data }
    }

    /// A vector table followed by an IMAGE_DEF, as the RP2350 build lays it out.
    fn rp2350_head() -> Vec<u8> {
        let mut head = vec![0xAAu8; 0x110];
        for word in image_def_words() {
            head.extend_from_slice(&word.to_le_bytes());
        }
        head
    }

    #[test]
    fn blocks_are_numbered_page_aligned_and_carry_the_family() {
        let data: Vec<u8> = (0..600u32).map(|i| i as u8).collect();
        let (image, uf2) =
            segments_to_uf2(&[segment(FLASH_BASE + 0x10, data.clone())], Family::Rp2040).unwrap();
        let blocks = decode_file(&uf2).unwrap();
        assert_eq!(blocks.len(), 3);
        assert_eq!(image.start_address(), FLASH_BASE);
        assert_eq!(image.end_address(), FLASH_BASE + 0x300);
        for (index, block) in blocks.iter().enumerate() {
            assert_eq!(block.block_no, index as u32);
            assert_eq!(block.block_count, 3);
            assert_eq!(block.flags, 0x2000);
            assert_eq!(block.family_id, 0xe48b_ff56);
            assert_eq!(block.target_address, FLASH_BASE + 256 * index as u32);
            assert_eq!(block.payload.len(), 256);
        }
        // The 16 bytes before the segment are zero fill, then the data follows byte for byte.
        let flat: Vec<u8> = blocks
            .iter()
            .flat_map(|block| block.payload.clone())
            .collect();
        assert!(flat[..0x10].iter().all(|&b| b == 0));
        assert_eq!(&flat[0x10..0x10 + 600], &data[..]);
    }

    #[test]
    fn untouched_pages_are_not_written() {
        let segments = [
            segment(FLASH_BASE, vec![1; 10]),
            segment(FLASH_BASE + 0x1000, vec![2; 10]),
        ];
        let (_, uf2) = segments_to_uf2(&segments, Family::Rp2040).unwrap();
        let addresses: Vec<u32> = decode_file(&uf2)
            .unwrap()
            .iter()
            .map(|b| b.target_address)
            .collect();
        assert_eq!(addresses, vec![FLASH_BASE, FLASH_BASE + 0x1000]);
    }

    #[test]
    fn two_segments_sharing_a_page_are_merged() {
        let segments = [
            segment(FLASH_BASE, vec![1; 10]),
            segment(FLASH_BASE + 10, vec![2; 10]),
        ];
        let (_, uf2) = segments_to_uf2(&segments, Family::Rp2040).unwrap();
        let blocks = decode_file(&uf2).unwrap();
        assert_eq!(blocks.len(), 1);
        assert_eq!(
            &blocks[0].payload[..20],
            &[1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2]
        );
    }

    #[test]
    fn rejects_segments_outside_flash_and_overlaps() {
        assert_eq!(
            segments_to_uf2(&[segment(0x2000_0000, vec![1; 4])], Family::Rp2040).unwrap_err(),
            Error::OutsideFlash {
                address: 0x2000_0000,
                len: 4
            }
        );
        let beyond_16_mib = FLASH_BASE + 16 * 1024 * 1024 - 2;
        assert!(matches!(
            segments_to_uf2(&[segment(beyond_16_mib, vec![1; 4])], Family::Rp2040),
            Err(Error::OutsideFlash { .. })
        ));
        let overlapping = [
            segment(FLASH_BASE, vec![1; 8]),
            segment(FLASH_BASE + 4, vec![2; 8]),
        ];
        assert_eq!(
            segments_to_uf2(&overlapping, Family::Rp2040).unwrap_err(),
            Error::Overlap {
                first: FLASH_BASE,
                second: FLASH_BASE + 4
            }
        );
    }

    #[test]
    fn rp2350_needs_an_image_def_and_uses_its_family_id() {
        let plain = [segment(FLASH_BASE, vec![0xAA; 0x200])];
        assert!(matches!(
            segments_to_uf2(&plain, Family::Rp2350),
            Err(Error::MissingImageDef { .. })
        ));
        // The same bytes are fine for the RP2040, whose boot2 needs no IMAGE_DEF.
        assert!(segments_to_uf2(&plain, Family::Rp2040).is_ok());

        let (_, uf2) =
            segments_to_uf2(&[segment(FLASH_BASE, rp2350_head())], Family::Rp2350).unwrap();
        assert!(decode_file(&uf2)
            .unwrap()
            .iter()
            .all(|b| b.family_id == 0xe48b_ff59));
    }

    #[test]
    fn elf_to_uf2_uses_physical_addresses() {
        let elf = build_elf(&[
            (1, FLASH_BASE, &rp2350_head()),
            (1, FLASH_BASE + 0x400, &[7u8; 32]),
        ]);
        let (image, uf2) = elf_to_uf2(&elf, Family::Rp2350).unwrap();
        assert_eq!(image.pages.len(), 3);
        let blocks = decode_file(&uf2).unwrap();
        assert_eq!(blocks[2].target_address, FLASH_BASE + 0x400);
        assert_eq!(&blocks[2].payload[..32], &[7u8; 32]);
    }
}
