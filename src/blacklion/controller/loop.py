"""The central controller's sockets and I/O loop around ``ControllerCore``.

The controller is the only party that binds: one control ROUTER for every node, the broker's
frontend SUB (nodes' PUBs connect) and backend PUB (nodes' SUBs connect), and a second,
lossy backend PUB for listeners so that a slow listener can never slow the run.

Nobody holds the loop: each turn reads every ready socket for a bounded time (``READ_SLICE_S``)
and every link for a bounded number of bytes (``transports.unix.READ_BUDGET``), then runs the
timers (heartbeats, deadlines) at the time it is then. The data sockets admit only the run's
nodes (``security.ServerAuth``: their tokens as PLAIN passwords, or CURVE keys), and every frame
read from them carries who sent it (the ZAP User-Id), which the core checks.
"""

from __future__ import annotations

import json
import logging
import os
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zmq

from blacklion import native
from blacklion.protocol import controller as cc
from blacklion.protocol.feed import ListenerFeed
from blacklion.recording import RecordingWriter
from blacklion.scenario import ControllerSpec
from blacklion.transports import STREAM_IDENTITIES, TRANSPORTS, zmtp
from blacklion.transports import unix as ux

if TYPE_CHECKING:
    from blacklion.controller.ctl import CtlServer
    from blacklion.security import Gatekeeper

log = logging.getLogger("blacklion.controller")

DEFAULT_MAX_FRAME_BYTES = 64 << 20
LISTENER_HWM = 1000  # messages queued per listener before the broker drops for it
# plain ints: pyzmq's enum flags cost a few µs per call on the hot path
_NOBLOCK, _EVENTS, _POLLIN = int(zmq.NOBLOCK), int(zmq.EVENTS), int(zmq.POLLIN)
_POLLOUT = int(zmq.POLLOUT)
_MORE = int(zmq.NOBLOCK | zmq.SNDMORE)
_SEND_FRAME = zmq.backend.Socket.send  # the compiled send under pyzmq's sugar Socket.send


def _send_nowait(sock: zmq.Socket, frames) -> None:
    """``sock.send_multipart(frames, NOBLOCK)`` for the broker's PUB sockets, without the sugar
    layer: per frame it ORs enum flags and checks copy thresholds in Python, ~3 µs per
    message against ~0.5 here, and the listener socket gets every message of every tick. A PUB
    socket drops instead of blocking, and a message's frames go together or not at all."""
    last = len(frames) - 1
    for i, f in enumerate(frames):
        _SEND_FRAME(sock, f, _MORE if i < last else _NOBLOCK)


def tick_engine():
    """The compiled tick engine (cpp/python/tick_engine_module.cpp), or None: not built, or
    turned off with BLACKLION_TICK_ENGINE=0 (the same run, every tick in Python)."""
    if os.environ.get("BLACKLION_TICK_ENGINE", "1") == "0":
        return None
    try:
        return native.load("_tick_engine")
    except native.NativeMissing as exc:
        log.info("%s; every tick runs in Python", exc)
        return None


def _bind(sock: zmq.Socket, endpoint: str) -> str:
    sock.bind(endpoint)
    return sock.getsockopt_string(zmq.LAST_ENDPOINT)


def _recv_with_peer(sock) -> tuple[list[bytes], str | None]:
    parts = sock.recv_multipart(_NOBLOCK, copy=False)
    try:
        peer = parts[-1].get("User-Id")
    except (zmq.ZMQError, KeyError):
        peer = None
    return [p.bytes for p in parts], peer


class Endpoints:
    """Where the controller binds. tcp: control on host:port (0 = any free port), data on
    free ports of the same host. ipc: sockets in a private directory. unix: ipc, plus the
    control link's plain Unix socket (``control.sock``) in the same directory."""

    def __init__(
        self,
        transport: str = "tcp",
        host: str = "127.0.0.1",
        port: int = 0,
        ipc_dir: str | None = None,
    ):
        if transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {', '.join(TRANSPORTS)}, not {transport!r}")
        self.transport, self.host, self.port = transport, host, port
        self.ipc_dir = ipc_dir
        self._own_dir = False

    def addresses(self) -> dict[str, str]:
        if self.transport == "tcp":
            port = self.port if self.port else "*"
            return {
                "control": f"tcp://{self.host}:{port}",
                "frontend": f"tcp://{self.host}:*",
                "backend": f"tcp://{self.host}:*",
                "listeners": f"tcp://{self.host}:*",
                "ctl": f"tcp://{self.host}:*",
            }
        if self.ipc_dir is None:
            self.ipc_dir = tempfile.mkdtemp(prefix="blacklion-")
            self._own_dir = True
        d = self.ipc_dir
        out = {k: f"ipc://{d}/{k}" for k in ("control", "frontend", "backend", "listeners", "ctl")}
        if self.transport == "unix":
            out["control_unix"] = f"{ux.SCHEME}{d}/control.sock"
        return out

    def cleanup(self) -> None:
        if self.transport in ("ipc", "unix") and self.ipc_dir:
            for k in ("control", "frontend", "backend", "listeners", "ctl", "control.sock"):
                try:
                    os.unlink(os.path.join(self.ipc_dir, k))
                except FileNotFoundError:
                    pass
            if self._own_dir:
                try:
                    os.rmdir(self.ipc_dir)
                except OSError:
                    pass


#: longest the loop reads one socket's queued frames before it runs its timers (heartbeats)
READ_SLICE_S = 0.02
#: unregistered control connections held at once, beyond two per node of the scenario
PENDING_LINKS = 64


def _raise_fd_limit() -> None:
    """Let the process open as many descriptors as it may (the soft limit up to the hard
    one), as a server must: every node holds several connections."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != hard:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
        except (ValueError, OSError):
            pass


class Controller:
    def __init__(
        self,
        plan: cc.RunPlan,
        run_dir: Path,
        endpoints: Endpoints | None = None,
        *,
        max_frame_bytes: int = DEFAULT_MAX_FRAME_BYTES,
        context: zmq.Context | None = None,
        auth=None,
        advertise: str | None = None,
        spin_us: float = 0.0,
        listener_feed: str = "latest",
        engine_slice_s: float = ControllerSpec.engine_slice_s,  # scenario.py says why 50 ms
        handshake_s: float = 10.0,
    ):
        self.plan = plan
        self.run_dir = Path(run_dir)
        self.endpoints = endpoints or Endpoints()
        self.max_frame_bytes = max_frame_bytes
        self.ctx = context or zmq.Context.instance()
        self.bound: dict[str, str] = {}
        self.auth = auth  # security.ServerAuth (or None: every data connection is admitted)
        self.curve = auth.curve if auth is not None else None  # security.ServerCurve or None
        self.gatekeeper: Gatekeeper | None = None
        self.advertise = advertise
        self.spin_us = spin_us  # poll without blocking this long before sleeping (unix.py)
        # a connection must finish its handshake (and a control link register) within this
        self.handshake_s = handshake_s
        # the tick engine runs this long, then the loop looks at everything else
        self.engine_slice_s = engine_slice_s
        # the control link's own server: unix links (transport unix), or ZMTP to the nodes'
        # DEALERs over tcp and ipc (transports/zmtp.py); None: libzmq's ROUTER (CURVE)
        self.links: ux.UnixControlServer | None = None
        self.control_server = ""  # which of the three: "unix", "zmtp" or "libzmq" (summary.json)
        self._poller: zmq.Poller | None = None
        self.core: cc.ControllerCore | None = None
        self.recorder: RecordingWriter = None  # type: ignore[assignment]  # run() makes it
        # run about every 100 ms (the runner's process watch)
        self.on_poll: Callable[[float], None] | None = None
        # after each tick
        self.on_progress: Callable[[cc.ControllerCore, float], None] | None = None
        # after each recorded tick (live checks)
        self.on_record: Callable[[int, list[bytes]], None] | None = None
        # the ticking began (True) / ended (False) (cpu.py)
        self.on_ticking: Callable[[cc.ControllerCore, bool], None] | None = None
        self._ticking = 0  # 0 before the ticking, 1 during it, 2 after it
        self.stop_reason: str | None = None  # set (e.g. from a signal handler) to abort the run
        self.wall_s = 0.0
        self.tick_wall_s = 0.0  # from the first Tick to the end
        self.log_lines: list[str] = []
        self.ctl: CtlServer | None = None  # the live control channel (blacklion ctl), once bound
        self.engine: Any = None  # the compiled tick engine's module (tick_engine()), in run()
        # what no node waits for (records, live checks, listener data, progress), in order;
        # after a tick-engine slice it is written while the next slice runs (_run_engine)
        self._later: list = []
        # the listener backend's frames: conflated to the newest of each name (protocol/feed.py)
        self.feed = ListenerFeed(listener_feed, plan.listener_tick_s)

    def bind(self) -> dict[str, str]:
        addr = self.endpoints.addresses()
        c = self.ctx
        self.control = c.socket(zmq.ROUTER)
        self.frontend = c.socket(zmq.SUB)
        self.frontend.setsockopt(zmq.SUBSCRIBE, b"")
        self.frontend.rcvhwm = 0
        self.backend = c.socket(zmq.PUB)
        self.backend.sndhwm = 0
        self.listeners = c.socket(zmq.PUB)
        self.listeners.sndhwm = LISTENER_HWM
        if self.auth is not None:
            from blacklion.security import Gatekeeper

            self.gatekeeper = Gatekeeper(c, self.auth)
        for s in (self.control, self.frontend, self.backend, self.listeners):
            s.linger = 1000
            s.maxmsgsize = self.max_frame_bytes  # ZeroMQ drops peers that send bigger frames
            s.handshake_ivl = int(1000 * self.handshake_s)  # a silent connection is closed
            if s is self.control:  # a token travels in Register; CURVE is the handshake's
                if self.curve is not None:
                    self.auth.apply(s)
            elif self.auth is not None:
                self.auth.apply(s)
        if "control_unix" not in addr and self.curve is None and zmtp.enabled():
            try:  # the control endpoint is this process's own ZMTP server
                self.links = zmtp.ZmtpControlServer(addr["control"], self.max_frame_bytes)
            except (OSError, ValueError) as exc:  # e.g. an interface name only libzmq knows
                log.info(
                    "control on libzmq's ROUTER (%s cannot be bound here: %s)", addr["control"], exc
                )
        self.bound = {
            "control": self.links.address if self.links else _bind(self.control, addr["control"]),
            "frontend": _bind(self.frontend, addr["frontend"]),
            "backend": _bind(self.backend, addr["backend"]),
            "listeners": _bind(self.listeners, addr["listeners"]),
        }
        if "control_unix" in addr:
            if self.curve is not None:
                raise ValueError("transport unix has no CURVE: use tcp or ipc with [security]")
            self.links = ux.UnixControlServer(
                ux.path_of(addr["control_unix"]), self.max_frame_bytes
            )
            self.bound["control_zmq"] = self.bound["control"]
            self.bound["control"] = self.links.address
        self.control_server = "libzmq" if self.links is None else self.links.kind
        if self.links is not None:
            self.links.handshake_s = self.handshake_s
            self.links.max_pending = PENDING_LINKS + 2 * len(self.plan.nodes)
        from blacklion.controller.ctl import CtlServer

        ctl = self.ctl = CtlServer(self)
        self.bound["ctl"] = ctl.bind(addr["ctl"])
        self.plan.frontend = self._advertised(self.bound["frontend"])
        self.plan.backend = self._advertised(self.bound["backend"])
        self.plan.listener_backend = self._advertised(self.bound["listeners"])
        return self.bound

    @property
    def control_endpoint(self) -> str:
        """The control address to hand to nodes (the advertised host for a wildcard bind)."""
        return self._advertised(self.bound["control"])

    def _advertised(self, endpoint: str) -> str:
        """The address nodes should connect to (a wildcard bind is not one)."""
        if not self.advertise or not endpoint.startswith("tcp://"):
            return endpoint
        port = endpoint.rsplit(":", 1)[1]
        return f"tcp://{self.advertise}:{port}"

    def _log(self, text: str) -> None:
        self.log_lines.append(text)
        log.info("%s", text)

    def run(self) -> cc.ControllerCore:
        """Drive the run to its end; returns the core (status, stats, node summary)."""
        _raise_fd_limit()
        if not self.bound:
            self.bind()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.recorder = RecordingWriter(self.run_dir / "recording.blr")
        t_start = time.monotonic()
        core = self.core = cc.ControllerCore(self.plan, t_start)
        engine = tick_engine()
        # over tcp and ipc the engine drives the control ROUTER itself: only with pyzmq on the
        # engine's libzmq, and without CURVE (each frame's ZAP User-Id is the core's to check)
        core.engine_zmq = engine is not None and self.curve is None and native.shares_libzmq(engine)
        if engine is not None and not core.engine_zmq and not self.links:
            why = "CURVE" if self.curve is not None else "pyzmq has a libzmq of its own"
            log.info("the tick engine drives unix links only (%s): every tick in Python", why)
        self.engine = engine if self.links or core.engine_zmq else None
        core.engine = self.engine is not None
        ctl = self.ctl
        assert ctl is not None  # bind() made it
        poller = self._poller = zmq.Poller()
        poller.register(self.control, zmq.POLLIN)
        poller.register(self.frontend, zmq.POLLIN)
        poller.register(ctl.sock, zmq.POLLIN)
        ctl_sock = ctl.sock
        control = self.control
        secure = self.curve is not None  # control frames carry a CURVE User-Id
        data_peer = self.auth is not None  # data frames carry a User-Id (PLAIN or CURVE)
        links = self.links
        links_fd = links.fileno() if links else None
        if links:
            poller.register(links_fd, zmq.POLLIN)
        spinner = ux.Spinner(self.spin_us)
        recorder = self.recorder
        polled: list[list[tuple[Any, int]]] = [[]]

        def ready():  # the spinner's test: anything to read now? (kept in polled[0])
            polled[0] = poller.poll(0)
            return polled[0]

        next_poll = t_start
        turn = t_start  # when the loop last started a turn, less the tick engine's time
        try:
            self._execute(core)
            while not core.done:
                now = time.monotonic()
                if now - turn > READ_SLICE_S + cc.STALL_S:  # stopped or starved, not waiting
                    core.note_stall(now - turn, now)
                dl = core.deadline()
                timeout = 100 if dl is None else max(0, min(100, int((dl - now) * 1000) + 1))
                if core.at_boundary:
                    timeout = 0  # a look at the other sockets, then the tick engine again
                # spin a little before sleeping (unix.py); without spinning, one look first
                # if the recording has something to flush
                if timeout and (self._later or self.feed.held):
                    self._flush_later(core)  # while the nodes work on a tick of the core's
                    due = self.feed.deadline()
                    if due is not None:  # held listener data: wake when it is due
                        timeout = max(1, min(timeout, int((due - now) * 1000) + 1))
                asleep = time.monotonic()
                if not timeout:
                    events = poller.poll(0)
                elif spinner.spin(ready) if spinner.max_s else recorder.dirty and ready():
                    events = polled[0]
                else:
                    recorder.flush()  # idle now: the recording reaches the disk
                    events = poller.poll(timeout)
                    spinner.blocked()
                now = time.monotonic()
                if now - asleep > timeout / 1000 + cc.STALL_S:  # stopped while it waited
                    core.note_stall(now - asleep - timeout / 1000, now)
                turn = now
                for sock, ev in events:
                    if sock is ctl_sock:
                        ctl.drain(core, now)
                        continue
                    if type(sock) is int:  # a link of the controller's own (unix, ZMTP)
                        self._link_event(core, sock, ev, now)
                        continue
                    if sock is control:
                        on, limit, who = core.on_control, 1000, secure
                    else:
                        on, limit, who = None, 10000, data_peer
                    # read what is queued without raising zmq.Again (exceptions cost µs);
                    # a flood (256 nodes' readiness probes on a slow host) is read a slice of
                    # READ_SLICE_S at a time: the rest stays queued, the timers below run
                    for i in range(limit):
                        if who:  # who sent it (the ZAP User-Id) travels with the frame
                            frames, peer = _recv_with_peer(sock)
                        else:
                            frames, peer = sock.recv_multipart(_NOBLOCK), None
                        if on is None:
                            core.on_data(frames, now, peer)
                        else:
                            on(frames[0], frames[1:], now, peer)
                        if not sock.getsockopt(_EVENTS) & _POLLIN:
                            break
                        if i & 63 == 63 and time.monotonic() - now > READ_SLICE_S:
                            break
                # the timers (heartbeats, deadlines) at the time it is now, not when the
                # events came: reading them may have taken a while
                now = time.monotonic()
                core.on_timer(now)
                if self.stop_reason and not core.done:
                    core.abort(self.stop_reason, status="aborted")
                if now >= next_poll:
                    next_poll = now + 0.1
                    if links is not None:
                        links.expire(now)
                        self._forget_dropped()
                    if self.on_poll:
                        self.on_poll(now)
                engine_next = core.at_boundary and self.engine is not None
                self._execute(core, defer=engine_next)
                if engine_next:
                    t_engine = time.monotonic()
                    self._run_engine(core)
                    turn += time.monotonic() - t_engine  # waiting for nodes: not a stall
                    self._execute(core, defer=True)
        finally:
            end = time.monotonic()
            if self._ticking == 1 and self.on_ticking is not None:  # ended without its last
                self._ticking = 2  # tick (failed, aborted); (_ticking is 1: on_ticking is set)
                self.on_ticking(core, False)
            self.wall_s = end - t_start
            if core.ticking_started_at is not None:
                self.tick_wall_s = (core.ticking_ended_at or end) - core.ticking_started_at
            self._execute(core)
            recorder.close()
        return core

    def _watch_ticking(
        self, core: cc.ControllerCore, on_ticking: Callable[[cc.ControllerCore, bool], None]
    ) -> None:
        """``on_ticking`` at the first Tick and right after the last Tock (before the nodes'
        finish), each once."""
        if self._ticking == 0 and core.ticking_started_at is not None:
            self._ticking = 1
            on_ticking(core, True)
        if self._ticking == 1 and core.ticking_ended_at is not None:
            self._ticking = 2
            on_ticking(core, False)

    def _run_engine(self, core: cc.ControllerCore) -> None:
        """Plain ticks from this boundary, in the compiled tick engine, for at most
        ``engine_slice_s``; then the core takes over where it stopped (``engine_adopt``)."""
        now = time.monotonic()
        args = core.engine_args(now, now + self.engine_slice_s)
        if args is None:  # the core ticks itself: its Ticks go out first, and run() writes
            return  # what is put aside while the nodes work on them
        if core.actions:  # a listener's Tick (engine_args): out before the engine starts
            self._execute(core, defer=True)
        links, poller, engine = self.links, self._poller, self.engine
        assert poller is not None and engine is not None  # run() made them
        conns: list[ux._Conn] = []  # the stream links; none on libzmq's ROUTER (the engine's)
        if args["identities"][0].startswith(STREAM_IDENTITIES):
            assert links is not None  # stream identities are its links'
            found = [links.by_identity.get(i) for i in args["identities"]]
            if any(c is None or not c.idle for c in found):
                core.engine_declined(now)  # a node gone, or a frame half-sent or half-in
                return
            conns = [c for c in found if c is not None]  # (all of them)
            args["fds"] = [c.sock.fileno() for c in conns]
            args["zmtp"] = links.kind == "zmtp"  # the framing
            args["inbuf"] = [bytes(c.inbuf) for c in conns]
            args["max_frame"] = links.max_frame_bytes  # over ZeroMQ the sockets' maxmsgsize
        else:  # the slice alone uses the ROUTER until wait() returns (ZeroMQ's rule)
            args["zmq_socket"] = self.control.underlying
        args["spin_us"] = self.spin_us
        core.stats["engine_slices"] += 1
        if self._later:
            # The slice runs on its own thread (no GIL, only the nodes' links) while
            # the previous slice's records, checks and listener data are written here.
            ticks = engine.Slice(args)
            try:
                self._flush_later(core)
            finally:
                res = ticks.wait()
            core.stats["engine_slices_overlapped"] += 1
        else:
            res = engine.run_ticks(args)
        for c, r in zip(conns, res["sessions"] if conns else (), strict=True):
            c.inbuf[:] = r["inbuf"]
            if r["outbuf"]:
                c.outbuf += r["outbuf"]
                poller.modify(c.sock.fileno(), zmq.POLLIN | zmq.POLLOUT)
        if res["listener_frames"] and core.has_listeners:  # sent with the slice's records
            self._later += [cc.Forward(list(f), to_nodes=False) for f in res["listener_frames"]]
        now = time.monotonic()
        late = now - args["until"]  # a slice ends at its deadline, give or take a tick
        if late > cc.STALL_S:  # stopped or starved inside the slice: before what it saw
            core.note_stall(late, now)
        core.engine_adopt(args, res, now)
        if links is not None:  # what the engine left unread (after an unusual frame), then
            for c in conns:  # the hang-ups (none of either on libzmq's ROUTER)
                if c.inbuf:
                    fd = c.sock.fileno()
                    rejected = links.rejected
                    identity, frames, open_ = links.parse(fd)
                    self._link_frames(core, links, fd, identity, frames, open_, now, rejected)
            for i in res["eof"]:
                fd = args["fds"][i]
                if fd in links.by_fd:
                    core.hung_up(args["identities"][i], now)
                    links.drop(fd)
        self._forget_dropped()

    def _link_event(self, core: cc.ControllerCore, fd: int, ev: int, now: float) -> None:
        """A link's descriptor is ready: a new connection, frames, room to write, or EOF."""
        links, poller = self.links, self._poller
        assert links is not None and poller is not None  # a descriptor of links' (run())
        if fd == links.fileno():
            self._forget_dropped()  # (before a new connection may get a closed descriptor)
            for c in links.accept(now):  # (a ZMTP link's handshake waits in outbuf if it must)
                self._forget_dropped()
                poller.register(c, zmq.POLLIN | (zmq.POLLOUT if links.by_fd[c].outbuf else 0))
            self._forget_dropped()
            core.stats["refused_connections"] = links.refused
            return
        if fd not in links.by_fd:  # closed earlier in this turn (evicted, expired, an Error)
            return
        if ev & _POLLOUT and links.flush(fd):
            poller.modify(fd, zmq.POLLIN)
        if ev & ~_POLLOUT:
            rejected = links.rejected
            identity, frames, open_ = links.read(fd)
            self._link_frames(core, links, fd, identity, frames, open_, now, rejected)

    def _link_frames(
        self, core, links: ux.UnixControlServer, fd, identity, frames, open_, now, rejected: int
    ) -> None:
        """Messages read from a link; ``rejected``: the reader's count before that read."""
        for m in frames:  # messages: a list of frames each
            core.on_control(identity, m, now)
        c = links.by_fd.get(fd)
        if c is not None and not c.trusted and identity in core.by_identity:
            links.trust(identity)  # its node registered: full-size frames, no handshake limit
            if c.inbuf and open_:  # what came after its Register (ux.UNTRUSTED_MESSAGES)
                frames = links.parse(fd)[1]
                for m in frames:
                    core.on_control(identity, m, now)
        if links.rejected != rejected:  # an oversized or broken frame: the link is dropped
            core.bad_control(identity, links.why or "a broken frame")
        if not open_:  # nothing more can come from this link: the node is gone
            core.hung_up(identity, now)
            links.drop(fd)
            self._forget_dropped()

    def _forget_dropped(self) -> None:
        """Stop polling the descriptors the link server has closed."""
        if self.links is None:  # (libzmq's ROUTER: no links of our own)
            return
        for fd in self.links.take_dropped():
            assert self._poller is not None  # run() polls the links
            try:
                self._poller.unregister(fd)
            except KeyError:
                pass

    def _execute(self, core: cc.ControllerCore, defer: bool = False) -> None:
        """Carry out the core's actions. What no node waits for — the recording, live checks,
        listener data, progress — goes after the sends of the same batch, so the next Tick
        leaves before the controller writes the last tick (the recording's order is the same);
        with ``defer`` it waits in ``_later`` for the next engine slice (``_run_engine``)."""
        if self._ticking < 2 and self.on_ticking is not None:
            self._watch_ticking(
                core, self.on_ticking
            )  # before the Finish goes out: the nodes' CPU is read
        acts = core.actions  # while what they started (qemu-ppc) still runs
        links = self.links
        later = self._later
        while acts:
            a = acts.popleft()
            t = type(a)
            if t is cc.Record or t is cc.TickDone:
                later.append(a)
            elif t is cc.Send:
                if links is not None and a.identity.startswith(STREAM_IDENTITIES):
                    fd = links.send(a.identity, a.data)
                    if fd is not None and self._poller is not None:
                        self._poller.modify(fd, zmq.POLLIN | zmq.POLLOUT)
                    continue
                try:
                    self.control.send_multipart([a.identity, a.data], _NOBLOCK)
                except zmq.ZMQError:
                    pass  # peer gone; the core learns it from the process watch or a timeout
            elif t is cc.Forward:
                if a.to_nodes:
                    self.backend.send_multipart(a.frames)
                if a.to_listeners and core.has_listeners:
                    later.append(a)
            elif t is cc.Schema:
                (self.run_dir / "schema.binpb").write_bytes(a.descriptor_set)
                (self.run_dir / "topology.json").write_text(
                    json.dumps(a.topology, indent=2, sort_keys=True) + "\n"
                )
            elif t is cc.Log:
                self._log(a.text)
            elif t is cc.Close:
                if links is not None and a.identity.startswith(STREAM_IDENTITIES):
                    links.close_after(a.identity)
            elif t is cc.CtlReply:
                assert self.ctl is not None  # bind() made it; a reply answers its request
                self.ctl.reply(a.token, a.reply)
            elif t is cc.Done:
                pass
        if not defer:
            self._flush_later(core)

    def _flush_later(self, core: cc.ControllerCore) -> None:
        """Write what ``_execute`` put aside, in order."""
        later, self._later = self._later, []
        feed = self.feed
        for a in later:
            t = type(a)
            if t is cc.Forward:
                feed.put(a.frames)
            elif t is cc.Record:
                self.recorder.write_tick(a.envelopes)
                if self.on_record is not None:
                    self.on_record(a.tick, a.envelopes)
            elif self.on_progress:  # TickDone
                self.on_progress(core, time.monotonic())
        if feed.now_list or feed.held:
            for frames in feed.take(time.monotonic(), force=core.ticking_ended_at is not None):
                try:
                    _send_nowait(self.listeners, frames)
                except zmq.Again:
                    pass
            core.stats["listener_conflated"] = feed.conflated

    def close(self) -> None:
        for s in (self.control, self.frontend, self.backend, self.listeners):
            s.close(linger=500)
        if self.links is not None:
            self.links.close()
        if self.ctl is not None:
            self.ctl.close()
        if self.gatekeeper is not None:
            self.gatekeeper.stop()
        self.endpoints.cleanup()
