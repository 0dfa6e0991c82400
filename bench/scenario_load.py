"""Scenario load time: every shipped scenario (scenarios/*.toml, examples/*/scenario.toml) and
each of its variants through ``blacklion.scenario.load``, N rounds; prints ms per load.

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
    t0 = time.perf_counter()
    from blacklion import scenario

    imported = time.perf_counter() - t0
    import tomllib

    jobs = []
    for f in files():
        variants = tomllib.loads(f.read_text()).get("variants", {})
        jobs += [(f, None)] + [(f, v) for v in variants]
    t1 = time.perf_counter()
    skipped = []
    for f, v in list(jobs):  # the first load (imports of the node types' config modules)
        try:
            scenario.load(f, v)
        except scenario.ScenarioError as exc:  # e.g. a generated file not built here
            skipped.append(f"{f.relative_to(ROOT)} {v or ''}: {exc}")
            jobs.remove((f, v))
    first = time.perf_counter() - t1
    t2 = time.perf_counter()
    for _ in range(rounds):
        for f, v in jobs:
            scenario.load(f, v)
    per = (time.perf_counter() - t2) / rounds / len(jobs)
    print(
        f"import blacklion.scenario {imported * 1e3:.1f} ms; first pass over {len(jobs)} "
        f"loads {first * 1e3:.1f} ms; then {per * 1e3:.3f} ms per load ({rounds} rounds)"
    )
    for why in skipped:
        print("skipped", why)


if __name__ == "__main__":
    main()
