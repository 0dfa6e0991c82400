"""N nodes lock-stepped on one topology, µs per step, for every part of bench/ring.py: the
topologies, Black Lion's null-node run, the frameworks by their labels in the tables (Black
Lion's configurations, HELICS, mosaik), and what the parts share (a failed run shown as
"failed", the steps at a size, the part's result)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from _common import run_nodes
from _peers import helics_us_per_step, mosaik_us_per_step

PAYLOAD = 64
CPP_NULL_NODE = Path(__file__).resolve().parent.parent / "build" / "cpp" / "blacklion-null-node"
SPIN_US = 100.0  # --spin's default: controller.spin_us of the "unix+spin" runs
BEST = "Black Lion unix+spin"  # the configuration for a local run at maximum pace


def ring(n: int) -> list[tuple[int, int]]:
    return [(i, (i + 1) % n) for i in range(n)]


def fan_out(n: int) -> list[tuple[int, int]]:
    return [(0, i) for i in range(1, n)]


def fan_in(n: int) -> list[tuple[int, int]]:
    return [(i, 0) for i in range(1, n)]


# the flat-sat's wiring (scenarios/flatsat.toml): n0 = the spacecraft, n1 = the flight
# computer (sensors in, wheel voltages and telemetry out), n2 = the ground (telemetry in,
# telecommands out); the viz listener left out
FLATSAT_WIRING = [(0, 1), (1, 0), (1, 2), (2, 1)]


@dataclass
class Part:
    """What one part of bench/ring.py gives: its markdown lines (its tables, each after a blank
    line) and its verdicts by group (ring.py prints the groups in its VERDICTS order)."""

    lines: list[str] = field(default_factory=list)
    verdicts: dict[str, list[str]] = field(default_factory=dict)


def blacklion_us_per_step(
    n: int,
    edges,
    transport: str,
    steps: int,
    batched=True,
    spin_us: float = 0,
    cpp=False,
    engine: str | None = None,
    tick_engine: bool = True,
    fork: bool = True,
    timing: dict | None = None,
    zmtp: bool = True,
) -> float:
    subs = {i: sorted(f"n{a}.out" for a, b in edges if b == i) for i in range(n)}
    if cpp and not CPP_NULL_NODE.exists():
        raise SystemExit(f"{CPP_NULL_NODE} is missing: make cpp")
    # engine: the Delegate under the Python null node; None: the default ("auto", the C++ one
    # where built: cpp_engine.choose)
    kind = {"command": [str(CPP_NULL_NODE)]} if cpp else {"type": "null"}
    if engine and not cpp:
        kind["engine"] = engine
    nodes = [
        {"name": f"n{i}", **kind, "config": {"payload_bytes": PAYLOAD, "subscribe": subs[i]}}
        for i in range(n)
    ]
    env = {
        "BLACKLION_BATCHED": "1" if batched else "0",  # the nodes inherit it
        "BLACKLION_TICK_ENGINE": "1" if tick_engine else "0",  # read by the controller (here)
        "BLACKLION_FORK": "1" if fork else "0",  # Python nodes forked, or new interpreters
        # tcp/ipc control: the controller's own ZMTP endpoint, or libzmq's ROUTER (before)
        "BLACKLION_ZMTP": "1" if zmtp else "0",
    }
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    t0 = time.monotonic()
    try:
        summary = run_nodes(f"bench{n}", nodes, steps, transport, {"spin_us": spin_us})
    finally:
        for k, v in old.items():
            if v is None:
                del os.environ[k]
            else:
                os.environ[k] = v
    if batched != (summary["stats"]["tock_frames"] > 0 or not edges or steps < 2):
        raise SystemExit(f"bench{n}: batched={batched} but tock_frames={summary['stats']}")
    if timing is not None:  # the whole run: start-up, set-up, ticking, stop
        timing["run_s"] = time.monotonic() - t0
    return summary["tick_wall_s"] / steps * 1e6


Run = Callable[[int, list[tuple[int, int]], int], float]  # (n, edges, steps) -> µs per step


def frameworks(spin_us: float = SPIN_US) -> dict[str, Run]:
    """Each framework's run by its label in the tables; "unix+spin": ``spin_us`` (--spin)."""

    def bl(transport: str, **kw) -> Run:
        return lambda n, e, s: blacklion_us_per_step(n, e, transport, s, **kw)

    return {
        "Black Lion plain ipc": bl("ipc", batched=False),
        "Black Lion tcp": bl("tcp"),
        "Black Lion ipc": bl("ipc"),
        # before the controller's own ZMTP endpoint (docs/transports.md): libzmq's control ROUTER
        "Black Lion ipc libzmq": bl("ipc", zmtp=False),
        "Black Lion unix": bl("unix"),
        BEST: bl("unix", spin_us=spin_us),
        # before/after the controller's compiled tick engine (docs/transports.md): every tick in
        # the Python ControllerCore
        BEST + " Python ticks": bl("unix", spin_us=spin_us, tick_engine=False),
        # for information: the same with the C++ Delegate's null node (HELICS's Python federates
        # run their protocol in HELICS's C++ core; these run theirs in Black Lion's C++ library)
        BEST + " C++ nodes": bl("unix", spin_us=spin_us, cpp=True),
        # the Python null node on the Python Delegate (engine = "python"), beside the default
        # (the C++ Delegate where built: Python callbacks on a C++ protocol, as HELICS's Python
        # federates run), on unix+spin and over ZeroMQ's ipc
        BEST + " engine python": bl("unix", spin_us=spin_us, engine="python"),
        "Black Lion ipc engine python": bl("ipc", engine="python"),
        "HELICS zmq": lambda n, e, s: helics_us_per_step(n, e, "zmq", s),
        "HELICS ipc": lambda n, e, s: helics_us_per_step(n, e, "ipc", s),
        "mosaik": lambda n, e, s: mosaik_us_per_step(n, e, s),
    }


def measure(label: str, fn, *args, **kw) -> float | None:
    """µs/step, or None (printed, and shown as "failed" in the table) if the run failed:
    one framework's failure must not lose the rest of the run."""
    try:
        return fn(*args, **kw)
    except (SystemExit, Exception) as exc:  # noqa: BLE001 - reported, the run goes on
        print(f"{label}: FAILED: {exc}", flush=True)
        return None


def cell(us: float | None) -> str:
    return "failed" if us is None else f"{us:.0f}"


def steps_for(n: int, steps: int) -> int:
    return steps if n <= 16 else max(100, steps // 5)
