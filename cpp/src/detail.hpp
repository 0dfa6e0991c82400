// Internal helpers of the library (not installed): messages, and the `unix` transport's control
// link with the spin-then-block waiting of src/blacklion/transports/unix.py.
#pragma once

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <cxxabi.h>
#include <exception>
#include <fcntl.h>
#include <functional>
#include <iostream>
#include <memory>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sched.h>
#include <stdexcept>
#include <string>
#include <sys/socket.h>
#include <sys/time.h>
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

// Whether a node speaks ZMTP itself over tcp and ipc (BLACKLION_ZMTP, default on; "0":
// libzmq's DEALER), as the controller does (src/blacklion/transports/zmtp.py, enabled()).
inline bool zmtp_enabled() {
    const char* v = std::getenv("BLACKLION_ZMTP");
    return !v || std::string(v) != "0";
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

// Framing of ZMTP 3.0 (tcp, ipc; src/blacklion/transports/zmtp.py): a flags byte, the size in
// one byte (or eight, big-endian, with LONG), then the body.
inline constexpr unsigned char ZMTP_LONG = 0x02, ZMTP_COMMAND = 0x04;
inline std::string zmtp_frame(const std::string& data, unsigned char flags = 0) {
    const std::uint64_t n = data.size();
    std::string msg;
    msg.reserve((n < 256 ? 2 : 9) + n);
    if (n < 256) {
        msg.push_back(static_cast<char>(flags));
        msg.push_back(static_cast<char>(n));
    } else {
        msg.push_back(static_cast<char>(flags | ZMTP_LONG));
        for (int b = 56; b >= 0; b -= 8)
            msg.push_back(static_cast<char>(n >> b));
    }
    return msg + data;
}
// The size in a LONG frame's 8 bytes after its flags.
inline std::uint64_t zmtp_long_size(const unsigned char* h) {
    std::uint64_t n = 0;
    for (int b = 0; b < 8; ++b)
        n = (n << 8) | h[b];
    return n;
}

// connect() did not succeed within the timeout.
struct ConnectFailed : std::runtime_error {
    using std::runtime_error::runtime_error;
};

// A node's end of the control link: a plain AF_UNIX stream socket (Python: UnixLink). Each
// message is a 4-byte big-endian length, then that many bytes: one Control frame (control.proto),
// the bytes a DEALER would carry. recv() takes exactly one frame off the socket, so what was not
// read yet stays in the kernel and polling fd() never misses a queued frame.
// A node's end of a control link on a plain stream socket, without libzmq:
//  - unix://PATH: the unix transport's framing, a 4-byte big-endian length and the frame;
//  - ipc://PATH and tcp://HOST:PORT: ZMTP 3.0 (ZeroMQ's wire protocol, NULL security) as a
//    DEALER, to the controller's own ZMTP endpoint (src/blacklion/transports/zmtp.py) or any
//    ZeroMQ ROUTER: a greeting and READY each way, then one frame per message.
// Written and read by the thread that has the frame: no I/O thread in between.
class UnixLink {
  public:
    // Connect, retrying while the socket does not exist or refuses (the controller may not
    // have bound yet, as with ZeroMQ's connect) for up to `timeout`; `pause` runs between
    // tries (default: 20 ms; it may throw to give up early). ZMTP: then the handshake.
    UnixLink(const std::string& address, std::chrono::milliseconds timeout,
             const std::function<void()>& pause = {})
        : address_(address) {
        const auto deadline = std::chrono::steady_clock::now() + timeout;
        sockaddr_storage ss{};
        socklen_t len = 0;
        if (is_unix_address(address) || address.rfind("ipc://", 0) == 0) {
            zmtp_ = !is_unix_address(address);
            const std::string path = address.substr(address.find("://") + 3);
            auto* sa = reinterpret_cast<sockaddr_un*>(&ss);
            sa->sun_family = AF_UNIX;
            if (path.empty() || path.size() >= sizeof sa->sun_path) {
                throw ConnectFailed("cannot connect to " + address + ": the path must be 1.." +
                                    std::to_string(sizeof sa->sun_path - 1) + " bytes");
            }
            std::memcpy(sa->sun_path, path.data(), path.size());
            if (path[0] == '@') sa->sun_path[0] = '\0';  // ZeroMQ's abstract-namespace form
            len = static_cast<socklen_t>(offsetof(sockaddr_un, sun_path) + path.size() +
                                         (path[0] == '@' ? 0 : 1));
        } else if (address.rfind("tcp://", 0) == 0) {
            zmtp_ = true;
            const std::string hp = address.substr(6);
            const auto colon = hp.rfind(':');
            if (colon == std::string::npos)
                throw ConnectFailed("cannot connect to " + address + ": no port");
            std::string host = hp.substr(0, colon);
            if (host.size() > 1 && host.front() == '[') host = host.substr(1, host.size() - 2);
            addrinfo hints{}, *res = nullptr;
            hints.ai_socktype = SOCK_STREAM;
            const int rc = ::getaddrinfo(host.c_str(), hp.substr(colon + 1).c_str(), &hints, &res);
            if (rc != 0 || !res)
                throw ConnectFailed("cannot connect to " + address + ": " + gai_strerror(rc));
            std::memcpy(&ss, res->ai_addr, res->ai_addrlen);
            len = res->ai_addrlen;
            ::freeaddrinfo(res);
        } else {
            throw std::invalid_argument("not a unix://, ipc:// or tcp:// address: " + address);
        }
        while (true) {
            fd_ = ::socket(ss.ss_family, SOCK_STREAM | SOCK_CLOEXEC, 0);
            if (fd_ < 0) throw std::system_error(errno, std::generic_category(), "socket");
            const int err = connect_until(reinterpret_cast<const sockaddr*>(&ss), len, deadline);
            if (err == 0) break;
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
        if (ss.ss_family != AF_UNIX) {
            const int one = 1;  // as libzmq: a Tock must not wait for Nagle
            (void)::setsockopt(fd_, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        }
        if (!zmtp_) return;
        try {
            handshake(deadline);
        } catch (const ConnectFailed&) {
            ::close(fd_);
            throw;
        } catch (const std::exception& e) {  // the end of the link, a timeout: no ZMTP peer
            ::close(fd_);
            throw ConnectFailed("cannot connect to " + address + ": no ZMTP handshake (" +
                                e.what() + ")");
        }
    }
    ~UnixLink() {
        if (fd_ >= 0) ::close(fd_);
    }
    UnixLink(const UnixLink&) = delete;
    UnixLink& operator=(const UnixLink&) = delete;

    int fd() const { return fd_; }
    const std::string& address() const { return address_; }
    bool zmtp() const { return zmtp_; }

    void send(const std::string& data) { write_all(zmtp_ ? zmtp_frame(data) : with_length(data)); }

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
    // ZMTP: a PING gets its PONG and other commands are skipped on the way.
    std::string recv() {
        if (!zmtp_) {
            unsigned char h[4];
            if (!read_exact(reinterpret_cast<char*>(h), 4)) throw closed("");
            const std::uint32_t n = frame_length(h);
            std::string body(n, '\0');
            if (n && !read_exact(body.data(), n)) throw closed(" mid-frame");
            return body;
        }
        while (true) {
            unsigned char flags = 0;
            std::string body = read_zmtp(flags);
            if (!(flags & ZMTP_COMMAND)) return body;
            command(body);
        }
    }

  private:
    // connect() that gives up at the deadline (a host that drops SYNs would hold a blocking
    // connect for the kernel's minutes): 0, or the errno (ETIMEDOUT at the deadline).
    int connect_until(const sockaddr* sa, socklen_t len,
                      std::chrono::steady_clock::time_point deadline) {
        const int flags = ::fcntl(fd_, F_GETFL);
        (void)::fcntl(fd_, F_SETFL, flags | O_NONBLOCK);
        int err = ::connect(fd_, sa, len) == 0 ? 0 : errno;
        while (err == EINPROGRESS || err == EINTR) {
            const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
                deadline - std::chrono::steady_clock::now());
            pollfd p{fd_, POLLOUT, 0};
            const int r = ::poll(&p, 1, static_cast<int>(std::max<long>(1, left.count())));
            if (r < 0 && errno == EINTR) continue;
            if (r == 0) {
                err = left.count() > 0 ? EINPROGRESS : ETIMEDOUT;
                continue;
            }
            socklen_t n = sizeof err;
            if (::getsockopt(fd_, SOL_SOCKET, SO_ERROR, &err, &n) < 0) err = errno;
        }
        (void)::fcntl(fd_, F_SETFL, flags);
        return err;
    }

    LinkClosed closed(const char* how) const {
        return LinkClosed("controller at " + address_ + " closed the link" + how +
                          " (controller lost)");
    }

    static std::string zmtp_command(const std::string& name, const std::string& data) {
        return zmtp_frame(std::string(1, static_cast<char>(name.size())) + name + data,
                          ZMTP_COMMAND);
    }

    void write_all(const std::string& msg) {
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

    std::string read_zmtp(unsigned char& flags) {
        unsigned char h[9];
        if (!read_exact(reinterpret_cast<char*>(h), 2)) throw closed("");
        flags = h[0];
        std::uint64_t n = h[1];
        if (flags & ZMTP_LONG) {
            if (!read_exact(reinterpret_cast<char*>(h + 2), 7)) throw closed(" mid-frame");
            n = zmtp_long_size(h + 1);
        }
        if (n > (std::uint64_t{1} << 32)) throw ConnectFailed(address_ + ": a frame too big");
        std::string body(n, '\0');
        if (n && !read_exact(body.data(), n)) throw closed(" mid-frame");
        return body;
    }

    void command(const std::string& body) {
        const std::size_t n = body.empty() ? 0 : static_cast<unsigned char>(body[0]);
        const std::string name = body.substr(1, n);
        if (name == "PING" && body.size() >= 3 + n)  // 2-byte TTL, then the context
            write_all(zmtp_command("PONG", body.substr(3 + n)));
    }

    // Greetings and READYs: this end's at once, then the peer's, which must be ZMTP 3+,
    // NULL, and a ROUTER.
    void handshake(std::chrono::steady_clock::time_point deadline) {
        std::string g(64, '\0');
        g[0] = '\xff';
        g[9] = '\x7f';
        g[10] = 3;
        std::memcpy(&g[12], "NULL", 4);
        std::string props;
        auto prop = [&](const std::string& k, const std::string& v) {
            props.push_back(static_cast<char>(k.size()));
            props += k;
            const auto l = static_cast<std::uint32_t>(v.size());
            for (int b = 24; b >= 0; b -= 8)
                props.push_back(static_cast<char>(l >> b));
            props += v;
        };
        prop("Socket-Type", "DEALER");
        prop("Identity", "");
        write_all(g + zmtp_command("READY", props));
        const auto left = deadline - std::chrono::steady_clock::now();
        const auto ms = std::max<long>(
            1000, std::chrono::duration_cast<std::chrono::milliseconds>(left).count());
        timeval tv{ms / 1000, (ms % 1000) * 1000};  // a silent peer is not a ZMTP one
        (void)::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
        auto fail = [&](const std::string& why) {
            return ConnectFailed("cannot connect to " + address_ + ": " + why);
        };
        std::string peer(64, '\0');
        if (!read_exact(peer.data(), 64)) throw closed(" in the ZMTP handshake");
        if (static_cast<unsigned char>(peer[0]) != 0xff || !(peer[9] & 1) || peer[10] < 3)
            throw fail("not a ZMTP 3 peer");
        if (peer.compare(12, 5, std::string("NULL\0", 5)) != 0)
            throw fail("the peer wants a security mechanism other than NULL (CURVE?)");
        unsigned char flags = 0;
        std::string ready = read_zmtp(flags);
        if (!(flags & ZMTP_COMMAND) || ready.size() < 6 || ready.compare(0, 6, "\x05READY") != 0)
            throw fail("no ZMTP READY from the peer");
        if (ready.find("ROUTER") == std::string::npos) throw fail("the peer is not a ROUTER");
        timeval none{0, 0};
        (void)::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &none, sizeof none);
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
    bool zmtp_ = false;
};

}  // namespace blacklion::detail
