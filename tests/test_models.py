"""blacklion.models: a table's model checks keys and types and names the field in the loader's
words; ``filled`` gives the table as written plus the defaults it leaves out."""

from __future__ import annotations

import pytest

from blacklion import models
from blacklion.fields import ScenarioError
from blacklion.models import NUM, SECONDS, Table, key


class Wheel(Table):
    type: str = key("the wheel's type", "HR16")
    axis_b: list | None = key("its spin axis", None, items=float)


class Tank(Table):
    propellant_kg: NUM | None = key("the propellant", None)


class Config(Table):
    mass_kg: NUM = key("the mass", 750.0)
    period_s: SECONDS = key("a step", 0)
    plot: bool = key("draw it", False)
    mode: bool | str = key("true or a name", False)
    tank: Tank = key("the tank", {})
    wheels: list[Wheel] = key("the wheels", [{"type": "HR16"}])


def error(data) -> ScenarioError:
    with pytest.raises(ScenarioError) as exc:
        models.check(Config, data, "sc.toml", "nodes[0].config")
    return exc.value


@pytest.mark.parametrize(
    "data, field, message",
    [
        ({"mass_kg": "x"}, "nodes[0].config.mass_kg", "must be int or float (got 'x')"),
        ({"mass_kg": True}, "nodes[0].config.mass_kg", "must be int or float (got True)"),
        ({"plot": 1}, "nodes[0].config.plot", "must be bool (got 1)"),
        ({"mode": 2}, "nodes[0].config.mode", "must be bool or str (got 2)"),
        ({"period_s": [1]}, "nodes[0].config.period_s", "must be int or float or str (got [1])"),
        ({"mass_kgg": 1}, "nodes[0].config.mass_kgg", "unknown key (did you mean 'mass_kg'?)"),
        ({"zz": 1}, "nodes[0].config.zz", "unknown key (known: mass_kg, mode, period_s, plot, "),
        ({"tank": 3}, "nodes[0].config.tank", "must be dict (got 3)"),
        ({"tank": {"kg": 1}}, "nodes[0].config.tank.kg", "unknown key (known: propellant_kg)"),
        ({"tank": {"propellant_kg": "a"}}, "nodes[0].config.tank.propellant_kg", "must be int"),
        ({"wheels": {}}, "nodes[0].config.wheels", "must be list (got {})"),
        ({"wheels": [{}, 5]}, "nodes[0].config.wheels[1]", "must be a table (got int)"),
        ({"wheels": [{}, {"axis_b": 1}]}, "nodes[0].config.wheels[1].axis_b", "must be list"),
        (
            {"wheels": [{"typ": "x"}]},
            "nodes[0].config.wheels[0].typ",
            "unknown key (did you mean 'type'?)",
        ),
    ],
)
def test_a_mistake_is_named_by_its_field_path(data, field, message):
    e = error(data)
    assert (e.source, e.field) == ("sc.toml", field)
    assert e.message.startswith(message), e.message


def test_the_first_key_as_written_is_reported():
    assert error({"plot": 1, "mass_kg": "x"}).field == "nodes[0].config.plot"
    assert error({"mass_kg": "x", "plot": 1}).field == "nodes[0].config.mass_kg"


def test_a_table_that_is_not_one_is_refused():
    with pytest.raises(ScenarioError, match=r"nodes\[0\]\.config: must be a table \(got list\)"):
        models.check(Config, [1], "sc.toml", "nodes[0].config")


def test_a_required_key_is_named():
    class Need(Table):
        name: str = key("the name", ...)

    with pytest.raises(ScenarioError, match=r"t\.name: is required"):
        models.check(Need, {}, "s", "t")


def test_filled_keeps_the_table_as_written_and_adds_the_defaults():
    out = models.checked(Config, {"plot": True, "tank": {}}, "s", "config")
    assert out == {
        "plot": True,
        "tank": {},  # as written: a sub-table's own defaults are not filled in
        "mass_kg": 750.0,
        "period_s": 0,
        "mode": False,
        "wheels": [{"type": "HR16"}],
    }
    assert list(out)[:2] == ["plot", "tank"]
    out["wheels"][0]["type"] = "changed"
    assert Config.model_fields["wheels"].default == [{"type": "HR16"}]  # a copy


def test_config_table_gives_each_keys_types_and_default():
    t = models.config_table(Config)
    assert t["mass_kg"] == ((int, float), 750.0)
    assert t["tank"] == ((dict,), {})
    assert t["wheels"][0] == (list,)
    assert models.sub_table(Config.model_fields["wheels"].annotation) is Wheel
    assert models.sub_table(Config.model_fields["mass_kg"].annotation) is None


def test_an_int_stays_an_int():
    assert models.check(Config, {"mass_kg": 3}, "s").mass_kg.__class__ is int
