/* arm_semihost.c: bsp_machine_exit (bsp_gate.h) on the ARM machines (virt,
 * mps2-an385): semihosting SYS_EXIT (0x18), QEMU exits, 0 for
 * ADP_Stopped_ApplicationExit, else 1. */
#include <stdint.h>

#include "bsp_gate.h"

void bsp_machine_exit(int ok) {
  register uint32_t op __asm__("r0") = 0x18;
  register uint32_t why __asm__("r1") = ok ? 0x20026u : 0x20023u;
  __asm__ volatile("bkpt 0xab" : : "r"(op), "r"(why) : "memory");
  for (;;) {
  }
}
