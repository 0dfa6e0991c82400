/* bsp_gate.h: what the bare-metal BSPs share (bsp_gate.c) and what each
 * machine's BSP gives it (docs/full-system.md).
 *
 * bsp_gate.c is the FSW's side of the board's gate on every full-system
 * machine: the register file (bl_regfile, the machine's .ld), the wait point
 * bsp_gate() where the board's TCG plugin (fsw/qemu/gate.c) holds the CPU until
 * the doorbell, the ack point bsp_ack(), the guest clock over the board's clock
 * block (bl_clock) and main(). The machine's header bsp_machine.h (its BSP's
 * directory, on the include path) says whether it has the clock (BSP_CLOCK)
 * and, if so, how its timer counts convert to nanoseconds (bsp_machine_ns);
 * its BSP (bsp_<machine>.c) has the functions below. */
#ifndef BL_BSP_GATE_H
#define BL_BSP_GATE_H

#include <stdint.h>

/* Write a message on the machine's UART. */
void bsp_machine_puts(const char *s);

/* End QEMU: exit code 0 (ok != 0) or 1. */
void bsp_machine_exit(int ok) __attribute__((noreturn));

/* Before the first cycle: the machine's timer and interrupt setup. */
void bsp_machine_init(void);

/* With BSP_CLOCK: the guest timer's count (bsp_machine_ns(count) is its guest
 * time), and a sleep until guest time `ns` (the timer's deadline, WFI; under
 * -icount sleep=off QEMU warps guest time to it) returning the count when it
 * ended. */
uint64_t bsp_machine_now(void);
uint64_t bsp_machine_sleep_until(uint64_t ns);

/* The wait point and the ack point (the plugin's wait= and done=, found by
 * name in the ELF). */
void bsp_gate(void);
void bsp_ack(void);

#endif
