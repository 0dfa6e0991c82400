// The machine's own floor under a lock-stepped run: what the operating system charges for the
// hand-overs of one tick, with processes that do nothing else (bench/ring.py, "flat-sat").
//
//   blacklion-handover-floor [--ticks N] [--nodes N] [--relay I] [--cpus C,C,...] [--spin]
//                            [--touch KB]
//
// A "controller" process and --nodes "node" processes, each on an AF_UNIX SOCK_SEQPACKET pair.
// One tick: the controller writes 64 bytes to every node and waits (poll) until each has
// answered; a node answers at once, except node --relay, which first hands the 64 bytes to a
// child process of its own and waits for it to answer (the SBC node ringing its flight
// software's doorbell). That is the flat-sat's star (scenarios/flatsat.toml: the spacecraft,
// the SBC node with its FSW, the ground) with no framework, no serialization and no work.
//
// --cpus pins the controller, then each node, then the relay's child (one CPU each, -1 =
// anywhere), as the scenario's CPU groups do. --spin: every wait polls without blocking and
// yields the CPU between tries (sched_yield) instead of sleeping in the kernel. --touch KB:
// each process reads KB of its own memory (every 64-byte line) once per tick, a stand-in for
// the working set a real node touches, to show what a wake-up into a cold cache costs.
// Prints one JSON line: {"ticks": N, "us_per_tick": X}.
#include <array>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <poll.h>
#include <sched.h>
#include <string>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>
#include <vector>

namespace {

constexpr std::size_t SIZE = 64;
bool spin = false;
std::vector<unsigned char> touched;  // --touch: memory each process reads once per tick
volatile unsigned sink;              // what touch() read: kept, so the reads are not optimized out

// Read every 64-byte line of ``touched`` (a stand-in for a node's working set per tick).
void touch() {
    unsigned sum = 0;
    for (std::size_t i = 0; i < touched.size(); i += 64)
        sum += touched[i];
    sink = sum;
}
cpu_set_t allowed;  // the CPUs this program was started with: where "-1" runs

void pin(int cpu) {
    cpu_set_t set;
    CPU_ZERO(&set);
    if (cpu >= 0) CPU_SET(cpu, &set);
    if (sched_setaffinity(0, sizeof set, cpu >= 0 ? &set : &allowed) != 0) {
        std::perror("sched_setaffinity");
        std::_Exit(2);
    }
}

// One message of SIZE bytes; false at the other end's close.
bool take(int fd, char* buf) {
    while (true) {
        ssize_t n = recv(fd, buf, SIZE, spin ? MSG_DONTWAIT : 0);
        if (n == static_cast<ssize_t>(SIZE)) return true;
        if (n == 0) return false;
        if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK) && spin) {
            sched_yield();
            continue;
        }
        if (n < 0 && errno == EINTR) continue;
        std::perror("recv");
        std::exit(2);
    }
}

void give(int fd, const char* buf) {
    if (send(fd, buf, SIZE, 0) != static_cast<ssize_t>(SIZE)) {
        std::perror("send");
        std::exit(2);
    }
}

// Answer every message on fd (through the relay's child first when there is one) until the
// other end closes; then close the child's link and wait for it to exit.
[[noreturn]] void serve(int fd, int child_fd) {
    std::array<char, SIZE> buf{};
    while (take(fd, buf.data())) {
        touch();
        if (child_fd >= 0) {
            give(child_fd, buf.data());
            if (!take(child_fd, buf.data())) break;
        }
        give(fd, buf.data());
    }
    if (child_fd >= 0) {
        close(child_fd);
        while (wait(nullptr) > 0) {
        }
    }
    std::_Exit(0);
}

// `text` as a whole integer, else a clear error naming the argument and exit 2.
long number(const std::string& flag, const std::string& text) {
    char* end = nullptr;
    errno = 0;
    const long v = std::strtol(text.c_str(), &end, 10);
    if (text.empty() || *end != '\0' || errno == ERANGE) {
        std::fprintf(stderr, "blacklion-handover-floor: %s: not an integer: '%s'\n", flag.c_str(),
                     text.c_str());
        std::exit(2);
    }
    return v;
}

std::vector<int> parse_cpus(const std::string& text) {
    std::vector<int> out;
    std::size_t at = 0;
    while (at <= text.size()) {
        std::size_t comma = text.find(',', at);
        if (comma == std::string::npos) comma = text.size();
        out.push_back(static_cast<int>(number("--cpus", text.substr(at, comma - at))));
        at = comma + 1;
    }
    return out;
}

}  // namespace

int main(int argc, char** argv) {
    long ticks = 20000, touch_kb = 0;
    int nodes = 3, relay = 1;
    std::vector<int> cpus;
    for (int i = 1; i < argc; ++i) {
        std::string a = argv[i];
        auto value = [&]() -> std::string {
            if (i + 1 >= argc) {
                std::fprintf(stderr, "blacklion-handover-floor: %s needs a value\n", a.c_str());
                std::exit(2);
            }
            return argv[++i];
        };
        if (a == "--ticks") {
            ticks = number(a, value());
        } else if (a == "--nodes") {
            nodes = static_cast<int>(number(a, value()));
        } else if (a == "--relay") {
            relay = static_cast<int>(number(a, value()));
        } else if (a == "--cpus") {
            cpus = parse_cpus(value());
        } else if (a == "--touch") {
            touch_kb = number(a, value());
        } else if (a == "--spin") {
            spin = true;
        } else {
            std::fprintf(stderr, "blacklion-handover-floor: unknown argument %s\n", a.c_str());
            return 2;
        }
    }
    if (ticks < 1 || nodes < 1) {
        std::fprintf(stderr, "blacklion-handover-floor: --ticks and --nodes must be >= 1\n");
        return 2;
    }
    if (touch_kb < 0 || touch_kb > (1L << 22)) {
        std::fprintf(stderr, "blacklion-handover-floor: --touch must be 0 to 4194304 KB\n");
        return 2;
    }
    touched.assign(static_cast<std::size_t>(touch_kb) * 1024, 1);
    // -1 where --cpus says nothing: the scheduler places that process
    auto cpu_of = [&](std::size_t i) { return i < cpus.size() ? cpus[i] : -1; };
    if (sched_getaffinity(0, sizeof allowed, &allowed) != 0) {
        std::perror("sched_getaffinity");
        return 2;
    }
    for (int c : cpus) {  // before any process is started: a bad CPU leaves none behind
        if (c >= CPU_SETSIZE || (c >= 0 && !CPU_ISSET(c, &allowed))) {
            std::fprintf(stderr,
                         "blacklion-handover-floor: --cpus: CPU %d is not one of this "
                         "process's\n",
                         c);
            return 2;
        }
    }

    std::vector<std::array<int, 2>> pairs(nodes);
    for (auto& p : pairs) {
        if (socketpair(AF_UNIX, SOCK_SEQPACKET, 0, p.data()) != 0) {
            std::perror("socketpair");
            return 2;
        }
    }
    for (int i = 0; i < nodes; ++i) {
        if (fork() != 0) continue;
        // the node keeps its own end only, so every end sees the other's close
        for (int j = 0; j < nodes; ++j) {
            close(pairs[j][0]);
            if (j != i) close(pairs[j][1]);
        }
        pin(cpu_of(1 + i));
        int child_fd = -1;
        if (i == relay) {
            int c[2];
            if (socketpair(AF_UNIX, SOCK_SEQPACKET, 0, c) != 0) {
                std::perror("socketpair");
                std::_Exit(2);
            }
            if (fork() == 0) {
                close(c[0]);
                close(pairs[i][1]);
                pin(cpu_of(1 + nodes));
                serve(c[1], -1);
            }
            close(c[1]);
            child_fd = c[0];
        }
        serve(pairs[i][1], child_fd);
    }
    for (auto& p : pairs)
        close(p[1]);
    pin(cpu_of(0));

    std::vector<pollfd> polled(nodes);
    for (int i = 0; i < nodes; ++i)
        polled[i] = {pairs[i][0], POLLIN, 0};
    std::array<char, SIZE> buf{};
    std::memset(buf.data(), 1, SIZE);
    auto t0 = std::chrono::steady_clock::now();
    for (long k = 0; k < ticks; ++k) {
        for (auto& p : pairs)
            give(p[0], buf.data());
        int answered = 0;
        while (answered < nodes) {
            int ready = poll(polled.data(), polled.size(), spin ? 0 : -1);
            if (ready == 0) {
                sched_yield();
                continue;
            }
            if (ready < 0) {
                if (errno == EINTR) continue;
                std::perror("poll");
                return 2;
            }
            for (auto& p : polled) {
                if (p.revents & POLLIN) {
                    if (!take(p.fd, buf.data())) return 2;
                    ++answered;
                }
            }
        }
    }
    double us =
        std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
    for (auto& p : pairs)
        close(p[0]);
    while (wait(nullptr) > 0) {
    }
    std::printf("{\"ticks\": %ld, \"us_per_tick\": %.3f}\n", ticks, us / ticks);
    return 0;
}
