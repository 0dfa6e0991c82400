"""Live control of a running controller: breakpoints, halt, step, resume, status (blacklion ctl).

Real runs: `blacklion run` in a subprocess (controller + node processes), driven over the ctl
channel; no sleeps to wait for anything: the ctl status is polled with a deadline.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import EXTERNAL, TESTS

from blacklion.controller.ctl import Client, CtlError
from blacklion.scenario import ScenarioError, from_dict

DT_NS = 10_000_000


def scenario(tmp_path, name, extra="", ticks=40, pace="max", transport="tcp", curve=False):
    text = f"""
name = "{name}"
dt = 0.01
ticks = {ticks}
pace = "{pace}"
seed = 3
[controller]
transport = "{transport}"
port = 0
{"[security]" + chr(10) + "curve = true" if curve else ""}
{extra}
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
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def start(path: Path, out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "blacklion", "run", str(path), "--out", str(out), "--quiet", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(TESTS)},
    )


def connect(proc: subprocess.Popen, out: Path, timeout_s: float = 30.0) -> Client:
    """A ctl client once the controller has written endpoints.json (polled, with a deadline)."""
    deadline = time.monotonic() + timeout_s
    while not (out / "endpoints.json").exists():
        if proc.poll() is not None:
            raise AssertionError(f"run ended early: {proc.communicate()[1].decode()[-2000:]}")
        assert time.monotonic() < deadline, "no endpoints.json"
        time.sleep(0.01)
    return Client(out, timeout_s=10.0)


def finish(proc: subprocess.Popen, timeout_s: float = 60.0) -> dict:
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    return {"rc": proc.returncode, "stderr": err.decode()}


def test_breakpoint_step_resume_and_recording_identical(tmp_path, procs):
    bp = scenario(tmp_path, "bp", extra="[[breakpoints]]\nat = 0.2\n")
    out = tmp_path / "bp-run"
    p = start(bp, out)
    procs.append(p)
    c = connect(p, out)
    st = c.wait_halted()
    assert st["halted"] and st["tick"] == 20 and st["ticks_done"] == 20
    assert st["sim_time_ns"] == 20 * DT_NS
    assert "breakpoint at t = 0.2 s" in st["reason"]
    assert set(st["nodes"].values()) == {"ready"}  # every node tocked; no Tick out
    r = c("step", n=3)
    assert r["ok"] and r["from_tick"] == 20 and r["to_tick"] == 23
    st = c.wait_halted()
    assert st["tick"] == 23 and st["ticks_done"] == 23 and "stepped to tick 23" in st["reason"]
    assert c("step")["ok"]  # default: one tick
    assert c.wait_halted()["tick"] == 24
    assert c("resume")["ok"]
    res = finish(p)
    assert res["rc"] == 0, res["stderr"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["ticks"] == 40
    log = "\n".join(summary["controller_log"])
    assert "halted at tick 20" in log and "halted at tick 23" in log and "resumed at tick 24" in log

    # the same scenario without the breakpoint, never halted: the same bytes
    plain = scenario(tmp_path, "plain")
    out2 = tmp_path / "plain-run"
    p2 = start(plain, out2)
    procs.append(p2)
    assert finish(p2)["rc"] == 0
    a, b = (out / "recording.blr").read_bytes(), (out2 / "recording.blr").read_bytes()
    assert len(a) > 1000 and a == b


def test_live_halt_paced_run_and_controls_refused_when_not_halted(tmp_path, procs):
    # paced (10x real time): 3 s of sim time takes 0.3 s; the halt comes in the middle
    path = scenario(tmp_path, "live", ticks=300, pace="10", transport="ipc")
    out = tmp_path / "live-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    c.wait(lambda st: st.get("phase") == "ticking" and st["tick"] > 0, 30, "ticking")
    assert c("resume") == {"ok": False, "error": "not halted"}
    assert "not halted" in c("step", n=2)["error"]
    assert "not halted" in c("peek", node="a", variable="x")["error"]
    r = c("halt")
    assert r["ok"]
    st = c.wait_halted()
    k = st["tick"]
    assert 0 < k < 300 and st["reason"] == "halted by blacklion ctl"
    assert c("halt")["note"] == "already halted"
    again = c("status")
    assert again["halted"] and again["tick"] == k  # halted stays halted
    assert c("step", n=0)["error"].startswith("step needs a whole number")
    assert c("step", n=2)["ok"]
    assert c.wait_halted()["tick"] == k + 2
    assert c("resume")["ok"]
    res = finish(p)
    assert res["rc"] == 0, res["stderr"]
    assert json.loads((out / "summary.json").read_text())["ticks"] == 300


def test_long_halt_keeps_every_node_alive(tmp_path, procs):
    """Halted for longer than the nodes' idle timeout (2 x 1 s + 5 s = 7 s here) and the
    heartbeat timeout (5 s): heartbeats keep both sides alive and the run completes."""
    path = scenario(tmp_path, "long", extra="[[breakpoints]]\nat = 0.05\n", ticks=10)
    text = path.read_text().replace(
        "port = 0", "port = 0\ntock_timeout = 1\nphase_timeout = 1\nfinish_timeout = 1"
    )
    cpp = TESTS.parent / "build" / "cpp" / "tests" / "blacklion-test-node"
    if cpp.exists():  # the C++ Delegate too
        text += f'[[nodes]]\nname = "c"\ncommand = ["{cpp}", "--role", "counter"]\n'
    path.write_text(text)
    out = tmp_path / "long-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    assert c.wait_halted()["tick"] == 5
    time.sleep(8.0)  # the halt itself is what is tested: longer than every idle timeout
    st = c("status")
    assert st["halted"] and set(st["nodes"].values()) == {"ready"}
    assert len(st["nodes"]) == (3 if cpp.exists() else 2)
    assert c("resume")["ok"]
    res = finish(p)
    assert res["rc"] == 0, res["stderr"]
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"


def test_condition_breakpoint_on_a_recorded_field(tmp_path, procs):
    # a.x is 0, 1, 2, ... (position_m); halts after the first tick with a.x >= 7: tick 7
    extra = '[[breakpoints]]\nmessage = "a.x"\nfield = "position_m"\nop = ">="\nvalue = 7\n'
    path = scenario(tmp_path, "cond", extra=extra, ticks=20, curve=True)
    out = tmp_path / "cond-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)  # over CURVE: the run made RUN_DIR/keys/ctl.key_secret for us
    assert c.curve is not None
    st = c.wait_halted()
    assert st["tick"] == 8, st  # tick 7's data met it: halted before Tick(8)
    assert "a.x.position_m >= 7" in st["reason"] and "in tick 7" in st["reason"]
    assert c("resume")["ok"]  # it stays true: no second halt (rising edge only)
    assert finish(p)["rc"] == 0
    # without the client key the ctl channel does not answer
    with pytest.raises(CtlError):
        Client(endpoint=c.endpoint, timeout_s=0.5)("status")


def test_bad_requests_get_clear_errors(tmp_path, procs):
    path = scenario(tmp_path, "bad", extra="[[breakpoints]]\nat = 0\n", ticks=5)
    out = tmp_path / "bad-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    st = c.wait_halted()
    assert st["tick"] == 0  # at = 0: before the first Tick
    assert "unknown command 'jump'" in c("jump")["error"]
    assert c("peek", node="zz", variable="x")["error"].startswith("unknown node 'zz'")
    import zmq

    from blacklion import security

    rogue = zmq.Context.instance().socket(zmq.REQ)  # without the run's ctl credential
    rogue.connect(c.endpoint)
    rogue.send(b'{"cmd": "resume"}')
    s = zmq.Context.instance().socket(zmq.REQ)
    security.ClientPlain(
        security.OPERATOR, security.read_token(out / security.CTL_TOKEN_FILE)
    ).apply(s)
    s.connect(c.endpoint)
    s.send(b"not json")
    assert s.poll(5000)
    assert json.loads(s.recv())["error"].startswith("bad request")
    s.close(linger=0)
    assert not rogue.poll(500) and c("status")["halted"]  # the rogue's resume never came
    rogue.close(linger=0)
    assert c("resume")["ok"]
    assert finish(p)["rc"] == 0


def test_cli_ctl(tmp_path, procs):
    path = scenario(tmp_path, "cli", extra="[[breakpoints]]\nat = 0.1\n", ticks=20)
    out = tmp_path / "cli-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    c.wait_halted()

    def ctl(*args):
        return subprocess.run(
            [sys.executable, "-m", "blacklion", "ctl", *args], capture_output=True, text=True
        )

    r = ctl(str(out), "status")
    assert r.returncode == 0 and r.stdout.startswith("HALTED  tick 10/20  t = 0.1 s"), r
    r = ctl(str(out), "step", "2")
    assert r.returncode == 0 and "tick 12/20" in r.stdout, r
    r = ctl("--endpoint", c.endpoint, "--token-file", str(out / "ctl.token"), "--json", "status")
    assert json.loads(r.stdout)["tick"] == 12
    r = ctl("--endpoint", c.endpoint, "--timeout", "1", "status")  # no credential: no answer
    assert r.returncode == 3, r
    r = ctl(str(out), "resume", "extra")
    assert r.returncode == 2 and "needs no arguments" in r.stderr
    r = ctl(str(out), "peek", "a", "nope")
    assert r.returncode == 1 and "no variable 'nope'" in r.stderr
    assert ctl(str(out), "resume").returncode == 0
    assert finish(p)["rc"] == 0
    r = ctl(str(tmp_path / "missing"), "status")
    assert r.returncode == 3 and "endpoints.json: not there" in r.stderr


@pytest.mark.parametrize(
    "table, field, text",
    [
        ({"at": -1}, "breakpoints[0].at", "must be >= 0"),
        ({"at": 1, "message": "a.x"}, "breakpoints[0]", "give either at"),
        ({"message": "a.x", "field": "position_m", "op": "~", "value": 1}, ".op", "one of"),
        ({"message": "a.x", "field": "1bad", "op": "<", "value": 1}, ".field", "field path"),
        ({"message": "a.x", "op": "<", "value": 1}, ".field", "is required"),
        ({"at": 1, "when": 2}, ".when", "unknown key"),
    ],
)
def test_breakpoint_config_errors_name_the_field(table, field, text):
    data = {"dt": 0.1, "ticks": 5, "breakpoints": [table], "nodes": [{"name": "n", "type": "null"}]}
    with pytest.raises(ScenarioError) as e:
        from_dict(data, "x.toml")
    assert field in str(e.value) and text in str(e.value)


def test_live_faults_through_ctl(tmp_path, procs):
    """blacklion ctl fault add|list|clear: the controller's fault injector, live (faults.md)."""
    report = tmp_path / "b.json"
    path = scenario(tmp_path, "faults", extra="[[breakpoints]]\nat = 0.1\n", ticks=25)
    path.write_text(
        path.read_text().replace(
            'config = { subscribe = ["a.x"] }',
            f'config = {{ subscribe = ["a.x"], report = "{report}" }}',
        )
    )
    out = tmp_path / "faults-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    assert c.wait_halted()["tick"] == 10
    spec = {"name": "a.x", "field": "position_m", "kind": "bias", "value": 1000.0}
    r = c("fault_add", spec={**spec, "start": 0.15, "stop": 0.18})
    assert r["ok"] and isinstance(r["id"], int)
    other = c("fault_add", spec={"name": "a.x", "kind": "dropout", "start": 0.2})["id"]
    assert "kind" in c("fault_add", spec={"name": "a.x", "kind": "melt"})["error"]
    listed = {f["id"]: f for f in c("fault_list")["faults"]}
    assert set(listed) == {r["id"], other} and listed[other]["source"] == "live"
    assert c("fault_clear", id=other) == {"ok": True, "cleared": 1}
    assert "no fault with id" in c("fault_clear", id=other)["error"]
    # the same through the command line
    cli = subprocess.run(
        [sys.executable, "-m", "blacklion", "ctl", str(out), "fault", "list"],
        capture_output=True,
        text=True,
    )
    assert cli.returncode == 0 and f'"id": {r["id"]}' in cli.stdout, cli
    assert c("resume")["ok"]
    assert finish(p)["rc"] == 0
    got = {tick: x for tick, name, pub, x in json.loads(report.read_text())["got"]}
    assert got[14] == 14.0 and got[15] == 1015.0 and got[17] == 1017.0 and got[18] == 18.0
    assert got[24] == 24.0  # the dropout was cleared before it started
    from blacklion import recording

    assert len(recording.load(out)["controller.faults"]) == 3  # ticks 15, 16, 17


def test_breakpoints_round_up_to_a_tick_and_fire_on_the_rising_edge():
    from google.protobuf import descriptor_pb2

    from blacklion.delegate import descriptor_set_for
    from blacklion.examples.v1.oscillator_pb2 import MassState
    from blacklion.protocol.breakpoints import Breakpoint, Breakpoints
    from blacklion.v1 import data_pb2

    b = Breakpoints([Breakpoint(at_ns=25_000_000)], 0, DT_NS)  # 25 ms, dt 10 ms: tick 3
    assert [k for k in range(6) if b.time_hit(k)] == [3]
    bp = Breakpoint(message="a.x", field="position_m", op=">", value=1.5)
    b = Breakpoints([bp], 0, DT_NS)
    b.set_schema(descriptor_pb2.FileDescriptorSet.FromString(descriptor_set_for([MassState])))

    def tick(*xs):
        return [
            data_pb2.DataEnvelope(
                name="a.x",
                type="blacklion.examples.v1.MassState",
                payload=MassState(position_m=x).SerializeToString(),
            ).SerializeToString()
            for x in xs
        ]

    seen = [b.on_tick(tick(*xs)) for xs in [(1,), (2,), (3,), (), (1,), (0, 2)]]
    # fires when it becomes true; a tick without the message changes nothing; any message
    # of the tick may make it true
    assert seen == [None, bp.describe(), None, None, None, bp.describe()]
    assert bp.describe() == "breakpoint a.x.position_m > 1.5"


def _bus(ticks=10, breakpoints=()):
    from blacklion.protocol import controller as cc
    from blacklion.protocol.pair import MemoryBus, MemoryNode

    plan = cc.RunPlan(
        nodes=[cc.NodePlan("a"), cc.NodePlan("b")],
        dt_ns=DT_NS,
        ticks=ticks,
        breakpoints=list(breakpoints),
    )
    nodes = [
        MemoryNode("a", provides={"a.x": "blacklion.examples.v1.MassState"}, early_publish=True),
        MemoryNode("b", wants=["a.x"]),
    ]
    return MemoryBus(plan, nodes)


def _drain(bus):
    while bus.done is None and bus.step():
        pass


def test_core_halt_before_the_first_tick_step_and_resume_in_memory():
    """The sans-I/O core: a halt asked for during set-up halts before Tick(0); step counts
    exact ticks; resume runs to the end with the same recording as a run never halted."""
    bus = _bus()
    bus._controller_actions()
    bus.register_all()
    core = bus.controller
    bus.step()  # registrations in
    assert core.phase != "ticking"
    r = core.ctl_halt(bus.now)
    assert r["ok"] and r["note"] == "halts before the first Tick"
    _drain(bus)
    st = core.ctl_status()
    assert st["halted"] and st["tick"] == 0 and st["phase"] == "ticking"
    assert core.ctl_step(3, bus.now)["to_tick"] == 3
    bus._controller_actions()
    _drain(bus)
    assert core.ctl_status()["tick"] == 3 and core.halted
    assert core.ctl_resume(bus.now)["ok"]
    bus._controller_actions()
    _drain(bus)
    assert bus.done is not None and bus.done.status == "completed"
    plain = _bus()
    plain.run()
    assert plain.recording() == bus.recording()
    assert core.ctl_halt(bus.now)["error"].startswith("the run is not ticking")


def test_the_ctl_key_cannot_be_a_node(tmp_path, procs):
    """With CURVE the run makes RUN_DIR/keys/ctl.key_secret for blacklion ctl; that key is an
    operator's: it drives the ctl channel, and the nodes' sockets do not admit it at all."""
    from blacklion import Router, security
    from blacklion.delegate import EXIT_CONTROLLER_LOST, Delegate

    path = scenario(tmp_path, "ctlkey", extra="[[breakpoints]]\nat = 0.05\n", ticks=10, curve=True)
    path.write_text(path.read_text() + '[[nodes]]\nname = "x"\n' + EXTERNAL + "required = false\n")
    out = tmp_path / "ctlkey-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    assert c.wait_halted()["tick"] == 5
    keys = out / "keys"
    curve = security.client_curve(str(keys / "controller.key"), str(keys / "ctl.key_secret"))
    d = Delegate(Router(), "x", json.loads((out / "endpoints.json").read_text())["control"],
                 curve=curve, connect_timeout_s=2)  # fmt: skip
    assert d.run() == EXIT_CONTROLLER_LOST  # refused in the CURVE handshake: no Welcome
    assert c("resume")["ok"]
    r = finish(p)
    assert r["rc"] == 0
    assert json.loads((out / "summary.json").read_text())["stats"]["auth_denied"] >= 1


def test_a_breakpoint_on_a_message_nobody_publishes_ends_the_run_before_the_first_tick():
    from blacklion.protocol.breakpoints import Breakpoint

    bus = _bus(breakpoints=[Breakpoint(message="zz.x", field="position_m", op=">", value=1.0)])
    bus.plan.source = "x.toml"
    done = bus.run()
    assert done.status == "failed" and not bus.recording()
    assert "bad breakpoint: x.toml: breakpoints[0].message: nobody publishes 'zz.x'" in done.error


@pytest.mark.parametrize(
    "field, text",
    [
        ("position_m", None),
        ("pos", "x.toml: breakpoints[0].field: blacklion.examples.v1.MassState has no field 'pos'"),
        ("position_m.x", "'position_m' is not a message: nothing after it"),
        ("position_m[1]", "'position_m' is not a repeated field (no [1])"),
    ],
)
def test_breakpoint_fields_are_checked_against_the_message_type(field, text):
    from google.protobuf import descriptor_pb2

    from blacklion.delegate import descriptor_set_for
    from blacklion.examples.v1.oscillator_pb2 import MassState
    from blacklion.protocol.breakpoints import Breakpoint, Breakpoints

    b = Breakpoints([Breakpoint(message="a.x", field=field, op=">", value=1.0)], 0, DT_NS)
    b.set_schema(descriptor_pb2.FileDescriptorSet.FromString(descriptor_set_for([MassState])))
    errors = b.check({"a.x": ("a", "blacklion.examples.v1.MassState")}, "x.toml")
    assert errors == [] if text is None else len(errors) == 1 and text in errors[0]
