/* gate.c: the board's lock-step gate for full-system QEMU, a TCG plugin
 * (docs/full-system.md).
 *
 *   qemu-system-arm ... -plugin libblgate.so,wait=0xADDR,bell=RFD,ack=WFD[,budget=N]
 *                                             [,done=0xADDR]
 *
 * The vCPU is held on the instruction at `wait` (the FSW's wait point,
 * bsp_gate) until the board writes one byte on the doorbell RFD; each later
 * arrival there is the previous cycle's end, answered on WFD as 'c' and the
 * cycle's guest instruction count (u64, little-endian). EOF on the doorbell
 * ends QEMU. Blocked in the plugin, the vCPU executes nothing: under -icount
 * its guest time stands still, so the cycles' instruction counts and guest time
 * are the same on every run. The instructions are counted per translation
 * block, inline.
 *
 * With done=ADDR the cycle's end is the FSW's arrival there instead (the first
 * after the doorbell; the wait point answers if it comes first): the FSW may go
 * on after its ack — the BSP's sleep until the next frame — while the board
 * does the rest of its tick. The count is then from the doorbell to the ack.
 * The first cycle's ack there is 'C' and holds the vCPU until the board writes
 * one more byte: the board checks the register map with the FSW standing still.
 *
 * With budget=N (> 0) a cycle (or the boot, before the first arrival) that has
 * run more than N instructions without reaching `wait` is hung: the plugin
 * answers 'h' (the boot: 'b') and the count, then holds the vCPU until the
 * board kills QEMU. The count is then checked at the start of every translation
 * block (a call per block instead of the inline add), so the cycle and the
 * count are the same on every run. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "plugin_abi.h"

int qemu_plugin_version = BL_QEMU_PLUGIN_VERSION;

static uint64_t wait_at;
static int bell = -1, ack = -1;
static uint64_t insns; /* guest instructions executed so far (inline counter) */
static uint64_t released; /* insns when the vCPU last left the gate */
static uint64_t arrivals;
static uint64_t budget; /* instructions a cycle may run; 0: no limit */
static uint64_t done_at; /* the ack point; 0: the wait point acks */
static int acked = 1;    /* this cycle's ack is sent (none before the boot's) */

static void put_ack(unsigned char what, uint64_t n) {
  unsigned char b[9] = {what};
  for (int i = 0; i < 8; i++)
    b[1 + i] = (unsigned char)(n >> (8 * i));
  size_t done = 0;
  while (done < sizeof b) {
    ssize_t w = write(ack, b + done, sizeof b - done);
    if (w < 0 && errno == EINTR)
      continue;
    if (w <= 0)
      _exit(0); /* the board is gone */
    done += (size_t)w;
  }
}

/* One byte from the board on the doorbell; EOF ends QEMU. */
static void read_bell(void) {
  unsigned char b;
  ssize_t n;
  do {
    n = read(bell, &b, 1);
  } while (n < 0 && errno == EINTR);
  if (n != 1)
    _exit(0); /* EOF: the board has stopped */
}

static void at_done(unsigned int vcpu, void *userdata) {
  (void)vcpu;
  (void)userdata;
  if (acked)
    return;
  acked = 1;
  /* the first cycle's ack at the ack point ('C'): held until the board has
   * checked the register map, so an FSW that runs on instead of sleeping cannot
   * race it */
  int hold = userdata == &done_at && arrivals == 1;
  put_ack(hold ? 'C' : 'c', insns - released);
  if (hold)
    read_bell();
}

static void at_gate(unsigned int vcpu, void *userdata) {
  if (arrivals++ > 0)
    at_done(vcpu, userdata);
  read_bell();
  released = insns;
  acked = 0;
}

/* Over budget: tell the board, then hold the vCPU until QEMU is ended (EOF on
 * the doorbell, or the board's signal). */
static void overrun(void) {
  put_ack(arrivals ? 'h' : 'b', insns - released);
  unsigned char b;
  for (;;) {
    ssize_t n = read(bell, &b, 1);
    if (n == 0 || (n < 0 && errno != EINTR))
      _exit(0);
  }
}

static void tb_exec_budget(unsigned int vcpu, void *n) {
  (void)vcpu;
  insns += (uint64_t)(uintptr_t)n;
  if (insns - released > budget)
    overrun();
}

static void on_translate(qemu_plugin_id_t id, struct qemu_plugin_tb *tb) {
  (void)id;
  size_t n = qemu_plugin_tb_n_insns(tb);
  if (budget)
    qemu_plugin_register_vcpu_tb_exec_cb(tb, tb_exec_budget,
                                         QEMU_PLUGIN_CB_NO_REGS,
                                         (void *)(uintptr_t)n);
  else
    qemu_plugin_register_vcpu_tb_exec_inline(tb, QEMU_PLUGIN_INLINE_ADD_U64,
                                             &insns, n);
  for (size_t i = 0; i < n; i++) {
    struct qemu_plugin_insn *insn = qemu_plugin_tb_get_insn(tb, i);
    uint64_t at = qemu_plugin_insn_vaddr(insn);
    if (at == wait_at)
      qemu_plugin_register_vcpu_insn_exec_cb(insn, at_gate,
                                             QEMU_PLUGIN_CB_NO_REGS, NULL);
    else if (done_at && at == done_at)
      qemu_plugin_register_vcpu_insn_exec_cb(insn, at_done,
                                             QEMU_PLUGIN_CB_NO_REGS, &done_at);
  }
}

static int arg(const char *a, const char *key, unsigned long long *v) {
  size_t k = strlen(key);
  if (strncmp(a, key, k) || a[k] != '=')
    return 0;
  char *end;
  *v = strtoull(a + k + 1, &end, 0);
  return *end == '\0' && end != a + k + 1;
}

int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info, int argc,
                        char **argv) {
  unsigned long long v, have = 0;
  for (int i = 0; i < argc; i++) {
    if (arg(argv[i], "wait", &v))
      wait_at = v, have |= 1;
    else if (arg(argv[i], "bell", &v))
      bell = (int)v, have |= 2;
    else if (arg(argv[i], "ack", &v))
      ack = (int)v, have |= 4;
    else if (arg(argv[i], "budget", &v))
      budget = v;
    else if (arg(argv[i], "done", &v))
      done_at = v;
    else {
      fprintf(stderr,
              "blgate: unknown argument %s (wait=, bell=, ack=, budget=, done=)\n",
              argv[i]);
      return -1;
    }
  }
  if (have != 7 || !info->system_emulation) {
    fprintf(stderr,
            "blgate: needs wait=ADDR,bell=FD,ack=FD under qemu-system-*\n");
    return -1;
  }
  qemu_plugin_register_vcpu_tb_trans_cb(id, on_translate);
  return 0;
}
