//! The real-time simulator over a real socket: INFO, the sample stream, reconnects, the truth log.

mod common;

use common::*;
use pod_core::protocol::{InfoReport, SampleReport};

#[test]
fn answers_info_over_a_real_socket() {
    let sim = SimProcess::start(&[
        "--serial",
        "00C0FFEE12345678",
        "--location",
        "head",
        "--fw-version",
        "1.4.2",
    ]);
    let mut host = sim.connect();
    let raw = host.get_feature(0x02);
    assert!(crc_ok(&raw));
    let info = InfoReport::decode(&raw).expect("INFO decodes");
    assert_eq!(raw[0], 0x02);
    assert_eq!(&raw[2..5], &[1, 4, 2], "firmware version");
    assert_eq!(raw[5], 3, "hardware = simulator");
    assert_eq!(
        &raw[6..14],
        &[0x00, 0xC0, 0xFF, 0xEE, 0x12, 0x34, 0x56, 0x78],
        "serial"
    );
    assert_eq!(raw[14], 2, "body location head");
    assert_eq!(raw[15], 0xE9, "ICM-45686 WHO_AM_I");
    assert_eq!(u16::from_le_bytes([raw[16], raw[17]]), 200, "report rate");
    assert_eq!(u16::from_le_bytes([raw[18], raw[19]]), 400, "fusion rate");
    // The decoded view agrees with the bytes, and the pod measured its IMU at 400 Hz from the
    // chip's FIFO samples (milli-Hz, within 0.1 %).
    assert_eq!(info.fw_version, [1, 4, 2]);
    host.pump(1500);
    let later = InfoReport::decode(&host.get_feature(0x02)).unwrap();
    assert!(
        (later.measured_imu_rate_mhz as i64 - 400_000).abs() < 400,
        "{}",
        later.measured_imu_rate_mhz
    );
    assert!(later.uptime_ms >= 1000);
}

#[test]
fn streams_consecutive_samples_at_the_report_rate() {
    let sim = SimProcess::start(&["--location", "left_lower_leg", "--seed", "3"]);
    let mut host = sim.connect();
    host.pump(1500);
    assert!(!host.closed);
    let reports: Vec<&[u8; 64]> = host.inputs.iter().map(|r| &r.report).collect();
    assert!(
        reports.len() > 100,
        "only {} reports in 1.5 s",
        reports.len()
    );
    for pair in reports.windows(2) {
        assert!(crc_ok(pair[0]) && crc_ok(pair[1]));
        assert_eq!(
            seq_of(pair[1]),
            seq_of(pair[0]) + 1,
            "no gaps without faults"
        );
        // 200 Hz reports from a 400 Hz IMU on a clock with no rate error: exactly 5000 us apart.
        assert_eq!(t_pod_us_of(pair[1]) - t_pod_us_of(pair[0]), 5000);
    }
    let s = SampleReport::decode(reports[reports.len() - 1]).expect("SAMPLE decodes");
    assert_eq!(s.body_location as u8, 5);
    let q = s.quat_world_from_sensor;
    let norm = (q.iter().map(|v| v * v).sum::<f32>()).sqrt();
    assert!((norm - 1.0).abs() < 1e-3, "unit quaternion, got {q:?}");
}

#[test]
fn a_reconnecting_host_gets_a_fresh_stream_and_the_pod_counts_what_it_dropped_meanwhile() {
    let sim = SimProcess::start(&[]);
    let mut first = sim.connect();
    first.pump(500);
    let last_before = first
        .inputs
        .last()
        .expect("reports before the replug")
        .report;
    drop(first);
    std::thread::sleep(std::time::Duration::from_millis(500));
    let mut second = sim.connect();
    second.pump(500);
    let first_after = second
        .inputs
        .first()
        .expect("reports after the replug")
        .report;
    let gap = seq_of(&first_after) - seq_of(&last_before) - 1;
    assert!(
        gap >= 50,
        "about 100 reports were generated with no host, gap {gap}"
    );
    let counted = dropped_count_of(&first_after).wrapping_sub(dropped_count_of(&last_before));
    // The pod counts every report it generated with no host; at most the few in flight at the
    // moment of the unplug are lost on the link instead.
    assert!(
        u32::from(counted) <= gap && u32::from(counted) + 5 >= gap,
        "counted {counted} of gap {gap}"
    );
    assert!(
        first_after[2] & (1 << 3) != 0 || counted == 0,
        "SAMPLES_DROPPED flag after drops"
    );
}

#[test]
fn truth_log_records_every_generated_report_with_the_pod_clock_running_fast() {
    let dir = std::env::temp_dir().join(format!("pod-sim-truth-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("truth.csv");
    let sim = SimProcess::start(&[
        "--clock-ppm",
        "500",
        "--jitter-us",
        "800",
        "--truth-log",
        log.to_str().unwrap(),
    ]);
    let mut host = sim.connect();
    host.pump(2000);
    drop(sim);
    let text = std::fs::read_to_string(&log).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("seq,t_pod_us,t_host_ns"));
    let rows: Vec<(u32, u64, u64)> = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
            )
        })
        .collect();
    assert!(rows.len() > 200);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(
            r.0 as usize, i,
            "one row per generated report, in seq order"
        );
    }
    // Pod time against true time: slope 1 + 500 ppm.
    let (a, b) = (rows[0], rows[rows.len() - 1]);
    let slope = (b.1 - a.1) as f64 * 1000.0 / (b.2 - a.2) as f64;
    assert!((slope - 1.0005).abs() < 2e-6, "pod clock slope {slope}");
    // Each received report matches its truth row, and arrived after its sample time, never more than
    // the jitter plus scheduling later on average.
    let mut lateness_ns = Vec::new();
    for r in &host.inputs {
        let row = rows[seq_of(&r.report) as usize];
        assert_eq!(t_pod_us_of(&r.report), row.1);
        assert!(
            r.t_host_ns >= row.2,
            "a report arrived before its sample was taken"
        );
        lateness_ns.push(r.t_host_ns - row.2);
    }
    lateness_ns.sort_unstable();
    let median_us = lateness_ns[lateness_ns.len() / 2] / 1000;
    assert!(
        median_us >= 200,
        "uniform 0..800 us jitter has a median near 400 us, got {median_us}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn saved_calibration_survives_a_restart_through_the_flash_file() {
    let dir = std::env::temp_dir().join(format!("pod-sim-flash-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let flash = dir.join("flash.bin");
    let _ = std::fs::remove_file(&flash);
    {
        let sim = SimProcess::start(&["--flash", flash.to_str().unwrap()]);
        let mut host = sim.connect();
        let info = host.get_feature(0x02);
        assert_eq!(info[14], 0, "a fresh pod is unassigned");
        assert!(
            info[40] & (1 << 3) != 0,
            "a blank flash sector is reported invalid"
        );
        host.command(1, 7, &[6]); // SET_BODY_LOCATION right lower leg
        host.command(6, 8, &[]); // SAVE_CALIBRATION
        let result = wait_for(std::time::Duration::from_secs(5), || {
            let r = host.get_feature(0x04);
            (r[2] == 8 && r[3] != 1).then_some(r) // token 8, no longer PENDING
        })
        .expect("COMMAND_RESULT of the save");
        assert_eq!((result[1], result[3]), (6, 0), "SAVE_CALIBRATION ok");
    }
    assert_eq!(
        std::fs::read(&flash).unwrap().len(),
        52,
        "one calibration record written"
    );
    let sim = SimProcess::start(&["--flash", flash.to_str().unwrap()]);
    let mut host = sim.connect();
    let info = host.get_feature(0x02);
    assert_eq!(info[14], 6, "the location came back from flash");
    assert!(
        info[40] & (1 << 2) != 0 && info[40] & (1 << 3) == 0,
        "loaded from flash, valid"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn replays_a_raw_csv_file_in_real_time() {
    let dir = std::env::temp_dir().join(format!("pod-sim-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("spin.csv");
    // A pod spinning about its z axis at 1 rad/s, lying flat.
    let mut text = String::from("t_s,gx_rps,gy_rps,gz_rps,ax_mps2,ay_mps2,az_mps2\n");
    for k in 0..1000 {
        text.push_str(&format!("{},0,0,1.0,0,0,9.80665\n", k as f64 * 0.004));
    }
    std::fs::write(&csv, text).unwrap();
    let sim = SimProcess::start(&["--motion", csv.to_str().unwrap()]);
    let mut host = sim.connect();
    host.pump(1000);
    let last = SampleReport::decode(&host.inputs.last().unwrap().report).unwrap();
    // The rate comes through the chip's 8.192 LSB/dps quantisation and the pod's bias estimate.
    assert!(
        (last.gyr_sensor_rps[2] - 1.0).abs() < 0.02,
        "{:?}",
        last.gyr_sensor_rps
    );
    assert!(last.gyr_sensor_rps[0].abs() < 0.02 && last.gyr_sensor_rps[1].abs() < 0.02);
    let _ = std::fs::remove_dir_all(&dir);
}
