"""The SBC as a whole machine (docs/full-system.md): the flight software built bare metal for
QEMU's ARM virt board (fsw/bsp/virt), booted by qemu-system-arm with the register file in the
guest's RAM and the gate plugin (fsw/qemu/gate.c) as the doorbell, under icount. The flat-sat
records the PowerPC run's bytes; the CPU budget per cycle (sbc.cpu) is the same on every run;
bad input ends the run with its cause named and no QEMU left running."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import pytest
from conftest import ROOT

from blacklion import recording, runner, scenario
from blacklion.nodes.board import config as board_config
from blacklion.scenario import ScenarioError

SCENARIO = ROOT / "scenarios" / "flatsat.toml"
FSW = ROOT / "fsw" / "build" / "arm-baremetal" / "blacklion-fsw"

pytestmark = pytest.mark.timeout(300)


def _run(s, out: Path) -> dict:
    summary = runner.run(s, out, quiet=True)
    ram = s.node("sbc").config["regfile"]
    assert not ram or not _qemu_on(Path(ram)), "QEMU left running"
    return summary


def _qemu_on(path: Path) -> list[int]:
    """Processes whose command line names ``path`` (the board's RAM file lives under it)."""
    pids = []
    for p in Path("/proc").iterdir():
        try:
            if p.name.isdigit() and str(path).encode() in (p / "cmdline").read_bytes():
                pids.append(int(p.name))
        except OSError:
            pass
    return pids


def _variant(name: str, tmp_path: Path, ticks: int | None = None, **system):
    """The flat-sat variant with the board's RAM file under tmp_path (and system keys)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    s = scenario.load(SCENARIO, name)
    cfg = s.node("sbc").config
    cfg["regfile"] = str(tmp_path / "ram.bin")
    cfg["system"] = {**cfg["system"], **system}
    return dataclasses.replace(s, ticks=ticks) if ticks else s


@pytest.fixture(scope="module")
def ppc_recording(flatsat_pair) -> bytes:
    """The 10-minute flat-sat's recording with qemu-ppc's user-mode FSW: conftest's
    ``flatsat_pair``, run once per session and shared with tests/test_flatsat.py."""
    (run_dir, _), _ = flatsat_pair
    return (run_dir / "recording.blr").read_bytes()


@pytest.mark.parametrize(
    "name", ["arm-baremetal", "mps2-baremetal", "riscv-baremetal", "riscv64-baremetal"]
)
def test_the_flatsat_bare_metal_records_the_powerpc_runs_bits(tmp_path, ppc_recording, name):
    """The whole 10 minutes: qemu-ppc's user-mode FSW and the bare-metal one on each
    full-system machine — ARM virt's Cortex-A15 (VFP), mps2-an385's Cortex-M3 (no FPU: soft
    float), RISC-V virt's RV32IMAFDC and RV64IMAFDC (hard double, picolibc) — record the same
    bytes (same C, same rounding: newlib's and picolibc's asin/acos agree with glibc's on every
    value this run takes; libgcc's soft doubles round as the hardware's)."""
    bare = _run(_variant(name, tmp_path, None), tmp_path / "run")
    assert bare["status"] == "completed", (name, bare["error"])
    assert [c["status"] for c in bare["checks"]] == ["passed"] * 4
    assert ppc_recording == (tmp_path / "run" / "recording.blr").read_bytes(), name


@pytest.mark.slow
def test_the_cpu_budget_is_the_same_on_every_run(tmp_path):
    """sbc.cpu: one cycle per tick, its guest instructions counted by the gate; two runs
    record the same bytes (guest time is the instructions, icount); the budget check passes."""
    runs = []
    for i in range(2):
        s = _variant("arm-baremetal-budget", tmp_path / f"r{i}", 1000)
        summary = _run(s, tmp_path / f"r{i}" / "run")
        assert summary["status"] == "completed", summary["error"]
        assert [c["status"] for c in summary["checks"]] == ["passed"]
        runs.append((tmp_path / f"r{i}" / "run" / "recording.blr").read_bytes())
    assert runs[0] == runs[1]
    cpu = recording.load(tmp_path / "r0" / "run")["sbc.cpu"]
    assert set(cpu["cycles"]) == {1} and set(cpu["frame_ns"]) == {100_000_000}
    insns = cpu["instructions"].to_numpy()
    assert insns.min() > 500 and (cpu["max_cycle_guest_ns"] == cpu["instructions"]).all()
    assert len(set(insns)) > 1  # STANDBY, MONITOR and SUN_POINT cycles cost differently
    assert (cpu["frame_fraction"] == insns / 1e8).all()
    # the run report's key figures name the busiest cycle (when, instructions, share of frame)
    from blacklion import report

    text = report.generate(tmp_path / "r0" / "run").read_text()
    i = int(cpu["frame_fraction"].to_numpy().argmax())
    row = next(line for line in text.splitlines() if line.startswith("| FSW CPU (sbc.cpu) |"))
    t_s = cpu["sim_time_ns"].iloc[i] / 1e9
    assert f"busiest cycle at {t_s:.1f} s: {insns.max()} instructions" in row, row
    assert f"{100 * insns.max() / 1e8:.4f} %** of its 100 ms frame" in row, row
    assert f"mean {insns.mean():.0f} instructions per tick over {len(insns)} ticks" in row, row


def _parse(tmp_path, **over):
    s = scenario.load(SCENARIO, "arm-baremetal")
    cfg = {**s.node("sbc").config, **over}
    old = os.getcwd()
    os.chdir(ROOT)
    try:
        return board_config.parse(cfg, "flatsat.toml", "nodes[1].config")
    finally:
        os.chdir(old)


def test_an_elf_for_another_machine_is_refused(tmp_path):
    with pytest.raises(ScenarioError, match=r"config\.fsw.*ELF for PowerPC.*runs ARM ELFs"):
        _parse(tmp_path, fsw=str(ROOT / "fsw/build/ppc/blacklion-fsw"), elf_byte_order="any")
    with pytest.raises(ScenarioError, match=r"no symbol 'bsp_gate'.*bare-metal BSP"):
        _parse(tmp_path, fsw=str(ROOT / "fsw/build/arm/blacklion-fsw"))  # Linux ARM, qemu-arm
    # both ARM: the ELF of one machine on the other loads outside its memory
    virt, mps2 = FSW, ROOT / "fsw" / "build" / "mps2-baremetal" / "blacklion-fsw"
    m3 = {"machine": "mps2-an385"}
    with pytest.raises(ScenarioError, match=r"config\.fsw: .* loads at 0x40100000-0x401\w+, "
                       r"outside the memory of machine 'mps2-an385' \(0x21000000-0x22000000, "
                       r"0x0-0x400000, .*\): not linked for it \(its BSP: fsw/bsp/mps2\)"):  # fmt: skip
        _parse(tmp_path, fsw=str(virt), system=m3)
    with pytest.raises(ScenarioError, match=r"loads at 0x0-0x\w+, outside the memory of machine "
                       r"'virt' \(0x40000000-0x41000000\): not linked .*fsw/bsp/virt"):  # fmt: skip
        _parse(tmp_path, fsw=str(mps2))
    got = _parse(tmp_path, fsw=str(mps2), system=m3).system
    assert (got.regs_at, got.clock_at) == (0x21F00000, 0x21FFF000)
    with pytest.raises(ScenarioError, match=r"ram_mib: machine 'mps2-an385' has 16 MiB of RAM"):
        _parse(tmp_path, fsw=str(mps2), system={**m3, "ram_mib": 32})


RISCV = ROOT / "fsw" / "build" / "riscv-baremetal" / "blacklion-fsw"
RISCV64 = ROOT / "fsw" / "build" / "riscv64-baremetal" / "blacklion-fsw"


def test_an_elf_for_another_processor_is_refused_on_riscv_virt(tmp_path):
    """machine = "virt" is ARM's under qemu-system-arm and RISC-V's under qemu-system-riscv32
    and -riscv64: the emulator picks the machine, the ELF must be for its processor and its
    class — the ARM virt ELF on the RISC-V board is refused, and the RISC-V ELF on the ARM
    one; the 32-bit RISC-V ELF on the 64-bit machine, and back."""
    rv = {"emulator": ["qemu-system-riscv32"]}
    got = _parse(tmp_path, fsw=str(RISCV), **rv).system
    assert (got.ram_base, got.regs_at, got.clock_at) == (0x80000000, 0x80F00000, 0x80FFF000)
    with pytest.raises(ScenarioError, match=r"config\.fsw: .*arm-baremetal/blacklion-fsw is an "
                       r"ELF for ARM; the machine 'virt' runs RISC-V ELFs"):  # fmt: skip
        _parse(tmp_path, fsw=str(FSW), **rv)
    with pytest.raises(ScenarioError, match=r"config\.fsw: .*riscv-baremetal/blacklion-fsw is an "
                       r"ELF for RISC-V; the machine 'virt' runs ARM ELFs"):  # fmt: skip
        _parse(tmp_path, fsw=str(RISCV))
    with pytest.raises(ScenarioError, match=r"config\.fsw: .*riscv-baremetal.* is an ELF for "
                       r"RISC-V; the machine 'mps2-an385' runs ARM ELFs"):  # fmt: skip
        _parse(tmp_path, fsw=str(RISCV), system={"machine": "mps2-an385"})
    with pytest.raises(ScenarioError, match=r"emulator: machine 'virt' runs under qemu-system-"
                       r"arm or qemu-system-riscv32 or qemu-system-riscv64 \(got 'qemu-ppc'\)"):  # fmt: skip
        _parse(tmp_path, fsw=str(RISCV), emulator=["qemu-ppc"])
    rv64 = {"emulator": ["qemu-system-riscv64"]}
    got = _parse(tmp_path, fsw=str(RISCV64), **rv64).system
    assert (got.ram_base, got.regs_at, got.clock_at) == (0x80000000, 0x80F00000, 0x80FFF000)
    with pytest.raises(ScenarioError, match=r"riscv-baremetal/blacklion-fsw is a 32-bit ELF; the "
                       r"machine 'virt' \(qemu-system-riscv64\) runs 64-bit RISC-V ELFs"):  # fmt: skip
        _parse(tmp_path, fsw=str(RISCV), **rv64)
    with pytest.raises(ScenarioError, match=r"riscv64-baremetal/blacklion-fsw is a 64-bit ELF; "
                       r"the machine 'virt' \(qemu-system-riscv32\) runs 32-bit RISC-V ELFs"):  # fmt: skip
        _parse(tmp_path, fsw=str(RISCV64), **rv)
    with pytest.raises(ScenarioError, match=r"arm-baremetal/blacklion-fsw is an ELF for ARM; the "
                       r"machine 'virt' runs RISC-V ELFs"):  # fmt: skip
        _parse(tmp_path, fsw=str(FSW), **rv64)
    with pytest.raises(ScenarioError, match=r"emulator: machine 'mps2-an385' runs under "
                       r"qemu-system-arm \(got 'qemu-system-riscv32'\)"):  # fmt: skip
        _parse(tmp_path, fsw=str(RISCV), system={"machine": "mps2-an385"}, **rv)
    # the Linux riscv64 ELF (qemu-riscv64's): RISC-V, 64-bit, no BSP
    with pytest.raises(ScenarioError, match=r"no symbol 'bsp_gate'.*\(fsw/bsp/riscv-virt\)"):
        _parse(tmp_path, fsw=str(ROOT / "fsw/build/riscv64/blacklion-fsw"), **rv64)


def test_a_register_file_outside_the_guests_ram_is_refused(tmp_path):
    assert _parse(tmp_path).system.regs_at == 0x40F00000  # the ELF's bl_regfile
    for system, where in (
        ({"machine": "virt", "ram_mib": 8}, "0x40f00000"),  # RAM ends at 0x40800000
        ({"machine": "virt", "registers_at": 0x41000000}, "0x41000000"),
    ):
        with pytest.raises(ScenarioError, match=rf"registers_at: .*{where}.*outside the guest"):
            _parse(tmp_path, system=system)
    small = {"machine": "virt", "ram_mib": 8, "registers_at": 0x40700000}  # the clock: not
    with pytest.raises(ScenarioError, match=r"system\.clock: the clock block bl_clock at "
                       r"0x40fff000 is outside the guest's RAM 0x40000000-0x40800000"):  # fmt: skip
        _parse(tmp_path, system=small)
    assert _parse(tmp_path, system={**small, "clock": ""}).system.clock_at is None
    with pytest.raises(ScenarioError, match=r"emulator: machine 'virt' runs under qemu-sys"):
        _parse(tmp_path, emulator=["qemu-ppc"])


def test_a_hung_fsw_ends_the_run_and_qemu(tmp_path):
    """A wait point the FSW passes once and never again (exec_init): the first cycle never
    comes back. Without an instruction budget the wall deadline (the backstop) ends it: the
    run fails naming the deadline, and QEMU is gone."""
    s = _variant("arm-baremetal", tmp_path, 50, wait="exec_init", deadline_s=1.0,
                 max_instructions=-1)  # fmt: skip
    summary = _run(s, tmp_path / "run")
    assert summary["status"] != "completed"
    assert "did not reach its wait point exec_init within 1.0 s" in summary["error"]
    assert "hung" in summary["error"]


def _hung(budget, out: Path, wait="exec_init", variant="arm-baremetal") -> str:
    s = _variant(variant, out, 50, wait=wait, deadline_s=60.0, **budget)
    summary = _run(s, out / "run")
    assert summary["status"] == "failed", summary
    assert not _qemu_on(out), "QEMU left running"
    return summary["error"].splitlines()[-1]  # the node's error, after its traceback


@pytest.mark.slow
def test_a_hung_fsw_is_stopped_by_its_instruction_budget_the_same_on_every_run(tmp_path):
    """The hung FSW above under an instruction budget (system.max_instructions): the gate
    counts the cycle's instructions at every translation block and answers 'h' once they
    exceed the budget; the node fails naming the cycle and the budget, QEMU is stopped — the
    same cycle on every run, well before the wall deadline (60 s). (Not the count where the
    gate saw it: icount splits translation blocks where the host interrupts the vCPU, so the
    block that crosses the budget ends a few instructions later or sooner; seen under load.)"""
    got = [_hung({"max_instructions": 1_000_000}, tmp_path / f"r{i}") for i in range(2)]
    assert got[0] == got[1], got
    # cycle 0 passed its ack point (bsp_ack), then never waited: cycle 1 is the hung one
    assert got[0] == (
        "RuntimeError: the FSW ran more than 1000000 instructions (system.max_instructions) "
        "in cycle 1 without reaching its wait point exec_init: hung; QEMU stopped"
    ), got[0]
    # by default the budget is the cycle's frame: 0.1 s at 10 Hz = 10**8 instructions of 1 ns
    assert "more than 100000000 instructions" in _hung({}, tmp_path / "frame")
    # the Cortex-M3 machine's gate is the same plugin (its BSP has the clock and so the ack
    # point: cycle 1, as on virt)
    m3 = _hung({"max_instructions": 1_000_000}, tmp_path / "m3", variant="mps2-baremetal")
    assert m3 == got[0], m3
    # a boot that never reaches the wait point (a symbol the FSW never calls: newlib's errno)
    boot = _hung({"max_instructions": 1_000_000}, tmp_path / "boot", wait="__errno")
    assert "in its boot without reaching its wait point __errno: hung" in boot, boot


@pytest.mark.parametrize("variant", ["riscv-baremetal", "riscv64-baremetal"])
def test_a_hung_fsw_on_riscv_virt_is_stopped_by_its_instruction_budget(tmp_path, variant):
    """The same gate on the RISC-V machine: the hung cycle (the one after the last ack, as on
    ARM virt: its BSP has the ack point) the same on every run; a boot that never reaches the
    wait point (bsp_fault: the trap handler, never called) too."""
    budget = {"max_instructions": 1_000_000}
    got = [_hung(budget, tmp_path / f"r{i}", variant=variant) for i in range(2)]
    assert got[0] == got[1], got
    assert got[0] == (
        "RuntimeError: the FSW ran more than 1000000 instructions (system.max_instructions) "
        "in cycle 1 without reaching its wait point exec_init: hung; QEMU stopped"
    ), got[0]
    boot = _hung(budget, tmp_path / "boot", wait="bsp_fault", variant=variant)
    assert "in its boot without reaching its wait point bsp_fault: hung" in boot, boot


@pytest.mark.parametrize(
    ("variant", "at"),
    [
        ("arm-baremetal", 0x40D00000),
        ("mps2-baremetal", 0x21D00000),
        ("riscv-baremetal", 0x80D00000),
    ],
)
def test_a_fsw_that_stops_ends_the_run_with_its_exit_code(tmp_path, variant, at):
    """The register file where the BSP does not look (registers_at, not bl_regfile): its
    SBC.magic check fails, it says so on the UART and ends QEMU with exit code 1 — on ARM by
    semihosting (virt's Cortex-A15: SVC 0xAB, which QEMU takes on A-profile; the BKPT 0xAB of
    M-profile there was a prefetch abort, and the run waited out its deadline), on RISC-V
    through the SiFive test device. The run fails naming it at once, QEMU is gone."""
    s = _variant(variant, tmp_path, 5, registers_at=at)
    summary = _run(s, tmp_path / "run")
    assert summary["status"] == "failed", summary
    assert summary["error"].splitlines()[-1] == "RuntimeError: the FSW stopped: exit code 1"
    log = (tmp_path / "run" / "logs" / "sbc.log").read_text()
    assert "fsw: bl_regfile: not a register file of this datasheet version" in log


def test_the_instruction_budget_is_checked_when_the_scenario_loads(tmp_path):
    from blacklion.models import config_table
    from blacklion.nodes.board import system

    assert config_table(system.System)["max_instructions"] == ((int,), 0)
    sys_ = _parse(tmp_path).system
    assert system.budget(sys_, 10) == 100_000_000  # the frame's instructions, icount shift 0
    sys_.cfg["icount_shift"] = 3
    assert system.budget(sys_, 10) == 12_500_000  # 8 ns per instruction
    sys_.cfg["max_instructions"] = -1
    assert system.budget(sys_, 10) == 0  # no limit: the gate counts inline
    with pytest.raises(ScenarioError, match=r"system\.max_instructions: instructions > 0"):
        _parse(tmp_path, system={"machine": "virt", "max_instructions": -2})


def _clock_run(tmp_path: Path, ticks: int, start_ns: int, variant: str = "arm-baremetal",
               clock: int = 0x40FFF000, dt: int = 100_000_000,
               **over) -> list[tuple[int, int, int]]:  # fmt: skip
    """The board node alone (no controller), the flat-sat's config: after each tick, the BSP's
    clock at the start of the tick's last cycle's frame (bsp_cycle_time_ns: the board's epoch
    + the virtual counter when the BSP woke) and the clock block the board wrote (its next_ns,
    the next cycle's start; its epoch_ns)."""
    from blacklion.nodes.board.router import BoardRouter
    from blacklion.router import NodeContext

    cfg = {**scenario.load(SCENARIO, variant).node("sbc").config, **over}
    tmp_path.mkdir(exist_ok=True)
    cfg["regfile"] = str(tmp_path / "ram.bin")
    r, got = BoardRouter(), []
    r.initialize(NodeContext("sbc", cfg, dt, start_ns, ticks, 1))
    try:
        for k in range(ticks):
            r.step(start_ns + k * dt, dt)
            got.append(tuple(int(r.peek(a)[1]) for a in ("@bsp_cycle_time_ns",
                       f"@{clock:#x}:u64", f"@{clock + 8:#x}:u64")))  # fmt: skip
    finally:
        r.finish("done")
    assert not _qemu_on(tmp_path), "QEMU left running"
    return got


CLOCKS = pytest.mark.parametrize(("variant", "clock"), [("arm-baremetal", 0x40FFF000),
                                 ("mps2-baremetal", 0x21FFF000), ("riscv-baremetal", 0x80FFF000),
                                 ("riscv64-baremetal", 0x80FFF000)],
                                 ids=["arm", "mps2", "riscv", "riscv64"])  # fmt: skip


@CLOCKS
def test_the_guest_clock_is_sim_time_at_every_cycle_start(tmp_path, variant, clock):
    """Guest time mapped to sim time (docs/full-system.md, "Guest time"): the board writes each
    cycle's start in guest time, (K + 1) frames, before the doorbell of the cycle before, and
    the BSP, after its ack, sleeps on the virtual timer until it (icount sleep=off warps the
    idle time); its clock then reads the cycle's sim time, start + K frames, to the
    nanosecond — the same on a rerun. Two cycles per tick (cycle_hz = 20):
    per cycle, the last one's. On ARM virt the BSP sleeps on the generic timer's virtual
    timer (16 ns counts), on RISC-V virt on the CLINT's mtimecmp (mtime: 100 ns counts; QEMU
    7.2 arms it relative to the current count, so the BSP writes it just after the count
    turns: bsp_riscv_virt.c)."""
    start = 1_000_000_000_000  # sim time 1000 s
    runs = [_clock_run(tmp_path / f"r{i}", 20, start, variant, clock) for i in range(2)]
    assert runs[0] == runs[1]
    frame = 100_000_000
    assert runs[0] == [(start + k * frame, (k + 2) * frame, start - frame) for k in range(20)]
    fast = _clock_run(tmp_path / "fast", 10, start, variant, clock, cycle_hz=20)
    half = frame // 2  # tick k runs cycles 2k and 2k + 1
    assert fast == [(start + (2 * k + 1) * half, (2 * k + 3) * half, start - half)
                    for k in range(10)]  # fmt: skip


@CLOCKS
def test_without_the_clock_block_the_guest_time_is_the_instructions(tmp_path, variant, clock):
    """system.clock = "": the board writes no clock block, the BSP does not sleep, its clock
    reads guest time as the instructions alone (a few µs by cycle 5, not 0.5 s)."""
    machine = scenario.load(SCENARIO, variant).node("sbc").config["system"]["machine"]
    got = _clock_run(tmp_path, 6, 0, variant, clock, system={"machine": machine, "clock": ""})
    assert all(start == epoch == 0 for _, start, epoch in got)
    assert 0 < got[-1][0] < 1_000_000 and sorted(t for t, _, _ in got) == [t for t, _, _ in got]


def test_the_mps2_clock_goes_on_past_its_timers_wrap(tmp_path):
    """On mps2-an385 the clock is a 32-bit counter at 25 MHz, the FPGA block's COUNTER
    (bsp_mps2.c), which wraps every 2^32 counts, 171.8 s of guest time; the BSP counts the
    wraps: 180 one-second cycles (cycle_hz = 1, 1 s ticks) read the cycle's sim time at every
    start, across the wrap."""
    second = 1_000_000_000
    got = _clock_run(tmp_path, 180, 0, "mps2-baremetal", 0x21FFF000, dt=second, cycle_hz=1)
    assert got == [(k * second, (k + 2) * second, -second % (1 << 64)) for k in range(180)]
