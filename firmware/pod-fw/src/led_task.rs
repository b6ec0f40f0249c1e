//! Status LED: shows the pod's LED code (PROTOCOL.md) on the board LED (GP25 on Pico and Pico 2).
//!
//! The pod decides the code; the firmware adds the one thing only it knows: until the host has
//! configured USB, a healthy pod shows NO_HOST instead of OK.

use embassy_rp::gpio::Output;
use embassy_time::{Duration, Instant, Ticker};
use pod_core::protocol::LedCode;

use crate::shared::{usb_configured, with_pod};

/// LED refresh period; the fastest pattern (IMU_ERROR, 8 Hz) has 62 ms phases.
const LED_TICK_MS: u64 = 10;

/// The code to show: the pod's, with OK turned into NO_HOST while USB is not configured.
fn shown_code(pod_code: LedCode, usb_configured: bool) -> LedCode {
    match pod_code {
        LedCode::Ok if !usb_configured => LedCode::NoHost,
        code => code,
    }
}

/// Drive the LED forever.
#[embassy_executor::task]
pub async fn led_task(mut led: Output<'static>) -> ! {
    let mut ticker = Ticker::every(Duration::from_millis(LED_TICK_MS));
    loop {
        let now_us = Instant::now().as_micros();
        let code = shown_code(with_pod(|pod| pod.led_code(now_us)), usb_configured());
        if code.led_on(now_us) {
            led.set_high();
        } else {
            led.set_low();
        }
        ticker.next().await;
    }
}
