//! Picks the memory map for the chip feature and checks it matches the compilation target.

use std::env;
use std::fs;
use std::path::PathBuf;

fn main() {
    let rp2350 = env::var_os("CARGO_FEATURE_RP2350").is_some();
    let rp2040 = env::var_os("CARGO_FEATURE_RP2040").is_some();
    let target = env::var("TARGET").unwrap_or_default();
    let (memory, expected_target) = match (rp2350, rp2040) {
        (true, false) => ("memory-rp2350.x", "thumbv8m.main-none-eabihf"),
        (false, true) => ("memory-rp2040.x", "thumbv6m-none-eabi"),
        _ => panic!("pod-fw: enable exactly one of the features `rp2350` and `rp2040`"),
    };
    if target != expected_target {
        panic!("pod-fw: the {memory} build needs --target {expected_target}, not {target}");
    }
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    fs::copy(memory, out.join("memory.x")).expect("copy the memory map into OUT_DIR");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed={memory}");
    println!("cargo:rerun-if-changed=build.rs");
}
