"""AsyncRouter.wait_until(..., until=...): the Delegate checks the condition at each tick
boundary and wakes the application only at the tick where it holds (or at t_ns), in lock-step.
Driven here as the Delegate drives it (route_out, step per tick) from the test's thread."""

from __future__ import annotations

import threading

from blacklion.router import AsyncRouter, NodeContext

DT = 100_000_000


class Waiter(AsyncRouter):
    """Waits for ``value >= 5`` (set by the test before each step), with a deadline."""

    def __init__(self, deadline_ns: int):
        super().__init__()
        self.deadline_ns = deadline_ns
        self.value = 0
        self.checks = 0
        self.woke_at: list[tuple[int, bool]] = []

    def cond(self) -> bool:
        self.checks += 1
        return self.value >= 5

    def main(self) -> None:
        ok = self.wait_until(self.deadline_ns, timeout=30, until=self.cond)
        self.woke_at.append((self.sim_time_ns, ok))
        self.wait_until(1 << 62, timeout=30)  # idle to the end


def drive(r: Waiter, values: list[int]) -> None:
    r._started(NodeContext("g", {}, DT, 0, len(values), 0))
    with r._cv:
        r._app_running = True
    app = threading.Thread(target=r.main, daemon=True)
    app.start()
    try:
        for k, v in enumerate(values):
            r.route_out(k * DT)
            r.value = v
            r.step(k * DT, DT)
    finally:
        r.finish("completed")
        app.join(10)
    assert not app.is_alive()


def test_the_wait_ends_at_the_first_tick_where_the_condition_holds():
    r = Waiter(deadline_ns=100 * DT)
    drive(r, [0, 1, 2, 7, 9, 9])
    # value 7 is there after the step of tick 3: the wait ends at sim time 4 dt, in lock-step
    # (the Delegate waited for the application to be idle again before the next tick)
    assert r.woke_at == [(4 * DT, True)]
    assert r.checks == 4  # once per tick boundary until it held, never after


def test_the_deadline_still_ends_the_wait_when_the_condition_never_holds():
    r = Waiter(deadline_ns=3 * DT)
    drive(r, [0, 0, 0, 0, 0])
    assert r.woke_at == [(3 * DT, True)]  # sim time reached t_ns: True, as without until
    assert r.checks == 2  # boundaries 1 dt and 2 dt; at 3 dt the time itself is due


def test_a_failing_condition_wakes_the_application_to_see_it():
    class Bad(Waiter):
        def cond(self):
            raise ValueError("procedure bug")

    r = Bad(deadline_ns=100 * DT)
    drive(r, [0, 0, 0])
    assert r.woke_at == [(DT, True)]  # woken at the first boundary, where it evaluates it
