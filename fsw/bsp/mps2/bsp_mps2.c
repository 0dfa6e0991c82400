/* bsp_mps2.c: the FSW's BSP on QEMU's `mps2-an385` machine (Cortex-M3, no FPU:
 * soft float), bare metal (docs/full-system.md): what is this machine's; the
 * register file, the gate and main() are bsp_gate.c's, the exit
 * arm_semihost.c's (semihosting).
 *
 * Messages go to the CMSDK UART0; a fault ends QEMU by semihosting. No clock
 * block, no ack point: guest time is the instructions (docs/full-system.md,
 * "Other machines"). */
#include <stdint.h>

#include "bsp_gate.h"

#define UART0 0x40004000u /* CMSDK APB UART: DATA +0, STATE +4, CTRL +8, BAUDDIV +0x10 */
#define REG(a) (*(volatile uint32_t *)(a))

void bsp_machine_init(void) {}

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
