//! One pod: the per-sample pipeline (calibration correction -> VQF fusion with the measured timestep
//! -> decimation by time to the report rate -> SAMPLE report with flags and counters), the COMMAND
//! handling with its COMMAND_RESULT, the INFO report and the LED status. No I/O: the firmware and the
//! simulator feed samples and commands in and send out what comes back.

use crate::calib::{self, CalibRecord, FLAG_ACCEL_VALID, FLAG_GYRO_BIAS_VALID};
use crate::fusion::{Fusion, FusionSettings};
pub use crate::protocol::Hardware;
use crate::protocol::{
    self, calib_flags, BodyLocation, Command, CommandReport, CommandResultReport, CommandStatus,
    DecodeError, InfoReport, LedCode, ReportId, SampleFlags, SampleReport, REBOOT_MAGIC,
};
use crate::rate::{RateEstimator, RateSettings};
use crate::rest::{self, CalibAverager, CalibKind, CalibProgress, RestDetector, RestSettings};

/// Report rates SET_RATE accepts, Hz.
pub const ALLOWED_REPORT_RATES_HZ: [u16; 4] = [25, 50, 100, 200];
/// Calibration durations CALIBRATE_GYRO / CALIBRATE_ACCEL accept, ms.
pub const CALIB_DURATION_MS: core::ops::RangeInclusive<u16> = 500..=10_000;
/// An accelerometer calibration pose must have one axis within this angle of vertical, deg.
pub const ACCEL_CALIB_MAX_TILT_DEG: f32 = 10.0;

/// Fixed settings of a pod build.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PodSettings {
    /// Configured IMU output data rate, Hz.
    pub fusion_rate_hz: u16,
    /// Report rate at boot (unless a stored record says otherwise), Hz.
    pub report_rate_hz: u16,
    /// What the pod runs on.
    pub hardware: Hardware,
    /// Firmware version major, minor, patch.
    pub fw_version: [u8; 3],
    /// Chip unique id, big-endian.
    pub serial: [u8; 8],
}

impl Default for PodSettings {
    fn default() -> Self {
        PodSettings {
            fusion_rate_hz: 400,
            report_rate_hz: 200,
            hardware: Hardware::Simulator,
            fw_version: [0, 1, 0],
            serial: [0; 8],
        }
    }
}

/// One raw IMU sample in SI units, sensor frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RawSample {
    /// Pod clock at the moment the IMU sampled, microseconds since boot.
    pub t_us: u64,
    /// Angular rate, rad/s.
    pub gyr_sensor_rps: [f32; 3],
    /// Specific force (gravity included), m/s^2.
    pub acc_sensor_mps2: [f32; 3],
    /// Die temperature, degC.
    pub temperature_c: f32,
    /// An accelerometer axis is at full scale.
    pub acc_over_range: bool,
    /// A gyro axis is at full scale.
    pub gyr_over_range: bool,
}

/// Something the firmware must do after a command, beyond answering it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Nothing.
    None,
    /// Write this record to the calibration flash sector, then report the outcome with
    /// [`Pod::note_save_done`]: the COMMAND_RESULT stays PENDING until then.
    SaveCalibration(calib::CalibRecord),
    /// Reset into the ROM USB bootloader (after the COMMAND_RESULT has been read, if possible).
    RebootToBootloader,
    /// Start (or stop, with 0) the identify blink.
    Identify {
        /// How long to blink, ms.
        duration_ms: u16,
    },
}

/// Counters reported in INFO.
#[derive(Debug, Clone, Copy, Default)]
struct Counters {
    usb_dropped: u32,
    i2c_errors: u32,
    imu_reinits: u16,
    fifo_overflows: u16,
}

/// The state of one pod.
pub struct Pod {
    settings: PodSettings,
    record: CalibRecord,
    loaded_from_flash: bool,
    stored_record_invalid: bool,
    report_rate_hz: u16,

    fusion: Fusion,
    rate: RateEstimator,
    rest: RestDetector,
    last_t_us: Option<u64>,
    next_report_us: u64,
    temperature_c: f32,

    seq: u32,
    dropped_count: u16,
    counters: Counters,
    imu_who_am_i: u8,
    // Flags raised since the last generated report.
    pending_flags: SampleFlags,
    imu_error_active: bool,
    time_synced: bool,
    identify_until_us: u64,
    rebooting: bool,
    host_connected: bool,

    calibration: Option<(CalibAverager, u8)>,
    // The token of the SAVE_CALIBRATION whose flash write has not been reported yet.
    save_in_flight: Option<u8>,
    last_result: Option<CommandResultReport>,
}

impl Pod {
    /// A pod at boot; `stored` is the validated record read from flash, `None` if blank or invalid.
    pub fn new(settings: PodSettings, stored: Option<CalibRecord>) -> Self {
        let record = stored.unwrap_or(CalibRecord {
            report_rate_hz: settings.report_rate_hz,
            ..CalibRecord::default()
        });
        let report_rate_hz = if ALLOWED_REPORT_RATES_HZ.contains(&record.report_rate_hz) {
            record.report_rate_hz
        } else {
            settings.report_rate_hz
        };
        let fusion_rate_hz = f32::from(settings.fusion_rate_hz.max(1));
        Pod {
            settings,
            record,
            loaded_from_flash: stored.is_some(),
            stored_record_invalid: false,
            report_rate_hz,
            fusion: Fusion::new(FusionSettings {
                rate_hz: fusion_rate_hz,
                ..FusionSettings::default()
            }),
            rate: RateEstimator::new(RateSettings::for_nominal(fusion_rate_hz)),
            rest: RestDetector::new(RestSettings::default()),
            last_t_us: None,
            next_report_us: 0,
            temperature_c: 0.0,
            seq: 0,
            dropped_count: 0,
            counters: Counters::default(),
            imu_who_am_i: 0,
            pending_flags: SampleFlags::empty(),
            imu_error_active: false,
            time_synced: false,
            identify_until_us: 0,
            rebooting: false,
            host_connected: true,
            calibration: None,
            save_in_flight: None,
            last_result: None,
        }
    }

    /// The stored record was blank or torn (INFO calib_flags bit3).
    pub fn note_stored_record_invalid(&mut self) {
        self.stored_record_invalid = true;
    }

    /// Whether the USB host has configured the device (NO_HOST LED code when not); true by default.
    pub fn set_host_connected(&mut self, connected: bool) {
        self.host_connected = connected;
    }

    /// The calibration record the pod would save now.
    pub fn calibration_record(&self) -> CalibRecord {
        CalibRecord {
            report_rate_hz: self.report_rate_hz,
            ..self.record
        }
    }

    fn gyro_calibrated(&self) -> bool {
        self.record.flags & FLAG_GYRO_BIAS_VALID != 0
    }

    /// One fusion step; returns a SAMPLE report when one is due.
    pub fn update(&mut self, sample: &RawSample) -> Option<[u8; 64]> {
        self.imu_error_active = false;
        self.temperature_c = sample.temperature_c;
        let gyr_rps = if self.gyro_calibrated() {
            sub3(sample.gyr_sensor_rps, self.record.gyro_bias_rps)
        } else {
            sample.gyr_sensor_rps
        };
        let acc_mps2 = if self.record.flags & FLAG_ACCEL_VALID != 0 {
            let a = sub3(sample.acc_sensor_mps2, self.record.acc_bias_mps2);
            [
                a[0] * self.record.acc_scale[0],
                a[1] * self.record.acc_scale[1],
                a[2] * self.record.acc_scale[2],
            ]
        } else {
            sample.acc_sensor_mps2
        };

        let dt_s = self.timestep_s(sample.t_us);
        if let Some(mhz) = self.rate.measured_mhz() {
            self.fusion.set_measured_rate_hz(mhz as f32 / 1000.0);
        }
        self.fusion.update(gyr_rps, acc_mps2, dt_s);
        self.rest
            .update(sample.gyr_sensor_rps, sample.acc_sensor_mps2, dt_s);
        self.step_calibration(sample);

        if sample.acc_over_range {
            self.pending_flags.insert(SampleFlags::ACC_OVER_RANGE);
        }
        if sample.gyr_over_range {
            self.pending_flags.insert(SampleFlags::GYR_OVER_RANGE);
        }
        if !self.report_due(sample.t_us) {
            return None;
        }
        let report = self.sample_report(sample.t_us, gyr_rps);
        self.seq = self.seq.wrapping_add(1);
        self.pending_flags = SampleFlags::empty();
        Some(report.encode())
    }

    /// The measured timestep to this sample: the real time since the previous one, smoothed by the
    /// measured rate when the samples are consecutive (per-sample stamps carry read-out jitter).
    fn timestep_s(&mut self, t_us: u64) -> f32 {
        let nominal_us = 1e6 / f32::from(self.settings.fusion_rate_hz.max(1));
        let periods = self.rate.add_sample(t_us);
        let dt_us = match self.last_t_us {
            Some(prev) if t_us > prev => {
                let raw_us = (t_us - prev) as f32;
                if periods == 1 && self.rate.measured_mhz().is_some() {
                    self.rate.period_us()
                } else {
                    raw_us.clamp(0.25 * nominal_us, 40.0 * nominal_us)
                }
            }
            _ => nominal_us,
        };
        self.last_t_us = Some(t_us);
        dt_us * 1e-6
    }

    fn report_due(&mut self, t_us: u64) -> bool {
        let period_us = 1_000_000 / u64::from(self.report_rate_hz.max(1));
        // Half a fusion period of slack so jittery stamps still pick every n-th sample.
        let slack_us = 500_000 / u64::from(self.settings.fusion_rate_hz.max(1));
        if t_us + slack_us < self.next_report_us {
            return false;
        }
        self.next_report_us = if self.next_report_us == 0 || t_us > self.next_report_us + period_us
        {
            t_us + period_us
        } else {
            self.next_report_us + period_us
        };
        true
    }

    fn sample_report(&self, t_pod_us: u64, gyr_rps: [f32; 3]) -> SampleReport {
        let (bias_est, _) = self.fusion.bias_estimate();
        let mut flags = self.pending_flags;
        flags.set(SampleFlags::AT_REST, self.rest.at_rest());
        flags.set(SampleFlags::GYRO_CALIBRATED, self.gyro_calibrated());
        flags.set(SampleFlags::TIME_SYNCED, self.time_synced);
        flags.set(SampleFlags::IDENTIFYING, t_pod_us < self.identify_until_us);
        flags.set(SampleFlags::BIAS_CONVERGED, self.fusion.bias_converged());
        SampleReport {
            flags,
            seq: self.seq,
            t_pod_us,
            quat_world_from_sensor: self.fusion.quat_world_from_sensor(),
            acc_world_mps2: self.fusion.acc_world_mps2(),
            gyr_sensor_rps: sub3(gyr_rps, bias_est),
            temperature_cdeg: temperature_cdeg(self.temperature_c),
            dropped_count: self.dropped_count,
            body_location: self.record.body_location,
        }
    }

    fn step_calibration(&mut self, sample: &RawSample) {
        let Some((averager, token)) = self.calibration.as_mut() else {
            return;
        };
        let (kind, token) = (averager.kind, *token);
        let value = match kind {
            CalibKind::Gyro => sample.gyr_sensor_rps,
            CalibKind::Accel => sub3(sample.acc_sensor_mps2, self.record.acc_bias_mps2),
        };
        let command = match kind {
            CalibKind::Gyro => Command::CalibrateGyro,
            CalibKind::Accel => Command::CalibrateAccel,
        };
        let progress = averager.update(sample.t_us, value, self.rest.is_still());
        let result = match progress {
            CalibProgress::Running => return,
            CalibProgress::Moved => {
                self.result(command as u8, token, CommandStatus::NotAtRest, sample.t_us)
            }
            CalibProgress::Done(mean) => match kind {
                CalibKind::Gyro => {
                    self.record.gyro_bias_rps = mean;
                    self.record.flags |= FLAG_GYRO_BIAS_VALID;
                    // The bias is now subtracted upstream: VQF's estimate restarts near zero.
                    self.fusion.set_bias_estimate([0.0; 3], None);
                    self.result(command as u8, token, CommandStatus::Ok, sample.t_us)
                        .with_f32x3(mean)
                }
                CalibKind::Accel => match rest::accel_scale_from_pose(
                    mean,
                    self.record.acc_scale,
                    ACCEL_CALIB_MAX_TILT_DEG,
                ) {
                    Some(scale) => {
                        self.record.acc_scale = scale;
                        self.record.flags |= FLAG_ACCEL_VALID;
                        self.result(command as u8, token, CommandStatus::Ok, sample.t_us)
                            .with_f32x3(scale)
                    }
                    None => self.result(
                        command as u8,
                        token,
                        CommandStatus::BadArgument,
                        sample.t_us,
                    ),
                },
            },
        };
        self.calibration = None;
        self.last_result = Some(result);
    }

    fn result(
        &self,
        command: u8,
        token: u8,
        status: CommandStatus,
        now_us: u64,
    ) -> CommandResultReport {
        CommandResultReport::new(command, token, status, now_us)
    }

    /// The transport could not take the last report: count it.
    pub fn report_dropped(&mut self) {
        self.dropped_count = self.dropped_count.wrapping_add(1);
        self.counters.usb_dropped = self.counters.usb_dropped.wrapping_add(1);
        self.pending_flags.insert(SampleFlags::SAMPLES_DROPPED);
    }

    /// The IMU driver hit a bus error or a bad WHO_AM_I.
    pub fn note_imu_error(&mut self) {
        self.counters.i2c_errors = self.counters.i2c_errors.wrapping_add(1);
        self.pending_flags.insert(SampleFlags::IMU_ERROR);
        self.imu_error_active = true;
    }

    /// The IMU was re-initialised.
    pub fn note_imu_reinit(&mut self) {
        self.counters.imu_reinits = self.counters.imu_reinits.wrapping_add(1);
    }

    /// The IMU FIFO overflowed (samples were lost inside the IMU).
    pub fn note_fifo_overflow(&mut self) {
        self.counters.fifo_overflows = self.counters.fifo_overflows.wrapping_add(1);
        self.pending_flags.insert(SampleFlags::IMU_ERROR);
    }

    /// The IMU's WHO_AM_I (0 when none answers).
    pub fn set_imu_who_am_i(&mut self, v: u8) {
        self.imu_who_am_i = v;
    }

    /// The flash write a SaveCalibration action asked for has finished (`ok`) or failed: the
    /// save's COMMAND_RESULT turns from PENDING into OK or FLASH_ERROR. A result another command
    /// has replaced meanwhile is left alone; either way a new SAVE_CALIBRATION is accepted again.
    pub fn note_save_done(&mut self, ok: bool) {
        let Some(token) = self.save_in_flight.take() else {
            return;
        };
        if let Some(r) = self.last_result.as_mut() {
            let is_this_save = r.command == Command::SaveCalibration as u8 && r.token == token;
            if is_this_save && r.status == CommandStatus::Pending {
                r.status = if ok {
                    CommandStatus::Ok
                } else {
                    CommandStatus::FlashError
                };
            }
        }
    }

    /// A COMMAND feature report (SET_REPORT); the outcome is read back as COMMAND_RESULT.
    pub fn handle_command(&mut self, report: &[u8], now_us: u64) -> Action {
        let raw_command = report.get(1).copied().unwrap_or(0);
        let raw_token = report.get(2).copied().unwrap_or(0);
        let cmd = match CommandReport::decode(report) {
            Ok(c) => c,
            Err(DecodeError::BadValue { offset: 1, .. }) => {
                self.last_result = Some(self.result(
                    raw_command,
                    raw_token,
                    CommandStatus::UnknownCommand,
                    now_us,
                ));
                return Action::None;
            }
            Err(_) => {
                self.last_result =
                    Some(self.result(raw_command, raw_token, CommandStatus::BadCrc, now_us));
                return Action::None;
            }
        };
        let (status, action, result) = self.execute(&cmd, now_us);
        let base = self.result(cmd.command as u8, cmd.token, status, now_us);
        self.last_result = Some(match result {
            CommandOutput::None => base,
            CommandOutput::U64(v) => base.with_u64(v),
        });
        action
    }

    fn execute(
        &mut self,
        cmd: &CommandReport,
        now_us: u64,
    ) -> (CommandStatus, Action, CommandOutput) {
        use CommandStatus as S;
        let none = CommandOutput::None;
        if self.calibration.is_some() {
            return (S::Busy, Action::None, none);
        }
        match cmd.command {
            Command::SetBodyLocation => match BodyLocation::from_u8(cmd.arg_u8()) {
                Some(loc) => {
                    self.record.body_location = loc;
                    (S::Ok, Action::None, none)
                }
                None => (S::BadArgument, Action::None, none),
            },
            Command::SetRate => {
                let hz = cmd.arg_u16();
                if ALLOWED_REPORT_RATES_HZ.contains(&hz) {
                    self.report_rate_hz = hz;
                    self.next_report_us = 0;
                    (S::Ok, Action::None, none)
                } else {
                    (S::BadArgument, Action::None, none)
                }
            }
            Command::Identify => {
                let duration_ms = cmd.arg_u16();
                self.identify_until_us = now_us + u64::from(duration_ms) * 1000;
                (S::Ok, Action::Identify { duration_ms }, none)
            }
            Command::CalibrateGyro | Command::CalibrateAccel => {
                let duration_ms = cmd.arg_u16();
                if !CALIB_DURATION_MS.contains(&duration_ms) {
                    return (S::BadArgument, Action::None, none);
                }
                if !self.rest.is_still() {
                    return (S::NotAtRest, Action::None, none);
                }
                let kind = if cmd.command == Command::CalibrateGyro {
                    CalibKind::Gyro
                } else {
                    CalibKind::Accel
                };
                let start_us = self.last_t_us.unwrap_or(now_us);
                self.calibration =
                    Some((CalibAverager::start(kind, start_us, duration_ms), cmd.token));
                (S::Pending, Action::None, none)
            }
            // One write at a time, so the outcome reported is the outcome of this command's record.
            Command::SaveCalibration if self.save_in_flight.is_some() => {
                (S::Busy, Action::None, none)
            }
            Command::SaveCalibration => {
                self.save_in_flight = Some(cmd.token);
                (
                    S::Pending,
                    Action::SaveCalibration(self.calibration_record()),
                    none,
                )
            }
            Command::TimeSync => {
                self.time_synced = true;
                (S::Ok, Action::None, CommandOutput::U64(now_us))
            }
            Command::RebootBootloader => {
                if cmd.arg_u32() == REBOOT_MAGIC {
                    self.rebooting = true;
                    (S::Ok, Action::RebootToBootloader, none)
                } else {
                    (S::BadArgument, Action::None, none)
                }
            }
            Command::ResetCounters => {
                // SAMPLE dropped_count is left alone: hosts diff it against seq gaps.
                self.counters = Counters::default();
                (S::Ok, Action::None, none)
            }
        }
    }

    /// GET_REPORT: INFO (0x02) or COMMAND_RESULT (0x04); `None` for other ids.
    pub fn feature_report(&mut self, report_id: u8, now_us: u64) -> Option<[u8; 64]> {
        match ReportId::from_u8(report_id)? {
            ReportId::Info => Some(self.info(now_us).encode()),
            ReportId::CommandResult => Some(
                self.last_result
                    .unwrap_or(CommandResultReport::new(
                        0,
                        0,
                        CommandStatus::NoCommand,
                        now_us,
                    ))
                    .encode(),
            ),
            _ => None,
        }
    }

    /// The INFO report at `now_us`.
    pub fn info(&self, now_us: u64) -> InfoReport {
        let mut flags = 0;
        if self.gyro_calibrated() {
            flags |= calib_flags::GYRO_BIAS_STORED;
        }
        if self.record.flags & FLAG_ACCEL_VALID != 0 {
            flags |= calib_flags::ACCEL_CALIB_STORED;
        }
        if self.loaded_from_flash {
            flags |= calib_flags::LOADED_FROM_FLASH;
        }
        if self.stored_record_invalid {
            flags |= calib_flags::STORED_RECORD_INVALID;
        }
        let (bias_est, _) = self.fusion.bias_estimate();
        let applied = if self.gyro_calibrated() {
            add3(self.record.gyro_bias_rps, bias_est)
        } else {
            bias_est
        };
        InfoReport {
            fw_version: self.settings.fw_version,
            hardware: self.settings.hardware,
            serial: self.settings.serial,
            body_location: self.record.body_location,
            imu_who_am_i: self.imu_who_am_i,
            report_rate_hz: self.report_rate_hz,
            fusion_rate_hz: self.settings.fusion_rate_hz,
            measured_imu_rate_mhz: self.rate.measured_mhz().unwrap_or(0),
            uptime_ms: (now_us / 1000) as u32,
            usb_dropped_count: self.counters.usb_dropped,
            i2c_error_count: self.counters.i2c_errors,
            imu_reinit_count: self.counters.imu_reinits,
            fifo_overflow_count: self.counters.fifo_overflows,
            calib_flags: flags,
            status: self.led_code(now_us),
            gyro_bias_rps: applied,
            temperature_cdeg: temperature_cdeg(self.temperature_c),
        }
    }

    /// The LED code to show at `now_us` (most urgent first).
    pub fn led_code(&self, now_us: u64) -> LedCode {
        if self.rebooting {
            LedCode::Bootloader
        } else if self.imu_error_active {
            LedCode::ImuError
        } else if self.last_t_us.is_none() {
            LedCode::Boot
        } else if self.calibration.is_some() {
            LedCode::Calibrating
        } else if now_us < self.identify_until_us {
            LedCode::Identify
        } else if !self.host_connected {
            LedCode::NoHost
        } else {
            LedCode::Ok
        }
    }

    /// Configured report rate, Hz.
    pub fn report_rate_hz(&self) -> u16 {
        self.report_rate_hz
    }

    /// Where the pod is worn.
    pub fn body_location(&self) -> protocol::BodyLocation {
        self.record.body_location
    }
}

/// Extra COMMAND_RESULT payload.
enum CommandOutput {
    None,
    U64(u64),
}

fn sub3(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn add3(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn temperature_cdeg(temperature_c: f32) -> i16 {
    let cdeg = libm::roundf(temperature_c * 100.0);
    if cdeg.is_nan() {
        0
    } else {
        cdeg.clamp(f32::from(i16::MIN), f32::from(i16::MAX)) as i16
    }
}

#[cfg(test)]
mod tests;
