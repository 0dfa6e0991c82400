"""The Python API (blacklion.api) checks a value's type by the loader's own rule
(fields.type_ok, as nodes.validate_config applies it) and reads a scenario file once."""

import tomllib

import pytest

from blacklion import api, fields
from blacklion import scenario as sc

TYPES = [int, float, (int, float), bool, (int, float, bool, str), str, list, (list, str)]
VALUES = [1, 1.5, True, "x", [1], {}]


@pytest.mark.parametrize("types", TYPES, ids=repr)
def test_a_value_the_api_takes_is_one_the_loader_takes(types):
    schema = {"k": (types, None)}
    for v in VALUES:
        try:
            fields.validate_config(schema, {"k": v}, "x.toml", "config")
            loader = True
        except sc.ScenarioError:
            loader = False
        cfg = api.NodeConfig({}, schema, "nodes.a.config")
        try:
            cfg.k = v
            took = True
        except TypeError as exc:
            took = False
            assert f"nodes.a.config.k must be {fields.type_names(types)}" in str(exc)
        assert took == loader == fields.type_ok(v, types), (types, v)


def test_an_int_is_not_a_float_where_only_float_is_declared():
    cfg = api.NodeConfig({}, {"gain": (float, 1.0)}, "nodes.a.config")
    with pytest.raises(TypeError, match="must be float"):
        cfg.gain = 2  # as the loader: `gain = 2` in the file is refused too


def test_the_top_level_attributes_take_the_models_types(write_scenario):
    s = api.load(write_scenario("dt = 0.1\nduration = 1\n[[nodes]]\nname = 'a'\ntype = 'null'\n"))
    s.dt = "0.05"  # exact seconds as a string, as in the file
    s.ticks = 4
    assert "duration" not in s.data and s.validate().ticks == 4
    for attr, bad in (("seed", True), ("seed", 1.5), ("ticks", "4"), ("name", 3), ("pace", [])):
        with pytest.raises(TypeError, match=f"scenario.{attr} must be"):
            setattr(s, attr, bad)


def test_load_parses_the_file_once(write_scenario, monkeypatch):
    path = write_scenario(
        "dt = 0.1\nduration = 1\n[[nodes]]\nname = 'a'\ntype = 'null'\n[variants.slow]\npace = 1\n"
    )
    calls = []
    real = tomllib.loads
    monkeypatch.setattr(sc.tomllib, "loads", lambda text: calls.append(1) or real(text))
    s = api.load(path, variant="slow")
    assert len(calls) == 1
    assert s.pace == 1 and s.name.endswith("_slow") and "variants" not in s.data
    s.seed = 3
    assert "seed" not in sc.read(path)  # the editable copy is the API's own
