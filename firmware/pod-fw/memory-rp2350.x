/* RP2350 (Pico 2) memory map of the sipose pod firmware.
 *
 * Flash: the image may use the first 2 MiB minus the last 4 KiB sector, which holds the calibration
 * record (firmware/PROTOCOL.md; src/calib_store.rs writes it). The linker fails if the image grows
 * into it. A Pico 2 has 4 MiB; the 2 MiB layout is shared with the RP2040 build on purpose.
 */
MEMORY {
    FLASH : ORIGIN = 0x10000000, LENGTH = 2048K - 4K
    CALIB : ORIGIN = 0x101FF000, LENGTH = 4K
    /* SRAM0..7, striped. */
    RAM : ORIGIN = 0x20000000, LENGTH = 512K
    SRAM4 : ORIGIN = 0x20080000, LENGTH = 4K
    SRAM5 : ORIGIN = 0x20081000, LENGTH = 4K
}

/* The boot ROM looks for the IMAGE_DEF block (embassy-rp puts it in .start_block) in the first
 * 4 KiB of flash, so it goes straight after the vector table. */
SECTIONS {
    .start_block : ALIGN(4)
    {
        __start_block_addr = .;
        KEEP(*(.start_block));
        KEEP(*(.boot_info));
    } > FLASH
} INSERT AFTER .vector_table;

/* Move .text past the start block. */
_stext = ADDR(.start_block) + SIZEOF(.start_block);

/* picotool binary info entries. */
SECTIONS {
    .bi_entries : ALIGN(4)
    {
        __bi_entries_start = .;
        KEEP(*(.bi_entries));
        . = ALIGN(4);
        __bi_entries_end = .;
    } > FLASH
} INSERT AFTER .text;

/* An optional end block (signatures, block loops), last in the image. */
SECTIONS {
    .end_block : ALIGN(4)
    {
        __end_block_addr = .;
        KEEP(*(.end_block));
    } > FLASH
} INSERT AFTER .uninit;

PROVIDE(start_to_end = __end_block_addr - __start_block_addr);
PROVIDE(end_to_start = __start_block_addr - __end_block_addr);
