//! The IMU feed, the faithful way: the motion source and the IMU error model drive pod-core's fake
//! ICM-45686 (`pod_core::sim_bus`), and the firmware's own driver (`pod_core::icm45686`) configures it
//! over the fake I2C bus and reads its FIFO, so every sample the pod fuses went through the chip's
//! ODR timing, 16-bit quantisation (1024 LSB/g, 8.192 LSB/dps) and FIFO packet format.

use crate::motion::MotionSource;
use crate::sensor::ImuModel;
use core::future::Future;
use pod_core::icm45686::{self, Icm45686, ImuSample, ADDRESS_AD0_LOW};
use pod_core::sim_bus::{SimBus, SimBusError, SimMotion, SimSample};

/// Driver errors over the fake bus.
pub type ImuError = icm45686::Error<SimBusError>;

/// Runs a future that never waits (the fake bus answers at once) to completion.
pub fn block_on<F: Future>(future: F) -> F::Output {
    let mut future = core::pin::pin!(future);
    let mut cx = core::task::Context::from_waker(core::task::Waker::noop());
    loop {
        if let core::task::Poll::Ready(v) = future.as_mut().poll(&mut cx) {
            return v;
        }
    }
}

/// The driver's reset-poll delay: the fake chip resets instantly, so no time needs to pass.
struct NoDelay;

impl embedded_hal_async::delay::DelayNs for NoDelay {
    async fn delay_ns(&mut self, _ns: u32) {}
}

/// What the fake chip samples: motion through the error model.
struct ModelledMotion {
    motion: Box<dyn MotionSource>,
    model: ImuModel,
}

impl SimMotion for ModelledMotion {
    fn sample(&mut self, t_us: u64) -> SimSample {
        let t_s = t_us as f64 * 1e-6;
        let m = self.model.measure(&self.motion.true_imu(t_s), t_s);
        SimSample {
            gyr_sensor_rps: m.gyr_sensor_rps.map(|v| v as f32),
            acc_sensor_mps2: m.acc_sensor_mps2.map(|v| v as f32),
            temperature_c: m.temperature_c as f32,
        }
    }
}

/// Samples read from the FIFO in one poll (the pod polls every ODR tick, so normally one).
pub const MAX_SAMPLES_PER_POLL: usize = 16;

/// The simulated IMU behind the real driver.
pub struct ImuFeed {
    driver: Icm45686<SimBus<ModelledMotion>>,
    odr_hz: f32,
    buf: [ImuSample; MAX_SAMPLES_PER_POLL],
}

impl ImuFeed {
    /// Powers the chip on (its time starts at 0 us) and initialises it through the driver at
    /// `odr_wanted_hz`, as the firmware does at boot.
    pub fn new(
        motion: Box<dyn MotionSource>,
        model: ImuModel,
        odr_wanted_hz: f32,
    ) -> Result<Self, ImuError> {
        // The chip's own oscillator is taken as exact: the pod clock carries the simulated rate error.
        let bus = SimBus::new(ModelledMotion { motion, model }, ADDRESS_AD0_LOW, 0.0);
        let mut driver = Icm45686::new(bus, ADDRESS_AD0_LOW);
        let config = block_on(driver.init(&mut NoDelay, odr_wanted_hz))?;
        Ok(ImuFeed {
            driver,
            odr_hz: config.odr_hz,
            buf: [ImuSample::default(); MAX_SAMPLES_PER_POLL],
        })
    }

    /// The ODR the driver configured (Hz).
    pub fn odr_hz(&self) -> f32 {
        self.odr_hz
    }

    /// The chip's WHO_AM_I, read over the bus.
    pub fn who_am_i(&mut self) -> Result<u8, ImuError> {
        block_on(self.driver.who_am_i())
    }

    /// Re-initialises the chip after an error, as the firmware does.
    pub fn reinit(&mut self) -> Result<(), ImuError> {
        block_on(self.driver.init(&mut NoDelay, self.odr_hz)).map(|_| ())
    }

    /// Runs the chip up to `t_us` since power-on and reads its FIFO; the samples are oldest first,
    /// one per ODR period, the newest taken at or just before `t_us`.
    pub fn poll(&mut self, t_us: u64) -> Result<&[ImuSample], ImuError> {
        self.driver.i2c_mut().advance_to_us(t_us);
        let n = block_on(self.driver.read_fifo(&mut self.buf))?;
        Ok(&self.buf[..n])
    }

    /// The chip's own time since power-on (us): it keeps running across pod reboots (the IMU stays
    /// powered while the RP2 goes through its bootloader).
    pub fn chip_time_us(&mut self) -> u64 {
        self.driver.i2c_mut().now_us()
    }

    /// The next I2C transfer is not acknowledged (a glitch on the wire).
    pub fn fail_next_transfer(&mut self) {
        self.driver.i2c_mut().fail_next(1);
    }

    /// The chip's real sample period (us).
    pub fn period_us(&mut self) -> f64 {
        self.driver
            .i2c_mut()
            .real_period_us()
            .unwrap_or(1e6 / f64::from(self.odr_hz))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{Site, Still, Walk};

    #[test]
    fn the_driver_reads_one_quantised_sample_per_odr_tick() {
        let mut feed =
            ImuFeed::new(Box::new(Still::new()), ImuModel::new(1, false), 400.0).unwrap();
        assert_eq!(feed.who_am_i().unwrap(), 0xE9);
        assert_eq!(feed.odr_hz(), 400.0);
        assert!(feed.poll(0).unwrap().is_empty());
        for k in 1..=400u64 {
            let samples = feed.poll(k * 2500).unwrap();
            assert_eq!(samples.len(), 1, "tick {k}");
            let s = samples[0];
            let g = s.acc_sensor_mps2.iter().map(|a| a * a).sum::<f32>().sqrt();
            // Gravity survives quantisation to 1/1024 g.
            assert!((g - 9.80665).abs() < 0.02, "{g}");
            // Quantised: every axis is a whole number of LSBs.
            for a in s.acc_sensor_mps2 {
                let lsb = a / 9.80665 * 1024.0;
                assert!((lsb - lsb.round()).abs() < 1e-2, "{lsb}");
            }
        }
    }

    #[test]
    fn walk_rates_come_through_the_chip() {
        let walk = Walk::new(Site::RightLowerLeg);
        let truth = walk.gyr_sensor_rps(0.5);
        let mut feed = ImuFeed::new(Box::new(walk), ImuModel::new(1, false), 400.0).unwrap();
        let mut last = None;
        for k in 1..=200u64 {
            last = feed.poll(k * 2500).unwrap().last().copied();
        }
        let s = last.unwrap();
        for (got, want) in s.gyr_sensor_rps.iter().zip(truth) {
            // One LSB at 8.192 LSB/dps is 2.1e-3 rad/s.
            assert!((f64::from(*got) - want).abs() < 2.2e-3, "{got} vs {want}");
        }
    }
}
