/* start.S: reset entry of the FSW on QEMU's RISC-V `virt` machine (RV32IMAFDC or RV64IMAFDC,
 * bare metal, machine mode). With -bios none QEMU's reset vector jumps to the RAM base, where this is
 * linked, with the ELF's segments loaded. Set gp, sp and tp (picolibc's errno is
 * thread-local), the trap vector (bsp_fault: a fault ends QEMU), zero .tbss and .bss, turn
 * on the FPU (mstatus.FS), call main. */
    .section .text.start, "ax"
    .global _start
_start:
    .option push
    .option norelax
    la gp, __global_pointer$
    .option pop
    la sp, __stack_top
    la tp, __tls_base
    la t0, trap
    csrw mtvec, t0
    csrw mie, zero
    li t0, (1 << 13)           /* mstatus.FS = Initial: the FPU on */
    csrs mstatus, t0
    csrw fcsr, zero            /* round to nearest, no flags */
    la t0, __tbss_start
    la t1, __tbss_end
1:  bgeu t0, t1, 2f
    sb zero, 0(t0)
    addi t0, t0, 1
    j 1b
2:  la t0, __bss_start
    la t1, __bss_end
3:  bgeu t0, t1, 4f
    sw zero, 0(t0)
    addi t0, t0, 4
    j 3b
4:  call main
5:  j 5b

    .balign 4                  /* mtvec: direct mode, 4-byte aligned */
trap:
    la sp, __stack_top         /* whatever the fault did to the stack */
    csrr a0, mcause
    csrr a1, mepc
    csrr a2, mtval
    call bsp_fault
6:  j 6b
