/* riscv-virt.ld: memory map of the FSW on QEMU's RISC-V `virt` machine, 32- or 64-bit
 * (qemu-system-riscv32, qemu-system-riscv64: the same map; docs/full-system.md).
 *   0x80000000  RAM base: the FSW image (-bios none: the reset vector jumps here), .text,
 *               .rodata, .data, .sdata, TLS (picolibc's errno), .bss, then its stack
 *   0x80E00000  QEMU's device tree (the last 2 MiB boundary below the end of 16 MiB RAM)
 *   0x80F00000  bl_regfile: the board's register file (fsw/datasheet.toml), 1 MiB window,
 *               never loaded or zeroed by the ELF: the board node writes it, shared RAM
 *   0x80FFF000  bl_clock: the cycle's start in guest time and the epoch, the board writes */
OUTPUT_ARCH(riscv)
ENTRY(_start)
MEMORY
{
    IMAGE (rwx) : ORIGIN = 0x80000000, LENGTH = 0x00E00000
}
bl_regfile = 0x80F00000;
bl_clock = 0x80FFF000;   /* the board's clock block (bsp_riscv_virt.c): the window's last page */
SECTIONS
{
    .text : { KEEP(*(.text.start)) *(.text*) } > IMAGE
    .rodata : { *(.rodata*) *(.srodata*) } > IMAGE
    .data : ALIGN(8) {
        *(.data*)
        __global_pointer$ = . + 0x800;
        *(.sdata*)
    } > IMAGE
    /* thread-local storage: one thread, tp = __tls_base (.tdata loaded in place, .tbss
     * zeroed with .bss); the linker does not advance the location over .tbss: room made */
    .tdata : ALIGN(8) { __tls_base = .; *(.tdata .tdata.*) } > IMAGE
    .tbss (NOLOAD) : { __tbss_start = .; *(.tbss .tbss.*) *(.tcommon) __tbss_end = .; } > IMAGE
    .tbss_space (NOLOAD) : { . = ADDR(.tbss) + SIZEOF(.tbss); } > IMAGE
    .bss (NOLOAD) : ALIGN(8) {
        __bss_start = .;
        *(.sbss*) *(.bss*) *(COMMON)
        . = ALIGN(8);
        __bss_end = .;
    } > IMAGE
    .stack (NOLOAD) : ALIGN(16) { . += 0x10000; __stack_top = .; } > IMAGE
}
