// NodeCore driven by hand: control-link rules, refusals, version checks, readiness,
// subscriptions, publishing and the data rules not covered by tests/vectors/.
#include <gtest/gtest.h>

#include <blacklion/node_core.hpp>

#include "helpers.hpp"

using namespace blacklion;
using namespace testing_helpers;

namespace {
NodeCore registered(const std::string& name = "n1", NodeKind kind = NodeKind::Sync) {
    NodeCore n(name, kind);
    n.register_node();
    n.receive_control(control(welcome()));
    return n;
}

Frames envelope(const std::string& name, const std::string& pub, std::uint64_t tick,
                std::uint32_t seq, std::uint32_t count) {
    v1::DataEnvelope e;
    e.set_name(name);
    e.set_publisher(pub);
    e.set_tick(tick);
    e.set_seq(seq);
    e.set_count(count);
    e.set_type("blacklion.bench.v1.Blob");
    return {data_topic(name), serialize(e)};
}

v1::Error error_msg(v1::ErrorCode code, const std::string& text) {
    v1::Error e;
    e.set_code(code);
    e.set_message(text);
    e.set_protocol_version(PROTOCOL_VERSION);
    return e;
}
}  // namespace

TEST(NodeCore, RegisterCarriesNameKindVersionAndHeartbeats) {
    NodeCore n("fsw", NodeKind::Async, "c++17 test", "host1", 42, true);
    auto d = decode_control(n.register_node());
    ASSERT_EQ(d.field, "register");
    const auto& r = d.msg.register_();
    EXPECT_EQ(r.name(), "fsw");
    EXPECT_EQ(r.kind(), v1::NODE_KIND_ASYNC);
    EXPECT_EQ(r.protocol_version(), PROTOCOL_VERSION);
    EXPECT_EQ(r.language(), "c++17 test");
    EXPECT_EQ(r.host(), "host1");
    EXPECT_EQ(r.pid(), 42u);
    EXPECT_TRUE(r.heartbeats());
    EXPECT_EQ(n.state(), State::Registering);
    EXPECT_THROW(NodeCore("-bad", NodeKind::Sync), std::invalid_argument);
}

TEST(NodeCore, RegisterCarriesTheToken) {
    NodeCore n("fsw", NodeKind::Sync, "c++17", "", 0, true, true, "0123abcd");
    auto d = decode_control(n.register_node());
    ASSERT_EQ(d.field, "register");
    EXPECT_EQ(d.msg.register_().token(), "0123abcd");
    NodeCore none("fsw", NodeKind::Sync);  // no token: the field stays empty
    EXPECT_EQ(decode_control(none.register_node()).msg.register_().token(), "");
}

TEST(NodeCore, UnauthorizedIsARefusalFromTheController) {
    NodeCore n("a", NodeKind::Sync, "c++17", "", 0, false, false, "wrong");
    n.register_node();
    try {
        n.receive_control(control(error_msg(v1::ERROR_CODE_UNAUTHORIZED, "'a': wrong token")));
        FAIL() << "no exception for UNAUTHORIZED";
    } catch (const NodeProtocolError& e) {
        EXPECT_EQ(e.code, v1::ERROR_CODE_UNAUTHORIZED);
        EXPECT_TRUE(e.from_controller);
        EXPECT_STREQ(e.what(), "'a': wrong token");
    }
    EXPECT_EQ(n.state(), State::Closed);
}

TEST(NodeCore, ControllerOfAnotherVersionIsRefusedByTheNode) {
    NodeCore n("a", NodeKind::Sync);
    n.register_node();
    try {
        n.receive_control(control(welcome(PROTOCOL_VERSION + 7)));
        FAIL() << "accepted a Welcome of another version";
    } catch (const NodeProtocolError& e) {
        EXPECT_EQ(e.code, v1::ERROR_CODE_VERSION_MISMATCH);
        EXPECT_FALSE(e.from_controller);  // ours: the Delegate tells the controller and exits 2
        EXPECT_NE(std::string(e.what()).find("controller speaks protocol version 8"),
                  std::string::npos)
            << e.what();
        EXPECT_NE(std::string(e.what()).find("this node speaks 1"), std::string::npos);
    }
    auto err = decode_control(n.error(v1::ERROR_CODE_VERSION_MISMATCH, "mismatch"));
    EXPECT_EQ(err.msg.error().protocol_version(), PROTOCOL_VERSION);
    EXPECT_EQ(n.state(), State::Closed);
}

TEST(NodeCore, ARefusalComesFromTheControllerWithItsCode) {
    for (auto code : {v1::ERROR_CODE_DUPLICATE_NAME, v1::ERROR_CODE_UNKNOWN_NODE,
                      v1::ERROR_CODE_KIND_MISMATCH, v1::ERROR_CODE_VERSION_MISMATCH}) {
        NodeCore n("a", NodeKind::Sync);
        n.register_node();
        try {
            n.receive_control(control(error_msg(code, "'a' is already registered")));
            FAIL() << "no exception for code " << code;
        } catch (const NodeProtocolError& e) {
            EXPECT_EQ(e.code, code);
            EXPECT_TRUE(e.from_controller);
            EXPECT_STREQ(e.what(), "'a' is already registered");
        }
        EXPECT_EQ(n.state(), State::Closed);
        EXPECT_THROW(n.register_node(), ProtocolError);  // the link is closed
    }
}

TEST(NodeCore, OutOfOrderOrGarbageControlIsBadMessage) {
    NodeCore n = registered();
    try {
        n.receive_control(control(tick_msg(0, 0, 100)));  // Tick before Initialize
        FAIL();
    } catch (const NodeProtocolError& e) {
        EXPECT_EQ(e.code, v1::ERROR_CODE_BAD_MESSAGE);
        EXPECT_FALSE(e.from_controller);
        EXPECT_STREQ(e.what(),
                     "from controller: controller may not send 'tick' in state 'registered'");
    }
    NodeCore g = registered();
    for (const std::string& junk : {std::string("\xff\xfe"), std::string()}) {
        try {
            g.receive_control(junk);
            FAIL();
        } catch (const NodeProtocolError& e) {
            EXPECT_EQ(e.code, v1::ERROR_CODE_BAD_MESSAGE);
        }
    }
    // a node's own message coming from the controller is out of order too
    NodeCore h = registered();
    EXPECT_THROW(h.receive_control(control(v1::Tock())), NodeProtocolError);
}

TEST(NodeCore, TheNodeMayNotSpeakOutOfTurn) {
    NodeCore n = registered();
    EXPECT_THROW(n.tock(), ProtocolError);
    EXPECT_THROW(n.initialize_done(), ProtocolError);
    EXPECT_THROW(n.finish_done(), ProtocolError);
    EXPECT_EQ(n.state(), State::Registered);
}

TEST(NodeCore, HeartbeatsChangeNothing) {
    NodeCore n = registered();
    auto ev = n.receive_control(control(v1::Heartbeat()));
    EXPECT_TRUE(std::holds_alternative<Heartbeat>(ev));
    EXPECT_EQ(n.state(), State::Registered);
    EXPECT_EQ(decode_control(n.heartbeat()).field, "heartbeat");
    EXPECT_EQ(n.state(), State::Registered);
    NodeCore idle("x", NodeKind::Sync);
    EXPECT_THROW(idle.heartbeat(), ProtocolError);
}

TEST(NodeCore, WelcomeAndInitializeAreHandedOut) {
    NodeCore n("a", NodeKind::Sync);
    n.register_node();
    auto w = welcome();
    w.set_idle_timeout_ms(65000);
    w.set_heartbeat_interval_ms(1000);
    w.set_heartbeat_timeout_ms(5000);
    auto ev = std::get<Welcomed>(n.receive_control(control(w)));
    EXPECT_EQ(ev.run_id, "r");
    EXPECT_EQ(ev.idle_timeout_ms, 65000u);
    EXPECT_EQ(ev.heartbeat_interval_ms, 1000u);
    EXPECT_EQ(ev.heartbeat_timeout_ms, 5000u);
    v1::Initialize init;
    init.set_frontend("tcp://f");
    init.set_backend("tcp://b");
    init.set_dt_ns(7);
    init.set_start_time_ns(-3);
    init.set_ticks(9);
    init.set_seed(11);
    init.set_idle_timeout_ms(12);
    auto i = std::get<InitializeRequested>(n.receive_control(control(init)));
    EXPECT_EQ(i.frontend, "tcp://f");
    EXPECT_EQ(i.backend, "tcp://b");
    EXPECT_EQ(i.dt_ns, 7);
    EXPECT_EQ(i.start_time_ns, -3);
    EXPECT_EQ(i.ticks, 9u);
    EXPECT_EQ(i.seed, 11u);
    EXPECT_EQ(i.idle_timeout_ms, 12u);
    EXPECT_EQ(i.config_json, "{}");  // none given
    EXPECT_EQ(n.sim_time_ns(), -3);
}

TEST(NodeCore, DesiredNamesAreSortedUniqueAndChecked) {
    NodeCore n = registered();
    n.receive_control(control(v1::Initialize()));
    n.initialize_done();
    n.receive_control(control(v1::DesiredNamesRequest()));
    EXPECT_THROW(n.desired_names({"ok", "bad name"}), std::invalid_argument);
    EXPECT_EQ(n.state(), State::Naming);  // nothing was sent
    auto d = decode_control(n.desired_names({"b.x", "a.x", "b.x"}));
    EXPECT_EQ(std::vector<std::string>(d.msg.desired_names().names().begin(),
                                       d.msg.desired_names().names().end()),
              (std::vector<std::string>{"a.x", "b.x"}));
}

TEST(NodeCore, AListenerProvidesNothing) {
    NodeCore n = registered("viz", NodeKind::Listener);
    n.receive_control(control(v1::Initialize()));
    n.initialize_done();
    n.receive_control(control(v1::DesiredNamesRequest()));
    n.desired_names({"a.x"});
    n.receive_control(control(v1::MatchRequest()));
    EXPECT_THROW(n.match_reply({{"a.x", "t"}}), std::invalid_argument);
    auto d = decode_control(n.match_reply({}));
    EXPECT_EQ(d.msg.match_reply().provides_size(), 0);
}

TEST(NodeCore, SubscriptionsPutTheReadyTopicLast) {
    NodeCore n =
        ticking_core("n1", NodeKind::Sync, {"n1.out"}, {{"z.x", "z"}, {"a.x", "a"}}, {"z", "a"});
    EXPECT_EQ(n.subscriptions(),
              (std::vector<Bytes>{data_topic("a.x"), data_topic("z.x"), eot_topic("a"),
                                  eot_topic("z"), ready_topic("n1")}));
    NodeCore l = ticking_core("viz", NodeKind::Listener, {}, {{"a.x", "a"}}, {"a"});
    EXPECT_EQ(l.subscriptions(), (std::vector<Bytes>{data_topic("a.x"), ready_topic("viz")}));
}

TEST(NodeCore, ReadyDoneOnlyAfterItsOwnEcho) {
    NodeCore n = registered();
    n.receive_control(control(v1::Initialize()));
    n.initialize_done();
    n.receive_control(control(v1::DesiredNamesRequest()));
    n.desired_names({});
    n.receive_control(control(v1::MatchRequest()));
    n.match_reply({});
    n.receive_control(control(v1::ReadyCheck()));
    EXPECT_THROW(n.ready_done(), ProtocolError);
    v1::Probe other;
    other.set_node("n2");
    EXPECT_TRUE(std::holds_alternative<std::monostate>(
        n.receive_data({ready_topic("n2"), serialize(other)})));
    v1::Probe mine;
    mine.set_node("n1");
    mine.set_attempt(3);
    EXPECT_THROW(n.ready_done(), ProtocolError);
    EXPECT_TRUE(std::holds_alternative<ReadyConfirmed>(
        n.receive_data({ready_topic("n1"), serialize(mine)})));
    EXPECT_EQ(decode_control(n.ready_done()).field, "ready_done");
    // later echoes are ignored
    EXPECT_TRUE(std::holds_alternative<std::monostate>(
        n.receive_data({ready_topic("n1"), serialize(mine)})));
    auto h = n.hello(5);
    EXPECT_EQ(h.at(0), hello_topic("n1"));
    v1::Probe p;
    ASSERT_TRUE(p.ParseFromString(h.at(1)));
    EXPECT_EQ(p.node(), "n1");
    EXPECT_EQ(p.attempt(), 5u);
}

TEST(NodeCore, PublishingFollowsTheTick) {
    NodeCore n = ticking_core("n0", NodeKind::Sync, {"n0.out"}, {}, {}, 3, 300, 100);
    std::vector<Publication> one{{"n0.out", "t", "x"}};
    EXPECT_TRUE(n.needs_publish(3));
    EXPECT_THROW(n.publish_tick(one, 5), ProtocolError);  // neither k nor k+1
    EXPECT_EQ(n.publish_tick(one).size(), 1u);
    EXPECT_THROW(n.publish_tick(one), ProtocolError);  // tick 3 went out already
    EXPECT_FALSE(n.needs_publish(3));
    EXPECT_EQ(n.publish_tick(one, 4).size(), 1u);  // early: the next tick
    EXPECT_FALSE(n.needs_publish(4));
    auto t = decode_control(n.tock(17));
    EXPECT_EQ(t.msg.tock().tick(), 3u);
    EXPECT_EQ(t.msg.tock().published(), 2u);
    EXPECT_EQ(t.msg.tock().step_ns(), 17u);
    EXPECT_EQ(n.published(), 0u);
    EXPECT_THROW(n.publish_tick(one), ProtocolError);  // READY: no tick
    n.receive_control(control(tick_msg(4, 400, 100)));
    EXPECT_FALSE(n.needs_publish(4));  // found already delivered
    NodeCore quiet = ticking_core("q", NodeKind::Sync, {}, {}, {});
    EXPECT_FALSE(quiet.needs_publish(0));
    EXPECT_TRUE(quiet.publish_tick(one).empty());
}

TEST(NodeCore, AListenerKeepsEveryParsedDataFrameAndNoMarkers) {
    NodeCore l = ticking_core("viz", NodeKind::Listener, {}, {{"a.x", "a"}}, {});
    auto r = l.receive_data(envelope("a.x", "a", 7, 0, 1));
    ASSERT_TRUE(std::holds_alternative<Message>(r));
    EXPECT_EQ(std::get<Message>(r).tick, 7u);
    // any name, any publisher, any tick: the listener's feed is what the broker sent
    EXPECT_TRUE(std::holds_alternative<Message>(l.receive_data(envelope("b.y", "q", 0, 0, 1))));
    v1::EndOfTick eot;
    eot.set_publisher("a");
    EXPECT_TRUE(
        std::holds_alternative<std::monostate>(l.receive_data({eot_topic("a"), serialize(eot)})));
}

TEST(NodeCore, TheTickWaitsForEveryPublisher) {
    NodeCore n = ticking_core("n1", NodeKind::Sync, {}, {{"a.x", "a"}, {"b.x", "b"}}, {"a", "b"});
    n.receive_data(envelope("a.x", "a", 0, 0, 1));
    EXPECT_FALSE(n.tick_data().has_value());
    n.receive_data(envelope("b.x", "b", 1, 0, 1));  // b's next tick: not this one
    EXPECT_FALSE(n.tick_data().has_value());
    n.receive_data(envelope("b.x", "b", 0, 0, 1));
    auto got = n.tick_data();
    ASSERT_TRUE(got.has_value());
    ASSERT_EQ(got->size(), 2u);
    EXPECT_EQ((*got)[0].publisher, "a");
    EXPECT_EQ((*got)[1].publisher, "b");
    EXPECT_FALSE(n.tick_data().has_value());  // handed out once
}

TEST(NodeCore, MessageAsChecksTheType) {
    Message m{"a.x", "a", 0, 0, 0, "blacklion.v1.Probe", "", 1};
    v1::Probe p;
    p.set_node("q");
    m.payload = serialize(p);
    EXPECT_EQ(m.as<v1::Probe>().node(), "q");
    EXPECT_THROW(m.as<v1::Tick>(), std::runtime_error);
}

TEST(NodeCore, AnErrorMidTickEndsTheRun) {
    NodeCore n = ticking_core("n1", NodeKind::Sync, {}, {{"a.x", "a"}}, {"a"});
    try {
        n.receive_control(control(error_msg(v1::ERROR_CODE_TIMEOUT, "tick 0: no Tock from b")));
        FAIL();
    } catch (const NodeProtocolError& e) {
        EXPECT_TRUE(e.from_controller);
        EXPECT_EQ(e.code, v1::ERROR_CODE_TIMEOUT);
    }
    NodeCore m = ticking_core("n1", NodeKind::Sync, {}, {}, {});
    EXPECT_THROW(m.receive_control(control(tick_msg(1, 100, 100))), NodeProtocolError);
}

TEST(NodeCore, FinishAfterTheLastTock) {
    NodeCore n = ticking_core("n1", NodeKind::Sync, {}, {}, {});
    n.tock();
    v1::Finish f;
    f.set_reason("completed");
    EXPECT_EQ(std::get<FinishRequested>(n.receive_control(control(f))).reason, "completed");
    n.finish_done();
    EXPECT_EQ(n.state(), State::Closed);
}

TEST(NodeCore, ARematchProvesTheNewPathsAgain) {
    // a node joined (READY -> MatchRequest): matched and readied again, old topics to drop
    NodeCore n = ticking_core("n1", NodeKind::Sync, {"n1.out"}, {{"a.x", "a"}}, {"a"});
    n.tock();
    const auto before = n.subscriptions();
    v1::MatchRequest mr;
    mr.add_names("n1.out");
    auto m = std::get<MatchRequested>(n.receive_control(control(mr)));
    EXPECT_EQ(m.names, std::vector<std::string>{"n1.out"});
    n.match_reply({{"n1.out", "t"}});
    v1::ReadyCheck rc;
    rc.add_publish("n1.out");
    auto* s = rc.add_subscribe();
    s->set_name("j.x");
    s->set_publisher("j");
    rc.add_upstream("j");
    n.receive_control(control(rc));
    EXPECT_EQ(n.previous_subscriptions(), before);
    EXPECT_EQ(n.subscriptions(),
              (std::vector<Bytes>{data_topic("j.x"), eot_topic("j"), ready_topic("n1")}));
    EXPECT_THROW(n.ready_done(), ProtocolError);  // the new paths are not proven yet
    v1::Probe p;
    p.set_node("n1");
    n.receive_data({ready_topic("n1"), serialize(p)});
    n.ready_done();
    EXPECT_EQ(n.state(), State::Ready);
}

TEST(NodeCore, TickHoldAndFirstTickAreHandedOut) {
    NodeCore n = ticking_core("n1", NodeKind::Sync, {}, {}, {});
    n.tock();
    v1::Tick t = tick_msg(1, 100, 100);
    t.set_hold(true);
    auto ev = std::get<TickStarted>(n.receive_control(control(t)));
    EXPECT_TRUE(ev.hold);
    EXPECT_EQ(ev.tick, 1u);
    NodeCore j = registered("joiner");
    v1::Initialize init;
    init.set_first_tick(42);
    init.set_start_time_ns(4200);
    auto i = std::get<InitializeRequested>(j.receive_control(control(init)));
    EXPECT_EQ(i.first_tick, 42u);
    EXPECT_EQ(i.start_time_ns, 4200);
}

TEST(NodeCore, BatchedTicksCarryDataInTheTickAndTheTock) {
    NodeCore n =
        ticking_core("n1", NodeKind::Sync, {"n1.out"}, {{"a.x", "a"}}, {"a"}, 0, 0, 100, true);
    EXPECT_TRUE(n.batched());
    n.receive_data(envelope("a.x", "a", 0, 0, 1));  // tick 0: on the SUB as always
    ASSERT_TRUE(n.tick_data().has_value());
    std::vector<Publication> one{{"n1.out", "t", "x"}};
    auto early = n.publish_tick(one, 1);
    auto tock = decode_control(n.tock(5, early));
    ASSERT_EQ(tock.msg.tock().frames_size(), 1);
    EXPECT_EQ(tock.msg.tock().frames(0).topic(), early[0][0]);
    EXPECT_EQ(tock.msg.tock().frames(0).body(), early[0][1]);
    // tick 1 brings a's data inside the Tick: complete without anything on the SUB
    auto t = tick_msg(1, 100, 100);
    auto f = envelope("a.x", "a", 1, 0, 1);
    auto* df = t.add_frames();
    df->set_topic(f[0]);
    df->set_body(f[1]);
    n.receive_control(control(t));
    auto got = n.tick_data();
    ASSERT_TRUE(got.has_value());
    ASSERT_EQ(got->size(), 1u);
    EXPECT_EQ((*got)[0].tick, 1u);
    EXPECT_EQ(n.receive_data(f).index(), 0u);  // the same frame on the SUB too: ignored
}

TEST(NodeCore, WithoutWelcomeBatchedNoDataRidesOnTheControlLink) {
    NodeCore n("n1", NodeKind::Sync, "c++17", "", 0, false, true);
    EXPECT_TRUE(decode_control(n.register_node()).msg.register_().batched());
    n.receive_control(control(welcome()));  // the controller said no
    EXPECT_FALSE(n.batched());
    NodeCore p = ticking_core("p", NodeKind::Sync, {"p.out"}, {}, {});
    EXPECT_FALSE(p.batched());
    auto early = p.publish_tick({{"p.out", "t", "x"}}, 1);
    EXPECT_THROW(p.tock(0, early), ProtocolError);
    NodeCore q = ticking_core("q", NodeKind::Sync, {}, {{"a.x", "a"}}, {"a"});
    auto t = tick_msg(1, 100, 100);
    t.add_frames()->set_topic("x");
    q.tock(0);
    EXPECT_THROW(q.receive_control(control(t)), NodeProtocolError);
    NodeCore l("viz", NodeKind::Listener, "c++17", "", 0, false, true);
    EXPECT_FALSE(decode_control(l.register_node()).msg.register_().batched());
}

TEST(NodeCoreInspect, OnlyWhileReadyAndTheReplyGoesBackToReady) {
    NodeCore n = ticking_core("n", NodeKind::Sync, {}, {}, {});
    v1::Inspect in;
    in.set_id(7);
    in.set_op(v1::INSPECT_OP_POKE);
    in.set_variable("x");
    in.set_value("2.5");
    EXPECT_THROW(n.receive_control(control(in)), NodeProtocolError);  // TICKING: not halted
    NodeCore r = ticking_core("r", NodeKind::Sync, {}, {}, {});
    r.tock();
    auto ev = std::get<InspectRequested>(r.receive_control(control(in)));
    EXPECT_EQ(ev.id, 7u);
    EXPECT_EQ(ev.op, "poke");
    EXPECT_EQ(ev.variable, "x");
    EXPECT_EQ(ev.value, "2.5");
    EXPECT_EQ(r.state(), State::Inspecting);
    auto reply =
        decode_control(r.inspect_reply(7, true, "", VariableInfo{"x", "float64", "2.5", true}));
    EXPECT_EQ(reply.field, "inspect_reply");
    EXPECT_EQ(reply.msg.inspect_reply().variable().value(), "2.5");
    EXPECT_EQ(r.state(), State::Ready);
    EXPECT_THROW(r.inspect_reply(8, false, "twice"), ProtocolError);  // nothing to answer
}
