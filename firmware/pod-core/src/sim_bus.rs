//! A fake I2C bus with an ICM-45686 on it that behaves like the datasheet's register map: a register
//! file with reset defaults, auto-incrementing burst access, WHO_AM_I, soft reset, a FIFO port that
//! fills at the configured ODR (off by a chosen clock error) from a motion source, stop-on-full overflow
//! with the FIFO_FULL status, clear-on-read INT1_STATUS0, and fault injection (NACKs).
//!
//! Used by the driver's tests and, behind the `sim` feature, by `pod-sim` to run the real driver.

use embedded_hal_async::i2c::{
    ErrorKind, ErrorType, I2c, NoAcknowledgeSource, Operation, SevenBitAddress,
};

use crate::icm45686::{
    header, reg, ACC_LSB_PER_G, FIFO_CAPACITY_PACKETS, FIFO_PACKET_LEN, GYR_LSB_PER_DPS, ODR_TABLE,
    WHO_AM_I_VALUE,
};

/// What the simulated sensor measures at one instant (sensor frame).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SimSample {
    /// Angular rate, rad/s.
    pub gyr_sensor_rps: [f32; 3],
    /// Specific force, gravity included, m/s^2.
    pub acc_sensor_mps2: [f32; 3],
    /// Die temperature, degC.
    pub temperature_c: f32,
}

/// Source of the simulated motion.
pub trait SimMotion {
    /// What the sensor measures at `t_us` (simulation time, us).
    fn sample(&mut self, t_us: u64) -> SimSample;
}

/// A pod lying still and level at 25 degC.
#[derive(Debug, Clone, Copy, Default)]
pub struct Still;

impl SimMotion for Still {
    fn sample(&mut self, _t_us: u64) -> SimSample {
        SimSample {
            gyr_sensor_rps: [0.0; 3],
            acc_sensor_mps2: [0.0, 0.0, 9.80665],
            temperature_c: 25.0,
        }
    }
}

/// Errors of the fake bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimBusError {
    /// Nobody acknowledged the address (wrong address, chip absent, or an injected fault).
    AddressNack,
    /// The chip did not acknowledge a data byte (injected fault).
    DataNack,
}

impl embedded_hal_async::i2c::Error for SimBusError {
    fn kind(&self) -> ErrorKind {
        match self {
            SimBusError::AddressNack => ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address),
            SimBusError::DataNack => ErrorKind::NoAcknowledge(NoAcknowledgeSource::Data),
        }
    }
}

/// Register values after power-on or soft reset (the bits this model uses).
fn reset_registers() -> [u8; 128] {
    let mut r = [0u8; 128];
    r[reg::WHO_AM_I as usize] = WHO_AM_I_VALUE;
    r[reg::INT1_CONFIG0 as usize] = reg::INT1_RESET_DONE;
    r[reg::ACCEL_CONFIG0 as usize] = 0x06; // +-32 g, 800 Hz
    r[reg::GYRO_CONFIG0 as usize] = 0x06; // +-4000 dps, 800 Hz
    r[reg::FIFO_CONFIG0 as usize] = reg::FIFO_DEPTH_2K; // bypass
    r
}

/// The fake ICM-45686 on its bus.
pub struct SimBus<M: SimMotion> {
    motion: M,
    address: u8,
    regs: [u8; 128],
    fifo: [[u8; FIFO_PACKET_LEN]; FIFO_CAPACITY_PACKETS],
    fifo_head: usize,
    fifo_len: usize,
    // Byte offset into the packet at the FIFO head (a read may stop mid-packet).
    fifo_byte: usize,
    status_pending: u8,
    now_us: u64,
    next_sample_us: f64,
    clock_ppm: f64,
    timestamp_ticks: u16,
    nack_remaining: u32,
    absent: bool,
    /// Samples the chip produced but could not store (FIFO full).
    pub lost_samples: u64,
    /// Samples put into the FIFO since creation.
    pub produced_samples: u64,
}

impl<M: SimMotion> SimBus<M> {
    /// A powered-on chip at `address` whose oscillator runs `clock_ppm` fast (negative: slow).
    pub fn new(motion: M, address: u8, clock_ppm: f64) -> Self {
        SimBus {
            motion,
            address,
            regs: reset_registers(),
            fifo: [[0; FIFO_PACKET_LEN]; FIFO_CAPACITY_PACKETS],
            fifo_head: 0,
            fifo_len: 0,
            fifo_byte: 0,
            status_pending: reg::INT1_RESET_DONE,
            now_us: 0,
            next_sample_us: f64::INFINITY,
            clock_ppm,
            timestamp_ticks: 0,
            nack_remaining: 0,
            absent: false,
            lost_samples: 0,
            produced_samples: 0,
        }
    }

    /// The motion source.
    pub fn motion_mut(&mut self) -> &mut M {
        &mut self.motion
    }

    /// The next `n` transactions are not acknowledged.
    pub fn fail_next(&mut self, n: u32) {
        self.nack_remaining = n;
    }

    /// Makes the chip vanish from (or return to) the bus, as with a broken wire.
    pub fn set_absent(&mut self, absent: bool) {
        self.absent = absent;
    }

    /// Overwrites WHO_AM_I (a different or counterfeit chip).
    pub fn set_who_am_i(&mut self, value: u8) {
        self.regs[reg::WHO_AM_I as usize] = value;
    }

    /// Current simulation time, us.
    pub fn now_us(&self) -> u64 {
        self.now_us
    }

    /// Samples now in the FIFO.
    pub fn fifo_len(&self) -> usize {
        self.fifo_len
    }

    /// The real sample period the chip runs at, us (`None` while not streaming).
    pub fn real_period_us(&self) -> Option<f64> {
        self.streaming_odr_hz()
            .map(|hz| 1e6 / (f64::from(hz) * (1.0 + self.clock_ppm * 1e-6)))
    }

    fn streaming_odr_hz(&self) -> Option<f32> {
        let pwr = self.regs[reg::PWR_MGMT0 as usize];
        let fifo_on = self.regs[reg::FIFO_CONFIG0 as usize] & 0xC0 != reg::FIFO_MODE_BYPASS;
        let cfg3 = self.regs[reg::FIFO_CONFIG3 as usize];
        let code = self.regs[reg::GYRO_CONFIG0 as usize] & 0x0F;
        if pwr & 0x0F != reg::PWR_MGMT0_GYRO_ACCEL_LN || !fifo_on || cfg3 & 0b0111 != 0b0111 {
            return None;
        }
        ODR_TABLE.iter().find(|e| e.0 == code).map(|e| e.1)
    }

    /// Runs the chip up to `t_us`, filling the FIFO with every sample due by then.
    pub fn advance_to_us(&mut self, t_us: u64) {
        while let Some(period) = self.real_period_us() {
            if self.next_sample_us.is_infinite() {
                self.next_sample_us = self.now_us as f64 + period;
            }
            if self.next_sample_us > t_us as f64 {
                break;
            }
            let at = self.next_sample_us as u64;
            self.produce(at);
            self.next_sample_us += period;
        }
        self.now_us = self.now_us.max(t_us);
    }

    fn produce(&mut self, t_us: u64) {
        let odr_hz = self.streaming_odr_hz().unwrap_or(400.0);
        // The FIFO timestamp is ODR-locked: a fixed step per sample, in nominal microseconds.
        self.timestamp_ticks = self.timestamp_ticks.wrapping_add((1e6 / odr_hz) as u16);
        if self.fifo_len == FIFO_CAPACITY_PACKETS {
            self.lost_samples += 1;
            if self.regs[reg::INT1_CONFIG0 as usize] & reg::INT1_FIFO_FULL != 0 {
                self.status_pending |= reg::INT1_FIFO_FULL;
            }
            return;
        }
        let s = self.motion.sample(t_us);
        let raw = |v: f32| libm::roundf(v).clamp(-32767.0, 32767.0) as i16;
        let mut p = [0u8; FIFO_PACKET_LEN];
        p[0] = header::ACCEL | header::GYRO | header::TMST;
        for i in 0..3 {
            let a = raw(s.acc_sensor_mps2[i] / 9.80665 * ACC_LSB_PER_G);
            let g = raw(s.gyr_sensor_rps[i].to_degrees() * GYR_LSB_PER_DPS);
            p[1 + 2 * i..3 + 2 * i].copy_from_slice(&a.to_le_bytes());
            p[7 + 2 * i..9 + 2 * i].copy_from_slice(&g.to_le_bytes());
        }
        p[13] = libm::roundf((s.temperature_c - 25.0) * 2.0).clamp(-128.0, 127.0) as i8 as u8;
        p[14..16].copy_from_slice(&self.timestamp_ticks.to_le_bytes());
        let tail = (self.fifo_head + self.fifo_len) % FIFO_CAPACITY_PACKETS;
        self.fifo[tail] = p;
        self.fifo_len += 1;
        self.produced_samples += 1;
        let temp = libm::roundf((s.temperature_c - 25.0) * 128.0).clamp(-32768.0, 32767.0) as i16;
        self.regs[reg::TEMP_DATA1_UI as usize..reg::TEMP_DATA1_UI as usize + 2]
            .copy_from_slice(&temp.to_le_bytes());
    }

    fn soft_reset(&mut self) {
        self.regs = reset_registers();
        self.fifo_len = 0;
        self.fifo_byte = 0;
        self.status_pending = reg::INT1_RESET_DONE;
        self.next_sample_us = f64::INFINITY;
    }

    fn read_byte(&mut self, addr: u8) -> u8 {
        match addr {
            reg::FIFO_DATA => {
                if self.fifo_len == 0 {
                    // Reading an empty FIFO returns the "no data" pattern.
                    return 0x80;
                }
                let b = self.fifo[self.fifo_head][self.fifo_byte];
                self.fifo_byte += 1;
                if self.fifo_byte == FIFO_PACKET_LEN {
                    self.fifo_byte = 0;
                    self.fifo_head = (self.fifo_head + 1) % FIFO_CAPACITY_PACKETS;
                    self.fifo_len -= 1;
                }
                b
            }
            reg::FIFO_COUNT_0 => (self.fifo_len as u16).to_le_bytes()[0],
            a if a == reg::FIFO_COUNT_0 + 1 => (self.fifo_len as u16).to_le_bytes()[1],
            reg::INT1_STATUS0 => {
                let v = self.status_pending
                    & (self.regs[reg::INT1_CONFIG0 as usize] | reg::INT1_RESET_DONE);
                self.status_pending = 0;
                v
            }
            a => self.regs[usize::from(a & 0x7F)],
        }
    }

    fn write_byte(&mut self, addr: u8, value: u8) {
        match addr {
            reg::REG_MISC2 if value & reg::SOFT_RST != 0 => self.soft_reset(),
            reg::FIFO_CONFIG2 if value & reg::FIFO_FLUSH != 0 => {
                self.fifo_len = 0;
                self.fifo_byte = 0;
            }
            reg::WHO_AM_I | reg::FIFO_DATA | reg::INT1_STATUS0 => {} // read-only
            a => {
                let was_streaming = self.streaming_odr_hz().is_some();
                self.regs[usize::from(a & 0x7F)] = value;
                if !was_streaming && self.streaming_odr_hz().is_some() {
                    self.next_sample_us = f64::INFINITY;
                }
            }
        }
    }
}

impl<M: SimMotion> ErrorType for SimBus<M> {
    type Error = SimBusError;
}

impl<M: SimMotion> I2c<SevenBitAddress> for SimBus<M> {
    async fn transaction(
        &mut self,
        address: SevenBitAddress,
        operations: &mut [Operation<'_>],
    ) -> Result<(), Self::Error> {
        if self.absent || address != self.address {
            return Err(SimBusError::AddressNack);
        }
        if self.nack_remaining > 0 {
            self.nack_remaining -= 1;
            return Err(SimBusError::DataNack);
        }
        // First written byte sets the register pointer; later bytes and reads auto-increment, except
        // at FIFO_DATA, which is a port.
        let mut pointer: Option<u8> = None;
        for op in operations.iter_mut() {
            match op {
                Operation::Write(bytes) => {
                    for &b in bytes.iter() {
                        match pointer {
                            None => pointer = Some(b),
                            Some(p) => {
                                self.write_byte(p, b);
                                pointer = Some(step(p));
                            }
                        }
                    }
                }
                Operation::Read(buf) => {
                    let mut p = pointer.unwrap_or(0);
                    for b in buf.iter_mut() {
                        *b = self.read_byte(p);
                        p = step(p);
                    }
                    pointer = Some(p);
                }
            }
        }
        Ok(())
    }
}

fn step(p: u8) -> u8 {
    if p == reg::FIFO_DATA {
        p
    } else {
        (p + 1) & 0x7F
    }
}
