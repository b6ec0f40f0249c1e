//! USB: the vendor-defined HID interface of PROTOCOL.md ("USB identity").
//!
//! - `usb_task` runs the device: enumeration, and the control requests GET_REPORT (INFO,
//!   COMMAND_RESULT) and SET_REPORT (COMMAND), answered by the pod.
//! - `hid_writer_task` drains the SAMPLE queue into the interrupt IN endpoint (1 ms polling).
//!
//! The Sensor usage page (0x20) would be grabbed by Linux's hid-sensor-hub, hence the vendor page.

use embassy_rp::peripherals::USB;
use embassy_rp::usb::Driver;
use embassy_time::Instant;
use embassy_usb::class::hid::{self, HidWriter, ReportId, RequestHandler};
use embassy_usb::control::OutResponse;
use embassy_usb::{Builder, Handler, UsbDevice};
use pod_core::pod::Action;
use pod_core::protocol::ReportId as PodReportId;
use static_cell::StaticCell;

use crate::shared::{self, Report, REBOOT_REQUEST, REPORTS, SAVE_REQUESTS};

/// pid.codes vendor id.
pub const USB_VID: u16 = 0x1209;
/// pid.codes test product id, until a real one is assigned.
pub const USB_PID: u16 = 0x000A;
/// Bytes of every report, report id included.
const REPORT_BYTES: usize = 64;
/// Host polling interval of the IN endpoint.
const POLL_MS: u8 = 1;

/// HID report descriptor: vendor page 0xFF00, usage 1; input report 1 and feature reports 2, 3, 4,
/// each 63 data bytes after its report id.
#[rustfmt::skip]
pub const REPORT_DESCRIPTOR: [u8; 41] = [
    0x06, 0x00, 0xFF, // Usage Page (Vendor Defined 0xFF00)
    0x09, 0x01,       // Usage (0x01)
    0xA1, 0x01,       // Collection (Application)
    0x15, 0x00,       //   Logical Minimum (0)
    0x26, 0xFF, 0x00, //   Logical Maximum (255)
    0x75, 0x08,       //   Report Size (8)
    0x95, 0x3F,       //   Report Count (63)
    0x85, 0x01,       //   Report ID (1: SAMPLE)
    0x09, 0x01,       //   Usage (0x01)
    0x81, 0x02,       //   Input (Data, Var, Abs)
    0x85, 0x02,       //   Report ID (2: INFO)
    0x09, 0x02,       //   Usage (0x02)
    0xB1, 0x02,       //   Feature (Data, Var, Abs)
    0x85, 0x03,       //   Report ID (3: COMMAND)
    0x09, 0x03,       //   Usage (0x03)
    0xB1, 0x02,       //   Feature (Data, Var, Abs)
    0x85, 0x04,       //   Report ID (4: COMMAND_RESULT)
    0x09, 0x04,       //   Usage (0x04)
    0xB1, 0x02,       //   Feature (Data, Var, Abs)
    0xC0,             // End Collection
];

/// The USB device type of this firmware.
pub type PodUsbDevice = UsbDevice<'static, Driver<'static, USB>>;
/// The IN endpoint writer.
pub type SampleWriter = HidWriter<'static, Driver<'static, USB>, REPORT_BYTES>;

/// Answers the HID control requests with the pod.
struct PodRequestHandler;

impl RequestHandler for PodRequestHandler {
    fn get_report(&mut self, id: ReportId, buf: &mut [u8]) -> Option<usize> {
        let ReportId::Feature(report_id) = id else {
            return None;
        };
        let now_us = Instant::now().as_micros();
        let report = shared::with_pod(|pod| pod.feature_report(report_id, now_us))?;
        buf.get_mut(..REPORT_BYTES)?.copy_from_slice(&report);
        Some(REPORT_BYTES)
    }

    fn set_report(&mut self, id: ReportId, data: &[u8]) -> OutResponse {
        if id != ReportId::Feature(PodReportId::Command as u8) {
            return OutResponse::Rejected;
        }
        // Hosts send the report id as the first byte; accept the 63 data bytes alone as well.
        let mut report = [0u8; REPORT_BYTES];
        match data.len() {
            REPORT_BYTES => report.copy_from_slice(data),
            len if len == REPORT_BYTES - 1 => {
                report[0] = PodReportId::Command as u8;
                report[1..].copy_from_slice(data);
            }
            _ => return OutResponse::Rejected,
        }
        let now_us = Instant::now().as_micros();
        match shared::with_pod(|pod| pod.handle_command(&report, now_us)) {
            Action::None | Action::Identify { .. } => {}
            Action::SaveCalibration(record) => {
                // The pod refuses a second save while one is in flight (BUSY), so the one-slot queue
                // is free here; should it not be, the save fails visibly instead of staying PENDING.
                if SAVE_REQUESTS.try_send(record).is_err() {
                    shared::with_pod(|pod| pod.note_save_done(false));
                }
            }
            // Reset only after this control transfer's status stage, so the host sees the command land.
            Action::RebootToBootloader => REBOOT_REQUEST.signal(()),
        }
        OutResponse::Accepted
    }
}

/// Tracks whether the host has configured the device, for the NO_HOST LED code.
struct DeviceStateHandler;

impl Handler for DeviceStateHandler {
    fn reset(&mut self) {
        shared::set_usb_configured(false);
    }

    fn configured(&mut self, configured: bool) {
        shared::set_usb_configured(configured);
    }

    fn suspended(&mut self, suspended: bool) {
        if suspended {
            shared::set_usb_configured(false);
        }
    }
}

/// Build the USB device with its HID interface; `serial` is the 16 hex digits of the unique id.
pub fn build(driver: Driver<'static, USB>, serial: &'static str) -> (PodUsbDevice, SampleWriter) {
    let mut config = embassy_usb::Config::new(USB_VID, USB_PID);
    config.manufacturer = Some("sipose");
    config.product = Some("sipose pod");
    config.serial_number = Some(serial);
    config.max_power = 100;
    config.max_packet_size_0 = 64;
    // A single-interface device: no interface association descriptor.
    config.device_class = 0x00;
    config.device_sub_class = 0x00;
    config.device_protocol = 0x00;
    config.composite_with_iads = false;

    static CONFIG_DESCRIPTOR: StaticCell<[u8; 128]> = StaticCell::new();
    static BOS_DESCRIPTOR: StaticCell<[u8; 32]> = StaticCell::new();
    static MSOS_DESCRIPTOR: StaticCell<[u8; 0]> = StaticCell::new();
    // Holds a whole 64-byte feature report plus the setup packet's worth of slack.
    static CONTROL_BUF: StaticCell<[u8; 128]> = StaticCell::new();
    static HID_STATE: StaticCell<hid::State<'static>> = StaticCell::new();
    static REQUEST_HANDLER: StaticCell<PodRequestHandler> = StaticCell::new();
    static DEVICE_HANDLER: StaticCell<DeviceStateHandler> = StaticCell::new();

    let mut builder = Builder::new(
        driver,
        config,
        CONFIG_DESCRIPTOR.init([0; 128]),
        BOS_DESCRIPTOR.init([0; 32]),
        MSOS_DESCRIPTOR.init([]),
        CONTROL_BUF.init([0; 128]),
    );
    builder.handler(DEVICE_HANDLER.init(DeviceStateHandler));

    let hid_config = hid::Config {
        report_descriptor: &REPORT_DESCRIPTOR,
        request_handler: Some(REQUEST_HANDLER.init(PodRequestHandler)),
        poll_ms: POLL_MS,
        max_packet_size: REPORT_BYTES as u16,
        hid_subclass: hid::HidSubclass::No,
        hid_boot_protocol: hid::HidBootProtocol::None,
    };
    let writer = HidWriter::new(&mut builder, HID_STATE.init(hid::State::new()), hid_config);
    (builder.build(), writer)
}

/// Run the USB device stack forever.
#[embassy_executor::task]
pub async fn usb_task(mut device: PodUsbDevice) -> ! {
    device.run().await
}

/// Send queued SAMPLE reports to the host, one per IN transfer.
#[embassy_executor::task]
pub async fn hid_writer_task(mut writer: SampleWriter) -> ! {
    loop {
        writer.ready().await;
        let report: Report = REPORTS.receive().await;
        // An error means the endpoint went away (reset, unplug): that report is lost on the link,
        // which the host sees as a seq gap, and we wait for the endpoint to come back.
        let _ = writer.write(&report).await;
    }
}
