"""A scenario field's error, and the checks every table's validator shares.

``scenario.py`` validates a scenario file table by table, and the owner of each table checks
its own: the node types (``nodes/<type>/config.py``), ``[report]`` (``report/config.py``),
``[compare]`` (``diff/golden.py``), ``[batch]`` (``batch_spec.py``). They all raise
``ScenarioError`` naming the file and the field; it lives here, below all of them
(docs/architecture.md, "Layers"), and ``blacklion.scenario`` re-exports it.
"""

from __future__ import annotations

import ipaddress
from decimal import Decimal, InvalidOperation
from typing import Any


class ScenarioError(ValueError):
    def __init__(self, source: str, field: str, message: str):
        self.source, self.field, self.message = source, field, message
        super().__init__(f"{source}: {field}: {message}" if field else f"{source}: {message}")


def type_ok(value: Any, types: type | tuple[type, ...]) -> bool:
    """``value`` is of one of ``types`` (a type or a tuple of types, as a ``CONFIG`` entry
    declares them): ``isinstance``, except that a bool (an int to Python) is only one where
    ``bool`` is declared, and an int is a float only where ``int`` is declared too (``NUM``).
    The rule of the loader (``validate_config``) and of the Python API's attributes alike."""
    types = types if isinstance(types, tuple) else (types,)
    return isinstance(value, types) and not (isinstance(value, bool) and bool not in types)


def type_names(types: type | tuple[type, ...]) -> str:
    """``int or float``: ``types`` as the errors name them."""
    return " or ".join(t.__name__ for t in (types if isinstance(types, tuple) else (types,)))


def validate_config(schema: dict, config: dict, source: str, field: str) -> dict:
    """Check a node's ``config`` table against its schema; returns it with defaults filled."""
    out: dict[str, Any] = {}
    for k, v in config.items():
        if k not in schema:
            raise ScenarioError(
                source, f"{field}.{k}", f"unknown key (known: {', '.join(sorted(schema))})"
            )
        types, _ = schema[k]
        if not type_ok(v, types):
            raise ScenarioError(source, f"{field}.{k}", f"must be {type_names(types)} (got {v!r})")
        out[k] = v
    for k, (_, default) in schema.items():
        out.setdefault(k, default)
    return out


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def seconds_to_ns(value: Any, source: str, field: str) -> int:
    """Exact seconds -> integer ns (0.1 s is 100_000_000 ns, not a float's approximation)."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ScenarioError(source, field, f"must be a number of seconds (got {value!r})")
    try:
        ns = Decimal(str(value)) * 1_000_000_000
    except InvalidOperation:
        raise ScenarioError(source, field, f"must be a number of seconds (got {value!r})") from None
    if not ns.is_finite():
        raise ScenarioError(source, field, f"must be a finite number of seconds (got {value!r})")
    if ns != ns.to_integral_value():
        raise ScenarioError(source, field, f"{value} s is not a whole number of nanoseconds")
    return int(ns)
