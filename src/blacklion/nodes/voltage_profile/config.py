"""Config of the voltage-profile node: its model ``Config`` and ``validate`` (fields named on
error)."""

from __future__ import annotations

import dataclasses

from blacklion.models import NUM, SECONDS, Table, checked, key
from blacklion.nodes.basilisk.config import Fields

TIMINGS = ("fsw", "direct")


class Step(Table):
    """One step of ``steps``: the voltages from ``at_s`` on."""

    at_s: SECONDS | None = key("from when, in seconds from the start (needed)", None)
    voltage_v: list | None = key("one voltage per wheel, V (needed)", None, items=float)


class Sine(Table):
    """One sine of ``sines``, added on top of the steps."""

    amplitude_v: list | None = key("one amplitude per wheel, V (needed)", None, items=float)
    period_s: NUM | None = key("its period, s (needed)", None)
    phase_deg: NUM = key("its phase, degrees", 0.0)


class Firing(Table):
    """One thruster command of ``firings``."""

    at_s: SECONDS | None = key("when, in seconds from the start (needed)", None)
    on_time_s: list | None = key("one on-time per thruster, s (needed)", None, items=float)


class Config(Table):
    command: str = key('message name to publish; "" = "<node>.rw_voltage"', "")
    wheels: int = key("voltages per command", 4)
    steps: list[Step] = key("[{ at_s, voltage_v = [...] }]: piecewise constant from at_s on", [])
    sines: list[Sine] = key("[{ amplitude_v = [...], period_s, phase_deg = 0 }]: added on top", [])
    timing: str = key(
        '"fsw": computed in step k, published in tick k+1; "direct": in tick k',
        "fsw",
        enum=TIMINGS,
    )
    firings: list[Firing] = key(
        "[{ at_s, on_time_s = [...] }]: one thruster command each, at_s increasing", []
    )
    thruster_command: str = key('its message name; "" = "<node>.thr_on_time"', "")


@dataclasses.dataclass
class ProfileConfig:
    command: str
    wheels: int
    steps: list[tuple[int, list[float]]]  # (at_ns from the start, volts), sorted
    sines: list[tuple[list[float], float, float]]  # (amplitudes, period_s, phase_deg)
    timing: str
    firings: list[tuple[int, list[float]]]  # (at_ns from the start, on-times), sorted
    thruster_command: str


def parse(config: dict, source: str = "config", field: str = "config") -> ProfileConfig:
    c = checked(Config, config, source, field)
    f = Fields(source, field)
    n = c["wheels"]
    if n < 1:
        raise f.at("wheels").error(f"must be >= 1 (got {n})")
    steps = []
    for i, s in enumerate(c["steps"]):
        g = f.at("steps").at(i)
        t = checked(Step, s, source, g.field)
        if t["at_s"] is None or t["voltage_v"] is None:
            raise g.error("needs at_s and voltage_v")
        steps.append(
            (
                g.at("at_s").seconds_ns(t["at_s"]),
                g.at("voltage_v").vector(t["voltage_v"], n).tolist(),
            )
        )
    if [s[0] for s in steps] != sorted(s[0] for s in steps):
        raise f.at("steps").error("at_s must be in increasing order")
    sines = []
    for i, s in enumerate(c["sines"]):
        g = f.at("sines").at(i)
        t = checked(Sine, s, source, g.field)
        if t["amplitude_v"] is None or t["period_s"] is None:
            raise g.error("needs amplitude_v and period_s")
        sines.append(
            (
                g.at("amplitude_v").vector(t["amplitude_v"], n).tolist(),
                g.at("period_s").number(t["period_s"], positive=True),
                g.at("phase_deg").number(t["phase_deg"]),
            )
        )
    firings: list[tuple[int, list[float]]] = []  # (at, ns; on-times, s)
    for i, s in enumerate(c["firings"]):
        g = f.at("firings").at(i)
        t = checked(Firing, s, source, g.field)
        if t["at_s"] is None or t["on_time_s"] is None:
            raise g.error("needs at_s and on_time_s")
        on = t["on_time_s"]
        n_thr = len(on)
        if firings and n_thr != len(firings[0][1]):
            raise g.at("on_time_s").error(
                f"{n_thr} on-times, firings[0] has {len(firings[0][1])} (one per thruster)"
            )
        on_s = g.at("on_time_s").vector(on, max(n_thr, 1))
        if (on_s < 0).any():
            raise g.at("on_time_s").error(f"must be >= 0 (got {on_s.tolist()})")
        firings.append((g.at("at_s").seconds_ns(t["at_s"]), on_s.tolist()))
    if [x[0] for x in firings] != sorted({x[0] for x in firings}):
        raise f.at("firings").error("at_s must be strictly increasing")
    return ProfileConfig(
        command=c["command"],
        wheels=n,
        steps=steps,
        sines=sines,
        timing=f.at("timing").choice(c["timing"], TIMINGS),
        firings=firings,
        thruster_command=c["thruster_command"],
    )


def validate(config: dict, source: str, field: str) -> dict:
    parse(config, source, field)
    return checked(Config, config, source, field)
