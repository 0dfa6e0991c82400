"""The live visualization node (src/blacklion/nodes/viz): its config, its server on real
loopback sockets, and real runs with real Basilisk: headless Chromium opens the page during a
paced run and sees the attitude move (screenshot kept in build/test-artifacts/viz.png), and a
browser that never reads does not change a max-pace run (recording byte-identical with and
without the node)."""

from __future__ import annotations

import http.client
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from conftest import ROOT, browser_page

from blacklion import recording, scenario
from blacklion.nodes.viz import server as viz_server
from blacklion.nodes.viz.server import VizServer
from blacklion.nodes.viz.state import History, LiveState
from blacklion.sim.v1 import spacecraft_pb2 as pb

OPEN_LOOP = (ROOT / "scenarios" / "bsk_open_loop.toml").read_text()
ARTIFACTS = ROOT / "build" / "test-artifacts"
VIZ_NODE = """
[[nodes]]
name = "viz"
type = "viz"
{config}
"""
needs_libs = pytest.mark.skipif(
    not (viz_server.NODE_MODULES / "three" / "build" / "three.module.js").is_file(),
    reason="the page's libraries are not installed: run `make web`",
)


def open_loop(duration: int, pace: str, viz: str | None = None) -> str:
    text = OPEN_LOOP.replace("duration = 30", f"duration = {duration}").replace(
        'pace = "max"', f"pace = {pace}"
    )
    assert f"duration = {duration}" in text and f"pace = {pace}" in text
    return text + (VIZ_NODE.format(config=viz) if viz is not None else "")


def wait_for(cond, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(0.05)  # polling a condition with a deadline
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class Run:
    """``blacklion run`` as a user starts it, in its own process group; always stopped."""

    def __init__(self, scenario_path: Path, out: Path):
        self.out = out
        self.log = open(out.parent / f"{out.name}.console", "w")  # noqa: SIM115
        self.p = subprocess.Popen(
            [sys.executable, "-m", "blacklion", "run", str(scenario_path), "--out", str(out)],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def viz_info(self, timeout_s: float = 90.0) -> dict:
        path = self.out / "viz.json"

        def ready():
            if self.p.poll() is not None:
                raise AssertionError(f"the run ended before the viz node served: {self.console()}")
            return _json(path)

        return wait_for(ready, timeout_s, "viz.json")

    def console(self) -> str:
        self.log.flush()
        return (self.out.parent / f"{self.out.name}.console").read_text()

    def wait(self, timeout_s: float = 120.0) -> dict:
        self.p.wait(timeout_s)
        summary = json.loads((self.out / "summary.json").read_text())
        assert self.p.returncode == 0 and summary["status"] == "completed", self.console()
        return summary

    def stop(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGTERM)
            try:
                self.p.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()
        self.log.close()


# --- config ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("config", "field", "text"),
    [
        ("config = { port = 70000 }", "nodes[2].config.port", "0..65535"),
        ('config = { host = "0.0.0.0" }', "nodes[2].config.host", "allow_remote"),
        ("config = { max_fps = 0 }", "nodes[2].config.max_fps", "between"),
        ("config = { sun_axis_b = [0, 0] }", "nodes[2].config.sun_axis_b", "3 numbers"),
        ('config = { truth = "sc truth" }', "nodes[2].config.truth", "valid message name"),
        ("config = { colour = 1 }", "nodes[2].config.colour", "unknown key"),
        ('config = { environment = "sc.sun" }', "nodes[2].config.environment", "must differ"),
        ('config = { cpu = "sc.rw" }', "nodes[2].config.cpu", "must differ"),
        ('config = { cpu = "sbc cpu" }', "nodes[2].config.cpu", "valid message name"),
    ],
)
def test_bad_config_names_the_file_and_field(write_scenario, config, field, text):
    path = write_scenario(open_loop(1, '"max"', config))
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.load(path)
    assert str(path) in str(e.value) and field in str(e.value) and text in str(e.value)


def test_defaults_follow_the_spacecraft_name(write_scenario):
    s = scenario.load(write_scenario(open_loop(1, '"max"', 'config = { spacecraft = "probe" }')))
    cfg = s.node("viz").config
    assert s.node("viz").kind == "listener"
    assert (cfg["truth"], cfg["sun"], cfg["rw"]) == ("probe.truth", "probe.sun", "probe.rw")
    assert (cfg["host"], cfg["port"], cfg["sun_axis_b"]) == ("127.0.0.1", 0, [1.0, 0.0, 0.0])
    assert cfg["environment"] == ""  # not subscribed unless asked: most runs have none
    s = scenario.load(write_scenario(open_loop(1, '"max"', 'config = { environment = "auto" }')))
    assert s.node("viz").config["environment"] == "sc.environment"


def test_the_environment_is_kept_newest_first_and_in_the_snapshot():
    from blacklion.sim.v1 import environment_pb2

    st = LiveState(dt_ns=100_000_000, start_time_ns=0, ticks=10, history=100)
    assert st.snapshot()["environment"] is None
    for tick, shadow in ((3, 0.25), (2, 1.0)):  # the older one arrives late: not shown
        msg = environment_pb2.Environment(epoch_utc="2026-03-20T12:00:00", shadow_factor=shadow)
        msg.sun_n_m.x = 1.5e11
        st.on_environment(msg, SimpleNamespace(tick=tick, publisher="sc"))
    env = st.snapshot()["environment"]
    assert env == {
        "tick": 3,
        "epoch_utc": "2026-03-20T12:00:00",
        "sun_n_m": [1.5e11, 0.0, 0.0],
        "moon_n_m": [0.0, 0.0, 0.0],
        "shadow_factor": 0.25,
    }


def test_the_fsw_cpu_is_kept_newest_first_with_the_busiest_cycle_so_far():
    from blacklion.sim.v1 import board_pb2

    st = LiveState(dt_ns=100_000_000, start_time_ns=0, ticks=10, history=100)
    assert st.snapshot()["cpu"] is None
    for tick, insns in ((1, 9000), (2, 6000), (1, 100)):  # the last one is late: not shown
        msg = board_pb2.FswCpu(cycles=1, instructions=insns, max_cycle_instructions=insns)
        msg.frame_ns, msg.frame_fraction = 100_000_000, insns / 1e8
        st.on_cpu(msg, SimpleNamespace(tick=tick, publisher="sbc"))
    assert st.snapshot()["cpu"] == {
        "tick": 2,
        "cycles": 1,
        "instructions": 6000,
        "max_cycle_instructions": 6000,
        "frame_ns": 100_000_000,
        "frame_fraction": 6e-05,
        "peak_fraction": 9e-05,
    }


# --- the state and the server, on real loopback sockets ------------------------------------


def test_history_thins_instead_of_dropping_the_start():
    h = History(limit=100)
    for k in range(1000):
        h.add(k, [k * 0.1, 0, 0, 0, 0, 0, 0])
    assert len(h.samples) <= 100
    times = [s[1] for s in h.samples]
    assert times[0] == 0.0 and times[-1] >= 99.0 - 0.1 * h.stride  # first and newest kept
    assert times == sorted(times)
    newest = h.samples[-1][0]
    assert h.since(newest, 10) == [] and h.since(newest - 1, 10) == h.samples[-1:]


def test_node_status_comes_from_the_run_directory(tmp_path):
    from blacklion.nodes.viz.status import read_run

    assert read_run(tmp_path, "viz") == {"nodes": {}}  # nothing written yet: nothing known
    (tmp_path / "scenario.json").write_text(
        json.dumps({"name": "demo", "nodes": [{"name": "sc", "kind": "sync"}]})
    )
    assert read_run(tmp_path, "viz")["nodes"] == {"sc": {"kind": "sync", "process": "starting"}}
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    here = socket.gethostname()
    nodes = {
        "sc": {"kind": "sync", "host": here, "pid": os.getpid(), "language": "python"},
        "gone": {"kind": "sync", "host": here, "pid": dead.pid},
        "far": {"kind": "async", "host": "elsewhere", "pid": 1},
        "viz": {"kind": "listener", "host": here, "pid": os.getpid()},
    }
    topo = {
        "nodes": nodes,
        "messages": {"sc.truth": {"publisher": "sc"}, "x": {"publisher": "far"}},
    }
    (tmp_path / "topology.json").write_text(json.dumps(topo))
    (tmp_path / "summary.json").write_text('{"status": "running", "phase": "ticking", "ticks": 7')
    run = read_run(tmp_path, "viz")  # a summary caught half-written is skipped, not an error
    assert "status" not in run and run["scenario"] == "demo"
    (tmp_path / "summary.json").write_text('{"status": "running", "phase": "ticking", "ticks": 7}')
    run = read_run(tmp_path, "viz")
    assert (run["status"], run["phase"], run["ticks"]) == ("running", "ticking", 7)
    got = {n: (v["process"], v["publishes"], v["me"]) for n, v in run["nodes"].items()}
    assert got == {
        "sc": ("running", 1, False),
        "gone": ("exited", 0, False),
        "far": ("remote", 1, False),
        "viz": ("running", 0, True),
    }


def meta(tick, publisher="sc"):
    return SimpleNamespace(publisher=publisher, tick=tick, sim_time_ns=tick * 100_000_000)


def truth(tick):
    return pb.SpacecraftTruth(
        sim_time_ns=tick * 100_000_000,
        sigma_bn=pb.Vector3(x=0.1 + 1e-4 * tick, y=0.2, z=-0.3),
        omega_bn_b_rad_s=pb.Vector3(x=0.01, y=0.0, z=float("nan") if tick == 3 else 0.0),
    )


def state(ticks=100, history=4000) -> LiveState:
    return LiveState(dt_ns=100_000_000, start_time_ns=0, ticks=ticks, history=history)


@pytest.fixture
def server():
    servers = []

    def make(st, max_fps=50.0):
        srv = VizServer("127.0.0.1", 0, st, {"node": "viz", "history_limit": 4000}, max_fps)
        srv.start()
        servers.append(srv)
        return srv

    yield make
    for srv in servers:
        if not srv.stopping.is_set():
            srv.stop(grace_s=0.2)


def get(srv, path):
    host, port = srv.server_address[:2]
    c = http.client.HTTPConnection(host, port, timeout=10)
    c.request("GET", path)
    r = c.getresponse()
    body = r.read()
    c.close()
    return r.status, r.getheader("Content-Type"), body


@needs_libs
def test_server_serves_the_page_the_libraries_and_nothing_else(server):
    st = state()
    for k in range(5):
        st.on_truth(truth(k), meta(k))
    srv = server(st)
    status, ctype, body = get(srv, "/")
    assert status == 200 and ctype.startswith("text/html") and b"importmap" in body
    assert get(srv, "/app.js")[:2] == (200, "text/javascript; charset=utf-8")
    assert get(srv, "/node_modules/three/build/three.module.js")[0] == 200
    assert get(srv, "/node_modules/uplot/dist/uPlot.esm.js")[0] == 200
    # only the libraries' distribution folders: no package metadata, no way out
    assert get(srv, "/node_modules/three/package.json")[0] == 404
    assert get(srv, "/node_modules/three/build/../../../../server.py")[0] == 404
    assert get(srv, "/node_modules/uplot/dist/%2e%2e/%2e%2e/%2e%2e/config.py")[0] == 404
    assert get(srv, "/server.py")[0] == 404
    status, ctype, body = get(srv, "/state")
    snap = json.loads(body)  # strict JSON: the NaN of tick 3 became null
    assert status == 200 and snap["truth"]["tick"] == 4 and len(snap["samples"]) == 5
    assert snap["samples"][3][7] is None


def test_missing_libraries_get_a_page_that_says_how_to_install_them(server, monkeypatch, tmp_path):
    monkeypatch.setattr(viz_server, "NODE_MODULES", tmp_path / "node_modules")
    srv = server(state())
    status, _, body = get(srv, "/")
    assert status == 503 and b"make web" in body
    assert get(srv, "/state")[0] == 200


def read_events(sock_file, until_event: str, events: list, limit: int = 100_000) -> None:
    """Append (event, data) pairs from an SSE stream, up to and including ``until_event``."""
    event = None
    for _ in range(limit):
        line = sock_file.readline()
        if not line:
            break
        line = line.decode().rstrip("\n")
        if line.startswith("event: "):
            event = line[7:]
        elif line.startswith("data: "):
            events.append((event, json.loads(line[6:])))
            if event == until_event:
                break


def open_stream(srv, rcvbuf: int | None = None) -> socket.socket:
    s = socket.socket()
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.connect(srv.server_address[:2])
    s.sendall(b"GET /events HTTP/1.1\r\nHost: x\r\n\r\n")
    return s


def test_a_stalled_browser_blocks_only_its_own_stream(server):
    """A client that never reads fills its socket and its stream thread blocks in a write;
    the writer (the Delegate's side) and a reading browser carry on, and stop() ends both."""
    st = state(ticks=10**6)
    for k in range(4000):  # a long history: the hello alone overflows the stalled socket
        st.on_truth(truth(k), meta(k))
    srv = server(st, max_fps=50)
    stalled = [open_stream(srv, rcvbuf=4096) for _ in range(2)]
    wait_for(lambda: sum(c["blocked_in_write"] for c in srv.client_stats()) == 2, 20, "a stall")
    reader = open_stream(srv)
    f = reader.makefile("rb")
    got = []

    t = threading.Thread(target=read_events, args=(f, "finished", got), daemon=True)
    t.start()
    k = 4000
    wait_for(lambda: any(e == "hello" for e, _ in got), 20, "the reader's hello")
    while sum(1 for e, _ in got if e == "frame") < 5:  # the writer never waits for anybody
        st.on_truth(truth(k), meta(k))
        st.on_tick(k * 100_000_000)
        k += 1
        time.sleep(0.001)
    st.finish("completed")
    srv.stop(grace_s=2.0)
    t.join(10)
    frames = [d for e, d in got if e in ("frame", "finished")]
    assert got[-1][0] == "finished" and got[-1][1]["finished"] == "completed"
    versions = [d["version"] for d in frames]
    assert versions == sorted(set(versions))  # always newer, never repeated
    assert versions[-1] - versions[0] > len(versions)  # coalesced: fewer frames than updates
    # the reader got every plot sample after its hello, however few frames it saw
    hello = next(d for e, d in got if e == "hello")
    seqs = [s[0] for s in hello["samples"]] + [s[0] for d in frames for s in d["samples"]]
    assert seqs == list(range(seqs[0], seqs[-1] + 1))
    stats = srv.client_stats()
    assert sum(c["blocked_in_write"] for c in stats) == 2
    assert [c["frames"] for c in stats if not c["blocked_in_write"]] == [len(got)]
    for s in (*stalled, reader):
        s.close()


# --- real runs -----------------------------------------------------------------------------


@pytest.mark.slow
@needs_libs
def test_browser_sees_the_attitude_move_during_a_paced_run(write_scenario, tmp_path):
    # 30 s of sim time at twice real time: ~15 s for the browser to watch (a slow host's
    # Chromium start and page load take several of them)
    path = write_scenario(open_loop(30, "2", "config = { max_fps = 20 }"))
    run = Run(path, tmp_path / "run")
    shot = tmp_path / "viz.png"
    try:
        info = run.viz_info()
        assert info["url"].startswith("http://127.0.0.1:") and info["status"] == "serving"
        with browser_page(1440, 900) as (page, errors):
            page.goto(info["url"])
            page.wait_for_function(
                "() => window.blViz && blViz.last && blViz.last.truth && blViz.last.tick >= 0",
                timeout=60_000,
            )
            # the run's status shows while it runs (checked first: the run goes on)
            page.wait_for_function(
                "() => document.querySelector('#run-status').innerText.includes('RUNNING')",
                timeout=30_000,
            )
            first = page.inner_text("#sigma"), page.inner_text("#tick")
            page.wait_for_function(
                "([s, k]) => document.querySelector('#sigma').innerText !== s"
                " && document.querySelector('#tick').innerText !== k",
                arg=list(first),
                timeout=30_000,
            )
            second = page.inner_text("#sigma"), page.inner_text("#tick")
            assert second != first and "/ 300" in second[1]
            # the 3D view is a live WebGL canvas, drawn with the spacecraft on it
            assert page.evaluate(
                "() => blViz.view !== null && blViz.view.renderer.getContext() !== null"
            )
            assert page.is_hidden("#nogl")
            canvas = page.locator("#attitude").screenshot()
            # wheel bars and node table are filled in
            page.wait_for_function(
                "() => document.querySelectorAll('#wheels .wheel').length === 4"
                " && document.querySelector('#nodes').innerText.includes('sc')"
            )
            # the screenshot once the plots have something to show (the run goes on)
            page.wait_for_function("() => blViz.last.tick >= 120", timeout=60_000)
            page.screenshot(path=str(shot))
            # the rotation the view draws with is Basilisk's [NB] = [BN]^T
            from Basilisk.utilities import RigidBodyKinematics as rbk

            for sigma in ([0.1, 0.2, -0.3], [0.4, 0.2, 0.1], [-0.7, 0.05, 0.6]):
                got = page.evaluate("s => blViz.dcmBodyToInertial(s)", sigma)
                want = rbk.MRP2C(sigma).T
                assert max(abs(got[i][j] - want[i][j]) for i in range(3) for j in range(3)) < 1e-12
            page.wait_for_function("() => blViz.last.finished === 'completed'", timeout=60_000)
            assert "COMPLETED" in page.inner_text("#run-status")
            # no more data; dragging still orbits the camera and redraws the view
            renders = page.evaluate("() => blViz.view.renders")
            box = page.locator("#attitude").bounding_box()
            x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
            page.mouse.move(x, y)
            page.mouse.down()
            page.mouse.move(x + 120, y + 30, steps=5)
            page.mouse.up()
            page.wait_for_function(f"() => blViz.view.renders > {renders}")
            shown = page.evaluate("() => blViz.last.truth")
            assert errors == []
        run.wait()
    finally:
        run.stop()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shutil.copy(shot, ARTIFACTS / "viz.png")
    print(f"screenshot: {shot} and {ARTIFACTS / 'viz.png'}")
    # what the page showed last is exactly the recorded truth of that tick
    rec = recording.load(run.out)["sc.truth"].set_index("tick")
    row = rec.loc[shown["tick"]]
    assert [row["sigma_bn.x"], row["sigma_bn.y"], row["sigma_bn.z"]] == shown["sigma"]
    # and the canvas is not empty: the gold bus and the yellow sun are in it
    import matplotlib.image

    px = matplotlib.image.imread(io.BytesIO(canvas), format="png")[..., :3]
    gold = (px[..., 0] > 0.35) & (px[..., 1] > 0.25) & (px[..., 2] < 0.25)
    assert gold.sum() > 500, gold.sum()
    final = json.loads((run.out / "viz.json").read_text())
    assert final["status"] == "finished" and final["reason"] == "completed"
    assert final["ticks_seen"] == 300 and final["clients"][0]["frames"] >= 2


ENV_ORBIT = (  # the flat-sat's environment variant: in the Earth's umbra for its first ~290 s
    "orbit = { a_m = 10_000_000.0, e = 0.01, i_deg = 33.3, raan_deg = 48.2, argp_deg = 347.8, "
    "f_deg = 170.0 }\n"
    'epoch_utc = "2026-03-20T12:00:00"\nephemeris = true\neclipse = true\n'
)


@needs_libs
def test_the_page_shows_the_earth_and_the_eclipse(write_scenario, tmp_path):
    text = open_loop(12, "2", 'config = { environment = "auto" }')
    orbit = next(line for line in text.splitlines() if line.startswith("orbit = "))
    path = write_scenario(text.replace(orbit + "\n", ENV_ORBIT))
    run = Run(path, tmp_path / "run")
    try:
        info = run.viz_info()
        with browser_page(1200, 800) as (page, errors):
            page.goto(info["url"])
            page.wait_for_function(
                "() => window.blViz && blViz.last && blViz.last.environment"
                " && blViz.last.truth && blViz.view.earth.visible",
                timeout=60_000,
            )
            assert page.is_visible("#eclipse-row")
            assert page.inner_text("#eclipse") == "umbra"
            shown = page.evaluate(
                "() => ({r: blViz.last.truth.r_n_m, shadow: blViz.last.environment.shadow_factor,"
                " at: blViz.view.earth.position.toArray(), scale: blViz.view.earth.scale.x,"
                " light: blViz.view.sunLight.intensity})"
            )
            texts = page.evaluate("() => [0, 0.4, 1].map(blViz.eclipseText)")
            assert errors == []
        run.wait()
    finally:
        run.stop()
    assert texts == ["umbra", "penumbra (40 % light)", "sunlit"]
    # the Earth is drawn along -r at its true angular size; no sunlight in the umbra
    r = sum(v * v for v in shown["r"]) ** 0.5
    assert shown["shadow"] == 0.0 and shown["light"] == 0.0
    for k in range(3):
        assert abs(shown["at"][k] - (-800 * shown["r"][k] / r)) < 1e-9 * 800
    assert abs(shown["scale"] - 800 * 6378136.3 / r) < 1e-9 * 800


def test_a_browser_that_never_reads_does_not_change_a_max_pace_run(write_scenario, tmp_path):
    """Same scenario at maximum pace, without and with the viz node and two stalled
    browsers: both complete and record byte-identical data. (How much the listener costs in
    wall time is a benchmark question, not a test threshold.)"""
    plain = write_scenario(open_loop(60, '"max"'), "plain.toml")
    base = Run(plain, tmp_path / "plain")
    try:
        s_plain = base.wait()
    finally:
        base.stop()
    watched = write_scenario(open_loop(60, '"max"', "config = { max_fps = 60 }"), "viz.toml")
    run = Run(watched, tmp_path / "viz")
    socks = []
    try:
        info = run.viz_info()
        host, port = info["host"], info["port"]
        for _ in range(2):
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            s.connect((host, port))
            s.sendall(b"GET /events HTTP/1.1\r\nHost: x\r\n\r\n")
            socks.append(s)  # and never read from again
        s_viz = run.wait()
    finally:
        run.stop()
        for s in socks:
            s.close()
    assert s_viz["ticks"] == s_plain["ticks"] == 600
    assert s_viz["nodes"]["viz"]["kind"] == "listener" and s_viz["nodes"]["viz"]["exit_code"] == 0
    a = (tmp_path / "plain" / "recording.blr").read_bytes()
    b = (tmp_path / "viz" / "recording.blr").read_bytes()
    assert a == b and len(a) > 100_000
    final = json.loads((tmp_path / "viz" / "viz.json").read_text())
    assert final["reason"] == "completed" and len(final["clients"]) == 2
    assert final["messages_received"] > 0
    print(
        f"max pace, 600 ticks: without viz {s_plain['tick_wall_s']:.3f} s ticking, "
        f"with viz + 2 stalled browsers {s_viz['tick_wall_s']:.3f} s; streams {final['clients']}"
    )


@pytest.mark.slow
@needs_libs
@pytest.mark.skipif(
    not (ROOT / "fsw" / "build" / "arm-baremetal" / "blacklion-fsw").exists(),
    reason="needs make fsw (the bare-metal ARM FSW) and qemu-system-arm",
)
def test_the_page_shows_the_fsw_cpu_of_a_full_system_board(tmp_path):
    """The flat-sat's arm-baremetal variant with the viz asking for sbc.cpu: the page shows the
    FSW's cycle against its frame, as the newest FswCpu says."""

    import blacklion

    sc = blacklion.load(ROOT / "scenarios" / "flatsat.toml", variant="arm-baremetal")
    sc.duration, sc.pace = 30.0, 2
    sc.data["checks"] = []  # the 10-minute run's
    sc.nodes["sbc"].config.regfile = str(tmp_path / "ram.bin")
    sc.nodes["viz"].config.cpu = "sbc.cpu"
    out = tmp_path / "run"
    done = {}
    t = threading.Thread(target=lambda: done.update(r=sc.run(out)), daemon=True)
    t.start()
    info = wait_for(lambda: _json(out / "viz.json"), 90, "viz.json")
    with browser_page(1200, 800) as (page, errors):
        page.goto(info["url"])
        page.wait_for_function("() => window.blViz && blViz.last && blViz.last.cpu", timeout=60_000)
        assert page.is_visible("#cpu-row")
        shown, cpu, text = page.evaluate(
            "() => [document.getElementById('cpu').textContent, blViz.last.cpu,"
            " blViz.cpuText(blViz.last.cpu)]"
        )
        assert errors == []
    t.join(120)
    assert done["r"].status == "completed", done["r"].summary.get("error")
    assert cpu["frame_ns"] == 100_000_000 and cpu["cycles"] == 1
    assert 500 < cpu["max_cycle_instructions"] < 1e6
    assert shown == text and "% of the 100 ms frame (" in shown and "instructions; busiest" in shown


def _json(path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
