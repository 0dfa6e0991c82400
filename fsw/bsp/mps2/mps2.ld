/* mps2.ld: memory map of the FSW on QEMU's `mps2-an385` machine (Cortex-M3; docs/full-system.md).
 *   0x00000000  SSRAM1 (4 MiB): the vector table, then .text, .rodata, .data, .bss, the stack
 *   0x21000000  the machine's RAM (16 MiB PSRAM): the board's shared RAM file
 *   0x21F00000  bl_regfile: the board's register file (fsw/datasheet.toml), 1 MiB window,
 *               never loaded or zeroed by the ELF: the board node writes it */
ENTRY(_reset)
MEMORY
{
    SSRAM1 (rwx) : ORIGIN = 0x00000000, LENGTH = 0x00400000
}
bl_regfile = 0x21F00000;
SECTIONS
{
    .vectors : { KEEP(*(.vectors)) } > SSRAM1
    .text : { *(.text*) } > SSRAM1
    .ARM.exidx : { *(.ARM.exidx*) } > SSRAM1
    .rodata : { *(.rodata*) } > SSRAM1
    .data : { *(.data*) } > SSRAM1
    .bss (NOLOAD) : ALIGN(8) {
        __bss_start = .;
        *(.bss*) *(COMMON)
        . = ALIGN(8);
        __bss_end = .;
    } > SSRAM1
    .stack (NOLOAD) : ALIGN(8) { . += 0x10000; __stack_top = .; } > SSRAM1
}
