"""The scenario JSON Schema (blacklion.scenario_schema, `blacklion scenario schema`): every
shipped scenario and each of its variants validates, mistakes are refused by it and by
from_dict alike, and its declarations are the keys from_dict reads."""

import json
import subprocess
import sys
import tomllib

import pytest
from conftest import ROOT

from blacklion import scenario as sc
from blacklion import scenario_schema as ss
from blacklion.nodes import REGISTRY

jsonschema = pytest.importorskip("jsonschema")

SHIPPED = sorted(
    [*ROOT.glob("scenarios/*.toml"), *ROOT.glob("examples/**/scenario*.toml")],
    key=lambda p: str(p),
)
GOOD = {"dt": 0.1, "duration": 1, "nodes": [{"name": "a", "type": "null"}]}
BSK = {"dt": 0.1, "duration": 1, "nodes": [{"name": "sc", "type": "basilisk", "config": {}}]}


@pytest.fixture(scope="module", params=["Draft202012Validator", "Draft7Validator"])
def validator(request):
    """Draft 2020-12, and draft 7 as well: Taplo's validator (the Rust jsonschema crate
    without its 2019-09/2020-12 features) reads the schema as draft 7, so it must use only
    keywords that mean the same there (if/then, $ref to a JSON pointer into $defs)."""
    cls = getattr(jsonschema, request.param)
    s = ss.schema()
    cls.check_schema(s)
    return cls(s)


def _errors(validator, data) -> list[str]:
    return [
        f"{'/'.join(map(str, e.absolute_path)) or '(top)'}: {e.message}"
        for e in validator.iter_errors(data)
    ]


def _cases():
    for path in SHIPPED:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
        name = str(path.relative_to(ROOT))
        yield pytest.param(data, id=name)
        variants = data.get("variants", {})
        base = {k: v for k, v in data.items() if k not in ss.FILE_KEYS}
        for v, patch in variants.items():
            yield pytest.param(sc.apply_variant(base, v, patch, name), id=f"{name}:{v}")


def test_the_shipped_scenarios_are_found():
    names = {p.name for p in SHIPPED}
    assert {"flatsat.toml", "bsk_closed_loop.toml", "scenario.toml"} <= names
    assert len(SHIPPED) >= 9


@pytest.mark.parametrize("data", list(_cases()))
def test_every_shipped_scenario_and_variant_validates(validator, data):
    assert _errors(validator, data) == []


def _from_dict_error(data) -> sc.ScenarioError:
    with pytest.raises(sc.ScenarioError) as exc:
        sc.from_dict(data, "x.toml")
    return exc.value


def test_the_good_scenarios_load(validator):
    assert _errors(validator, GOOD) == []
    sc.from_dict(GOOD, "x.toml")
    assert _errors(validator, BSK) == []


def test_a_misspelt_top_level_key_is_refused(validator):
    data = {**GOOD, "seeed": 3}
    assert any("seeed" in e and "(top)" in e for e in _errors(validator, data))
    exc = _from_dict_error(data)
    assert exc.field == "seeed" and "did you mean 'seed'" in str(exc)


def test_a_misspelt_basilisk_config_key_is_refused(validator):
    data = json.loads(json.dumps(BSK))
    data["nodes"][0]["config"] = {"mass_kgg": 10.0}
    errors = _errors(validator, data)
    assert any(e.startswith("nodes/0/config") and "mass_kgg" in e for e in errors), errors
    exc = _from_dict_error(data)
    assert exc.field == "nodes[0].config.mass_kgg" and "unknown key" in str(exc)
    # the same key on a router node's free config is the Router's business
    router = {**GOOD, "nodes": [{"name": "a", "router": "m:C", "config": {"mass_kgg": 1}}]}
    assert _errors(validator, router) == []


@pytest.mark.parametrize(
    "change, path, field",
    [
        (lambda d: d.update(seed="7"), "seed", "seed"),
        (lambda d: d["nodes"][0].update(required="yes"), "nodes/0/required", "nodes[0].required"),
        (
            lambda d: d["nodes"][0]["config"].update(mass_kg="heavy"),
            "nodes/0/config/mass_kg",
            "nodes[0].config.mass_kg",
        ),
        (
            lambda d: d.update(controller={"port": "5570"}),
            "controller/port",
            "controller.port",
        ),
    ],
)
def test_a_wrong_type_is_refused(validator, change, path, field):
    data = json.loads(json.dumps(BSK))
    change(data)
    errors = _errors(validator, data)
    assert any(e.startswith(path + ":") for e in errors), errors
    assert _from_dict_error(data).field == field


@pytest.mark.parametrize(
    "data, path",
    [
        ({**GOOD, "dt_ns": 5}, "(top)"),  # dt or dt_ns, not both
        ({k: v for k, v in GOOD.items() if k != "duration"}, "(top)"),  # duration or ticks
        ({**GOOD, "nodes": []}, "nodes"),
        ({**GOOD, "nodes": [{"type": "null"}]}, "nodes/0"),  # a node needs a name
        ({**GOOD, "nodes": [{"name": "a", "type": "warp"}]}, "nodes/0/type"),
        ({**GOOD, "controller": {"transport": "udp"}}, "controller/transport"),
        ({**GOOD, "faults": [{"name": "a.b", "kind": "drop", "field": "x"}]}, "faults/0"),
        ({**GOOD, "checks": [{"name": "c", "expect": "1", "mode": "often"}]}, "checks/0/mode"),
        ({**GOOD, "pokes": [{"tick": 1, "node": "a"}]}, "pokes/0"),
    ],
)
def test_other_mistakes_are_refused_by_both(validator, data, path):
    errors = _errors(validator, data)
    assert any(e.startswith(path + ":") for e in errors), errors
    _from_dict_error(data)


def _wrong(key: ss.Key):
    """A value of a type ``key`` does not take."""
    types = key.types if isinstance(key.types, tuple) else (key.types,)
    return next(v for v in ({"t": 1}, 3.5, "x", True) if not isinstance(v, types) or (
        isinstance(v, bool) and bool not in types))  # fmt: skip


def _table_paths():
    """(table, where its keys go in GOOD's copy, the field path from_dict names)."""
    yield "", lambda d: d, ""
    for t in ("controller", "security", "recording"):
        yield t, lambda d, t=t: d.setdefault(t, {}), f"{t}."
    yield "nodes", lambda d: d["nodes"][0], "nodes[0]."
    yield "breakpoints", lambda d: d.setdefault("breakpoints", [{"at": 0.5}])[0], "breakpoints[0]."
    poke = {"tick": 1, "node": "a", "variable": "v", "value": 1}
    yield "pokes", lambda d: d.setdefault("pokes", [dict(poke)])[0], "pokes[0]."


def test_the_schema_declares_the_models_keys_and_both_refuse_a_wrong_type(validator):
    """One source of truth: scenario_schema's tables are scenario_models' fields, and for every
    key of every table a value of the wrong type is refused by the schema and by from_dict,
    which names that key."""
    from blacklion import scenario_models as sm

    assert set(ss.TABLES) == set(sm.TABLES)
    for table, place, prefix in _table_paths():
        assert set(ss.TABLES[table]) == set(sm.TABLES[table].model_fields), table
        for k, key in ss.TABLES[table].items():
            data = json.loads(json.dumps(GOOD))
            place(data)[k] = _wrong(key)
            if table == "" and k in ("dt_ns", "ticks"):  # (given instead of dt / duration)
                data.pop({"dt_ns": "dt", "ticks": "duration"}[k])
            exc = _from_dict_error(data)
            assert exc.field == prefix + k and "must be" in str(exc), (table, k, str(exc))
            assert _errors(validator, data), (table, k)


def test_the_declared_key_types_cover_the_modules_keys():
    from blacklion.checks import KEYS as CHECKS
    from blacklion.diff.golden import KEYS as COMPARE
    from blacklion.protocol.faults import KEYS as FAULTS

    assert set(ss.CHECK_TYPES) == CHECKS
    assert set(ss.COMPARE_TYPES) == COMPARE
    assert set(ss.FAULT_TYPES) == set().union(*FAULTS.values())
    from blacklion.batch import DISTRIBUTIONS

    assert set(ss.DISPERSION) == {"path", *DISTRIBUTIONS}


def test_the_file_level_tables_validate(validator):
    data = {
        **GOOD,
        "batch": {"runs": 4, "dispersions": [{"path": "seed", "choice": [1, 2]}]},
        "compare": {"golden": "runs/g", "atol": 1e-9, "names": ["a.*"]},
        "report": {"spacecraft": "a"},
        "variants": {"slow": {"description": "d", "pace": 1, "nodes": {"a": {"config": {}}}}},
    }
    assert _errors(validator, data) == []
    bad = {**data, "batch": {"runz": 4}}
    assert any(e.startswith("batch:") for e in _errors(validator, bad))
    bad = {**data, "variants": {"slow": {"bogus": 1}}}
    assert any(e.startswith("variants/slow:") for e in _errors(validator, bad))


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "blacklion", "scenario", "schema", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_the_cli_prints_a_valid_json_schema(tmp_path):
    r = _cli()
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    jsonschema.Draft202012Validator.check_schema(s)
    assert s == ss.schema()
    assert r.stdout == json.dumps(s, indent=2, sort_keys=True, ensure_ascii=False) + "\n"
    assert set(s["$defs"]) >= {f"config.{t}" for t in REGISTRY}
    out = tmp_path / "scenario.schema.json"
    assert _cli("--out", str(out)).returncode == 0
    assert out.read_text(encoding="utf-8") == r.stdout


def test_the_cli_prints_one_node_types_config_schema():
    r = _cli("--node", "basilisk")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    jsonschema.Draft202012Validator.check_schema(s)
    assert set(s["properties"]) == set(REGISTRY["basilisk"].schema())
    assert s["additionalProperties"] is False
    v = jsonschema.Draft202012Validator(s)
    assert not list(v.iter_errors({"mass_kg": 10}))
    assert list(v.iter_errors({"mass_kgg": 10}))
    r = _cli("--node", "warp")
    assert r.returncode == 2 and "unknown node type 'warp'" in r.stderr
