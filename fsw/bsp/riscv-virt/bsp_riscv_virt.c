/* bsp_riscv_virt.c: the FSW's BSP on QEMU's RISC-V `virt` machine (RV32IMAFDC
 * under qemu-system-riscv32, RV64IMAFDC under qemu-system-riscv64: the same
 * source), bare metal in machine mode (docs/full-system.md): what is this
 * machine's; the register file, the gate, the clock and main() are
 * bsp_gate.c's, as on ARM's virt.
 *
 * Messages go to the NS16550 UART; a fatal error or a trap (start.S) ends QEMU
 * through the SiFive test device (exit code 1).
 *
 * The clock: the CLINT's mtimecmp, WFI with the machine timer interrupt enabled
 * in mie and interrupts off in mstatus (the pending MTIP wakes the hart, no
 * trap is taken); mtime counts guest time at 10 MHz (100 ns). */
#include <stdint.h>

#include "bsp_gate.h"
#include "bsp_machine.h"

#define UART0 0x10000000u /* NS16550A: THR +0, LSR +5 (bit 5: THR empty) */
#define TEST_DEV 0x00100000u /* SiFive test: 0x5555 pass, (code << 16) | 0x3333 fail */
#define CLINT_MTIMECMP 0x02004000u /* hart 0's, u64 */
#define CLINT_MTIME 0x0200BFF8u    /* u64, 10 MHz */
#define MIE_MTIE (1u << 7)
#define REG8(a) (*(volatile uint8_t *)(a))
#define REG32(a) (*(volatile uint32_t *)(a))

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

/* Sleep until guest time `ns` (rounded up to mtime's 100 ns): mtimecmp, WFI.
 * mtimecmp stays at the passed deadline (MTIP pending, no trap: interrupts are
 * off in mstatus; the next sleep's compare value clears it): so no QEMU timer
 * is armed while the FSW runs. When gdb stops the hart, QEMU (-icount
 * sleep=off) warps guest time to the next timer deadline; a compare value
 * parked at all ones armed one at "never" (INT64_MAX ns), and after gdb's
 * detach guest time stood at 2^63 ns, every timer due at once: the hart made
 * no progress. QEMU 7.2 arms
 * the timer relative to the current count (now + (mtimecmp - mtime) * 100 ns),
 * so the hart would wake as far after the deadline as guest time was into its
 * count when mtimecmp was written (0-99 ns): first wait for the count to turn,
 * then the wake is a few ns after the deadline and mtime reads the deadline's
 * count. */
uint64_t bsp_machine_sleep_until(uint64_t ns) {
  uint64_t t = (ns + TICK_NS - 1) / TICK_NS, now = mtime(), woke;
  while (mtime() == now) {
  }
  mtimecmp(t);
  while ((woke = mtime()) < t)
    __asm__ volatile("wfi");
  return woke;
}

uint64_t bsp_machine_now(void) { return mtime(); }

void bsp_machine_init(void) {
  __asm__ volatile("csrw mie, %0" : : "r"(MIE_MTIE));
}

void bsp_machine_puts(const char *s) {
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
  bsp_machine_puts(b);
}

void bsp_machine_exit(int ok) {
  REG32(TEST_DEV) = ok ? 0x5555u : (1u << 16) | 0x3333u;
  for (;;) {
  }
}

/* start.S's trap vector: any exception (a bad access, an illegal instruction). */
void bsp_fault(uintptr_t mcause, uintptr_t mepc, uintptr_t mtval) {
  bsp_machine_puts("fsw: fault: mcause ");
  uart_hex(mcause);
  bsp_machine_puts(" mepc ");
  uart_hex(mepc);
  bsp_machine_puts(" mtval ");
  uart_hex(mtval);
  bsp_machine_puts("\n");
  bsp_machine_exit(0);
}
