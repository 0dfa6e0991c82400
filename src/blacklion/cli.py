"""The ``blacklion`` command: run, batch, controller, node, inspect, diff."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import sys
from pathlib import Path

from blacklion.transports import TRANSPORTS

EXIT_FAILED, EXIT_USAGE, EXIT_ABORTED = 1, 2, 130
EXIT_CHECKS = 3  # the run completed, but a [[checks]] check failed (summary.json "checks")
EXIT_COMPARE = 4  # the run completed, but departs from its golden run (summary.json "compare")


def _load_scenario(args, launch: bool = True):
    from blacklion import scenario as sc

    s = sc.load(args.scenario, getattr(args, "variant", None))
    if s.controller.transport_auto and (args.port is not None or not launch):
        # the local default (unix) was chosen for nodes the runner starts; a port, or nodes
        # started by hand (blacklion controller), mean tcp, as before
        s.controller = dataclasses.replace(s.controller, transport="tcp", transport_auto=False)
    if args.pace is not None:
        s.pace = sc.parse_pace(args.pace, "--pace", "")
        sc.wall_per_tick("--pace", "", s.dt_ns, s.pace)
    if args.duration is not None:
        s.ticks = sc.run_ticks(s, args.duration)
    if args.transport:
        s.controller = dataclasses.replace(
            s.controller, transport=args.transport, transport_auto=False
        )
    if args.port is not None:
        s.controller = dataclasses.replace(s.controller, port=sc.port("--port", "", args.port))
    if getattr(args, "compare", None):
        from blacklion.diff.golden import CompareSpec

        s.compare = dataclasses.replace(s.compare or CompareSpec(None), golden=Path(args.compare))
    if s.compare is not None and s.compare.golden is None:
        raise sc.ScenarioError(s.source, "compare.golden", "is required (or give --compare DIR)")
    if s.compare is not None and not (s.compare.golden / "recording.blr").is_file():
        where = "--compare" if getattr(args, "compare", None) else f"{s.source}: compare.golden"
        raise sc.ScenarioError(
            where, "", f"{s.compare.golden}: no recording.blr (not a run directory)"
        )
    return s


def _run(args, launch: bool) -> int:
    from blacklion import runner
    from blacklion.scenario import ScenarioError

    try:
        s = _load_scenario(args, launch)
        runner.cpu_plan(s, launch)  # a CPU this machine lacks: the same usage error
    except ScenarioError as exc:
        print(f"blacklion: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out = Path(args.out) if args.out else runner.default_run_dir(s)
    from blacklion import rundir
    from blacklion.report.cli import after_run  # [report]: figures and report.md

    try:
        with rundir.locked(out):  # the report too: nobody else writes there meanwhile
            summary = runner.run(s, out, launch=launch, quiet=args.quiet)
            report_failed = after_run(s, out, summary)
    except rundir.RunDirError as exc:
        print(f"blacklion: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if report_failed:
        return EXIT_FAILED
    if summary["status"] == "completed" and summary.get("checks_failed"):
        return EXIT_CHECKS
    if summary["status"] == "completed" and not summary.get("compare", {}).get("passed", True):
        return EXIT_COMPARE
    return {"completed": 0, "aborted": EXIT_ABORTED}.get(summary["status"], EXIT_FAILED)


def _node(args) -> int:
    import logging

    from blacklion.delegate import Delegate, run_delegate
    from blacklion.nodes import REGISTRY

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not args.controller or not args.name:
        print(
            "blacklion node: give --controller and --name (or set BLACKLION_CONTROLLER/BLACKLION_NODE_NAME)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    from blacklion import cpp_engine, native

    try:
        engine, why = cpp_engine.choose(args.engine)
    except ValueError as exc:  # from $BLACKLION_ENGINE (--engine has its choices)
        print(f"blacklion node: {exc}", file=sys.stderr)
        return EXIT_USAGE
    spec = args.router
    if args.type:
        if args.type not in REGISTRY:
            print(
                f"blacklion node: unknown --type {args.type!r} (known: {', '.join(sorted(REGISTRY))})",
                file=sys.stderr,
            )
            return EXIT_USAGE
        spec = REGISTRY[args.type].router
    if not spec or ":" not in spec:
        print("blacklion node: give --router module:Class or --type NAME", file=sys.stderr)
        return EXIT_USAGE
    mod, _, cls = spec.partition(":")
    sys.path.insert(0, str(Path.cwd()))
    try:
        router_cls = getattr(importlib.import_module(mod), cls)
    except (ImportError, AttributeError) as exc:
        print(f"blacklion node: cannot load router {spec!r}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    router = router_cls()
    from blacklion import security

    try:
        curve = security.client_curve(args.server_key, args.key)
        token = security.token_from_env(token_file=args.token_file)
    except security.KeyError_ as exc:
        print(f"blacklion node: {exc}", file=sys.stderr)
        return EXIT_USAGE
    logging.getLogger("blacklion.node").info("%s: %s", args.name, why)
    if engine == "cpp":
        try:
            return cpp_engine.run_cpp_delegate(
                router,
                args.controller,
                args.name,
                kind=args.kind,
                connect_timeout_s=args.timeout,
                curve=curve,
                token=token,
            )
        except native.NativeMissing as exc:
            print(f"blacklion node: --engine cpp: {exc}", file=sys.stderr)
            return EXIT_FAILED
    d = Delegate(
        router,
        args.name,
        args.controller,
        kind=args.kind,
        connect_timeout_s=args.timeout,
        curve=curve,
        token=token,
    )
    return run_delegate(d)


def _keys(args) -> int:
    from blacklion import security

    for name in args.names:
        pub, sec = security.create_keys(Path(args.dir), name)
        print(f"{name}: public {pub}  secret {sec}  ({security.public_key(pub).decode()})")
    return 0


def _token(args) -> int:
    from blacklion import security

    path = Path(args.file)
    if path.exists() and not args.force:
        print(f"blacklion token: {path} exists (--force replaces it)", file=sys.stderr)
        return EXIT_USAGE
    try:
        security.write_secret(path, security.new_token())
    except OSError as exc:
        print(f"blacklion token: {path}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"{path}: a new node token (mode 0600); name it in [[nodes]] token_file")
    return 0


def _datasheet(args) -> int:
    """Every problem of the datasheet, ``FILE:LINE: field: what`` (exit 2), or its map."""
    from blacklion.fsw import check

    problems = check.check(args.file)
    for pr in problems:
        print(f"{args.file}:{pr}", file=sys.stderr)
    if problems:
        return EXIT_USAGE
    if args.action == "show":
        print(check.show(args.file))
    elif args.action == "seds":
        from blacklion.fsw import seds

        sys.stdout.write(seds.seds(args.file))
    elif args.action == "xtce":
        from blacklion.fsw import datasheet
        from blacklion.ground import xtce

        if not args.out:
            print("blacklion datasheet xtce: --out FILE is needed", file=sys.stderr)
            return EXIT_USAGE
        print(xtce.write(args.out, datasheet.load(args.file)))
    else:
        print(f"{args.file}: ok")
    return 0


def _inspect(args) -> int:
    from blacklion import recording

    run_dir = Path(args.run_dir)
    sp = run_dir / "summary.json"
    summary = json.loads(sp.read_text()) if sp.exists() else None
    rec = run_dir / "recording.blr"
    try:
        version = recording.format_version(rec) if rec.exists() else None
    except (recording.RecordingError, OSError) as exc:
        print(f"blacklion inspect: {exc}", file=sys.stderr)
        return EXIT_USAGE
    counts = recording.summary(run_dir)
    if args.json:
        print(
            json.dumps(
                {"summary": summary, "recording_format": version, "messages": counts}, indent=2
            )
        )
        return 0
    if summary is None:
        print(f"{run_dir}: no summary.json; recording only")
    elif summary["status"] == "running":
        pid = summary.get("controller_pid")
        alive = pid is not None and Path(f"/proc/{pid}").exists()
        state = "still running" if alive else f"KILLED: its controller (pid {pid}) is gone"
        print(
            f"run {run_dir}  scenario {summary['scenario']}  {state}; "
            f"at least {summary['ticks']}/{summary['ticks_planned']} ticks done "
            f"(as of {summary.get('phase', '?')}); the recording below is complete up to its last tick"
        )
    else:
        from blacklion.runner import seconds  # as the run's final line: ticks/s over that time

        print(f"run {run_dir}  scenario {summary['scenario']}  status {summary['status'].upper()}")
        if summary.get("error"):
            print(f"  error: {summary['error']}")
        print(
            f"  ticks {summary['ticks']}/{summary['ticks_planned']}  sim {summary['sim_time_ns'] / 1e9:g} s  "
            f"ticking {seconds(summary.get('tick_wall_s', 0.0))} s  {summary['ticks_per_s']:.0f} ticks/s  "
            f"RTF {summary['real_time_factor']:.1f}x  wall {summary['wall_s']:.2f} s  "
            f"transport {summary['transport']}"
        )
        print(
            f"  {'node':<16} {'kind':<9} {'status':<10} {'ticks':>7} {'mean step µs':>13} "
            f"{'CPU µs/tick':>12} {'exit':>5}"
        )
        for name, n in summary["nodes"].items():
            ms, cpu = n.get("mean_step_us"), n.get("cpu_us_per_tick")
            print(
                f"  {name:<16} {n.get('kind', ''):<9} {n.get('status', ''):<10} {n.get('ticks', 0) or 0:>7} "
                f"{'' if ms is None else f'{ms:.1f}':>13} {'' if cpu is None else f'{cpu:.0f}':>12} "
                f"{'' if n.get('exit_code') is None else n['exit_code']:>5}"
            )
        if summary.get("cpu"):
            print(f"  controller CPU µs/tick {summary['cpu']['controller_us_per_tick']:.0f}")
        for name, why in summary.get("dropped_nodes", {}).items():
            print(f"  dropped: {name}: {why}")
        for name, n in summary.get("restarts", {}).items():
            print(f"  restarted: {name} ({n}x)")
        for f in summary.get("faults", []):
            print(
                f"  fault {f['id']} ({f['source']}): {json.dumps(f['spec'])}: {f['applied']} changes"
            )
        if summary.get("compare"):
            from blacklion.diff.golden import detail

            c = summary["compare"]
            print(f"  compare: {'passed' if c['passed'] else 'FAILED'}: {detail(c)}")
        if summary.get("checks"):
            bad = [c for c in summary["checks"] if not c["passed"]]
            print(f"  checks: {len(summary['checks']) - len(bad)} passed, {len(bad)} failed")
            for c in bad:
                print(f"    FAILED {c['name']}: {c['detail']}")
        st = summary.get("stats", {})
        extra = {k: st.get(k, 0) for k in ("rate_limited", "auth_denied") if st.get(k)}
        if extra:
            print("  " + ", ".join(f"{k} {v}" for k, v in extra.items()))
        if st.get("rejected_control") or st.get("rejected_data") or st.get("refused_registrations"):
            print(
                f"  rejected: {st.get('rejected_control', 0)} control, {st.get('rejected_data', 0)} data frames; "
                f"{st.get('refused_registrations', 0)} registrations refused"
            )
    if version is not None:
        print(f"  recording {rec} (format version {version})")
    print(f"  {'message':<24} {'publisher':<14} {'count':>7} {'ticks':>13}  subscribers")
    for name, c in counts.items():
        print(
            f"  {name:<24} {c['publisher']:<14} {c['count']:>7} {c['first_tick']:>6}-{c['last_tick']:<6}  "
            f"{', '.join(c['subscribers']) or '(recorder)'}"
        )
    return 0


def _scenario_schema(args) -> int:
    from blacklion import scenario_schema

    try:
        s = scenario_schema.node_config_schema(args.node) if args.node else scenario_schema.schema()
    except KeyError as exc:
        print(f"blacklion scenario schema: {exc.args[0]}", file=sys.stderr)
        return 2
    text = scenario_schema.dumps(s)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


class _VersionAction(argparse.Action):
    """--version, computed only when asked (it loads the compiled Delegate)."""

    def __init__(self, option_strings, dest, **kw):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        from blacklion import doctor

        print(doctor.versions())
        parser.exit()


def _scenario_args(q) -> None:
    q.add_argument("scenario", help="scenario TOML file")
    q.add_argument("--out", help="run directory (default runs/<name>-<time>)")
    q.add_argument("--pace", help="'max' or a real-time factor (1 = real time)")
    q.add_argument("--variant", help="apply the scenario's [variants.<name>] (e.g. yamcs)")
    q.add_argument("--duration", type=float, help="sim seconds (overrides the scenario)")
    q.add_argument("--transport", choices=list(TRANSPORTS))
    q.add_argument("--port", type=int, help="control port for tcp (0 = any free port)")
    q.add_argument("--quiet", action="store_true", help="no progress lines")


def _add_run(sub) -> None:
    q = sub.add_parser("run", help="run a scenario: controller plus every local node")
    _scenario_args(q)
    q.add_argument(
        "--compare",
        metavar="GOLDEN_RUN_DIR",
        help="compare the recording with this golden run at the end (the scenario's [compare] "
        "tolerances apply): exit 4 if it departs beyond tolerance (docs/regression.md)",
    )
    q.set_defaults(handler=lambda args: _run(args, launch=True))
    q = sub.add_parser("controller", help="run only the controller; every node is started by hand")
    _scenario_args(q)
    q.set_defaults(handler=lambda args: _run(args, launch=False))


def _add_node(sub) -> None:
    q = sub.add_parser("node", help="run one Python node against a controller")
    q.add_argument(
        "--controller",
        default=os.environ.get("BLACKLION_CONTROLLER"),
        help="the controller's control endpoint, e.g. tcp://host:5570, ipc://DIR/control or "
        "unix://DIR/control.sock (endpoints.json in the run directory; default "
        "$BLACKLION_CONTROLLER); BLACKLION_SPIN_US sets the node's spin budget",
    )
    q.add_argument(
        "--name", default=os.environ.get("BLACKLION_NODE_NAME"), help="default $BLACKLION_NODE_NAME"
    )
    g = q.add_mutually_exclusive_group()
    g.add_argument("--router", help="module:Class of the Router")
    g.add_argument("--type", help="a registered node type (e.g. null)")
    q.add_argument("--kind", choices=["sync", "async", "listener"])
    q.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the controller")
    q.add_argument(
        "--engine",
        choices=["python", "cpp", "auto"],  # scenario.ENGINES
        default=os.environ.get("BLACKLION_ENGINE") or "auto",
        help="the Delegate under the Router: python, cpp (the C++ Delegate, built by "
        "`make cpp`), or auto: cpp if it is built, else python; default $BLACKLION_ENGINE, "
        "else auto",
    )
    q.add_argument(
        "--server-key",
        help="CURVE: the controller's public key, Z85 or .key file (default $BLACKLION_CURVE_SERVER_KEY)",
    )
    q.add_argument(
        "--key", help="CURVE: this node's .key_secret file (default $BLACKLION_CURVE_KEY)"
    )
    q.add_argument(
        "--token-file",
        help="without CURVE: the file holding this node's token (RUN_DIR/tokens/NAME.token, or "
        "the scenario's token_file; default $BLACKLION_NODE_TOKEN, then $BLACKLION_NODE_TOKEN_FILE)",
    )
    q.set_defaults(handler=_node)


def _add_credentials(sub) -> None:
    q = sub.add_parser("keys", help="create CURVE key pairs (NAME.key public, NAME.key_secret)")
    q.add_argument("dir", help="directory to write the keys into")
    q.add_argument("names", nargs="+", help="one key pair per name, e.g. controller ground sbc")
    q.set_defaults(handler=_keys)
    q = sub.add_parser("token", help="create a node token file for [[nodes]] token_file")
    q.add_argument("file", help="the file to write (mode 0600)")
    q.add_argument("--force", action="store_true", help="replace an existing file")
    q.set_defaults(handler=_token)


def _add_datasheet(sub) -> None:
    q = sub.add_parser(
        "datasheet",
        help="check a board's datasheet; print its register map, it as SEDS XML, or its XTCE",
    )
    q.add_argument("action", choices=["check", "show", "seds", "xtce"])
    q.add_argument("file", help="the datasheet TOML (docs/datasheet.md), e.g. fsw/datasheet.toml")
    q.add_argument("--out", help="xtce: the XTCE mission database to write (for the ground)")
    q.set_defaults(handler=_datasheet)


def _add_after_the_run(sub) -> None:
    """The tools that read a run directory: report, timeline, diff, inspect."""
    from blacklion.diff.cli import add_arguments as diff_args
    from blacklion.report.cli import add_arguments as report_args

    q = sub.add_parser("report", help="figures and report.md from a run directory")
    report_args(q)
    q.set_defaults(handler=_lazy("blacklion.report.cli", "run"))
    q = sub.add_parser(
        "timeline", help="telecommands, their acceptance and the telemetry that followed"
    )
    q.add_argument("run_dir")
    q.add_argument("--json", action="store_true")
    q.set_defaults(handler=_timeline)
    q = sub.add_parser(
        "diff",
        help="compare two runs message by message; exit 0 identical (within tolerance), "
        "1 different, 2 error",
        description="Compare two recordings message by message: per message name the first "
        "tick where they differ, the fields and their values (telemetry by decoded parameter), "
        "within per-field tolerances (docs/regression.md).",
    )
    diff_args(q)
    q.set_defaults(handler=_lazy("blacklion.diff.cli", "run"))
    q = sub.add_parser("inspect", help="summarize a run directory")
    q.add_argument("run_dir")
    q.add_argument("--json", action="store_true")
    q.set_defaults(handler=_inspect)


def _add_ctl(sub) -> None:
    from blacklion.controller.ctl import add_arguments as ctl_args

    q = sub.add_parser(
        "ctl", help="live control of a running controller: halt, step, resume, peek, poke, fault"
    )
    ctl_args(q)
    q.set_defaults(handler=_lazy("blacklion.controller.ctl", "main"))


def _add_batch(sub) -> None:
    q = sub.add_parser(
        "batch",
        help="Monte Carlo: N runs of a scenario on Dask (or locally); `batch report DIR`",
        description="N runs of a scenario, each its own seed and dispersed values, one Dask "
        "task per run (an embedded LocalCluster, or --scheduler); `blacklion batch report "
        "DIR` rewrites DIR/batch.md. Reference: docs/batch.md.",
    )
    q.add_argument("scenario", help="scenario TOML file (its [batch] table: docs/batch.md)")
    q.add_argument("--runs", type=int, help="number of runs (default [batch] runs, else 1)")
    q.add_argument(
        "--engine",
        choices=["dask", "local"],
        help="dask (default: one task per run) or local (--jobs processes here)",
    )
    q.add_argument("--jobs", type=int, help="local engine: runs in parallel (default 1)")
    q.add_argument(
        "--scheduler",
        help="Dask scheduler, e.g. tcp://HOST:8786 (default $BLACKLION_SCHEDULER, else an "
        "embedded LocalCluster)",
    )
    q.add_argument("--workers", type=int, help="embedded cluster: workers (default: the CPUs)")
    q.add_argument(
        "--ship",
        nargs="?",
        const=True,
        metavar="DIR",
        help="send DIR (default the scenario's folder) to the workers and each run directory "
        "back, for workers that do not share this file system",
    )
    q.add_argument("--resume", action="store_true", help="keep the runs that completed before")
    q.add_argument("--only", help="only these runs, e.g. 7 or 3,7 (same seeds and values)")
    q.add_argument(
        "--seed", type=int, help="batch seed: run i gets S + i (default: the scenario's)"
    )
    q.add_argument("--variant", help="apply the scenario's [variants.<name>]")
    q.add_argument("--duration", type=float, help="sim seconds of every run")
    q.add_argument("--out", help="batch directory (default runs/<name>-batch-<time>)")
    q.add_argument("--quiet", action="store_true", help="no line per finished run")
    q.set_defaults(handler=_lazy("blacklion.batch", "main"))


def _add_tools(sub) -> None:
    """ground open, doctor, scenario schema."""
    q = sub.add_parser("ground", help="ground tools: `ground open RUN_DIR` reopens Yamcs on a run")
    q.add_argument("action", choices=["open"])
    q.add_argument("rest", nargs=argparse.REMAINDER, help="RUN_DIR [--node NAME] [--http-port N]")
    q.set_defaults(handler=_ground_open)
    q = sub.add_parser(
        "doctor",
        help="check what this installation can run (compiled modules, qemu, Java, Yamcs, ...); "
        "one line each with the fix, exit 1 if a required part is missing",
    )
    q.add_argument(
        "--root", help="the checkout with the FSW and Yamcs builds (default: found from here)"
    )
    q.set_defaults(handler=_doctor)
    q = sub.add_parser(
        "scenario", help="scenario files: `scenario schema` prints their JSON Schema"
    )
    qs = q.add_subparsers(dest="scenario_cmd", required=True)
    q = qs.add_parser(
        "schema",
        help="the JSON Schema (draft 2020-12) of scenario files, for editors (docs/scenario.md)",
    )
    q.add_argument("--node", metavar="TYPE", help="only the config of this node type")
    q.add_argument("--out", help="write it to this file (default: stdout)")
    q.set_defaults(handler=_scenario_schema)


def _lazy(module: str, function: str):
    """A handler imported when its command runs (``blacklion run`` loads no report code)."""
    return lambda args: getattr(importlib.import_module(module), function)(args)


def _timeline(args) -> int:
    from blacklion import timeline

    return timeline.main([args.run_dir] + (["--json"] if args.json else []))


def _ground_open(args) -> int:
    from blacklion.nodes.yamcs.reopen import main as _open

    return _open(args.rest)


def _doctor(args) -> int:
    from blacklion import doctor

    return doctor.main(args.root)


#: the subcommands, in the order ``blacklion --help`` lists them: each adds its parsers
COMMANDS = (
    _add_run,
    _add_node,
    _add_credentials,
    _add_datasheet,
    _add_after_the_run,
    _add_ctl,
    _add_batch,
    _add_tools,
)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="blacklion", description="Black Lion distributed spacecraft simulation"
    )
    p.add_argument(
        "--version",
        action=_VersionAction,
        help="the package's, the compiled C++ library's and the protocol's version",
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    for add in COMMANDS:
        add(sub)
    return p


def main(argv=None) -> int:
    raw = sys.argv[1:] if argv is None else list(argv)
    if raw[:2] == ["batch", "report"] and len(raw) == 3:  # `blacklion batch report DIR`
        from blacklion import batch_report

        return batch_report.report(raw[2])
    args = parser().parse_args(argv)
    if args.cmd == "batch":
        args.argv = raw[1:]
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
