/* arm_semihost.c: bsp_machine_exit (bsp_gate.h) on the ARM machines (virt,
 * mps2-an385): semihosting SYS_EXIT (0x18), QEMU exits, 0 for
 * ADP_Stopped_ApplicationExit, else 1. The trap is the profile's: BKPT 0xAB on
 * M-profile (mps2's Cortex-M3); on A-profile (virt's Cortex-A15) QEMU takes SVC
 * 0xAB in Thumb state (SVC 0x123456 in ARM state) — a BKPT there is a debug
 * exception (a prefetch abort into an empty vector table: the FSW hung). */
#include <stdint.h>

#include "bsp_gate.h"

#if defined(__ARM_ARCH_PROFILE) && __ARM_ARCH_PROFILE == 'M'
#define SEMIHOST_TRAP "bkpt 0xab"
#elif defined(__thumb__)
#define SEMIHOST_TRAP "svc 0xab"
#else
#define SEMIHOST_TRAP "svc 0x123456"
#endif

void bsp_machine_exit(int ok) {
  register uint32_t op __asm__("r0") = 0x18;
  register uint32_t why __asm__("r1") = ok ? 0x20026u : 0x20023u;
  __asm__ volatile(SEMIHOST_TRAP : : "r"(op), "r"(why) : "memory");
  for (;;) {
  }
}
