"""The Python API for notebooks and scripts: load a scenario, change it with attributes, run it,
read the result as DataFrames (docs/python-api.md).

    sc = blacklion.load("scenarios/flatsat.toml", variant="native")
    sc.duration = 120.0
    sc.nodes["sc"].config.omega_bn_b_rad_s = [0.01, -0.01, 0.005]
    result = sc.run("runs/x")
    result.recording["sc.truth"]          # a pandas DataFrame per message name

A ``Scenario`` here is the editable scenario file (its tables after a variant); ``run`` checks
it with the same validator as ``blacklion run`` (a ``ScenarioError`` naming the field) and runs
it with the same runner. A node of a shipped type (``type = "basilisk"``...) knows its config
keys and their types, so a misspelt key or a wrong type is refused as it is set.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from blacklion import scenario as _scenario
from blacklion.fields import type_names, type_ok

__all__ = ["NodeConfig", "NodeView", "RunResult", "Scenario", "load"]


def load(path, variant: str | None = None) -> Scenario:
    """The scenario file at ``path`` (with ``variant``'s changes applied), checked as
    ``blacklion run`` checks it (a ScenarioError naming the file and field)."""
    path = Path(path)
    data = _scenario.read(path)  # parsed once: checked here, then edited by the caller
    _scenario.from_file(data, path, variant)  # every check of `blacklion run`, variants too
    data = copy.deepcopy(data)
    variants = data.pop("variants", {})
    data.pop("batch", None)  # [batch] is `blacklion batch`'s
    if variant is not None:
        data = _scenario.apply_variant(data, variant, variants[variant], str(path))
    return Scenario(data, source=str(path), base_dir=path.resolve().parent, variant=variant)


def _check(where: str, key: str, value: Any, types: type | tuple[type, ...]) -> None:
    """The loader's rule for a key's type (``fields.type_ok``), as a TypeError when set."""
    if not type_ok(value, types):
        raise TypeError(f"{where}.{key} must be {type_names(types)} (got {value!r})")


class NodeConfig:
    """A node's ``config`` table as attributes. For a shipped node type the keys are its
    ``Config`` model's (``blacklion.nodes``): an unknown key or a value of the wrong type is
    refused here; reading a key not set gives the type's default. A sub-table (``wheels``,
    ``srp``) is a ``NodeConfig`` of its own model: ``cfg.wheels.type = "Honeywell_HR12"`` sets
    one of its keys (on a copy of the default if the table was not set). Lists of tables are
    plain values: assign a whole new one to change it (it is checked as it is set)."""

    def __init__(self, table: dict, model: Any, where: str, parent: tuple | None = None):
        object.__setattr__(self, "_table", table)
        object.__setattr__(self, "_model", model)
        object.__setattr__(self, "_where", where)
        object.__setattr__(self, "_parent", parent)  # (NodeConfig, key) it is not yet set in

    def _known(self, key: str) -> None:
        if self._model is not None and key not in self._model.model_fields:
            known = ", ".join(sorted(self._model.model_fields))
            raise AttributeError(f"{self._where} has no key {key!r} (known: {known})")

    def __getattr__(self, key: str) -> Any:
        if key.startswith("_"):
            raise AttributeError(key)
        self._known(key)
        if key not in self._table and self._model is None:
            raise AttributeError(f"{self._where} has no key {key!r} set")
        if key in self._table:
            value, parent = self._table[key], None
        else:
            value, parent = copy.deepcopy(self._model.model_fields[key].default), (self, key)
        sub = self._sub(key)
        if sub is not None and isinstance(value, dict):
            return NodeConfig(value, sub, f"{self._where}.{key}", parent)
        return value

    def _sub(self, key: str) -> Any:
        """The model of ``key`` if its value is one table (not a list of them)."""
        from blacklion import models

        if self._model is None:
            return None
        annotation = self._model.model_fields[key].annotation
        return None if list in models.python_types(annotation) else models.sub_table(annotation)

    def __setattr__(self, key: str, value: Any) -> None:
        self._known(key)
        if self._model is not None:
            from blacklion import models

            field = self._model.model_fields[key]
            _check(self._where, key, value, models.python_types(field.annotation))
            try:
                models.check_key(self._model, key, value, "", self._where)
            except _scenario.ScenarioError as exc:
                raise TypeError(f"{exc.field}: {exc.message}") from None
        self._table[key] = value
        self._attach()

    def _attach(self) -> None:
        """A sub-table read from its default and then set becomes its parent's value."""
        if self._parent is not None:
            parent, key = self._parent
            parent._table[key] = self._table
            object.__setattr__(self, "_parent", None)
            parent._attach()

    def __delattr__(self, key: str) -> None:
        self._table.pop(key, None)

    def __dir__(self) -> list[str]:
        return sorted(set(self._table) | set(self._model.model_fields if self._model else ()))

    def to_dict(self) -> dict:
        """The keys set in the scenario (not the defaults)."""
        return copy.deepcopy(self._table)

    def __repr__(self) -> str:
        return f"NodeConfig({self._table!r})"


class NodeView:
    """One ``[[nodes]]`` table: its name, how it starts, its ``config`` and ``env``."""

    def __init__(self, table: dict):
        self._table = table

    @property
    def name(self) -> str:
        return self._table["name"]

    @property
    def type(self) -> str | None:
        return self._table.get("type")

    @property
    def config(self) -> NodeConfig:
        from blacklion.nodes import REGISTRY

        table = self._table.setdefault("config", {})
        t = REGISTRY.get(self.type) if self.type else None
        where = f"nodes.{self.name}.config"
        return NodeConfig(table, t.model() if t is not None else None, where)

    @property
    def env(self) -> dict:
        return self._table.setdefault("env", {})

    def __repr__(self) -> str:
        how = next((f"{k}={self._table[k]!r}" for k in ("type", "router", "command")
                    if k in self._table), "external")  # fmt: skip
        return f"NodeView({self.name!r}, {how})"


class _Nodes(Mapping):
    def __init__(self, tables: list[dict]):
        self._tables = tables

    def __getitem__(self, name: str) -> NodeView:
        for t in self._tables:
            if t.get("name") == name:
                return NodeView(t)
        raise KeyError(f"no node {name!r} (nodes: {', '.join(self)})")

    def __iter__(self) -> Iterator[str]:
        return (str(t.get("name")) for t in self._tables)

    def __len__(self) -> int:
        return len(self._tables)


class Scenario:
    """An editable scenario: the top-level keys as attributes, ``nodes[name]`` for the nodes,
    ``data`` for anything else (``[[checks]]``, ``[recording]``...), ``run`` to run it."""

    def __init__(
        self,
        data: dict,
        source: str = "<scenario>",
        base_dir: Path | None = None,
        variant: str | None = None,
    ):
        self.data = data
        self.source = source
        self.base_dir = base_dir
        self.variant = variant

    def _get(self, key: str, default: Any = None) -> Any:
        return self.data.get(key, default)

    def _set(self, key: str, value: Any, instead_of: str | None = None) -> None:
        from blacklion import scenario_models as sm  # the key's types: the file's model's

        _check("scenario", key, value, sm.python_types(sm.Top.model_fields[key].annotation))
        self.data[key] = value
        if instead_of:
            self.data.pop(instead_of, None)

    name = property(lambda s: s._get("name"), lambda s, v: s._set("name", v))
    seed = property(lambda s: s._get("seed", 0), lambda s, v: s._set("seed", v))
    pace = property(lambda s: s._get("pace", "max"), lambda s, v: s._set("pace", v))
    dt = property(lambda s: s._get("dt"), lambda s, v: s._set("dt", v, "dt_ns"))
    duration = property(lambda s: s._get("duration"), lambda s, v: s._set("duration", v, "ticks"))
    ticks = property(lambda s: s._get("ticks"), lambda s, v: s._set("ticks", v, "duration"))
    start_time = property(lambda s: s._get("start_time", 0), lambda s, v: s._set("start_time", v))

    @property
    def nodes(self) -> Mapping[str, NodeView]:
        return _Nodes(self.data.setdefault("nodes", []))

    def add_node(self, name: str, **table: Any) -> NodeView:
        """A new ``[[nodes]]`` table (``type=``/``router=``/``command=``, ``config=``...)."""
        if name in self.nodes:
            raise ValueError(f"a node {name!r} is already in the scenario")
        self.data.setdefault("nodes", []).append({"name": name, **table})
        return self.nodes[name]

    def remove_node(self, name: str) -> None:
        self.nodes[name]  # KeyError naming the nodes if there is none
        self.data["nodes"] = [t for t in self.data["nodes"] if t.get("name") != name]

    def copy(self) -> Scenario:
        """An independent copy (for a sweep: change the copy, run it)."""
        return Scenario(copy.deepcopy(self.data), self.source, self.base_dir, self.variant)

    def validate(self) -> _scenario.Scenario:
        """The checked scenario ``run`` would start; ScenarioError naming the field if not."""
        spec = _scenario.from_dict(copy.deepcopy(self.data), self.source, self.base_dir)
        spec.variant = self.variant
        return spec

    def run(self, out=None, quiet: bool = True) -> RunResult:
        """Run it (to the end, at its pace) into ``out`` (default: runs/<name>-<time>, as
        ``blacklion run``); the result whatever the outcome (look at ``status``)."""
        from blacklion import runner

        spec = self.validate()
        run_dir = Path(out) if out is not None else runner.default_run_dir(spec)
        summary = runner.run(spec, run_dir, quiet=quiet)
        return RunResult(run_dir, summary)

    def __repr__(self) -> str:
        return f"Scenario({self.name!r}, {len(self.nodes)} nodes, from {self.source})"


class RunResult:
    """A finished run: its summary, its checks and its recording (pandas DataFrames)."""

    def __init__(self, run_dir: Path, summary: dict):
        self.run_dir = Path(run_dir)
        self.summary = summary
        self._recording: dict | None = None

    @property
    def status(self) -> str:
        return self.summary.get("status", "")

    @property
    def ok(self) -> bool:
        """Completed, and every [[checks]] passed."""
        checks = self.summary.get("checks") or []
        return self.status == "completed" and all(c["status"] == "passed" for c in checks)

    @property
    def checks(self):
        """One row per [[checks]]: name, status, and what it found."""
        import pandas as pd

        return pd.DataFrame(self.summary.get("checks") or [])

    @property
    def recording(self) -> dict:
        """Message name -> DataFrame (``blacklion.recording.load``), read once."""
        if self._recording is None:
            from blacklion import recording

            self._recording = recording.load(self.run_dir)
        return self._recording

    def key_figures(self) -> dict:
        """The run report's numbers (report.json; written now if the run made none)."""
        path = self.run_dir / "report.json"
        if not path.exists():
            from blacklion import report

            report.generate(self.run_dir)
        return json.loads(path.read_text())

    def figure(self, name: str = "attitude") -> Path:
        """A report figure's file (attitude.png is the paper's Figure 14)."""
        path = self.run_dir / f"{name}.png"
        if not path.exists():
            self.key_figures()
        return path

    def __repr__(self) -> str:
        return f"RunResult({self.status!r}, {self.run_dir})"
