"""Two masses on springs, one Black Lion node per mass.

    wall --k_wall-- [m1] --k_couple-- [m2] --k_wall-- wall

Each node integrates its own mass with RK4 and holds the other mass's position constant over
a tick (zero-order hold: the value published at the start of the tick). ``reference.py`` runs
exactly the same arithmetic in one process; the distributed run must match it bit for bit, and
both approach the analytic normal-mode solution as dt shrinks.
"""

from __future__ import annotations

from blacklion import Router, run_node
from blacklion.examples.v1.oscillator_pb2 import MassState

DEFAULTS = {
    "me": "m1",
    "other": "m2",
    "mass_kg": 1.0,
    "k_wall_n_m": 1.0,
    "k_couple_n_m": 0.5,
    "x0_m": 0.0,
    "v0_m_s": 0.0,
    "substeps": 10,
}


def accel(x: float, x_other: float, p: dict) -> float:
    return (-p["k_wall_n_m"] * x - p["k_couple_n_m"] * (x - x_other)) / p["mass_kg"]


def advance(x: float, v: float, x_other: float, p: dict, dt_s: float) -> tuple[float, float]:
    """RK4 over dt_s in p["substeps"] steps with the other mass held at x_other."""
    h = dt_s / p["substeps"]
    for _ in range(p["substeps"]):
        k1x, k1v = v, accel(x, x_other, p)
        k2x, k2v = v + 0.5 * h * k1v, accel(x + 0.5 * h * k1x, x_other, p)
        k3x, k3v = v + 0.5 * h * k2v, accel(x + 0.5 * h * k2x, x_other, p)
        k4x, k4v = v + h * k3v, accel(x + h * k3x, x_other, p)
        x += h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v += h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return x, v


def params(config: dict) -> dict:
    unknown = set(config) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"unknown oscillator config keys: {sorted(unknown)}")
    return {**DEFAULTS, **config}


class Mass(Router):
    def initialize(self, ctx):
        self.p = params(ctx.config)
        me, other = self.p["me"], self.p["other"]
        self.out = f"{me}.state"
        self.provides = {self.out: MassState}
        self.wants = {f"{other}.state": MassState}
        self.x, self.v = float(self.p["x0_m"]), float(self.p["v0_m_s"])
        self.x_other = None

    def route_out(self, t_ns):
        return {self.out: MassState(position_m=self.x, velocity_m_s=self.v)}

    def route_in(self, name, msg, meta):
        self.x_other = msg.position_m

    def step(self, t_ns, dt_ns):
        if self.x_other is None:
            raise RuntimeError("stepping without the other mass's state")
        self.x, self.v = advance(self.x, self.v, self.x_other, self.p, dt_ns / 1e9)

    def variables(self):
        """For `blacklion ctl peek|poke` while the run is halted (docs/debugging.md)."""
        return {
            "x": (lambda: self.x, lambda v: setattr(self, "x", v)),
            "v": (lambda: self.v, lambda v: setattr(self, "v", v)),
            "k_couple_n_m": (
                lambda: self.p["k_couple_n_m"],
                lambda k: self.p.__setitem__("k_couple_n_m", k),
            ),
        }


if __name__ == "__main__":
    run_node(Mass)
