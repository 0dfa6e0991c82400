"""Peek and poke while halted: Router variables (Python and C++), through the controller.

Real runs (controller + node processes); the halt comes from a breakpoint, the ctl status is
polled with a deadline. A poke is an input to the run: it changes what follows, and it is in
the recording (controller.pokes).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest
from conftest import ROOT, TESTS
from test_ctl import connect, finish, start

from blacklion import recording
from blacklion.controller.ctl import Client

CPP_TEST_NODE = ROOT / "build" / "cpp" / "tests" / "blacklion-test-node"


def scenario(tmp_path, name, node_a: str, ticks=30, extra=""):
    p = tmp_path / f"{name}.toml"
    p.write_text(
        f"""
name = "{name}"
dt = 0.01
ticks = {ticks}
seed = 1
[controller]
port = 0
[[breakpoints]]
at = 0.1
{extra}
{node_a}
[[nodes]]
name = "b"
router = "routers_for_tests:Reporter"
config = {{ subscribe = ["a.x"] }}
env = {{ PYTHONPATH = "{TESTS}" }}
"""
    )
    return p


PY_A = f"""[[nodes]]
name = "a"
router = "routers_for_tests:Counter"
env = {{ PYTHONPATH = "{TESTS}" }}
"""


def run_halted(tmp_path, procs, name, node_a, **kw) -> tuple[Client, object, object]:
    path = scenario(tmp_path, name, node_a, **kw)
    out = tmp_path / f"{name}-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    assert c.wait_halted()["tick"] == 10
    return c, p, out


def positions(out) -> dict[int, float]:
    df = recording.load(out)["a.x"]
    return dict(zip(df["tick"], df["position_m"], strict=True))


def test_python_router_peek_poke_changes_the_run_and_is_recorded(tmp_path, procs):
    c, p, out = run_halted(tmp_path, procs, "py", PY_A)
    vs = {v["name"]: v for v in c("vars", node="a")["variables"]}
    assert vs["x"] == {"name": "x", "type": "float64", "value": "10.0", "writable": True}
    assert vs["ticks"]["writable"] is False and vs["n"]["type"] == "int64"
    assert vs["enabled"]["value"] == "true" and vs["label"]["type"] == "string"
    assert c("peek", node="a", variable="x")["value"] == "10.0"
    r = c("poke", node="a", variable="x", value="100")
    assert r == {"ok": True, "node": "a", "op": "poke", "variable": "x", "type": "float64",
                 "value": "100.0"}  # fmt: skip
    assert c("poke", node="a", variable="n", value="0x10")["value"] == "16"
    assert c("poke", node="a", variable="label", value="poked")["value"] == "poked"
    # clear errors; the run goes on
    e = c("poke", node="a", variable="x", value="abc")
    assert not e["ok"] and e["error"] == (
        "bad value type: variable 'x' is float64, 'abc' is not a float64"
    )
    assert c("poke", node="a", variable="ticks", value="1")["error"] == (
        "variable 'ticks' is read-only"
    )
    assert (
        "no variable 'y' (variables: enabled, label, n, rate, ticks, x)"
        in c("peek", node="a", variable="y")["error"]
    )
    assert c("peek", node="b", variable="x")["error"].startswith("no variable 'x'")
    assert c("status")["pokes"] == 5  # refused pokes are recorded too: they were asked for
    c("step", n=5)
    c.wait_halted()
    assert c("poke", node="a", variable="enabled", value="false")["value"] == "false"
    assert c("resume")["ok"]
    assert finish(p)["rc"] == 0
    x = positions(out)
    # tick 10's data went out before the halt (early publish); the step of tick 10 starts from
    # the poked x: 100 + 1 at tick 11, ...; the step of tick 15 already runs disabled
    assert x[10] == 10.0 and x[11] == 101.0 and x[15] == 105.0
    assert x[16] == 105.0 and x[29] == 105.0
    pokes = recording.load(out)["controller.pokes"]
    assert list(pokes["tick"]) == [10] * 5 + [15]
    first = pokes.iloc[0]
    assert (first.node, first.variable, first.value, first.ok, first.result) == (
        "a", "x", "100", True, "100.0"
    )  # fmt: skip
    assert pokes.iloc[3].ok == False and "not a float64" in pokes.iloc[3].result  # noqa: E712
    summary = json.loads((out / "summary.json").read_text())
    assert any("poke a.x = '100': ok" in line for line in summary["controller_log"])
    assert summary["stats"]["pokes"] == 6 and summary["stats"]["halts"] == 2


def test_same_pokes_same_recording(tmp_path, procs):
    """Two runs with the same pokes at the same tick: identical recordings."""
    blobs = []
    for i in range(2):
        c, p, out = run_halted(tmp_path, procs, f"rep{i}", PY_A, ticks=15)
        assert c("poke", node="a", variable="rate", value="0.25")["ok"]
        assert c("resume")["ok"]
        assert finish(p)["rc"] == 0
        blobs.append((out / "recording.blr").read_bytes())
    assert blobs[0] == blobs[1]
    assert positions(out)[14] == 10.0 + 4 * 0.25


@pytest.mark.skipif(not CPP_TEST_NODE.exists(), reason="make cpp first")
def test_cpp_router_peek_poke(tmp_path, procs):
    node_a = f"""[[nodes]]
name = "a"
command = ["{CPP_TEST_NODE}", "--role", "counter"]
"""
    c, p, out = run_halted(tmp_path, procs, "cpp", node_a)
    vs = {v["name"]: v for v in c("vars", node="a")["variables"]}
    assert vs["x"]["type"] == "float64" and vs["x"]["value"] == "10"
    assert vs["ticks"]["writable"] is False and vs["enabled"]["type"] == "bool"
    assert c("peek", node="a", variable="x")["value"] == "10"
    assert c("poke", node="a", variable="x", value="100")["value"] == "100"
    assert c("poke", node="a", variable="n", value="-3")["value"] == "-3"
    e = c("poke", node="a", variable="n", value="1.5")
    assert e["error"] == "bad value type: variable 'n' is int64, '1.5' is not a int64"
    assert c("poke", node="a", variable="ticks", value="1")["error"] == (
        "variable 'ticks' is read-only"
    )
    assert c("peek", node="a", variable="nope")["error"].startswith("no variable 'nope'")
    assert c("resume")["ok"]
    assert finish(p)["rc"] == 0
    x = positions(out)
    assert x[10] == 10.0 and x[11] == 101.0 and x[29] == 119.0
    assert len(recording.load(out)["controller.pokes"]) == 4


SBC = ROOT / "build" / "cpp" / "blacklion-sbc-node"
PPC_FSW = ROOT / "fsw" / "build" / "ppc" / "blacklion-fsw"
needs_sbc = pytest.mark.skipif(
    not (SBC.exists() and PPC_FSW.exists() and shutil.which("qemu-ppc")),
    reason="needs make cpp, make fsw and qemu-ppc",
)


BOARD = f"""type = "board"
[nodes.config]
datasheet = "{ROOT / "fsw" / "datasheet.toml"}"
fsw = "{PPC_FSW}"
emulator = ["qemu-ppc"]
identity = {{ "SBC.magic" = 0x424C5342, "SBC.version" = 1 }}
clock = {{ cycle = "SBC.cycle", seconds = "SBC.met_seconds", subseconds = "SBC.met_subseconds" }}
done = "SBC.fsw_cycles"
downlink = {{ message = "tm", queue = "SBC.dn_queue", length = "SBC.dn_bytes" }}
"""


def sbc_scenario(
    tmp_path, name: str, ticks: int = 20, extra_config: str = "", extra="", board=None
):
    """The SBC node alone (no sensors, no uplink): the FSW cycles once per tick (dt = 0.1 s);
    ``board``: a generic board node's table (BOARD, FULL_SYSTEM) on the same datasheet instead."""
    node = board or f"""command = ["{SBC}"]
[nodes.config]
fsw = "{PPC_FSW}"
star_trackers = []
rate = ""
uplink = []
"""  # fmt: skip
    p = tmp_path / f"{name}.toml"
    p.write_text(
        f"""
name = "{name}"
dt = 0.1
ticks = {ticks}
[controller]
port = 0
{extra}
[recording]
names = ["sbc.tm"]
[[nodes]]
name = "sbc"
{node}{extra_config}
"""
    )
    return p


ARM_FSW = ROOT / "fsw" / "build" / "arm-baremetal" / "blacklion-fsw"
FULL_SYSTEM = BOARD.replace(str(PPC_FSW), str(ARM_FSW)).replace(
    'emulator = ["qemu-ppc"]',
    'emulator = ["qemu-system-arm"]\nelf_byte_order = "any"\nsystem = { machine = "virt" }',
)
MPS2_FSW = ROOT / "fsw" / "build" / "mps2-baremetal" / "blacklion-fsw"
FULL_SYSTEM_MPS2 = FULL_SYSTEM.replace(str(ARM_FSW), str(MPS2_FSW)).replace(
    'machine = "virt"', 'machine = "mps2-an385"'
)
RISCV_FSW = {b: ROOT / "fsw" / "build" / f"{v}-baremetal" / "blacklion-fsw"
             for b, v in (("32", "riscv"), ("64", "riscv64"))}  # fmt: skip
FULL_SYSTEM_RISCV = {
    b: BOARD.replace(str(PPC_FSW), str(RISCV_FSW[b])).replace(
        'emulator = ["qemu-ppc"]',
        f'emulator = ["qemu-system-riscv{b}"]\nelf_byte_order = "any"\nsystem = {{ machine = "virt" }}',
    )
    for b in RISCV_FSW
}
BOARDS = {  # id: (node, the FSW's ELF, its nm)
    "sbc-node": (None, PPC_FSW, "powerpc-linux-gnu-nm"),
    "board-node": (BOARD, PPC_FSW, "powerpc-linux-gnu-nm"),
    "full-system": (FULL_SYSTEM, ARM_FSW, "arm-none-eabi-nm"),
    "full-system-mps2": (FULL_SYSTEM_MPS2, MPS2_FSW, "arm-none-eabi-nm"),
    "full-system-riscv32": (FULL_SYSTEM_RISCV["32"], RISCV_FSW["32"], "riscv64-unknown-elf-nm"),
    "full-system-riscv64": (FULL_SYSTEM_RISCV["64"], RISCV_FSW["64"], "riscv64-unknown-elf-nm"),
}


@needs_sbc
@pytest.mark.parametrize("board", list(BOARDS))
def test_sbc_registers_by_name_and_fsw_memory_by_symbol(tmp_path, procs, board):
    """The same answers from the C++ SBC node, from the board node on its datasheet, and from
    the board node on the full-system ARM (virt, mps2-an385) and RISC-V machines (the guest's
    RAM through its file)."""
    node, elf, nm_tool = BOARDS[board]
    if not elf.exists() or not shutil.which(nm_tool):
        pytest.skip(f"needs {elf} (make fsw) and {nm_tool}")
    path = sbc_scenario(tmp_path, "sbc", extra="[[breakpoints]]\nat = 1.0\n", board=node)
    out = tmp_path / "sbc-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    assert c.wait_halted()["tick"] == 10  # 10 FSW cycles done; the FSW waits on its doorbell

    def peek(var):
        r = c("peek", node="sbc", variable=var)
        assert r["ok"], r
        return r["type"], r["value"]

    assert peek("SBC.magic") == ("u32", str(0x424C5342))
    assert peek("SBC.fsw_cycles") == ("u32", "10")
    assert peek("SBC.cycle") == ("u32", "9")  # the board's number of the last cycle
    assert peek("IOB1.wheel1_voltage") == ("f32", "0")
    assert peek("SBC.up_queue[0]") == ("u8", "0")
    t, v = peek("SBC.version")
    assert t == "u16" and v == "1"
    # flight-software memory: `static exec_state fsw` (fsw/src/main.c), first member cycle
    assert peek("@fsw") == ("u32", "10")  # symbol of 0xe0 bytes: u32 by default
    assert peek("@fsw:u32") == ("u32", "10")
    nm = subprocess.run([nm_tool, str(elf)], capture_output=True, text=True, check=True).stdout
    addr = next(line.split()[0] for line in nm.splitlines() if line.endswith(" b fsw"))
    assert peek(f"@0x{addr}:u32") == ("u32", "10")  # the same by address
    assert peek(f"@0x{addr}+4:u16") == ("u16", "0")  # cmd_accept: no telecommand yet
    assert peek("@fsw+4:u16") == ("u16", "0")
    vs = {v["name"]: v for v in c("vars", node="sbc")["variables"]}
    assert vs["SBC.fsw_cycles"]["value"] == "10" and vs["SBC.up_queue"]["type"] == "u8[1024]"
    # poke the FSW's own cycle counter and a register the FSW counts up
    assert c("poke", node="sbc", variable="@fsw", value="1000")["value"] == "1000"
    assert c("poke", node="sbc", variable="IOB1.update_count", value="500")["value"] == "500"
    # clear errors
    e = c("poke", node="sbc", variable="SBC.cycle", value="-1")["error"]
    assert e == "bad value type: variable 'SBC.cycle' is u32, '-1' is not a u32"
    assert "no symbol 'nosuch'" in c("peek", node="sbc", variable="@nosuch")["error"]
    assert "no variable 'SBC.nope'" in c("peek", node="sbc", variable="SBC.nope")["error"]
    assert "unknown type 'u7'" in c("peek", node="sbc", variable="@fsw:u7")["error"]
    assert "is an array" in c("poke", node="sbc", variable="SBC.up_queue", value="1")["error"]
    assert c("step", n=1)["ok"]
    assert c.wait_halted()["tick"] == 11
    assert peek("SBC.fsw_cycles") == ("u32", "1001")  # the FSW went on from the poked count
    assert peek("@fsw") == ("u32", "1001")
    assert peek("IOB1.update_count") == ("u32", "501")
    assert c("resume")["ok"]
    assert finish(p)["rc"] == 0
    from blacklion.fsw.datasheet import load

    ds = load()
    tm = recording.load(out)["sbc.tm"]
    cycles = {}
    for tick, packets in zip(tm["tick"], tm["packet"], strict=True):
        for pk in ds.decode_packets(b"".join(packets)):
            if pk.get("name") == "ADCS_HK":
                cycles[tick] = pk["cycle"]
    # sbc.tm of tick k carries the cycles of tick k - 1 (published after the step)
    assert cycles[10] == 10 and cycles[11] == 1001 and cycles[19] == 1009
    pokes = recording.load(out)["controller.pokes"]
    assert list(pokes["variable"][:2]) == ["@fsw", "IOB1.update_count"]


def test_recorded_pokes_replay_as_scenario_pokes(tmp_path, procs):
    """A live-poked run, its pokes turned into [[pokes]] (blacklion ctl RUN_DIR pokes), and the
    scripted run without any halt: byte-identical recordings."""
    c, p, out = run_halted(tmp_path, procs, "live", PY_A, ticks=20)
    assert c("poke", node="a", variable="x", value="100")["ok"]
    assert not c("poke", node="a", variable="n", value="zz")["ok"]  # refused: recorded too
    assert c("step", n=3)["ok"]
    c.wait_halted()
    assert c("poke", node="a", variable="rate", value="0.5")["ok"]
    assert c("resume")["ok"]
    assert finish(p)["rc"] == 0
    r = subprocess.run(
        [sys.executable, "-m", "blacklion", "ctl", str(out), "pokes"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("[[pokes]]") == 3 and "tick = 13" in r.stdout
    text = (tmp_path / "live.toml").read_text().replace("[[breakpoints]]\nat = 0.1\n", "")
    scripted = tmp_path / "scripted.toml"
    scripted.write_text(text + "\n" + r.stdout)
    out2 = tmp_path / "scripted-run"
    p2 = start(scripted, out2)
    procs.append(p2)
    assert finish(p2)["rc"] == 0
    assert (out / "recording.blr").read_bytes() == (out2 / "recording.blr").read_bytes()
    x = positions(out2)
    assert x[11] == 101.0 and x[14] == 103.5  # 100 + 3 steps of 1, then 0.5


@pytest.mark.parametrize(
    "table, field, text",
    [
        ({"tick": 1, "node": "zz", "variable": "x", "value": 1}, "pokes[0].node", "no node 'zz'"),
        ({"node": "n", "variable": "x", "value": 1}, "pokes[0]", "give at"),
        ({"at": -1, "node": "n", "variable": "x", "value": 1}, "pokes[0].at", ">= 0"),
        ({"tick": 1, "node": "n", "variable": "x"}, "pokes[0].value", "is required"),
    ],
)
def test_scenario_pokes_errors_name_the_field(table, field, text):
    from blacklion.scenario import ScenarioError, from_dict

    data = {"dt": 0.1, "ticks": 5, "pokes": [table], "nodes": [{"name": "n", "type": "null"}]}
    with pytest.raises(ScenarioError) as e:
        from_dict(data, "x.toml")
    assert field in str(e.value) and text in str(e.value)


def test_a_node_that_never_answers_a_peek_fails_after_the_phase_timeout(tmp_path, procs):
    node_a = f"""[[nodes]]
name = "a"
router = "routers_for_tests:HangingCounter"
env = {{ PYTHONPATH = "{TESTS}" }}
"""
    path = scenario(tmp_path, "hang", node_a)
    path.write_text(
        path.read_text().replace("port = 0", "port = 0\nphase_timeout = 1\nfinish_timeout = 1")
    )
    out = tmp_path / "hang-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    assert c.wait_halted()["tick"] == 10
    r = c("peek", node="a", variable="hang")  # answered when the controller gives up
    assert not r["ok"] and r["error"] == "the run ended (failed)"
    res = finish(p)
    assert res["rc"] == 1
    summary = json.loads((out / "summary.json").read_text())
    assert "node 'a' gave no InspectReply within 1 s (hung?)" in summary["error"]
    assert summary["nodes"]["a"]["status"] == "failed"


def test_a_silent_node_with_policy_continue_is_dropped_and_the_run_goes_on(tmp_path, procs):
    node_a = f"""[[nodes]]
name = "a"
router = "routers_for_tests:HangingCounter"
on_failure = "continue"
env = {{ PYTHONPATH = "{TESTS}" }}
"""
    path = scenario(tmp_path, "hangc", node_a, ticks=15)
    text = path.read_text().replace("port = 0", "port = 0\nphase_timeout = 1\nfinish_timeout = 1")
    path.write_text(text)
    out = tmp_path / "hangc-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    assert c.wait_halted()["tick"] == 10
    r = c("peek", node="a", variable="hang")
    assert not r["ok"] and r["error"].startswith("node 'a' was dropped: gave no InspectReply")
    assert c("status")["halted"]  # still halted, nothing pending: it can be resumed
    assert c("resume")["ok"]
    assert finish(p)["rc"] == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and "a" in summary["dropped_nodes"]
