// blacklion-test-node: C++ twins of the Python test routers (tests/routers_for_tests.py), for
// tests/test_cpp_interop.py. `--role` picks one; the rest comes from the config JSON.
//
//   reporter       sync: publishes `<name>.x` = MassState(position_m = ticks stepped,
//                  velocity_m_s = t_ns / 1e9) like routers_for_tests:Reporter; receives
//                  config.subscribe; config.fail_at raises in that tick's step; at finish writes
//                  {"reason", "got": [[tick, name, publisher, position_m]], "ticks", "stale"}
//                  to config.report
//   viz            listener: counts what it sees; writes {"reason", "count", "ticks"}
//   ground         async: sends `ground.cmd` (config.publish) = MassState(i, sim time) at each
//                  config.at_s from its own thread; writes {"reason", "seen", "sent_at_ns"}
//   broken-ground  async: its application throws at 0.3 s (also the ground with config.broken)
//                  The ground refuses a config key it does not know, in the words of the other
//                  languages' grounds: "config.KEY: unknown key (known: at_s, broken, ...)".
//   counter        sync: routers_for_tests:Counter for the debugger: publishes `<name>.x` =
//                  MassState(x, n), steps x += rate (if enabled), n += 1; exposes the variables
//                  x, rate, n, enabled, label and ticks (read-only) to blacklion ctl
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iostream>
#include <set>
#include <stdexcept>

#include <nlohmann/json.hpp>

#include <blacklion/delegate.hpp>

#include "blacklion/examples/v1/oscillator.pb.h"

namespace {

using blacklion::Message;
using blacklion::NodeContext;
using blacklion::Publication;
using blacklion::examples::v1::MassState;
using nlohmann::json;

void write_report(const json& cfg, const json& report) {
    if (!cfg.contains("report")) return;
    std::ofstream f(cfg["report"].get<std::string>());
    f << report.dump();
}

// Refuses a key of cfg (a JSON object) that `known` does not hold, as the Python node types and
// the other languages' helpers do (Go's DecodeConfig, Rust's config::check_keys, Java's
// Config.checkKeys): the first unknown key in sorted order, and the known keys sorted.
void check_keys(const json& cfg, const std::set<std::string>& known) {
    if (!cfg.is_object()) throw std::invalid_argument("config must be a JSON object");
    std::set<std::string> unknown;
    for (const auto& item : cfg.items()) {
        if (!known.count(item.key())) unknown.insert(item.key());
    }
    if (unknown.empty()) return;
    std::string names;
    for (const auto& k : known)
        names += (names.empty() ? "" : ", ") + k;
    throw std::invalid_argument("config." + *unknown.begin() + ": unknown key (known: " + names +
                                ")");
}

class Reporter : public blacklion::Router {
  public:
    void initialize(const NodeContext& ctx) override {
        cfg_ = json::parse(ctx.config_json);
        out_ = ctx.name + ".x";
        provide<MassState>(out_);
        for (const auto& n : cfg_.value("subscribe", json::array())) {
            want<MassState>(n.get<std::string>());
        }
    }
    std::vector<Publication> route_out(std::int64_t t_ns) override {
        MassState m;
        m.set_position_m(static_cast<double>(tick_));
        m.set_velocity_m_s(static_cast<double>(t_ns) / 1e9);
        return {Publication::of(out_, m)};
    }
    void route_in(const std::string& name, const Message& msg) override {
        got_.push_back({msg.tick, name, msg.publisher, msg.as<MassState>().position_m()});
    }
    void step(std::int64_t, std::int64_t) override {
        const char* restarts = std::getenv("BLACKLION_RESTART_COUNT");
        const bool first_life = !restarts || std::string(restarts) == "0";
        if (first_life && cfg_.contains("fail_at") &&
            cfg_["fail_at"].get<std::uint64_t>() == tick_) {
            throw std::runtime_error("boom at tick " + std::to_string(tick_));
        }
        ++tick_;
    }
    void stale(const std::vector<std::string>& names, const std::string& publisher) override {
        stale_ = {tick_, names, publisher};
    }
    void finish(const std::string& reason) override {
        write_report(cfg_,
                     {{"reason", reason}, {"got", got_}, {"ticks", tick_}, {"stale", stale_}});
    }

  private:
    json cfg_, got_ = json::array(), stale_;
    std::string out_;
    std::uint64_t tick_ = 0;
};

class Viz : public blacklion::Router {
  public:
    blacklion::NodeKind kind() const override { return blacklion::NodeKind::Listener; }
    void initialize(const NodeContext& ctx) override {
        cfg_ = json::parse(ctx.config_json);
        for (const auto& n : cfg_.value("subscribe", json::array())) {
            want<MassState>(n.get<std::string>());
        }
    }
    void route_in(const std::string&, const Message& msg) override {
        (void)msg.as<MassState>();
        ++count_;
    }
    void step(std::int64_t, std::int64_t) override { ++ticks_; }
    void finish(const std::string& reason) override {
        write_report(cfg_, {{"reason", reason}, {"count", count_}, {"ticks", ticks_}});
    }

  private:
    json cfg_;
    std::uint64_t count_ = 0, ticks_ = 0;
};

class Ground : public blacklion::AsyncRouter {
  public:
    explicit Ground(bool broken) : broken_(broken) {}
    void initialize(const NodeContext& ctx) override {
        cfg_ = json::parse(ctx.config_json);
        check_keys(cfg_, {"at_s", "broken", "publish", "report", "subscribe"});
        broken_ = broken_ || cfg_.value("broken", false);
        out_ = cfg_.value("publish", std::string("ground.cmd"));
        provide<MassState>(out_);
        for (const auto& n : cfg_.value("subscribe", json::array())) {
            want<MassState>(n.get<std::string>());
        }
    }
    void main() override {
        using std::chrono::seconds;
        if (broken_) {
            wait_until(300'000'000, std::chrono::milliseconds(60'000));
            throw std::logic_error("ground script bug");
        }
        json sent = json::array();
        int i = 0;
        for (const auto& t : cfg_.value("at_s", json::array())) {
            if (!wait_until(static_cast<std::int64_t>(t.get<double>() * 1e9), seconds(60))) break;
            MassState m;
            m.set_position_m(static_cast<double>(i++));
            m.set_velocity_m_s(static_cast<double>(sim_time_ns()) / 1e9);
            send(out_, m);
            sent.push_back(sim_time_ns());
        }
        wait_until(std::int64_t(1) << 62, seconds(60));
        std::uint64_t seen = 0;
        while (poll_inbox())
            ++seen;
        write_report(cfg_,
                     {{"reason", finished().value_or("")}, {"seen", seen}, {"sent_at_ns", sent}});
    }

  private:
    bool broken_;
    json cfg_;
    std::string out_;
};

class Counter : public blacklion::Router {
  public:
    void initialize(const NodeContext& ctx) override {
        out_ = ctx.name + ".x";
        provide<MassState>(out_);
        rate_ = json::parse(ctx.config_json).value("rate", 1.0);
    }
    std::vector<Publication> route_out(std::int64_t) override {
        MassState m;
        m.set_position_m(x_);
        m.set_velocity_m_s(static_cast<double>(n_));
        return {Publication::of(out_, m)};
    }
    void step(std::int64_t, std::int64_t) override {
        if (enabled_) x_ += rate_;
        ++n_;
        ++ticks_;
    }
    std::map<std::string, blacklion::Variable> variables() override {
        using V = blacklion::Variable;
        return {{"x", V::of(x_)},         {"rate", V::of(rate_)},
                {"n", V::of(n_)},         {"enabled", V::of(enabled_)},
                {"label", V::of(label_)}, {"ticks", V::of(ticks_, false)}};
    }

  private:
    std::string out_, label_ = "counter";
    double x_ = 0.0, rate_ = 1.0;
    long long n_ = 0;
    std::int64_t ticks_ = 0;
    bool enabled_ = true;
};

}  // namespace

int main(int argc, char** argv) {
    std::string role = "reporter";
    for (int i = 1; i + 1 < argc; ++i) {
        if (std::strcmp(argv[i], "--role") == 0) role = argv[i + 1];
    }
    if (role == "reporter") {
        Reporter r;
        return blacklion::run_node(r, argc, argv);
    }
    if (role == "counter") {
        Counter r;
        return blacklion::run_node(r, argc, argv);
    }
    if (role == "viz") {
        Viz r;
        return blacklion::run_node(r, argc, argv);
    }
    if (role == "ground" || role == "broken-ground") {
        Ground r(role == "broken-ground");
        return blacklion::run_node(r, argc, argv);
    }
    std::cerr << "unknown --role " << role << std::endl;
    return 1;
}
