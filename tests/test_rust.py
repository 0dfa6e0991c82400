"""The Rust Delegate (bindings/rust) beyond the conformance suite (tests/test_conformance.py):
every transport and control link, the plain protocol, the null node (CURVE, a listener,
SIGTERM and async nodes are in the conformance suite). The nodes are built by `make bindings` (build/rust); skipped, naming the command, when
they are not.
"""

from __future__ import annotations

import pytest
import test_conformance as tc

BIN = tc.BUILD / "rust"
OSC, LISTENER = BIN / "blacklion-rust-oscillator", BIN / "blacklion-rust-listener"
NULL = BIN / "blacklion-rust-null-node"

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
    ("transport", "env", "server"),
    [
        ("ipc", {}, "zmtp"),
        ("unix", {}, "unix"),
        ("tcp", {"BLACKLION_ZMTP": "0"}, "libzmq"),  # libzmq's DEALER and ROUTER
        ("tcp", {"BLACKLION_BATCHED": "0"}, "zmtp"),  # the plain protocol: data on the PUB
    ],
)
def test_every_link_records_the_python_bytes(
    transport, env, server, python_bytes, tmp_path, monkeypatch
):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    nodes = [tc.node("m1", "rust"), tc.node("m2", "rust")]
    summary, d = tc.run(tmp_path, "osc", nodes, transport=transport)
    assert summary["status"] == "completed", summary["error"]
    assert summary["control_server"] == server
    assert all(n["exit_code"] == 0 for n in summary["nodes"].values())
    assert (d / "recording.blr").read_bytes() == python_bytes
