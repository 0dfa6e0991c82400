"""The compiled tick engine (cpp/python/tick_engine_module.cpp): every run over unix, ipc and
tcp gives the same recording, counters and node reports with it as without it
(BLACKLION_TICK_ENGINE=0), also when it has to hand a tick back to the Python core in the
middle (a failure, a slow step, a listener, an async node)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from conftest import ROOT
from test_runs import go, node, oscillators, scen

from blacklion import native, recording

pytestmark = pytest.mark.skipif(
    not native.available("_tick_engine"), reason="the tick engine is not built: make cpp"
)
CPP_NULL = ROOT / "build" / "cpp" / "blacklion-null-node"
# over ipc and tcp the engine drives the controller's own ZMTP links (transports/zmtp.py);
# "ipc/libzmq": libzmq's control ROUTER instead (BLACKLION_ZMTP=0, as under CURVE), which the
# engine drives through pyzmq's socket (pyzmq built on the system libzmq)
TRANSPORTS = ["unix", "ipc", "tcp", "ipc/libzmq"]
CONTROL_SERVER = {"unix": "unix", "ipc": "zmtp", "tcp": "zmtp", "ipc/libzmq": "libzmq"}


@pytest.fixture
def control(monkeypatch):
    """The transport of a TRANSPORTS entry, with the control server it names."""

    def pick(entry: str) -> str:
        transport, _, server = entry.partition("/")
        if server == "libzmq":
            monkeypatch.setenv("BLACKLION_ZMTP", "0")
        return transport

    return pick


SAME = ("messages_recorded", "tock_frames", "rejected_control", "rejected_data", "rate_limited")


def twice(fn, *args, **kw):
    """``fn`` with the engine (default) and without it: [(result..., stats)] for both."""
    out = []
    for engine in ("1", "0"):
        os.environ["BLACKLION_TICK_ENGINE"] = engine
        try:
            out.append(fn(*args, name=f"engine{engine}", **kw))
        finally:
            del os.environ["BLACKLION_TICK_ENGINE"]
    return out


def stats(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())["stats"]


@pytest.mark.parametrize("transport", TRANSPORTS)
@pytest.mark.parametrize("spin_us", [0, 200])
def test_engine_records_the_same_bytes_as_python_ticks(tmp_path, control, transport, spin_us):
    # 5 ms slices: the 200 ticks take several, so slices run beside the records of the last
    (fast, fast_dir), (slow, slow_dir) = twice(
        oscillators, tmp_path, control(transport), spin_us=spin_us, engine_slice=0.005
    )
    for d in (fast_dir, slow_dir):
        summary = json.loads((d / "summary.json").read_text())
        assert summary["control_server"] == CONTROL_SERVER[transport]
    assert fast == slow and len(fast) > 10_000
    a, b = stats(fast_dir), stats(slow_dir)
    assert a["engine_ticks"] > 150 and b["engine_ticks"] == 0  # 200 ticks; a few in Python
    # slices after the first ran while the slice before was being recorded
    assert a["engine_slices_overlapped"] > 0 and b["engine_slices_overlapped"] == 0
    assert {k: a[k] for k in SAME} == {k: b[k] for k in SAME}
    nodes = lambda d: {  # noqa: E731
        n: v["ticks"] for n, v in json.loads((d / "summary.json").read_text())["nodes"].items()
    }
    assert nodes(fast_dir) == nodes(slow_dir)


def _ring(tmp_path, name, transport, extra_nodes=(), duration=3.0, **b_config):
    nodes = [
        node("a", subscribe=["b.x", "ground.cmd"], report=str(tmp_path / f"{name}-a.json")),
        node("b", subscribe=["a.x"], report=str(tmp_path / f"{name}-b.json"), **b_config),
        *extra_nodes,
    ]
    s = scen(tmp_path, transport, nodes, dt=0.01, duration=duration)
    summary, run_dir = go(s, tmp_path, name)
    reports = {
        n: json.loads((tmp_path / f"{name}-{n}.json").read_text())
        for n in ("a", "b")
        if (tmp_path / f"{name}-{n}.json").exists()
    }
    return summary, run_dir, reports


@pytest.mark.parametrize("transport", ["unix", "ipc"])
def test_listener_and_async_node_with_the_engine(tmp_path, transport):
    """Listener Ticks and the async ground's commands go through the Python core's ticks; the
    others run in the engine, and nothing differs."""

    def run(tmp_path, name):
        extra = [
            node("viz", "routers_for_tests:Viz", subscribe=["a.x", "b.x"],
                 report=str(tmp_path / f"{name}-viz.json")),
            node("ground", "routers_for_tests:Ground", subscribe=["a.x"], at_s=[0.5, 2.2],
                 report=str(tmp_path / f"{name}-g.json")),
        ]  # fmt: skip
        summary, run_dir, reports = _ring(tmp_path, name, transport, extra)
        assert summary["status"] == "completed", summary["error"]
        viz = json.loads((tmp_path / f"{name}-viz.json").read_text())
        assert viz["reason"] == "completed" and viz["count"] > 0
        return (run_dir / "recording.blr").read_bytes(), reports, run_dir

    (rec1, rep1, d1), (rec0, rep0, d0) = twice(run, tmp_path)
    assert rec1 == rec0 and rep1 == rep0
    assert [g[3] for g in rep1["a"]["got"] if g[1] == "ground.cmd"] == [0.0, 1.0]
    assert stats(d1)["engine_ticks"] > 100


@pytest.mark.parametrize("transport", ["unix", "ipc"])
def test_a_failure_mid_run_hands_the_tick_back(tmp_path, transport):
    """b raises in tick 120's step: its Error reaches the engine, which stops; the core
    replays the tick and drops b (on_failure = continue) exactly as without the engine."""

    def run(tmp_path, name):
        nodes = [
            node("a", subscribe=["b.x"], report=str(tmp_path / f"{name}-a.json")),
            node("b", subscribe=["a.x"], fail_at=120, table='on_failure = "continue"'),
        ]
        s = scen(tmp_path, transport, nodes, dt=0.01, duration=3.0)
        summary, run_dir = go(s, tmp_path, name)
        assert summary["status"] == "completed", summary["error"]
        assert list(summary["dropped_nodes"]) == ["b"]
        a = json.loads((tmp_path / f"{name}-a.json").read_text())
        return (run_dir / "recording.blr").read_bytes(), a, run_dir

    (rec1, a1, d1), (rec0, a0, d0) = twice(run, tmp_path)
    assert rec1 == rec0 and a1 == a0
    assert a1["ticks"] == 300 and a1["stale"][1:] == [["b.x"], "b"]
    # ticks 0..120: tick 120's b.x came early, inside b's Tock of tick 119
    assert list(recording.load(d1)["b.x"]["tick"]) == list(range(121))
    assert 0 < stats(d1)["engine_ticks"] < 120


@pytest.mark.parametrize("transport", ["unix", "ipc"])
def test_a_slow_step_hands_the_tick_back(tmp_path, transport):
    """A 150 ms step outlasts the engine's slice: the core takes the tick over mid-way
    (replaying the Tocks that came) and the engine resumes at the next boundary."""

    def run(tmp_path, name):
        summary, run_dir, reports = _ring(tmp_path, name, transport, slow_at=100)
        assert summary["status"] == "completed", summary["error"]
        return (run_dir / "recording.blr").read_bytes(), reports, run_dir

    (rec1, rep1, d1), (rec0, rep0, d0) = twice(run, tmp_path)
    assert rec1 == rec0 and rep1 == rep0
    assert [g[0] for g in rep1["b"]["got"]] == list(range(300))
    assert stats(d1)["engine_ticks"] > 250


@pytest.mark.skipif(not CPP_NULL.exists(), reason="make cpp")
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_cpp_and_python_null_nodes_with_the_engine(tmp_path, control, transport):
    transport = control(transport)

    def run(tmp_path, name):
        nodes = "".join(
            f'[[nodes]]\nname = "n{i}"\n'
            + (f'command = ["{CPP_NULL}"]\n' if i % 2 else 'type = "null"\n')
            + f'config = {{ subscribe = ["n{(i - 1) % 4}.out"], payload_bytes = 64 }}\n'
            for i in range(4)
        )
        s = scen(
            tmp_path,
            transport,
            [nodes],
            dt=0.001,
            duration=2.0,
            controller="spin_us = 100\nengine_slice = 0.005",  # many slice boundaries
        )
        summary, run_dir = go(s, tmp_path, name)
        assert summary["status"] == "completed", summary["error"]
        return (run_dir / "recording.blr").read_bytes(), run_dir

    (rec1, d1), (rec0, d0) = twice(run, tmp_path)
    assert rec1 == rec0 and len(recording.load(d1)["n0.out"]) == 2000
    assert stats(d1)["engine_ticks"] > 1900 and stats(d1)["engine_slices_overlapped"] > 10


def test_engine_slice_sets_how_long_the_engine_ticks_between_looks_at_the_rest(tmp_path):
    """[controller] engine_slice: the engine hands back to the loop after that much wall
    time. A 1 s slice runs the whole short run in one or two; 5 ms slices take many."""

    def run(slice_s):
        nodes = [
            f'[[nodes]]\nname = "n{i}"\ntype = "null"\n'
            f'config = {{ subscribe = ["n{1 - i}.out"], payload_bytes = 64 }}\n'
            for i in range(2)
        ]
        s = scen(
            tmp_path, "unix", nodes, dt=0.001, duration=1.0, controller=f"engine_slice = {slice_s}"
        )
        assert s.controller.engine_slice_s == slice_s
        summary, run_dir = go(s, tmp_path, f"slice{slice_s}")
        assert summary["status"] == "completed", summary["error"]
        return summary, (run_dir / "recording.blr").read_bytes()

    (long_, rec_long), (short, rec_short) = run(1.0), run(0.005)
    assert rec_long == rec_short
    n_long, n_short = long_["stats"]["engine_slices"], short["stats"]["engine_slices"]
    assert 1 <= n_long <= long_["tick_wall_s"] / 1.0 + 2
    assert n_short > 3 * n_long and short["stats"]["engine_ticks"] > 900


def test_an_oversized_tock_inside_the_engine_fails_the_node_as_without_it(tmp_path):
    """a's Tock of tick 149 carries a 100 kB message, above max_frame_bytes: the engine stops at
    its length, the core's reader rejects the frame and drops the link, and the run fails naming
    a — with the same recording and counters as without the engine."""

    def run(tmp_path, name):
        nodes = [
            node("a", "routers_for_tests:Swelling", subscribe=["b.blob"], big_at=150),
            node("b", "routers_for_tests:Swelling", subscribe=["a.blob"]),
        ]
        s = scen(
            tmp_path, "unix", nodes, dt=0.01, duration=3.0, controller="max_frame_bytes = 4096"
        )
        summary, run_dir = go(s, tmp_path, name)
        return summary, (run_dir / "recording.blr").read_bytes(), run_dir

    (s1, rec1, d1), (s0, rec0, d0) = twice(run, tmp_path)
    for s in (s1, s0):
        assert s["status"] == "failed" and "'a'" in s["error"], s["error"]
        assert s["stats"]["rejected_control"] == 1, (s1["stats"], s0["stats"])
    assert rec1 == rec0 and s1["ticks"] == s0["ticks"] == 149
    assert len(recording.load(d1)["a.blob"]) == 149
    assert 100 < stats(d1)["engine_ticks"] < 149


def test_a_live_halt_lands_between_engine_slices(tmp_path, procs):
    """blacklion ctl halt while the engine runs the ticks (unix, maximum pace): the halt lands
    at a tick boundary within a slice, step and resume work, and the recording equals an
    uninterrupted run's."""
    from test_ctl import connect, finish, scenario, start

    path = scenario(tmp_path, "live", ticks=20000, transport="unix")
    out = tmp_path / "live-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    c.wait(lambda st: st.get("phase") == "ticking" and st["tick"] > 200, 60, "ticking")
    assert c("halt")["ok"]
    st = c.wait_halted()
    k = st["tick"]
    assert 200 < k < 20000 and set(st["nodes"].values()) == {"ready"}
    assert c("step", n=3)["ok"]
    assert c.wait_halted()["tick"] == k + 3
    assert c("resume")["ok"]
    res = finish(p, 120)
    assert res["rc"] == 0, res["stderr"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] == 20000 and summary["stats"]["engine_ticks"] > 19000

    plain = tmp_path / "plain-run"
    p2 = start(path, plain)
    procs.append(p2)
    assert finish(p2, 120)["rc"] == 0
    assert (out / "recording.blr").read_bytes() == (plain / "recording.blr").read_bytes()


@pytest.mark.parametrize("transport", ["unix", "ipc"])
def test_a_rate_limited_tock_inside_the_engine_is_dropped_and_counted(tmp_path, transport):
    """max_control_rate far below the tick rate: the engine stops at the first frame over the
    budget, and the core drops and counts it; the lost Tock then fails the run at the Tock
    timeout, naming the node — as without the engine."""

    def run(tmp_path, name):
        nodes = [node("a", subscribe=["b.x"]), node("b", subscribe=["a.x"])]
        extra = "max_control_rate = 300"
        s = scen(tmp_path, transport, nodes, dt=0.001, duration=5.0, controller=extra)
        return go(s, tmp_path, name)[0]

    for summary in twice(run, tmp_path):
        assert summary["status"] == "failed", summary["error"]
        assert "no Tock from" in summary["error"], summary["error"]
        assert summary["stats"]["rate_limited"] >= 1
        # the 300-token bucket and its refill ran out before the run's 5000 ticks (when depends
        # on the tick rate: ~430 ticks at 1000 ticks/s, ~1200 at 400)
        assert 300 < summary["ticks"] < 5000


@pytest.mark.parametrize("transport", ["unix", "ipc"])
def test_the_engine_goes_on_without_a_failed_listener(tmp_path, transport):
    """The viz listener raises in its 3rd step (its Ticks come at most every 20 ms) and is
    dropped; the engine runs the rest of the run without it, and the recording and the nodes'
    reports are those of a run without the engine."""

    def run(tmp_path, name):
        viz = node("viz", "routers_for_tests:Viz", subscribe=["a.x"], fail_after=3,
                   table='required = false\non_failure = "continue"',
                   report=str(tmp_path / f"{name}-viz.json"))  # fmt: skip
        summary, run_dir, reports = _ring(tmp_path, name, transport, [viz], duration=30.0)
        assert summary["status"] == "completed", summary["error"]
        assert summary["nodes"]["viz"]["status"] == "failed", summary["nodes"]["viz"]
        return (run_dir / "recording.blr").read_bytes(), reports, run_dir

    (rec1, rep1, d1), (rec0, rep0, d0) = twice(run, tmp_path)
    assert rec1 == rec0 and rep1 == rep0
    assert stats(d1)["engine_ticks"] > 2500  # of 3000


def test_the_engine_drives_zeromq_only_on_pyzmqs_own_libzmq():
    """Compiled code may use a socket pyzmq made only if both call one libzmq: a binary
    pyzmq wheel's bundled copy would take a foreign pointer (native.shares_libzmq)."""
    engine = native.load("_tick_engine")
    assert native.shares_libzmq(engine)  # make setup builds pyzmq on the system libzmq

    class Elsewhere:
        @staticmethod
        def libzmq_path():
            return "/opt/other/libzmq.so.5"

    assert not native.shares_libzmq(Elsewhere)


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_scripted_pokes_between_engine_slices(tmp_path, control, transport):
    """[[pokes]] at ticks 100 and 200: the engine stops before each, the core pokes and ticks
    the tick that carries the poke's record (publisher "controller", which the engine does
    not file), and the engine takes the ticks after it — the recording of a run without it."""
    transport = control(transport)
    pokes = "".join(
        f'[[pokes]]\ntick = {t}\nnode = "a"\nvariable = "x"\nvalue = "{v}"\n'
        for t, v in ((100, "50"), (200, "-5"))
    )

    def run(tmp_path, name):
        nodes = [
            node("a", "routers_for_tests:Counter"),
            node("b", subscribe=["a.x"], report=str(tmp_path / f"{name}-b.json")),
        ]
        s = scen(tmp_path, transport, nodes, dt=0.01, duration=3.0, extra=pokes)
        summary, run_dir = go(s, tmp_path, name)
        assert summary["status"] == "completed", summary["error"]
        return (run_dir / "recording.blr").read_bytes(), run_dir

    (rec1, d1), (rec0, d0) = twice(run, tmp_path)
    assert rec1 == rec0
    x = recording.load(d1)["a.x"]
    # x = tick, poked at the boundaries before ticks 100 and 200; tick k's value is published
    # inside the Tock of tick k - 1 (batched), so the poke shows one tick later
    assert list(x["position_m"][x["tick"].isin([100, 101, 200, 201])]) == [100, 51, 150, -4]
    assert stats(d1)["engine_ticks"] > 250 and stats(d1)["pokes"] == 2
