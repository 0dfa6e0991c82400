/* bsp_virt.c: the FSW's BSP on QEMU's ARM `virt` machine, bare metal
 * (docs/full-system.md).
 *
 * The register file is RAM at bl_regfile (virt.ld), a region of guest RAM the
 * board node maps from the host (a shared memory-backend-file). The board's
 * cycle signal is the gate: bsp_gate() is the FSW's wait point; the board's TCG
 * plugin (fsw/qemu/gate.c) holds the vCPU on its first instruction until the
 * doorbell rings, and takes arriving there as the previous cycle's ack.
 * Messages go to the PL011 UART; a fatal error ends QEMU by semihosting.
 *
 * The clock (docs/full-system.md, "Guest time"): after its ack (bsp_ack, the
 * plugin's done point) the FSW sleeps (WFI on the generic timer's virtual timer,
 * through the GIC) until the next cycle's start in guest time, which the board
 * wrote in bl_clock before this cycle's doorbell, then waits at the gate; under
 * -icount sleep=off QEMU warps guest time to the timer's deadline. So every
 * cycle starts at the same guest time on every run, one frame per cycle, and
 * bsp_time_ns() (the board's epoch + the virtual counter) reads the cycle's sim
 * time when its frame starts. The sleep runs while the board does the rest of
 * its tick. */
#include <stdint.h>

#include "bsp.h"
#include "exec.h"

#define UART0                                                                  \
  0x09000000u /* PL011: data register at +0, flag register at +0x18 */
#define UART_FR_TXFF (1u << 5)

extern uint8_t bl_regfile[];
static exec_state fsw; /* all of the FSW's state: static, no allocation */

/* Written by the board (shared RAM, never loaded or zeroed: virt.ld). */
extern volatile struct {
  uint64_t next_ns;  /* guest time the next cycle starts at (before each doorbell) */
  uint64_t epoch_ns; /* sim time at guest time 0 (once, before the boot) */
  uint64_t first_ns; /* guest time cycle 0 starts at (once, before the boot) */
} bl_clock;

#define GICD 0x08000000u /* GICv2 distributor */
#define GICC 0x08010000u /* GICv2 CPU interface */
#define VTIMER_INTID 27u /* PPI 11: the virtual timer */
#define REG(a) (*(volatile uint32_t *)(a))

static uint32_t tick_ns; /* the generic timer's period, 1e9 / CNTFRQ (16 on QEMU) */
static uint64_t next_ns;  /* the coming cycle's start (guest time); 0: no clock */
static uint64_t woke;     /* the virtual counter when the sleep ended */
uint64_t bsp_cycle_time_ns; /* bsp_time_ns() when the last cycle's frame started */

static uint64_t cntvct(void) {
  uint32_t lo, hi;
  __asm__ volatile("isb\n\tmrrc p15, 1, %0, %1, c14" : "=r"(lo), "=r"(hi));
  return ((uint64_t)hi << 32) | lo;
}

static void cntv_ctl(uint32_t v) {
  __asm__ volatile("mcr p15, 0, %0, c14, c3, 1\n\tisb" : : "r"(v));
}

static void timer_init(void) {
  uint32_t frq;
  __asm__ volatile("mrc p15, 0, %0, c14, c0, 0" : "=r"(frq));
  tick_ns = 1000000000u / frq;
  REG(GICD + 0x000) = 1;                  /* GICD_CTLR: forward interrupts */
  REG(GICD + 0x100) = 1u << VTIMER_INTID; /* GICD_ISENABLER0 */
  REG(GICC + 0x004) = 0xF0;               /* GICC_PMR: priority 0 passes */
  REG(GICC + 0x000) = 1;                  /* GICC_CTLR: signal the CPU */
}

/* Sleep until guest time `ns`: the virtual timer's compare value, WFI (IRQs stay
 * masked in the CPSR: the pending interrupt wakes the core, no handler runs),
 * then the timer off and its latched pending state cleared. */
static void sleep_until(uint64_t ns) {
  uint64_t t = ns + tick_ns - 1;
  t = tick_ns == 16 ? t >> 4 : t / tick_ns; /* 62.5 MHz: no 64-bit division */
  __asm__ volatile("mcrr p15, 3, %0, %1, c14" : : "r"((uint32_t)t),
                   "r"((uint32_t)(t >> 32)));
  cntv_ctl(1); /* enabled, not masked */
  while ((woke = cntvct()) < t)
    __asm__ volatile("wfi");
  cntv_ctl(0);
  REG(GICD + 0x280) = 1u << VTIMER_INTID; /* GICD_ICPENDR0 */
}

uint64_t bsp_time_ns(void) { return bl_clock.epoch_ns + cntvct() * tick_ns; }

uint8_t *bsp_regs(void) { return bl_regfile; }

/* The wait point: the plugin blocks the vCPU here; noinline so it has one
 * address. */
__attribute__((noinline, used)) void bsp_gate(void) {
  __asm__ volatile("" ::: "memory");
}

/* The ack point: the plugin (done=) answers the board here; noinline so it has
 * one address. */
__attribute__((noinline, used)) void bsp_ack(void) {
  __asm__ volatile("" ::: "memory");
}

int bsp_wait_cycle(void) {
  if (next_ns) /* 0: the board maps no clock (system.clock = "") */
    sleep_until(next_ns);
  else
    woke = cntvct();
  bsp_gate();
  bsp_cycle_time_ns = bl_clock.epoch_ns + woke * tick_ns;
  return 0; /* the board stopping ends QEMU at the gate: no return for it */
}

/* Read before the ack: the board writes the next value after it. */
void bsp_cycle_done(void) {
  next_ns = bl_clock.next_ns;
  bsp_ack();
}

static void uart_puts(const char *s) {
  volatile uint32_t *uart = (volatile uint32_t *)UART0;
  for (; *s; s++) {
    while (uart[0x18 / 4] & UART_FR_TXFF) {
    }
    uart[0] = (uint32_t)(unsigned char)*s;
  }
}

/* Semihosting SYS_EXIT (0x18): QEMU exits, 0 for ADP_Stopped_ApplicationExit,
 * else 1. */
static void semihost_exit(int ok) {
  register uint32_t op __asm__("r0") = 0x18;
  register uint32_t why __asm__("r1") = ok ? 0x20026u : 0x20023u;
  __asm__ volatile("bkpt 0xab" : : "r"(op), "r"(why) : "memory");
  for (;;) {
  }
}

int main(void) {
  if (bsp_rd32(BL_SBC_MAGIC_ADDR) != BL_BOARD_MAGIC ||
      bsp_rd16(BL_SBC_VERSION_ADDR) != BL_BOARD_VERSION) {
    uart_puts("fsw: bl_regfile: not a register file of this datasheet version "
              "(SBC.magic, SBC.version)\n");
    semihost_exit(0 == 1);
  }
  timer_init();
  next_ns = bl_clock.first_ns;
  exec_init(&fsw, &ADCS_DEFAULT_PARAMS);
  exec_run(&fsw);
  semihost_exit(1);
  return 0;
}
