// Router defaults, AsyncRouter's queues and clock (without a running application), descriptor
// sets, the node command line, and CURVE keys and tokens from the runner's environment.
#include <cstdio>
#include <cstdlib>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <google/protobuf/descriptor.pb.h>
#include <gtest/gtest.h>

#include <blacklion/delegate.hpp>

#include "blacklion/bench/v1/null.pb.h"
#include "blacklion/examples/v1/oscillator.pb.h"

using namespace blacklion;
using blacklion::bench::v1::Blob;
using blacklion::examples::v1::MassState;

TEST(Router, DefaultsComeFromWantsAndProvides) {
    Router r;
    r.want<MassState>("b.x");
    r.want<MassState>("a.x");
    r.provide<Blob>("me.out");
    r.provide<Blob>("me.other");
    EXPECT_EQ(r.desired_names(), (std::vector<std::string>{"a.x", "b.x"}));
    auto m = r.match({"me.out", "a.x", "nobody"});
    ASSERT_EQ(m.size(), 1u);
    EXPECT_EQ(m.at("me.out"), Blob::descriptor());
    EXPECT_EQ(r.kind(), NodeKind::Sync);
    EXPECT_TRUE(r.route_out(0).empty());
}

TEST(Router, PublicationSerializesDeterministically) {
    MassState s;
    s.set_position_m(1.5);
    auto p = Publication::of("a.x", s);
    EXPECT_EQ(p.type, "blacklion.examples.v1.MassState");
    EXPECT_EQ(p.payload, serialize(s));
    EXPECT_EQ(p.payload, s.SerializeAsString());
}

TEST(Router, DescriptorSetHoldsEachFileOnceDependenciesFirst) {
    google::protobuf::FileDescriptorSet fds;
    ASSERT_TRUE(fds.ParseFromString(
        descriptor_set_for({MassState::descriptor(), Blob::descriptor(), Blob::descriptor()})));
    ASSERT_EQ(fds.file_size(), 2);
    EXPECT_EQ(fds.file(0).name(), "blacklion/bench/v1/null.proto");  // sorted by type name
    EXPECT_EQ(fds.file(1).name(), "blacklion/examples/v1/oscillator.proto");
    EXPECT_EQ(fds.file(1).message_type(0).name(), "MassState");
    google::protobuf::FileDescriptorSet ctl;
    ASSERT_TRUE(ctl.ParseFromString(descriptor_set_for({v1::Control::descriptor()})));
    ASSERT_EQ(ctl.file_size(), 1);
}

TEST(AsyncRouter, SendsGoOutAtTheNextRouteOutAndArrivalsQueueUp) {
    AsyncRouter a;
    EXPECT_EQ(a.kind(), NodeKind::Async);
    MassState s;
    s.set_position_m(2);
    a.send("g.cmd", s);
    a.send("g.cmd", s);
    auto out = a.route_out(0);
    ASSERT_EQ(out.size(), 2u);
    EXPECT_EQ(out[0].name, "g.cmd");
    EXPECT_TRUE(a.route_out(0).empty());
    EXPECT_TRUE(a.inbox_empty());
    a.route_in("x", Message{"x", "p", 3, 0, 0, "t", "", 1});
    ASSERT_FALSE(a.inbox_empty());
    EXPECT_EQ(a.poll_inbox()->tick, 3u);
    EXPECT_FALSE(a.poll_inbox().has_value());
}

TEST(AsyncRouter, WaitUntilWakesAtTheSimTimeAndAtFinish) {
    AsyncRouter a;
    NodeContext ctx;
    ctx.start_time_ns = 1000;
    a.after_initialize(ctx);
    EXPECT_EQ(a.sim_time_ns(), 1000);
    EXPECT_TRUE(a.wait_until(1000));                                 // already there
    EXPECT_FALSE(a.wait_until(5000, std::chrono::milliseconds(1)));  // timed out
    bool reached = false;
    std::thread app([&] { reached = a.wait_until(1200); });
    a.step(1000, 100);  // no application running: no lock-step wait
    EXPECT_EQ(a.sim_time_ns(), 1100);
    a.step(1100, 100);
    app.join();
    EXPECT_TRUE(reached);
    bool after_finish = true;
    std::thread late([&] { after_finish = a.wait_until(1 << 30); });
    a.finish("completed");
    late.join();
    EXPECT_FALSE(after_finish);
    EXPECT_EQ(a.finished().value_or(""), "completed");
}

TEST(NodeArgs, FlagsThenEnvironment) {
    const char* argv[] = {"node",  "--controller", "tcp://h:1", "--name=n1", "--kind",
                          "async", "--timeout",    "2.5",       "--own-flag"};
    auto a = parse_node_args(9, argv);
    EXPECT_EQ(a.controller, "tcp://h:1");
    EXPECT_EQ(a.name, "n1");
    EXPECT_EQ(a.kind, NodeKind::Async);
    EXPECT_EQ(a.timeout, std::chrono::milliseconds(2500));
    setenv("BLACKLION_CONTROLLER", "ipc:///tmp/x/control", 1);
    setenv("BLACKLION_NODE_NAME", "from-env", 1);
    const char* bare[] = {"node"};
    auto e = parse_node_args(1, bare);
    EXPECT_EQ(e.controller, "ipc:///tmp/x/control");
    EXPECT_EQ(e.name, "from-env");
    EXPECT_FALSE(e.kind.has_value());
    const char* bad_kind[] = {"node", "--kind", "sycn"};
    EXPECT_THROW(parse_node_args(3, bad_kind), std::invalid_argument);
    const char* missing[] = {"node", "--name"};
    EXPECT_THROW(parse_node_args(2, missing), std::invalid_argument);
    unsetenv("BLACKLION_CONTROLLER");
    unsetenv("BLACKLION_NODE_NAME");
    EXPECT_THROW(parse_node_args(1, bare), std::invalid_argument);
}

TEST(NodeArgs, TokenFileIsOursAndOptional) {
    const char* argv[] = {"node", "--controller=tcp://h:1", "--name",
                          "n1",   "--token-file",           "/run/n1.token"};
    auto a = parse_node_args(6, argv);
    EXPECT_EQ(a.token_file, "/run/n1.token");
    EXPECT_EQ(a.name, "n1");
    const char* eq[] = {"node", "--controller=tcp://h:1", "--name=n1", "--token-file=t"};
    EXPECT_EQ(parse_node_args(4, eq).token_file, "t");
    const char* none[] = {"node", "--controller=tcp://h:1", "--name=n1"};
    EXPECT_EQ(parse_node_args(3, none).token_file, "");
    const char* missing[] = {"node", "--controller=tcp://h:1", "--name=n1", "--token-file"};
    EXPECT_THROW(parse_node_args(4, missing), std::invalid_argument);
}

namespace {
std::string write_file(const std::string& name, const std::string& text) {
    const std::string path = ::testing::TempDir() + "blacklion-test-" + name;
    std::FILE* f = std::fopen(path.c_str(), "wb");
    EXPECT_NE(f, nullptr);
    std::fwrite(text.data(), 1, text.size(), f);
    std::fclose(f);
    return path;
}

// The what() of the std::invalid_argument `f` throws ("" if none).
template <class F>
std::string invalid(F&& f) {
    try {
        f();
    } catch (const std::invalid_argument& e) {
        return e.what();
    }
    return "";
}
}  // namespace

TEST(Token, ComesFromTheEnvironmentThenItsFile) {
    unsetenv("BLACKLION_NODE_TOKEN");
    unsetenv("BLACKLION_NODE_TOKEN_FILE");
    EXPECT_FALSE(token_from_env().has_value());
    const auto file = write_file("n1.token", "  f1le-t0ken\n");  // whitespace around: stripped
    EXPECT_EQ(token_from_env(file).value_or(""), "f1le-t0ken");
    setenv("BLACKLION_NODE_TOKEN_FILE", file.c_str(), 1);
    EXPECT_EQ(token_from_env().value_or(""), "f1le-t0ken");
    const auto other = write_file("other.token", "0ther\r\n");
    EXPECT_EQ(token_from_env(other).value_or(""), "0ther");  // the argument before the variable
    setenv("BLACKLION_NODE_TOKEN", "from-env", 1);           // the token itself wins (as in Python)
    EXPECT_EQ(token_from_env().value_or(""), "from-env");
    EXPECT_EQ(token_from_env(other).value_or(""), "from-env");
    setenv("BLACKLION_NODE_TOKEN", "", 1);  // empty: not set
    EXPECT_EQ(token_from_env().value_or(""), "f1le-t0ken");
    setenv("BLACKLION_NODE_TOKEN_FILE", "", 1);
    EXPECT_FALSE(token_from_env().has_value());
    unsetenv("BLACKLION_NODE_TOKEN");
    unsetenv("BLACKLION_NODE_TOKEN_FILE");
    EXPECT_EQ(read_token(write_file("long.token", std::string(255, 'x'))), std::string(255, 'x'));
}

TEST(Token, ABadFileIsAnErrorNamingIt) {
    unsetenv("BLACKLION_NODE_TOKEN");
    const std::string nowhere = ::testing::TempDir() + "blacklion-test-no-such.token";
    EXPECT_EQ(
        invalid([&] { token_from_env(nowhere); }).rfind(nowhere + ": cannot read a token (", 0),
        0u);
    setenv("BLACKLION_NODE_TOKEN_FILE", nowhere.c_str(), 1);
    EXPECT_EQ(invalid([] { token_from_env(); }).rfind(nowhere + ": cannot read a token (", 0), 0u);
    unsetenv("BLACKLION_NODE_TOKEN_FILE");
    for (const auto& [name, text] :
         std::vector<std::pair<std::string, std::string>>{{"empty.token", ""},
                                                          {"blank.token", " \n\t\n"},
                                                          {"two.token", "two words\n"},
                                                          {"huge.token", std::string(256, 'x')}}) {
        const auto path = write_file(name, text);
        EXPECT_EQ(invalid([&] { read_token(path); }),
                  path + ": not a token (one word of 1..255 characters)")
            << name;
        EXPECT_EQ(invalid([&] { token_from_env(path); }),
                  path + ": not a token (one word of 1..255 characters)")
            << name;
    }
    const auto latin = write_file("latin.token", "caf\xe9");
    EXPECT_EQ(invalid([&] { read_token(latin); }),
              latin + ": cannot read a token (not ASCII text)");
    Router r;  // run_node: a usage error, before any connection
    const char* argv[] = {"node", "--controller=tcp://127.0.0.1:1", "--name=n1", "--token-file",
                          nowhere.c_str()};
    EXPECT_EQ(run_node(r, 5, argv), EXIT_NODE_FAILURE);
}

TEST(Curve, KeysComeFromTheRunnersEnvironment) {
    unsetenv("BLACKLION_CURVE_SERVER_KEY");
    unsetenv("BLACKLION_CURVE_KEY");
    EXPECT_FALSE(curve_from_env().has_value());
    const std::string server = "rq:rM>}U?@Lns47E1%kR.o@n%FcmmsL/@{H8]yf7";
    setenv("BLACKLION_CURVE_SERVER_KEY", server.c_str(), 1);
    EXPECT_THROW(curve_from_env(), std::invalid_argument);  // one without the other
    const std::string path = ::testing::TempDir() + "node.key_secret";
    {
        std::FILE* f = std::fopen(path.c_str(), "w");
        ASSERT_NE(f, nullptr);
        std::fputs(
            "#   ZeroMQ CURVE **Secret** Certificate\n\nmetadata\ncurve\n"
            "    public-key = \"Yne@$w-vo<fVvi]a<NY6T1ed:M$fCG*[IaLV{hID\"\n"
            "    secret-key = \"D:)Q[IlAW!ahhC2ac:9*A}h:p?([4%wOTJ%JR%cs\"\n",
            f);
        std::fclose(f);
    }
    setenv("BLACKLION_CURVE_KEY", path.c_str(), 1);
    auto c = curve_from_env();
    ASSERT_TRUE(c.has_value());
    EXPECT_EQ(c->server_public, server);
    EXPECT_EQ(c->public_key, "Yne@$w-vo<fVvi]a<NY6T1ed:M$fCG*[IaLV{hID");
    EXPECT_EQ(c->secret_key, "D:)Q[IlAW!ahhC2ac:9*A}h:p?([4%wOTJ%JR%cs");
    const std::string inline_pair =
        "Yne@$w-vo<fVvi]a<NY6T1ed:M$fCG*[IaLV{hID,D:)Q[IlAW!ahhC2ac:9*A}h:p?([4%wOTJ%JR%cs";
    setenv("BLACKLION_CURVE_KEY", inline_pair.c_str(), 1);  // as sent over SSH
    auto d = curve_from_env();
    ASSERT_TRUE(d.has_value());
    EXPECT_EQ(d->public_key, c->public_key);
    EXPECT_EQ(d->secret_key, c->secret_key);
    unsetenv("BLACKLION_CURVE_SERVER_KEY");
    unsetenv("BLACKLION_CURVE_KEY");
}

// --- the debugger's variables (docs/debugging.md) ----------------------------------------

namespace {
class Vars : public Router {
  public:
    double x = 1.5;
    long long n = 3;
    bool on = true;
    std::string label = "a";
    std::uint32_t ro = 7;
    std::map<std::string, Variable> variables() override {
        return {{"x", Variable::of(x)},
                {"n", Variable::of(n)},
                {"on", Variable::of(on)},
                {"label", Variable::of(label)},
                {"ro", Variable::of(ro, false)}};
    }
};
}  // namespace

TEST(RouterVariables, PeekPokeAndListByType) {
    Vars r;
    EXPECT_EQ(r.peek("x"), (std::pair<std::string, std::string>{"float64", "1.5"}));
    EXPECT_EQ(r.poke("x", "0.1").second, "0.1");  // shortest text that reads back exactly
    EXPECT_EQ(r.x, 0.1);
    EXPECT_EQ(r.poke("n", "0x10").second, "16");
    EXPECT_EQ(r.poke("on", "off").second, "false");
    EXPECT_FALSE(r.on);
    EXPECT_EQ(r.poke("label", "b c").second, "b c");
    auto list = r.list_variables();
    ASSERT_EQ(list.size(), 5u);
    EXPECT_EQ(list[0].name, "label");  // sorted
    EXPECT_EQ(list[4].name, "x");
    EXPECT_EQ(list[3].type, "uint64");
    EXPECT_FALSE(list[3].writable);
}

TEST(RouterVariables, ClearErrors) {
    Vars r;
    auto what = [&](auto f) {
        try {
            f();
        } catch (const VariableError& e) {
            return std::string(e.what());
        }
        return std::string("no error");
    };
    EXPECT_EQ(what([&] { r.poke("n", "1.5"); }),
              "bad value type: variable 'n' is int64, '1.5' is not a int64");
    EXPECT_EQ(what([&] { r.poke("on", "maybe"); }),
              "bad value type: variable 'on' is bool, 'maybe' is not a bool");
    EXPECT_EQ(what([&] { r.poke("ro", "1"); }), "variable 'ro' is read-only");
    EXPECT_EQ(what([&] { r.peek("y"); }), "no variable 'y' (variables: label, n, on, ro, x)");
    EXPECT_EQ(what([&] { Router().peek("y"); }), "no variable 'y' (variables: none)");
    EXPECT_THROW(parse_uint("-1"), BadValue);
    EXPECT_THROW(parse_double(""), BadValue);
    EXPECT_EQ(parse_int(" -12 "), -12);
}
