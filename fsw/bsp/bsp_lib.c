/* bsp_lib.c: the flight software as a shared library (build/native/libblacklion-fsw.so), for a
 * simulation that runs it in its own process instead of beside it (the single-process flat-sat,
 * blacklion.nodes.basilisk.reference.flatsat). The board is bsp_mem.c's plain memory: the
 * caller writes and reads the register file through bl_fsw_regs() and runs one cycle per
 * bl_fsw_cycle(), where the target BSP's doorbell would ring. */
#include "bsp_mem.h"
#include "exec.h"

static exec_state fsw; /* as main.c's: all of the FSW's state, no allocation */

/* A fresh board (zeroed registers, SBC.magic and SBC.version) and a freshly initialized FSW. */
void bl_fsw_reset(void)
{
    bsp_mem_reset();
    exec_init(&fsw, &ADCS_DEFAULT_PARAMS);
}

uint8_t *bl_fsw_regs(void) { return bsp_regs(); }

unsigned bl_fsw_regs_bytes(void) { return BL_REGFILE_BYTES; }

/* One FSW cycle, as exec_run runs it after each doorbell. */
void bl_fsw_cycle(void)
{
    exec_cycle(&fsw);
    bsp_cycle_done();
}
