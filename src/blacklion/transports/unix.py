"""The ``unix`` transport's control link: a plain Unix stream socket between a node and the
controller, with no ZeroMQ in the way.

Why: a lock-stepped tick is two small messages per node (Tick out, Tock back). Over ZeroMQ each
one hops through the sender's and the receiver's I/O threads, so it costs three thread
wake-ups; on a virtual machine that halts idle cores each wake-up is tens of µs. Written
straight to a Unix socket, the message wakes only its reader. Everything else (data plane,
listeners, ``blacklion ctl``) stays on ZeroMQ ipc, and the bytes are the same ControlEnvelope
frames a DEALER would carry, so the protocol does not know which link it runs over.

Framing: each message is a 4-byte big-endian length, then that many bytes (one control
frame). The controller drops a connection that announces a frame above its
``max_frame_bytes`` and counts it as a rejected control frame. The address is
``unix://`` + the socket's absolute path.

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


class _Conn:
    __slots__ = ("sock", "identity", "inbuf", "outbuf")

    def __init__(self, sock: socket.socket, identity: bytes):
        self.sock, self.identity = sock, identity
        self.inbuf = bytearray()
        self.outbuf = bytearray()

    @property
    def idle(self) -> bool:
        """Nothing half-sent or half-received: the tick engine may take the link."""
        return not self.outbuf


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

    @property
    def address(self) -> str:
        return SCHEME + self.path

    def fileno(self) -> int:
        return self.sock.fileno()

    def accept(self) -> list[int]:
        """Accept every waiting connection; returns their descriptors (to poll)."""
        fds = []
        while True:
            try:
                s, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return fds
            s.setblocking(False)
            self._seq += 1
            c = self._connection(s, self.prefix + str(self._seq).encode())
            self.by_fd[s.fileno()] = c
            self.by_identity[c.identity] = c
            fds.append(s.fileno())

    def _connection(self, sock: socket.socket, identity: bytes) -> _Conn:
        """A new connection's state (a subclass greets its peer here)."""
        return _Conn(sock, identity)

    def _whole(self, c: _Conn, chunk: bytes) -> bytes | None:
        """The frame if ``chunk``, all that was read, is exactly one whole frame (the common
        case, without buffering), else None."""
        if len(chunk) >= 4:
            (n,) = _HEADER.unpack_from(chunk)
            if len(chunk) == n + 4 and n <= self.max_frame_bytes:
                return chunk[4:]
        return None

    def read(self, fd: int) -> tuple[bytes, list[list[bytes]], bool]:
        """Everything queued on ``fd``: (identity, complete messages — each a list of frames,
        one here —, whether it is still open)."""
        c = self.by_fd[fd]
        buf = c.inbuf
        open_ = True
        while True:
            try:
                chunk = c.sock.recv(1 << 16)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                chunk = b""
            if not chunk:
                open_ = False
                break
            if not buf:
                whole = self._whole(c, chunk)
                if whole is not None:
                    return c.identity, [[whole]], True
            buf += chunk
            if len(chunk) < (1 << 16):
                break
        return self._frames(c, open_)

    def parse(self, fd: int) -> tuple[bytes, list[list[bytes]], bool]:
        """The complete messages already buffered for ``fd`` (the tick engine left them)."""
        return self._frames(self.by_fd[fd], True)

    def _frames(self, c: _Conn, open_: bool) -> tuple[bytes, list[list[bytes]], bool]:
        buf = c.inbuf
        frames = []
        pos = 0
        while len(buf) - pos >= 4:
            (n,) = _HEADER.unpack_from(buf, pos)
            if n > self.max_frame_bytes:
                self.rejected += 1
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
        return not c.outbuf

    def drop(self, fd: int) -> None:
        c = self.by_fd.pop(fd, None)
        if c is not None:
            self.by_identity.pop(c.identity, None)
            c.sock.close()

    def close(self) -> None:
        for fd in list(self.by_fd):
            self.drop(fd)
        self.sock.close()
        if self.path:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
