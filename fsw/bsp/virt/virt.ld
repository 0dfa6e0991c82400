/* virt.ld: memory map of the FSW on QEMU's ARM `virt` machine (docs/full-system.md).
 *   0x40000000  RAM base: QEMU puts its device tree here (below the image)
 *   0x40100000  the FSW image: .text, .rodata, .data, .bss, then its stack
 *   0x40F00000  bl_regfile: the board's register file (fsw/datasheet.toml), 1 MiB window,
 *               never loaded or zeroed by the ELF: the board node writes it, shared RAM
 *   0x40FFF000  bl_clock: the cycle's start in guest time and the epoch, the board writes */
ENTRY(_start)
MEMORY
{
    IMAGE (rwx) : ORIGIN = 0x40100000, LENGTH = 0x00E00000
}
bl_regfile = 0x40F00000;
bl_clock = 0x40FFF000;   /* the board's clock block (bsp_virt.c): the window's last page */
SECTIONS
{
    .text : { KEEP(*(.text.start)) *(.text*) } > IMAGE
    .ARM.exidx : { *(.ARM.exidx*) } > IMAGE
    .rodata : { *(.rodata*) } > IMAGE
    .data : { *(.data*) } > IMAGE
    .bss (NOLOAD) : ALIGN(8) {
        __bss_start = .;
        *(.bss*) *(COMMON)
        . = ALIGN(8);
        __bss_end = .;
    } > IMAGE
    .stack (NOLOAD) : ALIGN(8) { . += 0x10000; __stack_top = .; } > IMAGE
}
