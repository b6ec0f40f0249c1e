//! The calibration record kept in the pod's flash sector: versioned, CRC-32 protected, so that a blank
//! sector or a write torn by a power cut is rejected and the pod boots with defaults.
//!
//! Layout (PROTOCOL.md, "Calibration record"): magic "SIPC", version, length, body location, flags,
//! report rate, gyro bias, accel scale, accel bias, CRC-32 (zlib) over bytes 0..48.

use crate::protocol::BodyLocation;

/// "SIPC" read as a little-endian u32.
pub const CALIB_MAGIC: u32 = 0x4350_4953;
/// The record layout version this code writes and reads.
pub const CALIB_VERSION: u16 = 1;
/// Bytes of a record.
pub const CALIB_RECORD_LEN: usize = 52;
/// Record flag: the gyro bias is valid.
pub const FLAG_GYRO_BIAS_VALID: u8 = 1 << 0;
/// Record flag: the accelerometer scale and bias are valid.
pub const FLAG_ACCEL_VALID: u8 = 1 << 1;

/// CRC-32/ISO-HDLC (zlib's `crc32`): reflected poly 0xEDB88320, init and final xor 0xFFFFFFFF.
pub fn crc32(data: &[u8]) -> u32 {
    let mut crc: u32 = 0xFFFF_FFFF;
    for &byte in data {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            let mask = (crc & 1).wrapping_neg();
            crc = (crc >> 1) ^ (0xEDB8_8320 & mask);
        }
    }
    !crc
}

/// Why stored bytes are not a usable calibration record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibError {
    /// Fewer than [`CALIB_RECORD_LEN`] bytes were given.
    TooShort {
        /// Bytes given.
        len: usize,
    },
    /// The record is all 0xFF: an erased, never written sector.
    Blank,
    /// The magic is not "SIPC": the sector holds something else.
    BadMagic {
        /// Magic found.
        found: u32,
    },
    /// A record version this firmware does not know.
    UnsupportedVersion {
        /// Version found.
        found: u16,
    },
    /// The length field is not [`CALIB_RECORD_LEN`].
    BadLength {
        /// Length found.
        found: u16,
    },
    /// The CRC-32 does not match: a torn or corrupted write.
    BadCrc {
        /// CRC computed over bytes 0..48.
        computed: u32,
        /// CRC stored in bytes 48..52.
        stored: u32,
    },
    /// The body location byte is not a defined location.
    BadBodyLocation {
        /// Value found.
        found: u8,
    },
}

/// Calibration and settings a pod keeps across power cycles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibRecord {
    /// Where the pod is worn.
    pub body_location: BodyLocation,
    /// `FLAG_*` bits.
    pub flags: u8,
    /// Report rate to use at boot.
    pub report_rate_hz: u16,
    /// Gyro bias subtracted from every sample (valid with [`FLAG_GYRO_BIAS_VALID`]).
    pub gyro_bias_rps: [f32; 3],
    /// Per-axis accelerometer gain, 1 = none (valid with [`FLAG_ACCEL_VALID`]).
    pub acc_scale: [f32; 3],
    /// Accelerometer bias, subtracted before scaling (valid with [`FLAG_ACCEL_VALID`]).
    pub acc_bias_mps2: [f32; 3],
}

impl Default for CalibRecord {
    fn default() -> Self {
        CalibRecord {
            body_location: BodyLocation::Unassigned,
            flags: 0,
            report_rate_hz: 200,
            gyro_bias_rps: [0.0; 3],
            acc_scale: [1.0; 3],
            acc_bias_mps2: [0.0; 3],
        }
    }
}

impl CalibRecord {
    /// Whether the gyro bias is valid.
    pub fn gyro_bias_valid(&self) -> bool {
        self.flags & FLAG_GYRO_BIAS_VALID != 0
    }
    /// Whether the accelerometer calibration is valid.
    pub fn accel_valid(&self) -> bool {
        self.flags & FLAG_ACCEL_VALID != 0
    }

    /// The 52 bytes to write to flash.
    pub fn to_bytes(&self) -> [u8; CALIB_RECORD_LEN] {
        let mut b = [0u8; CALIB_RECORD_LEN];
        b[0..4].copy_from_slice(&CALIB_MAGIC.to_le_bytes());
        b[4..6].copy_from_slice(&CALIB_VERSION.to_le_bytes());
        b[6..8].copy_from_slice(&(CALIB_RECORD_LEN as u16).to_le_bytes());
        b[8] = self.body_location as u8;
        b[9] = self.flags;
        b[10..12].copy_from_slice(&self.report_rate_hz.to_le_bytes());
        let floats = self
            .gyro_bias_rps
            .iter()
            .chain(self.acc_scale.iter())
            .chain(self.acc_bias_mps2.iter());
        for (i, x) in floats.enumerate() {
            b[12 + 4 * i..16 + 4 * i].copy_from_slice(&x.to_le_bytes());
        }
        let crc = crc32(&b[..48]);
        b[48..52].copy_from_slice(&crc.to_le_bytes());
        b
    }

    /// Parses a record read from flash (extra bytes after the record are ignored).
    pub fn from_bytes(data: &[u8]) -> Result<Self, CalibError> {
        if data.len() < CALIB_RECORD_LEN {
            return Err(CalibError::TooShort { len: data.len() });
        }
        let b = &data[..CALIB_RECORD_LEN];
        if b.iter().all(|&x| x == 0xFF) {
            return Err(CalibError::Blank);
        }
        let u16_at = |o: usize| u16::from_le_bytes([b[o], b[o + 1]]);
        let u32_at = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let f32_at = |o: usize| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let magic = u32_at(0);
        if magic != CALIB_MAGIC {
            return Err(CalibError::BadMagic { found: magic });
        }
        let version = u16_at(4);
        if version != CALIB_VERSION {
            return Err(CalibError::UnsupportedVersion { found: version });
        }
        let len = u16_at(6);
        if len as usize != CALIB_RECORD_LEN {
            return Err(CalibError::BadLength { found: len });
        }
        let computed = crc32(&b[..48]);
        let stored = u32_at(48);
        if computed != stored {
            return Err(CalibError::BadCrc { computed, stored });
        }
        let body_location =
            BodyLocation::from_u8(b[8]).ok_or(CalibError::BadBodyLocation { found: b[8] })?;
        let f3 = |o: usize| [f32_at(o), f32_at(o + 4), f32_at(o + 8)];
        Ok(CalibRecord {
            body_location,
            flags: b[9],
            report_rate_hz: u16_at(10),
            gyro_bias_rps: f3(12),
            acc_scale: f3(24),
            acc_bias_mps2: f3(36),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> CalibRecord {
        CalibRecord {
            body_location: BodyLocation::LeftForearm,
            flags: FLAG_GYRO_BIAS_VALID | FLAG_ACCEL_VALID,
            report_rate_hz: 100,
            gyro_bias_rps: [0.0123, -0.004, 0.0005],
            acc_scale: [1.001, 0.998, 1.0],
            acc_bias_mps2: [0.05, -0.02, 0.1],
        }
    }

    #[test]
    fn crc32_matches_zlib_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn round_trip_and_layout() {
        let r = record();
        let b = r.to_bytes();
        assert_eq!(&b[0..4], b"SIPC");
        assert_eq!(b[6], 52);
        assert_eq!(CalibRecord::from_bytes(&b), Ok(r));
        let mut sector = [0xFFu8; 4096];
        sector[..52].copy_from_slice(&b);
        assert_eq!(CalibRecord::from_bytes(&sector), Ok(r));
    }

    #[test]
    fn blank_wrong_and_torn_are_rejected() {
        assert_eq!(
            CalibRecord::from_bytes(&[0xFF; 4096]),
            Err(CalibError::Blank)
        );
        assert_eq!(
            CalibRecord::from_bytes(&[0u8; 10]),
            Err(CalibError::TooShort { len: 10 })
        );
        assert!(matches!(
            CalibRecord::from_bytes(&[0u8; 52]),
            Err(CalibError::BadMagic { found: 0 })
        ));
        let good = record().to_bytes();
        let mut v = good;
        v[4] = 2;
        assert_eq!(
            CalibRecord::from_bytes(&v),
            Err(CalibError::UnsupportedVersion { found: 2 })
        );
        // A torn write: the tail of the record never made it (flash erases to 0xFF).
        for cut in 12..52 {
            let mut torn = good;
            torn[cut..].fill(0xFF);
            assert!(
                matches!(
                    CalibRecord::from_bytes(&torn),
                    Err(CalibError::BadCrc { .. })
                ),
                "cut at {cut} accepted"
            );
        }
        let mut flipped = good;
        flipped[20] ^= 0x10;
        assert!(matches!(
            CalibRecord::from_bytes(&flipped),
            Err(CalibError::BadCrc { .. })
        ));
    }
}
