/* start.S: reset entry of the FSW on QEMU's `mps2-an385` (Cortex-M3, bare metal). The core
 * reads the initial stack pointer and the reset vector from the vector table at 0; reset:
 * mask interrupts (PRIMASK: the deadline timer's interrupt only wakes WFI, no handler runs),
 * zero .bss, call main (the clock, the FPGA block's COUNTER, counts from reset: bsp_mps2.c).
 * Every other vector — the faults, SVCall, PendSV, SysTick and the 32 external interrupts —
 * goes to bsp_fault (bsp_mps2.c): a message on the UART, semihosting exit 1; with PRIMASK set
 * none of the interrupts is ever taken. */
    .syntax unified
    .thumb
    .section .vectors, "a"
    .global __vectors
__vectors:
    .word __stack_top
    .word _reset
    .rept 14 + 32
    .word bsp_fault            /* NMI, HardFault, ..., SysTick, IRQ 0-31 */
    .endr

    .text
    .thumb_func
    .global _reset
_reset:
    cpsid i
    ldr r0, =__bss_start
    ldr r1, =__bss_end
    movs r2, #0
1:  cmp r0, r1
    itt lo
    strlo r2, [r0], #4
    blo 1b
    bl main
2:  b 2b
