//! Orientation fusion: a thin wrapper over VQF (crate `vqf-rs`, 6-axis, rest and motion bias
//! estimation) that integrates with the real measured timestep and outputs the orientation
//! `quat_world_from_sensor` and the gravity-free acceleration in the pod's world frame (z up, heading
//! fixed at start).
//!
//! VQF's filter coefficients depend on the sampling time; they are built for the nominal rate and
//! rebuilt (keeping the filter state) when the measured rate has moved away from it.

use vqf_rs::{Params, VQF};

use crate::rest::GRAVITY_MPS2;

/// Fusion settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionSettings {
    /// The IMU output data rate the filter coefficients are built for, Hz.
    pub rate_hz: f32,
    /// Relative rate change beyond which the coefficients are rebuilt (0.01 = 1 %).
    pub retune_threshold: f32,
    /// Bias uncertainty below which the on-line bias estimate counts as converged, rad/s.
    pub bias_converged_sigma_rps: f32,
}

impl Default for FusionSettings {
    fn default() -> Self {
        FusionSettings {
            rate_hz: 400.0,
            retune_threshold: 0.01,
            bias_converged_sigma_rps: 0.25_f32.to_radians(),
        }
    }
}

/// The VQF filter with the pod's conventions.
pub struct Fusion {
    settings: FusionSettings,
    vqf: VQF,
    tuned_rate_hz: f32,
    acc_world_mps2: [f32; 3],
}

fn vqf_params() -> Params {
    // VQF defaults (tau_acc 3 s, rest 1.5 s at 2 deg/s and 0.5 m/s^2, motion bias estimation on); no
    // magnetometer on the pod.
    Params {
        mag_dist_rejection_enabled: false,
        ..Params::default()
    }
}

impl Fusion {
    /// A filter at rest orientation identity, built for `settings.rate_hz`.
    pub fn new(settings: FusionSettings) -> Self {
        let ts_s = 1.0 / settings.rate_hz;
        Fusion {
            settings,
            vqf: VQF::new(ts_s, None, None, Some(vqf_params())),
            tuned_rate_hz: settings.rate_hz,
            acc_world_mps2: [0.0; 3],
        }
    }

    /// Rebuilds the coefficients for a measured rate if it differs enough from the current tuning.
    pub fn set_measured_rate_hz(&mut self, rate_hz: f32) {
        if rate_hz.is_nan() || rate_hz <= 1.0 {
            return;
        }
        let rel = (rate_hz - self.tuned_rate_hz).abs() / self.tuned_rate_hz;
        if rel < self.settings.retune_threshold {
            return;
        }
        let state = *self.vqf.state();
        self.vqf = VQF::new(1.0 / rate_hz, None, None, Some(vqf_params()));
        *self.vqf.state_mut() = state;
        self.tuned_rate_hz = rate_hz;
    }

    /// The rate the coefficients are currently built for, Hz.
    pub fn tuned_rate_hz(&self) -> f32 {
        self.tuned_rate_hz
    }

    /// One step: gyro (rad/s) and specific force (m/s^2, gravity included), sensor frame, `dt_s` after
    /// the previous sample.
    pub fn update(&mut self, gyr_sensor_rps: [f32; 3], acc_sensor_mps2: [f32; 3], dt_s: f32) {
        self.vqf.update_gyr_with_ts(gyr_sensor_rps, dt_s);
        self.vqf.update_acc(acc_sensor_mps2);
        let q = self.vqf.quat_6d();
        let acc_world = q.rotate(acc_sensor_mps2);
        self.acc_world_mps2 = [acc_world[0], acc_world[1], acc_world[2] - GRAVITY_MPS2];
    }

    /// Orientation (w, x, y, z), rotating sensor-frame vectors into the world frame.
    pub fn quat_world_from_sensor(&self) -> [f32; 4] {
        let q = self.vqf.quat_6d();
        [q.0, q.1, q.2, q.3]
    }

    /// Linear acceleration in the world frame at the last update, gravity removed, m/s^2.
    pub fn acc_world_mps2(&self) -> [f32; 3] {
        self.acc_world_mps2
    }

    /// On-line gyro bias estimate (rad/s, sensor frame) and its uncertainty (rad/s).
    pub fn bias_estimate(&self) -> ([f32; 3], f32) {
        self.vqf.bias_estimate()
    }

    /// Whether the bias uncertainty is below the converged threshold.
    pub fn bias_converged(&self) -> bool {
        self.bias_estimate().1 < self.settings.bias_converged_sigma_rps
    }

    /// VQF's own rest detection.
    pub fn rest_detected(&self) -> bool {
        self.vqf.rest_detected()
    }

    /// Sets the bias estimate (e.g. after a calibration has changed what is subtracted upstream).
    pub fn set_bias_estimate(&mut self, bias_rps: [f32; 3], sigma_rps: Option<f32>) {
        self.vqf.set_bias_estimate(bias_rps, sigma_rps);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rotate(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
        vqf_rs::Quaternion(q[0], q[1], q[2], q[3]).rotate(v)
    }

    #[test]
    fn tilted_at_rest_finds_gravity_and_removes_it() {
        let mut f = Fusion::new(FusionSettings::default());
        // Sensor tilted 30 deg about x: gravity reaction appears on +y and +z.
        let a = 30f32.to_radians();
        let acc = [0.0, GRAVITY_MPS2 * a.sin(), GRAVITY_MPS2 * a.cos()];
        for _ in 0..4000 {
            f.update([0.0; 3], acc, 0.0025);
        }
        let up_in_world = rotate(f.quat_world_from_sensor(), acc);
        assert!(up_in_world[0].abs() < 0.01 && up_in_world[1].abs() < 0.01);
        assert!((up_in_world[2] - GRAVITY_MPS2).abs() < 0.01);
        let lin = f.acc_world_mps2();
        assert!(lin.iter().all(|x| x.abs() < 0.01), "{lin:?}");
        assert!(f.rest_detected());
    }

    #[test]
    fn integrates_with_the_given_timestep() {
        // 90 deg/s about z for 1 s, sampled at a real 387 Hz while tuned for 400 Hz: the measured dt
        // must be what gets integrated.
        let mut f = Fusion::new(FusionSettings::default());
        let dt = 1.0 / 387.0;
        for _ in 0..387 {
            f.update([0.0, 0.0, 90f32.to_radians()], [0.0, 0.0, GRAVITY_MPS2], dt);
        }
        let x_axis = rotate(f.quat_world_from_sensor(), [1.0, 0.0, 0.0]);
        let yaw_deg = libm::atan2f(x_axis[1], x_axis[0]).to_degrees();
        assert!((yaw_deg - 90.0).abs() < 0.5, "yaw {yaw_deg}");
    }

    #[test]
    fn estimates_gyro_bias_at_rest_and_retunes_keeping_state() {
        let mut f = Fusion::new(FusionSettings::default());
        let bias = [0.01, -0.005, 0.003];
        for i in 0..(400 * 20) {
            if i == 400 * 5 {
                f.set_measured_rate_hz(409.6);
                assert_eq!(f.tuned_rate_hz(), 409.6);
            }
            f.update(bias, [0.0, 0.0, GRAVITY_MPS2], 1.0 / 409.6);
        }
        let (est, sigma) = f.bias_estimate();
        for i in 0..3 {
            assert!((est[i] - bias[i]).abs() < 0.0005, "{est:?}");
        }
        assert!(f.bias_converged(), "sigma {sigma}");
        // Small changes do not retune.
        f.set_measured_rate_hz(410.0);
        assert_eq!(f.tuned_rate_hz(), 409.6);
    }
}
