"""The scenario's ``[report]`` table: its model ``Config`` and ``validate`` (fields named on error).

A scenario with a ``[report]`` table gets its report written at the end of ``blacklion run``;
``blacklion report RUN_DIR`` writes it for any run directory (with these defaults if the run's
scenario has none)."""

from __future__ import annotations

from blacklion.fields import ScenarioError
from blacklion.models import Table, checked, key


class Config(Table):
    spacecraft: str = key("node whose <spacecraft>.truth / .sun / .rw messages are the truth", "sc")
    telemetry: str = key("CcsdsPackets name of the flight software's downlink (ADCS_HK)", "sbc.tm")
    uplink: list = key(
        "CcsdsPackets names of the telecommand uplink; [] = every CcsdsPackets name the"
        " telemetry's publisher subscribes to (from topology.json)",
        [],
        items=str,
    )
    sun_axis_b: list = key(
        "the body axis the FSW points at the sun (fsw/src/adcs.c: +x)", [1.0, 0.0, 0.0], items=float
    )


def validate(table: dict, source: str, field: str = "report") -> dict:
    c = checked(Config, table, source, field)
    axis = c["sun_axis_b"]
    if len(axis) != 3 or not all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in axis
    ):
        raise ScenarioError(source, f"{field}.sun_axis_b", f"must be 3 numbers (got {axis!r})")
    if sum(float(x) ** 2 for x in axis) == 0:
        raise ScenarioError(source, f"{field}.sun_axis_b", "must not be zero")
    for i, n in enumerate(c["uplink"]):
        if not isinstance(n, str):
            raise ScenarioError(source, f"{field}.uplink[{i}]", f"must be a string (got {n!r})")
    return c
