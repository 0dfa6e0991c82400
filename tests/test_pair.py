"""Whole runs through the sans-I/O cores on the in-memory bus: no sockets, no processes."""

import pytest

from blacklion.protocol import controller as cc
from blacklion.protocol import wire
from blacklion.protocol.pair import MemoryBus, MemoryNode
from blacklion.v1 import control_pb2, data_pb2

T = "blacklion.bench.v1.Blob"


def ring(n, kind="sync", early=False):
    return [
        MemoryNode(
            f"n{i}",
            kind,
            wants=[f"n{(i - 1) % n}.out"],
            provides={f"n{i}.out": T},
            early_publish=early,
        )
        for i in range(n)
    ]


def plan(nodes, ticks=5, **kw):
    return cc.RunPlan(
        nodes=[cc.NodePlan(n.name, n.kind) for n in nodes], dt_ns=100, ticks=ticks, **kw
    )


def start(bus):
    """Deliver the controller's first actions and every node's Register."""
    bus._controller_actions()
    bus.register_all()
    return bus


def hang(bus, name, when=lambda node: True):
    """From now on ``name`` never finishes a tick (while ``when(node)`` holds)."""
    orig = bus._node_try_step
    bus._node_try_step = lambda n: False if n.name == name and when(n) else orig(n)


def test_ring_completes_and_every_node_gets_each_tick_exactly_once():
    nodes = ring(3)
    bus = MemoryBus(plan(nodes), nodes)
    done = bus.run()
    assert done.status == "completed", done.error
    for i, n in enumerate(nodes):
        assert n.ticks_done == [0, 1, 2, 3, 4]
        src = f"n{(i - 1) % 3}"
        assert [(m.tick, m.publisher, m.payload) for m in n.received] == [
            (k, src, f"{src}:{k}".encode()) for k in range(5)
        ]
        assert n.finished
    assert len(bus.recording()) == 15
    assert [t for t, _ in bus.records] == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("early", [False, True])
def test_recording_is_identical_whatever_the_delivery_order(early):
    def once(seed):
        nodes = ring(4, early=early)
        bus = MemoryBus(plan(nodes, ticks=8), nodes, seed=seed)
        assert bus.run().status == "completed"
        return bus.recording(), [[(m.publisher, m.tick) for m in n.received] for n in nodes]

    base = once(None)
    for seed in range(12):
        assert once(seed) == base


def test_node_never_steps_with_a_missing_message():
    """Hold back one data frame: the subscriber must not step until it arrives."""
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, ticks=2), nodes)
    start(bus)
    held = None
    for _ in range(10_000):
        if held is None and nodes[1].inbox and nodes[1].inbox[0][0] == wire.data_topic("n0.out"):
            held = nodes[1].inbox.pop(0)
        if not bus.step():
            break
    assert held is not None
    assert nodes[1].ticks_done == []  # stuck waiting, not stepping
    assert nodes[0].pending_tick is None or nodes[0].ticks_done == []
    nodes[1].inbox.append(held)
    while bus.step():
        pass
    assert bus.done.status == "completed"


def ticking_node(subscribe, upstream):
    """A NodeCore driven by hand to TICKING in tick 0."""
    from blacklion.protocol.node import NodeCore

    n = NodeCore("n1", "sync")
    n.register()
    enc = wire.encode_control
    n.receive_control(enc(welcome=control_pb2.Welcome(protocol_version=wire.PROTOCOL_VERSION)))
    n.receive_control(enc(initialize=control_pb2.Initialize(dt_ns=100, ticks=5)))
    n.initialize_done()
    n.receive_control(enc(desired_names_request=control_pb2.DesiredNamesRequest()))
    n.desired_names(list(subscribe))
    n.receive_control(enc(match_request=control_pb2.MatchRequest()))
    n.match_reply({})
    rc = control_pb2.ReadyCheck(upstream=upstream)
    for name, pub in subscribe.items():
        rc.subscribe.add(name=name, publisher=pub)
    n.receive_control(enc(ready_check=rc))
    n.receive_data([wire.ready_topic("n1"), data_pb2.Probe(node="n1").SerializeToString()])
    n.ready_done()
    n.receive_control(enc(tick=control_pb2.Tick(tick=0, sim_time_ns=0, dt_ns=100)))
    return n


def frame(seq, count, tick=0, name="n0.out", pub="n0"):
    env = data_pb2.DataEnvelope(name=name, publisher=pub, tick=tick, seq=seq, count=count, type=T)
    return [wire.data_topic(name), env.SerializeToString()]


def test_more_messages_than_announced_is_data_loss():
    n = ticking_node({"n0.out": "n0"}, ["n0"])
    for seq in (0, 1, 7):
        n.receive_data(frame(seq, 2))
    with pytest.raises(Exception, match="3 messages 'n0.out' from 'n0', 2 announced") as e:
        n.tick_data()
    assert e.value.code == control_pb2.ERROR_CODE_DATA_LOSS


def test_incomplete_until_count_reached_and_late_frames_are_stale():
    n = ticking_node({"n0.out": "n0"}, ["n0"])
    n.receive_data(frame(0, 2))
    assert n.tick_data() is None
    n.receive_data(frame(1, 2, tick=1))  # next tick's data, early: kept for later
    n.receive_data(frame(1, 2))
    assert [m.seq for m in n.tick_data()] == [0, 1]
    n.receive_data(frame(0, 2))  # a tick already delivered
    assert n.stats["stale"] == 1


def test_exact_duplicates_do_not_count_towards_completion():
    nodes = [
        MemoryNode(
            "n0",
            provides={"n0.out": T},
            outputs=lambda k: [("n0.out", T, b"a"), ("n0.out", T, b"b")],
        ),
        MemoryNode("n1", wants=["n0.out"]),
    ]
    bus = MemoryBus(plan(nodes, ticks=3), nodes)
    orig = bus._controller_actions

    def dup_actions():
        for a in list(bus.controller.actions):
            if isinstance(a, cc.Forward) and a.frames[0] == wire.data_topic("n0.out"):
                bus.controller.actions.append(cc.Forward(list(a.frames)))
        orig()

    bus._controller_actions = dup_actions
    assert bus.run().status == "completed"
    assert [m.payload for m in nodes[1].received] == [b"a", b"b"] * 3
    assert nodes[1].core.stats["duplicate"] > 0


def test_names_with_no_message_in_a_tick_are_closed_by_end_of_tick():
    def outputs(tick):  # publish only on even ticks
        return [("n0.out", T, b"x")] if tick % 2 == 0 else []

    nodes = [
        MemoryNode("n0", provides={"n0.out": T}, outputs=outputs),
        MemoryNode("n1", wants=["n0.out"]),
    ]
    bus = MemoryBus(plan(nodes, ticks=6), nodes)
    assert bus.run().status == "completed"
    assert [m.tick for m in nodes[1].received] == [0, 2, 4]
    assert nodes[1].ticks_done == list(range(6))


def test_version_mismatch_is_refused_with_both_versions_named():
    nodes = [MemoryNode("a", protocol_version=wire.PROTOCOL_VERSION + 1)]
    bus = MemoryBus(plan(nodes), nodes)
    bus.run()
    err = nodes[0].error
    assert err.code == control_pb2.ERROR_CODE_VERSION_MISMATCH
    assert f"controller speaks {wire.PROTOCOL_VERSION}" in str(
        err
    ) and f"speaks {wire.PROTOCOL_VERSION + 1}" in str(err)
    assert bus.controller.stats["refused_registrations"] == 1


def test_controller_of_another_version_is_refused_by_the_node():
    n = MemoryNode("a")
    n.core.register()
    welcome = wire.encode_control(
        welcome=control_pb2.Welcome(protocol_version=wire.PROTOCOL_VERSION + 7)
    )
    with pytest.raises(Exception, match="controller speaks protocol version"):
        n.core.receive_control(welcome)


def test_duplicate_and_unknown_names_and_kind_mismatch_are_refused():
    nodes = [MemoryNode("a", wants=[]), MemoryNode("b")]
    bus = MemoryBus(plan([nodes[0]], ticks=2), nodes[:1])
    core = bus.controller
    conns = iter(range(100))

    def register(name, kind=control_pb2.NODE_KIND_SYNC, ident=None):
        """Register on a new connection (a refusal closes the one it came on)."""
        ident = ident or b"conn%d" % next(conns)
        core.on_control(
            ident,
            [
                wire.encode_control(
                    register=control_pb2.Register(
                        name=name, kind=kind, protocol_version=wire.PROTOCOL_VERSION
                    )
                )
            ],
            0.0,
        )
        sent = [a for a in core.actions if isinstance(a, cc.Send)]
        closed = [a.identity for a in core.actions if isinstance(a, cc.Close)]
        core.actions.clear()
        if not sent:
            return None, None
        field, msg = wire.decode_control(sent[0].data)
        assert (field == "error") == (closed == [ident])  # every Error ends its link
        return field, msg

    field, msg = register("zz", ident=b"x")
    assert (
        field == "error"
        and msg.code == control_pb2.ERROR_CODE_UNKNOWN_NODE
        and "'zz'" in msg.message
    )
    assert register("a", ident=b"x") == (None, None)  # after its Error: nothing is taken
    field, msg = register("a", control_pb2.NODE_KIND_LISTENER)
    assert field == "error" and msg.code == control_pb2.ERROR_CODE_KIND_MISMATCH
    field, _ = register("a")
    assert field == "welcome"
    field, msg = register("a")
    assert field == "error" and msg.code == control_pb2.ERROR_CODE_DUPLICATE_NAME
    assert core.stats["refused_registrations"] >= 3


def test_tock_timeout_names_the_hung_node():
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, tock_timeout_s=2.0), nodes)
    start(bus)
    # let n1 never answer its first Tick
    hang(bus, "n1")
    while bus.step():
        pass
    assert bus.done is None
    bus.advance_time(1.0)
    assert bus.done is None
    bus.advance_time(1.5)
    assert bus.done.status == "failed"
    assert "no Tock from n1" in bus.done.error and "tick 0" in bus.done.error
    assert bus.controller.sessions["n1"].status == "failed"


def test_missing_required_node_is_named_at_registration_timeout():
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, register_timeout_s=5.0), nodes[:1])
    bus.run()
    bus.advance_time(6.0)
    assert bus.done.status == "failed" and "n1" in bus.done.error


def test_malformed_control_and_data_are_counted_and_the_run_goes_on():
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, ticks=4), nodes)
    core = bus.controller
    core.on_control(b"rogue", [b"\xff\x00garbage"], 0.0)
    core.on_control(b"rogue", [b"a", b"b"], 0.0)
    core.on_control(b"rogue", [wire.encode_control(tock=control_pb2.Tock(tick=0))], 0.0)
    core.on_data([b"x"], 0.0)
    core.on_data([b"n0.out\x00", b"\xff\xff"], 0.0)
    # a forged envelope: right name, wrong publisher
    forged = data_pb2.DataEnvelope(
        name="n0.out", publisher="n1", tick=0, count=1
    ).SerializeToString()
    core.on_data([b"n0.out\x00", forged], 0.0)
    assert core.stats["rejected_control"] == 3 and core.stats["rejected_data"] == 3
    assert bus.run().status == "completed"


def test_listener_is_never_waited_for():
    nodes = ring(2) + [MemoryNode("viz", "listener", wants=["n0.out", "n1.out"])]
    bus = MemoryBus(plan(nodes, ticks=6), nodes)
    orig = bus._node_control
    frozen = {"on": False}

    def control(node, data):
        if node.name == "viz" and frozen["on"] and wire.decode_control(data)[0] == "tick":
            return  # the listener swallows Ticks: it is "busy"
        orig(node, data)

    bus._node_control = control
    start(bus)
    frozen["on"] = True
    while bus.step():
        pass
    assert all(n.ticks_done == list(range(6)) for n in nodes[:2])
    assert bus.done is None  # finishing: waits finish_timeout for the listener's FinishDone
    bus.advance_time(bus.plan.finish_timeout_s + 0.1)
    assert bus.done.status == "completed"


def test_a_fast_listener_gets_at_most_one_tick_per_listener_tick_s():
    nodes = ring(2) + [MemoryNode("viz", "listener", wants=["n0.out", "n1.out"])]
    bus = MemoryBus(plan(nodes, ticks=40, listener_tick_s=0.02), nodes)
    got = []
    orig = bus._node_control

    def control(node, data):
        if node.name == "viz" and wire.decode_control(data)[0] == "tick":
            got.append((bus.now, wire.decode_control(data)[1].tick))
        orig(node, data)

    bus._node_control = control
    start(bus)
    while bus.step():
        bus.advance_time(0.0005)  # ~10 bus steps per tick: ~5 ms of wall time per tick
    bus.advance_time(0.0005)
    assert bus.done.status == "completed"
    assert all(n.ticks_done == list(range(40)) for n in nodes[:2])  # the run is not thinned
    ticks = [k for _, k in got]
    assert ticks[0] == 0 and 4 <= len(ticks) <= 15  # 40 ticks of ~5 ms: one Tick per 20 ms
    assert all(b - a >= 0.02 - 1e-9 for (a, _), (b, _) in zip(got, got[1:], strict=False))
    assert all(n.received for n in nodes[:2])


def test_conflicting_publishers_abort_with_both_named():
    nodes = [
        MemoryNode("a", provides={"x": T}),
        MemoryNode("b", provides={"x": T}),
        MemoryNode("c", wants=["x"]),
    ]
    bus = MemoryBus(plan(nodes), nodes)
    done = bus.run()
    assert (
        done.status == "failed"
        and "'x'" in done.error
        and "'a'" in done.error
        and "'b'" in done.error
    )


def test_pacing_holds_ticks_to_wall_clock():
    nodes = ring(1)
    bus = MemoryBus(plan(nodes, ticks=3, pace=1.0), nodes)
    bus.plan.dt_ns = 1_000_000_000
    bus.run()
    assert nodes[0].ticks_done == [0]
    bus.advance_time(0.5)
    while bus.step():
        pass
    assert nodes[0].ticks_done == [0]
    bus.advance_time(0.6)
    while bus.step():
        pass
    assert nodes[0].ticks_done == [0, 1]


def test_paced_run_with_early_publish_skips_no_tick():
    """Regression: data published early for the next tick must not complete that tick
    before its Tick was sent (pacing holds the Tick back)."""

    def once(pace):
        nodes = ring(2, early=True)
        bus = MemoryBus(plan(nodes, ticks=5, pace=pace), nodes)
        bus.run()
        while bus.done is None:
            bus.advance_time(0.001)
            while bus.step():
                pass
        return bus.recording(), [n.ticks_done for n in nodes]

    assert once(1e-3) == once(None)
    assert once(1e-3)[1] == [[0, 1, 2, 3, 4]] * 2


def test_controller_never_counts_a_duplicate_or_a_second_marker():
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, ticks=3), nodes)
    orig = bus.controller.on_data

    def twice(frames, now):
        orig(frames, now)
        orig(list(frames), now)  # every frame arrives twice at the broker

    bus.controller.on_data = twice
    assert bus.run().status == "completed"
    assert len(bus.recording()) == 6  # each message recorded once
    assert bus.controller.stats["rejected_data"] >= 6


def test_all_optional_nodes_wait_for_the_first_registration():
    nodes = ring(2)
    p = plan(nodes)
    for n in p.nodes:
        n.required = n.wait = False
    bus = MemoryBus(p, nodes)
    bus._controller_actions()
    assert bus.done is None and bus.controller.phase == "registration"
    assert bus.run().status == "completed"


def test_an_optional_node_that_exits_unregistered_does_not_stop_the_run():
    nodes = ring(1)
    p = plan(nodes + [MemoryNode("extra")])
    p.nodes[1].required = False
    bus = MemoryBus(p, nodes)
    bus.controller.node_exited("extra", 1, 0.0)
    assert bus.run().status == "completed"
    assert bus.controller.node_summary()["extra"]["status"] == "absent"


def test_kind_unset_in_the_plan_accepts_what_the_node_registers():
    nodes = [MemoryNode("a", "async", provides={"a.x": T}), MemoryNode("b", wants=["a.x"])]
    p = plan(nodes)
    p.nodes[0].kind = None
    assert MemoryBus(p, nodes).run().status == "completed"


def test_policy_continue_drops_a_failed_node_and_marks_its_messages_stale():
    nodes = ring(3)
    p = plan(nodes, ticks=6, tock_timeout_s=2.0)
    p.nodes[1].on_failure = "continue"
    bus = MemoryBus(p, nodes)
    start(bus)
    hang(bus, "n1", lambda n: n.pending_tick and n.pending_tick.tick >= 2)  # from tick 2 on
    while bus.step():
        pass
    assert bus.done is None
    bus.advance_time(2.5)  # tock timeout: n1 dropped, not the run
    while bus.step():
        pass
    assert bus.done is not None and bus.done.status == "completed", bus.done
    assert "n1" in bus.controller.dropped and "no Tock from n1" in bus.controller.dropped["n1"]
    assert nodes[0].ticks_done == list(range(6)) and nodes[2].ticks_done == list(range(6))
    # n2 subscribes to n1.out: it got ticks 0..2 (tick 2 was published early), then stale
    assert [m.tick for m in nodes[2].received] == [0, 1, 2]
    assert nodes[2].core.stale == {"n1": ["n1.out"]}


def test_policy_abort_is_the_default():
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, tock_timeout_s=1.0), nodes)
    start(bus)
    hang(bus, "n1")
    while bus.step():
        pass
    bus.advance_time(1.5)
    assert bus.done.status == "failed" and not bus.controller.dropped


def test_control_floods_are_rate_limited_per_connection():
    nodes = ring(1)
    p = plan(nodes, ticks=3)
    p.max_control_rate = 100.0
    bus = MemoryBus(p, nodes)
    core = bus.controller
    junk = [b"\xff"]
    for _ in range(500):  # 500 messages in the same instant from one rogue
        core.on_control(b"rogue", junk, 0.0)
    assert core.stats["rate_limited"] == 400 and core.stats["rejected_control"] == 100
    core.on_control(b"rogue", junk, 0.5)  # half a second later: 50 tokens again
    assert core.stats["rejected_control"] == 101
    assert bus.run().status == "completed"  # the real node was never throttled


def _join_mid_run(batched=False):
    """a -> b -> late -> a, 10 ticks; the optional ``late`` registers while tick 4 is under
    way and the run goes to its end. Returns (bus, [a, b], late)."""
    kw = {"early_publish": True, "batched": batched}
    nodes = [
        MemoryNode("a", wants=["late.out"], provides={"a.out": T}, **kw),
        MemoryNode("b", wants=["a.out"], provides={"b.out": T}, **kw),
    ]
    late = MemoryNode("late", wants=["b.out"], provides={"late.out": T}, **kw)
    p = plan(nodes + [late], ticks=10)
    p.nodes[2].required = p.nodes[2].wait = False
    bus = MemoryBus(p, nodes + [late])
    bus._controller_actions()
    for n in nodes:
        bus._send_up(n, n.core.register())
    while bus.step() and nodes[0].ticks_done[-1:] != [3]:
        pass
    bus._send_up(late, late.core.register())  # joins while tick 4 is under way
    while bus.step():
        pass
    return bus, nodes, late


def test_an_optional_node_joins_mid_run_and_everybody_is_rematched():
    bus, nodes, late = _join_mid_run()
    assert bus.done.status == "completed", bus.done
    first = late.ticks_done[0]
    assert 4 < first < 10 and late.ticks_done == list(range(first, 10))
    assert [n.ticks_done for n in nodes] == [list(range(10))] * 2
    # a gets late's message from its first tick on; late gets b's from then on
    assert [m.tick for m in nodes[0].received] == list(range(first, 10))
    assert [m.tick for m in late.received] == list(range(first, 10))
    assert [m.tick for m in nodes[1].received] == list(range(10))  # b never missed a.out
    topo = bus.controller.topology()
    assert topo["messages"]["late.out"]["subscribers"] == ["a"]


def test_per_node_tock_timeout():
    nodes = ring(2)
    p = plan(nodes, tock_timeout_s=10.0)
    p.nodes[1].tock_timeout_s = 1.0  # n1 must answer within 1 s, n0 gets the run's 10 s
    bus = MemoryBus(p, nodes)
    start(bus)
    hang(bus, "n1")
    while bus.step():
        pass
    bus.advance_time(0.9)
    assert bus.done is None
    bus.advance_time(0.2)
    assert bus.done.status == "failed" and "no Tock from n1 within 1 s" in bus.done.error


def test_a_slow_node_with_a_longer_own_timeout_is_waited_for():
    nodes = ring(2)
    p = plan(nodes, ticks=2, tock_timeout_s=1.0)
    p.nodes[1].tock_timeout_s = 30.0
    bus = MemoryBus(p, nodes)
    start(bus)
    hold = {"on": True}
    hang(bus, "n1", lambda n: hold["on"])
    while bus.step():
        pass
    bus.advance_time(5.0)  # far beyond the run's 1 s, within n1's 30 s
    assert bus.done is None
    hold["on"] = False
    while bus.step():
        pass
    assert bus.done.status == "completed"


def _joining_setup(extra_nodes=()):
    nodes = [
        MemoryNode("a", wants=["late.out"], provides={"a.out": T}, early_publish=True),
        *extra_nodes,
    ]
    late = MemoryNode("late", wants=[], provides={"late.out": T}, early_publish=True)
    p = plan(nodes + [late], ticks=12)
    p.nodes[-1].required = p.nodes[-1].wait = False
    bus = MemoryBus(p, nodes + [late])
    bus._controller_actions()
    for n in nodes:
        bus._send_up(n, n.core.register())
    while bus.step() and nodes[0].ticks_done[-1:] != [2]:
        pass
    return bus, nodes, late


def test_a_join_while_a_listener_is_busy_leaves_the_listener_alone():
    viz = MemoryNode("viz", "listener", wants=["a.out"])
    bus, nodes, late = _joining_setup([viz])
    orig = bus._node_control

    def busy(node, data):  # the listener never answers Ticks from now on
        if node.name == "viz" and wire.decode_control(data)[0] == "tick":
            return
        orig(node, data)

    bus._node_control = busy
    bus._send_up(late, late.core.register())
    while bus.step():
        pass
    bus.advance_time(bus.plan.finish_timeout_s + 1)
    assert bus.done.status == "completed", bus.done
    assert late.ticks_done and late.ticks_done[-1] == 11
    assert any("listener viz is busy" in line for line in bus.logs)


def test_a_joiner_that_fails_while_joining_is_dropped_under_continue():
    bus, nodes, late = _joining_setup()
    bus.plan.nodes[-1].on_failure = "continue"
    bus._send_up(late, late.core.register())
    orig = bus._node_control

    def crash(node, data):  # the joiner dies instead of answering Initialize
        if node.name == "late" and wire.decode_control(data)[0] == "initialize":
            bus._send_up(node, node.core.error(control_pb2.ERROR_CODE_NODE_FAILURE, "boom"))
            return
        orig(node, data)

    bus._node_control = crash
    while bus.step():
        pass
    assert bus.done.status == "completed", bus.done
    assert "late" in bus.controller.dropped and nodes[0].ticks_done == list(range(12))


def test_a_required_node_registering_mid_run_is_refused():
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, ticks=10), nodes)
    start(bus)
    while bus.step() and nodes[0].ticks_done[-1:] != [2]:
        pass
    core = bus.controller
    reg = wire.encode_control(
        register=control_pb2.Register(name="n1", kind=1, protocol_version=wire.PROTOCOL_VERSION)
    )
    core.on_control(b"other", [reg], bus.now)
    refusal = [a for a in core.actions if isinstance(a, cc.Send) and a.identity == b"other"]
    field, msg = wire.decode_control(refusal[0].data)
    assert field == "error" and msg.code == control_pb2.ERROR_CODE_DUPLICATE_NAME
    while bus.step():
        pass
    assert bus.done.status == "completed"


def test_phase_timeout_names_the_node_that_did_not_answer():
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, phase_timeout_s=3.0), nodes)
    orig = bus._node_control

    def mute(node, data):  # n1 never answers DesiredNamesRequest
        if node.name == "n1" and wire.decode_control(data)[0] == "desired_names_request":
            node.core.link.received("desired_names_request")
            return
        orig(node, data)

    bus._node_control = mute
    bus.run()
    assert bus.done is None and bus.controller.phase == "names"
    bus.advance_time(3.5)
    assert (
        bus.done.status == "failed" and "phase 'names'" in bus.done.error and "n1" in bus.done.error
    )


def test_every_node_failing_under_continue_ends_the_run():
    nodes = ring(2)
    p = plan(nodes, tock_timeout_s=1.0)
    for n in p.nodes:
        n.on_failure = "continue"
    bus = MemoryBus(p, nodes)
    start(bus)
    bus._node_try_step = lambda n: False
    while bus.step():
        pass
    bus.advance_time(1.5)
    assert bus.done.status == "failed" and "every node has failed" in bus.done.error


def test_a_node_exiting_normally_mid_run_is_a_failure():
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, ticks=10), nodes)
    start(bus)
    while bus.step() and nodes[0].ticks_done[-1:] != [2]:
        pass
    bus.controller.node_exited("n1", 0, bus.now)
    bus._controller_actions()
    assert bus.done is None  # its last messages may still be on their way
    bus.advance_time(cc.EXIT_GRACE_S)
    assert bus.done.status == "failed" and "node 'n1' exited with code 0" in bus.done.error


def _ticking(nodes, ticks=10, **kw):
    bus = MemoryBus(plan(nodes, ticks=ticks, **kw), nodes)
    start(bus)
    while bus.step() and nodes[0].ticks_done[-1:] != [2]:
        pass
    return bus


def test_a_crashed_nodes_error_read_after_its_exit_still_names_the_cause():
    """The runner may see the process end before the controller reads the node's Error (in
    ZeroMQ's I/O threads, or unread in a link's buffer): the Error, not the exit code, says why."""
    nodes = ring(2)
    bus = _ticking(nodes)
    bus.controller.node_exited("n1", 1, bus.now)
    bus._controller_actions()
    bus.advance_time(cc.EXIT_GRACE_S / 2)
    assert bus.done is None
    err = wire.error_bytes(control_pb2.ERROR_CODE_NODE_FAILURE, "RuntimeError: boom at tick 3")
    bus.controller.on_control(bus.controller.sessions["n1"].identity, [err], bus.now)
    bus._controller_actions()
    assert bus.done.status == "failed"
    assert bus.done.error == "node 'n1' failed: RuntimeError: boom at tick 3"


def test_a_hung_up_link_ends_the_grace_at_once():
    """A unix link's end after its last frame: nothing more can come, the exit decides now,
    whichever of the two the controller learns first."""
    for order in ("exit first", "hang-up first"):
        nodes = ring(2)
        bus = _ticking(nodes)
        bus.controller.plan.node("n1").local = True  # the runner's: its exit code will come
        identity = bus.controller.sessions["n1"].identity
        if order == "exit first":
            bus.controller.node_exited("n1", -9, bus.now)
            bus.controller.hung_up(identity, bus.now)
        else:
            bus.controller.hung_up(identity, bus.now)
            bus.controller.node_exited("n1", -9, bus.now)
        bus._controller_actions()
        assert bus.done.status == "failed", order
        assert "node 'n1' was killed by signal 9 during phase 'ticking'" in bus.done.error


def test_an_external_nodes_hang_up_fails_it_at_once():
    """Nobody will report an external node's exit: its link's end is the news (before: the
    run waited for the tock timeout)."""
    nodes = ring(2)
    bus = _ticking(nodes)
    bus.controller.hung_up(bus.controller.sessions["n1"].identity, bus.now)
    bus._controller_actions()
    assert bus.done.status == "failed"
    assert bus.done.error == (
        "node 'n1' closed its control link during phase 'ticking' (crashed or cut off?)"
    )


def test_an_exited_node_with_on_failure_continue_is_dropped_after_the_grace():
    nodes = ring(3)
    p = plan(nodes, ticks=10)
    p.nodes[1].on_failure = "continue"
    bus = MemoryBus(p, nodes)
    start(bus)
    while bus.step() and nodes[0].ticks_done[-1:] != [2]:
        pass
    orig = bus._node_control  # n1's process is gone: nothing reaches it, nothing comes back
    bus._node_control = lambda node, data: None if node.name == "n1" else orig(node, data)
    hang(bus, "n1")
    bus.controller.node_exited("n1", 1, bus.now)
    bus._controller_actions()
    assert bus.controller.exit_pending("n1") and "n1" not in bus.controller.dropped
    bus.advance_time(cc.EXIT_GRACE_S)
    assert not bus.controller.exit_pending("n1")
    assert bus.controller.dropped["n1"] == "exited with code 1 during phase 'ticking'"
    while bus.step():
        pass
    assert bus.done.status == "completed", bus.done.error
    assert nodes[2].ticks_done[-1] == 9


def test_a_node_that_exits_cleanly_before_its_finish_done_is_read_has_finished():
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, ticks=2), nodes)
    orig = bus._node_control

    def quick(node, data):  # n1 answers Finish and its exit is seen before the FinishDone
        if node.name == "n1" and wire.decode_control(data)[0] == "finish":
            node.core.receive_control(data)
            bus.controller.node_exited("n1", 0, bus.now)
            return
        orig(node, data)

    bus._node_control = quick
    assert bus.run().status == "completed"
    assert bus.controller.sessions["n1"].status == "finished"


def test_curve_peers_bound_to_names_cannot_register_or_publish_as_others():
    nodes = ring(2)
    p = plan(nodes, ticks=4)
    p.bound_names = {"n0", "n1"}
    bus = MemoryBus(p, nodes)
    core = bus.controller

    def reg(name, peer):
        ident = f"x{name}-{peer}".encode()  # a connection of its own (a refusal closes it)
        core.on_control(
            ident,
            [
                wire.encode_control(
                    register=control_pb2.Register(
                        name=name, kind=1, protocol_version=wire.PROTOCOL_VERSION
                    )
                )
            ],
            0.0,
            peer,
        )
        sent = [a for a in core.actions if isinstance(a, cc.Send) and a.identity == ident]
        core.actions.clear()
        return wire.decode_control(sent[0].data)

    field, msg = reg("n0", "n1")
    assert field == "error" and "belongs to node 'n1', not 'n0'" in msg.message
    field, msg = reg("n0", "key:SOMEKEY")
    assert field == "error" and "must connect with its own CURVE key" in msg.message
    # data: a frame from n1's key claiming to be n0 is a forgery
    env = data_pb2.DataEnvelope(name="n0.out", publisher="n0", tick=0, count=1, type=T)
    before = core.stats["rejected_data"]
    core.on_data([b"n0.out\x00", env.SerializeToString()], 0.0, "n1")
    assert core.stats["rejected_data"] == before + 1


def test_an_unbound_key_publishes_only_as_the_nodes_it_registered():
    """Before: any allowed key that was bound to no node could forge a bound node's data."""
    nodes = ring(2)
    bus = MemoryBus(plan(nodes, ticks=4), nodes)
    core = bus.controller
    reg = control_pb2.Register(name="n0", kind=1, protocol_version=wire.PROTOCOL_VERSION)
    core.on_control(b"k", [wire.encode_control(register=reg)], 0.0, "key:K")
    core.actions.clear()
    env = data_pb2.DataEnvelope(name="n1.out", publisher="n1", tick=0, count=1, type=T)
    core.on_data([b"n1.out\x00", env.SerializeToString()], 0.0, "key:K")
    assert core.stats["rejected_data"] == 1
    assert core._may_publish_as("key:K", "n0") and not core._may_publish_as("key:K", "n1")
    assert not core._may_publish_as("key:OTHER", "n0")


def test_a_registration_needs_the_nodes_own_token():
    nodes = ring(2)
    p = plan(nodes, ticks=2)
    p.nodes[0].token, p.nodes[1].token = "a" * 64, "b" * 64
    bus = MemoryBus(p, nodes)
    core = bus.controller

    def register(token, ident):
        reg = control_pb2.Register(
            name="n0", kind=1, protocol_version=wire.PROTOCOL_VERSION, token=token
        )
        core.on_control(ident, [wire.encode_control(register=reg)], 0.0)
        sent = [a for a in core.actions if isinstance(a, cc.Send)]
        core.actions.clear()
        return wire.decode_control(sent[0].data)

    for i, token in enumerate(["", "b" * 64, "a" * 63]):
        field, msg = register(token, b"r%d" % i)
        assert field == "error" and msg.code == control_pb2.ERROR_CODE_UNAUTHORIZED, token
    assert register("a" * 64, b"ok")[0] == "welcome"
    assert core.stats["refused_registrations"] == 3


def test_a_stale_marker_from_a_node_is_dropped():
    """Only the controller marks a publisher stale (before: one forged EndOfTick(stale) ended
    the run, blaming m1)."""
    nodes = ring(2)
    bus = _ticking(nodes)
    core = bus.controller
    eot = data_pb2.EndOfTick(publisher="n0", tick=core.tick + 1, stale=True)
    before = core.stats["rejected_data"]
    core.on_data([wire.eot_topic("n0"), eot.SerializeToString()], bus.now, "n0")
    assert core.stats["rejected_data"] == before + 1 and "n0" not in core._stale
    while bus.step():
        pass
    assert bus.done.status == "completed", bus.done.error


def test_data_frames_are_rate_limited_per_curve_key():
    nodes = ring(1)
    p = plan(nodes, ticks=2)
    p.max_data_rate = 100.0
    bus = MemoryBus(p, nodes)
    core = bus.controller
    for _ in range(300):
        core.on_data([b"junk"], 0.0, "key:ROGUE")
    assert core.stats["rate_limited"] == 200 and core.stats["rejected_data"] == 100
    assert bus.run().status == "completed"


# --- batched ticks: data inside Tock and Tick (docs/protocol.md, "Batched ticks") ----------


def mixed_ring(n, batched, early=True):
    """A ring whose node i is batched if ``batched(i)``; plus a listener of every name."""
    nodes = [
        MemoryNode(
            f"n{i}",
            wants=[f"n{(i - 1) % n}.out"],
            provides={f"n{i}.out": T},
            early_publish=early,
            batched=batched(i),
        )
        for i in range(n)
    ]
    return nodes + [MemoryNode("viz", "listener", wants=[f"n{i}.out" for i in range(n)])]


def test_batched_ticks_give_the_same_run_as_plain_ones_whatever_the_order():
    def once(batched, seed):
        nodes = mixed_ring(4, batched)
        bus = MemoryBus(plan(nodes, ticks=8), nodes, seed=seed)
        sent = {"tick_frames": 0, "tock_frames": 0}
        orig_ctl, orig_up = bus._node_control, bus._send_up

        def control(node, data):
            field, msg = wire.decode_control(data)
            if field == "tick":
                sent["tick_frames"] += len(msg.frames)
            orig_ctl(node, data)

        def up(node, data):
            field, msg = wire.decode_control(data)
            if field == "tock":
                sent["tock_frames"] += len(msg.frames)
            orig_up(node, data)

        bus._node_control, bus._send_up = control, up
        assert bus.run().status == "completed", bus.done
        got = [[(m.publisher, m.tick, m.payload) for m in n.received] for n in nodes[:4]]
        return bus.recording(), got, sent

    plain = once(lambda i: False, None)
    assert plain[2] == {"tick_frames": 0, "tock_frames": 0}
    for seed in (None, 1, 2, 3, 4, 5):
        for batched in (lambda i: True, lambda i: i != 1):  # n1 plain: every pairing
            rec, got, sent = once(batched, seed)
            assert (rec, got) == plain[:2]
            assert sent["tock_frames"] > 0 and sent["tick_frames"] > 0
    # all batched: every early message (ticks 1..7 of 4 nodes) rode in a Tock and a Tick
    assert once(lambda i: True, None)[2] == {"tick_frames": 28, "tock_frames": 28}


def test_batched_node_joins_mid_run():
    bus, nodes, late = _join_mid_run(batched=True)
    assert bus.done.status == "completed", bus.done
    first = late.ticks_done[0]
    assert [m.tick for m in nodes[0].received] == list(range(first, 10))
    assert [m.tick for m in late.received] == list(range(first, 10))
    assert [m.tick for m in nodes[1].received] == list(range(10))


def test_tock_frames_of_another_publisher_or_tick_are_rejected():
    nodes = mixed_ring(2, lambda i: True)[:2]
    bus = start(MemoryBus(plan(nodes, ticks=4), nodes))
    while bus.step() and nodes[0].ticks_done[-1:] != [0]:
        pass
    c = bus.controller
    forged = data_pb2.DataEnvelope(
        name="n1.out", publisher="n1", tick=c.tick + 1, seq=0, type=T, payload=b"x", count=1
    )
    wrong_tick = data_pb2.DataEnvelope(
        name="n0.out", publisher="n0", tick=c.tick, seq=5, type=T, payload=b"x", count=1
    )
    before = c.stats["rejected_data"]
    tock = control_pb2.Tock(tick=c.tick)
    for env in (forged, wrong_tick):
        tock.frames.add(topic=wire.data_topic(env.name), body=env.SerializeToString())
    # n0 (batched) answers its Tick with frames it may not send
    nodes[0].pending_tick = None
    c.on_control(bus.identity["n0"], [wire.encode_control(tock=tock)], bus.now)
    assert c.stats["rejected_data"] == before + 2


def test_tock_frames_from_a_plain_node_fail_it():
    nodes = mixed_ring(2, lambda i: False)[:2]
    bus = start(MemoryBus(plan(nodes, ticks=4), nodes))
    while bus.step() and nodes[0].ticks_done[-1:] != [0]:
        pass
    c = bus.controller
    tock = control_pb2.Tock(tick=c.tick)
    tock.frames.add(topic=b"x", body=b"y")
    nodes[0].pending_tick = None
    c.on_control(bus.identity["n0"], [wire.encode_control(tock=tock)], bus.now)
    bus._controller_actions()
    assert bus.done is not None and bus.done.status == "failed"
    assert "n0" in bus.done.error and "batched" in bus.done.error


def test_tock_frames_count_against_the_curve_keys_data_rate():
    nodes = mixed_ring(2, lambda i: True)[:2]
    p = plan(nodes, ticks=4)
    p.max_data_rate = 5.0
    bus = start(MemoryBus(p, nodes))
    while bus.step() and nodes[0].ticks_done[-1:] != [0]:
        pass
    c = bus.controller
    c.on_data([b"junk"], bus.now, "n0")  # spend part of n0's data budget on the frontend
    tock = control_pb2.Tock(tick=c.tick)
    for _ in range(10):
        tock.frames.add(topic=b"junk", body=b"")
    nodes[0].pending_tick = None
    before = c.stats["rate_limited"]
    c.on_control(bus.identity["n0"], [wire.encode_control(tock=tock)], bus.now, "n0")
    # one bucket per key, shared by the frontend and the Tock: 5 tokens, 1 spent before
    assert c.stats["rate_limited"] - before == 10 - 4


def test_a_node_checks_the_frames_of_a_tick_like_its_sub():
    """Tick.frames take the node's data path (issue 9 fast path): a bad or duplicate frame
    is counted and dropped, a good one counts towards the tick, an EndOfTick completes it."""
    from blacklion.protocol.node import NodeCore

    core = NodeCore("b", "sync", batched=True)
    core.register()

    def ctl(**body):
        return core.receive_control(wire.encode_control(**body))

    ctl(welcome=control_pb2.Welcome(protocol_version=wire.PROTOCOL_VERSION, batched=True))
    ctl(initialize=control_pb2.Initialize(dt_ns=100, ticks=3))
    core.initialize_done()
    ctl(desired_names_request=control_pb2.DesiredNamesRequest())
    core.desired_names(["a.x", "a.y"])
    ctl(match_request=control_pb2.MatchRequest(names=["a.x", "a.y"]))
    core.match_reply({})
    rc = control_pb2.ReadyCheck(upstream=["a"])
    rc.subscribe.add(name="a.x", publisher="a")
    rc.subscribe.add(name="a.y", publisher="a")
    ctl(ready_check=rc)
    core.receive_data([wire.ready_topic("b"), data_pb2.Probe(node="b").SerializeToString()])
    core.ready_done()

    def env(name, seq, publisher="a"):
        e = data_pb2.DataEnvelope(
            name=name, publisher=publisher, tick=0, seq=seq, type=T, payload=b"p", count=1
        )
        return e.SerializeToString()

    eot = data_pb2.EndOfTick(publisher="a", tick=0)
    eot.counts.add(name="a.x", count=1)
    eot.counts.add(name="a.y", count=0)
    tick = control_pb2.Tick(tick=0, dt_ns=100)
    for topic, body in [
        (b"a.x\x00", env("a.x", 0)),
        (b"a.x\x00", env("a.x", 0)),  # the same frame again
        (b"a.y\x00", env("a.x", 1)),  # topic and name differ
        (b"a.x\x00", b"\xff\xff"),  # not an envelope
        (b"a.x", env("a.x", 2)),  # no NUL
        (b"a.x\x00", env("a.x", 3, publisher="c")),  # not our publisher of a.x
    ]:
        tick.frames.add(topic=topic, body=body)
    ev = ctl(tick=tick)
    assert ev.tick == 0
    assert core.stats == {"stale": 0, "rejected": 3, "unexpected": 1, "duplicate": 1}
    assert core.tick_data() is None  # a.y: no message and no EndOfTick yet
    core.receive_data([wire.eot_topic("a"), eot.SerializeToString()])
    msgs = core.tick_data()
    assert [(m.name, m.seq, m.payload) for m in msgs] == [("a.x", 0, b"p")]


def test_the_schema_takes_each_file_from_the_first_node_by_name_not_by_arrival():
    """schema.binpb must be the same bytes in every rerun (before: the first MatchReply to
    arrive won)."""
    from google.protobuf import descriptor_pb2

    def fds(node):
        s = descriptor_pb2.FileDescriptorSet()
        s.file.add(name=f"{node}.proto", package=node)
        s.file.add(name="shared.proto", package=f"from_{node}")  # the same file, two copies
        return s

    out = []
    for arrival in (("n0", "n1"), ("n1", "n0")):
        nodes = ring(2)
        core = _ticking(nodes).controller
        core._descriptors = descriptor_pb2.FileDescriptorSet()
        for name in arrival:
            core.sessions[name].descriptors = fds(name)
        core._merge_descriptors()
        out.append(core._descriptors.SerializeToString())
    assert out[0] == out[1]
    files = descriptor_pb2.FileDescriptorSet.FromString(out[0]).file
    assert [f.name for f in files] == ["n0.proto", "shared.proto", "n1.proto"]
    assert files[1].package == "from_n0"


def test_garbage_before_register_closes_the_connection_and_its_register_is_not_taken():
    """Every Error ends its link: a node whose first frame was garbage is refused, not
    welcomed on the same link later (before: it was, and then exited as refused)."""
    nodes = ring(2)
    bus = MemoryBus(plan(nodes), nodes)
    core = bus.controller
    core.on_control(b"g", [b"\xff\xfe"], 0.0)
    reg = control_pb2.Register(name="n0", kind=1, protocol_version=wire.PROTOCOL_VERSION)
    core.on_control(b"g", [wire.encode_control(register=reg)], 0.0)
    sent = [a for a in core.actions if isinstance(a, cc.Send)]
    assert len(sent) == 1 and wire.decode_control(sent[0].data)[1].code == (
        control_pb2.ERROR_CODE_BAD_MESSAGE
    )
    assert [a.identity for a in core.actions if isinstance(a, cc.Close)] == [b"g"]
    assert "n0" not in core.sessions and core.stats["rejected_control"] == 2


def test_a_bound_key_speaking_on_a_new_connection_fails_its_node_at_once():
    """libzmq's DEALER reconnects by itself when its link is dropped (a frame above
    max_frame_bytes): its next message comes on a connection that never registered."""
    nodes = ring(2)
    bus = _ticking(nodes)
    core = bus.controller
    hb = wire.encode_control(heartbeat=control_pb2.Heartbeat())
    core.on_control(b"new-connection", [hb], bus.now, "n1")
    bus._controller_actions()
    assert bus.done.status == "failed"
    assert bus.done.error.startswith("node 'n1' lost its control connection (libzmq reconnected")
