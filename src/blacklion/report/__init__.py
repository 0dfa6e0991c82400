"""The run report: figures and report.md from a run directory (``blacklion report RUN_DIR``).

Written at the end of ``blacklion run`` for a scenario with a ``[report]`` table; see
README.md in this folder and docs/flatsat.md."""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["ReportError", "generate"]


def __getattr__(name: str):
    """``ReportError`` on first use: importing this package (as every ``blacklion`` command
    does, for the ``report`` subcommand's arguments) must not load numpy and matplotlib —
    each node process of a run would carry them (~10 MB, ~0.15 s of start-up)."""
    if name == "ReportError":
        from blacklion.report.data import ReportError

        return ReportError
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


FILES = (
    "attitude.png",
    "messages.png",
    "errors.png",
    "wheels.png",
    "timeline.png",
    "report.md",
    "report.json",
)


def generate(run_dir, config: dict | None = None) -> Path:
    """Write the figures, report.json and report.md into ``run_dir``; returns report.md's path.

    ``config`` is a [report] table (defaults filled in); None = the run's own (scenario.json)."""
    from blacklion.report import figures, markdown, metrics
    from blacklion.report.data import read

    run_dir = Path(run_dir)
    run = read(run_dir, config)
    m = metrics.compute(run)
    figs = {
        "attitude": figures.attitude(run, m, run_dir / "attitude.png"),
        "messages": figures.messages(run, run_dir / "messages.png"),
        "errors": figures.errors(run, m, run_dir / "errors.png"),
        "wheels": figures.wheels(run, m, run_dir / "wheels.png"),
        "timeline": figures.timeline(run, m, run_dir / "timeline.png"),
    }
    m["figures"] = {k: v.name for k, v in figs.items() if v is not None}
    (run_dir / "report.json").write_text(json.dumps(m, indent=2, default=float) + "\n")
    path = run_dir / "report.md"
    path.write_text(markdown.render(m))
    return path
