"""256 null nodes on one machine complete a run (issue 9's scale point; timing is measured by
bench/ring.py, never here).

One node in eight is the Python null node, the others its C++ twin (build/cpp, built by
``make cpp``): the controller sees 256 links either way, and the C++ nodes start in
milliseconds where 256 Python interpreters would spend most of the test importing."""

from __future__ import annotations

import os
import resource
from pathlib import Path

import pytest

from blacklion import recording, runner, scenario

ROOT = Path(__file__).resolve().parent.parent
NULL_NODE = (
    Path(os.environ.get("BLACKLION_CPP_BUILD", ROOT / "build" / "cpp")) / "blacklion-null-node"
)
N = 256
TICKS = 3


@pytest.mark.slow
def test_256_null_nodes_complete_a_run(tmp_path):
    # the controller holds a few descriptors per node (control, frontend, backend pipes)
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    need = 8 * N + 256
    if soft < need:
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(need, hard), hard))
    assert resource.getrlimit(resource.RLIMIT_NOFILE)[0] >= need, "open-file limit too low"
    if not NULL_NODE.exists():
        pytest.fail(f"{NULL_NODE} missing: run `make cpp` first")
    nodes = [
        {"name": f"n{i}", "config": {"payload_bytes": 64, "subscribe": [f"n{(i - 1) % N}.out"]}}
        | ({"type": "null"} if i % 8 == 0 else {"command": [str(NULL_NODE)]})
        for i in range(N)
    ]
    s = scenario.from_dict(
        {
            "name": "scale256",
            "dt_ns": 1_000_000,
            "ticks": TICKS,
            "controller": {"transport": "ipc", "register_timeout": 120.0},
            "nodes": nodes,
        },
        "<test>",
    )
    summary = runner.run(s, tmp_path / "run", quiet=True)
    assert summary["status"] == "completed", summary["error"]
    assert summary["ticks"] == TICKS
    assert len(summary["nodes"]) == N
    assert all(n["status"] == "finished" and n["exit_code"] == 0 for n in summary["nodes"].values())
    assert sum(n["language"].startswith("python") for n in summary["nodes"].values()) == N // 8
    # every node's message of every tick went through the broker into the recording
    assert summary["messages_recorded"] == N * TICKS
    msgs = recording.load(tmp_path / "run")
    assert len(msgs) == N
    assert all(len(df) == TICKS for df in msgs.values())
