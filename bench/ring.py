"""Black Lion beside HELICS 3.6 and mosaik 3, and beside ZeroMQ's floor (issue 9).

    python bench/ring.py [--steps 1000] [--sizes 1,4,16,64] [--scale 1,16,64,128,256]
                         [--only ring,n1,n4,fan,scale,flatsat,protocol] [--record FILE.md]

All in one run on one machine, so the ratios compare like with like:

- the floor: raw ZeroMQ REQ/REP round trip (64 bytes, echo in a child process), tcp and ipc;
- ring: N nodes, each publishing one 64-byte value per step to its neighbour, lock-stepped:
  Black Lion (null nodes, batched ticks, over tcp, ipc and unix — the control link on a plain
  Unix socket — and "unix+spin", unix with controller.spin_us = SPIN (--spin, default 100);
  "plain ipc" is the protocol without batched ticks, BLACKLION_BATCHED=0, and "ipc libzmq"
  the control link on libzmq's ROUTER instead of the controller's own ZMTP endpoint,
  BLACKLION_ZMTP=0, for the before/after; the Python null node runs on the default engine, "auto": the C++ Delegate
  where `make cpp` built it, like HELICS's Python federates on HELICS's C++ core; "engine
  python" rows run it on the Python Delegate), HELICS (zmq and ipc cores; Python federates in
  spawned processes, period 1, uninterruptible), mosaik (simulator processes, time-shifted
  connections); the same number of steps for every framework at one N;
- n1: one Black Lion node (unix+spin, unix, ipc, tcp; "ipc libzmq": the control link on
  libzmq's ROUTER, BLACKLION_ZMTP=0, as before stop 24) against the floor in alternating
  rounds (--n1-rounds, default 5), the raw round trip timed before and after each round: the
  N = 1 verdicts take the median ratio (the single ring sample at N = 1 is also judged);
- n4: the ring at N = 4 in alternating rounds (--n4-rounds, default 5): HELICS's zmq and ipc
  cores and Black Lion over tcp, ipc, unix and unix+spin, one after the other in each round;
  the N = 4 verdicts take the median of each round's ratio (the single ring sample is also
  judged);
- fan-out (one node to 63) and fan-in (63 to one), the same frameworks;
- scale: Black Lion null-node rings up to 256 nodes (Python nodes; on unix+spin also C++
  nodes), cost per tick per node;
- flat-sat: scenarios/flatsat.toml's ticking time against the same flat-sat in one process
  (``reference.flatsat``: the target's single-process side; the verdict takes the median of
  --flat-rounds alternating rounds, default 5, the one-process run timed before and after each
  round's distributed runs, as shipped and native) and against its Basilisk spacecraft alone,
  and the Basilisk closed loop (scenarios/bsk_closed_loop.toml) against the same modules in one
  Basilisk simulation; each over tcp, unix and unix+spin; and the flat-sat's native variant
  (the FSW's x86-64 build, no qemu-ppc) over unix, as shipped and without its CPU groups
  (``cpus``: "unpinned"); and the flat-sat's wiring with nodes
  that do nothing (Black Lion's C++ and Python null nodes, HELICS's ipc core): the
  frameworks' own floor under the flat-sat; and the machine's own below it (C processes that
  only hand the tick over, cpp/bench/handover_floor.cpp);
- protocol: the sans-I/O protocol logic alone (in-memory bus), CPU per node per tick.

µs/step: Black Lion = the controller's first Tick to the last tick's end over the ticks;
HELICS = the slowest federate, entering executing mode to its last grant; mosaik =
``world.run``. Process start-up and set-up are excluded everywhere. Prints pass/miss against
the targets of issue 9; HELICS's tcp core is left out (it crashed on this machine).

Each part is measured by its own module, which gives its tables and verdicts: ring and fan
_vs_peers.py, n1 and n4 _rounds.py, scale _scale.py, flatsat _flatsat_vs_one.py (its runs in
_flatsat_runs.py), protocol _protocol_cpu.py; the runs they share (topologies, Black Lion's
null-node ring, the frameworks) are in _lockstep.py.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import time

try:  # HELICS before pyzmq, here and in the spawned federates (which import this file first):
    # the wheel's libhelics takes newer libstdc++ symbols from the libzmq.so.5 it bundles, and
    # once pyzmq has loaded the system's libzmq.so.5 (the same soname) the loader reuses that
    import helics  # noqa: F401
except ImportError:  # no [bench] extra: the HELICS columns say so
    pass
import zmq
from _common import emit, machine_load
from _flatsat_vs_one import flatsat_part
from _lockstep import SPIN_US, Part, frameworks
from _protocol_cpu import protocol_part
from _rounds import n1_part, n4_part
from _scale import scale_part
from _vs_peers import fan_part, ring_part
from null_nodes import raw_round_trip_us

from blacklion import cpp_engine

# the parts in the order of their tables (whatever the order of --only), each measured by its
# module: (a, its context) -> its Part (its lines and verdicts)
PARTS = {
    "ring": lambda a, ctx: ring_part(a, ctx["fws"], ctx["raw"]),  # _vs_peers.py
    "fan": lambda a, ctx: fan_part(a, ctx["fws"]),  # _vs_peers.py
    "scale": lambda a, ctx: scale_part(a, ctx["fd_limit"]),  # _scale.py
    "protocol": lambda a, ctx: protocol_part(a),  # _protocol_cpu.py
    "n1": lambda a, ctx: n1_part(a),  # _rounds.py
    "n4": lambda a, ctx: n4_part(a),  # _rounds.py
    "flatsat": lambda a, ctx: flatsat_part(a),  # _flatsat_vs_one.py
}
# --only's default, in its documented order: all the parts (the record's block "ring.py")
PARTS_DEFAULT = ("ring", "n1", "n4", "fan", "scale", "flatsat", "protocol")
# the verdicts' groups in the order printed, after every table
VERDICTS = ("ring N=4", "n4", "n1", "ring N=1", "flatsat", "scale", "closed loop")


def raise_fd_limit() -> int:
    """256 nodes need about 4 descriptors each at the controller: lift the soft limit."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = hard if hard != resource.RLIM_INFINITY else 65536
    if soft < want:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


def arguments() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--sizes", default="1,4,16,64")
    ap.add_argument("--fan", type=int, default=64, help="nodes in the fan-out/fan-in runs")
    ap.add_argument("--scale", default="1,16,64,128,256")
    ap.add_argument("--scale-steps", type=int, default=200)
    ap.add_argument("--frameworks", default=",".join(frameworks()))
    ap.add_argument("--only", default=",".join(PARTS_DEFAULT))
    ap.add_argument("--n1-rounds", type=int, default=5, help="alternating rounds of the N=1 part")
    ap.add_argument("--n4-rounds", type=int, default=5, help="alternating rounds of the N=4 part")
    ap.add_argument(
        "--flat-rounds", type=int, default=5, help="alternating rounds of the flat-sat target"
    )
    ap.add_argument("--record", help="record the output in this markdown file (replaces its block)")
    ap.add_argument("--spin", type=float, default=SPIN_US, help="spin_us of the unix+spin runs")
    return ap


def header(a, raw: dict[str, float]) -> list[str]:
    """The run's first lines: when, where, the command, the floor, the default engine."""
    return [
        f"Black Lion beside HELICS and mosaik — {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"{platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"libzmq {zmq.zmq_version()}; `python bench/ring.py "
        f"--steps {a.steps} --spin {a.spin:g}`",
        "",
        f"Floor, raw ZeroMQ REQ/REP round trip (64 bytes, 5000 round trips, median of 3): "
        f"tcp {raw['tcp']:.1f} µs, ipc {raw['ipc']:.1f} µs.",
        "",
        f"Black Lion's Python null nodes, engine unset: {cpp_engine.choose(None)[1]} "
        '("engine python" rows: the Python Delegate).',
    ]


def main() -> None:
    ap = arguments()
    a = ap.parse_args()
    parts = a.only.split(",")
    ctx = {
        "fws": [f for f in a.frameworks.split(",") if f],
        "fd_limit": raise_fd_limit(),
    }
    load0 = os.getloadavg()[0]
    t_start = time.time()
    ctx["raw"] = {
        t: statistics.median(raw_round_trip_us(t) for _ in range(3)) for t in ("tcp", "ipc")
    }
    lines = header(a, ctx["raw"])
    done: list[Part] = [PARTS[p](a, ctx) for p in PARTS if p in parts]
    for part in done:
        lines += part.lines
    lines += [
        "",
        machine_load(load0, t_start) + "; the machine is shared with other work "
        "(builds and test suites), so absolute numbers drift; compare ratios within this run.",
    ]
    verdicts = [v for group in VERDICTS for part in done for v in part.verdicts.get(group, [])]
    if verdicts:
        lines += [""] + verdicts
    # a partial run (--only) gets its own block: it must not replace the full run's tables
    emit(lines, a.record, None if a.only == ap.get_default("only") else f"ring.py --only {a.only}")


if __name__ == "__main__":
    main()
