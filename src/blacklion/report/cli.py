"""The ``blacklion report RUN_DIR`` command."""

from __future__ import annotations

import argparse
import sys


def add_arguments(q: argparse.ArgumentParser) -> None:
    q.add_argument("run_dir", help="a run directory (recording.blr, summary.json, ...)")


def run(args) -> int:
    from blacklion.report import ReportError, generate

    try:
        path = generate(args.run_dir)
    except ReportError as exc:
        print(f"blacklion report: {exc}", file=sys.stderr)
        return 1
    print(f"report: {path}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="blacklion report", description="figures and report.md")
    add_arguments(p)
    return run(p.parse_args(argv))


def after_run(scenario, run_dir, summary: dict) -> int:
    """``blacklion run``'s end for a scenario with a [report] table: write the report of a
    completed run; 0, or 1 if it could not be written (the run directory stays as it is)."""
    if scenario.report is None or summary["status"] != "completed":
        return 0
    from blacklion.report import ReportError, generate

    try:
        path = generate(run_dir, scenario.report)
    except (ReportError, OSError, ValueError, KeyError) as exc:
        print(f"blacklion: report of {run_dir} failed: {exc!r}", file=sys.stderr)
        return 1
    print(f"[blacklion] report: {path}", file=sys.stderr)
    return 0
