"""Shared by the benchmark scripts: run a generated scenario, print and record a table."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from blacklion import runner, scenario


def run_nodes(
    name: str, nodes: list[dict], ticks: int, transport: str, controller=None, **tables
) -> dict:
    """Run ``nodes`` (scenario node tables) for ``ticks`` of 1 ms; exit if the run fails.
    ``controller``: more of its table (e.g. ``spin_us``); ``tables``: more of the scenario's
    top level (e.g. ``faults=[...]``)."""
    s = scenario.from_dict(
        {
            "name": name,
            "dt_ns": 1_000_000,
            "ticks": ticks,
            "controller": {
                "transport": transport,
                "port": 0,
                "register_timeout": 120.0,
                **(controller or {}),
            },
            "nodes": nodes,
            **tables,
        },
        "<bench>",
    )
    with tempfile.TemporaryDirectory() as d:
        summary = runner.run(s, Path(d) / "run", quiet=True)
    if summary["status"] != "completed":
        raise SystemExit(f"{name} over {transport} failed: {summary['error']}")
    return summary


def emit(lines: list[str], record: str | None) -> None:
    """Print the table; append it to the markdown file ``record`` if given."""
    text = "\n".join(lines)
    print(text)
    if record:
        with open(record, "a") as f:
            f.write("\n" + text + "\n")


def machine_load(load0: float, t0: float) -> str:
    """The load average at the start (``load0``) and now, and the seconds since ``t0``."""
    return (
        f"Machine load: load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the "
        f"end ({time.time() - t0:.0f} s)"
    )
