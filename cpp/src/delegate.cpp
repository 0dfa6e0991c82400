#include <algorithm>
#include <atomic>
#include <cerrno>
#include <condition_variable>
#include <cstdlib>
#include <cstring>
#include <fcntl.h>
#include <fstream>
#include <functional>
#include <mutex>
#include <poll.h>
#include <random>
#include <signal.h>
#include <sstream>
#include <thread>
#include <unistd.h>

#include <zmq.hpp>
#include <zmq_addon.hpp>

#include <blacklion/delegate.hpp>

#include "detail.hpp"

namespace blacklion {

namespace {

using Clock = std::chrono::steady_clock;
using std::chrono::milliseconds;

#if defined(__clang__)
const char* LANGUAGE = "c++17 (clang " __clang_version__ ")";
#elif defined(__GNUC__)
const char* LANGUAGE = "c++17 (g++ " __VERSION__ ")";
#else
const char* LANGUAGE = "c++17";
#endif

// The controller said nothing for longer than the idle timeout.
struct ControllerLost : std::runtime_error {
    using std::runtime_error::runtime_error;
};

// SIGTERM arrived (handle_sigterm).
struct Terminated : std::runtime_error {
    Terminated() : std::runtime_error("terminated") {}
};

// The node's own code failed.
struct RouterFailure : std::runtime_error {
    RouterFailure(const std::string& where, const std::string& text, std::string summary = "",
                  std::string report = "")
        : std::runtime_error(text),
          where(where),
          summary(summary.empty() ? text : std::move(summary)),
          report(std::move(report)) {}
    std::string where;
    std::string summary;  // for finish("aborted: ...")
    std::string report;   // CallbackError::report(), else ""
};

std::string seconds(milliseconds ms) {
    std::ostringstream s;
    s << static_cast<double>(ms.count()) / 1000.0;
    return s.str();
}

// Batched ticks unless BLACKLION_BATCHED=0 (as the Python Delegate; benchmarks compare both).
bool env_batched() {
    const char* v = std::getenv("BLACKLION_BATCHED");
    return !(v && std::string(v) == "0");
}

double env_ms(const char* var) {
    const char* v = std::getenv(var);
    if (!v || !*v) return 0.0;
    try {
        return std::stod(v);
    } catch (const std::exception&) {
        return 0.0;
    }
}

std::string host_name() {
    char buf[256] = {0};
    if (gethostname(buf, sizeof buf - 1) != 0) return "";
    return buf;
}

long poll_ms(Clock::duration left) {
    return std::max<long>(0, std::chrono::duration_cast<milliseconds>(left).count()) + 1;
}

// SIGTERM: a flag plus a self-pipe whose read end every Delegate polls beside its sockets, so
// the signal wakes whichever thread waits, whichever thread the kernel delivers it to.
std::atomic<bool> g_terminated{false};
int g_term_pipe[2] = {-1, -1};

extern "C" void on_sigterm(int) {
    g_terminated = true;
    if (g_term_pipe[1] >= 0) {
        char c = 1;
        ssize_t ignored = write(g_term_pipe[1], &c, 1);
        (void)ignored;
    }
}

// Between connect tries of the unix link: wait up to `ms`, at once if SIGTERM comes.
void pause_or_terminate(int ms) {
    if (g_term_pipe[0] >= 0) {
        pollfd p{g_term_pipe[0], POLLIN, 0};
        (void)::poll(&p, 1, ms);
    } else {
        std::this_thread::sleep_for(milliseconds(ms));
    }
    if (g_terminated) throw Terminated();
}

std::string read_text(const std::string& path) {
    std::ifstream f(path);
    if (!f) throw std::invalid_argument(path + ": cannot read a key file");
    return std::string(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
}

// `name = "value"` from a ZeroMQ certificate file ("" if absent).
std::string cert_value(const std::string& text, const std::string& name) {
    std::istringstream in(text);
    for (std::string line; std::getline(in, line);) {
        auto at = line.find(name);
        if (at == std::string::npos || line.find_first_not_of(" \t") != at) continue;
        auto q1 = line.find('"', at + name.size());
        auto q2 = q1 == std::string::npos ? q1 : line.find('"', q1 + 1);
        if (q2 != std::string::npos) return line.substr(q1 + 1, q2 - q1 - 1);
    }
    return "";
}

bool file_exists(const std::string& p) {
    return std::ifstream(p).good();
}

void apply_curve(zmq::socket_t& s, const Curve& c) {
    s.set(zmq::sockopt::curve_serverkey, c.server_public);
    s.set(zmq::sockopt::curve_publickey, c.public_key);
    s.set(zmq::sockopt::curve_secretkey, c.secret_key);
}

// Python's str.isspace() for ASCII (what read_token strips and refuses inside a token).
bool is_space(char c) {
    return c == ' ' || (c >= '\t' && c <= '\r') || (c >= '\x1c' && c <= '\x1f');
}

bool is_abort(v1::ErrorCode c) {
    return c == v1::ERROR_CODE_RUN_ABORTED || c == v1::ERROR_CODE_TIMEOUT ||
           c == v1::ERROR_CODE_CONFLICT;
}

}  // namespace

struct Delegate::Impl {
    Impl(Router& r, std::string n, std::string c, DelegateOptions o)
        : router(r),
          kind(o.kind.value_or(r.kind())),
          name(std::move(n)),
          controller(std::move(c)),
          core(name, kind, o.language.value_or(LANGUAGE), host_name(),
               static_cast<std::uint32_t>(getpid()), true, env_batched(), o.token),
          curve(std::move(o.curve)),
          token(std::move(o.token)),
          connect_timeout(o.connect_timeout),
          exit_grace(o.exit_grace),
          idle_timeout(o.connect_timeout),
          early_publish(kind == NodeKind::Sync),
          spinner(o.spin_us.value_or(detail::spin_us_from_env())),
          delay_ms(env_ms("BLACKLION_INJECT_DELAY_MS")),
          sub_delay_ms(env_ms("BLACKLION_INJECT_SUBSCRIBE_DELAY_MS")),
          rng(std::random_device{}()) {}

    Router& router;
    NodeKind kind;
    std::string name, controller;
    NodeCore core;
    std::optional<Curve> curve;
    std::string token;  // "" = none; without CURVE the PLAIN password of the PUB and SUB
    milliseconds connect_timeout, exit_grace, idle_timeout;
    milliseconds hb_interval{0}, hb_timeout{0};  // from Welcome; 0 = no heartbeats
    Clock::time_point last_sent = Clock::now(), last_heard = Clock::now();
    bool early_publish;
    detail::Spinner spinner;        // poll without blocking this long before sleeping in zmq::poll
    double delay_ms, sub_delay_ms;  // test hooks (docs/protocol.md, "Testing hooks")
    std::mt19937_64 rng;

    zmq::context_t ctx{1};
    std::optional<zmq::socket_t> dealer, pub, sub;
    std::optional<detail::UnixLink> link;  // the control link instead of `dealer` (unix://)
    std::uint64_t ticks = 0;
    TypeMap matched;  // name -> type this node publishes
    bool finish_called = false;
    std::optional<int> exit_code;
    std::string error;

    std::thread thread;
    std::mutex mu;
    std::condition_variable cv;
    bool initialized = false, ended = false;

    // --- helpers ---------------------------------------------------------------------------

    void log(const char* level, const std::string& text) {
        detail::log(level, "node " + name + ": " + text);
    }

    template <class F>
    auto call(const char* where, F&& f) -> decltype(f()) {
        try {
            return f();
        } catch (const CallbackError& e) {
            throw RouterFailure(where, e.report(), e.what(), e.report());
        } catch (const std::exception& e) {
            throw RouterFailure(where, detail::describe(e));
        } catch (...) {
            throw RouterFailure(where, "unknown exception");
        }
    }

    void send(const Bytes& data) {
        if (link) {
            try {
                link->send(data);
            } catch (const detail::LinkClosed& e) {
                throw ControllerLost(e.what());
            }
        } else if (dealer) {
            dealer->send(zmq::buffer(data), zmq::send_flags::none);
        } else {
            throw std::logic_error("no control link");
        }
        last_sent = Clock::now();
    }

    void try_send_error(v1::ErrorCode code, const std::string& text) {
        try {
            send(core.error(code, text));
        } catch (...) {  // best effort while failing
        }
    }

    void finish_router(const std::string& reason) {
        if (finish_called) return;
        finish_called = true;
        try {
            router.finish(reason);
        } catch (const std::exception& e) {
            log("ERROR", "router.finish failed: " + detail::describe(e));
        } catch (...) {
            log("ERROR", "router.finish failed");
        }
    }

    static Bytes to_bytes(const zmq::message_t& m) { return Bytes(m.data<char>(), m.size()); }

    // One control frame. The end of the unix link is the controller lost.
    Bytes recv_raw() {
        if (link) {
            try {
                return link->recv();
            } catch (const detail::LinkClosed& e) {
                throw ControllerLost(e.what());
            }
        }
        zmq::message_t m;
        (void)dealer->recv(m, zmq::recv_flags::none);
        return to_bytes(m);
    }

    // A control frame is waiting (never blocks).
    bool queued() { return link ? link->readable() : readable(*dealer); }

    // The plain Unix socket (unix://) of transports/unix.py; over tcp and ipc ZMTP on the
    // socket itself (detail::UnixLink), or, with CURVE or BLACKLION_ZMTP=0, libzmq's DEALER.
    void connect_control() {
        const bool unix = detail::is_unix_address(controller);
        if (unix || (!curve && detail::zmtp_enabled())) {  // on the socket itself, no I/O thread
            if (unix && curve)
                throw ControllerLost("a unix:// control link has no CURVE: use tcp or ipc");
            try {
                link.emplace(controller, connect_timeout, [] { pause_or_terminate(20); });
            } catch (const detail::ConnectFailed& e) {
                throw ControllerLost(e.what());
            }
            return;
        }
        dealer.emplace(ctx, zmq::socket_type::dealer);  // CURVE is libzmq's
        dealer->set(zmq::sockopt::linger, 2000);
        if (curve) apply_curve(*dealer, *curve);
        dealer->connect(controller);
    }

    struct Ready {
        bool dealer = false, sub = false;  // dealer: the control link, whichever it is
    };

    // Wait for the control link (and the SUB if `with_sub`) at most `timeout`; SIGTERM ends
    // the wait. `spin`: first poll without blocking for up to the spinner's budget.
    Ready wait(bool with_sub, Clock::duration timeout, bool spin = false) {
        Ready got;
        if (spin && spinner.spin([&] {
                return (got.dealer = queued()) || (got.sub = with_sub && readable(*sub));
            })) {
            if (g_terminated) throw Terminated();
            return got;
        }
        zmq::pollitem_t items[3];
        int n = 0;
        if (link) {
            items[n++] = {nullptr, link->fd(), ZMQ_POLLIN, 0};
        } else {
            items[n++] = {dealer->handle(), 0, ZMQ_POLLIN, 0};
        }
        if (with_sub) items[n++] = {sub->handle(), 0, ZMQ_POLLIN, 0};
        if (g_term_pipe[0] >= 0) items[n++] = {nullptr, g_term_pipe[0], ZMQ_POLLIN, 0};
        try {
            zmq::poll(items, static_cast<size_t>(n), milliseconds(poll_ms(timeout)));
        } catch (const zmq::error_t& e) {
            if (e.num() != EINTR) throw;
            for (auto& it : items)
                it.revents = 0;
        }
        if (spin) spinner.blocked();
        if (g_terminated) throw Terminated();
        // a hung-up Unix socket may poll as an error: recv() then tells the end of the link
        const short control_ready = link ? (ZMQ_POLLIN | ZMQ_POLLERR) : ZMQ_POLLIN;
        return {(items[0].revents & control_ready) != 0,
                with_sub && (items[1].revents & ZMQ_POLLIN) != 0};
    }

    // Decode one control frame; nullopt for a heartbeat. Throws on Error.
    std::optional<Event> control(const Bytes& data) {
        last_heard = Clock::now();
        Event ev = core.receive_control(data);
        if (std::holds_alternative<Heartbeat>(ev)) return std::nullopt;
        return ev;
    }

    // While waiting: send a heartbeat when due; give up a controller gone silent.
    void keepalive() {
        if (hb_interval.count() == 0) return;
        const auto now = Clock::now();
        if (now - last_heard > hb_timeout && !queued()) {  // queued: not silent
            auto silent = std::chrono::duration_cast<milliseconds>(now - last_heard);
            throw ControllerLost("controller at " + controller + " silent for " + seconds(silent) +
                                 " s (no heartbeat); giving up");
        }
        if (now - last_sent >= hb_interval) send(core.heartbeat());
    }

    Clock::duration heartbeat_slice(Clock::duration left) const {
        return hb_interval.count() ? std::min<Clock::duration>(left, hb_interval) : left;
    }

    // The next control event (heartbeats absorbed), waiting at most `timeout`.
    Event next_event(milliseconds timeout) {
        auto deadline = Clock::now() + timeout;
        while (true) {
            auto left = deadline - Clock::now();
            if (left.count() <= 0) {
                throw ControllerLost("controller at " + controller + " silent for " +
                                     seconds(timeout) + " s; giving up");
            }
            if (wait(false, heartbeat_slice(left), true).dealer) {
                if (auto ev = control(recv_raw())) return *ev;
                // a heartbeat: the controller is alive (e.g. halted); wait on
                if (hb_interval.count()) deadline = Clock::now() + timeout;
            }
            keepalive();
        }
    }

    bool readable(zmq::socket_t& s) { return s.get(zmq::sockopt::events) & ZMQ_POLLIN; }

    std::optional<Frames> recv_data() {
        std::vector<zmq::message_t> parts;
        if (!zmq::recv_multipart(*sub, std::back_inserter(parts), zmq::recv_flags::dontwait)) {
            return std::nullopt;
        }
        Frames f;
        f.reserve(parts.size());
        for (auto& p : parts)
            f.push_back(to_bytes(p));
        return f;
    }

    void send_frames(const Frames& frames) {
        for (std::size_t i = 0; i < frames.size(); ++i) {
            pub->send(zmq::buffer(frames[i]),
                      i + 1 < frames.size() ? zmq::send_flags::sndmore : zmq::send_flags::none);
        }
    }

    void jitter() {
        if (delay_ms <= 0) return;
        std::uniform_real_distribution<double> d(0.0, delay_ms);
        std::this_thread::sleep_for(std::chrono::duration<double, std::milli>(d(rng)));
    }

    void set_initialized() {
        std::lock_guard<std::mutex> lk(mu);
        initialized = true;
        cv.notify_all();
    }

    // --- the run ---------------------------------------------------------------------------

    int run() {
        try {
            connect_control();
            exit_code = loop();
            linger_after_finish();
        } catch (const NodeProtocolError& e) {
            error = e.what();
            if (e.from_controller && is_abort(e.code)) {
                log("ERROR", std::string("run aborted by the controller: ") + e.what());
                exit_code = EXIT_ABORTED;
            } else if (e.from_controller) {  // refused (version, name, token, ...): no answer
                log("ERROR", std::string("refused by the controller: ") + e.what());
                exit_code = EXIT_PROTOCOL;
            } else {  // we found the fault: tell the controller
                log("ERROR", e.what());
                try_send_error(e.code, e.what());
                exit_code = EXIT_PROTOCOL;
            }
            finish_router(std::string("aborted: ") + e.what());
        } catch (const ControllerLost& e) {
            error = e.what();
            no_linger();
            log("ERROR", e.what());
            exit_code = EXIT_CONTROLLER_LOST;
            finish_router(std::string("aborted: ") + e.what());
        } catch (const Terminated&) {  // SIGTERM (e.g. the runner died): tell the router, go
            error = "terminated";
            no_linger();
            log("ERROR", "terminated by SIGTERM");
            exit_code = EXIT_TERMINATED;
            finish_router("aborted: terminated");
        } catch (const RouterFailure& e) {
            error = e.what();
            std::string text =
                !e.report.empty() ? e.report : std::string(e.what()) + "\n  in Router::" + e.where;
            log("ERROR", "router failed:\n" + text);
            try_send_error(v1::ERROR_CODE_NODE_FAILURE, text);
            exit_code = EXIT_NODE_FAILURE;
            finish_router("aborted: " + e.summary);
        } catch (const std::exception& e) {  // our own bug or a socket error: still a failure
            error = detail::describe(e);
            log("ERROR", "delegate failed: " + error);
            try_send_error(v1::ERROR_CODE_NODE_FAILURE, "delegate failed: " + error);
            exit_code = EXIT_NODE_FAILURE;
            finish_router("aborted: " + error);
        }
        sub.reset();
        pub.reset();
        dealer.reset();
        link.reset();
        // End the context now: that sends what is still queued (the last Error, FinishDone)
        // within the sockets' linger, before the process may exit without destructors (a
        // forked Python node ends with os._exit) and lose it.
        ctx.close();
        {
            std::lock_guard<std::mutex> lk(mu);
            ended = true;
            cv.notify_all();
        }
        return *exit_code;
    }

    // Nobody to say goodbye to once the controller is gone (or we are told to go): close
    // without waiting for unsent frames.
    void no_linger() {
        for (auto* s : {&dealer, &pub}) {
            if (*s) (*s)->set(zmq::sockopt::linger, 0);
        }
    }

    // See DelegateOptions::exit_grace. SIGTERM, or the controller closing the unix link after
    // the run, cuts it short.
    void linger_after_finish() {
        const auto until = Clock::now() + exit_grace;
        try {
            for (auto left = until - Clock::now(); left.count() > 0; left = until - Clock::now()) {
                if (wait(false, left).dealer) recv_raw();  // nothing is expected now
            }
        } catch (const Terminated&) {
        } catch (const ControllerLost&) {
        }
    }

    int loop() {
        send(core.register_node());
        Event ev = next_event(connect_timeout);
        const auto& w = std::get<Welcomed>(ev);  // the table allows only Welcome (or Error)
        std::string run_id = w.run_id;
        hb_interval = milliseconds(w.heartbeat_interval_ms);
        hb_timeout = milliseconds(w.heartbeat_timeout_ms);
        if (w.idle_timeout_ms) {  // other nodes may still be registering: wait that long
            idle_timeout = std::max(idle_timeout, milliseconds(w.idle_timeout_ms));
        }
        while (true) {
            ev = next_event(idle_timeout);
            if (auto* i = std::get_if<InitializeRequested>(&ev)) {
                if (i->idle_timeout_ms) idle_timeout = milliseconds(i->idle_timeout_ms);
                connect_data(i->frontend, i->backend);
                ticks = i->ticks;
                NodeContext ctx{name,     i->config_json, i->dt_ns, i->start_time_ns,
                                i->ticks, i->seed,        run_id,   i->first_tick};
                call("initialize", [&] { router.initialize(ctx); });
                call("initialize", [&] { router.after_initialize(ctx); });
                set_initialized();
                send(core.initialize_done());
            } else if (std::holds_alternative<NamesRequested>(ev)) {
                auto names = call("desired_names", [&] { return router.desired_names(); });
                send(call("desired_names", [&] { return core.desired_names(names); }));
            } else if (auto* m = std::get_if<MatchRequested>(&ev)) {
                match(*m);
            } else if (std::holds_alternative<ReadyCheckRequested>(ev)) {
                ready_check();
                send(core.ready_done());
                if (kind == NodeKind::Listener) return listener_loop();
            } else if (auto* t = std::get_if<TickStarted>(&ev)) {
                tick(*t);
            } else if (auto* in = std::get_if<InspectRequested>(&ev)) {
                inspect(*in);
            } else if (auto* f = std::get_if<FinishRequested>(&ev)) {
                finish_called = true;
                call("finish", [&] { router.finish(f->reason); });
                send(core.finish_done());
                return EXIT_OK;
            }
        }
    }

    // The run is halted: list, peek or poke a Router variable. A bad request (unknown variable,
    // bad value) or a failing getter/setter is answered with its reason; the node goes on.
    void inspect(const InspectRequested& in) {
        try {
            if (in.op == "list") {
                send(core.inspect_reply(in.id, true, "", std::nullopt, router.list_variables()));
            } else if (in.op == "peek" || in.op == "poke") {
                auto tv =
                    in.op == "peek" ? router.peek(in.variable) : router.poke(in.variable, in.value);
                send(core.inspect_reply(
                    in.id, true, "",
                    VariableInfo{in.variable, tv.first, tv.second, in.op == "poke"}));
            } else {
                send(core.inspect_reply(in.id, false, "unknown inspect operation"));
            }
        } catch (const VariableError& e) {
            send(core.inspect_reply(in.id, false, e.what()));
        } catch (const std::exception& e) {
            send(core.inspect_reply(in.id, false, detail::describe(e)));
        }
    }

    void match(const MatchRequested& m) {
        matched = call("match", [&] { return router.match(m.names); });
        std::map<std::string, std::string> provides;
        std::vector<const google::protobuf::Descriptor*> types;
        for (const auto& [n, d] : matched) {
            if (!d) throw RouterFailure("match", "no type for '" + n + "'");
            provides[n] = d->full_name();
            types.push_back(d);
        }
        Bytes fds = types.empty() ? Bytes() : descriptor_set_for(types);
        send(call("match", [&] { return core.match_reply(provides, fds); }));
    }

    // CURVE on every socket; without it, the token as PLAIN password (user: the node's name)
    // on the PUB and SUB (the control link carries it in Register). Python: Delegate._secure.
    void secure_data(zmq::socket_t& s) {
        if (curve) {
            apply_curve(s, *curve);
        } else if (!token.empty()) {
            s.set(zmq::sockopt::plain_username, name);
            s.set(zmq::sockopt::plain_password, token);
        }
    }

    void connect_data(const std::string& frontend, const std::string& backend) {
        pub.emplace(ctx, zmq::socket_type::pub);
        pub->set(zmq::sockopt::sndhwm, 0);  // never drop: loss would break the lock-step
        pub->set(zmq::sockopt::linger, 2000);
        secure_data(*pub);
        pub->connect(frontend);
        sub.emplace(ctx, zmq::socket_type::sub);
        sub->set(zmq::sockopt::rcvhwm, kind == NodeKind::Listener ? 10000 : 0);
        sub->set(zmq::sockopt::linger, 0);
        secure_data(*sub);
        sub->connect(backend);
    }

    // Prove both data paths: our hello reaches the broker, its echo reaches our SUB.
    void ready_check() {
        if (sub_delay_ms > 0) {  // test hook: a slow joiner
            std::this_thread::sleep_for(std::chrono::duration<double, std::milli>(sub_delay_ms));
        }
        const auto topics = core.subscriptions();
        for (const auto& old : core.previous_subscriptions()) {  // after a rematch
            if (std::find(topics.begin(), topics.end(), old) == topics.end()) {
                sub->set(zmq::sockopt::unsubscribe, old);
            }
        }
        for (const auto& topic : topics)
            sub->set(zmq::sockopt::subscribe, topic);
        const auto deadline = Clock::now() + idle_timeout;
        std::uint32_t attempt = 0;
        while (Clock::now() < deadline) {
            send_frames(core.hello(attempt++));
            const auto until = Clock::now() + PROBE_INTERVAL;
            for (auto left = until - Clock::now(); left.count() > 0; left = until - Clock::now()) {
                Ready r = wait(true, left);
                if (r.dealer) control(recv_raw());  // only a heartbeat or an Error can come now
                keepalive();
                if (r.sub) {
                    while (auto f = recv_data()) {
                        if (std::holds_alternative<ReadyConfirmed>(core.receive_data(*f))) return;
                    }
                }
            }
        }
        throw ControllerLost("readiness probe not echoed within " + seconds(idle_timeout) + " s");
    }

    // Python's Delegate._decode check: the type must be the one this node expects the name as.
    void check_type(const Message& m) {
        const google::protobuf::Descriptor* d = nullptr;
        auto w = router.wants.find(m.name);
        if (w != router.wants.end()) {
            d = w->second;
        } else if (auto p = matched.find(m.name); p != matched.end()) {
            d = p->second;
        }
        if (d && d->full_name() != m.type) {
            throw NodeProtocolError(v1::ERROR_CODE_BAD_MESSAGE,
                                    "'" + m.name + "' arrives as '" + m.type +
                                        "', this node expects '" + d->full_name() + "'");
        }
    }

    // One tick's data on the PUB socket, or (send = false) its frames for a batched Tock.
    std::vector<Frames> publish(std::int64_t t_ns, std::uint64_t k, bool send = true) {
        auto out = call("route_out", [&] { return router.route_out(t_ns); });
        for (const auto& p : out) {
            auto it = matched.find(p.name);
            if (it != matched.end() && it->second->full_name() != p.type) {
                throw RouterFailure("route_out", "'" + p.name + "' is a " + p.type +
                                                     ", matched as " + it->second->full_name());
            }
        }
        auto frames = core.publish_tick(out, k);
        if (!send) return frames;
        for (const auto& f : frames)
            send_frames(f);
        return {};
    }

    void tick(const TickStarted& ev) {
        const auto t0 = Clock::now();
        jitter();
        if (core.needs_publish(ev.tick)) publish(ev.sim_time_ns, ev.tick);
        auto msgs = core.tick_data();
        if (!msgs) msgs = wait_tick_data();
        jitter();
        for (const auto& pub_name : core.take_newly_stale()) {
            call("stale", [&] { router.stale(core.stale().at(pub_name), pub_name); });
        }
        for (const auto& m : *msgs) {
            check_type(m);
            call("route_in", [&] { router.route_in(m.name, m); });
        }
        call("step", [&] { router.step(ev.sim_time_ns, ev.dt_ns); });
        std::vector<Frames> early;
        if (early_publish && !ev.hold && !core.publish_names().empty() && ev.tick + 1 < ticks) {
            // the state after this step is what the next Tick would publish: send it now
            // (batched: inside the Tock, one message instead of data + Tock)
            early = publish(ev.sim_time_ns + ev.dt_ns, ev.tick + 1, !core.batched());
        }
        auto step_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - t0);
        send(core.tock(static_cast<std::uint64_t>(step_ns.count()), early));
    }

    std::vector<Message> wait_tick_data() {
        const auto deadline = Clock::now() + idle_timeout;
        while (true) {
            while (readable(*sub)) {  // drain what is queued
                auto f = recv_data();
                if (!f) break;
                core.receive_data(*f);
            }
            if (auto msgs = core.tick_data()) return std::move(*msgs);
            auto left = deadline - Clock::now();
            if (left.count() <= 0) {
                std::string up;
                for (const auto& u : core.upstream())
                    up += (up.empty() ? "" : ", ") + u;
                throw ControllerLost("tick " + std::to_string(core.tick().value_or(0)) +
                                     ": data from [" + up + "] incomplete after " +
                                     seconds(idle_timeout) + " s");
            }
            if (wait(true, heartbeat_slice(left), true).dealer) {
                control(recv_raw());  // only a heartbeat or an Error can come mid-tick
            }
            keepalive();
        }
    }

    // After the readiness check: answer each Tick at once; between control messages, show the
    // newest message of each name. A slow listener skips data and ticks; it never slows the run.
    int listener_loop() {
        std::map<std::string, Message> latest;
        auto last = Clock::now();
        while (true) {
            Ready r = wait(true, hb_interval.count() ? hb_interval : idle_timeout);
            keepalive();
            if (!r.dealer && !r.sub) {
                if (Clock::now() - last > idle_timeout) {
                    throw ControllerLost("controller at " + controller + " silent for " +
                                         seconds(idle_timeout) + " s");
                }
                continue;
            }
            if (r.dealer) {
                last = Clock::now();
                auto got = control(recv_raw());
                if (!got) continue;
                Event& ev = *got;
                if (auto* t = std::get_if<TickStarted>(&ev)) {
                    send(core.tock(0));
                    call("step", [&] { router.step(t->sim_time_ns, t->dt_ns); });
                } else if (auto* m = std::get_if<MatchRequested>(&ev)) {  // a node joined
                    match(*m);
                } else if (std::holds_alternative<ReadyCheckRequested>(ev)) {
                    ready_check();
                    send(core.ready_done());
                } else if (auto* in = std::get_if<InspectRequested>(&ev)) {
                    inspect(*in);
                } else if (auto* f = std::get_if<FinishRequested>(&ev)) {
                    finish_called = true;
                    call("finish", [&] { router.finish(f->reason); });
                    send(core.finish_done());
                    return EXIT_OK;
                }
                continue;
            }
            for (int i = 0; i < 10000; ++i) {
                auto f = recv_data();
                if (!f) break;
                auto r = core.receive_data(*f);
                if (auto* m = std::get_if<Message>(&r)) latest[m->name] = std::move(*m);
            }
            while (!latest.empty()) {  // names in sorted order
                auto it = latest.begin();
                Message m = std::move(it->second);
                latest.erase(it);
                check_type(m);
                call("route_in", [&] { router.route_in(m.name, m); });
                if (queued()) break;  // control first; the rest waits
            }
        }
    }
};

// --- Delegate ----------------------------------------------------------------------------

Delegate::Delegate(Router& router, std::string name, std::string controller,
                   DelegateOptions options)
    : impl_(std::make_unique<Impl>(router, std::move(name), std::move(controller), options)) {}

Delegate::~Delegate() {
    if (impl_ && impl_->thread.joinable()) impl_->thread.join();
}

int Delegate::run() {
    return impl_->run();
}

void Delegate::start() {
    impl_->thread = std::thread([this] { impl_->run(); });
}

int Delegate::join() {
    if (impl_->thread.joinable()) impl_->thread.join();
    return impl_->exit_code.value_or(EXIT_NODE_FAILURE);
}

bool Delegate::wait_initialized() {
    std::unique_lock<std::mutex> lk(impl_->mu);
    impl_->cv.wait(lk, [this] { return impl_->initialized || impl_->ended; });
    return impl_->initialized;
}

NodeKind Delegate::kind() const {
    return impl_->kind;
}
const std::string& Delegate::name() const {
    return impl_->name;
}
Router& Delegate::router() {
    return impl_->router;
}
std::optional<int> Delegate::exit_code() const {
    return impl_->exit_code;
}
const std::string& Delegate::error() const {
    return impl_->error;
}
void Delegate::set_early_publish(bool on) {
    impl_->early_publish = on;
}

// --- CURVE, SIGTERM ----------------------------------------------------------------------

std::optional<Curve> curve_from_env() {
    const char* sk = std::getenv("BLACKLION_CURVE_SERVER_KEY");
    const char* nk = std::getenv("BLACKLION_CURVE_KEY");
    std::string server = sk ? sk : "", key = nk ? nk : "";
    if (server.empty() && key.empty()) return std::nullopt;
    if (server.empty() || key.empty()) {
        throw std::invalid_argument(
            "CURVE needs both the controller's public key and this node's key pair");
    }
    Curve c;
    if (server.size() == 40 && !file_exists(server)) {
        c.server_public = server;
    } else {
        c.server_public = cert_value(read_text(server), "public-key");
    }
    if (key.size() == 81 && key[40] == ',') {  // "PUBLIC,SECRET" in Z85 (which has no comma)
        c.public_key = key.substr(0, 40);
        c.secret_key = key.substr(41);
    } else {
        std::string text = read_text(key);
        c.public_key = cert_value(text, "public-key");
        c.secret_key = cert_value(text, "secret-key");
    }
    if (c.server_public.size() != 40 || c.public_key.size() != 40) {
        throw std::invalid_argument("cannot read a CURVE public key from " + server + " / " + key);
    }
    if (c.secret_key.size() != 40) {
        throw std::invalid_argument(key + ": has no secret key (use the .key_secret file)");
    }
    return c;
}

// --- tokens ------------------------------------------------------------------------------

std::string read_token(const std::string& path) {
    std::ifstream f(path, std::ios::binary);
    if (!f) {
        throw std::invalid_argument(path + ": cannot read a token (" + std::strerror(errno) + ")");
    }
    std::string text((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    if (f.bad()) throw std::invalid_argument(path + ": cannot read a token (read error)");
    for (char c : text) {
        if (static_cast<unsigned char>(c) > 0x7f) {
            throw std::invalid_argument(path + ": cannot read a token (not ASCII text)");
        }
    }
    std::size_t b = 0, e = text.size();
    while (b < e && is_space(text[b]))
        ++b;
    while (e > b && is_space(text[e - 1]))
        --e;
    text = text.substr(b, e - b);
    if (text.empty() || text.size() > 255 || std::any_of(text.begin(), text.end(), is_space)) {
        throw std::invalid_argument(path + ": not a token (one word of 1..255 characters)");
    }
    return text;
}

std::optional<std::string> token_from_env(const std::string& token_file) {
    const char* t = std::getenv("BLACKLION_NODE_TOKEN");
    if (t && *t) return std::string(t);
    std::string path = token_file;
    if (path.empty()) {
        const char* f = std::getenv("BLACKLION_NODE_TOKEN_FILE");
        path = f ? f : "";
    }
    if (path.empty()) return std::nullopt;
    return read_token(path);
}

void handle_sigterm() {
    static std::once_flag once;
    std::call_once(once, [] {
        if (pipe2(g_term_pipe, O_NONBLOCK | O_CLOEXEC) != 0) g_term_pipe[0] = g_term_pipe[1] = -1;
        struct sigaction sa {};
        sa.sa_handler = on_sigterm;
        sigemptyset(&sa.sa_mask);
        sa.sa_flags = 0;  // no SA_RESTART: a blocking poll returns EINTR
        sigaction(SIGTERM, &sa, nullptr);
    });
}

// --- command line ------------------------------------------------------------------------

NodeArgs parse_node_args(int argc, const char* const* argv) {
    NodeArgs a;
    std::optional<std::string> kind;
    for (int i = 1; i < argc; ++i) {
        std::string arg = argv[i];
        std::string key = arg, value;
        bool has_value = false;
        if (auto eq = arg.find('='); arg.rfind("--", 0) == 0 && eq != std::string::npos) {
            key = arg.substr(0, eq);
            value = arg.substr(eq + 1);
            has_value = true;
        }
        if (key != "--controller" && key != "--name" && key != "--kind" && key != "--timeout" &&
            key != "--token-file") {
            continue;  // the program's own argument
        }
        if (!has_value) {
            if (i + 1 >= argc) throw std::invalid_argument(key + " needs a value");
            value = argv[++i];
        }
        if (key == "--controller") {
            a.controller = value;
        } else if (key == "--name") {
            a.name = value;
        } else if (key == "--kind") {
            kind = value;
        } else if (key == "--token-file") {
            if (value.empty()) throw std::invalid_argument("--token-file needs a file name");
            a.token_file = value;
        } else {
            double s = 0;
            try {
                s = std::stod(value);
            } catch (const std::exception&) {
                throw std::invalid_argument("--timeout must be seconds, not '" + value + "'");
            }
            a.timeout = milliseconds(static_cast<long long>(s * 1000));
        }
    }
    if (kind) a.kind = parse_kind(*kind);
    if (a.name.empty()) {
        if (const char* v = std::getenv("BLACKLION_NODE_NAME")) a.name = v;
    }
    if (a.controller.empty()) {
        if (const char* v = std::getenv("BLACKLION_CONTROLLER")) a.controller = v;
    }
    if (a.name.empty() || a.controller.empty()) {
        throw std::invalid_argument(
            "give --name and --controller (or BLACKLION_NODE_NAME/BLACKLION_CONTROLLER)");
    }
    return a;
}

int run_delegate(Delegate& d) {
    handle_sigterm();
    if (d.kind() == NodeKind::Async) {
        if (auto* a = dynamic_cast<AsyncRouter*>(&d.router())) return a->run_with(d);
    }
    return d.run();
}

int run_node(Router& router, int argc, const char* const* argv) {
    NodeArgs a;
    try {
        a = parse_node_args(argc, argv);
        DelegateOptions o;
        o.kind = a.kind;
        o.connect_timeout = a.timeout;
        o.curve = curve_from_env();
        o.token = token_from_env(a.token_file).value_or("");
        Delegate d(router, a.name, a.controller, o);
        return run_delegate(d);
    } catch (const std::invalid_argument& e) {
        std::cerr << "run_node: " << e.what() << std::endl;
        return EXIT_NODE_FAILURE;
    }
}

}  // namespace blacklion
