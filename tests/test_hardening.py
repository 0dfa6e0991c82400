"""Probes of a live run over loopback by a peer that misbehaves on purpose (docs/security.md's
threat model): it cannot stall the controller, make it run out of memory or descriptors,
forge another node's data or markers, register as a node of the run, or steer the run without
the ctl credential; and every such attempt is counted and logged, aggregated."""

from __future__ import annotations

import json
import os
import resource
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zmq
from conftest import ROOT, run_endpoints

from blacklion import recording, security
from blacklion.protocol import wire
from blacklion.transports import zmtp
from blacklion.v1 import control_pb2, data_pb2

PY = sys.executable
OSC = ROOT / "examples" / "oscillators"


def start(tmp_path, scenario, *args, env=None, preexec_fn=None):
    """``blacklion run SCENARIO ARGS`` into tmp_path/run; (process, run directory, endpoints)
    once the controller listens."""
    out = tmp_path / "run"
    p = subprocess.Popen(
        [PY, "-m", "blacklion", "run", str(scenario), "--out", str(out), "--quiet", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
        preexec_fn=preexec_fn,
    )
    return p, out, run_endpoints(out, p)


def start_run(tmp_path, *args, duration="6", pace="1", **kw):
    """The oscillator example over tcp (2 nodes), paced: a run of ``duration`` s of wall time."""
    return start(
        tmp_path,
        OSC / "scenario.toml",
        *("--transport", "tcp", "--duration", duration, "--pace", pace, *args),
        **kw,
    )


def finish(p, out, timeout=90) -> dict:
    try:
        p.wait(timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return json.loads((out / "summary.json").read_text())


def hostport(endpoint: str) -> tuple[str, int]:
    host, port = endpoint.removeprefix("tcp://").rsplit(":", 1)
    return host, int(port)


def dealer_handshake(sock: socket.socket) -> None:
    """What a ZMTP 3.0 DEALER says first (NULL mechanism), as any outsider can."""
    sock.sendall(zmtp.DEALER_HANDSHAKE)


def until_stopped(stop: threading.Event, target, *args) -> threading.Thread:
    def loop():
        while not stop.is_set():
            try:
                target(*args)
            except OSError:
                time.sleep(0.001)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return t


def assert_completed(summary: dict, seconds: float = 6) -> None:
    """Every tick of a run of ``seconds`` of sim time (the oscillators' dt is 10 ms)."""
    assert summary["status"] == "completed", summary.get("error")
    assert summary["ticks"] == round(seconds * 100)


# --- denial of service ------------------------------------------------------------------


def _garbage(addr, payload):
    with socket.create_connection(addr) as s:
        for _ in range(2000):
            s.sendall(payload)


def _zmtp_stream(addr, payload):
    with socket.create_connection(addr) as s:
        dealer_handshake(s)
        for _ in range(2000):
            s.sendall(payload)


@pytest.mark.parametrize(
    "how",
    [
        "garbage",
        "empty-frames",
        "more-frames",
    ],
)
def test_twenty_connections_streaming_bad_frames_do_not_stall_the_run(tmp_path, how):
    """Before: the controller's loop read such a stream to its end; heartbeats stopped and the
    run failed blaming m1 and m2."""
    p, out, ep = start_run(tmp_path)
    addr = hostport(ep["control"])
    stop = threading.Event()
    if how == "garbage":
        work = (_garbage, addr, os.urandom(1 << 16))
    elif how == "empty-frames":
        work = (_zmtp_stream, addr, b"\x00\x00" * 4096)
    else:
        work = (_zmtp_stream, addr, b"\x01\x00" * 4096)
    threads = [until_stopped(stop, *work) for _ in range(20)]
    summary = finish(p, out)
    stop.set()
    for t in threads:
        t.join(5)
    assert_completed(summary)
    assert summary["stats"]["rejected_control"] > 20


def _partial_huge_frame(addr, held: list):
    s = socket.create_connection(addr)
    dealer_handshake(s)
    s.sendall(b"\x02" + struct.pack(">Q", 60 << 20))  # a 60 MiB frame that never ends
    try:
        s.sendall(b"\x00" * (8 << 20))
    except OSError:
        pass
    held.append(s)


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def test_unregistered_connections_hold_little_memory_and_time_out(tmp_path):
    """Before: 12 connections each sending most of a 60 MiB frame held 720 MB, forever."""
    p, out, ep = start_run(tmp_path, duration="8")
    addr = hostport(ep["control"])
    rss0 = _rss_kb(p.pid)
    held: list[socket.socket] = []
    for _ in range(12):
        _partial_huge_frame(addr, held)
    idle = socket.create_connection(addr)  # says nothing at all
    dealer_handshake(greeted := socket.create_connection(addr))  # greets, never registers
    rss = _rss_kb(p.pid)
    idle.settimeout(30)
    greeted.settimeout(30)
    t0 = time.monotonic()
    assert idle.recv(1 << 16) or True  # the server's own greeting, then ...
    while idle.recv(1 << 16):  # ... the end, at the handshake timeout
        pass
    while greeted.recv(1 << 16):
        pass
    waited = time.monotonic() - t0
    summary = finish(p, out)
    assert_completed(summary, 8)
    assert rss - rss0 < 64 << 10, f"{(rss - rss0) >> 10} MiB held for unregistered links"
    assert waited < 30
    for s in held + [idle, greeted]:
        s.close()


def test_the_handshake_timeout_is_the_scenarios(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text(
        (OSC / "scenario.toml").read_text().replace("port = 0", "port = 0\nhandshake_timeout = 1")
    )
    p, out, ep = start(tmp_path, sc, "--pace", "1", "--duration", "4", env={"PYTHONPATH": str(OSC)})
    s = socket.create_connection(hostport(ep["control"]))
    s.settimeout(10)
    t0 = time.monotonic()
    while s.recv(1 << 16):
        pass
    assert 0.9 < time.monotonic() - t0 < 3
    assert finish(p, out)["status"] == "completed"


def _limit_fds():
    resource.setrlimit(resource.RLIMIT_NOFILE, (1024, 1024))


def test_running_out_of_descriptors_refuses_connections_and_the_run_completes(tmp_path):
    """Before: 1100 idle connections under a 1024 limit crashed the controller (EMFILE), exit 1,
    summary.json left "running"."""
    p, out, ep = start_run(tmp_path, preexec_fn=_limit_fds, duration="8")
    addr = hostport(ep["control"])
    held = []
    for _ in range(1100):
        try:
            held.append(socket.create_connection(addr, timeout=5))
        except OSError:
            break
    summary = finish(p, out)
    for s in held:
        s.close()
    assert p.returncode == 0, p.stderr.read()
    assert_completed(summary, 8)
    assert summary["stats"]["refused_connections"] > 0


def test_a_stopped_controller_is_named_as_the_cause_not_the_nodes(tmp_path):
    """SIGSTOP the runner (the controller's process) longer than the nodes' heartbeat timeout:
    they give up, and the failure says the controller stalled, not "no Tock from m1"."""
    p, out, _ = start_run(tmp_path, duration="20")
    time.sleep(1.0)
    p.send_signal(signal.SIGSTOP)
    time.sleep(7.0)
    p.send_signal(signal.SIGCONT)
    summary = finish(p, out)
    assert summary["status"] == "failed"
    assert summary["error"].startswith("the controller stalled for "), summary["error"]
    assert all(n["status"] != "failed" for n in summary["nodes"].values()), summary["nodes"]


# --- forgery and hijack -------------------------------------------------------------------


def _sub(ctx, endpoint, user=None, password=None):
    s = ctx.socket(zmq.SUB)
    if user:
        s.plain_username, s.plain_password = user.encode(), password.encode()
    s.subscribe(b"")
    s.connect(endpoint)
    return s


def test_a_stray_subscriber_without_a_token_reads_nothing(tmp_path):
    p, out, ep = start_run(tmp_path, env={"BLACKLION_BATCHED": "0"}, duration="3")
    ctx = zmq.Context()
    subs = [_sub(ctx, ep["backend"]), _sub(ctx, ep["backend"], "m1", "0" * 64)]
    poller = zmq.Poller()
    for s in subs:
        poller.register(s, zmq.POLLIN)
    got = dict(poller.poll(2000))
    summary = finish(p, out)
    ctx.destroy(0)
    assert_completed(summary, 3)
    assert not got, "a subscriber without m1's token read the data plane"


def _forge(ctx, ep, tmp_path, frames_of):
    """Publish ``frames_of(tick)`` from a PUB without any token, and with a guessed one."""
    pubs = []
    for user in (None, "m1"):
        s = ctx.socket(zmq.PUB)
        if user:
            s.plain_username, s.plain_password = b"m1", b"guess"
        s.connect(ep["frontend"])
        pubs.append(s)
    stop = threading.Event()

    def loop():
        k = 0
        while not stop.is_set():
            k += 1
            for s in pubs:
                for f in frames_of(k):
                    s.send_multipart(f)
            time.sleep(0.001)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return stop, t


def _state(x, tick, seq):
    from blacklion.examples.v1.oscillator_pb2 import MassState

    return [
        wire.data_topic("m1.state"),
        data_pb2.DataEnvelope(
            name="m1.state",
            publisher="m1",
            tick=tick,
            seq=seq,
            count=1,
            type=MassState.DESCRIPTOR.full_name,
            payload=MassState(position_m=x).SerializeToString(),
        ).SerializeToString(),
    ]


def test_data_and_stale_markers_forged_without_the_token_are_refused(tmp_path):
    """Before: at pace 5, 595 of 3000 ticks carried forged m1.state and the run completed; one
    forged EndOfTick(stale) killed the run blaming m1."""
    p, out, ep = start_run(tmp_path, duration="3")
    ctx = zmq.Context()

    def frames(k):
        eot = data_pb2.EndOfTick(publisher="m1", tick=k // 3, stale=True)
        return [_state(999.0, k // 3, 10**6 + k), [wire.eot_topic("m1"), eot.SerializeToString()]]

    stop, t = _forge(ctx, ep, tmp_path, frames)
    summary = finish(p, out)
    stop.set()
    t.join(5)
    ctx.destroy(0)
    assert_completed(summary, 3)
    xs = recording.load(out)["m1.state"]["position_m"]
    assert len(xs) == 300 and not (xs == 999.0).any()


def test_a_rogue_that_registers_first_as_m1_is_refused(tmp_path):
    """Before: a process that connected first and registered as m1 was the run's m1."""
    p, out, ep = start_run(tmp_path, duration="2")
    ctx = zmq.Context()
    d = ctx.socket(zmq.DEALER)
    d.connect(ep["control"])
    reg = control_pb2.Register(
        protocol_version=wire.PROTOCOL_VERSION, name="m1", kind=control_pb2.NODE_KIND_SYNC, pid=1
    )
    d.send(control_pb2.Control(register=reg).SerializeToString())
    assert d.poll(10000)
    msg = control_pb2.Control.FromString(d.recv())
    summary = finish(p, out)
    ctx.destroy(0)
    assert msg.WhichOneof("body") == "error"
    assert msg.error.code == control_pb2.ERROR_CODE_UNAUTHORIZED
    assert_completed(summary, 2)
    assert summary["nodes"]["m1"]["pid"] != 1
    assert summary["stats"]["refused_registrations"] >= 1


def test_the_ctl_channel_needs_the_run_credential_and_records_who_asked(tmp_path):
    p, out, ep = start_run(tmp_path, duration="4")
    ctx = zmq.Context()
    rogue = ctx.socket(zmq.DEALER)
    rogue.connect(ep["ctl"])
    rogue.send_json({"cmd": "halt"})
    assert not rogue.poll(1500), "the ctl channel answered a client without its credential"
    token = security.read_token(out / security.CTL_TOKEN_FILE)
    assert (out / security.CTL_TOKEN_FILE).stat().st_mode & 0o077 == 0
    for cmd in ("halt", "resume"):
        r = subprocess.run(
            [PY, "-m", "blacklion", "ctl", str(out), cmd], capture_output=True, text=True
        )
        assert r.returncode == 0, r.stderr
    summary = finish(p, out)
    ctx.destroy(0)
    assert_completed(summary, 4)
    audit = [json.loads(line) for line in (out / "ctl.log").read_text().splitlines()]
    assert [a["request"]["cmd"] for a in audit] == ["halt", "resume"]
    assert all(a["who"] == security.OPERATOR and a["ok"] and a["by"] for a in audit), audit
    assert token not in (out / "ctl.log").read_text()


def test_twenty_thousand_refused_registrations_are_logged_as_a_few_lines(tmp_path):
    """Before: 20 000 lines in the controller log and a 1.3 MB summary.json."""
    p, out, ep = start_run(tmp_path, duration="4")
    ctx = zmq.Context()
    reg = control_pb2.Control(
        register=control_pb2.Register(protocol_version=wire.PROTOCOL_VERSION, name="nobody")
    ).SerializeToString()
    socks = []
    for _ in range(200):
        d = ctx.socket(zmq.DEALER)
        d.connect(ep["control"])
        socks.append(d)
    for _ in range(100):
        for d in socks:
            d.send(reg, zmq.NOBLOCK)
    summary = finish(p, out)
    ctx.destroy(0)
    assert_completed(summary, 4)
    log = "\n".join(summary["controller_log"])
    assert log.count("refused registration") <= 10, log[-2000:]
    assert "more like the above" in log
    assert (out / "summary.json").stat().st_size < 64 << 10


def _external_x(tmp_path):
    """A run of one external node ``x`` (with a token) over tcp; (process, out, endpoints,
    its Register's bytes)."""
    token = tmp_path / "x.token"
    subprocess.run([PY, "-m", "blacklion", "token", str(token)], check=True)
    sc = tmp_path / "s.toml"
    sc.write_text(
        "dt = 0.1\nticks = 10\n[controller]\ntransport = 'tcp'\nport = 0\n"
        "max_frame_bytes = 100000\n[[nodes]]\nname = 'x'\nexternal = true\n"
        f"token_file = '{token}'\n"
    )
    p, out, ep = start(tmp_path, sc)
    reg = control_pb2.Register(
        protocol_version=wire.PROTOCOL_VERSION,
        name="x",
        kind=control_pb2.NODE_KIND_SYNC,
        token=security.read_token(token),
    )
    return p, out, ep, control_pb2.Control(register=reg).SerializeToString()


def test_what_follows_a_register_in_the_same_write_is_taken_once_it_is_welcome(tmp_path):
    """Before registering a connection's messages are taken one at a time (a flood of empty
    frames costs one); the one after the Register is not left waiting for more bytes."""
    p, out, ep, reg = _external_x(tmp_path)
    link = zmtp.ZmtpLink(ep["control"])
    t0 = time.monotonic()
    link.sock.sendall(zmtp.frame(reg) + zmtp.frame(b"\xff not a control message"))
    assert control_pb2.Control.FromString(link.recv()).WhichOneof("body") == "welcome"
    summary = finish(p, out, timeout=30)
    link.close()
    assert time.monotonic() - t0 < 5
    assert summary["status"] == "failed"
    assert summary["error"].startswith("node 'x' sent a bad control frame"), summary["error"]


def test_an_oversized_frame_from_a_node_fails_it_at_once(tmp_path):
    """Before: libzmq dropped the link and its DEALER silently reconnected; the node's next
    messages were "heartbeat before register" until a timeout 5 s later."""
    p, out, ep, reg = _external_x(tmp_path)
    ctx = zmq.Context()
    d = ctx.socket(zmq.DEALER)
    d.connect(ep["control"])
    d.send(reg)
    assert d.poll(10000)
    assert control_pb2.Control.FromString(d.recv()).WhichOneof("body") == "welcome"
    t0 = time.monotonic()
    d.send(b"\x00" * 200000)
    summary = finish(p, out, timeout=30)
    ctx.destroy(0)
    assert time.monotonic() - t0 < 3
    assert summary["status"] == "failed"
    assert summary["error"].startswith("node 'x' sent a bad control frame: a 200000-byte frame")


def test_the_deterministic_files_of_a_run_are_the_same_bytes_in_a_rerun(tmp_path):
    """Before: schema.binpb took each file from whichever MatchReply arrived first."""
    outs = []
    for i in range(2):
        out = tmp_path / f"run{i}"
        r = subprocess.run(
            [PY, "-m", "blacklion", "run", str(OSC / "scenario.toml"), "--out", str(out)]
            + ["--duration", "2", "--quiet"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        outs.append(out)
    for name in ("recording.blr", "schema.binpb", "scenario.toml"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    topo = [json.loads((o / "topology.json").read_text()) for o in outs]
    for t in topo:  # its nodes' pids are the processes', not the run's
        for n in t["nodes"].values():
            n.pop("pid")
    assert topo[0] == topo[1]


CRASH = """
import sys
from blacklion.controller import loop
from blacklion.cli import main

turns = [0]
orig = loop.Controller._execute


def crash(self, core, defer=False):
    turns[0] += 1
    if core.phase == "ticking" and core.tick > 50:
        raise RuntimeError("injected for the test")
    return orig(self, core, defer)


loop.Controller._execute = crash
sys.exit(main(sys.argv[1:]))
"""


def test_a_crashed_controller_still_leaves_a_final_summary_and_no_process(tmp_path):
    """Before: a crash (here injected; EMFILE was one) left summary.json "running"."""
    out = tmp_path / "run"
    r = subprocess.run(
        [PY, "-c", CRASH, "run", str(OSC / "scenario.toml"), "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    summary = json.loads((out / "summary.json").read_text())
    assert r.returncode == 1 and summary["status"] == "failed"
    assert summary["error"].startswith("the controller crashed: RuntimeError: injected")
    assert "injected for the test" in (out / "logs" / "controller-traceback.txt").read_text()
    pids = json.loads((out / "pids.json").read_text())["nodes"].values()
    for pid in pids:
        assert not Path(f"/proc/{pid}").exists() or "Z" in Path(f"/proc/{pid}/stat").read_text()
    assert len(recording.load(out)["m1.state"]) > 0  # what was recorded stays readable
