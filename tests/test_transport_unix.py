"""The unix transport's control link (transports/unix.py) and the adaptive Spinner, on real
Unix sockets; runs over it are in test_runs.py (every test there runs over tcp, ipc, unix)."""

from __future__ import annotations

import select
import socket
import struct
import threading
import time

import pytest
from conftest import EXTERNAL

from blacklion.transports import unix as ux


@pytest.fixture
def server(tmp_path):
    s = ux.UnixControlServer(str(tmp_path / "control.sock"), max_frame_bytes=8 << 20)
    yield s
    s.close()


def accept_one(server, trust: bool = True) -> int:
    """The next connection's descriptor; ``trust``: as once its node has registered (frames up
    to ``max_frame_bytes``, no handshake timeout), as the loop marks it."""
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        fds = server.accept()
        if fds:
            if trust:
                server.trust(server.by_fd[fds[0]].identity)
            return fds[0]
        select.select([server.sock], [], [], 0.1)
    raise AssertionError("no connection")


def read_frames(server, fd, n, timeout=5.0):
    """Read until ``n`` frames have come (the server side is non-blocking)."""
    got, deadline = [], time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        select.select([fd], [], [], 0.1)
        ident, messages, open_ = server.read(fd)
        assert all(len(m) == 1 for m in messages)  # a unix link's message is one frame
        got += [m[0] for m in messages]
        assert open_
    return ident, got


def test_frames_both_ways_small_and_large(server):
    link = ux.UnixLink(server.address)
    fd = accept_one(server)
    payloads = [b"", b"x", bytes(range(256)) * 4, bytes(3 << 20)]  # 3 MiB: many reads
    sender = threading.Thread(target=lambda: [link.send(p) for p in payloads])
    sender.start()  # the big one blocks until the server reads
    ident, got = read_frames(server, fd, len(payloads))
    sender.join(5)
    assert got == payloads and ident.startswith(ux.IDENTITY_PREFIX)
    # and back: a 3 MiB frame fills the kernel buffer, the rest waits for POLLOUT
    pending = None
    for p in payloads:
        pending = server.send(ident, p) or pending
    assert pending == fd  # the big one did not fit at once

    def drain():
        while not server.flush(fd):
            select.select([], [fd], [], 0.1)

    t = threading.Thread(target=drain)
    t.start()
    assert [link.recv() for _ in payloads] == payloads
    t.join(5)
    assert not t.is_alive()
    link.close()


def test_many_frames_in_one_read_and_a_frame_split_across_writes(server):
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    raw.connect(server.path)
    fd = accept_one(server)
    frame = lambda b: struct.pack(">I", len(b)) + b  # noqa: E731
    raw.sendall(frame(b"one") + frame(b"two") + frame(b"three")[:5])
    _, got = read_frames(server, fd, 2)
    assert got == [b"one", b"two"]
    raw.sendall(frame(b"three")[5:])
    _, got = read_frames(server, fd, 1)
    assert got == [b"three"]
    raw.close()


def test_an_oversized_frame_drops_the_connection_and_is_counted(tmp_path):
    s = ux.UnixControlServer(str(tmp_path / "c.sock"), max_frame_bytes=1000)
    try:
        raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        raw.connect(s.path)
        fd = accept_one(s)
        raw.sendall(struct.pack(">I", 1001) + b"x" * 10)
        select.select([fd], [], [], 5)
        _, frames, open_ = s.read(fd)
        assert frames == [] and not open_ and s.rejected == 1
        s.drop(fd)
        assert s.send(b"unix:1", b"hello") is None  # gone, like a ROUTER's unknown peer
    finally:
        s.close()


def test_the_end_of_the_link_is_seen_on_both_sides(server):
    link = ux.UnixLink(server.address)
    fd = accept_one(server)
    link.close()
    select.select([fd], [], [], 5)
    assert server.read(fd)[2] is False
    link2 = ux.UnixLink(server.address)
    fd2 = accept_one(server)
    server.drop(fd2)
    assert link2.poll(5000) and link2.readable()
    with pytest.raises(ux.LinkClosed):
        link2.recv()


def test_connect_waits_for_the_controller_to_bind_then_gives_up(tmp_path):
    path = tmp_path / "late.sock"
    box = {}

    def bind_later():
        time.sleep(0.3)  # the thing under test is a connect that retries until the bind
        box["s"] = ux.UnixControlServer(str(path), 1000)

    t = threading.Thread(target=bind_later)
    t.start()
    link = ux.UnixLink(ux.SCHEME + str(path), connect_timeout_s=10)
    t.join()
    link.close()
    box["s"].close()
    with pytest.raises(ConnectionError, match="cannot connect"):
        ux.UnixLink(ux.SCHEME + str(tmp_path / "never.sock"), connect_timeout_s=0.2)


def test_spinner_catches_a_ready_wait_and_adapts_its_budget(monkeypatch):
    sp = ux.Spinner(1000)
    assert sp.spin(lambda: True) and sp.budget_s == pytest.approx(1e-3)
    tries = []
    t0 = time.perf_counter()
    assert not sp.spin(lambda: tries.append(1))  # never ready: gives up after the budget
    assert tries and time.perf_counter() - t0 >= 1e-3
    sp.blocked()  # the block ended at once: a little more spinning would have caught it
    assert sp.budget_s == pytest.approx(1e-3)
    assert not sp.spin(lambda: False)
    clock = time.perf_counter()
    monkeypatch.setattr(ux.time, "perf_counter", lambda: clock + 1.0)  # blocked for 1 s
    sp.blocked()
    assert sp.budget_s == pytest.approx(0.5e-3)
    for _ in range(20):
        sp.blocked()
    assert sp.budget_s == pytest.approx(1e-3 / 64)  # the floor
    monkeypatch.undo()
    assert sp.spin(lambda: True) and sp.budget_s == pytest.approx(1e-3)  # caught: full again
    off = ux.Spinner(0)
    assert not off.spin(lambda: True)  # 0: never spins (the caller blocks at once)


def test_spin_budget_from_the_environment(monkeypatch):
    monkeypatch.setenv("BLACKLION_SPIN_US", "250")
    assert ux.spin_us_from_env() == 250
    monkeypatch.setenv("BLACKLION_SPIN_US", "lots")
    assert ux.spin_us_from_env() == 0
    monkeypatch.delenv("BLACKLION_SPIN_US")
    assert ux.spin_us_from_env() == 0


def _ring(tmp_path, name, extra=""):
    from blacklion import scenario

    text = (
        f'name = "{name}"\ndt = 0.01\nduration = 1.0\n{extra}\n'
        '[controller]\ntransport = "unix"\nmax_frame_bytes = 4096\n'
        '[[nodes]]\nname = "a"\ntype = "null"\nconfig = { subscribe = ["b.out"] }\n'
        '[[nodes]]\nname = "b"\ntype = "null"\nconfig = { subscribe = ["a.out"] }\n'
    )
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return scenario.load(p)


def test_bad_frames_on_the_unix_link_are_rejected_and_counted_and_change_nothing(tmp_path):
    import json

    from blacklion import runner

    clean = runner.run(_ring(tmp_path, "clean"), tmp_path / "clean", quiet=True)
    assert clean["status"] == "completed", clean["error"]
    stop, sent = threading.Event(), [0]

    def rogue():
        ep = tmp_path / "rogue" / "endpoints.json"
        while not ep.exists() and not stop.is_set():
            time.sleep(0.01)  # polling for a file the run writes; nothing to wait on instead
        path = ux.path_of(json.loads(ep.read_text())["control"])
        frame = lambda b: struct.pack(">I", len(b)) + b  # noqa: E731
        while not stop.is_set():
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                s.connect(path)
                s.sendall(frame(b"\xff\xfe\xfd") + frame(b"\x0a\x00"))  # garbage, empty register
                s.sendall(struct.pack(">I", 5000) + b"x" * 100)  # above max_frame_bytes
                sent[0] += 3
            except OSError:
                pass
            finally:
                s.close()
            time.sleep(0.005)

    t = threading.Thread(target=rogue)
    t.start()
    try:
        s = _ring(tmp_path, "rogue", extra="pace = 2")  # 0.5 s of wall time under fire
        summary = runner.run(s, tmp_path / "rogue", quiet=True)
    finally:
        stop.set()
        t.join()
    assert summary["status"] == "completed", summary["error"]
    assert sent[0] > 30 and summary["stats"]["rejected_control"] > 10
    rec = lambda d: (tmp_path / d / "recording.blr").read_bytes()  # noqa: E731
    assert rec("rogue") == rec("clean")


def test_a_node_on_the_unix_link_sees_its_controller_die_at_once(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    p = tmp_path / "ext.toml"
    p.write_text(
        'dt = 0.1\nduration = 10\npace = 0.01\n[controller]\ntransport = "unix"\n'
        '[[nodes]]\nname = "a"\n' + EXTERNAL + 'config = { subscribe = ["a.out"] }\n'
    )
    run = tmp_path / "run"
    bl = [sys.executable, "-m", "blacklion"]
    ctl = subprocess.Popen([*bl, "controller", str(p), "--out", str(run), "--quiet"])
    a = None
    try:
        ep = run / "endpoints.json"
        deadline = time.monotonic() + 30
        while not ep.exists():
            assert time.monotonic() < deadline and ctl.poll() is None
            time.sleep(0.02)
        import json

        addr = json.loads(ep.read_text())["control"]
        assert addr.startswith("unix://")
        a = subprocess.Popen(
            [*bl, "node", "--controller", addr, "--name", "a", "--type", "null"],
            stderr=subprocess.PIPE,
            text=True,
        )
        rec = run / "recording.blr"
        while not rec.exists() or rec.stat().st_size < 40:  # ticking
            assert time.monotonic() < deadline
            time.sleep(0.02)
        os.kill(ctl.pid, signal.SIGKILL)
        t0 = time.monotonic()
        assert a.wait(20) == 4  # EXIT_CONTROLLER_LOST
        assert time.monotonic() - t0 < 3  # the end of the link, not a heartbeat timeout
        assert "closed the link" in a.stderr.read()
    finally:
        for proc in (ctl, a):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()


def _frame(n: int) -> bytes:
    return struct.pack(">I", n) + bytes(n)


def test_an_unregistered_connection_may_send_small_frames_only(server):
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    raw.connect(server.path)
    fd = accept_one(server, trust=False)
    raw.sendall(_frame(100) + struct.pack(">I", ux.PENDING_FRAME + 1))
    select.select([fd], [], [], 5)
    _, got, open_ = server.read(fd)  # one message per read before it registers
    assert got == [[bytes(100)]] and open_ and server.rejected == 0
    _, got, open_ = server.parse(fd)
    assert got == [] and not open_ and server.rejected == 1
    assert "before the node has registered" in server.why
    raw.close()


def test_before_its_node_registers_a_connection_gives_one_message_per_read(server):
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    raw.connect(server.path)
    fd = accept_one(server, trust=False)
    raw.sendall(_frame(7) + _frame(0) * 5000)
    select.select([fd], [], [], 5)
    assert server.read(fd)[1] == [[bytes(7)]]
    server.trust(server.by_fd[fd].identity)
    _, rest, open_ = server.parse(fd)
    assert open_ and rest == [[b""]] * 5000
    raw.close()


def test_one_read_takes_at_most_the_budget_and_leaves_the_rest_queued(server):
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    raw.connect(server.path)
    fd = accept_one(server)
    stream = _frame(1000) * (4 * ux.READ_BUDGET // 1004)
    writer = threading.Thread(target=raw.sendall, args=(stream,), daemon=True)
    writer.start()  # it blocks while the kernel's buffer is full: there is always more
    select.select([fd], [], [], 5)
    _, got, open_ = server.read(fd)
    assert open_ and 0 < len(got) <= ux.READ_BUDGET // 1004 + 1
    assert select.select([fd], [], [], 5)[0]  # the rest waits for the next turn
    while writer.is_alive():
        server.read(fd)
    raw.close()


def test_unregistered_connections_beyond_the_cap_close_the_oldest_and_time_out(server):
    server.max_pending, server.handshake_s = 3, 0.5
    peers, fds = [], []
    for _ in range(5):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(server.path)
        peers.append(s)
        fds += server.accept(time.monotonic()) or [accept_one(server, trust=False)]
    assert len(server.by_fd) == 3 and server.refused == 2
    assert sorted(server.take_dropped()) == sorted(fds[:2])
    server.trust(server.by_fd[fds[4]].identity)  # registered: stays
    server.expire(time.monotonic() + 1)
    assert list(server.by_fd) == [fds[4]] and server.expired == 2
    for s in peers[:4]:
        s.settimeout(5)
        assert s.recv(10) == b""  # closed: the peer sees its end
    for s in peers:
        s.close()


def test_after_an_error_the_connection_is_half_closed_and_what_it_sends_is_discarded(server):
    link = ux.UnixLink(server.address)
    fd = accept_one(server)
    ident = server.by_fd[fd].identity
    server.send(ident, b"error")
    server.close_after(ident)
    assert link.recv() == b"error"
    link.send(b"ignored")
    select.select([fd], [], [], 5)
    _, got, _ = server.read(fd)
    assert got == []
    server.expire(time.monotonic() + ux.LINGER_S + 1)
    assert fd not in server.by_fd
    link.close()
