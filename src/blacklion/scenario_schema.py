"""A JSON Schema (draft 2020-12) of scenario files, for editors (``blacklion scenario schema``).

One source of truth: the tables ``scenario.from_dict`` reads are the typed models of
blacklion.scenario_models, which validate them; ``TABLES`` (key -> ``Key``) is read from
those models' fields (their types, documentation, enumerations and element types); a node's
``config`` from its type's ``Config`` model (blacklion.nodes), nested tables included, ``[report]``
from blacklion.report.config's, and the keys of ``[compare]``, ``[[checks]]`` and ``[[faults]]``
from those modules' ``KEYS``.

The schema checks keys, types, required keys and the values of enumerations. Ranges, paths
that must exist, message names, and rules between keys (``restart`` needs ``on_failure =
"continue"``, ...) are checked when the scenario loads, not here.

This module imports nothing of blacklion at import time; the models and the other modules
are read when the schema is built.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from typing import Any

DRAFT = "https://json-schema.org/draft/2020-12/schema"
NUM = (int, float)
SECONDS = (int, float, str)  # exact seconds: a number or a decimal string ("0.1")


@dataclasses.dataclass(frozen=True)
class Key:
    types: Any  # a type or a tuple of types (str, int, (int, float), ...)
    doc: str = ""
    #: allowed values, or "module:NAME" of the code's own tuple/dict of them
    enum: Any = None
    items: Any = None  # a list's element type(s)
    required: bool = False


def tables() -> dict[str, dict[str, Key]]:
    """The tables of scenario_models (``""`` the top level, ``"nodes"`` every [[nodes]] table,
    ``"breakpoints"`` / ``"pokes"`` every element of theirs) as ``Key`` declarations."""
    from blacklion import scenario_models as sm

    out: dict[str, dict[str, Key]] = {}
    for table, model in sm.TABLES.items():
        out[table] = {}
        for name, f in model.model_fields.items():
            extra = sm.extra(model, name)
            out[table][name] = Key(
                sm.python_types(f.annotation),
                f.description or "",
                extra.get("enum"),
                extra.get("items"),
                f.is_required(),
            )
    return out


def __getattr__(name: str) -> Any:
    if name == "TABLES":  # built from the models when first asked for
        return tables()
    raise AttributeError(name)


#: tables that scenario.load takes out before from_dict reads the rest
FILE_KEYS = ("batch", "variants")

# The types of the keys whose names other modules declare (their KEYS)
CHECK_TYPES = {
    "name": Key(str, "the check's name (unique)"),
    "expect": Key(str, "an expression over {message:field} references (or callback)"),
    "mode": Key(str, "when it must hold (expect only)", "blacklion.checks:MODES"),
    "from": Key(NUM, "sim s the window starts"),
    "until": Key(NUM, "sim s the window ends"),
    "after": Key(str, "'command:NAME' or 'command:NAME(arg=VALUE)': from that telecommand"),
    "within": Key(NUM, "sim s after from/after the window ends"),
    "callback": Key(str, "'module:function' or 'file.py:function' deciding itself (or expect)"),
    "config": Key(dict, "the callback's configuration"),
}
FAULT_TYPES = {
    "name": Key(str, "the message name the fault acts on"),
    "kind": Key(str, "what it does", "blacklion.protocol.faults:KINDS"),
    "start": Key(SECONDS, "sim s it starts (default 0)"),
    "stop": Key(SECONDS, "sim s it stops (default: never)"),
    "field": Key(str, "the message's field path, e.g. omega_bn[2]"),
    "value": Key((int, float, bool), "bias / scale: a number; stuck: the value held"),
    "std": Key(NUM, "noise: the standard deviation"),
    "packets": Key(list, "only these packet indices", items=int),
    "apid": Key(int, "only packets of this APID"),
    "count": Key(int, "how many packets"),
    "bits": Key(list, "bit positions flipped", items=int),
    "flips": Key(int, "how many random bits flipped"),
    "bytes": Key(int, "bytes cut off"),
    "copies": Key(int, "copies sent"),
    "ticks": Key(int, "ticks of delay"),
}
COMPARE_TYPES = {
    "golden": Key(str, "the golden run directory"),
    "atol": Key(NUM, "absolute tolerance (default for every field)"),
    "rtol": Key(NUM, "relative tolerance (default for every field)"),
    "fields": Key(dict, "MESSAGE:FIELD pattern -> { atol, rtol }"),
    "tolerances": Key(str, "a tolerance file"),
    "names": Key(list, "only these message names (globs)", items=str),
    "ignore": Key(list, "message names (globs) left out", items=str),
    "ignore_publisher": Key(bool, "compare messages whatever node published them"),
    "telemetry": Key(bool, "compare telemetry by decoded parameter (default true)"),
}
BATCH = {
    "runs": Key(int, "runs of blacklion batch (default for --runs)"),
    "dispersions": Key(list, "values drawn per run"),
}
DISPERSION = {
    "path": Key(str, "dotted path of the value, e.g. nodes.sc.config.omega_bn[0]", required=True),
    "normal": Key(dict, "{ std = S } or { mean = M, std = S }"),
    "uniform": Key(dict, "{ low = A, high = B }"),
    "choice": Key(list, "one of these values"),
}

_JSON = {str: "string", int: "integer", float: "number", bool: "boolean", list: "array"}
_JSON[dict] = "object"


def _tuple(t) -> tuple:
    return t if isinstance(t, tuple) else (t,)


def json_types(types) -> str | list[str]:
    """Python types (a key's) -> JSON Schema ``type``; int and float are "number"."""
    names = [_JSON[t] for t in _tuple(types)]
    if "number" in names and "integer" in names:
        names.remove("integer")
    return names[0] if len(names) == 1 else names


def _values(enum) -> list:
    if isinstance(enum, str):
        module, name = enum.split(":")
        enum = getattr(importlib.import_module(module), name)
    return sorted(enum) if isinstance(enum, dict | set | frozenset) else list(enum)


def key_schema(key: Key) -> dict:
    s: dict[str, Any] = {"type": json_types(key.types)}
    if key.doc:
        s["description"] = key.doc
    if key.enum is not None:
        s.pop("type")  # the values say it
        s["enum"] = _values(key.enum)
    if key.items is not None:
        item = {"type": json_types(key.items)}
        if list in _tuple(key.types):
            s.setdefault("items", item)
        if dict in _tuple(key.types):
            s["additionalProperties"] = item
    return s


def table_schema(keys: dict[str, Key], closed: bool = True, partial: bool = False) -> dict:
    """An object whose properties are ``keys`` (``partial``: none required)."""
    s: dict[str, Any] = {
        "type": "object",
        "properties": {k: key_schema(v) for k, v in keys.items()},
    }
    required = [k for k, v in keys.items() if v.required and not partial]
    if required:
        s["required"] = required
    if closed:
        s["additionalProperties"] = False
    return s


def model_schema(model: Any, title: str = "") -> dict:
    """A table's model (blacklion.models.Table) as a closed object: each key's type, its
    documentation, default and values, a sub-table's (or a list of them's) keys in turn."""
    from blacklion import models

    props = {}
    for k, f in model.model_fields.items():
        e = models.extra(model, k)
        p = key_schema(Key(models.python_types(f.annotation), f.description or "",
                           e.get("enum"), e.get("items")))  # fmt: skip
        sub = models.sub_table(f.annotation)
        if sub is not None:
            inner = model_schema(sub)
            if list in models.python_types(f.annotation):
                p["items"] = inner
            else:
                p |= {k2: v for k2, v in inner.items() if k2 != "type"}
        try:
            p["default"] = json.loads(json.dumps(f.default)) if f.default is not None else None
        except (TypeError, ValueError):
            pass
        if p.get("default") is None:
            p.pop("default", None)
        props[k] = p
    required = [k for k, f in model.model_fields.items() if f.is_required()]
    s: dict[str, Any] = {"type": "object", "properties": props, "additionalProperties": False}
    if required:
        s["required"] = required
    if title:
        s["title"] = title
    return s


def node_config_schema(node_type: str) -> dict:
    """The JSON Schema of one node type's ``config`` (``--node TYPE``)."""
    from blacklion.nodes import REGISTRY

    if node_type not in REGISTRY:
        raise KeyError(f"unknown node type {node_type!r} (known: {', '.join(sorted(REGISTRY))})")
    s = model_schema(REGISTRY[node_type].model(), f"config of a {node_type} node")
    return {"$schema": DRAFT, **s}


def _node(partial: bool = False) -> dict:
    from blacklion.nodes import REGISTRY

    s = table_schema(tables()["nodes"], partial=partial)
    if partial:  # a variant's node: its type may be the scenario's, so its config is free
        return s
    s["allOf"] = [
        {
            "if": {"properties": {"type": {"const": t}}, "required": ["type"]},
            "then": {"properties": {"config": {"$ref": f"#/$defs/config.{t}"}}},
        }
        for t in sorted(REGISTRY)
    ]
    return s


def _checks() -> dict:
    from blacklion.checks import KEYS

    types = {k: CHECK_TYPES[k] for k in sorted(KEYS)}
    return table_schema(types | {"name": _req(types["name"])})


def _req(key: Key) -> Key:
    return dataclasses.replace(key, required=True)


def _faults() -> dict:
    from blacklion.protocol.faults import KEYS

    names = sorted(set().union(*KEYS.values()))
    types = {k: FAULT_TYPES[k] for k in names}
    s = table_schema(types | {"name": _req(types["name"]), "kind": _req(types["kind"])})
    s["allOf"] = [  # each kind its own keys
        {
            "if": {"properties": {"kind": {"const": kind}}, "required": ["kind"]},
            "then": {"propertyNames": {"enum": sorted(keys)}},
        }
        for kind, keys in KEYS.items()
    ]
    return s


def _compare() -> dict:
    from blacklion.diff.golden import KEYS

    return table_schema({k: COMPARE_TYPES[k] for k in sorted(KEYS)})


def _batch() -> dict:
    s = table_schema(BATCH)
    s["properties"]["dispersions"]["items"] = table_schema(DISPERSION)
    return s


def schema() -> dict:
    """The JSON Schema of a scenario file."""
    from blacklion.nodes import REGISTRY
    from blacklion.report.config import Config as REPORT

    TABLES = tables()
    defs: dict[str, Any] = {
        f"config.{t}": model_schema(REGISTRY[t].model(), f"config of a {t} node")
        for t in sorted(REGISTRY)
    }
    defs |= {
        "controller": table_schema(TABLES["controller"]),
        "security": table_schema(TABLES["security"]),
        "recording": table_schema(TABLES["recording"]),
        "report": model_schema(REPORT),
        "compare": _compare(),
        "node": _node(),
        "check": _checks(),
        "fault": _faults(),
        "breakpoint": table_schema(TABLES["breakpoints"]),
        "poke": table_schema(TABLES["pokes"]),
        "batch": _batch(),
    }
    # the top level's tables and arrays of tables, by reference
    refs: dict[str, dict[str, Any]] = {
        k: {"$ref": f"#/$defs/{k}"} for k in ("controller", "security", "recording")
    }
    refs |= {"report": {"$ref": "#/$defs/report"}, "compare": {"$ref": "#/$defs/compare"}}
    for key, item in (
        ("nodes", "node"),
        ("checks", "check"),
        ("faults", "fault"),
        ("breakpoints", "breakpoint"),
        ("pokes", "poke"),
    ):
        refs[key] = {"type": "array", "items": {"$ref": f"#/$defs/{item}"}}
    refs["nodes"]["minItems"] = 1

    def top(partial: bool) -> dict:
        s = table_schema(TABLES[""], partial=partial)
        for k, ref in refs.items():
            s["properties"][k] = {"description": TABLES[""][k].doc, **ref}
        return s

    # a variant: any top-level key (tables merged key by key), nodes by name, a description
    variant = top(partial=True)
    variant["properties"]["description"] = {"type": "string", "description": "what it changes"}
    variant["properties"]["nodes"] = {
        "type": "object",
        "description": "node name -> the keys that replace that node's (config merged)",
        "additionalProperties": _node(partial=True),
    }
    out = top(partial=False)
    out["properties"]["batch"] = {
        "description": "blacklion batch (docs/batch.md)",
        "$ref": "#/$defs/batch",
    }
    out["properties"]["variants"] = {
        "type": "object",
        "description": "[variants.<name>]: laid over the scenario (blacklion run --variant)",
        "additionalProperties": variant,
    }
    out["allOf"] = [
        {"oneOf": [{"required": ["dt"]}, {"required": ["dt_ns"]}]},
        {"oneOf": [{"required": ["duration"]}, {"required": ["ticks"]}]},
    ]
    return {
        "$schema": DRAFT,
        "title": "Black Lion scenario",
        "description": "A Black Lion scenario file (docs/scenario.md)",
        **out,
        "$defs": defs,
    }


def dumps(s: dict) -> str:
    return json.dumps(s, indent=2, sort_keys=True, ensure_ascii=False) + "\n"
