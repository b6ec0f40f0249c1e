/* RP2040 (Pico) memory map of the sipose pod firmware.
 *
 * Flash: 256 bytes of boot2 (embassy-rp, W25Q080), then the image, which may use the first 2 MiB
 * minus the last 4 KiB sector: that sector holds the calibration record (firmware/PROTOCOL.md;
 * src/calib_store.rs writes it). The linker fails if the image grows into it.
 */
MEMORY {
    BOOT2 : ORIGIN = 0x10000000, LENGTH = 0x100
    FLASH : ORIGIN = 0x10000100, LENGTH = 2048K - 0x100 - 4K
    CALIB : ORIGIN = 0x101FF000, LENGTH = 4K
    /* SRAM0..3 striped; SRAM4/5 (the two 4 KiB banks) are left to the stacks' default placement. */
    RAM : ORIGIN = 0x20000000, LENGTH = 256K
}
