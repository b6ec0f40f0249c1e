//! sipose IMU pod firmware (embassy): RP2350 (Pico 2, feature `rp2350`) and RP2040 (Pico, `rp2040`).
//!
//! All pod logic (fusion, reports, commands, status) is `pod_core::pod::Pod`; this crate wires it to
//! the chip. Build with `firmware/build.sh`, which also writes the UF2 images.
//!
//! # Wiring (same on both boards)
//!
//! | GPIO | function |
//! |---|---|
//! | GP4 | I2C0 SDA to the ICM-45686 (400 kHz, 4.7 kOhm pull-ups on the IMU board) |
//! | GP5 | I2C0 SCL |
//! | GP6 | ICM-45686 INT1 (wired, reserved: the FIFO is polled on a timer, timestamps come from the FIFO) |
//! | GP25 | board LED: status codes of PROTOCOL.md |
//! | USB | the host link: vendor HID, VID 0x1209 PID 0x000A, serial = chip unique id |
//!
//! The ICM-45686 answers at I2C address 0x68 (AP_AD0 low).
//!
//! # Flash layout (both boards, first 2 MiB)
//!
//! | range | what |
//! |---|---|
//! | 0x10000000..0x10000100 | RP2040 only: boot2 (W25Q080) |
//! | 0x10000000..0x101FF000 | the image (RP2350: vector table, then the IMAGE_DEF block) |
//! | 0x101FF000..0x10200000 | calibration record (one 4 KiB sector, kept across updates) |
//!
//! # Tasks (one job each; shared state is in [`shared`])
//!
//! - `imu_task`: I2C0 + ICM-45686 FIFO at 400 Hz, one `Pod::update` per sample, SAMPLE reports
//!   into a bounded queue with `try_send`, dropped and counted when full; re-initialises the IMU
//!   after bus errors.
//! - `usb_task` / `hid_writer_task`: the USB device and its IN endpoint.
//! - `flash_task`: writes calibration records.
//! - `led_task`: the status LED.
//! - `reboot_task`: enters the ROM USB bootloader on command.

#![no_std]
#![no_main]
#![warn(missing_docs)]

#[cfg(all(feature = "rp2350", feature = "rp2040"))]
compile_error!("enable exactly one of the features `rp2350` and `rp2040`");

mod calib_store;
mod chip;
mod imu_task;
mod led_task;
mod sample_clock;
mod shared;
mod usb_task;
mod version;

use core::panic::PanicInfo;

use embassy_executor::Spawner;
use embassy_rp::gpio::{Level, Output};
use embassy_rp::i2c::{self, I2c};
use embassy_rp::peripherals::{I2C0, USB};
use embassy_rp::{bind_interrupts, usb};
use embassy_time::Timer;
use pod_core::pod::{Pod, PodSettings};
use static_cell::StaticCell;

bind_interrupts!(struct Irqs {
    USBCTRL_IRQ => usb::InterruptHandler<USB>;
    I2C0_IRQ => i2c::InterruptHandler<I2C0>;
});

/// I2C clock for the IMU: 400 kHz carries a 400 Hz FIFO stream with room to spare and tolerates
/// the weak pull-ups of breakout boards, where 1 MHz (Fm+) does not.
const I2C_FREQUENCY_HZ: u32 = 400_000;

/// Time for the host to finish the REBOOT_BOOTLOADER control transfer before the pod resets.
const REBOOT_DELAY_MS: u64 = 50;

/// Reset into the ROM bootloader once the USB handler asks for it.
#[embassy_executor::task]
async fn reboot_task() -> ! {
    shared::REBOOT_REQUEST.wait().await;
    Timer::after_millis(REBOOT_DELAY_MS).await;
    chip::reboot_to_bootloader()
}

#[embassy_executor::main]
async fn main(spawner: Spawner) {
    let p = embassy_rp::init(Default::default());
    // Lit from the first instant: the BOOT code is "solid".
    let led = Output::new(p.PIN_25, Level::High);

    let mut flash = chip::PodFlash::new_blocking(p.FLASH);
    let unique_id = chip::unique_id(&mut flash);
    let stored = calib_store::read_stored(&mut flash);

    let settings = PodSettings {
        hardware: chip::HARDWARE,
        fw_version: version::FW_VERSION,
        serial: unique_id,
        ..PodSettings::default()
    };
    let fusion_rate_hz = settings.fusion_rate_hz;
    let mut pod = Pod::new(settings, stored);
    if stored.is_none() {
        pod.note_stored_record_invalid();
    }
    shared::install_pod(pod);

    static SERIAL: StaticCell<[u8; 16]> = StaticCell::new();
    let serial_digits = SERIAL.init(chip::serial_hex(&unique_id));
    let serial = core::str::from_utf8(serial_digits).expect("hex digits are ASCII");
    let (device, writer) = usb_task::build(usb::Driver::new(p.USB, Irqs), serial);

    let mut i2c_config = i2c::Config::default();
    i2c_config.frequency = I2C_FREQUENCY_HZ;
    let bus = I2c::new_async(p.I2C0, p.PIN_5, p.PIN_4, Irqs, i2c_config);

    spawner.spawn(usb_task::usb_task(device).expect("spawned once"));
    spawner.spawn(usb_task::hid_writer_task(writer).expect("spawned once"));
    spawner.spawn(calib_store::flash_task(flash).expect("spawned once"));
    spawner.spawn(led_task::led_task(led).expect("spawned once"));
    spawner.spawn(reboot_task().expect("spawned once"));
    spawner.spawn(imu_task::imu_task(bus, fusion_rate_hz).expect("spawned once"));
}

/// A pod in the field should come back rather than hang: reset (the host sees it re-enumerate and
/// counts the gap). There is no probe to print to.
#[panic_handler]
fn panic(_info: &PanicInfo) -> ! {
    cortex_m::peripheral::SCB::sys_reset()
}
