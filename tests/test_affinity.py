"""CPU affinity (src/blacklion/affinity.py, docs/scenario.md "CPU affinity"): how CPU groups
share out the CPUs, the scenario's errors, and real runs (forked and new-interpreter nodes)
whose processes, the children they start and the controller's threads run where the scenario
said, with the runner's own mask back afterwards."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import TESTS

from blacklion import affinity, runner, scenario

CPUS = sorted(os.sched_getaffinity(0))


def test_groups_share_out_the_cpus_in_order_and_explicit_ones_are_kept():
    want = {
        "controller": ("controller.cpus", "a"),
        "sc": ("nodes[0].cpus", "a"),
        "sbc": ("nodes[1].cpus", "b"),
        "gs": ("nodes[2].cpus", [3, 1]),
    }
    assert affinity.plan(want, [0, 1, 2, 3]) == {
        "controller": [0, 1],
        "sc": [0, 1],
        "sbc": [2, 3],
        "gs": [1, 3],
    }
    assert affinity.plan({k: v for k, v in want.items() if k != "gs"}, [0, 1, 2]) == {
        "controller": [0],
        "sc": [0],
        "sbc": [1, 2],
    }
    three = {"x": ("f", "a"), "y": ("f", "b"), "z": ("f", "c")}
    assert affinity.plan(three, [4, 6]) == {"x": [4], "y": [6], "z": [4]}  # round-robin
    assert affinity.plan(three, [5]) == {"x": [5], "y": [5], "z": [5]}
    with pytest.raises(
        affinity.AffinityError, match=r"^nodes\[2\]\.cpus: CPU 3 is not one .* \(0-2\)"
    ):
        affinity.plan(want, [0, 1, 2])
    assert affinity.describe([5, 0, 1, 2, 7, 8]) == "0-2,5,7-8"


BASE = 'dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\ntype = "null"\n'


@pytest.mark.parametrize(
    "extra, field, text",
    [
        ("cpus = []", "nodes[0].cpus", "must be CPU numbers"),
        ("cpus = [0, 0]", "nodes[0].cpus", "distinct"),
        ("cpus = [-1]", "nodes[0].cpus", "must be CPU numbers"),
        ("cpus = [true]", "nodes[0].cpus", "must be CPU numbers"),
        ('cpus = ""', "nodes[0].cpus", "must not be empty"),
        ("cpus = 1", "nodes[0].cpus", "must be list or str"),
    ],
)
def test_bad_cpus_name_file_and_field(write_scenario, extra, field, text):
    p = write_scenario(BASE + extra + "\n")
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.load(p)
    assert str(e.value).startswith(f"{p}: {field}: ") and text in str(e.value), str(e.value)
    p = write_scenario(BASE + "[controller]\n" + extra + "\n", "ctl.toml")
    with pytest.raises(scenario.ScenarioError, match=r"controller\.cpus: "):
        scenario.load(p)


def test_an_external_node_cannot_be_pinned(write_scenario):
    p = write_scenario(
        'dt = 0.1\nduration = 1\n[[nodes]]\nname = "a"\nexternal = true\ncpus = [0]\n'
    )
    with pytest.raises(scenario.ScenarioError, match=r"nodes\[0\]\.cpus: is for nodes the runner"):
        scenario.load(p)


def test_a_cpu_this_machine_lacks_is_a_usage_error(write_scenario, tmp_path):
    p = write_scenario(BASE + f"cpus = [{max(CPUS) + 1}]\n")
    r = subprocess.run(
        [sys.executable, "-m", "blacklion", "run", str(p), "--out", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stderr
    assert f"{p}: nodes[0].cpus: CPU {max(CPUS) + 1} is not one this process may use" in r.stderr
    assert not (tmp_path / "run").exists()  # nothing started, nothing written


@pytest.mark.skipif(len(CPUS) < 2, reason="needs 2 CPUs")
@pytest.mark.parametrize("fork", ["1", "0"], ids=["forked", "new-interpreters"])
def test_a_pinned_run_pins_each_process_what_it_starts_and_the_controller(
    write_scenario, tmp_path, monkeypatch, fork
):
    monkeypatch.setenv("BLACKLION_FORK", fork)
    a, b = CPUS[: len(CPUS) // 2], CPUS[len(CPUS) // 2 :]
    env = f'env = {{ PYTHONPATH = "{TESTS}" }}'

    def node(name, cpus):
        pin = f"cpus = {json.dumps(cpus)}\n" if cpus is not None else ""
        return (
            f'[[nodes]]\nname = "{name}"\nrouter = "routers_for_tests:Pinned"\n{env}\n{pin}'
            f'config = {{ report = "{tmp_path / name}.json" }}\n'
        )

    p = write_scenario(
        'dt = 0.1\nduration = 0.5\n[controller]\ncpus = "a"\n'
        + node("p1", "a")
        + node("p2", "b")
        + node("p3", [b[-1]])
        + node("free", None)
    )
    before = os.sched_getaffinity(0)
    summary = runner.run(scenario.load(p), tmp_path / "run", quiet=True)
    assert summary["status"] == "completed", summary["error"]
    assert os.sched_getaffinity(0) == before  # the runner's own mask is back
    got = {n: json.loads((tmp_path / f"{n}.json").read_text()) for n in ("p1", "p2", "p3", "free")}
    for name, cpus in (("p1", a), ("p2", b), ("p3", [b[-1]]), ("free", CPUS)):
        assert got[name]["threads"] == [cpus], name  # every thread of the node
        assert got[name]["child"] == cpus, name  # and what it starts
        assert got[name]["controller"] == [a], name  # every thread of the controller
    pids = json.loads((tmp_path / "run" / "pids.json").read_text())
    parent = pids["fork_server"] if fork == "1" else pids["controller"]
    assert {got[n]["parent"] for n in got} == {parent}  # forked, or started with Popen
    assert summary["cpus"] == {
        "controller": affinity.describe(a),
        "p1": affinity.describe(a),
        "p2": affinity.describe(b),
        "p3": str(b[-1]),
    }
