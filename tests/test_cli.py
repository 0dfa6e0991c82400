import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, TESTS, run_endpoints


def blacklion(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "blacklion", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=_env(),
    )


def _env(*first) -> dict:
    """A clean environment; PYTHONPATH: ``first``, the test routers, then the caller's (which
    may say which Black Lion is under test)."""
    path = [*map(str, first), str(TESTS), os.environ.get("PYTHONPATH", "")]
    return {"PYTHONPATH": os.pathsep.join(p for p in path if p), "PATH": "/usr/bin:/bin"}


def test_run_and_inspect_the_example(tmp_path):
    out = tmp_path / "run"
    r = blacklion(
        "run",
        str(ROOT / "examples/oscillators/scenario.toml"),
        "--out",
        str(out),
        "--duration",
        "1",
        "--transport",
        "ipc",
    )
    assert r.returncode == 0, r.stderr
    assert "completed: 100 ticks" in r.stderr and "t=" in r.stderr and "ticks/s" in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["transport"] == "ipc"
    assert summary["nodes"]["m1"]["exit_code"] == 0 and summary["messages_recorded"] == 200
    for f in (
        "recording.blr",
        "schema.binpb",
        "topology.json",
        "scenario.toml",
        "scenario.json",
        "logs/m1.log",
    ):
        assert (out / f).exists(), f
    r = blacklion("inspect", str(out))
    assert r.returncode == 0
    assert (
        "status COMPLETED" in r.stdout
        and "m1.state" in r.stdout
        and "m2" in r.stdout
        and "100" in r.stdout
    )
    j = json.loads(blacklion("inspect", str(out), "--json").stdout)
    assert j["messages"]["m1.state"]["count"] == 100 and j["messages"]["m1.state"][
        "subscribers"
    ] == ["m2"]


def test_bad_scenario_exits_2_naming_file_and_field(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(
        'dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\ntype = "null"\nkind = "sometimes"\n'
    )
    r = blacklion("run", str(p))
    assert r.returncode == 2
    assert f"{p}: nodes[0].kind: must be one of sync, async, listener" in r.stderr


def test_bad_override_exits_2(tmp_path):
    r = blacklion("run", str(ROOT / "examples/oscillators/scenario.toml"), "--pace", "fast")
    assert r.returncode == 2 and "--pace" in r.stderr


def test_failed_run_exits_nonzero(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(
        'dt = 0.1\nduration = 1\n[controller]\nport = 0\n[[nodes]]\nname = "a"\nrouter = "routers_for_tests:Reporter"\n'
        f'env = {{ PYTHONPATH = "{TESTS}" }}\nconfig = {{ fail_at = 2 }}\n'
    )
    r = blacklion("run", str(p), "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 1
    assert "boom at tick 2" in r.stderr
    assert json.loads((tmp_path / "run/summary.json").read_text())["status"] == "failed"


def test_missing_router_module_is_reported(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(
        'dt = 0.1\nduration = 1\n[controller]\nport = 0\n[[nodes]]\nname = "a"\nrouter = "no_such_mod:X"\n'
    )
    r = blacklion("run", str(p), "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 1
    assert "node 'a' exited with code 2 before registering" in r.stderr
    assert "cannot load router 'no_such_mod:X'" in (tmp_path / "run/logs/a.log").read_text()


def test_the_local_default_transport_gives_way_to_a_port_or_hand_started_nodes(tmp_path):
    """A scenario without controller.transport runs its local nodes over unix; `--port` or
    `blacklion controller` (every node started by hand) mean tcp; `--transport` wins."""
    import argparse

    from blacklion.cli import _load_scenario

    p = tmp_path / "s.toml"
    p.write_text('dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\ntype = "null"\n')

    def transport(launch=True, **kw):
        a = {"scenario": str(p), "pace": None, "duration": None, "transport": None, "port": None}
        return _load_scenario(argparse.Namespace(**{**a, **kw}), launch).controller.transport

    assert transport() == "unix"
    assert transport(port=0) == "tcp"
    assert transport(launch=False) == "tcp"
    assert transport(transport="ipc") == transport(launch=False, transport="ipc") == "ipc"
    r = blacklion("run", str(p), "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["transport"] == "unix" and summary["endpoints"]["control"].startswith("unix://")


def test_a_node_process_loads_neither_the_report_nor_the_controller():
    """Every `blacklion` command builds the whole argument parser, the report and ctl
    subcommands' included: that must not import the report's numpy and matplotlib, nor the
    controller's loop and the scenario loader, or each of a run's node processes carries them
    (~12 MB and ~0.05 s of start-up each, 256 of them in the scale benchmark)."""
    code = (
        "import sys\n"
        "from blacklion import cli\n"
        "try:\n"
        "    cli.main(['node', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "import blacklion.delegate, blacklion.cpp_engine, blacklion.nodes.null.router\n"
        "heavy = ('numpy', 'matplotlib', 'Basilisk', 'blacklion.controller.loop',"
        " 'blacklion.scenario')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


def _busy_run(tmp_path):
    """`blacklion run` of the oscillators example halted at its breakpoint (1 s: it stays
    running until resumed): (its process, its run directory, a ctl client)."""
    from blacklion.controller.ctl import Client

    osc = ROOT / "examples/oscillators"
    s = tmp_path / "osc.toml"
    s.write_text((osc / "scenario.toml").read_text() + "\n[[breakpoints]]\nat = 1.0\n")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "blacklion", "run", str(s), "--out", str(out), "--quiet"]
    first = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=_env(osc))
    run_endpoints(out, first)
    ctl = Client(out, timeout_s=10.0)
    ctl.wait_halted()
    assert json.loads((out / "summary.json").read_text())["status"] == "running"
    return first, out, ctl


def _files(d):
    return {p: p.stat().st_mtime_ns for p in sorted(d.rglob("*")) if p.name != "summary.json"}


def test_a_second_run_into_a_busy_run_directory_exits_2_and_changes_nothing(procs, tmp_path):
    from blacklion import recording

    first, out, ctl = _busy_run(tmp_path)
    procs.append(first)  # killed at the test's end if still running
    before = _files(out)
    r = blacklion("run", str(ROOT / "examples/oscillators/scenario.toml"), "--out", str(out))
    assert r.returncode == 2, r.stderr
    assert r.stderr == f"blacklion: {out}: in use by another run (pid {first.pid})\n"
    assert _files(out) == before  # nothing written: no scenario copy, no log, no recording
    assert ctl("resume")["ok"]
    _, err = first.communicate(timeout=60)
    assert first.returncode == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["ticks"] == 2000
    assert len(recording.load(out)["m1.state"]) == 2000


EXAMPLE = str(ROOT / "examples/oscillators/scenario.toml")


@pytest.mark.parametrize(
    "args,words",
    [
        (["run", EXAMPLE, "--port", "99999"], "--port: must be 0..65535 (got 99999)"),
        (["run", EXAMPLE, "--port", "-1"], "--port: must be 0..65535 (got -1)"),
        (["run", EXAMPLE, "--duration", "1e400"], "--duration: must be a finite number"),
        (["run", "LATE", "--duration", "1"], "--duration: the run's end (start_time + duration"),
        (["run", EXAMPLE, "--pace", "1e-9"], "--pace: dt / pace is 1e+07 s of wall time"),
        (["batch", EXAMPLE, "--duration", "1e400"], "--duration: must be a finite number"),
    ],
    ids=["port-high", "port-negative", "duration-inf", "duration-past-end", "pace", "batch"],
)
def test_an_override_past_what_a_run_can_take_exits_2_before_the_run(tmp_path, args, words):
    late = tmp_path / "late.toml"  # ends 0.5 s before the largest sim time
    late.write_text(
        'dt = 0.1\nduration = 0.1\nstart_time = 9223372036\n[[nodes]]\nname = "a"\ntype = "null"\n'
    )
    out = tmp_path / "out"
    r = blacklion(*[str(late) if a == "LATE" else a for a in args], "--out", str(out))
    assert r.returncode == 2 and r.stderr.startswith("blacklion: "), r.stderr
    assert r.stderr.count("\n") == 1 and words in r.stderr, r.stderr
    assert not out.exists()


def _contents(d):
    """Every file under ``d`` and what it holds (the run's lock file aside)."""
    return {p: p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file() and p.name != ".lock"}


@pytest.mark.parametrize(
    "cmd,case",
    [
        ("run", "under-proc"),
        ("run", "under-a-file"),
        ("run", "logs-is-a-file"),
        ("run", "scenario-not-utf8"),
        ("batch", "under-proc"),
        ("batch", "under-a-file"),
        ("batch", "scenario-not-utf8"),
    ],
)
def test_an_unusable_run_directory_or_a_scenario_not_utf8_exits_2_in_one_line_and_loses_nothing(
    tmp_path, cmd, case
):
    """Before: a scenario that is not UTF-8, or a run directory whose logs is a file, was a
    traceback (exit 1). The paths fail for root too (chmod would not)."""
    old = tmp_path / "old-run"  # a run directory with a previous run's files
    (old / "logs").mkdir(parents=True)
    (old / "logs" / "m1.log").write_text("old log\n")
    (old / "summary.json").write_text('{"status": "completed"}\n')
    afile = tmp_path / "afile"
    afile.write_text("not a directory\n")
    scenario, out = EXAMPLE, old
    if case == "under-proc":
        out = Path("/proc/blacklion-x")
        words = f"{out}: cannot use as a run directory: "
    elif case == "under-a-file":
        out = afile / "sub"
        words = f"{out}: cannot use as a run directory: Not a directory"
    elif case == "logs-is-a-file":
        old = tmp_path / "logs-a-file"
        old.mkdir()
        (old / "logs").write_text("a file in the way\n")
        out = old
        words = f"{out}: cannot use as a run directory: {out}/logs: File exists"
    else:
        scenario = tmp_path / "latin1.toml"
        scenario.write_bytes(b"\xff\xfe" + 'name = "caf\xe9"\n'.encode("latin-1"))
        words = f"{scenario}: not UTF-8 text (byte 0xff at offset 0)"
    before = _contents(tmp_path)
    r = blacklion(cmd, str(scenario), "--out", str(out), "--duration", "0.1")
    assert (r.returncode, r.stderr.count("\n")) == (2, 1), r.stderr
    assert r.stderr.startswith(f"blacklion: {words}"), r.stderr
    assert _contents(tmp_path) == before  # nothing changed, nothing lost
    assert not Path("/proc/blacklion-x").exists()


def test_a_run_secret_that_cannot_be_written_is_a_one_line_error(tmp_path):
    out = tmp_path / "run"
    (out / "ctl.token").mkdir(parents=True)  # in the way of the ctl channel's credential
    r = blacklion("run", EXAMPLE, "--out", str(out), "--duration", "0.1")
    assert (r.returncode, r.stderr.count("\n")) == (2, 1), r.stderr
    assert r.stderr.startswith(f"blacklion: {out}: cannot use as a run directory: "), r.stderr
    assert "ctl.token" in r.stderr and (out / "ctl.token").is_dir()


def test_a_scenario_run_again_from_its_run_directory_s_copy_completes(tmp_path):
    """``blacklion run RUN_DIR/scenario.toml --out RUN_DIR`` (before: a SameFileError
    traceback from copying the scenario onto itself)."""
    out = tmp_path / "run"
    out.mkdir()
    s = out / "scenario.toml"
    text = 'dt = 0.1\nduration = 0.5\n[[nodes]]\nname = "a"\ntype = "null"\n'
    s.write_text(text)
    r = blacklion("run", str(s), "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    assert s.read_text() == text
    assert json.loads((out / "summary.json").read_text())["ticks"] == 5


def test_the_final_line_s_ticks_per_s_are_over_the_ticking_time_it_prints(tmp_path):
    """Before: "in 0.08 s wall (4394 ticks/s)" for 100 ticks: the wall time was the whole
    run's, the rate over the ticking only. Now both numbers are the ticking's, as in
    summary.json (tick_wall_s, ticks_per_s); the whole run's wall time (wall_s) beside them."""
    import re

    out = tmp_path / "run"
    r = blacklion("run", EXAMPLE, "--out", str(out), "--duration", "5", "--transport", "unix")
    assert r.returncode == 0, r.stderr
    line = [ln for ln in r.stderr.splitlines() if ln.startswith("[blacklion] completed: ")][-1]
    m = re.fullmatch(
        r"\[blacklion\] completed: (\d+) ticks, sim \S+ s in (\d+(?:\.(\d+))?) s of ticking "
        r"\((\d+) ticks/s; (\d+\.\d\d) s wall in all\), \d+ messages recorded -> .*",
        line,
    )
    assert m, line
    ticks, secs, rate, wall = int(m[1]), float(m[2]), int(m[4]), float(m[5])
    half = 0.5 * 10 ** -len(m[3] or "")  # half the last digit printed
    assert ticks == 500 and secs > 10 * half  # precise to better than 5 %
    assert ticks / (secs + half) - 0.5 <= rate <= ticks / (secs - half) + 0.5, line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] == ticks
    assert abs(summary["tick_wall_s"] - secs) <= half + 1e-9, (summary["tick_wall_s"], line)
    assert f"{summary['ticks_per_s']:.0f}" == m[4]
    assert (
        abs(summary["wall_s"] - wall) <= 0.005 + 1e-9
        and summary["wall_s"] >= summary["tick_wall_s"]
    )


def test_sigint_aborts_a_run_started_with_sigint_ignored(tmp_path):
    """A run started as a background job (SIGINT ignored, as `cmd &` in a script leaves it)
    is aborted by SIGINT as one started from a terminal: the runner installs its own handler."""
    import signal

    s = tmp_path / "slow.toml"
    s.write_text((ROOT / "examples/oscillators/scenario.toml").read_text().replace('"max"', "1"))
    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "blacklion", "run", str(s), "--out", str(out), "--quiet"],
        stderr=subprocess.PIPE,
        text=True,
        env=_env(ROOT / "examples/oscillators"),
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if json.loads((out / "summary.json").read_text()).get("ticks", 0) >= 3:
                    break
            except (OSError, ValueError):
                pass
            assert p.poll() is None and time.monotonic() < deadline, p.stderr.read()
            time.sleep(0.05)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "aborted" and summary["error"] == "interrupted by SIGINT"
