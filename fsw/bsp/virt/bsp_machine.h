/* bsp_machine.h: ARM virt's clock for bsp_gate.c (bsp_gate.h): the generic
 * timer's virtual counter, tick_ns a count (bsp_virt.c). */
#define BSP_CLOCK 1

extern uint32_t bsp_tick_ns; /* 1e9 / CNTFRQ (16 on QEMU) */

static inline uint64_t bsp_machine_ns(uint64_t count) {
  return count * bsp_tick_ns;
}
