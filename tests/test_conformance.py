"""One conformance suite for the Delegates of other languages (docs/languages.md): each
language's oscillator node (examples/polyglot/) in real runs against the Python controller.

The nodes are built by `make bindings` (build/, or $BLACKLION_BINDINGS_BUILD); a language whose
node is not built is skipped, naming the command. The shared vectors are run by each language's
own tests (`go test`; the C API is the C++ Delegate, whose GoogleTest runs them).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import EXTERNAL, ROOT

from blacklion import runner, scenario

BUILD = Path(os.environ.get("BLACKLION_BINDINGS_BUILD", ROOT / "build"))
NODES = {
    "c": BUILD / "polyglot" / "c" / "blacklion-c-oscillator",
    "cpp": BUILD / "polyglot" / "cpp" / "blacklion-cpp-oscillator",
    "go": BUILD / "go" / "blacklion-go-oscillator",
    "rust": BUILD / "rust" / "blacklion-rust-oscillator",
    "java": BUILD / "java" / "blacklion-java-oscillator",
}
LANGUAGE = {
    "c": "c (libblacklion",
    "cpp": "c++17 (",
    "go": "go (",
    "rust": "rust (blacklion ",
    "java": "java (",
}
OSC = ROOT / "examples" / "oscillators"


@pytest.fixture(params=sorted(NODES))
def lang(request):
    if not NODES[request.param].is_file():
        pytest.skip(f"{NODES[request.param]} is not built: run `make bindings`")
    return request.param


def node(name, lang=None, config="", extra=""):
    """An oscillator mass: the Python one (lang None) or the language's node."""
    other = {"m1": "m2", "m2": "m1"}[name]
    x0 = 1.0 if name == "m1" else 0.0
    how = (
        f'router = "oscillator:Mass"\nenv = {{ PYTHONPATH = "{OSC}" }}'
        if lang is None
        else f"command = {json.dumps([str(NODES[lang])])}"
    )
    cfg = config or f'{{ me = "{name}", other = "{other}", x0_m = {x0} }}'
    return f'[[nodes]]\nname = "{name}"\n{how}\nconfig = {cfg}\n{extra}'


def run(tmp_path, name, nodes, top="ticks = 200\n", transport="tcp"):
    p = tmp_path / f"{name}.toml"
    p.write_text(
        f'dt = 0.01\nseed = 1\n{top}[controller]\ntransport = "{transport}"\nport = 0\n'
        "tock_timeout = 10\n" + "".join(nodes)
    )
    summary = runner.run(scenario.load(p), tmp_path / name, quiet=True)
    return summary, tmp_path / name


def signal_at_tick(out, name, tick, sig, done, key):
    """A thread that sends node ``name`` of the run in ``out`` signal ``sig`` once the run's
    summary says ``tick`` ticks are done (``done[key]`` = the ticks then); it gives up at 60 s
    or when ``done`` holds the run's "summary"."""
    import threading

    def watch():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "summary" not in done:
            try:
                ticks = json.loads((out / "summary.json").read_text()).get("ticks", 0)
                pid = json.loads((out / "pids.json").read_text())["nodes"][name]
            except (OSError, ValueError, KeyError):
                ticks = 0
            if ticks >= tick:
                os.kill(pid, sig)
                done[key] = ticks
                return
            time.sleep(0.02)  # polling the run's files for the tick (no message to wait on)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


POKES = '[[pokes]]\ntick = 50\nnode = "m1"\nvariable = "x"\nvalue = "0.25"\n'


@pytest.fixture(scope="module")
def python_runs(tmp_path_factory):
    """The all-Python recordings: plain, and with a scripted poke of m1.x."""
    tmp = tmp_path_factory.mktemp("python")
    out = {}
    for key, top in (("plain", "ticks = 200\n"), ("poke", "ticks = 200\n" + POKES)):
        summary, d = run(tmp, key, [node("m1"), node("m2")], top=top)
        assert summary["status"] == "completed", summary["error"]
        out[key] = (d / "recording.blr").read_bytes()
    return out


@pytest.mark.parametrize("who", ["m1", "both"])
def test_oscillator_records_the_all_python_bytes(lang, who, python_runs, tmp_path):
    nodes = [node("m1", lang), node("m2", lang if who == "both" else None)]
    summary, d = run(tmp_path, "osc", nodes)
    assert summary["status"] == "completed", summary["error"]
    assert summary["nodes"]["m1"]["language"].startswith(LANGUAGE[lang])
    assert all(n["exit_code"] == 0 for n in summary["nodes"].values())
    assert (d / "recording.blr").read_bytes() == python_runs["plain"]


def test_poke_of_a_variable_records_what_python_does(lang, python_runs, tmp_path):
    summary, d = run(tmp_path, "poke", [node("m1", lang), node("m2")], top="ticks = 200\n" + POKES)
    assert summary["status"] == "completed", summary["error"]
    rec = (d / "recording.blr").read_bytes()
    assert rec == python_runs["poke"] and rec != python_runs["plain"]


def test_a_failing_router_is_a_node_failure_naming_it(lang, tmp_path):
    bad = '{ me = "m1", other = "m2", bogus = 1 }'
    summary, _ = run(tmp_path, "bad", [node("m1", lang, config=bad), node("m2")])
    assert summary["status"] == "failed"
    assert "node 'm1' failed" in summary["error"] and "bogus" in summary["error"]
    assert summary["nodes"]["m1"]["exit_code"] == 1


def test_an_aborted_run_exits_3(lang, tmp_path):
    bad = '{ me = "m2", other = "m1", bogus = 1 }'
    summary, _ = run(tmp_path, "abort", [node("m1", lang), node("m2", config=bad)])
    assert summary["status"] == "failed" and "node 'm2' failed" in summary["error"]
    assert summary["nodes"]["m1"]["exit_code"] == 3


def test_a_killed_node_is_restarted_and_joins_at_a_tick_boundary(lang, tmp_path):
    """The language's node is SIGKILLed mid-run and restarted (restart = 1): its second life
    joins the run in progress at a tick boundary (Initialize.first_tick, the rematch) and
    publishes every tick from there to the end; the Python mass held its last value meanwhile."""
    import signal

    from blacklion import recording

    again = 'on_failure = "continue"\nrestart = 1\n'
    done = {}
    out = tmp_path / "join"

    killer = signal_at_tick(out, "m1", 50, signal.SIGKILL, done, "killed")
    summary, d = run(
        tmp_path, "join", [node("m1", lang, extra=again), node("m2")], top="ticks = 300\npace = 1\n"
    )
    done["summary"] = summary
    killer.join()
    assert "killed" in done, "m1 was not killed"
    assert summary["status"] == "completed", summary["error"]
    assert summary["restarts"] == {"m1": 1}
    assert summary["nodes"]["m1"]["status"] == "finished"
    assert summary["nodes"]["m1"]["exit_code"] == 0
    ticks = list(recording.load(d)["m1.state"]["tick"])
    assert ticks[:50] == list(range(50)) and ticks[-1] == 299  # before the kill, to the end
    gap = [t for t in range(300) if t not in ticks]
    assert gap and gap == list(range(gap[0], gap[-1] + 1))  # one outage, then every tick
    assert list(recording.load(d)["m2.state"]["tick"]) == list(range(300))


C_ASAN = BUILD / "polyglot" / "c-asan" / "blacklion-c-oscillator"


@pytest.mark.parametrize("how", ["completed", "refused config"])
def test_the_c_node_leaks_nothing_under_leak_sanitizer(how, tmp_path):
    """The C node built with AddressSanitizer (make bindings): a whole run, and a run its bad
    config fails, end with no leak of the C API (LeakSanitizer's exit code would be 23)."""
    if not C_ASAN.is_file():
        pytest.skip(f"{C_ASAN} is not built: run `make bindings`")
    ldd = subprocess.run(["ldd", str(C_ASAN)], capture_output=True, text=True).stdout
    assert "libasan" in ldd  # the sanitizer is in: a leak would fail the node
    cfg = '{ me = "m1", other = "m2", x0_m = 1.0' + (
        ", bogus = 1 }" if how != "completed" else " }"
    )
    asan = (
        f"command = {json.dumps([str(C_ASAN)])}\n"
        'env = { ASAN_OPTIONS = "detect_leaks=1:exitcode=23" }\n'
        f"config = {cfg}\n"
    )
    summary, d = run(tmp_path, "asan", ['[[nodes]]\nname = "m1"\n' + asan, node("m2")])
    log = (d / "logs" / "m1.log").read_text()
    assert "LeakSanitizer" not in log and "AddressSanitizer" not in log, log[-3000:]
    if how == "completed":
        assert summary["status"] == "completed", summary["error"]
        assert summary["nodes"]["m1"]["exit_code"] == 0
    else:
        assert summary["status"] == "failed" and "bogus" in summary["error"]
        assert summary["nodes"]["m1"]["exit_code"] == 1


CURVE = ["c", "cpp", "java", "rust"]  # Go's zmq4 has no CURVE: its refusal is in go's own tests
ASYNC_GROUNDS = {  # twins of the C++ test node's ground role; config broken = true: broken-ground
    "go": BUILD / "go" / "blacklion-go-ground",
    "java": BUILD / "java" / "blacklion-java-ground",
    "rust": BUILD / "rust" / "blacklion-rust-ground",
}
CPP_TEST_NODE = (  # tests/test_cpp_interop.py's TEST_NODE: the reference ground (--role ground)
    Path(os.environ.get("BLACKLION_CPP_BUILD", ROOT / "build" / "cpp"))
    / "tests"
    / "blacklion-test-node"
)
LISTENERS = {
    "c": BUILD / "polyglot" / "c" / "blacklion-c-listener",
    "go": BUILD / "go" / "blacklion-go-listener",
    "java": BUILD / "java" / "blacklion-java-listener",
    "rust": BUILD / "rust" / "blacklion-rust-listener",
}


@pytest.mark.parametrize("lang", CURVE, indirect=True)
def test_a_curve_run_records_the_python_bytes(lang, python_runs, tmp_path):
    top = "ticks = 200\n[security]\ncurve = true\n"
    summary, d = run(tmp_path, "curve", [node("m1", lang), node("m2")], top=top)
    assert summary["status"] == "completed", summary["error"]
    assert summary["control_server"] == "libzmq"  # CURVE is libzmq's at the controller
    assert summary["nodes"]["m1"]["exit_code"] == 0
    assert (d / "recording.blr").read_bytes() == python_runs["plain"]


@pytest.mark.parametrize("lang", sorted(LISTENERS), indirect=True)
def test_a_listener_hears_the_run_and_is_never_waited_for(lang, tmp_path):
    if not LISTENERS[lang].is_file():
        pytest.skip(f"{LISTENERS[lang]} is not built: run `make bindings`")
    cmd = json.dumps([str(LISTENERS[lang]), "--kind", "listener"])
    listener = (
        f'[[nodes]]\nname = "viz"\nkind = "listener"\ncommand = {cmd}\n'
        'config = { names = ["m1.state", "m2.state"] }\n'
    )
    # paced (1 s of wall time): a listener's feed is lossy, and a run over in 0.08 s gave a
    # listener that joined late its last frames only (one name), under load
    top = "ticks = 400\npace = 4\n"
    summary, d = run(tmp_path, "listen", [node("m1", lang), node("m2"), listener], top)
    assert summary["status"] == "completed", summary["error"]
    assert summary["nodes"]["viz"]["exit_code"] == 0
    line = [x for x in (d / "logs" / "viz.log").read_text().splitlines() if x.startswith("{")]
    out = json.loads(line[-1])
    assert out["reason"] == "completed"
    assert set(out["got"]) == {"m1.state", "m2.state"}
    assert 0 < out["got"]["m1.state"] <= 400 and out["newest_tick"] <= 399
    assert 0 < out["steps"] <= 400


def ground_ring(tmp_path, name, command, top="ticks = 200\n", **config):
    """The Python oscillator pair and an async ground node run by ``command``, which sends
    ground.cmd at 0.3 s and 0.7 s (recorded: no node wants it) and receives m1.state;
    (summary, run dir, the ground's report)."""
    report = tmp_path / f"{name}-ground.json"
    cfg = {"subscribe": ["m1.state"], "at_s": [0.3, 0.7], "report": str(report), **config}
    ground = (
        f'[[nodes]]\nname = "ground"\nkind = "async"\ncommand = {json.dumps(command)}\n'
        "config = { " + ", ".join(f"{k} = {json.dumps(v)}" for k, v in cfg.items()) + " }\n"
    )
    top = f'{top}[recording]\nnames = ["m1.state", "m2.state", "ground.cmd"]\n'
    summary, d = run(tmp_path, name, [node("m1"), node("m2"), ground], top=top)
    return summary, d, json.loads(report.read_text()) if report.exists() else None


@pytest.fixture(scope="module")
def cpp_ground_run(tmp_path_factory):
    """The ring with the C++ test node's ground role: the bytes every language's ground records."""
    if not CPP_TEST_NODE.is_file():
        pytest.skip(f"{CPP_TEST_NODE} is not built: run `make cpp`")
    tmp = tmp_path_factory.mktemp("cpp-ground")
    summary, d, report = ground_ring(tmp, "cpp", [str(CPP_TEST_NODE), "--role", "ground"])
    assert summary["status"] == "completed", summary["error"]
    return (d / "recording.blr").read_bytes(), report


@pytest.fixture
def ground(lang):
    """The language's async ground node (ASYNC_GROUNDS), skipped if it is not built."""
    if not ASYNC_GROUNDS[lang].is_file():
        pytest.skip(f"{ASYNC_GROUNDS[lang]} is not built: run `make bindings`")
    return ASYNC_GROUNDS[lang]


@pytest.mark.parametrize("lang", sorted(ASYNC_GROUNDS), indirect=True)
def test_an_async_ground_sends_in_lock_step_and_records_the_cpp_grounds_bytes(
    lang, ground, cpp_ground_run, tmp_path
):
    from blacklion import recording

    summary, d, report = ground_ring(tmp_path, lang, [str(ground)])
    assert summary["status"] == "completed", summary["error"]
    assert summary["nodes"]["ground"]["language"].startswith(LANGUAGE[lang])
    assert all(n["exit_code"] == 0 for n in summary["nodes"].values()), summary["nodes"]
    seen = summary["ticks"]  # m1.state, every tick
    assert report == {"reason": "completed", "seen": seen, "sent_at_ns": [300_000_000, 700_000_000]}
    assert report == cpp_ground_run[1]
    cmd = recording.load(d)["ground.cmd"]
    assert list(cmd["tick"]) == [30, 70] and list(cmd["sim_time_ns"]) == [300_000_000, 700_000_000]
    assert list(cmd["position_m"]) == [0.0, 1.0] and list(cmd["velocity_m_s"]) == [0.3, 0.7]
    assert (d / "recording.blr").read_bytes() == cpp_ground_run[0]


@pytest.mark.parametrize("lang", sorted(ASYNC_GROUNDS), indirect=True)
def test_a_failing_async_application_is_a_node_failure_naming_it(lang, ground, tmp_path):
    summary, _, report = ground_ring(tmp_path, lang, [str(ground)], broken=True)
    assert summary["status"] == "failed"
    assert "node 'ground' failed" in summary["error"], summary["error"]
    assert "the application failed" in summary["error"] and "ground script bug" in summary["error"]
    assert summary["nodes"]["ground"]["exit_code"] == 1
    assert report is None


GROUND_COMMANDS = {  # every language's ground: ASYNC_GROUNDS and the C++ reference's role
    **{lang: [str(path)] for lang, path in ASYNC_GROUNDS.items()},
    "cpp": [str(CPP_TEST_NODE), "--role", "ground"],
}


@pytest.mark.parametrize("who", sorted(GROUND_COMMANDS))
def test_an_async_ground_refuses_a_misspelt_config_key_naming_it(who, tmp_path):
    """Each language's ground refuses keys it does not know in the words of Go's DecodeConfig
    and the Python node types: the first unknown key (sorted), then the known keys sorted."""
    command = GROUND_COMMANDS[who]
    if not Path(command[0]).is_file():
        pytest.skip(f"{command[0]} is not built: run `make bindings` (C++: `make cpp`)")
    summary, _, report = ground_ring(tmp_path, who, command, reprot="x", publsh="ground.cmd")
    assert summary["status"] == "failed"
    assert "node 'ground' failed" in summary["error"], summary["error"]
    known = "at_s, broken, publish, report, subscribe"
    assert f"config.publsh: unknown key (known: {known})" in summary["error"], summary["error"]
    assert summary["nodes"]["ground"]["exit_code"] == 1
    assert report is None


@pytest.mark.parametrize("lang", sorted(ASYNC_GROUNDS), indirect=True)
def test_sigterm_ends_an_async_node_and_its_application_exit_143(lang, ground, tmp_path):
    """SIGTERM to the async node mid-run (paced): the Delegate ends, the application's
    wait_until returns false with the reason, and the node exits 143."""

    out, done = tmp_path / lang, {}

    t = signal_at_tick(out, "ground", 40, signal.SIGTERM, done, "terminated")
    summary, d, report = ground_ring(tmp_path, lang, [str(ground)], top="ticks = 600\npace = 1\n")
    done["summary"] = summary
    t.join()
    assert "terminated" in done, "the ground was not terminated"
    assert summary["status"] == "failed" and summary["ticks"] < 600
    assert summary["nodes"]["ground"]["exit_code"] == 143
    assert "terminated by SIGTERM" in (d / "logs" / "ground.log").read_text()
    assert report["reason"] == "aborted: terminated"
    assert report["sent_at_ns"] == [300_000_000, 700_000_000][: len(report["sent_at_ns"])]


def test_sigterm_exits_143(lang, tmp_path, procs):
    _, a = _ticking_by_hand(lang, tmp_path, procs)
    a.send_signal(signal.SIGTERM)
    assert a.wait(20) == 143
    assert "terminated by SIGTERM" in a.stderr.read()


NULL_NODES = {  # bench/delegates.py's node in each language that has one
    "go": BUILD / "go" / "blacklion-go-null-node",
    "java": BUILD / "java" / "blacklion-java-null-node",
    "rust": BUILD / "rust" / "blacklion-rust-null-node",
}


def null_ring(tmp_path, name, lang=None, env=""):
    """A three-node null-node ring, n0 and n2 in ``lang`` (None: all Python)."""
    nodes = []
    for i in range(3):
        how = 'type = "null"'
        if lang and i != 1:
            how = f"command = {json.dumps([str(NULL_NODES[lang])])}{env}"
        cfg = f'{{ payload_bytes = 16, subscribe = ["n{(i - 1) % 3}.out"] }}'
        nodes.append(f'[[nodes]]\nname = "n{i}"\n{how}\nconfig = {cfg}\n')
    return run(tmp_path, name, nodes, top="ticks = 50\n")


@pytest.mark.parametrize("lang", sorted(NULL_NODES), indirect=True)
def test_the_null_node_records_the_python_null_nodes_bytes(lang, tmp_path):
    if not NULL_NODES[lang].is_file():
        pytest.skip(f"{NULL_NODES[lang]} is not built: run `make bindings`")
    summary, d = null_ring(tmp_path, "py")
    assert summary["status"] == "completed", summary["error"]
    python = (d / "recording.blr").read_bytes()
    summary, d = null_ring(tmp_path, lang, lang)
    assert summary["status"] == "completed", summary["error"]
    assert summary["nodes"]["n0"]["language"].startswith(LANGUAGE[lang])
    assert (d / "recording.blr").read_bytes() == python


@pytest.mark.parametrize("lang", sorted(NULL_NODES), indirect=True)
def test_the_null_node_refuses_an_unknown_config_key(lang, tmp_path):
    if not NULL_NODES[lang].is_file():
        pytest.skip(f"{NULL_NODES[lang]} is not built: run `make bindings`")
    cmd = json.dumps([str(NULL_NODES[lang])])
    bad = f'[[nodes]]\nname = "n0"\ncommand = {cmd}\nconfig = {{ payload = 1 }}\n'
    summary, _ = run(tmp_path, "bad", [bad], top="ticks = 5\n")
    assert summary["status"] == "failed" and "config.payload: unknown key" in summary["error"]
    assert summary["nodes"]["n0"]["exit_code"] == 1


def _controller(tmp_path, nodes_toml, top):
    """`blacklion controller` for nodes started by hand, on a free port."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = tmp_path / "ext.toml"
    p.write_text(f"{top}[controller]\nport = {port}\n" + nodes_toml)
    ctl = subprocess.Popen(
        [sys.executable, "-m", "blacklion", "controller", str(p), "--out", str(tmp_path / "run")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    return ctl, f"tcp://127.0.0.1:{port}"


def _ticking_by_hand(lang, tmp_path, procs):
    """``blacklion controller`` and the language's node started by hand, once the run's first
    tick is recorded: (controller, node)."""
    ext = '[[nodes]]\nname = "m1"\n' + EXTERNAL + 'config = { me = "m1", other = "m1" }\n'
    ctl, addr = _controller(tmp_path, ext, "dt = 0.1\nduration = 10\npace = 0.01\n")
    procs.append(ctl)
    a = _proc(lang, "--controller", addr, "--name", "m1")
    procs.append(a)
    rec = tmp_path / "run" / "recording.blr"
    deadline = time.monotonic() + 30
    while not rec.exists() or rec.stat().st_size <= 8:
        assert time.monotonic() < deadline and a.poll() is None, a.stderr and a.stderr.read()
        time.sleep(0.05)
    return ctl, a


def _proc(lang, *args, env=None):
    return subprocess.Popen(
        [str(NODES[lang]), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
    )


def test_registration_refused_exits_2(lang, tmp_path, procs):
    ext = '[[nodes]]\nname = "m1"\n' + EXTERNAL
    ctl, addr = _controller(tmp_path, ext, "dt = 0.01\nticks = 5\n")
    procs.append(ctl)
    unknown = _proc(lang, "--controller", addr, "--name", "zz")
    procs.append(unknown)
    assert unknown.wait(30) == 2
    assert "'zz' is not in the scenario" in unknown.stderr.read()
    wrong = _proc(
        lang, "--controller", addr, "--name", "m1", env={"BLACKLION_NODE_TOKEN": "x" * 64}
    )
    procs.append(wrong)
    assert wrong.wait(30) == 2
    assert "refused by the controller" in wrong.stderr.read()


def test_a_dead_controller_is_noticed_exit_4(lang, tmp_path, procs):
    """The controller is SIGKILLed mid-run: the node gives up (the link's end or the
    heartbeat timeout), long before its 30 s idle timeout."""
    ctl, a = _ticking_by_hand(lang, tmp_path, procs)
    ctl.kill()
    ctl.wait()
    t0 = time.monotonic()
    assert a.wait(20) == 4
    assert time.monotonic() - t0 < 10


def test_a_stopped_node_is_named_by_the_heartbeat_timeout(lang, tmp_path, procs):
    """SIGSTOP the node between paced ticks (its link stays open): the controller's heartbeat
    timeout names it (the node declared heartbeats when it registered)."""
    ctl, a = _ticking_by_hand(lang, tmp_path, procs)
    a.send_signal(signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        assert ctl.wait(30) == 1
    finally:
        a.send_signal(signal.SIGCONT)
    assert time.monotonic() - t0 < 15
    error = json.loads((tmp_path / "run" / "summary.json").read_text())["error"]
    assert "node 'm1' went silent" in error and "heartbeat" in error, error


def test_go_module_tests_pass():
    """go test ./... (the shared vectors) — run here too when Go is installed."""
    if shutil.which("go") is None or not (ROOT / "bindings/go/pb").is_dir():
        pytest.skip("go or bindings/go/pb missing: run `make bindings`")
    r = subprocess.run(
        ["go", "test", "-count=1", "./..."],
        cwd=ROOT / "bindings/go",
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
