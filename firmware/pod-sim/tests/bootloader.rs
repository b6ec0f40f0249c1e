//! The flashing flow against the simulated RP2 ROM bootloader: reboot by command, the drive appears,
//! a UF2 without the version marker is refused, one with it boots the new version on the same port.

mod common;

use common::*;
use pod_sim::bootloader::{build_uf2, FAMILY_RP2350_ARM_S};
use std::net::TcpStream;
use std::time::Duration;

fn tiny_image(marker: &[u8]) -> Vec<u8> {
    // A vector table's worth of bytes, then the marker as the firmware's #[used] static would sit.
    let mut payload: Vec<u8> = (0..700u32).map(|i| (i * 7 % 251) as u8 + 1).collect();
    payload[300..300 + marker.len()].copy_from_slice(marker);
    payload
}

#[test]
fn reboot_to_bootloader_flash_and_come_back_with_the_new_version() {
    let dir = std::env::temp_dir().join(format!("pod-sim-boot-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let sim = SimProcess::start(&[
        "--bootloader-dir",
        dir.to_str().unwrap(),
        "--fw-version",
        "0.1.0",
    ]);
    let mut host = sim.connect();
    assert_eq!(&host.get_feature(0x02)[2..5], &[0, 1, 0]);

    host.command(8, 0x5A, &0xB007_100Du32.to_le_bytes());
    host.pump(3000);
    assert!(host.closed, "the pod left the bus");
    let info = wait_for(Duration::from_secs(5), || {
        std::fs::read_to_string(dir.join("INFO_UF2.TXT")).ok()
    })
    .expect("the bootloader drive appears");
    assert!(
        info.starts_with("UF2 Bootloader v1.0") && info.contains("Board-ID: RPI-RP2"),
        "{info}"
    );
    assert!(
        TcpStream::connect(("127.0.0.1", sim.port)).is_err(),
        "nothing listens in the bootloader"
    );

    // Not a sipose image: refused, removed, still in the bootloader.
    let foreign = dir.join("OTHER.UF2");
    std::fs::write(
        &foreign,
        build_uf2(
            &tiny_image(b"NOT_A_MARKER"),
            0x1000_0000,
            FAMILY_RP2350_ARM_S,
        ),
    )
    .unwrap();
    assert!(wait_for(Duration::from_secs(5), || (!foreign.exists()).then_some(())).is_some());
    assert!(dir.join("INFO_UF2.TXT").exists());
    assert!(TcpStream::connect(("127.0.0.1", sim.port)).is_err());

    std::fs::write(
        dir.join("FW.UF2"),
        build_uf2(
            &tiny_image(b"SIPOSE_FW:0.2.0\0"),
            0x1000_0000,
            FAMILY_RP2350_ARM_S,
        ),
    )
    .unwrap();
    let mut host = wait_for(Duration::from_secs(10), || {
        TcpStream::connect(("127.0.0.1", sim.port)).ok().map(drop)
    })
    .map(|_| sim.connect())
    .expect("the pod comes back on the same port");
    assert_eq!(
        &host.get_feature(0x02)[2..5],
        &[0, 2, 0],
        "INFO shows the flashed version"
    );
    assert!(
        !dir.join("INFO_UF2.TXT").exists() && !dir.join("FW.UF2").exists(),
        "drive files removed"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
