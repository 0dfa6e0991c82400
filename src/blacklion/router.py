"""The Router API: the node-specific callbacks that translate a program's internals to Black
Lion messages. Subclass ``Router`` (cycle-driven programs), ``AsyncRouter`` (event-driven
programs with their own thread) or set ``kind = "listener"``; hand it to ``blacklion.run_node``.

A minimal node::

    from blacklion import Router, run_node
    from blacklion.examples.v1.oscillator_pb2 import MassState

    class Mass(Router):
        provides = {"m1.state": MassState}
        wants = {"m2.state": MassState}

        def route_out(self, t_ns):
            return {"m1.state": MassState(position_m=self.x, velocity_m_s=self.v)}

        def route_in(self, name, msg, meta):
            self.other = msg.position_m

        def step(self, t_ns, dt_ns):
            ...

    run_node(Mass)
"""

from __future__ import annotations

import dataclasses
import logging
import numbers
import queue
import threading
from collections.abc import Iterable, Mapping

from google.protobuf.message import Message as PbMessage

_log = logging.getLogger("blacklion.router")


@dataclasses.dataclass
class NodeContext:
    """What the controller told the node at Initialize."""

    name: str
    config: dict
    dt_ns: int
    start_time_ns: int
    ticks: int
    seed: int
    run_id: str = ""
    first_tick: int = 0  # > 0 for a node that joined a run in progress (start_time_ns is its time)


class VariableError(LookupError):
    """A peek or poke that cannot be done: unknown variable, read-only, or a bad value. The
    message goes back to whoever asked (``blacklion ctl``); the run goes on."""


def variable_type(value) -> str:
    """The type name a variable reports, from its current value."""
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, numbers.Integral):
        return "int64"
    if isinstance(value, numbers.Real):
        return "float64"
    if isinstance(value, str):
        return "string"
    return type(value).__name__


def variable_text(value) -> str:
    """A value as text: exact for floats (``repr`` round-trips), true/false for bools."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    return str(value)


def parse_value(text: str, type_name: str, name: str = "?"):
    """Text -> a value of ``type_name`` (see ``variable_type``); VariableError if it is not."""
    t = text.strip()
    try:
        if type_name == "bool":
            low = t.lower()
            if low in ("true", "1", "yes", "on"):
                return True
            if low in ("false", "0", "no", "off"):
                return False
            raise ValueError(t)
        if type_name == "int64":
            return int(t, 0)
        if type_name == "float64":
            return float(t)
        if type_name == "string":
            return text
    except ValueError:
        raise VariableError(
            f"bad value type: variable {name!r} is {type_name}, {text!r} is not a {type_name}"
        ) from None
    raise VariableError(f"variable {name!r} has type {type_name}, which cannot be poked")


class Router:
    """Callbacks a Delegate calls, in this order: ``initialize`` once; ``desired_names`` and
    ``match`` once; then per tick ``route_out`` -> ``route_in`` (per message) -> ``step``;
    ``finish`` once, also when the run is aborted. (A sync node calls tick k+1's
    ``route_out`` right after tick k's ``step``: the same state, sent one hop earlier.)"""

    #: "sync" (cycle-driven), "async" (own thread; see AsyncRouter) or "listener"
    kind: str = "sync"
    #: message name -> protobuf class, for names this node receives
    wants: Mapping[str, type[PbMessage]] = {}
    #: message name -> protobuf class, for names this node can publish
    provides: Mapping[str, type[PbMessage]] = {}

    def initialize(self, ctx: NodeContext) -> None:
        """Set up from the scenario's config; ``wants``/``provides`` may be set here."""

    def desired_names(self) -> Iterable[str]:
        return self.wants.keys()

    def match(self, names: Iterable[str]) -> dict[str, type[PbMessage]]:
        """Of the names some node wants, those this node publishes (name -> class)."""
        return {n: self.provides[n] for n in names if n in self.provides}

    def route_out(self, t_ns: int) -> Mapping[str, PbMessage] | Iterable[tuple[str, PbMessage]]:
        """Messages to publish at the start of the tick at ``t_ns``. Unmatched names are skipped.
        Both Delegates serialize what this returns before they call the router again, so a
        router may refill the same message objects every tick (cheaper than new ones)."""
        return {}

    def route_in(self, name: str, msg: PbMessage, meta) -> None:
        """One received message of this tick (``meta``: publisher, tick, sim_time_ns, seq)."""

    def step(self, t_ns: int, dt_ns: int) -> None:
        """Advance the program from ``t_ns`` to ``t_ns + dt_ns``."""

    def stale(self, names: list[str], publisher: str) -> None:
        """``publisher`` failed and was dropped (its policy is "continue"): ``names`` will not
        come again. Called once, before the tick's route_in calls. Default: log it."""
        _log.warning("messages %s from %r are stale: the node was dropped", names, publisher)

    def finish(self, reason: str) -> None:
        """The run ended ("completed") or was aborted (the reason)."""

    # --- live debugger: named variables (docs/debugging.md) --------------------------------

    def variables(self) -> Mapping[str, tuple]:
        """Variables ``blacklion ctl peek/poke`` may read and write while the run is halted:
        name -> (getter, setter) (setter None: read-only). The type is that of the getter's
        value: bool, int (int64), float (float64) or str. Default: none."""
        return {}

    def _variable(self, name: str):
        vs = self.variables()
        if name not in vs:
            known = ", ".join(sorted(vs)) or "none"
            raise VariableError(f"no variable {name!r} (variables: {known})")
        get, set_ = vs[name]
        return get, set_

    def peek(self, name: str) -> tuple[str, str]:
        """(type, value as text) of a variable. Override for names made on the fly."""
        get, _ = self._variable(name)
        v = get()
        return variable_type(v), variable_text(v)

    def poke(self, name: str, text: str) -> tuple[str, str]:
        """Write a variable from text, parsed by its type; returns peek() after the write."""
        get, set_ = self._variable(name)
        if set_ is None:
            raise VariableError(f"variable {name!r} is read-only")
        set_(parse_value(text, variable_type(get()), name))
        return self.peek(name)

    def list_variables(self) -> list[tuple[str, str, str, bool]]:
        """(name, type, value, writable) of every variable, sorted by name."""
        out = []
        for n, (get, set_) in sorted(self.variables().items()):
            v = get()
            out.append((n, variable_type(v), variable_text(v), set_ is not None))
        return out


class AsyncRouter(Router):
    """For event-driven programs (a ground system): the Delegate runs on its own thread and
    exchanges with the application through thread-safe queues.

    The application is ``main()``, run on the calling thread by ``run_with(delegate)``. It calls
    ``send(name, msg)`` whenever it likes (published at the next tick), reads ``inbox``
    (``(name, msg, meta)`` tuples), and blocks on ``wait_until(t_ns)`` to act at a sim time.

    Lock-step (default): before the first publication and after each step the Delegate waits
    until the application is idle — blocked in ``wait_until`` for a later time, or returned
    from ``main`` — before it publishes or Tocks. A
    scripted application therefore sends at the same tick on every run (deterministic). Set
    ``lockstep = False`` for applications driven by a person or the wall clock.
    """

    kind = "async"
    lockstep = True
    #: seconds the Delegate waits for the application to go idle before tocking anyway
    #: (keep it below the scenario's tock_timeout)
    idle_wait_s = 5.0

    def __init__(self) -> None:
        self.outbox: queue.SimpleQueue = queue.SimpleQueue()
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.sim_time_ns = 0
        self.finished: str | None = None
        self._cv = threading.Condition()
        self._app_running = False
        self._app_error: Exception | None = None
        self._waiting_for: int | None = None
        self._until = None  # wait_until's condition, evaluated by the Delegate at each tick
        self._until_hit = False
        self._first_out_done = False

    def main(self) -> None:
        """The application. Default: nothing (the node only relays ``send``/``inbox``)."""

    def _started(self, ctx: NodeContext) -> None:
        """Called by the Delegate right after initialize()."""
        with self._cv:
            self.sim_time_ns = ctx.start_time_ns

    def run_with(self, delegate) -> int | None:
        """Run ``main()`` here and the Delegate on its own thread; returns its exit code."""
        with self._cv:
            self._app_running = True
        delegate.start()
        try:
            # main() may rely on initialize(): start it once the Delegate has called that
            while not delegate.initialized.wait(0.5):
                if not delegate.thread.is_alive():
                    return delegate.join()
            self.main()
        except Exception as exc:  # noqa: BLE001 - the Delegate reports it as a node failure
            _log.exception("application main() failed")
            self._app_error = exc
        except SystemExit:  # SIGTERM: the Delegate thread dies with the process
            if not delegate._finish_called:
                delegate._finish_called = True
                self.finish("aborted: terminated")
            raise
        finally:
            with self._cv:
                self._app_running = False
                self._cv.notify_all()
        return delegate.join()

    def start_application(self, ctx: NodeContext) -> threading.Thread:
        """``main()`` on a thread of its own, for a driver that calls the Router's callbacks
        itself in place of a Delegate (the single-process flat-sat,
        ``nodes/basilisk/reference.flatsat``). Call it after initialize(ctx); ``finish()``
        ends the application's waits, then join the thread."""
        self._started(ctx)
        with self._cv:
            self._app_running = True

        def run() -> None:
            try:
                self.main()
            except Exception as exc:  # noqa: BLE001 - the next route_out/step raises it
                _log.exception("application main() failed")
                self._app_error = exc
            finally:
                with self._cv:
                    self._app_running = False
                    self._cv.notify_all()

        thread = threading.Thread(target=run, name="application", daemon=True)
        thread.start()
        return thread

    def send(self, name: str, msg: PbMessage) -> None:
        self.outbox.put((name, msg))

    def route_out(self, t_ns: int):
        if self.lockstep and not self._first_out_done:
            # lock-step from the first tick: what main() does before its first wait (send, log)
            # goes out at tick 0 on every run, not whenever its thread happens to get there
            self._first_out_done = True
            with self._cv:
                self._cv.wait_for(self._idle, self.idle_wait_s)
        if self._app_error is not None:
            raise RuntimeError(f"the application failed: {self._app_error!r}") from self._app_error
        out = []
        while True:
            try:
                out.append(self.outbox.get_nowait())
            except queue.Empty:
                return out

    def route_in(self, name, msg, meta) -> None:
        self.inbox.put((name, msg, meta))

    def _idle(self) -> bool:
        return not self._app_running or (
            self._waiting_for is not None
            and self._waiting_for > self.sim_time_ns
            and not self._until_hit
        )

    def step(self, t_ns: int, dt_ns: int) -> None:
        with self._cv:
            self.sim_time_ns = t_ns + dt_ns
            w = self._waiting_for
            if w is not None and w > self.sim_time_ns and not self._until_hit:
                if self._until is not None:
                    try:
                        self._until_hit = bool(self._until())
                    except Exception:  # noqa: BLE001 - the application evaluates it again
                        self._until_hit = True
                if not self._until_hit:
                    w = None  # its wait goes on: no wake-up (a thread hand-over per tick)
            if w is not None or self._waiting_for is None:
                self._cv.notify_all()
            if self.lockstep and not self._cv.wait_for(self._idle, self.idle_wait_s):
                _log.warning(
                    "application not idle %.1f s after t=%d ns; tocking anyway (lock-step lost)",
                    self.idle_wait_s,
                    self.sim_time_ns,
                )
        if self._app_error is not None:
            raise RuntimeError(f"the application failed: {self._app_error!r}") from self._app_error

    def finish(self, reason: str) -> None:
        with self._cv:
            self.finished = reason
            self._cv.notify_all()

    def wait_until(self, t_ns: int, timeout: float | None = None, until=None) -> bool:
        """Block until sim time reaches ``t_ns``; False if the run finished first or timed out.

        ``until``: a condition the Delegate evaluates at each tick boundary before ``t_ns``
        (on its thread, after the tick's messages); the wait ends at the first tick where it
        holds (True is returned). A polling loop "check, wait one tick" thus becomes one wait,
        without a hand-over to this thread and back every tick — and it ends at the same tick.
        One application thread waits at a time."""
        with self._cv:
            self._waiting_for, self._until, self._until_hit = t_ns, until, False
            self._cv.notify_all()
            try:
                ok = self._cv.wait_for(
                    lambda: (
                        self.sim_time_ns >= t_ns or self._until_hit or self.finished is not None
                    ),
                    timeout,
                )
                hit = self._until_hit
            finally:
                self._waiting_for, self._until, self._until_hit = None, None, False
            return bool(ok) and (self.sim_time_ns >= t_ns or hit)
