"""engine = "cpp": Python Routers on the C++ Delegate (src/blacklion/cpp_engine.py,
cpp/python/delegate_module.cpp). Real runs: the same scenario on either engine, or on both at
once, records the same bytes and delivers the same messages; a failing Python callback fails
the node as on the Python Delegate."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import EXTERNAL, ROOT, TESTS, build_cpp
from google.protobuf import descriptor_pb2
from test_cpp_interop import run as interop_run
from test_runs import _toml_inline, external_controller
from test_runs import node as runs_node

from blacklion import native, recording, runner, scenario

ENV = f'env = {{ PYTHONPATH = "{TESTS}" }}'
BUILD = ROOT / "build" / "cpp"


@pytest.fixture(scope="session")
def cpp_engine():
    """The extension module _delegate, built (incrementally) if needed."""
    build_cpp("_delegate", "_tick_engine")
    # imported in this process, which also runs controllers with _tick_engine: both sit on
    # one shared libblacklion_python.so (cpp/python/CMakeLists.txt)
    native.load("_delegate")
    native.load("_tick_engine")


def node(name, engine, router="routers_for_tests:Reporter", kind=None, **config):
    return runs_node(name, router, kind, table=f'engine = "{engine}"', **config)


def null_node(name, engine, **config):
    return f'[[nodes]]\nname = "{name}"\ntype = "null"\nengine = "{engine}"\nconfig = {_toml_inline(config)}\n'


def run(tmp_path, transport, nodes, name="run", dt=0.01, duration=2.0, controller=""):
    """test_cpp_interop's run, with this file's shorter ticks."""
    return interop_run(tmp_path, transport, nodes, name, dt, duration, controller=controller)


def ring(tmp_path, engines, tag):
    """Three null nodes in a ring, two Reporters in a pair, a listener and a lock-stepped async
    application; engines[i] is the engine of the i-th node."""
    rep = {n: str(tmp_path / f"{tag}-{n}.json") for n in ("r1", "r2", "viz", "ground")}
    e = iter(engines)
    return [
        null_node("n1", next(e), subscribe=["n3.out"]),
        null_node("n2", next(e), subscribe=["n1.out"]),
        null_node("n3", next(e), subscribe=["n2.out"], payload_bytes=200),
        node("r1", next(e), subscribe=["r2.x", "ground.cmd"], report=rep["r1"]),
        node("r2", next(e), subscribe=["r1.x"], report=rep["r2"]),
        node(
            "viz",
            next(e),
            "routers_for_tests:Viz",
            "listener",
            subscribe=["r1.x"],
            report=rep["viz"],
        ),
        node(
            "ground",
            next(e),
            "routers_for_tests:Ground",
            subscribe=["r1.x"],
            at_s=[0.3, 1.1],
            report=rep["ground"],
        ),
    ]


def _schema_files(run_dir):
    fds = descriptor_pb2.FileDescriptorSet.FromString((run_dir / "schema.binpb").read_bytes())
    return sorted(f.SerializeToString(deterministic=True) for f in fds.file)


def reports(tmp_path, tag):
    return {
        n: json.loads((tmp_path / f"{tag}-{n}.json").read_text())
        for n in ("r1", "r2", "viz", "ground")
    }


@pytest.mark.parametrize("transport", ["unix", "tcp"])
def test_a_ring_on_the_cpp_engine_records_what_the_python_engine_does(
    cpp_engine, tmp_path, transport
):
    base, base_dir = run(tmp_path, transport, ring(tmp_path, ["python"] * 7, "py"), name="py")
    assert base["status"] == "completed", base["error"]
    summary, run_dir = run(tmp_path, transport, ring(tmp_path, ["cpp"] * 7, "cpp"), name="cpp")
    assert summary["status"] == "completed", summary["error"]
    assert summary["ticks"] == 200
    for n, info in summary["nodes"].items():
        assert info["exit_code"] == 0, (n, info)
        assert info["language"].startswith("python") and "(engine cpp)" in info["language"], info
    assert "engine" not in base["nodes"]["n1"]["language"]
    assert (run_dir / "recording.blr").read_bytes() == (base_dir / "recording.blr").read_bytes()
    # the same descriptors (the C++ side rebuilt them from Python's): as files, in any order
    # (the controller writes them in the order the MatchReplies arrive)
    assert _schema_files(run_dir) == _schema_files(base_dir)
    py, cpp = reports(tmp_path, "py"), reports(tmp_path, "cpp")
    # route_in got the same messages with the same meta, in the same order, on both engines
    for n in ("r1", "r2"):
        assert cpp[n] == py[n], n
        assert cpp[n]["reason"] == "completed" and cpp[n]["ticks"] == 200
    assert [g[0] for g in cpp["r2"]["got"]] == list(range(200))
    # the async application's commands went out at the same ticks (lock-step)
    assert cpp["ground"] == py["ground"] == {"reason": "completed", "seen": 200}
    cmds = [g for g in cpp["r1"]["got"] if g[1] == "ground.cmd"]
    assert [c[0] for c in cmds] == [30, 110] and [c[3] for c in cmds] == [0.0, 1.0]
    assert cpp["viz"]["reason"] == "completed" and cpp["viz"]["count"] > 0
    data = recording.load(run_dir)
    assert list(data["n3.out"]["tick"]) == list(range(200))


def test_a_mixed_ring_of_both_engines_records_the_same_bytes(cpp_engine, tmp_path):
    base, base_dir = run(tmp_path, "ipc", ring(tmp_path, ["python"] * 7, "py"), name="py")
    assert base["status"] == "completed", base["error"]
    mixed = ["cpp", "python", "cpp", "python", "cpp", "cpp", "python"]
    summary, run_dir = run(
        tmp_path, "unix", ring(tmp_path, mixed, "mix"), name="mix", controller="spin_us = 100"
    )
    assert summary["status"] == "completed", summary["error"]
    on_cpp = sorted(n for n, i in summary["nodes"].items() if "(engine cpp)" in i["language"])
    assert on_cpp == ["n1", "n3", "r2", "viz"]
    assert (run_dir / "recording.blr").read_bytes() == (base_dir / "recording.blr").read_bytes()
    py, mix = reports(tmp_path, "py"), reports(tmp_path, "mix")
    assert mix["r1"] == py["r1"] and mix["r2"] == py["r2"] and mix["ground"] == py["ground"]


def test_a_raising_router_fails_its_node_with_the_python_traceback(cpp_engine, tmp_path):
    nodes = [
        node("a", "python", subscribe=["b.x"]),
        node("b", "cpp", subscribe=["a.x"], fail_at=4, report=str(tmp_path / "b.json")),
    ]
    summary, run_dir = run(tmp_path, "ipc", nodes, dt=0.1, duration=2.0)
    assert summary["status"] == "failed"
    assert "node 'b'" in summary["error"] and "boom at tick 4" in summary["error"]
    # what the controller got is Python's traceback, as from the Python Delegate
    assert "Traceback (most recent call last)" in summary["error"], summary["error"]
    assert "RuntimeError: boom at tick 4" in summary["error"]
    assert "std::" not in summary["error"]
    assert summary["nodes"]["b"]["exit_code"] == 1 and summary["nodes"]["a"]["exit_code"] == 3
    assert summary["ticks"] == 4
    b = json.loads((tmp_path / "b.json").read_text())
    assert b["reason"] == "aborted: RuntimeError: boom at tick 4"
    assert "RuntimeError: boom at tick 4" in (run_dir / "logs" / "b.log").read_text()
    assert len(recording.load(run_dir)["a.x"]) >= 4


def test_a_failing_async_application_on_the_cpp_engine_is_a_node_failure(cpp_engine, tmp_path):
    nodes = [
        node("a", "python", subscribe=["ground.cmd"]),
        node("ground", "cpp", "routers_for_tests:BrokenGround", report=str(tmp_path / "g.json")),
    ]
    summary, _ = run(tmp_path, "tcp", nodes, dt=0.1, duration=2.0)
    assert summary["status"] == "failed"
    assert "node 'ground'" in summary["error"] and "ground script bug" in summary["error"]
    assert summary["nodes"]["ground"]["exit_code"] == 1


@pytest.mark.parametrize(
    "extra, words",
    [
        ('engine = "rust"', "must be one of 'python', 'cpp', 'auto' (got 'rust')"),
        ("engine = 3", "must be str"),
    ],
)
def test_a_bad_engine_names_the_file_and_the_field(tmp_path, extra, words):
    p = tmp_path / "bad.toml"
    p.write_text(f'dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\ntype = "null"\n{extra}\n')
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.load(p)
    msg = str(e.value)
    assert msg.startswith(str(p)) and ": nodes[0].engine: " in msg and words in msg, msg


def test_an_external_node_cannot_be_given_an_engine(tmp_path):
    p = tmp_path / "ext.toml"
    p.write_text('dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\n' + EXTERNAL + 'engine = "cpp"\n')
    with pytest.raises(scenario.ScenarioError, match=r"nodes\[0\]\.engine: .*--engine cpp"):
        scenario.load(p)


def test_the_runner_starts_a_cpp_engine_node_with_engine_cpp(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\ntype = "null"\nengine = "cpp"\n')
    s = scenario.load(p)
    cmd = runner.node_command(s.nodes[0], "tcp://127.0.0.1:1")
    assert cmd[cmd.index("--engine") + 1] == "cpp"
    assert runner.node_env(s.nodes[0], s, "tcp://127.0.0.1:1")["BLACKLION_ENGINE"] == "cpp"
    # unset: the environment's (BLACKLION_ENGINE, else python); a set "python" wins over it
    p.write_text('dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\ntype = "null"\n')
    s = scenario.load(p)
    assert s.nodes[0].engine is None
    assert "--engine" not in runner.node_command(s.nodes[0], "tcp://127.0.0.1:1")
    p.write_text(
        'dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\ntype = "null"\nengine = "python"\n'
    )
    s = scenario.load(p)
    cmd = runner.node_command(s.nodes[0], "tcp://127.0.0.1:1")
    assert cmd[cmd.index("--engine") + 1] == "python"


def test_sigterm_ends_a_cpp_engine_node_cleanly(cpp_engine, tmp_path):
    """The runner's SIGTERM (or anybody's) wakes the C++ Delegate in its wait: finish is called
    with "aborted: terminated" and the process exits 143, as on the Python Delegate."""
    rep = tmp_path / "a.json"
    p = tmp_path / "s.toml"
    p.write_text(
        "dt = 0.1\nduration = 1000\npace = 1\n"
        '[controller]\ntransport = "ipc"\nport = 0\n'
        + node("a", "cpp", report=str(rep))
        + node("b", "python", subscribe=["a.x"])
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "blacklion", "run", str(p), "--out", str(tmp_path / "run")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "PYTHONPATH": str(TESTS)},
        start_new_session=True,
    )
    try:
        pids = tmp_path / "run" / "pids.json"
        deadline = time.monotonic() + 60
        a_pid = None
        while time.monotonic() < deadline and a_pid is None:
            if pids.exists():
                try:
                    a_pid = json.loads(pids.read_text()).get("nodes", {}).get("a")
                except json.JSONDecodeError:
                    pass
            if a_pid is None:
                time.sleep(0.05)
        assert a_pid, "node a never started"
        # wait until it ticks: the recording grows
        blr = tmp_path / "run" / "recording.blr"
        while time.monotonic() < deadline and (not blr.exists() or blr.stat().st_size < 200):
            time.sleep(0.05)
        os.kill(a_pid, signal.SIGTERM)
        proc.wait(60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["nodes"]["a"]["exit_code"] == 143, summary["nodes"]
    assert json.loads(rep.read_text())["reason"] == "aborted: terminated"


def test_peek_and_poke_a_router_on_the_cpp_engine(cpp_engine, tmp_path, procs):
    """The C++ Delegate answers blacklion ctl's vars/peek/poke from the Python Router's
    variables, with the same texts (errors too) as the Python Delegate; the same pokes give the
    same recording on both engines."""
    from test_ctl import finish
    from test_peek_poke import PY_A, positions, run_halted

    blobs = {}
    for engine in ("python", "cpp"):
        node_a = PY_A.replace('name = "a"\n', f'name = "a"\nengine = "{engine}"\n')
        c, p, out = run_halted(tmp_path, procs, f"pp-{engine}", node_a, ticks=20)
        vs = {v["name"]: v for v in c("vars", node="a")["variables"]}
        assert vs["x"] == {"name": "x", "type": "float64", "value": "10.0", "writable": True}
        assert vs["ticks"]["writable"] is False and vs["n"]["type"] == "int64"
        assert c("peek", node="a", variable="x")["value"] == "10.0"
        assert c("poke", node="a", variable="x", value="100")["value"] == "100.0"
        assert c("poke", node="a", variable="x", value="abc")["error"] == (
            "bad value type: variable 'x' is float64, 'abc' is not a float64"
        )
        assert c("poke", node="a", variable="ticks", value="1")["error"] == (
            "variable 'ticks' is read-only"
        )
        assert c("peek", node="a", variable="y")["error"].startswith("no variable 'y'")
        assert c("resume")["ok"]
        assert finish(p)["rc"] == 0
        summary = json.loads((out / "summary.json").read_text())
        assert ("(engine cpp)" in summary["nodes"]["a"]["language"]) == (engine == "cpp")
        x = positions(out)
        assert x[10] == 10.0 and x[11] == 101.0 and x[19] == 109.0
        blobs[engine] = (out / "recording.blr").read_bytes()
    assert blobs["cpp"] == blobs["python"]


def test_an_unset_engine_is_the_cpp_delegate_where_it_is_built(cpp_engine, tmp_path, monkeypatch):
    """engine unset, no BLACKLION_ENGINE: "auto", the C++ Delegate once `make cpp` built it,
    for a `type` node, a `router` node and a program of its own calling run_node; each log
    says which and why. A set "python" keeps the Python Delegate; both record the same."""
    monkeypatch.delenv("BLACKLION_ENGINE", raising=False)
    prog = tmp_path / "own.py"
    prog.write_text(
        "from blacklion import run_node\nfrom routers_for_tests import Reporter\n"
        "run_node(Reporter)\n"
    )
    blobs = {}
    for engine in ("auto", "python"):
        pin = "" if engine == "auto" else f'engine = "{engine}"\n'
        nodes = [
            f'[[nodes]]\nname = "n"\ntype = "null"\n{pin}config = {{ subscribe = [] }}\n',
            runs_node("r", table=pin.strip(), subscribe=["own.x"], report=str(tmp_path / "r.json")),
            f'[[nodes]]\nname = "own"\ncommand = ["{sys.executable}", "{prog}"]\n{ENV}\n{pin}'
            'config = { subscribe = ["r.x"] }\n',
        ]
        summary, out = run(tmp_path, "unix", nodes, name=f"e-{engine}", duration=0.3)
        assert summary["status"] == "completed", summary["error"]
        for n in ("n", "r", "own"):
            assert ("(engine cpp)" in summary["nodes"][n]["language"]) == (engine == "auto"), n
            log = (out / "logs" / f"{n}.log").read_text()
            why = "engine auto: the C++ Delegate" if engine == "auto" else "engine python"
            assert f"{n}: {why}" in log, log
        blobs[engine] = (out / "recording.blr").read_bytes()
    assert blobs["auto"] == blobs["python"]


def test_without_the_compiled_module_auto_is_the_python_delegate(tmp_path):
    """A checkout without `make cpp`: an unset engine runs the node on the Python Delegate, and
    its log says why (an explicit cpp fails instead: the test below)."""
    ctl, addr = external_controller(tmp_path, ["a"])
    code = (
        "import sys, pathlib, blacklion.native as n; n._BUILD = pathlib.Path('/nonexistent'); "
        "from blacklion.cli import main; sys.exit(main(['node', '--controller', "
        f"'{addr}', '--name', 'a', '--type', 'null']))"
    )
    env = {
        k: v for k, v in os.environ.items() if k not in ("BLACKLION_NATIVE_DIR", "BLACKLION_ENGINE")
    }
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env
    )
    assert r.returncode == 0, r.stderr
    assert ctl.wait(60) == 0, ctl.stderr.read()
    assert (
        "a: engine auto: the Python Delegate, not the C++ one (the compiled module _delegate "
        "is not built" in r.stderr
    ), r.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert "engine cpp" not in summary["nodes"]["a"]["language"]


def test_without_the_compiled_module_the_node_says_to_build_it(tmp_path):
    code = (
        "import sys, pathlib, blacklion.native as n; n._BUILD = pathlib.Path('/nonexistent'); "
        "from blacklion.cli import main; sys.exit(main(['node', '--controller', "
        "'tcp://127.0.0.1:1', '--name', 'a', '--type', 'null', '--engine', 'cpp']))"
    )
    env = {k: v for k, v in os.environ.items() if k != "BLACKLION_NATIVE_DIR"}
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env
    )
    assert r.returncode == 1
    assert "--engine cpp: the compiled module _delegate is not built" in r.stderr, r.stderr
    assert "run `make cpp`" in r.stderr


def test_a_bad_blacklion_engine_is_a_usage_error():
    r = subprocess.run(
        [sys.executable, "-m", "blacklion", "node", "--controller", "tcp://127.0.0.1:1",
         "--name", "a", "--type", "null"],
        capture_output=True, text=True, timeout=60,
        env={**os.environ, "BLACKLION_ENGINE": "rust"},
    )  # fmt: skip
    assert r.returncode == 2
    assert "BLACKLION_ENGINE must be python, cpp or auto (got 'rust')" in r.stderr, r.stderr
    # a program of its own calling run_node: the same words, before it connects anywhere
    code = (
        "from blacklion import run_node; from routers_for_tests import Reporter; "
        "run_node(Reporter, 'a', 'tcp://127.0.0.1:1')"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
        env={**os.environ, "BLACKLION_ENGINE": "rust", "PYTHONPATH": str(TESTS)},
    )  # fmt: skip
    assert r.returncode == 1
    assert "run_node: BLACKLION_ENGINE must be python, cpp or auto (got 'rust')" in r.stderr
