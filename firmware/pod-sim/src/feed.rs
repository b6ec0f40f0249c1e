//! The IMU feed: motion source plus the IMU's error model, turned into the `RawSample` the pod's
//! fusion takes (f32, SI units, sensor frame, stamped with the pod clock).

use crate::motion::MotionSource;
use crate::sensor::ImuModel;
use pod_core::pod::RawSample;

/// Where a pod's samples come from.
pub struct ImuFeed {
    motion: Box<dyn MotionSource>,
    model: ImuModel,
}

impl ImuFeed {
    /// A feed of `motion` through `model`.
    pub fn new(motion: Box<dyn MotionSource>, model: ImuModel) -> Self {
        ImuFeed { motion, model }
    }

    /// The sample the IMU takes `t_s` seconds after power-on, stamped `t_pod_us` by the pod clock.
    pub fn sample(&mut self, t_s: f64, t_pod_us: u64) -> RawSample {
        let truth = self.motion.true_imu(t_s);
        let m = self.model.measure(&truth, t_s);
        RawSample {
            t_us: t_pod_us,
            gyr_sensor_rps: m.gyr_sensor_rps.map(|v| v as f32),
            acc_sensor_mps2: m.acc_sensor_mps2.map(|v| v as f32),
            temperature_c: m.temperature_c as f32,
            acc_over_range: m.acc_over_range,
            gyr_over_range: m.gyr_over_range,
        }
    }
}
