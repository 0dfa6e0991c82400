"""A full-system board: the FSW's bare-metal ELF on a whole emulated machine (qemu-system-*),
lock-stepped by the gate plugin (fsw/qemu/gate.c; docs/full-system.md).

The register file is a window of the guest's RAM: the RAM is a file QEMU maps shared
(``memory-backend-file,share=on``) and the board node maps the window holding the register
file. The gate holds the vCPU at the FSW's wait point until the doorbell rings and answers each
cycle with its guest instruction count; ``-icount`` makes guest time those instructions.
"""

from __future__ import annotations

import dataclasses
import os
import struct
from pathlib import Path
from typing import Any

from blacklion.fields import ScenarioError
from blacklion.models import NUM, Table, checked, key

# the machines a board can be: an id -> the machine (-M; default: the id), emulator -> ELF
# e_machine, where RAM starts, the default CPU (its BSP in fsw/bsp/), the memory an ELF may
# load into besides the RAM (start, end), a fixed RAM size (MiB) if the machine has one. One
# machine name may be two processors' (virt: ARM's and RISC-V's): the emulator picks which.
MACHINES: dict[str, dict[str, Any]] = {
    "virt": {"emulators": {"qemu-system-arm": (40, "ARM")}, "ram_base": 0x40000000,
             "cpu": "cortex-a15", "bsp": "fsw/bsp/virt", "memory": [], "ram_mib": 0,
             "make": "arm-baremetal"},
    # Cortex-M3 (no FPU): SSRAM1 at 0 (the vector table), block RAM, SSRAM2/3; RAM 16 MiB
    "mps2-an385": {"emulators": {"qemu-system-arm": (40, "ARM")}, "ram_base": 0x21000000,
                   "cpu": "cortex-m3", "bsp": "fsw/bsp/mps2",
                   "memory": [(0, 0x400000), (0x01000000, 0x01010000),
                              (0x20000000, 0x20800000)], "ram_mib": 16,
                   "make": "mps2-baremetal"},
    # RISC-V virt, 32-bit (RV32GC, machine mode): -bios none jumps to the RAM base, where the
    # ELF is linked; QEMU's device tree at the last 2 MiB boundary below the RAM's end
    "riscv-virt": {"machine": "virt", "emulators": {"qemu-system-riscv32": (243, "RISC-V")},
                   "ram_base": 0x80000000, "cpu": "rv32", "bsp": "fsw/bsp/riscv-virt",
                   "memory": [], "ram_mib": 0, "args": ["-bios", "none"],
                   "make": "riscv-baremetal"},
    # ... and 64-bit (RV64GC): the same memory map, the same BSP built for it
    "riscv64-virt": {"machine": "virt", "emulators": {"qemu-system-riscv64": (243, "RISC-V")},
                     "ram_base": 0x80000000, "cpu": "rv64", "bsp": "fsw/bsp/riscv-virt",
                     "memory": [], "ram_mib": 0, "args": ["-bios", "none"],
                     "make": "riscv64-baremetal", "bits": 64},
}  # fmt: skip


def machine(name: str, emulator: str) -> dict[str, Any] | None:
    """The MACHINES entry of machine ``name`` under ``emulator`` (basename); else the first of
    that name (its emulators name the right one), None if there is none."""
    named = [m for k, m in MACHINES.items() if m.get("machine", k) == name]
    return next((m for m in named if emulator in m["emulators"]), named[0] if named else None)


E_MACHINE_NAMES = {2: "SPARC", 3: "x86", 8: "MIPS", 20: "PowerPC", 21: "PowerPC64", 40: "ARM",
                   43: "SPARC V9", 62: "x86-64", 183: "AArch64", 243: "RISC-V"}  # fmt: skip


class System(Table):
    """The ``system`` table of a board's config."""

    machine: str = key("a MACHINES name; required", "")
    cpu: str = key('"" = the machine\'s', "")
    ram_mib: int = key("guest RAM, MiB", 16)
    gate: str = key("the TCG plugin (make -C fsw arm-baremetal)", "fsw/build/qemu/libblgate.so")
    wait: str = key("ELF symbol: the FSW's wait point", "bsp_gate")
    done: str = key(
        "ELF symbol: the FSW's ack point, where its cycle's outputs are done (it may go on:"
        " the BSP's sleep until the next frame); an ELF without it acks at the wait point;"
        ' "" = none',
        "bsp_ack",
    )
    registers: str = key("ELF symbol: the register file's physical address", "bl_regfile")
    registers_at: int = key("or the address itself (0 = the symbol's)", 0)
    clock: str = key(
        "ELF symbol: the BSP's clock block (the cycle's start in guest time, the epoch: guest"
        ' time mapped to sim time); an ELF without it reads guest time unmapped; "" = none',
        "bl_clock",
    )
    icount_shift: int = key("guest ns per instruction = 2**shift", 0)
    max_instructions: int = key(
        "guest instructions one cycle may run before reaching the wait point (else: hung, the"
        " same cycle and count on every run); 0 = its frame's (1 s / cycle_hz >> icount_shift),"
        " -1 = no limit (the gate's inline count: no call per translation block)",
        0,
    )
    deadline_s: NUM = key("wall time for one cycle to reach the wait point", 10.0)


PAGE = 4096
CLOCK_BYTES = 24  # the clock block: u64 next_ns (each cycle), u64 epoch_ns, u64 first_ns


@dataclasses.dataclass
class FullSystem:
    """The ``system`` table as the node uses it: checked against the machine and the ELF."""

    cfg: dict
    ram_base: int
    ram_bytes: int
    wait_at: int | None  # None: the ELF is not built yet (checked again at launch)
    regs_at: int | None
    clock_at: int | None = None  # the clock block (system.clock), if the ELF has one
    done_at: int | None = None  # the ack point (system.done), if the ELF has one
    big_endian: bool = False  # the ELF's byte order (the clock block's)
    m: dict = dataclasses.field(default_factory=dict)  # the MACHINES entry

    @property
    def regs_offset(self) -> int:
        assert self.regs_at is not None  # known once the ELF is read (check_launch)
        return self.regs_at - self.ram_base


def _err(source, field, text):
    return ScenarioError(source, field, text)


def parse(cfg: dict, regfile_bytes: int, fsw: Path, source: str, field: str) -> FullSystem:
    """The ``system`` table checked against the machine, the emulator and the FSW's ELF."""
    where = f"{field}.system"
    s = checked(System, cfg["system"], source, where)
    emu = os.path.basename(cfg["emulator"][0]) if cfg["emulator"] else ""
    m = machine(s["machine"], emu)
    if m is None:
        known = dict.fromkeys(m.get("machine", k) for k, m in MACHINES.items())
        raise _err(source, f"{where}.machine", f"unknown (known: {', '.join(known)})")
    if emu not in m["emulators"]:
        emus = [e for k, x in MACHINES.items() if x.get("machine", k) == s["machine"]
                for e in x["emulators"]]  # fmt: skip
        raise _err(source, f"{field}.emulator", f"machine {s['machine']!r} runs under "
                   f"{' or '.join(emus)} (got {emu or 'none'!r})")  # fmt: skip
    if not 1 <= s["ram_mib"] <= 2048:
        raise _err(source, f"{where}.ram_mib", "1 to 2048")
    if m["ram_mib"] and s["ram_mib"] != m["ram_mib"]:
        raise _err(source, f"{where}.ram_mib", f"machine {s['machine']!r} has "
                   f"{m['ram_mib']} MiB of RAM, no other size")  # fmt: skip
    if not 0 <= s["icount_shift"] <= 10:
        raise _err(source, f"{where}.icount_shift", "0 to 10")
    if s["max_instructions"] < -1:
        raise _err(source, f"{where}.max_instructions", "instructions > 0, 0 (the frame's) "
                   "or -1 (no limit)")  # fmt: skip
    if s["deadline_s"] <= 0:
        raise _err(source, f"{where}.deadline_s", "seconds > 0")
    sys_ = FullSystem(s, m["ram_base"], s["ram_mib"] << 20, None, s["registers_at"] or None, m=m)
    if fsw.is_file():
        _check_elf(sys_, m["emulators"][emu], fsw, cfg["fsw"], source, field)
    if sys_.regs_at is not None:
        _check_window(sys_, regfile_bytes, source, where)
    return sys_


def _check_elf(sys_: FullSystem, machine: tuple, fsw: Path, name: str, source, field) -> None:
    from blacklion.nodes.board.debug import Elf

    head = fsw.read_bytes()[:20]
    if head[:4] != b"\x7fELF":
        raise _err(source, f"{field}.fsw", f"{name} is not an ELF file")
    (e_machine,) = struct.unpack_from("<H" if head[5] == 1 else ">H", head, 18)
    if e_machine != machine[0]:
        what = E_MACHINE_NAMES.get(e_machine, f"e_machine {e_machine}")
        raise _err(source, f"{field}.fsw", f"{name} is an ELF for {what}; the machine "
                   f"{sys_.cfg['machine']!r} runs {machine[1]} ELFs")  # fmt: skip
    bits = sys_.m.get("bits", 32)  # qemu-system-riscv32 or -riscv64: the ELF's class
    if head[4] != bits // 32:
        raise _err(source, f"{field}.fsw", f"{name} is a {96 - bits}-bit ELF; the machine "
                   f"{sys_.cfg['machine']!r} ({next(iter(sys_.m['emulators']))}) runs "
                   f"{bits}-bit {machine[1]} ELFs")  # fmt: skip
    symbols = Elf.read(str(fsw)).symbols
    for k in ("wait", "registers"):
        if k == "registers" and sys_.regs_at is not None:
            continue
        sym = sys_.cfg[k]
        if sym not in symbols and not _absolute(fsw, sym):
            raise _err(source, f"{field}.fsw", f"{name} has no symbol {sym!r} (system.{k}): "
                       "not built with a bare-metal BSP "
                       f"({sys_.m['bsp']})")  # fmt: skip
    _check_segments(sys_, fsw, name, source, field)
    sys_.wait_at = symbols[sys_.cfg["wait"]][0] & ~1  # a Thumb function's address has bit 0 set
    sys_.big_endian = head[5] == 2
    done = sys_.cfg["done"]
    sys_.done_at = symbols[done][0] & ~1 if done in symbols else None
    clock = sys_.cfg["clock"]
    sys_.clock_at = (
        (symbols[clock][0] if clock in symbols else _absolute(fsw, clock)) if clock else None
    )
    if sys_.regs_at is None:
        sym = sys_.cfg["registers"]
        sys_.regs_at = symbols[sym][0] if sym in symbols else _absolute(fsw, sym)


def _check_segments(sys_: FullSystem, fsw: Path, name: str, source, field) -> None:
    """Every segment QEMU loads (its physical address, as QEMU's ELF loader takes it) lies in
    the machine's memory: an ELF linked for another machine of the same processor (virt's
    RAM at 0x40000000, mps2's SSRAM at 0) is refused here, not left to fault in the guest."""
    b = fsw.read_bytes()
    is64, bo = b[4] == 2, "<" if b[5] == 1 else ">"
    phoff, phentsize, phnum = (struct.unpack_from(bo + f, b, o)[0] for f, o in
                               ((("Q", 0x20), ("H", 0x36), ("H", 0x38)) if is64 else
                                (("I", 0x1C), ("H", 0x2A), ("H", 0x2C))))  # fmt: skip
    m = sys_.m
    mem = [(sys_.ram_base, sys_.ram_base + sys_.ram_bytes), *m["memory"]]
    for i in range(phnum):
        at = phoff + i * phentsize
        if is64:  # p_type, p_flags, p_offset, p_vaddr, p_paddr, p_filesz, p_memsz
            p_type, _, _, _, paddr, _, memsz = struct.unpack_from(bo + "IIQQQQQ", b, at)
        else:  # p_type, p_offset, p_vaddr, p_paddr, p_filesz, p_memsz
            p_type, _, _, paddr, _, memsz = struct.unpack_from(bo + "IIIIII", b, at)
        if p_type != 1 or memsz == 0:  # PT_LOAD
            continue
        if not any(lo <= paddr and paddr + memsz <= hi for lo, hi in mem):
            where = ", ".join(f"{lo:#x}-{hi:#x}" for lo, hi in mem)
            raise _err(source, f"{field}.fsw", f"{name} loads at {paddr:#x}-{paddr + memsz:#x}, "
                       f"outside the memory of machine {sys_.cfg['machine']!r} ({where}): "
                       f"not linked for it (its BSP: {m['bsp']})")  # fmt: skip


def _absolute(fsw: Path, sym: str) -> int | None:
    """A linker-script symbol (SHN_ABS, no type: debug.Elf keeps only objects and functions)."""
    b = fsw.read_bytes()
    is64, bo = b[4] == 2, "<" if b[5] == 1 else ">"
    shoff, shentsize, shnum = (struct.unpack_from(bo + f, b, o)[0] for f, o in
                               ((("Q", 0x28), ("H", 0x3A), ("H", 0x3C)) if is64 else
                                (("I", 0x20), ("H", 0x2E), ("H", 0x30))))  # fmt: skip
    sh_fmt = bo + ("IIQQQQIIQQ" if is64 else "IIIIIIIIII")
    for i in range(shnum):
        sh = struct.unpack_from(sh_fmt, b, shoff + i * shentsize)
        if sh[1] != 2:  # SHT_SYMTAB
            continue
        strtab = struct.unpack_from(sh_fmt, b, shoff + sh[6] * shentsize)[4]
        for p in range(sh[4], sh[4] + sh[5], 24 if is64 else 16):
            if is64:  # st_name, st_info, st_other, st_shndx, st_value, st_size
                n, _, _, shndx, value, _ = struct.unpack_from(bo + "IBBHQQ", b, p)
            else:  # st_name, st_value, st_size, st_info, st_other, st_shndx
                n, value, _, _, _, shndx = struct.unpack_from(bo + "IIIBBH", b, p)
            end = b.find(b"\0", strtab + n)
            if shndx == 0xFFF1 and b[strtab + n : end].decode() == sym:
                return value
    return None


def _check_window(sys_: FullSystem, size: int, source: str, where: str) -> None:
    lo, hi = sys_.ram_base, sys_.ram_base + sys_.ram_bytes
    at = sys_.regs_at
    assert at is not None  # given, or _check_elf found it
    if not (lo <= at and at + size <= hi):
        raise _err(source, f"{where}.registers_at", f"the register file at {at:#x} ({size} "
                   f"bytes) is outside the guest's RAM {lo:#x}-{hi:#x} (system.ram_mib)")  # fmt: skip
    if (at - lo) % PAGE:
        raise _err(source, f"{where}.registers_at", f"{at:#x}: not on a {PAGE}-byte page")
    c = sys_.clock_at
    if c is not None and not (lo <= c and c + CLOCK_BYTES <= hi):
        raise _err(source, f"{where}.clock", f"the clock block {sys_.cfg['clock']} at {c:#x} is "
                   f"outside the guest's RAM {lo:#x}-{hi:#x} (system.ram_mib)")  # fmt: skip


def budget(sys_: FullSystem, hz: int) -> int:
    """The instructions a cycle may run (system.max_instructions; 0: its frame's under icount,
    1 s / cycle_hz >> icount_shift); 0 = no limit."""
    n = sys_.cfg["max_instructions"]
    return max(n, 0) if n else (1_000_000_000 // hz) >> sys_.cfg["icount_shift"]


def command(cfg: dict, sys_: FullSystem, ram_path: str, bell_fd: int, ack_fd: int,
            hz: int) -> list[str]:  # fmt: skip
    """The qemu-system command line: the machine on the shared RAM file, icount, the gate (and
    its instruction budget), the UART on stderr, semihosting (the FSW's exit), the ELF by
    -kernel; gdb's stub if asked."""
    s, m = sys_.cfg, sys_.m
    mib = s["ram_mib"]
    gate, n = os.path.abspath(s["gate"]), budget(sys_, hz)
    opts = f",budget={n}" * bool(n) + (f",done={sys_.done_at:#x}" if sys_.done_at else "")
    cmd = [cfg["emulator"][0], "-M", f"{s['machine']},memory-backend=ram", *m.get("args", []),
           "-cpu", s["cpu"] or m["cpu"], "-m", f"{mib}M",
           "-object", f"memory-backend-file,id=ram,size={mib}M,mem-path={ram_path},share=on",
           "-nodefaults", "-display", "none", "-monitor", "none", "-serial", "file:/dev/stderr",
           "-semihosting-config", "enable=on,target=native",
           "-icount", f"shift={s['icount_shift']},sleep=off,align=off",
           "-plugin", f"{gate},wait={sys_.wait_at:#x},bell={bell_fd},ack={ack_fd}{opts}",
           "-kernel", os.path.abspath(cfg["fsw"])]  # fmt: skip
    if cfg["gdb_port"]:
        cmd += ["-gdb", f"tcp:127.0.0.1:{cfg['gdb_port']}", "-S"]
    elif cfg["gdb_socket"]:
        cmd += ["-gdb", f"unix:{cfg['gdb_socket']},server=on,wait=off", "-S"]
    return cmd + list(cfg["emulator"][1:])


def check_launch(sys_: FullSystem, cfg: dict, size: int) -> None:
    """At the run's start: the ELF and the gate are built (the scenario may load before)."""
    fsw, where = Path(cfg["fsw"]), "config"
    if sys_.wait_at is None:
        if not fsw.is_file():
            raise RuntimeError(f"{cfg['fsw']}: no such FSW ELF (make -C fsw "
                               f"{sys_.m['make']})")  # fmt: skip
        m = sys_.m["emulators"][os.path.basename(cfg["emulator"][0])]
        _check_elf(sys_, m, fsw, cfg["fsw"], "the board node", where)
        _check_window(sys_, size, "the board node", f"{where}.system")
    if not Path(sys_.cfg["gate"]).is_file():
        raise RuntimeError(f"{sys_.cfg['gate']}: the gate plugin is not built "
                           f"(make -C fsw {sys_.m['make']})")  # fmt: skip


def frame_start_ns(k: int, hz: int) -> int:
    """Guest time at the start of cycle k: one frame per cycle, the boot in the frame before
    cycle 0 (guest time starts at 0 with the boot's first instruction)."""
    return (k + 1) * 1_000_000_000 // hz
