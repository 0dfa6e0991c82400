"""bench/ring.py's n1 and n4 parts, in alternating rounds on a host whose speed drifts by tens
of per cent from minute to minute: one Black Lion node against the floor (raw ZeroMQ REQ/REP,
timed before and after each round), and the ring at N = 4 against that round's HELICS; the
verdicts take the median ratio."""

from __future__ import annotations

import statistics

from _lockstep import BEST, Part, blacklion_us_per_step, frameworks, measure, ring
from _peers import helics_us_per_step
from null_nodes import raw_round_trip_us

# the configurations of the N = 1 rounds: (label, transport, spin_us, the controller's own
# ZMTP endpoint over tcp/ipc), the default engine; "ipc libzmq": libzmq's ROUTER, as before;
# spin_us None: --spin
N1_CONFIGS = (
    ("unix+spin", "unix", None, True),
    ("unix", "unix", 0.0, True),
    ("ipc", "ipc", 0.0, True),
    ("tcp", "tcp", 0.0, True),
    ("ipc libzmq", "ipc", 0.0, False),
)

# the Black Lion configurations of the N = 4 rounds (frameworks() keys)
N4_CONFIGS = ("Black Lion tcp", "Black Lion ipc", "Black Lion unix", BEST)


def n1_rounds(
    rounds: int, steps: int, spin_us: float
) -> tuple[dict[str, list[float]], list[float]]:
    """One node against the floor in alternating rounds: each round times the raw round trip
    (the faster of ipc and tcp) before and after one run of every configuration, and each
    ratio divides by the mean of the two, so it compares runs seconds apart on a host whose
    speed drifts by tens of per cent from minute to minute. Returns the ratios per
    configuration and the floors."""
    ratios: dict[str, list[float]] = {label: [] for label, *_ in N1_CONFIGS}
    floors = []

    def floor() -> float:
        return min(raw_round_trip_us("ipc"), raw_round_trip_us("tcp"))

    for _ in range(rounds):
        before = floor()
        us = {
            label: blacklion_us_per_step(
                1, ring(1), tr, steps, spin_us=spin_us if spin is None else spin, zmtp=zmtp
            )
            for label, tr, spin, zmtp in N1_CONFIGS
        }
        f = (before + floor()) / 2
        floors.append(f)
        for label, v in us.items():
            ratios[label].append(v / f)
    return ratios, floors


def n1_part(a) -> Part:
    """--n1-rounds rounds of max(--steps, 3000) ticks; target: ≤ 1.5× the floor."""
    steps = max(a.steps, 3000)
    n1, n1_floors = n1_rounds(a.n1_rounds, steps, a.spin)
    lines = [
        "",
        f"One node in {a.n1_rounds} alternating rounds ({steps} ticks each; "
        "Python null node, default engine): µs per step over the raw ZeroMQ round trip "
        "(the faster of ipc and tcp) timed just before and after the round's runs "
        f"(floors {min(n1_floors):.0f}–{max(n1_floors):.0f} µs):",
        "",
        "| configuration | ratio per round | median |",
        "|---|---|---:|",
    ] + [
        f"| Black Lion {label} | {' / '.join(f'{r:.2f}' for r in rs)} | "
        f"{statistics.median(rs):.2f} |"
        for label, rs in n1.items()
    ]
    verdicts = []
    for label, rs in n1.items():
        m = statistics.median(rs)
        verdicts.append(
            f"- target N=1 ({label}, median of {len(rs)} alternating rounds) ≤ 1.5× raw "
            f"ZeroMQ REQ/REP: {m:.2f}× ({min(rs):.2f}–{max(rs):.2f}) — "
            f"{'pass' if m <= 1.5 else 'MISS'}"
        )
    return Part(lines, {"n1": verdicts})


def n4_rounds(rounds: int, steps: int, spin_us: float) -> dict[str, dict[str, list[float]]]:
    """The ring at N = 4 in alternating rounds: each round runs HELICS's zmq and ipc cores
    and every N4_CONFIGS configuration once, one after the other, and divides each Black Lion
    step time by that round's HELICS ones (HELICS's zmq core swings 2× from minute to minute
    here). Returns {HELICS core: {configuration: ratios}}."""
    out: dict[str, dict[str, list[float]]] = {
        h: {c: [] for c in N4_CONFIGS} for h in ("zmq", "ipc")
    }
    run = frameworks(spin_us)
    for _ in range(rounds):
        helics = {
            h: measure(f"n4 HELICS {h}", helics_us_per_step, 4, ring(4), h, steps)
            for h in ("zmq", "ipc")
        }
        for c in N4_CONFIGS:
            us = run[c](4, ring(4), steps)
            for h, hu in helics.items():
                if hu:
                    out[h][c].append(us / hu)
    return out


def n4_part(a) -> Part:
    """--n4-rounds rounds of --steps steps; targets: ≤ ⅓ HELICS zmq, ≤ 1× HELICS ipc."""
    n4 = n4_rounds(a.n4_rounds, a.steps, a.spin)
    lines = [
        "",
        f"Four nodes in a ring, {a.n4_rounds} alternating rounds ({a.steps} steps each; "
        "Python null nodes, default engine; HELICS Python federates): each round's Black "
        "Lion step time over that round's HELICS zmq (⅓ is the target) and ipc (1):",
        "",
        "| configuration | × HELICS zmq per round | median | × HELICS ipc per round | median |",
        "|---|---|---:|---|---:|",
    ] + [
        f"| {c} | {' / '.join(f'{r:.2f}' for r in n4['zmq'][c])} | "
        f"{statistics.median(n4['zmq'][c]):.2f} | "
        f"{' / '.join(f'{r:.2f}' for r in n4['ipc'][c])} | "
        f"{statistics.median(n4['ipc'][c]):.2f} |"
        for c in N4_CONFIGS
        if n4["zmq"][c] and n4["ipc"][c]
    ]
    verdicts = []
    for h, limit, word in (("zmq", 1 / 3, "⅓"), ("ipc", 1.0, "1×")):
        for c, rs in n4.get(h, {}).items():
            if rs:
                m = statistics.median(rs)
                verdicts.append(
                    f"- target ring N=4 ({c.removeprefix('Black Lion ')}, median of {len(rs)} "
                    f"alternating rounds) ≤ {word} HELICS {h}: {m:.2f}× "
                    f"({min(rs):.2f}–{max(rs):.2f}) — {'pass' if m <= limit else 'MISS'}"
                )
    return Part(lines, {"n4": verdicts})
