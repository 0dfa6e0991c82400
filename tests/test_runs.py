"""Multi-process runs over real sockets: every test runs over tcp, ipc and unix."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import EXTERNAL, NODE_TOKEN, ROOT, TESTS

from blacklion import recording, runner, scenario

TRANSPORTS = ["tcp", "ipc", "unix"]
ENV = f'env = {{ PYTHONPATH = "{TESTS}" }}'


def node(name, router="routers_for_tests:Reporter", kind=None, table="", **config):
    """One [[nodes]] table; ``table``: more of its lines (e.g. 'on_failure = "continue"')."""
    lines = [f'[[nodes]]\nname = "{name}"\nrouter = "{router}"', ENV]
    if kind:
        lines.append(f'kind = "{kind}"')
    if table:
        lines.append(table)
    if config:
        lines.append("config = " + _toml_inline(config))
    return "\n".join(lines) + "\n"


def _toml_inline(d):
    return "{ " + ", ".join(f"{k} = {json.dumps(v)}" for k, v in d.items()) + " }"


def scen(tmp_path, transport, nodes, dt=0.1, duration=1.0, extra="", controller=""):
    text = (
        f"dt = {dt}\nduration = {duration}\nseed = 3\n{extra}\n"
        f'[controller]\ntransport = "{transport}"\nport = 0\ntock_timeout = 3\nregister_timeout = 20\n{controller}\n'
        + "".join(nodes)
    )
    p = tmp_path / f"s-{transport}.toml"
    p.write_text(text)
    return scenario.load(p)


def go(s, tmp_path, name="run"):
    return runner.run(s, tmp_path / name, quiet=True), tmp_path / name


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie is dead for us
    except FileNotFoundError:
        return False


def alive(pid: int, within_s: float = 3.0) -> bool:
    """True if the process is still running ``within_s`` after the run ended (SIGKILL is
    delivered asynchronously, so give the kernel a moment)."""
    import time

    deadline = time.monotonic() + within_s
    while _running(pid):
        if time.monotonic() > deadline:
            return True
        time.sleep(0.02)
    return False


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_ring_with_listener_and_async_node_completes(tmp_path, transport):
    nodes = [
        node("a", subscribe=["b.x", "ground.cmd"], report=str(tmp_path / "a.json")),
        node("b", subscribe=["a.x"], report=str(tmp_path / "b.json")),
        node(
            "viz",
            "routers_for_tests:Viz",
            subscribe=["a.x", "b.x"],
            report=str(tmp_path / "viz.json"),
        ),
        node(
            "ground",
            "routers_for_tests:Ground",
            subscribe=["a.x"],
            at_s=[0.3, 0.7],
            report=str(tmp_path / "g.json"),
        ),
    ]
    summary, run_dir = go(scen(tmp_path, transport, nodes), tmp_path)
    assert summary["status"] == "completed", summary["error"]
    assert summary["ticks"] == 10 and summary["sim_time_ns"] == 1_000_000_000
    assert all(n["exit_code"] == 0 for n in summary["nodes"].values()), summary["nodes"]
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    # every tick's message arrives in that tick, from the right publisher, with that tick's value
    assert [g for g in b["got"]] == [[k, "a.x", "a", float(k)] for k in range(10)]
    cmds = [g for g in a["got"] if g[1] == "ground.cmd"]
    assert [c[3] for c in cmds] == [0.0, 1.0]
    data = recording.load(run_dir)
    assert len(data["a.x"]) == 10 and len(data["b.x"]) == 10
    assert list(data["ground.cmd"]["tick"]) == [c[0] for c in cmds]
    viz = json.loads((tmp_path / "viz.json").read_text())
    assert viz["reason"] == "completed" and 0 < viz["count"] <= 20
    ground = json.loads((tmp_path / "g.json").read_text())
    assert ground["reason"] == "completed" and ground["seen"] == 10
    topo = json.loads((run_dir / "topology.json").read_text())
    assert topo["messages"]["a.x"]["subscribers"] == ["b", "ground", "viz"]


def oscillators(tmp_path, transport, delay_ms=0.0, name="osc", spin_us=0, engine_slice=None):
    text = (ROOT / "examples/oscillators/scenario.toml").read_text()
    slice_line = "" if engine_slice is None else f"\nengine_slice = {engine_slice}"
    text = text.replace("duration = 20.0", "duration = 2.0").replace(
        'transport = "tcp"', f'transport = "{transport}"\nspin_us = {spin_us}{slice_line}'
    )
    if delay_ms:
        text = text.replace(
            'router = "oscillator:Mass"',
            f'router = "oscillator:Mass"\ninject_delay_ms = {delay_ms}',
        )
    p = ROOT / "examples/oscillators" / f".test-{name}-{os.getpid()}.toml"
    p.write_text(text)
    try:
        summary, run_dir = go(scenario.load(p), tmp_path, name)
    finally:
        p.unlink()
    assert summary["status"] == "completed", summary["error"]
    return (run_dir / "recording.blr").read_bytes(), run_dir


def test_recordings_are_bit_identical_across_repeats_transports_and_injected_delays(tmp_path):
    base, run_dir = oscillators(tmp_path, "tcp", name="tcp1")
    assert len(base) > 10_000
    assert oscillators(tmp_path, "tcp", name="tcp2")[0] == base
    assert oscillators(tmp_path, "ipc", name="ipc")[0] == base
    assert oscillators(tmp_path, "ipc", delay_ms=3, name="delayed")[0] == base
    assert oscillators(tmp_path, "unix", name="unix")[0] == base
    # spinning waiters (controller.spin_us) change when a wait ends, never what it gets
    assert oscillators(tmp_path, "unix", delay_ms=1, name="unix-spin", spin_us=200)[0] == base
    # batched ticks (the default) and the plain protocol record the same bytes
    os.environ["BLACKLION_BATCHED"] = "0"
    try:
        plain, plain_dir = oscillators(tmp_path, "ipc", name="plain")
    finally:
        del os.environ["BLACKLION_BATCHED"]
    assert plain == base
    stats = lambda d: json.loads((d / "summary.json").read_text())["stats"]  # noqa: E731
    assert stats(plain_dir)["tock_frames"] == 0 and stats(run_dir)["tock_frames"] > 0
    # and the distributed answer equals the single-process one
    sys.path.insert(0, str(ROOT / "examples/oscillators"))
    import check

    r = check.compare(run_dir)
    assert r["bit_identical_to_single_process"] and r["max_error_vs_analytic_m"] < 0.05


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_late_subscriber_loses_nothing(tmp_path, transport):
    nodes = [
        node("a", subscribe=["b.x"]),
        node("b", subscribe=["a.x"], report=str(tmp_path / "b.json")).replace(
            ENV, ENV + "\ninject_subscribe_delay_ms = 700"
        ),
    ]
    summary, _ = go(scen(tmp_path, transport, nodes, duration=0.5), tmp_path)
    assert summary["status"] == "completed", summary["error"]
    b = json.loads((tmp_path / "b.json").read_text())
    assert [g[0] for g in b["got"]] == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_node_crash_stops_the_run_and_names_the_node(tmp_path, transport):
    child_pid_file = tmp_path / "child.pid"
    nodes = [
        node("a", subscribe=["b.x"]),
        node("b", subscribe=["a.x"], fail_at=4, spawn=str(child_pid_file)),
    ]
    summary, run_dir = go(scen(tmp_path, transport, nodes, duration=2.0), tmp_path)
    assert summary["status"] == "failed"
    assert "node 'b'" in summary["error"] and "boom at tick 4" in summary["error"]
    assert summary["nodes"]["b"]["status"] == "failed" and summary["nodes"]["b"]["exit_code"] != 0
    assert summary["ticks"] == 4
    assert "RuntimeError: boom at tick 4" in (run_dir / "logs/b.log").read_text()
    # recorded ticks stay readable; nothing is left running, not even b's child
    assert len(recording.load(run_dir)["a.x"]) >= 4
    assert not alive(int(child_pid_file.read_text()))
    for n in summary["nodes"].values():
        assert not alive(n["pid"])


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_hung_node_is_detected_within_the_tock_timeout(tmp_path, transport):
    nodes = [node("a", subscribe=["b.x"]), node("b", subscribe=["a.x"], hang_at=2)]
    # the hung b never exits by itself: 1 s of finish_timeout (not 5) before its SIGTERM
    s = scen(tmp_path, transport, nodes, duration=2.0, controller="finish_timeout = 1")
    summary, _ = go(s, tmp_path)
    assert summary["status"] == "failed"
    assert "tick 2" in summary["error"] and "no Tock from b" in summary["error"]
    assert summary["nodes"]["b"]["status"] == "failed"
    assert summary["wall_s"] < 20
    for n in summary["nodes"].values():
        assert not alive(n["pid"])


def test_killed_node_is_named_with_its_signal(tmp_path):
    nodes = [node("a", subscribe=["b.x"]), node("b", subscribe=["a.x"], kill_at=3)]
    summary, _ = go(scen(tmp_path, "tcp", nodes, duration=2.0), tmp_path)
    assert summary["status"] == "failed"
    assert "node 'b' was killed by signal 9" in summary["error"]
    assert summary["nodes"]["b"]["exit_code"] == -9


def test_slow_listener_does_not_slow_the_run(tmp_path):
    viz = node(
        "viz",
        "routers_for_tests:Viz",
        kind="listener",
        subscribe=["a.x"],
        slow_ms=200,
        report=str(tmp_path / "v.json"),
    )
    nodes = [node("a", subscribe=["a.x"]), viz]
    summary, _ = go(scen(tmp_path, "ipc", nodes, dt=0.001, duration=1.0), tmp_path)
    assert summary["status"] == "completed", summary["error"]
    v = json.loads((tmp_path / "v.json").read_text())
    # 1000 ticks took far less than 1000 x 200 ms: the listener saw only some of them
    assert summary["tick_wall_s"] < 30 and v["count"] < 1000


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bl(*args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "blacklion", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(TESTS)},
        **kw,
    )


def external_controller(tmp_path, names):
    """`blacklion controller` on a free port for external nodes; returns (process, address)."""
    port = _free_port()
    p = tmp_path / "ext.toml"
    nodes = "".join(f'[[nodes]]\nname = "{n}"\n' + EXTERNAL for n in names)
    p.write_text(f"dt = 0.1\nduration = 1\n[controller]\nport = {port}\n" + nodes)
    return bl(
        "controller", str(p), "--out", str(tmp_path / "run"), "--quiet"
    ), f"tcp://127.0.0.1:{port}"


def test_controller_and_nodes_started_by_hand(tmp_path):
    ctl, addr = external_controller(tmp_path, ["a", "b"])
    na = bl("node", "--controller", addr, "--name", "a", "--type", "null")
    nb = bl("node", "--controller", addr, "--name", "b", "--router", "routers_for_tests:Reporter")
    assert ctl.wait(60) == 0, ctl.stderr.read()
    assert na.wait(30) == 0 and nb.wait(30) == 0
    summary = json.loads((tmp_path / "run/summary.json").read_text())
    assert summary["status"] == "completed" and summary["nodes"]["a"]["language"].startswith(
        "python"
    )


def test_blacklion_controller_launches_no_node_even_when_the_scenario_could(tmp_path):
    """`blacklion controller` only controls: a node the scenario could start itself (a type,
    not external) is left to be started by hand, not launched beside it."""
    port = _free_port()
    p = tmp_path / "local.toml"
    p.write_text(
        f'dt = 0.1\nduration = 1\n[controller]\nport = {port}\n[[nodes]]\nname = "a"\ntype = "null"\n'
        f'token_file = "{NODE_TOKEN}"\n'
    )
    ctl = bl("controller", str(p), "--out", str(tmp_path / "run"), "--quiet")
    na = bl("node", "--controller", f"tcp://127.0.0.1:{port}", "--name", "a", "--type", "null")
    assert na.wait(60) == 0, na.stderr.read()
    assert ctl.wait(60) == 0, ctl.stderr.read()
    assert not (tmp_path / "run" / "logs" / "a.log").exists()  # nobody launched a second 'a'


def test_version_mismatch_and_duplicate_name_are_refused_over_sockets(tmp_path):
    ctl, addr = external_controller(tmp_path, ["a"])
    old = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys, blacklion.protocol.wire as w; w.PROTOCOL_VERSION = 99; from blacklion.cli import main; "
            f"sys.exit(main(['node', '--controller', '{addr}', '--name', 'a', '--type', 'null', '--engine', 'python']))",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert old.returncode == 2
    assert "protocol version mismatch: controller speaks 1, node 'a' speaks 99" in old.stderr
    unknown = bl("node", "--controller", addr, "--name", "zz", "--type", "null")
    assert unknown.wait(30) == 2 and "'zz' is not in the scenario" in unknown.stderr.read()
    # speak the protocol by hand: 'a' registers, a second 'a' is refused
    import zmq

    from blacklion.protocol import wire
    from blacklion.v1 import control_pb2

    reg = wire.encode_control(
        register=control_pb2.Register(
            name="a",
            kind=control_pb2.NODE_KIND_SYNC,
            protocol_version=wire.PROTOCOL_VERSION,
            token=NODE_TOKEN.read_text().strip(),
        )
    )
    ctx = zmq.Context()
    first, second = ctx.socket(zmq.DEALER), ctx.socket(zmq.DEALER)
    for sock in (first, second):
        sock.connect(addr)
    first.send(reg)
    assert first.poll(10_000) and wire.decode_control(first.recv())[0] == "welcome"
    second.send(reg)
    assert second.poll(10_000)
    field, err = wire.decode_control(second.recv())
    assert field == "error" and err.code == control_pb2.ERROR_CODE_DUPLICATE_NAME
    assert "'a' is already registered" in err.message
    # garbage on the control socket gets an error reply, and the controller goes on. On a new
    # connection: the refusal closed second's link, and a frame second sent before its DEALER
    # saw the close would be lost with it
    third = ctx.socket(zmq.DEALER)
    third.connect(addr)
    third.send(b"\xff\xfe\xfd")
    assert (
        third.poll(10_000)
        and wire.decode_control(third.recv())[1].code == control_pb2.ERROR_CODE_BAD_MESSAGE
    )
    # SIGTERM: the controller stops, says why, exits 130 (while 'a' is still connected: its
    # link's end would fail it at once)
    ctl.terminate()
    assert ctl.wait(30) == 130
    ctx.destroy(linger=0)
    summary = json.loads((tmp_path / "run/summary.json").read_text())
    assert summary["status"] == "aborted" and "SIGTERM" in summary["error"]
    assert (
        summary["stats"]["refused_registrations"] == 3 and summary["stats"]["rejected_control"] == 1
    )


def _rogue(run_dir, stop, sent):
    """Throw bad input at every controller endpoint until told to stop (bounded, loopback)."""
    import random
    import time

    import zmq

    from blacklion.v1 import data_pb2

    ep = run_dir / "endpoints.json"
    deadline = time.monotonic() + 20
    while not ep.exists():
        if time.monotonic() > deadline:
            return
        time.sleep(0.01)
    addr = json.loads(ep.read_text())
    ctx = zmq.Context()
    ctl, pub, sub = ctx.socket(zmq.DEALER), ctx.socket(zmq.PUB), ctx.socket(zmq.SUB)
    reg = ctx.socket(zmq.DEALER)  # registers only (ctl's garbage closes its link each time)
    ctl.connect(addr["control"])
    reg.connect(addr["control"])
    pub.connect(addr["frontend"])
    sub.connect(addr["backend"])  # subscribing is harmless: it must not disturb anyone
    sub.subscribe(b"")
    rng = random.Random(7)
    forged = data_pb2.DataEnvelope(
        name="a.x", publisher="b", tick=0, count=1, type="x"
    ).SerializeToString()
    from blacklion.protocol import wire
    from blacklion.v1 import control_pb2

    out_of_order = [
        wire.encode_control(tock=control_pb2.Tock(tick=1)),
        wire.encode_control(ready_done=control_pb2.ReadyDone()),
        wire.encode_control(match_reply=control_pb2.MatchReply()),
        wire.encode_control(  # not in the scenario (a real name needs its token)
            register=control_pb2.Register(name="zz", kind=1, protocol_version=wire.PROTOCOL_VERSION)
        ),
    ]
    for i in range(3000):
        if stop.is_set():
            break
        try:  # (each Error closes the link: a DEALER reconnecting may not take more for now)
            ctl.send(rng.randbytes(rng.randrange(1, 200)), zmq.NOBLOCK)
            ctl.send_multipart([b"a", b"b", b"c"], zmq.NOBLOCK)
            ctl.send(out_of_order[i % len(out_of_order)], zmq.NOBLOCK)
        except zmq.Again:
            pass
        try:
            reg.send(out_of_order[-1], zmq.NOBLOCK)
        except zmq.Again:
            pass
        pub.send_multipart([b"a.x\x00", rng.randbytes(50)])
        pub.send_multipart([b"a.x\x00", forged])
        pub.send(b"single frame")
        if i % 100 == 0:
            pub.send_multipart([b"a.x\x00", bytes(2 << 20)])  # above max_frame_bytes
        sent[0] += 5
        time.sleep(0.001)
    ctx.destroy(linger=0)


def test_rogue_client_changes_nothing_in_the_recording(tmp_path):
    import threading

    nodes = [node("a", subscribe=["b.x"]), node("b", subscribe=["a.x"])]
    clean, clean_dir = go(
        scen(tmp_path, "tcp", nodes, dt=0.01, duration=2.0, controller="max_frame_bytes = 1048576"),
        tmp_path,
        "clean",
    )
    assert clean["status"] == "completed"
    s = scen(
        tmp_path,
        "tcp",
        nodes,
        dt=0.01,
        duration=2.0,
        extra="pace = 2",
        controller="max_frame_bytes = 1048576",
    )
    stop, sent = threading.Event(), [0]
    t = threading.Thread(target=_rogue, args=(tmp_path / "rogue", stop, sent))
    t.start()
    try:
        summary, run_dir = go(s, tmp_path, "rogue")
    finally:
        stop.set()
        t.join()
    assert summary["status"] == "completed", summary["error"]
    assert sent[0] > 100
    st = summary["stats"]
    assert st["rejected_control"] > 0 and st["refused_registrations"] > 0, st
    assert st["rejected_data"] == 0, st  # its PUB has no token: not one frame got in
    assert (run_dir / "recording.blr").read_bytes() == (clean_dir / "recording.blr").read_bytes()


def test_failing_async_application_is_a_node_failure(tmp_path):
    nodes = [node("a", subscribe=["ground.cmd"]), node("g", "routers_for_tests:BrokenGround")]
    summary, run_dir = go(scen(tmp_path, "ipc", nodes, duration=2.0), tmp_path)
    assert summary["status"] == "failed"
    assert "node 'g' failed" in summary["error"] and "ground script bug" in summary["error"]
    assert summary["nodes"]["g"]["exit_code"] == 1 and summary["nodes"]["a"]["exit_code"] == 3


def _paced(tmp_path, transport, nodes, duration=60.0):
    return scen(tmp_path, transport, nodes, dt=0.1, duration=duration, extra="pace = 1")


def test_controller_killed_nodes_exit_and_recording_reads_back(tmp_path):
    import signal
    import time

    p = tmp_path / "s.toml"
    nodes = [node("a", subscribe=["b.x"]), node("b", subscribe=["a.x"])]
    s = _paced(tmp_path, "tcp", nodes)
    p.write_text(open(s.source).read())
    run_dir = tmp_path / "run"
    runner_proc = bl("run", str(p), "--out", str(run_dir), "--quiet")
    pids = _wait_json(run_dir / "pids.json")
    rec = run_dir / "recording.blr"
    deadline = time.monotonic() + 30
    while not rec.exists() or rec.stat().st_size < 2000:  # a dozen ticks recorded
        assert time.monotonic() < deadline and runner_proc.poll() is None
        time.sleep(0.05)
    os.kill(runner_proc.pid, signal.SIGKILL)
    runner_proc.wait(10)
    for name in ("a", "b"):
        # SIGTERM from the kernel at once; give a loaded 2-core machine time to act on it
        assert not alive(pids["nodes"][name], within_s=15.0), f"node {name} outlived the controller"
    data = recording.load(run_dir)
    ticks = sorted(set(data["a.x"]["tick"]))
    assert len(ticks) >= 10 and ticks == list(range(len(ticks)))  # complete up to the last tick
    assert list(data["b.x"]["tick"])[: len(ticks) - 1] == ticks[:-1]
    live = json.loads((run_dir / "summary.json").read_text())
    assert live["status"] == "running" and live["controller_pid"] == runner_proc.pid
    out = subprocess.run(
        [sys.executable, "-m", "blacklion", "inspect", str(run_dir)], capture_output=True, text=True
    ).stdout
    assert "KILLED: its controller" in out and "a.x" in out


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_a_second_sigterm_while_the_nodes_stop_still_leaves_the_summary(tmp_path, transport):
    """SIGTERM, and another while the runner waits for its nodes to finish (a batch's death
    can deliver two): the runner still stops every node and writes an "aborted" summary."""
    import signal
    import time

    marker = tmp_path / "finishing"
    nodes = [node("a", slow_finish=[str(marker), 2.0]), node("b", subscribe=["a.x"])]
    p = tmp_path / "s.toml"
    p.write_text(open(_paced(tmp_path, transport, nodes).source).read())
    run_dir = tmp_path / "run"
    runner_proc = bl("run", str(p), "--out", str(run_dir), "--quiet")
    pids = _wait_json(run_dir / "pids.json")
    deadline = time.monotonic() + 60
    while _wait_json(run_dir / "summary.json").get("ticks", 0) < 3:  # it follows pids.json
        assert time.monotonic() < deadline and runner_proc.poll() is None
        time.sleep(0.05)
    runner_proc.send_signal(signal.SIGTERM)
    while not marker.exists():  # node a is in its finish: the runner waits for it to exit
        assert time.monotonic() < deadline and runner_proc.poll() is None
        time.sleep(0.02)
    runner_proc.send_signal(signal.SIGTERM)
    assert runner_proc.wait(30) == 130, runner_proc.stderr.read()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "aborted" and summary["error"] == "interrupted by SIGTERM"
    code = summary["nodes"]["a"]["exit_code"]
    assert code is not None and code >= 0, code  # it ended by itself after its slow finish
    for name in ("a", "b"):
        assert not alive(pids["nodes"][name]), f"node {name} left behind"


def _wait_json(path, timeout=30):
    import time

    deadline = time.monotonic() + timeout
    while True:
        try:
            return json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            assert time.monotonic() < deadline, f"{path} never appeared"
            time.sleep(0.02)


@pytest.mark.parametrize("how", ["killed", "stopped"])
def test_external_node_lost_between_ticks_is_named(tmp_path, how):
    """A node the runner did not start dies while it waits for the next (paced) Tick: no Tock
    is pending. Killed, its link's end tells at once (before: 5 s later, by heartbeat);
    stopped (SIGSTOP: its link stays open), only the heartbeat tells."""
    import signal

    port = _free_port()
    p = tmp_path / "ext.toml"
    p.write_text(
        f"dt = 0.1\nduration = 10\npace = 0.01\n[controller]\nport = {port}\n"
        '[[nodes]]\nname = "a"\n' + EXTERNAL + 'config = { subscribe = ["a.out"] }\n'
    )
    ctl, addr = (
        bl("controller", str(p), "--out", str(tmp_path / "run"), "--quiet"),
        f"tcp://127.0.0.1:{port}",
    )
    a = bl("node", "--controller", addr, "--name", "a", "--type", "null")
    run_dir = tmp_path / "run"
    rec = run_dir / "recording.blr"
    import time

    deadline = time.monotonic() + 30
    while not rec.exists() or rec.stat().st_size < 40:  # the first tick is recorded
        assert time.monotonic() < deadline
        time.sleep(0.05)
    t0 = time.monotonic()
    os.kill(a.pid, signal.SIGKILL if how == "killed" else signal.SIGSTOP)
    try:
        assert ctl.wait(30) == 1
    finally:
        a.kill()
    took = time.monotonic() - t0
    summary = json.loads((run_dir / "summary.json").read_text())
    if how == "killed":
        assert summary["error"] == (
            "node 'a' closed its control link during phase 'ticking' (crashed or cut off?)"
        )
        assert took < 2
    else:
        assert "node 'a' went silent" in summary["error"] and "heartbeat" in summary["error"]
        assert took < 15


@pytest.mark.parametrize("zmtp", ["1", "0"])
def test_external_node_notices_a_dead_controller(tmp_path, monkeypatch, zmtp):
    """ZMTP on the socket (the default): the end of the link, at once; libzmq's DEALER
    (BLACKLION_ZMTP=0): the missing heartbeats."""
    import signal
    import time

    monkeypatch.setenv("BLACKLION_ZMTP", zmtp)  # both ends: bl() passes the environment on
    port = _free_port()
    p = tmp_path / "ext.toml"
    p.write_text(
        f"dt = 0.1\nduration = 10\npace = 0.01\n[controller]\nport = {port}\n"
        '[[nodes]]\nname = "a"\n' + EXTERNAL + 'config = { subscribe = ["a.out"] }\n'
    )
    ctl = bl("controller", str(p), "--out", str(tmp_path / "run"), "--quiet")
    a = bl("node", "--controller", f"tcp://127.0.0.1:{port}", "--name", "a", "--type", "null")
    rec = tmp_path / "run" / "recording.blr"
    deadline = time.monotonic() + 30
    while not rec.exists() or rec.stat().st_size < 40:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    os.kill(ctl.pid, signal.SIGKILL)
    t0 = time.monotonic()
    assert a.wait(20) == 4  # EXIT_CONTROLLER_LOST
    assert time.monotonic() - t0 < 10
    err = a.stderr.read()
    assert ("closed the link" if zmtp == "1" else "no heartbeat") in err, err


@pytest.mark.parametrize("how", ["hang_at", "fail_at"])
def test_policy_continue_runs_on_without_the_failed_node(tmp_path, how):
    nodes = [
        node("a", subscribe=["b.x"], report=str(tmp_path / "a.json")),
        node("b", subscribe=["a.x"], **{how: 3}).replace(ENV, ENV + '\non_failure = "continue"'),
        node("c", subscribe=["a.x"], report=str(tmp_path / "c.json")),
    ]
    # a hung b never exits by itself: 2 s of finish_timeout (not 5) before its SIGTERM
    s = scen(tmp_path, "ipc", nodes, duration=1.0, controller="finish_timeout = 2")
    summary, run_dir = go(s, tmp_path)
    assert summary["status"] == "completed", summary["error"]
    assert list(summary["dropped_nodes"]) == ["b"] and summary["nodes"]["b"]["status"] == "failed"
    a = json.loads((tmp_path / "a.json").read_text())
    assert a["ticks"] == 10 and a["stale"][1:] == [["b.x"], "b"]
    assert [g[0] for g in a["got"]] == list(range(len(a["got"]))) and len(a["got"]) in (3, 4)
    c = json.loads((tmp_path / "c.json").read_text())
    assert [g[0] for g in c["got"]] == list(range(10))  # untouched by b's failure
    data = recording.load(run_dir)
    assert len(data["a.x"]) == 10 and len(data["b.x"]) == len(a["got"])


def test_a_crashed_node_is_restarted_and_rejoins(tmp_path):
    nodes = [
        node("a", subscribe=["b.x"], report=str(tmp_path / "a.json")),
        node("b", subscribe=["a.x"], fail_at=3).replace(
            ENV, ENV + '\non_failure = "continue"\nrestart = 1'
        ),
    ]
    s = scen(tmp_path, "ipc", nodes, dt=0.1, duration=3.0, extra="pace = 1")
    summary, run_dir = go(s, tmp_path)
    assert summary["status"] == "completed", summary["error"]
    assert summary["restarts"] == {"b": 1} and summary["nodes"]["b"]["status"] == "finished"
    a = json.loads((tmp_path / "a.json").read_text())
    ticks = [g[0] for g in a["got"]]
    assert a["ticks"] == 30
    assert ticks[:3] == [0, 1, 2] and ticks[-1] == 29  # before the crash, and again after rejoining
    gap = [t for t in range(30) if t not in ticks]
    assert gap and gap == list(range(gap[0], gap[-1] + 1))  # one contiguous outage
    data = recording.load(run_dir)
    assert list(data["b.x"]["tick"]) == ticks  # the recording agrees with what a received


def test_an_optional_external_node_joins_a_run_in_progress(tmp_path):
    import time

    port = _free_port()
    p = tmp_path / "join.toml"
    p.write_text(
        f"dt = 0.1\nduration = 4\npace = 1\n[controller]\nport = {port}\n"
        f'[[nodes]]\nname = "a"\nrouter = "routers_for_tests:Reporter"\n{ENV}\n'
        f'config = {{ subscribe = ["late.x", "a.x"], report = "{tmp_path / "a.json"}" }}\n'
        '[[nodes]]\nname = "late"\n' + EXTERNAL + "required = false\n"
    )
    run = bl("run", str(p), "--out", str(tmp_path / "run"), "--quiet")
    rec = tmp_path / "run" / "recording.blr"
    deadline = time.monotonic() + 30
    while not rec.exists() or rec.stat().st_size < 8 + 5 * 60:  # a few ticks of a.x
        assert time.monotonic() < deadline and run.poll() is None
        time.sleep(0.05)
    late = bl(
        "node",
        "--controller",
        f"tcp://127.0.0.1:{port}",
        "--name",
        "late",
        "--router",
        "routers_for_tests:Reporter",
    )
    assert late.wait(60) == 0, late.stderr.read()
    assert run.wait(60) == 0, run.stderr.read()
    summary = json.loads((tmp_path / "run/summary.json").read_text())
    assert summary["nodes"]["late"]["status"] == "finished"
    assert 0 < summary["nodes"]["late"]["ticks"] < 40
    a = json.loads((tmp_path / "a.json").read_text())
    got = [g[0] for g in a["got"] if g[1] == "late.x"]
    assert got and got == list(range(got[0], 40)) and got[0] > 3
    topo = json.loads((tmp_path / "run/topology.json").read_text())
    assert topo["messages"]["late.x"]["subscribers"] == ["a"]
