//! Offline mode: a raw sample file through the pod's own pipeline as fast as possible, writing the
//! SAMPLE reports back to back (to score the pod fusion on recorded data, and to synthesise training
//! data). The IMU rate is the file's median sample interval; timestamps come from the file, exactly.

use crate::raw_csv::{median_interval_s, RawRow};
use pod_core::pod::{Pod, PodSettings, RawSample};
use pod_core::protocol::Hardware;

/// What an offline run produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OfflineSummary {
    /// Samples read.
    pub samples: usize,
    /// Reports written.
    pub reports: usize,
    /// IMU rate derived from the file (Hz).
    pub imu_rate_hz: f64,
}

/// Runs `rows` through a pod reporting at `report_rate_hz`; returns the reports' bytes and a summary.
pub fn run_offline(
    rows: &[RawRow],
    report_rate_hz: u16,
    fw_version: [u8; 3],
    serial: [u8; 8],
) -> (Vec<u8>, OfflineSummary) {
    let imu_rate_hz = 1.0 / median_interval_s(rows);
    let settings = PodSettings {
        fusion_rate_hz: imu_rate_hz.round().clamp(1.0, f64::from(u16::MAX)) as u16,
        report_rate_hz,
        hardware: Hardware::Simulator,
        fw_version,
        serial,
    };
    let mut pod = Pod::new(settings, None);
    pod.set_imu_who_am_i(pod_core::icm45686::WHO_AM_I_VALUE);
    let t0_s = rows[0].t_s;
    let mut out = Vec::with_capacity(
        rows.len() * 64 * usize::from(report_rate_hz) / imu_rate_hz.max(1.0) as usize,
    );
    let mut reports = 0;
    for row in rows {
        let sample = RawSample {
            t_us: ((row.t_s - t0_s) * 1e6).round() as u64,
            gyr_sensor_rps: row.gyr_sensor_rps.map(|v| v as f32),
            acc_sensor_mps2: row.acc_sensor_mps2.map(|v| v as f32),
            temperature_c: 25.0,
            acc_over_range: false,
            gyr_over_range: false,
        };
        if let Some(report) = pod.update(&sample) {
            out.extend_from_slice(&report);
            reports += 1;
        }
    }
    (
        out,
        OfflineSummary {
            samples: rows.len(),
            reports,
            imu_rate_hz,
        },
    )
}
