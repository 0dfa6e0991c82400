#include <algorithm>

#include <blacklion/node_core.hpp>

namespace blacklion {

NodeCore::NodeCore(std::string name, NodeKind kind, std::string language, std::string host,
                   std::uint32_t pid, bool heartbeats, bool batched, std::string token)
    : name_(check_name(name, "node name")),
      kind_(kind),
      language_(std::move(language)),
      host_(std::move(host)),
      token_(std::move(token)),
      pid_(pid),
      heartbeats_(heartbeats),
      want_batched_(batched && kind != NodeKind::Listener) {}

// --- control link: outgoing -------------------------------------------------------------

Bytes NodeCore::send(const google::protobuf::Message& body) {
    std::string field;
    Bytes data = encode_control(body, &field);
    link_.sent(field);
    return data;
}

Bytes NodeCore::register_node() {
    v1::Register r;
    r.set_name(name_);
    r.set_kind(to_pb(kind_));
    r.set_protocol_version(PROTOCOL_VERSION);
    r.set_language(language_);
    r.set_host(host_);
    r.set_pid(pid_);
    r.set_heartbeats(heartbeats_);
    r.set_batched(want_batched_);
    r.set_token(token_);
    return send(r);
}

Bytes NodeCore::heartbeat() {
    return send(v1::Heartbeat());
}

Bytes NodeCore::initialize_done() {
    return send(v1::InitializeDone());
}

Bytes NodeCore::desired_names(std::vector<std::string> names) {
    std::sort(names.begin(), names.end());
    names.erase(std::unique(names.begin(), names.end()), names.end());
    v1::DesiredNames d;
    for (const auto& n : names)
        d.add_names(check_name(n, "message name"));
    return send(d);
}

Bytes NodeCore::match_reply(const std::map<std::string, std::string>& provides,
                            const Bytes& descriptor_set) {
    if (kind_ == NodeKind::Listener && !provides.empty()) {
        throw std::invalid_argument("a listener node does not publish");
    }
    v1::MatchReply reply;
    reply.set_descriptor_set(descriptor_set);
    for (const auto& [n, type] : provides) {  // std::map: sorted by name
        auto* p = reply.add_provides();
        p->set_name(check_name(n, "message name"));
        p->set_type(type);
    }
    return send(reply);
}

Bytes NodeCore::ready_done() {
    if (!ready_) throw ProtocolError("ReadyDone before the readiness probe came back");
    return send(v1::ReadyDone());
}

Bytes NodeCore::tock(std::uint64_t step_ns, const std::vector<Frames>& frames) {
    v1::Tock t;
    t.set_tick(tick_.value_or(0));
    t.set_published(published_);
    t.set_step_ns(step_ns);
    if (!frames.empty() && !batched_) throw ProtocolError("data in a Tock needs Welcome.batched");
    for (const auto& f : frames) {
        auto* df = t.add_frames();
        df->set_topic(f.at(0));
        df->set_body(f.at(1));
    }
    published_ = 0;
    return send(t);
}

Bytes NodeCore::finish_done() {
    return send(v1::FinishDone());
}

Bytes NodeCore::inspect_reply(std::uint64_t id, bool ok, const std::string& error,
                              const std::optional<VariableInfo>& variable,
                              const std::vector<VariableInfo>& variables) {
    v1::InspectReply r;
    r.set_id(id);
    r.set_ok(ok);
    r.set_error(error);
    auto fill = [](v1::VariableInfo* out, const VariableInfo& v) {
        out->set_name(v.name);
        out->set_type(v.type);
        out->set_value(v.value);
        out->set_writable(v.writable);
    };
    if (variable) fill(r.mutable_variable(), *variable);
    for (const auto& v : variables)
        fill(r.add_variables(), v);
    return send(r);
}

Bytes NodeCore::error(v1::ErrorCode code, const std::string& message) {
    link_.sent("error");
    return error_bytes(code, message);
}

// --- control link: incoming -------------------------------------------------------------

Event NodeCore::receive_control(std::string_view data) {
    DecodedControl d;
    try {
        d = decode_control(data);
        link_.received(d.field);
    } catch (const FrameError& e) {
        throw NodeProtocolError(v1::ERROR_CODE_BAD_MESSAGE,
                                std::string("from controller: ") + e.what());
    } catch (const ProtocolError& e) {
        throw NodeProtocolError(v1::ERROR_CODE_BAD_MESSAGE,
                                std::string("from controller: ") + e.what());
    }
    const v1::Control& c = d.msg;
    switch (c.body_case()) {
        case v1::Control::kWelcome: {
            const auto& w = c.welcome();
            if (w.protocol_version() != PROTOCOL_VERSION) {
                throw NodeProtocolError(
                    v1::ERROR_CODE_VERSION_MISMATCH,
                    "controller speaks protocol version " + std::to_string(w.protocol_version()) +
                        ", this node speaks " + std::to_string(PROTOCOL_VERSION));
            }
            batched_ = want_batched_ && w.batched();
            return Welcomed{w.run_id(), w.idle_timeout_ms(), w.heartbeat_interval_ms(),
                            w.heartbeat_timeout_ms()};
        }
        case v1::Control::kHeartbeat:
            return Heartbeat{};
        case v1::Control::kInitialize: {
            const auto& i = c.initialize();
            dt_ns_ = i.dt_ns();
            sim_time_ns_ = i.start_time_ns();
            return InitializeRequested{
                i.frontend(),  i.backend(),
                i.dt_ns(),     i.start_time_ns(),
                i.ticks(),     i.config_json().empty() ? "{}" : i.config_json(),
                i.seed(),      i.idle_timeout_ms(),
                i.first_tick()};
        }
        case v1::Control::kDesiredNamesRequest:
            return NamesRequested{};
        case v1::Control::kMatchRequest: {
            const auto& names = c.match_request().names();
            return MatchRequested{{names.begin(), names.end()}};
        }
        case v1::Control::kReadyCheck: {
            const auto& rc = c.ready_check();
            // a rematch (a node joined): unsubscribe what is gone, prove the new paths again
            previous_subscriptions_ = ready_ ? subscriptions() : std::vector<Bytes>{};
            ready_ = false;
            stale_.clear();  // the new wiring: a dropped publisher is either back or gone
            publish_names_.assign(rc.publish().begin(), rc.publish().end());
            std::sort(publish_names_.begin(), publish_names_.end());
            publish_set_ = {publish_names_.begin(), publish_names_.end()};
            subscribe_.clear();
            for (const auto& s : rc.subscribe())
                subscribe_[s.name()] = s.publisher();
            upstream_.assign(rc.upstream().begin(), rc.upstream().end());
            std::sort(upstream_.begin(), upstream_.end());
            return ReadyCheckRequested{publish_names_, subscribe_, upstream_};
        }
        case v1::Control::kTick: {
            const auto& t = c.tick();
            tick_ = t.tick();
            sim_time_ns_ = t.sim_time_ns();
            dt_ns_ = t.dt_ns();
            if (t.frames_size() > 0 && !batched_) {
                throw NodeProtocolError(v1::ERROR_CODE_BAD_MESSAGE,
                                        "data in a Tick without Welcome.batched");
            }
            for (const auto& f : t.frames())
                receive_data(Frames{f.topic(), f.body()});
            return TickStarted{t.tick(), t.sim_time_ns(), t.dt_ns(), t.hold()};
        }
        case v1::Control::kFinish:
            return FinishRequested{c.finish().reason()};
        case v1::Control::kInspect: {
            const auto& i = c.inspect();
            const char* op = i.op() == v1::INSPECT_OP_LIST   ? "list"
                             : i.op() == v1::INSPECT_OP_PEEK ? "peek"
                             : i.op() == v1::INSPECT_OP_POKE ? "poke"
                                                             : "";
            return InspectRequested{i.id(), op, i.variable(), i.value()};
        }
        case v1::Control::kError:
            throw NodeProtocolError(c.error().code(), c.error().message(), true);
        default:  // a node's own message from the controller: the table already refused it
            throw NodeProtocolError(v1::ERROR_CODE_BAD_MESSAGE, "unexpected " + d.field);
    }
}

// --- data plane -------------------------------------------------------------------------

std::vector<Bytes> NodeCore::subscriptions() const {
    std::vector<Bytes> topics;
    for (const auto& [n, _] : subscribe_)
        topics.push_back(data_topic(n));  // sorted
    if (kind_ != NodeKind::Listener) {
        for (const auto& p : upstream_)
            topics.push_back(eot_topic(p));
    }
    topics.push_back(ready_topic(name_));  // last: when its echo arrives, all above are live
    return topics;
}

Frames NodeCore::hello(std::uint32_t attempt) const {
    v1::Probe p;
    p.set_node(name_);
    p.set_attempt(attempt);
    return {hello_topic(name_), serialize(p)};
}

bool NodeCore::needs_publish(std::uint64_t tick) const {
    return !publish_names_.empty() && (!published_through_ || *published_through_ < tick);
}

std::vector<Frames> NodeCore::publish_tick(const std::vector<Publication>& items,
                                           std::optional<std::uint64_t> tick) {
    if (state() != State::Ticking) {
        throw ProtocolError("publish outside a tick (state " + std::string(to_string(state())) +
                            ")");
    }
    const std::uint64_t cur = *tick_;
    const std::uint64_t k = tick.value_or(cur);
    if ((k != cur && k != cur + 1) || (published_through_ && k <= *published_through_)) {
        throw ProtocolError("tick " + std::to_string(k) + " is not publishable now (current " +
                            std::to_string(cur) + ")");
    }
    std::vector<Frames> frames;
    if (publish_names_.empty()) return frames;
    std::map<std::string, std::uint32_t> counts;
    std::vector<const Publication*> kept;
    for (const auto& it : items) {
        if (!publish_set_.count(it.name)) continue;
        kept.push_back(&it);
        ++counts[it.name];
    }
    const std::int64_t t_ns = sim_time_ns_ + static_cast<std::int64_t>(k - cur) * dt_ns_;
    v1::DataEnvelope env;
    for (std::size_t seq = 0; seq < kept.size(); ++seq) {
        const Publication& p = *kept[seq];
        env.set_name(p.name);
        env.set_publisher(name_);
        env.set_tick(k);
        env.set_sim_time_ns(t_ns);
        env.set_seq(static_cast<std::uint32_t>(seq));
        env.set_type(p.type);
        env.set_payload(p.payload);
        env.set_count(counts[p.name]);
        frames.push_back({data_topic(p.name), serialize(env)});
    }
    if (counts.size() < publish_names_.size()) {
        v1::EndOfTick eot;
        eot.set_publisher(name_);
        eot.set_tick(k);
        for (const auto& n : publish_names_) {
            auto* c = eot.add_counts();
            c->set_name(n);
            auto found = counts.find(n);
            c->set_count(found == counts.end() ? 0 : found->second);
        }
        frames.push_back({eot_topic(name_), serialize(eot)});
    }
    published_through_ = k;
    published_ += static_cast<std::uint32_t>(kept.size());
    return frames;
}

DataResult NodeCore::receive_data(const Frames& frames) {
    ParsedFrame f;
    try {
        f = parse_frames(frames);
    } catch (const FrameError&) {
        ++stats_.rejected;
        return {};
    }
    switch (f.kind) {
        case ParsedFrame::Kind::Ready:
            if (f.probe.node() == name_ && state() == State::Readying) {
                ready_ = true;
                return ReadyConfirmed{};
            }
            return {};
        case ParsedFrame::Kind::Hello:
            ++stats_.unexpected;
            return {};
        case ParsedFrame::Kind::Eot:
            if (kind_ == NodeKind::Listener) return {};
            if (delivered(f.eot.tick())) {
                ++stats_.stale;
                return {};
            }
            if (f.eot.stale() && !stale_.count(f.eot.publisher())) {
                std::vector<std::string> names;
                for (const auto& [n, p] : subscribe_) {
                    if (p == f.eot.publisher()) names.push_back(n);
                }
                stale_[f.eot.publisher()] = names;
                newly_stale_.push_back(f.eot.publisher());
            }
            eot_[f.eot.tick()][f.eot.publisher()] = std::move(f.eot);
            return {};
        case ParsedFrame::Kind::Data:
            break;
    }
    v1::DataEnvelope& e = f.envelope;
    Message m{e.name(),
              e.publisher(),
              e.tick(),
              e.sim_time_ns(),
              e.seq(),
              e.type(),
              std::move(*e.mutable_payload()),
              e.count()};
    if (kind_ == NodeKind::Listener) return m;
    auto sub = subscribe_.find(m.name);
    if (sub == subscribe_.end() || sub->second != m.publisher) {
        ++stats_.unexpected;
        return {};
    }
    if (delivered(m.tick)) {
        ++stats_.stale;
        return {};
    }
    auto& bucket = data_[m.tick][m.publisher];
    for (const auto& x : bucket) {
        if (x.seq == m.seq) {
            ++stats_.duplicate;
            return {};
        }
    }
    bucket.push_back(std::move(m));
    return {};
}

std::optional<std::vector<Message>> NodeCore::tick_data() {
    if (!tick_ || delivered(*tick_)) return std::nullopt;
    const std::uint64_t k = *tick_;
    static const std::map<std::string, v1::EndOfTick> no_eots;
    static const std::map<std::string, std::vector<Message>> no_data;
    auto eit = eot_.find(k);
    const auto& eots = eit == eot_.end() ? no_eots : eit->second;
    auto dit = data_.find(k);
    const auto& by_pub = dit == data_.end() ? no_data : dit->second;
    for (const auto& [name, pub] : subscribe_) {
        std::size_t have = 0;
        std::uint32_t first_count = 0;
        auto bp = by_pub.find(pub);
        if (bp != by_pub.end()) {
            for (const auto& m : bp->second) {
                if (m.name != name) continue;
                if (have++ == 0) first_count = m.count;
            }
        }
        std::uint64_t expected = 0;
        auto e = eots.find(pub);
        if (e != eots.end() && e->second.stale()) {
            expected = have;  // the publisher was dropped: what arrived is all there is
        } else if (e != eots.end()) {
            for (const auto& c : e->second.counts()) {
                if (c.name() == name) {
                    expected = c.count();
                    break;
                }
            }
        } else if (have > 0) {
            expected = first_count;
        } else {
            return std::nullopt;
        }
        if (have > expected) {
            throw NodeProtocolError(v1::ERROR_CODE_DATA_LOSS,
                                    "tick " + std::to_string(k) + ": " + std::to_string(have) +
                                        " messages '" + name + "' from '" + pub + "', " +
                                        std::to_string(expected) + " announced");
        }
        if (have < expected) return std::nullopt;
    }
    std::vector<Message> out;
    if (dit != data_.end()) {
        for (auto& [pub, msgs] : dit->second) {  // std::map: publishers sorted
            std::sort(msgs.begin(), msgs.end(),
                      [](const Message& a, const Message& b) { return a.seq < b.seq; });
            for (auto& m : msgs)
                out.push_back(std::move(m));
        }
        data_.erase(dit);
    }
    eot_.erase(k);
    delivered_ = k;
    return out;
}

}  // namespace blacklion
