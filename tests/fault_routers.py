"""A subscriber that writes down exactly what it received, and check callbacks, for
test_faults.py and test_checks.py."""

from __future__ import annotations

import json

from google.protobuf import symbol_database

import blacklion.examples.v1.oscillator_pb2  # noqa: F401 - registers the types by name
import blacklion.sim.v1.spacecraft_pb2  # noqa: F401
from blacklion import Router


class Sink(Router):
    """config: subscribe = {name: fully qualified type}, report = path. At finish writes
    [tick, name, publisher, payload hex] for every message received, in delivery order."""

    def initialize(self, ctx):
        self.cfg = ctx.config
        db = symbol_database.Default()
        self.wants = {n: db.GetSymbol(t) for n, t in self.cfg["subscribe"].items()}
        self.got = []

    def route_in(self, name, msg, meta):
        self.got.append(
            [meta.tick, name, meta.publisher, msg.SerializeToString(deterministic=True).hex()]
        )

    def finish(self, reason):
        with open(self.cfg["report"], "w") as f:
            json.dump(self.got, f)


class PositionBelow:
    """A class callback: fails as soon as a.x position_m reaches config limit."""

    names = ["a.x"]

    def __init__(self, config):
        self.limit = config["limit"]
        self.seen = 0

    def on_message(self, m):
        self.seen += 1
        if m.msg.position_m >= self.limit:
            return f"position_m = {m.msg.position_m} at t = {m.t_s:g} s"
        return None

    def finish(self):
        return (self.seen > 0, f"{self.seen} messages below {self.limit}")


def no_uplink(m):
    """A function callback: any telecommand on tc.uplink fails it."""
    if m.name == "tc.uplink":
        return f"telecommand at t = {m.t_s:g} s"
    return None
