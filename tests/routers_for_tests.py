"""Routers that misbehave on purpose, or report what they saw, for the multi-process tests."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

from blacklion import AsyncRouter, Router
from blacklion.bench.v1.null_pb2 import Blob
from blacklion.examples.v1.oscillator_pb2 import MassState


class Reporter(Router):
    """Publishes ``<name>.x`` = tick; subscribes to config["subscribe"]; at finish writes what
    it received (tick, name, publisher, value) to config["report"]. config["fail_at"] /
    ["hang_at"] / ["kill_at"] make it raise, hang or SIGKILL itself in that tick's step
    (["slow_at"]: take 150 ms); config["burn_ms"]: use that much CPU in every step;
    config["slow_finish"] = [marker, seconds]: at finish, write the marker file, then take that long;
    config["spawn"] starts a long-lived child first (for the orphan test)."""

    def initialize(self, ctx):
        self.cfg = ctx.config
        self.name = ctx.name
        self.provides = {f"{ctx.name}.x": MassState}
        self.wants = {n: MassState for n in self.cfg.get("subscribe", [])}
        self.got = []
        self.tick = 0
        if self.cfg.get("spawn"):
            child = subprocess.Popen(["sleep", "300"])
            with open(self.cfg["spawn"], "w") as f:
                f.write(str(child.pid))

    def route_out(self, t_ns):
        return {f"{self.name}.x": MassState(position_m=float(self.tick), velocity_m_s=t_ns / 1e9)}

    def route_in(self, name, msg, meta):
        self.got.append([meta.tick, name, meta.publisher, msg.position_m])

    def step(self, t_ns, dt_ns):
        first_life = os.environ.get("BLACKLION_RESTART_COUNT", "0") == "0"
        if self.tick == self.cfg.get("fail_at") and first_life:
            raise RuntimeError(f"boom at tick {self.tick}")
        if self.tick == self.cfg.get("hang_at"):
            time.sleep(3600)
        if self.tick == self.cfg.get("slow_at"):
            time.sleep(0.15)  # one slow step (longer than the tick engine's slice)
        if self.cfg.get("burn_ms"):  # CPU time, not wall time: the same on a loaded machine
            end = time.process_time() + self.cfg["burn_ms"] / 1e3
            while time.process_time() < end:
                pass
        if self.tick == self.cfg.get("kill_at"):
            os.kill(os.getpid(), signal.SIGKILL)
        self.tick += 1

    def stale(self, names, publisher):
        self.stale_seen = [self.tick, names, publisher]

    def finish(self, reason):
        if self.cfg.get("slow_finish"):
            marker, seconds = self.cfg["slow_finish"]
            with open(marker, "w") as f:
                f.write(reason)
            time.sleep(seconds)
        if self.cfg.get("report"):
            with open(self.cfg["report"], "w") as f:
                json.dump(
                    {
                        "reason": reason,
                        "got": self.got,
                        "ticks": self.tick,
                        "stale": getattr(self, "stale_seen", None),
                        "netns": os.readlink("/proc/self/ns/net"),
                    },
                    f,
                )


class Viz(Router):
    """A listener that counts what it sees (config["fail_after"]: raise in that many-th step)."""

    kind = "listener"

    def initialize(self, ctx):
        self.cfg = ctx.config
        self.wants = {n: MassState for n in self.cfg.get("subscribe", [])}
        self.count = 0
        self.ticks = 0

    def route_in(self, name, msg, meta):
        self.count += 1
        if self.cfg.get("slow_ms"):
            time.sleep(self.cfg["slow_ms"] / 1000)

    def step(self, t_ns, dt_ns):
        self.ticks += 1
        if self.ticks == self.cfg.get("fail_after"):
            raise RuntimeError(f"listener gives up after {self.ticks} ticks")

    def finish(self, reason):
        with open(self.cfg["report"], "w") as f:
            json.dump({"reason": reason, "count": self.count, "ticks": self.ticks}, f)


class Newest(Router):
    """A listener that keeps, in config["file"], the tick of the newest message it has seen
    (written at once, replaced atomically: a test reads it while the run goes on)."""

    kind = "listener"

    def initialize(self, ctx):
        self.path = ctx.config["file"]
        self.wants = {n: MassState for n in ctx.config.get("subscribe", [])}
        self.newest = -1

    def route_in(self, name, msg, meta):
        if meta.tick > self.newest:
            self.newest = meta.tick
            tmp = self.path + ".tmp"
            with open(tmp, "w") as f:
                f.write(str(meta.tick))
            os.replace(tmp, self.path)


class Ground(AsyncRouter):
    """An event-driven node: sends a command at each sim time in config["at_s"] from its own
    application thread, and reports the telemetry it saw."""

    def initialize(self, ctx):
        self.cfg = ctx.config
        self.provides = {"ground.cmd": MassState}
        self.wants = {n: MassState for n in self.cfg.get("subscribe", [])}

    def main(self):
        for i, t in enumerate(self.cfg.get("at_s", [])):
            if not self.wait_until(int(t * 1e9), timeout=60):
                break
            self.send(
                "ground.cmd", MassState(position_m=float(i), velocity_m_s=self.sim_time_ns / 1e9)
            )
        self.wait_until(1 << 62, timeout=60)
        seen = 0
        while not self.inbox.empty():
            self.inbox.get()
            seen += 1
        with open(self.cfg["report"], "w") as f:
            json.dump({"reason": self.finished, "seen": seen}, f)


class BrokenGround(Ground):
    """An application that fails in the middle of the run."""

    def main(self):
        self.wait_until(int(0.3e9), timeout=60)
        raise ValueError("ground script bug")


class Counter(Router):
    """For the debugger tests: publishes ``<name>.x`` = MassState(position_m = x,
    velocity_m_s = n) every tick, then steps x += rate (and n += 1). Exposes the variables x
    (float), rate (float), n (int), enabled (bool: False freezes x), label (str) and ticks
    (read-only)."""

    def initialize(self, ctx):
        self.name = ctx.name
        self.provides = {f"{ctx.name}.x": MassState}
        self.x, self.rate, self.n = 0.0, float(ctx.config.get("rate", 1.0)), 0
        self.enabled, self.label, self.ticks = True, "counter", 0

    def route_out(self, t_ns):
        return {f"{self.name}.x": MassState(position_m=self.x, velocity_m_s=float(self.n))}

    def step(self, t_ns, dt_ns):
        if self.enabled:
            self.x += self.rate
        self.n += 1
        self.ticks += 1

    def variables(self):
        def attr(a, writable=True):
            return (
                lambda: getattr(self, a),
                (lambda v: setattr(self, a, v)) if writable else None,
            )

        return {
            "x": attr("x"),
            "rate": attr("rate"),
            "n": attr("n"),
            "enabled": attr("enabled"),
            "label": attr("label"),
            "ticks": attr("ticks", writable=False),
        }


class HangingCounter(Counter):
    """A Counter whose variable ``hang`` never answers (its getter blocks): the controller
    must give the node up after phase_timeout."""

    def variables(self):
        return {**super().variables(), "hang": (lambda: time.sleep(3600), None)}


class Swelling(Router):
    """Publishes ``<name>.blob`` (64 bytes) each tick, and at tick config["big_at"] a 100 kB one
    (sent early, inside the Tock of the tick before): for the oversized-frame tests."""

    def initialize(self, ctx):
        self.cfg, self.name, self.tick = ctx.config, ctx.name, 0
        self.provides = {f"{ctx.name}.blob": Blob}
        self.wants = {n: Blob for n in self.cfg.get("subscribe", [])}

    def route_out(self, t_ns):
        big = self.tick == self.cfg.get("big_at")
        return {f"{self.name}.blob": Blob(data=bytes(100_000 if big else 64))}

    def step(self, t_ns, dt_ns):
        self.tick += 1


def _fd_targets() -> list[str]:
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            out.append(os.readlink(f"/proc/self/fd/{fd}"))
        except FileNotFoundError:  # the listing's own descriptor, closed by now
            pass
    return out


class Process(Reporter):
    """A Reporter that writes, in initialize, what its process looks like to config["process"]
    (the fork-server tests: a forked node must be the process Popen would have started)."""

    def initialize(self, ctx):
        super().initialize(ctx)
        import ctypes
        import sys

        pdeathsig = ctypes.c_int(0)
        ctypes.CDLL(None).prctl(2, ctypes.byref(pdeathsig))  # PR_GET_PDEATHSIG
        with open(self.cfg["process"], "w") as f:
            json.dump(
                {
                    "pid": os.getpid(),
                    "ppid": os.getppid(),
                    "session_leader": os.getsid(0) == os.getpid(),
                    "group_leader": os.getpgid(0) == os.getpid(),
                    "pdeathsig": pdeathsig.value,
                    "cwd": os.getcwd(),
                    "argv": sys.argv[1:],
                    "cmdline": open("/proc/self/cmdline", "rb")
                    .read()
                    .replace(b"\0", b" ")
                    .decode(),
                    "comm": open("/proc/self/comm").read().strip(),
                    "path_head": sys.path[:4],
                    "stdin": os.readlink("/proc/self/fd/0"),
                    "stdout_is_log": os.readlink("/proc/self/fd/1").endswith(f"{ctx.name}.log"),
                    "stderr_is_log": os.readlink("/proc/self/fd/2").endswith(f"{ctx.name}.log"),
                    "env": {k: os.environ.get(k) for k in ("MARK", "BLACKLION_NODE_NAME")},
                    "sigchld_default": signal.getsignal(signal.SIGCHLD) == signal.SIG_DFL,
                    "sigint_python": signal.getsignal(signal.SIGINT) == signal.default_int_handler,
                    "wakeup_fd": signal.set_wakeup_fd(-1),
                    "fds": _fd_targets(),
                },
                f,
            )
        print(f"node {ctx.name} says hello", flush=True)


_UNCLOSED = []  # module-level: a file only the interpreter's teardown would have flushed


class Unclosed(Reporter):
    """Writes a line per step to two files it never closes (config["files"] = [a, b]): ``a``
    held by the Router, itself in a reference cycle; ``b`` by this module."""

    def initialize(self, ctx):
        super().initialize(ctx)
        a, b = self.cfg["files"]
        self.f = open(a, "w")  # noqa: SIM115
        self.me = self  # only the cycle collector frees it
        _UNCLOSED.append(open(b, "wb"))  # noqa: SIM115

    def step(self, t_ns, dt_ns):
        super().step(t_ns, dt_ns)
        self.f.write(f"{self.tick}\n")
        _UNCLOSED[0].write(b"%d\n" % self.tick)


class Pinned(Router):
    """In its first step, writes to config["report"] the CPUs each of its threads, a child it
    starts and the controller's threads may use (pids.json of the run), and its parent's pid."""

    def initialize(self, ctx):
        self.report = ctx.config["report"]
        self.done = False

    def step(self, t_ns, dt_ns):
        if self.done:
            return
        self.done = True

        def masks(pid):
            return sorted(
                {
                    tuple(sorted(os.sched_getaffinity(int(t))))
                    for t in os.listdir(f"/proc/{pid}/task")
                }
            )

        pids = json.loads(open(os.path.join(os.environ["BLACKLION_RUN_DIR"], "pids.json")).read())
        child = subprocess.run(
            ["python3", "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
            capture_output=True,
            text=True,
            check=True,
        )
        with open(self.report, "w") as f:
            json.dump(
                {
                    "threads": masks(os.getpid()),
                    "child": json.loads(child.stdout),
                    "controller": masks(pids["controller"]),
                    "parent": os.getppid(),
                },
                f,
            )
