//! Register/FIFO driver for the TDK ICM-45686 6-axis IMU over `embedded-hal-async` I2C.
//!
//! Configuration: accelerometer +-32 g, gyro +-4000 dps (the widest ranges, so fast limbs do not
//! saturate), both in low-noise mode at ODR 400 Hz (code 0x07, the chip's 6400 Hz / 16 grid step closest
//! to the 400 Hz fusion rate), FIFO in stop-on-full mode with 16-byte packets (accel + gyro + 8-bit
//! temperature + 16-bit timestamp). The chip's real ODR follows its internal RC oscillator, so the pod
//! measures it ([`crate::rate`]); the FIFO timestamp advances by a fixed amount per ODR tick and is
//! returned raw, not used as a clock.
//!
//! References: TDK DS-000577 (ICM-45686 datasheet) sections 12-14 (register map bank 0, FIFO packet
//! structure) and AN-000478 (ICM-45605/45686 user guide). Data registers and the FIFO are little-endian
//! by default (IPREG_TOP1 SREG_CTRL bit1 = 0), which this driver keeps.

use embedded_hal_async::delay::DelayNs;
use embedded_hal_async::i2c::I2c;

/// 7-bit I2C address with AP_AD0 low.
pub const ADDRESS_AD0_LOW: u8 = 0x68;
/// 7-bit I2C address with AP_AD0 high.
pub const ADDRESS_AD0_HIGH: u8 = 0x69;

/// Register addresses (user bank 0) and field values, DS-000577 section 14 "Register map".
pub mod reg {
    /// TEMP_DATA1_UI / TEMP_DATA0_UI: 16-bit temperature, T = raw / 128 + 25 degC (section 14.1).
    pub const TEMP_DATA1_UI: u8 = 0x0C;
    /// PWR_MGMT0: bits 3:2 GYRO_MODE, bits 1:0 ACCEL_MODE (section 14.2).
    pub const PWR_MGMT0: u8 = 0x10;
    /// PWR_MGMT0 value: gyro and accelerometer both in low-noise mode (0b11 each).
    pub const PWR_MGMT0_GYRO_ACCEL_LN: u8 = 0b11 << 2 | 0b11;
    /// FIFO_COUNT_0 / FIFO_COUNT_1: number of packets in the FIFO, 16-bit (section 14.3).
    pub const FIFO_COUNT_0: u8 = 0x12;
    /// FIFO_DATA: the FIFO read port; burst reads stream packets without incrementing (section 14.4).
    pub const FIFO_DATA: u8 = 0x14;
    /// INT1_CONFIG0: which sources raise INT1_STATUS0 bits (section 14.5).
    pub const INT1_CONFIG0: u8 = 0x16;
    /// INT1_STATUS0: bit7 RESET_DONE, bit2 DRDY, bit1 FIFO_THS, bit0 FIFO_FULL; clear on read.
    pub const INT1_STATUS0: u8 = 0x19;
    /// INT1 source / status bit: reset done.
    pub const INT1_RESET_DONE: u8 = 1 << 7;
    /// INT1 source / status bit: FIFO full.
    pub const INT1_FIFO_FULL: u8 = 1 << 0;
    /// ACCEL_CONFIG0: bits 6:4 ACCEL_UI_FS_SEL, bits 3:0 ACCEL_ODR (section 14.6).
    pub const ACCEL_CONFIG0: u8 = 0x1B;
    /// GYRO_CONFIG0: bits 7:4 GYRO_UI_FS_SEL, bits 3:0 GYRO_ODR (section 14.7).
    pub const GYRO_CONFIG0: u8 = 0x1C;
    /// ACCEL_UI_FS_SEL for +-32 g.
    pub const ACCEL_FS_32G: u8 = 0x0;
    /// GYRO_UI_FS_SEL for +-4000 dps.
    pub const GYRO_FS_4000DPS: u8 = 0x0;
    /// FIFO_CONFIG0: bits 7:6 FIFO_MODE, bits 5:0 FIFO_DEPTH (section 14.8).
    pub const FIFO_CONFIG0: u8 = 0x1D;
    /// FIFO_MODE stop-on-full (AN-000364 advises it over stream mode), in register position.
    pub const FIFO_MODE_STOP_ON_FULL: u8 = 0b10 << 6;
    /// FIFO_MODE bypass (FIFO off), in register position.
    pub const FIFO_MODE_BYPASS: u8 = 0b00 << 6;
    /// FIFO_DEPTH 2 KiB.
    pub const FIFO_DEPTH_2K: u8 = 0x07;
    /// FIFO_CONFIG2: bit7 FIFO_FLUSH (section 14.9).
    pub const FIFO_CONFIG2: u8 = 0x20;
    /// FIFO_CONFIG2 flush bit.
    pub const FIFO_FLUSH: u8 = 1 << 7;
    /// FIFO_CONFIG3: bit0 FIFO_IF_EN, bit1 ACCEL_EN, bit2 GYRO_EN, bit3 HIRES_EN (section 14.10).
    pub const FIFO_CONFIG3: u8 = 0x21;
    /// FIFO_CONFIG3 value: FIFO on with accel and gyro, 16-bit packets (no hi-res).
    pub const FIFO_CONFIG3_ACCEL_GYRO: u8 = 0b0111;
    /// WHO_AM_I (section 14.11).
    pub const WHO_AM_I: u8 = 0x72;
    /// REG_MISC2: bit1 SOFT_RST (section 14.12).
    pub const REG_MISC2: u8 = 0x7F;
    /// REG_MISC2 soft reset bit.
    pub const SOFT_RST: u8 = 1 << 1;
}

/// WHO_AM_I value of the ICM-45686.
pub const WHO_AM_I_VALUE: u8 = 0xE9;
/// Bytes of one FIFO packet in 16-bit mode (DS-000577 section 13.3, packet type 3).
pub const FIFO_PACKET_LEN: usize = 16;
/// Packets a 2 KiB FIFO holds.
pub const FIFO_CAPACITY_PACKETS: usize = 2048 / FIFO_PACKET_LEN;
/// FIFO header bits (DS-000577 section 13.2).
pub mod header {
    /// An extended header byte follows.
    pub const EXT_HEADER: u8 = 1 << 7;
    /// Packet holds accelerometer data.
    pub const ACCEL: u8 = 1 << 6;
    /// Packet holds gyro data.
    pub const GYRO: u8 = 1 << 5;
    /// Packet holds 20-bit data.
    pub const HIRES: u8 = 1 << 4;
    /// Packet holds a timestamp (or FSYNC time).
    pub const TMST: u8 = 1 << 3;
}
/// Value marking an axis with no valid data in the FIFO.
pub const INVALID_SAMPLE: i16 = i16::MIN;
/// Accelerometer sensitivity at +-32 g, LSB per g.
pub const ACC_LSB_PER_G: f32 = 1024.0;
/// Gyro sensitivity at +-4000 dps, LSB per deg/s.
pub const GYR_LSB_PER_DPS: f32 = 8.192;
const G_MPS2: f32 = 9.80665;

/// Output data rates of the chip in low-noise mode: (ODR field code, Hz), DS-000577 section 14.6.
pub const ODR_TABLE: [(u8, f32); 10] = [
    (0x03, 6400.0),
    (0x04, 3200.0),
    (0x05, 1600.0),
    (0x06, 800.0),
    (0x07, 400.0),
    (0x08, 200.0),
    (0x09, 100.0),
    (0x0A, 50.0),
    (0x0B, 25.0),
    (0x0C, 12.5),
];

/// The chip ODR closest to `wanted_hz`: (field code, nominal Hz).
pub fn closest_odr(wanted_hz: f32) -> (u8, f32) {
    let mut best = ODR_TABLE[0];
    for entry in ODR_TABLE {
        if (entry.1 - wanted_hz).abs() < (best.1 - wanted_hz).abs() {
            best = entry;
        }
    }
    best
}

/// Driver errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Error<E> {
    /// The I2C transfer failed (NACK, arbitration loss, bus fault).
    Bus(E),
    /// WHO_AM_I is not [`WHO_AM_I_VALUE`]: wrong chip or a bus returning garbage.
    BadWhoAmI {
        /// Value read.
        found: u8,
    },
    /// The soft reset did not report done.
    ResetTimeout,
    /// A configuration register did not read back what was written.
    ConfigMismatch {
        /// Register address.
        reg: u8,
        /// Value read back.
        found: u8,
    },
    /// The FIFO filled up and samples were lost; the FIFO has been flushed.
    FifoOverflow,
    /// A FIFO packet header this driver did not configure; the FIFO has been flushed.
    BadFifoPacket {
        /// Header byte read.
        header: u8,
    },
}

/// What [`Icm45686::init`] configured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuConfig {
    /// ODR field code written to ACCEL_CONFIG0 / GYRO_CONFIG0.
    pub odr_code: u8,
    /// Nominal ODR of that code, Hz (the real one is measured).
    pub odr_hz: f32,
    /// Accelerometer full scale, g.
    pub acc_full_scale_g: f32,
    /// Gyro full scale, deg/s.
    pub gyr_full_scale_dps: f32,
}

/// One FIFO sample in SI units, sensor frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuSample {
    /// Angular rate, rad/s (zero when `gyr_valid` is false).
    pub gyr_sensor_rps: [f32; 3],
    /// Specific force, gravity included, m/s^2 (zero when `acc_valid` is false).
    pub acc_sensor_mps2: [f32; 3],
    /// Die temperature, degC.
    pub temperature_c: f32,
    /// Raw FIFO timestamp (chip ticks, wraps at 65536).
    pub timestamp_ticks: u16,
    /// The packet carried valid accelerometer data.
    pub acc_valid: bool,
    /// The packet carried valid gyro data.
    pub gyr_valid: bool,
    /// An accelerometer axis sat at full scale.
    pub acc_over_range: bool,
    /// A gyro axis sat at full scale.
    pub gyr_over_range: bool,
}

/// Decodes one 16-byte FIFO packet.
pub fn parse_packet(p: &[u8; FIFO_PACKET_LEN]) -> Result<ImuSample, u8> {
    let h = p[0];
    let wanted = header::ACCEL | header::GYRO | header::TMST;
    // Bits 1:0 flag an ODR change and bit 2 an FSYNC tag: harmless here.
    if h & 0xF8 != wanted {
        return Err(h);
    }
    let axis = |o: usize| i16::from_le_bytes([p[o], p[o + 1]]);
    let acc_raw = [axis(1), axis(3), axis(5)];
    let gyr_raw = [axis(7), axis(9), axis(11)];
    let valid = |r: &[i16; 3]| !r.iter().all(|&v| v == INVALID_SAMPLE);
    // Full scale shows as +32767 or -32767/-32768 on an axis (all three at -32768 is "no data").
    let saturated = |r: &[i16; 3]| r.iter().any(|&v| v == i16::MAX || v <= -i16::MAX);
    let mut s = ImuSample {
        temperature_c: f32::from(p[13] as i8) / 2.0 + 25.0,
        timestamp_ticks: u16::from_le_bytes([p[14], p[15]]),
        acc_valid: valid(&acc_raw),
        gyr_valid: valid(&gyr_raw),
        ..ImuSample::default()
    };
    if s.acc_valid {
        s.acc_over_range = saturated(&acc_raw);
        s.acc_sensor_mps2 = acc_raw.map(|v| f32::from(v) / ACC_LSB_PER_G * G_MPS2);
    }
    if s.gyr_valid {
        s.gyr_over_range = saturated(&gyr_raw);
        s.gyr_sensor_rps = gyr_raw.map(|v| (f32::from(v) / GYR_LSB_PER_DPS).to_radians());
    }
    Ok(s)
}

/// How many times init polls for RESET_DONE, 1 ms apart.
const RESET_POLLS: u32 = 20;
/// Packets read per I2C burst.
const BURST_PACKETS: usize = 8;

/// The ICM-45686 on an I2C bus.
pub struct Icm45686<I2C> {
    i2c: I2C,
    address: u8,
}

impl<I2C: I2c> Icm45686<I2C> {
    /// A driver for the chip at `address` ([`ADDRESS_AD0_LOW`] or [`ADDRESS_AD0_HIGH`]); touches nothing.
    pub fn new(i2c: I2C, address: u8) -> Self {
        Icm45686 { i2c, address }
    }

    /// The bus (the simulator advances its fake chip through this).
    pub fn i2c_mut(&mut self) -> &mut I2C {
        &mut self.i2c
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }

    async fn write_reg(&mut self, reg: u8, value: u8) -> Result<(), Error<I2C::Error>> {
        self.i2c
            .write(self.address, &[reg, value])
            .await
            .map_err(Error::Bus)
    }

    async fn read_regs(&mut self, reg: u8, buf: &mut [u8]) -> Result<(), Error<I2C::Error>> {
        self.i2c
            .write_read(self.address, &[reg], buf)
            .await
            .map_err(Error::Bus)
    }

    /// Reads WHO_AM_I.
    pub async fn who_am_i(&mut self) -> Result<u8, Error<I2C::Error>> {
        let mut b = [0u8];
        self.read_regs(reg::WHO_AM_I, &mut b).await?;
        Ok(b[0])
    }

    /// Checks the chip, soft-resets it and configures ranges, ODR and FIFO. Safe to call again at any
    /// time to recover from errors: the reset puts the chip in a known state.
    pub async fn init(
        &mut self,
        delay: &mut impl DelayNs,
        odr_wanted_hz: f32,
    ) -> Result<ImuConfig, Error<I2C::Error>> {
        let found = self.who_am_i().await?;
        if found != WHO_AM_I_VALUE {
            return Err(Error::BadWhoAmI { found });
        }
        self.write_reg(reg::REG_MISC2, reg::SOFT_RST).await?;
        let mut done = false;
        for _ in 0..RESET_POLLS {
            delay.delay_ms(1).await;
            let mut status = [0u8];
            // The chip may not answer while it resets: keep polling.
            if self.read_regs(reg::INT1_STATUS0, &mut status).await.is_ok()
                && status[0] & reg::INT1_RESET_DONE != 0
            {
                done = true;
                break;
            }
        }
        if !done {
            return Err(Error::ResetTimeout);
        }
        let (odr_code, odr_hz) = closest_odr(odr_wanted_hz);
        self.write_reg(
            reg::INT1_CONFIG0,
            reg::INT1_RESET_DONE | reg::INT1_FIFO_FULL,
        )
        .await?;
        self.write_reg(reg::ACCEL_CONFIG0, reg::ACCEL_FS_32G << 4 | odr_code)
            .await?;
        self.write_reg(reg::GYRO_CONFIG0, reg::GYRO_FS_4000DPS << 4 | odr_code)
            .await?;
        self.write_reg(
            reg::FIFO_CONFIG0,
            reg::FIFO_MODE_STOP_ON_FULL | reg::FIFO_DEPTH_2K,
        )
        .await?;
        self.write_reg(reg::FIFO_CONFIG3, reg::FIFO_CONFIG3_ACCEL_GYRO)
            .await?;
        self.write_reg(reg::PWR_MGMT0, reg::PWR_MGMT0_GYRO_ACCEL_LN)
            .await?;
        // Read back one register to catch a chip that acks but does not take writes.
        let mut check = [0u8];
        self.read_regs(reg::GYRO_CONFIG0, &mut check).await?;
        if check[0] != reg::GYRO_FS_4000DPS << 4 | odr_code {
            return Err(Error::ConfigMismatch {
                reg: reg::GYRO_CONFIG0,
                found: check[0],
            });
        }
        Ok(ImuConfig {
            odr_code,
            odr_hz,
            acc_full_scale_g: 32.0,
            gyr_full_scale_dps: 4000.0,
        })
    }

    /// Throws away everything in the FIFO.
    pub async fn flush_fifo(&mut self) -> Result<(), Error<I2C::Error>> {
        self.write_reg(reg::FIFO_CONFIG2, reg::FIFO_FLUSH).await
    }

    /// Reads up to `out.len()` samples from the FIFO, oldest first; returns how many.
    pub async fn read_fifo(&mut self, out: &mut [ImuSample]) -> Result<usize, Error<I2C::Error>> {
        let mut status = [0u8];
        self.read_regs(reg::INT1_STATUS0, &mut status).await?;
        if status[0] & reg::INT1_FIFO_FULL != 0 {
            // Stop-on-full: samples after the fill were lost, so the data's timing is broken; start over.
            self.flush_fifo().await?;
            return Err(Error::FifoOverflow);
        }
        let mut count = [0u8; 2];
        self.read_regs(reg::FIFO_COUNT_0, &mut count).await?;
        let available = usize::from(u16::from_le_bytes(count));
        let wanted = available.min(out.len());
        let mut done = 0;
        let mut buf = [0u8; FIFO_PACKET_LEN * BURST_PACKETS];
        while done < wanted {
            let n = (wanted - done).min(BURST_PACKETS);
            let bytes = &mut buf[..n * FIFO_PACKET_LEN];
            self.read_regs(reg::FIFO_DATA, bytes).await?;
            for (i, chunk) in bytes.chunks_exact(FIFO_PACKET_LEN).enumerate() {
                let mut packet = [0u8; FIFO_PACKET_LEN];
                packet.copy_from_slice(chunk);
                match parse_packet(&packet) {
                    Ok(s) => out[done + i] = s,
                    Err(header) => {
                        self.flush_fifo().await?;
                        return Err(Error::BadFifoPacket { header });
                    }
                }
            }
            done += n;
        }
        Ok(done)
    }

    /// Reads the 16-bit temperature register, degC.
    pub async fn read_temperature_c(&mut self) -> Result<f32, Error<I2C::Error>> {
        let mut b = [0u8; 2];
        self.read_regs(reg::TEMP_DATA1_UI, &mut b).await?;
        Ok(f32::from(i16::from_le_bytes(b)) / 128.0 + 25.0)
    }
}

#[cfg(test)]
mod tests;
