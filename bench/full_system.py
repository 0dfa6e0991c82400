"""The flight computer as a whole machine against qemu-user and native, alternating rounds
(issue 36).

    python bench/full_system.py [--rounds 5] [--record FILE.md]

The flat-sat (scenarios/flatsat.toml, 6000 ticks, one FSW cycle per tick) five ways, the
order rotating per round: as shipped (the PowerPC FSW under qemu-ppc), ``--variant
arm-baremetal`` (the bare-metal FSW on qemu-system-arm's virt machine, the gate plugin,
icount; docs/full-system.md), ``--variant riscv-baremetal`` and ``riscv64-baremetal`` (on
qemu-system-riscv32's and -riscv64's virt) and ``--variant native`` (the x86-64 build). Per
run: ticking wall time per tick and the board node's CPU per tick (summary.json). All record
the same bytes (tests/test_full_system.py, tests/test_flatsat.py).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from _common import emit, flatsat_summary

ARMS = [("qemu-user (qemu-ppc)", None), ("full-system (qemu-system-arm virt)", "arm-baremetal"),
        ("full-system (qemu-system-riscv32 virt)", "riscv-baremetal"),
        ("full-system (qemu-system-riscv64 virt)", "riscv64-baremetal"),
        ("native (x86-64)", "native")]  # fmt: skip


def run(variant: str | None, out: Path) -> tuple[float, float]:
    """(ticking wall µs per tick, the sbc node's CPU µs per tick) of one 6000-tick run."""
    s = flatsat_summary(variant, out)
    return s["tick_wall_s"] / s["ticks"] * 1e6, s["nodes"]["sbc"].get("cpu_us_per_tick", 0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--record")
    a = ap.parse_args()
    got: dict[str, list] = {label: [] for label, _ in ARMS}
    with tempfile.TemporaryDirectory() as d:
        for k in range(a.rounds):
            order = ARMS[k % len(ARMS) :] + ARMS[: k % len(ARMS)]
            for i, (label, variant) in enumerate(order):
                got[label].append(run(variant, Path(d) / f"r{k}-{i}"))
                print(f"round {k + 1} {label}: {got[label][-1][0]:.0f} µs/tick, "
                      f"sbc CPU {got[label][-1][1]:.0f} µs/tick", flush=True)  # fmt: skip
    base = got[ARMS[0][0]]
    rows = []
    for label, _ in ARMS:
        ratio = statistics.median(x[0] / b[0] for x, b in zip(got[label], base, strict=True))
        rows.append(f"| {label} | {statistics.median(x[0] for x in got[label]):.0f} | "
                    f"{statistics.median(x[1] for x in got[label]):.0f} | {ratio:.2f} |")  # fmt: skip
    emit(
        [
            f"Flat-sat per tick, 6000 ticks, {a.rounds} rounds, order rotating "
            "(`python bench/full_system.py`): medians",
            "",
            "| flight computer | ticking, µs/tick | sbc node CPU, µs/tick | tick / qemu-user |",
            "|---|---:|---:|---:|",
            *rows,
        ],
        a.record,
    )


if __name__ == "__main__":
    main()
