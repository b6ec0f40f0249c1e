//! The part of ELF32 the converter needs: the file header and the program headers.
//!
//! Only PT_LOAD segments with file contents matter; they are taken at their *physical* address
//! (`p_paddr`, the load address), because `.data` runs from RAM but is stored in flash.

use crate::Error;

/// `e_machine` of ARM.
const EM_ARM: u16 = 40;
/// `p_type` of a loadable segment.
const PT_LOAD: u32 = 1;

/// One loadable segment: its bytes and the flash address they are stored at.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Segment {
    /// Physical (load) address of the first byte.
    pub address: u32,
    /// The file contents of the segment (`p_filesz` bytes).
    pub data: Vec<u8>,
}

fn read_u16(bytes: &[u8], offset: usize) -> Result<u16, Error> {
    let field = bytes
        .get(offset..offset + 2)
        .ok_or(Error::Truncated { offset, needed: 2 })?;
    Ok(u16::from_le_bytes([field[0], field[1]]))
}

fn read_u32(bytes: &[u8], offset: usize) -> Result<u32, Error> {
    let field = bytes
        .get(offset..offset + 4)
        .ok_or(Error::Truncated { offset, needed: 4 })?;
    Ok(u32::from_le_bytes([field[0], field[1], field[2], field[3]]))
}

/// The loadable segments of an ELF32 little-endian ARM file, sorted by address.
pub fn load_segments(elf: &[u8]) -> Result<Vec<Segment>, Error> {
    if elf.len() < 52 {
        return Err(Error::Truncated {
            offset: 0,
            needed: 52,
        });
    }
    if elf[0..4] != [0x7f, b'E', b'L', b'F'] {
        return Err(Error::NotElf);
    }
    if elf[4] != 1 {
        return Err(Error::UnsupportedElf {
            what: "EI_CLASS",
            value: u32::from(elf[4]),
        });
    }
    if elf[5] != 1 {
        return Err(Error::UnsupportedElf {
            what: "EI_DATA",
            value: u32::from(elf[5]),
        });
    }
    let machine = read_u16(elf, 18)?;
    if machine != EM_ARM {
        return Err(Error::UnsupportedElf {
            what: "e_machine",
            value: u32::from(machine),
        });
    }
    let phoff = read_u32(elf, 28)? as usize;
    let phentsize = usize::from(read_u16(elf, 42)?);
    let phnum = usize::from(read_u16(elf, 44)?);
    if phentsize < 32 {
        return Err(Error::UnsupportedElf {
            what: "e_phentsize",
            value: phentsize as u32,
        });
    }

    let mut segments = Vec::new();
    for index in 0..phnum {
        let ph = phoff + index * phentsize;
        if elf.len() < ph + 32 {
            return Err(Error::Truncated {
                offset: ph,
                needed: 32,
            });
        }
        let p_type = read_u32(elf, ph)?;
        let p_offset = read_u32(elf, ph + 4)? as usize;
        let p_paddr = read_u32(elf, ph + 12)?;
        let p_filesz = read_u32(elf, ph + 16)? as usize;
        if p_type != PT_LOAD || p_filesz == 0 {
            continue;
        }
        let data = elf
            .get(p_offset..p_offset + p_filesz)
            .ok_or(Error::Truncated {
                offset: p_offset,
                needed: p_filesz,
            })?;
        segments.push(Segment {
            address: p_paddr,
            data: data.to_vec(),
        });
    }
    if segments.is_empty() {
        return Err(Error::NoLoadableSegments);
    }
    segments.sort_by_key(|segment| segment.address);
    Ok(segments)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A minimal ELF32 ARM file with the given (p_type, paddr, contents, memsz extra) segments.
    pub(crate) fn build_elf(segments: &[(u32, u32, &[u8])]) -> Vec<u8> {
        let phoff = 52usize;
        let data_start = phoff + 32 * segments.len();
        let mut elf = vec![0u8; data_start];
        elf[0..4].copy_from_slice(&[0x7f, b'E', b'L', b'F']);
        elf[4] = 1; // ELFCLASS32
        elf[5] = 1; // little-endian
        elf[6] = 1; // EV_CURRENT
        elf[16..18].copy_from_slice(&2u16.to_le_bytes()); // ET_EXEC
        elf[18..20].copy_from_slice(&EM_ARM.to_le_bytes());
        elf[28..32].copy_from_slice(&(phoff as u32).to_le_bytes());
        elf[42..44].copy_from_slice(&32u16.to_le_bytes());
        elf[44..46].copy_from_slice(&(segments.len() as u16).to_le_bytes());
        for (index, (p_type, paddr, contents)) in segments.iter().enumerate() {
            let offset = elf.len() as u32;
            elf.extend_from_slice(contents);
            let ph = phoff + 32 * index;
            elf[ph..ph + 4].copy_from_slice(&p_type.to_le_bytes());
            elf[ph + 4..ph + 8].copy_from_slice(&offset.to_le_bytes());
            // A different virtual address, as for .data, proves the physical one is used.
            elf[ph + 8..ph + 12].copy_from_slice(&0x2000_0000u32.to_le_bytes());
            elf[ph + 12..ph + 16].copy_from_slice(&paddr.to_le_bytes());
            elf[ph + 16..ph + 20].copy_from_slice(&(contents.len() as u32).to_le_bytes());
            elf[ph + 20..ph + 24].copy_from_slice(&(contents.len() as u32 + 16).to_le_bytes());
        }
        elf
    }

    #[test]
    fn reads_load_segments_at_physical_addresses_sorted() {
        let elf = build_elf(&[
            (PT_LOAD, 0x1000_0200, &[5, 6]),
            (PT_LOAD, 0x1000_0000, &[1, 2, 3]),
        ]);
        let segments = load_segments(&elf).unwrap();
        assert_eq!(
            segments,
            vec![
                Segment {
                    address: 0x1000_0000,
                    data: vec![1, 2, 3]
                },
                Segment {
                    address: 0x1000_0200,
                    data: vec![5, 6]
                },
            ]
        );
    }

    #[test]
    fn skips_non_load_and_empty_segments() {
        let elf = build_elf(&[
            (6, 0x1000_0000, &[9; 8]),
            (PT_LOAD, 0x2000_0000, &[]),
            (PT_LOAD, 0x1000_0100, &[7]),
        ]);
        let segments = load_segments(&elf).unwrap();
        assert_eq!(
            segments,
            vec![Segment {
                address: 0x1000_0100,
                data: vec![7]
            }]
        );
    }

    #[test]
    fn rejects_non_elf_and_wrong_machine_and_truncation() {
        assert_eq!(load_segments(&[0u8; 64]), Err(Error::NotElf));
        let mut elf = build_elf(&[(PT_LOAD, 0x1000_0000, &[1])]);
        elf[18] = 62; // x86-64
        assert!(matches!(
            load_segments(&elf),
            Err(Error::UnsupportedElf {
                what: "e_machine",
                ..
            })
        ));
        let elf = build_elf(&[(PT_LOAD, 0x1000_0000, &[1, 2, 3, 4])]);
        assert!(matches!(
            load_segments(&elf[..elf.len() - 1]),
            Err(Error::Truncated { .. })
        ));
        assert!(matches!(
            load_segments(&elf[..20]),
            Err(Error::Truncated { .. })
        ));
    }

    #[test]
    fn rejects_an_image_without_contents() {
        let elf = build_elf(&[(PT_LOAD, 0x2000_0000, &[])]);
        assert_eq!(load_segments(&elf), Err(Error::NoLoadableSegments));
    }
}
