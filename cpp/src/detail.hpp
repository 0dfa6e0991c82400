// Internal helpers of the library (not installed): messages, and the `unix` transport's control
// link with the spin-then-block waiting of src/blacklion/transports/unix.py.
#pragma once

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <cxxabi.h>
#include <exception>
#include <functional>
#include <iostream>
#include <memory>
#include <poll.h>
#include <sched.h>
#include <stdexcept>
#include <string>
#include <sys/socket.h>
#include <sys/un.h>
#include <system_error>
#include <thread>
#include <typeinfo>
#include <unistd.h>

namespace blacklion::detail {

// "std::runtime_error: boom" (the C++ analogue of Python's "RuntimeError: boom").
inline std::string describe(const std::exception& e) {
    const char* mangled = typeid(e).name();
    int status = 0;
    std::unique_ptr<char, void (*)(void*)> name(
        abi::__cxa_demangle(mangled, nullptr, nullptr, &status), std::free);
    return std::string(status == 0 && name ? name.get() : mangled) + ": " + e.what();
}

// One line on stderr (the runner sends it to RUN_DIR/logs/<node>.log).
inline void log(const char* level, const std::string& text) {
    std::cerr << "blacklion.delegate " << level << " " << text << std::endl;
}

// --- waiting: spin, then block -----------------------------------------------------------

// The spin budget of a node in µs from BLACKLION_SPIN_US (the runner sets it from the
// scenario's controller.spin_us); 0 (never spin) if unset or not a number, at most 1 s.
inline double spin_us_from_env() {
    const char* v = std::getenv("BLACKLION_SPIN_US");
    if (!v || !*v) return 0.0;
    char* end = nullptr;
    double us = std::strtod(v, &end);
    if (end == v || !std::isfinite(us) || us < 0) return 0.0;
    return std::min(us, 1e6);
}

// Spin-then-block waiting that adapts like Linux's haltpoll governor (Python: Spinner in
// transports/unix.py): spin() polls up to the budget; a wait that spinning caught, or that
// ended within max of giving up, keeps the full budget; a longer one halves it (down to max/64),
// so a waiter whose messages come late stops burning CPU. max = 0: never spin.
class Spinner {
  public:
    using Clock = std::chrono::steady_clock;

    explicit Spinner(double max_us)
        : max_(static_cast<std::int64_t>(std::clamp(max_us, 0.0, 1e6) * 1000.0)), budget_(max_) {}

    // Call ready() until it is true (true) or the budget is spent (false: the caller now
    // blocks, then calls blocked()), yielding the CPU between tries.
    template <class Ready>
    bool spin(Ready&& ready) {
        if (max_.count() == 0) return false;
        const auto end = Clock::now() + budget_;
        while (true) {
            if (ready()) {
                budget_ = max_;
                return true;
            }
            const auto now = Clock::now();
            if (now >= end) {
                gave_up_ = now;
                return false;
            }
            sched_yield();
        }
    }

    // After a blocking wait that followed a failed spin: adapt the budget.
    void blocked() { blocked_at(Clock::now()); }
    void blocked_at(Clock::time_point now) {
        if (max_.count() == 0) return;
        if (now - gave_up_ <= max_) {
            budget_ = max_;  // a little more spinning would have caught it
        } else {
            budget_ = std::max(max_ / 64, budget_ / 2);
        }
    }

    std::chrono::nanoseconds max() const { return max_; }
    std::chrono::nanoseconds budget() const { return budget_; }
    Clock::time_point gave_up() const { return gave_up_; }

  private:
    std::chrono::nanoseconds max_, budget_;
    Clock::time_point gave_up_{};
};

// --- the unix transport's control link -------------------------------------------------------

inline constexpr const char* UNIX_SCHEME = "unix://";

inline bool is_unix_address(const std::string& address) {
    return address.rfind(UNIX_SCHEME, 0) == 0;
}

// The other end closed the link (or broke it).
struct LinkClosed : std::runtime_error {
    using std::runtime_error::runtime_error;
};

// Framing of the unix control link: a 4-byte big-endian length, then the frame.
inline std::string with_length(const std::string& data) {
    const auto n = static_cast<std::uint32_t>(data.size());
    std::string msg;
    msg.reserve(4 + data.size());
    msg.push_back(static_cast<char>(n >> 24));
    msg.push_back(static_cast<char>(n >> 16));
    msg.push_back(static_cast<char>(n >> 8));
    msg.push_back(static_cast<char>(n));
    msg += data;
    return msg;
}
// The length in a frame's 4-byte header.
inline std::uint32_t frame_length(const unsigned char* h) {
    return (std::uint32_t{h[0]} << 24) | (std::uint32_t{h[1]} << 16) | (std::uint32_t{h[2]} << 8) |
           std::uint32_t{h[3]};
}

// connect() did not succeed within the timeout.
struct ConnectFailed : std::runtime_error {
    using std::runtime_error::runtime_error;
};

// A node's end of the control link: a plain AF_UNIX stream socket (Python: UnixLink). Each
// message is a 4-byte big-endian length, then that many bytes: one ControlEnvelope frame, the
// bytes a DEALER would carry. recv() takes exactly one frame off the socket, so what was not
// read yet stays in the kernel and polling fd() never misses a queued frame.
class UnixLink {
  public:
    // Connect to the path after unix://, retrying while it does not exist or refuses (the
    // controller may not have bound yet, as with ZeroMQ's connect) for up to `timeout`;
    // `pause` runs between tries (default: 20 ms; it may throw to give up early).
    UnixLink(const std::string& address, std::chrono::milliseconds timeout,
             const std::function<void()>& pause = {})
        : address_(address) {
        if (!is_unix_address(address))
            throw std::invalid_argument("not a unix:// address: " + address);
        const std::string path = address.substr(std::strlen(UNIX_SCHEME));
        sockaddr_un sa{};
        sa.sun_family = AF_UNIX;
        if (path.empty() || path.size() >= sizeof sa.sun_path) {
            throw ConnectFailed("cannot connect to " + address + ": the path must be 1.." +
                                std::to_string(sizeof sa.sun_path - 1) + " bytes");
        }
        std::memcpy(sa.sun_path, path.data(), path.size());
        const auto deadline = std::chrono::steady_clock::now() + timeout;
        while (true) {
            fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
            if (fd_ < 0) throw std::system_error(errno, std::generic_category(), "socket");
            if (::connect(fd_, reinterpret_cast<const sockaddr*>(&sa), sizeof sa) == 0) break;
            const int err = errno;
            ::close(fd_);
            fd_ = -1;
            if ((err != ENOENT && err != ECONNREFUSED && err != EINTR && err != EAGAIN) ||
                std::chrono::steady_clock::now() >= deadline) {
                throw ConnectFailed("cannot connect to " + address + ": " + std::strerror(err));
            }
            if (pause) {
                pause();
            } else {
                std::this_thread::sleep_for(std::chrono::milliseconds(20));
            }
        }
    }
    ~UnixLink() {
        if (fd_ >= 0) ::close(fd_);
    }
    UnixLink(const UnixLink&) = delete;
    UnixLink& operator=(const UnixLink&) = delete;

    int fd() const { return fd_; }
    const std::string& address() const { return address_; }

    void send(const std::string& data) {
        const std::string msg = with_length(data);
        const char* p = msg.data();
        std::size_t left = msg.size();
        while (left) {
            const ssize_t r = ::send(fd_, p, left, MSG_NOSIGNAL);
            if (r < 0) {
                if (errno == EINTR) continue;
                if (errno == EPIPE || errno == ECONNRESET) throw closed("");
                throw std::system_error(errno, std::generic_category(), "send to " + address_);
            }
            p += r;
            left -= static_cast<std::size_t>(r);
        }
    }

    // A frame (or the end of the link) is waiting; never blocks.
    bool readable() const {
        char c;
        while (true) {
            if (::recv(fd_, &c, 1, MSG_PEEK | MSG_DONTWAIT) >= 0) return true;  // 0: the end
            if (errno == EINTR) continue;
            return errno != EAGAIN && errno != EWOULDBLOCK;  // an error is news too
        }
    }

    // One frame; blocks until it is all there. Throws LinkClosed at the end of the link.
    std::string recv() {
        unsigned char h[4];
        if (!read_exact(reinterpret_cast<char*>(h), 4)) throw closed("");
        const std::uint32_t n = frame_length(h);
        std::string body(n, '\0');
        if (n && !read_exact(body.data(), n)) throw closed(" mid-frame");
        return body;
    }

  private:
    LinkClosed closed(const char* how) const {
        return LinkClosed("controller at " + address_ + " closed the link" + how +
                          " (controller lost)");
    }

    // false: the link ended before n bytes came.
    bool read_exact(char* p, std::size_t n) {
        while (n) {
            const ssize_t r = ::recv(fd_, p, n, MSG_WAITALL);
            if (r == 0) return false;
            if (r < 0) {
                if (errno == EINTR) continue;
                if (errno == ECONNRESET) return false;
                throw std::system_error(errno, std::generic_category(), "recv from " + address_);
            }
            p += r;
            n -= static_cast<std::size_t>(r);
        }
        return true;
    }

    std::string address_;
    int fd_ = -1;
};

}  // namespace blacklion::detail
