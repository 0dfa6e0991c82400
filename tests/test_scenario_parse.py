"""The scenario loader's parse of every shipped scenario and variant is the one pinned in
tests/data/scenario_parse.json (written by the hand-written loader before the typed models
replaced it): the values a run gets, so its recording, are unchanged.

Regenerate (only when a shipped scenario changes on purpose):
    python tests/test_scenario_parse.py > tests/data/scenario_parse.json
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "scenario_parse.json"


def shipped() -> list[tuple[str, str | None]]:
    out: list[tuple[str, str | None]] = []
    for f in sorted(ROOT.glob("scenarios/*.toml")) + sorted(ROOT.glob("examples/*/scenario.toml")):
        rel = str(f.relative_to(ROOT))
        out.append((rel, None))
        out += [(rel, v) for v in tomllib.loads(f.read_text()).get("variants", {})]
    return out


def plain(x):
    """A JSON value of the parse, with this checkout's path as <root>."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {"__class__": type(x).__name__} | {
            f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)
        }
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain(v) for v in x]
    if isinstance(x, Path):
        x = str(x)
    if isinstance(x, str):
        return x.replace(str(ROOT), "<root>")
    if x is None or isinstance(x, bool | int | float):
        return x if not isinstance(x, float) else repr(x)  # a float's exact value
    return {"__repr__": repr(x).replace(str(ROOT), "<root>")}


def parse(rel: str, variant: str | None):
    from blacklion import scenario

    return plain(scenario.load(ROOT / rel, variant))


def key(rel: str, variant: str | None) -> str:
    return f"{rel}:{variant or ''}"


def _golden() -> dict:
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("name", sorted(_golden()) if GOLDEN.exists() else [])
def test_the_parse_of_every_shipped_scenario_is_unchanged(name):
    rel, _, variant = name.rpartition(":")
    assert parse(rel, variant or None) == _golden()[name]


def test_the_golden_parse_covers_the_shipped_scenarios():
    names = {key(*s) for s in shipped()}
    assert len(_golden()) >= len(names) - 2  # (one may need generated files: build/mdb.xml)
    assert set(_golden()) <= names


if __name__ == "__main__":
    from blacklion.fields import ScenarioError

    out = {}
    for rel, v in shipped():
        try:
            out[key(rel, v)] = parse(rel, v)
        except ScenarioError as exc:  # a generated file this checkout has not built
            print(f"skipped {key(rel, v)}: {exc}", file=sys.stderr)
    print(json.dumps(out, indent=1, sort_keys=True))
