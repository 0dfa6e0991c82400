"""The C++ Delegate (cpp/) against the Python side: shared test vectors, and real runs with C++
and Python nodes in one ring, over real sockets.

The C++ tree is built in build/cpp (``make cpp``; the fixture below runs the same incremental
CMake build, a no-op when it is up to date). The C++ test nodes are cpp/nodes/null_node.cpp
(``type = "null"``'s twin) and cpp/tests/test_node.cpp (twins of tests/routers_for_tests.py).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import EXTERNAL, ROOT, TESTS, build_cpp
from google.protobuf import descriptor_pool, json_format, message_factory

from blacklion import recording, runner, scenario
from blacklion.bench.v1 import null_pb2  # noqa: F401 - registers the type
from blacklion.examples.v1 import oscillator_pb2  # noqa: F401 - registers the type
from blacklion.protocol import machine, wire
from blacklion.protocol.node import NodeCore, NodeProtocolError
from blacklion.v1 import control_pb2, data_pb2

VECTORS = TESTS / "vectors"
BUILD = Path(os.environ.get("BLACKLION_CPP_BUILD", ROOT / "build" / "cpp"))
NULL_NODE = BUILD / "blacklion-null-node"
TEST_NODE = BUILD / "tests" / "blacklion-test-node"
GTEST = BUILD / "tests" / "blacklion_tests"
ENV = f'env = {{ PYTHONPATH = "{TESTS}" }}'
TRANSPORTS = ["tcp", "ipc", "unix"]


@pytest.fixture(scope="session")
def cpp():
    """The C++ build, configured and built (incrementally) if needed."""
    build_cpp()
    for exe in (NULL_NODE, TEST_NODE, GTEST, BUILD / "blacklion-handover-floor"):
        assert exe.is_file(), f"{exe} was not built"
    return BUILD


def _load(name):
    return json.loads((VECTORS / name).read_text())


def _class(type_name):
    return message_factory.GetMessageClass(
        descriptor_pool.Default().FindMessageTypeByName(type_name)
    )


# --- shared vectors: the Python side --------------------------------------------------------


def test_transition_vector_equals_the_python_table():
    doc = _load("transitions.json")
    rows = {
        (machine.State(r["state"]), machine.Role(r["sender"]), r["message"]): machine.State(
            r["next"]
        )
        for r in doc["transitions"]
    }
    assert len(rows) == len(doc["transitions"])
    assert rows == machine.TRANSITIONS, "run python tests/vectors/make_vectors.py"
    assert doc["states"] == [s.value for s in machine.State]


def test_message_vectors_serialize_identically_in_python():
    cases = _load("messages.json")["cases"]
    assert len(cases) >= 10
    for c in cases:
        cls = _class(c["type"])
        msg = json_format.ParseDict(c["json"], cls())
        assert msg.SerializeToString(deterministic=True).hex() == c["hex"], c["name"]
        assert cls.FromString(bytes.fromhex(c["hex"])) == msg, c["name"]


def _ticking(node, publish, subscribe, upstream, tick, t_ns, dt):
    n = NodeCore(node, "sync")
    n.register()
    enc = wire.encode_control
    n.receive_control(enc(welcome=control_pb2.Welcome(protocol_version=wire.PROTOCOL_VERSION)))
    n.receive_control(enc(initialize=control_pb2.Initialize(dt_ns=dt, ticks=tick + 5)))
    n.initialize_done()
    n.receive_control(enc(desired_names_request=control_pb2.DesiredNamesRequest()))
    n.desired_names(list(subscribe))
    n.receive_control(enc(match_request=control_pb2.MatchRequest()))
    n.match_reply({})
    rc = control_pb2.ReadyCheck(publish=publish, upstream=upstream)
    for name, pub in subscribe.items():
        rc.subscribe.add(name=name, publisher=pub)
    n.receive_control(enc(ready_check=rc))
    n.receive_data([wire.ready_topic(node), data_pb2.Probe(node=node).SerializeToString()])
    n.ready_done()
    n.receive_control(enc(tick=control_pb2.Tick(tick=tick, sim_time_ns=t_ns, dt_ns=dt)))
    return n


def test_publish_vectors_in_python():
    cases = _load("publish.json")["cases"]
    assert len(cases) >= 4
    for c in cases:
        core = _ticking(c["node"], c["publish"], {}, [], c["tick"], c["sim_time_ns"], c["dt_ns"])
        items = [(i["name"], i["type"], bytes.fromhex(i["payload_hex"])) for i in c["items"]]
        frames = core.publish_tick(items, c["publish_tick"])
        assert [[f[0].hex(), f[1].hex()] for f in frames] == c["frames"], c["name"]
        assert core.published == c["published"], c["name"]


def test_delivery_vectors_in_python():
    cases = _load("delivery.json")["cases"]
    assert len(cases) >= 5
    for c in cases:
        core = _ticking(c["node"], [], c["subscribe"], c["upstream"], c["tick"], 0, 100)
        k = c["tick"]
        for s in c["steps"]:
            where = f"{c['name']} / {s['desc']}"
            if s.get("next_tick"):
                core.tock()
                k += 1
                core.receive_control(
                    wire.encode_control(
                        tick=control_pb2.Tick(tick=k, sim_time_ns=k * 100, dt_ns=100)
                    )
                )
                continue
            assert core.receive_data([bytes.fromhex(x) for x in s["frame"]]) is None, where
            if "expect" not in s:
                continue
            if s["expect"] == "DATA_LOSS":
                with pytest.raises(NodeProtocolError) as e:
                    core.tick_data()
                assert e.value.code == control_pb2.ERROR_CODE_DATA_LOSS, where
                continue
            got = core.tick_data()
            if s["expect"] is None:
                assert got is None, where
            else:
                assert [[m.publisher, m.seq] for m in got] == s["expect"], where
        assert core.stats == c["stats"], c["name"]
        assert core.stale == c["stale_publishers"], c["name"]


def test_vector_files_are_what_make_vectors_writes():
    sys.path.insert(0, str(VECTORS))
    try:
        import make_vectors
    finally:
        sys.path.remove(str(VECTORS))
    for name, doc in make_vectors.build().items():
        assert (VECTORS / name).read_text() == make_vectors.dump(doc), (
            f"{name} is stale: run python tests/vectors/make_vectors.py"
        )


def test_cpp_checks_the_same_vectors(cpp):
    r = subprocess.run(
        [str(GTEST), "--gtest_filter=Vectors.*:Machine.TableEqualsTheSharedVector"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stdout[-4000:]
    assert "[  PASSED  ] 4 tests." in r.stdout


# --- real runs --------------------------------------------------------------------------------


def _inline(d):
    return "{ " + ", ".join(f"{k} = {json.dumps(v)}" for k, v in d.items()) + " }"


def cpp_node(name, role=None, kind=None, extra="", **config):
    cmd = [str(NULL_NODE)] if role is None else [str(TEST_NODE), "--role", role]
    lines = [f'[[nodes]]\nname = "{name}"\ncommand = {json.dumps(cmd)}']
    if kind:
        lines.append(f'kind = "{kind}"')
    if config:
        lines.append("config = " + _inline(config))
    return "\n".join(lines) + ("\n" + extra if extra else "") + "\n"


def py_node(name, router="routers_for_tests:Reporter", extra="", **config):
    lines = [f'[[nodes]]\nname = "{name}"\nrouter = "{router}"', ENV]
    if config:
        lines.append("config = " + _inline(config))
    return "\n".join(lines) + ("\n" + extra if extra else "") + "\n"


def null_node(name, **config):
    return f'[[nodes]]\nname = "{name}"\ntype = "null"\nconfig = {_inline(config)}\n'


def run(tmp_path, transport, nodes, name="run", dt=0.1, duration=1.0, top="", controller=""):
    text = (
        f"dt = {dt}\nduration = {duration}\nseed = 3\n{top}\n"
        f'[controller]\ntransport = "{transport}"\nport = 0\ntock_timeout = 5\n'
        f"register_timeout = 20\n{controller}\n" + "".join(nodes)
    )
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    summary = runner.run(scenario.load(p), tmp_path / name, quiet=True)
    return summary, tmp_path / name


def raw_records(run_dir):
    """Every recorded envelope's exact bytes, in file order (docs/protocol.md, "Recording")."""
    data = (run_dir / "recording.blr").read_bytes()
    assert data[:8] == recording.MAGIC
    pos, out = 8, []
    while pos < len(data):
        (n,) = struct.unpack_from("<I", data, pos)
        out.append(data[pos + 4 : pos + 4 + n])
        pos += 4 + n
    return out


def ring(tmp_path):
    """C++ and Python nodes of every kind in one run. pa and cr are the Python and C++
    Reporter: the same message every tick; c1 and p1 the C++ and Python null node."""
    r = {n: str(tmp_path / f"{n}.json") for n in ("pa", "cr", "ground", "viz")}
    return [
        py_node("pa", subscribe=["cr.x", "ground.cmd"], report=r["pa"]),
        cpp_node("cr", "reporter", subscribe=["pa.x", "ground.cmd"], report=r["cr"]),
        cpp_node(
            "ground",
            "ground",
            kind="async",
            subscribe=["pa.x"],
            at_s=[0.3, 0.7],
            report=r["ground"],
        ),
        cpp_node("viz", "viz", kind="listener", subscribe=["pa.x", "cr.x"], report=r["viz"]),
        cpp_node("c1", subscribe=["p1.out"]),
        null_node("p1", subscribe=["c1.out"]),
    ]


def _reports(tmp_path, *names):
    return {n: json.loads((tmp_path / f"{n}.json").read_text()) for n in names}


@pytest.fixture(scope="module", params=TRANSPORTS)
def mixed_run(request, cpp, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(f"mixed-{request.param}")
    summary, run_dir = run(tmp, request.param, ring(tmp))
    return summary, run_dir, _reports(tmp, "pa", "cr", "ground", "viz")


def test_mixed_ring_completes_with_every_kind_of_cpp_node(mixed_run):
    summary, run_dir, rep = mixed_run
    assert summary["status"] == "completed", summary["error"]
    assert summary["ticks"] == 10 and summary["sim_time_ns"] == 1_000_000_000
    nodes = summary["nodes"]
    assert all(n["exit_code"] == 0 for n in nodes.values()), nodes
    for n in ("cr", "ground", "viz", "c1"):
        assert nodes[n]["language"].startswith("c++17"), nodes[n]
    assert nodes["pa"]["language"].startswith("python")
    # every tick's message arrives in that tick, from the right publisher, with its value; the
    # async C++ application's commands go out in the same ticks on every run (lock-step)
    cmds = [[3, "ground.cmd", "ground", 0.0], [7, "ground.cmd", "ground", 1.0]]
    want_cr = sorted([[k, "pa.x", "pa", float(k)] for k in range(10)] + cmds)
    want_pa = sorted([[k, "cr.x", "cr", float(k)] for k in range(10)] + cmds)
    assert rep["cr"]["got"] == want_cr and rep["cr"]["reason"] == "completed"
    assert rep["pa"]["got"] == want_pa and rep["pa"]["ticks"] == rep["cr"]["ticks"] == 10
    assert rep["ground"] == {
        "reason": "completed",
        "seen": 10,
        "sent_at_ns": [300_000_000, 700_000_000],
    }
    assert rep["viz"]["reason"] == "completed" and 0 < rep["viz"]["count"] <= 20
    data = recording.load(run_dir)  # schema.binpb (C++ descriptor sets included) decodes all
    for name in ("pa.x", "cr.x", "c1.out", "p1.out"):
        assert list(data[name]["tick"]) == list(range(10)), name
    assert list(data["ground.cmd"]["tick"]) == [3, 7]
    assert list(data["ground.cmd"]["position_m"]) == [0.0, 1.0]
    topo = json.loads((run_dir / "topology.json").read_text())
    assert topo["messages"]["pa.x"]["subscribers"] == ["cr", "ground", "viz"]
    assert topo["messages"]["cr.x"]["type"] == "blacklion.examples.v1.MassState"


def test_cpp_and_python_nodes_publish_byte_identical_messages(mixed_run):
    summary, run_dir, _ = mixed_run
    assert summary["status"] == "completed", summary["error"]
    by = {}
    for raw in raw_records(run_dir):
        env = data_pb2.DataEnvelope.FromString(raw)
        by[(env.name, env.tick)] = (env, raw)
    for k in range(10):
        # the same message from a C++ and a Python node: the same payload bytes
        assert by[("cr.x", k)][0].payload == by[("pa.x", k)][0].payload, k
        assert (
            by[("c1.out", k)][0].payload
            == by[("p1.out", k)][0].payload
            == bytes.fromhex("0a40" + "00" * 64)
        )
        # and the whole C++ envelope is what Python would have serialized for it
        for name, pub in (("cr.x", "cr"), ("c1.out", "c1")):
            env, raw = by[(name, k)]
            want = data_pb2.DataEnvelope(
                name=name,
                publisher=pub,
                tick=k,
                sim_time_ns=k * 100_000_000,
                seq=0,
                type=env.type,
                payload=env.payload,
                count=1,
            )
            assert raw == want.SerializeToString(deterministic=True), (name, k)
    mass = oscillator_pb2.MassState.FromString(by[("cr.x", 3)][0].payload)
    assert (mass.position_m, mass.velocity_m_s) == (3.0, 0.3)


def test_injected_delays_change_nothing_in_a_mixed_ring(cpp, tmp_path):
    """Shuffle arrival order in every C++ and Python node: the recording and what each node
    received stay bit-identical (delivery is by (publisher, seq), never arrival order)."""
    base, base_dir = run(tmp_path, "ipc", ring(tmp_path), name="plain")
    assert base["status"] == "completed", base["error"]
    plain = _reports(tmp_path, "pa", "cr", "ground")
    delayed = [
        n.replace("\nconfig", "\ninject_delay_ms = 3\nconfig") if "viz" not in n else n
        for n in ring(tmp_path)
    ]
    assert sum("inject_delay_ms" in n for n in delayed) == 5
    summary, run_dir = run(tmp_path, "ipc", delayed, name="delayed")
    assert summary["status"] == "completed", summary["error"]
    assert (run_dir / "recording.blr").read_bytes() == (base_dir / "recording.blr").read_bytes()
    assert _reports(tmp_path, "pa", "cr", "ground") == plain


def test_batched_plain_and_mixed_rings_record_the_same_bytes(cpp, tmp_path):
    """Batched ticks (the default of both Delegates) and the plain protocol, and C++ nodes
    plain among batched Python ones: the same recording, the same deliveries."""
    base, base_dir = run(tmp_path, "ipc", ring(tmp_path), name="batched")
    assert base["status"] == "completed", base["error"]
    assert base["stats"]["tock_frames"] > 0
    want = _reports(tmp_path, "pa", "cr", "ground")
    plain_cpp = [
        n + 'env = { BLACKLION_BATCHED = "0" }\n' if "command =" in n else n for n in ring(tmp_path)
    ]
    assert sum("BLACKLION_BATCHED" in n for n in plain_cpp) == 4
    mixed, mixed_dir = run(tmp_path, "ipc", plain_cpp, name="mixed")
    assert mixed["status"] == "completed", mixed["error"]
    assert 0 < mixed["stats"]["tock_frames"] < base["stats"]["tock_frames"]
    assert (mixed_dir / "recording.blr").read_bytes() == (base_dir / "recording.blr").read_bytes()
    assert _reports(tmp_path, "pa", "cr", "ground") == want
    os.environ["BLACKLION_BATCHED"] = "0"
    try:
        plain, plain_dir = run(tmp_path, "ipc", ring(tmp_path), name="plain")
    finally:
        del os.environ["BLACKLION_BATCHED"]
    assert plain["status"] == "completed", plain["error"]
    assert plain["stats"]["tock_frames"] == 0
    assert (plain_dir / "recording.blr").read_bytes() == (base_dir / "recording.blr").read_bytes()
    assert _reports(tmp_path, "pa", "cr", "ground") == want


def test_spinning_cpp_nodes_over_unix_record_the_same_bytes(cpp, tmp_path):
    """controller.spin_us (BLACKLION_SPIN_US in every node) changes when a wait ends, never what
    it gets: a mixed ring over the unix link with spinning waiters records what ipc does."""
    base, base_dir = run(tmp_path, "ipc", ring(tmp_path), name="ipc")
    assert base["status"] == "completed", base["error"]
    want = _reports(tmp_path, "pa", "cr", "ground")
    spun, spun_dir = run(tmp_path, "unix", ring(tmp_path), name="spin", controller="spin_us = 300")
    assert spun["status"] == "completed", spun["error"]
    assert (spun_dir / "recording.blr").read_bytes() == (base_dir / "recording.blr").read_bytes()
    assert _reports(tmp_path, "pa", "cr", "ground") == want


def test_mixed_ring_over_curve(cpp, tmp_path):
    nodes = [
        py_node("pa", subscribe=["cr.x"], report=str(tmp_path / "pa.json")),
        cpp_node("cr", "reporter", subscribe=["pa.x"], report=str(tmp_path / "cr.json")),
        cpp_node(
            "viz", "viz", kind="listener", subscribe=["pa.x"], report=str(tmp_path / "viz.json")
        ),
    ]
    summary, run_dir = run(tmp_path, "tcp", nodes, top="[security]\ncurve = true\n")
    assert summary["status"] == "completed", summary["error"]
    assert summary["stats"]["auth_denied"] == 0
    assert (run_dir / "keys" / "cr.key_secret").exists()  # the runner made cr's key pair
    cr = json.loads((tmp_path / "cr.json").read_text())
    assert [g[0] for g in cr["got"]] == list(range(10))


def test_late_cpp_subscriber_loses_nothing(cpp, tmp_path):
    nodes = [
        py_node("pa", subscribe=["cr.x"]),
        cpp_node(
            "cr",
            "reporter",
            extra="inject_subscribe_delay_ms = 700",
            subscribe=["pa.x"],
            report=str(tmp_path / "cr.json"),
        ),
    ]
    summary, _ = run(tmp_path, "tcp", nodes, duration=0.5)
    assert summary["status"] == "completed", summary["error"]
    cr = json.loads((tmp_path / "cr.json").read_text())
    assert [g[0] for g in cr["got"]] == [0, 1, 2, 3, 4]


def test_failing_cpp_router_fails_the_run_and_names_the_node(cpp, tmp_path):
    nodes = [
        py_node("pa", subscribe=["cr.x"]),
        cpp_node("cr", "reporter", subscribe=["pa.x"], fail_at=4, report=str(tmp_path / "cr.json")),
    ]
    summary, run_dir = run(tmp_path, "ipc", nodes, duration=2.0)
    assert summary["status"] == "failed"
    assert "node 'cr' failed" in summary["error"] and "boom at tick 4" in summary["error"]
    assert "std::runtime_error" in summary["error"]
    assert summary["nodes"]["cr"]["exit_code"] == 1 and summary["nodes"]["pa"]["exit_code"] == 3
    assert summary["ticks"] == 4
    cr = json.loads((tmp_path / "cr.json").read_text())
    assert cr["reason"].startswith("aborted: ") and "boom at tick 4" in cr["reason"]
    assert "boom at tick 4" in (run_dir / "logs" / "cr.log").read_text()


def test_failing_cpp_async_application_is_a_node_failure(cpp, tmp_path):
    nodes = [py_node("pa", subscribe=["ground.cmd"]), cpp_node("g", "broken-ground", kind="async")]
    summary, _ = run(tmp_path, "ipc", nodes, duration=2.0)
    assert summary["status"] == "failed"
    assert "node 'g' failed" in summary["error"] and "ground script bug" in summary["error"]
    assert summary["nodes"]["g"]["exit_code"] == 1 and summary["nodes"]["pa"]["exit_code"] == 3


def test_cpp_subscriber_of_a_dropped_python_node_is_told_its_names_are_stale(cpp, tmp_path):
    nodes = [
        cpp_node("cr", "reporter", subscribe=["b.x"], report=str(tmp_path / "cr.json")),
        py_node("b", subscribe=["cr.x"], fail_at=3, extra='on_failure = "continue"'),
    ]
    summary, _ = run(tmp_path, "ipc", nodes)
    assert summary["status"] == "completed", summary["error"]
    assert list(summary["dropped_nodes"]) == ["b"]
    cr = json.loads((tmp_path / "cr.json").read_text())
    assert cr["ticks"] == 10 and cr["stale"][1:] == [["b.x"], "b"]
    got = [g[0] for g in cr["got"]]
    assert got == list(range(len(got))) and len(got) in (3, 4)


def test_crashed_cpp_node_is_restarted_and_rejoins_a_mixed_run(cpp, tmp_path):
    """cr (C++) fails at tick 3 and is restarted: it joins again (Initialize.first_tick), and
    every node in READY, the C++ watcher cw included, is matched and readied again."""
    nodes = [
        py_node("a", subscribe=["cr.x"], report=str(tmp_path / "a.json")),
        cpp_node(
            "cr",
            "reporter",
            extra='on_failure = "continue"\nrestart = 1',
            subscribe=["a.x"],
            fail_at=3,
            report=str(tmp_path / "cr.json"),
        ),
        cpp_node("cw", "reporter", subscribe=["cr.x", "a.x"], report=str(tmp_path / "cw.json")),
        cpp_node(
            "viz", "viz", kind="listener", subscribe=["cr.x"], report=str(tmp_path / "viz.json")
        ),
    ]
    summary, run_dir = run(tmp_path, "ipc", nodes, duration=3.0, top="pace = 1")
    assert summary["status"] == "completed", summary["error"]
    assert summary["restarts"] == {"cr": 1} and summary["nodes"]["cr"]["status"] == "finished"
    rep = _reports(tmp_path, "a", "cw", "cr", "viz")
    assert rep["viz"]["reason"] == "completed" and 0 < rep["viz"]["count"] <= 30
    recorded = list(recording.load(run_dir)["cr.x"]["tick"])
    for who in ("a", "cw"):
        ticks = [g[0] for g in rep[who]["got"] if g[1] == "cr.x"]
        assert rep[who]["ticks"] == 30 and ticks == recorded, who
        assert ticks[:3] == [0, 1, 2] and ticks[-1] == 29, who
        gap = [t for t in range(30) if t not in ticks]
        assert gap and gap == list(range(gap[0], gap[-1] + 1)), who  # one contiguous outage
    assert rep["cw"]["stale"][1:] == [["cr.x"], "cr"]
    # the second life joined at a tick boundary and ran to the end
    assert [g[0] for g in rep["cr"]["got"]][-1] == 29 and rep["cr"]["reason"] == "completed"
    assert [g[0] for g in rep["cw"]["got"] if g[1] == "a.x"] == list(range(30))


# --- external C++ nodes: refusals, lost controllers, signals ---------------------------------


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def external_controller(tmp_path, nodes_toml, top="dt = 0.1\nduration = 1\n", transport="tcp"):
    """`blacklion controller` for nodes started by hand; returns it and the control address
    (unix: the socket path the controller made, from RUN_DIR/endpoints.json)."""
    port = _free_port()
    p = tmp_path / "ext.toml"
    p.write_text(f'{top}[controller]\ntransport = "{transport}"\nport = {port}\n' + nodes_toml)
    ctl = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "blacklion",
            "controller",
            str(p),
            "--out",
            str(tmp_path / "run"),
            "--quiet",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    if transport == "tcp":
        return ctl, f"tcp://127.0.0.1:{port}"
    endpoints = tmp_path / "run" / "endpoints.json"
    deadline = time.monotonic() + 30
    while not endpoints.exists():
        if ctl.poll() is not None or time.monotonic() > deadline:
            ctl.kill()
            pytest.fail(f"controller did not bind: {ctl.communicate()[1][-2000:]}")
        time.sleep(0.02)
    return ctl, json.loads(endpoints.read_text())["control"]


def cpp_proc(*args, exe=NULL_NODE, env=None):
    return subprocess.Popen(
        [str(exe), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
    )


def test_refused_cpp_nodes_exit_2(cpp, tmp_path):
    ctl, addr = external_controller(tmp_path, '[[nodes]]\nname = "a"\n' + EXTERNAL)
    try:
        unknown = cpp_proc("--controller", addr, "--name", "zz")
        assert unknown.wait(30) == 2
        assert "'zz' is not in the scenario" in unknown.stderr.read()
        # a listener registering for the sync node "a": the kinds differ
        wrong = cpp_proc(
            "--role",
            "viz",
            exe=TEST_NODE,
            env={"BLACKLION_CONTROLLER": addr, "BLACKLION_NODE_NAME": "a"},
        )
        assert wrong.wait(30) == 2
        assert "refused by the controller" in wrong.stderr.read()
        # the right one completes the run: 10 ticks of a null node that nobody subscribes to
        ok = cpp_proc("--controller=" + addr, "--name=a")
        assert ok.wait(60) == 0, ok.stderr.read()
        assert ctl.wait(60) == 0, ctl.stderr.read()
    finally:
        ctl.kill()
        ctl.wait()
    summary = json.loads((tmp_path / "run/summary.json").read_text())
    assert summary["status"] == "completed" and summary["stats"]["refused_registrations"] == 2
    assert summary["nodes"]["a"]["language"].startswith("c++17")


def test_cpp_node_without_a_controller_gives_up(cpp):
    # tcp, ZMTP on the socket: the connect is refused until the timeout, then it gives up
    addr = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    p = cpp_proc("--controller", addr, "--name", "a", "--timeout", "0.5")
    assert p.wait(30) == 4  # EXIT_CONTROLLER_LOST
    assert 0.4 < time.monotonic() - t0 < 10
    assert f"cannot connect to {addr}: Connection refused" in p.stderr.read()
    # libzmq's DEALER connects in the background: the controller is silent
    t0 = time.monotonic()
    p = cpp_proc(
        "--controller", addr, "--name", "a", "--timeout", "0.5", env={"BLACKLION_ZMTP": "0"}
    )
    assert p.wait(30) == 4
    assert time.monotonic() - t0 < 10
    assert "silent for 0.5 s" in p.stderr.read()
    # unix://: the path never appears; connect is retried for the timeout, then it gives up
    t0 = time.monotonic()
    p = cpp_proc(
        "--controller", "unix:///tmp/blacklion-nobody.sock", "--name", "a", "--timeout=0.5"
    )
    assert p.wait(30) == 4
    assert 0.4 < time.monotonic() - t0 < 10
    assert "cannot connect to unix:///tmp/blacklion-nobody.sock" in p.stderr.read()
    usage = cpp_proc(env={"BLACKLION_CONTROLLER": "", "BLACKLION_NODE_NAME": ""})
    assert usage.wait(10) == 1 and "give --name and --controller" in usage.stderr.read()


PACED = "dt = 0.1\nduration = 10\npace = 0.01\n"  # one tick every 10 s of wall time


def _wait_recorded(run_dir, ticks=1, timeout=30):
    rec = run_dir / "recording.blr"
    deadline = time.monotonic() + timeout
    while not rec.exists() or len(raw_records(run_dir)) < ticks:
        assert time.monotonic() < deadline, "nothing recorded"
        time.sleep(0.05)


def _kill_the_controller_of_an_external_cpp_node(tmp_path, node_env=None, **kw):
    """An external C++ node ticking with `blacklion controller`, which is then SIGKILLed:
    returns (the node's process, the controller address, when the kill happened)."""
    ctl, addr = external_controller(
        tmp_path,
        '[[nodes]]\nname = "a"\n' + EXTERNAL + 'config = { subscribe = ["a.out"] }\n',
        top=PACED,
        **kw,
    )
    try:
        a = cpp_proc("--controller", addr, "--name", "a", env=node_env)
        _wait_recorded(tmp_path / "run")
    finally:
        ctl.kill()
        ctl.wait()
    return a, addr, time.monotonic()


def test_external_cpp_node_notices_a_dead_controller_by_heartbeat(cpp, tmp_path):
    """On libzmq's DEALER (BLACKLION_ZMTP=0) the end of the connection is not news: the
    heartbeats tell."""
    a, _, t0 = _kill_the_controller_of_an_external_cpp_node(
        tmp_path, node_env={"BLACKLION_ZMTP": "0"}
    )
    assert a.wait(20) == 4  # EXIT_CONTROLLER_LOST, long before the 65 s idle timeout
    assert time.monotonic() - t0 < 10
    assert "no heartbeat" in a.stderr.read()


def test_external_cpp_node_over_tcp_zmtp_notices_a_dead_controller_at_once(cpp, tmp_path):
    """The ZMTP link over tcp (the default) sees the end of its socket, as the unix link."""
    a, addr, t0 = _kill_the_controller_of_an_external_cpp_node(tmp_path)
    assert addr.startswith("tcp://")
    assert a.wait(20) == 4  # EXIT_CONTROLLER_LOST
    assert time.monotonic() - t0 < 5
    err = a.stderr.read()
    assert f"controller at {addr} closed the link (controller lost)" in err, err
    assert "no heartbeat" not in err


def test_external_cpp_node_over_unix_notices_a_dead_controller_at_once(cpp, tmp_path):
    """Over the unix link the end of the socket is news: no heartbeat timeout to wait for."""
    a, addr, _ = _kill_the_controller_of_an_external_cpp_node(tmp_path, transport="unix")
    assert addr.startswith("unix://") and addr.endswith("/control.sock")
    assert a.wait(20) == 4  # EXIT_CONTROLLER_LOST
    err = a.stderr.read()
    assert f"controller at {addr} closed the link (controller lost)" in err, err
    assert "no heartbeat" not in err


def test_killed_external_cpp_node_is_named_by_the_controller(cpp, tmp_path):
    """Killed between paced ticks, the C++ node's link ends: named at once (the heartbeat's
    case, a node that stops but stays connected, is tests/test_runs.py's)."""
    ctl, addr = external_controller(
        tmp_path,
        '[[nodes]]\nname = "a"\n' + EXTERNAL + 'config = { subscribe = ["a.out"] }\n',
        top=PACED,
    )
    try:
        a = cpp_proc("--controller", addr, "--name", "a")
        _wait_recorded(tmp_path / "run")
        t0 = time.monotonic()
        a.kill()
        assert ctl.wait(30) == 1
        assert time.monotonic() - t0 < 2
    finally:
        ctl.kill()
        ctl.wait()
        a.wait()
    summary = json.loads((tmp_path / "run/summary.json").read_text())
    assert summary["error"] == (
        "node 'a' closed its control link during phase 'ticking' (crashed or cut off?)"
    )


@pytest.mark.parametrize("transport", ["tcp", "unix"])
def test_sigterm_ends_a_cpp_node_cleanly(cpp, tmp_path, transport):
    report = tmp_path / "a.json"
    ctl, addr = external_controller(
        tmp_path,
        '[[nodes]]\nname = "a"\n'
        + EXTERNAL
        + f'config = {{ subscribe = ["a.x"], report = "{report}" }}\n',
        top=PACED,
        transport=transport,
    )
    try:
        a = cpp_proc("--controller", addr, "--name", "a", "--role", "reporter", exe=TEST_NODE)
        _wait_recorded(tmp_path / "run")
        a.send_signal(signal.SIGTERM)
        assert a.wait(20) == 128 + signal.SIGTERM
    finally:
        ctl.kill()
        ctl.wait()
    rep = json.loads(report.read_text())
    assert rep["reason"] == "aborted: terminated" and rep["got"][0][:3] == [0, "a.x", "a"]


# --- the machine's hand-over floor (cpp/bench/handover_floor.cpp, bench/ring.py) --------------

FLOOR = BUILD / "blacklion-handover-floor"


def _floor(*args, timeout=60):
    return subprocess.run(
        [str(FLOOR), *args], capture_output=True, text=True, timeout=timeout, check=False
    )


def _procs_of(exe: Path) -> list[int]:
    """PIDs of live processes running ``exe`` (its forked children run it too)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if os.readlink(d / "exe") == str(exe.resolve()):
                    out.append(int(d.name))
            except OSError:
                continue
    return out


@pytest.mark.parametrize("spin", [False, True], ids=["blocking", "spin"])
def test_handover_floor_runs_its_ticks_and_leaves_no_process(cpp, spin):
    cpus = ["--cpus", ",".join(["0"] * 5)] if 0 in os.sched_getaffinity(0) else []
    r = _floor("--ticks", "500", "--nodes", "3", "--relay", "1", *cpus, *(["--spin"] * spin))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["ticks"] == 500
    assert 0 < doc["us_per_tick"] < 1e6
    assert _procs_of(FLOOR) == []  # the nodes and the relay's child saw the close and exited


def test_handover_floor_without_a_relay_and_with_one_node(cpp):
    r = _floor("--ticks", "50", "--nodes", "1", "--relay", "-1")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["ticks"] == 50


@pytest.mark.parametrize(
    "args, says",
    [
        (["--bogus"], "unknown argument --bogus"),
        (["--ticks"], "--ticks needs a value"),
        (["--ticks", "0"], "must be >= 1"),
        (["--ticks", "10x"], "--ticks: not an integer: '10x'"),
        (["--ticks", "10", "--cpus", "0,a"], "--cpus: not an integer: 'a'"),
        (["--ticks", "10", "--touch", "-1"], "--touch must be 0 to"),
        (["--ticks", "10", "--cpus", "0,4096"], "CPU 4096 is not one of"),
    ],
)
def test_handover_floor_refuses_bad_arguments(cpp, args, says):
    r = _floor(*args)
    assert r.returncode == 2
    assert says in r.stderr
    assert _procs_of(FLOOR) == []
