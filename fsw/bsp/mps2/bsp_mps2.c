/* bsp_mps2.c: the FSW's BSP on QEMU's `mps2-an385` machine (Cortex-M3, no FPU:
 * soft float), bare metal (docs/full-system.md).
 *
 * As on `virt` (bsp/virt/bsp_virt.c): the register file is RAM at bl_regfile
 * (mps2.ld), in the machine's 16 MiB RAM the board node shares with QEMU; the
 * wait point is bsp_gate(), where the board's TCG plugin (fsw/qemu/gate.c)
 * holds the core until the doorbell. Messages go to the CMSDK UART0; a fatal
 * error or a fault ends QEMU by semihosting. No clock block: guest time is the
 * instructions (docs/full-system.md, "Other machines"). */
#include <stdint.h>

#include "bsp.h"
#include "exec.h"

#define UART0 0x40004000u /* CMSDK APB UART: DATA +0, STATE +4, CTRL +8, BAUDDIV +0x10 */
#define REG(a) (*(volatile uint32_t *)(a))

extern uint8_t bl_regfile[];
static exec_state fsw; /* all of the FSW's state: static, no allocation */

uint8_t *bsp_regs(void) { return bl_regfile; }

/* The wait point: the plugin blocks the core here; noinline so it has one
 * address. */
__attribute__((noinline, used)) void bsp_gate(void) {
  __asm__ volatile("" ::: "memory");
}

int bsp_wait_cycle(void) {
  bsp_gate();
  return 0; /* the board stopping ends QEMU at the gate: no return for it */
}

void bsp_cycle_done(void) {}

static void uart_puts(const char *s) {
  REG(UART0 + 0x10) = 16; /* BAUDDIV: the smallest the UART takes */
  REG(UART0 + 0x8) = 1;   /* CTRL: TX enable */
  for (; *s; s++) {
    while (REG(UART0 + 0x4) & 1u) { /* STATE: TX buffer full */
    }
    REG(UART0) = (uint32_t)(unsigned char)*s;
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

void bsp_fault(void) {
  uart_puts("fsw: fault (an exception: HardFault, BusFault, ...)\n");
  semihost_exit(0);
}

int main(void) {
  if (bsp_rd32(BL_SBC_MAGIC_ADDR) != BL_BOARD_MAGIC ||
      bsp_rd16(BL_SBC_VERSION_ADDR) != BL_BOARD_VERSION) {
    uart_puts("fsw: bl_regfile: not a register file of this datasheet version "
              "(SBC.magic, SBC.version)\n");
    semihost_exit(0 == 1);
  }
  exec_init(&fsw, &ADCS_DEFAULT_PARAMS);
  exec_run(&fsw);
  semihost_exit(1);
  return 0;
}
