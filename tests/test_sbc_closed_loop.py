"""The flight computer in the loop, a real run of `scenarios/fsw_closed_loop.toml`: the Basilisk
spacecraft node, the C++ SBC node running the PowerPC flight software under qemu-ppc, and the
telecommand script (MONITOR at 20 s, a bad-checksum packet at 30 s, SUN_POINT at 90 s).
Telemetry is decoded from the recording with blacklion.fsw.datasheet."""

from __future__ import annotations

import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from blacklion import recording, runner, scenario
from blacklion.fsw.datasheet import load

SCENARIO = ROOT / "scenarios" / "fsw_closed_loop.toml"
SBC = ROOT / "build" / "cpp" / "blacklion-sbc-node"
ELF = ROOT / "fsw" / "build" / "ppc" / "blacklion-fsw"
TICKS = 4000  # 400 s of the scenario's 600 s

pytestmark = pytest.mark.skipif(
    not (SBC.exists() and ELF.exists() and shutil.which("qemu-ppc")),
    reason="needs make cpp, make fsw and qemu-ppc",
)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("fsw_closed_loop") / "run"
    s = scenario.load(SCENARIO)
    s.ticks = TICKS
    regfile = run_dir.parent / "sbc.regs"
    s.node("sbc").config["regfile"] = str(regfile)
    summary = runner.run(s, run_dir, quiet=True)
    assert summary["status"] == "completed", summary["error"]
    data = recording.load(run_dir)
    ds = load()
    hk = []
    for t_ns, packets in zip(data["sbc.tm"]["sim_time_ns"], data["sbc.tm"]["packet"], strict=True):
        for p in ds.decode_packets(b"".join(packets)):
            if p.get("name") == "ADCS_HK":
                hk.append({"t_s": t_ns / 1e9, **p})
    # the emulator ended with the node: no process left with our register file
    left = []
    for p in Path("/proc").glob("[0-9]*"):
        try:
            if str(regfile) in p.joinpath("cmdline").read_bytes().decode(errors="replace"):
                left.append(p.name)
        except OSError:
            pass
    assert not left, left
    return summary, data, hk


def test_tc_script_config_errors_name_the_field():
    from blacklion.nodes.tc_script.config import parse

    with pytest.raises(scenario.ScenarioError, match=r"commands\[0\]\.command"):
        parse({"commands": [{"at_s": 1.0, "command": "LAUNCH"}]})
    with pytest.raises(scenario.ScenarioError, match="increasing"):
        parse({"commands": [{"at_s": 2, "command": "NOOP"}, {"at_s": 1, "command": "NOOP"}]})
    with pytest.raises(scenario.ScenarioError, match="corrupt"):
        parse({"commands": [{"at_s": 1, "command": "NOOP", "corrupt": "later"}]})


def test_corrupted_packets_break_what_they_say():
    from blacklion.fsw.datasheet import checksum
    from blacklion.nodes.tc_script.router import encode

    ds = load()
    good = encode(ds, "NOOP", 3, {}, "")
    assert checksum(good) == good[7]
    bad = encode(ds, "NOOP", 3, {}, "checksum")
    assert bad[:7] == good[:7] and bad[7] != good[7]
    assert int.from_bytes(encode(ds, "NOOP", 3, {}, "apid")[:2], "big") & 0x7FF != ds.tc_apid
    assert len(encode(ds, "NOOP", 3, {}, "length")) == len(good) - 1


def test_the_emulated_executable_is_the_powerpc_build():
    cfg = tomllib.loads(SCENARIO.read_text())
    sbc = next(n for n in cfg["nodes"] if n["name"] == "sbc")
    assert sbc["config"]["emulator"] == ["qemu-ppc"]
    assert (ROOT / sbc["config"]["fsw"]).resolve() == ELF.resolve()
    out = subprocess.run(["file", "-b", str(ELF)], capture_output=True, text=True).stdout
    assert "32-bit MSB" in out and "PowerPC" in out, out


def test_one_fsw_cycle_per_tick_and_housekeeping_every_cycle(run):
    summary, data, hk = run
    assert summary["ticks"] == TICKS
    cycles = [p["cycle"] for p in hk]
    # exactly the cycles that fit (10 Hz x 0.1 s); the last tick's answer is never published
    assert cycles == list(range(1, TICKS))
    volts = data["sbc.rw_voltage"]
    assert volts["tick"].iloc[0] == 1
    assert (volts["time_tag_ns"] == volts["sim_time_ns"] - 100_000_000).all()


def test_estimate_locks_after_monitor(run):
    _, data, hk = run
    before = [p for p in hk if p["t_s"] < 20.0]
    assert all(p["mode"] == 0 and p["att_lock"] == 0 for p in before)  # STANDBY
    locked = [p["t_s"] for p in hk if p["att_lock"]]
    assert 20.0 < locked[0] < 30.0, locked[0]
    at_lock = next(p for p in hk if p["att_lock"])
    assert at_lock["mode"] == 1  # MONITOR
    truth = data["sc.truth"]
    i = int(np.searchsorted(truth["sim_time_ns"], int(round(at_lock["t_s"] * 1e9))))
    true_sigma = [truth[f"sigma_bn.{c}"].iloc[i] for c in "xyz"]
    assert np.allclose(at_lock["sigma_est"], true_sigma, atol=1e-3)
    assert all(p["att_lock"] for p in hk if p["t_s"] >= locked[0])  # kept


def test_bad_telecommand_is_rejected_and_counted(run):
    _, _, hk = run
    at_25 = next(p for p in hk if p["t_s"] >= 25.0)
    at_35 = next(p for p in hk if p["t_s"] >= 35.0)
    assert (at_25["cmd_accept"], at_25["cmd_reject"], at_25["rej_checksum"]) == (1, 0, 0)
    assert (at_35["cmd_accept"], at_35["cmd_reject"], at_35["rej_checksum"]) == (1, 1, 1)
    last = hk[-1]
    assert (last["cmd_accept"], last["cmd_reject"], last["rej_checksum"]) == (2, 1, 1)
    assert at_35["mode"] == 1  # the bad packet changed nothing


def test_sun_pointing_error_falls_below_one_degree(run):
    _, data, hk = run
    sun = data["sc.sun"]
    t = sun["sim_time_ns"].to_numpy() / 1e9
    # the pointed axis is body +x: the true error is the angle between it and the sun
    err = np.degrees(np.arccos(np.clip(sun["sun_b.x"].to_numpy(), -1.0, 1.0)))
    assert err[t < 90.0].min() > 30.0  # no control before SUN_POINT
    assert not any(np.abs(p["wheel_voltage_v"]).max() > 0 for p in hk if p["t_s"] < 90.0)
    assert err[t >= 330.0].max() < 1.0, err[t >= 330.0].max()  # within 4 min of SUN_POINT
    fsw_err = np.degrees([p["sun_error_rad"] for p in hk if p["t_s"] >= 330.0])
    assert fsw_err.max() < 1.0
    assert err[-1] < 0.1, err[-1]


def test_a_flight_software_of_another_register_map_stops_the_run_with_the_reason(
    tmp_path, alien_fsw
):
    """Before: such a FSW ran on with zeros in every register and the run completed."""
    fsw = alien_fsw
    sc = tmp_path / "s.toml"
    sc.write_text(
        f'dt = 0.1\nticks = 20\n[[nodes]]\nname = "sbc"\ncommand = ["{SBC}"]\n'
        f'config = {{ fsw = "{fsw}", emulator = [], star_trackers = [], uplink = [] }}\n'
    )
    summary = runner.run(scenario.load(sc), tmp_path / "run", quiet=True)
    assert summary["status"] == "failed"
    assert "SBC.fsw_cycles" in summary["error"] and "is 0, not 1" in summary["error"], summary[
        "error"
    ]
