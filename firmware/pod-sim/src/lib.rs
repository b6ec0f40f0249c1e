//! The sipose pod simulator as a library: the motion generators, the IMU error model, the fault
//! injector, the TCP link, the bootloader drive and the real-time and offline runners that `pod-sim`
//! (src/main.rs) wires together. A library so the integration tests can build UF2 files and check the
//! generators with the same code.
#![warn(missing_docs)]

pub mod args;
pub mod bootloader;
pub mod clock;
pub mod faults;
pub mod feed;
pub mod geom;
pub mod link;
pub mod motion;
pub mod offline;
pub mod raw_csv;
pub mod realtime;
pub mod rng;
pub mod sensor;
