//! The state tasks share, declared up front: the pod, the report queue, the flash and reboot requests.
//!
//! Every task runs on the one thread-mode executor, and the USB request handler is called from the
//! USB task's future, not from an interrupt. So the pod is guarded by a `ThreadModeRawMutex`: it
//! never masks interrupts, even while a VQF step runs (about a millisecond of soft float on the
//! RP2040's Cortex-M0+), and it panics if anything ever touches the pod from an interrupt.

use core::cell::RefCell;

use embassy_sync::blocking_mutex::raw::{CriticalSectionRawMutex, ThreadModeRawMutex};
use embassy_sync::blocking_mutex::Mutex;
use embassy_sync::channel::Channel;
use embassy_sync::signal::Signal;
use pod_core::calib::CalibRecord;
use pod_core::pod::Pod;
use portable_atomic::{AtomicBool, Ordering};

/// One 64-byte report as it goes on the wire.
pub type Report = [u8; 64];

/// SAMPLE reports waiting for the IN endpoint: 8 reports = 40 ms at 200 Hz. When the host stops
/// polling (suspend, a busy hub) the queue fills and the IMU task drops and counts instead of waiting.
pub const REPORT_QUEUE_DEPTH: usize = 8;

/// SAMPLE reports from the IMU task to the HID writer task.
pub static REPORTS: Channel<CriticalSectionRawMutex, Report, REPORT_QUEUE_DEPTH> = Channel::new();

/// The calibration record to write to flash (SAVE_CALIBRATION). One slot: the pod answers BUSY to
/// a save while the previous write has not been reported with `Pod::note_save_done`.
pub static SAVE_REQUESTS: Channel<CriticalSectionRawMutex, CalibRecord, 1> = Channel::new();

/// Set by the USB request handler when the host asked for the ROM bootloader.
pub static REBOOT_REQUEST: Signal<CriticalSectionRawMutex, ()> = Signal::new();

/// Whether the host has configured the USB device (the LED shows NO_HOST otherwise).
pub static USB_CONFIGURED: AtomicBool = AtomicBool::new(false);

static POD: Mutex<ThreadModeRawMutex, RefCell<Option<Pod>>> = Mutex::new(RefCell::new(None));

/// Install the pod; `main` does this once, before it spawns any task.
pub fn install_pod(pod: Pod) {
    POD.lock(|cell| *cell.borrow_mut() = Some(pod));
}

/// Run `f` on the pod. Keep `f` short and free of awaits (it cannot await anyway).
pub fn with_pod<R>(f: impl FnOnce(&mut Pod) -> R) -> R {
    POD.lock(|cell| {
        let mut pod = cell.borrow_mut();
        f(pod
            .as_mut()
            .expect("main installs the pod before spawning tasks"))
    })
}

/// Whether the host has configured the USB device.
pub fn usb_configured() -> bool {
    USB_CONFIGURED.load(Ordering::Relaxed)
}

/// Record the host's USB configuration state.
pub fn set_usb_configured(configured: bool) {
    USB_CONFIGURED.store(configured, Ordering::Relaxed);
}
