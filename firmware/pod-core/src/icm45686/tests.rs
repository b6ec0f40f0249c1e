//! Driver tests against the fake bus of [`crate::sim_bus`].

use super::*;
use crate::sim_bus::{SimBus, SimBusError, SimMotion, SimSample, Still};
use embassy_futures::block_on;

/// The delay does not need to wait: the fake chip finishes its reset at once.
struct NoDelay;
impl DelayNs for NoDelay {
    async fn delay_ns(&mut self, _ns: u32) {}
}

/// Spinning about z at a given rate, tilted so every accel axis sees gravity.
struct Spin {
    gyr_z_dps: f32,
}
impl SimMotion for Spin {
    fn sample(&mut self, t_us: u64) -> SimSample {
        SimSample {
            gyr_sensor_rps: [0.1, -0.2, self.gyr_z_dps.to_radians()],
            acc_sensor_mps2: [1.0, -2.0, 9.0 + (t_us % 2) as f32],
            temperature_c: 36.5,
        }
    }
}

fn driver<M: SimMotion>(m: M) -> Icm45686<SimBus<M>> {
    Icm45686::new(SimBus::new(m, ADDRESS_AD0_LOW, 0.0), ADDRESS_AD0_LOW)
}

#[test]
fn init_configures_ranges_odr_and_fifo() {
    let mut imu = driver(Still);
    let cfg = block_on(imu.init(&mut NoDelay, 400.0)).unwrap();
    assert_eq!((cfg.odr_code, cfg.odr_hz), (0x07, 400.0));
    assert_eq!(block_on(imu.who_am_i()).unwrap(), 0xE9);
    let mut b = [0u8; 2];
    block_on(
        imu.i2c_mut()
            .write_read(ADDRESS_AD0_LOW, &[reg::ACCEL_CONFIG0], &mut b),
    )
    .unwrap();
    assert_eq!(b, [0x07, 0x07]); // auto-increment: ACCEL_CONFIG0 then GYRO_CONFIG0
    assert_eq!(closest_odr(409.6), (0x07, 400.0));
    assert_eq!(closest_odr(1000.0), (0x06, 800.0));
}

#[test]
fn streams_fifo_samples_in_si_units() {
    let mut imu = driver(Spin { gyr_z_dps: 500.0 });
    block_on(imu.init(&mut NoDelay, 400.0)).unwrap();
    imu.i2c_mut().advance_to_us(100_000); // 40 samples at 400 Hz
    let mut out = [ImuSample::default(); 64];
    let n = block_on(imu.read_fifo(&mut out)).unwrap();
    assert_eq!(n, 40);
    let s = out[0];
    assert!(s.acc_valid && s.gyr_valid && !s.acc_over_range && !s.gyr_over_range);
    assert!((s.gyr_sensor_rps[2].to_degrees() - 500.0).abs() < 0.2);
    assert!((s.gyr_sensor_rps[0] - 0.1).abs() < 0.003);
    assert!((s.acc_sensor_mps2[1] + 2.0).abs() < 0.01);
    assert!((s.temperature_c - 36.5).abs() < 0.01);
    assert_eq!(
        out[1].timestamp_ticks.wrapping_sub(out[0].timestamp_ticks),
        2500
    );
    assert!((block_on(imu.read_temperature_c()).unwrap() - 36.5).abs() < 0.01);
    // Partial reads leave the rest in the FIFO, in order.
    imu.i2c_mut().advance_to_us(110_000);
    let n = block_on(imu.read_fifo(&mut out[..3])).unwrap();
    assert_eq!((n, imu.i2c_mut().fifo_len()), (3, 1));
}

#[test]
fn flags_full_scale_as_over_range() {
    let mut imu = driver(Spin { gyr_z_dps: 5000.0 });
    block_on(imu.init(&mut NoDelay, 400.0)).unwrap();
    imu.i2c_mut().advance_to_us(10_000);
    let mut out = [ImuSample::default(); 8];
    let n = block_on(imu.read_fifo(&mut out)).unwrap();
    assert!(n > 0);
    assert!(out[0].gyr_over_range && !out[0].acc_over_range);
    assert!((out[0].gyr_sensor_rps[2].to_degrees() - 4000.0).abs() < 1.0);
}

#[test]
fn fifo_overflow_is_reported_flushed_and_recovers() {
    let mut imu = driver(Still);
    block_on(imu.init(&mut NoDelay, 400.0)).unwrap();
    imu.i2c_mut().advance_to_us(1_000_000); // 400 samples into a 128-packet FIFO
    assert_eq!(
        imu.i2c_mut().lost_samples,
        400 - FIFO_CAPACITY_PACKETS as u64
    );
    let mut out = [ImuSample::default(); 16];
    assert_eq!(block_on(imu.read_fifo(&mut out)), Err(Error::FifoOverflow));
    assert_eq!(imu.i2c_mut().fifo_len(), 0);
    imu.i2c_mut().advance_to_us(1_010_000);
    assert_eq!(block_on(imu.read_fifo(&mut out)), Ok(4));
}

#[test]
fn bus_errors_and_bad_who_am_i_are_typed_and_recoverable() {
    let mut imu = driver(Still);
    block_on(imu.init(&mut NoDelay, 400.0)).unwrap();
    imu.i2c_mut().fail_next(1);
    let mut out = [ImuSample::default(); 4];
    assert_eq!(
        block_on(imu.read_fifo(&mut out)),
        Err(Error::Bus(SimBusError::DataNack))
    );
    imu.i2c_mut().set_absent(true);
    assert_eq!(
        block_on(imu.init(&mut NoDelay, 400.0)),
        Err(Error::Bus(SimBusError::AddressNack))
    );
    imu.i2c_mut().set_absent(false);
    imu.i2c_mut().set_who_am_i(0x47);
    assert_eq!(
        block_on(imu.init(&mut NoDelay, 400.0)),
        Err(Error::BadWhoAmI { found: 0x47 })
    );
    imu.i2c_mut().set_who_am_i(WHO_AM_I_VALUE);
    // Re-initialising after errors brings streaming back.
    block_on(imu.init(&mut NoDelay, 400.0)).unwrap();
    let t = imu.i2c_mut().now_us();
    imu.i2c_mut().advance_to_us(t + 20_000);
    assert_eq!(block_on(imu.read_fifo(&mut out)), Ok(4));
    // A wrong address is a NACK too.
    let mut other = Icm45686::new(SimBus::new(Still, ADDRESS_AD0_LOW, 0.0), ADDRESS_AD0_HIGH);
    assert!(matches!(
        block_on(other.who_am_i()),
        Err(Error::Bus(SimBusError::AddressNack))
    ));
}

#[test]
fn soft_reset_stops_streaming_until_configured() {
    let mut imu = driver(Still);
    block_on(imu.init(&mut NoDelay, 400.0)).unwrap();
    block_on(
        imu.i2c_mut()
            .write(ADDRESS_AD0_LOW, &[reg::REG_MISC2, reg::SOFT_RST]),
    )
    .unwrap();
    imu.i2c_mut().advance_to_us(50_000);
    assert_eq!(imu.i2c_mut().fifo_len(), 0);
    assert_eq!(imu.i2c_mut().real_period_us(), None);
}

#[test]
fn the_clock_error_shows_in_the_sample_count() {
    let bus = SimBus::new(Still, ADDRESS_AD0_LOW, 20_000.0); // 2 % fast
    let mut imu = Icm45686::new(bus, ADDRESS_AD0_LOW);
    block_on(imu.init(&mut NoDelay, 400.0)).unwrap();
    let mut out = [ImuSample::default(); 128];
    let mut total = 0;
    for k in 1..=100u64 {
        imu.i2c_mut().advance_to_us(k * 10_000);
        total += block_on(imu.read_fifo(&mut out)).unwrap();
    }
    // 1 s at 408 Hz: 407 or 408 depending on where the last edge falls.
    assert!((407..=408).contains(&total), "{total}");
}

#[test]
fn rejects_foreign_packets() {
    let mut p = [0u8; FIFO_PACKET_LEN];
    p[0] = header::ACCEL | header::GYRO | header::HIRES | header::TMST;
    assert_eq!(parse_packet(&p), Err(p[0]));
    p[0] = header::ACCEL | header::GYRO | header::TMST;
    for b in &mut p[1..7] {
        *b = 0;
    }
    p[1..7].copy_from_slice(&[0x00, 0x80, 0x00, 0x80, 0x00, 0x80]);
    let s = parse_packet(&p).unwrap();
    assert!(!s.acc_valid && s.gyr_valid && !s.acc_over_range);
}
