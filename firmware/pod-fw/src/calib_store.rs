//! The calibration sector: read and validate the record at boot, write it on SAVE_CALIBRATION.
//!
//! The sector is the last 4 KiB of the first 2 MiB of flash (PROTOCOL.md), outside the image on both
//! boards (memory-*.x stop the image before it), so flashing a new UF2 keeps the calibration.
//! A write erases the sector and programs the record; a power cut in between leaves a blank or torn
//! sector, which pod-core's `CalibRecord::from_bytes` rejects at the next boot.

use embassy_rp::flash::ERASE_SIZE;
use pod_core::calib::{CalibRecord, CALIB_RECORD_LEN};

use crate::chip::{PodFlash, FLASH_SIZE_BYTES};
use crate::shared::{self, SAVE_REQUESTS};

/// Offset of the calibration sector from the start of flash (0x101FF000 in the address map).
pub const CALIB_SECTOR_OFFSET: u32 = (FLASH_SIZE_BYTES - ERASE_SIZE) as u32;

/// Why a calibration write failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StoreError {
    /// The flash driver refused the erase, program or read (embassy-rp's error).
    Flash(embassy_rp::flash::Error),
    /// The read-back differs from what was written.
    VerifyMismatch,
}

impl From<embassy_rp::flash::Error> for StoreError {
    fn from(error: embassy_rp::flash::Error) -> Self {
        StoreError::Flash(error)
    }
}

/// The stored record if the sector holds a valid one; `None` for blank, torn or unreadable.
pub fn read_stored(flash: &mut PodFlash) -> Option<CalibRecord> {
    let mut bytes = [0u8; CALIB_RECORD_LEN];
    flash.blocking_read(CALIB_SECTOR_OFFSET, &mut bytes).ok()?;
    CalibRecord::from_bytes(&bytes).ok()
}

/// Erase the sector, program `record` and read it back.
pub fn write_record(flash: &mut PodFlash, record: &CalibRecord) -> Result<(), StoreError> {
    let bytes = record.to_bytes();
    flash.blocking_erase(CALIB_SECTOR_OFFSET, CALIB_SECTOR_OFFSET + ERASE_SIZE as u32)?;
    flash.blocking_write(CALIB_SECTOR_OFFSET, &bytes)?;
    let mut check = [0u8; CALIB_RECORD_LEN];
    flash.blocking_read(CALIB_SECTOR_OFFSET, &mut check)?;
    if check == bytes {
        Ok(())
    } else {
        Err(StoreError::VerifyMismatch)
    }
}

/// Write every record SAVE_CALIBRATION asks for, then tell the pod how it went.
///
/// The command's COMMAND_RESULT reads PENDING until `note_save_done`, so the host learns whether
/// the record really reached flash (OK) or not (FLASH_ERROR). The pod accepts one save at a time,
/// so each record received here is the one the current result stands for.
///
/// The erase stalls the chip for tens of milliseconds (code runs from flash); the IMU FIFO holds
/// the samples meanwhile, and USB NAKs the host until we are back, so nothing is lost but time.
#[embassy_executor::task]
pub async fn flash_task(mut flash: PodFlash) -> ! {
    loop {
        let record = SAVE_REQUESTS.receive().await;
        // A failed write leaves the old record (or a rejected sector) in place; the host sees
        // FLASH_ERROR and can save again.
        let ok = write_record(&mut flash, &record).is_ok();
        shared::with_pod(|pod| pod.note_save_done(ok));
    }
}
