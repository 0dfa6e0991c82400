"""Config of the visualization node: its model ``Config`` and ``validate`` (errors name file
and field)."""

from __future__ import annotations

import math

from blacklion.fields import ScenarioError, is_loopback
from blacklion.models import NUM, Table, checked, key
from blacklion.protocol.wire import NAME_RE


class Config(Table):
    host: str = key("address the page is served on", "127.0.0.1")
    port: int = key("0 = any free port (the URL is logged and written to viz.json)", 0)
    allow_remote: bool = key("serve on a non-loopback host (no authentication!)", False)
    spacecraft: str = key("the spacecraft node whose messages are shown", "sc")
    truth: str = key('SpacecraftTruth name; "" = "<spacecraft>.truth"', "")
    sun: str = key('SunVector name; "" = "<spacecraft>.sun"', "")
    rw: str = key('WheelState name; "" = "<spacecraft>.rw"', "")
    environment: str = key(
        "Environment name (Earth, Sun, eclipse: the spacecraft node's `environment` models);"
        ' "" = none shown. "auto" = "<spacecraft>.environment"',
        "",
    )
    cpu: str = key(
        "FswCpu name (a full-system board's <node>.cpu: the FSW's cycle against its frame);"
        ' "" = none shown',
        "",
    )
    max_fps: NUM = key("frames per second per browser, at most", 25)
    history: int = key("samples kept for the plots (older ones thinned, never dropped)", 4000)
    sun_axis_b: list = key(
        "body axis meant to point at the sun (the FSW's)", [1.0, 0.0, 0.0], items=float
    )
    wheel_max_rpm: NUM = key("full scale of the wheel bars; 0 = follow the largest seen", 0)
    title: str = key('page title; "" = "Black Lion — <scenario>"', "")


def validate(config: dict, source: str = "config", field: str = "config") -> dict:
    """Types (``Config``), then values; returns the table with defaults and names filled in."""
    c = checked(Config, config, source, field)

    def bad(key: str, why: str):
        return ScenarioError(source, f"{field}.{key}", why)

    if not c["host"]:
        raise bad("host", "must not be empty")
    if not is_loopback(c["host"]) and not c["allow_remote"]:
        raise bad(
            "host",
            f"{c['host']!r} is not a loopback address: the page has no authentication; "
            "set allow_remote = true to serve it anyway",
        )
    if not 0 <= c["port"] <= 65535:
        raise bad("port", f"must be 0..65535 (got {c['port']})")
    if not NAME_RE.fullmatch(c["spacecraft"]):
        raise bad("spacecraft", f"{c['spacecraft']!r} is not a valid node name")
    for name in ("truth", "sun", "rw"):
        c[name] = c[name] or f"{c['spacecraft']}.{name}"
        if not NAME_RE.fullmatch(c[name]):
            raise bad(name, f"{c[name]!r} is not a valid message name")
    if len({c["truth"], c["sun"], c["rw"]}) != 3:
        raise bad("truth", "truth, sun and rw must be three different message names")
    if c["environment"] == "auto":
        c["environment"] = f"{c['spacecraft']}.environment"
    if c["environment"]:
        if not NAME_RE.fullmatch(c["environment"]):
            raise bad("environment", f"{c['environment']!r} is not a valid message name")
        if c["environment"] in (c["truth"], c["sun"], c["rw"]):
            raise bad("environment", "must differ from truth, sun and rw")
    if c["cpu"]:
        if not NAME_RE.fullmatch(c["cpu"]):
            raise bad("cpu", f"{c['cpu']!r} is not a valid message name")
        if c["cpu"] in (c["truth"], c["sun"], c["rw"], c["environment"]):
            raise bad("cpu", "must differ from truth, sun, rw and environment")
    if not 0.5 <= c["max_fps"] <= 60:
        raise bad("max_fps", f"must be between 0.5 and 60 (got {c['max_fps']})")
    if c["history"] < 10:
        raise bad("history", f"must be >= 10 (got {c['history']})")
    axis = c["sun_axis_b"]
    if len(axis) != 3 or not all(isinstance(v, NUM) and not isinstance(v, bool) for v in axis):
        raise bad("sun_axis_b", f"must be 3 numbers (got {axis!r})")
    norm = math.sqrt(sum(float(v) ** 2 for v in axis))
    if not norm > 0 or not math.isfinite(norm):
        raise bad("sun_axis_b", "must be a non-zero finite vector")
    c["sun_axis_b"] = [float(v) / norm for v in axis]
    if c["wheel_max_rpm"] < 0 or not math.isfinite(c["wheel_max_rpm"]):
        raise bad("wheel_max_rpm", f"must be >= 0 (got {c['wheel_max_rpm']})")
    return c
