"""``blacklion batch`` on Dask: a real scheduler and workers (loopback), the embedded
LocalCluster, the tables and the report, --resume, and one recording wherever a run ran."""

from __future__ import annotations

import hashlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_batch import CHECK, SCENARIO, _alive, rows

pytestmark = pytest.mark.timeout(180)  # real clusters on 2 shared cores

DASK = Path(sys.executable).parent / "dask"
DISPERSED = """
[[batch.dispersions]]
path = "nodes.m1.config.x0_m"
uniform = { low = 0.5, high = 2.0 }
"""


def batch(*args, timeout=150) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "blacklion", "batch", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def _wait_file(path: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, f"{proc.args[:2]} exited {proc.returncode}"
        assert time.monotonic() < deadline, f"{path} never written"
        time.sleep(0.05)


@pytest.fixture
def cluster(tmp_path):
    """``dask scheduler`` and two ``dask worker`` processes (one thread each, no nanny: a
    worker is one process, so killing it is a worker lost), on 127.0.0.1; all killed after."""
    from distributed import Client

    procs: list[subprocess.Popen] = []
    sched_file = tmp_path / "scheduler.json"
    loop = ["--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    try:
        procs.append(
            subprocess.Popen(
                [DASK, "scheduler", "--port", "0", "--scheduler-file", sched_file, *loop], **quiet
            )
        )
        _wait_file(sched_file, procs[0])
        for name in ("w1", "w2"):
            cmd = [DASK, "worker", "--scheduler-file", sched_file, "--name", name]
            cmd += ["--nthreads", "1", "--no-nanny", "--local-directory", tmp_path / name, *loop]
            procs.append(subprocess.Popen(cmd, **quiet))
        with Client(scheduler_file=str(sched_file), timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
            workers = {w["name"]: a for a, w in c.scheduler_info()["workers"].items()}
            address = c.scheduler.address
        yield {"address": address, "workers": workers, "w1": procs[1], "w2": procs[2]}
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.kill()
            p.wait()


def _started(out: Path, i: int) -> dict | None:
    """Run i's worker and process ids once its nodes are up, else None."""
    try:
        asked = json.loads((out / f"run-{i:04d}" / "batch-run.json").read_text())
        pids = json.loads((out / f"run-{i:04d}" / "pids.json").read_text())
    except (OSError, ValueError):
        return None
    if len(pids.get("nodes", {})) != 2:
        return None
    return {"worker": asked["worker"], "pids": [pids["controller"], *pids["nodes"].values()]}


def _gone(pids: list[int]) -> None:
    for pid in pids:
        deadline = time.monotonic() + 20
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(pid), f"process {pid} left behind"


@pytest.mark.slow
def test_a_killed_worker_s_runs_are_retried_on_the_other_and_the_table_is_complete(
    write_scenario, tmp_path, cluster
):
    import pyarrow.parquet as pq

    # 2 s of sim time at real time: a run is still going when its worker is killed
    path = write_scenario(SCENARIO.replace("seed = 7", "seed = 7\npace = 1") + CHECK + DISPERSED)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "blacklion", "batch", path, "--runs", "4", "--out", out]
    p = subprocess.Popen(
        [*cmd, "--scheduler", cluster["address"]], stderr=subprocess.PIPE, text=True
    )
    try:
        victim, deadline = None, time.monotonic() + 60
        while victim is None and time.monotonic() < deadline:
            for i in range(4):
                s = _started(out, i)
                if s and s["worker"] == cluster["workers"]["w1"]:
                    victim = (i, s)
                    break
            time.sleep(0.05)
        assert victim, f"no run started on w1: {sorted(out.rglob('*'))}"
        cluster["w1"].kill()  # SIGKILL: the worker is lost mid-run
        cluster["w1"].wait()
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    i, killed = victim
    _gone(killed["pids"])  # the killed attempt's runner and nodes (SIGTERM from the kernel)
    assert p.returncode in (0, 3), err
    table = rows(out)
    assert [int(r["run"]) for r in table] == list(range(4))
    assert {r["status"] for r in table} == {"completed"}, table
    assert table[i]["worker"] == cluster["workers"]["w2"]  # retried on the other
    assert "Dask dashboard: http://127.0.0.1:" in err
    t = pq.read_table(out / "batch.parquet").to_pylist()
    assert [r["run"] for r in t] == list(range(4)) and len(t) == 4
    for r in t:
        assert r["check.m1 stays below 1.5 m"] in ("passed", "failed")
        x0 = r["nodes.m1.config.x0_m"]
        value = r["check.m1 stays below 1.5 m.value"]  # m1's position when it was decided:
        if x0 >= 1.5:  # the first sample (it starts there), or
            assert r["check.m1 stays below 1.5 m"] == "failed" and value == x0
        else:  # the last one, at the run's end
            assert r["check.m1 stays below 1.5 m"] == "passed" and value < 1.5
        assert r["wall_s"] > 0 and r["seed"] == 7 + r["run"]
    # the retried run's recording is the one it makes alone, locally
    alone = tmp_path / "alone"
    r = batch(path, "--only", i, "--engine", "local", "--out", alone)
    assert r.returncode in (0, 3), r.stderr
    rec = f"run-{i:04d}/recording.blr"
    assert md5(out / rec) == md5(alone / rec)


@pytest.mark.slow
def test_one_recording_locally_embedded_shipped_and_alone(write_scenario, tmp_path, cluster):
    path = write_scenario(SCENARIO + DISPERSED)
    ways = {
        "local": ["--engine", "local", "--jobs", "2"],
        "embedded": ["--workers", "2"],
        "shipped": ["--scheduler", cluster["address"], "--ship"],
    }
    for name, flags in ways.items():
        r = batch(path, "--runs", 3, *flags, "--out", tmp_path / name)
        assert r.returncode == 0, (name, r.stderr)
    r = batch(path, "--only", 2, "--engine", "local", "--out", tmp_path / "alone")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "alone").glob("run-*")) == ["run-0002"]
    for i in range(3):
        rec = f"run-{i:04d}/recording.blr"
        sums = {name: md5(tmp_path / name / rec) for name in ways}
        if i == 2:
            sums["alone"] = md5(tmp_path / "alone" / rec)
        assert len(set(sums.values())) == 1, (i, sums)
    # shipped: the workers ran their own copy of the scenario's folder, and sent the run back
    asked = json.loads((tmp_path / "shipped" / "run-0000" / "batch-run.json").read_text())
    assert str(tmp_path / "w1") in asked["scenario"] or str(tmp_path / "w2") in asked["scenario"]
    assert asked["worker"] in cluster["workers"].values()
    assert [r["status"] for r in rows(tmp_path / "shipped")] == ["completed"] * 3


@pytest.mark.slow
def test_resume_keeps_finished_runs_and_the_report_reruns_a_failing_one(write_scenario, tmp_path):
    path = write_scenario(SCENARIO + CHECK + DISPERSED)
    out = tmp_path / "out"
    r = batch(path, "--runs", 3, "--workers", 2, "--out", out)
    assert r.returncode in (0, 3), r.stderr
    kept = {i: (out / f"run-{i:04d}" / "recording.blr").stat().st_mtime_ns for i in (0, 1)}
    (out / "run-0002" / "summary.json").unlink()  # as if the batch had been stopped there
    r = batch(path, "--runs", 5, "--workers", 2, "--resume", "--out", out)
    assert r.returncode in (0, 3), r.stderr
    for i, t in kept.items():  # not run again
        assert (out / f"run-{i:04d}" / "recording.blr").stat().st_mtime_ns == t
    table = rows(out)
    assert [int(r["run"]) for r in table] == list(range(5))
    assert {r["status"] for r in table} == {"completed"}
    md = (out / "batch.md").read_text()
    assert "2 kept from before (--resume)" in md
    failing = [r for r in table if r["check.m1 stays below 1.5 m"] == "failed"]
    assert failing, "seed 7 draws some x0 >= 1.5"
    # batch report: rewritten from batch.json, with pass rates, figures and rerun commands
    (out / "batch.md").unlink()
    r = subprocess.run(
        [sys.executable, "-m", "blacklion", "batch", "report", out],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    md = (out / "batch.md").read_text()
    passed = 5 - len(failing)
    assert f"| m1 stays below 1.5 m | {passed} | 5 | {100 * passed / 5:.0f} % |" in md
    for fig in ("hist-check.m1_stays_below_1.5_m.value.png", "hist-wall_s.png"):
        assert f"figures/{fig}" in md and (out / "figures" / fig).stat().st_size > 0
    assert "figures/scatter-check.m1_stays_below_1.5_m.value-vs-nodes.m1.config.x0_m.png" in md
    bad = int(failing[0]["run"])
    line = next(ln for ln in md.splitlines() if f"--only {bad} " in ln)
    cmd = line.strip().strip("`").split()
    assert cmd[:2] == ["blacklion", "batch"]
    r = subprocess.run(
        [sys.executable, "-m", "blacklion", *cmd[1:]], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 3, r.stderr  # its check fails again
    rerun = Path(cmd[cmd.index("--out") + 1])
    rec = f"run-{bad:04d}/recording.blr"
    assert md5(rerun / rec) == md5(out / rec)


def test_ctrl_c_stops_the_runs_on_the_embedded_cluster_and_leaves_no_process(
    write_scenario, tmp_path
):
    path = write_scenario(SCENARIO.replace("duration = 2.0", "duration = 60.0\npace = 1"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "blacklion", "batch", path, "--runs", "3", "--workers", "2"]
    p = subprocess.Popen(
        [*cmd, "--out", out], stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        started, deadline = {}, time.monotonic() + 60
        while len(started) < 2 and time.monotonic() < deadline:
            for i in range(3):
                s = _started(out, i)
                if s:
                    started[i] = s
            time.sleep(0.05)
        assert len(started) == 2, "runs did not start"
        workers = [q.pid for q in _children(p.pid)]
        os.killpg(p.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole group
        _, err = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err
    _gone([q for s in started.values() for q in s["pids"]] + workers)
    table = rows(out)
    for i in started:
        s = json.loads((out / f"run-{i:04d}" / "summary.json").read_text())
        assert s["status"] == "aborted" and s["error"] == "interrupted by SIGINT"
        assert table[i]["status"] == "aborted"
    (never,) = set(range(3)) - set(started)
    assert table[never]["status"] == "not run"


def _children(pid: int) -> list:
    import psutil

    return psutil.Process(pid).children(recursive=True)


@pytest.mark.slow
def test_an_unreachable_scheduler_is_one_line(write_scenario, tmp_path):
    path = write_scenario(SCENARIO)
    r = batch(path, "--scheduler", "tcp://127.0.0.1:9", "--out", tmp_path / "out", timeout=60)
    assert r.returncode == 2
    assert r.stderr.startswith("blacklion: --scheduler tcp://127.0.0.1:9: cannot connect")
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_progress_is_a_bar_on_a_terminal_and_lines_otherwise():
    from blacklion.batch_progress import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    row = {"run": 0, "seed": 7, "status": "completed", "checks_failed": 0, "wall_s": 1.0}
    bad = {**row, "run": 1, "status": "failed", "why": "node 'm2' failed"}
    tty, log = Tty(), io.StringIO()
    for stream in (tty, log):
        pr = Progress(4, stream=stream)
        pr.update(row)
        pr.update(bad)
        pr.close()
    bar = tty.getvalue()
    assert bar.startswith("\r[") and "2/4 done, 1 failed, ETA " in bar and bar.endswith("\n")
    assert log.getvalue().splitlines() == [
        "[blacklion] run 0 (seed 7): completed in 1.0 s",
        "[blacklion] run 1 (seed 7): failed in 1.0 s: node 'm2' failed",
    ]
