"""Config of the telecommand-script node: its model ``Config`` and ``validate`` (fields named
on error)."""

from __future__ import annotations

import dataclasses

from blacklion.models import SECONDS, Table, checked, key
from blacklion.nodes.basilisk.config import Fields

CORRUPTIONS = ("", "checksum", "apid", "length")


class Command(Table):
    """One telecommand of ``commands``."""

    at_s: SECONDS | None = key("when it is sent, in seconds from the start (needed)", None)
    command: str | None = key('the datasheet\'s command name, e.g. "SET_MODE" (needed)', None)
    args: dict = key('its arguments, e.g. { mode = "MONITOR" }', {})
    corrupt: str = key(
        '"checksum" | "apid" | "length" sends a deliberately bad packet; "" = a good one',
        "",
        enum=CORRUPTIONS,
    )


class Config(Table):
    uplink: str = key('message name to publish; "" = "<node>.uplink"', "")
    commands: list[Command] = key(
        '[{ at_s, command = "SET_MODE", args = { mode = "MONITOR" }, corrupt = "" }], in time'
        ' order; corrupt = "checksum" | "apid" | "length" sends a deliberately bad packet',
        [],
    )


@dataclasses.dataclass
class ScriptConfig:
    uplink: str
    commands: list[tuple[int, str, dict, str]]  # (at_ns from the start, name, args, corrupt)


def parse(config: dict, source: str = "config", field: str = "config") -> ScriptConfig:
    from blacklion.fsw.datasheet import load

    ds = load()
    c = checked(Config, config, source, field)
    f = Fields(source, field)
    out = []
    for i, s in enumerate(c["commands"]):
        g = f.at("commands").at(i)
        t = checked(Command, s, source, g.field)
        if t["at_s"] is None or t["command"] is None:
            raise g.error("needs at_s and command")
        if t["command"] not in ds.commands:
            raise g.at("command").error(f"unknown command (known: {', '.join(ds.commands)})")
        try:
            ds.encode_command(t["command"], 0, **t["args"])
        except Exception as exc:  # noqa: BLE001 (named in the error)
            raise g.at("args").error(f"cannot encode: {exc!r}") from None
        corrupt = g.at("corrupt").choice(t["corrupt"], CORRUPTIONS)
        out.append((g.at("at_s").seconds_ns(t["at_s"]), t["command"], dict(t["args"]), corrupt))
    if [x[0] for x in out] != sorted(x[0] for x in out):
        raise f.at("commands").error("at_s must be in increasing order")
    return ScriptConfig(uplink=c["uplink"], commands=out)


def validate(config: dict, source: str, field: str) -> dict:
    parse(config, source, field)
    return checked(Config, config, source, field)
