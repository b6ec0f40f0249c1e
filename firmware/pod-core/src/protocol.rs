//! The pod wire protocol, version 1: every report of `firmware/PROTOCOL.md` as a typed struct,
//! with `encode` and `decode` side by side so the byte layout is read in one place.
//!
//! All reports are 64 bytes, little-endian, and end with a CRC-16/CCITT-FALSE over bytes 0..62.

/// Protocol version carried in SAMPLE and INFO.
pub const PROTOCOL_VERSION: u8 = 1;
/// Every report is exactly this long, report id included (one full-speed USB interrupt packet).
pub const REPORT_SIZE: usize = 64;
/// Offset of the trailing CRC-16 in every report.
pub const CRC_OFFSET: usize = 62;
/// Bytes of command arguments (COMMAND offsets 3..62).
pub const COMMAND_ARGS_LEN: usize = 59;
/// Bytes of command result payload (COMMAND_RESULT offsets 12..62).
pub const RESULT_PAYLOAD_LEN: usize = 50;
/// Guard value of REBOOT_BOOTLOADER, so that a stray byte cannot reset a pod.
pub const REBOOT_MAGIC: u32 = 0xB007_100D;

/// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.
pub fn crc16(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &byte in data {
        crc ^= u16::from(byte) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// Why bytes are not a valid report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    /// The buffer is not exactly [`REPORT_SIZE`] bytes long.
    WrongLength {
        /// Length received.
        len: usize,
    },
    /// The report id byte is not the one this decoder reads (or not a known report at all).
    WrongReportId {
        /// Report id received.
        found: u8,
    },
    /// The CRC-16 over bytes 0..62 does not match bytes 62..64.
    BadCrc {
        /// CRC computed over the received bytes.
        computed: u16,
        /// CRC carried in the report.
        received: u16,
    },
    /// The protocol version byte is not [`PROTOCOL_VERSION`].
    UnsupportedVersion {
        /// Version received.
        found: u8,
    },
    /// An enumerated field holds a value the protocol does not define.
    BadValue {
        /// Byte offset of the field in the report.
        offset: u8,
        /// Value received.
        value: u8,
    },
}

// --- little-endian field helpers (private: the layout lives in the encode/decode pairs) ---

fn put_u16(buf: &mut [u8; REPORT_SIZE], off: usize, v: u16) {
    buf[off..off + 2].copy_from_slice(&v.to_le_bytes());
}
fn put_u32(buf: &mut [u8; REPORT_SIZE], off: usize, v: u32) {
    buf[off..off + 4].copy_from_slice(&v.to_le_bytes());
}
fn put_u64(buf: &mut [u8; REPORT_SIZE], off: usize, v: u64) {
    buf[off..off + 8].copy_from_slice(&v.to_le_bytes());
}
fn put_f32s(buf: &mut [u8; REPORT_SIZE], off: usize, v: &[f32]) {
    for (i, x) in v.iter().enumerate() {
        buf[off + 4 * i..off + 4 * i + 4].copy_from_slice(&x.to_le_bytes());
    }
}
fn get_u16(buf: &[u8], off: usize) -> u16 {
    u16::from_le_bytes([buf[off], buf[off + 1]])
}
fn get_u32(buf: &[u8], off: usize) -> u32 {
    u32::from_le_bytes([buf[off], buf[off + 1], buf[off + 2], buf[off + 3]])
}
fn get_u64(buf: &[u8], off: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&buf[off..off + 8]);
    u64::from_le_bytes(b)
}
fn get_f32(buf: &[u8], off: usize) -> f32 {
    f32::from_le_bytes([buf[off], buf[off + 1], buf[off + 2], buf[off + 3]])
}
fn get_f32x3(buf: &[u8], off: usize) -> [f32; 3] {
    [
        get_f32(buf, off),
        get_f32(buf, off + 4),
        get_f32(buf, off + 8),
    ]
}

/// Writes the CRC-16 of bytes 0..62 into bytes 62..64.
pub fn seal(buf: &mut [u8; REPORT_SIZE]) {
    let crc = crc16(&buf[..CRC_OFFSET]);
    put_u16(buf, CRC_OFFSET, crc);
}

/// Checks length, report id and CRC: the checks every report shares.
fn check_frame(data: &[u8], id: ReportId) -> Result<(), DecodeError> {
    if data.len() != REPORT_SIZE {
        return Err(DecodeError::WrongLength { len: data.len() });
    }
    if data[0] != id as u8 {
        return Err(DecodeError::WrongReportId { found: data[0] });
    }
    let computed = crc16(&data[..CRC_OFFSET]);
    let received = get_u16(data, CRC_OFFSET);
    if computed != received {
        return Err(DecodeError::BadCrc { computed, received });
    }
    Ok(())
}

fn check_version(data: &[u8]) -> Result<(), DecodeError> {
    if data[1] != PROTOCOL_VERSION {
        return Err(DecodeError::UnsupportedVersion { found: data[1] });
    }
    Ok(())
}

macro_rules! u8_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:expr),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u8)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value),+
        }
        impl $name {
            /// Every value, in wire order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];
            /// The enum value for a wire byte, `None` if the protocol does not define it.
            pub fn from_u8(value: u8) -> Option<Self> {
                match value {
                    $($value => Some($name::$variant),)+
                    _ => None,
                }
            }
        }
    };
}

u8_enum!(
    /// First byte of every report.
    ReportId {
        /// Pod -> host input report, 200 Hz by default.
        Sample = 0x01,
        /// Device info, read with GET_REPORT(feature).
        Info = 0x02,
        /// Host -> pod command, written with SET_REPORT(feature).
        Command = 0x03,
        /// Result of the last command, read with GET_REPORT(feature).
        CommandResult = 0x04,
    }
);

u8_enum!(
    /// Where on the body a pod is worn (with its SMPL joint in [`BodyLocation::smpl_joint`]).
    BodyLocation {
        /// Not assigned yet.
        Unassigned = 0,
        /// Pelvis (SMPL joint 0).
        Pelvis = 1,
        /// Head (SMPL joint 15).
        Head = 2,
        /// Left forearm (SMPL joint 18).
        LeftForearm = 3,
        /// Right forearm (SMPL joint 19).
        RightForearm = 4,
        /// Left lower leg (SMPL joint 4).
        LeftLowerLeg = 5,
        /// Right lower leg (SMPL joint 5).
        RightLowerLeg = 6,
    }
);

impl BodyLocation {
    /// The SMPL joint of the segment the pod sits on; `None` when unassigned.
    pub fn smpl_joint(self) -> Option<u8> {
        match self {
            BodyLocation::Unassigned => None,
            BodyLocation::Pelvis => Some(0),
            BodyLocation::Head => Some(15),
            BodyLocation::LeftForearm => Some(18),
            BodyLocation::RightForearm => Some(19),
            BodyLocation::LeftLowerLeg => Some(4),
            BodyLocation::RightLowerLeg => Some(5),
        }
    }
}

u8_enum!(
    /// What the pod runs on (INFO byte 5).
    Hardware {
        /// RP2350 board (first target).
        Rp2350 = 1,
        /// RP2040 board (second target).
        Rp2040 = 2,
        /// The host pod simulator.
        Simulator = 3,
        /// An IMU wired to the edge computer's I2C bus, read by the host.
        HostI2c = 4,
    }
);

u8_enum!(
    /// Commands of the COMMAND report (byte 1).
    Command {
        /// Argument u8 body location.
        SetBodyLocation = 1,
        /// Argument u16 report_rate_hz, one of 25, 50, 100, 200.
        SetRate = 2,
        /// Argument u16 duration_ms (0 = stop).
        Identify = 3,
        /// Argument u16 duration_ms (500..10000); result f32 x3 gyro_bias_rps.
        CalibrateGyro = 4,
        /// Argument u16 duration_ms (500..10000); result f32 x3 acc_scale.
        CalibrateAccel = 5,
        /// Writes body location, rate and calibration to flash.
        SaveCalibration = 6,
        /// Argument u64 host_time_us; result u64 pod time (us) when received.
        TimeSync = 7,
        /// Argument u32 [`REBOOT_MAGIC`]; the pod resets into the ROM USB bootloader.
        RebootBootloader = 8,
        /// Zeroes the error and drop counters.
        ResetCounters = 9,
    }
);

u8_enum!(
    /// Status of a COMMAND_RESULT (byte 3).
    CommandStatus {
        /// Done.
        Ok = 0,
        /// A calibration is still running; read again.
        Pending = 1,
        /// The command byte is not a known command.
        UnknownCommand = 2,
        /// An argument is out of range.
        BadArgument = 3,
        /// The COMMAND report's CRC did not match.
        BadCrc = 4,
        /// Calibration refused or aborted because the pod moved.
        NotAtRest = 5,
        /// Writing the calibration to flash failed.
        FlashError = 6,
        /// Another calibration is running.
        Busy = 7,
        /// No command received yet.
        NoCommand = 8,
    }
);

u8_enum!(
    /// Status LED codes (INFO byte 41).
    LedCode {
        /// Solid: booting.
        Boot = 0,
        /// Slow heartbeat, 1 Hz.
        Ok = 1,
        /// USB not configured: double blink.
        NoHost = 2,
        /// Fast 8 Hz blink while re-initialising the IMU.
        ImuError = 3,
        /// Solid on while a calibration runs.
        Calibrating = 4,
        /// 4 Hz blink for the requested time.
        Identify = 5,
        /// Off, about to reset into the bootloader.
        Bootloader = 6,
    }
);

impl LedCode {
    /// Whether the LED is lit at `now_us` for this code (the blink patterns of PROTOCOL.md).
    pub fn led_on(self, now_us: u64) -> bool {
        let ms = now_us / 1000;
        match self {
            LedCode::Boot | LedCode::Calibrating => true,
            LedCode::Bootloader => false,
            // 1 Hz heartbeat: 100 ms on per second.
            LedCode::Ok => ms % 1000 < 100,
            // Double blink: two 100 ms flashes per second.
            LedCode::NoHost => {
                let phase = ms % 1000;
                phase < 100 || (200..300).contains(&phase)
            }
            LedCode::ImuError => ms % 125 < 62,
            LedCode::Identify => ms % 250 < 125,
        }
    }
}

/// SAMPLE flags (u16 bit set).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct SampleFlags(pub u16);

impl SampleFlags {
    /// Rest detector: gyro and accel steady for >= 1.5 s.
    pub const AT_REST: SampleFlags = SampleFlags(1 << 0);
    /// A gyro bias from a calibration (command or flash) is applied.
    pub const GYRO_CALIBRATED: SampleFlags = SampleFlags(1 << 1);
    /// The IMU driver hit a bus error or bad WHO_AM_I since the last report.
    pub const IMU_ERROR: SampleFlags = SampleFlags(1 << 2);
    /// The pod dropped at least one report since the last one it sent.
    pub const SAMPLES_DROPPED: SampleFlags = SampleFlags(1 << 3);
    /// An accelerometer axis reached full scale.
    pub const ACC_OVER_RANGE: SampleFlags = SampleFlags(1 << 4);
    /// A gyro axis reached full scale.
    pub const GYR_OVER_RANGE: SampleFlags = SampleFlags(1 << 5);
    /// The pod has received at least one TIME_SYNC.
    pub const TIME_SYNCED: SampleFlags = SampleFlags(1 << 6);
    /// The identify blink is running.
    pub const IDENTIFYING: SampleFlags = SampleFlags(1 << 7);
    /// The on-line gyro bias estimate has converged.
    pub const BIAS_CONVERGED: SampleFlags = SampleFlags(1 << 8);

    /// No flag set.
    pub const fn empty() -> Self {
        SampleFlags(0)
    }
    /// The raw bits.
    pub const fn bits(self) -> u16 {
        self.0
    }
    /// Whether every bit of `other` is set.
    pub const fn contains(self, other: SampleFlags) -> bool {
        self.0 & other.0 == other.0
    }
    /// Sets the bits of `other`.
    pub fn insert(&mut self, other: SampleFlags) {
        self.0 |= other.0;
    }
    /// Sets or clears the bits of `other`.
    pub fn set(&mut self, other: SampleFlags, on: bool) {
        if on {
            self.0 |= other.0;
        } else {
            self.0 &= !other.0;
        }
    }
}

impl core::ops::BitOr for SampleFlags {
    type Output = SampleFlags;
    fn bitor(self, rhs: SampleFlags) -> SampleFlags {
        SampleFlags(self.0 | rhs.0)
    }
}

/// SAMPLE (0x01): one fused IMU sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleReport {
    /// Flags (bit set).
    pub flags: SampleFlags,
    /// Incremented for every sample report generated, sent or dropped.
    pub seq: u32,
    /// Pod clock at IMU sample time, microseconds since boot.
    pub t_pod_us: u64,
    /// Orientation (w, x, y, z): rotates sensor-frame vectors into the pod world frame (z up).
    pub quat_world_from_sensor: [f32; 4],
    /// Linear acceleration in the pod world frame, gravity removed.
    pub acc_world_mps2: [f32; 3],
    /// Bias-corrected angular rate in the sensor frame.
    pub gyr_sensor_rps: [f32; 3],
    /// Temperature in 0.01 degC.
    pub temperature_cdeg: i16,
    /// Reports dropped on the pod (back-pressure), cumulative, wrapping.
    pub dropped_count: u16,
    /// Where the pod is worn.
    pub body_location: BodyLocation,
}

impl SampleReport {
    /// The 64 wire bytes.
    pub fn encode(&self) -> [u8; REPORT_SIZE] {
        let mut b = [0u8; REPORT_SIZE];
        b[0] = ReportId::Sample as u8;
        b[1] = PROTOCOL_VERSION;
        put_u16(&mut b, 2, self.flags.bits());
        put_u32(&mut b, 4, self.seq);
        put_u64(&mut b, 8, self.t_pod_us);
        put_f32s(&mut b, 16, &self.quat_world_from_sensor);
        put_f32s(&mut b, 32, &self.acc_world_mps2);
        put_f32s(&mut b, 44, &self.gyr_sensor_rps);
        b[56..58].copy_from_slice(&self.temperature_cdeg.to_le_bytes());
        put_u16(&mut b, 58, self.dropped_count);
        b[60] = self.body_location as u8;
        seal(&mut b);
        b
    }

    /// Parses and checks 64 wire bytes.
    pub fn decode(data: &[u8]) -> Result<Self, DecodeError> {
        check_frame(data, ReportId::Sample)?;
        check_version(data)?;
        let body_location = BodyLocation::from_u8(data[60]).ok_or(DecodeError::BadValue {
            offset: 60,
            value: data[60],
        })?;
        Ok(SampleReport {
            flags: SampleFlags(get_u16(data, 2)),
            seq: get_u32(data, 4),
            t_pod_us: get_u64(data, 8),
            quat_world_from_sensor: [
                get_f32(data, 16),
                get_f32(data, 20),
                get_f32(data, 24),
                get_f32(data, 28),
            ],
            acc_world_mps2: get_f32x3(data, 32),
            gyr_sensor_rps: get_f32x3(data, 44),
            temperature_cdeg: i16::from_le_bytes([data[56], data[57]]),
            dropped_count: get_u16(data, 58),
            body_location,
        })
    }
}

/// INFO calib_flags bits.
pub mod calib_flags {
    /// A gyro bias is stored (and applied).
    pub const GYRO_BIAS_STORED: u8 = 1 << 0;
    /// An accelerometer calibration is stored (and applied).
    pub const ACCEL_CALIB_STORED: u8 = 1 << 1;
    /// The calibration was loaded from flash at boot.
    pub const LOADED_FROM_FLASH: u8 = 1 << 2;
    /// The stored record was invalid (blank or torn).
    pub const STORED_RECORD_INVALID: u8 = 1 << 3;
}

/// INFO (0x02): what the pod is and how it is doing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InfoReport {
    /// Firmware version major, minor, patch.
    pub fw_version: [u8; 3],
    /// Hardware kind.
    pub hardware: Hardware,
    /// Chip unique id, big-endian as printed in the USB serial string.
    pub serial: [u8; 8],
    /// Where the pod is worn.
    pub body_location: BodyLocation,
    /// IMU WHO_AM_I (0xE9 for ICM-45686; 0 when no IMU answers).
    pub imu_who_am_i: u8,
    /// Configured report rate.
    pub report_rate_hz: u16,
    /// Configured IMU output data rate.
    pub fusion_rate_hz: u16,
    /// The IMU's real output rate measured from its samples, milli-Hz.
    pub measured_imu_rate_mhz: u32,
    /// Milliseconds since boot.
    pub uptime_ms: u32,
    /// Reports dropped on back-pressure, cumulative.
    pub usb_dropped_count: u32,
    /// IMU bus errors, cumulative.
    pub i2c_error_count: u32,
    /// IMU re-initialisations.
    pub imu_reinit_count: u16,
    /// IMU FIFO overflows.
    pub fifo_overflow_count: u16,
    /// Bits of [`calib_flags`].
    pub calib_flags: u8,
    /// The LED code.
    pub status: LedCode,
    /// Gyro bias currently applied (calibrated or estimated).
    pub gyro_bias_rps: [f32; 3],
    /// Temperature in 0.01 degC.
    pub temperature_cdeg: i16,
}

impl InfoReport {
    /// The 64 wire bytes.
    pub fn encode(&self) -> [u8; REPORT_SIZE] {
        let mut b = [0u8; REPORT_SIZE];
        b[0] = ReportId::Info as u8;
        b[1] = PROTOCOL_VERSION;
        b[2..5].copy_from_slice(&self.fw_version);
        b[5] = self.hardware as u8;
        b[6..14].copy_from_slice(&self.serial);
        b[14] = self.body_location as u8;
        b[15] = self.imu_who_am_i;
        put_u16(&mut b, 16, self.report_rate_hz);
        put_u16(&mut b, 18, self.fusion_rate_hz);
        put_u32(&mut b, 20, self.measured_imu_rate_mhz);
        put_u32(&mut b, 24, self.uptime_ms);
        put_u32(&mut b, 28, self.usb_dropped_count);
        put_u32(&mut b, 32, self.i2c_error_count);
        put_u16(&mut b, 36, self.imu_reinit_count);
        put_u16(&mut b, 38, self.fifo_overflow_count);
        b[40] = self.calib_flags;
        b[41] = self.status as u8;
        put_f32s(&mut b, 42, &self.gyro_bias_rps);
        b[54..56].copy_from_slice(&self.temperature_cdeg.to_le_bytes());
        seal(&mut b);
        b
    }

    /// Parses and checks 64 wire bytes.
    pub fn decode(data: &[u8]) -> Result<Self, DecodeError> {
        check_frame(data, ReportId::Info)?;
        check_version(data)?;
        let bad = |offset: u8| DecodeError::BadValue {
            offset,
            value: data[offset as usize],
        };
        let mut serial = [0u8; 8];
        serial.copy_from_slice(&data[6..14]);
        Ok(InfoReport {
            fw_version: [data[2], data[3], data[4]],
            hardware: Hardware::from_u8(data[5]).ok_or(bad(5))?,
            serial,
            body_location: BodyLocation::from_u8(data[14]).ok_or(bad(14))?,
            imu_who_am_i: data[15],
            report_rate_hz: get_u16(data, 16),
            fusion_rate_hz: get_u16(data, 18),
            measured_imu_rate_mhz: get_u32(data, 20),
            uptime_ms: get_u32(data, 24),
            usb_dropped_count: get_u32(data, 28),
            i2c_error_count: get_u32(data, 32),
            imu_reinit_count: get_u16(data, 36),
            fifo_overflow_count: get_u16(data, 38),
            calib_flags: data[40],
            status: LedCode::from_u8(data[41]).ok_or(bad(41))?,
            gyro_bias_rps: get_f32x3(data, 42),
            temperature_cdeg: i16::from_le_bytes([data[54], data[55]]),
        })
    }
}

/// COMMAND (0x03): a host request; arguments are kept raw and read with the typed helpers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandReport {
    /// Which command.
    pub command: Command,
    /// Chosen by the host, echoed in COMMAND_RESULT.
    pub token: u8,
    /// Arguments (offsets 3..62), rest zero.
    pub args: [u8; COMMAND_ARGS_LEN],
}

impl CommandReport {
    /// A command with no arguments.
    pub fn new(command: Command, token: u8) -> Self {
        CommandReport {
            command,
            token,
            args: [0; COMMAND_ARGS_LEN],
        }
    }
    /// A command whose arguments start with `prefix` (little-endian field bytes).
    pub fn with_args(command: Command, token: u8, prefix: &[u8]) -> Self {
        let mut report = Self::new(command, token);
        report.args[..prefix.len()].copy_from_slice(prefix);
        report
    }
    /// SET_BODY_LOCATION.
    pub fn set_body_location(token: u8, location: BodyLocation) -> Self {
        Self::with_args(Command::SetBodyLocation, token, &[location as u8])
    }
    /// SET_RATE.
    pub fn set_rate(token: u8, report_rate_hz: u16) -> Self {
        Self::with_args(Command::SetRate, token, &report_rate_hz.to_le_bytes())
    }
    /// IDENTIFY (0 = stop).
    pub fn identify(token: u8, duration_ms: u16) -> Self {
        Self::with_args(Command::Identify, token, &duration_ms.to_le_bytes())
    }
    /// CALIBRATE_GYRO.
    pub fn calibrate_gyro(token: u8, duration_ms: u16) -> Self {
        Self::with_args(Command::CalibrateGyro, token, &duration_ms.to_le_bytes())
    }
    /// CALIBRATE_ACCEL.
    pub fn calibrate_accel(token: u8, duration_ms: u16) -> Self {
        Self::with_args(Command::CalibrateAccel, token, &duration_ms.to_le_bytes())
    }
    /// TIME_SYNC.
    pub fn time_sync(token: u8, host_time_us: u64) -> Self {
        Self::with_args(Command::TimeSync, token, &host_time_us.to_le_bytes())
    }
    /// REBOOT_BOOTLOADER with the guard magic.
    pub fn reboot_bootloader(token: u8) -> Self {
        Self::with_args(
            Command::RebootBootloader,
            token,
            &REBOOT_MAGIC.to_le_bytes(),
        )
    }

    /// Argument byte 0 (offset 3).
    pub fn arg_u8(&self) -> u8 {
        self.args[0]
    }
    /// Argument u16 at offset 3.
    pub fn arg_u16(&self) -> u16 {
        u16::from_le_bytes([self.args[0], self.args[1]])
    }
    /// Argument u32 at offset 3.
    pub fn arg_u32(&self) -> u32 {
        u32::from_le_bytes([self.args[0], self.args[1], self.args[2], self.args[3]])
    }
    /// Argument u64 at offset 3.
    pub fn arg_u64(&self) -> u64 {
        let mut b = [0u8; 8];
        b.copy_from_slice(&self.args[..8]);
        u64::from_le_bytes(b)
    }

    /// The 64 wire bytes.
    pub fn encode(&self) -> [u8; REPORT_SIZE] {
        let mut b = [0u8; REPORT_SIZE];
        b[0] = ReportId::Command as u8;
        b[1] = self.command as u8;
        b[2] = self.token;
        b[3..CRC_OFFSET].copy_from_slice(&self.args);
        seal(&mut b);
        b
    }

    /// Parses and checks 64 wire bytes; an unknown command byte is `BadValue { offset: 1 }`.
    pub fn decode(data: &[u8]) -> Result<Self, DecodeError> {
        check_frame(data, ReportId::Command)?;
        let command = Command::from_u8(data[1]).ok_or(DecodeError::BadValue {
            offset: 1,
            value: data[1],
        })?;
        let mut args = [0u8; COMMAND_ARGS_LEN];
        args.copy_from_slice(&data[3..CRC_OFFSET]);
        Ok(CommandReport {
            command,
            token: data[2],
            args,
        })
    }
}

/// COMMAND_RESULT (0x04): the outcome of the last COMMAND.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandResultReport {
    /// Command byte as received (raw: an unknown command is echoed too; 0 when none yet).
    pub command: u8,
    /// Token of the command.
    pub token: u8,
    /// Outcome.
    pub status: CommandStatus,
    /// Pod clock when the command was handled.
    pub t_pod_us: u64,
    /// Result payload (offsets 12..62), command-specific.
    pub payload: [u8; RESULT_PAYLOAD_LEN],
}

impl CommandResultReport {
    /// A result with an empty payload.
    pub fn new(command: u8, token: u8, status: CommandStatus, t_pod_us: u64) -> Self {
        CommandResultReport {
            command,
            token,
            status,
            t_pod_us,
            payload: [0; RESULT_PAYLOAD_LEN],
        }
    }
    /// A result whose payload holds three f32 (gyro bias or accel scale).
    pub fn with_f32x3(mut self, v: [f32; 3]) -> Self {
        for (i, x) in v.iter().enumerate() {
            self.payload[4 * i..4 * i + 4].copy_from_slice(&x.to_le_bytes());
        }
        self
    }
    /// A result whose payload holds one u64 (TIME_SYNC pod time).
    pub fn with_u64(mut self, v: u64) -> Self {
        self.payload[..8].copy_from_slice(&v.to_le_bytes());
        self
    }
    /// The payload read as three f32.
    pub fn payload_f32x3(&self) -> [f32; 3] {
        get_f32x3(&self.payload, 0)
    }
    /// The payload read as one u64.
    pub fn payload_u64(&self) -> u64 {
        get_u64(&self.payload, 0)
    }

    /// The 64 wire bytes.
    pub fn encode(&self) -> [u8; REPORT_SIZE] {
        let mut b = [0u8; REPORT_SIZE];
        b[0] = ReportId::CommandResult as u8;
        b[1] = self.command;
        b[2] = self.token;
        b[3] = self.status as u8;
        put_u64(&mut b, 4, self.t_pod_us);
        b[12..CRC_OFFSET].copy_from_slice(&self.payload);
        seal(&mut b);
        b
    }

    /// Parses and checks 64 wire bytes.
    pub fn decode(data: &[u8]) -> Result<Self, DecodeError> {
        check_frame(data, ReportId::CommandResult)?;
        let status = CommandStatus::from_u8(data[3]).ok_or(DecodeError::BadValue {
            offset: 3,
            value: data[3],
        })?;
        let mut payload = [0u8; RESULT_PAYLOAD_LEN];
        payload.copy_from_slice(&data[12..CRC_OFFSET]);
        Ok(CommandResultReport {
            command: data[1],
            token: data[2],
            status,
            t_pod_us: get_u64(data, 4),
            payload,
        })
    }
}

/// Any report, decoded by its id byte.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Report {
    /// SAMPLE.
    Sample(SampleReport),
    /// INFO.
    Info(InfoReport),
    /// COMMAND.
    Command(CommandReport),
    /// COMMAND_RESULT.
    CommandResult(CommandResultReport),
}

/// Decodes any report by its first byte.
pub fn decode_report(data: &[u8]) -> Result<Report, DecodeError> {
    if data.len() != REPORT_SIZE {
        return Err(DecodeError::WrongLength { len: data.len() });
    }
    match ReportId::from_u8(data[0]) {
        Some(ReportId::Sample) => SampleReport::decode(data).map(Report::Sample),
        Some(ReportId::Info) => InfoReport::decode(data).map(Report::Info),
        Some(ReportId::Command) => CommandReport::decode(data).map(Report::Command),
        Some(ReportId::CommandResult) => {
            CommandResultReport::decode(data).map(Report::CommandResult)
        }
        None => Err(DecodeError::WrongReportId { found: data[0] }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc16_check_value() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
    }

    fn sample() -> SampleReport {
        SampleReport {
            flags: SampleFlags::AT_REST | SampleFlags::TIME_SYNCED,
            seq: 0xDEAD_BEEF,
            t_pod_us: 0x0123_4567_89AB_CDEF,
            quat_world_from_sensor: [1.0, -0.0, 0.5, -0.25],
            acc_world_mps2: [-3.5, 1e-7, 156.9],
            gyr_sensor_rps: [69.8, -69.8, 0.0],
            temperature_cdeg: -1234,
            dropped_count: 65535,
            body_location: BodyLocation::RightLowerLeg,
        }
    }

    #[test]
    fn sample_layout_and_round_trip() {
        let s = sample();
        let b = s.encode();
        assert_eq!(b[0], 0x01);
        assert_eq!(b[1], 1);
        assert_eq!(&b[4..8], &0xDEAD_BEEFu32.to_le_bytes());
        assert_eq!(&b[16..20], &1.0f32.to_le_bytes());
        assert_eq!(&b[56..58], &(-1234i16).to_le_bytes());
        assert_eq!(b[60], 6);
        assert_eq!(b[61], 0);
        assert_eq!(get_u16(&b, 62), crc16(&b[..62]));
        assert_eq!(SampleReport::decode(&b), Ok(s));
    }

    #[test]
    fn every_single_bit_flip_is_rejected() {
        let b = sample().encode();
        for byte in 0..REPORT_SIZE {
            for bit in 0..8 {
                let mut m = b;
                m[byte] ^= 1 << bit;
                assert!(decode_report(&m).is_err(), "flip {byte}.{bit} accepted");
            }
        }
    }

    #[test]
    fn errors_name_the_problem() {
        let b = sample().encode();
        assert_eq!(
            SampleReport::decode(&b[..63]),
            Err(DecodeError::WrongLength { len: 63 })
        );
        assert_eq!(
            InfoReport::decode(&b),
            Err(DecodeError::WrongReportId { found: 1 })
        );
        let mut v = b;
        v[1] = 2;
        seal(&mut v);
        assert_eq!(
            SampleReport::decode(&v),
            Err(DecodeError::UnsupportedVersion { found: 2 })
        );
        let mut l = b;
        l[60] = 7;
        seal(&mut l);
        assert_eq!(
            SampleReport::decode(&l),
            Err(DecodeError::BadValue {
                offset: 60,
                value: 7
            })
        );
        let mut u = [0u8; 64];
        u[0] = 9;
        assert_eq!(
            decode_report(&u),
            Err(DecodeError::WrongReportId { found: 9 })
        );
    }

    #[test]
    fn command_and_result_round_trip() {
        let c = CommandReport::time_sync(42, 1_700_000_000_000_000);
        let b = c.encode();
        assert_eq!(b[1], 7);
        assert_eq!(b[2], 42);
        let d = CommandReport::decode(&b).unwrap();
        assert_eq!(d.arg_u64(), 1_700_000_000_000_000);
        assert_eq!(CommandReport::reboot_bootloader(1).arg_u32(), REBOOT_MAGIC);
        let r = CommandResultReport::new(4, 9, CommandStatus::Ok, 55).with_f32x3([1.0, 2.0, -3.0]);
        let rb = r.encode();
        assert_eq!(rb[3], 0);
        let rd = CommandResultReport::decode(&rb).unwrap();
        assert_eq!(rd, r);
        assert_eq!(rd.payload_f32x3(), [1.0, 2.0, -3.0]);
        let mut bad = b;
        bad[1] = 0xEE;
        seal(&mut bad);
        assert_eq!(
            CommandReport::decode(&bad),
            Err(DecodeError::BadValue {
                offset: 1,
                value: 0xEE
            })
        );
    }

    #[test]
    fn enums_cover_their_wire_values() {
        for (i, c) in Command::ALL.iter().enumerate() {
            assert_eq!(*c as u8, i as u8 + 1);
        }
        for (i, s) in CommandStatus::ALL.iter().enumerate() {
            assert_eq!(CommandStatus::from_u8(i as u8), Some(*s));
        }
        assert_eq!(LedCode::from_u8(7), None);
        assert_eq!(BodyLocation::LeftForearm.smpl_joint(), Some(18));
    }
}
