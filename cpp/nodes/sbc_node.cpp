// blacklion-sbc-node: the single-board computer (SBC) of the flight computer. Runs the
// unmodified flight software (fsw/build/ppc/blacklion-fsw, 32-bit big-endian PowerPC) under
// qemu-ppc and routes its memory-mapped registers to and from Black Lion, doing what
// blacklion.fsw.board.Board does (fsw/README.md, "Board protocol").
//
// Each tick: the received sensors (blacklion.sim.v1.StarTrackerMeasurement x2, RateMeasurement)
// go into IOB3, the uplinked telecommands (blacklion.sim.v1.CcsdsPackets) into SBC.up_queue, all
// converted to big-endian explicitly; then the doorbell rings for exactly the FSW cycles that fit
// in the tick (cycle_hz * dt), each waited for on the ack pipe (no sleeps). After the cycles the
// wheel voltages (IOB1: wheels 1 and 3, IOB2: wheels 2 and 4) and the drained downlink queue are
// published at the next tick as blacklion.sim.v1.WheelVoltageCommand (`<node>.rw_voltage`) and
// blacklion.sim.v1.CcsdsPackets (`<node>.tm`), time-tagged with the tick they answer.
//
// Register addresses come from build/cpp/gen/fsw/datasheet_gen.h, generated from
// fsw/datasheet.toml by fsw/tools/gen_header.py at build time.
//
// Config (Initialize.config_json), defaults:
//   {"fsw": "fsw/build/ppc/blacklion-fsw", "emulator": ["qemu-ppc"], "cycle_hz": 10,
//    "star_trackers": ["sc.st1", "sc.st2"], "rate": "sc.imu", "uplink": ["tc.uplink"],
//    "regfile": "", "gdb_port": 0, "gdb_socket": "", "guest_base": 1099511627776}
//   ("" = a temporary file, removed at the end; emulator [] = native; gdb_port > 0 starts the
//   emulator as `qemu-ppc -g PORT` (qemu listens on every interface; gdb_socket = "PATH" uses
//   a Unix socket instead): the FSW waits for gdb before its first instruction;
//   guest_base: qemu-ppc's -B, where guest memory lies in the emulator's address space)
//
// Debugger (docs/debugging.md): while the run is halted, `blacklion ctl peek|poke sbc NAME`
// reads and writes registers by datasheet name (`SBC.cycle`, `IOB1.wheel1_voltage`,
// `SBC.up_queue[3]`; table generated from fsw/datasheet.toml: gen/fsw/registers_gen.h) and
// flight-software memory by symbol or address (`@fsw:u32`, `@fsw+4:u16`, `@0x100c1350:f64`),
// read from the ELF's symbol table and accessed through /proc/<emulator>/mem at guest_base +
// address, in the FSW's byte order (big-endian for the PowerPC build). The FSW is then blocked
// on its doorbell, so nothing races.
#include <cerrno>
#include <charconv>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fcntl.h>
#include <fstream>
#include <map>
#include <optional>
#include <poll.h>
#include <signal.h>
#include <sstream>
#include <stdexcept>
#include <string>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>
#include <vector>

#include <nlohmann/json.hpp>

#include <blacklion/delegate.hpp>

#include "blacklion/sim/v1/spacecraft.pb.h"
#include "detail.hpp"
#include "fsw/datasheet_gen.h"
#include "fsw/registers_gen.h"

namespace {

namespace sim = blacklion::sim::v1;

std::runtime_error sys_error(const std::string& what) {
    return std::runtime_error(what + ": " + std::strerror(errno));
}

// The register file: big-endian, whatever the host is.
class Registers {
  public:
    void map(int fd) {
        void* p = mmap(nullptr, BL_REGFILE_BYTES, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
        if (p == MAP_FAILED) throw sys_error("mmap register file");
        base_ = static_cast<volatile std::uint8_t*>(p);
    }
    void unmap() {
        if (base_ != nullptr) munmap(const_cast<std::uint8_t*>(base_), BL_REGFILE_BYTES);
        base_ = nullptr;
    }
    void put_be(std::uint32_t addr, std::uint64_t v, unsigned bytes) {
        check(addr, bytes);
        for (unsigned i = 0; i < bytes; ++i) {
            base_[addr + i] = static_cast<std::uint8_t>(v >> (8 * (bytes - 1 - i)));
        }
    }
    std::uint64_t get_be(std::uint32_t addr, unsigned bytes) const {
        check(addr, bytes);
        std::uint64_t v = 0;
        for (unsigned i = 0; i < bytes; ++i)
            v = (v << 8) | base_[addr + i];
        return v;
    }
    void u16(std::uint32_t addr, std::uint16_t v) { put_be(addr, v, 2); }
    void u32(std::uint32_t addr, std::uint32_t v) { put_be(addr, v, 4); }
    void i64(std::uint32_t addr, std::int64_t v) { put_be(addr, static_cast<std::uint64_t>(v), 8); }
    void f64(std::uint32_t addr, double v) {
        std::uint64_t bits;
        std::memcpy(&bits, &v, 8);
        put_be(addr, bits, 8);
    }
    std::uint32_t u32(std::uint32_t addr) const {
        return static_cast<std::uint32_t>(get_be(addr, 4));
    }
    float f32(std::uint32_t addr) const {
        const auto bits = static_cast<std::uint32_t>(get_be(addr, 4));
        float v;
        std::memcpy(&v, &bits, 4);
        return v;
    }
    void bytes_in(std::uint32_t addr, const std::string& b) {
        check(addr, b.size());
        for (std::size_t i = 0; i < b.size(); ++i)
            base_[addr + i] = static_cast<std::uint8_t>(b[i]);
    }
    std::string bytes_out(std::uint32_t addr, std::uint32_t n) const {
        check(addr, n);
        std::string b(n, '\0');
        for (std::uint32_t i = 0; i < n; ++i)
            b[i] = static_cast<char>(base_[addr + i]);
        return b;
    }

  private:
    void check(std::uint64_t addr, std::uint64_t n) const {
        if (base_ == nullptr || addr + n > BL_REGFILE_BYTES) {
            throw std::out_of_range("register access outside the register file");
        }
    }
    volatile std::uint8_t* base_ = nullptr;
};

// --- debugger helpers: typed values, the FSW's symbols ------------------------------------

unsigned type_bytes(const std::string& t) {
    if (t == "u8") return 1;
    if (t == "u16") return 2;
    if (t == "u32" || t == "i32" || t == "f32") return 4;
    if (t == "u64" || t == "i64" || t == "f64") return 8;
    return 0;
}

// Raw bits (already assembled from the bytes) -> text, by datasheet type.
std::string bits_text(std::uint64_t bits, const std::string& t) {
    if (t == "f32") {
        const auto b = static_cast<std::uint32_t>(bits);
        float f;
        std::memcpy(&f, &b, 4);
        char buf[32];
        auto r = std::to_chars(buf, buf + sizeof buf, f);
        return std::string(buf, r.ptr);
    }
    if (t == "f64") {
        double d;
        std::memcpy(&d, &bits, 8);
        return blacklion::variable_text(d);
    }
    if (t == "i32") return std::to_string(static_cast<std::int32_t>(bits));
    if (t == "i64") return std::to_string(static_cast<std::int64_t>(bits));
    return std::to_string(bits);
}

// Text -> raw bits, by datasheet type; blacklion::BadValue if it is not one.
std::uint64_t text_bits(const std::string& text, const std::string& t) {
    if (t == "f32") {
        const float f = static_cast<float>(blacklion::parse_double(text));
        std::uint32_t b;
        std::memcpy(&b, &f, 4);
        return b;
    }
    if (t == "f64") {
        const double d = blacklion::parse_double(text);
        std::uint64_t b;
        std::memcpy(&b, &d, 8);
        return b;
    }
    const unsigned n = type_bytes(t);
    if (t[0] == 'i') {
        const long long v = blacklion::parse_int(text);
        if (n == 4 && (v < INT32_MIN || v > INT32_MAX)) throw blacklion::BadValue(text);
        return static_cast<std::uint64_t>(v) & (n == 8 ? ~0ull : 0xFFFFFFFFull);
    }
    const unsigned long long v = blacklion::parse_uint(text);
    if (n < 8 && v >> (8 * n)) throw blacklion::BadValue(text);
    return v;
}

// The flight software's ELF: byte order, position independence and the symbol table.
struct Elf {
    bool big_endian = true;
    bool pie = false;
    std::map<std::string, std::pair<std::uint64_t, std::uint64_t>> symbols;  // name -> addr, size

    static Elf read(const std::string& path) {
        std::ifstream f(path, std::ios::binary);
        if (!f) throw std::runtime_error(path + ": cannot read the FSW's ELF");
        const std::string b((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
        if (b.size() < 64 || b.compare(0, 4,
                                       "\x7f"
                                       "ELF") != 0) {
            throw std::runtime_error(path + ": not an ELF file");
        }
        Elf e;
        const bool is64 = b[4] == 2;
        e.big_endian = b[5] == 2;
        auto rd = [&](std::size_t off, unsigned n) -> std::uint64_t {
            if (off + n > b.size()) throw std::runtime_error(path + ": truncated ELF");
            std::uint64_t v = 0;
            for (unsigned i = 0; i < n; ++i) {
                const auto byte =
                    static_cast<std::uint8_t>(b[off + (e.big_endian ? i : n - 1 - i)]);
                v = (v << 8) | byte;
            }
            return v;
        };
        e.pie = rd(0x10, 2) == 3;  // ET_DYN
        const std::uint64_t shoff = is64 ? rd(0x28, 8) : rd(0x20, 4);
        const unsigned shentsize = static_cast<unsigned>(rd(is64 ? 0x3A : 0x2E, 2));
        const unsigned shnum = static_cast<unsigned>(rd(is64 ? 0x3C : 0x30, 2));
        auto sh = [&](unsigned i, unsigned field) -> std::uint64_t {  // 0 type 1 off 2 size 3 link
            const std::size_t h = shoff + static_cast<std::size_t>(i) * shentsize;
            static const unsigned off32[] = {0x04, 0x10, 0x14, 0x18};
            static const unsigned off64[] = {0x04, 0x18, 0x20, 0x28};
            const unsigned n = field == 0 || field == 3 || !is64 ? 4 : 8;
            return rd(h + (is64 ? off64[field] : off32[field]), n);
        };
        for (unsigned i = 0; i < shnum; ++i) {
            if (sh(i, 0) != 2) continue;  // SHT_SYMTAB
            const std::uint64_t off = sh(i, 1), size = sh(i, 2);
            const unsigned link = static_cast<unsigned>(sh(i, 3));
            const std::uint64_t stroff = sh(link, 1);
            const unsigned ent = is64 ? 24 : 16;
            for (std::uint64_t p = off; p + ent <= off + size; p += ent) {
                const std::uint64_t name = rd(p, 4);
                const std::uint64_t value = is64 ? rd(p + 8, 8) : rd(p + 4, 4);
                const std::uint64_t sz = is64 ? rd(p + 16, 8) : rd(p + 8, 4);
                const unsigned type = static_cast<unsigned>(rd(p + (is64 ? 4 : 12), 1)) & 0xF;
                if (type != 1 && type != 2) continue;  // STT_OBJECT, STT_FUNC
                const char* nm = b.c_str() + stroff + name;
                if (stroff + name >= b.size() || !*nm) continue;
                e.symbols.emplace(nm, std::make_pair(value, sz));  // the first of a name wins
            }
        }
        return e;
    }
};

class SbcRouter : public blacklion::Router {
  public:
    ~SbcRouter() override { stop(); }

    void initialize(const blacklion::NodeContext& ctx) override {
        signal(SIGPIPE, SIG_IGN);  // a dead FSW shows as a failed write, not a signal
        const auto cfg = nlohmann::json::parse(ctx.config_json);
        if (!cfg.is_object()) throw std::invalid_argument("config must be a JSON object");
        static const std::vector<std::string> known = {
            "fsw",    "emulator", "cycle_hz", "star_trackers", "rate",
            "uplink", "regfile",  "gdb_port", "gdb_socket",    "guest_base"};
        for (const auto& item : cfg.items()) {
            bool ok = false;
            for (const auto& k : known)
                ok = ok || item.key() == k;
            if (!ok) {
                throw std::invalid_argument("config." + item.key() +
                                            ": unknown key (known: cycle_hz, emulator, fsw, "
                                            "gdb_port, gdb_socket, guest_base, rate, regfile, "
                                            "star_trackers, "
                                            "uplink)");
            }
        }
        const std::string fsw = cfg.value("fsw", std::string("fsw/build/ppc/blacklion-fsw"));
        auto emulator = cfg.value("emulator", std::vector<std::string>{"qemu-ppc"});
        fsw_ = fsw;
        emulated_ = !emulator.empty();
        const long long gdb_port = cfg.value("gdb_port", 0LL);
        if (gdb_port < 0 || gdb_port > 65535) {
            throw std::invalid_argument("config.gdb_port must be 0 (off) or a TCP port");
        }
        const std::string gdb_socket = cfg.value("gdb_socket", std::string());
        if (gdb_port && !gdb_socket.empty()) {
            throw std::invalid_argument("config: give gdb_port or gdb_socket, not both");
        }
        guest_base_ = cfg.value("guest_base", 0x10000000000ULL);
        if (guest_base_ % 65536) {
            throw std::invalid_argument("config.guest_base must be a multiple of 65536");
        }
        if (emulated_) {                            // qemu-user options go before the program
            if (gdb_port || !gdb_socket.empty()) {  // qemu's gdb stub: TCP port or Unix socket
                emulator.push_back("-g");
                emulator.push_back(gdb_port ? std::to_string(gdb_port) : gdb_socket);
            }
            std::ostringstream b;
            b << "0x" << std::hex << guest_base_;
            emulator.push_back("-B");
            emulator.push_back(b.str());
        } else if (gdb_port || !gdb_socket.empty()) {
            throw std::invalid_argument("config.gdb_port needs the emulator (qemu-ppc -g)");
        }
        hz_ = cfg.value("cycle_hz", static_cast<long long>(BL_CYCLE_HZ));
        if (hz_ <= 0) throw std::invalid_argument("config.cycle_hz must be > 0");
        heads_ = cfg.value("star_trackers", std::vector<std::string>{"sc.st1", "sc.st2"});
        if (heads_.size() > 2) throw std::invalid_argument("config.star_trackers: at most 2");
        rate_ = cfg.value("rate", std::string("sc.imu"));
        for (const auto& n : heads_)
            want<sim::StarTrackerMeasurement>(n);
        if (!rate_.empty()) want<sim::RateMeasurement>(rate_);
        for (const auto& n : cfg.value("uplink", std::vector<std::string>{"tc.uplink"})) {
            want<sim::CcsdsPackets>(n);
        }
        volts_name_ = ctx.name + ".rw_voltage";
        tm_name_ = ctx.name + ".tm";
        provide<sim::WheelVoltageCommand>(volts_name_);
        provide<sim::CcsdsPackets>(tm_name_);
        start_ns_ = ctx.start_time_ns;

        // the register file, as Datasheet.new_register_file: zeros, magic and version
        regfile_ = cfg.value("regfile", std::string());
        if (regfile_.empty()) {
            const char* tmp = std::getenv("TMPDIR");
            std::string tmpl = std::string(tmp && *tmp ? tmp : "/tmp") + "/blacklion-sbc-XXXXXX";
            std::vector<char> buf(tmpl.begin(), tmpl.end());
            buf.push_back('\0');
            reg_fd_ = mkstemp(buf.data());
            if (reg_fd_ < 0) throw sys_error("mkstemp " + tmpl);
            regfile_ = buf.data();
            remove_regfile_ = true;
        } else {
            reg_fd_ = open(regfile_.c_str(), O_RDWR | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
            if (reg_fd_ < 0) throw sys_error("open " + regfile_);
        }
        if (ftruncate(reg_fd_, BL_REGFILE_BYTES) != 0) throw sys_error("ftruncate " + regfile_);
        regs_.map(reg_fd_);
        regs_.u32(BL_SBC_MAGIC_ADDR, BL_BOARD_MAGIC);
        regs_.u16(BL_SBC_VERSION_ADDR, BL_BOARD_VERSION);

        launch(emulator, fsw);
    }

    std::vector<blacklion::Publication> route_out(std::int64_t) override {
        if (!have_out_) return {};
        return {blacklion::Publication::of(volts_name_, volts_),
                blacklion::Publication::of(tm_name_, tm_)};
    }

    void route_in(const std::string& name, const blacklion::Message& m) override {
        const Clock in(phase_ns_[kRouteIn]);
        for (std::size_t h = 0; h < heads_.size(); ++h) {
            if (name == heads_[h]) {
                st_[h] = m.as<sim::StarTrackerMeasurement>();
                return;
            }
        }
        if (name == rate_) {
            rate_msg_ = m.as<sim::RateMeasurement>();
            return;
        }
        const auto packets = m.as<sim::CcsdsPackets>();  // kept alive over the loop
        for (const auto& p : packets.packet())
            up_.push_back(p);
    }

    void step(std::int64_t t_ns, std::int64_t dt_ns) override {
        ++ticks_;
        {
            const Clock c(phase_ns_[kSensors]);
            write_sensors();
        }
        // exactly the cycles whose start falls in [t, t + dt): floor((t + dt - t0) hz) - done
        const auto end = static_cast<__int128>(t_ns + dt_ns - start_ns_) * hz_;
        const auto due = static_cast<std::uint64_t>(end / 1000000000);
        sim::CcsdsPackets tm;
        tm.set_time_tag_ns(t_ns);
        while (cycles_ < due)
            cycle(tm);
        const Clock c(phase_ns_[kOutputs]);
        volts_.Clear();
        volts_.set_time_tag_ns(t_ns);
        volts_.add_voltage_v(regs_.f32(BL_IOB1_WHEEL1_VOLTAGE_ADDR));
        volts_.add_voltage_v(regs_.f32(BL_IOB2_WHEEL2_VOLTAGE_ADDR));
        volts_.add_voltage_v(regs_.f32(BL_IOB1_WHEEL3_VOLTAGE_ADDR));
        volts_.add_voltage_v(regs_.f32(BL_IOB2_WHEEL4_VOLTAGE_ADDR));
        tm_ = std::move(tm);
        have_out_ = true;
    }

    void finish(const std::string&) override {
        stop();
        if (ticks_ > 0) {  // where the node's own time went (docs/flatsat.md, "Performance")
            const double n = static_cast<double>(ticks_);
            std::fprintf(stderr,
                         "sbc: %llu ticks, %llu FSW cycles; mean us per tick: route_in %.1f, "
                         "sensors to IOB3 %.1f, FSW cycles (queues, doorbell to ack, downlink) "
                         "%.1f, outputs %.1f\n",
                         static_cast<unsigned long long>(ticks_),
                         static_cast<unsigned long long>(cycles_), phase_ns_[kRouteIn] / n / 1e3,
                         phase_ns_[kSensors] / n / 1e3, phase_ns_[kCycles] / n / 1e3,
                         phase_ns_[kOutputs] / n / 1e3);
        }
    }

    // --- debugger: registers by datasheet name, FSW memory by symbol or address ------------

    std::pair<std::string, std::string> peek(const std::string& name) override {
        if (!name.empty() && name[0] == '@') {
            const Mem m = memory(name);
            return {m.type, bits_text(mem_get(m), m.type)};
        }
        const Reg r = reg(name);
        if (r.whole) {
            std::string hex;
            static const char* digits = "0123456789abcdef";
            for (unsigned char c : regs_.bytes_out(r.addr, r.bytes * r.count)) {
                hex += digits[c >> 4];
                hex += digits[c & 15];
            }
            return {std::string(r.type) + "[" + std::to_string(r.count) + "]", hex};
        }
        return {r.type, bits_text(regs_.get_be(r.addr, r.bytes), r.type)};
    }

    std::pair<std::string, std::string> poke(const std::string& name,
                                             const std::string& value) override {
        std::uint64_t bits;
        std::string type;
        try {
            if (!name.empty() && name[0] == '@') {
                const Mem m = memory(name);
                type = m.type;
                bits = text_bits(value, m.type);
                mem_put(m, bits);
            } else {
                const Reg r = reg(name);
                type = r.type;
                if (r.whole) {
                    throw blacklion::VariableError("register " + name + " is an array: poke " +
                                                   name + "[i]");
                }
                bits = text_bits(value, r.type);
                regs_.put_be(r.addr, bits, r.bytes);
            }
        } catch (const blacklion::BadValue&) {
            throw blacklion::VariableError(blacklion::bad_value_message(name, type, value));
        }
        return peek(name);
    }

    std::vector<blacklion::VariableInfo> list_variables() override {
        std::vector<blacklion::VariableInfo> out;
        for (const auto& r : BL_REGISTERS) {
            if (r.count == 1) {
                const unsigned n = type_bytes(r.type);
                out.push_back({r.name, r.type, bits_text(regs_.get_be(r.addr, n), r.type), true});
            } else {
                out.push_back({r.name, std::string(r.type) + "[" + std::to_string(r.count) + "]",
                               "(peek " + std::string(r.name) + " or " + r.name + "[i])", true});
            }
        }
        return out;
    }

  private:
    struct Reg {
        std::uint32_t addr;
        unsigned bytes;
        const char* type;
        std::uint32_t count;
        bool whole;  // an array without [i]
    };

    // DEVICE.register or DEVICE.register[i] (an array element).
    Reg reg(const std::string& name) const {
        std::string base = name;
        std::optional<unsigned long> index;
        if (auto lb = name.find('['); lb != std::string::npos && name.back() == ']') {
            base = name.substr(0, lb);
            try {
                index = std::stoul(name.substr(lb + 1, name.size() - lb - 2));
            } catch (const std::exception&) {
                throw blacklion::VariableError("bad index in '" + name + "'");
            }
        }
        for (const auto& r : BL_REGISTERS) {
            if (base != r.name) continue;
            const unsigned n = type_bytes(r.type);
            if (!index) return {r.addr, n, r.type, r.count, r.count > 1};
            if (r.count == 1 || *index >= r.count) {
                throw blacklion::VariableError("register " + base + " has " +
                                               std::to_string(r.count) + " element(s)");
            }
            return {static_cast<std::uint32_t>(r.addr + *index * n), n, r.type, 1, false};
        }
        throw blacklion::VariableError(
            "no variable '" + name +
            "' (registers by datasheet name, e.g. SBC.cycle, IOB1.wheel1_voltage, "
            "SBC.up_queue[0]; FSW memory as @symbol[+offset][:type] or @0xaddress[:type]; "
            "blacklion ctl vars lists the registers)");
    }

    struct Mem {
        std::uint64_t addr;  // in the FSW's address space
        std::string type;
    };

    // @symbol[+offset][:type] or @address[:type]; type default: by the symbol's size, else u32.
    Mem memory(const std::string& spec) {
        std::string s = spec.substr(1), type;
        if (auto c = s.rfind(':'); c != std::string::npos) {
            type = s.substr(c + 1);
            s = s.substr(0, c);
            if (!type_bytes(type)) {
                throw blacklion::VariableError("unknown type '" + type +
                                               "' (u8 u16 u32 u64 i32 i64 f32 f64)");
            }
        }
        std::uint64_t off = 0;
        if (auto plus = s.find('+'); plus != std::string::npos) {
            try {
                off = blacklion::parse_uint(s.substr(plus + 1));
            } catch (const blacklion::BadValue&) {
                throw blacklion::VariableError("bad offset in '" + spec + "'");
            }
            s = s.substr(0, plus);
        }
        std::uint64_t addr = 0, size = 0;
        if (!s.empty() && std::isdigit(static_cast<unsigned char>(s[0]))) {
            try {
                addr = blacklion::parse_uint(s);
            } catch (const blacklion::BadValue&) {
                throw blacklion::VariableError("bad address in '" + spec + "'");
            }
        } else {
            if (!elf_) elf_ = Elf::read(fsw_);
            auto it = elf_->symbols.find(s);
            if (it == elf_->symbols.end()) {
                throw blacklion::VariableError("no symbol '" + s + "' in " + fsw_);
            }
            addr = it->second.first;
            size = it->second.second;
        }
        if (type.empty()) {
            type = size == 1 ? "u8" : size == 2 ? "u16" : size == 8 ? "u64" : "u32";
        }
        return {addr + off, type};
    }

    int mem_fd() {
        if (child_ <= 0) throw blacklion::VariableError("the FSW is not running");
        if (mem_fd_ >= 0) return mem_fd_;
        if (!elf_) elf_ = Elf::read(fsw_);
        if (emulated_) {
            mem_base_ = guest_base_;
        } else if (elf_->pie) {  // native PIE: where the kernel put it
            std::ifstream maps("/proc/" + std::to_string(child_) + "/maps");
            std::string line;
            while (std::getline(maps, line)) {
                unsigned long long lo = 0, offset = 1;
                char perms[8] = {0};
                if (std::sscanf(line.c_str(), "%llx-%*x %7s %llx", &lo, perms, &offset) == 3 &&
                    offset == 0 && line.find(fsw_name()) != std::string::npos) {
                    mem_base_ = lo;
                    break;
                }
            }
        }
        mem_fd_ = open(("/proc/" + std::to_string(child_) + "/mem").c_str(), O_RDWR | O_CLOEXEC);
        if (mem_fd_ < 0) throw sys_error("open /proc/" + std::to_string(child_) + "/mem");
        return mem_fd_;
    }

    std::string fsw_name() const {
        auto slash = fsw_.rfind('/');
        return slash == std::string::npos ? fsw_ : fsw_.substr(slash + 1);
    }

    std::uint64_t mem_get(const Mem& m) {
        const unsigned n = type_bytes(m.type);
        std::uint8_t buf[8];
        const int fd = mem_fd();
        if (pread(fd, buf, n, static_cast<off_t>(mem_base_ + m.addr)) != static_cast<ssize_t>(n)) {
            throw blacklion::VariableError(mem_error("read", m.addr));
        }
        std::uint64_t v = 0;
        for (unsigned i = 0; i < n; ++i)
            v = (v << 8) | buf[elf_->big_endian ? i : n - 1 - i];
        return v;
    }

    void mem_put(const Mem& m, std::uint64_t v) {
        const unsigned n = type_bytes(m.type);
        std::uint8_t buf[8];
        for (unsigned i = 0; i < n; ++i)
            buf[elf_->big_endian ? n - 1 - i : i] = static_cast<std::uint8_t>(v >> (8 * i));
        const int fd = mem_fd();
        if (pwrite(fd, buf, n, static_cast<off_t>(mem_base_ + m.addr)) != static_cast<ssize_t>(n)) {
            throw blacklion::VariableError(mem_error("write", m.addr));
        }
    }

    std::string mem_error(const char* what, std::uint64_t addr) const {
        std::ostringstream o;
        o << "cannot " << what << " FSW memory at 0x" << std::hex << addr << ": "
          << std::strerror(errno);
        return o.str();
    }

    void launch(const std::vector<std::string>& emulator, const std::string& fsw) {
        int bell[2], ack[2];
        if (pipe2(bell, O_CLOEXEC) != 0 || pipe2(ack, O_CLOEXEC) != 0) throw sys_error("pipe");
        std::vector<std::string> args = emulator;
        args.push_back(fsw);
        for (const auto& a :
             {std::string("--regs"), regfile_, std::string("--doorbell"), std::to_string(bell[0]),
              std::string("--ack"), std::to_string(ack[1])}) {
            args.push_back(a);
        }
        std::vector<char*> argv;
        for (auto& a : args)
            argv.push_back(a.data());
        argv.push_back(nullptr);
        const pid_t parent = getpid();
        child_ = fork();
        if (child_ < 0) throw sys_error("fork");
        if (child_ == 0) {
            // the emulator dies with this node, whatever way the node ends
            prctl(PR_SET_PDEATHSIG, SIGKILL);
            if (getppid() != parent) _exit(127);
            fcntl(bell[0], F_SETFD, 0);
            fcntl(ack[1], F_SETFD, 0);
            execvp(argv[0], argv.data());
            const std::string msg = std::string("exec ") + argv[0] + ": " + std::strerror(errno);
            (void)!write(2, msg.data(), msg.size());
            _exit(127);
        }
        close(bell[0]);
        close(ack[1]);
        bell_ = bell[1];
        ack_ = ack[0];
        fcntl(ack_, F_SETFL, fcntl(ack_, F_GETFL) | O_NONBLOCK);  // read after poll, or spinning
    }

    void write_sensors() {
        static const std::uint32_t valid[2] = {BL_IOB3_ST1_VALID_ADDR, BL_IOB3_ST2_VALID_ADDR};
        static const std::uint32_t tag[2] = {BL_IOB3_ST1_TIME_TAG_NS_ADDR,
                                             BL_IOB3_ST2_TIME_TAG_NS_ADDR};
        static const std::uint32_t sigma[2] = {BL_IOB3_ST1_SIGMA_BN_ADDR,
                                               BL_IOB3_ST2_SIGMA_BN_ADDR};
        for (int h = 0; h < 2; ++h) {
            const auto& m = st_[h];
            regs_.u32(valid[h], m.valid() ? 1u : 0u);
            regs_.i64(tag[h], m.time_tag_ns());
            regs_.f64(sigma[h], m.sigma_bn().x());
            regs_.f64(sigma[h] + 8, m.sigma_bn().y());
            regs_.f64(sigma[h] + 16, m.sigma_bn().z());
        }
        regs_.u32(BL_IOB3_RATE_VALID_ADDR, rate_msg_.valid() ? 1u : 0u);
        regs_.i64(BL_IOB3_RATE_TIME_TAG_NS_ADDR, rate_msg_.time_tag_ns());
        regs_.f64(BL_IOB3_RATE_OMEGA_B_RAD_S_ADDR, rate_msg_.omega_pn_p_rad_s().x());
        regs_.f64(BL_IOB3_RATE_OMEGA_B_RAD_S_ADDR + 8, rate_msg_.omega_pn_p_rad_s().y());
        regs_.f64(BL_IOB3_RATE_OMEGA_B_RAD_S_ADDR + 16, rate_msg_.omega_pn_p_rad_s().z());
        // sensors are held for one tick's cycles; the next tick brings fresh ones
        for (auto& m : st_)
            m.Clear();
        rate_msg_.Clear();
    }

    void cycle(sim::CcsdsPackets& tm) {
        const Clock timed(phase_ns_[kCycles]);
        const std::uint64_t k = cycles_;
        regs_.u32(BL_SBC_CYCLE_ADDR, static_cast<std::uint32_t>(k));
        regs_.u32(BL_SBC_MET_SECONDS_ADDR, static_cast<std::uint32_t>(k / hz_));
        regs_.u16(BL_SBC_MET_SUBSECONDS_ADDR, static_cast<std::uint16_t>((k % hz_) * 65536 / hz_));
        // whole packets that fit in the uplink queue; the rest wait for the next cycle
        if (!up_.empty() && regs_.u32(BL_SBC_UP_BYTES_ADDR) == 0) {
            std::string q;
            std::size_t used = 0;
            while (used < up_.size() && q.size() + up_[used].size() <= BL_SBC_UP_QUEUE_BYTES) {
                q += up_[used++];
            }
            if (used == 0) {  // larger than the queue: drop it (the FSW could never read it)
                used = 1;
            }
            up_.erase(up_.begin(), up_.begin() + static_cast<std::ptrdiff_t>(used));
            if (!q.empty()) {
                regs_.bytes_in(BL_SBC_UP_QUEUE_ADDR, q);
                regs_.u32(BL_SBC_UP_BYTES_ADDR, static_cast<std::uint32_t>(q.size()));
            }
        }
        const char c = 'c';
        char a = 0;
        if (write(bell_, &c, 1) != 1) throw sys_error("the FSW stopped (doorbell)");
        // spin (BLACKLION_SPIN_US) for the ack before blocking: the FSW's cycle is ~100 µs of
        // emulated CPU, and waking this process from a blocking read costs as much again
        ssize_t r = -1;
        const bool caught = ack_spinner_.spin([&] {
            r = read(ack_, &a, 1);
            return r >= 0 || (errno != EAGAIN && errno != EINTR);
        });
        if (!caught) {
            pollfd p{ack_, POLLIN, 0};
            do {
                r = poll(&p, 1, -1);
            } while (r < 0 && errno == EINTR);
            do {
                r = read(ack_, &a, 1);
            } while (r < 0 && errno == EINTR);
            ack_spinner_.blocked();
        }
        if (r != 1 || a != 'c') throw std::runtime_error("the FSW stopped: " + reap());
        ++cycles_;
        if (k == 0) check_first_cycle();
        // drain the downlink queue into whole packets
        const std::uint32_t n = regs_.u32(BL_SBC_DN_BYTES_ADDR);
        if (n > BL_SBC_DN_QUEUE_BYTES) throw std::runtime_error("SBC.dn_bytes out of range");
        const std::string dn = regs_.bytes_out(BL_SBC_DN_QUEUE_ADDR, n);
        regs_.u32(BL_SBC_DN_BYTES_ADDR, 0);
        std::size_t pos = 0;
        while (pos + 6 <= dn.size()) {
            const auto b4 = static_cast<std::uint8_t>(dn[pos + 4]);
            const auto b5 = static_cast<std::uint8_t>(dn[pos + 5]);
            const std::size_t len = ((static_cast<std::size_t>(b4) << 8) | b5) + 7;
            if (pos + len > dn.size()) break;
            tm.add_packet(dn.substr(pos, len));
            pos += len;
        }
    }

    // A flight software that acks the doorbell but does not keep this register map (another
    // board's addresses, the other byte order) would run on with zeros: after the first cycle
    // the FSW must have counted it in SBC.fsw_cycles, as fsw/datasheet.toml says it does.
    void check_first_cycle() {
        const std::uint32_t n = regs_.u32(BL_SBC_FSW_CYCLES_ADDR);
        if (n == 1) return;
        char got[32];
        std::snprintf(got, sizeof got, "%#x", n);
        throw std::runtime_error(
            std::string("the FSW acknowledged its first cycle but SBC.fsw_cycles (register ") +
            std::to_string(BL_SBC_FSW_CYCLES_ADDR) + ") is " + got +
            ", not 1: it does not keep the register map of fsw/datasheet.toml (another board's "
            "addresses or byte order?); `blacklion datasheet show fsw/datasheet.toml` lists it");
    }

    std::string reap() {
        if (child_ <= 0) return "not running";
        int status = 0;
        if (waitpid(child_, &status, 0) != child_) return "waitpid failed";
        child_ = -1;
        if (WIFEXITED(status)) return "exit code " + std::to_string(WEXITSTATUS(status));
        if (WIFSIGNALED(status)) return "signal " + std::to_string(WTERMSIG(status));
        return "stopped";
    }

    void stop() {
        if (mem_fd_ >= 0) close(mem_fd_);
        mem_fd_ = -1;
        if (bell_ >= 0) close(bell_);
        bell_ = -1;
        if (child_ > 0) {
            kill(child_, SIGKILL);
            reap();
        }
        if (ack_ >= 0) close(ack_);
        ack_ = -1;
        regs_.unmap();
        if (reg_fd_ >= 0) close(reg_fd_);
        reg_fd_ = -1;
        if (remove_regfile_) unlink(regfile_.c_str());
        remove_regfile_ = false;
    }

    // per-phase wall time, summed over the run (two clock reads per phase: ~50 ns)
    enum Phase { kRouteIn, kSensors, kCycles, kOutputs, kPhases };
    struct Clock {
        explicit Clock(std::uint64_t& sum) : sum_(sum), t0_(now()) {}
        ~Clock() { sum_ += now() - t0_; }
        static std::uint64_t now() {
            timespec ts;
            clock_gettime(CLOCK_MONOTONIC, &ts);
            return static_cast<std::uint64_t>(ts.tv_sec) * 1000000000u +
                   static_cast<std::uint64_t>(ts.tv_nsec);
        }
        std::uint64_t& sum_;
        std::uint64_t t0_;
    };
    std::uint64_t phase_ns_[kPhases] = {};
    std::uint64_t ticks_ = 0;

    std::string fsw_;
    bool emulated_ = true;
    std::uint64_t guest_base_ = 0, mem_base_ = 0;
    int mem_fd_ = -1;
    std::optional<Elf> elf_;
    long long hz_ = BL_CYCLE_HZ;
    std::vector<std::string> heads_;
    std::string rate_, volts_name_, tm_name_, regfile_;
    std::int64_t start_ns_ = 0;
    bool remove_regfile_ = false, have_out_ = false;
    int reg_fd_ = -1, bell_ = -1, ack_ = -1;
    blacklion::detail::Spinner ack_spinner_{blacklion::detail::spin_us_from_env()};
    pid_t child_ = -1;
    std::uint64_t cycles_ = 0;
    Registers regs_;
    sim::StarTrackerMeasurement st_[2];
    sim::RateMeasurement rate_msg_;
    std::vector<std::string> up_;
    sim::WheelVoltageCommand volts_;
    sim::CcsdsPackets tm_;
};

}  // namespace

int main(int argc, char** argv) {
    SbcRouter router;
    return blacklion::run_node(router, argc, argv);
}
