"""The board node: a flight software executable in the loop on its own register map.

Everything board-specific is data (config.py): the datasheet gives the registers (any byte
order), the wiring says which message fields go into which registers and which registers make
which messages. Each tick, as the SBC node does (fsw/README.md, "Board protocol"): the inputs
received this tick are written (registers of a message that did not come are written as that
message's defaults: zeros, not valid), then the doorbell rings once per FSW cycle due in the
tick — the clock registers and the uplink queue first, the ack waited for, the downlink queue
drained after — and the outputs read once the cycles are done are published at the next tick,
time-tagged with the tick they answer.
"""

from __future__ import annotations

import ctypes
import logging
import mmap
import os
import select
import signal
import struct
import subprocess
import tempfile
from typing import Any

from blacklion.nodes.board import debug, native, system
from blacklion.nodes.board.config import parse
from blacklion.nodes.board.system import FullSystem
from blacklion.router import NodeContext, Router
from blacklion.sim.v1.board_pb2 import FswCpu
from blacklion.sim.v1.spacecraft_pb2 import CcsdsPackets

_log = logging.getLogger("blacklion.nodes.board")


def _die_with_parent() -> None:
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class BoardRouter(Router):
    kind = "sync"

    def initialize(self, ctx: NodeContext) -> None:
        b = parse(ctx.config, f"node {ctx.name}", "config")
        self.cfg, self.map, self.inputs, self.outputs = b.cfg, b.regs, b.inputs, b.outputs
        self.system = b.system
        own = lambda n: n if "." in n else f"{ctx.name}.{n}"  # noqa: E731
        self.wants = {i.message: i.cls for i in self.inputs}
        self.got = {i.message: None for i in self.inputs}
        self.provides = {own(o.message): o.cls for o in self.outputs}
        self.out_names = [own(o.message) for o in self.outputs]
        up, dn = self.cfg["uplink"], self.cfg["downlink"]
        for n in up.get("messages", []):
            self.wants[n] = CcsdsPackets
        self.dn_name = own(dn["message"]) if dn else None
        if self.dn_name is not None:
            self.provides[self.dn_name] = CcsdsPackets
        self.hz = int(self.cfg["cycle_hz"] or self.map.board["cycle_hz"])
        if self.system:  # the gate counts each cycle's guest instructions: <node>.cpu
            system.check_launch(self.system, self.cfg, self.map.size)
            self.cpu_name = own("cpu")
            self.provides[self.cpu_name] = FswCpu
            self.tick_insns: list[int] = []
        self._compile()
        self.start_ns, self.cycles = ctx.start_time_ns, 0
        self.up: list[bytes] = []  # uplink packets not yet in the queue
        self.pending: list[tuple[str, Any]] | None = None  # the outputs route_out gives
        self._open_regfile()
        for r, v in self.cfg["identity"].items():
            self.map.write(self.regs, r, v)
        self._clock_block()
        self._launch()

    def _compile(self) -> None:
        """Each tick's register accesses as bound struct calls at fixed addresses (the tick's
        cost is these: no look-ups by name)."""
        regs = self.map.regs

        def put(name):
            r = regs[name]
            return r.st.pack_into, r.address

        self._in: list[tuple[str, type, list[tuple[Any, ...]]]] = [
            (inp.message, inp.cls, [(*put(r), get, sc, off, many, t[0] in "ui")
                                    for r, _, get, sc, off, many, t in inp.writes])
            for inp in self.inputs
        ]  # fmt: skip
        self._clock = [(put(self.cfg["clock"][k]), k) for k in self.cfg["clock"]]
        dn = self.cfg["downlink"]
        if dn:  # (queue address, its size, the length register's Struct and address)
            q, n = regs[dn["queue"]], regs[dn["length"]]
            self._dn = (q.address, q.size, n.st, n.address)
        self._out: list[tuple[str, type, str, list]] = []  # (name, class, time tag, fields)
        for name, o in zip(self.out_names, self.outputs, strict=True):
            fields = [(f, [(regs[r].st.unpack_from, regs[r].address) for r in rs], rep)
                      for f, rs, rep in o.fields]  # fmt: skip
            self._out.append((name, o.cls, o.time_tag, fields))

    def _open_regfile(self) -> None:
        """The register file; on a full-system board the guest's RAM file, of which the
        register file is the window at its physical address."""
        path = self.cfg["regfile"]
        self._remove: str | None
        if not path:
            fd, path = tempfile.mkstemp(prefix="blacklion-board-")
            self._remove = path
        else:
            fd, self._remove = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600), None
        s = self.system
        os.ftruncate(fd, s.ram_bytes if s else self.map.size)
        self.regs = mmap.mmap(fd, self.map.size, offset=s.regs_offset if s else 0)
        self.ram = mmap.mmap(fd, s.ram_bytes) if s else None  # @symbol peeks: guest memory
        os.close(fd)
        self.path = path

    def _clock_block(self) -> None:
        """A full-system board's guest time mapped to sim time (docs/full-system.md, "Guest
        time"): the BSP sleeps, after each ack, until the next cycle's start in guest time
        (written before each doorbell, _cycle; cycle 0's here); the epoch is the sim time of
        guest time 0, one frame before the run's start (the boot's frame)."""
        s, self._cycle_start = self.system, None
        if s is None or s.clock_at is None or self.ram is None:
            return
        q = struct.Struct(">Q" if s.big_endian else "<Q")
        at = s.clock_at - s.ram_base
        epoch = (self.start_ns - system.frame_start_ns(0, self.hz)) % (1 << 64)
        q.pack_into(self.ram, at + 8, epoch)
        q.pack_into(self.ram, at + 16, system.frame_start_ns(0, self.hz))
        self._cycle_start = (q.pack_into, self.ram, at)

    def _launch(self) -> None:
        bell_r, self.bell = os.pipe()
        self.ack, ack_w = os.pipe()
        fsw, cfg = os.path.abspath(self.cfg["fsw"]), self.cfg  # not a $PATH name
        if self.system:  # the machine boots the ELF; the gate plugin holds the doorbell pipes
            cmd = system.command(cfg, self.system, self.path, bell_r, ack_w, self.hz)
        else:
            cmd = list(cfg["emulator"])
        if cmd and not self.system:  # qemu-user: gdb stub (the FSW waits for gdb), fixed base
            gdb = cfg["gdb_port"] or cfg["gdb_socket"]
            cmd += ["-g", str(gdb)] * bool(gdb) + ["-B", hex(cfg["guest_base"])]
        if not self.system:
            cmd += [fsw, "--regs", self.path, "--doorbell", str(bell_r), "--ack", str(ack_w)]
        self.proc = subprocess.Popen(cmd, pass_fds=(bell_r, ack_w), preexec_fn=_die_with_parent)
        os.close(bell_r)
        os.close(ack_w)
        self.memory = debug.FswMemory(fsw, self.proc.pid, bool(cfg["emulator"]), cfg["guest_base"])
        if self.system and self.ram is not None:  # (a full-system board has its RAM mapped)
            self.memory.ram = (self.ram, self.system.ram_base)
        self.registers = debug.Registers(self.map, self.regs)

    # --- the tick -------------------------------------------------------------------------

    def route_in(self, name, msg, meta) -> None:
        if name in self.got:
            self.got[name] = msg
        else:  # an uplink: whole CCSDS packets
            self.up.extend(msg.packet)

    def step(self, t_ns: int, dt_ns: int) -> None:
        self._write_inputs()
        due = (t_ns + dt_ns - self.start_ns) * self.hz // 1_000_000_000
        tm = CcsdsPackets(time_tag_ns=t_ns)
        while self.cycles < due:
            self._cycle(tm)
        self.pending = [
            (name, self._read_output(cls, time_tag, fields, t_ns))
            for name, cls, time_tag, fields in self._out
        ]
        if self.dn_name:
            self.pending.append((self.dn_name, tm))
        if self.system:
            self.pending.append((self.cpu_name, self._cpu(t_ns, self.system)))

    def _cpu(self, t_ns: int, sys_: FullSystem) -> FswCpu:
        """This tick's cycles' guest instructions; guest time = instructions << icount shift
        (the definition of -icount: each instruction takes 2**shift ns of guest time)."""
        n, self.tick_insns = self.tick_insns, []
        top, frame = max(n, default=0), 1_000_000_000 // self.hz
        guest = top << sys_.cfg["icount_shift"]
        return FswCpu(time_tag_ns=t_ns, cycles=len(n), instructions=sum(n),
                      max_cycle_instructions=top, max_cycle_guest_ns=guest, frame_ns=frame,
                      frame_fraction=guest / frame)  # fmt: skip

    def route_out(self, t_ns: int):
        return self.pending or []

    def compiled_tick(self):
        """The tick as compiled code for the C++ Delegate (native.py), unless the config says
        Python; route_in, step and route_out here are then not called."""
        engine = native.engine(self) if self.cfg["compiled"] and not self.system else None
        _log.info("the tick %s", "compiled (nodes/board/native.py)" if engine else "in Python")
        return engine

    def _write_inputs(self) -> None:
        buf, got = self.regs, self.got
        for message, cls, writes in self._in:
            msg = got[message] or cls()
            got[message] = None  # held for this tick's cycles only
            for pack, at, get, scale, offset, many, integer in writes:
                v = get(msg)
                if scale != 1.0 or offset:
                    v = [x * scale + offset for x in v] if many else v * scale + offset
                if many:
                    pack(buf, at, *(map(int, v) if integer else v))
                else:
                    pack(buf, at, int(v) if integer else v)

    def _read_output(self, cls, time_tag, fields, t_ns: int):
        buf, msg = self.regs, cls()
        if time_tag:
            _set(msg, time_tag, t_ns)
        for f, readers, repeated in fields:
            vals = [x for unpack, at in readers for x in unpack(buf, at)]
            if repeated:
                parent, last = _parent(msg, f)
                getattr(parent, last).extend(vals)
            else:
                _set(msg, f, vals[0])
        return msg

    def _cycle(self, tm) -> None:
        m, k, hz, buf = self.map, self.cycles, self.hz, self.regs
        for (pack, at), what in self._clock:
            if what == "cycle":
                pack(buf, at, k & 0xFFFFFFFF)
            elif what == "seconds":
                pack(buf, at, k // hz)
            else:
                pack(buf, at, (k % hz) * 65536 // hz)
        up = self.cfg["uplink"]
        if up and self.up and m.read(self.regs, up["length"]) == 0:
            self._fill_uplink(up)
        if self._cycle_start:
            pack, ram, at = self._cycle_start
            pack(ram, at, system.frame_start_ns(k + 1, hz))  # read by the FSW after its ack
        try:
            os.write(self.bell, b"c")
        except BrokenPipeError:  # the FSW (QEMU) has exited: its exit code is the cause
            raise RuntimeError(f"the FSW stopped: {self._reap()}") from None
        held = False
        if self.system:
            held = self._gate(k, self.system)
        elif os.read(self.ack, 1) != b"c":
            raise RuntimeError(f"the FSW stopped: {self._reap()}")
        self.cycles += 1
        if k == 0 and self.cfg["done"]:
            n = m.read(self.regs, self.cfg["done"])  # (a full-system FSW is held: 'C')
            if n != 1:
                raise RuntimeError(
                    f"the FSW acknowledged its first cycle but {self.cfg['done']} is {n:#x}, "
                    f"not 1: it does not keep the register map of {self.map.path} (addresses or "
                    "byte order?); `blacklion datasheet show` lists it"
                )
        if held:  # the gate holds the FSW at its first ack until the check above is done
            os.write(self.bell, b"r")
        dn = self.cfg["downlink"]
        if dn:
            self._drain_downlink(dn, tm)

    def _gate(self, k: int, sys_: FullSystem) -> bool:
        """The gate's answer: 'c' and the cycle's instruction count ('C': the first cycle's ack,
        the FSW held there until the board writes a byte; returns whether). A FSW that never comes
        back to its wait point is hung: over its instruction budget the gate answers 'h' (the
        boot: 'b') and the count, the same on every run; the wall deadline is the backstop
        (a gate without a budget, a QEMU stuck outside the guest). QEMU is stopped."""
        s, got = sys_.cfg, b""
        while len(got) < 9:
            if not select.select([self.ack], [], [], s["deadline_s"])[0]:
                self._stop()
                raise RuntimeError(
                    f"the FSW did not reach its wait point {s['wait']} within "
                    f"{s['deadline_s']} s (system.deadline_s) of cycle {k}: hung; QEMU stopped"
                )
            more = os.read(self.ack, 9 - len(got))
            if not more:
                raise RuntimeError(f"the FSW stopped: {self._reap()}")
            got += more
        n = int.from_bytes(got[1:], "little")
        if got[:1] not in (b"c", b"C"):
            self._stop()
            what = "its boot" if got[:1] == b"b" else f"cycle {k}"
            # the count where the gate saw it (n) is the budget plus the rest of a translation
            # block, and icount splits blocks where the host interrupted the vCPU: not named
            raise RuntimeError(
                f"the FSW ran more than {system.budget(sys_, self.hz)} instructions "
                f"(system.max_instructions) in {what} without reaching its wait point "
                f"{s['wait']}: hung; QEMU stopped"
            )
        self.tick_insns.append(n)
        return got[:1] == b"C"

    def _stop(self) -> None:
        self.proc.kill()
        self.proc.wait()

    def _fill_uplink(self, up) -> None:
        """Whole packets that fit the queue; the rest wait for a later cycle."""
        cap, q, used = self.map.regs[up["queue"]].size, b"", 0
        while used < len(self.up) and len(q) + len(self.up[used]) <= cap:
            q += self.up[used]
            used += 1
        del self.up[: max(used, 1)]  # one larger than the queue is dropped: never readable
        if q:
            r = self.map.regs[up["queue"]]
            self.regs[r.address : r.address + len(q)] = q
            self.map.write(self.regs, up["length"], len(q))

    def _drain_downlink(self, dn, tm) -> None:
        at, size, length, length_at = self._dn
        buf = self.regs
        (n,) = length.unpack_from(buf, length_at)
        if n > size:
            raise RuntimeError(f"{dn['length']} = {n}: more than {dn['queue']} holds")
        data = buf[at : at + n]
        length.pack_into(buf, length_at, 0)
        pos, packets = 0, tm.packet
        while pos + 6 <= n:
            ln = ((data[pos + 4] << 8) | data[pos + 5]) + 7
            if pos + ln > n:
                break
            packets.append(data[pos : pos + ln])
            pos += ln

    def _reap(self) -> str:
        rc = self.proc.wait()
        return f"exit code {rc}" if rc >= 0 else f"signal {-rc}"

    # --- debugger and the end -------------------------------------------------------------

    def peek(self, name: str) -> tuple[str, str]:
        """A register by datasheet name (NAME, NAME[i]) or FSW memory (@symbol, @0xaddr;
        debug.py), typed as the datasheet types them."""
        if name.startswith("@"):
            addr, t = self.memory.locate(name)
            return t, debug.text_of(self.memory.read(addr, t), t)
        return self.registers.peek(name)

    def poke(self, name: str, text: str) -> tuple[str, str]:
        if name.startswith("@"):
            addr, t = self.memory.locate(name)
            self.memory.write(addr, t, debug.value_of(text, t, name))
        else:
            self.registers.poke(name, text)
        return self.peek(name)

    def list_variables(self) -> list[tuple[str, str, str, bool]]:
        return self.registers.variables()

    def finish(self, reason: str) -> None:
        proc = getattr(self, "proc", None)
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(2)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        remove = getattr(self, "_remove", None)
        if remove:
            try:
                os.unlink(remove)
            except OSError:
                pass


def _parent(msg, path: str):
    *head, last = path.split(".")
    for p in head:
        msg = getattr(msg, p)
    return msg, last


def _set(msg, path: str, value) -> None:
    parent, last = _parent(msg, path)
    setattr(parent, last, value)
