"""The ``unix`` transport's control link: a plain Unix stream socket between a node and the
controller, with no ZeroMQ in the way.

Why: a lock-stepped tick is two small messages per node (Tick out, Tock back). Over ZeroMQ each
one hops through the sender's and the receiver's I/O threads, so it costs three thread
wake-ups; on a virtual machine that halts idle cores each wake-up is tens of µs. Written
straight to a Unix socket, the message wakes only its reader. Everything else (data plane,
listeners, ``blacklion ctl``) stays on ZeroMQ ipc, and the bytes are the same ``Control``
frames a DEALER would carry, so the protocol does not know which link it runs over.

Framing: each message is a 4-byte big-endian length, then that many bytes (one control
frame). The controller drops a connection that announces a frame above its
``max_frame_bytes`` and counts it as a rejected control frame. The address is
``unix://`` + the socket's absolute path.

What a connection may cost the controller (``UnixControlServer``, and so the ZMTP server over
tcp and ipc too), whoever is on the other end: one read of at most ``READ_BUDGET`` bytes per
loop turn; until the controller marks it ``trust``ed (its node registered) frames of at most
``PENDING_FRAME`` bytes and ``UNTRUSTED_MESSAGES`` messages per read, at most ``max_pending`` such connections (a new one evicts the
oldest) and ``handshake_s`` to register; accepts of at most ``ACCEPT_BATCH`` per turn, and
running out of descriptors refuses (``refused``) instead of failing. A connection the
controller has sent an Error is closed once the Error has left (``close_after``).

Waiting (both sides, every transport): ``spin_us`` > 0 makes a waiter poll without blocking for
up to that long (yielding the CPU between tries) before it sleeps in ``poll`` (``Spinner``); a
message that comes within the spin is seen at once, without the cost of waking a halted core
(on a virtual machine the sender's write alone costs ~90 µs when the reader's core is halted).
``BLACKLION_SPIN_US`` carries the scenario's ``controller.spin_us`` to the nodes the runner
starts.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import time

from blacklion.transports import UNIX_IDENTITY

SCHEME = "unix://"
_HEADER = struct.Struct(">I")
_POLLIN = select.POLLIN
_PEEK = socket.MSG_PEEK | socket.MSG_DONTWAIT
#: the identity prefix of unix-link peers in the controller
IDENTITY_PREFIX = UNIX_IDENTITY


def is_address(address: str) -> bool:
    return address.startswith(SCHEME)


def path_of(address: str) -> str:
    if not is_address(address):
        raise ValueError(f"not a unix:// address: {address!r}")
    return address[len(SCHEME) :]


def spin_us_from_env() -> float:
    """The node's spin budget from ``BLACKLION_SPIN_US`` (0 = always block at once)."""
    try:
        return max(0.0, float(os.environ.get("BLACKLION_SPIN_US", "0") or 0))
    except ValueError:
        return 0.0


class Spinner:
    """Spin-then-block waiting that adapts like Linux's haltpoll governor: it spins up to its
    budget; a wait that spinning caught, or that ended soon after it gave up, keeps the full
    budget; a wait that lasted longer halves it (down to 1/64), so a waiter whose messages come
    late stops burning CPU. ``max_us`` = 0: never spin."""

    __slots__ = ("max_s", "budget_s", "_gave_up")

    def __init__(self, max_us: float):
        self.max_s = max(0.0, max_us) * 1e-6
        self.budget_s = self.max_s
        self._gave_up = 0.0

    def spin(self, ready) -> bool:
        """Call ``ready()`` until it is true or the budget is spent (yielding between tries).
        False: the caller now blocks, then calls ``blocked()``."""
        if not self.max_s:
            return False
        clock, yield_ = time.perf_counter, os.sched_yield
        start = clock()
        end = start + self.budget_s
        while True:
            if ready():
                self.budget_s = self.max_s
                return True
            now = clock()
            if now >= end:
                self._gave_up = now
                return False
            yield_()

    def blocked(self) -> None:
        """After a blocking wait that followed a failed spin: adapt the budget."""
        if self.max_s:
            if time.perf_counter() - self._gave_up <= self.max_s:
                self.budget_s = self.max_s  # a little more spinning would have caught it
            else:
                self.budget_s = max(self.max_s / 64, self.budget_s / 2)


class LinkClosed(Exception):
    """The other end closed the link."""


class UnixLink:
    """A node's end of the control link; quacks like the Delegate's DEALER (``send``,
    ``recv``, ``poll``, ``fileno`` for a ``zmq.Poller``, ``readable``).

    Reads take exactly one frame off the socket (header, then body), so whatever was not read
    yet stays in the kernel and polling the descriptor never misses a queued frame."""

    def __init__(self, address: str, connect_timeout_s: float = 30.0):
        self.address = address
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        path = path_of(address)
        deadline = time.monotonic() + connect_timeout_s
        while True:  # like ZeroMQ's connect: the controller may not have bound yet
            try:
                self.sock.connect(path)
                break
            except (FileNotFoundError, ConnectionRefusedError) as exc:
                if time.monotonic() >= deadline:
                    self.sock.close()
                    raise ConnectionError(f"cannot connect to {address}: {exc}") from None
                time.sleep(0.02)
        self._hdr = bytearray(4)
        self._poll = select.poll()
        self._poll.register(self.sock, _POLLIN)
        self.closed = False

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> None:
        self.sock.sendall(_HEADER.pack(len(data)) + data)

    def readable(self) -> bool:
        """A frame (or the end of the link) is waiting: never blocks."""
        try:
            self.sock.recv(1, _PEEK)  # b"" (the end of the link) is news too
        except BlockingIOError:
            return False
        return True

    def poll(self, timeout_ms: int) -> bool:
        """Wait up to ``timeout_ms`` for a frame."""
        return bool(self._poll.poll(timeout_ms))

    def recv(self) -> bytes:
        view = memoryview(self._hdr)
        if self.sock.recv_into(view, 4, socket.MSG_WAITALL) != 4:
            raise LinkClosed(f"controller at {self.address} closed the link")
        (n,) = _HEADER.unpack(self._hdr)
        if n == 0:
            return b""
        body = bytearray(n)
        got = self.sock.recv_into(body, n, socket.MSG_WAITALL)
        if got != n:
            raise LinkClosed(f"controller at {self.address} closed the link mid-frame")
        return bytes(body)

    def close(self, linger: int | None = None) -> None:
        if not self.closed:
            self.closed = True
            self.sock.close()


#: bytes read from one connection per loop turn (a peer that streams cannot hold the loop)
READ_BUDGET = 1 << 18
#: the largest frame a connection whose node has not registered may send (a Register is small)
PENDING_FRAME = 1 << 16
#: messages taken per read from a connection whose node has not registered: its Register (the
#: rest waits, unparsed, for its answer; a flood of empty frames costs one message, not 2^17)
UNTRUSTED_MESSAGES = 1
#: connections accepted per loop turn at most (a flood of connects waits in the kernel)
ACCEPT_BATCH = 64
#: after an Error: how long the controller waits for the peer to close before it does
LINGER_S = 2.0


class _Conn:
    __slots__ = ("sock", "identity", "inbuf", "outbuf", "trusted", "born", "closing")

    def __init__(self, sock: socket.socket, identity: bytes, born: float = 0.0):
        self.sock, self.identity = sock, identity
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.trusted = False  # its node registered: full-size frames, no handshake timeout
        self.born = born  # when it was accepted (monotonic s)
        self.closing: float | None = None  # an Error went out: close by then (monotonic s)

    @property
    def idle(self) -> bool:
        """Nothing half-sent or half-received: the tick engine may take the link."""
        return not self.outbuf


def _reserve_fd() -> int | None:
    """A descriptor held in reserve, to be given up when accept finds none left."""
    try:
        return os.open(os.devnull, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None


def _shut_wr(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_WR)
    except OSError:
        pass


class UnixControlServer:
    """The controller's end: accepts node connections and gives each a ROUTER-like identity,
    so ``ControllerCore`` sees unix peers exactly as it sees DEALERs. (``zmtp.ZmtpControlServer``
    is the same over tcp and ipc, speaking ZMTP to DEALERs.)"""

    prefix = IDENTITY_PREFIX  # of every identity this server gives
    kind = "unix"  # summary.json control_server; the tick engine's framing

    def __init__(self, path: str, max_frame_bytes: int):
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.bind(path)
        os.chmod(path, 0o600)  # like the ipc directory: this user's nodes only
        self._serve(sock, path, max_frame_bytes)

    def _serve(self, sock: socket.socket, path: str | None, max_frame_bytes: int) -> None:
        self.sock, self.path = sock, path  # path: the socket file to remove at the end
        self.max_frame_bytes = max_frame_bytes
        self.sock.listen(1024)
        self.sock.setblocking(False)
        self.by_fd: dict[int, _Conn] = {}
        self.by_identity: dict[bytes, _Conn] = {}
        self._seq = 0
        self.rejected = 0  # connections dropped for an oversized or broken frame
        self.why = ""  # the last rejection's reason
        self.max_pending = 64  # connections whose node has not registered, at most
        self.handshake_s = 10.0  # how long such a connection may take to register
        self.refused = 0  # connections closed at accept: descriptors ran out, or evicted
        self.expired = 0  # connections closed for not registering within handshake_s
        self._dropped: list[int] = []  # descriptors closed here since take_dropped()
        self._reserve: int | None = _reserve_fd()  # given up to accept-and-close at EMFILE

    @property
    def address(self) -> str:
        assert self.path is not None  # a unix socket's file (None: the ZMTP subclass's tcp)
        return SCHEME + self.path

    def fileno(self) -> int:
        return self.sock.fileno()

    def accept(self, now: float | None = None) -> list[int]:
        """Accept waiting connections, ``ACCEPT_BATCH`` at most; returns their descriptors
        (to poll). Out of descriptors, one waiting connection is refused (closed at once) so
        that the listening socket stops being readable; beyond ``max_pending`` unregistered
        connections the oldest is evicted (``take_dropped`` says which)."""
        now = time.monotonic() if now is None else now
        fds = []
        for _ in range(ACCEPT_BATCH):
            try:
                s, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno not in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    raise
                self._refuse_one()
                break
            s.setblocking(False)
            self._seq += 1
            c = self._connection(s, self.prefix + str(self._seq).encode())
            c.born = now
            self.by_fd[s.fileno()] = c
            self.by_identity[c.identity] = c
            fds.append(s.fileno())
            self._evict_beyond_pending()
        return [fd for fd in fds if fd in self.by_fd]

    def _refuse_one(self) -> None:
        """No descriptor left: free the reserve, accept and close one connection, take the
        reserve back. Counted in ``refused``; the run's own descriptors are not touched."""
        self.refused += 1
        if self._reserve is None:
            return
        os.close(self._reserve)
        try:
            s, _ = self.sock.accept()
            s.close()
        except OSError:
            pass
        self._reserve = _reserve_fd()

    def _evict_beyond_pending(self) -> None:
        pending = [c for c in self.by_fd.values() if not c.trusted and c.closing is None]
        while len(pending) > self.max_pending:
            oldest = min(pending, key=lambda c: c.born)
            pending.remove(oldest)
            self.refused += 1
            self.drop(oldest.sock.fileno())

    def trust(self, identity: bytes) -> None:
        """Its node registered: full-size frames, no handshake timeout."""
        c = self.by_identity.get(identity)
        if c is not None:
            c.trusted = True

    def expire(self, now: float) -> None:
        """Close connections that did not register within ``handshake_s``, and those that
        were sent an Error and did not close within ``LINGER_S``."""
        for c in list(self.by_fd.values()):
            if c.closing is not None:
                if now >= c.closing:
                    self.drop(c.sock.fileno())
            elif not c.trusted and now - c.born > self.handshake_s:
                self.expired += 1
                self.drop(c.sock.fileno())

    def close_after(self, identity: bytes, now: float | None = None) -> None:
        """The controller sent this connection an Error: write what is queued, then half-close
        (so the peer reads the Error before it sees the end), discard what it still sends and
        close at its end or after ``LINGER_S``."""
        c = self.by_identity.get(identity)
        if c is None or c.closing is not None:
            return
        c.closing = (time.monotonic() if now is None else now) + LINGER_S
        c.inbuf.clear()
        if not c.outbuf:
            _shut_wr(c.sock)

    def take_dropped(self) -> list[int]:
        """Descriptors closed by the server itself since the last call (to stop polling)."""
        out, self._dropped = self._dropped, []
        return out

    def _connection(self, sock: socket.socket, identity: bytes) -> _Conn:
        """A new connection's state (a subclass greets its peer here)."""
        return _Conn(sock, identity)

    def _whole(self, c: _Conn, chunk: bytes) -> bytes | None:
        """The frame if ``chunk``, all that was read, is exactly one whole frame (the common
        case, without buffering), else None."""
        if len(chunk) >= 4 and c.trusted:
            (n,) = _HEADER.unpack_from(chunk)
            if len(chunk) == n + 4 and n <= self.max_frame_bytes:
                return chunk[4:]
        return None

    def read(self, fd: int) -> tuple[bytes, list[list[bytes]], bool]:
        """What is queued on ``fd``, ``READ_BUDGET`` bytes at most: (identity, complete
        messages — each a list of frames, one here —, whether it is still open). The rest
        stays in the kernel for the next turn (the descriptor stays readable)."""
        c = self.by_fd[fd]
        buf = c.inbuf
        open_ = True
        budget = READ_BUDGET
        while budget > 0:
            try:
                chunk = c.sock.recv(min(1 << 16, budget))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                chunk = b""
            if not chunk:
                open_ = False
                break
            if c.closing is not None:  # after its Error: read to see the end, keep nothing
                budget -= len(chunk)
                continue
            if not buf:
                whole = self._whole(c, chunk)
                if whole is not None:
                    return c.identity, [[whole]], True
            buf += chunk
            budget -= len(chunk)
            if len(chunk) < (1 << 16):
                break
        if c.closing is not None:
            return c.identity, [], open_
        return self._frames(c, open_)

    def frame_limit(self, c: _Conn) -> int:
        """The largest frame ``c`` may send now."""
        return self.max_frame_bytes if c.trusted else min(PENDING_FRAME, self.max_frame_bytes)

    def parse(self, fd: int) -> tuple[bytes, list[list[bytes]], bool]:
        """The complete messages already buffered for ``fd`` (the tick engine left them)."""
        return self._frames(self.by_fd[fd], True)

    def _frames(self, c: _Conn, open_: bool) -> tuple[bytes, list[list[bytes]], bool]:
        buf = c.inbuf
        frames: list[list[bytes]] = []
        pos = 0
        limit = self.frame_limit(c)
        most = None if c.trusted else UNTRUSTED_MESSAGES
        while len(buf) - pos >= 4 and (most is None or len(frames) < most):
            (n,) = _HEADER.unpack_from(buf, pos)
            if n > limit:
                self.rejected += 1
                self.why = f"a {n}-byte frame (the limit is {limit}" + (
                    ")" if c.trusted else " before the node has registered)"
                )
                open_ = False
                break
            if len(buf) - pos - 4 < n:
                break
            frames.append([bytes(buf[pos + 4 : pos + 4 + n])])
            pos += 4 + n
        del buf[:pos]
        return c.identity, frames, open_

    def send(self, identity: bytes, data: bytes) -> int | None:
        """Queue one frame to a peer. Returns the descriptor if it now waits to be writable
        (the kernel buffer is full: poll it for POLLOUT and call ``flush``), else None."""
        c = self.by_identity.get(identity)
        if c is None:
            return None  # gone, like a ROUTER dropping a message to an unknown peer
        msg = self.encode(data)
        if c.outbuf:
            c.outbuf += msg
            return c.sock.fileno()
        try:
            sent = c.sock.send(msg)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            return None  # the node is gone; the core learns it from its process or a timeout
        if sent < len(msg):
            c.outbuf += msg[sent:]
            return c.sock.fileno()
        return None

    def encode(self, data: bytes) -> bytes:
        """One frame as it goes on the wire."""
        return _HEADER.pack(len(data)) + data

    def flush(self, fd: int) -> bool:
        """Write what is queued for ``fd``; True once nothing is left."""
        c = self.by_fd.get(fd)
        if c is None:
            return True
        try:
            sent = c.sock.send(c.outbuf)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as exc:
            if exc.errno in (errno.EPIPE, errno.ECONNRESET):
                c.outbuf.clear()
                return True
            raise
        del c.outbuf[:sent]
        if not c.outbuf and c.closing is not None:
            _shut_wr(c.sock)  # the Error has left
        return not c.outbuf

    def drop(self, fd: int) -> None:
        c = self.by_fd.pop(fd, None)
        if c is not None:
            self.by_identity.pop(c.identity, None)
            self._dropped.append(fd)
            c.sock.close()

    def close(self) -> None:
        for fd in list(self.by_fd):
            self.drop(fd)
        self.sock.close()
        if self._reserve is not None:
            os.close(self._reserve)
            self._reserve = None
        if self.path:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
