//! What differs between the RP2350 and the RP2040 builds: hardware id, unique id, bootloader entry.

use embassy_rp::flash::{Blocking, Flash};
use embassy_rp::peripherals::FLASH;
use pod_core::pod::Hardware;

/// Bytes of flash the firmware addresses (both boards' layout uses the first 2 MiB).
pub const FLASH_SIZE_BYTES: usize = 2 * 1024 * 1024;

/// The blocking flash driver over the first 2 MiB.
pub type PodFlash = Flash<'static, FLASH, Blocking, FLASH_SIZE_BYTES>;

/// GPIO of the board LED, lit by the ROM bootloader on mass-storage activity.
pub const LED_GPIO: u32 = 25;

/// What INFO reports as the hardware.
#[cfg(feature = "rp2350")]
pub const HARDWARE: Hardware = Hardware::Rp2350;
/// What INFO reports as the hardware.
#[cfg(feature = "rp2040")]
pub const HARDWARE: Hardware = Hardware::Rp2040;

/// The chip's 64-bit unique id, big-endian (as printed in the USB serial string).
///
/// RP2350: the OTP chip id (the id picotool prints). An OTP read error leaves zeros, which the host
/// shows as serial 0000000000000000 rather than the pod failing to enumerate.
#[cfg(feature = "rp2350")]
pub fn unique_id(_flash: &mut PodFlash) -> [u8; 8] {
    embassy_rp::otp::get_chipid()
        .map(u64::to_be_bytes)
        .unwrap_or([0; 8])
}

/// The chip's 64-bit unique id, big-endian (as printed in the USB serial string).
///
/// RP2040: the chip has none; the Pico SDK's `pico_get_unique_board_id` uses the flash chip's
/// unique id, and so do we. A read error leaves zeros.
#[cfg(feature = "rp2040")]
pub fn unique_id(flash: &mut PodFlash) -> [u8; 8] {
    let mut id = [0u8; 8];
    if flash.blocking_unique_id(&mut id).is_err() {
        id = [0; 8];
    }
    id
}

/// Reset into the ROM's USB mass-storage bootloader (the drive `sipose pods flash` copies to).
pub fn reboot_to_bootloader() -> ! {
    // Mass-storage and PICOBOOT both stay enabled; the LED shows bootloader activity.
    embassy_rp::rom_data::reset_to_usb_boot(1 << LED_GPIO, 0);
    // The ROM call does not return on success; if it does, a plain reset beats hanging.
    cortex_m::peripheral::SCB::sys_reset()
}

/// The unique id as the 16 upper-case hex digits of the USB serial string.
pub fn serial_hex(id: &[u8; 8]) -> [u8; 16] {
    const DIGITS: &[u8; 16] = b"0123456789ABCDEF";
    let mut out = [0u8; 16];
    for (index, byte) in id.iter().enumerate() {
        out[2 * index] = DIGITS[usize::from(byte >> 4)];
        out[2 * index + 1] = DIGITS[usize::from(byte & 0x0f)];
    }
    out
}
