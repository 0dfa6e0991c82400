"""CURVE on every socket, the allow-list, binding rules, and a three-host run in network
namespaces (the paper's three-computer set-up on one machine)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid

import pytest
import zmq
import zmq.utils.monitor
from conftest import TESTS

from blacklion import scenario, security

PY = sys.executable


def bl(*args, ns: str | None = None, **kw):
    cmd = [PY, "-m", "blacklion", *args]
    if ns:
        cmd = ["ip", "netns", "exec", ns, *cmd]
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(TESTS)},
        **kw,
    )


@pytest.fixture
def keys(tmp_path):
    d = tmp_path / "keys"
    r = subprocess.run(
        [PY, "-m", "blacklion", "keys", str(d), "controller", "good", "evil"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    return d


def test_keys_command_writes_usable_key_pairs(keys):
    for name in ("controller", "good", "evil"):
        pub, sec = security.key_pair(keys / f"{name}.key_secret")
        assert security.public_key(keys / f"{name}.key") == pub and len(sec) == 40
        assert (keys / f"{name}.key_secret").stat().st_mode & 0o077 == 0
    with pytest.raises(security.KeyError_, match="no secret key"):
        security.key_pair(keys / "good.key")


def test_local_run_with_curve_completes(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(
        "dt = 0.1\nduration = 1\n[controller]\nport = 0\n[security]\ncurve = true\n"
        '[[nodes]]\nname = "a"\ntype = "null"\nconfig = { subscribe = ["b.out"] }\n'
        '[[nodes]]\nname = "b"\ntype = "null"\nconfig = { subscribe = ["a.out"] }\n'
    )
    from blacklion import runner

    summary = runner.run(scenario.load(p), tmp_path / "run", quiet=True)
    assert summary["status"] == "completed", summary["error"]
    assert summary["messages_recorded"] == 20 and summary["stats"]["auth_denied"] == 0
    # CURVE is libzmq's: the control endpoint is its ROUTER, not the controller's ZMTP one
    assert summary["control_server"] == "libzmq"


def _wait_file(path, timeout=30):
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.02)
    time.sleep(0.05)  # the writer may still be flushing
    return json.loads(path.read_text())


def _handshake_event(sock, endpoint, timeout_ms=10_000):
    """Connect and return the first handshake outcome the socket monitor reports."""
    mon = sock.get_monitor_socket()
    sock.connect(endpoint)
    outcomes = {
        zmq.EVENT_HANDSHAKE_SUCCEEDED: "succeeded",
        zmq.EVENT_HANDSHAKE_FAILED_AUTH: "auth",
        zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL: "protocol",
        zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL: "no-detail",
    }
    try:
        while mon.poll(timeout_ms):
            ev = zmq.utils.monitor.recv_monitor_message(mon)
            if ev["event"] in outcomes:
                return outcomes[ev["event"]]
        return "timeout"
    finally:
        sock.disable_monitor()
        mon.close()


def test_a_node_without_an_allowed_key_cannot_register_publish_or_subscribe(tmp_path, keys):
    p = tmp_path / "s.toml"
    p.write_text(
        "dt = 0.1\nduration = 1\n[controller]\nport = 0\nregister_timeout = 60\n"
        f'[security]\ncurve = true\nserver_key = "{keys}/controller.key_secret"\nallowed = ["{keys}/good.key"]\n'
        '[[nodes]]\nname = "a"\nexternal = true\n'
    )
    run_dir = tmp_path / "run"
    ctl = bl("controller", str(p), "--out", str(run_dir), "--quiet")
    try:
        ep = _wait_file(run_dir / "endpoints.json")
        server_pub = security.public_key(keys / "controller.key")
        evil = security.ClientCurve(server_pub, *security.key_pair(keys / "evil.key_secret"))
        ctx = zmq.Context()
        # register: the evil node's control connection is refused at the handshake
        dealer = ctx.socket(zmq.DEALER)
        evil.apply(dealer)
        assert _handshake_event(dealer, ep["control"]) == "auth"
        # publish
        pub = ctx.socket(zmq.PUB)
        evil.apply(pub)
        assert _handshake_event(pub, ep["frontend"]) == "auth"
        # subscribe
        for which in ("backend", "listeners"):
            sub = ctx.socket(zmq.SUB)
            evil.apply(sub)
            assert _handshake_event(sub, ep[which]) == "auth", which
        # no CURVE at all: refused too
        plain = ctx.socket(zmq.DEALER)
        assert _handshake_event(plain, ep["control"]) in ("protocol", "no-detail", "timeout")
        ctx.destroy(linger=0)
        # and a real node with the evil key gets nowhere: it gives up, unregistered
        bad = bl(
            "node",
            "--controller",
            ep["control"],
            "--name",
            "a",
            "--type",
            "null",
            "--server-key",
            str(keys / "controller.key"),
            "--key",
            str(keys / "evil.key_secret"),
            "--timeout",
            "2",
        )
        assert bad.wait(30) == 4, bad.stderr.read()
        # the allowed key works
        good = bl(
            "node",
            "--controller",
            ep["control"],
            "--name",
            "a",
            "--type",
            "null",
            "--server-key",
            str(keys / "controller.key"),
            "--key",
            str(keys / "good.key_secret"),
        )
        assert good.wait(60) == 0, good.stderr.read()
        assert ctl.wait(60) == 0, ctl.stderr.read()
    finally:
        if ctl.poll() is None:
            ctl.kill()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["stats"]["auth_denied"] >= 5
    assert summary["stats"]["refused_registrations"] == 0  # never got far enough to register


def test_binding_a_reachable_address_needs_curve_or_an_explicit_flag(tmp_path):
    base = 'dt = 0.1\nduration = 1\n[controller]\nhost = "10.1.2.3"\n{extra}\n[[nodes]]\nname = "a"\ntype = "null"\n'
    p = tmp_path / "s.toml"
    p.write_text(base.format(extra=""))
    with pytest.raises(scenario.ScenarioError, match=r"controller.host: '10.1.2.3' is reachable"):
        scenario.load(p)
    p.write_text(base.format(extra="allow_insecure = true"))
    assert scenario.load(p).controller.allow_insecure
    p.write_text(base.format(extra="[security]\ncurve = true"))
    assert scenario.load(p).security.curve
    p.write_text(base.replace("10.1.2.3", "0.0.0.0").format(extra="[security]\ncurve = true"))
    with pytest.raises(scenario.ScenarioError, match="controller.advertise"):
        scenario.load(p)


def _sh(*cmd):
    subprocess.run(cmd, check=True, capture_output=True)


@pytest.fixture
def three_hosts():
    """Namespaces ctl, n1, n2 on a bridge in a fourth; removed afterwards."""
    if os.geteuid() != 0 or not shutil.which("ip"):
        pytest.skip("needs root and iproute2 for network namespaces")
    tag = uuid.uuid4().hex[:6]
    names = {role: f"bl{tag}{role}" for role in ("sw", "ctl", "n1", "n2")}
    addrs = {"ctl": "10.231.7.1", "n1": "10.231.7.2", "n2": "10.231.7.3"}
    try:
        for ns in names.values():
            _sh("ip", "netns", "add", ns)
        sw = names["sw"]
        _sh("ip", "-n", sw, "link", "add", "br0", "type", "bridge")
        _sh("ip", "-n", sw, "link", "set", "br0", "up")
        for i, role in enumerate(("ctl", "n1", "n2")):
            ns, a, b = names[role], f"v{tag}{i}a", f"v{tag}{i}b"
            _sh("ip", "link", "add", a, "type", "veth", "peer", "name", b)
            _sh("ip", "link", "set", a, "netns", ns)
            _sh("ip", "link", "set", b, "netns", sw)
            _sh("ip", "-n", sw, "link", "set", b, "master", "br0", "up")
            _sh("ip", "-n", ns, "addr", "add", f"{addrs[role]}/24", "dev", a)
            _sh("ip", "-n", ns, "link", "set", a, "up")
            _sh("ip", "-n", ns, "link", "set", "lo", "up")
        yield names, addrs
    finally:
        for ns in names.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_three_hosts_over_tcp_with_curve(tmp_path, keys, three_hosts):
    names, addrs = three_hosts
    subprocess.run(
        [PY, "-m", "blacklion", "keys", str(keys), "n1", "n2"], check=True, capture_output=True
    )
    p = tmp_path / "s.toml"
    p.write_text(
        f'dt = 0.1\nduration = 2\n[controller]\nhost = "{addrs["ctl"]}"\nport = 5570\n'
        f'[security]\ncurve = true\nserver_key = "{keys}/controller.key_secret"\n'
        f'allowed = ["{keys}/n1.key", "{keys}/n2.key"]\n'
        '[[nodes]]\nname = "n1"\nexternal = true\n[[nodes]]\nname = "n2"\nexternal = true\n'
    )
    run_dir = tmp_path / "run"
    ctl = bl("controller", str(p), "--out", str(run_dir), "--quiet", ns=names["ctl"])
    addr = f"tcp://{addrs['ctl']}:5570"
    nodes = [
        bl(
            "node",
            "--controller",
            addr,
            "--name",
            n,
            "--router",
            "routers_for_tests:Reporter",
            "--server-key",
            str(keys / "controller.key"),
            "--key",
            str(keys / f"{n}.key_secret"),
            ns=names[n],
        )
        for n in ("n1", "n2")
    ]
    try:
        assert ctl.wait(120) == 0, ctl.stderr.read()
        for n in nodes:
            assert n.wait(30) == 0, n.stderr.read()
    finally:
        for proc in [ctl, *nodes]:
            if proc.poll() is None:
                proc.kill()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["ticks"] == 20
    assert summary["endpoints"]["frontend"].startswith(f"tcp://{addrs['ctl']}:")
    assert (
        summary["nodes"]["n1"]["status"] == "finished"
        and summary["nodes"]["n2"]["status"] == "finished"
    )


def test_keys_bound_to_names_cannot_stand_in_for_another_node(tmp_path, keys):
    subprocess.run([PY, "-m", "blacklion", "keys", str(keys), "a"], check=True, capture_output=True)
    p = tmp_path / "s.toml"
    p.write_text(
        "dt = 0.1\nduration = 1\n[controller]\nport = 0\nregister_timeout = 60\n"
        f'[security]\ncurve = true\nserver_key = "{keys}/controller.key_secret"\n'
        f'allowed = {{ good = "{keys}/good.key", a = "{keys}/a.key" }}\n'
        '[[nodes]]\nname = "a"\nexternal = true\n[[nodes]]\nname = "good"\nexternal = true\n'
    )
    run_dir = tmp_path / "run"
    ctl = bl("controller", str(p), "--out", str(run_dir), "--quiet")
    try:
        ep = _wait_file(run_dir / "endpoints.json")
        server = str(keys / "controller.key")
        impostor = bl(
            "node",
            "--controller",
            ep["control"],
            "--name",
            "a",
            "--type",
            "null",
            "--server-key",
            server,
            "--key",
            str(keys / "good.key_secret"),
        )
        assert impostor.wait(30) == 2
        assert "this CURVE key belongs to node 'good', not 'a'" in impostor.stderr.read()
        nodes = [
            bl(
                "node",
                "--controller",
                ep["control"],
                "--name",
                n,
                "--type",
                "null",
                "--server-key",
                server,
                "--key",
                str(keys / f"{n}.key_secret"),
            )
            for n in ("a", "good")
        ]
        for n in nodes:
            assert n.wait(60) == 0, n.stderr.read()
        assert ctl.wait(60) == 0
    finally:
        if ctl.poll() is None:
            ctl.kill()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["stats"]["refused_registrations"] == 1


def test_runs_in_a_loop_each_admit_their_own_tokens_only():
    """One ZAP handler per context serves every run of the process (a sweep from the Python
    API): before, stopping one run's handler and starting the next one's failed now and then
    to bind inproc://zeromq.zap.01 (EADDRINUSE, within 300 runs of a loop every time)."""
    ctx = zmq.Context.instance()
    for i in range(300):
        security.Gatekeeper(ctx, security.ServerAuth(tokens={"n": f"t{i}"}, ctl_token="c")).stop()
    before = None
    for i in range(3):
        g = security.Gatekeeper(ctx, security.ServerAuth(tokens={"n": f"run{i}"}, ctl_token="c"))
        s = ctx.socket(zmq.ROUTER)
        s.linger = 0
        security.ServerAuth().apply(s)  # PLAIN, the nodes' ZAP domain
        port = s.bind_to_random_port("tcp://127.0.0.1")
        address = f"tcp://127.0.0.1:{port}"
        assert _plain_echo_router(ctx, s, address, f"run{i}")
        if before is not None:
            assert not _plain_echo_router(ctx, s, address, before)
            assert g.denied_users() == {"n": 1}
        before = f"run{i}"
        s.close()
        g.stop()


def _plain_echo_router(ctx, server, address: str, token: str) -> bool:
    """A REQ with ``token`` as node n's PLAIN password reaches the ROUTER ``server``."""
    c = ctx.socket(zmq.REQ)
    c.linger = 0
    c.plain_username, c.plain_password = b"n", token.encode()
    c.connect(address)
    c.send(b"ping")
    got = server.poll(2000) != 0
    if got:
        server.recv_multipart()
    c.close()
    return got
