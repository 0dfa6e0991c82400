"""bench/ring.py's protocol part: the sans-I/O protocol logic alone (ControllerCore and the
NodeCores of a ring on the in-memory bus), CPU µs per node per tick, plain and batched."""

from __future__ import annotations

import time

from _lockstep import PAYLOAD, Part


def protocol_cpu_us(n: int, batched: bool, ticks: int = 2000) -> float:
    """CPU µs per node per tick of the protocol logic alone: ControllerCore and n NodeCores
    of a ring on the in-memory bus (protocol/pair.py), no sockets, one process."""
    from blacklion.protocol import controller as cc
    from blacklion.protocol.pair import MemoryBus, MemoryNode

    t = "blacklion.bench.v1.Blob"
    nodes = [
        MemoryNode(
            f"n{i}",
            wants=[f"n{(i - 1) % n}.out"],
            provides={f"n{i}.out": t},
            early_publish=True,
            batched=batched,
            outputs=lambda k, i=i: [(f"n{i}.out", t, bytes(PAYLOAD + 2))],
        )
        for i in range(n)
    ]
    plan = cc.RunPlan(nodes=[cc.NodePlan(x.name, x.kind) for x in nodes], dt_ns=100, ticks=ticks)
    bus = MemoryBus(plan, nodes)
    t0 = time.process_time()
    done = bus.run(100_000_000)
    if done.status != "completed":
        raise SystemExit(f"bus run failed: {done.error}")
    return (time.process_time() - t0) / ticks / n * 1e6


def protocol_part(a) -> Part:
    """N = 1, 4, 16, plain and batched."""
    cpu = {(n, b): protocol_cpu_us(n, b) for n in (1, 4, 16) for b in (False, True)}
    return Part(
        [
            "",
            "Protocol logic alone (ControllerCore + NodeCores of a ring on the in-memory bus, "
            "no sockets, one process), CPU µs per node per tick",
            "",
            "| N | plain | batched |",
            "|---:|---:|---:|",
        ]
        + [f"| {n} | {cpu[n, False]:.0f} | {cpu[n, True]:.0f} |" for n in (1, 4, 16)]
    )
