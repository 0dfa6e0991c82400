/* bsp_machine.h: RISC-V virt's clock for bsp_gate.c (bsp_gate.h): the CLINT's
 * mtime, 10 MHz (bsp_riscv_virt.c). */
#define BSP_CLOCK 1
#define TICK_NS 100u

static inline uint64_t bsp_machine_ns(uint64_t count) {
  return count * TICK_NS;
}
