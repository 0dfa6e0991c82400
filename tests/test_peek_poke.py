"""Peek and poke while halted: Router variables (Python and C++), through the controller.

Real runs (controller + node processes); the halt comes from a breakpoint, the ctl status is
polled with a deadline. A poke is an input to the run: it changes what follows, and it is in
the recording (controller.pokes).
"""

from __future__ import annotations

import json

import pytest
from conftest import ROOT, TESTS
from test_ctl import connect, finish, start

from blacklion import recording
from blacklion.controller.ctl import Client

CPP_TEST_NODE = ROOT / "build" / "cpp" / "tests" / "blacklion-test-node"


def scenario(tmp_path, name, node_a: str, ticks=30, extra=""):
    p = tmp_path / f"{name}.toml"
    p.write_text(
        f"""
name = "{name}"
dt = 0.01
ticks = {ticks}
seed = 1
[controller]
port = 0
[[breakpoints]]
at = 0.1
{extra}
{node_a}
[[nodes]]
name = "b"
router = "routers_for_tests:Reporter"
config = {{ subscribe = ["a.x"] }}
env = {{ PYTHONPATH = "{TESTS}" }}
"""
    )
    return p


PY_A = f"""[[nodes]]
name = "a"
router = "routers_for_tests:Counter"
env = {{ PYTHONPATH = "{TESTS}" }}
"""


@pytest.fixture
def procs():
    started = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
            p.wait()


def run_halted(tmp_path, procs, name, node_a, **kw) -> tuple[Client, object, object]:
    path = scenario(tmp_path, name, node_a, **kw)
    out = tmp_path / f"{name}-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    assert c.wait_halted()["tick"] == 10
    return c, p, out


def positions(out) -> dict[int, float]:
    df = recording.load(out)["a.x"]
    return dict(zip(df["tick"], df["position_m"], strict=True))


def test_python_router_peek_poke_changes_the_run_and_is_recorded(tmp_path, procs):
    c, p, out = run_halted(tmp_path, procs, "py", PY_A)
    vs = {v["name"]: v for v in c("vars", node="a")["variables"]}
    assert vs["x"] == {"name": "x", "type": "float64", "value": "10.0", "writable": True}
    assert vs["ticks"]["writable"] is False and vs["n"]["type"] == "int64"
    assert vs["enabled"]["value"] == "true" and vs["label"]["type"] == "string"
    assert c("peek", node="a", variable="x")["value"] == "10.0"
    r = c("poke", node="a", variable="x", value="100")
    assert r == {"ok": True, "node": "a", "op": "poke", "variable": "x", "type": "float64",
                 "value": "100.0"}  # fmt: skip
    assert c("poke", node="a", variable="n", value="0x10")["value"] == "16"
    assert c("poke", node="a", variable="label", value="poked")["value"] == "poked"
    # clear errors; the run goes on
    e = c("poke", node="a", variable="x", value="abc")
    assert not e["ok"] and e["error"] == (
        "bad value type: variable 'x' is float64, 'abc' is not a float64"
    )
    assert c("poke", node="a", variable="ticks", value="1")["error"] == (
        "variable 'ticks' is read-only"
    )
    assert (
        "no variable 'y' (variables: enabled, label, n, rate, ticks, x)"
        in c("peek", node="a", variable="y")["error"]
    )
    assert c("peek", node="b", variable="x")["error"].startswith("no variable 'x'")
    assert c("status")["pokes"] == 5  # refused pokes are recorded too: they were asked for
    c("step", n=5)
    c.wait_halted()
    assert c("poke", node="a", variable="enabled", value="false")["value"] == "false"
    assert c("resume")["ok"]
    assert finish(p)["rc"] == 0
    x = positions(out)
    # tick 10's data went out before the halt (early publish); the step of tick 10 starts from
    # the poked x: 100 + 1 at tick 11, ...; the step of tick 15 already runs disabled
    assert x[10] == 10.0 and x[11] == 101.0 and x[15] == 105.0
    assert x[16] == 105.0 and x[29] == 105.0
    pokes = recording.load(out)["controller.pokes"]
    assert list(pokes["tick"]) == [10] * 5 + [15]
    first = pokes.iloc[0]
    assert (first.node, first.variable, first.value, first.ok, first.result) == (
        "a", "x", "100", True, "100.0"
    )  # fmt: skip
    assert pokes.iloc[3].ok == False and "not a float64" in pokes.iloc[3].result  # noqa: E712
    summary = json.loads((out / "summary.json").read_text())
    assert any("poke a.x = '100': ok" in line for line in summary["controller_log"])


def test_same_pokes_same_recording(tmp_path, procs):
    """Two runs with the same pokes at the same tick: identical recordings."""
    blobs = []
    for i in range(2):
        c, p, out = run_halted(tmp_path, procs, f"rep{i}", PY_A, ticks=15)
        assert c("poke", node="a", variable="rate", value="0.25")["ok"]
        assert c("resume")["ok"]
        assert finish(p)["rc"] == 0
        blobs.append((out / "recording.blr").read_bytes())
    assert blobs[0] == blobs[1]
    assert positions(out)[14] == 10.0 + 4 * 0.25


@pytest.mark.skipif(not CPP_TEST_NODE.exists(), reason="make cpp first")
def test_cpp_router_peek_poke(tmp_path, procs):
    node_a = f"""[[nodes]]
name = "a"
command = ["{CPP_TEST_NODE}", "--role", "counter"]
"""
    c, p, out = run_halted(tmp_path, procs, "cpp", node_a)
    vs = {v["name"]: v for v in c("vars", node="a")["variables"]}
    assert vs["x"]["type"] == "float64" and vs["x"]["value"] == "10"
    assert vs["ticks"]["writable"] is False and vs["enabled"]["type"] == "bool"
    assert c("peek", node="a", variable="x")["value"] == "10"
    assert c("poke", node="a", variable="x", value="100")["value"] == "100"
    assert c("poke", node="a", variable="n", value="-3")["value"] == "-3"
    e = c("poke", node="a", variable="n", value="1.5")
    assert e["error"] == "bad value type: variable 'n' is int64, '1.5' is not a int64"
    assert c("poke", node="a", variable="ticks", value="1")["error"] == (
        "variable 'ticks' is read-only"
    )
    assert c("peek", node="a", variable="nope")["error"].startswith("no variable 'nope'")
    assert c("resume")["ok"]
    assert finish(p)["rc"] == 0
    x = positions(out)
    assert x[10] == 10.0 and x[11] == 101.0 and x[29] == 119.0
    assert len(recording.load(out)["controller.pokes"]) == 4
