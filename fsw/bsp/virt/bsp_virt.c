/* bsp_virt.c: the FSW's BSP on QEMU's ARM `virt` machine, bare metal
 * (docs/full-system.md): what is this machine's; the register file, the gate,
 * the clock and main() are bsp_gate.c's, the exit arm_semihost.c's
 * (semihosting).
 *
 * Messages go to the PL011 UART. The clock: the generic timer's virtual timer,
 * through the GIC (bsp_machine_sleep_until). */
#include <stdint.h>

#include "bsp_gate.h"
#include "bsp_machine.h"

#define UART0                                                                  \
  0x09000000u /* PL011: data register at +0, flag register at +0x18 */
#define UART_FR_TXFF (1u << 5)

#define GICD 0x08000000u /* GICv2 distributor */
#define GICC 0x08010000u /* GICv2 CPU interface */
#define VTIMER_INTID 27u /* PPI 11: the virtual timer */
#define REG(a) (*(volatile uint32_t *)(a))

uint32_t bsp_tick_ns; /* the generic timer's period, 1e9 / CNTFRQ (16) */

static uint64_t cntvct(void) {
  uint32_t lo, hi;
  __asm__ volatile("isb\n\tmrrc p15, 1, %0, %1, c14" : "=r"(lo), "=r"(hi));
  return ((uint64_t)hi << 32) | lo;
}

static void cntv_ctl(uint32_t v) {
  __asm__ volatile("mcr p15, 0, %0, c14, c3, 1\n\tisb" : : "r"(v));
}

void bsp_machine_init(void) {
  uint32_t frq;
  __asm__ volatile("mrc p15, 0, %0, c14, c0, 0" : "=r"(frq));
  bsp_tick_ns = 1000000000u / frq;
  REG(GICD + 0x000) = 1;                  /* GICD_CTLR: forward interrupts */
  REG(GICD + 0x100) = 1u << VTIMER_INTID; /* GICD_ISENABLER0 */
  REG(GICC + 0x004) = 0xF0;               /* GICC_PMR: priority 0 passes */
  REG(GICC + 0x000) = 1;                  /* GICC_CTLR: signal the CPU */
}

uint64_t bsp_machine_now(void) { return cntvct(); }

/* Sleep until guest time `ns`: the virtual timer's compare value, WFI (IRQs
 * stay masked in the CPSR: the pending interrupt wakes the core, no handler
 * runs), then the timer off and its latched pending state cleared. */
uint64_t bsp_machine_sleep_until(uint64_t ns) {
  uint64_t t = ns + bsp_tick_ns - 1, woke;
  /* 62.5 MHz on QEMU: no 64-bit division */
  t = bsp_tick_ns == 16 ? t >> 4 : t / bsp_tick_ns;
  __asm__ volatile("mcrr p15, 3, %0, %1, c14"
                   :
                   : "r"((uint32_t)t), "r"((uint32_t)(t >> 32)));
  cntv_ctl(1); /* enabled, not masked */
  while ((woke = cntvct()) < t)
    __asm__ volatile("wfi");
  cntv_ctl(0);
  REG(GICD + 0x280) = 1u << VTIMER_INTID; /* GICD_ICPENDR0 */
  return woke;
}

void bsp_machine_puts(const char *s) {
  volatile uint32_t *uart = (volatile uint32_t *)UART0;
  for (; *s; s++) {
    while (uart[0x18 / 4] & UART_FR_TXFF) {
    }
    uart[0] = (uint32_t)(unsigned char)*s;
  }
}
