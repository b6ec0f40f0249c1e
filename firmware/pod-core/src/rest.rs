//! Rest detection and the averaging behind CALIBRATE_GYRO / CALIBRATE_ACCEL.
//!
//! The detector follows VQF's rest criterion (and PROTOCOL.md's AT_REST): gyro and accelerometer stay
//! close to their own low-pass values; at rest once that has held for `rest_min_s`. It looks at
//! deviations, not absolute values, so an uncalibrated gyro bias does not prevent rest.

/// Standard gravity, m/s^2.
pub const GRAVITY_MPS2: f32 = 9.80665;

/// Rest detector settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestSettings {
    /// Largest gyro deviation from its low-pass that still counts as still, rad/s (VQF: 2 deg/s).
    pub gyr_threshold_rps: f32,
    /// Largest accelerometer deviation from its low-pass that still counts as still, m/s^2 (VQF: 0.5).
    pub acc_threshold_mps2: f32,
    /// Low-pass time constant, s.
    pub filter_tau_s: f32,
    /// How long the pod must stay still to be at rest, s.
    pub rest_min_s: f32,
}

impl Default for RestSettings {
    fn default() -> Self {
        RestSettings {
            gyr_threshold_rps: 2.0_f32.to_radians(),
            acc_threshold_mps2: 0.5,
            filter_tau_s: 0.5,
            rest_min_s: 1.5,
        }
    }
}

/// Deviation-based rest detector.
#[derive(Debug, Clone)]
pub struct RestDetector {
    settings: RestSettings,
    gyr_lp_rps: [f32; 3],
    acc_lp_mps2: [f32; 3],
    initialised: bool,
    still: bool,
    still_s: f32,
}

fn dist(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    libm::sqrtf(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
}

impl RestDetector {
    /// A detector that has seen nothing yet (not at rest).
    pub fn new(settings: RestSettings) -> Self {
        RestDetector {
            settings,
            gyr_lp_rps: [0.0; 3],
            acc_lp_mps2: [0.0; 3],
            initialised: false,
            still: false,
            still_s: 0.0,
        }
    }

    /// Feeds one sample taken `dt_s` after the previous one.
    pub fn update(&mut self, gyr_rps: [f32; 3], acc_mps2: [f32; 3], dt_s: f32) {
        if !self.initialised {
            self.gyr_lp_rps = gyr_rps;
            self.acc_lp_mps2 = acc_mps2;
            self.initialised = true;
        }
        let k = (dt_s / (self.settings.filter_tau_s + dt_s)).clamp(0.0, 1.0);
        for i in 0..3 {
            self.gyr_lp_rps[i] += k * (gyr_rps[i] - self.gyr_lp_rps[i]);
            self.acc_lp_mps2[i] += k * (acc_mps2[i] - self.acc_lp_mps2[i]);
        }
        self.still = dist(&gyr_rps, &self.gyr_lp_rps) < self.settings.gyr_threshold_rps
            && dist(&acc_mps2, &self.acc_lp_mps2) < self.settings.acc_threshold_mps2;
        self.still_s = if self.still { self.still_s + dt_s } else { 0.0 };
    }

    /// The last sample was still (no rest duration required).
    pub fn is_still(&self) -> bool {
        self.still
    }

    /// Still for at least `rest_min_s` (the AT_REST flag).
    pub fn at_rest(&self) -> bool {
        self.still && self.still_s >= self.settings.rest_min_s
    }
}

/// Which quantity a calibration averages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibKind {
    /// Gyro bias: the mean angular rate at rest.
    Gyro,
    /// Accelerometer gain of the axis aligned with gravity.
    Accel,
}

/// Outcome of one calibration step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CalibProgress {
    /// Still averaging.
    Running,
    /// Finished: the mean gyro rate (rad/s) or the mean specific force (m/s^2), sensor frame.
    Done([f32; 3]),
    /// The pod moved: the calibration is aborted.
    Moved,
}

/// Averages gyro or accelerometer samples over a fixed time while the pod stays still.
#[derive(Debug, Clone)]
pub struct CalibAverager {
    /// What is averaged.
    pub kind: CalibKind,
    start_us: u64,
    duration_us: u64,
    sum: [f64; 3],
    count: u32,
}

impl CalibAverager {
    /// Starts averaging at `now_us` for `duration_ms`.
    pub fn start(kind: CalibKind, now_us: u64, duration_ms: u16) -> Self {
        CalibAverager {
            kind,
            start_us: now_us,
            duration_us: u64::from(duration_ms) * 1000,
            sum: [0.0; 3],
            count: 0,
        }
    }

    /// Feeds one sample; `still` comes from [`RestDetector::is_still`].
    pub fn update(&mut self, t_us: u64, value: [f32; 3], still: bool) -> CalibProgress {
        if !still {
            return CalibProgress::Moved;
        }
        for (s, v) in self.sum.iter_mut().zip(value) {
            *s += f64::from(v);
        }
        self.count += 1;
        if t_us.saturating_sub(self.start_us) >= self.duration_us {
            let n = f64::from(self.count);
            CalibProgress::Done([
                (self.sum[0] / n) as f32,
                (self.sum[1] / n) as f32,
                (self.sum[2] / n) as f32,
            ])
        } else {
            CalibProgress::Running
        }
    }
}

/// Per-axis accelerometer gains after one rest pose: the axis within `max_tilt_deg` of vertical gets the
/// gain that makes its mean read exactly 1 g, the others keep `previous`. `None` if no axis is vertical
/// enough (the pose says nothing reliable about any single axis).
pub fn accel_scale_from_pose(
    mean_acc_mps2: [f32; 3],
    previous: [f32; 3],
    max_tilt_deg: f32,
) -> Option<[f32; 3]> {
    let norm = libm::sqrtf(mean_acc_mps2.iter().map(|a| a * a).sum());
    let (axis, value) = mean_acc_mps2
        .iter()
        .copied()
        .enumerate()
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))?;
    if norm <= 0.0 || value.abs() / norm < libm::cosf(max_tilt_deg.to_radians()) {
        return None;
    }
    let mut scale = previous;
    scale[axis] = GRAVITY_MPS2 / value.abs();
    Some(scale)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rest_needs_stillness_for_the_minimum_time() {
        let mut d = RestDetector::new(RestSettings::default());
        let dt = 0.0025;
        let bias = [0.02, -0.01, 0.005]; // a large uncalibrated bias must not prevent rest
        for i in 0..700 {
            d.update(bias, [0.0, 0.0, GRAVITY_MPS2], dt);
            assert!(d.is_still());
            if i < 590 {
                assert!(!d.at_rest(), "at rest early, sample {i}");
            }
            if i >= 610 {
                assert!(d.at_rest(), "not at rest, sample {i}");
            }
        }
        // A bump resets rest at once.
        d.update([0.5, 0.0, 0.0], [0.0, 0.0, GRAVITY_MPS2], dt);
        assert!(!d.is_still() && !d.at_rest());
    }

    #[test]
    fn averager_returns_mean_or_moved() {
        let mut a = CalibAverager::start(CalibKind::Gyro, 1_000_000, 500);
        let mut t = 1_000_000;
        let mut last = CalibProgress::Running;
        while last == CalibProgress::Running {
            t += 2500;
            let wiggle = if (t / 2500) % 2 == 0 { 0.001 } else { -0.001 };
            last = a.update(t, [0.01 + wiggle, -0.02, 0.0], true);
        }
        let CalibProgress::Done(mean) = last else {
            panic!("{last:?}")
        };
        assert!((mean[0] - 0.01).abs() < 1e-4 && (mean[1] + 0.02).abs() < 1e-6);
        assert!(t - 1_000_000 >= 500_000 && t - 1_000_000 < 505_000);
        let mut b = CalibAverager::start(CalibKind::Gyro, 0, 1000);
        assert_eq!(b.update(2500, [0.0; 3], false), CalibProgress::Moved);
    }

    #[test]
    fn accel_scale_only_for_a_vertical_axis() {
        let s = accel_scale_from_pose([0.1, -0.05, -9.9], [1.0; 3], 10.0).unwrap();
        assert_eq!(s[0], 1.0);
        assert!((s[2] * 9.9 - GRAVITY_MPS2).abs() < 1e-5);
        assert_eq!(accel_scale_from_pose([6.9, 0.0, 6.9], [1.0; 3], 10.0), None);
    }
}
