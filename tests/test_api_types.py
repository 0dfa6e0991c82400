"""The Python API (blacklion.api) checks a value's type by the loader's own rule
(fields.type_ok, as the models of blacklion.models apply it) and reads a scenario file once."""

import functools
import operator
import tomllib

import pydantic
import pytest

from blacklion import api, fields, models
from blacklion import scenario as sc

TYPES = [int, (int, float), bool, (int, float, bool, str), str, list, (list, str), dict]
VALUES = [1, 1.5, True, "x", [1], {}]


def model_of(types) -> type:
    """A table with one key ``k`` of ``types``, as a node type's Config declares it."""
    annotation = functools.reduce(operator.or_, types) if isinstance(types, tuple) else types
    return pydantic.create_model("M", __base__=models.Table, k=(annotation | None, None))


@pytest.mark.parametrize("types", TYPES, ids=repr)
def test_a_value_the_api_takes_is_one_the_loader_takes(types):
    model = model_of(types)
    for v in VALUES:
        try:
            models.check(model, {"k": v}, "x.toml", "config")
            loader = True
        except sc.ScenarioError:
            loader = False
        cfg = api.NodeConfig({}, model, "nodes.a.config")
        try:
            cfg.k = v
            took = True
        except TypeError as exc:
            took = False
            assert f"nodes.a.config.k must be {fields.type_names(types)}" in str(exc)
        assert took == loader == fields.type_ok(v, types), (types, v)


def all_models():
    from blacklion.nodes import REGISTRY
    from blacklion.report.config import Config as Report
    from blacklion.scenario_models import TABLES

    seen, todo = [], [*TABLES.values(), Report, *(t.model() for t in REGISTRY.values())]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.append(m)
            todo += [s for f in m.model_fields.values() if (s := models.sub_table(f.annotation))]
    return seen


def test_no_key_is_a_bare_float():
    """pydantic takes an int for a ``float`` key (and makes it a float), ``type_ok`` does not:
    a number is declared ``NUM`` (int | float), where the two rules agree."""
    for m in all_models():
        for name, f in m.model_fields.items():
            types = models.python_types(f.annotation)
            assert not (float in types and int not in types), f"{m.__name__}.{name}: {types}"


def test_a_sub_table_is_a_view_of_its_model(write_scenario):
    class Tank(models.Table):
        propellant_kg: models.NUM = models.key("kg", 10.0)
        model: str = models.key("the tank model", "constant_volume")

    class Config(models.Table):
        tank: Tank = models.key("the tank", {"model": "constant_volume"})
        gain: models.NUM = models.key("a gain", 1.0)

    table: dict = {}
    cfg = api.NodeConfig(table, Config, "nodes.a.config")
    assert cfg.tank.propellant_kg == 10.0 and table == {}  # read: the defaults, nothing set
    cfg.tank.propellant_kg = 20
    assert table == {"tank": {"model": "constant_volume", "propellant_kg": 20}}
    with pytest.raises(TypeError, match=r"nodes\.a\.config\.tank\.propellant_kg must be int or"):
        cfg.tank.propellant_kg = "x"
    with pytest.raises(AttributeError, match="has no key 'kg'"):
        cfg.tank.kg = 1
    with pytest.raises(TypeError, match=r"nodes\.a\.config\.tank\.kg: unknown key"):
        cfg.tank = {"kg": 1}
    assert table["tank"]["propellant_kg"] == 20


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


def test_a_basilisk_sub_table_is_set_key_by_key(write_scenario):
    s = api.load(
        write_scenario("dt = 0.1\nduration = 1\n[[nodes]]\nname = 'sc'\ntype = 'basilisk'\n")
    )
    cfg = s.nodes["sc"].config
    cfg.wheels.type = "Honeywell_HR12"
    cfg.srp.area_m2 = 5.0
    assert s.data["nodes"][0]["config"] == {
        "wheels": {"type": "Honeywell_HR12", "max_momentum_nms": 50.0, "layout": "pyramid"},
        "srp": {"area_m2": 5.0},
    }
    assert s.validate().nodes[0].config["wheels"]["type"] == "Honeywell_HR12"
    with pytest.raises(TypeError, match=r"nodes\.sc\.config\.thrusters\[0\]\.isp_s: must be int"):
        cfg.thrusters = [{"isp_s": "x"}]
    with pytest.raises(AttributeError, match=r"nodes\.sc\.config\.wheels has no key 'typ'"):
        cfg.wheels.typ = "x"
    cfg.wheels.max_momentum_nms = 75.0  # HR12 comes in 12, 25, 50: the node type's own check
    with pytest.raises(sc.ScenarioError, match="Honeywell_HR12 comes in 12, 25, 50 Nms"):
        s.validate()
