"""The scenario file's tables as typed models (pydantic v2), declared once.

Each table of a scenario file (the top level, ``[controller]``, ``[security]``,
``[recording]``, every ``[[nodes]]``, ``[[breakpoints]]`` and ``[[pokes]]``) is a model here:
its keys, their types and defaults, and a line of documentation each. From these:

- ``validate(data, source)`` checks keys and types (unknown keys, missing required keys, a
  value of the wrong type), raising ``ScenarioError`` with the file and the field's path
  (``nodes[1].kind``) and the words the hand-written loader used (``must be int (got 'x')``,
  ``unknown key (did you mean 'kind'?)``); ``scenario.from_dict`` then checks the values
  (ranges, names, rules between keys) table by table on the typed result;
- ``scenario_schema`` builds the JSON Schema of ``blacklion scenario schema`` from the same
  fields (``tables()``).

The types are the hand-written loader's: strict (``true`` is not an int, ``1`` is not a
string); ``int | float`` where it took either (an int stays an int). A list or table whose
elements the loader checks itself, with its own words (``cpus``, ``env``, ``recording.names``),
is a plain ``list`` / ``dict`` here, its element type given as ``items`` for the schema.

Why pydantic, not msgspec (both measured, docs/scenario.md): pydantic's errors are structured
(the path as a tuple, a type code, the value), which is what renders the loader's messages;
msgspec reports one string (``Expected `int`, got `bool` - at `$.controller.port```). msgspec
imports faster (~40 ms against ~200 ms with the models built), so this module is imported when
a scenario is validated, not with ``blacklion.scenario``.
"""

from __future__ import annotations

from typing import Any

from blacklion.models import NUM, SCALAR, SECONDS, Table, check, extra, key, python_types

__all__ = ["TABLES", "Table", "extra", "key", "python_types", "validate"]


class Controller(Table):
    transport: str = key(
        "default unix when the run is local, else tcp",
        "tcp",
        enum="blacklion.transports:TRANSPORTS",
    )
    host: str = key("address the controller binds (default 127.0.0.1)", "127.0.0.1")
    port: int = key("control port for tcp, 0..65535 (0: any free one)", 5570)
    tock_timeout: NUM = key("s a node may take to answer a tick", 5.0)
    register_timeout: NUM = key("s for every node to register", 30.0)
    phase_timeout: NUM = key("s for each start-up phase", 30.0)
    finish_timeout: NUM = key("s for the nodes to finish", 5.0)
    handshake_timeout: NUM = key("s for a connection's handshake and registration", 10.0)
    max_frame_bytes: int = key("largest frame accepted", 64 << 20)
    max_control_rate: NUM = key("control messages per second per connection", 20000.0)
    max_data_rate: NUM = key("data frames per second per CURVE key", 200000.0)
    advertise: str | None = key("address nodes use for the data endpoints (default: host)")
    allow_insecure: bool = key("bind a non-loopback address without CURVE", False)
    spin_us: NUM = key("µs waiters poll before sleeping, 0..1e6", 0.0)
    cpus: list | str | None = key("the controller's CPUs [0, 1] or a CPU group's name", items=int)
    engine_slice: NUM = key("wall s per tick-engine slice at maximum pace, (0, 1]", 0.05)
    listener_feed: str = key("what listeners get", "latest", enum="blacklion.protocol.feed:FEEDS")


class Security(Table):
    curve: bool = key("encrypt and authenticate every link with CURVE", False)
    server_key: str | None = key("the controller's .key_secret (default: made for the run)")
    allowed: list | dict = key("public keys (files or Z85), or a table node -> key", [])
    operators: list | dict = key("keys that may use blacklion ctl, or a table name -> key", [])


class Recording(Table):
    names: list = key("message names to record (default: all)", [], items=str)


class Node(Table):
    name: str = key("the node's name", ...)
    type: str | None = key(
        "a node type that ships with Black Lion", enum="blacklion.nodes:REGISTRY"
    )
    router: str | None = key('"module:Class" of a Python Router')
    command: list | str | None = key("any program (a list of arguments, or one string)", items=str)
    external: bool = key("started by hand or on another machine", False)
    kind: str | None = key("default: the type's or the Router's", enum="blacklion.scenario:KINDS")
    required: bool = key("the run needs it (default true)", True)
    on_failure: str = key(
        '"abort" (default) or "continue" without it', "abort", enum=("abort", "continue")
    )
    tock_timeout: NUM | None = key("this node's Tock timeout in s (default controller's)")
    host: str | None = key('run it on this SSH destination ("user@machine")')
    ssh_options: list = key('e.g. ["-i", "key", "-p", "2222"]', [], items=str)
    remote_python: str | None = key("the interpreter on the host")
    token_file: str | None = key("a fixed token for this node (blacklion token FILE)")
    restart: int = key('relaunch up to this many times (with on_failure = "continue")', 0)
    config: dict = key("the node type's or Router's configuration", {})
    env: dict = key("environment variables for its process", {}, items=str)
    cwd: str | None = key("its working directory")
    engine: str | None = key(
        "the Delegate under a Python Router", enum="blacklion.scenario:ENGINES"
    )
    cpus: list | str | None = key("CPUs [0, 1] or a CPU group's name", items=int)
    inject_delay_ms: NUM = key("testing: delay every Tock by this many ms", 0)
    inject_subscribe_delay_ms: NUM = key("testing: delay subscribing by this many ms", 0)


class Breakpoint(Table):
    at: SECONDS | None = key("halt at this sim time (s), or give message + field + op + value")
    message: str | None = key("halt when this message's field compares true")
    field: str | None = key("a field path like a.b or v[2]")
    op: str | None = key("the comparison", enum="blacklion.protocol.breakpoints:OPS")
    value: SCALAR | None = key("the value compared with")


class Poke(Table):
    at: SECONDS | None = key("sim seconds from the run's start (or tick)")
    tick: int | None = key("the tick (or at)")
    node: str = key("the node poked", ...)
    variable: str = key("its variable", ...)
    value: SCALAR = key("the value set", ...)


class Top(Table):
    """The top level. ``[batch]`` and ``[variants]`` are taken out before (scenario.load)."""

    name: str | None = key("the scenario's name (default: the file's stem)")
    dt: SECONDS | None = key("tick length in seconds (or dt_ns)")
    dt_ns: int | None = key("tick length in ns (or dt)")
    duration: SECONDS | None = key("run length in sim seconds, a whole number of dt (or ticks)")
    ticks: int | None = key("run length in ticks (or duration)")
    pace: str | int | float = key('"max" (default) or a real-time factor (1 = real time)', "max")
    seed: int = key("the run's seed (>= 0); each node's is derived from it", 0)
    start_time: SECONDS = key("sim time of tick 0 in seconds", 0)
    controller: Controller = key(
        "the controller: transport, address, timeouts, limits", Controller()
    )
    security: Security = key("CURVE encryption and the keys allowed (docs/security.md)", Security())
    recording: Recording = key("what the run records", Recording())
    report: dict | None = key("write the run's report at the end (blacklion report)")
    compare: dict | None = key("compare the recording with a golden run (docs/regression.md)")
    faults: list = key("faults injected by the controller (docs/faults.md)", [])
    checks: list = key("pass/fail checks on the recording", [])
    breakpoints: list[Breakpoint] = key("halt the run at a sim time or a message value", [])
    pokes: list[Poke] = key("set a node's variable at a tick (docs/debugging.md)", [])
    nodes: list[Node] = key("the nodes of the run", ...)


#: the schema's table names (scenario_schema.TABLES) -> their model
TABLES: dict[str, type[Table]] = {
    "": Top,
    "controller": Controller,
    "security": Security,
    "recording": Recording,
    "nodes": Node,
    "breakpoints": Breakpoint,
    "pokes": Poke,
}


def validate(data: Any, source: str) -> Top:
    """``data`` (a parsed scenario file) as a ``Top``, or the first mistake as ScenarioError."""
    return check(Top, data, source, order=_reading_order)  # type: ignore[return-value]


def _reading_order(e: Any, data: Any) -> int:
    """The hand-written loader's reading order: a table's types, then its unknown keys
    (pydantic's order), the top level before [[nodes]], then [[pokes]]."""
    loc = e["loc"]
    if len(loc) < 2 or loc[0] not in ("nodes", "pokes"):
        return 1 if len(loc) == 1 and e["type"] == "extra_forbidden" else 0
    return 2 if loc[0] == "nodes" else 3
