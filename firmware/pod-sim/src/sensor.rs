//! The simulated IMU's errors: white noise, a constant turn-on gyro bias, temperature, full-scale clipping.
//!
//! Figures are the ICM-45686 datasheet's order of magnitude at 400 Hz ODR: gyro noise density
//! ~0.0038 dps/sqrt(Hz) and accelerometer ~70 ug/sqrt(Hz) over a ~200 Hz bandwidth, full scales
//! +-4000 dps and +-32 g. The turn-on gyro bias is drawn once per seed (up to +-0.5 dps per axis, a
//! typical uncalibrated MEMS offset) so the pod's rest/motion bias estimation has something to find.

use crate::geom::Vec3;
use crate::motion::{TrueImu, GRAVITY_MPS2};
use crate::rng::SimRng;

/// Gyro white noise at 400 Hz (rad/s, 1 sigma): 0.0038 dps/sqrt(Hz) * sqrt(200 Hz).
pub const GYR_NOISE_RPS: f64 = 0.0038 * 14.142 * core::f64::consts::PI / 180.0;
/// Accelerometer white noise at 400 Hz (m/s^2, 1 sigma): 70 ug/sqrt(Hz) * sqrt(200 Hz).
pub const ACC_NOISE_MPS2: f64 = 70e-6 * 14.142 * GRAVITY_MPS2;
/// Largest turn-on gyro bias per axis (rad/s): 0.5 dps.
pub const GYR_BIAS_MAX_RPS: f64 = 0.5 * core::f64::consts::PI / 180.0;
/// Gyro full scale (rad/s): 4000 dps.
pub const GYR_FULL_SCALE_RPS: f64 = 4000.0 * core::f64::consts::PI / 180.0;
/// Accelerometer full scale (m/s^2): 32 g.
pub const ACC_FULL_SCALE_MPS2: f64 = 32.0 * GRAVITY_MPS2;

/// One measured sample, as the IMU would deliver it (before any quantisation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measured {
    /// Angular rate with bias and noise, clipped to full scale.
    pub gyr_sensor_rps: Vec3,
    /// Specific force with noise, clipped to full scale.
    pub acc_sensor_mps2: Vec3,
    /// Die temperature.
    pub temperature_c: f64,
    /// An accelerometer axis reached full scale.
    pub acc_over_range: bool,
    /// A gyro axis reached full scale.
    pub gyr_over_range: bool,
}

/// Error model of one IMU.
#[derive(Clone, Debug)]
pub struct ImuModel {
    rng: SimRng,
    gyr_bias_rps: Vec3,
    /// Whether to add noise and bias (off for recorded data, which has its own).
    add_errors: bool,
}

impl ImuModel {
    /// A model whose bias and noise come from `seed`; `add_errors` false passes readings through.
    pub fn new(seed: u64, add_errors: bool) -> Self {
        let mut rng = SimRng::new(seed, 1);
        let gyr_bias_rps = [0; 3].map(|_| rng.uniform_range(-GYR_BIAS_MAX_RPS, GYR_BIAS_MAX_RPS));
        ImuModel {
            rng,
            gyr_bias_rps,
            add_errors,
        }
    }

    /// The constant gyro bias this IMU adds (zero when errors are off).
    pub fn gyr_bias_rps(&self) -> Vec3 {
        if self.add_errors {
            self.gyr_bias_rps
        } else {
            [0.0; 3]
        }
    }

    /// What the IMU reads for `truth` at `t_s` seconds after power-on.
    pub fn measure(&mut self, truth: &TrueImu, t_s: f64) -> Measured {
        let mut gyr = truth.gyr_sensor_rps;
        let mut acc = truth.acc_sensor_mps2;
        if self.add_errors {
            for (g, b) in gyr.iter_mut().zip(self.gyr_bias_rps) {
                *g += b + GYR_NOISE_RPS * self.rng.normal();
            }
            for a in acc.iter_mut() {
                *a += ACC_NOISE_MPS2 * self.rng.normal();
            }
        }
        let gyr_over_range = gyr.iter().any(|g| g.abs() >= GYR_FULL_SCALE_RPS);
        let acc_over_range = acc.iter().any(|a| a.abs() >= ACC_FULL_SCALE_MPS2);
        Measured {
            gyr_sensor_rps: gyr.map(|g| g.clamp(-GYR_FULL_SCALE_RPS, GYR_FULL_SCALE_RPS)),
            acc_sensor_mps2: acc.map(|a| a.clamp(-ACC_FULL_SCALE_MPS2, ACC_FULL_SCALE_MPS2)),
            // The die warms from 25 to 31 degC over the first minutes after power-on.
            temperature_c: 31.0 - 6.0 * (-t_s / 120.0).exp(),
            acc_over_range,
            gyr_over_range,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bias_is_seeded_and_noise_has_the_datasheet_spread() {
        let truth = TrueImu {
            gyr_sensor_rps: [0.1, 0.0, -0.2],
            acc_sensor_mps2: [0.0, 0.0, GRAVITY_MPS2],
        };
        let mut a = ImuModel::new(5, true);
        let b = ImuModel::new(5, true);
        assert_eq!(a.gyr_bias_rps(), b.gyr_bias_rps());
        assert_ne!(a.gyr_bias_rps(), ImuModel::new(6, true).gyr_bias_rps());
        let n = 50_000;
        let mut sum = 0.0;
        let mut sum_sq = 0.0;
        for k in 0..n {
            let x =
                a.measure(&truth, k as f64 / 400.0).gyr_sensor_rps[0] - 0.1 - a.gyr_bias_rps()[0];
            sum += x;
            sum_sq += x * x;
        }
        let sd = (sum_sq / n as f64 - (sum / n as f64).powi(2)).sqrt();
        assert!((sd / GYR_NOISE_RPS - 1.0).abs() < 0.03, "{sd}");
        assert!((sum / n as f64).abs() < 3.0 * GYR_NOISE_RPS / (n as f64).sqrt() * 2.0);
    }

    #[test]
    fn clipping_sets_the_over_range_flags() {
        let mut m = ImuModel::new(1, false);
        let truth = TrueImu {
            gyr_sensor_rps: [80.0, 0.0, 0.0],
            acc_sensor_mps2: [0.0, 400.0, 0.0],
        };
        let out = m.measure(&truth, 0.0);
        assert!(out.gyr_over_range && out.acc_over_range);
        assert_eq!(out.gyr_sensor_rps[0], GYR_FULL_SCALE_RPS);
        assert_eq!(out.acc_sensor_mps2[1], ACC_FULL_SCALE_MPS2);
        let calm = m.measure(
            &TrueImu {
                gyr_sensor_rps: [1.0; 3],
                acc_sensor_mps2: [9.8; 3],
            },
            0.0,
        );
        assert!(!calm.gyr_over_range && !calm.acc_over_range);
    }
}
