//! Golden vectors: builds a representative set of reports, frames and a calibration record, and checks
//! that `firmware/golden/reports.json` holds exactly them (UPDATE_GOLDEN=1 rewrites it). The Python tests
//! decode every vector and compare its fields, which keeps both implementations byte-compatible. Each
//! `*_vector` builder first checks that its value decodes back to itself exactly (the round trip tests).
//!
//! Field values are JSON numbers; f32 values are printed as the exact f64 they widen to (Rust `{:?}`
//! shortest round-trip form), so `struct.unpack("<f", ...)[0] == field` holds in Python.

use std::fmt::Write as _;
use std::path::PathBuf;

use pod_core::calib::{CalibRecord, FLAG_ACCEL_VALID, FLAG_GYRO_BIAS_VALID};
use pod_core::framing::{encode_frame, Channel, MAX_FRAME_LEN};
use pod_core::protocol::{
    calib_flags, BodyLocation, Command, CommandReport, CommandResultReport, CommandStatus,
    Hardware, InfoReport, LedCode, SampleFlags, SampleReport, PROTOCOL_VERSION,
};

enum Value {
    Int(i128),
    F32(f32),
    F64(f64),
    List(Vec<Value>),
}

fn f32s(v: &[f32]) -> Value {
    Value::List(v.iter().map(|&x| Value::F32(x)).collect())
}
fn bytes(v: &[u8]) -> Value {
    Value::List(v.iter().map(|&x| Value::Int(x.into())).collect())
}
fn int(v: impl Into<i128>) -> Value {
    Value::Int(v.into())
}

fn write_value(out: &mut String, v: &Value) {
    match v {
        Value::Int(i) => write!(out, "{i}").unwrap(),
        Value::F32(x) => write!(out, "{:?}", f64::from(*x)).unwrap(),
        Value::F64(x) => write!(out, "{x:?}").unwrap(),
        Value::List(items) => {
            out.push('[');
            for (i, item) in items.iter().enumerate() {
                if i > 0 {
                    out.push_str(", ");
                }
                write_value(out, item);
            }
            out.push(']');
        }
    }
}

struct Vector {
    name: String,
    kind: &'static str,
    hex: String,
    fields: Vec<(&'static str, Value)>,
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn sample_vector(name: &str, s: SampleReport) -> Vector {
    assert_eq!(SampleReport::decode(&s.encode()), Ok(s), "{name}");
    Vector {
        name: name.into(),
        kind: "sample",
        hex: hex(&s.encode()),
        fields: vec![
            ("protocol_version", int(PROTOCOL_VERSION)),
            ("flags", int(s.flags.bits())),
            ("seq", int(s.seq)),
            ("t_pod_us", int(s.t_pod_us)),
            ("quat_world_from_sensor", f32s(&s.quat_world_from_sensor)),
            ("acc_world_mps2", f32s(&s.acc_world_mps2)),
            ("gyr_sensor_rps", f32s(&s.gyr_sensor_rps)),
            ("temperature_cdeg", int(s.temperature_cdeg)),
            (
                "temperature_c",
                Value::F64(f64::from(s.temperature_cdeg) / 100.0),
            ),
            ("dropped_count", int(s.dropped_count)),
            ("body_location", int(s.body_location as u8)),
        ],
    }
}

fn info_vector(name: &str, i: InfoReport) -> Vector {
    assert_eq!(InfoReport::decode(&i.encode()), Ok(i), "{name}");
    Vector {
        name: name.into(),
        kind: "info",
        hex: hex(&i.encode()),
        fields: vec![
            ("protocol_version", int(PROTOCOL_VERSION)),
            ("fw_version", bytes(&i.fw_version)),
            ("hardware", int(i.hardware as u8)),
            ("serial", bytes(&i.serial)),
            ("body_location", int(i.body_location as u8)),
            ("imu_who_am_i", int(i.imu_who_am_i)),
            ("report_rate_hz", int(i.report_rate_hz)),
            ("fusion_rate_hz", int(i.fusion_rate_hz)),
            ("measured_imu_rate_mhz", int(i.measured_imu_rate_mhz)),
            ("uptime_ms", int(i.uptime_ms)),
            ("usb_dropped_count", int(i.usb_dropped_count)),
            ("i2c_error_count", int(i.i2c_error_count)),
            ("imu_reinit_count", int(i.imu_reinit_count)),
            ("fifo_overflow_count", int(i.fifo_overflow_count)),
            ("calib_flags", int(i.calib_flags)),
            ("status", int(i.status as u8)),
            ("gyro_bias_rps", f32s(&i.gyro_bias_rps)),
            ("temperature_cdeg", int(i.temperature_cdeg)),
            (
                "temperature_c",
                Value::F64(f64::from(i.temperature_cdeg) / 100.0),
            ),
        ],
    }
}

fn command_vector(name: &str, c: CommandReport) -> Vector {
    assert_eq!(CommandReport::decode(&c.encode()), Ok(c), "{name}");
    Vector {
        name: name.into(),
        kind: "command",
        hex: hex(&c.encode()),
        fields: vec![
            ("command", int(c.command as u8)),
            ("token", int(c.token)),
            ("args", bytes(&c.args)),
        ],
    }
}

fn result_vector(name: &str, r: CommandResultReport) -> Vector {
    assert_eq!(CommandResultReport::decode(&r.encode()), Ok(r), "{name}");
    Vector {
        name: name.into(),
        kind: "command_result",
        hex: hex(&r.encode()),
        fields: vec![
            ("command", int(r.command)),
            ("token", int(r.token)),
            ("status", int(r.status as u8)),
            ("t_pod_us", int(r.t_pod_us)),
            ("payload", bytes(&r.payload)),
        ],
    }
}

fn frame_vector(name: &str, channel: Channel, body: &[u8]) -> Vector {
    let mut out = [0u8; MAX_FRAME_LEN];
    let n = encode_frame(channel, body, &mut out).unwrap();
    Vector {
        name: name.into(),
        kind: "frame",
        hex: hex(&out[..n]),
        fields: vec![("channel", int(channel as u8)), ("body", bytes(body))],
    }
}

fn calib_vector(name: &str, c: CalibRecord) -> Vector {
    assert_eq!(CalibRecord::from_bytes(&c.to_bytes()), Ok(c), "{name}");
    Vector {
        name: name.into(),
        kind: "calib",
        hex: hex(&c.to_bytes()),
        fields: vec![
            ("body_location", int(c.body_location as u8)),
            ("flags", int(c.flags)),
            ("report_rate_hz", int(c.report_rate_hz)),
            ("gyro_bias_rps", f32s(&c.gyro_bias_rps)),
            ("acc_scale", f32s(&c.acc_scale)),
            ("acc_bias_mps2", f32s(&c.acc_bias_mps2)),
        ],
    }
}

fn vectors() -> Vec<Vector> {
    let mut v = Vec::new();
    let base = SampleReport {
        flags: SampleFlags::empty(),
        seq: 0,
        t_pod_us: 0,
        quat_world_from_sensor: [1.0, 0.0, 0.0, 0.0],
        acc_world_mps2: [0.0; 3],
        gyr_sensor_rps: [0.0; 3],
        temperature_cdeg: 2500,
        dropped_count: 0,
        body_location: BodyLocation::Unassigned,
    };
    v.push(sample_vector("sample_identity_at_boot", base));
    let h = std::f32::consts::FRAC_1_SQRT_2;
    v.push(sample_vector(
        "sample_walking_pelvis",
        SampleReport {
            flags: SampleFlags::GYRO_CALIBRATED
                | SampleFlags::TIME_SYNCED
                | SampleFlags::BIAS_CONVERGED,
            seq: 123_456,
            t_pod_us: 617_280_005,
            quat_world_from_sensor: [h, 0.0, 0.0, -h],
            acc_world_mps2: [0.1, -1.25, 3.3],
            gyr_sensor_rps: [-0.5, 2.75, -0.001],
            temperature_cdeg: 3187,
            dropped_count: 3,
            body_location: BodyLocation::Pelvis,
        },
    ));
    v.push(sample_vector(
        "sample_all_flags_extremes",
        SampleReport {
            flags: SampleFlags(0x01FF),
            seq: u32::MAX,
            t_pod_us: u64::MAX,
            quat_world_from_sensor: [-0.0, -1.0, 1e-30, -1e-38],
            acc_world_mps2: [-313.8128, 313.8128, f32::MIN_POSITIVE],
            gyr_sensor_rps: [-69.813_17, 69.813_17, f32::MAX],
            temperature_cdeg: i16::MIN,
            dropped_count: u16::MAX,
            body_location: BodyLocation::RightLowerLeg,
        },
    ));
    v.push(sample_vector(
        "sample_cold_negative_temperature",
        SampleReport {
            flags: SampleFlags::AT_REST | SampleFlags::SAMPLES_DROPPED | SampleFlags::IMU_ERROR,
            seq: 65_536,
            t_pod_us: 4_294_967_296,
            quat_world_from_sensor: [0.5, -0.5, 0.5, -0.5],
            acc_world_mps2: [-0.0, 0.007, -9.80665],
            gyr_sensor_rps: [0.0, f32::MIN, 1.5e-7],
            temperature_cdeg: -1234,
            dropped_count: 65_535,
            body_location: BodyLocation::LeftForearm,
        },
    ));
    for (i, loc) in BodyLocation::ALL.iter().enumerate() {
        v.push(sample_vector(
            &format!("sample_location_{i}"),
            SampleReport {
                body_location: *loc,
                seq: i as u32,
                t_pod_us: 5000 * i as u64,
                flags: SampleFlags(1 << (i % 9)),
                ..base
            },
        ));
    }
    let info = InfoReport {
        fw_version: [0, 1, 0],
        hardware: Hardware::Rp2350,
        serial: [0xE6, 0x61, 0x38, 0x52, 0x83, 0x4A, 0x2B, 0x2F],
        body_location: BodyLocation::Head,
        imu_who_am_i: 0xE9,
        report_rate_hz: 200,
        fusion_rate_hz: 400,
        measured_imu_rate_mhz: 401_234,
        uptime_ms: 3_600_000,
        usb_dropped_count: 17,
        i2c_error_count: 2,
        imu_reinit_count: 1,
        fifo_overflow_count: 0,
        calib_flags: calib_flags::GYRO_BIAS_STORED | calib_flags::LOADED_FROM_FLASH,
        status: LedCode::Ok,
        gyro_bias_rps: [0.0012, -0.0034, 0.00056],
        temperature_cdeg: 2950,
    };
    v.push(info_vector("info_rp2350_head", info));
    v.push(info_vector(
        "info_simulator_extremes",
        InfoReport {
            fw_version: [255, 254, 253],
            hardware: Hardware::Simulator,
            serial: [0xFF; 8],
            body_location: BodyLocation::Unassigned,
            imu_who_am_i: 0,
            report_rate_hz: 25,
            fusion_rate_hz: u16::MAX,
            measured_imu_rate_mhz: u32::MAX,
            uptime_ms: u32::MAX,
            usb_dropped_count: u32::MAX,
            i2c_error_count: u32::MAX,
            imu_reinit_count: u16::MAX,
            fifo_overflow_count: u16::MAX,
            calib_flags: 0x0F,
            status: LedCode::Bootloader,
            gyro_bias_rps: [-1e-9, 0.0, -0.0],
            temperature_cdeg: i16::MAX,
        },
    ));
    for (i, status) in LedCode::ALL.iter().enumerate() {
        v.push(info_vector(
            &format!("info_status_{i}"),
            InfoReport {
                status: *status,
                hardware: Hardware::ALL[i % Hardware::ALL.len()],
                calib_flags: 1 << (i % 4),
                ..info
            },
        ));
    }
    let commands = [
        (
            "set_body_location",
            CommandReport::set_body_location(1, BodyLocation::LeftLowerLeg),
        ),
        ("set_rate", CommandReport::set_rate(2, 100)),
        ("identify", CommandReport::identify(3, 5000)),
        ("calibrate_gyro", CommandReport::calibrate_gyro(4, 3000)),
        ("calibrate_accel", CommandReport::calibrate_accel(5, 10_000)),
        (
            "save_calibration",
            CommandReport::new(Command::SaveCalibration, 6),
        ),
        (
            "time_sync",
            CommandReport::time_sync(7, 1_765_432_109_876_543),
        ),
        ("reboot_bootloader", CommandReport::reboot_bootloader(8)),
        (
            "reset_counters",
            CommandReport::new(Command::ResetCounters, 255),
        ),
    ];
    for (name, c) in commands {
        v.push(command_vector(&format!("command_{name}"), c));
    }
    for (i, status) in CommandStatus::ALL.iter().enumerate() {
        let r = CommandResultReport::new(
            Command::ALL[i % Command::ALL.len()] as u8,
            i as u8 * 17,
            *status,
            1_000_000 + i as u64,
        );
        let r = match i {
            0 => r.with_f32x3([0.0123, -0.0045, 0.00067]),
            5 => r.with_u64(u64::MAX - 1),
            _ => r,
        };
        v.push(result_vector(&format!("command_result_status_{i}"), r));
    }
    v.push(result_vector(
        "command_result_time_sync",
        CommandResultReport::new(Command::TimeSync as u8, 7, CommandStatus::Ok, 42_000_001)
            .with_u64(42_000_001),
    ));
    v.push(result_vector(
        "command_result_no_command",
        CommandResultReport::new(0, 0, CommandStatus::NoCommand, 0),
    ));
    let walking = SampleReport {
        seq: 9,
        t_pod_us: 45_000,
        ..base
    };
    v.push(frame_vector(
        "frame_input_sample",
        Channel::Input,
        &walking.encode(),
    ));
    v.push(frame_vector(
        "frame_input_all_zero_body",
        Channel::Input,
        &[0u8; 64],
    ));
    v.push(frame_vector(
        "frame_get_feature_info",
        Channel::GetFeature,
        &[0x02],
    ));
    v.push(frame_vector(
        "frame_get_feature_result",
        Channel::GetFeature,
        &[0x04],
    ));
    v.push(frame_vector(
        "frame_set_feature_command",
        Channel::SetFeature,
        &CommandReport::time_sync(7, 123).encode(),
    ));
    v.push(frame_vector(
        "frame_feature_info",
        Channel::Feature,
        &info.encode(),
    ));
    v.push(calib_vector(
        "calib_full",
        CalibRecord {
            body_location: BodyLocation::RightForearm,
            flags: FLAG_GYRO_BIAS_VALID | FLAG_ACCEL_VALID,
            report_rate_hz: 200,
            gyro_bias_rps: [0.0021, -0.0013, 0.0004],
            acc_scale: [1.0012, 0.9987, 1.0],
            acc_bias_mps2: [0.03, -0.012, 0.051],
        },
    ));
    v.push(calib_vector("calib_default", CalibRecord::default()));
    v
}

fn render(vectors: &[Vector]) -> String {
    let mut out = String::new();
    out.push_str("{\n  \"protocol_version\": 1,\n  \"vectors\": [\n");
    for (i, v) in vectors.iter().enumerate() {
        write!(
            out,
            "    {{\"name\": \"{}\", \"kind\": \"{}\", \"hex\": \"{}\", \"fields\": {{",
            v.name, v.kind, v.hex
        )
        .unwrap();
        for (j, (k, val)) in v.fields.iter().enumerate() {
            if j > 0 {
                out.push_str(", ");
            }
            write!(out, "\"{k}\": ").unwrap();
            write_value(&mut out, val);
        }
        out.push_str("}}");
        out.push_str(if i + 1 < vectors.len() { ",\n" } else { "\n" });
    }
    out.push_str("  ]\n}\n");
    out
}

#[test]
fn golden_vectors_match_the_committed_file() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../golden/reports.json");
    let content = render(&vectors());
    if std::env::var("UPDATE_GOLDEN").as_deref() == Ok("1") {
        std::fs::write(&path, &content).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == content,
        "{} differs from what pod-core encodes now; rerun with UPDATE_GOLDEN=1 if the change is intended",
        path.display()
    );
}

#[test]
fn every_vector_decodes_back() {
    for v in vectors() {
        let b: Vec<u8> = (0..v.hex.len() / 2)
            .map(|i| u8::from_str_radix(&v.hex[2 * i..2 * i + 2], 16).unwrap())
            .collect();
        match v.kind {
            "frame" => {
                let mut dec = pod_core::framing::FrameDecoder::new();
                let mut n = 0;
                dec.feed(&b, |_| n += 1);
                assert_eq!((n, dec.bad_frame_count), (1, 0), "{}", v.name);
            }
            "calib" => assert!(CalibRecord::from_bytes(&b).is_ok(), "{}", v.name),
            _ => assert!(pod_core::protocol::decode_report(&b).is_ok(), "{}", v.name),
        }
    }
}
