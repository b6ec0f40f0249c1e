//! Command-line options of `pod-sim`, parsed by hand (a dozen flags do not need a parser crate).

use std::path::PathBuf;

/// Usage text, printed by `--help` and on a bad command line.
pub const USAGE: &str = "\
usage: pod-sim --port PORT [options]            real-time pod on TCP 127.0.0.1:PORT (0 = pick one)
       pod-sim --raw IN.csv --offline --out OUT.bin [--report-rate-hz N]

real-time options:
  --serial HEX16            chip unique id (16 hex digits; default 5350000000000001)
  --location NAME           unassigned|pelvis|head|left_forearm|right_forearm|left_lower_leg|right_lower_leg
  --motion walk|still|FILE  built-in generator or a raw CSV replayed in a loop (default walk)
  --clock-ppm F             pod clock rate error in ppm (default 0)
  --jitter-us F             random extra send delay, uniform in [0, F] us (default 0)
  --drop-prob P             probability a report is lost on the link (default 0)
  --corrupt-prob P          probability a report has bytes flipped after its CRC (default 0)
  --delay-prob P            probability of a ~20 ms burst delay before a report (default 0)
  --i2c-error-prob P        probability an IMU FIFO read is not acknowledged on I2C (default 0)
  --disconnect-after-s S    drop the host connection once, S s after it connected
  --boot-at-ns NS           boot (pod clock and IMU start) at CLOCK_MONOTONIC NS, so several
                            simulated pods replaying one body's motion start together
  --truth-log FILE          append seq,t_pod_us,t_host_ns for every generated sample report
  --seed N                  seed of noise, bias and faults (default: from the serial)
  --bootloader-dir DIR      act as the RP2 ROM bootloader drive in DIR on REBOOT_BOOTLOADER
  --flash FILE              the pod's calibration flash sector (persists SAVE_CALIBRATION)
  --fw-version X.Y.Z        firmware version to report (default the crate version)
offline options:
  --raw IN.csv              raw samples: t_s,gx_rps,gy_rps,gz_rps,ax_mps2,ay_mps2,az_mps2
  --out OUT.bin             64-byte SAMPLE reports, back to back
  --report-rate-hz N        report rate (default 200; IMU rate comes from the file)
";

/// Where the sensor readings come from in real-time mode.
#[derive(Clone, Debug, PartialEq)]
pub enum MotionChoice {
    /// The built-in walking body segment.
    Walk,
    /// The built-in pod at rest.
    Still,
    /// A raw CSV file replayed in a loop.
    File(PathBuf),
}

/// Everything the command line sets.
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    /// TCP port (0 = any free one).
    pub port: Option<u16>,
    /// Chip unique id.
    pub serial: [u8; 8],
    /// PROTOCOL.md body location value, if given.
    pub location: Option<u8>,
    /// Motion source.
    pub motion: MotionChoice,
    /// Pod clock rate error (ppm, positive = fast).
    pub clock_ppm: f64,
    /// Maximum random send delay (us).
    pub jitter_us: f64,
    /// Link loss probability per report.
    pub drop_prob: f64,
    /// Corruption probability per report.
    pub corrupt_prob: f64,
    /// Burst delay probability per report.
    pub delay_prob: f64,
    /// Probability an IMU poll hits an I2C NACK.
    pub i2c_error_prob: f64,
    /// Seconds after connecting to drop the connection once.
    pub disconnect_after_s: Option<f64>,
    /// CLOCK_MONOTONIC time (ns) of the first boot; None = at once.
    pub boot_at_ns: Option<u64>,
    /// Truth log path.
    pub truth_log: Option<PathBuf>,
    /// Seed for noise, bias and faults.
    pub seed: u64,
    /// Bootloader drive folder.
    pub bootloader_dir: Option<PathBuf>,
    /// Calibration flash file.
    pub flash: Option<PathBuf>,
    /// Firmware version reported in INFO.
    pub fw_version: [u8; 3],
    /// Offline mode.
    pub offline: bool,
    /// Offline input.
    pub raw: Option<PathBuf>,
    /// Offline output.
    pub out: Option<PathBuf>,
    /// Offline report rate.
    pub report_rate_hz: u16,
}

/// What is wrong with a command line.
#[derive(Clone, Debug, PartialEq)]
pub enum ArgError {
    /// `--help` was asked for (not an error for the user, but no run either).
    HelpRequested,
    /// A flag this program does not know.
    UnknownFlag(String),
    /// A flag given without its value.
    MissingValue(&'static str),
    /// A value that does not parse or is out of range.
    BadValue {
        /// The flag.
        flag: &'static str,
        /// The value given.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
    /// Flags that do not go together, or a required one missing.
    Usage(&'static str),
}

impl std::fmt::Display for ArgError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ArgError::HelpRequested => write!(f, "help requested"),
            ArgError::UnknownFlag(flag) => write!(f, "unknown flag {flag:?}"),
            ArgError::MissingValue(flag) => write!(f, "{flag} needs a value"),
            ArgError::BadValue {
                flag,
                value,
                expected,
            } => {
                write!(f, "{flag} {value:?}: expected {expected}")
            }
            ArgError::Usage(why) => write!(f, "{why}"),
        }
    }
}

/// Body location names on the command line, in PROTOCOL.md value order.
pub const LOCATION_NAMES: [&str; 7] = [
    "unassigned",
    "pelvis",
    "head",
    "left_forearm",
    "right_forearm",
    "left_lower_leg",
    "right_lower_leg",
];

/// The default serial: a fixed, recognisable simulator id.
pub const DEFAULT_SERIAL: [u8; 8] = [0x53, 0x50, 0, 0, 0, 0, 0, 1];

/// Parses a 16-hex-digit serial.
pub fn parse_serial(text: &str) -> Option<[u8; 8]> {
    if text.len() != 16 || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    Some(u64::from_str_radix(text, 16).ok()?.to_be_bytes())
}

fn parse_version(text: &str) -> Option<[u8; 3]> {
    let mut parts = text.split('.').map(|p| p.parse::<u8>());
    let v = [
        parts.next()?.ok()?,
        parts.next()?.ok()?,
        parts.next()?.ok()?,
    ];
    parts.next().is_none().then_some(v)
}

fn parse_prob(flag: &'static str, value: &str) -> Result<f64, ArgError> {
    match value.parse::<f64>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(ArgError::BadValue {
            flag,
            value: value.into(),
            expected: "a probability in [0, 1]",
        }),
    }
}

fn parse_num<T: std::str::FromStr>(
    flag: &'static str,
    value: &str,
    expected: &'static str,
) -> Result<T, ArgError> {
    value.parse().map_err(|_| ArgError::BadValue {
        flag,
        value: value.into(),
        expected,
    })
}

fn crate_version() -> [u8; 3] {
    parse_version(env!("CARGO_PKG_VERSION")).unwrap_or([0, 0, 0])
}

/// Parses the arguments after the program name.
pub fn parse(args: &[String]) -> Result<Options, ArgError> {
    let mut o = Options {
        port: None,
        serial: DEFAULT_SERIAL,
        location: None,
        motion: MotionChoice::Walk,
        clock_ppm: 0.0,
        jitter_us: 0.0,
        drop_prob: 0.0,
        corrupt_prob: 0.0,
        delay_prob: 0.0,
        i2c_error_prob: 0.0,
        disconnect_after_s: None,
        boot_at_ns: None,
        truth_log: None,
        seed: 0,
        bootloader_dir: None,
        flash: None,
        fw_version: crate_version(),
        offline: false,
        raw: None,
        out: None,
        report_rate_hz: 200,
    };
    let mut seed: Option<u64> = None;
    let mut it = args.iter();
    while let Some(flag) = it.next() {
        if flag == "--help" || flag == "-h" {
            return Err(ArgError::HelpRequested);
        }
        if flag == "--offline" {
            o.offline = true;
            continue;
        }
        let name: &'static str = match flag.as_str() {
            "--port" => "--port",
            "--serial" => "--serial",
            "--location" => "--location",
            "--motion" => "--motion",
            "--clock-ppm" => "--clock-ppm",
            "--jitter-us" => "--jitter-us",
            "--drop-prob" => "--drop-prob",
            "--corrupt-prob" => "--corrupt-prob",
            "--delay-prob" => "--delay-prob",
            "--i2c-error-prob" => "--i2c-error-prob",
            "--disconnect-after-s" => "--disconnect-after-s",
            "--boot-at-ns" => "--boot-at-ns",
            "--truth-log" => "--truth-log",
            "--seed" => "--seed",
            "--bootloader-dir" => "--bootloader-dir",
            "--flash" => "--flash",
            "--fw-version" => "--fw-version",
            "--raw" => "--raw",
            "--out" => "--out",
            "--report-rate-hz" => "--report-rate-hz",
            other => return Err(ArgError::UnknownFlag(other.to_string())),
        };
        let value = it.next().ok_or(ArgError::MissingValue(name))?;
        let v = value.as_str();
        match name {
            "--port" => o.port = Some(parse_num(name, v, "a TCP port 0..65535")?),
            "--serial" => {
                o.serial = parse_serial(v).ok_or(ArgError::BadValue {
                    flag: name,
                    value: v.into(),
                    expected: "16 hex digits",
                })?
            }
            "--location" => {
                let normalised = v.to_ascii_lowercase().replace('-', "_");
                let index = LOCATION_NAMES.iter().position(|n| *n == normalised).ok_or(
                    ArgError::BadValue {
                        flag: name,
                        value: v.into(),
                        expected: "a body location name",
                    },
                )?;
                o.location = Some(index as u8);
            }
            "--motion" => {
                o.motion = match v {
                    "walk" => MotionChoice::Walk,
                    "still" => MotionChoice::Still,
                    path => MotionChoice::File(PathBuf::from(path)),
                }
            }
            "--clock-ppm" => o.clock_ppm = parse_num(name, v, "ppm as a number")?,
            "--jitter-us" => {
                o.jitter_us = parse_num(name, v, "microseconds >= 0")?;
                if !(0.0..1e6).contains(&o.jitter_us) {
                    return Err(ArgError::BadValue {
                        flag: name,
                        value: v.into(),
                        expected: "0 <= us < 1e6",
                    });
                }
            }
            "--drop-prob" => o.drop_prob = parse_prob(name, v)?,
            "--corrupt-prob" => o.corrupt_prob = parse_prob(name, v)?,
            "--delay-prob" => o.delay_prob = parse_prob(name, v)?,
            "--i2c-error-prob" => o.i2c_error_prob = parse_prob(name, v)?,
            "--disconnect-after-s" => {
                let s: f64 = parse_num(name, v, "seconds >= 0")?;
                if s.is_nan() || s < 0.0 {
                    return Err(ArgError::BadValue {
                        flag: name,
                        value: v.into(),
                        expected: "seconds >= 0",
                    });
                }
                o.disconnect_after_s = Some(s);
            }
            "--boot-at-ns" => {
                o.boot_at_ns = Some(parse_num(name, v, "nanoseconds (CLOCK_MONOTONIC)")?)
            }
            "--truth-log" => o.truth_log = Some(PathBuf::from(v)),
            "--seed" => seed = Some(parse_num(name, v, "an unsigned integer")?),
            "--bootloader-dir" => o.bootloader_dir = Some(PathBuf::from(v)),
            "--flash" => o.flash = Some(PathBuf::from(v)),
            "--fw-version" => {
                o.fw_version = parse_version(v).ok_or(ArgError::BadValue {
                    flag: name,
                    value: v.into(),
                    expected: "MAJOR.MINOR.PATCH, each 0..255",
                })?
            }
            "--raw" => o.raw = Some(PathBuf::from(v)),
            "--out" => o.out = Some(PathBuf::from(v)),
            "--report-rate-hz" => {
                o.report_rate_hz = parse_num(name, v, "a rate in Hz, 1..=1000")?;
                if !(1..=1000).contains(&o.report_rate_hz) {
                    return Err(ArgError::BadValue {
                        flag: name,
                        value: v.into(),
                        expected: "1..=1000 Hz",
                    });
                }
            }
            _ => unreachable!("every flag name above is handled"),
        }
    }
    // Without --seed, pods with different serials still get different noise, bias and faults.
    o.seed = seed.unwrap_or_else(|| u64::from_be_bytes(o.serial));
    if o.offline {
        if o.raw.is_none() || o.out.is_none() {
            return Err(ArgError::Usage(
                "--offline needs --raw IN.csv and --out OUT.bin",
            ));
        }
    } else if o.port.is_none() {
        return Err(ArgError::Usage(
            "give --port PORT (real time) or --raw/--offline/--out",
        ));
    } else if o.raw.is_some() || o.out.is_some() {
        return Err(ArgError::Usage(
            "--raw and --out are for --offline; use --motion FILE in real time",
        ));
    }
    Ok(o)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(s: &str) -> Vec<String> {
        s.split_whitespace().map(String::from).collect()
    }

    #[test]
    fn parses_the_contract_flags() {
        let o = parse(&args(
            "--port 0 --serial 00000000DEADBEEF --location left-forearm --motion still --clock-ppm 100 \
             --jitter-us 500 --drop-prob 0.01 --corrupt-prob 0.02 --delay-prob 0.03 --disconnect-after-s 2.5 \
             --boot-at-ns 123456789 --truth-log t.csv --seed 9 --bootloader-dir /tmp/d --fw-version 1.2.3",
        ))
        .unwrap();
        assert_eq!(o.port, Some(0));
        assert_eq!(o.serial, [0, 0, 0, 0, 0xDE, 0xAD, 0xBE, 0xEF]);
        assert_eq!(o.location, Some(3));
        assert_eq!(o.motion, MotionChoice::Still);
        assert_eq!((o.clock_ppm, o.jitter_us), (100.0, 500.0));
        assert_eq!(
            (o.drop_prob, o.corrupt_prob, o.delay_prob),
            (0.01, 0.02, 0.03)
        );
        assert_eq!(o.disconnect_after_s, Some(2.5));
        assert_eq!(o.boot_at_ns, Some(123_456_789));
        assert_eq!(o.seed, 9);
        assert_eq!(o.fw_version, [1, 2, 3]);
        let off = parse(&args(
            "--raw a.csv --offline --out b.bin --report-rate-hz 100",
        ))
        .unwrap();
        assert!(off.offline);
        assert_eq!(off.report_rate_hz, 100);
    }

    #[test]
    fn rejects_bad_lines() {
        assert!(matches!(
            parse(&args("--port 0 --drop-prob 2")),
            Err(ArgError::BadValue { .. })
        ));
        assert!(matches!(
            parse(&args("--port 0 --serial 12")),
            Err(ArgError::BadValue { .. })
        ));
        assert!(matches!(
            parse(&args("--port 0 --bogus 1")),
            Err(ArgError::UnknownFlag(_))
        ));
        assert!(matches!(
            parse(&args("--port")),
            Err(ArgError::MissingValue("--port"))
        ));
        assert!(matches!(
            parse(&args("--offline --raw a.csv")),
            Err(ArgError::Usage(_))
        ));
        assert!(matches!(parse(&args("")), Err(ArgError::Usage(_))));
        assert_eq!(parse(&args("--help")), Err(ArgError::HelpRequested));
    }

    #[test]
    fn default_seed_follows_the_serial() {
        let a = parse(&args("--port 0 --serial 0000000000000001")).unwrap();
        let b = parse(&args("--port 0 --serial 0000000000000002")).unwrap();
        assert_ne!(a.seed, b.seed);
    }
}
