"""Node types that ship with Black Lion, by the name a scenario's ``type = "..."`` uses.

Adding a node type: make a folder ``nodes/<type>/`` with ``router.py`` (the Router),
``config.py`` (its ``Config`` model: blacklion.models), a README and tests, then add one line
here.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from blacklion import fields

# the type rule of a key (also the Python API's, blacklion.api)
from blacklion.fields import type_ok

__all__ = ["REGISTRY", "NodeType", "type_ok", "validate_config"]


@dataclasses.dataclass(frozen=True)
class NodeType:
    router: str  # "module:Class"
    kind: str
    config: str  # module holding ``Config``, the config's model (blacklion.models.Table)

    def model(self) -> type:
        return importlib.import_module(self.config).Config

    def schema(self) -> dict:
        """key -> (types, default) of the config's keys (blacklion.models.config_table)."""
        from blacklion.models import config_table

        return config_table(self.model())

    def validate(self, config: dict, source: str, field: str) -> dict:
        """The config module's own ``validate(config, source, field)`` if it has one (checks
        beyond types: shapes, ranges; raises ScenarioError naming the field), else the model's;
        the config with its defaults."""
        mod = importlib.import_module(self.config)
        check = getattr(mod, "validate", None)
        if check is not None:
            return check(config, source, field)
        from blacklion.models import checked

        return checked(mod.Config, config, source, field)


def validate_config(schema: Any, config: dict, source: str, field: str) -> dict:
    """A Router's ``config`` checked against its ``schema`` (ScenarioError naming the field),
    with its defaults: ``schema`` is the config's model (a blacklion.models.Table, as every
    node type's ``Config``), or a dict key -> (types, default) as older Routers declare it."""
    if isinstance(schema, dict):
        return fields.validate_config(schema, config, source, field)
    from blacklion.models import checked

    return checked(schema, config, source, field)


REGISTRY: dict[str, NodeType] = {
    "null": NodeType(
        "blacklion.nodes.null.router:NullRouter", "sync", "blacklion.nodes.null.config"
    ),
    "basilisk": NodeType(
        "blacklion.nodes.basilisk.router:SpacecraftRouter",
        "sync",
        "blacklion.nodes.basilisk.config",
    ),
    "bsk_fsw": NodeType(
        "blacklion.nodes.bsk_fsw.router:FswRouter", "sync", "blacklion.nodes.bsk_fsw.config"
    ),
    "board": NodeType(
        "blacklion.nodes.board.router:BoardRouter", "sync", "blacklion.nodes.board.config"
    ),
    "voltage_profile": NodeType(
        "blacklion.nodes.voltage_profile.router:VoltageProfileRouter",
        "sync",
        "blacklion.nodes.voltage_profile.config",
    ),
    "replay": NodeType(
        "blacklion.nodes.replay.router:ReplayRouter", "sync", "blacklion.nodes.replay.config"
    ),
    "tc_script": NodeType(
        "blacklion.nodes.tc_script.router:TcScriptRouter",
        "sync",
        "blacklion.nodes.tc_script.config",
    ),
    "ground_station": NodeType(
        "blacklion.nodes.ground_station.router:GroundStationRouter",
        "async",
        "blacklion.nodes.ground_station.config",
    ),
    "viz": NodeType(
        "blacklion.nodes.viz.router:VizRouter", "listener", "blacklion.nodes.viz.config"
    ),
    "yamcs": NodeType(
        "blacklion.nodes.yamcs.router:YamcsRouter", "async", "blacklion.nodes.yamcs.config"
    ),
}
