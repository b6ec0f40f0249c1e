//! Built-in motion generators: the true (noise-free) angular rate and specific force a pod's IMU sees.
//!
//! `walk` is a body segment of a person walking a 4 m circle at 1.2 m/s with a 0.9 Hz stride: the
//! segment's orientation is `Rz(heading + yaw(t)) * Ry(pitch(t)) * Rx(roll(t)) * mount`, each angle a
//! sinusoid of the gait phase with amplitudes typical of that body site (a lower leg swings +-40 deg, the
//! pelvis tilts a few degrees), and the sensor sits on a lever from the segment's pivot, so it feels
//! tangential and centripetal acceleration as well as the body's bob and turn. The output is physically
//! consistent by construction: the gyro is the analytic body rate of that orientation, and the
//! accelerometer is `R^T (a_world + g)` with `a_world` the second derivative of the sensor's position.

use crate::geom::{self, Mat3, Quat, Vec3};

/// Standard gravity, as PROTOCOL.md removes it (m/s^2).
pub const GRAVITY_MPS2: f64 = 9.80665;

/// What an ideal IMU would measure at one instant, in the sensor frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrueImu {
    /// Angular rate of the sensor relative to the world, sensor frame.
    pub gyr_sensor_rps: Vec3,
    /// Specific force (what an accelerometer reads, gravity included), sensor frame.
    pub acc_sensor_mps2: Vec3,
}

/// Body sites the generator knows; they set the gait amplitudes and the sensor mounting.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Site {
    /// Pelvis, or any site without a table entry.
    Pelvis,
    /// Head.
    Head,
    /// Left forearm.
    LeftForearm,
    /// Right forearm.
    RightForearm,
    /// Left lower leg.
    LeftLowerLeg,
    /// Right lower leg.
    RightLowerLeg,
}

impl Site {
    /// The site of a PROTOCOL.md body location value (0 unassigned walks like a pelvis).
    pub fn from_location(location: u8) -> Self {
        match location {
            2 => Site::Head,
            3 => Site::LeftForearm,
            4 => Site::RightForearm,
            5 => Site::LeftLowerLeg,
            6 => Site::RightLowerLeg,
            _ => Site::Pelvis,
        }
    }
}

/// Gait amplitudes and geometry of one body segment.
#[derive(Clone, Copy, Debug)]
struct SegmentGait {
    pitch0_rad: f64,
    pitch_amp_rad: f64,
    roll_amp_rad: f64,
    yaw_amp_rad: f64,
    /// Gait phase offset (left and right limbs are half a stride apart).
    phase_rad: f64,
    /// Sensor position relative to the segment's pivot, segment frame.
    lever_m: Vec3,
    /// Height of the segment's pivot above the floor.
    pivot_height_m: f64,
    /// How the sensor is strapped on: segment-from-sensor rotation angles (x, y, z).
    mount_xyz_rad: Vec3,
}

fn gait_of(site: Site) -> SegmentGait {
    let deg = core::f64::consts::PI / 180.0;
    let pi = core::f64::consts::PI;
    match site {
        Site::Pelvis => SegmentGait {
            pitch0_rad: 3.0 * deg,
            pitch_amp_rad: 4.0 * deg,
            roll_amp_rad: 5.0 * deg,
            yaw_amp_rad: 7.0 * deg,
            phase_rad: 0.0,
            lever_m: [-0.1, 0.0, 0.0],
            pivot_height_m: 1.0,
            mount_xyz_rad: [0.0, -90.0 * deg, 10.0 * deg],
        },
        Site::Head => SegmentGait {
            pitch0_rad: -5.0 * deg,
            pitch_amp_rad: 4.0 * deg,
            roll_amp_rad: 3.0 * deg,
            yaw_amp_rad: 12.0 * deg,
            phase_rad: 0.5,
            lever_m: [0.0, 0.0, 0.12],
            pivot_height_m: 1.55,
            mount_xyz_rad: [0.0, 0.0, 0.0],
        },
        Site::LeftForearm | Site::RightForearm => SegmentGait {
            pitch0_rad: -20.0 * deg,
            pitch_amp_rad: 30.0 * deg,
            roll_amp_rad: 10.0 * deg,
            yaw_amp_rad: 8.0 * deg,
            phase_rad: if site == Site::LeftForearm { pi } else { 0.0 },
            lever_m: [0.0, 0.0, -0.2],
            pivot_height_m: 1.1,
            mount_xyz_rad: [90.0 * deg, 0.0, 30.0 * deg],
        },
        Site::LeftLowerLeg | Site::RightLowerLeg => SegmentGait {
            pitch0_rad: 10.0 * deg,
            pitch_amp_rad: 40.0 * deg,
            roll_amp_rad: 5.0 * deg,
            yaw_amp_rad: 5.0 * deg,
            phase_rad: if site == Site::LeftLowerLeg { 0.0 } else { pi },
            lever_m: [0.05, 0.0, -0.25],
            pivot_height_m: 0.5,
            mount_xyz_rad: [-90.0 * deg, 0.0, 180.0 * deg],
        },
    }
}

/// Stride frequency of the walk (Hz).
const STRIDE_HZ: f64 = 0.9;
/// Walking speed (m/s) and circle radius (m): the heading turns at speed / radius.
const WALK_SPEED_MPS: f64 = 1.2;
const CIRCLE_RADIUS_M: f64 = 4.0;
/// Vertical bob of the body, twice per stride (m).
const BOB_AMP_M: f64 = 0.025;
/// Step of the central difference for the sensor's acceleration (s); the error is ~1e-6 m/s^2.
const ACC_DIFF_STEP_S: f64 = 1e-3;

/// A generator of true IMU readings.
pub trait MotionSource {
    /// The ideal readings at `t_s` seconds after the start.
    fn true_imu(&mut self, t_s: f64) -> TrueImu;
}

/// A pod lying still, tilted on a table.
#[derive(Clone, Debug)]
pub struct Still {
    rot_world_from_sensor: Mat3,
}

impl Still {
    /// A pod at rest with a fixed tilt that puts gravity on all three axes.
    pub fn new() -> Self {
        let rot = geom::mat_mul(
            &geom::rot_z(0.7),
            &geom::mat_mul(&geom::rot_y(0.15), &geom::rot_x(-0.1)),
        );
        Still {
            rot_world_from_sensor: rot,
        }
    }
}

impl Default for Still {
    fn default() -> Self {
        Self::new()
    }
}

impl MotionSource for Still {
    fn true_imu(&mut self, _t_s: f64) -> TrueImu {
        let g_world = [0.0, 0.0, GRAVITY_MPS2];
        TrueImu {
            gyr_sensor_rps: [0.0; 3],
            acc_sensor_mps2: geom::mat_vec(&geom::transpose(&self.rot_world_from_sensor), &g_world),
        }
    }
}

/// A body segment of a person walking in a circle.
#[derive(Clone, Debug)]
pub struct Walk {
    gait: SegmentGait,
    rot_segment_from_sensor: Mat3,
}

/// Euler angles (ZYX) of the segment and their time derivatives.
struct Angles {
    yaw_rad: f64,
    pitch_rad: f64,
    roll_rad: f64,
    yaw_rate_rps: f64,
    pitch_rate_rps: f64,
    roll_rate_rps: f64,
}

impl Walk {
    /// The walk of the segment at `site`.
    pub fn new(site: Site) -> Self {
        let gait = gait_of(site);
        let [mx, my, mz] = gait.mount_xyz_rad;
        let mount = geom::mat_mul(
            &geom::rot_x(mx),
            &geom::mat_mul(&geom::rot_y(my), &geom::rot_z(mz)),
        );
        Walk {
            gait,
            rot_segment_from_sensor: mount,
        }
    }

    fn angles(&self, t_s: f64) -> Angles {
        let g = &self.gait;
        let w = 2.0 * core::f64::consts::PI * STRIDE_HZ;
        let phase = w * t_s + g.phase_rad;
        let turn_rps = WALK_SPEED_MPS / CIRCLE_RADIUS_M;
        // Roll and yaw of a segment follow the stride; pitch leads roll by a quarter stride, as hip
        // flexion leads the pelvic list in gait.
        Angles {
            yaw_rad: turn_rps * t_s + core::f64::consts::FRAC_PI_2 + g.yaw_amp_rad * phase.sin(),
            yaw_rate_rps: turn_rps + g.yaw_amp_rad * w * phase.cos(),
            pitch_rad: g.pitch0_rad + g.pitch_amp_rad * (phase + 0.5).sin(),
            pitch_rate_rps: g.pitch_amp_rad * w * (phase + 0.5).cos(),
            roll_rad: g.roll_amp_rad * (phase - 1.0).sin(),
            roll_rate_rps: g.roll_amp_rad * w * (phase - 1.0).cos(),
        }
    }

    fn rot_world_from_segment(&self, t_s: f64) -> Mat3 {
        let a = self.angles(t_s);
        geom::mat_mul(
            &geom::rot_z(a.yaw_rad),
            &geom::mat_mul(&geom::rot_y(a.pitch_rad), &geom::rot_x(a.roll_rad)),
        )
    }

    /// The true sensor orientation at `t_s`.
    pub fn rot_world_from_sensor(&self, t_s: f64) -> Mat3 {
        geom::mat_mul(
            &self.rot_world_from_segment(t_s),
            &self.rot_segment_from_sensor,
        )
    }

    /// The true sensor orientation at `t_s` as a quaternion (w, x, y, z).
    pub fn quat_world_from_sensor(&self, t_s: f64) -> Quat {
        geom::quat_from_mat(&self.rot_world_from_sensor(t_s))
    }

    /// The sensor's position in the world at `t_s`.
    pub fn position_world_m(&self, t_s: f64) -> Vec3 {
        let turn_rps = WALK_SPEED_MPS / CIRCLE_RADIUS_M;
        let bob_phase = 2.0 * 2.0 * core::f64::consts::PI * STRIDE_HZ * t_s;
        let pivot = [
            CIRCLE_RADIUS_M * (turn_rps * t_s).cos(),
            CIRCLE_RADIUS_M * (turn_rps * t_s).sin(),
            self.gait.pivot_height_m + BOB_AMP_M * bob_phase.sin(),
        ];
        geom::add(
            &pivot,
            &geom::mat_vec(&self.rot_world_from_segment(t_s), &self.gait.lever_m),
        )
    }

    /// The sensor's acceleration in the world at `t_s` (gravity not included).
    pub fn acc_world_mps2(&self, t_s: f64) -> Vec3 {
        let h = ACC_DIFF_STEP_S;
        let before = self.position_world_m(t_s - h);
        let at = self.position_world_m(t_s);
        let after = self.position_world_m(t_s + h);
        [0, 1, 2].map(|i| (before[i] - 2.0 * at[i] + after[i]) / (h * h))
    }

    /// The true angular rate in the sensor frame at `t_s`.
    pub fn gyr_sensor_rps(&self, t_s: f64) -> Vec3 {
        let a = self.angles(t_s);
        let (sr, cr) = a.roll_rad.sin_cos();
        let (sp, cp) = a.pitch_rad.sin_cos();
        // Body rate of a ZYX (yaw, pitch, roll) rotation, in the segment frame.
        let omega_segment = [
            a.roll_rate_rps - a.yaw_rate_rps * sp,
            a.pitch_rate_rps * cr + a.yaw_rate_rps * cp * sr,
            -a.pitch_rate_rps * sr + a.yaw_rate_rps * cp * cr,
        ];
        geom::mat_vec(
            &geom::transpose(&self.rot_segment_from_sensor),
            &omega_segment,
        )
    }
}

impl MotionSource for Walk {
    fn true_imu(&mut self, t_s: f64) -> TrueImu {
        let rot = self.rot_world_from_sensor(t_s);
        let specific_force_world = geom::add(&self.acc_world_mps2(t_s), &[0.0, 0.0, GRAVITY_MPS2]);
        TrueImu {
            gyr_sensor_rps: self.gyr_sensor_rps(t_s),
            acc_sensor_mps2: geom::mat_vec(&geom::transpose(&rot), &specific_force_world),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SITES: [Site; 6] = [
        Site::Pelvis,
        Site::Head,
        Site::LeftForearm,
        Site::RightForearm,
        Site::LeftLowerLeg,
        Site::RightLowerLeg,
    ];

    #[test]
    fn integrated_gyro_follows_the_generator_orientation() {
        for site in SITES {
            let mut walk = Walk::new(site);
            let dt_s = 1.0 / 400.0;
            let mut q = walk.quat_world_from_sensor(0.0);
            let mut worst_rad: f64 = 0.0;
            for k in 0..(20 * 400) {
                let t_s = k as f64 * dt_s;
                // Midpoint rate: second-order accurate, like the IMU's own averaging.
                let omega = walk.true_imu(t_s + dt_s / 2.0).gyr_sensor_rps;
                q = geom::quat_integrate_body_rate(&q, &omega, dt_s);
                let truth = walk.quat_world_from_sensor(t_s + dt_s);
                worst_rad = worst_rad.max(geom::quat_angle_between_rad(&q, &truth));
            }
            assert!(
                worst_rad < 1e-3,
                "{site:?}: integrated gyro drifted {worst_rad} rad from the truth"
            );
        }
    }

    #[test]
    fn accelerometer_double_integrates_to_the_generator_position() {
        for site in SITES {
            let mut walk = Walk::new(site);
            let dt_s = 1.0 / 400.0;
            let h = 1e-6;
            let p0 = walk.position_world_m(0.0);
            let v0 = geom::scale(
                &geom::add(
                    &walk.position_world_m(h),
                    &geom::scale(&walk.position_world_m(-h), -1.0),
                ),
                0.5 / h,
            );
            // Stormer-Verlet from the exact first step: the world acceleration is recovered from what the
            // accelerometer reads (R * f - g), independently of how the generator computed it.
            let world_acc = |walk: &mut Walk, t_s: f64| {
                let f = walk.true_imu(t_s).acc_sensor_mps2;
                let a = geom::mat_vec(&walk.rot_world_from_sensor(t_s), &f);
                [a[0], a[1], a[2] - GRAVITY_MPS2]
            };
            let a0 = world_acc(&mut walk, 0.0);
            let mut prev = p0;
            let mut cur = [0, 1, 2].map(|i| p0[i] + v0[i] * dt_s + 0.5 * a0[i] * dt_s * dt_s);
            let mut worst_m: f64 = 0.0;
            for k in 1..(5 * 400) {
                let t_s = k as f64 * dt_s;
                let a = world_acc(&mut walk, t_s);
                let next = [0, 1, 2].map(|i| 2.0 * cur[i] - prev[i] + a[i] * dt_s * dt_s);
                prev = cur;
                cur = next;
                let truth = walk.position_world_m(t_s + dt_s);
                let err = geom::norm(&geom::add(&cur, &geom::scale(&truth, -1.0)));
                worst_m = worst_m.max(err);
            }
            assert!(
                worst_m < 2e-3,
                "{site:?}: double-integrated accel is {worst_m} m off the position"
            );
        }
    }

    #[test]
    fn walk_rates_and_accelerations_are_those_of_a_walking_person() {
        for site in SITES {
            let mut walk = Walk::new(site);
            let mut peak_gyr_rps: f64 = 0.0;
            let mut peak_acc_mps2: f64 = 0.0;
            let mut axes_moving = [0.0f64; 3];
            for k in 0..(10 * 400) {
                let m = walk.true_imu(k as f64 / 400.0);
                peak_gyr_rps = peak_gyr_rps.max(geom::norm(&m.gyr_sensor_rps));
                peak_acc_mps2 = peak_acc_mps2.max(geom::norm(&m.acc_sensor_mps2));
                for (axis, rate) in axes_moving.iter_mut().zip(m.gyr_sensor_rps) {
                    *axis = axis.max(rate.abs());
                }
            }
            // Walking: a few hundred deg/s at most, under 4 g, and rotation about more than one axis.
            assert!(
                peak_gyr_rps > 0.3 && peak_gyr_rps < 8.0,
                "{site:?}: peak rate {peak_gyr_rps}"
            );
            assert!(
                peak_acc_mps2 > GRAVITY_MPS2 && peak_acc_mps2 < 40.0,
                "{site:?}: {peak_acc_mps2}"
            );
            assert!(
                axes_moving.iter().filter(|r| **r > 0.05).count() >= 2,
                "{site:?}: {axes_moving:?}"
            );
        }
    }

    #[test]
    fn still_reads_only_gravity() {
        let m = Still::new().true_imu(3.0);
        assert_eq!(m.gyr_sensor_rps, [0.0; 3]);
        assert!((geom::norm(&m.acc_sensor_mps2) - GRAVITY_MPS2).abs() < 1e-12);
        assert!(m.acc_sensor_mps2.iter().all(|a| a.abs() > 0.1));
    }
}
