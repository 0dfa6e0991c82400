"""The generic board node (type = "board"): a flight software of one's own, on its own register
map and byte order, in the loop with no C++ and no new node type (issue 38)."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from blacklion import recording, runner, scenario
from blacklion.nodes import REGISTRY
from blacklion.nodes.board.router import BoardRouter
from blacklion.router import NodeContext, VariableError

EXAMPLE = ROOT / "examples" / "rate_damping"


@pytest.fixture(scope="module")
def example():
    if shutil.which("arm-linux-gnueabihf-gcc") is None or shutil.which("qemu-arm") is None:
        pytest.fail("arm-linux-gnueabihf-gcc and qemu-arm needed: run `make deps`")
    r = subprocess.run(
        ["make", "-C", str(EXAMPLE), "-s", f"PYTHON={sys.executable}"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return EXAMPLE


def test_a_flight_software_of_ones_own_damps_the_rates_on_a_little_endian_arm_board(
    example, tmp_path
):
    """Its own datasheet (little-endian, three wheels), its own C under qemu-arm, the wiring as
    data: every voltage is the FSW's law of the previous tick's gyro sample, in float32."""
    out = tmp_path / "run"
    summary = runner.run(scenario.load(example / "scenario.toml"), out, quiet=True)
    assert summary["status"] == "completed", summary["error"]
    d = recording.load(out)
    cols = ["omega_pn_p_rad_s.x", "omega_pn_p_rad_s.y", "omega_pn_p_rad_s.z"]
    omega = d["body.gyro"][cols].to_numpy()
    volts = np.stack(d["fc.voltage"]["voltage_v"].to_numpy())
    assert (d["fc.voltage"]["tick"].to_numpy() == np.arange(1, len(omega))).all()
    law = np.clip(200.0 * omega[:-1], -10.0, 10.0).astype(np.float32).astype(np.float64)
    assert (volts == law).all()  # bit for bit: the byte order and the conversions are right
    assert (np.abs(omega[-1]) < np.abs(omega[0]) / 10).all()
    # the ground decodes the FSW's own packets with the XTCE made from the same datasheet
    hk = [
        {p["name"]: p["value"] for p in pkt["parameter"]}
        for row in d["gs.telemetry"]["packet"]
        for pkt in row
        if pkt["name"] == "RD_HK"
    ]
    # one per cycle: the board publishes tick k's at k + 1, the ground its decode at k + 2
    assert len(hk) == len(omega) - 2
    assert [h["RD_HK.cycle"] for h in hk] == list(range(len(hk)))
    assert [[h[f"RD_HK.voltage_v[{i}]"] for i in range(3)] for h in hk] == volts[:-1].tolist()


def test_the_example_needs_nothing_outside_its_folder(example):
    """No new C++, no new node type: its nodes are a registered type and a router of its own
    folder, and nothing under src/ or cpp/ knows of it."""
    s = scenario.load(example / "scenario.toml")
    for n in s.nodes:
        assert (n.type in REGISTRY) or (
            n.router and (example / f"{n.router.split(':')[0]}.py").exists()
        )
    hits = subprocess.run(
        ["git", "grep", "-l", "rate_damping", "--", "src", "cpp"], capture_output=True, text=True, cwd=ROOT
    ).stdout  # fmt: skip
    assert hits == ""


BASE = """dt = 0.1
ticks = 5
[[nodes]]
name = "fc"
type = "board"
[nodes.config]
datasheet = "{ds}"
fsw = "{fsw}"
emulator = {emulator}
"""
INPUT = """[[nodes.config.inputs]]
message = "body.gyro"
type = "{type}"
registers = {{ "{reg}" = {field} }}
"""


@pytest.mark.parametrize(
    "extra,emulator,field,words",
    [
        ("", '["qemu-nosuch"]', "nodes[0].config.emulator", "'qemu-nosuch' is not installed"),
        (INPUT.format(type="blacklion.sim.v1.RateMeasurement", reg="GYRO.nope", field='"valid"'),
         "[]", "nodes[0].config.inputs[0].registers.GYRO.nope", "no register 'GYRO.nope'"),
        (INPUT.format(type="blacklion.sim.v1.RateMeasurement", reg="GYRO.valid", field='"vaild"'),
         "[]", "nodes[0].config.inputs[0].registers.GYRO.valid", "has no field 'vaild'"),
        (INPUT.format(type="blacklion.sim.v1.Nope", reg="GYRO.valid", field='"valid"'),
         "[]", "nodes[0].config.inputs[0].type", "no protobuf message type"),
        (INPUT.format(type="blacklion.sim.v1.RateMeasurement", reg="GYRO.omega", field='"valid"'),
         "[]", "nodes[0].config.inputs[0].registers.GYRO.omega", "1 field(s) for a register of 3"),
        ('clock = { cycel = "CTRL.cycle" }\n', "[]", "nodes[0].config.clock.cycel",
         "unknown key (did you mean 'cycle'?)"),
        ('downlink = { message = "tm", queue = "Q", length = "L", bytes = 4 }\n', "[]",
         "nodes[0].config.downlink.bytes", "unknown key (known: length, message, queue)"),
        ("downlink = { queue = 'Q' }\n", "[]", "nodes[0].config.downlink",
         "needs message, queue, length"),
        ('system = { machine = "virt", ram_mib = "16" }\n', "[]", "nodes[0].config.system.ram_mib",
         "must be int (got '16')"),
    ],
    ids=["emulator", "register", "field", "type", "count", "clock", "downlink", "needs", "system"],
)  # fmt: skip
def test_a_bad_wiring_is_a_one_line_error_naming_the_field(tmp_path, extra, emulator, field, words):
    p = tmp_path / "s.toml"
    p.write_text(
        BASE.format(ds=EXAMPLE / "datasheet.toml", fsw="/bin/true", emulator=emulator) + extra
    )
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.load(p)
    assert e.value.field == field, str(e.value)
    assert words in str(e.value)


def test_an_elf_of_the_other_byte_order_is_refused_unless_it_says_it_reads_either(tmp_path):
    ppc = ROOT / "fsw" / "build" / "ppc" / "blacklion-fsw"  # big-endian; the datasheet: little
    p = tmp_path / "s.toml"
    p.write_text(BASE.format(ds=EXAMPLE / "datasheet.toml", fsw=ppc, emulator="[]"))
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.load(p)
    assert e.value.field == "nodes[0].config.fsw"
    assert "is a big-endian ELF, the datasheet's registers are little-endian" in str(e.value)
    p.write_text(p.read_text() + 'elf_byte_order = "any"\n')
    assert scenario.load(p).node("fc").config["elf_byte_order"] == "any"


def test_a_datasheet_with_errors_is_refused_naming_its_line(tmp_path):
    ds = tmp_path / "ds.toml"
    ds.write_text(
        (EXAMPLE / "datasheet.toml")
        .read_text()
        .replace('offset = 0x08, type = "f64"', 'offset = 0x04, type = "f64"')
    )
    p = tmp_path / "s.toml"
    p.write_text(BASE.format(ds=ds, fsw="/bin/true", emulator="[]"))
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.load(p)
    assert e.value.field == "nodes[0].config.datasheet"
    assert f"{ds}:" in str(e.value) and "not aligned for f64" in str(e.value)


def test_a_fsw_that_does_not_keep_the_register_map_stops_the_run_with_the_reason(
    tmp_path, alien_fsw
):
    fsw = alien_fsw
    p = tmp_path / "s.toml"
    p.write_text(
        BASE.format(ds=EXAMPLE / "datasheet.toml", fsw=fsw, emulator="[]")
        + 'done = "CTRL.fsw_cycles"\n'
    )
    summary = runner.run(scenario.load(p), tmp_path / "run", quiet=True)
    assert summary["status"] == "failed"
    assert "CTRL.fsw_cycles is 0x0, not 1" in summary["error"], summary["error"]


def test_every_register_of_the_datasheet_is_a_variable_for_peek_and_poke(example, tmp_path):
    s = scenario.load(example / "scenario.toml")
    cfg = dict(s.node("fc").config, fsw=str(example / "build" / "fsw-native"), emulator=[])
    cfg["datasheet"] = str(example / "datasheet.toml")
    r = BoardRouter()
    r.initialize(NodeContext("fc", cfg, 100_000_000, 0, 10, 0))
    try:
        r.route_in("body.gyro", r.wants["body.gyro"](valid=True), None)
        r.step(0, 100_000_000)
        vs = {name: (t, v) for name, t, v, _ in r.list_variables()}
        assert {"CTRL.fsw_cycles", "GYRO.omega", "WHEELS.voltage"} <= set(vs)
        assert vs["GYRO.omega"][0] == "f64[3]" and vs["CTRL.fsw_cycles"] == ("u32", "1")
        assert r.peek("CTRL.magic") == ("u32", str(0x4D594252))
        assert r.poke("GYRO.omega[1]", "0.01") == ("f64", "0.01")  # one element: the others stay
        assert r.map.read(r.regs, "GYRO.omega") == [0.0, 0.01, 0.0]
        assert r.peek("GYRO.omega") == ("f64[3]", r.regs[0x48:0x60].hex())  # little-endian
        with pytest.raises(VariableError, match="is f64, 'x' is not a f64"):
            r.poke("GYRO.omega[0]", "x")
        with pytest.raises(VariableError, match="has 3 element"):
            r.peek("GYRO.omega[3]")
        with pytest.raises(VariableError, match="no symbol 'nosuch'"):
            r.peek("@nosuch")
        t, v = r.peek("@main:u8")  # the native FSW's memory through /proc: its first byte of code
        assert t == "u8" and 0 <= int(v) < 256
    finally:
        r.finish("completed")


YAMCS_LIB = ROOT / "build" / "yamcs" / "lib"


@pytest.mark.slow
@pytest.mark.skipif(
    not (any(YAMCS_LIB.glob("yamcs-core-*.jar")) and shutil.which("java")),
    reason="needs make yamcs and Java",
)
def test_yamcs_shows_the_examples_own_telemetry_from_its_own_xtce(example, tmp_path):
    """The example's yamcs variant: Yamcs loads the XTCE made from the example's datasheet,
    decodes the FSW's RD_HK packets live (the cycle counting up, one per tick) and makes the
    web interface's RD_HK display from that datasheet."""
    import json
    import threading
    import time

    from yamcs.client import YamcsClient

    s = scenario.load(example / "scenario.toml", "yamcs")
    s.ticks, s.pace = 200, 2.0  # 10 s of wall time once Yamcs is up
    s.node("gs").config["http_port"] = 0
    run, got, out = tmp_path / "run", [], {}
    t = threading.Thread(target=lambda: out.update(runner.run(s, run, quiet=True)), daemon=True)
    t.start()
    info_path = run / "gs" / "yamcs.json"
    deadline = time.monotonic() + 150
    while not info_path.exists():
        assert t.is_alive(), out
        assert time.monotonic() < deadline, "Yamcs did not start"
        time.sleep(0.05)
    info = json.loads(info_path.read_text())
    assert any(k.startswith("RD_HK") for k in info["displays"]), info["displays"]
    client = YamcsClient(info["address"])
    try:
        proc = client.get_processor("blacklion", "realtime")
        on = lambda data: got.extend(p.eng_value for p in data.parameters)  # noqa: E731
        sub = proc.create_parameter_subscription(["/BlackLion/RD_HK_cycle"], on_data=on)
        while len(got) < 5:
            assert t.is_alive(), f"the run ended with {got}: {out}"
            time.sleep(0.05)
        sub.cancel()
    finally:
        client.close()
    assert got == sorted(got) and len(set(got)) == len(got), got  # one per cycle, in order
    t.join(120)
    assert out.get("status") == "completed", out
