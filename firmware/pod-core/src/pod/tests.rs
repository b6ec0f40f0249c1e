//! Pipeline and command tests of [`Pod`], driven like the firmware drives it.

use super::*;
use crate::protocol::{CommandReport, CommandResultReport, InfoReport, SampleReport};
use crate::rest::GRAVITY_MPS2;

const DT_US: u64 = 2500;

fn still(t_us: u64) -> RawSample {
    RawSample {
        t_us,
        gyr_sensor_rps: [0.004, -0.002, 0.001],
        acc_sensor_mps2: [0.0, 0.0, GRAVITY_MPS2],
        temperature_c: 31.5,
        ..RawSample::default()
    }
}

/// Runs `n` samples at 400 Hz from `t0`; returns the decoded reports and the next time.
fn run(
    pod: &mut Pod,
    t0: u64,
    n: u64,
    f: impl Fn(u64) -> RawSample,
) -> (std::vec::Vec<SampleReport>, u64) {
    let mut out = std::vec::Vec::new();
    let mut t = t0;
    for _ in 0..n {
        if let Some(b) = pod.update(&f(t)) {
            out.push(SampleReport::decode(&b).unwrap());
        }
        t += DT_US;
    }
    (out, t)
}

fn result(pod: &mut Pod, now: u64) -> CommandResultReport {
    CommandResultReport::decode(&pod.feature_report(0x04, now).unwrap()).unwrap()
}

#[test]
fn decimates_to_the_report_rate_with_consecutive_seq() {
    let mut pod = Pod::new(PodSettings::default(), None);
    let (reports, _) = run(&mut pod, 1_000_000, 4000, still);
    assert_eq!(reports.len(), 2000);
    for (i, r) in reports.iter().enumerate() {
        assert_eq!(r.seq, i as u32);
    }
    assert_eq!(reports[1].t_pod_us - reports[0].t_pod_us, 5000);
    let last = reports.last().unwrap();
    assert!(last.flags.contains(SampleFlags::AT_REST));
    assert!(!last.flags.contains(SampleFlags::GYRO_CALIBRATED));
    assert_eq!(last.temperature_cdeg, 3150);
    // Gravity is removed and the on-line bias estimate is subtracted from the reported gyro.
    assert!(last.acc_world_mps2.iter().all(|a| a.abs() < 0.02));
    assert!(
        last.gyr_sensor_rps.iter().all(|g| g.abs() < 0.001),
        "{:?}",
        last.gyr_sensor_rps
    );
    // SET_RATE 50 -> every 8th sample.
    pod.handle_command(&CommandReport::set_rate(1, 50).encode(), 11_000_000);
    assert_eq!(result(&mut pod, 11_000_000).status, CommandStatus::Ok);
    let (reports, _) = run(&mut pod, 11_000_000, 800, still);
    assert!((99..=101).contains(&reports.len()), "{}", reports.len());
}

#[test]
fn drops_are_counted_and_flagged_once() {
    let mut pod = Pod::new(PodSettings::default(), None);
    let (_, t) = run(&mut pod, 0, 10, still);
    pod.report_dropped();
    pod.report_dropped();
    let (reports, _) = run(&mut pod, t, 4, still);
    assert!(reports[0].flags.contains(SampleFlags::SAMPLES_DROPPED));
    assert_eq!(reports[0].dropped_count, 2);
    assert!(!reports[1].flags.contains(SampleFlags::SAMPLES_DROPPED));
    assert_eq!(pod.info(t).usb_dropped_count, 2);
}

#[test]
fn imu_errors_flag_count_and_show_on_the_led() {
    let mut pod = Pod::new(PodSettings::default(), None);
    assert_eq!(pod.led_code(0), LedCode::Boot);
    let (_, t) = run(&mut pod, 0, 10, still);
    assert_eq!(pod.led_code(t), LedCode::Ok);
    pod.note_imu_error();
    pod.note_imu_reinit();
    pod.note_fifo_overflow();
    assert_eq!(pod.led_code(t), LedCode::ImuError);
    let (reports, _) = run(&mut pod, t, 4, still);
    assert!(reports[0].flags.contains(SampleFlags::IMU_ERROR));
    assert!(!reports[1].flags.contains(SampleFlags::IMU_ERROR));
    assert_eq!(pod.led_code(t), LedCode::Ok);
    let info = pod.info(t);
    assert_eq!(
        (
            info.i2c_error_count,
            info.imu_reinit_count,
            info.fifo_overflow_count
        ),
        (1, 1, 1)
    );
    pod.handle_command(&CommandReport::new(Command::ResetCounters, 3).encode(), t);
    assert_eq!(pod.info(t).i2c_error_count, 0);
}

#[test]
fn over_range_flags_follow_the_samples() {
    let mut pod = Pod::new(PodSettings::default(), None);
    let (reports, _) = run(&mut pod, 0, 6, |t| RawSample {
        acc_over_range: t == DT_US,
        gyr_over_range: t == 4 * DT_US,
        ..still(t)
    });
    assert!(reports[1].flags.contains(SampleFlags::ACC_OVER_RANGE));
    assert!(!reports[1].flags.contains(SampleFlags::GYR_OVER_RANGE));
    assert!(reports[2].flags.contains(SampleFlags::GYR_OVER_RANGE));
}

#[test]
fn gyro_calibration_runs_pending_then_applies_the_bias() {
    let mut pod = Pod::new(PodSettings::default(), None);
    let (_, t) = run(&mut pod, 0, 400, still);
    pod.handle_command(&CommandReport::calibrate_gyro(77, 1000).encode(), t);
    let r = result(&mut pod, t);
    assert_eq!((r.token, r.status), (77, CommandStatus::Pending));
    assert_eq!(pod.led_code(t), LedCode::Calibrating);
    // Other commands are refused while it runs.
    pod.handle_command(&CommandReport::set_rate(78, 100).encode(), t);
    assert_eq!(result(&mut pod, t).status, CommandStatus::Busy);
    let (_, t) = run(&mut pod, t, 420, still);
    let r = result(&mut pod, t);
    assert_eq!((r.token, r.status), (77, CommandStatus::Ok));
    let bias = r.payload_f32x3();
    assert!((bias[0] - 0.004).abs() < 1e-6 && (bias[1] + 0.002).abs() < 1e-6);
    let (reports, t) = run(&mut pod, t, 4, still);
    assert!(reports[0].flags.contains(SampleFlags::GYRO_CALIBRATED));
    let info = pod.info(t);
    assert_ne!(info.calib_flags & calib_flags::GYRO_BIAS_STORED, 0);
    // The saved record carries the bias.
    let action = pod.handle_command(
        &CommandReport::new(Command::SaveCalibration, 79).encode(),
        t,
    );
    let Action::SaveCalibration(rec) = action else {
        panic!("{action:?}")
    };
    assert!(rec.gyro_bias_valid() && rec.gyro_bias_rps == bias);
}

#[test]
fn save_calibration_is_pending_until_the_flash_write_is_reported() {
    let mut pod = Pod::new(PodSettings::default(), None);
    let save = |token| CommandReport::new(Command::SaveCalibration, token).encode();
    let action = pod.handle_command(&save(10), 0);
    assert!(matches!(action, Action::SaveCalibration(_)), "{action:?}");
    assert_eq!(result(&mut pod, 0).status, CommandStatus::Pending);
    // A second save while the first is being written is refused, and asks for no write.
    assert_eq!(pod.handle_command(&save(11), 0), Action::None);
    assert_eq!(
        (result(&mut pod, 0).token, result(&mut pod, 0).status),
        (11, CommandStatus::Busy)
    );
    // The first write's outcome no longer belongs to the newest result, which stays as it is.
    pod.note_save_done(true);
    assert_eq!(result(&mut pod, 0).status, CommandStatus::Busy);

    pod.handle_command(&save(12), 0);
    pod.note_save_done(true);
    let r = result(&mut pod, 0);
    assert_eq!((r.token, r.status), (12, CommandStatus::Ok));
    // A late or repeated report changes nothing.
    pod.note_save_done(false);
    assert_eq!(result(&mut pod, 0).status, CommandStatus::Ok);

    pod.handle_command(&save(13), 0);
    pod.note_save_done(false);
    let r = result(&mut pod, 0);
    assert_eq!((r.token, r.status), (13, CommandStatus::FlashError));
}

#[test]
fn calibration_refused_or_aborted_when_moving() {
    let mut pod = Pod::new(PodSettings::default(), None);
    let moving = |t: u64| RawSample {
        gyr_sensor_rps: [if (t / DT_US) % 2 == 0 { 1.0 } else { -1.0 }, 0.0, 0.0],
        ..still(t)
    };
    let (_, t) = run(&mut pod, 0, 400, moving);
    pod.handle_command(&CommandReport::calibrate_gyro(5, 1000).encode(), t);
    assert_eq!(result(&mut pod, t).status, CommandStatus::NotAtRest);
    let (_, t) = run(&mut pod, t, 400, still);
    pod.handle_command(&CommandReport::calibrate_gyro(6, 1000).encode(), t);
    assert_eq!(result(&mut pod, t).status, CommandStatus::Pending);
    let (_, t) = run(&mut pod, t, 40, moving);
    let r = result(&mut pod, t);
    assert_eq!((r.token, r.status), (6, CommandStatus::NotAtRest));
    pod.handle_command(&CommandReport::calibrate_gyro(7, 100).encode(), t);
    assert_eq!(result(&mut pod, t).status, CommandStatus::BadArgument);
}

#[test]
fn accel_calibration_scales_the_vertical_axis() {
    let mut pod = Pod::new(PodSettings::default(), None);
    let heavy = |t: u64| RawSample {
        acc_sensor_mps2: [0.0, 0.0, 9.9],
        ..still(t)
    };
    let (_, t) = run(&mut pod, 0, 400, heavy);
    pod.handle_command(&CommandReport::calibrate_accel(9, 500).encode(), t);
    let (_, t) = run(&mut pod, t, 220, heavy);
    let r = result(&mut pod, t);
    assert_eq!(r.status, CommandStatus::Ok);
    let scale = r.payload_f32x3();
    assert_eq!(&scale[..2], &[1.0, 1.0]);
    assert!((scale[2] * 9.9 - GRAVITY_MPS2).abs() < 1e-4);
    assert!(pod.calibration_record().accel_valid());
}

#[test]
fn commands_validate_arguments_and_crc() {
    let mut pod = Pod::new(PodSettings::default(), None);
    assert_eq!(result(&mut pod, 0).status, CommandStatus::NoCommand);
    pod.handle_command(
        &CommandReport::set_body_location(1, BodyLocation::Head).encode(),
        10,
    );
    assert_eq!(pod.body_location(), BodyLocation::Head);
    let mut bad_loc = CommandReport::set_body_location(2, BodyLocation::Head);
    bad_loc.args[0] = 9;
    pod.handle_command(&bad_loc.encode(), 10);
    assert_eq!(result(&mut pod, 10).status, CommandStatus::BadArgument);
    pod.handle_command(&CommandReport::set_rate(3, 150).encode(), 10);
    assert_eq!(result(&mut pod, 10).status, CommandStatus::BadArgument);
    assert_eq!(pod.report_rate_hz(), 200);
    let mut corrupt = CommandReport::set_rate(4, 100).encode();
    corrupt[3] ^= 1;
    pod.handle_command(&corrupt, 10);
    let r = result(&mut pod, 10);
    assert_eq!((r.token, r.status), (4, CommandStatus::BadCrc));
    let mut unknown = CommandReport::new(Command::ResetCounters, 5).encode();
    unknown[1] = 0x42;
    protocol::seal(&mut unknown);
    pod.handle_command(&unknown, 10);
    let r = result(&mut pod, 10);
    assert_eq!((r.command, r.status), (0x42, CommandStatus::UnknownCommand));
    let mut wrong_magic = CommandReport::reboot_bootloader(6);
    wrong_magic.args[0] ^= 0xFF;
    assert_eq!(pod.handle_command(&wrong_magic.encode(), 10), Action::None);
    assert_eq!(result(&mut pod, 10).status, CommandStatus::BadArgument);
    assert_eq!(
        pod.handle_command(&CommandReport::reboot_bootloader(7).encode(), 10),
        Action::RebootToBootloader
    );
    assert_eq!(pod.led_code(10), LedCode::Bootloader);
}

#[test]
fn time_sync_identify_and_info() {
    let settings = PodSettings {
        hardware: Hardware::Rp2350,
        serial: [0xE6, 0x61, 0x38, 0x52, 0x83, 0x4A, 0x2B, 0x2F],
        ..PodSettings::default()
    };
    let mut pod = Pod::new(settings, None);
    pod.note_stored_record_invalid();
    pod.set_imu_who_am_i(0xE9);
    let (_, t) = run(&mut pod, 0, 10, still);
    pod.handle_command(&CommandReport::time_sync(1, 123_456_789).encode(), t);
    let r = result(&mut pod, t);
    assert_eq!(r.payload_u64(), t);
    assert_eq!(
        pod.handle_command(&CommandReport::identify(2, 1000).encode(), t),
        Action::Identify { duration_ms: 1000 }
    );
    assert_eq!(pod.led_code(t + 1000), LedCode::Identify);
    let (reports, t2) = run(&mut pod, t, 4, still);
    assert!(reports[0]
        .flags
        .contains(SampleFlags::TIME_SYNCED | SampleFlags::IDENTIFYING));
    assert_eq!(pod.led_code(t + 1_000_001), LedCode::Ok);
    let info = InfoReport::decode(&pod.feature_report(0x02, t2).unwrap()).unwrap();
    assert_eq!(info.hardware, Hardware::Rp2350);
    assert_eq!(info.imu_who_am_i, 0xE9);
    assert_eq!(info.serial, settings.serial);
    assert_eq!(info.calib_flags, calib_flags::STORED_RECORD_INVALID);
    assert_eq!(info.uptime_ms, (t2 / 1000) as u32);
    assert_eq!(pod.feature_report(0x01, t2), None);
}

#[test]
fn measures_the_real_rate_and_uses_a_stored_record() {
    let stored = CalibRecord {
        body_location: BodyLocation::Pelvis,
        flags: FLAG_GYRO_BIAS_VALID,
        report_rate_hz: 100,
        gyro_bias_rps: [0.004, -0.002, 0.001],
        ..CalibRecord::default()
    };
    let mut pod = Pod::new(PodSettings::default(), Some(stored));
    assert_eq!(pod.report_rate_hz(), 100);
    assert_eq!(pod.body_location(), BodyLocation::Pelvis);
    // A 409.6 Hz IMU configured as 400 Hz.
    let mut reports = 0;
    let mut t = 0;
    for i in 0..(4096u64 * 3) {
        // 12288 samples at 409.6 Hz: 30 s.
        t = i * 10_000_000 / 4096;
        if pod.update(&still(t)).is_some() {
            reports += 1;
        }
    }
    let info = pod.info(t);
    let mhz = info.measured_imu_rate_mhz;
    assert!((409_550..=409_650).contains(&mhz), "{mhz}");
    assert!((2999..=3001).contains(&reports), "{reports}");
    assert_eq!(
        info.calib_flags,
        calib_flags::GYRO_BIAS_STORED | calib_flags::LOADED_FROM_FLASH
    );
    assert!((info.gyro_bias_rps[0] - 0.004).abs() < 0.001);
}
