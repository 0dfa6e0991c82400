// The control-link state machine: one table, used by both ends of a link.
//
// The C++ twin of src/blacklion/protocol/machine.py. The table lives in exactly one place,
// transitions() in src/machine.cpp; tests/vectors/transitions.json is checked against both the
// Python TRANSITIONS (pytest) and this table (GoogleTest), so the two cannot drift apart.
// Messages are named by their Control.body oneof field name ("register", "tick", ...).
#pragma once

#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace blacklion {

enum class State {
    Idle,          // nothing sent yet
    Registering,   // node sent Register
    Registered,    // controller sent Welcome
    Initializing,  // controller sent Initialize
    Initialized,   // node sent InitializeDone
    Naming,        // controller sent DesiredNamesRequest
    Named,         // node sent DesiredNames
    Matching,      // controller sent MatchRequest
    Matched,       // node sent MatchReply
    Readying,      // controller sent ReadyCheck
    Ready,         // node sent ReadyDone or Tock: waiting for the next Tick or Finish
    Ticking,       // controller sent Tick
    Inspecting,    // controller sent Inspect (halted run: peek/poke a variable)
    Finishing,     // controller sent Finish
    Closed,        // FinishDone or Error
};

enum class Role { Node, Controller };

// Every state, in declaration order.
const std::vector<State>& all_states();

// "idle", "registering", ... (the values of the Python enum).
std::string_view to_string(State s);
// "node" or "controller".
std::string_view to_string(Role r);

struct Transition {
    State from;
    Role sender;
    std::string message;  // Control.body field name
    State to;
};

// The whole table, in a fixed order.
const std::vector<Transition>& transitions();

// A message the table does not allow in the current state.
class ProtocolError : public std::runtime_error {
  public:
    using std::runtime_error::runtime_error;
};

// The state after `sender` sends `message` in `state`; throws ProtocolError if not allowed.
State next_state(State state, Role sender, std::string_view message);

// Messages `sender` may send in `state`, sorted.
std::vector<std::string> allowed(State state, Role sender);

// The state of one control link, advanced by what is sent and what is received.
class Link {
  public:
    explicit Link(Role me) : me_(me) {}
    State state() const { return state_; }
    Role me() const { return me_; }
    Role peer() const { return me_ == Role::Node ? Role::Controller : Role::Node; }
    void sent(std::string_view message) { state_ = next_state(state_, me_, message); }
    void received(std::string_view message) { state_ = next_state(state_, peer(), message); }

  private:
    Role me_;
    State state_ = State::Idle;
};

}  // namespace blacklion
