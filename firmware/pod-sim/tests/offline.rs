//! Offline mode: a raw CSV of the walk generator (with noise and bias) through the pod pipeline as
//! fast as possible; the reports are exact in number and timing, and the pod's fused inclination
//! follows the generator's true orientation.

mod common;

use common::*;
use pod_sim::geom;
use pod_sim::motion::{MotionSource, Site, Walk};
use pod_sim::raw_csv::RAW_CSV_HEADER;
use pod_sim::sensor::ImuModel;
use std::fmt::Write as _;
use std::process::Command;

/// Gravity direction ("up") in the sensor frame for a world-from-sensor quaternion (w, x, y, z).
fn up_in_sensor(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    // Third row of the rotation matrix: R^T e_z.
    [
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

#[test]
fn offline_reports_are_exact_and_the_fusion_tracks_the_walk() {
    let dir = std::env::temp_dir().join(format!("pod-sim-offline-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (raw, out) = (dir.join("raw.csv"), dir.join("out.bin"));
    let mut walk = Walk::new(Site::LeftForearm);
    let mut model = ImuModel::new(21, true);
    let rate_hz = 400.0;
    let n = 60 * 400;
    let mut text = format!("{RAW_CSV_HEADER}\n");
    for k in 0..n {
        let t_s = k as f64 / rate_hz;
        let m = model.measure(&walk.true_imu(t_s), t_s);
        let (g, a) = (m.gyr_sensor_rps, m.acc_sensor_mps2);
        writeln!(
            text,
            "{t_s:.6},{},{},{},{},{},{}",
            g[0], g[1], g[2], a[0], a[1], a[2]
        )
        .unwrap();
    }
    std::fs::write(&raw, text).unwrap();
    let status = Command::new(env!("CARGO_BIN_EXE_pod-sim"))
        .args([
            "--raw",
            raw.to_str().unwrap(),
            "--offline",
            "--out",
            out.to_str().unwrap(),
        ])
        .args(["--report-rate-hz", "100"])
        .status()
        .unwrap();
    assert!(status.success());
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(bytes.len() % 64, 0);
    let reports: Vec<&[u8]> = bytes.chunks_exact(64).collect();
    // 60 s at 100 Hz, give or take the first report.
    assert!(
        (reports.len() as i64 - 6000).abs() <= 1,
        "{} reports",
        reports.len()
    );
    let mut worst_late_deg: f64 = 0.0;
    for (i, r) in reports.iter().enumerate() {
        assert!(crc_ok(r));
        assert_eq!(seq_of(r) as usize, i);
        if i > 0 {
            assert_eq!(
                t_pod_us_of(r) - t_pod_us_of(reports[i - 1]),
                10_000,
                "report {i}"
            );
        }
        let t_s = t_pod_us_of(r) as f64 * 1e-6;
        if t_s < 20.0 {
            continue; // let the filter converge from its level start
        }
        let f = |o: usize| f32::from_le_bytes(r[o..o + 4].try_into().unwrap()) as f64;
        let q_pod = [f(16), f(20), f(24), f(28)];
        let up_pod = up_in_sensor(q_pod);
        let up_true = up_in_sensor(walk.quat_world_from_sensor(t_s));
        let cos = (up_pod[0] * up_true[0] + up_pod[1] * up_true[1] + up_pod[2] * up_true[2])
            .clamp(-1.0, 1.0);
        worst_late_deg = worst_late_deg.max(cos.acos().to_degrees());
        assert!(geom::norm(&up_pod) > 0.99);
    }
    eprintln!("offline walk: worst inclination error after 20 s {worst_late_deg:.3} deg");
    // The walk swings the forearm +-30 deg; the pod's inclination stays within a few degrees of the truth.
    assert!(
        worst_late_deg < 5.0,
        "inclination error up to {worst_late_deg:.2} deg"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
