"""Typed tables (pydantic v2): the base of every table a scenario file holds, declared once.

A TOML table is a ``Table`` model: its keys, their types and defaults and a line of
documentation each (``key(doc, default)``). The scenario's own tables are
blacklion.scenario_models; each node type's ``config`` is the ``Config`` model of its
``nodes/<type>/config.py``, its sub-tables models of their own (``wheels = { ... }``). From a
model come:

- ``check(Model, data, source, field)``: keys and types checked (unknown keys, missing
  required keys, a value of the wrong type), the first mistake raised as ``ScenarioError``
  with the file and the field's path (``nodes[1].config.wheels.type``) in the loader's words
  (``must be int or float (got 'x')``, ``unknown key (did you mean 'mass_kg'?)``);
- ``filled(Model, data)``: the table as written, with the defaults of the keys left out (the
  config a node is launched with, and what the recordings and the golden parse hold: nested
  tables stay as written);
- ``config_table(Model)``: key -> (types, default), the shape the Python API's attributes
  check assignments against (``blacklion.api``);
- ``blacklion.scenario_schema``: the JSON Schema, nested tables included.

Values beyond types (ranges, shapes, names, rules between keys) are checked by the owner of
the table on the typed result, with its own words.

The types are strict, as the hand-written loader was: ``true`` is not an int, ``1`` is not a
string; ``int | float`` where either is taken (an int stays an int).

Why pydantic and not msgspec (both measured, docs/scenario.md): its errors are structured (the
path, a type code, the value), which is what renders the messages above. It costs ~135 ms of
CPU to import: the fork server imports it once for every Python node it forks
(blacklion.forkserver).
"""

from __future__ import annotations

import copy
import difflib
import types
import typing
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from blacklion.fields import ScenarioError

NUM = int | float
SECONDS = int | float | str  # exact seconds: a number or a decimal string ("0.1")
SCALAR = int | float | bool | str


def key(doc: str, default: Any = None, *, enum: Any = None, items: Any = None) -> Any:
    """A table's key: its documentation, its default (``...``: required), the allowed values
    (a tuple, or "module:NAME" of the code's own) and a list's or table's element type."""
    extra = {k: v for k, v in (("enum", enum), ("items", items)) if v is not None}
    return Field(default, description=doc, json_schema_extra=extra or None)


class Table(BaseModel):
    """A TOML table: only its declared keys, each of its declared type."""

    model_config = ConfigDict(extra="forbid", strict=True)


def python_types(annotation: Any) -> tuple[type, ...]:
    """A field's annotation as the tuple of Python types it takes (None left out; a table's
    model is ``dict``, a list of them ``list``)."""
    args = typing.get_args(annotation) if _is_union(annotation) else (annotation,)
    out = []
    for a in args:
        a = typing.get_origin(a) or a
        if a is type(None):
            continue
        out.append(dict if isinstance(a, type) and issubclass(a, BaseModel) else a)
    return tuple(out)


def extra(model: type[Table], name: str) -> dict:
    """A field's ``enum`` and ``items`` (``key``'s)."""
    e = model.model_fields[name].json_schema_extra
    return e if isinstance(e, dict) else {}


def sub_table(annotation: Any) -> type[Table] | None:
    """The model of a key whose value is a table, or a list of tables (else None)."""
    for a in typing.get_args(annotation) if _is_union(annotation) else (annotation,):
        if isinstance(a, type) and issubclass(a, Table):
            return a
        args = typing.get_args(a)
        if typing.get_origin(a) is list and args and isinstance(args[0], type):
            if issubclass(args[0], Table):
                return args[0]
    return None


def config_table(model: type[Table]) -> dict[str, tuple[tuple[type, ...], Any]]:
    """``model``'s keys as key -> (types, default): what the API's attributes check."""
    return {k: (python_types(f.annotation), f.default) for k, f in model.model_fields.items()}


def filled(model: type[Table], data: dict) -> dict:
    """``data`` (checked) with the defaults of the keys it leaves out, in declaration order."""
    out = dict(data)
    for k, f in model.model_fields.items():
        if k not in out:
            out[k] = copy.deepcopy(f.default)
    return out


#: an error's rank in the order a reader meets mistakes (the lowest is reported)
Order = Callable[[Any, Any], Any]


def input_order(error: Any, data: Any) -> Any:
    """The first key of the table as written that is wrong, then a missing required key."""
    head = error["loc"][0] if error["loc"] else None
    if isinstance(data, dict) and head in data:
        return (0, list(data).index(head))
    return (1, 0)


def check(
    model: type[Table], data: Any, source: str, field: str = "", order: Order = input_order
) -> Table:
    """``data`` as a ``model``, or the first mistake (by ``order``) as ScenarioError; ``field``
    is the table's own path (``nodes[0].config``), prefixed to every key's."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = min(exc.errors(), key=lambda e: order(e, data))
        raise _error(model, first, data, source, field) from None


def _error(model: type[Table], first: Any, data: Any, source: str, path: str) -> ScenarioError:
    """``first`` of pydantic's errors in the loader's words, its loc walked through the models."""
    value, at_table = data, True  # at_table: the loc points at a whole table
    loc = list(first["loc"])
    if not isinstance(data, dict):
        return ScenarioError(
            source, path or "(top level)", f"must be a table (got {type(data).__name__})"
        )
    while loc:
        seg = loc.pop(0)
        if seg not in model.model_fields:  # an unknown key of this table
            known = sorted(model.model_fields)
            close = difflib.get_close_matches(str(seg), known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(known)})"
            return ScenarioError(source, _join(path, str(seg)), "unknown key" + hint)
        path, value, at_table = _join(path, str(seg)), value.get(seg), False
        annotation = model.model_fields[seg].annotation
        sub = sub_table(annotation)
        if sub is None:
            break
        if isinstance(value, list) and loc and isinstance(loc[0], int):
            i = loc.pop(0)
            path, value, at_table = f"{path}[{i}]", value[i], True
        if not loc or not isinstance(value, dict):
            break
        model = sub
    if first["type"] == "missing":
        field = _join(path, str(first["loc"][-1])) if at_table or not path else path
        return ScenarioError(source, field, "is required")
    if at_table:
        return ScenarioError(source, path, f"must be a table (got {type(value).__name__})")
    names = " or ".join(
        t.__name__ for t in python_types(model.model_fields[_last(path)].annotation)
    )
    return ScenarioError(source, path, f"must be {names} (got {value!r})")


def _is_union(annotation: Any) -> bool:
    return typing.get_origin(annotation) in (typing.Union, types.UnionType)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _last(path: str) -> str:
    return path.rsplit(".", 1)[-1].split("[")[0]


def checked(model: type[Table], data: Any, source: str, field: str) -> dict:
    """``data`` checked against ``model`` (ScenarioError on the first mistake), with the
    defaults of the keys it leaves out: a node's config as it is launched with."""
    check(model, data, source, field)
    return filled(model, data)


def check_key(model: type[Table], name: str, value: Any, source: str, field: str) -> None:
    """``value`` as ``model``'s key ``name`` (its sub-table's keys and types too), or the
    first mistake in it as ScenarioError; the table's other keys are not looked at."""
    try:
        model.model_validate({name: value})
    except ValidationError as exc:
        mine = [e for e in exc.errors() if e["loc"] and e["loc"][0] == name]
        if mine:
            raise _error(model, mine[0], {name: value}, source, field) from None
