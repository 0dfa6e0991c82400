"""Config of the ground station node: its model ``Config`` and ``validate`` (errors name file
and field).

Paths (``procedure``, ``mdb``) are absolute, or relative to the scenario file's folder if the
file is there, else to the repository root; ``validate`` resolves them (repository-relative when
inside the repository, so a scenario's recorded config does not depend on where it ran).
"""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path
from typing import Literal

from blacklion.models import Table, checked, key
from blacklion.nodes.basilisk.config import Fields

ROOT = Path(__file__).resolve().parents[4]
DEFAULT_MDB = "ground/mdb/blacklion.xml"


class Config(Table):
    procedure: str = key(
        'the procedure file (defines `def procedure(ground, **params)`); "" = none: only decode',
        "",
    )
    params: dict = key("keyword arguments of the procedure", {})
    uplink: str = key('CcsdsPackets telecommands are published here; "" = "<node>.uplink"', "")
    downlink: list = key("CcsdsPackets names to decode", ["sbc.tm"], items=str)
    mdb: str = key("the XTCE mission database (make mdb)", DEFAULT_MDB)
    datasheet: str = key(
        'the board datasheet the mdb was generated from ("" = fsw/datasheet.toml): checked', ""
    )
    abort_on_failure: bool = key(
        "a failed procedure (exception, timeout, refused command it did not catch) fails the"
        " node, so the run aborts (per the node's policy); false: logged, the station keeps"
        " decoding",
        True,
    )
    telemetry: bool = key(
        "publish <node>.telemetry (GroundTelemetry: what was decoded, each tick it got packets);"
        " false: decode for the procedure only (the single-process flat-sat's ground)",
        True,
    )


@dataclasses.dataclass
class StationConfig:
    procedure: Path | None
    params: dict
    uplink: str
    downlink: list[str]
    mdb: Path
    abort_on_failure: bool
    telemetry: bool = True
    datasheet: Path | Literal[True] = (
        True  # what mdb must have been generated from (True: the default)
    )


def resolve(value: str, source: str) -> Path:
    """Where a configured path points (see the module docstring)."""
    p = Path(value)
    if p.is_absolute():
        return p
    src = Path(source)  # the scenario file ("node gs" in the node itself: paths resolved)
    if src.suffix == ".toml" and (src.resolve().parent / p).exists():
        return src.resolve().parent / p
    return ROOT / p


def _shown(p: Path) -> str:
    try:
        return str(p.resolve().relative_to(ROOT))
    except ValueError:
        return str(p.resolve())


def _procedure_parameters(path: Path, f: Fields) -> tuple[set[str], bool]:
    """The keyword parameters of the file's ``procedure`` (and whether it takes **params)."""
    try:
        tree = ast.parse(path.read_text(), str(path))
    except (OSError, SyntaxError, ValueError) as exc:
        raise f.error(f"{path}: cannot read the procedure: {exc}") from None
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == "procedure":
            a = node.args
            names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
            if not names and not a.vararg:
                raise f.error(f"{path}: procedure() must take the ground as first argument")
            return set(names[1:]), a.kwarg is not None
    raise f.error(f"{path}: defines no `def procedure(ground, **params)`")


def parse(config: dict, source: str = "config", field: str = "config") -> StationConfig:
    c = checked(Config, config, source, field)
    f = Fields(source, field)
    procedure = None
    if c["procedure"]:
        procedure = resolve(c["procedure"], source)
        if not procedure.is_file():
            raise f.at("procedure").error(f"{c['procedure']!r}: no such file ({procedure})")
        names, any_kw = _procedure_parameters(procedure, f.at("procedure"))
        for k in c["params"]:
            if k not in names and not any_kw:
                raise (
                    f.at("params")
                    .at(k)
                    .error(
                        f"{procedure.name}'s procedure() has no parameter {k!r} "
                        f"(parameters: {', '.join(sorted(names)) or 'none'})"
                    )
                )
    elif c["params"]:
        raise f.at("params").error("given without a procedure")
    for i, n in enumerate(c["downlink"]):
        if not isinstance(n, str) or not n:
            raise f.at("downlink").at(i).error(f"must be a message name (got {n!r})")
    mdb = resolve(c["mdb"], source)
    if not mdb.is_file():
        hint = " (make mdb generates it)" if c["mdb"] == DEFAULT_MDB else ""
        raise f.at("mdb").error(f"{c['mdb']!r}: no such file ({mdb}){hint}")
    from blacklion.ground.mdb import stale

    datasheet: Path | Literal[True] = resolve(c["datasheet"], source) if c["datasheet"] else True
    if datasheet is not True and not datasheet.is_file():
        raise f.at("datasheet").error(f"{c['datasheet']!r}: no such file ({datasheet})")
    why = stale(mdb, datasheet)
    if why:
        raise f.at("mdb").error(why)
    return StationConfig(
        procedure,
        dict(c["params"]),
        c["uplink"],
        list(c["downlink"]),
        mdb,
        c["abort_on_failure"],
        c["telemetry"],
        datasheet,
    )


def validate(config: dict, source: str, field: str) -> dict:
    p = parse(config, source, field)
    out = checked(Config, config, source, field)
    if p.procedure is not None:
        out["procedure"] = _shown(p.procedure)
    out["mdb"] = _shown(p.mdb)
    if p.datasheet is not True:
        out["datasheet"] = _shown(p.datasheet)
    return out
