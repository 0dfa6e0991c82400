/* bsp_machine.h: mps2-an385's clock for bsp_gate.c (bsp_gate.h): the FPGA
 * block's COUNTER and the CMSDK APB TIMER1 at the 25 MHz system clock, 40 ns a
 * count (bsp_mps2.c). */
#define BSP_CLOCK 1
#define TICK_NS 40u

static inline uint64_t bsp_machine_ns(uint64_t count) {
  return count * TICK_NS;
}
