"""Config of the Basilisk flight-software node: its model ``Config`` and ``validate`` (as in
``nodes/basilisk/config.py``, whose field checks it shares)."""

from __future__ import annotations

import dataclasses

import numpy as np

from blacklion.models import NUM, SECONDS, Table, checked, filled, key
from blacklion.nodes.basilisk.config import Config as Spacecraft
from blacklion.nodes.basilisk.config import (
    Fields,
    Wheels,
    WheelsConfig,
    inertia,
    mrp,
    unit,
    wheels,
)

GUIDANCE = ("inertial3D", "sunSafePoint")
NAV = ("truth", "sensors")


def _spacecraft(name: str):
    """The default of the spacecraft's (basilisk) config key ``name``: the FSW believes it."""
    return Spacecraft.model_fields[name].default


class Config(Table):
    spacecraft: str = key("the spacecraft node's name: its messages are <spacecraft>.*", "sc")
    nav: str = key("attitude and rate from <sc>.truth, or from <sc>.<head> and <sc>.imu", "truth")
    star_trackers: list = key(
        'nav = "sensors": heads, in order of preference', ["st1", "st2"], items=str
    )
    guidance: str = key('or "sunSafePoint" (sun direction from <sc>.sun)', "inertial3D")
    sigma_rn: list = key("inertial3D: the reference attitude, MRP", [0.0, 0.0, 0.0], items=float)
    sun_axis_b: list = key(
        "sunSafePoint: the body axis to point at the sun", [0.0, 0.0, 1.0], items=float
    )
    sun_spin_rate_rad_s: NUM = key("sunSafePoint: spin about the sun line", 0.0)
    K: NUM = key("mrpFeedback attitude gain, N m", 3.5)
    P: NUM = key("mrpFeedback rate gain, N m s", 30.0)
    Ki: NUM = key("mrpFeedback integral gain, 1/s; < 0 = off", -1.0)
    integral_limit_n_m: NUM = key("mrpFeedback integral torque limit", 0.0)
    inertia_kg_m2: list = key("what the FSW believes", _spacecraft("inertia_kg_m2"))
    wheels: Wheels = key("the wheels as the FSW knows them (same table)", _spacecraft("wheels"))
    control_axes_b: list = key(
        "the controlled body axes: 1 to 3 (3-vectors)",
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    )
    voltage_min_v: NUM = key("rwMotorVoltage VMin", 0.0)
    voltage_max_v: NUM = key("rwMotorVoltage VMax (the voltage of u_max)", 10.0)
    task_period_s: SECONDS = key("FSW rate; 0 = the scenario's dt, else a multiple of it", 0)


@dataclasses.dataclass
class FswConfig:
    spacecraft: str
    nav: str
    star_trackers: list[str]
    guidance: str
    sigma_rn: np.ndarray
    sun_axis_b: np.ndarray
    sun_spin_rate_rad_s: float
    K: float
    P: float
    Ki: float
    integral_limit_n_m: float
    inertia_kg_m2: np.ndarray
    wheels: WheelsConfig
    control_axes_b: np.ndarray
    voltage_min_v: float
    voltage_max_v: float
    task_period_ns: int


def parse(config: dict, source: str = "config", field: str = "config") -> FswConfig:
    c = checked(Config, config, source, field)
    f = Fields(source, field)
    heads = c["star_trackers"]
    if not all(isinstance(h, str) and h.isidentifier() for h in heads):
        raise f.at("star_trackers").error(f"must be a list of head names (got {heads!r})")
    if c["nav"] == "sensors" and not heads:
        raise f.at("star_trackers").error("nav = 'sensors' needs at least one head")
    axes_v = c["control_axes_b"]
    if not 1 <= len(axes_v) <= 3:
        raise f.at("control_axes_b").error("must be a list of 1 to 3 axes (3-vectors)")
    axes = np.array(
        [unit(f.at("control_axes_b").at(i).vector(a, nonzero=True)) for i, a in enumerate(axes_v)]
    )
    vmin = f.at("voltage_min_v").number(c["voltage_min_v"], min=0.0)
    vmax = f.at("voltage_max_v").number(c["voltage_max_v"], positive=True)
    if vmax <= vmin:
        raise f.at("voltage_max_v").error(f"must exceed voltage_min_v = {vmin:g} (got {vmax:g})")
    period = f.at("task_period_s").seconds_ns(c["task_period_s"])
    out = FswConfig(
        spacecraft=c["spacecraft"],
        nav=f.at("nav").choice(c["nav"], NAV),
        star_trackers=list(heads),
        guidance=f.at("guidance").choice(c["guidance"], GUIDANCE),
        sigma_rn=mrp(f.at("sigma_rn"), c["sigma_rn"]),
        sun_axis_b=unit(f.at("sun_axis_b").vector(c["sun_axis_b"], nonzero=True)),
        sun_spin_rate_rad_s=f.at("sun_spin_rate_rad_s").number(c["sun_spin_rate_rad_s"]),
        K=f.at("K").number(c["K"], positive=True),
        P=f.at("P").number(c["P"], positive=True),
        Ki=f.at("Ki").number(c["Ki"]),
        integral_limit_n_m=f.at("integral_limit_n_m").number(c["integral_limit_n_m"]),
        inertia_kg_m2=inertia(f.at("inertia_kg_m2"), c["inertia_kg_m2"]),
        wheels=wheels(f.at("wheels"), c["wheels"]),
        control_axes_b=axes,
        voltage_min_v=vmin,
        voltage_max_v=vmax,
        task_period_ns=period,
    )
    return out


def validate(config: dict, source: str, field: str) -> dict:
    parse(config, source, field)
    return filled(Config, config)


def check_task_period(period_ns: int, dt_ns: int, field: str = "config.task_period_s") -> int:
    """The FSW period for a tick of ``dt_ns``: a whole number of ticks."""
    p = period_ns or dt_ns
    if p % dt_ns:
        raise ValueError(
            f"{field}: {p / 1e9:g} s is not a whole number of the scenario's dt = {dt_ns / 1e9:g} s"
        )
    return p
