"""The Java Delegate (bindings/java) beyond the conformance suite (tests/test_conformance.py):
the tcp link to both control servers, the plain protocol, what it refuses (ipc and unix:
JeroMQ has no Unix-domain transport), and the null node of bench/delegates.py (CURVE, a
listener, SIGTERM and the async ground are in the conformance suite). The nodes are built by
`make bindings` (build/java); skipped, naming the command, when they are not.
"""

from __future__ import annotations

import re

import pytest
import test_conformance as tc

BIN = tc.BUILD / "java"
OSC, LISTENER = BIN / "blacklion-java-oscillator", BIN / "blacklion-java-listener"
NULL = BIN / "blacklion-java-null-node"

pytestmark = pytest.mark.skipif(
    not all(p.is_file() for p in (OSC, LISTENER, NULL)),
    reason=f"{BIN} is not built: run `make bindings`",
)


@pytest.fixture(scope="module")
def python_bytes(tmp_path_factory):
    summary, d = tc.run(tmp_path_factory.mktemp("python"), "py", [tc.node("m1"), tc.node("m2")])
    assert summary["status"] == "completed", summary["error"]
    return (d / "recording.blr").read_bytes()


@pytest.mark.parametrize(
    ("env", "server"),
    [
        ({"BLACKLION_ZMTP": "0"}, "libzmq"),  # libzmq's ROUTER at the controller
        ({"BLACKLION_BATCHED": "0"}, "zmtp"),  # the plain protocol: data on the PUB
    ],
)
def test_every_tcp_link_records_the_python_bytes(env, server, python_bytes, tmp_path, monkeypatch):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    nodes = [tc.node("m1", "java"), tc.node("m2", "java")]
    summary, d = tc.run(tmp_path, "osc", nodes)
    assert summary["status"] == "completed", summary["error"]
    assert summary["control_server"] == server
    assert all(n["exit_code"] == 0 for n in summary["nodes"].values())
    assert (d / "recording.blr").read_bytes() == python_bytes


@pytest.mark.parametrize("transport", ["ipc", "unix"])
def test_ipc_and_unix_are_refused_naming_why(transport, tmp_path):
    summary, d = tc.run(
        tmp_path, "ipc", [tc.node("m1", "java"), tc.node("m2")], transport=transport
    )
    assert summary["status"] == "failed"
    assert summary["nodes"]["m1"]["exit_code"] == 1
    log = (d / "logs" / "m1.log").read_text()
    assert "the Java Delegate speaks tcp:// only" in log, log


def test_the_null_node_times_its_ticks_after_a_warm_up_when_asked(tmp_path):
    env = '\nenv = { BLACKLION_NULL_TIMED_FROM = "10" }'
    summary, d = tc.null_ring(tmp_path, "timed", "java", env=env)
    assert summary["status"] == "completed", summary["error"]
    for n in ("n0", "n2"):  # its route_out of tick 10 to that of tick 49: 39 periods
        m = re.search(
            r"null-node steady: (\d+) ticks, ([0-9.]+) us/tick",
            (d / "logs" / f"{n}.log").read_text(),
        )
        assert m and m[1] == "39" and float(m[2]) > 0, m
    assert "null-node steady" not in (d / "logs" / "n1.log").read_text()
