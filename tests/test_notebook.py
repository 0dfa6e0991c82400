"""examples/notebooks/flatsat.ipynb executed headless (nbclient, the venv's ipykernel): the
public Python API loads, changes and runs the flat-sat, shows Figure 14 and sweeps one
parameter; and the API's refusals."""

from __future__ import annotations

import pytest
from conftest import ROOT

import blacklion

NOTEBOOK = ROOT / "examples" / "notebooks" / "flatsat.ipynb"
NATIVE_FSW = ROOT / "fsw" / "build" / "native" / "blacklion-fsw"


def _text(cell) -> str:
    return "".join(
        o.get("text", "") + "".join(o.get("data", {}).get("text/plain", ""))
        for o in cell.get("outputs", [])
    )


@pytest.mark.slow
@pytest.mark.skipif(not NATIVE_FSW.exists(), reason="needs make fsw")
@pytest.mark.timeout(600)
def test_the_notebook_runs_the_flatsat_plots_figure_14_and_sweeps(tmp_path, monkeypatch):
    import nbclient
    import nbformat

    monkeypatch.setenv("BLACKLION_ROOT", str(ROOT))
    monkeypatch.setenv("BLACKLION_NOTEBOOK_OUT", str(tmp_path))
    nb = nbformat.read(NOTEBOOK, as_version=4)
    where = {"metadata": {"path": str(ROOT)}}  # the flat-sat's paths are from the repo's root
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3", resources=where).execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    texts = [_text(c) for c in code]
    assert any("('completed', True)" in t for t in texts), texts
    assert any("has no key 'mass'" in t for t in texts)
    images = [o for c in code for o in c.outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 2  # Figure 14 and the sweep's plot
    assert (tmp_path / "flatsat" / "attitude.png").exists()
    results = ["".join(o.get("data", {}).get("text/plain", "")) for c in code for o in c.outputs]
    sweep = next(t for t in results if "omega0_rad_s" in t)  # the DataFrame: one row per run
    assert sweep.count("completed") == 3, sweep
    assert {p.name for p in tmp_path.iterdir()} >= {"flatsat", "sweep-0.0", "sweep-0.01"}


def test_the_api_refuses_unknown_keys_wrong_types_and_bad_scenarios(tmp_path):
    sc = blacklion.load(ROOT / "scenarios" / "flatsat.toml")
    cfg = sc.nodes["sc"].config
    assert cfg.mass_kg == 750.0  # the basilisk type's default: not set in the file
    with pytest.raises(AttributeError, match="nodes.sc.config has no key 'bogus' \\(known: "):
        cfg.bogus = 1
    with pytest.raises(TypeError, match="nodes.sc.config.mass_kg must be int or float"):
        cfg.mass_kg = "heavy"
    with pytest.raises(TypeError, match="scenario.seed must be int"):
        sc.seed = 1.5
    with pytest.raises(KeyError, match="no node 'nope'"):
        sc.nodes["nope"]
    cfg.mass_kg = 700  # an int for a float key is a number
    assert sc.nodes["sc"].config.to_dict()["mass_kg"] == 700
    other = sc.copy()
    other.duration = 0.05  # half a tick: the validator names the field, as blacklion run's
    with pytest.raises(blacklion.api._scenario.ScenarioError, match="duration"):
        other.run(tmp_path / "x")
    assert sc.duration == 600  # the copy is independent
    assert not (tmp_path / "x").exists()
    other.remove_node("viz")
    assert "viz" not in other.nodes and "viz" in sc.nodes
    with pytest.raises(ValueError, match="a node 'sc' is already"):
        other.add_node("sc", type="null")
    assert other.add_node("n", type="null").config.payload_bytes == 64  # the null type's default
    with pytest.raises(blacklion.api._scenario.ScenarioError, match="no variant 'nope'"):
        blacklion.load(ROOT / "scenarios" / "flatsat.toml", variant="nope")
