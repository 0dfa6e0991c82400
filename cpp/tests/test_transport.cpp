// The unix transport's control link (framing, connect, the end of the link) and the adaptive
// Spinner of src/blacklion/transports/unix.py, on real Unix sockets; and a Delegate over the
// link against a test-double controller that hangs up, or whose Router fails at initialize, or
// that refuses the node's token, or checks how its data sockets log in (PLAIN with the token).
#include <arpa/inet.h>
#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdlib>
#include <mutex>
#include <netinet/in.h>
#include <string>
#include <sys/socket.h>
#include <sys/un.h>
#include <thread>
#include <unistd.h>
#include <vector>

#include <gtest/gtest.h>
#include <zmq.hpp>
#include <zmq_addon.hpp>

#include <blacklion/delegate.hpp>

#include "../src/detail.hpp"
#include "blacklion/v1/control.pb.h"

using blacklion::detail::ConnectFailed;
using blacklion::detail::LinkClosed;
using blacklion::detail::Spinner;
using blacklion::detail::UnixLink;
using namespace std::chrono;

namespace {

// A listening Unix socket in a fresh directory: the controller's end.
struct Server {
    Server() {
        char tmpl[] = "/tmp/blacklion-test-XXXXXX";
        dir = mkdtemp(tmpl);
        path = dir + "/control.sock";
        fd = socket(AF_UNIX, SOCK_STREAM, 0);
    }
    ~Server() {
        if (peer >= 0) close(peer);
        close(fd);
        unlink(path.c_str());
        rmdir(dir.c_str());
    }
    void bind_only() {
        sockaddr_un sa{};
        sa.sun_family = AF_UNIX;
        path.copy(sa.sun_path, path.size());
        ASSERT_EQ(bind(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa), 0);
    }
    void listen_now() { ASSERT_EQ(listen(fd, 4), 0); }
    void accept_one() { peer = accept(fd, nullptr, nullptr); }
    void write_raw(const std::string& b) {
        ASSERT_EQ(write(peer, b.data(), b.size()), static_cast<ssize_t>(b.size()));
    }
    std::string read_raw(std::size_t n) {
        std::string b(n, '\0');
        EXPECT_EQ(recv(peer, b.data(), n, MSG_WAITALL), static_cast<ssize_t>(n));
        return b;
    }
    std::string address() const { return "unix://" + path; }
    std::string dir, path;
    int fd = -1, peer = -1;
};

std::string frame(const std::string& body) {
    const auto n = static_cast<std::uint32_t>(body.size());
    std::string h{static_cast<char>(n >> 24), static_cast<char>(n >> 16), static_cast<char>(n >> 8),
                  static_cast<char>(n)};
    return h + body;
}

}  // namespace

TEST(UnixLink, SendsBigEndianLengthThenTheFrame) {
    Server s;
    s.bind_only();
    s.listen_now();
    UnixLink link(s.address(), milliseconds(1000));
    s.accept_one();
    std::string big(70000, 'x');
    big[0] = 'a';
    link.send("hello");
    link.send("");
    link.send(big);
    EXPECT_EQ(s.read_raw(9), std::string("\0\0\0\5hello", 9));
    EXPECT_EQ(s.read_raw(4), std::string("\0\0\0\0", 4));
    EXPECT_EQ(s.read_raw(4), std::string("\0\1\x11\x70", 4));  // 70000
    EXPECT_EQ(s.read_raw(big.size()), big);
}

TEST(UnixLink, ReadsOneFrameAtATimeAndLeavesTheRestQueued) {
    Server s;
    s.bind_only();
    s.listen_now();
    UnixLink link(s.address(), milliseconds(1000));
    s.accept_one();
    EXPECT_FALSE(link.readable());
    s.write_raw(frame("one") + frame("") + frame("three"));  // one write, three frames
    ASSERT_TRUE(link.readable());
    EXPECT_EQ(link.recv(), "one");
    ASSERT_TRUE(link.readable());  // what recv did not take is still in the kernel
    EXPECT_EQ(link.recv(), "");
    ASSERT_TRUE(link.readable());
    EXPECT_EQ(link.recv(), "three");
    EXPECT_FALSE(link.readable());
    // a frame written in pieces (header split) is read whole
    std::string f = frame(std::string(1000, 'z'));
    std::thread writer([&] {
        s.write_raw(f.substr(0, 2));
        s.write_raw(f.substr(2, 500));
        s.write_raw(f.substr(502));
    });
    EXPECT_EQ(link.recv(), std::string(1000, 'z'));
    writer.join();
}

TEST(UnixLink, TheEndOfTheLinkIsReadableAndThenLinkClosed) {
    Server s;
    s.bind_only();
    s.listen_now();
    UnixLink link(s.address(), milliseconds(1000));
    s.accept_one();
    s.write_raw(frame("last") + std::string("\0\0", 2));  // a frame, then half a header
    close(s.peer);
    s.peer = -1;
    EXPECT_EQ(link.recv(), "last");
    ASSERT_TRUE(link.readable());  // the end is news: recv must be called
    try {
        link.recv();
        FAIL() << "no LinkClosed";
    } catch (const LinkClosed& e) {
        EXPECT_NE(std::string(e.what()).find(s.address() + " closed the link"), std::string::npos)
            << e.what();
    }
    EXPECT_THROW(link.send("x"), LinkClosed);  // and writing to it, without SIGPIPE
}

TEST(UnixLink, ConnectRetriesWhileRefusedAndGivesUpNamingTheAddress) {
    Server s;
    s.bind_only();  // bound, not listening: connect is refused until listen()
    std::atomic<int> pauses{0};
    std::thread listener([&] {
        while (pauses < 2)
            std::this_thread::yield();
        s.listen_now();
    });
    UnixLink link(s.address(), milliseconds(10000), [&] {
        ++pauses;
        std::this_thread::sleep_for(milliseconds(5));
    });
    listener.join();
    EXPECT_GE(pauses.load(), 2);
    try {
        UnixLink none("unix://" + s.dir + "/nobody.sock", milliseconds(50));
        FAIL() << "connected to nothing";
    } catch (const ConnectFailed& e) {
        EXPECT_NE(std::string(e.what()).find("nobody.sock: No such file"), std::string::npos)
            << e.what();
    }
    EXPECT_THROW(UnixLink("unix://" + std::string(200, 'p'), milliseconds(0)), ConnectFailed);
}

// ZMTP over ipc and tcp: the link is a DEALER to libzmq's own ROUTER (the controller's ZMTP
// endpoint is tested against libzmq DEALERs in tests/test_transport_zmtp.py).
TEST(ZmtpLink, TalksToALibzmqRouterOverIpcAndTcpWithShortAndLongFrames) {
    zmq::context_t ctx;
    char tmpl[] = "/tmp/blacklion-test-XXXXXX";
    const std::string dir = mkdtemp(tmpl);
    for (const std::string& ep : {"ipc://" + dir + "/control", std::string("tcp://127.0.0.1:*")}) {
        zmq::socket_t router(ctx, zmq::socket_type::router);
        router.set(zmq::sockopt::linger, 0);
        router.bind(ep);
        const std::string addr = router.get(zmq::sockopt::last_endpoint);
        UnixLink link(addr, milliseconds(5000));
        EXPECT_TRUE(link.zmtp());
        const std::string big(70000, 'b');
        link.send("hello");
        link.send(big);
        std::vector<zmq::message_t> parts;
        ASSERT_TRUE(zmq::recv_multipart(router, std::back_inserter(parts)));
        ASSERT_EQ(parts.size(), 2u);  // [routing id, frame]
        EXPECT_EQ(parts[1].to_string(), "hello");
        parts.clear();
        ASSERT_TRUE(zmq::recv_multipart(router, std::back_inserter(parts)));
        EXPECT_EQ(parts[1].to_string(), big);
        const std::string id = parts[0].to_string();
        for (const std::string& body : {std::string("tick"), big}) {
            router.send(zmq::buffer(id), zmq::send_flags::sndmore);
            router.send(zmq::buffer(body), zmq::send_flags::none);
            EXPECT_EQ(link.recv(), body);
        }
        EXPECT_FALSE(link.readable());
    }
    rmdir(dir.c_str());
}

// A host that drops the SYN (here: a listener whose accept queue is full, on loopback) holds a
// blocking connect for the kernel's minutes; the link gives up at its connect timeout.
TEST(ZmtpLink, AConnectThatHangsGivesUpAtTheTimeout) {
    const int l = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in sa{};
    sa.sin_family = AF_INET;
    sa.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ASSERT_EQ(bind(l, reinterpret_cast<sockaddr*>(&sa), sizeof sa), 0);
    ASSERT_EQ(listen(l, 0), 0);
    socklen_t n = sizeof sa;
    getsockname(l, reinterpret_cast<sockaddr*>(&sa), &n);
    std::vector<int> fill;  // never accepted: the queue fills, then SYNs are dropped
    for (int i = 0; i < 4; ++i) {
        const int c = socket(AF_INET, SOCK_STREAM | SOCK_NONBLOCK, 0);
        (void)connect(c, reinterpret_cast<sockaddr*>(&sa), sizeof sa);
        fill.push_back(c);
    }
    std::this_thread::sleep_for(milliseconds(50));  // the handshakes of the fill complete
    const auto t0 = steady_clock::now();
    try {
        UnixLink link("tcp://127.0.0.1:" + std::to_string(ntohs(sa.sin_port)), milliseconds(300));
        FAIL() << "connected through a full accept queue";
    } catch (const ConnectFailed& e) {
        EXPECT_NE(std::string(e.what()).find("timed out"), std::string::npos) << e.what();
    }
    const auto took = steady_clock::now() - t0;
    EXPECT_GE(took, milliseconds(250));
    EXPECT_LT(took, milliseconds(3000));
    for (int c : fill)
        close(c);
    close(l);
}

TEST(ZmtpLink, APeerThatIsNotZmtpIsAConnectFailureNamingIt) {
    Server s;
    s.bind_only();
    s.listen_now();
    const std::string addr = "ipc://" + s.path;
    std::thread peer([&] {
        s.accept_one();
        s.write_raw(std::string(64, 'x'));  // not a greeting
    });
    try {
        UnixLink link(addr, milliseconds(2000));
        FAIL() << "a link to a non-ZMTP peer";
    } catch (const ConnectFailed& e) {
        EXPECT_NE(std::string(e.what()).find("not a ZMTP 3 peer"), std::string::npos) << e.what();
    }
    peer.join();
}

TEST(Spinner, ZeroNeverSpins) {
    Spinner sp(0);
    int calls = 0;
    EXPECT_FALSE(sp.spin([&] { return ++calls > 0; }));
    EXPECT_EQ(calls, 0);
    sp.blocked();
    EXPECT_EQ(sp.budget(), nanoseconds(0));
}

TEST(Spinner, ReturnsWhenReadyAndGivesUpAfterTheBudget) {
    Spinner sp(1e6);  // a second: ample even if every yield waits for a loaded machine
    EXPECT_EQ(sp.max(), microseconds(1000000));
    int calls = 0;
    EXPECT_TRUE(sp.spin([&] { return ++calls == 3; }));
    EXPECT_EQ(calls, 3);
    Spinner quick(200);
    EXPECT_EQ(quick.max(), microseconds(200));
    const auto t0 = Spinner::Clock::now();
    EXPECT_FALSE(quick.spin([] { return false; }));
    EXPECT_GE(quick.gave_up() - t0, microseconds(200));  // it spun the whole budget
}

TEST(Spinner, BudgetHalvesAfterLongBlocksDownToOneSixtyFourthAndRecovers) {
    Spinner sp(640);
    const auto max = sp.max();
    ASSERT_FALSE(sp.spin([] { return false; }));
    sp.blocked_at(sp.gave_up() + max / 2);  // would have been caught by a little more spinning
    EXPECT_EQ(sp.budget(), max);
    std::vector<nanoseconds> seen;
    for (int i = 0; i < 8; ++i) {
        ASSERT_FALSE(sp.spin([] { return false; }));
        sp.blocked_at(sp.gave_up() + max + microseconds(1));  // came late
        seen.push_back(sp.budget());
    }
    EXPECT_EQ(seen[0], max / 2);
    EXPECT_EQ(seen[1], max / 4);
    EXPECT_EQ(seen[5], max / 64);
    EXPECT_EQ(seen[7], max / 64);  // never below
    ASSERT_FALSE(sp.spin([] { return false; }));
    sp.blocked_at(sp.gave_up() + max);  // within max of giving up: the full budget again
    EXPECT_EQ(sp.budget(), max);
    sp.blocked_at(sp.gave_up() + 3 * max);
    ASSERT_EQ(sp.budget(), max / 2);
    EXPECT_TRUE(sp.spin([] { return true; }));  // a caught wait: the full budget
    EXPECT_EQ(sp.budget(), max);
}

TEST(Spinner, EnvironmentBudget) {
    using blacklion::detail::spin_us_from_env;
    setenv("BLACKLION_SPIN_US", "300", 1);
    EXPECT_EQ(spin_us_from_env(), 300.0);
    setenv("BLACKLION_SPIN_US", "banana", 1);
    EXPECT_EQ(spin_us_from_env(), 0.0);
    setenv("BLACKLION_SPIN_US", "-5", 1);
    EXPECT_EQ(spin_us_from_env(), 0.0);
    unsetenv("BLACKLION_SPIN_US");
    EXPECT_EQ(spin_us_from_env(), 0.0);
}

namespace {
struct Quiet : blacklion::Router {
    void initialize(const blacklion::NodeContext&) override {}
    void finish(const std::string& r) override { reason = r; }
    std::string reason;
};
}  // namespace

TEST(UnixDelegate, RegistersOverTheLinkAndAHangUpIsTheControllerLost) {
    Server s;
    s.bind_only();
    s.listen_now();
    std::string registered;
    std::thread controller([&] {
        s.accept_one();
        unsigned char h[4];
        ASSERT_EQ(recv(s.peer, h, 4, MSG_WAITALL), 4);
        const std::size_t n = (std::size_t{h[0]} << 24) | (h[1] << 16) | (h[2] << 8) | h[3];
        registered = s.read_raw(n);
        close(s.peer);  // the controller goes away
        s.peer = -1;
    });
    Quiet r;
    blacklion::DelegateOptions o;
    o.connect_timeout = milliseconds(20000);
    blacklion::Delegate d(r, "a", s.address(), o);
    EXPECT_EQ(d.run(), blacklion::EXIT_CONTROLLER_LOST);  // at once, not after the 20 s
    controller.join();
    blacklion::v1::Control env;
    ASSERT_TRUE(env.ParseFromString(registered));
    EXPECT_TRUE(env.has_register_()) << env.DebugString();
    EXPECT_EQ(env.register_().name(), "a");
    EXPECT_NE(d.error().find("closed the link"), std::string::npos) << d.error();
    EXPECT_EQ(r.reason.rfind("aborted: ", 0), 0u) << r.reason;
}

TEST(UnixDelegate, NoCurveAndNoControllerAreTheControllerLost) {
    Quiet r;
    blacklion::Curve c{std::string(40, 'a'), std::string(40, 'b'), std::string(40, 'c')};
    blacklion::DelegateOptions o;
    o.curve = c;
    blacklion::Delegate curved(r, "a", "unix:///tmp/nowhere.sock", o);
    EXPECT_EQ(curved.run(), blacklion::EXIT_CONTROLLER_LOST);
    EXPECT_EQ(curved.error(), "a unix:// control link has no CURVE: use tcp or ipc");
    blacklion::DelegateOptions soon;
    soon.connect_timeout = milliseconds(100);
    blacklion::Delegate nobody(r, "a", "unix:///tmp/blacklion-nobody-here.sock", soon);
    EXPECT_EQ(nobody.run(), blacklion::EXIT_CONTROLLER_LOST);
    EXPECT_NE(nobody.error().find("cannot connect to unix:///tmp/blacklion-nobody-here.sock"),
              std::string::npos)
        << nobody.error();
}

namespace {
// Fails in initialize: with a CallbackError (a binding's failure, e.g. the Python engine's),
// or with a plain exception.
struct FailsAtInitialize : blacklion::Router {
    explicit FailsAtInitialize(bool own_report) : own_report(own_report) {}
    void initialize(const blacklion::NodeContext&) override {
        if (own_report) {
            throw blacklion::CallbackError("ValueError: bad config",
                                           "Traceback (most recent call last):\n  File \"x.py\", "
                                           "line 1, in initialize\nValueError: bad config");
        }
        throw std::runtime_error("bad config");
    }
    void finish(const std::string& r) override { reason = r; }
    bool own_report;
    std::string reason;
};

// The controller's half over the unix link: Welcome, Initialize, then the node's next frame.
blacklion::v1::Control run_to_the_answer_of_initialize(blacklion::Router& r, int& exit_code) {
    Server s;
    s.bind_only();
    s.listen_now();
    blacklion::v1::Control answer;
    std::thread controller([&] {
        s.accept_one();
        auto next = [&] {
            unsigned char h[4];
            EXPECT_EQ(recv(s.peer, h, 4, MSG_WAITALL), 4);
            const std::size_t n = (std::size_t{h[0]} << 24) | (h[1] << 16) | (h[2] << 8) | h[3];
            return s.read_raw(n);
        };
        next();  // Register
        blacklion::v1::Welcome w;
        w.set_protocol_version(blacklion::PROTOCOL_VERSION);
        w.set_run_id("r");
        s.write_raw(frame(blacklion::encode_control(w)));
        blacklion::v1::Initialize init;
        init.set_frontend("ipc:///tmp/blacklion-test-nobody-front");
        init.set_backend("ipc:///tmp/blacklion-test-nobody-back");
        init.set_dt_ns(100);
        init.set_ticks(5);
        s.write_raw(frame(blacklion::encode_control(init)));
        EXPECT_TRUE(answer.ParseFromString(next()));
    });
    blacklion::DelegateOptions o;
    o.connect_timeout = milliseconds(20000);
    o.exit_grace = milliseconds(0);
    blacklion::Delegate d(r, "a", s.address(), o);
    exit_code = d.run();
    controller.join();
    return answer;
}
}  // namespace

TEST(UnixDelegate, ACallbackErrorSendsItsReportAndFinishesWithItsSummary) {
    FailsAtInitialize r(true);
    int code = -1;
    auto answer = run_to_the_answer_of_initialize(r, code);
    EXPECT_EQ(code, blacklion::EXIT_NODE_FAILURE);
    ASSERT_TRUE(answer.has_error()) << answer.DebugString();
    EXPECT_EQ(answer.error().code(), blacklion::v1::ERROR_CODE_NODE_FAILURE);
    EXPECT_EQ(answer.error().message(),
              "Traceback (most recent call last):\n  File \"x.py\", line 1, in initialize\n"
              "ValueError: bad config");
    EXPECT_EQ(r.reason, "aborted: ValueError: bad config");
}

TEST(UnixDelegate, AnyOtherExceptionSendsItsTypeAndTheCallback) {
    FailsAtInitialize r(false);
    int code = -1;
    auto answer = run_to_the_answer_of_initialize(r, code);
    EXPECT_EQ(code, blacklion::EXIT_NODE_FAILURE);
    ASSERT_TRUE(answer.has_error()) << answer.DebugString();
    EXPECT_EQ(answer.error().message(), "std::runtime_error: bad config\n  in Router::initialize");
    EXPECT_EQ(r.reason, "aborted: std::runtime_error: bad config");
}

// --- tokens (docs/security.md): Register.token, PLAIN on the data sockets ------------------

namespace {
// One length-prefixed frame from the controller's end of the unix link.
std::string next_frame(Server& s) {
    unsigned char h[4];
    EXPECT_EQ(recv(s.peer, h, 4, MSG_WAITALL), 4);
    const std::size_t n = (std::size_t{h[0]} << 24) | (h[1] << 16) | (h[2] << 8) | h[3];
    return s.read_raw(n);
}

blacklion::v1::Control parsed(const std::string& frame) {
    blacklion::v1::Control c;
    EXPECT_TRUE(c.ParseFromString(frame));
    return c;
}

blacklion::v1::Error error_of(blacklion::v1::ErrorCode code, const std::string& text) {
    blacklion::v1::Error e;
    e.set_code(code);
    e.set_message(text);
    e.set_protocol_version(blacklion::PROTOCOL_VERSION);
    return e;
}

// The controller's ZAP handler (inproc://zeromq.zap.01 of its context): admits every
// connection and keeps what each asked with.
struct Zap {
    struct Request {
        std::string mechanism, username, password;
    };
    explicit Zap(zmq::context_t& ctx) : rep(ctx, zmq::socket_type::rep) {
        rep.bind("inproc://zeromq.zap.01");
        thread = std::thread([this] { serve(); });
    }
    ~Zap() {
        stop = true;
        thread.join();
    }
    void serve() {
        while (!stop) {
            zmq::pollitem_t it{rep.handle(), 0, ZMQ_POLLIN, 0};
            zmq::poll(&it, 1, milliseconds(10));
            if (!(it.revents & ZMQ_POLLIN)) continue;
            std::vector<zmq::message_t> q;  // version, id, domain, address, identity, mechanism..
            (void)zmq::recv_multipart(rep, std::back_inserter(q));
            Request r{q.at(5).to_string(), q.size() > 6 ? q[6].to_string() : "",
                      q.size() > 7 ? q[7].to_string() : ""};
            std::array<zmq::const_buffer, 6> reply{
                zmq::str_buffer("1.0"),  zmq::buffer(q.at(1).data(), q.at(1).size()),
                zmq::str_buffer("200"),  zmq::str_buffer("OK"),
                zmq::buffer(r.username), zmq::const_buffer()};
            zmq::send_multipart(rep, reply);
            std::lock_guard<std::mutex> lk(mu);
            requests.push_back(std::move(r));
            cv.notify_all();
        }
    }
    // The first `n` requests, waiting for them up to 10 s.
    std::vector<Request> wait_for(std::size_t n) {
        std::unique_lock<std::mutex> lk(mu);
        cv.wait_for(lk, seconds(10), [&] { return requests.size() >= n; });
        return requests;
    }
    zmq::socket_t rep;
    std::atomic<bool> stop{false};
    std::mutex mu;
    std::condition_variable cv;
    std::vector<Request> requests;
    std::thread thread;
};

struct DataLogins {
    blacklion::v1::Register registered;
    std::vector<Zap::Request> zap;  // the PUB's and the SUB's, in either order
    int exit_code = -1;
    std::string finished;  // the reason router.finish got
};

// Node "a" with `token` to InitializeDone against a controller whose frontend (SUB) and backend
// (PUB) ask a ZAP handler, as the Python controller's do (PLAIN server if `plain`); then the
// controller sends `last` (Finish or an Error).
DataLogins data_logins(const std::string& token, bool plain, const blacklion::v1::Control& last) {
    DataLogins out;
    Server s;
    s.bind_only();
    s.listen_now();
    zmq::context_t ctx;
    Zap zap(ctx);
    zmq::socket_t frontend(ctx, zmq::socket_type::sub), backend(ctx, zmq::socket_type::pub);
    for (auto* sock : {&frontend, &backend}) {
        sock->set(zmq::sockopt::linger, 0);
        sock->set(zmq::sockopt::zap_domain, "blacklion");
        if (plain) sock->set(zmq::sockopt::plain_server, 1);
        sock->bind("tcp://127.0.0.1:*");
    }
    std::thread controller([&] {
        s.accept_one();
        out.registered = parsed(next_frame(s)).register_();
        blacklion::v1::Welcome w;
        w.set_protocol_version(blacklion::PROTOCOL_VERSION);
        w.set_run_id("r");
        s.write_raw(frame(blacklion::encode_control(w)));
        blacklion::v1::Initialize init;
        init.set_frontend(frontend.get(zmq::sockopt::last_endpoint));
        init.set_backend(backend.get(zmq::sockopt::last_endpoint));
        init.set_dt_ns(100);
        init.set_ticks(5);
        s.write_raw(frame(blacklion::encode_control(init)));
        EXPECT_TRUE(parsed(next_frame(s)).has_initialize_done());
        out.zap = zap.wait_for(2);  // both data sockets have connected
        std::string body;
        last.SerializeToString(&body);
        s.write_raw(frame(body));
        if (last.has_finish()) {
            EXPECT_TRUE(parsed(next_frame(s)).has_finish_done());
        }
    });
    Quiet r;
    blacklion::DelegateOptions o;
    o.connect_timeout = milliseconds(20000);
    o.exit_grace = milliseconds(0);
    o.token = token;
    blacklion::Delegate d(r, "a", s.address(), o);
    out.exit_code = d.run();
    controller.join();
    out.finished = r.reason;
    return out;
}
}  // namespace

TEST(UnixDelegate, RegisterCarriesTheTokenAndUnauthorizedEndsTheNodeWithExit2) {
    Server s;
    s.bind_only();
    s.listen_now();
    blacklion::v1::Register registered;
    std::thread controller([&] {
        s.accept_one();
        registered = parsed(next_frame(s)).register_();
        s.write_raw(frame(blacklion::encode_control(
            error_of(blacklion::v1::ERROR_CODE_UNAUTHORIZED, "node 'a': wrong token"))));
    });
    Quiet r;
    blacklion::DelegateOptions o;
    o.connect_timeout = milliseconds(20000);
    o.exit_grace = milliseconds(0);
    o.token = "s3cret-t0ken";
    blacklion::Delegate d(r, "a", s.address(), o);
    EXPECT_EQ(d.run(), blacklion::EXIT_PROTOCOL);
    controller.join();
    EXPECT_EQ(registered.name(), "a");
    EXPECT_EQ(registered.token(), "s3cret-t0ken");
    EXPECT_EQ(d.error(), "node 'a': wrong token");
    EXPECT_EQ(r.reason, "aborted: node 'a': wrong token");
}

TEST(UnixDelegate, WithATokenThePubAndSubLogInWithPlainAsTheNodeWithoutCurve) {
    blacklion::v1::Control finish;
    finish.mutable_finish()->set_reason("completed");
    auto got = data_logins("s3cret-t0ken", true, finish);
    EXPECT_EQ(got.exit_code, blacklion::EXIT_OK);
    EXPECT_EQ(got.registered.token(), "s3cret-t0ken");
    ASSERT_EQ(got.zap.size(), 2u);
    for (const auto& z : got.zap) {
        EXPECT_EQ(z.mechanism, "PLAIN");
        EXPECT_EQ(z.username, "a");
        EXPECT_EQ(z.password, "s3cret-t0ken");
    }
    EXPECT_EQ(got.finished, "completed");
}

TEST(UnixDelegate, WithoutATokenTheDataSocketsStayNullAndAnyErrorEndsTheNode) {
    blacklion::v1::Control bad;
    *bad.mutable_error() = error_of(blacklion::v1::ERROR_CODE_BAD_MESSAGE, "unexpected tock");
    auto got = data_logins("", false, bad);
    EXPECT_EQ(got.exit_code, blacklion::EXIT_PROTOCOL);  // not an abort: exit 2
    EXPECT_EQ(got.registered.token(), "");
    ASSERT_EQ(got.zap.size(), 2u);
    for (const auto& z : got.zap)
        EXPECT_EQ(z.mechanism, "NULL");
    EXPECT_EQ(got.finished, "aborted: unexpected tock");
}
