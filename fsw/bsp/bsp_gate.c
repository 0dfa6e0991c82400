/* bsp_gate.c: the FSW's side of the board's gate, shared by the bare-metal
 * BSPs (bsp/virt/, bsp/mps2/, bsp/riscv-virt/; bsp_gate.h;
 * docs/full-system.md).
 *
 * The register file is RAM at bl_regfile (the machine's .ld), a region of guest
 * RAM the board node maps from the host (a shared memory-backend-file). The
 * board's cycle signal is the gate: bsp_gate() is the FSW's wait point; the
 * board's TCG plugin (fsw/qemu/gate.c) holds the CPU on its first instruction
 * until the doorbell rings, and takes arriving there as the previous cycle's
 * ack — or, on a machine with the clock (BSP_CLOCK), arriving at the ack point
 * bsp_ack() (the plugin's done point).
 *
 * The clock (docs/full-system.md, "Guest time"): after its ack the FSW sleeps
 * (the machine's timer, WFI: bsp_machine_sleep_until) until the next cycle's
 * start in guest time, which the board wrote in bl_clock before this cycle's
 * doorbell, then waits at the gate; under -icount sleep=off QEMU warps guest
 * time to the timer's deadline. So every cycle starts at the same guest time on
 * every run, one frame per cycle, and bsp_time_ns() (the board's epoch + the
 * timer's count) reads the cycle's sim time when its frame starts. The sleep
 * runs while the board does the rest of its tick. Without the clock guest time
 * is the instructions (docs/full-system.md, "Other machines"). */
#include <stdint.h>

#include "bsp.h"
#include "bsp_gate.h"
#include "bsp_machine.h"
#include "exec.h"

extern uint8_t bl_regfile[];
static exec_state fsw; /* all of the FSW's state: static, no allocation */

uint8_t *bsp_regs(void) { return bl_regfile; }

/* The wait point: the plugin blocks the CPU here; noinline so it has one
 * address. */
__attribute__((noinline, used)) void bsp_gate(void) {
  __asm__ volatile("" ::: "memory");
}

#ifdef BSP_CLOCK
/* Written by the board (shared RAM, never loaded or zeroed: the .ld). */
extern volatile struct {
  uint64_t next_ns;  /* guest time the next cycle starts at (each doorbell) */
  uint64_t epoch_ns; /* sim time at guest time 0 (once, before the boot) */
  uint64_t first_ns; /* guest time cycle 0 starts at (once, before the boot) */
} bl_clock;

static uint64_t next_ns;    /* the coming cycle's start (guest time); 0: none */
static uint64_t woke;       /* the timer's count when the sleep ended */
uint64_t bsp_cycle_time_ns; /* bsp_time_ns() when the last frame started */

uint64_t bsp_time_ns(void) {
  return bl_clock.epoch_ns + bsp_machine_ns(bsp_machine_now());
}

/* The ack point: the plugin (done=) answers the board here; noinline so it has
 * one address. */
__attribute__((noinline, used)) void bsp_ack(void) {
  __asm__ volatile("" ::: "memory");
}

int bsp_wait_cycle(void) {
  if (next_ns) /* 0: the board maps no clock (system.clock = "") */
    woke = bsp_machine_sleep_until(next_ns);
  else
    woke = bsp_machine_now();
  bsp_gate();
  bsp_cycle_time_ns = bl_clock.epoch_ns + bsp_machine_ns(woke);
  return 0; /* the board stopping ends QEMU at the gate: no return for it */
}

/* Read before the ack: the board writes the next value after it. */
void bsp_cycle_done(void) {
  next_ns = bl_clock.next_ns;
  bsp_ack();
}
#else
int bsp_wait_cycle(void) {
  bsp_gate();
  return 0; /* the board stopping ends QEMU at the gate: no return for it */
}

void bsp_cycle_done(void) {} /* no ack point: the wait point acks */
#endif

int main(void) {
  if (bsp_rd32(BL_SBC_MAGIC_ADDR) != BL_BOARD_MAGIC ||
      bsp_rd16(BL_SBC_VERSION_ADDR) != BL_BOARD_VERSION) {
    bsp_machine_puts("fsw: bl_regfile: not a register file of this datasheet "
                     "version (SBC.magic, SBC.version)\n");
    bsp_machine_exit(0);
  }
  bsp_machine_init();
#ifdef BSP_CLOCK
  next_ns = bl_clock.first_ns;
#endif
  exec_init(&fsw, &ADCS_DEFAULT_PARAMS);
  exec_run(&fsw);
  bsp_machine_exit(1);
}
