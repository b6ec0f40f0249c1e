//! sipose pod core: everything the IMU pod does that needs no hardware, so it can be tested on the host
//! and shared by the embassy firmware (`pod-fw`) and the simulator (`pod-sim`).
//!
//! - [`protocol`]: the 64-byte wire reports (PROTOCOL.md), encode/decode side by side.
//! - [`framing`]: COBS frames with a channel byte, for serial links and the simulator.
//! - [`calib`]: the calibration record kept in flash.
//! - [`fusion`]: VQF orientation fusion with the measured timestep.
//! - [`icm45686`]: register/FIFO driver for the TDK ICM-45686 over `embedded-hal-async` I2C.
//! - [`rest`], [`rate`]: rest detection with gyro bias averaging, measured IMU output rate.
//! - [`pod`]: the per-sample pipeline, command handling and status of one pod.
//! - `sim_bus` (feature `sim`): a fake I2C bus with an ICM-45686 register model.
#![no_std]
#![warn(missing_docs)]

#[cfg(test)]
extern crate std;

pub mod calib;
pub mod framing;
pub mod fusion;
pub mod icm45686;
pub mod pod;
pub mod protocol;
pub mod rate;
pub mod rest;
#[cfg(any(test, feature = "sim"))]
pub mod sim_bus;
