// Node side of the protocol without I/O: control bytes and data frames in, events and bytes out.
//
// The C++ twin of src/blacklion/protocol/node.py (NodeCore). The Delegate owns the sockets and
// calls into this object; this object owns every rule: which message may come next, what to
// publish, when the data of a tick is complete.
//
// Completeness of a tick: every envelope carries `count`, the number of messages of its name
// its publisher sends in that tick; a name without messages is closed by the publisher's
// EndOfTick (every name with its count, 0 included). A tick is complete when every subscribed
// (name, publisher) holds exactly the announced number of messages; more is DATA_LOSS. Data is
// handed out sorted by (publisher, seq), never in arrival order. Exact duplicates (same
// publisher, tick and seq) are dropped. A stale EndOfTick (the controller dropped a failed
// publisher, policy "continue") completes that publisher's tick with whatever arrived.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <set>
#include <stdexcept>
#include <string>
#include <utility>
#include <variant>
#include <vector>

#include <blacklion/machine.hpp>
#include <blacklion/wire.hpp>

namespace blacklion {

// The controller refused us or the run cannot go on; `code` says why.
class NodeProtocolError : public std::runtime_error {
  public:
    NodeProtocolError(v1::ErrorCode code, const std::string& message, bool from_controller = false)
        : std::runtime_error(message), code(code), from_controller(from_controller) {}
    v1::ErrorCode code;
    bool from_controller;  // an Error the controller sent (not ours)
};

// --- events handed to the Delegate --------------------------------------------------------

struct Welcomed {
    std::string run_id;
    std::uint32_t idle_timeout_ms = 0;
    std::uint32_t heartbeat_interval_ms = 0;  // 0: no heartbeats on this link
    std::uint32_t heartbeat_timeout_ms = 0;
};

// The controller is alive; nothing to do.
struct Heartbeat {};

struct InitializeRequested {
    std::string frontend;
    std::string backend;
    std::int64_t dt_ns = 0;
    std::int64_t start_time_ns = 0;
    std::uint64_t ticks = 0;
    std::string config_json;  // "{}" if the scenario gave none
    std::uint64_t seed = 0;
    std::uint32_t idle_timeout_ms = 0;
    std::uint64_t first_tick = 0;  // > 0: joining a run in progress
};

struct NamesRequested {};

struct MatchRequested {
    std::vector<std::string> names;
};

struct ReadyCheckRequested {
    std::vector<std::string> publish;
    std::map<std::string, std::string> subscribe;  // name -> publisher
    std::vector<std::string> upstream;
};

struct TickStarted {
    std::uint64_t tick = 0;
    std::int64_t sim_time_ns = 0;
    std::int64_t dt_ns = 0;
    bool hold = false;  // do not publish the next tick early: the wiring changes after this one
};

struct FinishRequested {
    std::string reason;
};

// The run is halted: list, peek or poke one of this node's variables; answer at once with
// NodeCore::inspect_reply (docs/debugging.md).
struct InspectRequested {
    std::uint64_t id = 0;
    std::string op;  // "list" | "peek" | "poke" ("" for an op this version does not know)
    std::string variable;
    std::string value;  // poke: the new value as text
};

using Event = std::variant<Welcomed, Heartbeat, InitializeRequested, NamesRequested, MatchRequested,
                           ReadyCheckRequested, TickStarted, FinishRequested, InspectRequested>;

// One variable in an InspectReply.
struct VariableInfo {
    std::string name;
    std::string type;
    std::string value;
    bool writable = false;
};

// Our probe came back through the broker: both data paths are live.
struct ReadyConfirmed {};

// One received data message: the decoded envelope with its raw payload.
struct Message {
    std::string name;
    std::string publisher;
    std::uint64_t tick = 0;
    std::int64_t sim_time_ns = 0;
    std::uint32_t seq = 0;
    std::string type;
    Bytes payload;
    std::uint32_t count = 1;

    // Parse the payload into `out`; false if `type` is not out's type or the bytes do not parse.
    bool parse_into(google::protobuf::Message& out) const {
        return out.GetDescriptor()->full_name() == type && out.ParseFromString(payload);
    }
    // The payload as T; throws std::runtime_error on a type mismatch or bad bytes.
    template <class T>
    T as() const {
        T out;
        if (!parse_into(out)) {
            throw std::runtime_error("message '" + name + "' of type '" + type +
                                     "' does not parse as " + out.GetDescriptor()->full_name());
        }
        return out;
    }
};

// Nothing for the caller (monostate), the readiness echo, or a message (listeners only).
using DataResult = std::variant<std::monostate, ReadyConfirmed, Message>;

// One outgoing message: name, fully qualified type and deterministically serialized payload.
struct Publication {
    std::string name;
    std::string type;
    Bytes payload;

    static Publication of(std::string name, const google::protobuf::Message& msg) {
        return {std::move(name), msg.GetDescriptor()->full_name(), serialize(msg)};
    }
};

struct NodeStats {
    std::uint64_t stale = 0;       // data or markers of ticks already delivered
    std::uint64_t rejected = 0;    // frames that do not parse
    std::uint64_t unexpected = 0;  // (name, publisher) not subscribed; hellos
    std::uint64_t duplicate = 0;   // same publisher, tick and seq as one already held
};

class NodeCore {
  public:
    // `heartbeats`: ask for heartbeats at registration (the Delegate does; Welcome then says
    // how often to send them).
    // `batched`: ask for batched ticks (docs/protocol.md, "Batched ticks"); `batched()` is
    // true once Welcome accepted it: Tick then may carry data, tock() may carry early data.
    // `token`: this node's secret for the run, sent in Register.token ("" = none).
    NodeCore(std::string name, NodeKind kind, std::string language = "c++17", std::string host = "",
             std::uint32_t pid = 0, bool heartbeats = false, bool batched = false,
             std::string token = "");

    const std::string& name() const { return name_; }
    NodeKind kind() const { return kind_; }
    State state() const { return link_.state(); }
    const std::vector<std::string>& publish_names() const { return publish_names_; }
    const std::map<std::string, std::string>& subscribe() const { return subscribe_; }
    const std::vector<std::string>& upstream() const { return upstream_; }
    std::optional<std::uint64_t> tick() const { return tick_; }
    std::int64_t sim_time_ns() const { return sim_time_ns_; }
    std::int64_t dt_ns() const { return dt_ns_; }
    std::uint32_t published() const { return published_; }  // data messages since the last Tock
    bool publishes(const std::string& name) const { return publish_set_.count(name) > 0; }
    const NodeStats& stats() const { return stats_; }
    // Dropped publishers -> the subscribed names lost with them.
    const std::map<std::string, std::vector<std::string>>& stale() const { return stale_; }
    // Publishers that became stale since the last call, in arrival order (for Router::stale).
    std::vector<std::string> take_newly_stale() { return std::exchange(newly_stale_, {}); }

    // --- control link: outgoing (each returns the frame to send) ---------------------------
    Bytes register_node();
    Bytes heartbeat();
    Bytes initialize_done();
    // Sorted, deduplicated; throws std::invalid_argument for a name that fails NAME_RE.
    Bytes desired_names(std::vector<std::string> names);
    // `provides`: name -> fully qualified type, only the MatchRequest names this node publishes.
    Bytes match_reply(const std::map<std::string, std::string>& provides,
                      const Bytes& descriptor_set = {});
    // Throws ProtocolError before the readiness probe came back.
    Bytes ready_done();
    // `frames`: the next tick's data from publish_tick(), only if batched().
    Bytes tock(std::uint64_t step_ns = 0, const std::vector<Frames>& frames = {});
    bool batched() const { return batched_; }
    Bytes finish_done();
    // The answer to an InspectRequested: `variable` for peek/poke, `variables` for list.
    Bytes inspect_reply(std::uint64_t id, bool ok, const std::string& error = "",
                        const std::optional<VariableInfo>& variable = std::nullopt,
                        const std::vector<VariableInfo>& variables = {});
    Bytes error(v1::ErrorCode code, const std::string& message);

    // --- control link: incoming ------------------------------------------------------------
    // Decode one control frame and return the event it means. Throws NodeProtocolError for a
    // refusal or abort (from_controller) or for a message out of order (BAD_MESSAGE).
    Event receive_control(std::string_view data);

    // --- data plane ------------------------------------------------------------------------
    // SUB prefixes to set, in order: data topics, EOT topics (not listeners), ready topic last.
    std::vector<Bytes> subscriptions() const;
    // The subscriptions before a rematch (a node joined), to unsubscribe what is gone.
    const std::vector<Bytes>& previous_subscriptions() const { return previous_subscriptions_; }
    Frames hello(std::uint32_t attempt) const;
    // False if this tick's data went out early (at the end of the previous tick).
    bool needs_publish(std::uint64_t tick) const;
    // Frames of all of one tick's messages (current tick, or the next one when publishing
    // early). Names this node is not matched for are skipped; an EndOfTick follows when some
    // matched name has no message. Throws ProtocolError outside a tick or for a wrong tick.
    std::vector<Frames> publish_tick(const std::vector<Publication>& items,
                                     std::optional<std::uint64_t> tick = std::nullopt);
    // Feed one data-plane message.
    DataResult receive_data(const Frames& frames);
    // All messages of the current tick sorted by (publisher, seq) once complete; else nullopt.
    // Throws NodeProtocolError(DATA_LOSS) if more arrived than announced.
    std::optional<std::vector<Message>> tick_data();

  private:
    Bytes send(const google::protobuf::Message& body);
    bool delivered(std::uint64_t tick) const { return delivered_ && tick <= *delivered_; }

    std::string name_;
    NodeKind kind_;
    std::string language_, host_;
    std::string token_;
    std::uint32_t pid_;
    bool heartbeats_;
    bool want_batched_;
    bool batched_ = false;
    Link link_{Role::Node};
    std::vector<std::string> publish_names_;
    std::set<std::string> publish_set_;
    std::map<std::string, std::string> subscribe_;
    std::vector<std::string> upstream_;
    std::vector<Bytes> previous_subscriptions_;
    std::optional<std::uint64_t> tick_;
    std::int64_t sim_time_ns_ = 0;
    std::int64_t dt_ns_ = 0;
    bool ready_ = false;
    std::optional<std::uint64_t> published_through_;  // last tick whose data this node sent
    std::uint32_t published_ = 0;
    // tick -> publisher -> messages; tick -> publisher -> EndOfTick
    std::map<std::uint64_t, std::map<std::string, std::vector<Message>>> data_;
    std::map<std::uint64_t, std::map<std::string, v1::EndOfTick>> eot_;
    std::optional<std::uint64_t> delivered_;  // last tick whose data was handed out
    std::map<std::string, std::vector<std::string>> stale_;
    std::vector<std::string> newly_stale_;
    NodeStats stats_;
};

}  // namespace blacklion
