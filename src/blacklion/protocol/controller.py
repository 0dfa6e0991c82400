"""Controller side of the protocol, without I/O.

``ControllerCore`` is fed control frames (with the ROUTER identity), data-plane frames (from
the frontend SUB) and the clock; it queues actions (send this control frame, forward these
data frames, write this tick to the recording, the run is over) that the I/O loop in
``blacklion.controller.loop`` carries out. All the run's rules live here: the phase barriers,
matching message names, the tick barrier (every Tock *and* every publisher's EndOfTick),
pacing, timeouts, refusals and the accounting of bad input.
"""

from __future__ import annotations

import dataclasses
import json
from collections import deque
from operator import itemgetter

from google.protobuf import descriptor_pb2

from blacklion.protocol import wire
from blacklion.protocol.breakpoints import Breakpoints
from blacklion.protocol.faults import RECORD_PUBLISHER as FAULT_RECORD_PUBLISHER
from blacklion.protocol.faults import FaultInjector
from blacklion.protocol.loglimit import LogLimiter
from blacklion.protocol.machine import Link, ProtocolError, Role, State
from blacklion.transports import STREAM_IDENTITIES
from blacklion.v1 import control_pb2, data_pb2, debug_pb2

E = control_pb2  # error codes
_BY_PUBLISHER_SEQ = itemgetter(0, 1)  # record order of (publisher, seq, envelope)
_EMPTY: dict = {}  # read-only stand-in for a missing per-tick table


def node_seed(scenario_seed: int, index: int) -> int:
    """The seed a node gets in Initialize: from the scenario seed and its place in the
    scenario's node list, so every node's noise differs and every run repeats."""
    return (scenario_seed * 1_000_003 + index) % (1 << 63)


@dataclasses.dataclass
class NodePlan:
    name: str
    kind: str | None = "sync"  # None: whatever the node registers as
    required: bool = True
    wait: bool = True  # the run does not start until this node has registered
    on_failure: str = "abort"  # or "continue": drop the node, mark its messages stale
    tock_timeout_s: float | None = None  # this node's own Tock timeout (default: the run's)
    config: dict = dataclasses.field(default_factory=dict)
    token: str | None = None  # its secret for this run: Register must carry it (None: no check)
    local: bool = False  # the runner started it: its exit code names a failure best


@dataclasses.dataclass
class RunPlan:
    nodes: list[NodePlan]
    dt_ns: int
    ticks: int
    start_time_ns: int = 0
    seed: int = 0
    pace: float | None = None  # None: as fast as possible; else sim seconds per wall second
    tock_timeout_s: float = 5.0
    register_timeout_s: float = 30.0
    phase_timeout_s: float = 30.0
    finish_timeout_s: float = 5.0
    max_control_rate: float = 20000.0  # control messages per second per connection
    max_data_rate: float = 200000.0  # data frames per second per CURVE key (peer)
    bound_names: set[str] = dataclasses.field(default_factory=set)  # names tied to one key
    heartbeat_interval_s: float = 1.0
    listener_tick_s: float = 0.0  # a listener gets a Tick at most this often (its data: all)
    heartbeat_timeout_s: float = 5.0
    record_names: list[str] = dataclasses.field(default_factory=list)
    breakpoints: list = dataclasses.field(default_factory=list)  # breakpoints.Breakpoint
    pokes: list = dataclasses.field(default_factory=list)  # [[pokes]]: (tick, node, var, value)
    faults: list[dict] = dataclasses.field(default_factory=list)  # [[faults]] specs (faults.py)
    source: str = ""  # the scenario file, for errors
    run_id: str = ""
    frontend: str = ""  # filled in by the I/O loop once bound
    backend: str = ""
    listener_backend: str = ""

    def node(self, name: str) -> NodePlan | None:
        return next((n for n in self.nodes if n.name == name), None)


# --- actions for the I/O loop ------------------------------------------------------------


@dataclasses.dataclass(slots=True)
class Send:
    identity: bytes
    data: bytes


@dataclasses.dataclass(slots=True)
class Forward:
    frames: list[bytes]
    to_nodes: bool = True  # lossless backend
    to_listeners: bool = True  # lossy listener backend


@dataclasses.dataclass(slots=True)
class Record:
    tick: int
    envelopes: list[bytes]  # serialized DataEnvelope, deterministic order


@dataclasses.dataclass
class Schema:
    descriptor_set: bytes
    topology: dict


@dataclasses.dataclass(slots=True)
class TickDone:
    tick: int


@dataclasses.dataclass(slots=True)
class Log:
    text: str


@dataclasses.dataclass(slots=True)
class Close:
    """The controller has sent this connection an Error: close it once that has left (every
    Error ends its link, docs/protocol.md "Errors"); nothing more is read from it."""

    identity: bytes


POKE_RECORD_NAME = "controller.pokes"  # reserved: the poke records' message name
POKE_RECORD_PUBLISHER = "controller"
#: wall s a node's last messages may still be on their way after its process has ended (in
#: ZeroMQ's I/O threads, or unread in a unix link's buffer): its Error says *why* it failed
EXIT_GRACE_S = 0.5
#: a loop turn this much longer than it should have been: the controller itself was stopped
#: (SIGSTOP, a debugger, a suspended VM) or starved of CPU (``note_stall``)
STALL_S = 1.0
#: connections that got an Error remembered (libzmq's ROUTER cannot close one: ignore it)
CLOSED_IDS = 4096


@dataclasses.dataclass
class CtlReply:
    """Answer a live-control request (``blacklion ctl``); ``token`` names the requester."""

    token: object
    reply: dict


@dataclasses.dataclass
class Done:
    status: str  # completed | failed | aborted
    error: str


@dataclasses.dataclass
class Session:
    name: str
    identity: bytes
    kind: str
    language: str = ""
    host: str = ""
    pid: int = 0
    link: Link = dataclasses.field(default_factory=lambda: Link(Role.CONTROLLER))
    wants: list[str] = dataclasses.field(default_factory=list)
    provides: dict[str, str] = dataclasses.field(default_factory=dict)
    ticks: int = 0
    step_ns_total: int = 0
    step_ns_last: int = 0
    step_ns_max: int = 0
    status: str = "registered"
    heartbeats: bool = False
    batched: bool = False  # Register.batched accepted: Tick/Tock carry data (docs/protocol.md)
    last_sent: float = 0.0
    last_heard: float = 0.0
    tick_sent_at: float = float("-inf")  # listeners: when the last Tick went to it (wall)
    hung_up: bool = False  # its unix link closed after its last frame was read
    descriptors: object = None  # its MatchReply's FileDescriptorSet, if any

    @property
    def state(self) -> State:
        return self.link.state


#: link states in which the node waits for the controller (so it can heartbeat)
_CONTROLLER_TURN = (
    State.REGISTERED,
    State.INITIALIZED,
    State.NAMED,
    State.MATCHED,
    State.READY,
)

PHASES = ("registration", "initialize", "names", "match", "ready", "ticking", "finishing", "done")
_PHASE_REPLY = {
    "initialize": "initialize_done",
    "names": "desired_names",
    "match": "match_reply",
    "ready": "ready_done",
}


class ControllerCore:
    def __init__(self, plan: RunPlan, now: float):
        self.plan = plan
        names = [n.name for n in plan.nodes]
        if len(set(names)) != len(names):
            raise ValueError("duplicate node names in plan")
        self.phase = "registration"
        self.sessions: dict[str, Session] = {}
        self.dropped: dict[str, str] = {}  # node -> why (policy "continue")
        # node -> (session, why, until): its process ended, its last messages may follow
        self._exited: dict[str, tuple[Session, str, float]] = {}
        self._joining: set[str] = set()  # registered mid-run, join at the next boundary
        self._hold_sent = False  # the last Tick said hold: the wiring may change after it
        self._stale_names: dict[str, list[str]] = {}
        self._stale: set[str] = set()  # publishers dropped: their names are stale
        self.now = now
        self._hb_due: float | None = None
        self.has_listeners = False  # the I/O loop feeds the listener backend only if so
        self.by_identity: dict[bytes, str] = {}
        self.actions: deque = deque()
        self.waiting: set[str] = set()
        self.phase_deadline: float | None = now + plan.register_timeout_s
        self.status = ""
        self.error = ""
        self.stats = {
            "rejected_control": 0,
            "rejected_data": 0,
            "refused_registrations": 0,
            "messages_recorded": 0,
            "protocol_frames": 0,
            "tock_frames": 0,  # data frames that came inside Tocks (batched ticks)
            "rate_limited": 0,
            "engine_ticks": 0,  # ticks the compiled tick engine ran (engine_adopt)
            "engine_slices": 0,  # the slices it ran ([controller] engine_slice, loop.py)
            # its slices that ran while the controller wrote the slice before (loop.py)
            "engine_slices_overlapped": 0,
            # listener-feed frames a newer one of the same name replaced (protocol/feed.py)
            "listener_conflated": 0,
        }
        self._buckets: dict[bytes, list[float]] = {}  # identity -> [tokens, last refill]
        self._peer: str | None = None  # CURVE User-Id of the control message being handled
        self._closed: dict[bytes, None] = {}  # unregistered connections sent an Error (bounded)
        self._key_nodes: dict[str, set[str]] = {}  # unbound CURVE key -> nodes it registered
        self.logs = LogLimiter()  # repeated lines (refusals, rejected frames) aggregated
        self.stall: tuple[float, float] | None = None  # the controller's last stall: (s, ended)
        self.engine = False  # the I/O loop has the tick engine: plain ticks go to it
        self.engine_zmq = False  # ... on ZeroMQ control links too (tcp, ipc), not only unix
        self.at_boundary = False  # the next Tick is the tick engine's to send (engine_args)
        self.providers: dict[str, tuple[str, str]] = {}  # name -> (publisher, type)
        self.publishers: list[str] = []
        self.tick = 0
        self.sim_time_ns = plan.start_time_ns
        self._tick_deadline: float | None = None
        self._next_tick_at: float | None = None
        self._pending_tock: set[str] = set()
        self._tick_sent = False  # Tick(self.tick) is out and not yet complete
        self._tick_sent_at = now
        # per tick (current and next: nodes may publish one tick early) -> publisher -> name -> n
        self._expect: dict[int, dict[str, dict[str, int]]] = {}
        self._got: dict[int, dict[str, dict[str, int]]] = {}
        self._batches: dict[int, list[tuple[str, int, bytes]]] = {}
        self._seqs: dict[int, set[tuple[str, int]]] = {}
        self._eot_seen: dict[int, set[str]] = {}
        # batched ticks: frames that came inside Tocks, held for the next Tick of each batched
        # subscriber; topic -> ([batched subscribers], any plain subscriber?)
        self._held: dict[str, list[list[bytes]]] = {}
        self._topics: dict[bytes, list] | None = None
        self._listener_topics: frozenset[bytes] | None = None  # data topics listeners want
        self._pub_names: dict[str, list[str]] = {}
        self._listener_busy: set[str] = set()
        self._parts: list[Session] | None = None  # participants(), sorted; None: sessions changed
        self._plan_nodes = {n.name: n for n in plan.nodes}  # name -> NodePlan, for lookups
        self._handlers = {  # Control.body field -> handler (on_control)
            f: getattr(self, "_on_" + f)
            for f in (x.name for x in control_pb2.Control.DESCRIPTOR.oneofs_by_name["body"].fields)
            if hasattr(self, "_on_" + f)
        }
        self.ticking_started_at: float | None = None
        self.ticking_ended_at: float | None = None
        self.ticks_done = 0
        self._descriptors = descriptor_pb2.FileDescriptorSet()
        # always there, so that faults can also be added live (blacklion ctl fault)
        self.faults = FaultInjector(
            plan.faults,
            seed=plan.seed,
            start_time_ns=plan.start_time_ns,
            dt_ns=plan.dt_ns,
            ticks=plan.ticks,
            source=plan.source or "<scenario>",
            log=self._log,
        )
        # live debugger (docs/debugging.md): halt at a tick boundary, step, peek and poke
        self.halted = False
        self.halt_reason = ""
        self._halt_request: str | None = None
        self._run_until: int | None = None  # step N: halt again before this tick
        self._halted_since: float | None = None
        self._resumed_at: int | None = None
        self._bps = Breakpoints(plan.breakpoints, plan.start_time_ns, plan.dt_ns)
        self._inspects: dict[int, tuple] = {}  # id -> (token, node, op, variable, value)
        self._inspect_seq = 0
        self._inspect_deadline: float | None = None
        self.pokes = 0
        self._poke_script: dict[int, list[tuple[str, str, str]]] = {}  # tick -> [(node, var, v)]
        for k, node, var, value in plan.pokes:
            self._poke_script.setdefault(k, []).append((node, var, value))
        self._scripted_wait = False  # Tick(self.tick) waits for the scenario's pokes
        self._poke_queue: list[tuple[str, str, str]] = []
        self._poke_seq = (-1, 0)  # (tick, seq of its last poke record)
        self._maybe_start(now)

    # --- helpers ------------------------------------------------------------------------

    def _log(self, text: str, kind: str | None = None) -> None:
        """Log a line; one of a ``kind`` that may repeat (a peer's bad input) is aggregated
        after its first few (``LogLimiter``)."""
        if kind is None:
            self.actions.append(Log(text))
            return
        for line in self.logs.lines(kind, text, self.now):
            self.actions.append(Log(line))

    def _error_to(self, identity: bytes, code: int, text: str) -> None:
        """Send a connection an Error, which ends its link: closed once the Error has left;
        an unregistered one is remembered so that nothing more from it is taken."""
        self.actions.append(Send(identity, wire.error_bytes(code, text)))
        self.actions.append(Close(identity))
        if identity not in self.by_identity:
            self._closed[identity] = None
            if len(self._closed) > CLOSED_IDS:
                self._closed.pop(next(iter(self._closed)))

    def note_stall(self, gap_s: float, now: float) -> None:
        """The I/O loop did not turn for ``gap_s`` (the controller was stopped or starved):
        nobody could be heard meanwhile, so every clock that judges a node restarts from here,
        and a failure that follows soon is told as the consequence it is (``_stall_text``)."""
        self.now = now
        self.stall = (gap_s, now)
        self._log(f"the controller stalled for {gap_s:.1f} s (stopped or starved of CPU)")
        for s in self.sessions.values():
            s.last_heard = max(s.last_heard, now)
        if self._tick_sent:
            self._tick_sent_at += gap_s
            self._tick_deadline = self._next_tock_deadline()
        if self.phase_deadline is not None:
            self.phase_deadline += gap_s
        if self._inspect_deadline is not None:
            self._inspect_deadline += gap_s

    def _stall_text(self) -> str:
        """Why a failure now is the controller's own: it stalled long enough for nodes to give
        up on it (their heartbeat timeout) or for its clocks to mislead, and recently."""
        if self.stall is None:
            return ""
        gap, ended = self.stall
        hb = self.plan.heartbeat_timeout_s
        # a node last heard us up to one heartbeat interval before the stall began
        if gap + self.plan.heartbeat_interval_s < hb or self.now - ended > hb + 2 * EXIT_GRACE_S:
            return ""
        return (
            f"the controller stalled for {gap:.1f} s (stopped or starved of CPU; a node gives "
            f"up after {hb:g} s without hearing from it)"
        )

    def _bad_data(self, why: str) -> None:
        """A data frame rejected: counted, and its reason logged (aggregated)."""
        self.stats["rejected_data"] += 1
        self._log(f"rejected a data frame: {why}", kind="rejected data frame")

    def _rate_ok(self, identity: bytes, now: float, rate: float | None = None) -> bool:
        """Token bucket per connection: a flood is dropped and counted, nodes at their normal
        rate (a few messages per tick) never notice."""
        rate = rate or self.plan.max_control_rate
        b = self._buckets.get(identity)
        if b is None:
            if len(self._buckets) >= 4096:  # rogues cycling identities: forget the oldest
                self._buckets.pop(next(iter(self._buckets)))
            b = self._buckets[identity] = [rate, now]
        b[0] = min(rate, b[0] + (now - b[1]) * rate)
        b[1] = now
        if b[0] < 1.0:
            return False
        b[0] -= 1.0
        return True

    def _send(self, s: Session, field: str, msg) -> None:
        s.link.sent(field)
        s.last_sent = self.now
        self.actions.append(Send(s.identity, wire.encode_control(**{field: msg})))

    def _send_bytes(self, s: Session, field: str, data: bytes) -> None:
        """Like ``_send`` with the message already encoded (one Tick for many nodes)."""
        s.link.sent(field)
        s.last_sent = self.now
        self.actions.append(Send(s.identity, data))

    def _refuse(self, identity: bytes, code: int, text: str) -> None:
        self.stats["refused_registrations"] += 1
        self._log(f"refused registration: {text}", kind="refused registration")
        self._error_to(identity, code, text)

    def _live(self):
        return [s for s in self.sessions.values() if s.state is not State.CLOSED]

    def participants(self) -> list[Session]:
        return list(self._participants())

    def _participants(self) -> list[Session]:
        """The sessions sorted by name, kept until a registration changes them (read-only)."""
        if self._parts is None or len(self._parts) != len(self.sessions):
            self._parts = sorted(self.sessions.values(), key=lambda s: s.name)
        return self._parts

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def deadline(self) -> float | None:
        """Earliest wall time at which ``on_timer`` has something to do."""
        ds = [
            d
            for d in (
                self.phase_deadline,
                self._tick_deadline,
                self._next_tick_at,
                self._hb_due,
                self._inspect_deadline,
                *(e[2] for e in self._exited.values()),
            )
            if d is not None
        ]
        return min(ds) if ds else None

    # --- ending -------------------------------------------------------------------------

    def abort(
        self, reason: str, status: str = "failed", code: int = E.ERROR_CODE_RUN_ABORTED
    ) -> None:
        """Stop the run now: every live node gets Error(code, reason)."""
        if self.done:
            return
        stalled = self._stall_text()
        if stalled and status == "failed":  # name the real cause first
            reason = f"{stalled}; then {reason}"
        self.status, self.error = status, reason
        self._log(f"run {status}: {reason}")
        for s in self._live():
            s.link.sent("error")
            self._error_to(s.identity, code, reason)
            if s.status not in ("failed",):
                s.status = "aborted"
        self._enter_done()

    def _enter_done(self) -> None:
        self.phase = "done"
        self.phase_deadline = self._tick_deadline = self._next_tick_at = self._hb_due = None
        self._end_debugger()
        for line in self.logs.flush():
            self.actions.append(Log(line))
        self.actions.append(Done(self.status, self.error))

    def _fail_node(self, s: Session, why: str, code: int = E.ERROR_CODE_RUN_ABORTED) -> None:
        s.status = "failed"
        if self._stall_text():  # it gave up on us, or we could not hear it: not its fault
            s.status = "aborted"
        plan = self.plan.node(s.name)
        midrun = self.phase == "ticking" or self.phase.startswith("join")
        if midrun and plan is not None and plan.on_failure == "continue":
            self._drop(s, why)
            return
        self.abort(f"node {s.name!r} {why}", code=code)

    def _drop(self, s: Session, why: str) -> None:
        """Policy "continue": the run goes on without the node; its subscribers get a stale
        EndOfTick for it every tick from now on, so nobody waits for it."""
        self.dropped[s.name] = why
        self._log(f"node {s.name!r} {why}; dropped, the run continues (on_failure = continue)")
        if s.state is not State.CLOSED:
            s.link.sent("error")
            self._error_to(s.identity, E.ERROR_CODE_RUN_ABORTED, f"dropped: {why}")
        self._pending_tock.discard(s.name)
        if s.name in self._pub_names:
            self._stale.add(s.name)
            self._stale_names[s.name] = list(self._pub_names[s.name])
            for k in (self.tick, self.tick + 1):
                self._stale_eot(s.name, k)
        if not any(
            x.state is not State.CLOSED and x.kind != "listener" for x in self.sessions.values()
        ):
            self.abort("every node has failed")
            return
        if self.phase.startswith("join") and s.name in self.waiting:
            self.waiting.discard(s.name)  # the join goes on without it
            if not self.waiting:
                self._advance(self.phase, self.now)
            return
        if self._tick_sent:
            self._maybe_tick_done(self.now)
        elif self._inspects:
            self._forget_inspects(s.name, f"node {s.name!r} was dropped: {why}")

    def _stale_eot(self, pub: str, tick: int) -> None:
        eot = data_pb2.EndOfTick(publisher=pub, tick=tick, stale=True)
        for n in self._stale_names[pub]:
            eot.counts.add(name=n, count=0)
        self.actions.append(
            Forward(
                [wire.eot_topic(pub), eot.SerializeToString(deterministic=True)], to_listeners=False
            )
        )

    # --- registration -------------------------------------------------------------------

    def on_control(
        self, identity: bytes, frames: list[bytes], now: float, peer: str | None = None
    ) -> None:
        """One message from the ROUTER socket: ``frames`` without the identity frame.
        ``peer`` is the CURVE User-Id (the bound node name, or ``key:…``), if any."""
        if self.phase == "done":
            return
        self._peer = peer
        self.now = now
        b = self._buckets.get(identity)
        if b is not None:  # _rate_ok inlined for a known connection (every message of a run)
            rate = self.plan.max_control_rate
            tokens = b[0] + (now - b[1]) * rate
            b[0] = rate if tokens > rate else tokens
            b[1] = now
            if b[0] < 1.0:
                self.stats["rate_limited"] += 1
                return
            b[0] -= 1.0
        elif not self._rate_ok(identity, now):
            self.stats["rate_limited"] += 1
            return
        name = self.by_identity.get(identity)
        if name is None and identity in self._closed:
            self.stats["rejected_control"] += 1  # after its Error: nothing more is taken
            return
        if len(frames) != 1:
            return self.bad_control(identity, f"expected 1 frame, got {len(frames)}")
        try:
            field, msg = wire.decode_control(frames[0])
        except wire.FrameError as exc:
            return self.bad_control(identity, str(exc))
        if name is None:
            if field == "register":
                self._register(identity, msg, now)
            elif field == "error":  # it is closing: nothing to answer
                self.stats["rejected_control"] += 1
                self._log(f"an unregistered connection sent Error: {msg.message}", "stray Error")
                self.actions.append(Close(identity))
                self._closed[identity] = None
            else:
                self._reconnected(peer)
                self.bad_control(identity, f"{field} before register")
            return
        s = self.sessions[name]
        if s.state is State.CLOSED:
            return  # a late FinishDone, or a dropped node waking up: nothing to do
        s.last_heard = now
        try:
            s.link.received(field)
        except ProtocolError as exc:
            self.stats["rejected_control"] += 1
            self._fail_node(s, f"broke the protocol: {exc}")
            return
        if field == "error":
            self._fail_node(s, f"failed: {msg.message}")
            return
        h = self._handlers.get(field)
        if h is None:
            h = getattr(self, "_on_" + field)
        h(s, msg, now)

    def _reconnected(self, peer: str | None) -> None:
        """A registered node's CURVE key speaks on a new connection without registering: libzmq
        dropped its old one (a frame above max_frame_bytes, a network fault) and its DEALER
        reconnected by itself. The session cannot go on; say so now, not at a timeout."""
        s = self.sessions.get(peer) if peer else None
        if s is not None and s.state is not State.CLOSED:
            self._fail_node(
                s,
                "lost its control connection (libzmq reconnected it: a frame above "
                "controller.max_frame_bytes, or the network?)",
            )

    def bad_control(self, identity: bytes, why: str) -> None:
        """A control frame that is no message of the protocol (or a link that broke its
        framing, from the I/O loop): counted; a registered node has failed, saying why; an
        unregistered connection gets Error{BAD_MESSAGE}, which closes it."""
        self.stats["rejected_control"] += 1
        name = self.by_identity.get(identity)
        s = self.sessions.get(name) if name is not None else None
        if s is None:
            self._log(
                f"rejected a control frame from an unregistered connection: {why}",
                kind="rejected control frame",
            )
            self._error_to(identity, E.ERROR_CODE_BAD_MESSAGE, why)
        elif s.state is not State.CLOSED and s.identity == identity:
            self._fail_node(s, f"sent a bad control frame: {why}")

    def _register(self, identity: bytes, msg, now: float) -> None:
        if msg.protocol_version != wire.PROTOCOL_VERSION:
            return self._refuse(
                identity,
                E.ERROR_CODE_VERSION_MISMATCH,
                f"protocol version mismatch: controller speaks {wire.PROTOCOL_VERSION}, "
                f"node {msg.name!r} speaks {msg.protocol_version}",
            )
        plan = self.plan.node(msg.name)
        if plan is None:
            known = ", ".join(n.name for n in self.plan.nodes)
            return self._refuse(
                identity,
                E.ERROR_CODE_UNKNOWN_NODE,
                f"node {msg.name!r} is not in the scenario (nodes: {known})",
            )
        if plan.token is not None and not (msg.token and wire.tokens_equal(msg.token, plan.token)):
            return self._refuse(
                identity,
                E.ERROR_CODE_UNAUTHORIZED,
                f"node {msg.name!r} gave {'a wrong' if msg.token else 'no'} token (each node "
                "of a run has its own: BLACKLION_NODE_TOKEN, or blacklion node --token-file)",
            )
        old = self.sessions.get(msg.name)
        if old is not None and old.state is State.CLOSED and self._can_join():
            del self.by_identity[old.identity]  # a dropped node comes back
            del self.sessions[msg.name]
            self._parts = None
        if msg.name in self.sessions:
            return self._refuse(
                identity,
                E.ERROR_CODE_DUPLICATE_NAME,
                f"node name {msg.name!r} is already registered",
            )
        peer = self._peer
        if peer is not None:
            if not peer.startswith("key:") and peer != msg.name:
                return self._refuse(
                    identity,
                    E.ERROR_CODE_UNKNOWN_NODE,
                    f"this CURVE key belongs to node {peer!r}, not {msg.name!r}",
                )
            if peer.startswith("key:") and msg.name in self.plan.bound_names:
                return self._refuse(
                    identity,
                    E.ERROR_CODE_UNKNOWN_NODE,
                    f"node {msg.name!r} must connect with its own CURVE key",
                )
        kind = wire.PB_TO_KIND.get(msg.kind)
        if kind is None or (plan.kind is not None and kind != plan.kind):
            return self._refuse(
                identity,
                E.ERROR_CODE_KIND_MISMATCH,
                f"node {msg.name!r} registered as {kind or msg.kind!r}, the scenario says {plan.kind!r}",
            )
        joining = self.phase != "registration"
        if joining and not (self._can_join() and (not plan.required or msg.name in self.dropped)):
            return self._refuse(
                identity,
                E.ERROR_CODE_UNKNOWN_NODE,
                f"node {msg.name!r} registered after the run started"
                + ("" if self._can_join() else f" (phase {self.phase!r})")
                + (
                    " and is required (only optional or dropped nodes may join)"
                    if plan.required
                    else ""
                ),
            )
        if peer is not None and peer.startswith("key:"):  # its data: as this node only
            self._key_nodes.setdefault(peer, set()).add(msg.name)
        s = Session(msg.name, identity, kind, msg.language, msg.host, msg.pid)
        s.heartbeats, s.last_heard = msg.heartbeats, now
        s.batched = msg.batched and kind != "listener"
        s.link.received("register")
        self.sessions[s.name] = s
        self._parts = None
        self.by_identity[identity] = s.name
        self.has_listeners = self.has_listeners or kind == "listener"
        self._log(f"registered {s.name} ({kind}, {s.language}, pid {s.pid})")
        self._send(
            s,
            "welcome",
            control_pb2.Welcome(
                protocol_version=wire.PROTOCOL_VERSION,
                run_id=self.plan.run_id,
                idle_timeout_ms=int(
                    1000 * (self.plan.register_timeout_s + self.plan.phase_timeout_s) + 5000
                ),
                heartbeat_interval_ms=int(1000 * self.plan.heartbeat_interval_s)
                if s.heartbeats
                else 0,
                heartbeat_timeout_ms=int(1000 * self.plan.heartbeat_timeout_s)
                if s.heartbeats
                else 0,
                batched=s.batched,
            ),
        )
        if s.heartbeats and self._hb_due is None:
            self._hb_due = now + self.plan.heartbeat_interval_s / 2
        if joining:
            self._joining.add(s.name)
            self.dropped.pop(s.name, None)
            self._log(f"{s.name} joins the run at the next tick boundary")
            if not self._tick_sent and self._next_tick_at is not None:
                self._next_tick_at = now  # a paced wait: the hold tick may go at once
            return
        self._maybe_start(now)

    def _can_join(self) -> bool:
        return self.phase == "ticking" and self.tick + 2 < self.plan.ticks

    def _maybe_start(self, now: float) -> None:
        missing = [n.name for n in self.plan.nodes if n.wait and n.name not in self.sessions]
        if missing or not self.sessions:  # nobody to wait for yet: the registration timeout decides
            return
        self._start_initialize(now)

    def node_exited(self, name: str, returncode: int, now: float) -> None:
        """The runner saw a node's process end."""
        s = self.sessions.get(name)
        if self.done or (s is not None and s.state is State.CLOSED):
            return
        if s is not None and self.phase == "finishing" and returncode == 0:
            # it sent FinishDone and left before we read it: that is a clean finish
            s.status = "finished"
            s.link.state = State.CLOSED
            self.waiting.discard(name)
            if not self.waiting:
                self._enter_done()
            return
        how = (
            f"was killed by signal {-returncode}"
            if returncode < 0
            else f"exited with code {returncode}"
        )
        if s is None:
            plan = self.plan.node(name)
            if plan is not None and not plan.required:
                plan.wait = False
                self._log(f"optional node {name!r} {how} before registering; running without it")
                if self.phase == "registration":
                    self._maybe_start(now)
                return
            self.status = "failed"
            self.abort(f"node {name!r} {how} before registering")
            return
        why = f"{how} during phase {self.phase!r}"
        self._exited.pop(name, None)  # a hang-up's grace: the exit code says more
        if s.hung_up:  # its link's last frame has been read: nothing more can come
            self._fail_node(s, why)
            return
        self._exited[name] = (s, why, now + EXIT_GRACE_S)  # its Error may still come

    def exit_pending(self, name: str) -> bool:
        """Its process has ended and the core still waits for its last messages."""
        return name in self._exited

    def hung_up(self, identity: bytes, now: float) -> None:
        """A node's link closed after its last frame was read (the controller's own links;
        libzmq's ROUTER does not tell): nothing more can come from it, so it has failed now —
        or, if the runner started it, once its exit code is known (at most EXIT_GRACE_S)."""
        name = self.by_identity.get(identity)
        s = self.sessions.get(name) if name is not None else None
        if s is None or s.identity != identity:
            return
        s.hung_up = True
        self.now = now
        if name in self._exited:
            self._exit_now(name, now)
            return
        if self.done or s.state is State.CLOSED:
            return
        why = f"closed its control link during phase {self.phase!r} (crashed or cut off?)"
        plan = self.plan.node(name)
        if plan is not None and plan.local:
            self._exited[name] = (s, why, now + EXIT_GRACE_S)  # its exit code may follow
        else:
            self._fail_node(s, why)

    def _exit_now(self, name: str, now: float) -> None:
        """The grace after a node's process ended is over: fail it, unless its link closed
        meanwhile (its own Error, its Finish, a drop) or a new session took its name."""
        s, why, _ = self._exited.pop(name)
        if self.done or self.sessions.get(name) is not s or s.state is State.CLOSED:
            return
        self.now = now
        self._fail_node(s, why)

    # --- phases -------------------------------------------------------------------------

    def _enter(self, phase: str, now: float, field: str, make, sessions=None) -> None:
        self.phase = phase
        self.phase_deadline = now + self.plan.phase_timeout_s
        sessions = self.participants() if sessions is None else sessions
        self.waiting = {s.name for s in sessions}
        for s in sessions:
            self._send(s, field, make(s))
        if not sessions:  # e.g. every joiner failed: nothing to wait for
            self._advance(phase, now)

    def _initialize_msg(self, s: Session, first_tick: int):
        """Initialize for one node; a joiner starts at ``first_tick`` (its time)."""
        p = self.plan
        return control_pb2.Initialize(
            frontend=p.frontend,
            backend=p.listener_backend if s.kind == "listener" else p.backend,
            dt_ns=p.dt_ns,
            start_time_ns=p.start_time_ns + first_tick * p.dt_ns,
            ticks=p.ticks,
            config_json=json.dumps(p.node(s.name).config, sort_keys=True),
            seed=node_seed(p.seed, [n.name for n in p.nodes].index(s.name)),
            idle_timeout_ms=self.idle_timeout_ms(),
            first_tick=first_tick,
        )

    def _start_initialize(self, now: float) -> None:
        dropped = [n.name for n in self.plan.nodes if n.name not in self.sessions]
        if dropped:
            self._log(f"running without optional nodes: {', '.join(dropped)}")
        if not self.sessions:
            self.abort("no node registered")
            return
        self._enter("initialize", now, "initialize", lambda s: self._initialize_msg(s, 0))

    def idle_timeout_ms(self) -> int:
        """How long a node may hear nothing from the controller: longer than any wait the
        controller itself may make between two messages to it (a paced tick included)."""
        p = self.plan
        paced = p.dt_ns / 1e9 / p.pace if p.pace else 0.0
        own = [n.tock_timeout_s for n in p.nodes if n.tock_timeout_s]
        longest = max(p.tock_timeout_s, p.phase_timeout_s, p.finish_timeout_s, *own)
        return int(1000 * (2 * longest + paced) + 5000)

    def _phase_reply(self, s: Session, now: float) -> None:
        """``s`` answered the current phase's request (the link table guarantees it was sent
        in this phase); the last answer starts the next phase."""
        self.waiting.discard(s.name)
        if self.waiting:
            return
        self._advance(self.phase, now)

    def _advance(self, phase: str, now: float) -> None:
        """Everybody answered ``phase``: start the next one."""
        {
            "initialize": self._start_names,
            "names": self._start_match,
            "match": self._start_ready,
            "ready": self._start_ticking,
            "join_initialize": self._join_names,
            "join_names": self._join_match,
            "join_match": self._start_ready,
            "join_ready": self._join_done,
        }[phase](now)

    def _on_initialize_done(self, s, msg, now):
        self._phase_reply(s, now)

    def _start_names(self, now):
        self._enter(
            "names", now, "desired_names_request", lambda s: control_pb2.DesiredNamesRequest()
        )

    def _on_desired_names(self, s, msg, now):
        try:
            s.wants = sorted({wire.check_name(n, "message name") for n in msg.names})
        except ValueError as exc:
            return self._fail_node(s, f"asked for a bad name: {exc}")
        self._phase_reply(s, now)

    def _rematchable(self) -> list[Session]:
        """Sessions that take part in a (re)match: all open links, except a listener still
        holding a Tick (it keeps its old subscriptions; listeners are never waited for)."""
        out = []
        for s in self.participants():
            if s.state is State.CLOSED:
                continue
            if self.phase.startswith("join") and s.state is State.TICKING:
                self._log(f"listener {s.name} is busy: it keeps its subscriptions")
                continue
            out.append(s)
        return out

    def _start_match(self, now, phase: str = "match"):
        live = self._rematchable() if phase.startswith("join") else self.participants()
        wanted = sorted({n for s in live for n in s.wants} | set(self.plan.record_names))
        self._wanted = wanted
        self.providers = {}
        for s in live:
            s.provides = {}
        self._enter(
            phase, now, "match_request", lambda s: control_pb2.MatchRequest(names=wanted), live
        )

    def _on_match_reply(self, s, msg, now):
        wanted = set(self._wanted)
        for p in msg.provides:
            if p.name not in wanted:
                return self._fail_node(s, f"offers {p.name!r}, which nobody asked for")
            if s.kind == "listener":
                return self._fail_node(s, "is a listener but offers messages")
            if p.name in self.providers and self.providers[p.name][0] != s.name:
                other = self.providers[p.name][0]
                s.status = "failed"
                return self.abort(
                    f"message {p.name!r} is published by both {other!r} and {s.name!r}",
                    code=E.ERROR_CODE_CONFLICT,
                )
            self.providers[p.name] = (s.name, p.type)
            s.provides[p.name] = p.type
        if msg.descriptor_set:
            fds = descriptor_pb2.FileDescriptorSet()
            try:
                fds.ParseFromString(msg.descriptor_set)
            except Exception as exc:  # noqa: BLE001 - any decode failure is the node's fault
                return self._fail_node(s, f"sent an undecodable descriptor set: {exc}")
            s.descriptors = fds  # merged in node order at the ready phase: not arrival order
        self._phase_reply(s, now)

    def _merge_descriptors(self) -> None:
        """Every node's descriptor set into ``_descriptors`` by file name, the first of each
        name in node-name order (so ``schema.binpb`` is the same bytes in every rerun)."""
        have = {f.name for f in self._descriptors.file}
        for s in self.participants():
            for f in s.descriptors.file if s.descriptors is not None else ():
                if f.name not in have:
                    self._descriptors.file.add().CopyFrom(f)
                    have.add(f.name)

    def topology(self) -> dict:
        subs: dict[str, list[str]] = {}
        unmatched: dict[str, list[str]] = {}
        for s in self.participants():
            for n in s.wants:
                (subs if n in self.providers else unmatched).setdefault(n, []).append(s.name)
        return {
            "nodes": {
                s.name: {"kind": s.kind, "language": s.language, "host": s.host, "pid": s.pid}
                for s in self.participants()
            },
            "messages": {
                n: {
                    "type": t,
                    "publisher": p,
                    "subscribers": subs.get(n, []),
                    "recorded": True,
                }
                for n, (p, t) in sorted(self.providers.items())
            },
            "unmatched": unmatched,
        }

    def _start_ready(self, now):
        self._topics = None  # the wiring may change (a rematch): batched routing follows
        self._listener_topics = None
        topo = self.topology()
        for n, who in topo["unmatched"].items():
            self._log(f"warning: nobody publishes {n!r} (wanted by {', '.join(who)})")
        self.publishers = sorted({p for p, _ in self.providers.values()})
        self._pub_names = {p: sorted(self.sessions[p].provides) for p in self.publishers}
        self._merge_descriptors()
        fd = self.faults.record_descriptor()  # the fault records decode like any message
        if fd.name not in {f.name for f in self._descriptors.file}:
            self._descriptors.file.add().CopyFrom(fd)
        if debug_pb2.DESCRIPTOR.name not in {f.name for f in self._descriptors.file}:
            debug_pb2.DESCRIPTOR.CopyToProto(self._descriptors.file.add())  # poke records
        schema = self._descriptors.SerializeToString(deterministic=True)
        errors = self.faults.bind(self.providers, schema)
        if errors:
            return self.abort("bad fault: " + "; ".join(errors))
        self._bps.set_schema(self._descriptors)
        rejoin = self.phase.startswith("join")  # checked once, before the first tick
        errors = [] if rejoin else self._bps.check(self.providers, self.plan.source or "<scenario>")
        if errors:
            return self.abort("bad breakpoint: " + "; ".join(errors))
        self.actions.append(Schema(schema, topo))

        def check(s: Session):
            rc = control_pb2.ReadyCheck(publish=sorted(s.provides))
            ups = set()
            for n in s.wants:
                if n in self.providers:
                    rc.subscribe.add(name=n, publisher=self.providers[n][0])
                    ups.add(self.providers[n][0])
            if s.kind != "listener":
                rc.upstream.extend(sorted(ups))
            return rc

        phase = "join_ready" if self.phase.startswith("join") else "ready"
        live = [s for s in self.participants() if s.state is State.MATCHED]
        self._enter(phase, now, "ready_check", check, live)

    def _on_ready_done(self, s, msg, now):
        self._phase_reply(s, now)

    # --- joining a run in progress --------------------------------------------------------

    def _start_join(self, now):
        """At a tick boundary after a hold tick: bring the joiners up, then rematch and
        ready everybody; ticking resumes with the new wiring."""
        joiners = [self.sessions[n] for n in sorted(self._joining)]
        self._joining.clear()
        self._log(f"tick {self.tick}: {', '.join(s.name for s in joiners)} joining; rematching")
        self._enter(
            "join_initialize",
            now,
            "initialize",
            lambda s: self._initialize_msg(s, self.tick),
            joiners,
        )

    def _join_names(self, now):
        joiners = [s for s in self.participants() if s.state is State.INITIALIZED]
        self._enter(
            "join_names",
            now,
            "desired_names_request",
            lambda s: control_pb2.DesiredNamesRequest(),
            joiners,
        )

    def _join_match(self, now):
        self._start_match(now, phase="join_match")

    def _join_done(self, now):
        self.phase = "ticking"
        self.phase_deadline = None
        for pub in list(self._stale):
            if pub in self._pub_names:  # came back
                self._stale.discard(pub)
        self._next_tick(now)

    # --- data plane ---------------------------------------------------------------------

    def on_data(
        self,
        frames: list[bytes],
        now: float,
        peer: str | None = None,
        sender: str | None = None,
        _hold: bool = False,
    ) -> None:
        """One message from the frontend SUB (``peer``: its CURVE User-Id, if any), or
        (``sender``) one frame that node's Tock carried: then only its own data or EndOfTick
        of the next tick is accepted. ``_hold`` (``_on_tock``, no fault armed): hold an
        accepted frame for the batched subscribers' next Tick at once (``_forward_held``)."""
        self.now = now
        if peer is not None and not self._rate_ok(
            b"data:" + peer.encode(), now, self.plan.max_data_rate
        ):
            self.stats["rate_limited"] += 1
            return
        try:
            kind, msg = wire.parse_frames(frames)
        except wire.FrameError as exc:
            return self._bad_data(str(exc))
        if peer is not None:
            who = msg.node if kind in ("hello", "ready") else msg.publisher
            if not self._may_publish_as(peer, who):  # a forgery: the sender is someone else
                return self._bad_data(f"{peer!r} may not send as {who!r}")
        if sender is not None and (
            kind not in ("data", "eot") or msg.publisher != sender or msg.tick != self.tick + 1
        ):
            return self._bad_data(f"a frame in {sender!r}'s Tock is not its own of the next tick")
        if kind == "eot" and msg.stale:
            return self._bad_data(f"a stale marker for {msg.publisher!r} (the controller's alone)")
        if kind == "hello":
            s = self.sessions.get(msg.node)
            if s is None or s.state is not State.READYING:
                self.stats["rejected_data"] += 1
                return
            self.stats["protocol_frames"] += 1
            self.actions.append(
                Forward(
                    [wire.ready_topic(s.name), msg.SerializeToString()],
                    to_nodes=s.kind != "listener",
                    to_listeners=s.kind == "listener",
                )
            )
            return
        if kind == "ready":
            return self._bad_data("a ready echo sent to the broker")
        if self.phase != "ticking":
            return self._bad_data(f"{kind} from {msg.publisher!r} in phase {self.phase!r}")
        if kind == "eot":
            if (
                msg.publisher not in self._pub_names
                or msg.publisher in self._stale
                or msg.tick not in (self.tick, self.tick + 1)
            ):
                return self._bad_data(
                    f"EndOfTick({msg.tick}) from {msg.publisher!r}: not a live publisher's "
                    f"of tick {self.tick} or {self.tick + 1}"
                )
            seen = self._eot_seen.setdefault(msg.tick, set())
            if msg.publisher in seen:
                return self._bad_data(f"a second EndOfTick({msg.tick}) from {msg.publisher!r}")
            seen.add(msg.publisher)
            exp = self._expect.setdefault(msg.tick, {}).setdefault(msg.publisher, {})
            for c in msg.counts:
                exp[c.name] = c.count
            if self.faults.armed and msg.publisher in self.faults.eot_publishers:
                self._faulted(
                    msg.tick,
                    msg.publisher,
                    *self.faults.on_eot(msg, frames, exp, self._pub_names[msg.publisher]),
                )
            elif _hold:
                self._forward_held(frames, False)
            else:
                self.actions.append(Forward(frames, to_listeners=False))
            if msg.tick == self.tick:
                self._maybe_tick_done(now)
            return
        self._take_envelope(msg, frames, now, _hold)

    def _why_not(self, msg) -> str:
        """Why an envelope does not fit the wiring (for the log)."""
        prov = self.providers.get(msg.name)
        head = f"{msg.name!r} from {msg.publisher!r}"
        if prov is None:
            return f"{head}: nobody publishes that name"
        if prov[0] != msg.publisher or msg.publisher in self._stale:
            return f"{head}: its publisher is {prov[0]!r}" + (
                " (dropped)" if msg.publisher in self._stale else ""
            )
        if prov[1] != msg.type:
            return f"{head}: type {msg.type!r}, declared {prov[1]!r}"
        if msg.count < 1:
            return f"{head}: count 0"
        return f"{head}: tick {msg.tick}, not {self.tick} or {self.tick + 1}"

    def _may_publish_as(self, peer: str, who: str) -> bool:
        """Whether the connection whose User-Id is ``peer`` may send frames as node ``who``: a
        token's or bound key's node is itself; an unbound CURVE key, the nodes it registered."""
        if peer.startswith("key:"):
            return who in self._key_nodes.get(peer, ())
        return who == peer

    def _take_envelope(self, msg, frames: list[bytes], now: float, _hold: bool) -> None:
        """A data envelope that passed ``on_data``'s checks of its source: check it against
        the wiring and the tick's counts, record and forward (or hold) it."""
        name, pub, k, count = msg.name, msg.publisher, msg.tick, msg.count
        prov = self.providers.get(name)
        t = self.tick
        if (
            prov is None
            or prov[0] != pub
            or pub in self._stale
            or prov[1] != msg.type
            or (k != t and k != t + 1)
            or count < 1
        ):
            return self._bad_data(self._why_not(msg))
        seqs = self._seqs.get(k)
        if seqs is None:
            seqs = self._seqs[k] = set()
        key = (pub, msg.seq)
        if key in seqs:  # a duplicate never counts towards completion
            return self._bad_data(f"{name!r} from {pub!r}: seq {msg.seq} of tick {k} again")
        got_k = self._got.get(k)
        if got_k is None:
            got_k = self._got[k] = {}
        got = got_k.get(pub)
        if got is None:
            got = got_k[pub] = {}
        n = got.get(name, 0)
        if n >= count:  # more than announced: a duplicate or a forgery
            return self._bad_data(f"{name!r} from {pub!r}: more than its count {count} in tick {k}")
        got[name] = n + 1
        seqs.add(key)
        exp_k = self._expect.get(k)
        if exp_k is None:
            exp_k = self._expect[k] = {}
        exp = exp_k.get(pub)
        if exp is None:
            exp = exp_k[pub] = {}
        if name not in exp:
            exp[name] = count
        fi = self.faults
        if fi.armed and (name in fi.names or pub in fi.watch):
            self._faulted(k, pub, *fi.on_envelope(msg, frames, exp, got, self._pub_names[pub]))
        else:
            batch = self._batches.get(k)
            if batch is None:
                self._batches[k] = [(pub, key[1], frames[1])]
            else:
                batch.append((pub, key[1], frames[1]))
            to_listeners = self.has_listeners and self._listeners_want(frames[0])
            if _hold:
                self._forward_held(frames, to_listeners)
            else:
                self.actions.append(Forward(frames, True, to_listeners))
        if k == t:
            self._maybe_tick_done(now)

    def _faulted(self, tick: int, pub: str, record, forward) -> None:
        """What the fault injector made of a frame: record and forward that instead."""
        batch = self._batches.setdefault(tick, [])
        for seq, body in record:
            batch.append((pub, seq, body))
        for frames, to_listeners in forward:
            self.actions.append(Forward(frames, to_listeners=to_listeners))

    def _incomplete(self) -> list[str]:
        """Publishers whose tick data has not all arrived."""
        exp, got = self._expect.get(self.tick, _EMPTY), self._got.get(self.tick, _EMPTY)
        stale = self._stale
        out = []
        for pub, names in self._pub_names.items():  # built from self.publishers: same order
            if pub in stale:
                continue
            e, g = exp.get(pub, _EMPTY), got.get(pub, _EMPTY)
            for n in names:
                c = e.get(n)
                if c is None or g.get(n, 0) != c:
                    out.append(pub)
                    break
        return out

    # --- ticking ------------------------------------------------------------------------

    def _start_ticking(self, now):
        self.phase = "ticking"
        self.phase_deadline = None
        self.ticking_started_at = now
        self._log(
            f"ticking: {len(self.sessions)} nodes, {len(self.providers)} message names, "
            f"{self.plan.ticks} ticks of {self.plan.dt_ns} ns"
        )
        if self._scripted_pokes(now):
            return
        if self._halt_here():
            return self._halt(now)
        self._send_tick(now)

    def _send_tick(self, now, transmit: bool = True):
        """Send Tick(self.tick) to every node (and a listener that is due one). ``transmit``
        False: the tick engine sent it; only the state changes (``engine_adopt``)."""
        self._next_tick_at = None
        self.sim_time_ns = self.plan.start_time_ns + self.tick * self.plan.dt_ns
        self._hold_sent = bool(self._joining)
        self.faults.tick = self.tick
        t = self._tick_message(self._hold_sent)
        self._pending_tock = set()
        if self._stale:
            for pub in sorted(self._stale):
                self._stale_eot(pub, self.tick)
        plain = None  # encoded once, at the first node without held data: the same bytes for all
        held, self._held = self._held, {}
        joining, pending, send = self._joining, self._pending_tock, self._send_bytes
        for s in self._participants():
            state = s.link.state
            if state is State.CLOSED or s.name in joining:
                continue  # dropped, or waiting for the boundary to join
            if s.kind == "listener":
                if not transmit:
                    continue
                if self._listener_due(s, now):
                    s.tick_sent_at = now
                    if plain is None:
                        plain = wire.encode_control(tick=t)
                    send(s, "tick", plain)
                continue
            pending.add(s.name)
            frames = held.get(s.name)
            if not transmit:
                s.link.sent("tick")
                s.last_sent = now
            elif frames:
                c = control_pb2.Control()  # Tick and its frames built in place, encoded once
                tb = c.tick
                tb.CopyFrom(t)
                add = tb.frames.add
                for topic, body in frames:
                    add(topic=topic, body=body)
                send(s, "tick", c.SerializeToString())
            else:
                if plain is None:
                    plain = wire.encode_control(tick=t)
                send(s, "tick", plain)
        self._tick_sent_at = now
        self._tick_deadline = self._next_tock_deadline()
        self._tick_sent = True
        self._maybe_tick_done(now)

    def _tick_message(self, hold: bool = False) -> control_pb2.Tick:
        """Tick(self.tick), without the frames a batched node gets inside it."""
        return control_pb2.Tick(
            tick=self.tick,
            sim_time_ns=self.plan.start_time_ns + self.tick * self.plan.dt_ns,
            dt_ns=self.plan.dt_ns,
            hold=hold,
        )

    def _listener_due(self, s: Session, now: float) -> bool:
        """A busy listener skips ticks, and a fast one gets at most one Tick per
        plan.listener_tick_s of wall time: it shows the run, it never slows it."""
        return s.link.state is State.READY and now - s.tick_sent_at >= self.plan.listener_tick_s

    def _tock_limit(self, name: str) -> float:
        if len(self._plan_nodes) != len(self.plan.nodes):
            self._plan_nodes = {n.name: n for n in self.plan.nodes}
        p = self._plan_nodes.get(name)
        return p.tock_timeout_s if p is not None and p.tock_timeout_s else self.plan.tock_timeout_s

    def _next_tock_deadline(self) -> float | None:
        """When the first node still owing this tick something runs out of time."""
        if self._pending_tock and not any(n.tock_timeout_s for n in self.plan.nodes):
            return self._tick_sent_at + self.plan.tock_timeout_s  # one limit for every node
        owing = self._pending_tock | set(self._incomplete())
        if not owing:
            return None
        return self._tick_sent_at + min(self._tock_limit(n) for n in owing)

    def _on_tock(self, s: Session, msg, now):
        if self.phase == "finishing" and s.kind == "listener":
            self._send(s, "finish", control_pb2.Finish(reason=self.status))
            return
        if s.kind == "listener":
            s.ticks += 1
            return
        if msg.tick != self.tick:
            return self._fail_node(s, f"answered Tock({msg.tick}) to Tick({self.tick})")
        carried = msg.frames
        if carried:
            if not s.batched:
                self.stats["rejected_control"] += 1
                return self._fail_node(s, "sent data in a Tock without Welcome.batched")
            start = len(self.actions)
            self.stats["tock_frames"] += len(carried)
            # no fault armed: each accepted frame goes straight to the held frames (_hold);
            # else the injector's forwards are queued first, then held (_hold_forwards)
            hold = not self.faults.armed
            peer, on_data, name = self._peer, self.on_data, s.name
            fast = hold and peer is None and self.phase == "ticking"
            for f in carried:
                topic = f.topic
                if fast and topic.endswith(b"\x00") and not topic.startswith(b"\x01"):
                    # on_data's path for a data envelope from this Tock, without the detours
                    frames = [topic, f.body]
                    try:
                        env = wire.parse_envelope(topic, frames[1])
                    except wire.FrameError as exc:
                        self._bad_data(f"in {name!r}'s Tock: {exc}")
                        continue
                    if env.publisher != name or env.tick != self.tick + 1:
                        self._bad_data(
                            f"a frame in {name!r}'s Tock is not its own of the next tick"
                        )
                        continue
                    self._take_envelope(env, frames, now, True)
                else:
                    on_data([topic, f.body], now, peer, sender=name, _hold=hold)
            if not hold:
                self._hold_forwards(start)
        s.ticks += 1
        s.step_ns_last = step_ns = msg.step_ns
        s.step_ns_total += step_ns
        if step_ns > s.step_ns_max:
            s.step_ns_max = step_ns
        self._pending_tock.discard(s.name)
        self._maybe_tick_done(now)

    def _topic_map(self) -> dict[bytes, list]:
        """Data topic -> [batched subscribers, whether a plain (backend) subscriber exists]."""
        if self._topics is None:
            m: dict[bytes, list] = {}
            for s in self.sessions.values():
                if s.kind == "listener" or s.state is State.CLOSED:
                    continue
                topics = set()
                for n in s.wants:
                    p = self.providers.get(n)
                    if p is not None:
                        topics.add(wire.data_topic(n))
                        topics.add(wire.eot_topic(p[0]))
                for t in topics:
                    e = m.setdefault(t, [[], False])
                    if s.batched:
                        e[0].append(s.name)
                    else:
                        e[1] = True
            self._topics = m
        return self._topics

    def _listeners_want(self, topic: bytes) -> bool:
        """Whether some listener subscribed to this data topic: the others are not sent to
        the listener backend at all (a send costs the controller µs even when the PUB drops it)."""
        lt = self._listener_topics
        if lt is None:
            lt = self._listener_topic_set()
        return topic in lt

    def _listener_topic_set(self) -> frozenset[bytes]:
        """The data topics live listeners want (kept until the wiring changes)."""
        if self._listener_topics is None:
            self._listener_topics = frozenset(
                wire.data_topic(n)
                for x in self.sessions.values()
                if x.kind == "listener" and x.state is not State.CLOSED
                for n in x.wants
            )
        return self._listener_topics

    def _forward_held(self, frames: list[bytes], to_listeners: bool) -> None:
        """``Forward(frames, to_listeners=...)`` of a frame a Tock carried, held at once: what
        ``_hold_forwards`` would make of it."""
        topics = self._topics
        if topics is None:
            topics = self._topic_map()
        batched, plain = topics.get(frames[0], ((), False))
        held = self._held
        for name in batched:
            h = held.get(name)
            if h is None:
                held[name] = [frames]
            else:
                h.append(frames)
        self.actions.append(Forward(frames, plain, to_listeners))

    def _hold_forwards(self, start: int) -> None:
        """Forwards queued since ``start`` (frames a Tock carried): batched subscribers get
        them in their next Tick; the backend only carries them for plain subscribers."""
        acts, topics = self.actions, self._topic_map()
        for i in range(start, len(acts)):
            a = acts[i]
            if type(a) is Forward and a.to_nodes:
                batched, plain = topics.get(a.frames[0], ((), False))
                for name in batched:
                    self._held.setdefault(name, []).append(a.frames)
                a.to_nodes = plain

    def _maybe_tick_done(self, now):
        if not self._tick_sent or self._pending_tock or self._incomplete():
            return
        self._tick_sent = False
        batch = self._batches.pop(self.tick, [])
        rec = self.faults.take_record(self.tick)
        if rec is not None:  # what the faults changed in this tick, beside what they changed
            batch.append((FAULT_RECORD_PUBLISHER, 0, rec))
        batch.sort(key=_BY_PUBLISHER_SEQ)
        self._expect.pop(self.tick, None)
        self._got.pop(self.tick, None)
        self._seqs.pop(self.tick, None)
        self._eot_seen.pop(self.tick, None)
        self.actions.append(Record(self.tick, [r[2] for r in batch]))
        self.stats["messages_recorded"] += len(batch)
        if self._bps.conditions:
            self._check_conditions([r[2] for r in batch])
        self.actions.append(TickDone(self.tick))
        self.ticks_done = self.tick + 1
        self.tick += 1
        self.sim_time_ns = self.plan.start_time_ns + self.tick * self.plan.dt_ns
        self._tick_deadline = None
        self._tick_boundary(now)

    def _tick_boundary(self, now):
        """Every tick before self.tick is done: finish, join, or go on to the next one."""
        if self.tick >= self.plan.ticks:
            self.ticking_ended_at = now
            return self._start_finish(now, "completed")
        if self._joining and self._hold_sent:
            return self._start_join(now)
        self._next_tick(now)

    def _next_tick(self, now):
        # the guards skip two calls that have nothing to do in a plain run
        if (self._poke_script or self._poke_queue) and self._scripted_pokes(now):
            return
        if (
            self._halt_request is not None or self._run_until is not None or self._bps.at_tick
        ) and self._halt_here():
            return self._halt(now)
        if self.plan.pace:
            due = self.ticking_started_at + (self.tick * self.plan.dt_ns / 1e9) / self.plan.pace
            if due > now:
                self._next_tick_at = due
                return
        elif self.engine and self._plain(now):
            self.at_boundary = True  # the I/O loop hands the coming ticks to the tick engine
            return
        self._send_tick(now)

    # --- the tick engine (cpp/python/tick_engine_module.cpp, docs/transports.md) -------------

    def _plain(self, now: float) -> bool:
        """At a boundary: are the next ticks plain ones, which the tick engine does exactly
        as this core would? Every node batched and READY, this tick's data
        all in (it came early, inside the Tocks), and nothing that decides per tick: faults,
        breakpoints, scripted pokes, joins, stale publishers. (A listener due a Tick gets it
        from ``engine_args``.) Every link is a stream one (unix, or ZMTP served by the
        controller), or, with ``engine_zmq``, every link is on libzmq's ROUTER: the engine
        drives one kind at a time."""
        if (
            self._joining
            or self._stale
            or self.faults.armed
            or self._bps.bps
            or self._poke_queue
            or self._halt_request is not None  # blacklion ctl halt: at this boundary
            or self._peer is not None
            or self._exited  # a node's process ended: tick here until the grace decides
        ):
            return False
        unix = None
        for s in self._participants():
            st = s.link.state
            if st is State.CLOSED:
                continue  # a dropped listener or subscriber: no longer ticked
            on_unix = s.identity.startswith(STREAM_IDENTITIES)
            if unix is None:
                unix = on_unix
            if on_unix is not unix or not (on_unix or self.engine_zmq):
                return False
            if s.kind == "listener":
                if st is not State.READY and st is not State.TICKING:
                    return False
            elif st is not State.READY or not s.batched:
                return False
        if self._poke_seq[0] == self.tick:  # a poke's record in this tick: the engine files
            return False  # node data only
        return not self._incomplete()

    def engine_args(self, now: float, until: float) -> dict | None:
        """What ``_tick_engine.run_ticks`` needs to run ticks from this boundary until
        ``until`` (monotonic s): the sessions in participant order and this tick's data.
        None if something changed since the boundary was reached (a ctl request, a node
        gone): then this core has gone on itself."""
        self.at_boundary = False
        if self.halted or self.phase != "ticking":
            return None  # halted at this boundary since (ctl halt), or the run has ended
        if not self._plain(now):
            self._next_tick(now)
            return None
        parts = [s for s in self._participants() if s.state is not State.CLOSED]
        due = [s for s in parts if s.kind == "listener" and self._listener_due(s, now)]
        if due:  # as _send_tick would: the Tick of this tick (the I/O loop sends it first),
            data = wire.encode_control(tick=self._tick_message())  # the engine takes the Tock
            for s in due:
                s.tick_sent_at = now
                self._send_bytes(s, "tick", data)
        index = {s.name: i for i, s in enumerate(parts)}
        topics = self._topic_map()
        t = self.tick
        stop = self.plan.ticks  # the engine stops before a tick that decides something
        if self._poke_script:
            stop = min(stop, min(self._poke_script))
        if self._run_until is not None:  # blacklion ctl step N: halt again before that tick
            stop = min(stop, self._run_until)
        return {
            "names": [s.name for s in parts],
            "identities": [s.identity for s in parts],
            "listener": [s.kind == "listener" for s in parts],
            "listener_busy": [
                s.kind == "listener" and s.link.state is State.TICKING for s in parts
            ],
            "held": [[tuple(f) for f in self._held.get(s.name, ())] for s in parts],
            "buckets": [
                tuple(self._buckets.get(s.identity, (self.plan.max_control_rate, now)))
                for s in parts
            ],
            "providers": {
                n: (index[p[0]], p[1]) for n, p in self.providers.items() if p[0] in index
            },
            "pub_names": {index[p]: list(ns) for p, ns in self._pub_names.items() if p in index},
            "topics": {
                tp: [index[n] for n in e[0] if n in index] for tp, e in topics.items() if e[0]
            },
            "listener_topics": list(self._listener_topic_set()) if self.has_listeners else [],
            "data": [(index[p], q, "", 0, b) for p, q, b in self._batches.get(t, ())],
            "tick": t,
            "sessions": parts,  # for engine_adopt (the engine reads the lists above)
            "ticks_end": stop,
            "start_ns": self.plan.start_time_ns,
            "dt_ns": self.plan.dt_ns,
            "until": until,
            "tock_timeout_s": self.plan.tock_timeout_s,
            "rate": self.plan.max_control_rate,
        }

    def engine_declined(self, now: float) -> None:
        """The I/O loop cannot run the engine now (e.g. output still queued): tick here."""
        self._send_tick(now)

    def engine_adopt(self, args: dict, res: dict, now: float) -> None:
        """Take over where the tick engine stopped: its completed ticks (records, counters),
        then — if it stopped inside a tick — that Tick as sent, and every frame received
        since, replayed through ``on_control`` (which decides what the engine would not)."""
        parts = args["sessions"]
        first, t = args["tick"], res["tick"]
        for i, r in enumerate(res["sessions"]):
            s = parts[i]
            if r["last_heard"] >= 0:
                s.last_heard = r["last_heard"]
            if r["last_sent"] >= 0:
                s.last_sent = r["last_sent"]
            self._buckets[s.identity] = list(r["bucket"])
            if s.kind == "listener":
                for _ in range(r["listener_tocks"]):
                    s.link.received("tock")
                    s.ticks += 1
                continue
            s.ticks += r["ticks"]
            if r["ticks"]:
                s.step_ns_last = r["step_last"]
                s.step_ns_total += r["step_total"]
                s.step_ns_max = max(s.step_ns_max, r["step_max"])
        self.stats["engine_ticks"] += t - first
        self.stats["tock_frames"] += res["tock_frames"]
        for k, envelopes in enumerate(res["records"], first):
            self.actions.append(Record(k, envelopes))
            self.stats["messages_recorded"] += len(envelopes)
        if t > first:
            self.actions.append(TickDone(t - 1))
            for table in (self._expect, self._got, self._batches, self._seqs, self._eot_seen):
                table.pop(first, None)
            names = [s.name for s in parts]
            exp, got, seqs, batch = {}, {}, set(), []
            for pub, name, count in res["expect"]:
                exp.setdefault(names[pub], {})[name] = count
            for pub, seq, name, _count, body in res["data"]:
                g = got.setdefault(names[pub], {})
                g[name] = g.get(name, 0) + 1
                seqs.add((names[pub], seq))
                batch.append((names[pub], seq, body))
            self._expect[t], self._got[t], self._seqs[t] = exp, got, seqs
            if batch:
                self._batches[t] = batch
            if res["eot_seen"]:
                self._eot_seen[t] = {names[i] for i in res["eot_seen"]}
            self._held = {
                parts[i].name: [list(f) for f in r["held"]]
                for i, r in enumerate(res["sessions"])
                if r["held"]
            }
            self.tick = self.ticks_done = t
            self.sim_time_ns = self.plan.start_time_ns + t * self.plan.dt_ns
        if res["mid"]:  # Tick(t) went out: the state as it was then, then what came since
            self._send_tick(res["tick_sent_at"], transmit=False)
            for identity, frames in res["replay"]:
                self.on_control(identity, frames, now)
            return
        self._tick_boundary(now)

    def _start_finish(self, now, status):
        self.phase = "finishing"
        self.status = status
        self.phase_deadline = now + self.plan.finish_timeout_s
        self.waiting = set()
        for s in self.participants():
            if s.state is State.READY:
                self._send(s, "finish", control_pb2.Finish(reason=status))
            if s.state is not State.CLOSED:
                self.waiting.add(s.name)
        if not self.waiting:
            self._enter_done()

    def _on_finish_done(self, s, msg, now):
        s.status = "finished"
        self.waiting.discard(s.name)
        if not self.waiting:
            self._enter_done()

    # --- timers -------------------------------------------------------------------------

    def _on_heartbeat(self, s: Session, msg, now: float) -> None:
        pass  # last_heard is already updated

    def _heartbeats(self, now: float) -> None:
        """Keep quiet links alive; give up nodes that went silent while waiting for us."""
        p = self.plan
        self._hb_due = now + p.heartbeat_interval_s / 2
        for s in self.participants():
            if not s.heartbeats or s.state is State.CLOSED:
                continue
            if s.state in _CONTROLLER_TURN and now - s.last_heard > p.heartbeat_timeout_s:
                self._fail_node(
                    s,
                    f"went silent: no heartbeat for {now - s.last_heard:.1f} s (crashed or disconnected?)",
                )
                return
            if now - s.last_sent >= p.heartbeat_interval_s * 0.9:
                self._send(s, "heartbeat", control_pb2.Heartbeat())

    def on_timer(self, now: float) -> None:
        if self.done:
            return
        self.now = now
        if self._exited:
            for name in [n for n, e in self._exited.items() if now >= e[2]]:
                self._exit_now(name, now)
                if self.done:
                    return
        if self._inspect_deadline is not None and now >= self._inspect_deadline:
            self._inspect_timeout(now)
            if self.done:
                return
        if self._hb_due is not None and now >= self._hb_due:
            self._heartbeats(now)
            if self.done:
                return
        if self._next_tick_at is not None and now >= self._next_tick_at:
            self._send_tick(now)
        if self._tick_deadline is not None and now >= self._tick_deadline:
            overdue = lambda n: now >= self._tick_sent_at + self._tock_limit(n)  # noqa: E731
            late = sorted(n for n in self._pending_tock if overdue(n))
            silent = sorted(n for n in set(self._incomplete()) - self._pending_tock if overdue(n))
            if not late and not silent:
                self._tick_deadline = self._next_tock_deadline()
                return
            parts = []
            if late:
                parts.append(f"no Tock from {', '.join(late)}")
            if silent:
                parts.append(f"incomplete data from {', '.join(silent)}")
            limit = max(self._tock_limit(n) for n in late + silent)
            why = f"tick {self.tick}: {'; '.join(parts)} within {limit:g} s (node hung or crashed?)"
            self._tick_deadline = None
            for n in late + silent:
                plan = self.plan.node(n)
                if plan is not None and plan.on_failure == "continue":
                    self.sessions[n].status = "failed"
                    self._drop(self.sessions[n], f"gave no answer in time ({why})")
                    if self.done:
                        return
            hard = [n for n in late + silent if n not in self.dropped]
            if hard:
                for n in hard:
                    self.sessions[n].status = "failed"
                self.abort(why, code=E.ERROR_CODE_TIMEOUT)
                return
            if not self.done and self._tick_sent:
                self._tick_deadline = self._next_tock_deadline()
        if self.phase_deadline is not None and now >= self.phase_deadline:
            if self.phase == "registration":
                missing = [n for n in self.plan.nodes if n.name not in self.sessions]
                req = [n.name for n in missing if n.required]
                if req:
                    self.abort(
                        f"required nodes did not register within {self.plan.register_timeout_s:g} s: "
                        + ", ".join(req),
                        code=E.ERROR_CODE_TIMEOUT,
                    )
                else:
                    for n in missing:
                        n.wait = False
                    self._start_initialize(now)
            elif self.phase == "finishing":
                self._log(f"no FinishDone from {', '.join(sorted(self.waiting))}; finishing anyway")
                self._enter_done()
            else:
                for n in self.waiting:
                    self.sessions[n].status = "failed"
                self.abort(
                    f"no answer in phase {self.phase!r} within {self.plan.phase_timeout_s:g} s from "
                    + ", ".join(sorted(self.waiting)),
                    code=E.ERROR_CODE_TIMEOUT,
                )

    # --- reporting ----------------------------------------------------------------------

    def node_summary(self) -> dict:
        out = {}
        for n in self.plan.nodes:
            s = self.sessions.get(n.name)
            if s is None:
                out[n.name] = {"status": "absent", "kind": n.kind, "required": n.required}
                continue
            timed = s.ticks and s.kind != "listener"  # listeners answer at once: no step time
            out[n.name] = {
                "status": s.status,
                "kind": s.kind,
                "required": n.required,
                "language": s.language,
                "host": s.host,
                "pid": s.pid,
                "ticks": s.ticks,
                "mean_step_us": round(s.step_ns_total / s.ticks / 1e3, 3) if timed else None,
                "max_step_us": round(s.step_ns_max / 1e3, 3) if timed else None,
                "publishes": sorted(s.provides),
                "subscribes": s.wants,
            }
        return out

    # --- live debugger: halt, step, resume, peek, poke (docs/debugging.md) -----------------

    def _halt_here(self) -> bool:
        """At a tick boundary (every node tocked, Tick(self.tick) not sent): stop here?"""
        if self._halt_request is not None:
            return True
        if self._run_until is not None and self.tick >= self._run_until:
            self._halt_request = f"stepped to tick {self.tick}"
            return True
        why = self._bps.time_hit(self.tick) if self.tick != self._resumed_at else None
        if why:
            self._halt_request = why
            return True
        return False

    def _halt(self, now: float) -> None:
        self.halted = True
        self.at_boundary = False  # not the tick engine's either
        self.stats["halts"] = self.stats.get("halts", 0) + 1
        self.halt_reason, self._halt_request = self._halt_request or "halted", None
        self._run_until = None
        self._next_tick_at = None
        self._halted_since = now
        self._log(
            f"halted at tick {self.tick} (t = {self.sim_time_ns / 1e9:g} s): {self.halt_reason}"
        )

    def _resume(self, now: float) -> None:
        self.halted = False
        self._resumed_at = self.tick  # its time breakpoint has fired: do not halt there again
        if self._halted_since is not None and self.ticking_started_at is not None:
            self.ticking_started_at += now - self._halted_since  # pacing restarts from here
        self._halted_since = None
        self._log(f"resumed at tick {self.tick}")
        if self._joining:
            self._send_tick(now)  # a node registered while halted: its hold tick goes now
        else:
            self._next_tick(now)

    def _check_conditions(self, envelopes: list[bytes]) -> None:
        why = self._bps.on_tick(envelopes)
        if why and self._halt_request is None:
            self._halt_request = f"{why} (in tick {self.tick})"

    def _end_debugger(self) -> None:
        self.halted = False
        for token, *_ in self._inspects.values():
            if token is not None:  # None: a poke of the scenario
                self.actions.append(
                    CtlReply(token, {"ok": False, "error": f"the run ended ({self.status})"})
                )
        self._inspects.clear()
        self._inspect_deadline = None

    def ctl_status(self) -> dict:
        return {
            "ok": True,
            "phase": self.phase,
            "status": self.status or ("running" if not self.done else ""),
            "halted": self.halted,
            "reason": self.halt_reason if self.halted else "",
            "tick": self.tick,
            "ticks_done": self.ticks_done,
            "ticks_planned": self.plan.ticks,
            "sim_time_ns": self.sim_time_ns,
            "stepping_to": self._run_until,
            "pokes": self.pokes,
            "nodes": {s.name: s.state.value for s in self.participants()},
        }

    def _not_ticking(self) -> dict | None:
        if self.phase != "ticking":
            return {"ok": False, "error": f"the run is not ticking (phase {self.phase!r})"}
        return None

    def ctl_halt(self, now: float) -> dict:
        """Halt at the next tick boundary (at once if no Tick is out)."""
        self.now = now
        if self.halted:
            return {"ok": True, "halted": True, "tick": self.tick, "note": "already halted"}
        if self.phase in PHASES[:5] and not self.done:  # still setting up: halt before Tick(0)
            self._halt_request = "halted by blacklion ctl"
            return {"ok": True, "halted": False, "tick": 0, "note": "halts before the first Tick"}
        err = self._not_ticking()
        if err:
            return err
        self._halt_request = "halted by blacklion ctl"
        if not self._tick_sent:  # between ticks (a paced wait): this is the boundary
            self._halt(now)
        return {"ok": True, "halted": self.halted, "tick": self.tick}

    def ctl_resume(self, now: float) -> dict:
        self.now = now
        if not self.halted:
            return {"ok": False, "error": "not halted"}
        if self._inspects:
            return {"ok": False, "error": "a peek or poke is still waiting for its node"}
        self._run_until = None
        self._resume(now)
        return {"ok": True, "tick": self.tick}

    def ctl_step(self, n: int, now: float) -> dict:
        """Run exactly ``n`` ticks, then halt again."""
        self.now = now
        if not self.halted:
            return {"ok": False, "error": "not halted: halt first (blacklion ctl halt)"}
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            return {"ok": False, "error": f"step needs a whole number of ticks >= 1 (got {n!r})"}
        if self._inspects:
            return {"ok": False, "error": "a peek or poke is still waiting for its node"}
        start = self.tick
        self._run_until = start + n
        self._resume(now)
        return {"ok": True, "from_tick": start, "to_tick": min(start + n, self.plan.ticks)}

    def ctl_inspect(
        self, token, node: str, op: str, variable: str, value: str, now: float
    ) -> dict | None:
        """Send Inspect to ``node``; its answer comes later as CtlReply(token, ...). Returns
        an error reply now if the request cannot be sent."""
        self.now = now
        if op not in ("list", "peek", "poke"):
            return {"ok": False, "error": f"unknown operation {op!r}"}
        if not self.halted:
            return {"ok": False, "error": "not halted: peek and poke need a halted run"}
        s = self.sessions.get(node)
        if s is None:
            known = ", ".join(sorted(self.sessions))
            return {"ok": False, "error": f"unknown node {node!r} (nodes: {known})"}
        if s.state is not State.READY:
            return {"ok": False, "error": f"node {node!r} is {s.state.value}, not ready"}
        if op != "list" and not variable:
            return {"ok": False, "error": "give a variable name"}
        self._inspect_seq += 1
        rid = self._inspect_seq
        pb_op = {
            "list": control_pb2.INSPECT_OP_LIST,
            "peek": control_pb2.INSPECT_OP_PEEK,
            "poke": control_pb2.INSPECT_OP_POKE,
        }[op]
        self._inspects[rid] = (token, node, op, variable, value)
        self._send(
            s,
            "inspect",
            control_pb2.Inspect(id=rid, op=pb_op, variable=variable, value=str(value)),
        )
        if self._inspect_deadline is None:
            self._inspect_deadline = now + self.plan.phase_timeout_s
        return None

    def _on_inspect_reply(self, s: Session, msg, now: float) -> None:
        pending = self._inspects.pop(msg.id, None)
        if not self._inspects:
            self._inspect_deadline = None
        if pending is None:
            return  # an answer nobody waits for (the requester gave up): nothing to do
        token, node, op, variable, value = pending
        v = msg.variable
        reply = {"ok": msg.ok, "node": node, "op": op}
        if msg.ok and op == "list":
            reply["variables"] = [
                {"name": x.name, "type": x.type, "value": x.value, "writable": x.writable}
                for x in msg.variables
            ]
        elif msg.ok:
            reply.update(variable=v.name or variable, type=v.type, value=v.value)
        else:
            reply["error"] = msg.error
        if op == "poke":
            self._record_poke(node, variable, value, msg)
        if token is not None:
            self.actions.append(CtlReply(token, reply))
        if self._scripted_wait and not self._inspects and not self._next_scripted_poke(now):
            self._scripted_wait = False  # the scenario's pokes are in: on with the tick
            if not self.halted:
                self._next_tick(now)

    def _record_poke(self, node: str, variable: str, value: str, msg) -> None:
        """A poke is an input to the run: record it (message ``controller.pokes``) with the
        tick it takes effect in, among that tick's records (publisher ``controller``, seq 1, 2,
        ... in the order answered; seq 0 is the tick's fault record)."""
        rec = debug_pb2.PokeRecord(
            node=node,
            variable=variable,
            value=str(value),
            ok=msg.ok,
            type=msg.variable.type,
            result=msg.variable.value if msg.ok else msg.error,
        )
        env = data_pb2.DataEnvelope(
            name=POKE_RECORD_NAME,
            publisher=POKE_RECORD_PUBLISHER,
            tick=self.tick,
            sim_time_ns=self.sim_time_ns,
            seq=self._poke_seq[1] + 1 if self._poke_seq[0] == self.tick else 1,
            type=rec.DESCRIPTOR.full_name,
            payload=rec.SerializeToString(deterministic=True),
            count=1,  # one envelope per poke
        )
        self.pokes += 1
        self.stats["pokes"] = self.pokes
        self._poke_seq = (self.tick, env.seq)
        self._batches.setdefault(self.tick, []).append(
            (POKE_RECORD_PUBLISHER, env.seq, env.SerializeToString(deterministic=True))
        )
        self._log(f"poke {node}.{variable} = {value!r}: {'ok' if msg.ok else msg.error}")

    def _scripted_pokes(self, now: float) -> bool:
        """The scenario's ``[[pokes]]`` for this boundary, one after the other (a node answers
        one Inspect at a time); True while the next Tick waits for them. Recorded like live
        pokes, in the same order, so a replay gives the same recording."""
        due = self._poke_script.pop(self.tick, None)
        if due:
            self._poke_queue.extend(due)
        return self._next_scripted_poke(now)

    def _next_scripted_poke(self, now: float) -> bool:
        while self._poke_queue:
            node, variable, value = self._poke_queue.pop(0)
            s = self.sessions.get(node)
            if s is None or s.state is not State.READY:
                why = f"node {node!r} is {'absent' if s is None else s.state.value}, not ready"
                self._record_poke(
                    node, variable, value, control_pb2.InspectReply(ok=False, error=why)
                )
                continue
            self._inspect_seq += 1
            self._inspects[self._inspect_seq] = (None, node, "poke", variable, value)
            self._send(
                s,
                "inspect",
                control_pb2.Inspect(
                    id=self._inspect_seq,
                    op=control_pb2.INSPECT_OP_POKE,
                    variable=variable,
                    value=value,
                ),
            )
            if self._inspect_deadline is None:
                self._inspect_deadline = now + self.plan.phase_timeout_s
            self._scripted_wait = True
            return True
        return False

    def _forget_inspects(self, name: str, why: str) -> None:
        """``name`` is gone (dropped) with requests pending: answer them, go on."""
        gone = [rid for rid, p in self._inspects.items() if p[1] == name]
        for rid in gone:
            token, node, op, variable, value = self._inspects.pop(rid)
            if op == "poke":
                self._record_poke(node, variable, value, control_pb2.InspectReply(error=why))
            if token is not None:
                self.actions.append(CtlReply(token, {"ok": False, "error": why}))
        if gone and not self._inspects:
            self._inspect_deadline = None
            if self._scripted_wait and not self._next_scripted_poke(self.now):
                self._scripted_wait = False
                if not self.halted:
                    self._next_tick(self.now)

    def _inspect_timeout(self, now: float) -> None:
        late = sorted({p[1] for p in self._inspects.values()})
        self._inspect_deadline = None
        for n in late:
            self._fail_node(
                self.sessions[n],
                f"gave no InspectReply within {self.plan.phase_timeout_s:g} s (hung?)",
            )
            if self.done:
                return
