/* mps2.ld: memory map of the FSW on QEMU's `mps2-an385` machine (Cortex-M3; docs/full-system.md).
 *   0x00000000  SSRAM1 (4 MiB): the vector table, then .text, .rodata
 *   0x21000000  the machine's RAM (16 MiB PSRAM): the board's shared RAM file; .data, .bss,
 *               the stack (the FSW's state where the board's @symbol peeks and pokes reach it)
 *   0x21F00000  bl_regfile: the board's register file (fsw/datasheet.toml), 1 MiB window,
 *               never loaded or zeroed by the ELF: the board node writes it
 *   0x21FFF000  bl_clock: the cycle's start in guest time and the epoch, the board writes */
ENTRY(_reset)
MEMORY
{
    SSRAM1 (rx) : ORIGIN = 0x00000000, LENGTH = 0x00400000
    PSRAM (rw) : ORIGIN = 0x21000000, LENGTH = 0x00F00000
}
bl_regfile = 0x21F00000;
bl_clock = 0x21FFF000;   /* the board's clock block (bsp_mps2.c): the window's last page */
SECTIONS
{
    .vectors : { KEEP(*(.vectors)) } > SSRAM1
    .text : { *(.text*) } > SSRAM1
    .ARM.exidx : { *(.ARM.exidx*) } > SSRAM1
    .rodata : { *(.rodata*) } > SSRAM1
    .data : { *(.data*) } > PSRAM
    .bss (NOLOAD) : ALIGN(8) {
        __bss_start = .;
        *(.bss*) *(COMMON)
        . = ALIGN(8);
        __bss_end = .;
    } > PSRAM
    .stack (NOLOAD) : ALIGN(8) { . += 0x10000; __stack_top = .; } > PSRAM
}
