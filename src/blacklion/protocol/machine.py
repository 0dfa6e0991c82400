"""The Black Lion control-link state machine: one table, used by both ends.

Theory of operation
-------------------
Each node has one control link to the controller (node DEALER -> controller ROUTER). Every
frame on it is one ``blacklion.v1.Control`` message. The link is a strict request/reply
conversation, so its state is fully determined by the last message sent on it, and both ends
can track the same state from the same table: the node checks what it receives and what it
sends; the controller does the same for each of its nodes. A message that the table does not
allow in the current state is a protocol error (``BAD_MESSAGE``), whichever end sees it.

The phases, in order (the paper's five requests plus registration and a readiness check)::

    node: Register            ->  controller: Welcome | Error
    controller: Initialize    ->  node: InitializeDone      (node connects PUB/SUB)
    controller: DesiredNamesRequest -> node: DesiredNames
    controller: MatchRequest  ->  node: MatchReply          (which wanted names I publish)
    controller: ReadyCheck    ->  node: ReadyDone           (both data paths proven live)
    controller: Tick(k)       ->  node: Tock(k)             (repeated)
    controller: Finish        ->  node: FinishDone
    controller: Inspect       ->  node: InspectReply        (halted: peek/poke, in READY)

When a node joins a run in progress, the controller sends every node in READY a new
MatchRequest (and then ReadyCheck) at a tick boundary; the joiner goes through every phase.

``Error`` may be sent by either end in any open state and closes the link. ``Heartbeat``
may be sent by either end in any open state after registration and changes nothing. This module has no
I/O: it only says whether a message is allowed and what state follows. See docs/protocol.md.
"""

from __future__ import annotations

import enum


class State(enum.Enum):
    IDLE = "idle"  # nothing sent yet
    REGISTERING = "registering"  # node sent Register
    REGISTERED = "registered"  # controller sent Welcome
    INITIALIZING = "initializing"  # controller sent Initialize
    INITIALIZED = "initialized"  # node sent InitializeDone
    NAMING = "naming"  # controller sent DesiredNamesRequest
    NAMED = "named"  # node sent DesiredNames
    MATCHING = "matching"  # controller sent MatchRequest
    MATCHED = "matched"  # node sent MatchReply
    READYING = "readying"  # controller sent ReadyCheck
    READY = "ready"  # node sent ReadyDone or Tock: waiting for the next Tick or Finish
    TICKING = "ticking"  # controller sent Tick
    INSPECTING = "inspecting"  # controller sent Inspect (halted run: peek/poke a variable)
    FINISHING = "finishing"  # controller sent Finish
    CLOSED = "closed"  # FinishDone or Error

    # members are singletons: hash by identity in C, not Enum's Python-level hash of the name
    # (the state is looked up on every control message)
    __hash__ = object.__hash__


class Role(enum.Enum):
    NODE = "node"
    CONTROLLER = "controller"

    __hash__ = object.__hash__


N, C = Role.NODE, Role.CONTROLLER

#: (state, sender, message) -> next state. The message is the ``Control.body`` oneof field name.
TRANSITIONS: dict[tuple[State, Role, str], State] = {
    (State.IDLE, N, "register"): State.REGISTERING,
    (State.REGISTERING, C, "welcome"): State.REGISTERED,
    (State.REGISTERED, C, "initialize"): State.INITIALIZING,
    (State.INITIALIZING, N, "initialize_done"): State.INITIALIZED,
    (State.INITIALIZED, C, "desired_names_request"): State.NAMING,
    (State.NAMING, N, "desired_names"): State.NAMED,
    (State.NAMED, C, "match_request"): State.MATCHING,
    (State.MATCHING, N, "match_reply"): State.MATCHED,
    (State.MATCHED, C, "ready_check"): State.READYING,
    (State.READYING, N, "ready_done"): State.READY,
    (State.READY, C, "tick"): State.TICKING,
    # A node joins at a tick boundary: everybody is matched and readied again.
    (State.READY, C, "match_request"): State.MATCHING,
    (State.TICKING, N, "tock"): State.READY,
    # A halted run: read or write a node's variable at the tick boundary (docs/debugging.md).
    (State.READY, C, "inspect"): State.INSPECTING,
    (State.INSPECTING, N, "inspect_reply"): State.READY,
    # Finish is allowed wherever the controller holds the turn (a run may end in any phase).
    **{
        (s, C, "finish"): State.FINISHING
        for s in (State.REGISTERED, State.INITIALIZED, State.NAMED, State.MATCHED, State.READY)
    },
    (State.FINISHING, N, "finish_done"): State.CLOSED,
    # Error closes the link from any open state, from either side.
    **{(s, r, "error"): State.CLOSED for s in State if s is not State.CLOSED for r in Role},
    # Heartbeat: either side, any open state after registration; the state does not change.
    **{
        (s, r, "heartbeat"): s
        for s in State
        if s not in (State.IDLE, State.REGISTERING, State.CLOSED)
        for r in Role
    },
}


class ProtocolError(Exception):
    """A message arrived (or was about to be sent) that the state table does not allow."""


def next_state(state: State, sender: Role, message: str) -> State:
    """Return the state after ``sender`` sends ``message`` in ``state``, or raise ProtocolError."""
    try:
        return TRANSITIONS[(state, sender, message)]
    except KeyError:
        raise ProtocolError(
            f"{sender.value} may not send {message!r} in state {state.value!r}"
        ) from None


def allowed(state: State, sender: Role) -> list[str]:
    """Messages ``sender`` may send in ``state`` (for error texts and docs)."""
    return sorted(m for (s, r, m) in TRANSITIONS if s is state and r is sender)


#: ``TRANSITIONS`` regrouped for the per-message lookups of ``Link``: sender -> state ->
#: message -> next state. Derived, never edited: ``TRANSITIONS`` stays the one table.
_MOVES: dict[Role, dict[State, dict[str, State]]] = {r: {s: {} for s in State} for r in Role}
for (_s, _r, _m), _n in TRANSITIONS.items():
    _MOVES[_r][_s][_m] = _n
del _s, _r, _m, _n


class Link:
    """The state of one control link, advanced by both what is sent and what is received."""

    __slots__ = ("state", "me", "_out", "_in")

    def __init__(self, me: Role):
        self.me = me
        self.state = State.IDLE
        self._out = _MOVES[me]
        self._in = _MOVES[C if me is N else N]

    @property
    def peer(self) -> Role:
        return C if self.me is N else N

    def sent(self, message: str) -> None:
        nxt = self._out[self.state].get(message)
        if nxt is None:
            nxt = next_state(self.state, self.me, message)  # raises ProtocolError
        self.state = nxt

    def received(self, message: str) -> None:
        nxt = self._in[self.state].get(message)
        if nxt is None:
            nxt = next_state(self.state, self.peer, message)  # raises ProtocolError
        self.state = nxt
