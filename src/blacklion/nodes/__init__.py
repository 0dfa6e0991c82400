"""Node types that ship with Black Lion, by the name a scenario's ``type = "..."`` uses.

Adding a node type: make a folder ``nodes/<type>/`` with ``router.py`` (the Router),
``config.py`` (its ``CONFIG`` schema), a README and tests, then add one line here.
"""

from __future__ import annotations

import dataclasses
import importlib

# what a node type's config.py checks its CONFIG with (fields.py's, as ScenarioError), and
# the type rule it applies to each key (also the Python API's, blacklion.api)
from blacklion.fields import type_ok, validate_config

__all__ = ["REGISTRY", "NodeType", "type_ok", "validate_config"]


@dataclasses.dataclass(frozen=True)
class NodeType:
    router: str  # "module:Class"
    kind: str
    config: str  # module holding CONFIG, a dict: key -> (type or tuple of types, default)

    def schema(self) -> dict:
        return importlib.import_module(self.config).CONFIG

    def validate(self, config: dict, source: str, field: str) -> dict:
        """The config module's own ``validate(config, source, field)`` if it has one (checks
        beyond types: shapes, ranges; raises ScenarioError naming the field), else CONFIG's."""
        mod = importlib.import_module(self.config)
        check = getattr(mod, "validate", None)
        if check is not None:
            return check(config, source, field)
        return validate_config(mod.CONFIG, config, source, field)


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
