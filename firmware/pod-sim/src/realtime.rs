//! Real-time mode: one pod paced by CLOCK_MONOTONIC at its IMU rate, reporting over the TCP link.
//!
//! Each IMU sample has a true host time `t_host_ns = boot + k / fusion_rate` and a pod time from the
//! pod clock (which runs `--clock-ppm` fast); the loop sleeps until the next sample or the next due
//! report, whichever is first, and wakes early for host requests. If the process is late (descheduled),
//! the missed samples are generated in order with their own true times, as the IMU FIFO would hold them.
//! A REBOOT_BOOTLOADER command ends the session: the caller shows the bootloader drive and boots again.

use crate::clock::{monotonic_ns, PodClock};
use crate::faults::{Fate, FaultInjector};
use crate::feed::ImuFeed;
use crate::link::{HostRequest, Link};
use crate::rng::SimRng;
use pod_core::calib::CalibRecord;
use pod_core::icm45686::{self, ImuSample};
use pod_core::pod::{Action, Pod, PodSettings, RawSample};
use std::io::Write;
use std::path::PathBuf;

/// How long the pod keeps answering after REBOOT_BOOTLOADER before it leaves the bus (ns).
pub const REBOOT_GRACE_NS: u64 = 100_000_000;

/// How one boot of the pod ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionEnd {
    /// The host asked for the USB bootloader.
    RebootToBootloader,
}

/// What a pod session needs besides the link.
pub struct Session {
    /// Fixed settings (firmware version included).
    pub settings: PodSettings,
    /// The calibration record "in flash", or None for a blank/invalid sector.
    pub stored: Option<CalibRecord>,
    /// Where SAVE_CALIBRATION writes the record, if anywhere.
    pub flash_path: Option<PathBuf>,
    /// Pod clock rate error (ppm).
    pub clock_ppm: f64,
    /// The simulated IMU behind the firmware's driver.
    pub feed: ImuFeed,
    /// Link faults.
    pub faults: FaultInjector,
    /// Probability an IMU poll hits an I2C NACK.
    pub i2c_error_prob: f64,
    /// Random stream of the I2C faults.
    pub i2c_rng: SimRng,
    /// Drop the host this long after it connected (once per process).
    pub disconnect_after_ns: Option<u64>,
    /// `seq,t_pod_us,t_host_ns` per generated report.
    pub truth_log: Option<std::fs::File>,
}

/// Counters of one session, for the log line at its end and for tests.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct SessionStats {
    /// IMU samples generated.
    pub samples: u64,
    /// Sample reports generated.
    pub reports: u64,
    /// Reports dropped by the pod (no host or back-pressure).
    pub dropped_by_pod: u64,
    /// Reports lost on the link by fault injection.
    pub lost_on_link: u64,
    /// Reports corrupted by fault injection.
    pub corrupted: u64,
}

impl Session {
    /// Runs the pod until the host reboots it into the bootloader.
    pub fn run(
        &mut self,
        link: &mut Link,
        disconnect_done: &mut bool,
    ) -> std::io::Result<SessionEnd> {
        let clock = PodClock::new(monotonic_ns(), self.clock_ppm);
        // A new boot restarts the pod clock, not the IMU's: chip time = where it was + time since boot.
        let chip_t0_us = self.feed.chip_time_us();
        let mut pod = Pod::new(self.settings, self.stored);
        if self.stored.is_none() {
            pod.note_stored_record_invalid();
        }
        pod.set_imu_who_am_i(self.feed.who_am_i().unwrap_or(0));
        let period_ns = 1_000_000_000 / u64::from(self.settings.fusion_rate_hz.max(1));
        let mut stats = SessionStats::default();
        let mut next_sample_ns = clock.boot_ns();
        let mut reboot_at_ns: Option<u64> = None;
        loop {
            let deadline_ns = [link.next_due_ns(), reboot_at_ns]
                .into_iter()
                .flatten()
                .fold(next_sample_ns, u64::min);
            link.wait_until(deadline_ns);
            let now_ns = monotonic_ns();
            for request in link.service(now_ns) {
                let now_us = clock.pod_us(now_ns);
                match request {
                    HostRequest::GetFeature(report_id) => {
                        if let Some(report) = pod.feature_report(report_id, now_us) {
                            link.send_feature(&report);
                        }
                    }
                    HostRequest::SetFeature(report) => match pod.handle_command(&report, now_us) {
                        Action::None | Action::Identify { .. } => {}
                        Action::SaveCalibration(record) => {
                            let ok = self.save(&record);
                            pod.note_save_done(ok);
                        }
                        // Like the firmware, leave the host a moment to read the COMMAND_RESULT.
                        Action::RebootToBootloader => reboot_at_ns = Some(now_ns + REBOOT_GRACE_NS),
                    },
                }
            }
            if reboot_at_ns.is_some_and(|at| now_ns >= at) {
                link.disconnect();
                eprintln!("pod-sim: rebooting into the bootloader after {stats:?}");
                return Ok(SessionEnd::RebootToBootloader);
            }
            pod.set_host_connected(link.has_host());
            while next_sample_ns <= now_ns {
                self.step(
                    &mut pod,
                    &clock,
                    chip_t0_us,
                    next_sample_ns,
                    link,
                    &mut stats,
                )?;
                next_sample_ns += period_ns;
            }
            link.flush_due(monotonic_ns());
            if let (Some(after_ns), Some(since_ns), false) = (
                self.disconnect_after_ns,
                link.connected_ns(),
                *disconnect_done,
            ) {
                if now_ns >= since_ns + after_ns {
                    link.disconnect();
                    *disconnect_done = true;
                }
            }
        }
    }

    fn step(
        &mut self,
        pod: &mut Pod,
        clock: &PodClock,
        chip_t0_us: u64,
        t_host_ns: u64,
        link: &mut Link,
        stats: &mut SessionStats,
    ) -> std::io::Result<()> {
        let t_chip_us = chip_t0_us + (t_host_ns - clock.boot_ns()) / 1000;
        let period_us = self.feed.period_us();
        if self.i2c_rng.chance(self.i2c_error_prob) {
            self.feed.fail_next_transfer();
        }
        let samples: Vec<ImuSample> = match self.feed.poll(t_chip_us) {
            Ok(samples) => samples.to_vec(),
            Err(e) => {
                // As the firmware: count it, flag it, re-initialise the chip, carry on.
                if matches!(e, icm45686::Error::FifoOverflow) {
                    pod.note_fifo_overflow();
                } else {
                    pod.note_imu_error();
                }
                if self.feed.reinit().is_ok() {
                    pod.note_imu_reinit();
                }
                return Ok(());
            }
        };
        let n = samples.len();
        for (i, s) in samples.iter().enumerate() {
            // Oldest first, one ODR period apart, the newest taken at this tick.
            let age_ns = ((n - 1 - i) as f64 * period_us * 1000.0) as u64;
            let t_sample_ns = t_host_ns - age_ns;
            let raw = RawSample {
                t_us: clock.pod_us(t_sample_ns),
                gyr_sensor_rps: s.gyr_sensor_rps,
                acc_sensor_mps2: s.acc_sensor_mps2,
                temperature_c: s.temperature_c,
                acc_over_range: s.acc_over_range,
                gyr_over_range: s.gyr_over_range,
            };
            stats.samples += 1;
            if let Some(report) = pod.update(&raw) {
                self.emit(pod, report, t_sample_ns, link, stats)?;
            }
        }
        Ok(())
    }

    fn emit(
        &mut self,
        pod: &mut Pod,
        mut report: [u8; 64],
        t_sample_ns: u64,
        link: &mut Link,
        stats: &mut SessionStats,
    ) -> std::io::Result<()> {
        stats.reports += 1;
        if let Some(log) = self.truth_log.as_mut() {
            let seq = u32::from_le_bytes([report[4], report[5], report[6], report[7]]);
            let mut t = [0u8; 8];
            t.copy_from_slice(&report[8..16]);
            // One write per line, so a killed simulator leaves a complete log up to its last report.
            log.write_all(format!("{seq},{},{t_sample_ns}\n", u64::from_le_bytes(t)).as_bytes())?;
        }
        if !link.can_take_report() {
            pod.report_dropped();
            stats.dropped_by_pod += 1;
            return Ok(());
        }
        match self.faults.apply(&mut report) {
            Fate::Lost => stats.lost_on_link += 1,
            Fate::Sent {
                delay_ns,
                corrupted,
            } => {
                stats.corrupted += corrupted as u64;
                link.enqueue_report(t_sample_ns + delay_ns, report);
            }
        }
        Ok(())
    }

    /// Writes the record to the simulated flash; false when the flash file cannot be written.
    fn save(&mut self, record: &CalibRecord) -> bool {
        // The next boot (after a bootloader round trip) reads what was saved, as from flash.
        self.stored = Some(*record);
        match &self.flash_path {
            Some(path) => match std::fs::write(path, record.to_bytes()) {
                Ok(()) => true,
                Err(e) => {
                    eprintln!("pod-sim: cannot write flash file {}: {e}", path.display());
                    false
                }
            },
            None => true,
        }
    }
}
