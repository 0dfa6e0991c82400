/* bsp_riscv_virt.c: the FSW's BSP on QEMU's RISC-V `virt` machine (RV32IMAFDC
 * under qemu-system-riscv32, RV64IMAFDC under qemu-system-riscv64: the same
 * source), bare metal in machine mode (docs/full-system.md).
 *
 * As on ARM's virt (bsp/virt/bsp_virt.c): the register file is RAM at
 * bl_regfile (riscv-virt.ld), in the guest RAM the board node shares with QEMU;
 * bsp_gate() is the wait point where the board's TCG plugin (fsw/qemu/gate.c)
 * holds the hart until the doorbell; bsp_ack() the ack point. Messages go to
 * the NS16550 UART; a fatal error or a trap (start.S) ends QEMU through the
 * SiFive test device (exit code 1).
 *
 * The clock (docs/full-system.md, "Guest time"): after its ack the FSW sleeps
 * until the next cycle's start in guest time, which the board wrote in
 * bl_clock before this cycle's doorbell: the CLINT's mtimecmp, WFI with the
 * machine timer interrupt enabled in mie and interrupts off in mstatus (the
 * pending MTIP wakes the hart, no trap is taken); under -icount sleep=off QEMU
 * warps guest time to the deadline. mtime counts guest time at 10 MHz (100 ns). */
#include <stdint.h>

#include "bsp.h"
#include "exec.h"

#define UART0 0x10000000u /* NS16550A: THR +0, LSR +5 (bit 5: THR empty) */
#define TEST_DEV 0x00100000u /* SiFive test: 0x5555 pass, (code << 16) | 0x3333 fail */
#define CLINT_MTIMECMP 0x02004000u /* hart 0's, u64 */
#define CLINT_MTIME 0x0200BFF8u    /* u64, 10 MHz */
#define TICK_NS 100u
#define MIE_MTIE (1u << 7)
#define REG8(a) (*(volatile uint8_t *)(a))
#define REG32(a) (*(volatile uint32_t *)(a))

extern uint8_t bl_regfile[];
static exec_state fsw; /* all of the FSW's state: static, no allocation */

/* Written by the board (shared RAM, never loaded or zeroed: riscv-virt.ld). */
extern volatile struct {
  uint64_t next_ns;  /* guest time the next cycle starts at (before each doorbell) */
  uint64_t epoch_ns; /* sim time at guest time 0 (once, before the boot) */
  uint64_t first_ns; /* guest time cycle 0 starts at (once, before the boot) */
} bl_clock;

static uint64_t next_ns;    /* the coming cycle's start (guest time); 0: no clock */
static uint64_t woke;       /* mtime when the sleep ended */
uint64_t bsp_cycle_time_ns; /* bsp_time_ns() when the last cycle's frame started */

static uint64_t mtime(void) { /* the two halves, read until the high one holds */
  uint32_t hi, lo;
  do {
    hi = REG32(CLINT_MTIME + 4);
    lo = REG32(CLINT_MTIME);
  } while (REG32(CLINT_MTIME + 4) != hi);
  return ((uint64_t)hi << 32) | lo;
}

static void mtimecmp(uint64_t t) { /* high half to all ones first: no early match */
  REG32(CLINT_MTIMECMP + 4) = 0xFFFFFFFFu;
  REG32(CLINT_MTIMECMP) = (uint32_t)t;
  REG32(CLINT_MTIMECMP + 4) = (uint32_t)(t >> 32);
}

/* Sleep until guest time `ns` (rounded up to mtime's 100 ns): mtimecmp, WFI,
 * then the compare value back to the far future (MTIP cleared). QEMU 7.2 arms
 * the timer relative to the current count (now + (mtimecmp - mtime) * 100 ns),
 * so the hart would wake as far after the deadline as guest time was into its
 * count when mtimecmp was written (0-99 ns): first wait for the count to turn,
 * then the wake is a few ns after the deadline and mtime reads the deadline's
 * count. */
static void sleep_until(uint64_t ns) {
  uint64_t t = (ns + TICK_NS - 1) / TICK_NS, now = mtime();
  while (mtime() == now) {
  }
  mtimecmp(t);
  while ((woke = mtime()) < t)
    __asm__ volatile("wfi");
  mtimecmp(~(uint64_t)0);
}

uint64_t bsp_time_ns(void) { return bl_clock.epoch_ns + mtime() * TICK_NS; }

uint8_t *bsp_regs(void) { return bl_regfile; }

/* The wait point: the plugin blocks the hart here; noinline so it has one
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
    woke = mtime();
  bsp_gate();
  bsp_cycle_time_ns = bl_clock.epoch_ns + woke * TICK_NS;
  return 0; /* the board stopping ends QEMU at the gate: no return for it */
}

/* Read before the ack: the board writes the next value after it. */
void bsp_cycle_done(void) {
  next_ns = bl_clock.next_ns;
  bsp_ack();
}

static void uart_puts(const char *s) {
  for (; *s; s++) {
    while (!(REG8(UART0 + 5) & 0x20u)) {
    }
    REG8(UART0) = (uint8_t)*s;
  }
}

static void uart_hex(uintptr_t v) { /* XLEN / 4 hex digits */
  enum { N = 2 * sizeof v };
  char b[N + 3] = "0x";
  for (int i = 0; i < N; i++)
    b[2 + i] = "0123456789abcdef"[(v >> (4 * (N - 1 - i))) & 0xFu];
  b[N + 2] = 0;
  uart_puts(b);
}

static void __attribute__((noreturn)) test_exit(int code) {
  REG32(TEST_DEV) = code ? ((uint32_t)code << 16) | 0x3333u : 0x5555u;
  for (;;) {
  }
}

/* start.S's trap vector: any exception (a bad access, an illegal instruction). */
void bsp_fault(uintptr_t mcause, uintptr_t mepc, uintptr_t mtval) {
  uart_puts("fsw: fault: mcause ");
  uart_hex(mcause);
  uart_puts(" mepc ");
  uart_hex(mepc);
  uart_puts(" mtval ");
  uart_hex(mtval);
  uart_puts("\n");
  test_exit(1);
}

int main(void) {
  if (bsp_rd32(BL_SBC_MAGIC_ADDR) != BL_BOARD_MAGIC ||
      bsp_rd16(BL_SBC_VERSION_ADDR) != BL_BOARD_VERSION) {
    uart_puts("fsw: bl_regfile: not a register file of this datasheet version "
              "(SBC.magic, SBC.version)\n");
    test_exit(1);
  }
  __asm__ volatile("csrw mie, %0" : : "r"(MIE_MTIE));
  next_ns = bl_clock.first_ns;
  exec_init(&fsw, &ADCS_DEFAULT_PARAMS);
  exec_run(&fsw);
  test_exit(1);
  return 0;
}
