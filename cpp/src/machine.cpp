#include <algorithm>
#include <map>
#include <tuple>

#include <blacklion/machine.hpp>

namespace blacklion {

const std::vector<State>& all_states() {
    static const std::vector<State> states{
        State::Idle,        State::Registering, State::Registered, State::Initializing,
        State::Initialized, State::Naming,      State::Named,      State::Matching,
        State::Matched,     State::Readying,    State::Ready,      State::Ticking,
        State::Inspecting,  State::Finishing,   State::Closed,
    };
    return states;
}

std::string_view to_string(State s) {
    switch (s) {
        case State::Idle:
            return "idle";
        case State::Registering:
            return "registering";
        case State::Registered:
            return "registered";
        case State::Initializing:
            return "initializing";
        case State::Initialized:
            return "initialized";
        case State::Naming:
            return "naming";
        case State::Named:
            return "named";
        case State::Matching:
            return "matching";
        case State::Matched:
            return "matched";
        case State::Readying:
            return "readying";
        case State::Ready:
            return "ready";
        case State::Ticking:
            return "ticking";
        case State::Inspecting:
            return "inspecting";
        case State::Finishing:
            return "finishing";
        case State::Closed:
            return "closed";
    }
    return "?";
}

std::string_view to_string(Role r) {
    return r == Role::Node ? "node" : "controller";
}

// THE table (src/blacklion/protocol/machine.py TRANSITIONS, same rows, same order).
const std::vector<Transition>& transitions() {
    static const std::vector<Transition> table = [] {
        constexpr Role N = Role::Node, C = Role::Controller;
        std::vector<Transition> t{
            {State::Idle, N, "register", State::Registering},
            {State::Registering, C, "welcome", State::Registered},
            {State::Registered, C, "initialize", State::Initializing},
            {State::Initializing, N, "initialize_done", State::Initialized},
            {State::Initialized, C, "desired_names_request", State::Naming},
            {State::Naming, N, "desired_names", State::Named},
            {State::Named, C, "match_request", State::Matching},
            {State::Matching, N, "match_reply", State::Matched},
            {State::Matched, C, "ready_check", State::Readying},
            {State::Readying, N, "ready_done", State::Ready},
            {State::Ready, C, "tick", State::Ticking},
            // A node joins at a tick boundary: everybody is matched and readied again.
            {State::Ready, C, "match_request", State::Matching},
            {State::Ticking, N, "tock", State::Ready},
            // A halted run: read or write a node's variable at the tick boundary.
            {State::Ready, C, "inspect", State::Inspecting},
            {State::Inspecting, N, "inspect_reply", State::Ready},
        };
        // Finish is allowed wherever the controller holds the turn (a run may end in any phase).
        for (State s :
             {State::Registered, State::Initialized, State::Named, State::Matched, State::Ready}) {
            t.push_back({s, C, "finish", State::Finishing});
        }
        t.push_back({State::Finishing, N, "finish_done", State::Closed});
        // Error closes the link from any open state, from either side.
        for (State s : all_states()) {
            if (s == State::Closed) continue;
            for (Role r : {N, C})
                t.push_back({s, r, "error", State::Closed});
        }
        // Heartbeat: either side, any open state after registration; the state does not change.
        for (State s : all_states()) {
            if (s == State::Idle || s == State::Registering || s == State::Closed) continue;
            for (Role r : {N, C})
                t.push_back({s, r, "heartbeat", s});
        }
        return t;
    }();
    return table;
}

namespace {
using Key = std::tuple<State, Role, std::string>;

const std::map<Key, State, std::less<>>& index() {
    static const std::map<Key, State, std::less<>> idx = [] {
        std::map<Key, State, std::less<>> m;
        for (const auto& t : transitions())
            m.emplace(Key{t.from, t.sender, t.message}, t.to);
        return m;
    }();
    return idx;
}
}  // namespace

State next_state(State state, Role sender, std::string_view message) {
    const auto& idx = index();
    auto it = idx.find(Key{state, sender, std::string(message)});
    if (it == idx.end()) {
        throw ProtocolError(std::string(to_string(sender)) + " may not send '" +
                            std::string(message) + "' in state '" + std::string(to_string(state)) +
                            "'");
    }
    return it->second;
}

std::vector<std::string> allowed(State state, Role sender) {
    std::vector<std::string> out;
    for (const auto& t : transitions()) {
        if (t.from == state && t.sender == sender) out.push_back(t.message);
    }
    std::sort(out.begin(), out.end());
    return out;
}

}  // namespace blacklion
