"""Start Python nodes by forking one process that has already imported Black Lion.

Why: a Python node spends ~0.2 s of CPU importing the interpreter's and Black Lion's modules
before it does anything. A 256-node run on 2 cores spent ~35 s of its ~50 s there (issue 9,
docs/benchmarks-history.md). The runner therefore starts one fork server per run (``python -m
blacklion.forkserver FD``): it imports what every ``blacklion node`` needs once, then forks a
child per node. The child becomes exactly what ``python -m blacklion node ...`` would have
been: its own session and process group, its environment, working directory, log file as
stdout and stderr, /dev/null as stdin, the parent-death signal, SIGINT at its default
(Python's KeyboardInterrupt, whatever the server inherited), ``sys.argv``, ``sys.path``
(its working directory, then its own PYTHONPATH), its process title; then it runs
``blacklion.cli.main`` and ends as an interpreter would, minus the module teardown (``_end``).

The server only preloads modules that start no thread (``fork()`` copies only the calling
thread); it refuses to serve, and the runner starts every node with ``Popen`` as before, if
the preload started one. Node types' own modules (numpy, Basilisk) are imported by the child.

Wire: a ``SOCK_SEQPACKET`` Unix socket pair, one JSON object per packet.
- runner → server: ``{"argv", "env", "cwd"}`` with the log file's descriptor attached
  (``SCM_RIGHTS``); the server answers ``{"pid"}`` or ``{"error"}``.
- server → runner: ``{"ready": true}`` once preloaded (or ``{"refused": why}``), and
  ``{"exit": pid, "code": c}`` for each child that ends (``c`` as ``Popen.returncode``:
  negative for a signal).
- EOF from the runner ends the server; its children then get SIGTERM (their parent-death
  signal). The server has the runner's parent-death signal, so a killed runner leaves nothing.

This module is the server's program; the runner's side (``ForkServer``, ``ForkedProcess``,
``kill_group``) is ``forkclient.py``, below the ``blacklion`` command this one runs.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import sys
import threading

# the launcher's side (ForkServer, ForkedProcess) is forkclient.py; the wire helpers are its
from blacklion.forkclient import _PACKET, _pythonpath, _send

#: imported before serving: what ``blacklion node`` imports for every node type, no thread
PRELOAD = (
    "argparse",
    "logging",
    "shutil",
    "blacklion.cli",
    "blacklion.controller.ctl",  # the argument parser's: `blacklion ctl`'s and `report`'s
    "blacklion.report.cli",
    "blacklion.delegate",
    "blacklion.router",
    "blacklion.nodes",
    "blacklion.models",  # pydantic: every node type's config is a model (~0.1 s CPU to import)
    "blacklion.security",
    "blacklion.cpp_engine",
)
PR_SET_PDEATHSIG = 1
PR_SET_NAME = 15


def _prctl():
    import ctypes

    return ctypes.CDLL(None, use_errno=True).prctl


# --- the server ------------------------------------------------------------------------------


def _serve(sock: socket.socket) -> list[str]:
    """Serve until the runner hangs up (then exit); in a forked child, return its argv."""
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    from blacklion import native

    try:  # the C++ Delegate (engine cpp, the default where built): ~10 ms of CPU per node
        native.load("_delegate")
    except ImportError:
        pass  # not built, or does not load: each node's engine choice says so in its log
    entries = [os.getcwd(), *_pythonpath(os.environ.get("PYTHONPATH", ""), os.getcwd())]
    n_path = len(entries) - 1
    if sys.path[: len(entries)] != entries:  # not what _become_node rewrites
        _send(sock, {"refused": f"unexpected sys.path {sys.path[: len(entries)]}"})
        sys.exit(0)
    threads = len(os.listdir("/proc/self/task"))
    if threads != 1:
        _send(sock, {"refused": f"the preload started {threads - 1} thread(s)"})
        sys.exit(0)
    prctl = _prctl()
    _claim_title()
    import gc

    gc.freeze()  # the children's collections leave the preloaded objects (and their pages) be
    wake_r, wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # the wake-up byte is what counts
    _send(sock, {"ready": True})
    me = os.getpid()
    watched: list[socket.socket | int] = [sock, wake_r]
    while True:
        try:
            readable, _, _ = select.select(watched, [], [])
        except InterruptedError:
            continue
        if wake_r in readable:
            while True:
                try:
                    if not os.read(wake_r, 512):
                        break
                except BlockingIOError:
                    break
        _reap(sock)
        if sock not in readable:
            continue
        try:
            data, fds, _, _ = socket.recv_fds(sock, _PACKET, 4)
        except ConnectionResetError:
            data, fds = b"", []
        if not data:  # the runner is done (or gone)
            sys.exit(0)
        req = json.loads(data)
        cwd = req.get("cwd")
        if cwd and not os.path.isdir(cwd):
            for fd in fds:
                os.close(fd)
            _send(sock, {"error": f"[Errno 2] No such file or directory: {cwd!r}"})
            continue
        pid = os.fork()
        if pid == 0:
            _become_node(req, fds, me, prctl, (sock, wake_r, wake_w), n_path)
            return req["argv"]
        for fd in fds:
            os.close(fd)
        _send(sock, {"pid": pid})


def _reap(sock: socket.socket) -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        _send(sock, {"exit": pid, "code": os.waitstatus_to_exitcode(status)})


def _become_node(req: dict, fds: list[int], server: int, prctl, own, n_path: int) -> None:
    """In the forked child: the process ``subprocess.Popen`` would have started."""
    signal.set_wakeup_fd(-1)
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    # what a new interpreter has with SIGINT at its default, which is what the runner gives
    # every node (runner._die_with_parent), whatever the server itself inherited
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sock, wake_r, wake_w = own
    sock.close()
    os.close(wake_r)
    os.close(wake_w)
    os.setsid()
    prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != server:  # the server died before the line above: so do we
        os._exit(1)
    log = fds[0]
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.dup2(log, 1)
    os.dup2(log, 2)
    for fd in {devnull, *fds}:
        os.close(fd)
    if req.get("cwd"):
        os.chdir(req["cwd"])
    if req.get("cpus"):  # before the node starts a thread: they all inherit it
        os.sched_setaffinity(0, req["cpus"])
    os.environ.clear()
    os.environ.update(req["env"])
    sys.argv = [sys.argv[0], *req["argv"]]
    cwd = os.getcwd()  # ``python -m`` puts it first, then PYTHONPATH's entries
    sys.path[: 1 + n_path] = [cwd, *_pythonpath(os.environ.get("PYTHONPATH", ""), cwd)]
    if _title is not None:  # so that ps and pgrep show the node, not the server's command
        _title(" ".join([sys.executable, "-m", "blacklion", *req["argv"]]))
        # setproctitle also renames the thread (comm) after the title's head: the
        # interpreter's name, as for a new interpreter (what top and pgrep without -f show)
        prctl(PR_SET_NAME, os.path.basename(sys.executable).encode()[:15])


_title = None  # setproctitle, set up by the server (it must be before the environment changes)


def _claim_title() -> None:
    global _title
    try:
        from setproctitle import getproctitle, setproctitle
    except ImportError:  # a dependency (pyproject.toml): only missing in a partial install
        return
    setproctitle(getproctitle())  # takes over argv's and environ's memory for later titles
    _title = setproctitle


def main() -> None:
    """``python -m blacklion.forkserver FD``: FD is this end of the runner's socket pair."""
    sock = socket.socket(fileno=int(sys.argv[1]))
    argv = _serve(sock)  # returns only in a forked child
    from blacklion.cli import main as cli_main

    code = cli_main(argv)  # an exception or SystemExit: the interpreter's usual end
    _end(0 if code is None else code if isinstance(code, int) else 1)


def _end(code: int) -> None:
    """End the node as the interpreter would, but without tearing down its modules: that
    writes to nearly every page the fork shared with the server (5.4 s of a 256-node run's
    stop on 2 cores). What an exit must still do is done: wait for the non-daemon threads,
    run the ``atexit`` functions (logging's flush among them), flush every file still open,
    run the finalizers of garbage cycles, flush stdout and stderr last."""
    import atexit
    import gc
    import io
    import weakref

    # what Py_FinalizeEx does first: join the non-daemon threads (private, so untyped)
    threading._shutdown()  # type: ignore[attr-defined]
    atexit._run_exitfuncs()
    # every file the node still holds (gc.get_objects: the node's own objects, the server's
    # are frozen), garbage in cycles included: flushed before the collection below, which
    # may close a file's raw stream before the buffered text layer above it
    # (a weakref.proxy whose referent is gone raises ReferenceError on any use, isinstance
    # included: yamcs-client's websocket threads leave some; they are no files)
    for obj in gc.get_objects():
        if type(obj) in weakref.ProxyTypes:
            continue
        try:
            if isinstance(obj, io.IOBase) and obj not in (sys.stdout, sys.stderr):
                if not obj.closed:
                    obj.flush()
        except (OSError, ValueError, ReferenceError):
            pass
    gc.collect()  # the finalizers of cyclic garbage (e.g. a Router's finish-less cleanup)
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError):
            pass
    os._exit(code & 0xFF)


if __name__ == "__main__":
    main()
