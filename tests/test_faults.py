"""Fault injection by the controller (src/blacklion/protocol/faults.py, docs/faults.md).

Unit tests of the injector on hand-made envelopes, then real runs (Python nodes over ZeroMQ:
a publisher, the wheel-voltage profile, the telecommand script and a subscriber that writes
down what it received) compared with the same run without faults: each fault changes exactly
what it says, in its window only, the recording holds what the subscriber received, and two
runs give the same bytes. The flight-software reaction (flat-sat) is in test_timeline.py."""

from __future__ import annotations

import json
import math

import pytest
from conftest import TESTS
from google.protobuf import descriptor_pb2

from blacklion import recording, runner, scenario
from blacklion.examples.v1 import oscillator_pb2
from blacklion.fsw.datasheet import load as load_datasheet
from blacklion.protocol import faults as F
from blacklion.protocol import wire
from blacklion.sim.v1 import spacecraft_pb2 as sim
from blacklion.v1 import data_pb2, faults_pb2

MASS = "blacklion.examples.v1.MassState"
ST = "blacklion.sim.v1.StarTrackerMeasurement"
VOLTS = "blacklion.sim.v1.WheelVoltageCommand"
PROVIDERS = {
    "a.x": ("a", MASS),
    "sc.st1": ("sc", ST),
    "sc.st2": ("sc", ST),
    "vp.rw_voltage": ("vp", VOLTS),
    "tc.uplink": ("tc", F.CCSDS_TYPE),
}
DT = 100_000_000


def schema() -> bytes:
    fds = descriptor_pb2.FileDescriptorSet()
    for mod in (oscillator_pb2, sim):
        mod.DESCRIPTOR.CopyToProto(fds.file.add())
    return fds.SerializeToString()


def injector(*specs, seed=7) -> F.FaultInjector:
    fi = F.FaultInjector(list(specs), seed=seed, dt_ns=DT, ticks=100)
    assert fi.bind(PROVIDERS, schema()) == []
    return fi


def envelope(name, msg, tick, seq=0, count=1):
    pub, typ = PROVIDERS[name]
    env = data_pb2.DataEnvelope(
        name=name,
        publisher=pub,
        tick=tick,
        sim_time_ns=tick * DT,
        seq=seq,
        type=typ,
        payload=msg.SerializeToString(deterministic=True),
        count=count,
    )
    return env, [wire.data_topic(name), env.SerializeToString(deterministic=True)]


def deliver(fi, name, msg, tick, seq=0, names=None):
    """One envelope through the injector as the controller calls it; returns
    (delivered payload message or None, forwarded frames)."""
    env, frames = envelope(name, msg, tick, seq)
    names = names or [name]
    exp = {name: 1}
    rec, fwd = fi.on_envelope(env, frames, exp, {name: 1}, names)
    if not rec:
        return None, fwd
    out = data_pb2.DataEnvelope.FromString(rec[0][1])
    assert fwd[0][0][1] == rec[0][1]  # what is recorded is what is sent
    return type(msg).FromString(out.payload), fwd


def events(fi, tick):
    raw = fi.take_record(tick)
    if raw is None:
        return []
    env = data_pb2.DataEnvelope.FromString(raw)
    assert (env.name, env.publisher, env.type) == (F.RECORD_NAME, "controller", F.RECORD_TYPE)
    return list(faults_pb2.FaultRecord.FromString(env.payload).events)


def st(x=0.1, valid=True):
    return sim.StarTrackerMeasurement(
        time_tag_ns=5, head="st1", valid=valid, sigma_bn=sim.Vector3(x=x, y=0.2, z=0.3)
    )


# --- specs --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "spec, where, text",
    [
        ({"kind": "bias"}, "name", "required"),
        ({"name": "a.x", "kind": "wobble"}, "kind", "must be one of"),
        ({"name": "a.x", "kind": "bias", "value": 1}, "field", "required"),
        ({"name": "a.x", "kind": "bias", "field": "x"}, "value", "required"),
        ({"name": "a.x", "kind": "bias", "field": "x..y", "value": 1}, "field", "field path"),
        ({"name": "a.x", "kind": "noise", "field": "x", "std": -1}, "std", "> 0"),
        ({"name": "a.x", "kind": "dropout", "field": "x"}, "field", "unknown key"),
        ({"name": "a.x", "kind": "dropout", "start": 5, "stop": 2}, "stop", "after start"),
        ({"name": "a.x", "kind": "dropout", "start": -1}, "start", ">= 0"),
        ({"name": "t", "kind": "bitflip", "bits": [1], "flips": 2}, "bits", "not both"),
        ({"name": "t", "kind": "delay"}, "ticks", "required"),
        ({"name": "t", "kind": "truncate", "bytes": 0}, "bytes", ">= 1"),
        ({"name": "t", "kind": "drop", "apid": 5000}, "apid", "0..2047"),
        ({"name": "controller.faults", "kind": "dropout"}, "name", "fault records"),
    ],
)
def test_bad_fault_specs_name_the_key(spec, where, text):
    with pytest.raises(F.FaultSpecError, match=text) as e:
        F.parse_spec(spec)
    assert e.value.field == where


def test_scenario_errors_name_file_and_field(write_scenario):
    base = 'dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\ntype = "null"\n'
    p = write_scenario(base + '[[faults]]\nname = "a.x"\nkind = "bias"\nfield = "x"\n')
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.load(p)
    assert str(e.value) == f"{p}: faults[0].value: is required for kind 'bias'"
    p = write_scenario(base + '[[faults]]\nname = "a.x"\nkind = "dropout"\nstrat = 1\n')
    with pytest.raises(scenario.ScenarioError, match=r"faults\[0\]\.strat: unknown key"):
        scenario.load(p)


@pytest.mark.parametrize(
    "spec, text",
    [
        ({"name": "sc.st1", "kind": "bias", "field": "sigma", "value": 1}, "has no field 'sigma'"),
        ({"name": "sc.st1", "kind": "bias", "field": "sigma_bn", "value": 1}, "not a number"),
        ({"name": "sc.st1", "kind": "bias", "field": "head", "value": 1}, "not a number"),
        ({"name": "sc.st1", "kind": "bias", "field": "valid", "value": 1}, "only kind 'stuck'"),
        ({"name": "sc.st1", "kind": "bias", "field": "sigma_bn[0]", "value": 1}, "not a repeated"),
        ({"name": "sc.st1", "kind": "drop"}, "needs blacklion.sim.v1.CcsdsPackets"),
        ({"name": "sc.st9", "kind": "dropout"}, "no node publishes 'sc.st9'"),
    ],
)
def test_fields_are_checked_against_the_message_type(spec, text):
    fi = F.FaultInjector([spec], source="x.toml")
    errors = fi.bind(PROVIDERS, schema())
    assert len(errors) == 1 and errors[0].startswith("x.toml: faults[0].") and text in errors[0]


# --- numeric faults -----------------------------------------------------------------------


def test_bias_scale_stuck_change_only_their_field_in_their_window():
    fi = injector(
        {
            "name": "sc.st1",
            "kind": "bias",
            "field": "sigma_bn.x",
            "value": 0.5,
            "start": 1,
            "stop": 2,
        },
        {"name": "sc.st1", "kind": "scale", "field": "sigma_bn.y", "value": -2, "start": 1.5},
        {"name": "sc.st1", "kind": "stuck", "field": "valid", "value": False, "start": 3},
    )
    m, _ = deliver(fi, "sc.st1", st(), tick=9)  # t = 0.9 s: nothing active
    assert m == st() and events(fi, 9) == []
    m, _ = deliver(fi, "sc.st1", st(), tick=12)
    assert (m.sigma_bn.x, m.sigma_bn.y, m.sigma_bn.z) == (0.6, 0.2, 0.3)
    [ev] = events(fi, 12)
    assert (ev.fault, ev.kind, ev.field, list(ev.original), list(ev.value)) == (
        0,
        "bias",
        "sigma_bn.x",
        [0.1],
        [0.6],
    )
    m, _ = deliver(fi, "sc.st1", st(), tick=15)
    assert (m.sigma_bn.x, m.sigma_bn.y) == (0.6, -0.4) and len(events(fi, 15)) == 2
    m, _ = deliver(fi, "sc.st1", st(), tick=25)  # bias over, scale goes on
    assert (m.sigma_bn.x, m.sigma_bn.y, m.valid) == (0.1, -0.4, True)
    m, _ = deliver(fi, "sc.st1", st(), tick=30)
    assert m.valid is False and m.sigma_bn.y == -0.4
    m2, _ = deliver(fi, "sc.st2", st(), tick=30)  # another name: untouched
    assert m2 == st()


def test_stuck_without_value_holds_the_first_value_of_its_window():
    fi = injector({"name": "vp.rw_voltage", "kind": "stuck", "field": "voltage_v", "start": 1})
    for k, v in ((9, [1.0, 2.0]), (10, [3.0, 4.0]), (11, [5.0, 6.0])):
        m, _ = deliver(fi, "vp.rw_voltage", sim.WheelVoltageCommand(voltage_v=v), tick=k)
    assert list(m.voltage_v) == [3.0, 4.0]  # the value at t = 1 s, for every element


def test_noise_is_seeded_per_fault_and_integer_fields_are_rounded():
    def run(seed):
        fi = injector(
            {"name": "sc.st1", "kind": "noise", "field": "sigma_bn.z", "std": 0.01},
            {"name": "sc.st1", "kind": "noise", "field": "time_tag_ns", "std": 1000},
            seed=seed,
        )
        return [deliver(fi, "sc.st1", st(), tick=k)[0] for k in range(20)]

    a, b, c = run(1), run(1), run(2)
    assert a == b and a != c
    zs = [m.sigma_bn.z - 0.3 for m in a]
    assert len(set(zs)) == 20 and max(map(abs, zs)) < 0.05
    assert all(isinstance(m.time_tag_ns, int) for m in a) and {m.time_tag_ns for m in a} != {5}


def test_wheel_failed_on_the_voltage_command():
    fi = injector({"name": "vp.rw_voltage", "kind": "stuck", "field": "voltage_v[2]", "value": 0})
    m, _ = deliver(fi, "vp.rw_voltage", sim.WheelVoltageCommand(voltage_v=[1, 2, 3, 4]), tick=1)
    assert list(m.voltage_v) == [1, 2, 0, 4]


# --- dropout and packets ------------------------------------------------------------------


def test_dropout_sends_the_publishers_counts_once_everything_is_known():
    fi = injector({"name": "sc.st1", "kind": "dropout"})
    names = ["sc.st1", "sc.st2"]
    exp, got = {}, {}
    env1, fr1 = envelope("sc.st1", st(), tick=3, seq=0)
    exp["sc.st1"], got["sc.st1"] = 1, 1
    rec, fwd = fi.on_envelope(env1, fr1, exp, got, names)
    assert rec == [] and fwd == []  # not delivered, and sc.st2 is not known yet
    assert "sc" in fi.watch
    env2, fr2 = envelope("sc.st2", st(), tick=3, seq=1)
    exp["sc.st2"], got["sc.st2"] = 1, 1
    rec, fwd = fi.on_envelope(env2, fr2, exp, got, names)
    assert rec == [(1, fr2[1])] and fwd[0] == (fr2, True)
    topic, body = fwd[1][0]
    assert topic == wire.eot_topic("sc") and fwd[1][1] is False  # not to listeners
    eot = data_pb2.EndOfTick.FromString(body)
    assert [(c.name, c.count) for c in eot.counts] == [("sc.st1", 0), ("sc.st2", 1)]
    assert "sc" not in fi.watch
    [ev] = events(fi, 3)
    assert ev.kind == "dropout" and ev.original_bytes == st().SerializeToString(deterministic=True)


def tc_packets(*names):
    ds = load_datasheet()
    return sim.CcsdsPackets(
        time_tag_ns=1, packet=[ds.encode_command(n, i) for i, n in enumerate(names)]
    )


def flip(p: bytes, *bits: int) -> bytes:
    q = bytearray(p)
    for b in bits:
        q[b // 8] ^= 0x80 >> (b % 8)
    return bytes(q)


@pytest.mark.parametrize(
    "spec, expect, hits",
    [
        ({"kind": "bitflip", "bits": [0, 60]}, lambda p: [flip(p[0], 0, 60), flip(p[1], 0, 60)], 2),
        ({"kind": "bitflip", "bits": [60], "packets": [1]}, lambda p: [p[0], flip(p[1], 60)], 1),
        ({"kind": "truncate", "bytes": 2, "count": 1}, lambda p: [p[0][:-2], p[1]], 1),
        ({"kind": "drop", "packets": [0]}, lambda p: [p[1]], 1),
        ({"kind": "duplicate", "copies": 2, "packets": [1]}, lambda p: [p[0], p[1], p[1], p[1]], 1),
        ({"kind": "drop", "apid": 0x1A1}, lambda p: p, 0),  # not the telecommand APID
    ],
)
def test_packet_faults(spec, expect, hits):
    fi = injector({"name": "tc.uplink", **spec})
    msg = tc_packets("NOOP", "RESET_COUNTERS")
    sent = [bytes(p) for p in msg.packet]
    m, _ = deliver(fi, "tc.uplink", msg, tick=4)
    assert [bytes(p) for p in m.packet] == expect(sent)
    evs = events(fi, 4)
    assert len(evs) == hits and all(e.original_bytes == sent[e.packet] for e in evs)
    assert fi.list()[0]["applied"] == hits


def test_seeded_bit_flips_repeat_and_differ_by_seed():
    def flips(seed):
        fi = injector({"name": "tc.uplink", "kind": "bitflip", "flips": 3}, seed=seed)
        return [
            bytes(deliver(fi, "tc.uplink", tc_packets("NOOP"), tick=k)[0].packet[0])
            for k in range(5)
        ]

    good = bytes(tc_packets("NOOP").packet[0])
    a = flips(1)
    assert a == flips(1) and a != flips(2)
    for p in a:
        assert sum(bin(x ^ y).count("1") for x, y in zip(p, good, strict=True)) == 3


def test_delay_moves_packets_into_a_later_tick_even_one_without_message():
    fi = injector({"name": "tc.uplink", "kind": "delay", "ticks": 2, "count": 1})
    m, _ = deliver(fi, "tc.uplink", tc_packets("NOOP"), tick=5)
    assert list(m.packet) == []  # the message goes out empty
    [ev] = events(fi, 5)
    assert ev.detail == "delayed to tick 7"
    assert fi.clear() == 1  # removing the fault does not lose the packet under way
    assert fi.armed and "tc" in fi.eot_publishers
    # tick 7: the script sends nothing; its EndOfTick says tc.uplink 0
    eot = data_pb2.EndOfTick(publisher="tc", tick=7)
    eot.counts.add(name="tc.uplink", count=0)
    frames = [wire.eot_topic("tc"), eot.SerializeToString()]
    rec, fwd = fi.on_eot(eot, frames, {"tc.uplink": 0}, ["tc.uplink"])
    [(seq, body)] = rec
    env = data_pb2.DataEnvelope.FromString(body)
    assert (env.name, env.publisher, env.tick, env.seq, env.count) == (
        "tc.uplink",
        "tc",
        7,
        F.SYNTH_SEQ,
        1,
    )
    assert list(sim.CcsdsPackets.FromString(env.payload).packet) == list(tc_packets("NOOP").packet)
    assert fwd[0] == ([wire.data_topic("tc.uplink"), body], True)
    new_eot = data_pb2.EndOfTick.FromString(fwd[1][0][1])
    assert [(c.name, c.count) for c in new_eot.counts] == [("tc.uplink", 1)]
    [ev] = events(fi, 7)
    assert ev.detail == "delivered from tick 5"
    # the next tick's marker goes through unchanged
    eot.tick = 8
    rec, fwd = fi.on_eot(eot, [b"t", b"b"], {"tc.uplink": 0}, ["tc.uplink"])
    assert rec == [] and fwd == [([b"t", b"b"], False)]


def test_live_add_list_remove():
    fi = injector()
    fi.tick = 10
    fid = fi.add({"name": "sc.st1", "kind": "dropout"})
    [row] = fi.list()
    assert row["id"] == fid and row["source"] == "live" and row["spec"]["start"] == 1.2
    with pytest.raises(F.FaultSpecError, match=r"live fault 1\.field: .*has no field"):
        fi.add({"name": "sc.st1", "kind": "bias", "field": "nope", "value": 1})
    assert [r["id"] for r in fi.list()] == [fid]
    assert "sc.st1" in fi.names
    assert fi.remove(fid) and not fi.remove(fid)
    assert fi.names == set() and fi.list() == []
    fi.tick = 123_456_787  # a start computed in float seconds still lands on its tick
    fid = fi.add({"name": "sc.st1", "kind": "dropout"})
    assert fi.faults[fid].start_ns == 123_456_789 * DT
    fi.add({"name": "sc.st2", "kind": "dropout"})
    assert fi.clear() == 2 and fi.names == set()


# --- real runs ------------------------------------------------------------------------------

WINDOWS = {  # fault id -> [start, stop) in ticks (dt = 0.1 s)
    0: (5, 10),
    1: (10, 15),
    2: (15, 20),
    3: (20, 25),
    4: (30, 35),
    5: (5, 40),
    6: (10, 20),
    7: (5, 6),
    8: (10, 11),
    9: (15, 16),
    10: (20, 21),
    11: (25, 26),
}
FAULTS = """
[[faults]]
name = "a.x"
kind = "bias"
field = "position_m"
value = 0.25
start = 0.5
stop = 1.0
[[faults]]
name = "a.x"
kind = "scale"
field = "position_m"
value = 2
start = 1.0
stop = 1.5
[[faults]]
name = "a.x"
kind = "noise"
field = "velocity_m_s"
std = 0.1
start = 1.5
stop = 2.0
[[faults]]
name = "a.x"
kind = "stuck"
field = "position_m"
start = 2.0
stop = 2.5
[[faults]]
name = "a.x"
kind = "dropout"
start = 3.0
stop = 3.5
[[faults]]
name = "vp.rw_voltage"
kind = "stuck"
field = "voltage_v[2]"
value = 0
start = 0.5
[[faults]]
name = "vp.rw_voltage"
kind = "stuck"
field = "voltage_v[1]"
start = 1.0
stop = 2.0
[[faults]]
name = "tc.uplink"
kind = "bitflip"
bits = [60]
start = 0.5
stop = 0.6
[[faults]]
name = "tc.uplink"
kind = "truncate"
bytes = 2
start = 1.0
stop = 1.1
[[faults]]
name = "tc.uplink"
kind = "drop"
start = 1.5
stop = 1.6
[[faults]]
name = "tc.uplink"
kind = "duplicate"
start = 2.0
stop = 2.1
[[faults]]
name = "tc.uplink"
kind = "delay"
ticks = 3
start = 2.5
stop = 2.6
"""


def scenario_text(report, faults: bool) -> str:
    return f"""
name = "faults"
dt = 0.1
duration = 4.0
seed = 11
[controller]
port = 0
[[nodes]]
name = "a"
router = "routers_for_tests:Reporter"
env = {{ PYTHONPATH = "{TESTS}" }}
[[nodes]]
name = "vp"
type = "voltage_profile"
config = {{ timing = "direct", steps = [{{ at_s = 0, voltage_v = [1.0, 2.0, 3.0, 4.0] }}], sines = [{{ amplitude_v = [0.5, 0.5, 0.5, 0.5], period_s = 1.0 }}] }}
[[nodes]]
name = "tc"
type = "tc_script"
config = {{ commands = [{{ at_s = 0.5, command = "NOOP" }}, {{ at_s = 1.0, command = "NOOP" }}, {{ at_s = 1.5, command = "NOOP" }}, {{ at_s = 2.0, command = "NOOP" }}, {{ at_s = 2.5, command = "NOOP" }}, {{ at_s = 3.5, command = "NOOP" }}] }}
[[nodes]]
name = "sink"
router = "fault_routers:Sink"
env = {{ PYTHONPATH = "{TESTS}" }}
config = {{ report = "{report}", subscribe = {{ "a.x" = "{MASS}", "vp.rw_voltage" = "{VOLTS}", "tc.uplink" = "{F.CCSDS_TYPE}" }} }}
""" + (FAULTS if faults else "")


def run_scenario(tmp_path, name, faults=True):
    report = tmp_path / f"{name}.json"
    p = tmp_path / f"{name}.toml"
    p.write_text(scenario_text(report, faults))
    summary = runner.run(scenario.load(p), tmp_path / name, quiet=True)
    assert summary["status"] == "completed", summary["error"]
    return tmp_path / name, summary, json.loads(report.read_text())


def by_tick(run_dir):
    """(tick, name) -> [decoded payloads], and the fault events by fault id."""
    out, evs = {}, {}
    types = {
        "a.x": oscillator_pb2.MassState,
        "vp.rw_voltage": sim.WheelVoltageCommand,
        "tc.uplink": sim.CcsdsPackets,
    }
    for env in recording.iter_envelopes(run_dir / "recording.blr"):
        if env.name == F.RECORD_NAME:
            for ev in faults_pb2.FaultRecord.FromString(env.payload).events:
                evs.setdefault(ev.fault, []).append((env.tick, ev))
            continue
        out.setdefault((env.tick, env.name), []).append(types[env.name].FromString(env.payload))
    return out, evs


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    return (
        run_scenario(tmp, "clean", faults=False),
        run_scenario(tmp, "faulty"),
        run_scenario(tmp, "again"),
    )


def test_each_fault_changes_exactly_what_it_says(runs):
    (clean_dir, _, _), (dirty_dir, summary, _), _ = runs
    clean, _ = by_tick(clean_dir)
    dirty, evs = by_tick(dirty_dir)
    w = {k: range(*v) for k, v in WINDOWS.items()}
    for k in range(40):
        c, d = clean[(k, "a.x")][0], dirty.get((k, "a.x"))
        if k in w[4]:
            assert d is None, k  # dropout: not delivered, the run still completed
            continue
        (d,) = d
        pos, vel = c.position_m, c.velocity_m_s
        if k in w[0]:
            pos += 0.25
        if k in w[1]:
            pos *= 2
        if k in w[3]:
            pos = 20.0  # stuck at the value of its first message (tick 20)
        assert d.position_m == pos, k
        if k in w[2]:
            assert d.velocity_m_s != vel and abs(d.velocity_m_s - vel) < 0.6, k
        else:
            assert d.velocity_m_s == vel, k
        cv, dv = (
            list(clean[(k, "vp.rw_voltage")][0].voltage_v),
            list(dirty[(k, "vp.rw_voltage")][0].voltage_v),
        )
        exp = list(cv)
        if k in w[5]:
            exp[2] = 0.0  # wheel 3 failed
        if k in w[6]:
            exp[1] = clean[(10, "vp.rw_voltage")][0].voltage_v[1]  # wheel 2's command stuck
        assert dv == exp, k
    assert summary["ticks"] == 40
    counts = {f["id"]: f["applied"] for f in summary["faults"]}
    assert counts == {0: 5, 1: 5, 2: 5, 3: 5, 4: 5, 5: 35, 6: 10, 7: 1, 8: 1, 9: 1, 10: 1, 11: 1}
    for fid, (a, b) in WINDOWS.items():
        ticks = sorted({t for t, _ in evs[fid]})
        if fid == 11:
            assert ticks == [25, 28]  # taken in tick 25, delivered in tick 28
        else:
            assert ticks == list(range(a, b)), fid


def test_packet_faults_on_the_uplink(runs):
    (clean_dir, _, _), (dirty_dir, _, _), _ = runs
    clean, _ = by_tick(clean_dir)
    dirty, evs = by_tick(dirty_dir)

    def packets(d, k):
        return [bytes(p) for m in d.get((k, "tc.uplink"), []) for p in m.packet]

    sent = {k: packets(clean, k) for k in (5, 10, 15, 20, 25, 35)}
    assert all(len(v) == 1 for v in sent.values())
    p5 = sent[5][0]
    assert packets(dirty, 5) == [p5[:7] + bytes([p5[7] ^ 0x08]) + p5[8:]]  # checksum bit
    assert packets(dirty, 10) == [sent[10][0][:-2]]
    assert packets(dirty, 15) == []  # dropped: the message came, empty
    assert (15, "tc.uplink") in dirty
    assert packets(dirty, 20) == [sent[20][0]] * 2
    assert packets(dirty, 25) == [] and packets(dirty, 28) == sent[25]
    assert (28, "tc.uplink") not in clean  # the controller made that envelope
    assert packets(dirty, 35) == sent[35]
    for k in set(range(40)) - {5, 10, 15, 20, 25, 28}:
        assert packets(dirty, k) == packets(clean, k), k
    [(t, ev)] = evs[7]
    assert (t, ev.kind, ev.packet, ev.original_bytes, ev.detail) == (
        5,
        "bitflip",
        0,
        p5,
        "bits 60 (0 = MSB of byte 0)",
    )


def test_the_recording_holds_what_the_subscriber_received(runs):
    _, (dirty_dir, _, got), _ = runs
    rec = [
        [env.tick, env.name, env.publisher, env.payload.hex()]
        for env in recording.iter_envelopes(dirty_dir / "recording.blr")
        if env.name != F.RECORD_NAME
    ]
    assert sorted(map(tuple, got)) == sorted(map(tuple, rec))
    df = recording.load(dirty_dir)[F.RECORD_NAME]  # the fault records decode from schema.binpb
    assert set(df["publisher"]) == {"controller"} and len(df) > 0


def test_same_scenario_same_bytes(runs):
    _, (dirty_dir, _, _), (again_dir, _, _) = runs
    a = (dirty_dir / "recording.blr").read_bytes()
    assert a == (again_dir / "recording.blr").read_bytes()
    assert math.isfinite(len(a))


def test_a_field_the_type_does_not_have_fails_the_run_naming_it(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(
        scenario_text(tmp_path / "r.json", False).replace("duration = 4.0", "duration = 0.5")
        + '[[faults]]\nname = "a.x"\nkind = "bias"\nfield = "position"\nvalue = 1\n'
    )
    summary = runner.run(scenario.load(p), tmp_path / "run", quiet=True)
    assert summary["status"] == "failed"
    assert (
        f"{p}: faults[0].field: blacklion.examples.v1.MassState has no field 'position'"
        in summary["error"]
    )
    assert summary["ticks"] == 0


def test_live_fault_through_blacklion_ctl(tmp_path):
    """A fault added while the run is halted (blacklion ctl's API) changes the ticks after it."""
    import os
    import subprocess
    import sys
    import time

    from blacklion.controller.ctl import Client

    p = tmp_path / "live.toml"
    p.write_text(
        f"""name = "live"
dt = 0.01
ticks = 40
[controller]
port = 0
[[breakpoints]]
at = 0.2
[[nodes]]
name = "a"
router = "routers_for_tests:Counter"
env = {{ PYTHONPATH = "{TESTS}" }}
[[nodes]]
name = "b"
router = "routers_for_tests:Reporter"
config = {{ subscribe = ["a.x"] }}
env = {{ PYTHONPATH = "{TESTS}" }}
"""
    )
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "blacklion", "run", str(p), "--out", str(out), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(TESTS)},
    )
    try:
        deadline = time.monotonic() + 60
        while not (out / "endpoints.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "no endpoints.json"
            time.sleep(0.01)
        c = Client(out, timeout_s=10.0)
        assert c.wait_halted()["tick"] == 20
        bad = c("fault_add", spec={"name": "a.x", "kind": "bias", "field": "pos", "value": 1})
        assert (
            not bad["ok"]
            and "live fault 0.field: blacklion.examples.v1.MassState has no field 'pos'"
            in bad["error"]
        )
        spec = {"name": "a.x", "kind": "bias", "field": "position_m", "value": 100.0, "stop": 0.3}
        r = c("fault_add", spec=spec)
        assert r["ok"] and r["id"] == 0
        [row] = c("fault_list")["faults"]
        assert row["source"] == "live" and row["spec"]["start"] == pytest.approx(0.21)
        assert c("resume")["ok"]
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err.decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    xs = {
        env.tick: oscillator_pb2.MassState.FromString(env.payload).position_m
        for env in recording.iter_envelopes(out / "recording.blr")
        if env.name == "a.x"
    }
    assert xs == {k: k + (100.0 if 21 <= k < 30 else 0.0) for k in range(40)}
    s = json.loads((out / "summary.json").read_text())
    assert [(f["id"], f["source"], f["applied"]) for f in s["faults"]] == [(0, "live", 9)]


def test_telemetry_packets_chosen_by_apid():
    ds = load_datasheet()
    hk = ds.encode_telemetry("ADCS_HK", 3, mode=1, att_lock=1)
    tc = ds.encode_command("NOOP", 0)
    fi = injector({"name": "tc.uplink", "kind": "truncate", "bytes": 4, "apid": 0x0A0})
    m, _ = deliver(fi, "tc.uplink", sim.CcsdsPackets(packet=[tc, hk, tc]), tick=2)
    assert [bytes(p) for p in m.packet] == [tc, hk[:-4], tc]
    with pytest.raises(Exception, match="truncated"):
        ds.decode_packets(bytes(m.packet[1]))  # what a ground decoder now sees
