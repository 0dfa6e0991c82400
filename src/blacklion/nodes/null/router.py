"""The null node: publishes one fixed-size blob per tick and does nothing else.

It measures Black Lion's own cost (bench/null_nodes.py) and serves the protocol tests.
"""

from __future__ import annotations

from blacklion.bench.v1.null_pb2 import Blob
from blacklion.models import checked
from blacklion.nodes.null.config import Config
from blacklion.router import NodeContext, Router


class NullRouter(Router):
    def initialize(self, ctx: NodeContext) -> None:
        cfg = checked(Config, ctx.config, "config", ctx.name)
        self.out = cfg["publish"] or f"{ctx.name}.out"
        self.provides = {self.out: Blob}
        self.wants = {n: Blob for n in cfg["subscribe"]}
        self.blob = Blob(data=bytes(cfg["payload_bytes"]))
        self.received = 0

    def route_out(self, t_ns):
        return {self.out: self.blob}

    def route_in(self, name, msg, meta):
        self.received += 1
