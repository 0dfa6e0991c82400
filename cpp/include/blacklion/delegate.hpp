// The Delegate: a node's sockets and its I/O loop around NodeCore. The C++ twin of
// src/blacklion/delegate.py.
//
// One control link to the controller's control endpoint (the only address a node needs): a
// DEALER for tcp:// and ipc://, a plain Unix stream socket for unix:// (the `unix` transport,
// src/blacklion/transports/unix.py); then, after Initialize, one PUB to the broker frontend and
// one SUB at the broker backend (ZeroMQ on every transport). The protocol rules are in NodeCore;
// this class only moves bytes and calls the Router.
#pragma once

#include <chrono>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <blacklion/router.hpp>

namespace blacklion {

// Exit codes of a node process (docs/protocol.md, "Node exit codes").
inline constexpr int EXIT_OK = 0;
inline constexpr int EXIT_NODE_FAILURE = 1;     // the Router threw; Error{NODE_FAILURE} sent
inline constexpr int EXIT_PROTOCOL = 2;         // refused, or we found a protocol error/data loss
inline constexpr int EXIT_ABORTED = 3;          // Error{RUN_ABORTED|TIMEOUT|CONFLICT} received
inline constexpr int EXIT_CONTROLLER_LOST = 4;  // the controller was silent too long

// Readiness probe resend period while waiting for the echo.
inline constexpr std::chrono::milliseconds PROBE_INTERVAL{20};

// ZeroMQ CURVE settings of a node (src/blacklion/security.py, ClientCurve): the controller's
// public key and the node's key pair, each 40 characters of Z85.
struct Curve {
    std::string server_public;
    std::string public_key;
    std::string secret_key;
};

// The CURVE settings the runner hands a node it starts: BLACKLION_CURVE_SERVER_KEY (the
// controller's public key, Z85 or a certificate file) and BLACKLION_CURVE_KEY (the node's
// `.key_secret` certificate file, or the pair itself as PUBLIC,SECRET in Z85). nullopt if neither
// is set; std::invalid_argument if only one is, or a key cannot be read.
std::optional<Curve> curve_from_env();

// A node's token for the run (src/blacklion/security.py, token_from_env): without CURVE the
// controller admits a Register only with the node's own token, and the token is the node's
// ZeroMQ PLAIN password (user name: the node's name) on its PUB and SUB. BLACKLION_NODE_TOKEN
// (the token itself, as the runner hands it to the nodes it starts), else the file `token_file`
// names, else the file BLACKLION_NODE_TOKEN_FILE names; nullopt if none is set.
// std::invalid_argument naming the file if it cannot be read or holds no token (read_token).
std::optional<std::string> token_from_env(const std::string& token_file = "");
// The token in a file (`blacklion token`, or RUN_DIR/tokens/NAME.token): its text without the
// surrounding whitespace, one word of 1..255 ASCII characters; else std::invalid_argument
// "PATH: not a token (...)" or "PATH: cannot read a token (...)".
std::string read_token(const std::string& path);

struct DelegateOptions {
    std::optional<NodeKind> kind;                       // default: router.kind()
    std::chrono::milliseconds connect_timeout{30'000};  // wait this long for Welcome
    std::optional<Curve> curve;                         // CURVE on every socket if set
    // This node's secret for the run ("" = none), sent in Register.token; without CURVE also
    // the PLAIN password (user: the node's name) of the PUB and SUB. run_node: token_from_env().
    std::string token;
    // After FinishDone, stay this long before closing. The Python runner fails a run when it
    // sees a node's process end before the controller has read that node's FinishDone, and a
    // C++ node can exit within a millisecond of sending it (docs: cpp/README.md, "Known issues").
    std::chrono::milliseconds exit_grace{200};
    // Before blocking for a control frame or tick data, poll without blocking for up to this
    // many µs (adaptive: cpp/README.md, "Transports and waiting"). Default: BLACKLION_SPIN_US,
    // else 0 (block at once).
    std::optional<double> spin_us{};
    // What Register tells the controller the node is written in (summary.json "language");
    // default "c++17 (<compiler>)".
    std::optional<std::string> language{};
};

// Make SIGTERM end a run cleanly: every Delegate of the process stops waiting, calls
// finish("aborted: terminated") and returns EXIT_TERMINATED. run_delegate and run_node call it.
void handle_sigterm();
inline constexpr int EXIT_TERMINATED = 128 + 15;

class Delegate {
  public:
    Delegate(Router& router, std::string name, std::string controller,
             DelegateOptions options = {});
    ~Delegate();  // joins the thread started by start()
    Delegate(const Delegate&) = delete;
    Delegate& operator=(const Delegate&) = delete;

    // Take part in one run from registration to Finish; returns the process exit code.
    int run();
    // Run the same loop on a background thread (async nodes); join() returns its exit code.
    void start();
    int join();
    // Block until router.initialize() has returned (true) or the run ended before (false).
    bool wait_initialized();

    NodeKind kind() const;
    const std::string& name() const;
    Router& router();
    std::optional<int> exit_code() const;
    const std::string& error() const;  // why the run ended badly ("" if it did not)
    // Sync nodes send tick k+1's data right after stepping tick k (default: kind == Sync).
    void set_early_publish(bool on);

  private:
    struct Impl;
    std::unique_ptr<Impl> impl_;
};

// Command line of a node: --controller ADDR, --name NAME (or --controller=ADDR ...), optional
// --kind sync|async|listener, --timeout SECONDS (connect timeout) and --token-file PATH (the
// file holding this node's token, if BLACKLION_NODE_TOKEN is not set); other arguments are left
// to the program. Missing --controller/--name fall back to the BLACKLION_CONTROLLER and
// BLACKLION_NODE_NAME environment variables, which the runner sets for nodes it starts.
struct NodeArgs {
    std::string name;
    std::string controller;
    std::optional<NodeKind> kind;
    std::chrono::milliseconds timeout{30'000};
    std::string token_file;  // "" if not given
};
// Throws std::invalid_argument with a usage message.
NodeArgs parse_node_args(int argc, const char* const* argv);

// Async routers: application on this thread, Delegate on its own. Others: Delegate here.
int run_delegate(Delegate& delegate);

// Run `router` as a node to the end of the run; returns the exit code for main() to return.
// CURVE comes from curve_from_env(), the token from token_from_env(--token-file). A usage error
// (or an unreadable key or token file) is printed and returns 1.
int run_node(Router& router, int argc, const char* const* argv);

}  // namespace blacklion
