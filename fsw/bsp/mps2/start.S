/* start.S: reset entry of the FSW on QEMU's `mps2-an385` (Cortex-M3, bare metal). The core
 * reads the initial stack pointer and the reset vector from the vector table at 0; reset:
 * zero .bss, call main. A fault ends QEMU by semihosting (bsp_mps2.c, bsp_fault). */
    .syntax unified
    .thumb
    .section .vectors, "a"
    .global __vectors
__vectors:
    .word __stack_top
    .word _reset
    .rept 14
    .word bsp_fault            /* NMI, HardFault, MemManage, BusFault, UsageFault, ... */
    .endr

    .text
    .thumb_func
    .global _reset
_reset:
    ldr r0, =__bss_start
    ldr r1, =__bss_end
    movs r2, #0
1:  cmp r0, r1
    itt lo
    strlo r2, [r0], #4
    blo 1b
    bl main
2:  b 2b
