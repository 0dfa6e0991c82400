"""Command and telemetry checks (src/blacklion/checks.py, docs/checks.md): the TOML form and
its errors, the evaluation on hand-made envelopes, real runs whose failing check makes
`blacklion run` exit 3 with summary.json saying which, and the pytest plugin running a
scenario as test cases (pytester, in a subprocess: the plugin comes from the entry point)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import TESTS
from google.protobuf import descriptor_pb2

from blacklion import checks, scenario
from blacklion.examples.v1 import oscillator_pb2
from blacklion.fsw.datasheet import load as load_datasheet
from blacklion.sim.v1 import spacecraft_pb2 as sim
from blacklion.v1 import data_pb2

pytest_plugins = ["pytester"]

BASE = 'dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\ntype = "null"\n'


@pytest.mark.parametrize(
    "table, field, text",
    [
        ('expect = "{a.x:position_m} < 1"', "checks[0].name", "is required"),
        ('name = "c"', "checks[0].expect", "exactly one"),
        ('name = "c"\nexpect = "position_m < 1"', "checks[0].expect", "refers to no value"),
        ('name = "c"\nexpect = "{a.x:position_m} <"', "checks[0].expect", "not an expression"),
        ('name = "c"\nexpect = "{a.x:p} < x"', "checks[0].expect", "unknown name 'x'"),
        ('name = "c"\nexpect = "__import__(1)"', "checks[0].expect", "refers to no value"),
        ('name = "c"\nexpect = "{a.x:p}.real < 1"', "checks[0].expect", "Attribute is not allowed"),
        (
            'name = "c"\nexpect = "{sbc.tm:ADCS_HK.lock} == 1"',
            "checks[0].expect",
            "no field 'lock'",
        ),
        ('name = "c"\nexpect = "{sbc.tm:ADCS_HK.sigma_est} == 1"', "checks[0].expect", "index"),
        ('name = "c"\nexpect = "{a.x:p} < 1"\nmode = "often"', "checks[0].mode", "one of"),
        (
            'name = "c"\nexpect = "{a.x:p} < 1"\nafter = "command:LAUNCH"',
            "checks[0].after",
            "unknown command",
        ),
        (
            'name = "c"\nexpect = "{a.x:p} < 1"\nafter = "command:SET_MODE(mode=FAST)"',
            "checks[0].after",
            "bad value 'FAST'",
        ),
        ('name = "c"\nexpect = "{a.x:p} < 1"\nafter = "t=5"', "checks[0].after", "command:NAME"),
        (
            'name = "c"\nexpect = "{a.x:p} < 1"\nfrom = 5\nuntil = 2',
            "checks[0].until",
            "after from",
        ),
        ('name = "c"\nexpect = "{a.x:p} < 1"\nwithin = -1', "checks[0].within", "from 0 to"),
        ('name = "c"\nexpect = "{a.x:p} < 1"\nevery = 1', "checks[0].every", "unknown key"),
        ('name = "c"\ncallback = "nowhere_at_all:f"', "checks[0].callback", "cannot load"),
        (
            'name = "c"\ncallback = "fault_routers:no_uplink"\nmode = "always"',
            "checks[0].mode",
            "not for a callback",
        ),
    ],
)
def test_bad_checks_name_file_and_field(write_scenario, table, field, text):
    p = write_scenario(BASE + "[[checks]]\n" + table + "\n")
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.load(p)
    assert str(e.value).startswith(f"{p}: {field}: "), str(e.value)
    assert text in str(e.value)


def test_duplicate_check_names(write_scenario):
    c = '[[checks]]\nname = "c"\nexpect = "{a.x:p} < 1"\n'
    with pytest.raises(scenario.ScenarioError, match=r"checks\[1\]\.name: duplicate"):
        scenario.load(write_scenario(BASE + c + c))


# --- evaluation on hand-made envelopes ----------------------------------------------------


def schema() -> bytes:
    fds = descriptor_pb2.FileDescriptorSet()
    for mod in (oscillator_pb2, sim):
        mod.DESCRIPTOR.CopyToProto(fds.file.add())
    return fds.SerializeToString()


def env(name, msg, tick):
    typ = msg.DESCRIPTOR.full_name
    return data_pb2.DataEnvelope(
        name=name,
        publisher=name.split(".")[0],
        tick=tick,
        sim_time_ns=tick * 100_000_000,
        type=typ,
        payload=msg.SerializeToString(),
        count=1,
    )


def checker(*tables):
    specs = [checks.parse_check({"name": f"c{i}", **t}, TESTS) for i, t in enumerate(tables)]
    c = checks.Checker(specs)
    c.use_schema(schema())
    return c


def hk(tick, **values):
    ds = load_datasheet()
    return env("sbc.tm", sim.CcsdsPackets(packet=[ds.encode_telemetry("ADCS_HK", **values)]), tick)


def test_always_eventually_never_and_windows():
    c = checker(
        {"expect": "{a.x:position_m} < 5"},
        {"expect": "{a.x:position_m} >= 3", "mode": "eventually", "within": 0.35},
        {"expect": "{a.x:position_m} >= 3", "mode": "eventually", "within": 0.25},
        {"expect": "{a.x:position_m} > 100", "mode": "never"},
        {"expect": "{a.x:position_m} < 2", "until": 0.2},
        {"expect": "{a.x:position_m} == 7", "from": 0.7, "until": 0.8},
        {"expect": "abs({a.x:position_m} - {a.x:velocity_m_s}) < 1e-9", "from": 2},
    )
    for k in range(10):
        c.feed_envelope(env("a.x", oscillator_pb2.MassState(position_m=k, velocity_m_s=k), k))
    r = {x["name"]: x for x in c.finish()}
    assert r["c0"]["status"] == "failed" and r["c0"]["t_s"] == 0.5
    assert "position_m = 5.0" in r["c0"]["detail"]
    assert r["c1"]["status"] == "passed" and r["c1"]["t_s"] == 0.3
    assert (
        r["c2"]["status"] == "failed" and "never true from t = 0 s to 0.25 s" in r["c2"]["detail"]
    )
    assert r["c3"]["status"] == "passed"
    assert r["c4"]["status"] == "passed" and "held for 2 samples" in r["c4"]["detail"]
    assert r["c5"]["status"] == "passed"
    assert r["c6"]["status"] == "failed" and "no data" in r["c6"]["detail"]


def test_telemetry_fields_and_after_a_telecommand():
    ds = load_datasheet()
    c = checker(
        {
            "expect": "{sbc.tm:ADCS_HK.att_lock} == 1",
            "mode": "eventually",
            "after": "command:SET_MODE(mode=MONITOR)",
            "within": 0.5,
        },
        {"expect": "{sbc.tm:ADCS_HK.cmd_reject} == 0"},
        {"expect": "degrees({sbc.tm:ADCS_HK.sigma_est[2]}) < 90", "mode": "eventually"},
        {
            "expect": "{sbc.tm:ADCS_HK.mode} == 2",
            "mode": "eventually",
            "after": "command:SET_MODE(mode=SUN_POINT)",
        },
    )
    bad = bytearray(ds.encode_command("SET_MODE", 0, mode="MONITOR"))
    bad[7] ^= 1  # a corrupted MONITOR: not the command
    c.feed_envelope(env("tc.uplink", sim.CcsdsPackets(packet=[bytes(bad)]), 1))
    c.feed_envelope(hk(2, att_lock=1))  # before the good command: does not count
    c.feed_envelope(
        env(
            "tc.uplink",
            sim.CcsdsPackets(packet=[ds.encode_command("SET_MODE", 1, mode="MONITOR")]),
            3,
        )
    )
    for k in range(4, 8):
        c.feed_envelope(
            hk(k, att_lock=int(k >= 6), cmd_reject=int(k == 7), sigma_est=[0.0, 0.0, 0.1])
        )
    r = {x["name"]: x for x in c.finish()}
    assert r["c0"]["status"] == "passed" and r["c0"]["t_s"] == 0.6
    assert "0.3 s after SET_MODE at 0.3 s" in r["c0"]["detail"]
    assert r["c1"]["status"] == "failed" and r["c1"]["t_s"] == 0.7
    assert r["c2"]["status"] == "passed"
    assert r["c3"]["status"] == "failed" and "never sent" in r["c3"]["detail"]


def test_refs_of_two_messages_and_a_packet_in_one_tick():
    """The messages of one tick arrive one by one at the same time: each is evaluated with the
    newest value of every other ref, and a window closes on the first data after its end."""
    c = checker(
        {"expect": "{a.x:position_m} <= {b.x:position_m} + {sbc.tm:ADCS_HK.cmd_accept}"},
        {"expect": "{a.x:position_m} < 10", "until": 0.2},
        {"expect": "{b.x:position_m} < 2", "until": 0.2},
    )

    def mass(name, x, k):
        return env(name, oscillator_pb2.MassState(position_m=x), k)

    c.feed_envelope(mass("a.x", 1.0, 0))  # b.x and the packet not seen yet: not evaluated
    c.feed_envelope(hk(0, cmd_accept=1))
    c.feed_envelope(mass("b.x", 0.0, 0))  # 1 <= 0 + 1
    c.feed_envelope(mass("b.x", 5.0, 1))  # out of the third window at tick 1: fails it
    c.feed_envelope(mass("a.x", 2.0, 1))  # 2 <= 5 + 1
    c.feed_envelope(mass("b.x", 1.0, 2))  # t = 0.2: the two windows end; 2 <= 1 + 1
    c.feed_envelope(hk(2, cmd_accept=0))  # the same tick: 2 > 1 + 0
    r = c.finish()
    assert r[0]["status"] == "failed" and r[0]["t_s"] == 0.2, r[0]
    assert (
        "sbc.tm:ADCS_HK.cmd_accept = 0" in r[0]["detail"]
        and "b.x:position_m = 1.0" in r[0]["detail"]
    )
    assert r[1]["status"] == "passed" and r[1]["detail"].startswith("held for 2 samples"), r[1]
    assert r[2]["status"] == "failed" and r[2]["t_s"] == 0.1, r[2]


def test_feed_of_a_ticks_bytes_decodes_what_checks_refer_to_and_decides_as_one_by_one():
    """The controller feeds each tick's serialized envelopes: the tick's first is decoded (its
    time), then only those in whose bytes a referred-to name occurs. A name given twice in one
    envelope (the last counts) is still found; undecodable bytes no check refers to are never
    decoded; the outcome is that of decoding every envelope."""
    ds = load_datasheet()
    tables = (
        {"expect": "{a.x:position_m} < 3"},
        {"expect": "{sbc.tm:ADCS_HK.cmd_reject} == 0", "until": 0.45},
        {"expect": "{sbc.tm:ADCS_HK.sigma_est[1]} > 0.5", "mode": "eventually"},
    )
    good = ds.encode_telemetry("ADCS_HK", cmd_reject=0, sigma_est=[0.0, 0.75, 0.0])
    ticks = []
    for k in range(6):
        other = env("other.x", oscillator_pb2.MassState(position_m=0), k)
        # "other.x" first, then "a.x": a parser keeps the last name, so this is an a.x
        twice = env("other.x", oscillator_pb2.MassState(), k).SerializeToString()
        twice += env("a.x", oscillator_pb2.MassState(position_m=k), k).SerializeToString()
        tm = [good] if k != 3 else [good[:-1], ds.encode_command("NOOP", 1) + good]
        ticks.append(
            [
                other.SerializeToString(),
                twice,
                hk(k, cmd_reject=int(k == 5), sigma_est=[0.0, 0.1 * k, 0.0]).SerializeToString(),
                env("sbc.tm", sim.CcsdsPackets(packet=tm), k).SerializeToString(),
            ]
        )
    one_by_one, by_tick = checker(*tables), checker(*tables)
    for k, envelopes in enumerate(ticks):
        for e in envelopes:
            one_by_one.feed_envelope(data_pb2.DataEnvelope.FromString(e))
        by_tick.feed(k, envelopes[:1] + [b"\xff not protobuf"] + envelopes[1:])
    expected, got = one_by_one.finish(), by_tick.finish()
    assert got == expected
    assert [r["status"] for r in got] == ["failed", "passed", "passed"], got
    assert got[0]["t_s"] == 0.3 and "a.x:position_m = 3.0" in got[0]["detail"], got[0]
    # ticks 0-4: five hk packets and four good ones (tick 3's are a truncated packet and an
    # element that starts with a telecommand: neither decodes)
    assert got[1]["detail"] == "held for 9 samples from t = 0 s to 0.45 s", got[1]
    assert got[2]["t_s"] == 0.0, got[2]  # the second packet of tick 0, sigma_est[1] = 0.75


def test_telemetry_fields_are_read_as_the_datasheet_decodes_them():
    """The live checks read a ref's field from the packet bytes (no decode of the whole
    packet): the same packets, values and rejections as ``decode_telemetry``."""
    ds = load_datasheet()
    hk_ = ds.encode_telemetry("ADCS_HK", 7, mode=2, sigma_est=[0.25, -0.5, 1.5], cmd_reject=3)
    elements = [
        hk_,
        hk_ + hk_,  # two in one element
        hk_[:-1],  # truncated: the element does not decode
        hk_ + hk_[:-3],  # the second truncated: nor does this one
        ds.encode_command("NOOP", 1),  # a telecommand: not telemetry
        hk_[:6],  # too short for a header
    ]
    msg = sim.CcsdsPackets(packet=elements)
    decoded = checks.decode_telemetry(msg)
    found = checks._telemetry_at(msg)
    assert [d["name"] for d in decoded] == [name for name, _, _ in found] == ["ADCS_HK"] * 3
    for path in ("mode", "sigma_est[0]", "sigma_est[1]", "sigma_est[2]", "cmd_reject"):
        ref = checks._ref("sbc.tm", f"ADCS_HK.{path}", "expect")
        get = checks._field_getter(ref)
        assert [get(data, at) for _, data, at in found] == [
            checks._value(d, ref.steps) for d in decoded
        ], path
    assert get(*found[0][1:]) == 3


def test_an_expression_that_raises_fails_its_check_only():
    c = checker({"expect": "1 / {a.x:position_m} < 10"}, {"expect": "{a.x:position_m} >= 0"})
    c.feed_envelope(env("a.x", oscillator_pb2.MassState(position_m=0.0), 0))
    c.feed_envelope(env("a.x", oscillator_pb2.MassState(position_m=1.0), 1))
    r = c.finish()
    assert r[0]["status"] == "failed" and "ZeroDivisionError" in r[0]["detail"]
    assert r[0]["t_s"] == 0.0 and r[1]["status"] == "passed"


def test_python_callbacks():
    c = checker(
        {"callback": "fault_routers:PositionBelow", "config": {"limit": 3}},
        {"callback": "fault_routers:no_uplink"},
    )
    for k in range(5):
        c.feed_envelope(env("a.x", oscillator_pb2.MassState(position_m=k), k))
    r = {x["name"]: x for x in c.finish()}
    assert r["c0"]["status"] == "failed" and r["c0"]["detail"] == "position_m = 3.0 at t = 0.3 s"
    assert r["c1"]["status"] == "passed"


# --- real runs ------------------------------------------------------------------------------


def scenario_text(*checks_toml: str) -> str:
    return f"""name = "checked"
dt = 0.1
duration = 2.0
[controller]
port = 0
[recording]
names = ["tc.uplink"]  # the checks' own values are published anyway; the uplink for `after`
[[nodes]]
name = "a"
router = "routers_for_tests:Reporter"
env = {{ PYTHONPATH = "{TESTS}" }}
[[nodes]]
name = "tc"
type = "tc_script"
config = {{ commands = [{{ at_s = 0.5, command = "NOOP" }}] }}
""" + "".join(checks_toml)


PASSING = [
    '[[checks]]\nname = "reaches 10 within 2 s"\nexpect = "{a.x:position_m} >= 10"\nmode = "eventually"\nwithin = 2\n',
    '[[checks]]\nname = "8 within 0.3 s of the NOOP"\nexpect = "{a.x:position_m} >= 8"\nmode = "eventually"\nafter = "command:NOOP"\nwithin = 0.3\n',
    '[[checks]]\nname = "never negative"\nexpect = "{a.x:position_m} < 0"\nmode = "never"\n',
    '[[checks]]\nname = "class callback"\ncallback = "fault_routers:PositionBelow"\nconfig = { limit = 100 }\n',
]
FAILING = [
    '[[checks]]\nname = "stays below 5"\nexpect = "{a.x:position_m} < 5"\n',
    '[[checks]]\nname = "no telecommand"\ncallback = "fault_routers:no_uplink"\n',
]


def blacklion(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(TESTS)}  # the callbacks' module
    return subprocess.run(
        [sys.executable, "-m", "blacklion", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
        env=env,
    )


def test_a_failing_check_makes_blacklion_run_exit_3(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(scenario_text(*PASSING, *FAILING))
    r = blacklion("run", str(p), "--out", str(tmp_path / "run"))
    assert r.returncode == 3, r.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["status"] == "completed" and s["checks_failed"] == 2
    st = {c["name"]: c for c in s["checks"]}
    assert {n for n, c in st.items() if not c["passed"]} == {"stays below 5", "no telecommand"}
    assert st["stays below 5"]["t_s"] == 0.5 and "position_m = 5.0" in st["stays below 5"]["detail"]
    assert st["8 within 0.3 s of the NOOP"]["t_s"] == 0.8
    assert "check FAILED: stays below 5" in r.stderr  # said live, while the run went on
    assert "checks: 4 passed, 2 failed" in r.stderr
    r = blacklion("inspect", str(tmp_path / "run"))
    assert "  checks: 4 passed, 2 failed" in r.stdout
    assert "    FAILED stays below 5: false at t = 0.5 s: a.x:position_m = 5.0" in r.stdout


def test_passing_checks_exit_0(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(scenario_text(*PASSING))
    r = blacklion("run", str(p), "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["checks_failed"] == 0 and all(c["status"] == "passed" for c in s["checks"])


def test_pytest_plugin_runs_a_scenario_as_tests(pytester):
    text = scenario_text(PASSING[0], PASSING[2], FAILING[0])
    pytester.makefile(".toml", checked=text)
    pytester.makefile(".toml", other='name = "no checks"\n')  # not collected
    r = pytester.runpytest_subprocess("--blacklion", "-v", "-p", "no:cacheprovider")
    r.assert_outcomes(passed=2, failed=1)
    r.stdout.fnmatch_lines(
        [
            "*checked.toml::reaches 10 within 2 s PASSED*",
            "*checked.toml::stays below 5 FAILED*",
            "*check 'stays below 5' failed: false at t = 0.5 s: a.x:position_m = 5.0*",
        ]
    )
    # without --blacklion, scenario files are not tests
    pytester.runpytest_subprocess("-p", "no:cacheprovider").assert_outcomes()


def test_pytest_plugin_reports_a_bad_scenario_and_the_fixture(pytester):
    pytester.makefile(".toml", bad=BASE + '[[checks]]\nname = "c"\nexpect = "{a.x:p} <"\n')
    good = pytester.makefile(".toml", good=scenario_text(PASSING[0]))
    bad = pytester.makefile(".toml", failing=scenario_text(FAILING[0]))
    pytester.makepyfile(
        test_fixture=f"""
import pytest

def test_good(blacklion_run):
    s = blacklion_run({str(good)!r})
    assert s["checks"][0]["passed"] and s["status"] == "completed"

def test_failing(blacklion_run):
    blacklion_run({str(bad)!r})

def test_failing_unchecked(blacklion_run):
    s = blacklion_run({str(bad)!r}, duration=0.8, check=False)
    assert s["checks_failed"] == 1 and s["ticks"] == 8
"""
    )
    r = pytester.runpytest_subprocess(
        "--blacklion",
        "--continue-on-collection-errors",
        "-p",
        "no:cacheprovider",
        "bad.toml",
        "test_fixture.py",
    )
    r.assert_outcomes(passed=2, failed=1, errors=1)
    r.stdout.fnmatch_lines(
        [
            "*bad.toml: checks[[]0[]].expect: '{a.x:p} <' is not an expression*",
            "*scenario checked: 1 check(s) failed:*",
            "*stays below 5: false at t = 0.5 s*",
        ]
    )
