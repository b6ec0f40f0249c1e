//! IMU task: ICM-45686 on I2C0 -> one `Pod::update` per sample -> SAMPLE reports into the queue.
//!
//! The FIFO is polled about once a millisecond (997 us: not a divisor of the 2.5 ms sample period,
//! so [`SampleClock`] sees every phase) and each sample is stamped on the pod clock. Fusion runs for
//! every sample at the IMU rate (400 Hz); the pod decides when a report is due (200 Hz). A report
//! the queue cannot take is dropped and counted (`report_dropped`): USB never stalls fusion.
//!
//! Errors: a bus error (NACK, a loose wire) is counted (`note_imu_error`) and the IMU is
//! re-initialised with exponential backoff (10 ms .. 2 s), counted by `note_imu_reinit` once it
//! answers again. A FIFO overflow (the task was starved) is counted and the driver's flush restarts
//! the sample run; a bad FIFO packet means the chip lost its configuration, so it is re-initialised.

use embassy_rp::i2c::{Async, I2c};
use embassy_rp::peripherals::I2C0;
use embassy_time::{Delay, Duration, Instant, Ticker, Timer};
use pod_core::icm45686::{Error, Icm45686, ImuSample, ADDRESS_AD0_LOW, WHO_AM_I_VALUE};
use pod_core::pod::RawSample;

use crate::sample_clock::SampleClock;
use crate::shared::{with_pod, REPORTS};

/// The I2C bus the IMU is on.
pub type ImuBus = I2c<'static, I2C0, Async>;

/// FIFO poll period.
const POLL_PERIOD_US: u64 = 997;
/// Samples read per poll at most: 80 ms at 400 Hz, far more than a poll normally finds.
const FIFO_BATCH: usize = 32;
/// First wait between re-initialisation attempts; it doubles per failure.
const REINIT_BACKOFF_MIN_MS: u64 = 10;
/// Longest wait between re-initialisation attempts.
const REINIT_BACKOFF_MAX_MS: u64 = 2_000;

/// Run the IMU forever; `fusion_rate_hz` is the configured output data rate.
#[embassy_executor::task]
pub async fn imu_task(bus: ImuBus, fusion_rate_hz: u16) -> ! {
    let mut imu = Icm45686::new(bus, ADDRESS_AD0_LOW);
    let mut clock = SampleClock::new(f32::from(fusion_rate_hz));
    let mut backoff_ms = REINIT_BACKOFF_MIN_MS;
    let mut first_init = true;
    loop {
        match imu.init(&mut Delay, f32::from(fusion_rate_hz)).await {
            Ok(_config) => {
                with_pod(|pod| {
                    pod.set_imu_who_am_i(WHO_AM_I_VALUE);
                    if !first_init {
                        pod.note_imu_reinit();
                    }
                });
                first_init = false;
                backoff_ms = REINIT_BACKOFF_MIN_MS;
            }
            Err(error) => {
                let who_am_i = match error {
                    Error::BadWhoAmI { found } => found,
                    _ => 0,
                };
                with_pod(|pod| {
                    pod.note_imu_error();
                    pod.set_imu_who_am_i(who_am_i);
                });
                Timer::after_millis(backoff_ms).await;
                backoff_ms = (backoff_ms * 2).min(REINIT_BACKOFF_MAX_MS);
                continue;
            }
        }
        clock.restart();
        stream(&mut imu, &mut clock).await;
    }
}

/// Poll the FIFO and feed the pod; returns when the IMU needs re-initialising.
async fn stream(imu: &mut Icm45686<ImuBus>, clock: &mut SampleClock) {
    let mut samples = [ImuSample::default(); FIFO_BATCH];
    let mut stamps_us = [0u64; FIFO_BATCH];
    let mut ticker = Ticker::every(Duration::from_micros(POLL_PERIOD_US));
    loop {
        ticker.next().await;
        let read_start_us = Instant::now().as_micros();
        match imu.read_fifo(&mut samples).await {
            Ok(count) => {
                let read_end_us = Instant::now().as_micros();
                let stamps = &mut stamps_us[..count];
                clock.stamp(read_start_us, read_end_us, count < FIFO_BATCH, stamps);
                for (sample, &t_us) in samples[..count].iter().zip(stamps.iter()) {
                    feed(sample, t_us);
                }
            }
            Err(Error::FifoOverflow) => {
                // The driver flushed the FIFO; the configuration is intact, only the run is broken.
                with_pod(|pod| pod.note_fifo_overflow());
                clock.restart();
            }
            Err(_) => {
                // A bus error, or a bad packet: the chip lost its configuration.
                with_pod(|pod| pod.note_imu_error());
                return;
            }
        }
    }
}

/// One fusion step; queue the report if one is due, drop and count it if the queue is full.
fn feed(sample: &ImuSample, t_us: u64) {
    // The first packets after power-up carry no data yet; fusion must not see them as zero motion.
    if !(sample.acc_valid && sample.gyr_valid) {
        return;
    }
    let raw = RawSample {
        t_us,
        gyr_sensor_rps: sample.gyr_sensor_rps,
        acc_sensor_mps2: sample.acc_sensor_mps2,
        temperature_c: sample.temperature_c,
        acc_over_range: sample.acc_over_range,
        gyr_over_range: sample.gyr_over_range,
    };
    let Some(report) = with_pod(|pod| pod.update(&raw)) else {
        return;
    };
    if REPORTS.try_send(report).is_err() {
        with_pod(|pod| pod.report_dropped());
    }
}
