"""The emulated flight software under a debugger: the SBC node with `gdb_port` starts
`qemu-ppc -g PORT` (the board node the same; on the full-system ARM machines, virt and
mps2-an385, `qemu-system-arm -gdb tcp:...:PORT -S`, on RISC-V `qemu-system-riscv32`/`-riscv64`);
gdb-multiarch attaches in batch mode, breaks in the ADCS cycle function, continues, and sees
the breakpoint hit; after it detaches the run completes.

The FSW stops before its first instruction until gdb attaches, and while it sits at the
breakpoint the SBC node waits in its step: the scenario gives the node a large tock_timeout.
"""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import time

import pytest
from conftest import ROOT
from test_ctl import connect, finish, start

SBC = ROOT / "build" / "cpp" / "blacklion-sbc-node"
PPC_FSW = ROOT / "fsw" / "build" / "ppc" / "blacklion-fsw"

pytestmark = pytest.mark.skipif(
    not (
        SBC.exists()
        and PPC_FSW.exists()
        and shutil.which("qemu-ppc")
        and shutil.which("gdb-multiarch")
    ),
    reason="needs make cpp, make fsw, qemu-ppc and gdb-multiarch",
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    """Is something listening on ``port``? Read from /proc/net/tcp: connecting to probe would
    be taken by qemu's gdb stub as the debugger (and a disconnect lets the FSW run)."""
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if int(f[1].rsplit(":", 1)[1], 16) == port and f[3] == "0A":  # LISTEN
                return True
    return False


SBC_NODE = f"""command = ["{SBC}"]
tock_timeout = 120   # the FSW may sit in gdb for a while
[nodes.config]
fsw = "{PPC_FSW}"
star_trackers = []
rate = ""
uplink = []
"""
BOARD_NODE = f"""type = "board"
tock_timeout = 120
[nodes.config]
datasheet = "{ROOT / "fsw" / "datasheet.toml"}"
fsw = "{PPC_FSW}"
emulator = ["qemu-ppc"]
identity = {{ "SBC.magic" = 0x424C5342, "SBC.version" = 1 }}
clock = {{ cycle = "SBC.cycle" }}
"""

ARM_FSW = ROOT / "fsw" / "build" / "arm-baremetal" / "blacklion-fsw"
FULL_SYSTEM_NODE = BOARD_NODE.replace(str(PPC_FSW), str(ARM_FSW)).replace(
    'emulator = ["qemu-ppc"]',
    'emulator = ["qemu-system-arm"]\nelf_byte_order = "any"\n'
    'system = { machine = "virt", deadline_s = 120 }',  # the FSW may sit in gdb for a while
)
RISCV_FSW = {
    b: ROOT / "fsw" / "build" / f"riscv{b}-baremetal" / "blacklion-fsw" for b in ("", "64")
}
FULL_SYSTEM_RISCV_NODE = {
    b: FULL_SYSTEM_NODE.replace(str(ARM_FSW), str(RISCV_FSW[b])).replace(
        "qemu-system-arm", f"qemu-system-riscv{b or '32'}"
    )
    for b in RISCV_FSW
}
MPS2_FSW = ROOT / "fsw" / "build" / "mps2-baremetal" / "blacklion-fsw"
FULL_SYSTEM_MPS2_NODE = FULL_SYSTEM_NODE.replace(str(ARM_FSW), str(MPS2_FSW)).replace(
    'machine = "virt"', 'machine = "mps2-an385"'
)
MTIME = 0x0200BFF8  # RISC-V virt's CLINT mtime
COUNTER = 0x40028018  # mps2-an385's FPGA block COUNTER: the BSP's clock (bsp_mps2.c)
NODES = {  # id: (node table, the FSW's ELF)
    "sbc-node": (SBC_NODE, PPC_FSW),
    "board-node": (BOARD_NODE, PPC_FSW),
    "full-system": (FULL_SYSTEM_NODE, ARM_FSW),
    "full-system-mps2": (FULL_SYSTEM_MPS2_NODE, MPS2_FSW),
    "full-system-riscv32": (FULL_SYSTEM_RISCV_NODE[""], RISCV_FSW[""]),
    "full-system-riscv64": (FULL_SYSTEM_RISCV_NODE["64"], RISCV_FSW["64"]),
}


@pytest.mark.parametrize("which", list(NODES))
def test_gdb_breakpoint_in_the_adcs_cycle(tmp_path, procs, which):
    node, elf = NODES[which]
    emulator = {"full-system": "qemu-system-arm", "full-system-mps2": "qemu-system-arm",
                "full-system-riscv32": "qemu-system-riscv32",
                "full-system-riscv64": "qemu-system-riscv64"}.get(which)  # fmt: skip
    if not elf.exists() or (emulator and not shutil.which(emulator)):
        pytest.skip(f"needs {elf} (make fsw) and its emulator")
    port = free_port()
    path = tmp_path / "gdb.toml"
    path.write_text(
        f"""
name = "gdb"
dt = 0.1
ticks = 5
[controller]
port = 0
[[nodes]]
name = "sbc"
{node}gdb_port = {port}
"""
    )
    out = tmp_path / "gdb-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    deadline = time.monotonic() + 30
    while not listening(port):  # qemu is up and waits for gdb
        assert p.poll() is None, finish(p)["stderr"]
        assert time.monotonic() < deadline, "qemu's gdb stub never listened"
        time.sleep(0.01)
    # the FSW has not run an instruction yet: the SBC node's step of tick 0 waits for it
    st = c.wait(lambda st: st.get("nodes", {}).get("sbc") == "ticking", 30, "tick 0")
    assert st["tick"] == 0 and st["ticks_done"] == 0
    gdb = subprocess.run(
        [
            "gdb-multiarch",
            "-batch",
            "-nx",
            "-ex",
            f"target remote 127.0.0.1:{port}",
            "-ex",
            "break adcs_cycle",
            "-ex",
            "continue",
            "-ex",
            "x/1wx &fsw",
            *(["-ex", f"x/2wx {MTIME:#x}"] if which.startswith("full-system-riscv") else []),
            *(["-ex", f"x/1wx {COUNTER:#x}"] if which == "full-system-mps2" else []),
            "-ex",
            "delete",
            "-ex",
            "detach",
            str(elf),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    text = gdb.stdout + gdb.stderr
    assert gdb.returncode == 0, text
    assert "Breakpoint 1 at 0x" in text
    assert "Breakpoint 1, " in text and "adcs_cycle (" in text, text
    # stopped in the first cycle, before exec_cycle counted it: fsw.cycle is still 0
    assert "<fsw>:\t0x00000000" in text, text
    if which.startswith("full-system-riscv"):
        # guest time did not move while gdb stopped the hart: mtime (100 ns counts) is cycle
        # 0's start, one 100 ms frame, and its few instructions so far (docs/full-system.md,
        # "Debugging": QEMU warps guest time to the next timer deadline when gdb stops the
        # vCPU, and the BSP once parked mtimecmp at "never": the run hung after the detach)
        lo, hi = re.search(rf"{MTIME:#x}:\t(0x\w+)\t(0x\w+)", text).groups()
        assert 1_000_000 <= int(hi, 16) << 32 | int(lo, 16) < 1_001_000, text
    if which == "full-system-mps2":
        # the same on mps2-an385: its clock, the FPGA block's COUNTER (40 ns counts), is
        # cycle 0's start and its few instructions; QEMU arms no timer for it (the BSP's clock
        # was a free-running CMSDK timer, always armed: the stop moved guest time ~171.8 s on)
        count = int(re.search(rf"{COUNTER:#x}:\t(0x\w+)", text).group(1), 16)
        assert 2_500_000 <= count < 2_502_500, text
    res = finish(p)
    assert res["rc"] == 0, res["stderr"]
