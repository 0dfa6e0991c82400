"""Scenario load time: every shipped scenario (scenarios/*.toml, examples/*/scenario.toml) and
each of its variants through ``blacklion.scenario.load``, N rounds; prints CPU ms per load
(process time, as the host may be shared), and ``from_dict`` of the scenario's own tables.

    python bench/scenario_load.py [ROUNDS]

Compare two trees in alternating rounds (the same interpreter, a fresh process per round):
    for i in 1 2 3; do PYTHONPATH=A/src python bench/scenario_load.py; \
                       PYTHONPATH=B/src python bench/scenario_load.py; done
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def files() -> list[Path]:
    return sorted(ROOT.glob("scenarios/*.toml")) + sorted(ROOT.glob("examples/*/scenario.toml"))


def main() -> None:
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    t0 = time.process_time()
    from blacklion import scenario

    imported = time.process_time() - t0
    import tomllib

    jobs = []
    for f in files():
        variants = tomllib.loads(f.read_text()).get("variants", {})
        jobs += [(f, None)] + [(f, v) for v in variants]
    t1 = time.process_time()
    skipped = []
    for f, v in list(jobs):  # the first load (imports of the node types' config modules)
        try:
            scenario.load(f, v)
        except scenario.ScenarioError as exc:  # e.g. a generated file not built here
            skipped.append(f"{f.relative_to(ROOT)} {v or ''}: {exc}")
            jobs.remove((f, v))
    first = time.process_time() - t1
    t2 = time.process_time()
    for _ in range(rounds):
        for f, v in jobs:
            scenario.load(f, v)
    per = (time.process_time() - t2) / rounds / len(jobs)
    print(
        f"import blacklion.scenario {imported * 1e3:.1f} ms; first pass over {len(jobs)} "
        f"loads {first * 1e3:.1f} ms; then {per * 1e3:.3f} ms per load ({rounds} rounds)"
    )
    # the scenario's own tables alone: 16 null nodes (a config with no checks of its own),
    # [controller], [[pokes]], [[breakpoints]]; the best of 5 rounds of 200 from_dict calls
    data = {
        "dt": 0.01,
        "duration": 10,
        "controller": {"transport": "tcp", "port": 0, "tock_timeout": 2},
        "recording": {"names": ["n0.out"]},
        "nodes": [{"name": f"n{i}", "type": "null", "env": {"A": "b"}} for i in range(16)],
        "pokes": [{"tick": 3, "node": "n1", "variable": "x", "value": 1.5}],
        "breakpoints": [{"at": 1}, {"message": "n0.out", "field": "x", "op": ">", "value": 1}],
    }
    best = min(_time(scenario.from_dict, data) for _ in range(5))
    print(f"from_dict of 16 null nodes: {best * 1e6:.0f} µs (best of 5 rounds of 200)")
    for why in skipped:
        print("skipped", why)


def _time(fn, data, n: int = 200) -> float:
    t = time.process_time()
    for _ in range(n):
        fn(data, "bench.toml")
    return (time.process_time() - t) / n


if __name__ == "__main__":
    main()
