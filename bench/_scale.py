"""bench/ring.py's scale part: Black Lion null-node rings up to 256 nodes (Python nodes; on
unix+spin also C++ nodes, the Python Delegate, new interpreters), the cost per tick per node,
and its targets (256 nodes complete a run; the cost per node stays flat as N grows)."""

from __future__ import annotations

from _lockstep import BEST, Part, blacklion_us_per_step, cell, measure, ring

# "cost per tick per node stays flat as N grows": the largest per-node cost over N = 16..256
# at most this many times the smallest (the issue gives no number)
FLAT_X = 2.0


def configs(spin_us: float) -> tuple[tuple[str, float, bool, bool, str | None], ...]:
    """(transport, spin_us, C++ nodes, forked, engine) of each scale run at one N."""
    # the C++ null node beside the Python one: the framework's own cost per node,
    # without a Python interpreter per node sharing the two cores and their caches
    # and the Python nodes started as new interpreters (BLACKLION_FORK=0) beside
    # forked from the run's fork server (the default): the run's start-up
    # and the Python nodes on the Python Delegate beside the default engine
    return (
        ("ipc", 0, False, True, None),
        ("tcp", 0, False, True, None),
        ("unix", spin_us, False, True, None),
        ("unix", spin_us, False, True, "python"),
        ("unix", spin_us, False, False, None),
        ("unix", spin_us, True, True, None),
    )


def scale_part(a, fd_limit: int) -> Part:
    """Each of --scale's ring sizes in every configuration, --scale-steps ticks."""
    rows = []  # scale: (N, label, µs per tick, run s)
    for n in [int(x) for x in a.scale.split(",")]:
        for t, spin, cpp, fork, engine in configs(a.spin):
            label = (
                (f"{t}+spin" if spin else t)
                + (" C++ nodes" if cpp else "")
                + (f" engine {engine}" if engine else "")
                + ("" if fork else " new interpreters")
            )
            timing: dict = {}
            us = measure(
                f"scale N={n} {label}",
                blacklion_us_per_step,
                n,
                ring(n),
                t,
                a.scale_steps,
                spin_us=spin,
                cpp=cpp,
                fork=fork,
                engine=engine,
                timing=timing,
            )
            rows.append((n, label, us, timing.get("run_s")))
            print(f"scale N={n} {label}: {cell(us)} µs/tick", flush=True)
    return Part(scale_table(rows, a.scale_steps, fd_limit), {"scale": scale_verdicts(rows)})


def scale_table(rows: list[tuple], steps: int, fd_limit: int) -> list[str]:
    lines = [
        "",
        "Scale, Black Lion null-node ring (Python nodes unless C++ nodes, batched ticks; "
        "Python nodes forked from the run's fork server unless new interpreters, on the "
        "default engine unless engine python), "
        f"{steps} ticks, open-file limit {fd_limit}; run s = the whole run, "
        "start-up and stop included",
        "",
        "| N | transport | µs/tick | µs per tick per node | run s |",
        "|---:|---|---:|---:|---:|",
    ]
    for n, t, us, run_s in rows:
        run = f"{run_s:.1f}" if run_s is not None else "failed"
        lines.append(f"| {n} | {t} | {cell(us)} | {cell(us and us / n)} | {run} |")
    return lines


def scale_verdicts(rows: list[tuple]) -> list[str]:
    if not rows:
        return []
    top = max(n for n, *_ in rows)
    done = [t for n, t, us, _ in rows if n == top and us]
    verdict = ("pass" if done else "MISS") if top >= 256 else "not measured: --scale up to 256"
    verdicts = [
        f"- target scale: 256 nodes complete a run: {top} nodes completed in {len(done)} of "
        f"{sum(1 for n, *_ in rows if n == top)} configurations — {verdict}"
    ]
    best = BEST.removeprefix("Black Lion ")  # the scale table's label for it
    for label in (best, f"{best} engine python", f"{best} C++ nodes"):
        per = [(n, us / n) for n, t, us, _ in rows if t == label and us and n >= 16]
        if len(per) > 1:
            lo, hi = min(v for _, v in per), max(v for _, v in per)
            line = (
                f"µs per tick per node, {label}, N = "
                + ", ".join(f"{n}: {v:.0f}" for n, v in per)
                + f" (largest / smallest {hi / lo:.2f}×)"
            )
            if label != best:
                verdicts.append(f"  - {line}")
                continue
            # the issue sets no number for "flat": within FLAT_X over N = 16..256 (16 times
            # the nodes) is this bench's reading; a per-node cost that grew with N would
            # give up to 16×
            span = max(n for n, _ in per) // min(n for n, _ in per)
            verdicts.append(
                f"- target scale, flat: {line}, within {FLAT_X:g}× over {span}× the "
                f"nodes — {'pass' if hi / lo <= FLAT_X else 'MISS'}"
            )
    runs_top = {t: r for n, t, us, r in rows if n == top and r is not None}
    slow = f"{best} new interpreters"
    if best in runs_top and slow in runs_top:
        verdicts.append(
            f"  - the {top}-node run from start to end: {runs_top[best]:.1f} s with its "
            f"Python nodes forked, {runs_top[slow]:.1f} s as new interpreters"
        )
    return verdicts
