"""bench/ring.py's flatsat part: scenarios/flatsat.toml distributed against the same flat-sat
in one process (the target, ≤ 3×, in alternating rounds) and against its spacecraft alone; the
Basilisk closed loop against one Basilisk simulation; the native FSW variant, pinned and not;
the flat-sat's wiring with nodes that do nothing, and the machine's hand-over floor under it.
The runs themselves are in bench/_flatsat_runs.py."""

from __future__ import annotations

import os
import statistics

from _flatsat_runs import closed_loop_s, flatsat_rounds, flatsat_s, handover_floor_us
from _lockstep import FLATSAT_WIRING, Part, blacklion_us_per_step, cell, measure
from _peers import helics_us_per_step

FLOOR_PINNED = "the machine alone, C processes, pinned as the scenario"
WIRING_CPP = "Black Lion unix, C++ null nodes"


def flatsat_part(a) -> Part:
    """Every run of the part, then its tables and verdicts (--flat-rounds rounds)."""
    runs = distributed_runs(a.spin)
    # the same spacecraft, FSW and ground in one process and one thread, alternating
    rounds = measure("flatsat rounds", flatsat_rounds, a.flat_rounds)
    one = min(rounds[1], key=lambda v: v[0]) if rounds else None  # the fastest one-process
    flat_ticks = next((v[2] for k, v in runs.items() if k.startswith("flat-sat") and v), 6000)
    floor_ticks = 5 * flat_ticks  # the C floor ticks several times faster: as long a sample
    wiring = wiring_runs(flat_ticks, floor_ticks)
    for k, v in runs.items():
        if v:
            print(f"{k}: {v[0]:.2f} s ticking, single process {v[1]:.2f} s", flush=True)
    lines = runs_table(runs)
    if one:
        lines += one_process_tables(runs, one, rounds, a.flat_rounds)
    lines += cpu_table(runs) + wiring_table(wiring, flat_ticks, floor_ticks)
    verdicts = {
        "flatsat": flatsat_verdicts(runs, rounds, one, wiring),
        "closed loop": closed_loop_verdicts(runs),
    }
    return Part(lines, verdicts)


def distributed_runs(spin_us: float) -> dict[str, tuple | None]:
    """The flat-sat and the closed loop over tcp, unix and unix+spin (``spin_us``), and the
    flat-sat's native variant over unix, pinned and not: {row: flatsat_s's or closed_loop_s's
    figures, None if it failed}."""
    runs = {}
    for label, t, spin in (("tcp", "tcp", 0), ("unix", "unix", 0), ("unix+spin", "unix", spin_us)):
        runs["flat-sat " + label] = measure(f"flatsat {label}", flatsat_s, t, spin)
        runs["closed loop " + label] = measure(f"closed loop {label}", closed_loop_s, t, spin)
    # the FSW's x86-64 build instead of qemu-ppc: what emulating the flight computer costs
    runs["flat-sat native FSW unix"] = measure("flatsat native", flatsat_s, "unix", 0, "native")
    # the same without the scenario's CPU groups (affinity.py): the scheduler places all
    runs["flat-sat native FSW unix, unpinned"] = measure(
        "flatsat native unpinned", flatsat_s, "unix", 0, "native", False
    )
    return runs


def wiring_runs(flat_ticks: int, floor_ticks: int) -> dict[str, float | None]:
    """The frameworks alone on the flat-sat's wiring, as many ticks, nodes that do no work:
    Black Lion over unix without spinning as the scenario (C++ null nodes, and the Python null
    node on the C++ Delegate as the scenario's Python nodes run), HELICS's ipc core; and under
    them the machine alone."""
    wiring = {
        WIRING_CPP: lambda: blacklion_us_per_step(3, FLATSAT_WIRING, "unix", flat_ticks, cpp=True),
        "Black Lion unix, Python null nodes (engine cpp)": lambda: blacklion_us_per_step(
            3, FLATSAT_WIRING, "unix", flat_ticks, engine="cpp"
        ),
        "HELICS ipc": lambda: helics_us_per_step(3, FLATSAT_WIRING, "ipc", flat_ticks),
        # no framework: the operating system's own cost of the tick's hand-overs
        FLOOR_PINNED: lambda: handover_floor_us(floor_ticks),
        "the machine alone, C processes, unpinned": lambda: handover_floor_us(
            floor_ticks, pinned=False
        ),
        "the machine alone, C processes, yield-spinning, pinned as the scenario": lambda: (
            handover_floor_us(floor_ticks, spin=True)
        ),
    }
    return {k: measure(f"flat-sat wiring, {k}", fn) for k, fn in wiring.items()}


def runs_table(runs: dict) -> list[str]:
    lines = [
        "",
        "Distributed versus single process, at maximum pace (wall time of the ticking; "
        "× = distributed over single process):",
        "",
        "- flat-sat: scenarios/flatsat.toml (Basilisk + C++ SBC node with the PowerPC FSW "
        "under qemu-ppc + ground station + viz listener) versus its spacecraft alone (the "
        "same Basilisk configuration stepped from Python as many ticks, wheels at 0 V, the "
        "fastest of three: no flight software and no ground; the same flat-sat in one "
        "process is in the next table);",
        "- closed loop: scenarios/bsk_closed_loop.toml (Basilisk spacecraft node + Basilisk "
        "flight-algorithm node) versus the same modules in one Basilisk simulation with the "
        "same one-tick exchange delay (`nodes/basilisk/reference.closed_loop`);",
        "- flat-sat native FSW: the scenario's `native` variant, the flight software's "
        "x86-64 build in the SBC node instead of the PowerPC ELF under qemu-ppc (the same "
        "recording, tests/test_flatsat.py); unpinned: without the scenario's CPU groups "
        "(`cpus`, docs/scenario.md), where the scheduler places every process.",
        "",
        "| run | ticks | distributed (s) | µs/tick | single process (s) | µs/tick | × |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for k, v in runs.items():
        if v is None:
            lines.append(f"| {k} | — | failed | | | | |")
            continue
        lines.append(
            f"| {k} | {v[2]} | {v[0]:.2f} | {v[0] / v[2] * 1e6:.0f} | {v[1]:.2f} | "
            f"{v[1] / v[2] * 1e6:.0f} | {v[0] / v[1]:.2f} |"
        )
    return lines


def one_process_tables(runs: dict, one: tuple, rounds: tuple, n_rounds: int) -> list[str]:
    """Each flat-sat run over the fastest one-process sample, and the target's rounds."""
    one_us = one[0] / one[1] * 1e6
    parts = ", ".join(f"{k} {v / one[1] * 1e6:.0f}" for k, v in one[2].items())
    return [
        "",
        "The flat-sat in one process and one thread (`nodes/basilisk/reference.flatsat`: "
        "the same spacecraft stepped from Python, the flight software's native build "
        "called in-process with the SBC node's register traffic, the ground station's "
        "Router called directly, decoding for its procedure but building no "
        "GroundTelemetry; the distributed run's trajectory and procedure log bit "
        "for bit, tests/test_flatsat.py; no sockets, serialization, controller or "
        f"recording; the fastest of the {len(rounds[1])} samples of the rounds "
        f"below): {one_us:.0f} µs per tick ({parts}). Each flat-sat run above over it:",
        "",
        "| run | distributed µs/tick | one process µs/tick | × |",
        "|---|---:|---:|---:|",
        *(
            f"| {k} | {v[0] / v[2] * 1e6:.0f} | {one_us:.0f} | {v[0] / one[0]:.2f} |"
            for k, v in runs.items()
            if k.startswith("flat-sat") and v
        ),
        "",
        f"The flat-sat target in {n_rounds} alternating rounds (the one-process "
        "flat-sat timed before and after each round's distributed runs, over unix as "
        "shipped; × = distributed over the mean of the two):",
        "",
        "| configuration | × per round | median × |",
        "|---|---|---:|",
        *(
            f"| {label} | {' / '.join(f'{x:.2f}' for x in xs)} | {statistics.median(xs):.2f} |"
            for label, xs in rounds[0].items()
            if xs
        ),
    ]


def cpu_table(runs: dict) -> list[str]:
    lines = [
        "",
        "Where the CPU goes (µs of CPU per tick over the ticking, from each run's "
        "summary.json: every process with what it started; /proc's 10 ms resolution; "
        "cores = all of it over the tick's wall time, of the machine's "
        f"{os.cpu_count()}):",
        "",
        "| run | controller | nodes | total | cores |",
        "|---|---:|---|---:|---:|",
    ]
    for k, v in runs.items():
        if not v:
            continue
        cpu = v[3]
        nodes = {n: x for n, x in cpu.items() if n != "controller" and x is not None}
        total = sum(nodes.values()) + (cpu.get("controller") or 0)
        ctl = "" if cpu.get("controller") is None else f"{cpu['controller']:.0f}"
        lines.append(
            f"| {k} | {ctl} | "
            + ", ".join(f"{n} {x:.0f}" for n, x in nodes.items())
            + f" | {total:.0f} | {total / (v[0] / v[2] * 1e6):.2f} |"
        )
    return lines


def wiring_table(wiring: dict, flat_ticks: int, floor_ticks: int) -> list[str]:
    return [
        "",
        "The flat-sat's wiring with nodes that do nothing (three nodes, each publishing 64 "
        "bytes along the flat-sat's four edges: spacecraft ↔ flight computer ↔ ground; no "
        f"listener; {flat_ticks} ticks), µs per tick; and under it the machine alone "
        "(cpp/bench/handover_floor.cpp: a controller process and three node processes "
        "in C handing 64 bytes over and back on AF_UNIX sockets, the flight computer's "
        "through a child process of its own, as the SBC node rings its FSW's doorbell; "
        f"no framework, no work; {floor_ticks} ticks; blocking waits unless "
        "yield-spinning):",
        "",
        "| framework | µs/tick |",
        "|---|---:|",
        *(f"| {k} | {cell(v)} |" for k, v in wiring.items()),
    ]


def flatsat_verdicts(runs: dict, rounds, one, wiring: dict) -> list[str]:
    """The target (≤ 3× the same flat-sat in one process, the median of the rounds), then the
    fastest run against the one-process sample, its spacecraft alone, the wiring, the floor."""
    good = [(k, v) for k, v in runs.items() if k.startswith("flat-sat") and v]
    if not good:
        return []
    row, (dist, single, *_) = flat = min(good, key=lambda kv: kv[1][0])  # its row, its figures
    # the single-process side swings 2x from minute to minute on this host: the verdict
    # also takes the fastest of all the run's single-process samples, and judges by the
    # stricter of the two ratios
    flat_single = min(v[1] for _, v in good)
    # single-process Basilisk with the same physics: the same flat-sat in one process (the
    # same trajectory, bit for bit); the spacecraft alone has neither FSW nor ground
    head = (
        "≤ 3× single-process Basilisk with the same physics (the same flat-sat in one "
        "process, nodes/basilisk/reference.flatsat: Basilisk, the FSW's native build "
        "in-process, the ground's Router; the distributed run's trajectory bit for bit)"
    )
    verdicts = []
    if rounds:
        for label, xs in rounds[0].items():
            m = statistics.median(xs)
            verdicts.append(
                f"- target flat-sat {label}, unix, median of {len(xs)} alternating rounds, "
                f"{head}: {m:.2f}× ({min(xs):.2f}–{max(xs):.2f}) — "
                f"{'pass' if m <= 3 else 'MISS'}"
            )
    else:
        verdicts.append(f"- target flat-sat {head}: not measured (the rounds failed) — MISS")
    if one:
        verdicts.append(
            f"  - {row}, the fastest single run: {dist / one[0]:.1f}× the fastest "
            f"one-process sample ({one[0] / one[1] * 1e6:.0f} µs per tick)"
        )
    verdicts.append(
        f"  - against its spacecraft alone (no flight software, no ground, wheels at 0 V): "
        f"{dist / single:.1f}× its own spacecraft-alone run, {dist / flat_single:.1f}× the "
        f"run's fastest ({flat_single:.2f} s)"
    )
    return verdicts + floor_verdicts(wiring, flat_single / flat[1][2] * 1e6)


def floor_verdicts(wiring: dict, us: float) -> list[str]:
    """The wiring and the machine's floor against ``us``, the fastest spacecraft-alone tick."""
    verdicts = []
    wiring_us, floor_us = wiring[WIRING_CPP], wiring[FLOOR_PINNED]
    if wiring_us:
        verdicts.append(
            f"  - the framework alone on its wiring (C++ null nodes): {wiring_us:.0f} µs per "
            f"tick = {wiring_us / us:.1f}× the fastest spacecraft-alone tick ({us:.0f} µs), "
            "before any node does work"
        )
    if floor_us:
        verdicts.append(
            f"  - the machine alone (C processes handing the tick over, pinned as the "
            f"scenario): {floor_us:.0f} µs per tick = {floor_us / us:.1f}× the fastest "
            f"spacecraft-alone tick; with that tick on the path (the spacecraft steps "
            f"between its Tick and its Tock): {(floor_us + us) / us:.1f}×, before the "
            "framework, the routers, the FSW and the ground"
        )
    return verdicts


def closed_loop_verdicts(runs: dict) -> list[str]:
    """(Beside the target) the fastest closed loop against the same in one Basilisk process."""
    loops = [v for k, v in runs.items() if k.startswith("closed loop") and v]
    if not loops:
        return []
    loop = min(loops, key=lambda v: v[0])
    r = loop[0] / loop[1]
    return [
        f"- (beside it) Basilisk closed loop distributed ≤ 3× the same in one process: "
        f"{r:.1f}× — {'pass' if r <= 3 else 'MISS'}"
    ]
