"""``blacklion batch``: real runs of the two-oscillator example (2 s of sim time each)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import run_endpoints

from blacklion import scenario as sc
from blacklion.scenario import ScenarioError

ROOT = Path(__file__).resolve().parent.parent
OSC = ROOT / "examples" / "oscillators"

SCENARIO = f"""
name = "osc"
dt = 0.01
duration = 2.0
seed = 7

[[nodes]]
name = "m1"
router = "oscillator:Mass"
config = {{ me = "m1", other = "m2", x0_m = 1.0 }}
env = {{ PYTHONPATH = "{OSC}" }}

[[nodes]]
name = "m2"
router = "oscillator:Mass"
config = {{ me = "m2", other = "m1", x0_m = 0.0, v0_m_s = 0.0 }}
env = {{ PYTHONPATH = "{OSC}" }}
"""

CHECK = """
[[checks]]
name = "m1 stays below 1.5 m"
expect = "{m1.state:position_m} < 1.5"
"""


def batch(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "blacklion", "batch", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )


def rows(out: Path) -> list[dict]:
    with open(out / "batch.csv") as f:
        return list(csv.DictReader(f))


def ran(out: Path, i: int) -> dict:
    """What run i actually ran (scenario.json, written by the runner)."""
    return json.loads((out / f"run-{i:04d}" / "scenario.json").read_text())


@pytest.mark.slow
def test_runs_in_parallel_with_own_seeds_dispersed_and_deterministic(write_scenario, tmp_path):
    path = write_scenario(
        SCENARIO
        + """
[[batch.dispersions]]
path = "nodes.m1.config.x0_m"
uniform = { low = 0.5, high = 1.5 }

[[batch.dispersions]]
path = "nodes[1].config.v0_m_s"
normal = { std = 0.1 }
"""
    )
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        r = batch(path, "--runs", 3, "--jobs", 2, "--out", out)
        assert r.returncode == 0, r.stderr
    table = rows(a)
    assert [int(r["seed"]) for r in table] == [7, 8, 9]
    assert [r["status"] for r in table] == ["completed"] * 3
    assert sorted(p.name for p in a.glob("run-*")) == ["run-0000", "run-0001", "run-0002"]
    for i, row in enumerate(table):
        s = ran(a, i)
        assert s["seed"] == 7 + i
        x0 = s["nodes"][0]["config"]["x0_m"]
        v0 = s["nodes"][1]["config"]["v0_m_s"]
        assert 0.5 <= x0 < 1.5 and x0 == float(row["nodes.m1.config.x0_m"])
        assert v0 == float(row["nodes[1].config.v0_m_s"]) and v0 != 0.0
        assert s["nodes"][0]["config"]["me"] == "m1"  # the rest of the table is untouched
        rec = f"run-{i:04d}/recording.blr"
        assert (a / rec).read_bytes() == (b / rec).read_bytes()
    assert len({r["nodes.m1.config.x0_m"] for r in table}) == 3
    md = (a / "batch.md").read_text()
    assert "3/3 passed (100 %)" in md and "| wall_s | 3 |" in md
    # another batch seed: other seeds, other values; run i's values do not depend on --runs
    c = tmp_path / "c"
    assert batch(path, "--runs", 1, "--seed", 100, "--out", c).returncode == 0
    assert ran(c, 0)["seed"] == 100
    assert ran(c, 0)["nodes"][0]["config"]["x0_m"] != ran(a, 0)["nodes"][0]["config"]["x0_m"]


def test_failed_check_and_crashed_node_are_rows_and_the_batch_goes_on(write_scenario, tmp_path):
    path = write_scenario(
        SCENARIO
        + CHECK
        + """
[batch]
runs = 3

[[batch.dispersions]]
path = "nodes.m1.config.x0_m"
uniform = { low = 0.5, high = 2.5 }

[[batch.dispersions]]
path = "nodes.m2.config.x0_m"
choice = [0.0, "boom"]      # m2 raises in initialize: a crashed node
"""
    )
    out = tmp_path / "out"
    r = batch(path, "--jobs", 2, "--seed", 10, "--out", out)
    assert r.returncode == 1, r.stderr  # a run failed
    table = rows(out)
    assert len(table) == 3
    kinds = []
    for i, row in enumerate(table):
        cfg = [n["config"] for n in ran(out, i)["nodes"]]
        if cfg[1]["x0_m"] == "boom":
            kinds.append("crash")
            assert row["status"] == "failed"
            assert "'m2'" in row["why"] and "boom" in row["why"], row
        else:
            assert row["status"] == "completed", row
            bad = cfg[0]["x0_m"] >= 1.5
            kinds.append("check failed" if bad else "passed")
            assert row["checks_failed"] == ("1" if bad else "0")
            assert row["failed_checks"] == ("m1 stays below 1.5 m" if bad else "")
    assert sorted(kinds) == ["check failed", "crash", "passed"]  # seed 10 draws one of each
    assert "1/3 passed (33 %)" in (out / "batch.md").read_text()
    # the runs whose node did not crash alone: every run completes, a check failed -> exit 3
    ok = [i for i, k in enumerate(kinds) if k != "crash"]
    text = path.read_text().replace('choice = [0.0, "boom"]', "choice = [0.0]")
    path.write_text(text)
    r = batch(path, "--runs", max(ok) + 1, "--seed", 10, "--out", tmp_path / "checks")
    assert r.returncode == 3, r.stderr


def test_bad_dispersions_name_the_file_and_the_field(write_scenario, tmp_path):
    cases = [
        ('path = "nodes.m3.config.x0_m"\nnormal = { std = 1 }', "batch.dispersions[0].path", "m3"),
        (
            'path = "nodes.m1.config.x1_m"\nnormal = { std = 1 }',
            "batch.dispersions[0].path",
            "x1_m",
        ),
        ('path = "nodes[5].config"\nchoice = [1]', "batch.dispersions[0].path", "out of range"),
        ('path = "dt"\nnormal = { sd = 1 }', "batch.dispersions[0].normal", "std"),
        ('path = "dt"\nuniform = { low = 2, high = 1 }', "batch.dispersions[0].uniform", "low"),
        ('path = "dt"\npoisson = { lam = 1 }', "batch.dispersions[0].poisson", "unknown key"),
        ('path = "dt"', "batch.dispersions[0]", "exactly one"),
        (
            'path = "nodes.m1.config.me"\nnormal = { std = 1 }',
            "batch.dispersions[0].path",
            "number",
        ),
    ]
    for body, field, words in cases:
        path = write_scenario(SCENARIO + "\n[[batch.dispersions]]\n" + body + "\n")
        with pytest.raises(ScenarioError) as e:
            sc.load(path)
        assert e.value.source == str(path) and e.value.field == field, str(e.value)
        assert words in str(e.value)
    # a drawn value the scenario refuses: named by the field it landed in, before any run starts
    path = write_scenario(SCENARIO + '\n[[batch.dispersions]]\npath = "dt"\nchoice = [0.01, -1]\n')
    out = tmp_path / "out"
    r = batch(path, "--runs", 4, "--out", out)
    assert r.returncode == 2
    assert f"{path}: dt: must be > 0" in r.stderr and "run " in r.stderr, r.stderr
    assert not out.exists()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1][0] != "Z"
    except FileNotFoundError:
        return False


def _ignore_sigint():
    """preexec_fn: SIGINT ignored, as a background job (``cmd &`` in a script) inherits it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("how", ["ctrl-c", "ctrl-c-started-ignoring-sigint", "kill-9"])
def test_ctrl_c_or_kill_stops_every_run_and_leaves_no_process(write_scenario, tmp_path, how):
    """ctrl-c-started-ignoring-sigint: the batch started with SIGINT ignored behaves the same
    (before: it ignored the Ctrl-C and its runs went on)."""
    path = write_scenario(SCENARIO.replace("duration = 2.0", "duration = 60.0\npace = 1"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "blacklion", "batch", path, "--runs", "3", "--jobs", "2"]
    p = subprocess.Popen(
        [*cmd, "--out", out],
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=_ignore_sigint if how == "ctrl-c-started-ignoring-sigint" else None,
    )
    try:
        pids: dict[int, list[int]] = {}
        deadline = time.monotonic() + 60
        while len(pids) < 2 and time.monotonic() < deadline:  # both runs have started their nodes
            for i in (0, 1):
                try:
                    d = json.loads((out / f"run-{i:04d}" / "pids.json").read_text())
                except (OSError, ValueError):
                    continue
                if len(d["nodes"]) == 2:
                    pids[i] = [d["controller"], *d["nodes"].values()]  # the run's runner too
            time.sleep(0.05)
        assert len(pids) == 2, "runs did not start"
        if how != "kill-9":
            os.killpg(p.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        else:
            p.kill()  # the batch alone, SIGKILL: its runs learn it from the kernel
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == (130 if how != "kill-9" else -signal.SIGKILL), err
    for pid in [q for v in pids.values() for q in v]:
        deadline = time.monotonic() + 20
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(pid), f"process {pid} left behind"
    for i in (0, 1):
        s = json.loads((out / f"run-{i:04d}" / "summary.json").read_text())
        assert s["status"] == "aborted"
        assert s["error"] == (
            "interrupted by SIGINT" if how != "kill-9" else "interrupted by SIGTERM"
        )
    if how != "kill-9":
        table = rows(out)
        assert [r["status"] for r in table] == ["aborted", "aborted", "not run"]
        assert "interrupted" in table[0]["why"]
    else:
        assert not (out / "run-0002").exists()


def test_variant_then_dispersions_then_validation(write_scenario):
    """build(): the variant is laid over first, then the run's values and seed, then validated."""
    from blacklion import batch as mc

    path = write_scenario(
        SCENARIO
        + """
[variants.light]
nodes = { m1 = { config = { me = "m1", other = "m2", x0_m = 1.0, mass_kg = 0.5 } } }

[[batch.dispersions]]
path = "nodes.m1.config.x0_m"
normal = { mean = 3.0, std = 0.0 }
"""
    )
    data, raw = mc.read_data(path, "light")
    b = mc.validate(raw, str(path), data)
    values = mc.draw(b["dispersions"], data, 5, 2)
    assert values == [3.0] and mc.draw(b["dispersions"], data, 5, 2) == values
    spec = {"index": 2, "scenario": str(path), "variant": "light", "seed": 7, "values": values}
    spec |= {"duration": 0.5, "out": "unused"}
    s = mc.build(spec)
    assert s.name == "osc_light" and s.seed == 7 and s.ticks == 50
    assert s.nodes[0].config == {"me": "m1", "other": "m2", "x0_m": 3.0, "mass_kg": 0.5}
    # parallel runs do not collide: each on its own Unix socket (the local default), or on a
    # free port over tcp
    assert s.controller.transport == "unix" or s.controller.port == 0


def test_a_busy_batch_or_run_directory_is_refused_and_left_alone(write_scenario, tmp_path, procs):
    """A batch holds its directory, and each run its own, from before anything is written
    there to the end: a second batch, or a run into one of its runs, exits 2 naming the holder."""
    from blacklion import recording
    from blacklion.controller.ctl import Client

    path = write_scenario(SCENARIO + "\n[[breakpoints]]\nat = 1.0\n")  # halts there until resumed
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "blacklion", "batch", path, "--runs", "1", "--out", out]
    first = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    procs.append(first)  # killed at the test's end if still running
    run = out / "run-0000"
    run_endpoints(run, first)
    ctl = Client(run, timeout_s=10.0)
    ctl.wait_halted()
    runner_pid = json.loads((run / "summary.json").read_text())["controller_pid"]

    def files():  # the running run rewrites summary.json (a rename: its folder's mtime too)
        return {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} | {
            p: 0 for p in out.rglob("*") if p.is_dir()
        }

    before = files()
    r = batch(path, "--runs", "1", "--out", out)
    assert (r.returncode, r.stderr) == (
        2,
        f"blacklion: {out}: in use by another run (pid {first.pid})\n",
    )
    r = subprocess.run(
        [sys.executable, "-m", "blacklion", "run", path, "--out", run],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (r.returncode, r.stderr) == (
        2,
        f"blacklion: {run}: in use by another run (pid {runner_pid})\n",
    )
    assert {p: m for p, m in files().items() if p.name != "summary.json"} == {
        p: m for p, m in before.items() if p.name != "summary.json"
    }
    assert ctl("resume")["ok"]
    _, err = first.communicate(timeout=60)
    assert first.returncode == 0, err
    assert [r["status"] for r in rows(out)] == ["completed"]
    assert len(recording.load(out / "run-0000")["m1.state"]) == 200
