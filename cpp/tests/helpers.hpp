// Shared helpers of the GoogleTest tests.
#pragma once

#include <map>
#include <string>
#include <vector>

#include <blacklion/node_core.hpp>

namespace testing_helpers {

inline std::string to_hex(const std::string& b) {
    static const char* d = "0123456789abcdef";
    std::string out;
    for (unsigned char c : b) {
        out.push_back(d[c >> 4]);
        out.push_back(d[c & 15]);
    }
    return out;
}

inline std::string from_hex(const std::string& h) {
    std::string out;
    for (std::size_t i = 0; i + 1 < h.size(); i += 2) {
        out.push_back(static_cast<char>(std::stoi(h.substr(i, 2), nullptr, 16)));
    }
    return out;
}

template <class M>
blacklion::Bytes control(const M& body) {
    return blacklion::encode_control(body);
}

inline blacklion::v1::Welcome welcome(std::uint32_t version = blacklion::PROTOCOL_VERSION) {
    blacklion::v1::Welcome w;
    w.set_protocol_version(version);
    w.set_run_id("r");
    return w;
}

inline blacklion::v1::Tick tick_msg(std::uint64_t k, std::int64_t t_ns, std::int64_t dt) {
    blacklion::v1::Tick t;
    t.set_tick(k);
    t.set_sim_time_ns(t_ns);
    t.set_dt_ns(dt);
    return t;
}

// A NodeCore driven by hand through every phase to TICKING in tick `k` (like the Python tests'
// ticking_node helper): the controller's half is played by handing it the right frames.
inline blacklion::NodeCore ticking_core(const std::string& name, blacklion::NodeKind kind,
                                        const std::vector<std::string>& publish,
                                        const std::map<std::string, std::string>& subscribe,
                                        const std::vector<std::string>& upstream,
                                        std::uint64_t k = 0, std::int64_t t_ns = 0,
                                        std::int64_t dt = 100, bool batched = false) {
    using namespace blacklion;
    NodeCore n(name, kind, "c++17", "", 0, false, batched);
    n.register_node();
    auto w = welcome();
    w.set_batched(batched);
    n.receive_control(control(w));
    v1::Initialize init;
    init.set_dt_ns(dt);
    init.set_ticks(k + 5);
    n.receive_control(control(init));
    n.initialize_done();
    n.receive_control(control(v1::DesiredNamesRequest()));
    std::vector<std::string> wanted;
    for (const auto& [nm, _] : subscribe)
        wanted.push_back(nm);
    n.desired_names(wanted);
    n.receive_control(control(v1::MatchRequest()));
    n.match_reply({});
    v1::ReadyCheck rc;
    for (const auto& p : publish)
        rc.add_publish(p);
    for (const auto& [nm, pub] : subscribe) {
        auto* s = rc.add_subscribe();
        s->set_name(nm);
        s->set_publisher(pub);
    }
    for (const auto& u : upstream)
        rc.add_upstream(u);
    n.receive_control(control(rc));
    v1::Probe p;
    p.set_node(name);
    n.receive_data({ready_topic(name), serialize(p)});
    n.ready_done();
    n.receive_control(control(tick_msg(k, t_ns, dt)));
    return n;
}

}  // namespace testing_helpers
