//! The RP2 ROM's USB mass-storage bootloader, as a folder: after REBOOT_BOOTLOADER the simulated pod
//! "mounts" a drive (writes INFO_UF2.TXT and INDEX.HTM like the real RPI-RP2 drive), waits for a UF2
//! file to be copied in, checks it the way the ROM does (block magics, family id, payload size, every
//! block present), reads the new firmware version from the image's `SIPOSE_FW:x.y.z\0` marker, and
//! "unmounts" (removes the drive files) before the pod boots the new firmware.
//!
//! Family ids accepted: RP2040 (0xe48bff56) and RP2350 ARM secure (0xe48bff59), the two images the
//! project builds; a simulator reports hardware = Simulator whichever it was given.

use std::path::{Path, PathBuf};
use std::time::Duration;

/// First magic of every 512-byte UF2 block ("UF2\n").
pub const UF2_MAGIC_START0: u32 = 0x0A32_4655;
/// Second magic of every block.
pub const UF2_MAGIC_START1: u32 = 0x9E5D_5157;
/// Magic at the end of every block.
pub const UF2_MAGIC_END: u32 = 0x0AB1_6F30;
/// Block flag: the familyID field is present.
pub const UF2_FLAG_FAMILY_ID: u32 = 0x0000_2000;
/// Block flag: not for main flash (the ROM skips it).
pub const UF2_FLAG_NOT_MAIN_FLASH: u32 = 0x0000_0001;
/// RP2040 family id.
pub const FAMILY_RP2040: u32 = 0xE48B_FF56;
/// RP2350 ARM secure-mode family id.
pub const FAMILY_RP2350_ARM_S: u32 = 0xE48B_FF59;
/// Bytes of a UF2 block.
pub const UF2_BLOCK_LEN: usize = 512;
/// The marker prefix a sipose firmware image carries before its version and a NUL.
pub const VERSION_MARKER: &[u8] = b"SIPOSE_FW:";

/// The drive's INFO_UF2.TXT, as the RP2040 ROM writes it.
pub const INFO_UF2_TXT: &str = "UF2 Bootloader v1.0\nModel: Raspberry Pi RP2\nBoard-ID: RPI-RP2\n";
/// The drive's INDEX.HTM, a redirect like the real one.
pub const INDEX_HTM: &str =
    "<html><head><meta http-equiv=\"refresh\" content=\"0;URL='https://raspberrypi.com/device/RP2?version=E0C9125B0D9B'\"/></head><body>Redirecting to <a href='https://raspberrypi.com/device/RP2?version=E0C9125B0D9B'>raspberrypi.com</a></body></html>\n";

/// Why a UF2 file is not an image the ROM would flash.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Uf2Error {
    /// The file is empty or not a whole number of 512-byte blocks.
    BadLength {
        /// File length.
        len: usize,
    },
    /// A block's magic numbers are wrong.
    BadMagic {
        /// Block index in the file.
        block: usize,
    },
    /// A block has no family id, or one for another chip.
    WrongFamily {
        /// Block index in the file.
        block: usize,
        /// Family id found (0 when the flag is missing).
        family_id: u32,
    },
    /// A payload larger than 476 bytes or not a multiple of 4 (as the ROM requires 256).
    BadPayloadSize {
        /// Block index in the file.
        block: usize,
        /// Payload size found.
        size: u32,
    },
    /// Block numbers do not cover 0..num_blocks exactly once (an incomplete or mixed copy).
    IncompleteImage {
        /// Distinct blocks present.
        have: usize,
        /// Blocks the image declares.
        want: usize,
    },
    /// The image has no `SIPOSE_FW:x.y.z\0` marker: not a sipose firmware.
    NoVersionMarker,
}

fn u32_at(b: &[u8], off: usize) -> u32 {
    u32::from_le_bytes([b[off], b[off + 1], b[off + 2], b[off + 3]])
}

/// A checked UF2 image: its family and its flash payloads ordered by address.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Uf2Image {
    /// Family id of every block.
    pub family_id: u32,
    /// (target address, payload) of every main-flash block, by address.
    pub blocks: Vec<(u32, Vec<u8>)>,
}

/// Checks a UF2 file the way the RP2 ROM does.
pub fn parse_uf2(bytes: &[u8]) -> Result<Uf2Image, Uf2Error> {
    if bytes.is_empty() || bytes.len() % UF2_BLOCK_LEN != 0 {
        return Err(Uf2Error::BadLength { len: bytes.len() });
    }
    let mut family = None;
    let mut blocks = Vec::new();
    let mut seen: Vec<bool> = Vec::new();
    for (index, b) in bytes.chunks_exact(UF2_BLOCK_LEN).enumerate() {
        if u32_at(b, 0) != UF2_MAGIC_START0
            || u32_at(b, 4) != UF2_MAGIC_START1
            || u32_at(b, 508) != UF2_MAGIC_END
        {
            return Err(Uf2Error::BadMagic { block: index });
        }
        let flags = u32_at(b, 8);
        let (addr, size, block_no, num_blocks, family_id) = (
            u32_at(b, 12),
            u32_at(b, 16),
            u32_at(b, 20) as usize,
            u32_at(b, 24) as usize,
            u32_at(b, 28),
        );
        let family_id = if flags & UF2_FLAG_FAMILY_ID != 0 {
            family_id
        } else {
            0
        };
        if (family_id != FAMILY_RP2040 && family_id != FAMILY_RP2350_ARM_S)
            || family.is_some_and(|f| f != family_id)
        {
            return Err(Uf2Error::WrongFamily {
                block: index,
                family_id,
            });
        }
        family = Some(family_id);
        if size > 476 || size % 4 != 0 {
            return Err(Uf2Error::BadPayloadSize { block: index, size });
        }
        if seen.is_empty() {
            seen = vec![false; num_blocks];
        }
        if num_blocks != seen.len() || block_no >= num_blocks {
            return Err(Uf2Error::IncompleteImage {
                have: index,
                want: seen.len(),
            });
        }
        seen[block_no] = true;
        if flags & UF2_FLAG_NOT_MAIN_FLASH == 0 {
            blocks.push((addr, b[32..32 + size as usize].to_vec()));
        }
    }
    let have = seen.iter().filter(|s| **s).count();
    if have != seen.len() {
        return Err(Uf2Error::IncompleteImage {
            have,
            want: seen.len(),
        });
    }
    blocks.sort_by_key(|(addr, _)| *addr);
    Ok(Uf2Image {
        family_id: family.unwrap_or(0),
        blocks,
    })
}

/// The version in a `SIPOSE_FW:MAJOR.MINOR.PATCH\0` marker anywhere in `payload`.
pub fn find_version_marker(payload: &[u8]) -> Option<[u8; 3]> {
    let mut from = 0;
    while let Some(pos) = payload[from..]
        .windows(VERSION_MARKER.len())
        .position(|w| w == VERSION_MARKER)
    {
        let start = from + pos + VERSION_MARKER.len();
        let rest = &payload[start..payload.len().min(start + 12)];
        if let Some(nul) = rest.iter().position(|b| *b == 0) {
            if let Some(v) = std::str::from_utf8(&rest[..nul])
                .ok()
                .and_then(parse_version)
            {
                return Some(v);
            }
        }
        from = start;
    }
    None
}

fn parse_version(text: &str) -> Option<[u8; 3]> {
    let mut parts = text.split('.').map(|p| p.parse::<u8>().ok());
    let v = [parts.next()??, parts.next()??, parts.next()??];
    parts.next().is_none().then_some(v)
}

impl Uf2Image {
    /// The firmware version in the image's marker (payloads joined in address order, so a marker split
    /// across two blocks is still found).
    pub fn firmware_version(&self) -> Option<[u8; 3]> {
        let joined: Vec<u8> = self
            .blocks
            .iter()
            .flat_map(|(_, p)| p.iter().copied())
            .collect();
        find_version_marker(&joined)
    }
}

/// The bootloader drive in a folder.
#[derive(Debug)]
pub struct BootloaderDrive {
    dir: PathBuf,
}

/// How long a copied file must stay the same size before a broken one is rejected.
const SETTLE: Duration = Duration::from_millis(500);
const POLL: Duration = Duration::from_millis(50);

impl BootloaderDrive {
    /// Mounts the drive: creates `dir` if needed and writes INFO_UF2.TXT and INDEX.HTM.
    pub fn mount(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        std::fs::write(dir.join("INDEX.HTM"), INDEX_HTM)?;
        // INFO_UF2.TXT last: a host waiting for the drive sees it complete.
        std::fs::write(dir.join("INFO_UF2.TXT"), INFO_UF2_TXT)?;
        Ok(BootloaderDrive {
            dir: dir.to_path_buf(),
        })
    }

    fn uf2_files(&self) -> Vec<PathBuf> {
        let Ok(entries) = std::fs::read_dir(&self.dir) else {
            return Vec::new();
        };
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("uf2")))
            .collect();
        files.sort();
        files
    }

    /// Blocks until a valid sipose image is copied in; returns its version. Rejected files are deleted
    /// (with the reason on stderr) and the drive keeps waiting, as the real ROM ignores bad blocks.
    pub fn wait_for_firmware(&self) -> [u8; 3] {
        // (path, size, when that size was first seen)
        let mut watching: Option<(PathBuf, usize, std::time::Instant)> = None;
        loop {
            std::thread::sleep(POLL);
            let Some(path) = self.uf2_files().into_iter().next() else {
                watching = None;
                continue;
            };
            let Ok(bytes) = std::fs::read(&path) else {
                continue;
            };
            let verdict = parse_uf2(&bytes)
                .and_then(|img| img.firmware_version().ok_or(Uf2Error::NoVersionMarker));
            match verdict {
                Ok(version) => return version,
                Err(why) => {
                    let same = watching
                        .as_ref()
                        .is_some_and(|(p, len, _)| *p == path && *len == bytes.len());
                    if !same {
                        watching = Some((path, bytes.len(), std::time::Instant::now()));
                    } else if watching
                        .as_ref()
                        .is_some_and(|(_, _, since)| since.elapsed() >= SETTLE)
                    {
                        eprintln!("pod-sim bootloader: rejected {}: {why:?}", path.display());
                        let _ = std::fs::remove_file(&path);
                        watching = None;
                    }
                }
            }
        }
    }

    /// Unmounts the drive: removes the files it showed and any UF2 copied in.
    pub fn unmount(self) {
        for f in self.uf2_files() {
            let _ = std::fs::remove_file(f);
        }
        let _ = std::fs::remove_file(self.dir.join("INFO_UF2.TXT"));
        let _ = std::fs::remove_file(self.dir.join("INDEX.HTM"));
    }
}

/// Builds a UF2 file of `payload` at `base_addr` for `family_id` (256-byte payloads, like picotool).
pub fn build_uf2(payload: &[u8], base_addr: u32, family_id: u32) -> Vec<u8> {
    let chunks: Vec<&[u8]> = payload.chunks(256).collect();
    let mut out = Vec::with_capacity(chunks.len() * UF2_BLOCK_LEN);
    for (i, chunk) in chunks.iter().enumerate() {
        let mut block = [0u8; UF2_BLOCK_LEN];
        let words = [
            UF2_MAGIC_START0,
            UF2_MAGIC_START1,
            UF2_FLAG_FAMILY_ID,
            base_addr + 256 * i as u32,
            256,
            i as u32,
            chunks.len() as u32,
            family_id,
        ];
        for (k, w) in words.iter().enumerate() {
            block[4 * k..4 * k + 4].copy_from_slice(&w.to_le_bytes());
        }
        block[32..32 + chunk.len()].copy_from_slice(chunk);
        block[508..512].copy_from_slice(&UF2_MAGIC_END.to_le_bytes());
        out.extend_from_slice(&block);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image_with_marker_at(offset: usize, marker: &[u8]) -> Vec<u8> {
        let mut payload = vec![0xA5u8; 1024];
        payload[offset..offset + marker.len()].copy_from_slice(marker);
        payload
    }

    #[test]
    fn finds_a_marker_split_across_blocks() {
        let payload = image_with_marker_at(250, b"SIPOSE_FW:2.10.7\0");
        let uf2 = build_uf2(&payload, 0x1000_0000, FAMILY_RP2350_ARM_S);
        let img = parse_uf2(&uf2).unwrap();
        assert_eq!(img.family_id, FAMILY_RP2350_ARM_S);
        assert_eq!(img.firmware_version(), Some([2, 10, 7]));
    }

    #[test]
    fn rejects_what_the_rom_rejects() {
        let payload = image_with_marker_at(0, b"SIPOSE_FW:1.0.0\0");
        let good = build_uf2(&payload, 0x1000_0000, FAMILY_RP2040);
        assert!(parse_uf2(&good).is_ok());
        assert_eq!(
            parse_uf2(&good[..700]),
            Err(Uf2Error::BadLength { len: 700 })
        );
        let mut bad_magic = good.clone();
        bad_magic[512 + 508] ^= 1;
        assert_eq!(parse_uf2(&bad_magic), Err(Uf2Error::BadMagic { block: 1 }));
        let other_family = build_uf2(&payload, 0x1000_0000, 0x68ED_2B88); // SAMD21
        assert!(matches!(
            parse_uf2(&other_family),
            Err(Uf2Error::WrongFamily { block: 0, .. })
        ));
        assert!(matches!(
            parse_uf2(&good[..1024]),
            Err(Uf2Error::IncompleteImage { have: 2, want: 4 })
        ));
        let no_marker = build_uf2(&[0u8; 600], 0x1000_0000, FAMILY_RP2040);
        assert_eq!(parse_uf2(&no_marker).unwrap().firmware_version(), None);
        assert_eq!(
            find_version_marker(b"SIPOSE_FW:1.2\0 SIPOSE_FW:3.4.5\0"),
            Some([3, 4, 5])
        );
        assert_eq!(find_version_marker(b"SIPOSE_FW:1.2.3"), None);
    }
}
