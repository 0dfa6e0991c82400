"""The paper's flat-sat end to end, scenarios/flatsat.toml as shipped (10 min of sim time), twice:
the Basilisk spacecraft node, the C++ SBC node running the PowerPC flight software under
qemu-ppc, and the headless ground station running ground/procedures/paper_sequence.py.
Everything is checked from the run directory: the recording decoded with the FSW's datasheet."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from blacklion import recording, runner, scenario
from blacklion.fsw.datasheet import load

SCENARIO = ROOT / "scenarios" / "flatsat.toml"

# the SBC node, the FSW, qemu-ppc, the XTCE and Yamcs are required (make test builds them)
pytestmark = pytest.mark.timeout(400)  # two 10-minute runs at maximum pace, a shared machine


def decode_downlink(data) -> list[dict]:
    """Every packet of the recorded downlink, decoded, with its tick and its MET as ``t_s``;
    only the two packets of the datasheet (ADCS_HK, the FSW's EVENT)."""
    ds = load()
    out = []
    for tick, packets in zip(data["sbc.tm"]["tick"], data["sbc.tm"]["packet"], strict=True):
        for p in ds.decode_packets(b"".join(packets)):
            assert p.get("name") in ("ADCS_HK", "EVENT"), p
            p["t_s"] = p["seconds"] + p["subseconds"] / 65536
            p["tick"] = int(tick)
            out.append(p)
    return out


def decode_hk(data) -> list[dict]:
    return [p for p in decode_downlink(data) if p["name"] == "ADCS_HK"]


def event_names(packets) -> list[str]:
    ids = {n: k for k, n in load().enums["event_id"].items()}
    return [ids[p["event"]] for p in packets if p["name"] == "EVENT"]


@pytest.fixture(scope="module")
def runs(flatsat_pair):
    """conftest's ``flatsat_pair`` (two runs side by side, once per session), the first run's
    recording and its housekeeping decoded."""
    (a, _), _ = flatsat_pair
    data = recording.load(a)
    return flatsat_pair, data, decode_hk(data)


def test_the_scenario_is_the_papers():
    s = scenario.load(SCENARIO)
    assert (s.dt_ns, s.ticks) == (100_000_000, 6000)  # dt = 0.1 s, 10 minutes
    sc = s.node("sc").config
    assert sc["sigma_bn"] == [0.4, 0.2, 0.1] and sc["omega_bn_b_rad_s"] == [0.0, 0.0, 0.0]
    assert len(sc["wheels"]["initial_speed_rpm"]) == 4 and sc["wheels"]["layout"] == "pyramid"
    assert [h["name"] for h in sc["star_trackers"]] == ["st1", "st2"]  # dual-head
    sbc = s.node("sbc").config  # a board node: the FSW's registers wired to the messages
    assert s.node("sbc").type == "board" and sbc["emulator"] == ["qemu-ppc"]
    inputs = {i["message"]: i["type"].rsplit(".", 1)[1] for i in sbc["inputs"]}
    assert inputs == {"sc.st1": "StarTrackerMeasurement", "sc.st2": "StarTrackerMeasurement",
                      "sc.imu": "RateMeasurement"}  # dual head, the MIRU  # fmt: skip
    gs = s.node("gs")
    assert gs.type == "ground_station" and gs.kind == "async"
    assert gs.config["procedure"] == "ground/procedures/paper_sequence.py"
    assert sbc["uplink"]["messages"] == [gs.config["uplink"]]
    assert gs.config["downlink"] == ["sbc.tm"] and sbc["downlink"]["message"] == "tm"
    assert s.report is not None


def test_ground_commands_monitoring_only_then_sun_pointing(runs):
    _, data, _ = runs
    ds = load()
    up = data["gs.uplink"]
    assert up["tick"].tolist() == [200, 900]  # 20 s and 90 s
    sent = [p for packets in up["packet"] for p in packets]
    assert sent == [
        ds.encode_command("SET_MODE", 0, mode="MONITOR"),
        ds.encode_command("SET_MODE", 1, mode="SUN_POINT"),
    ]


def test_lock_reported_after_monitoring_only(runs):
    _, data, hk = runs
    before = [p for p in hk if p["t_s"] < 20.0]
    assert before and all(p["mode"] == 0 and not p["att_lock"] for p in before)  # STANDBY
    lock = next(p for p in hk if p["att_lock"])
    assert 20.0 < lock["t_s"] < 90.0 and lock["mode"] == 1  # in MONITOR, before SUN_POINT
    assert all(p["att_lock"] for p in hk if p["t_s"] >= lock["t_s"])  # kept to the end
    # the estimate at lock is the true attitude (MET = the sim time of the sensor data)
    truth = data["sc.truth"]
    i = int(np.searchsorted(truth["sim_time_ns"], round(lock["t_s"] * 10) * 100_000_000))
    true_sigma = [truth[f"sigma_bn.{c}"].iloc[i] for c in "xyz"]
    assert np.allclose(lock["sigma_est"], true_sigma, atol=1e-3)
    # the ground saw it too: its procedure logged the lock and went on to SUN_POINT
    lines = [x for ln in data["gs.procedure"]["line"] for x in ln]
    assert any("attitude lock reported" in x for x in lines), lines
    assert data["gs.procedure"]["state"].iloc[-1] == "COMPLETED"


def test_final_sun_pointing_error_below_one_degree(runs):
    _, data, hk = runs
    sun = data["sc.sun"]
    t = sun["sim_time_ns"].to_numpy() / 1e9
    err = np.degrees(np.arccos(np.clip(sun["sun_b.x"].to_numpy(), -1, 1)))  # body +x to sun
    assert err[t < 90.0].min() > 30.0  # nothing moves before the maneuver
    assert err[-1] < 1.0, err[-1]
    assert np.degrees(hk[-1]["sun_error_rad"]) < 1.0
    assert hk[-1]["mode"] == 2  # SUN_POINT
    assert max(abs(v) for p in hk if p["t_s"] >= 90.0 for v in p["wheel_voltage_v"]) > 1.0


def test_commands_accepted(runs):
    _, data, hk = runs
    last = hk[-1]
    assert (last["cmd_accept"], last["cmd_reject"]) == (2, 0)
    at_30 = next(p for p in hk if p["t_s"] >= 30.0)
    assert at_30["cmd_accept"] == 1 and at_30["last_function_code"] == 2  # SET_MODE
    assert data["gs.procedure"]["commands_sent"].iloc[-1] == 2


def test_fsw_events_give_each_verdict_and_mode_change(runs):
    """The FSW's EVENT packets: each SET_MODE accepted (its sequence count), the mode changes
    it made, the lock; each in the cycle whose housekeeping shows the same change."""
    _, data, hk = runs
    ds = load()
    down = decode_downlink(data)
    ev = [p for p in down if p["name"] == "EVENT"]
    modes = {n: k for k, n in ds.enums["adcs_mode"].items()}
    got = [
        (name, p["tc_seq"], modes[p["prev_mode"]], modes[p["mode"]])
        for name, p in zip(event_names(ev), ev, strict=True)
    ]
    assert got == [
        ("CMD_ACCEPTED", 0, "STANDBY", "MONITOR"),
        ("MODE_CHANGED", 0, "STANDBY", "MONITOR"),
        ("ATT_LOCK_ACQUIRED", 0, "MONITOR", "MONITOR"),
        ("CMD_ACCEPTED", 1, "MONITOR", "SUN_POINT"),
        ("MODE_CHANGED", 1, "MONITOR", "SUN_POINT"),
    ]
    assert all(p["severity"] == ds.enums["event_severity"]["INFO"] for p in ev)
    by_met = {p["t_s"]: p for p in hk}
    for p in ev:  # the cycle's housekeeping (same MET) shows it
        h = by_met[p["t_s"]]
        assert (h["cmd_accept"], h["mode"]) == (p["cmd_accept"], p["mode"])
    lock = next(p for p in hk if p["att_lock"])
    assert ev[2]["t_s"] == lock["t_s"]


def test_recording_complete(runs):
    (_, summary), _ = runs[0]
    _, data, _ = runs
    s = scenario.load(SCENARIO)
    ticks = summary["ticks"]
    assert ticks == s.ticks
    # every tick of every name published each tick: the spacecraft from tick 0, the FSW's
    # answers from tick 1 (to tick 0's data), the ground's decode of them from tick 2
    starts = {"sc": 0, "sbc": 1}
    for name in [*s.record_names, "sc.imu", "sc.st1", "sc.st2"]:
        if name == "gs.procedure":
            continue  # published when the procedure logs, not every tick
        start = 2 if name == "gs.telemetry" else starts[name.split(".")[0]]
        assert data[name]["tick"].tolist() == list(range(start, ticks)), name
    assert summary["messages_recorded"] == sum(len(df) for df in data.values())
    # the ground decoded every packet the FSW sent up to the tick before the last: a
    # housekeeping packet per cycle, and the FSW's events (each command's verdict, the two mode
    # changes, the lock)
    sent = [p for p in decode_downlink(data) if p["tick"] <= ticks - 2]
    assert sum(p["name"] == "ADCS_HK" for p in sent) == ticks - 2
    assert event_names(sent) == [
        "CMD_ACCEPTED",
        "MODE_CHANGED",
        "ATT_LOCK_ACQUIRED",
        "CMD_ACCEPTED",
        "MODE_CHANGED",
    ]
    tm = data["gs.telemetry"]
    assert tm["decoded_total"].iloc[-1] == len(sent) and tm["undecoded_total"].iloc[-1] == 0
    assert all(n["exit_code"] == 0 for n in summary["nodes"].values()), summary["nodes"]


def test_every_check_of_the_scenario_passes(runs):
    """The scenario's [[checks]] (lock within 60 s of MONITOR, sun error < 1 deg from 400 s,
    true and FSW-reported, no rejected telecommand), in both runs' summary.json."""
    for _, summary in runs[0]:
        assert [c["status"] for c in summary["checks"]] == ["passed"] * 4, summary["checks"]
        assert summary["checks_failed"] == 0


def test_two_runs_bit_identical(runs):
    (a, _), (b, _) = runs[0]
    assert (a / "recording.blr").read_bytes() == (b / "recording.blr").read_bytes()
    assert (a / "schema.binpb").read_bytes() == (b / "schema.binpb").read_bytes()


def test_the_yamcs_variant_differs_only_in_the_ground():
    a, b = scenario.load(SCENARIO), scenario.load(SCENARIO, "yamcs")
    assert (b.name, b.pace) == ("flatsat_yamcs", 1.0)  # real time, for a person at the GUI
    assert [n.name for n in a.nodes] == [n.name for n in b.nodes]
    for x, y in zip(a.nodes, b.nodes, strict=True):
        if x.name != "gs":
            assert x == y, x.name
    gs = b.node("gs")
    assert gs.type == "yamcs"
    for k in ("params", "uplink", "downlink"):
        assert gs.config[k] == a.node("gs").config[k], k
    procedure = ROOT / "ground" / "procedures" / "paper_sequence.py"
    assert Path(gs.config["procedure"]).resolve() == procedure
    assert (ROOT / a.node("gs").config["procedure"]).resolve() == procedure
    assert (a.dt_ns, a.ticks, a.seed, a.report) == (b.dt_ns, b.ticks, b.seed, b.report)
    assert set(b.record_names) <= set(a.record_names)


@pytest.mark.slow
def test_the_yamcs_variant_runs_the_sequence(tmp_path):
    """Yamcs as the ground: its procedure (on yamcs-client) sends "monitoring only" through
    Yamcs's telecommand link, the FSW accepts it and reports lock (25 s of sim, 5x real time)."""
    s = scenario.load(SCENARIO, "yamcs")
    s.ticks, s.pace = 250, 5.0
    s.node("gs").config["http_port"] = 0  # any free port: never a fixed one in a test
    summary = runner.run(s, tmp_path / "run", quiet=True)
    assert summary["status"] == "completed", summary["error"]
    data = recording.load(tmp_path / "run")
    assert data["gs.uplink"]["tick"].tolist() == [200]
    hk = decode_hk(data)
    assert hk[-1]["cmd_accept"] == 1 and hk[-1]["mode"] == 1 and hk[-1]["att_lock"] == 1
    assert (tmp_path / "run" / "gs" / "yamcs.log").exists()


def test_the_native_variant_differs_only_in_the_flight_computer():
    a, b = scenario.load(SCENARIO), scenario.load(SCENARIO, "native")
    assert [n.name for n in a.nodes] == [n.name for n in b.nodes]
    for x, y in zip(a.nodes, b.nodes, strict=True):
        if x.name != "sbc":
            assert x == y, x.name
    qemu, native = a.node("sbc").config, b.node("sbc").config
    assert (qemu["emulator"], native["emulator"]) == (["qemu-ppc"], [])
    assert (qemu["fsw"], native["fsw"]) == (
        "fsw/build/ppc/blacklion-fsw",
        "fsw/build/native/blacklion-fsw",
    )
    assert native["elf_byte_order"] == "any"  # it reads the big-endian registers byte by byte
    drop = ("fsw", "emulator", "elf_byte_order")
    rest = {k: v for k, v in qemu.items() if k not in drop}
    assert rest == {k: v for k, v in native.items() if k not in drop}
    assert (a.dt_ns, a.ticks, a.seed, a.record_names) == (b.dt_ns, b.ticks, b.seed, b.record_names)


def test_the_native_build_records_the_powerpc_runs_bits(runs, tmp_path):
    """The same C source built for x86-64 and run without qemu-ppc: the whole 10-minute
    recording (telemetry packets, wheel commands, ground traffic) equals the PowerPC run's."""
    summary = runner.run(scenario.load(SCENARIO, "native"), tmp_path / "run", quiet=True)
    assert summary["status"] == "completed", summary["error"]
    assert [c["status"] for c in summary["checks"]] == ["passed"] * 4, summary["checks"]
    (a, _), _ = runs[0]
    assert (tmp_path / "run" / "recording.blr").read_bytes() == (a / "recording.blr").read_bytes()


def _records_the_first_runs_bits(s, runs, tmp_path) -> None:
    """Run ``s``: every check passes and its recording is the shipped flat-sat's, byte for
    byte."""
    summary = runner.run(s, tmp_path / "run", quiet=True)
    assert summary["status"] == "completed", summary["error"]
    assert [c["status"] for c in summary["checks"]] == ["passed"] * 4, summary["checks"]
    (run_a, _), _ = runs[0]
    assert (tmp_path / "run" / "recording.blr").read_bytes() == (
        run_a / "recording.blr"
    ).read_bytes()


def test_the_hard_wired_sbc_node_records_the_board_nodes_bits(runs, tmp_path):
    """The C++ SBC node (this board's register map compiled in) instead of the generic board
    node wired by data: the same 10 minutes, byte for byte."""
    b = scenario.load(SCENARIO, "sbc")
    assert (
        b.node("sbc").command == ["build/cpp/blacklion-sbc-node"] and b.node("sbc").type != "board"
    )
    _records_the_first_runs_bits(b, runs, tmp_path)


@pytest.mark.parametrize("target", ["arm", "aarch64", "riscv64", "sparc64"])
def test_every_target_variant_records_the_powerpc_runs_bits(runs, tmp_path, target):
    """The flight software cross-built for another board's processor, under its qemu-user:
    only the flight computer's executable and emulator differ, and the whole 10-minute
    recording equals the PowerPC run's."""
    a, b = scenario.load(SCENARIO), scenario.load(SCENARIO, target)
    ppc, other = a.node("sbc").config, b.node("sbc").config
    assert other["fsw"] == f"fsw/build/{target}/blacklion-fsw"
    assert other["emulator"] == [{"arm": "qemu-arm"}.get(target, f"qemu-{target}")]
    drop = ("fsw", "emulator", "elf_byte_order")  # sparc64 is big-endian: "datasheet"
    assert {k: v for k, v in ppc.items() if k not in drop} == {
        k: v for k, v in other.items() if k not in drop
    }
    _records_the_first_runs_bits(b, runs, tmp_path)


def test_the_flatsat_in_one_process_follows_the_distributed_run(runs):
    """reference.flatsat: the spacecraft, the FSW (its native build, called in-process) and the
    ground station's Router in one process and one thread, with a run's exchange timing. Through
    ``reference.compare(RUN_DIR)`` (the CLI's): the trajectory is the distributed run's bit for
    bit, and the procedure logs the same lines at the same sim times. This is the one-process
    flat-sat that bench/ring.py times."""
    from blacklion.nodes.basilisk import reference

    (a, summary), _ = runs[0]
    r = reference.compare(a)
    assert r["mode"] == "flat-sat" and r["ticks"] == summary["ticks"]
    assert len(r["_ref"]["sigma_bn"]) == summary["ticks"]
    assert r["bit_identical"] == dict.fromkeys(reference.QUANTITIES, True), r["max_abs_difference"]
    assert r["procedure_log_equal"] is True
    assert any("sun error" in line for line in r["_ref"]["procedure"])
    assert r["tick_wall_s"]["one_process"] > 0


def test_compare_names_a_run_it_has_no_reference_for(tmp_path):
    from blacklion.nodes.basilisk import reference

    nodes = [{"name": "sc", "type": "basilisk"}, {"name": "x", "type": "null"}]
    (tmp_path / "scenario.json").write_text(json.dumps({"dt_ns": 1, "seed": 0, "nodes": nodes}))
    (tmp_path / "summary.json").write_text(json.dumps({"ticks": 3}))
    with pytest.raises(ValueError, match="no single-process reference for this run"):
        reference.compare(tmp_path)


def test_the_one_process_flatsat_names_a_missing_node():
    from blacklion.nodes.basilisk import reference

    s = scenario.load(SCENARIO)
    s.nodes = [n for n in s.nodes if n.name != "gs"]
    with pytest.raises(ValueError, match="needs one ground_station node, the scenario has 0"):
        reference.flatsat(s, ROOT / "fsw" / "build" / "native" / "libblacklion-fsw.so")
