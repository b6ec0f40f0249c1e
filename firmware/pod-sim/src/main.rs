//! `pod-sim`: the sipose pod's own `pod-core` driven by simulated (or recorded) IMU samples, emitting
//! exactly the report bytes the firmware sends, in real time over TCP or offline into a file.
//! See `args::USAGE` for the command line and the crate README for the motion and fault models.

use pod_core::calib::CalibRecord;
use pod_core::pod::PodSettings;
use pod_core::protocol::{BodyLocation, Hardware};
use pod_sim::args::{self, ArgError, MotionChoice, Options};
use pod_sim::{bootloader, faults, feed, link, motion, offline, raw_csv, realtime, sensor};
use std::io::Write;
use std::process::ExitCode;

/// Why `pod-sim` stopped with an error.
#[derive(Debug)]
enum SimError {
    /// The command line is wrong.
    Args(ArgError),
    /// A raw sample file is unreadable or malformed.
    Csv(raw_csv::CsvError),
    /// The simulated IMU did not initialise through the driver.
    Imu(feed::ImuError),
    /// A socket or file operation failed.
    Io(&'static str, std::io::Error),
}

impl std::fmt::Display for SimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimError::Args(e) => write!(f, "{e}\n\n{}", args::USAGE),
            SimError::Csv(e) => write!(f, "{e}"),
            SimError::Imu(e) => write!(f, "the simulated ICM-45686 did not initialise: {e:?}"),
            SimError::Io(what, e) => write!(f, "{what}: {e}"),
        }
    }
}

fn main() -> ExitCode {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let result = match args::parse(&argv) {
        Err(ArgError::HelpRequested) => {
            print!("{}", args::USAGE);
            return ExitCode::SUCCESS;
        }
        Err(e) => Err(SimError::Args(e)),
        Ok(o) if o.offline => run_offline(&o),
        Ok(o) => run_realtime(&o),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pod-sim: {e}");
            ExitCode::from(2)
        }
    }
}

fn run_offline(o: &Options) -> Result<(), SimError> {
    let (Some(raw), Some(out)) = (&o.raw, &o.out) else {
        unreachable!("args::parse checks offline paths")
    };
    let rows = raw_csv::read_raw_csv(raw).map_err(SimError::Csv)?;
    let (bytes, summary) = offline::run_offline(&rows, o.report_rate_hz, o.fw_version, o.serial);
    std::fs::write(out, bytes).map_err(|e| SimError::Io("cannot write --out", e))?;
    eprintln!(
        "pod-sim offline: {} samples at {:.1} Hz -> {} reports at {} Hz",
        summary.samples, summary.imu_rate_hz, summary.reports, o.report_rate_hz
    );
    Ok(())
}

/// The record the pod finds in flash at boot: the flash file's, else none (a blank sector), with
/// `--location` written into it as if the pod had been assigned and saved earlier.
fn stored_record(o: &Options) -> Option<CalibRecord> {
    let from_flash = o
        .flash
        .as_ref()
        .and_then(|p| std::fs::read(p).ok())
        .and_then(|b| {
            CalibRecord::from_bytes(&b)
                .map_err(|e| eprintln!("pod-sim: flash record rejected: {e:?}"))
                .ok()
        });
    match (from_flash, o.location.and_then(BodyLocation::from_u8)) {
        (Some(mut rec), Some(loc)) => {
            rec.body_location = loc;
            Some(rec)
        }
        (None, Some(loc)) => Some(CalibRecord {
            body_location: loc,
            ..CalibRecord::default()
        }),
        (rec, None) => rec,
    }
}

fn run_realtime(o: &Options) -> Result<(), SimError> {
    let location = o.location.unwrap_or(0);
    let (motion, add_errors): (Box<dyn motion::MotionSource>, bool) = match &o.motion {
        MotionChoice::Walk => (
            Box::new(motion::Walk::new(motion::Site::from_location(location))),
            true,
        ),
        MotionChoice::Still => (Box::new(motion::Still::new()), true),
        // A recording has its own noise and bias.
        MotionChoice::File(path) => (
            Box::new(raw_csv::CsvMotion::new(
                raw_csv::read_raw_csv(path).map_err(SimError::Csv)?,
            )),
            false,
        ),
    };
    // Appended to, so a pod restarted on the same log continues it (its seq starts again at 0).
    let truth_log = match &o.truth_log {
        Some(p) => {
            let mut f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)
                .map_err(|e| SimError::Io("cannot open --truth-log", e))?;
            let is_new = f.metadata().map(|m| m.len() == 0).unwrap_or(true);
            if is_new {
                f.write_all(b"seq,t_pod_us,t_host_ns\n")
                    .map_err(|e| SimError::Io("cannot write --truth-log", e))?;
            }
            Some(f)
        }
        None => None,
    };
    let mut session = realtime::Session {
        settings: PodSettings {
            hardware: Hardware::Simulator,
            fw_version: o.fw_version,
            serial: o.serial,
            ..PodSettings::default()
        },
        stored: stored_record(o),
        flash_path: o.flash.clone(),
        clock_ppm: o.clock_ppm,
        feed: feed::ImuFeed::new(motion, sensor::ImuModel::new(o.seed, add_errors), 400.0)
            .map_err(SimError::Imu)?,
        faults: faults::FaultInjector::new(
            faults::FaultSettings {
                drop_prob: o.drop_prob,
                corrupt_prob: o.corrupt_prob,
                delay_prob: o.delay_prob,
                jitter_us: o.jitter_us,
            },
            o.seed,
        ),
        i2c_error_prob: o.i2c_error_prob,
        i2c_rng: pod_sim::rng::SimRng::new(o.seed, 3),
        disconnect_after_ns: o.disconnect_after_s.map(|s| (s * 1e9) as u64),
        truth_log,
    };
    set_fine_timer_slack();
    let mut link =
        link::Link::bind(o.port.unwrap_or(0)).map_err(|e| SimError::Io("cannot listen", e))?;
    let port = link.port();
    println!("LISTENING {port}");
    let _ = std::io::stdout().flush();
    if let Some(boot_ns) = o.boot_at_ns {
        // Listening already (the host may connect), but the pod's clock and IMU start only now.
        let now_ns = pod_sim::clock::monotonic_ns();
        if boot_ns > now_ns {
            std::thread::sleep(std::time::Duration::from_nanos(boot_ns - now_ns));
        }
    }
    let mut disconnect_done = false;
    loop {
        match session
            .run(&mut link, &mut disconnect_done)
            .map_err(|e| SimError::Io("truth log", e))?
        {
            realtime::SessionEnd::RebootToBootloader => {
                // The USB device goes away: nothing listens while the ROM bootloader runs.
                drop(link);
                match &o.bootloader_dir {
                    Some(dir) => {
                        let drive = bootloader::BootloaderDrive::mount(dir)
                            .map_err(|e| SimError::Io("cannot create the bootloader drive", e))?;
                        eprintln!("pod-sim: in bootloader, drive at {}", dir.display());
                        let version = drive.wait_for_firmware();
                        drive.unmount();
                        eprintln!(
                            "pod-sim: flashed firmware {}.{}.{}",
                            version[0], version[1], version[2]
                        );
                        session.settings.fw_version = version;
                    }
                    // No drive to copy to: the pod comes back with the firmware it had, as a pod whose
                    // bootloader was exited by a reset.
                    None => std::thread::sleep(std::time::Duration::from_secs(1)),
                }
                link = rebind(port)?;
            }
        }
    }
}

fn rebind(port: u16) -> Result<link::Link, SimError> {
    let mut tries = 0;
    loop {
        match link::Link::bind(port) {
            Ok(l) => return Ok(l),
            Err(e) if tries < 50 => {
                tries += 1;
                eprintln!("pod-sim: port {port} busy ({e}), retrying");
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            Err(e) => return Err(SimError::Io("cannot listen again after the bootloader", e)),
        }
    }
}

/// Asks the kernel for 1 us timer slack (default 50 us) so sample pacing and jitter are as set.
fn set_fine_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes a plain integer and only affects this thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1000 as libc::c_ulong) };
}
