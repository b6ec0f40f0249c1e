//! The UF2 block: 512 bytes, 32-byte header, 476-byte data area, final magic.
//!
//! Layout (all little-endian u32), from Microsoft's UF2 specification
//! (<https://github.com/microsoft/uf2>): magicStart0, magicStart1, flags, targetAddr, payloadSize,
//! blockNo, numBlocks, fileSize-or-familyID, data[476], magicEnd.

use crate::Error;

/// Bytes in one UF2 block.
pub const BLOCK_SIZE: usize = 512;
/// Payload bytes per block: one flash page, what the RP2040/RP2350 boot ROMs expect.
pub const PAYLOAD_SIZE: usize = 256;
/// First magic word ("UF2\n").
pub const MAGIC_START0: u32 = 0x0A32_4655;
/// Second magic word.
pub const MAGIC_START1: u32 = 0x9E5D_5157;
/// Final magic word.
pub const MAGIC_END: u32 = 0x0AB1_6F30;
/// Flag: the fileSize field holds a family id.
pub const FLAG_FAMILY_ID_PRESENT: u32 = 0x0000_2000;

const DATA_OFFSET: usize = 32;
const DATA_AREA: usize = 476;

/// One decoded UF2 block.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Block {
    /// Flags (we write only [`FLAG_FAMILY_ID_PRESENT`]).
    pub flags: u32,
    /// Flash address the payload is written to.
    pub target_address: u32,
    /// Index of this block in the file.
    pub block_no: u32,
    /// Number of blocks in the file.
    pub block_count: u32,
    /// Family id (or file size when the flag is absent).
    pub family_id: u32,
    /// The payload bytes (`payloadSize` of them).
    pub payload: Vec<u8>,
}

fn word(bytes: &[u8], offset: usize) -> u32 {
    u32::from_le_bytes([
        bytes[offset],
        bytes[offset + 1],
        bytes[offset + 2],
        bytes[offset + 3],
    ])
}

impl Block {
    /// The 512 bytes of this block; the unused data area is zero.
    pub fn encode(&self) -> [u8; BLOCK_SIZE] {
        assert!(
            self.payload.len() <= DATA_AREA,
            "UF2 payload larger than the data area"
        );
        let mut out = [0u8; BLOCK_SIZE];
        let header = [
            MAGIC_START0,
            MAGIC_START1,
            self.flags,
            self.target_address,
            self.payload.len() as u32,
            self.block_no,
            self.block_count,
            self.family_id,
        ];
        for (index, value) in header.iter().enumerate() {
            out[index * 4..index * 4 + 4].copy_from_slice(&value.to_le_bytes());
        }
        out[DATA_OFFSET..DATA_OFFSET + self.payload.len()].copy_from_slice(&self.payload);
        out[BLOCK_SIZE - 4..].copy_from_slice(&MAGIC_END.to_le_bytes());
        out
    }

    /// Decode one 512-byte block, checking the three magic words and the payload size.
    pub fn decode(bytes: &[u8], index: usize) -> Result<Block, Error> {
        if bytes.len() != BLOCK_SIZE {
            return Err(Error::BadBlock {
                index,
                reason: "block is not 512 bytes",
            });
        }
        if word(bytes, 0) != MAGIC_START0 || word(bytes, 4) != MAGIC_START1 {
            return Err(Error::BadBlock {
                index,
                reason: "bad start magic",
            });
        }
        if word(bytes, BLOCK_SIZE - 4) != MAGIC_END {
            return Err(Error::BadBlock {
                index,
                reason: "bad end magic",
            });
        }
        let payload_size = word(bytes, 16) as usize;
        if payload_size > DATA_AREA {
            return Err(Error::BadBlock {
                index,
                reason: "payload size exceeds the data area",
            });
        }
        Ok(Block {
            flags: word(bytes, 8),
            target_address: word(bytes, 12),
            block_no: word(bytes, 20),
            block_count: word(bytes, 24),
            family_id: word(bytes, 28),
            payload: bytes[DATA_OFFSET..DATA_OFFSET + payload_size].to_vec(),
        })
    }
}

/// Decode a whole UF2 file into its blocks (magics and payload sizes checked, nothing else).
pub fn decode_file(bytes: &[u8]) -> Result<Vec<Block>, Error> {
    if bytes.is_empty() || bytes.len() % BLOCK_SIZE != 0 {
        return Err(Error::Truncated {
            offset: bytes.len() - bytes.len() % BLOCK_SIZE,
            needed: BLOCK_SIZE,
        });
    }
    bytes
        .chunks(BLOCK_SIZE)
        .enumerate()
        .map(|(index, chunk)| Block::decode(chunk, index))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Block {
        Block {
            flags: FLAG_FAMILY_ID_PRESENT,
            target_address: 0x1000_0100,
            block_no: 1,
            block_count: 3,
            family_id: 0xe48b_ff59,
            payload: (0..=255).collect(),
        }
    }

    #[test]
    fn encode_puts_fields_at_spec_offsets() {
        let bytes = sample().encode();
        assert_eq!(&bytes[0..4], b"UF2\n");
        assert_eq!(word(&bytes, 4), 0x9E5D_5157);
        assert_eq!(word(&bytes, 8), 0x2000);
        assert_eq!(word(&bytes, 12), 0x1000_0100);
        assert_eq!(word(&bytes, 16), 256);
        assert_eq!(word(&bytes, 20), 1);
        assert_eq!(word(&bytes, 24), 3);
        assert_eq!(word(&bytes, 28), 0xe48b_ff59);
        assert_eq!(bytes[32], 0);
        assert_eq!(bytes[32 + 255], 255);
        assert!(bytes[32 + 256..508].iter().all(|&b| b == 0));
        assert_eq!(word(&bytes, 508), 0x0AB1_6F30);
    }

    #[test]
    fn decode_inverts_encode() {
        let block = sample();
        assert_eq!(Block::decode(&block.encode(), 0).unwrap(), block);
    }

    #[test]
    fn decode_rejects_bad_magics_and_sizes() {
        let good = sample().encode();
        for (offset, reason) in [
            (0, "bad start magic"),
            (4, "bad start magic"),
            (508, "bad end magic"),
        ] {
            let mut bad = good;
            bad[offset] ^= 0x01;
            assert_eq!(
                Block::decode(&bad, 7),
                Err(Error::BadBlock { index: 7, reason })
            );
        }
        let mut bad = good;
        bad[16..20].copy_from_slice(&477u32.to_le_bytes());
        assert!(matches!(
            Block::decode(&bad, 0),
            Err(Error::BadBlock { .. })
        ));
        assert!(matches!(
            decode_file(&good[..511]),
            Err(Error::Truncated { .. })
        ));
    }
}
