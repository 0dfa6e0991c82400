"""Which CPUs a run's processes may use: ``cpus`` of the controller and of each node
(docs/scenario.md, "CPU affinity").

At maximum pace a lock-stepped run is a chain of wake-ups: the controller writes a Tick, a node
wakes, works, writes its Tock, the controller wakes. Where the processes land decides what each
wake-up costs (a wake-up on the other CPU is an inter-processor interrupt, a VM exit on a
virtual machine, and a cold cache), so a scenario can say which processes share CPUs:

- ``cpus = [0, 1]``: these CPUs, as ``taskset -c 0,1`` would set them. Each must be one this
  process may use, or the run does not start (the error names the file and field).
- ``cpus = "NAME"``: a CPU group. The CPUs the runner may use are shared out among the
  scenario's groups, in the order they first appear (the controller's first), evenly and
  without overlap while there are CPUs enough, else round-robin. So the same scenario pins on
  a 2-CPU machine and on a 64-CPU one, and says only which processes belong together.

A node's mask holds for everything it starts (qemu-ppc under the SBC node); the controller's
for every thread of the runner's process during the run, restored after it. A run where no
process says ``cpus`` changes no mask at all. Pinning changes where processes run, never what
they compute: the recording is the same bytes.
"""

from __future__ import annotations

import os

CONTROLLER = "controller"


class AffinityError(ValueError):
    """A ``cpus`` this process cannot honour; ``field`` names it."""

    def __init__(self, field: str, message: str):
        self.field, self.message = field, message
        super().__init__(f"{field}: {message}")


def available() -> list[int]:
    """The CPUs this process may use."""
    return sorted(os.sched_getaffinity(0))


def plan(wanted: dict[str, tuple[str, list[int] | str]], cpus: list[int]) -> dict[str, list[int]]:
    """``{process: (field, cpus value)}`` in scenario order -> ``{process: CPUs}``, given the
    CPUs this process may use. Raises ``AffinityError`` for a CPU not among them."""
    groups: list[str] = []
    for _field, v in wanted.values():
        if isinstance(v, str) and v not in groups:
            groups.append(v)
    share: dict[str, list[int]] = {}
    n, g = len(cpus), len(groups)
    for i, name in enumerate(groups):
        share[name] = cpus[i * n // g : (i + 1) * n // g] if n >= g else [cpus[i % n]]
    out: dict[str, list[int]] = {}
    for who, (field, v) in wanted.items():
        if isinstance(v, str):
            out[who] = share[v]
            continue
        missing = [c for c in v if c not in cpus]
        if missing:
            raise AffinityError(
                field,
                f"CPU {', '.join(map(str, missing))} is not one this process may use "
                f'({describe(cpus)}): give CPUs from those, or a group name (cpus = "a")',
            )
        out[who] = sorted(v)
    return out


def describe(cpus) -> str:
    """{5, 0, 1, 2} -> "0-2,5" (taskset's list form)."""
    cpus, out, start = sorted(cpus), [], None
    for i, c in enumerate(cpus):
        if start is None:
            start = c
        if i + 1 == len(cpus) or cpus[i + 1] != c + 1:
            out.append(str(start) if start == c else f"{start}-{c}")
            start = None
    return ",".join(out)


def threads(pid: int) -> list[int]:
    """The thread ids of a process (``/proc/PID/task``)."""
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except FileNotFoundError:
        return []


def pin_threads(pid: int, cpus) -> dict[int, set[int]]:
    """Set every thread of ``pid`` to ``cpus`` (threads it starts later inherit it); returns
    each thread's mask before, for ``restore``."""
    before = {}
    for tid in threads(pid):
        try:
            before[tid] = os.sched_getaffinity(tid)
            os.sched_setaffinity(tid, cpus)
        except (ProcessLookupError, PermissionError):
            continue  # a thread that ended meanwhile
    return before


def restore(before: dict[int, set[int]], pid: int, default) -> None:
    """Every thread of ``pid`` back to its mask from before ``pin_threads`` (``default`` for
    the threads started since)."""
    for tid in threads(pid):
        try:
            os.sched_setaffinity(tid, before.get(tid, default))
        except (ProcessLookupError, PermissionError):
            continue
