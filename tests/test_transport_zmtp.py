"""The controller's own ZMTP endpoint (src/blacklion/transports/zmtp.py) against real libzmq
DEALERs (pyzmq) and raw sockets: the handshake, frames of every size both ways, multi-frame
messages, heartbeats, and every way a peer can break the protocol (rejected, counted, closed)."""

from __future__ import annotations

import select
import socket
import stat
import struct
import time

import pytest
import zmq
from test_transport_unix import accept_one

from blacklion.transports import zmtp

MAX = 4 << 20


@pytest.fixture(params=["ipc", "tcp"])
def server(request, tmp_path):
    ep = f"ipc://{tmp_path}/control" if request.param == "ipc" else "tcp://127.0.0.1:*"
    s = zmtp.ZmtpControlServer(ep, MAX)
    yield s
    s.close()


@pytest.fixture
def ctx():
    c = zmq.Context()
    yield c
    c.destroy(linger=0)


def read(server, fd, n, timeout=5.0):
    """Read until ``n`` messages have come; (identity, messages, still open)."""
    got, deadline, open_ = [], time.monotonic() + timeout, True
    while len(got) < n and open_ and time.monotonic() < deadline:
        select.select([fd], [], [], 0.1)
        ident, messages, open_ = server.read(fd)
        got += messages
    return ident, got, open_


def test_a_dealer_talks_to_the_server_with_frames_of_every_size(server, ctx):
    d = ctx.socket(zmq.DEALER)
    d.connect(server.address)
    fd = accept_one(server)
    payloads = [b"", b"x", bytes(255), bytes(256), bytes(range(256)) * 4, bytes(3 << 20)]
    for p in payloads:
        d.send(p)
    ident, got, open_ = read(server, fd, len(payloads))
    assert open_ and got == [[p] for p in payloads]
    assert ident.startswith(zmtp.IDENTITY_PREFIX)
    # and back: the 3 MiB one fills the kernel buffer (made small: tcp's grows), the rest
    # waits for POLLOUT
    server.by_fd[fd].sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 16)
    pending = None
    for p in payloads:
        pending = server.send(ident, p) or pending
    assert pending == fd
    deadline = time.monotonic() + 10
    back = []
    while len(back) < len(payloads) and time.monotonic() < deadline:
        if server.by_fd[fd].outbuf:
            server.flush(fd)
        if d.poll(10):
            back.append(d.recv())
    assert back == payloads
    d.close(linger=0)


def test_a_multi_frame_message_is_refused_at_its_first_frame(server, ctx):
    """The control link carries one frame per message: a message of several frames closes the
    link at once instead of being held (a peer that never ends one cannot pile up frames)."""
    d = ctx.socket(zmq.DEALER)
    d.connect(server.address)
    fd = accept_one(server)
    d.send(b"alone")
    d.send_multipart([b"one", bytes(300), b"three"])
    _, got, open_ = read(server, fd, 2, timeout=1)
    assert got == [[b"alone"]] and not open_
    assert server.rejected == 1 and "several frames" in server.why


def test_a_frame_with_more_closes_the_link_before_its_message_ends(tmp_path):
    s = zmtp.ZmtpControlServer(f"ipc://{tmp_path}/c", MAX)
    try:
        raw = raw_peer(s)
        fd = accept_one(s)
        raw.sendall(zmtp.frame(b"first", zmtp.MORE))
        _, got, open_ = read(s, fd, 1, timeout=0.5)
        assert got == [] and not open_ and s.rejected == 1
        raw.close()
    finally:
        s.close()


def test_bytes_fed_one_at_a_time_give_the_same_messages():
    peer = zmtp.ZmtpPeer(MAX, multipart=True)
    ready = zmtp.command(b"READY", zmtp.properties({b"Socket-Type": b"DEALER", b"Identity": b""}))
    stream = zmtp.greeting() + ready + zmtp.frame(b"a", zmtp.MORE) + zmtp.frame(bytes(1000))
    got = []
    for i in range(len(stream)):
        got += peer.feed(stream[i : i + 1])
    assert got == [[b"a", bytes(1000)]] and peer.state == "open"


def raw_peer(server, greeting=None, socket_type=b"DEALER"):
    """A hand-made ZMTP peer: connected and greeted (and READY when socket_type is given)."""
    addr = server.address
    if addr.startswith("ipc://"):
        s = socket.socket(socket.AF_UNIX)
        s.connect(addr[len("ipc://") :])
    else:
        host, port = addr[len("tcp://") :].rsplit(":", 1)
        s = socket.create_connection((host, int(port)))
    s.sendall(greeting if greeting is not None else zmtp.greeting())
    if socket_type is not None:
        s.sendall(zmtp.command(b"READY", zmtp.properties({b"Socket-Type": socket_type})))
    return s


def received(s: socket.socket, n: int, timeout=5.0) -> bytes:
    s.settimeout(timeout)
    b = b""
    while len(b) < n:
        chunk = s.recv(n - len(b))
        if not chunk:
            break
        b += chunk
    return b


def test_the_server_greets_as_a_router_at_once(server):
    s = raw_peer(server, greeting=b"", socket_type=None)  # says nothing itself
    accept_one(server)
    got = received(s, len(zmtp.HANDSHAKE))
    assert got[:1] == b"\xff" and got[9:10] == b"\x7f" and got[10] == 3
    assert got[12:16] == b"NULL"
    body = got[64 + 2 :]
    assert body[1:6] == b"READY"
    assert zmtp.parse_properties(body[6:])["socket-type"] == b"ROUTER"
    s.close()


def test_a_ping_gets_its_pong(server):
    s = raw_peer(server)
    fd = accept_one(server)
    received(s, len(zmtp.HANDSHAKE))
    s.sendall(zmtp.command(b"PING", b"\x00\x10" + b"ctx") + zmtp.frame(b"after"))
    _, got, open_ = read(server, fd, 1)
    assert open_ and got == [[b"after"]]
    assert received(s, len(zmtp.command(b"PONG", b"ctx"))) == zmtp.command(b"PONG", b"ctx")
    s.close()


BAD = {
    "not ZMTP at all": (b"GET / HTTP/1.1\r\n" + bytes(60), b"DEALER", "not a ZMTP 3 greeting"),
    "ZMTP 2": (b"\xff" + bytes(8) + b"\x7f\x01\x00" + bytes(52), b"DEALER", "ZMTP 1.0"),
    "CURVE": (
        b"\xff" + bytes(8) + b"\x7f\x03\x00" + b"CURVE".ljust(20, b"\0") + bytes(32),
        b"DEALER",
        "'CURVE'",
    ),
    "a REQ socket": (None, b"REQ", "Socket-Type 'REQ'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_peer_that_breaks_the_handshake_is_rejected_and_closed(server, case):
    greeting, socket_type, why = BAD[case]
    s = raw_peer(server, greeting, socket_type)
    fd = accept_one(server)
    _, got, open_ = read(server, fd, 1)
    assert got == [] and not open_ and server.rejected == 1
    assert why in server.why
    s.close()


def test_an_oversized_or_reserved_frame_is_rejected_and_closed(tmp_path):
    s = zmtp.ZmtpControlServer(f"ipc://{tmp_path}/c", 1000)
    try:
        for bad in (zmtp.frame(bytes(1001)), b"\x08\x01x"):  # too big; a reserved flag bit
            raw = raw_peer(s)
            fd = accept_one(s)
            raw.sendall(bad)
            _, got, open_ = read(s, fd, 1)
            assert got == [] and not open_
            s.drop(fd)
            raw.close()
        assert s.rejected == 2
        assert s.send(b"zmtp:1", b"hello") is None  # gone, like a ROUTER's unknown peer
    finally:
        s.close()


def test_a_frame_before_ready_is_rejected(server):
    s = raw_peer(server, socket_type=None)
    s.sendall(zmtp.frame(b"early"))
    fd = accept_one(server)
    _, got, open_ = read(server, fd, 1)
    assert got == [] and not open_ and "before READY" in server.why
    s.close()


def test_bind_addresses_and_the_ipc_socket_file(tmp_path):
    s = zmtp.ZmtpControlServer("tcp://127.0.0.1:*", MAX)
    try:
        host, port = s.address[len("tcp://") :].rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0
    finally:
        s.close()
    path = tmp_path / "control"
    s = zmtp.ZmtpControlServer(f"ipc://{path}", MAX)
    assert s.address == f"ipc://{path}"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    s.close()
    assert not path.exists()
    with pytest.raises(ValueError, match="not a tcp:// or ipc://"):
        zmtp.ZmtpControlServer("inproc://x", MAX)


def test_the_end_of_the_link_is_seen(server, ctx):
    d = ctx.socket(zmq.DEALER)
    d.connect(server.address)
    fd = accept_one(server)
    d.send(b"bye")
    d.close(linger=1000)
    _, got, open_ = read(server, fd, 2)
    assert got == [[b"bye"]] and not open_


def test_long_frame_header_is_big_endian():
    assert zmtp.frame(bytes(256))[:9] == b"\x02" + struct.pack(">Q", 256)


# --- a node's end: ZmtpLink (and the C++ Delegate's, in cpp/tests/test_transport.cpp) ------


def test_a_zmtp_link_talks_to_the_server_and_to_a_libzmq_router(server, ctx):
    import concurrent.futures

    with concurrent.futures.ThreadPoolExecutor(1) as pool:  # the handshake waits for the
        made = pool.submit(zmtp.ZmtpLink, server.address, 5)  # server's greeting: accept it
        fd = accept_one(server)
        link = made.result(5)
    link.send(b"register")
    link.send(bytes(70000))
    ident, got, open_ = read(server, fd, 2)
    assert open_ and got == [[b"register"], [bytes(70000)]]
    server.send(ident, b"tick")
    server.send(ident, bytes(300))
    assert link.poll(5000) and link.recv() == b"tick" and link.recv() == bytes(300)
    assert not link.readable()
    link.close()
    # the same link against libzmq's own ROUTER
    router = ctx.socket(zmq.ROUTER)
    router.bind("tcp://127.0.0.1:*")
    link = zmtp.ZmtpLink(router.getsockopt_string(zmq.LAST_ENDPOINT), 5)
    link.send(b"hello")
    rid, body = router.recv_multipart()
    assert body == b"hello"
    router.send_multipart([rid, bytes(1000)])
    assert link.recv() == bytes(1000)
    link.close()


def test_a_zmtp_link_to_nothing_or_to_a_non_zmtp_peer_is_a_connection_error(tmp_path):
    with pytest.raises(ConnectionError, match="nobody"):
        zmtp.ZmtpLink(f"ipc://{tmp_path}/nobody", 0.05)
    ls = socket.socket(socket.AF_UNIX)
    ls.bind(str(tmp_path / "http"))
    ls.listen()
    import threading

    def serve():
        c, _ = ls.accept()
        c.sendall(b"HTTP/1.1 400 Bad Request\r\n" + bytes(60))
        time.sleep(0.5)
        c.close()

    t = threading.Thread(target=serve)
    t.start()
    with pytest.raises(ConnectionError, match="not a ZMTP 3 greeting"):
        zmtp.ZmtpLink(f"ipc://{tmp_path}/http", 5)
    t.join()
    ls.close()


def test_a_zmtp_link_gives_up_a_hanging_connect_at_its_timeout():
    """A listener whose accept queue is full drops the SYN (on loopback), as an unreachable
    host would: a blocking connect would hang for minutes; the link gives up in time."""
    ls = socket.socket()
    ls.bind(("127.0.0.1", 0))
    ls.listen(0)
    fill = []
    for _ in range(4):  # never accepted
        c = socket.socket()
        c.setblocking(False)
        try:
            c.connect(ls.getsockname())
        except BlockingIOError:
            pass
        fill.append(c)
    time.sleep(0.05)  # the fill's handshakes complete (not a wait for a message)
    host, port = ls.getsockname()
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match="timed out"):
        zmtp.ZmtpLink(f"tcp://{host}:{port}", 0.3)
    assert 0.25 < time.monotonic() - t0 < 3
    for c in fill:
        c.close()
    ls.close()


# --- whole runs: every pairing of the two ends gives the same recording -----------------


@pytest.mark.parametrize("transport", ["ipc", "tcp"])
def test_zmtp_and_libzmq_ends_pair_every_way_with_the_same_recording(
    tmp_path, monkeypatch, transport
):
    """The controller's ZMTP endpoint or libzmq's ROUTER (BLACKLION_ZMTP in its environment),
    each with nodes on ZMTP links and on libzmq DEALERs (the node's env): a C++ null node and
    Python nodes on the C++ and on the Python Delegate. Same bytes each time."""
    import json

    from conftest import ROOT
    from test_runs import go, scen

    cpp = ROOT / "build" / "cpp" / "blacklion-null-node"
    if not cpp.exists():
        pytest.skip("make cpp")

    def run(name, controller_zmtp, node_zmtp):
        monkeypatch.setenv("BLACKLION_ZMTP", controller_zmtp)
        env = f'env = {{ BLACKLION_ZMTP = "{node_zmtp}" }}\n'
        kinds = ('type = "null"', 'type = "null"\nengine = "python"', f'command = ["{cpp}"]')
        nodes = [
            f'[[nodes]]\nname = "n{i}"\n{kind}\n{env}'
            f'config = {{ subscribe = ["n{(i - 1) % 3}.out"], payload_bytes = 64 }}\n'
            for i, kind in enumerate(kinds)
        ]
        s = scen(tmp_path, transport, nodes, dt=0.01, duration=0.5)
        summary, run_dir = go(s, tmp_path, name)
        assert summary["status"] == "completed", summary["error"]
        want = "zmtp" if controller_zmtp == "1" else "libzmq"
        assert json.loads((run_dir / "summary.json").read_text())["control_server"] == want
        return (run_dir / "recording.blr").read_bytes()

    base = run("zz", "1", "1")
    assert len(base) > 1000
    assert run("zl", "1", "0") == base  # libzmq DEALERs to the ZMTP endpoint
    assert run("lz", "0", "1") == base  # ZMTP links to libzmq's ROUTER
    assert run("ll", "0", "0") == base  # libzmq at both ends, as before


def test_before_its_node_registers_a_connection_gives_one_message_per_read(server):
    """A flood of empty frames (each a message) costs the loop one message per turn until the
    connection is trusted; then what waited is parsed, in order."""
    raw = raw_peer(server)
    fd = accept_one(server, trust=False)
    raw.sendall(zmtp.frame(b"register") + zmtp.frame(b"") * 5000)
    _, got, open_ = read(server, fd, 1)
    assert got == [[b"register"]] and open_
    _, more, _ = server.read(fd)  # nothing new on the socket: still one at a time
    assert more == [[b""]]
    server.trust(server.by_fd[fd].identity)
    _, rest, open_ = server.parse(fd)
    assert open_ and rest == [[b""]] * 4999
    raw.close()
