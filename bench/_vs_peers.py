"""bench/ring.py's ring and fan parts: Black Lion beside HELICS and mosaik, the same topology
and steps for every framework at one N, µs per step, and the ring's targets (N = 4 against
HELICS, N = 1 against raw ZeroMQ)."""

from __future__ import annotations

from _lockstep import BEST, Part, cell, fan_in, fan_out, frameworks, measure, ring, steps_for

# the Python null node on the default engine first (the C++ Delegate where built: Python
# callbacks over a compiled protocol, like HELICS's Python federates), then on the Python
# Delegate, C++ nodes
BL_CONFIGS = (
    "unix+spin",
    "unix",
    "ipc",
    "tcp",
    "unix+spin engine python",
    "ipc engine python",
    "unix+spin C++ nodes",
)


def ring_part(a, fws: list[str], raw: dict[str, float]) -> Part:
    """The ring at each of --sizes for each of ``fws``; ``raw``: the floor, ZeroMQ's round trip
    by transport."""
    sizes = [int(x) for x in a.sizes.split(",")]
    run = frameworks(a.spin)
    ring_us: dict[tuple[str, int], float | None] = {}
    for n in sizes:
        for fw in fws:
            us = measure(f"ring N={n} {fw}", run[fw], n, ring(n), steps_for(n, a.steps))
            ring_us[fw, n] = us
            print(f"ring N={n} {fw}: {cell(us)} µs/step", flush=True)
    verdicts = {"ring N=4": ring_n4_verdicts(ring_us), "ring N=1": ring_n1_verdicts(ring_us, raw)}
    return Part(ring_table(ring_us, sizes, fws, a.steps), verdicts)


def ring_table(ring_us: dict, sizes: list[int], fws: list[str], steps: int) -> list[str]:
    lines = [
        "",
        "Ring, one 64-byte value per node per step to its neighbour, µs/step "
        f"(× = {BEST}'s step time over the other's: < 1 means Black Lion is faster)",
        "",
        "| N | steps | " + " | ".join(fws) + " | BL × HELICS ipc | BL × HELICS zmq | BL × mosaik |",
        "|---:|---:|" + "---:|" * (len(fws) + 3),
    ]
    for n in sizes:
        cells = [cell(ring_us[fw, n]) for fw in fws]
        bl = ring_us.get((BEST, n))

        def ratio(other, n=n, bl=bl):
            o = ring_us.get((other, n))
            return f"{bl / o:.2f}" if bl and o else "—"

        lines.append(
            f"| {n} | {steps_for(n, steps)} | "
            + " | ".join(cells)
            + f" | {ratio('HELICS ipc')} | {ratio('HELICS zmq')} | {ratio('mosaik')} |"
        )
    return lines


def ring_n4_verdicts(ring_us: dict) -> list[str]:
    """The ring's N = 4 sample against HELICS's ipc core (≤ 1×) and zmq core (≤ ⅓)."""
    verdicts = []
    for t in BL_CONFIGS:
        bl = ring_us.get((f"Black Lion {t}", 4))
        hi, hz = ring_us.get(("HELICS ipc", 4)), ring_us.get(("HELICS zmq", 4))
        if bl and hi:
            verdicts.append(
                f"- target ring N=4 ({t}) ≤ HELICS ipc: {bl:.0f} vs {hi:.0f} µs = "
                f"{bl / hi:.2f}× — {'pass' if bl <= hi else 'MISS'}"
            )
        if bl and hz:
            verdicts.append(
                f"- target ring N=4 ({t}) ≤ ⅓ HELICS zmq: {bl:.0f} vs {hz / 3:.0f} µs = "
                f"{bl / hz:.2f}× HELICS zmq — {'pass' if bl <= hz / 3 else 'MISS'}"
            )
    return verdicts


def ring_n1_verdicts(ring_us: dict, raw: dict[str, float]) -> list[str]:
    """The ring's N = 1 sample against 1.5× raw ZeroMQ REQ/REP (the faster transport)."""
    verdicts = []
    for t in BL_CONFIGS:
        bl = ring_us.get((f"Black Lion {t}", 1))
        floor = min(raw.values())  # the faster of ZeroMQ's tcp and ipc round trips
        if bl:
            verdicts.append(
                f"- target N=1 ({t}) ≤ 1.5× raw ZeroMQ REQ/REP (the faster, "
                f"{floor:.0f} µs): {bl:.0f} µs = {bl / floor:.2f}× — "
                f"{'pass' if bl <= 1.5 * floor else 'MISS'}"
            )
    return verdicts


def fan_part(a, fws: list[str]) -> Part:
    """Fan-out (one node to --fan - 1) and fan-in (--fan - 1 to one) for each of ``fws``."""
    n = a.fan
    steps = steps_for(n, a.steps)
    run = frameworks(a.spin)
    fan: dict[tuple[str, str], float | None] = {}
    shapes = {f"fan-out 1→{n - 1}": fan_out(n), f"fan-in {n - 1}→1": fan_in(n)}
    for shape, edges in shapes.items():
        for fw in fws:
            fan[fw, shape] = measure(f"{shape} {fw}", run[fw], n, edges, steps)
            print(f"{shape} {fw}: {cell(fan[fw, shape])} µs/step", flush=True)
    lines = [
        "",
        f"Fan-out / fan-in, {n} nodes, {steps} steps, µs/step",
        "",
        "| shape | " + " | ".join(fws) + " |",
        "|---|" + "---:|" * len(fws),
    ]
    for shape in shapes:
        lines.append(f"| {shape} | " + " | ".join(cell(fan[fw, shape]) for fw in fws) + " |")
    return Part(lines)
