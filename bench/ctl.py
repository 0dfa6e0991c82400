"""The live debugger's costs: ctl round trips while halted (status, peek, poke of a Python, a C++
and an SBC node), `step 1` (one tick and halt again), and how long a halt takes to land.

    python bench/ctl.py [--n 200] [--record docs/benchmarks.md]

Runs one scenario: a Python Counter node, a C++ counter node (build/cpp/tests/
blacklion-test-node --role counter) and, if built, the SBC node with the PowerPC FSW under
qemu-ppc; 1 ms ticks, halted by a breakpoint. Every number is a median over --n requests,
each a fresh REQ socket through the controller (peek and poke also cross to the node).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import emit

from blacklion.controller.ctl import Client

ROOT = Path(__file__).resolve().parents[1]
CPP = ROOT / "build" / "cpp" / "tests" / "blacklion-test-node"
SBC = ROOT / "build" / "cpp" / "blacklion-sbc-node"
FSW = ROOT / "fsw" / "build" / "ppc" / "blacklion-fsw"


def median_us(f, n: int) -> float:
    out = []
    for _ in range(n):
        t = time.perf_counter()
        r = f()
        out.append((time.perf_counter() - t) * 1e6)
        assert r.get("ok"), r
    return statistics.median(out)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--record")
    args = p.parse_args()
    sbc = SBC.exists() and FSW.exists() and shutil.which("qemu-ppc")
    nodes = f"""
[[nodes]]
name = "py"
router = "routers_for_tests:Counter"
env = {{ PYTHONPATH = "{ROOT / "tests"}" }}
"""
    if CPP.exists():
        nodes += f'[[nodes]]\nname = "cpp"\ncommand = ["{CPP}", "--role", "counter"]\n'
    if sbc:
        nodes += (
            f'[[nodes]]\nname = "sbc"\ncommand = ["{SBC}"]\n'
            f'config = {{ fsw = "{FSW}", star_trackers = [], rate = "", uplink = [], '
            "cycle_hz = 1000 }\n"
        )
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.toml"
        path.write_text(
            f"""name = "ctl_bench"
dt = 0.001
ticks = 1000000
[controller]
port = 0
[[breakpoints]]
at = 0.1
{nodes}"""
        )
        out = Path(d) / "run"
        proc = subprocess.Popen(
            [sys.executable, "-m", "blacklion", "run", str(path), "--out", str(out), "--quiet"],
            stderr=subprocess.DEVNULL,
            env={**os.environ, "PYTHONPATH": str(ROOT / "tests")},
        )
        try:
            deadline = time.monotonic() + 60
            while not (out / "endpoints.json").exists():
                assert proc.poll() is None and time.monotonic() < deadline, "no run"
                time.sleep(0.01)
            c = Client(out)
            c.wait_halted(60)
            rows = [("status", median_us(lambda: c("status"), args.n))]
            targets = [("py", "x")] + ([("cpp", "x")] if CPP.exists() else [])
            if sbc:
                targets += [("sbc", "SBC.fsw_cycles"), ("sbc", "@fsw")]
            for node, var in targets:
                rows.append(
                    (
                        f"peek {node} {var}",
                        median_us(lambda n=node, v=var: c("peek", node=n, variable=v), args.n),
                    )
                )
            for node, var, val in (
                [("py", "x", "1.5")]
                + ([("cpp", "x", "1.5")] if CPP.exists() else [])
                + ([("sbc", "@fsw", "100")] if sbc else [])
            ):
                rows.append(
                    (
                        f"poke {node} {var}",
                        median_us(
                            lambda n=node, v=var, x=val: c("poke", node=n, variable=v, value=x),
                            args.n,
                        ),
                    )
                )

            def step():
                c("step", n=1)
                return c.wait_halted(10)

            rows.append(("step 1 (tick + halt, polled)", median_us(step, max(20, args.n // 5))))
            lands = []
            for _ in range(max(10, args.n // 20)):
                c("resume")
                t = time.perf_counter()
                c("halt")
                c.wait_halted(10)
                lands.append((time.perf_counter() - t) * 1e6)
            rows.append(("halt while ticking -> halted", statistics.median(lands)))
            c("poke", node="py", variable="x", value="0")
        finally:
            proc.kill()
            proc.wait()
    lines = [
        f"### bench/ctl.py — the live debugger (`python bench/ctl.py --n {args.n}`)",
        "",
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
        f"nodes: Python Counter{', C++ counter' if CPP.exists() else ''}"
        f"{', SBC (FSW under qemu-ppc)' if sbc else ''}; 1 ms ticks; median of each.",
        "",
        "| request | median µs |",
        "|---|---:|",
    ] + [f"| {name} | {us:.0f} |" for name, us in rows]
    emit(lines, args.record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
