"""CPU per tick in summary.json (src/blacklion/cpu.py): per node process with what it started,
and the controller, over the ticking only."""

from __future__ import annotations

import subprocess
import sys

import pytest
from test_runs import TRANSPORTS, go, node, scen

from blacklion import cpu

BURN = "import time\nend = time.process_time() + 0.3\nwhile time.process_time() < end: pass\n"


def test_a_process_counts_its_live_and_its_reaped_children():
    # parent -> child; the child burns 0.3 s of CPU, says so, and waits for its stdin to close
    child = BURN + "print('burned', flush=True)\nimport sys\nsys.stdin.read()\n"
    parent = (
        "import subprocess, sys\n"
        f"c = subprocess.Popen([sys.executable, '-c', {child!r}],"
        " stdin=subprocess.PIPE, stdout=subprocess.PIPE)\n"
        "print(c.stdout.readline().decode().strip(), flush=True)\n"
        "sys.stdin.readline()\n"  # the test has looked: let the child go, and reap it
        "c.stdin.close()\nc.wait()\nprint('reaped', flush=True)\n"
        "sys.stdin.readline()\n"
    )
    p = subprocess.Popen(
        [sys.executable, "-c", parent], stdin=subprocess.PIPE, stdout=subprocess.PIPE
    )
    try:
        assert p.stdout.readline().strip() == b"burned"
        live = cpu.snapshot({"p": p.pid, "gone": 2**22 + 7})
        assert live["gone"] is None
        assert live["p"] >= 0.25, live  # the live child's CPU counts as the parent's
        p.stdin.write(b"\n")
        p.stdin.flush()
        assert p.stdout.readline().strip() == b"reaped"
        reaped = cpu.snapshot({"p": p.pid})["p"]
        assert reaped >= 0.25, reaped  # now in the parent's cutime + cstime
    finally:
        p.stdin.close()
        p.wait(30)


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_summary_has_cpu_per_tick_of_each_node_and_the_controller(tmp_path, transport):
    s = scen(
        tmp_path,
        transport,
        [node("busy", burn_ms=4), node("idle", subscribe=["busy.x"])],
        duration=5.0,  # 50 ticks: 0.2 s of burning, 20 clock ticks of /proc resolution
    )
    summary, _ = go(s, tmp_path)
    assert summary["status"] == "completed", summary["error"]
    c = summary["cpu"]
    assert c["ticks"] == 50
    assert c["controller_us_per_tick"] > 0
    busy = summary["nodes"]["busy"]["cpu_us_per_tick"]
    idle = summary["nodes"]["idle"]["cpu_us_per_tick"]
    assert busy >= 3000, summary["nodes"]  # 4 ms per step, less /proc's 10 ms resolution
    assert idle is not None and idle < busy


def test_the_ticking_ends_before_any_node_is_told_to_finish(tmp_path, monkeypatch):
    """The meter reads the nodes' CPU at the last tick's end while every Finish is still queued
    in the controller: a node that stops a child on Finish (the SBC node and qemu-ppc) could
    otherwise take the child's CPU out of the tree before it is read."""
    from blacklion.protocol import controller as cc
    from blacklion.v1 import control_pb2

    seen = []
    meter_call = cpu.CpuMeter.__call__

    def call(self, core, started):
        if not started:
            queued = [
                a
                for a in core.actions
                if type(a) is cc.Send
                and control_pb2.Control.FromString(a.data).WhichOneof("body") == "finish"
            ]
            seen.append(len(queued))
        meter_call(self, core, started)

    monkeypatch.setattr(cpu.CpuMeter, "__call__", call)
    s = scen(tmp_path, "unix", [node("a"), node("b", subscribe=["a.x"])], duration=1.0)
    summary, _ = go(s, tmp_path)
    assert summary["status"] == "completed", summary["error"]
    assert seen == [2]  # read once, with both Finish messages not sent yet
