"""``blacklion batch``: Monte Carlo runs of one scenario, each with its own seed and dispersions.

Each run is its own ``python -m blacklion.batch --one`` process (its own process tree, free
ports), so a crashed run cannot take the batch down and Ctrl-C reaches every run's runner,
which stops its nodes as usual. The batch writes ``DIR/run-0000`` ... and ``DIR/batch.csv``,
``DIR/batch.md``, ``DIR/batch.json``. Reference: docs/batch.md.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime as _dt
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from blacklion import rundir
from blacklion.batch_runs import (
    EXIT_ABORTED,
    EXIT_CHECKS,
    EXIT_FAILED,
    EXIT_USAGE,
    EngineError,
    _cells,
    _row,
    _signal,
    not_run,
    spawn,
)

# the rest of one run's part (batch_runs.py's): their names stay here too
from blacklion.batch_runs import METRICS as METRICS
from blacklion.batch_runs import clear as clear
from blacklion.batch_runs import summarize as summarize

# the [batch] table is batch_spec.py's (scenario.py checks it on load); its names stay here too
from blacklion.batch_spec import DISTRIBUTIONS as DISTRIBUTIONS
from blacklion.batch_spec import Dispersion as Dispersion
from blacklion.batch_spec import draw, resolve, validate
from blacklion.batch_spec import parse_path as parse_path
from blacklion.fields import ScenarioError


def read_data(path, variant: str | None) -> tuple[dict, dict | None]:
    """The scenario table (with ``variant`` laid over it) and its raw ``[batch]`` table."""
    from blacklion import scenario as sc

    data = sc.read(path)  # parsed once
    sc.from_file(data, path, variant)  # validates everything, [batch] and every variant included
    data = copy.deepcopy(data)
    variants = data.pop("variants", {})
    raw_batch = data.pop("batch", None)
    if variant is not None:
        data = sc.apply_variant(data, variant, variants[variant], str(path))
    return data, raw_batch


def build(spec: dict):
    """The Scenario of one run: its dispersed values and seed set in the TOML data, then
    validated (an error names the file and the field), then the command-line overrides."""
    from blacklion import scenario as sc

    path = spec["scenario"]
    data, raw_batch = read_data(path, spec.get("variant"))
    b = validate(raw_batch or {}, str(path), data)
    data = copy.deepcopy(data)
    for d, v in zip(b["dispersions"], spec["values"], strict=True):
        container, key = resolve(data, d.keys, str(path), d.path)
        container[key] = v
    data["seed"] = spec["seed"]
    try:
        s = sc.from_dict(data, str(path), Path(path).resolve().parent)
    except ScenarioError as exc:
        drawn = ", ".join(
            f"{d.path} = {v!r}" for d, v in zip(b["dispersions"], spec["values"], strict=True)
        )
        raise ScenarioError(
            exc.source, exc.field, f"{str(exc).split(': ', 2)[-1]} (run {spec['index']}: {drawn})"
        ) from None
    s.variant = spec.get("variant")
    if spec.get("duration") is not None:
        s.ticks = sc.run_ticks(s, spec["duration"])
    if s.controller.transport == "tcp":  # parallel runs: each controller takes a free port
        s.controller = dataclasses.replace(s.controller, port=0)
    return s


def run_one(spec_path: Path) -> int:
    """One run of the batch, in its own process: build, run, report; ``blacklion run``'s exit codes."""
    from blacklion import runner
    from blacklion.report.cli import after_run

    spec = json.loads(Path(spec_path).read_text())
    _die_with_batch(spec.get("batch_pid"))
    rundir.adopt(spec.get("lock_fd"), spec["out"])  # held since the batch wrote the spec
    try:
        s = build(spec)
    except ScenarioError as exc:
        print(f"blacklion: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out = Path(spec["out"])
    try:
        summary = runner.run(s, out, quiet=True)
    except rundir.RunDirError as exc:  # the run's "why" in the batch's tables
        print(f"blacklion: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if after_run(s, out, summary):
        return EXIT_FAILED
    if summary["status"] == "completed" and summary.get("checks_failed"):
        return EXIT_CHECKS
    return {"completed": 0, "aborted": EXIT_ABORTED}.get(summary["status"], EXIT_FAILED)


def _die_with_batch(batch_pid: int | None) -> None:
    """The run gets SIGTERM from the kernel if the batch dies however it dies (its runner then
    stops its nodes). Set here, in the run's own process, not in a preexec_fn: the batch has
    threads, and fork + preexec_fn with threads can deadlock."""
    if sys.platform != "linux" or batch_pid is None:
        return
    import ctypes

    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != batch_pid:  # the batch died before the line above
        sys.exit(EXIT_ABORTED)


def main(args) -> int:
    """``blacklion batch``; exit 0 if every run completed and every check passed, 3 if every
    run completed but a check failed, 1 if a run did not complete, 2 bad input, 130 Ctrl-C."""
    path = args.scenario
    try:
        engine = _engine(args)
        data, raw_batch = read_data(path, args.variant)
        b = validate(raw_batch or {}, str(path), data)
        runs = args.runs if args.runs is not None else b["runs"]
        if runs < 1:
            raise ScenarioError("--runs", "", f"must be >= 1 (got {runs})")
        indices = _indices(args.only, runs)
        batch_seed = args.seed if args.seed is not None else data.get("seed", 0)
        name = data.get("name", Path(path).stem)
        out = (
            Path(args.out)
            if args.out
            else Path("runs") / (f"{name}-batch-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}")
        )
        specs = []
        for i in indices:
            spec = {
                "index": i,
                "scenario": str(Path(path).resolve()),
                "variant": args.variant,
                "seed": batch_seed + i,
                "values": draw(b["dispersions"], data, batch_seed, i),
                "duration": args.duration,
                "out": str(out.resolve() / f"run-{i:04d}"),
            }
            build(spec)  # every run's scenario is valid before any starts
            specs.append(spec)
    except ScenarioError as exc:
        print(f"blacklion: {exc}", file=sys.stderr)
        return EXIT_USAGE
    names = [d.path for d in b["dispersions"]]
    try:
        with rundir.locked(out):  # the whole batch: its runs' directories and its tables
            return _batch(out, specs, args, names, str(path), batch_seed, engine)
    except (rundir.RunDirError, EngineError) as exc:
        print(f"blacklion: {exc}", file=sys.stderr)
        return EXIT_USAGE


def _engine(args) -> str:
    """``local`` (J processes here, --jobs) or ``dask`` (the default: a task per run)."""
    engine = getattr(args, "engine", None) or ("local" if args.jobs is not None else "dask")
    if args.jobs is not None and args.jobs < 1:
        raise ScenarioError("--jobs", "", f"must be >= 1 (got {args.jobs})")
    if engine == "dask" and args.jobs is not None:
        raise ScenarioError("--jobs", "", "is the local engine's; on Dask give --workers")
    if engine == "local" and (getattr(args, "scheduler", None) or getattr(args, "ship", None)):
        raise ScenarioError("--engine", "", "local runs here: no --scheduler or --ship")
    workers = getattr(args, "workers", None)
    if workers is not None and workers < 1:
        raise ScenarioError("--workers", "", f"must be >= 1 (got {workers})")
    return engine


def _indices(only: str | None, runs: int) -> list[int]:
    """Every run, or the runs ``--only 3,7`` names (the same seeds and values as in the batch)."""
    if not only:
        return list(range(runs))
    try:
        picked = sorted({int(x) for x in only.split(",")})
    except ValueError:
        raise ScenarioError(
            "--only", "", f"must be run indices like 3 or 3,7 (got {only!r})"
        ) from None
    if picked[0] < 0:
        raise ScenarioError("--only", "", f"run indices are >= 0 (got {only!r})")
    return picked


def finished(spec: dict) -> bool:
    """--resume: the run completed earlier with these very seed and values."""
    run_dir = Path(spec["out"])
    try:
        asked = json.loads((run_dir / "batch-run.json").read_text())
        status = json.loads((run_dir / "summary.json").read_text()).get("status")
    except (OSError, ValueError):
        return False
    same = all(asked.get(k) == spec[k] for k in ("seed", "values", "variant", "duration"))
    return same and status == "completed"


def _batch(out, specs, args, names, path: str, seed: int, engine: str) -> int:
    """Run every spec (but those --resume finds finished), write the tables; the exit code."""
    from blacklion import batch_report
    from blacklion.batch_progress import Progress

    t0 = time.monotonic()
    done = [s for s in specs if args.resume and finished(s)]
    todo = [s for s in specs if s not in done]
    rows = [_row(s, 0, _wall(s), names) for s in done]
    progress = Progress(len(specs), args.quiet, already=rows)
    info = {"engine": engine, "jobs": args.jobs}
    if engine == "local":
        new, interrupted = _run_all(todo, args.jobs or 1, names, progress)
    else:
        from blacklion import batch_dask

        new, interrupted, info = batch_dask.run_all(todo, args, names, progress, out)
    progress.close()
    rows = sorted(rows + new, key=lambda r: r["run"])
    info.update(
        scenario=path,
        variant=args.variant,
        batch_seed=seed,
        duration=args.duration,
        resumed=len(done),
        wall_s=time.monotonic() - t0,
        interrupted=interrupted,
        command="blacklion batch " + " ".join(getattr(args, "argv", []) or [str(path)]),
    )
    summary = batch_report.write(out, rows, info)
    print(
        f"[blacklion] batch: {summary['passed']}/{summary['runs']} passed "
        f"({summary['completed']} completed, {summary['check_failures']} with failed checks) "
        f"-> {out}/batch.md",
        file=sys.stderr,
    )
    if interrupted:
        return EXIT_ABORTED
    if summary["failed"]:
        return EXIT_FAILED
    return EXIT_CHECKS if summary["check_failures"] else 0


def _wall(spec: dict) -> float:
    """A finished run's wall time (its summary's), for a --resume row."""
    try:
        return float(json.loads((Path(spec["out"]) / "summary.json").read_text())["wall_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0


def _run_all(specs: list[dict], jobs: int, names: list[str], progress):
    """The local engine: ``jobs`` run processes at a time on this machine."""
    done: queue.Queue = queue.Queue()
    pending = list(specs)
    active: dict[int, tuple[subprocess.Popen, float, dict]] = {}
    rows: list[dict] = []
    interrupted = False

    def start(spec):
        run_dir = Path(spec["out"])
        try:  # before anything is written there; the run's process takes it over
            lock = rundir.acquire(run_dir)
        except rundir.RunDirError as exc:
            rows.append({**_cells(spec, None, 0.0, names), "status": "failed", "why": str(exc)})
            progress.update(rows[-1])
            return
        try:
            p = spawn({**spec, "worker": "local"}, run_dir, lock)
        finally:
            rundir.release(run_dir)  # the run's process holds it now (the same open file)
        active[spec["index"]] = (p, time.monotonic(), spec)
        threading.Thread(target=lambda: done.put((spec["index"], p.wait())), daemon=True).start()

    def finish(index, rc):
        p, t, spec = active.pop(index)
        rows.append(_row(spec, rc, time.monotonic() - t, names))
        progress.update(rows[-1])

    # SIGINT too: Python leaves it ignored if it was at start (a batch started as a background
    # job, `cmd &` in a script), and Ctrl-C or `kill -INT` must stop the batch either way;
    # each run's process then starts with SIGINT at its default (its handler reset by exec)
    old = {
        sig: signal.signal(sig, signal.default_int_handler)
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        while pending or active:
            while pending and len(active) < jobs:
                start(pending.pop(0))
            try:
                finish(*done.get(timeout=1.0))
            except queue.Empty:
                pass
    except KeyboardInterrupt:
        interrupted = True
        print("[blacklion] batch interrupted: stopping every run", file=sys.stderr, flush=True)
        for p, _, _ in active.values():
            _signal(p, signal.SIGINT)  # the run's runner aborts and stops its nodes
        deadline = time.monotonic() + 20.0
        while active and time.monotonic() < deadline:
            try:
                finish(*done.get(timeout=max(0.01, deadline - time.monotonic())))
            except queue.Empty:
                pass
            except KeyboardInterrupt:
                break
        for p, _, _ in active.values():
            _signal(p, signal.SIGKILL, group=True)  # its nodes then get SIGTERM (PDEATHSIG)
        while active:
            finish(*done.get())
        for spec in pending:
            rows.append(not_run(spec, names))
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return rows, interrupted


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--one":
        sys.exit(run_one(Path(sys.argv[2])))
    print("usage: python -m blacklion.batch --one RUN_DIR/batch-run.json (see blacklion batch)")
    sys.exit(EXIT_USAGE)
