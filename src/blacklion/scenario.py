"""Scenario files (TOML): what to run, validated on load.

Every error names the file and the field, e.g.
``scenarios/x.toml: nodes[1].kind: must be one of sync, async, listener (got 'sycn')``.
The full reference is docs/scenario.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from decimal import Decimal
from pathlib import Path
from typing import TYPE_CHECKING, Any

from blacklion.fields import ScenarioError, is_loopback, seconds_to_ns
from blacklion.protocol.feed import FEEDS
from blacklion.protocol.wire import check_name
from blacklion.transports import TRANSPORTS

if TYPE_CHECKING:  # (imported when a scenario is validated: pydantic takes ~0.2 s to load)
    from blacklion import scenario_models as models

KINDS = ("sync", "async", "listener")
#: sim time is a signed 64-bit count of ns (Tick.sim_time_ns): every time of a run must fit
MAX_SIM_NS, MIN_SIM_NS = 2**63 - 1, -(2**63)
#: the largest timeout, in s: the nodes' idle timeouts derived from them (2 x the longest, in
#: ms) must fit their uint32 protobuf fields
MAX_TIMEOUT_S = 1e6
#: the Delegate a Python node runs on (its `engine`; cpp_engine.py for "cpp"; "auto", the
#: default: "cpp" when it is built, else "python", cpp_engine.choose)
ENGINES = ("python", "cpp", "auto")


@dataclasses.dataclass
class NodeSpec:
    name: str
    kind: str | None = "sync"  # None for a router node that did not say: Router.kind decides
    router: str | None = None  # "module:Class" run through `blacklion node`
    type: str | None = None  # a registered node type (blacklion.nodes.REGISTRY)
    command: list[str] | None = None  # any program; gets BLACKLION_CONTROLLER/BLACKLION_NODE_NAME
    external: bool = False  # started by hand or on another machine
    required: bool = True
    config: dict = dataclasses.field(default_factory=dict)
    env: dict[str, str] = dataclasses.field(default_factory=dict)
    cwd: str | None = None
    on_failure: str = "abort"  # or "continue": the run goes on without it
    tock_timeout_s: float | None = (
        None  # this node's Tock timeout (default: controller.tock_timeout)
    )
    restart: int = 0  # with on_failure = "continue": relaunch up to this many times; it rejoins
    host: str | None = None  # run it on this SSH destination ("user@machine") instead of here
    ssh_options: list[str] = dataclasses.field(
        default_factory=list
    )  # e.g. ["-i", "key", "-p", "2222"]
    remote_python: str | None = None  # the interpreter there (default: this one's path)
    inject_delay_ms: float = 0.0
    inject_subscribe_delay_ms: float = 0.0
    # the Delegate under a Python Router: "python", "cpp" or "auto"; None: $BLACKLION_ENGINE,
    # else auto (the C++ one where built: cpp_engine.choose)
    engine: str | None = None
    cpus: list[int] | str | None = None  # CPUs [0, 1] or a CPU group "a" (affinity.py)
    # a fixed token for this node (blacklion token FILE), resolved against the scenario's
    # directory; default: a fresh one for every run (docs/security.md)
    token_file: str | None = None

    @property
    def launched(self) -> bool:
        return not self.external


@dataclasses.dataclass
class ControllerSpec:
    transport: str = "tcp"
    host: str = "127.0.0.1"
    port: int = 5570
    tock_timeout_s: float = 5.0
    register_timeout_s: float = 30.0
    phase_timeout_s: float = 30.0
    finish_timeout_s: float = 5.0
    # a connection must finish its ZeroMQ handshake, and a control link register, within this
    handshake_timeout_s: float = 10.0
    max_frame_bytes: int = 64 << 20
    max_control_rate: float = 20000.0  # control messages per second per connection
    max_data_rate: float = 200000.0  # data frames per second per CURVE key
    advertise: str | None = None  # host nodes should use for the data endpoints (default: host)
    allow_insecure: bool = False  # bind a non-loopback address without CURVE
    spin_us: float = 0.0  # waiters poll this long before sleeping (docs/transports.md)
    listener_feed: str = "latest"  # "latest": newest per name, every 20 ms; "all" (feed.py)
    # wall s per tick-engine slice at maximum pace (controller/loop.py): each hand-over to the
    # loop idles the nodes ~0.5-1 ms, ~6 % of the ticking at 10 ms (docs/transports.md)
    engine_slice_s: float = 0.05
    transport_auto: bool = False  # transport unset and chosen here (unix: the run is local)
    cpus: list[int] | str | None = None  # the controller's CPUs or CPU group (affinity.py)


@dataclasses.dataclass
class SecuritySpec:
    curve: bool = False
    server_key: str | None = None  # the controller's .key_secret (default: made for the run)
    allowed: list[str] = dataclasses.field(default_factory=list)  # public key files or Z85 keys
    bound: dict[str, str] = dataclasses.field(default_factory=dict)  # node name -> its only key
    # CURVE keys that may use the ctl channel (blacklion ctl): name -> public key file or Z85
    operators: dict[str, str] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class Scenario:
    name: str
    dt_ns: int
    ticks: int
    nodes: list[NodeSpec]
    pace: float | None = None
    seed: int = 0
    start_time_ns: int = 0
    controller: ControllerSpec = dataclasses.field(default_factory=ControllerSpec)
    record_names: list[str] = dataclasses.field(default_factory=list)
    security: SecuritySpec = dataclasses.field(default_factory=SecuritySpec)
    report: dict | None = None  # [report]: write the run's report at the end (blacklion.report)
    breakpoints: list = dataclasses.field(default_factory=list)  # [[breakpoints]] (debugging.md)
    pokes: list = dataclasses.field(default_factory=list)  # [[pokes]]: (tick, node, var, value)
    faults: list[dict] = dataclasses.field(default_factory=list)  # [[faults]] (docs/faults.md)
    checks: list = dataclasses.field(default_factory=list)  # [[checks]]: checks.CheckSpec
    source: str = "<scenario>"
    base_dir: Path = dataclasses.field(default_factory=Path.cwd)
    variant: str | None = None  # the [variants.<name>] applied (blacklion run --variant)
    batch: dict | None = None  # [batch]: runs and dispersions (blacklion.batch, docs/batch.md)
    compare: Any = None  # [compare]: a golden run (blacklion.diff.golden, docs/regression.md)

    @property
    def duration_ns(self) -> int:
        return self.dt_ns * self.ticks

    def node(self, name: str) -> NodeSpec:
        return next(n for n in self.nodes if n.name == name)


def _seconds(ns: int) -> str:
    """``ns`` as exact seconds for a message (9223372036.854775807), or rounded if huge."""
    if abs(ns) >= 10**30:
        return f"{Decimal(ns).scaleb(-9):.4E}"
    text = f"{Decimal(ns).scaleb(-9):f}"
    return text.rstrip("0").rstrip(".") if "." in text else text


def sim_time(source: str, field: str, ns: int, what: str) -> int:
    """``ns`` if it is a sim time a run can have (a signed 64-bit ns count), else a
    ScenarioError: past the limit it would wrap negative in the recording."""
    if ns > MAX_SIM_NS:
        limit = f"2**63 - 1 ns = {_seconds(MAX_SIM_NS)} s"
        raise ScenarioError(source, field, f"{what} is past the largest sim time ({limit})")
    if ns < MIN_SIM_NS:
        limit = f"-2**63 ns = {_seconds(MIN_SIM_NS)} s"
        raise ScenarioError(source, field, f"{what} is before the smallest sim time ({limit})")
    return ns


def run_ticks(s: Scenario, duration, source: str = "--duration") -> int:
    """The ticks of ``duration`` seconds of ``s`` (``--duration``): a positive whole number of
    dt whose end, after ``start_time``, is a sim time."""
    ns = seconds_to_ns(duration, source, "")
    if ns <= 0 or ns % s.dt_ns:
        raise ScenarioError(source, "", f"{duration} s is not a positive whole number of dt")
    _end(source, "", s.start_time_ns, ns)
    return ns // s.dt_ns


def _end(source: str, field: str, start_ns: int, duration_ns: int) -> None:
    end = start_ns + duration_ns
    sim_time(source, field, end, f"the run's end (start_time + duration = {_seconds(end)} s)")


def port(source: str, field: str, v: int) -> int:
    """A TCP port (0: any free one)."""
    if not 0 <= v <= 65535:
        raise ScenarioError(source, field, f"must be 0..65535 (got {v})")
    return v


def wall_per_tick(source: str, field: str, dt_ns: int, pace: float | None) -> None:
    """A paced tick's wall time (dt / pace) goes into the nodes' idle timeouts too."""
    if pace is not None and dt_ns / 1e9 / pace > MAX_TIMEOUT_S:
        raise ScenarioError(
            source,
            field,
            f"dt / pace is {dt_ns / 1e9 / pace:g} s of wall time per tick: at most "
            f"{_num(MAX_TIMEOUT_S)} s",
        )


def parse_pace(value: Any, source: str = "--pace", field: str = "pace") -> float | None:
    if value in ("max", None):
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(
            source, field, f"must be 'max' or a positive real-time factor (got {value!r})"
        ) from None
    if not v > 0 or v != v or v == float("inf"):
        raise ScenarioError(
            source, field, f"must be 'max' or a positive real-time factor (got {value!r})"
        )
    return v


def _cpus(source: str, field: str, v: Any) -> list[int] | str | None:
    """``cpus``: a list of CPU numbers (as ``taskset -c``) or a CPU group's name."""
    if v is None:
        return None
    if isinstance(v, str):
        if not v.strip():
            raise ScenarioError(source, field, "a CPU group's name must not be empty")
        return v
    if (
        not v
        or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in v)
        or len(set(v)) != len(v)
    ):
        raise ScenarioError(
            source,
            field,
            f"must be CPU numbers like [0, 1] (distinct, >= 0) or a CPU group's name (got {v!r})",
        )
    return sorted(v)


def _resolve(base_dir: Path | None, path: str) -> Path:
    """A path of the scenario, relative to the scenario file's directory."""
    p = Path(path)
    return p if p.is_absolute() else (base_dir or Path.cwd()) / p


def _positive(source, field, v, high=math.inf, unit=""):
    """``v`` (None: unset) if it is a finite number > 0 and at most ``high``."""
    return _within(source, field, v, 0, high, above=True, unit=unit)


def _within(source, field, v, low, high=math.inf, *, above=False, unit=""):
    """``v`` (None: unset) if it is a finite number from ``low`` (more than ``low`` if
    ``above``) to ``high``, else a ScenarioError naming the field: NaN, infinities and
    numbers past what the run can take are refused when the scenario loads, not in the run."""
    if v is None:
        return v
    finite = not isinstance(v, float) or math.isfinite(v)  # (an int may be past any float)
    ok = finite and (v > low if above else v >= low) and v <= high
    if not ok:
        got = f"{Decimal(v):.4E}" if isinstance(v, int) and abs(v) >= 10**30 else repr(v)
        raise ScenarioError(source, field, f"must be {_range(low, high, above, unit)} (got {got})")
    return v


def _range(low, high, above: bool, unit: str) -> str:
    lo, hi = _num(low), _num(high)
    if high == math.inf:
        return f"{'>' if above else '>='} {lo}{unit}"
    if above:
        return f"more than {lo} and at most {hi}{unit}"
    return f"{lo}..{hi}{unit}"


def _num(x) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def from_dict(data: dict, source: str = "<scenario>", base_dir: Path | None = None) -> Scenario:
    """A scenario file's tables (``data``, parsed TOML without [batch] and [variants]) checked:
    keys and types by the models (scenario_models.py), then the values table by table."""
    from blacklion import scenario_models

    for a, b in (("dt", "dt_ns"), ("duration", "ticks")):  # (before their types, as ever)
        if isinstance(data, dict) and a in data and b in data:
            raise ScenarioError(source, a, f"give {a} or {b}, not both")
    m = scenario_models.validate(data, source)
    dt_ns, ticks = _timing(m, source)
    pace = parse_pace(m.pace, source)
    wall_per_tick(source, "pace", dt_ns, pace)
    if m.seed < 0:
        raise ScenarioError(source, "seed", "must be >= 0")
    start_ns = sim_time(
        source, "start_time", seconds_to_ns(m.start_time, source, "start_time"), f"{m.start_time} s"
    )
    # too long a run names its length; a start too late for it, the start
    length = "ticks" if m.ticks is not None else "duration"
    _end(source, length if ticks * dt_ns > MAX_SIM_NS else "start_time", start_ns, ticks * dt_ns)
    ctl = _controller(m.controller, source)
    sec = _security(m.security, source, base_dir or Path.cwd())
    _exposure(ctl, sec, source)
    record_names = _recording(m.recording, source)
    report = compare = None
    if m.report is not None:
        from blacklion.report.config import validate as validate_report

        report = validate_report(m.report, source, "report")
    if m.compare is not None:
        from blacklion.diff.golden import parse as parse_compare

        compare = parse_compare(m.compare, source, base_dir)
    faults = _faults(m.faults, source)
    checks = _checks(m.checks, source, base_dir)
    breakpoints = _breakpoints(m.breakpoints, source)
    if not m.nodes:
        raise ScenarioError(source, "nodes", "needs at least one node")
    seen: dict[str, int] = {}
    nodes = [_node(n, i, seen, ctl, source, base_dir) for i, n in enumerate(m.nodes)]
    ctl_keys = m.controller.model_fields_set  # an unset transport is chosen here
    if "transport" not in ctl_keys and _all_local(ctl_keys, sec, nodes):
        ctl.transport, ctl.transport_auto = "unix", True
    return Scenario(
        name=m.name if m.name is not None else (Path(source).stem or "scenario"),
        dt_ns=dt_ns,
        ticks=ticks,
        nodes=nodes,
        pace=pace,
        seed=m.seed,
        start_time_ns=start_ns,
        controller=ctl,
        record_names=record_names,
        security=sec,
        report=report,
        breakpoints=breakpoints,
        pokes=_pokes(m.pokes, source, dt_ns, [n.name for n in nodes]),
        faults=faults,
        checks=checks,
        source=source,
        base_dir=base_dir or Path.cwd(),
        compare=compare,
    )


def _timing(m: models.Top, source: str) -> tuple[int, int]:
    """``dt`` or ``dt_ns``, and ``duration`` or ``ticks``: the tick in ns and the tick count."""
    if m.dt_ns is None and m.dt is None:
        raise ScenarioError(source, "dt", "is required")
    dt_ns = m.dt_ns if m.dt_ns is not None else seconds_to_ns(m.dt, source, "dt")
    if dt_ns <= 0:
        raise ScenarioError(source, "dt", f"must be > 0 (got {dt_ns} ns)")
    sim_time(source, "dt", dt_ns, f"{m.dt_ns} ns" if m.dt_ns is not None else f"{m.dt} s")
    if m.ticks is not None:
        ticks = m.ticks
    else:
        if m.duration is None:
            raise ScenarioError(source, "duration", "is required")
        dur_ns = seconds_to_ns(m.duration, source, "duration")
        if dur_ns % dt_ns:
            raise ScenarioError(
                source, "duration", f"{dur_ns} ns is not a whole number of dt ({dt_ns} ns)"
            )
        ticks = dur_ns // dt_ns
    if ticks <= 0:
        raise ScenarioError(
            source, "ticks" if m.ticks is not None else "duration", "must be at least one tick"
        )
    return dt_ns, ticks


def _one_of(source: str, field: str, value: Any, allowed, how: str = "") -> None:
    if value not in allowed:
        shown = how or ", ".join(map(repr, allowed))
        raise ScenarioError(source, field, f"must be one of {shown} (got {value!r})")


def _controller(c: models.Controller, source: str) -> ControllerSpec:
    """``[controller]``: the values of its keys (the models checked their types)."""
    f = "controller."
    _one_of(source, f + "transport", c.transport, TRANSPORTS, ", ".join(TRANSPORTS))
    ctl = ControllerSpec(transport=c.transport, host=c.host, port=port(source, f + "port", c.port))
    for key in ("tock", "register", "phase", "finish", "handshake"):
        v = _positive(
            source, f"{f}{key}_timeout", getattr(c, f"{key}_timeout"), MAX_TIMEOUT_S, " s"
        )
        setattr(ctl, f"{key}_timeout_s", float(v))
    # ZMQ_MAXMSGSIZE is an int64
    ctl.max_frame_bytes = _positive(source, f + "max_frame_bytes", c.max_frame_bytes, 2**63 - 1)
    ctl.max_control_rate = float(_positive(source, f + "max_control_rate", c.max_control_rate))
    ctl.max_data_rate = float(_positive(source, f + "max_data_rate", c.max_data_rate))
    ctl.advertise, ctl.allow_insecure = c.advertise, c.allow_insecure
    ctl.spin_us = float(_within(source, f + "spin_us", c.spin_us, 0, 1e6, unit=" µs"))
    ctl.cpus = _cpus(source, f + "cpus", c.cpus)
    sl = _within(source, f + "engine_slice", c.engine_slice, 0, 1, above=True, unit=" s")
    ctl.engine_slice_s = float(sl)
    _one_of(source, f + "listener_feed", c.listener_feed, FEEDS)
    ctl.listener_feed = c.listener_feed
    return ctl


def _security(s: models.Security, source: str, base: Path) -> SecuritySpec:
    """``[security]``: every key named must be readable now."""
    from blacklion import security

    sec = SecuritySpec(curve=s.curve, server_key=s.server_key)
    allowed = _key_list(s.allowed, "allowed", source, base)
    if isinstance(allowed, dict):  # node name -> key: that key may only be that node
        sec.bound = allowed
    else:
        sec.allowed = allowed
    ops = _key_list(s.operators, "operators", source, base)
    if not isinstance(ops, dict):  # a list: each operator by its key file's name
        ops = {Path(k).stem if len(k) != 40 else f"key{i}": k for i, k in enumerate(ops)}
    sec.operators = ops
    if sec.server_key:
        try:
            security.key_pair(sec.server_key, base)
        except security.KeyError_ as exc:
            raise ScenarioError(source, "security.server_key", str(exc)) from None
    return sec


def _exposure(ctl: ControllerSpec, sec: SecuritySpec, source: str) -> None:
    """The controller's address against [security]: no open port without CURVE."""
    if ctl.transport == "tcp" and not is_loopback(ctl.host) and not sec.curve:
        if not ctl.allow_insecure:
            raise ScenarioError(
                source,
                "controller.host",
                f"{ctl.host!r} is reachable from other machines: enable [security] curve = "
                "true, or set controller.allow_insecure = true (anyone on the network can then "
                "join the run)",
            )
    if ctl.transport == "unix" and sec.curve:
        raise ScenarioError(
            source,
            "controller.transport",
            "the unix control link has no CURVE: use tcp or ipc with [security] curve = true",
        )
    if ctl.host in ("0.0.0.0", "*", "::") and not ctl.advertise:
        raise ScenarioError(
            source,
            "controller.advertise",
            f"binding {ctl.host!r}: say which address nodes should use",
        )


def _recording(r: models.Recording, source: str) -> list[str]:
    for i, name in enumerate(r.names):
        try:
            check_name(name, "message name")
        except ValueError as exc:
            raise ScenarioError(source, f"recording.names[{i}]", str(exc)) from None
    return r.names


def _node(
    m: models.Node, i: int, seen: dict, ctl: ControllerSpec, source: str, base_dir: Path | None
) -> NodeSpec:
    """One ``[[nodes]]`` table (``seen``: the names so far, for duplicates)."""
    from blacklion.nodes import REGISTRY

    def f(key: str) -> str:
        return f"nodes[{i}].{key}"

    def bad(key: str, message: str) -> ScenarioError:
        return ScenarioError(source, f(key) if key else f"nodes[{i}]", message)

    try:
        check_name(m.name, "node name")
    except ValueError as exc:
        raise bad("name", str(exc)) from None
    if m.name in seen:
        raise bad("name", f"duplicate node name {m.name!r} (also nodes[{seen[m.name]}])")
    seen[m.name] = i
    command = m.command.split() if isinstance(m.command, str) else m.command
    given = [k for k, v in (("router", m.router), ("type", m.type), ("command", command)) if v]
    given += ["external"] if m.external else []
    if len(given) != 1:
        raise bad(
            "",
            f"give exactly one of router, type, command or external = true (got {given or 'none'})",
        )
    if m.router and ":" not in m.router:
        raise bad("router", f"must be 'module:Class' (got {m.router!r})")
    kind = m.kind
    if m.type:
        if m.type not in REGISTRY:
            known = ", ".join(sorted(REGISTRY))
            raise bad("type", f"unknown node type {m.type!r} (known: {known})")
        kind = kind if "kind" in m.model_fields_set else REGISTRY[m.type].kind
    elif not m.router and "kind" not in m.model_fields_set:
        kind = "sync"  # (a router node that did not say stays None: its Router.kind decides)
    if kind is not None:
        _one_of(source, f("kind"), kind, KINDS, ", ".join(KINDS))
    if m.on_failure not in ("abort", "continue"):
        raise bad("on_failure", f"must be 'abort' or 'continue' (got {m.on_failure!r})")
    n = NodeSpec(name=m.name, kind=kind, router=m.router, type=m.type, command=command)
    n.external, n.required, n.on_failure = m.external, m.required, m.on_failure
    _process(n, m, i, ctl, source, base_dir)
    return n


def _process(
    n: NodeSpec, m: models.Node, i: int, ctl: ControllerSpec, source: str, base_dir: Path | None
) -> None:
    """A node's process: where and how it runs, restarts, its config, environment, CPUs."""
    from blacklion.nodes import REGISTRY

    def f(key: str) -> str:
        return f"nodes[{i}].{key}"

    def bad(key: str, message: str) -> ScenarioError:
        return ScenarioError(source, f(key), message)

    if m.tock_timeout is not None:
        tt = _positive(source, f("tock_timeout"), m.tock_timeout, MAX_TIMEOUT_S, " s")
        n.tock_timeout_s = float(tt)
    n.host, n.ssh_options, n.remote_python = m.host, m.ssh_options, m.remote_python
    _where(n, ctl, bad)
    n.token_file = m.token_file
    if n.token_file:
        from blacklion import security

        try:
            security.read_token(_resolve(base_dir, n.token_file))
        except security.KeyError_ as exc:
            raise bad("token_file", str(exc)) from None
    n.restart = m.restart
    if n.restart < 0 or (n.restart and n.on_failure != "continue"):
        raise bad("restart", 'needs on_failure = "continue" and a count >= 0')
    if n.restart and n.external:
        raise bad("restart", "the runner cannot restart an external node")
    n.config = REGISTRY[n.type].validate(m.config, source, f("config")) if n.type else m.config
    try:
        json.dumps(n.config)
    except (TypeError, ValueError) as exc:
        raise bad("config", f"must hold only JSON values ({exc})") from None
    for k, v in m.env.items():
        if not isinstance(v, str):
            raise bad(f"env.{k}", f"must be a string (got {v!r})")
    n.env, n.cwd, n.engine = m.env, m.cwd, m.engine
    if n.engine is not None:
        _one_of(source, f("engine"), n.engine, ENGINES)
        if n.external:
            raise bad(
                "engine",
                "an external node is started by hand: give it `blacklion node --engine cpp`",
            )
    n.cpus = _cpus(source, f("cpus"), m.cpus)
    if n.cpus is not None and (n.external or n.host):
        raise bad(
            "cpus",
            "is for nodes the runner starts on this machine: pin an external or remote "
            "node where it starts (taskset -c)",
        )
    for key in ("inject_delay_ms", "inject_subscribe_delay_ms"):
        setattr(n, key, float(_within(source, f(key), getattr(m, key), 0)))


def _where(n: NodeSpec, ctl: ControllerSpec, bad) -> None:
    """A node's ``host`` (over SSH) against the transport and how it is started."""
    if (n.ssh_options or n.remote_python) and not n.host:
        raise bad("host", "ssh_options/remote_python need a host")
    if n.host and ctl.transport in ("ipc", "unix"):
        raise bad("host", f"transport {ctl.transport} reaches nodes on this machine only: use tcp")
    if n.host and n.external:
        raise bad("host", "an external node is started by hand, not over SSH")


def _key_list(raw: list | dict, key: str, source: str, base: Path) -> list[str] | dict[str, str]:
    """``[security] allowed`` / ``operators``: a list of public keys (files or Z85), or a table
    name -> key; every key must be readable now."""
    from blacklion import security

    if isinstance(raw, dict):
        items = [(f"security.{key}.{n}", k) for n, k in raw.items()]
    else:
        items = [(f"security.{key}[{i}]", k) for i, k in enumerate(raw)]
    for field, k in items:
        if not isinstance(k, str):
            raise ScenarioError(source, field, f"must be a key file or Z85 key (got {k!r})")
        try:
            security.public_key(k, base)
        except security.KeyError_ as exc:
            raise ScenarioError(source, field, str(exc)) from None
    return raw


def _all_local(ctl_keys: set, sec: SecuritySpec, nodes: list) -> bool:
    """An unset ``controller.transport`` is ``unix`` (the fastest here, docs/transports.md)
    when the run is on this machine alone: every node started by the runner without ``host``,
    no CURVE, and no controller address (host, port, advertise) the scenario chose. Anything
    else keeps ``tcp``, which reaches other machines and nodes started by hand."""
    return (
        not sec.curve
        and not ctl_keys & {"host", "port", "advertise"}
        and all(not n.host and not n.external for n in nodes)
    )


def _faults(raw: list, source: str) -> list[dict]:
    """``[[faults]]``: checked by blacklion.protocol.faults (the same rules as a live add)."""
    from blacklion.protocol.faults import FaultSpecError, parse_spec

    for i, spec in enumerate(raw):
        try:
            parse_spec(spec)
        except FaultSpecError as exc:
            raise ScenarioError(
                source, f"faults[{i}]" + (f".{exc.field}" if exc.field else ""), exc.message
            ) from None
    return [dict(s) for s in raw]


def _checks(raw: list, source: str, base_dir: Path | None) -> list:
    """``[[checks]]``: parsed by blacklion.checks."""
    from blacklion.checks import CheckSpecError, parse_check

    out, names = [], set()
    for i, spec in enumerate(raw):
        try:
            c = parse_check(spec, base_dir)
        except CheckSpecError as exc:
            raise ScenarioError(
                source, f"checks[{i}]" + (f".{exc.field}" if exc.field else ""), exc.message
            ) from None
        if c.name in names:
            raise ScenarioError(source, f"checks[{i}].name", f"duplicate check name {c.name!r}")
        names.add(c.name)
        out.append(c)
    return out


def load(path, variant: str | None = None) -> Scenario:
    """Read and validate a scenario file; ``variant`` applies one of its ``[variants.<name>]``
    (every variant is validated either way, so a broken one is found before anybody runs it)."""
    return from_file(read(path), path, variant)


def read(path) -> dict:
    """A scenario file's TOML as a table, or a ScenarioError naming the file (and the line,
    for invalid TOML: tomllib's message gives it)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(str(path), "", f"cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:  # TOML is UTF-8
        raise ScenarioError(
            str(path),
            "",
            f"not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start})",
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), "", f"invalid TOML: {exc}") from None


def from_file(data: dict, path, variant: str | None = None) -> Scenario:
    """``load`` of a file already read (``read``): ``data`` is left as it is."""
    path, data = Path(path), dict(data)
    source, base = str(path), path.resolve().parent
    variants = data.pop("variants", {})
    raw_batch = data.pop("batch", None)  # [batch]: for blacklion batch; checked below
    if not isinstance(variants, dict) or not all(isinstance(v, dict) for v in variants.values()):
        raise ScenarioError(source, "variants", "must be tables: [variants.<name>]")
    if variant is not None and variant not in variants:
        known = ", ".join(sorted(variants)) or "none"
        raise ScenarioError(source, "variants", f"no variant {variant!r} (known: {known})")
    chosen = None
    for name, patch in variants.items():
        try:
            s = from_dict(apply_variant(data, name, patch, source), source, base)
        except ScenarioError as exc:
            if exc.field.startswith("variants."):
                raise
            where = f"variants.{name}" + (f" -> {exc.field}" if exc.field else "")
            raise ScenarioError(source, where, exc.message) from None
        s.variant = name
        if name == variant:
            chosen = s
    chosen = chosen if chosen is not None else from_dict(data, source, base)
    if raw_batch is not None:
        from blacklion.batch_spec import validate as validate_batch

        chosen.batch = validate_batch(raw_batch, source, data)
    return chosen


_HOW_STARTED = {"router", "type", "command", "external"}  # a node gives exactly one


def apply_variant(data: dict, name: str, patch: dict, source: str) -> dict:
    """The scenario table with ``[variants.<name>]`` laid over it. Top-level values are replaced
    and top-level tables ([controller], [recording], ...) merged key by key; under ``nodes.<node>``
    the keys given replace that node's, and ``config`` is merged key by key — unless the variant
    starts the node another way (router, type, command, external: that replaces the old one,
    and its ``config`` the old config as a whole, since a new kind of node has new keys)."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    out["nodes"] = [dict(n) for n in data.get("nodes", [])]
    out["name"] = f"{data.get('name', Path(source).stem)}_{name}"
    for key, value in patch.items():
        field = f"variants.{name}.{key}"
        if key == "description":
            if not isinstance(value, str):
                raise ScenarioError(source, field, "must be a string")
        elif key == "nodes":
            if not isinstance(value, dict):
                raise ScenarioError(source, field, "must be a table of node names")
            for node, keys in value.items():
                target = next((n for n in out["nodes"] if n.get("name") == node), None)
                if target is None or not isinstance(keys, dict):
                    raise ScenarioError(
                        source, f"{field}.{node}", "no such node in the scenario's [[nodes]]"
                    )
                keys = dict(keys)
                if _HOW_STARTED & set(keys):  # another way to start it: drop the old one
                    for k in _HOW_STARTED:
                        target.pop(k, None)
                elif isinstance(keys.get("config"), dict) and isinstance(
                    target.get("config"), dict
                ):
                    keys["config"] = {**target["config"], **keys["config"]}
                target.update(keys)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key].update(value)
        else:
            out[key] = value
    return out


def _breakpoints(items: list[models.Breakpoint], source: str) -> list:
    """``[[breakpoints]]``: ``at`` (sim seconds), or ``message`` + ``field`` + ``op`` + ``value``
    (docs/debugging.md)."""
    from blacklion.protocol.breakpoints import FIELD_RE, OPS, Breakpoint

    out = []
    for i, b in enumerate(items):
        f = f"breakpoints[{i}]"
        if (b.at is None) == (b.message is None):
            raise ScenarioError(
                source, f, "give either at (a sim time) or message + field + op + value"
            )
        if b.at is not None:
            ns = seconds_to_ns(b.at, source, f + ".at")
            if ns < 0:
                raise ScenarioError(source, f + ".at", f"must be >= 0 (got {b.at!r})")
            sim_time(source, f + ".at", ns, f"{b.at} s")
            out.append(Breakpoint(at_ns=ns))
            continue
        assert b.message is not None  # (at is None)
        try:
            check_name(b.message, "message name")
        except ValueError as exc:
            raise ScenarioError(source, f + ".message", str(exc)) from None
        for key in ("field", "op", "value"):
            if getattr(b, key) is None:
                raise ScenarioError(source, f"{f}.{key}", "is required with message")
        assert b.field is not None and b.op is not None
        if not FIELD_RE.fullmatch(b.field):
            raise ScenarioError(
                source, f + ".field", f"must be a field path like a.b or v[2] (got {b.field!r})"
            )
        if b.op not in OPS:
            raise ScenarioError(source, f + ".op", f"must be one of {' '.join(OPS)} (got {b.op!r})")
        if isinstance(b.value, str) and b.op not in ("==", "!="):
            raise ScenarioError(
                source, f + ".value", f"a string compares only with == or != (op {b.op!r})"
            )
        out.append(Breakpoint(message=b.message, field=b.field, op=b.op, value=b.value))
    return out


def _pokes(items: list[models.Poke], source: str, dt_ns: int, node_names: list[str]) -> list:
    """``[[pokes]]``: ``at`` (sim seconds) or ``tick``, ``node``, ``variable``, ``value``; the
    controller pokes at that tick boundary before the Tick (docs/debugging.md)."""
    out = []
    for i, p in enumerate(items):
        f = f"pokes[{i}]"
        if (p.at is None) == (p.tick is None):
            raise ScenarioError(source, f, "give at (sim seconds) or tick")
        tick = p.tick if p.tick is not None else 0
        if p.at is not None:
            ns = seconds_to_ns(p.at, source, f + ".at")  # from the run's start (tick 0)
            if ns < 0:
                raise ScenarioError(source, f + ".at", f"must be >= 0 (got {p.at!r})")
            tick = -(-sim_time(source, f + ".at", ns, f"{p.at} s") // dt_ns)
        if not 0 <= tick <= MAX_SIM_NS:  # (a tick number is a uint64 on the wire)
            raise ScenarioError(source, f + ".tick", f"must be 0..2**63 - 1 (got {tick})")
        if p.node not in node_names:
            raise ScenarioError(
                source, f + ".node", f"no node {p.node!r} (nodes: {', '.join(node_names)})"
            )
        if isinstance(p.value, bool):
            text = "true" if p.value else "false"
        elif isinstance(p.value, float):
            text = repr(p.value)
        else:
            text = str(p.value)
        out.append((tick, p.node, p.variable, text))
    return sorted(out, key=lambda p: p[0])  # stable: file order within a tick
