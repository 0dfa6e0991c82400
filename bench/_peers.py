"""The peer frameworks of bench/ring.py: HELICS 3.6 and mosaik 3, same topologies as Black Lion.

Topology: ``edges`` is a list of (publisher, subscriber) node indices; every node that has an
outgoing edge publishes one 64-byte value per step, every subscriber reads it the next step
(the same one-step coupling as a Black Lion sync node publishing early).

HELICS: a broker in this process, one Python federate per node in its own process
(multiprocessing 'spawn'), core type ``zmq`` or ``ipc``; each federate has period 1 and the
``uninterruptible`` flag, so it is granted exactly t = 1, 2, ... — a lock-step. Time is
measured inside each federate from entering executing mode to its last grant; the step time is
the slowest federate's.

mosaik: one simulator process per node (mosaik's ``cmd`` starter, ``bench/_mosaik_sim.py``),
time-based, step size 1, connections ``time_shifted`` (a ring is a cycle); the step time is
``world.run`` over the number of steps.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import sys
import time
from pathlib import Path

PAYLOAD = 64


def _helics_federate(i: int, core: str, broker_addr: str, steps: int, pubs, subs, q) -> None:
    import helics as h

    fi = h.helicsCreateFederateInfo()
    h.helicsFederateInfoSetCoreTypeFromString(fi, core)
    init = "--federates=1"
    if broker_addr:
        init += f" --broker_address={broker_addr}"
    h.helicsFederateInfoSetCoreInitString(fi, init)
    h.helicsFederateInfoSetTimeProperty(fi, h.HELICS_PROPERTY_TIME_PERIOD, 1.0)
    h.helicsFederateInfoSetFlagOption(fi, h.HELICS_FLAG_UNINTERRUPTIBLE, True)
    fed = h.helicsCreateValueFederate(f"n{i}", fi)
    p = [h.helicsFederateRegisterGlobalPublication(fed, f"n{i}.out", h.HELICS_DATA_TYPE_RAW)]
    p = p if pubs else []
    ins = [h.helicsFederateRegisterSubscription(fed, f"n{j}.out") for j in subs]
    h.helicsFederateEnterExecutingMode(fed)
    payload = bytes(PAYLOAD)
    got = 0
    t0 = time.perf_counter()
    for k in range(steps):
        for pub in p:
            h.helicsPublicationPublishBytes(pub, payload)
        granted = h.helicsFederateRequestTime(fed, float(k + 1))
        if granted != k + 1:
            raise SystemExit(f"helics federate n{i}: granted {granted}, asked {k + 1}")
        for s in ins:
            if h.helicsInputIsUpdated(s):
                got += len(h.helicsInputGetBytes(s)) == PAYLOAD
    t1 = time.perf_counter()
    h.helicsFederateDisconnect(fed)
    h.helicsFederateFree(fed)
    h.helicsCloseLibrary()
    q.put((i, t1 - t0, got))


def helics_us_per_step(n: int, edges: list[tuple[int, int]], core: str, steps: int) -> float:
    """µs per lock-step of ``n`` HELICS federates coupled by ``edges`` over ``core``."""
    import helics as h

    broker = h.helicsCreateBroker(core, "", f"--federates={n}")
    addr = ""
    if core == "zmq":
        addr = h.helicsBrokerGetAddress(broker)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    pubs = {a for a, _ in edges}
    procs = [
        ctx.Process(
            target=_helics_federate,
            args=(i, core, addr, steps, i in pubs, [a for a, b in edges if b == i], q),
        )
        for i in range(n)
    ]
    try:
        for p in procs:
            p.start()
        results = []
        deadline = time.monotonic() + 600
        while len(results) < n:  # a federate that died never reports: do not wait for it
            try:
                results.append(q.get(timeout=1))
                continue
            except queue.Empty:
                pass
            dead = [i for i, p in enumerate(procs) if p.exitcode not in (None, 0)]
            if dead or time.monotonic() > deadline:
                raise SystemExit(f"helics {core}: federates {dead or 'timed out'} failed")
        for p in procs:
            p.join(60)
        h.helicsBrokerWaitForDisconnect(broker, 30000)
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
                p.join()
        h.helicsBrokerFree(broker)
    want = {b: 0 for _, b in edges}
    for _, b in edges:
        want[b] += steps
    for i, _, got in results:
        if got != want.get(i, 0):
            raise SystemExit(f"helics {core}: federate n{i} read {got} values, expected {want[i]}")
    return max(w for _, w, _ in results) / steps * 1e6


def mosaik_us_per_step(n: int, edges: list[tuple[int, int]], steps: int) -> float:
    """µs per step of ``n`` mosaik simulators (separate processes) coupled by ``edges``."""
    import mosaik

    sim = Path(__file__).with_name("_mosaik_sim.py")
    cfg = {"Node": {"cmd": f"{sys.executable} {sim} %(addr)s"}}
    os.environ.setdefault("LOGURU_LEVEL", "WARNING")
    world = mosaik.World(cfg, skip_greetings=True, configure_logging=False)
    try:
        subs = {b: [a for a, bb in edges if bb == b] for _, b in edges}
        ents = [
            world.start("Node", sim_id=f"n{i}").Node(ins=len(subs.get(i, []))) for i in range(n)
        ]
        for a, b in edges:
            world.connect(
                ents[a],
                ents[b],
                ("out", f"in{subs[b].index(a)}"),
                time_shifted=True,
                initial_data={"out": "x" * PAYLOAD},
            )
        t0 = time.perf_counter()
        world.run(until=steps, print_progress=False)
        return (time.perf_counter() - t0) / steps * 1e6
    finally:
        world.shutdown()  # idempotent: run() has usually shut down already
