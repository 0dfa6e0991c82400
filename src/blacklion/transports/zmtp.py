"""ZMTP 3.0 (ZeroMQ's wire protocol, rfc.zeromq.org/spec/23, NULL security) spoken on the
socket itself, for the control link over ``tcp`` and ``ipc``: the controller's end as a ROUTER
(``ZmtpControlServer``) and a node's end as a DEALER (``ZmtpLink``; the C++ Delegate's is
``detail::UnixLink`` in cpp/src/detail.hpp). Either end works with libzmq's DEALER or ROUTER:
the bytes on the wire are ZMTP, frame for frame.

Why: libzmq moves every message through an I/O thread of its own, so a Tick wakes the
controller's I/O thread, then the node's, then the node's thread, and the Tock the same way
back — six thread wake-ups per tick, each tens of µs on a virtual machine that halts idle
cores (docs/transports.md). Written to the socket by the thread that has the frame and read
by the thread that waits for it, a tick costs two.

``ZmtpPeer`` is the sans-I/O codec of one connection at the controller: bytes in, messages
(lists of frames) and bytes to write out. ``ZmtpControlServer`` is ``UnixControlServer`` over
it: the same interface, so the controller's I/O loop and the tick engine treat both kinds of
link alike. With ``[security] curve`` both ends keep libzmq (CURVE is not spoken here), and
``BLACKLION_ZMTP=0`` makes a process's end libzmq's (to compare, or to fall back).

What the controller accepts: a greeting with signature ``FF … 7F``, version 3 or later (it
answers 3.0, which libzmq 4 speaks), mechanism NULL; a READY command whose ``Socket-Type`` is
DEALER; then frames (flag bits 0 MORE, 1 LONG, 2 COMMAND). A PING command gets its PONG; an
ERROR or an unknown command is ignored once the link is open. Anything else — a bad
greeting, another mechanism or socket type, a frame above ``max_frame_bytes`` (above
``unix.PENDING_FRAME`` before the node has registered), reserved flag bits, a message before
READY, a frame with MORE (the control link carries one frame per message, so a message of
several frames is refused at its first, not held until it ends) — closes the link with a ZMTP
ERROR and counts as a rejected frame, like libzmq's ``maxmsgsize``; the run goes on. Reads
are bounded per loop turn as for the unix link (``unix.READ_BUDGET``), and so are the messages
taken from a connection that has not registered (``unix.UNTRUSTED_MESSAGES``).
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time

from blacklion.transports import ZMTP_IDENTITY
from blacklion.transports import unix as ux

#: the identity prefix of ZMTP peers in the controller (unix links have b"unix:")
IDENTITY_PREFIX = ZMTP_IDENTITY
GREETING_SIZE = 64
_LONG = struct.Struct(">Q")
_PROP = struct.Struct(">I")
MORE, LONG, COMMAND = 0x01, 0x02, 0x04


def enabled() -> bool:
    """Whether the controller serves tcp and ipc control links itself (``BLACKLION_ZMTP``,
    default on; ``0``: libzmq's ROUTER, as before)."""
    return os.environ.get("BLACKLION_ZMTP", "1") != "0"


class ZmtpError(Exception):
    """The peer broke ZMTP (or this endpoint's limits): the link is closed."""

    messages: list[list[bytes]]  # set by ZmtpPeer.messages: the whole messages before it


def greeting() -> bytes:
    """This end's greeting: ZMTP 3.0, NULL, not as-server (NULL has no server)."""
    return b"\xff" + bytes(8) + b"\x7f" + b"\x03\x00" + b"NULL".ljust(20, b"\0") + bytes(32)


def frame(data: bytes, flags: int = 0) -> bytes:
    """One frame: flags, a 1- or 8-byte size, the body."""
    n = len(data)
    if n < 256:
        return bytes((flags, n)) + data
    return bytes((flags | LONG,)) + _LONG.pack(n) + data


def command(name: bytes, data: bytes = b"") -> bytes:
    return frame(bytes((len(name),)) + name + data, COMMAND)


def properties(props: dict[bytes, bytes]) -> bytes:
    return b"".join(bytes((len(k),)) + k + _PROP.pack(len(v)) + v for k, v in props.items())


def parse_properties(data: bytes) -> dict[str, bytes]:
    """A READY command's metadata; names lower-cased (ZMTP names are case-insensitive)."""
    out, pos = {}, 0
    while pos < len(data):
        n = data[pos]
        name = data[pos + 1 : pos + 1 + n]
        pos += 1 + n
        if len(name) != n or pos + 4 > len(data):
            raise ZmtpError("a malformed READY property")
        (size,) = _PROP.unpack_from(data, pos)
        pos += 4
        value = data[pos : pos + size]
        if len(value) != size:
            raise ZmtpError("a malformed READY property")
        pos += size
        out[name.decode("ascii", "replace").lower()] = value
    return out


def command_parts(body: bytes) -> tuple[bytes, bytes]:
    """A command frame's body -> (name, data)."""
    n = body[0] if body else 0
    return body[1 : 1 + n], body[1 + n :]


def check_ready(name: bytes, data: bytes, socket_type: bytes) -> None:
    """The peer's first command must be READY with this ``Socket-Type``; ZmtpError if not."""
    if name != b"READY":
        raise ZmtpError(f"{name.decode('ascii', 'replace')!r} before READY")
    kind = parse_properties(data).get("socket-type", b"")
    if kind != socket_type:
        raise ZmtpError(f"Socket-Type {kind.decode('ascii', 'replace')!r} ({socket_type.decode()})")


def check_greeting(g: bytes | bytearray) -> None:
    """ZmtpError unless ``g`` (the peer's greeting, or as much of it as came) is ZMTP 3 or
    later with NULL."""
    if g and g[0] != 0xFF:
        raise ZmtpError("not a ZMTP 3 greeting (ZMTP 1.0 and 2.0 peers are not served)")
    if len(g) >= 10 and not g[9] & 0x01:
        raise ZmtpError("not a ZMTP 3 greeting")
    if len(g) >= GREETING_SIZE:
        if g[10] < 3:
            raise ZmtpError(f"ZMTP {g[10]}.{g[11]} (3.0 or later is served)")
        mechanism = bytes(g[12:32]).rstrip(b"\0")
        if mechanism != b"NULL":
            raise ZmtpError(f"security mechanism {mechanism.decode('ascii', 'replace')!r} (NULL)")


#: what this end sends at once on a new connection: its greeting and its READY
HANDSHAKE = greeting() + command(
    b"READY", properties({b"Socket-Type": b"ROUTER", b"Identity": b""})
)
#: a node's: the same as a DEALER
DEALER_HANDSHAKE = greeting() + command(
    b"READY", properties({b"Socket-Type": b"DEALER", b"Identity": b""})
)


class ZmtpPeer:
    """One connection's ZMTP state, without I/O: ``feed`` bytes read from the socket, get back
    the complete messages (each a list of frames); ``output`` holds what to write (a PONG).
    ``buf`` may be the connection's own input buffer: what is not yet a message stays there."""

    __slots__ = ("max_frame", "state", "buf", "parts", "output", "multipart")

    def __init__(self, max_frame: int, buf: bytearray | None = None, multipart: bool = False):
        self.max_frame = max_frame
        self.multipart = multipart  # accept messages of several frames (False: the controller)
        self.state = "greeting"  # -> "ready" (waiting for READY) -> "open"
        self.buf = bytearray() if buf is None else buf
        self.parts: list[bytes] = []  # frames of a message with MORE still to come
        self.output = bytearray()

    def ready_for_one(self) -> bool:
        """Whether one whole short frame, all that was read, is a message of its own (the
        reader's shortcut): open, and no message's first frames waiting for it."""
        return self.state == "open" and not self.parts and not self.buf

    def feed(self, data: bytes) -> list[list[bytes]]:
        """The messages completed by ``data``; raises ZmtpError (close the link)."""
        self.buf += data
        return self.messages()

    def messages(self, limit: int | None = None) -> list[list[bytes]]:
        """The complete messages in what is buffered (``feed`` without new bytes); at most
        ``limit`` of them (the rest stays buffered, unparsed)."""
        buf = self.buf
        out: list[list[bytes]] = []
        pos = 0
        try:
            if self.state == "greeting":
                check_greeting(buf[:GREETING_SIZE])
                if len(buf) < GREETING_SIZE:
                    return out
                pos = GREETING_SIZE
                self.state = "ready"
            while len(buf) - pos >= 2 and (limit is None or len(out) < limit):
                flags = buf[pos]
                if flags & ~(MORE | LONG | COMMAND):
                    raise ZmtpError(f"reserved frame flags {flags:#04x}")
                if flags & LONG:
                    if len(buf) - pos < 9:
                        break
                    (n,) = _LONG.unpack_from(buf, pos + 1)
                    head = 9
                else:
                    n, head = buf[pos + 1], 2
                if n > self.max_frame:
                    raise ZmtpError(f"a {n}-byte frame (the limit is {self.max_frame})")
                if len(buf) - pos - head < n:
                    break
                body = bytes(buf[pos + head : pos + head + n])
                pos += head + n
                if flags & COMMAND:
                    self._command(body)
                elif self.state != "open":
                    raise ZmtpError("a message before READY")
                elif flags & MORE and not self.multipart:
                    raise ZmtpError("a message of several frames (the control link takes one)")
                elif flags & MORE:
                    self.parts.append(body)
                else:
                    self.parts.append(body)
                    out.append(self.parts)
                    self.parts = []
        except ZmtpError as exc:
            exc.messages = out  # the messages before the bad frame still count
            raise
        finally:
            del buf[:pos]
        return out

    def _command(self, body: bytes) -> None:
        name, data = command_parts(body)
        if self.state == "ready":
            check_ready(name, data, b"DEALER")
            self.state = "open"
        elif name == b"PING":  # ZMTP 3.1 heartbeat: 2-byte TTL, then the context
            self.output += command(b"PONG", data[2:])
        # an ERROR, a PONG or a command this end does not know: nothing to do


class _Conn(ux._Conn):
    __slots__ = ("peer",)

    def __init__(self, sock: socket.socket, identity: bytes, max_frame: int):
        super().__init__(sock, identity)
        self.peer = ZmtpPeer(max_frame, self.inbuf)  # unread bytes in inbuf, for the engine

    @property
    def idle(self) -> bool:
        return not self.outbuf and not self.peer.parts  # no message half in


def _sockaddr(endpoint: str) -> tuple[int, str | tuple]:
    """``tcp://host:port`` or ``ipc://path`` -> (address family, socket address). A bind's
    ``*`` means any host or a free port; ``ipc://@name`` is the abstract namespace."""
    if endpoint.startswith("ipc://"):
        path = endpoint[len("ipc://") :]
        return socket.AF_UNIX, "\0" + path[1:] if path.startswith("@") else path
    if not endpoint.startswith("tcp://"):
        raise ValueError(f"not a tcp:// or ipc:// endpoint: {endpoint!r}")
    host, _, port = endpoint[len("tcp://") :].rpartition(":")
    host = host.strip("[]")
    host = "0.0.0.0" if host in ("*", "") else host
    info = socket.getaddrinfo(host, 0 if port == "*" else int(port), type=socket.SOCK_STREAM)
    return info[0][0], info[0][4]


def _bind_address(endpoint: str) -> tuple[socket.socket, str | None]:
    """A listening socket for the endpoint; and the ipc path to remove at the end."""
    family, addr = _sockaddr(endpoint)
    s = socket.socket(family, socket.SOCK_STREAM)
    if family == socket.AF_UNIX:
        assert isinstance(addr, str)  # a path (_sockaddr)
        s.bind(addr)
        if addr.startswith("\0"):
            return s, None
        os.chmod(addr, 0o600)  # the ipc directory is private too: this user's nodes only
        return s, addr
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(addr)
    return s, None


class ZmtpControlServer(ux.UnixControlServer):
    """The controller's control endpoint over tcp or ipc: ZMTP to each node's DEALER, each
    connection a ROUTER-like identity (``zmtp:N``). Frames are read and written by the thread
    that handles them (the I/O loop, or the tick engine during a slice)."""

    prefix = IDENTITY_PREFIX
    kind = "zmtp"
    # its connections are its own (_connection makes them)
    by_fd: dict[int, _Conn]  # type: ignore[assignment]
    by_identity: dict[bytes, _Conn]  # type: ignore[assignment]

    def __init__(self, endpoint: str, max_frame_bytes: int):
        sock, path = _bind_address(endpoint)
        self._serve(sock, path, max_frame_bytes)
        self.tcp = sock.family != socket.AF_UNIX

    @property
    def address(self) -> str:
        if not self.tcp:
            assert self.path is not None  # None: ipc://@name (abstract), which Endpoints never is
            return "ipc://" + self.path
        host, port = self.sock.getsockname()[:2]
        return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"

    def _connection(self, sock: socket.socket, identity: bytes) -> _Conn:
        if self.tcp:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # as libzmq does
        c = _Conn(sock, identity, min(ux.PENDING_FRAME, self.max_frame_bytes))
        try:  # a new socket's buffer takes it at once; what does not waits in outbuf
            sent = sock.send(HANDSHAKE)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:  # gone already: its first read says so
            sent = len(HANDSHAKE)
        c.outbuf += HANDSHAKE[sent:]
        return c

    def trust(self, identity: bytes) -> None:
        super().trust(identity)
        c = self.by_identity.get(identity)
        if c is not None:
            c.peer.max_frame = self.max_frame_bytes

    def _whole(self, c: _Conn, chunk: bytes) -> bytes | None:  # type: ignore[override]  # (by_fd)
        if chunk[0] == 0 and len(chunk) > 1 and len(chunk) == chunk[1] + 2:
            if c.peer.ready_for_one():
                return chunk[2:]
        return None

    def _frames(self, c, open_: bool) -> tuple[bytes, list[list[bytes]], bool]:
        peer = c.peer  # its buffer is c.inbuf: unread bytes stay where the tick engine looks
        try:  # before it has registered, one message at a time (ux.UNTRUSTED_MESSAGES)
            messages = peer.messages(None if c.trusted else ux.UNTRUSTED_MESSAGES)
        except ZmtpError as exc:
            self.rejected += 1
            self.why = str(exc)
            reason = self.why.encode()[:255]
            try:  # tell the peer why (best effort): ZMTP's ERROR command
                c.sock.send(command(b"ERROR", bytes((len(reason),)) + reason))
            except OSError:
                pass
            return c.identity, getattr(exc, "messages", []), False
        if peer.output:  # a PONG
            c.outbuf += peer.output
            peer.output.clear()
            self.flush(c.sock.fileno())
        return c.identity, messages, open_

    def encode(self, data: bytes) -> bytes:
        return frame(data)


def _connect(address: str, deadline: float) -> socket.socket:
    """A connected stream socket to ``tcp://host:port`` or ``ipc://path``, retrying while it
    is refused or missing (the controller may not have bound yet, as with ZeroMQ's connect)."""
    family, target = _sockaddr(address)
    while True:
        s = socket.socket(family, socket.SOCK_STREAM)
        # bounded by the deadline: a host that drops the SYN holds a blocking connect for minutes
        s.settimeout(max(0.001, deadline - time.monotonic()))
        try:
            s.connect(target)
            s.settimeout(None)
            return s
        except TimeoutError:
            s.close()
            raise ConnectionError(f"cannot connect to {address}: timed out") from None
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            s.close()
            if time.monotonic() >= deadline:
                raise ConnectionError(f"cannot connect to {address}: {exc}") from None
            time.sleep(0.02)


class ZmtpLink(ux.UnixLink):
    """A node's end of a tcp/ipc control link, ZMTP as a DEALER on the socket itself (no
    libzmq I/O thread); quacks like ``UnixLink`` (and so like the Delegate's DEALER). Reads
    take one frame at a time, so polling the descriptor never misses a queued frame. Works
    with the controller's ``ZmtpControlServer`` and with any libzmq ROUTER."""

    def __init__(self, address: str, connect_timeout_s: float = 30.0):
        self.address = address
        deadline = time.monotonic() + connect_timeout_s
        self.sock = _connect(address, deadline)
        if self.sock.family != socket.AF_UNIX:
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._poll = select.poll()
        self._poll.register(self.sock, select.POLLIN)
        self.closed = False
        try:
            self._handshake(deadline)
        except (OSError, ZmtpError, ux.LinkClosed) as exc:
            self.sock.close()
            raise ConnectionError(f"cannot connect to {address}: {exc}") from None

    def _handshake(self, deadline: float) -> None:
        self.sock.sendall(DEALER_HANDSHAKE)
        self.sock.settimeout(max(1.0, deadline - time.monotonic()))  # a silent peer
        check_greeting(self._exact(GREETING_SIZE, " in the ZMTP handshake"))
        flags, body = self._frame()
        if not flags & COMMAND:
            raise ZmtpError("a message before READY")
        check_ready(*command_parts(body), b"ROUTER")
        self.sock.settimeout(None)

    def _exact(self, n: int, where: str = " mid-frame") -> bytes:
        buf = bytearray(n)
        view, got = memoryview(buf), 0
        while got < n:
            k = self.sock.recv_into(view[got:], n - got)
            if not k:
                raise ux.LinkClosed(f"controller at {self.address} closed the link{where}")
            got += k
        return bytes(buf)

    def _frame(self) -> tuple[int, bytes]:
        flags, n = self._exact(2, "")
        if flags & LONG:
            (n,) = _LONG.unpack(bytes((n,)) + self._exact(7))
        return flags, self._exact(n) if n else b""

    def send(self, data: bytes) -> None:
        self.sock.sendall(frame(data))

    def recv(self) -> bytes:
        """One message's frame; a PING is answered and other commands skipped on the way."""
        while True:
            flags, body = self._frame()
            if not flags & COMMAND:
                return body
            name, data = command_parts(body)
            if name == b"PING":  # 2-byte TTL, then the context
                self.sock.sendall(command(b"PONG", data[2:]))
