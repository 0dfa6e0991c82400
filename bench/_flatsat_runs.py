"""The flat-sat and the Basilisk closed loop timed for bench/ring.py's flatsat part: the
scenario distributed at maximum pace (with its CPU per tick), its spacecraft alone, the same
flat-sat in one process (alone and in alternating rounds against the distributed runs), the
closed loop against one Basilisk simulation, and the machine's hand-over floor under it."""

from __future__ import annotations

import time
from pathlib import Path

from _lockstep import CPP_NULL_NODE


def _scenario_run(
    name: str,
    transport: str | None,
    spin_us: float,
    variant: str | None = None,
    pinned: bool = True,
):
    """scenarios/NAME.toml (with ``variant`` laid over) at maximum pace over ``transport``
    (None: as shipped); ``pinned=False``: every ``cpus`` cleared (the scheduler places all)."""
    import tempfile
    from pathlib import Path

    from blacklion import runner, scenario

    path = Path(__file__).resolve().parent.parent / "scenarios" / f"{name}.toml"
    sc = scenario.load(path, variant)
    if transport:
        sc.controller.transport = transport
    sc.controller.spin_us = spin_us
    if not pinned:
        sc.controller.cpus = None
        for n in sc.nodes:
            n.cpus = None
    with tempfile.TemporaryDirectory() as d:
        summary = runner.run(sc, Path(d) / "run", quiet=True)
    if summary["status"] != "completed":
        raise SystemExit(f"{name} failed: {summary['error']}")
    return sc, summary


def cpu_per_tick(summary: dict) -> dict[str, float | None]:
    """The run's CPU µs per tick: the controller and each node (with what it started, e.g.
    qemu-ppc under the SBC node), from summary.json (src/blacklion/cpu.py)."""
    out = {"controller": summary.get("cpu", {}).get("controller_us_per_tick")}
    for name, n in summary["nodes"].items():
        out[name] = n.get("cpu_us_per_tick")
    return out


HANDOVER_FLOOR = CPP_NULL_NODE.parent / "blacklion-handover-floor"


def handover_floor_us(ticks: int, pinned: bool = True, spin: bool = False) -> float:
    """The machine's own floor under the flat-sat: µs per tick of its hand-overs alone, C
    processes that do nothing else (cpp/bench/handover_floor.cpp): a controller writing 64
    bytes to three nodes and waiting for their answers, the flight computer's node relaying
    them to a child process first (its FSW's doorbell). ``pinned``: each process on the first
    CPU of its CPU group in scenarios/flatsat.toml (runner.cpu_plan), the FSW's child on the
    flight computer's; ``spin``: every wait polls and yields instead of sleeping."""
    import json
    import subprocess

    from blacklion import runner, scenario

    if not HANDOVER_FLOOR.exists():
        raise SystemExit(f"{HANDOVER_FLOOR} is missing: make cpp")
    path = Path(__file__).resolve().parent.parent / "scenarios" / "flatsat.toml"
    plan = runner.cpu_plan(scenario.load(path)) if pinned else {}
    # the floor's processes: controller, sc, sbc, gs, then the sbc's child (its FSW)
    order = ("controller", "sc", "sbc", "gs", "sbc")
    cmd = [str(HANDOVER_FLOOR), "--ticks", str(ticks), "--nodes", "3", "--relay", "1"]
    if plan:
        cmd += ["--cpus", ",".join(str(plan[k][0]) if k in plan else "-1" for k in order)]
    if spin:
        cmd.append("--spin")
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=True)
    return json.loads(out.stdout)["us_per_tick"]


def flatsat_s(
    transport: str | None = None,
    spin_us: float = 0,
    variant: str | None = None,
    pinned: bool = True,
):
    """scenarios/flatsat.toml at maximum pace (ticking wall time) and its spacecraft alone:
    the same Basilisk configuration stepped from Python as many ticks, wheels at 0 V (the
    fastest of three: one sample of a quarter second swung 2x on this host)."""
    from blacklion.nodes.basilisk.config import parse
    from blacklion.nodes.basilisk.sim import SpacecraftModel, SpacecraftSim, derive_seeds

    sc, summary = _scenario_run("flatsat", transport, spin_us, variant, pinned)
    ticks, dt = summary["ticks"], summary["dt_ns"]
    spec = next(n for n in sc.nodes if n.type == "basilisk")
    cfg = parse(dict(spec.config))
    best = float("inf")
    for _ in range(3):
        sim = SpacecraftSim(cfg, dt, derive_seeds(1, SpacecraftModel.seeds_needed(cfg)))
        sim.initialize()
        zero = [0.0] * sim.model.n_wheels
        t0 = time.perf_counter()
        for k in range(ticks):
            sim.model.set_voltage(zero, k * dt)
            sim.step_to((k + 1) * dt)
        best = min(best, time.perf_counter() - t0)
    return summary["tick_wall_s"], best, ticks, cpu_per_tick(summary)


def flatsat_one_process_s() -> tuple[float, int, dict[str, float]]:
    """scenarios/flatsat.toml in one process and one thread (``reference.flatsat``: the
    spacecraft stepped from Python, the FSW's native build called in-process, the ground
    station's Router called directly; the distributed run's trajectory bit for bit,
    tests/test_flatsat.py): the tick loop's wall time, the ticks, and its parts (spacecraft,
    fsw, ground) in seconds."""
    from blacklion import scenario
    from blacklion.nodes.basilisk import reference

    root = Path(__file__).resolve().parent.parent
    library = root / "fsw" / "build" / "native" / "libblacklion-fsw.so"
    sc = scenario.load(root / "scenarios" / "flatsat.toml")
    timing: dict = {}
    reference.flatsat(sc, library, timing)
    return timing["ticking_s"], sc.ticks, timing["parts_s"]


# the flat-sat target's rounds: (label, variant) of scenarios/flatsat.toml as shipped (unix)
FLAT_CONFIGS = (("as shipped (PowerPC FSW under qemu-ppc)", None), ("native FSW", "native"))


def flatsat_rounds(rounds: int) -> tuple[dict[str, list[float]], list[tuple]]:
    """The flat-sat target in alternating rounds: the flat-sat in one process is timed before
    and after one distributed run of each FLAT_CONFIGS, and each ratio divides by the mean of
    the two (runs seconds apart, on a host whose speed drifts from minute to minute). Returns
    the ratios per configuration and every one-process sample."""
    ratios: dict[str, list[float]] = {label: [] for label, _ in FLAT_CONFIGS}
    before = flatsat_one_process_s()
    ones = [before]
    for _ in range(rounds):
        dist = {label: flatsat_s("unix", 0, variant)[0] for label, variant in FLAT_CONFIGS}
        after = flatsat_one_process_s()
        ones.append(after)
        for label, d in dist.items():
            ratios[label].append(d / ((before[0] + after[0]) / 2))
        before = after
    return ratios, ones


def closed_loop_s(transport: str | None = None, spin_us: float = 0) -> tuple:
    """scenarios/bsk_closed_loop.toml (Basilisk spacecraft + Basilisk's flight algorithms, two
    nodes) at maximum pace, and the same modules in ONE Basilisk simulation with the same
    one-tick exchange delay (``reference.closed_loop``, which also reads the state each tick):
    the tick loops alone on both sides, set-up and imports left out."""
    from blacklion.nodes.basilisk import reference
    from blacklion.protocol.controller import node_seed

    sc, summary = _scenario_run("bsk_closed_loop", transport, spin_us)
    ticks, dt = summary["ticks"], summary["dt_ns"]
    i_sc, spec = next((i, n) for i, n in enumerate(sc.nodes) if n.type == "basilisk")
    fsw = next(n for n in sc.nodes if n.type == "bsk_fsw")
    timing = {}
    seed = node_seed(sc.seed, i_sc)
    reference.closed_loop(dict(spec.config), dict(fsw.config), dt, ticks, seed, timing=timing)
    return summary["tick_wall_s"], timing["ticking_s"], ticks, cpu_per_tick(summary)
