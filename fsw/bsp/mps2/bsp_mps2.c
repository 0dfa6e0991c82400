/* bsp_mps2.c: the FSW's BSP on QEMU's `mps2-an385` machine (Cortex-M3, no FPU:
 * soft float), bare metal (docs/full-system.md): what is this machine's; the
 * register file, the gate, the clock and main() are bsp_gate.c's, the exit
 * arm_semihost.c's (semihosting).
 *
 * Messages go to the CMSDK UART0; a fault ends QEMU by semihosting.
 *
 * The clock: the FPGA system control block's COUNTER, which counts the 25 MHz
 * system clock (40 ns; PRESCALE 0 from reset: one count a clock) from reset,
 * and the CMSDK APB TIMER1 as the deadline. QEMU computes COUNTER from guest
 * time when it is read and arms no timer for it, so while the FSW runs no QEMU
 * timer is armed: a gdb stop costs no guest time (under -icount sleep=off a
 * stopped vCPU lets QEMU move guest time to the next armed deadline,
 * docs/full-system.md, "Debugging"). bsp_machine_now() counts its wraps (each
 * 2^32 counts, 171.8 s: it is read at least once a cycle). A sleep loads TIMER1
 * with the counts to go, and with its interrupt enabled in the NVIC and PRIMASK
 * set (start.S) sleeps in WFI — a pending interrupt that PRIMASK alone masks
 * wakes the core (ARMv7-M), no handler runs — and stops it again. The CMSDK
 * watchdog, which QEMU 7.2 runs from reset (armed at 2^32 counts), is run out
 * in bsp_machine_init. Not TIMER0 free-running (the clock before this one): a
 * running timer is always an armed deadline (its next wrap). SysTick would do
 * as the deadline too, but its 24 bits (0.67 s) hold no long frame. */
#include <stdint.h>

#include "bsp_gate.h"
#include "bsp_machine.h"

/* CMSDK APB UART: DATA +0, STATE +4, CTRL +8, BAUDDIV +0x10 */
#define UART0 0x40004000u
/* CMSDK APB timer: CTRL +0, VALUE +4, RELOAD +8, INTSTATUS +0xC */
#define TIMER1 0x40001000u
/* MPS2 FPGA system control and I/O: COUNTER +0x18 */
#define FPGAIO 0x40028000u
/* CMSDK APB watchdog: WDOGLOAD +0, WDOGLOCK +0xC00 */
#define WDOG 0x40008000u
#define WDOG_UNLOCK 0x1ACCE551u
#define TIMER1_IRQ 9u
#define TIMER_EN 1u    /* CTRL: enable */
#define TIMER_IRQEN 8u /* CTRL: interrupt enable */
#define NVIC_ISER0 0xE000E100u
#define NVIC_ICPR0 0xE000E280u
#define REG(a) (*(volatile uint32_t *)(a))

/* COUNTER's wraps and its last count (bsp_machine_now) */
static uint32_t wraps, last;

/* COUNTER's counts since reset: a count below the last read is a wrap. */
uint64_t bsp_machine_now(void) {
  uint32_t count = REG(FPGAIO + 0x18);
  if (count < last)
    wraps++;
  last = count;
  return ((uint64_t)wraps << 32) | count;
}

/* The watchdog: QEMU 7.2's counts down from reset (0xFFFFFFFF counts, 171.8 s:
 * an armed deadline; later QEMUs start it with its interrupt, INTEN). Loaded
 * with 1 it expires twice within 80 ns and stops (its interrupt and its reset
 * are off: WDOGCONTROL 0); on a stopped one the load only sets its limit. */
void bsp_machine_init(void) {
  REG(WDOG + 0xC00) = WDOG_UNLOCK;
  REG(WDOG) = 1;
  REG(TIMER1) = 0;
  REG(NVIC_ISER0) = 1u << TIMER1_IRQ; /* its pending state wakes WFI */
}

/* Sleep until guest time `ns` (rounded up to the clock's 40 ns): TIMER1 loaded
 * with the counts to go, WFI until its interrupt, then TIMER1 off and its
 * interrupt cleared (in the timer and the NVIC). TIMER1 counts from when it is
 * loaded, not in step with the clock, and the wake comes some instructions
 * after its interrupt: loaded for the whole wait just after the clock's count
 * turned (RISC-V virt's way, bsp_riscv_virt.c), the clock (then TIMER0) still
 * read a count late in 14 of the clock test's 20 cycles. So TIMER1 is loaded
 * for two counts (80 ns) less, and the rest of the wait is spent reading the
 * clock until it reaches the deadline's count: it then reads exactly that count
 * (a read is a few instructions, less than a count). More than 2^32 counts to
 * go: in steps. */
uint64_t bsp_machine_sleep_until(uint64_t ns) {
  uint64_t t = (ns + TICK_NS - 1) / TICK_NS, woke;
  while ((woke = bsp_machine_now()) + 2 < t) {
    uint64_t d = t - woke - 2;
    REG(TIMER1 + 4) = d > 0xFFFFFFFFu ? 0xFFFFFFFFu : (uint32_t)d; /* VALUE */
    REG(TIMER1) = TIMER_EN | TIMER_IRQEN;
    while (!(REG(TIMER1 + 0xC) & 1u))
      __asm__ volatile("wfi");
    REG(TIMER1) = 0;
    REG(TIMER1 + 0xC) = 1u; /* INTCLEAR */
    REG(NVIC_ICPR0) = 1u << TIMER1_IRQ;
  }
  while (woke < t)
    woke = bsp_machine_now();
  return woke;
}

void bsp_machine_puts(const char *s) {
  REG(UART0 + 0x10) = 16; /* BAUDDIV: the smallest the UART takes */
  REG(UART0 + 0x8) = 1;   /* CTRL: TX enable */
  for (; *s; s++) {
    while (REG(UART0 + 0x4) & 1u) { /* STATE: TX buffer full */
    }
    REG(UART0) = (uint32_t)(unsigned char)*s;
  }
}

void bsp_fault(void) {
  bsp_machine_puts("fsw: fault (an exception: HardFault, BusFault, ...)\n");
  bsp_machine_exit(0);
}
