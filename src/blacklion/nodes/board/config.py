"""Config of the board node: the board's datasheet, the FSW, and the wiring — which message
fields go into which registers each tick, which registers make which messages, which queues
carry CCSDS packets. Checked when the scenario loads (one line naming the field), against the
datasheet and the protobuf types, before any node starts."""

from __future__ import annotations

import dataclasses
import importlib
import operator
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

from google.protobuf import symbol_database

from blacklion.fields import ScenarioError
from blacklion.models import NUM, Table, checked, key
from blacklion.nodes.board.system import System

if TYPE_CHECKING:
    from blacklion.fsw.regmap import RegisterMap
    from blacklion.nodes.board.system import FullSystem


class Clock(Table):
    """The ``clock`` table: which registers the board writes the time to, every cycle."""

    cycle: str | None = key("register of the cycle count", None)
    seconds: str | None = key("register of the sim time's whole seconds", None)
    subseconds: str | None = key("register of the sim time's fraction of a second", None)


class Uplink(Table):
    """The ``uplink`` table: CcsdsPackets in (all three keys, or no table)."""

    messages: list | None = key("the CcsdsPackets message names", None, items=str)
    queue: str | None = key("register the packets are written to", None)
    length: str | None = key("register of the queue's length in bytes", None)


class Downlink(Table):
    """The ``downlink`` table: CcsdsPackets out (all three keys, or no table)."""

    message: str | None = key("the CcsdsPackets message name", None)
    queue: str | None = key("register the FSW writes the packets to", None)
    length: str | None = key("register of the queue's length in bytes", None)


class Config(Table):
    """key -> its type and default; the shapes are checked by validate()."""

    datasheet: str = key("the board's datasheet (docs/datasheet.md); required", "")
    fsw: str = key("the FSW executable; required", "")
    emulator: list = key('e.g. ["qemu-arm"]; [] = run the executable natively', [], items=str)
    cycle_hz: NUM = key("FSW cycles per sim second; 0 = the datasheet's", 0)
    identity: dict = key("register -> value, written once before the FSW starts", {})
    clock: Clock = key("cycle / seconds / subseconds -> register, written every cycle", {})
    done: str = key("register the FSW counts its cycles in: checked after the first", "")
    inputs: list = key("[{message, type, registers = {register: field path(s)}}]", [])
    outputs: list = key("[{message, type, time_tag, fields = {field: register(s)}}]", [])
    uplink: Uplink = key("{messages = [...], queue, length}: CcsdsPackets in", {})
    downlink: Downlink = key("{message, queue, length}: CcsdsPackets out", {})
    regfile: str = key('the register file\'s path ("" = a temporary file)', "")
    elf_byte_order: str = key(
        '"datasheet": an ELF fsw must be of the datasheet\'s byte order; "any": it reads its'
        " registers byte by byte in the datasheet's order, whatever its processor's",
        "datasheet",
    )
    compiled: bool = key(
        "the tick compiled (nodes/board/native.py) on the C++ Delegate; false: in Python", True
    )
    gdb_port: int = key(
        "the emulator's gdb stub (qemu -g): a TCP port; the FSW waits for gdb before its first"
        " instruction (docs/debugging.md)",
        0,
    )
    gdb_socket: str = key("the emulator's gdb stub on a Unix socket path (as gdb_port)", "")
    guest_base: int = key(
        "where qemu-user puts guest memory in its own (-B): @symbol peeks read it there",
        0x10000000000,
    )
    system: System = key(
        'a full-system board (qemu-system-*, a bare-metal ELF): {machine = "virt", ...}; the'
        " keys in system.py, the machine in docs/full-system.md; {} = qemu-user or native",
        {},
    )


PROTO_MODULES = (
    "blacklion.sim.v1.spacecraft_pb2",
    "blacklion.sim.v1.ground_pb2",
    "blacklion.sim.v1.board_pb2",
)


@dataclasses.dataclass
class Input:
    message: str
    cls: type
    writes: list  # (register, field paths, getter, scale, offset, many, register type)


@dataclasses.dataclass
class Output:
    message: str
    cls: type
    time_tag: str
    fields: list  # (field, [registers], repeated)


def _err(source, field, text):
    return ScenarioError(source, field, text)


def message_class(type_name: str, source: str, field: str) -> type:
    for m in PROTO_MODULES:
        importlib.import_module(m)
    try:
        return symbol_database.Default().GetSymbol(type_name)
    except KeyError:
        raise _err(source, field, f"no protobuf message type {type_name!r}") from None


def _field_kind(cls, path: str, source: str, field: str):
    """Walk ``a.b.c`` in the message type; returns the last field's descriptor."""
    desc, fd = cls.DESCRIPTOR, None
    for part in path.split("."):
        if desc is None or part not in desc.fields_by_name:
            raise _err(source, field, f"{cls.DESCRIPTOR.full_name} has no field {path!r}")
        fd = desc.fields_by_name[part]
        desc = fd.message_type
    assert fd is not None  # a path has one part at least
    if fd.message_type is not None:
        raise _err(source, field, f"{path!r} is a message, not a number: name its fields")
    return fd


def _resolve(path: str, source: str) -> Path:
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return Path(source).parent / p


@dataclasses.dataclass
class Board:
    """The config as the node uses it (``parse``)."""

    cfg: dict  # the plain config (defaults filled)
    regs: RegisterMap
    inputs: list[Input]
    outputs: list[Output]
    system: FullSystem | None = None  # of a full-system board


def validate(config: dict, source: str, field: str) -> dict:
    """The plain config, with defaults; every problem a ScenarioError naming its field."""
    return parse(config, source, field).cfg


def parse(config: dict, source: str, field: str) -> Board:
    from blacklion.fsw.datasheet import DatasheetError
    from blacklion.fsw.regmap import RegisterMap

    cfg = checked(Config, config, source, field)
    for name in ("datasheet", "fsw"):
        if not cfg[name]:
            raise _err(source, f"{field}.{name}", "required")
    try:
        regs = RegisterMap(_resolve(cfg["datasheet"], source))
    except (OSError, DatasheetError) as exc:
        raise _err(source, f"{field}.datasheet", str(exc)) from None
    if cfg["emulator"] and shutil.which(cfg["emulator"][0]) is None:
        raise _err(source, f"{field}.emulator", f"{cfg['emulator'][0]!r} is not installed")
    _check_elf(cfg, regs.order, source, field)
    _check_debug(cfg, source, field)
    machine = None
    if cfg["system"]:
        from blacklion.nodes.board import system

        fsw = _resolve(cfg["fsw"], source)
        machine = system.parse(cfg, regs.size, fsw, source, field)
    elif cfg["emulator"] and "qemu-system" in Path(cfg["emulator"][0]).name:
        raise _err(source, f"{field}.system", f"{cfg['emulator'][0]} needs the machine: "
                   'system = { machine = "virt" } (docs/full-system.md)')  # fmt: skip

    def reg(name, where):
        try:
            return regs.reg(name, where)
        except DatasheetError as exc:
            raise _err(source, where, str(exc)) from None

    for r in list(cfg["identity"]) + [cfg["done"]] * bool(cfg["done"]):
        reg(r, f"{field}.identity")
    for k, r in cfg["clock"].items():
        reg(r, f"{field}.clock.{k}")
    inputs = [_input(x, source, f"{field}.inputs[{i}]", reg) for i, x in enumerate(cfg["inputs"])]
    outputs = [
        _output(x, source, f"{field}.outputs[{i}]", reg) for i, x in enumerate(cfg["outputs"])
    ]
    for name, need in (
        ("uplink", ("messages", "queue", "length")),
        ("downlink", ("message", "queue", "length")),
    ):
        q = cfg[name]
        if q:
            missing = [k for k in need if k not in q]
            if missing:
                raise _err(source, f"{field}.{name}", f"needs {', '.join(need)}")
            reg(q["queue"], f"{field}.{name}.queue")
            reg(q["length"], f"{field}.{name}.length")
    return Board(cfg, regs, inputs, outputs, machine)


def _check_debug(cfg: dict, source: str, field: str) -> None:
    if not 0 <= cfg["gdb_port"] <= 65535:
        raise _err(source, f"{field}.gdb_port", "0 (off) or a TCP port")
    if cfg["gdb_port"] and cfg["gdb_socket"]:
        raise _err(source, f"{field}.gdb_socket", "give gdb_port or gdb_socket, not both")
    if (cfg["gdb_port"] or cfg["gdb_socket"]) and not cfg["emulator"]:
        raise _err(source, f"{field}.gdb_port", "needs the emulator (qemu's gdb stub)")
    if cfg["guest_base"] % 65536 or cfg["guest_base"] < 0:
        raise _err(source, f"{field}.guest_base", "a multiple of 65536")


def _check_elf(cfg: dict, order: str, source: str, field: str) -> None:
    """An ELF built for the other byte order than the board's registers would read them
    byte-swapped (zeros and garbage, no error): refused unless it says it reads them in the
    datasheet's order itself (``elf_byte_order = "any"``)."""
    mode = cfg["elf_byte_order"]
    if mode not in ("datasheet", "any"):
        raise _err(source, f"{field}.elf_byte_order", f"'datasheet' or 'any' (got {mode!r})")
    fsw = _resolve(cfg["fsw"], source)
    try:
        head = fsw.read_bytes()[:6] if mode == "datasheet" and fsw.is_file() else b""
    except OSError:
        head = b""
    if head[:4] != b"\x7fELF" or head[5] not in (1, 2):
        return  # not (yet) there, or not an ELF: the run says so when it starts it
    elf = "little" if head[5] == 1 else "big"
    if elf != order:
        raise _err(
            source,
            f"{field}.fsw",
            f"{cfg['fsw']} is a {elf}-endian ELF, the datasheet's registers are {order}-endian "
            "(a FSW that reads them byte by byte in the datasheet's order: elf_byte_order = "
            '"any")',
        )


def _entry(x, wiring: str, usage: str, source: str, where: str) -> type:
    """An input or output table's message class, after checking it has message, type and its
    ``wiring`` table (``usage`` says what that holds)."""
    if not isinstance(x, dict) or not {"message", "type", wiring} <= set(x):
        raise _err(source, where, f"needs message, type, {wiring} = {usage}")
    return message_class(x["type"], source, f"{where}.type")


def _input(x, source, where, reg) -> Input:
    cls = _entry(x, "registers", "{ REGISTER = FIELD }", source, where)
    writes = []
    for r, spec in x["registers"].items():
        w = f"{where}.registers.{r}"
        info = reg(r, w)
        spec = spec if isinstance(spec, dict) else {"field": spec}
        paths = spec.get("field")
        paths = paths if isinstance(paths, list) else [paths]
        for p in paths:
            if not isinstance(p, str):
                raise _err(source, w, f"a field path like 'sigma_bn.x' (got {p!r})")
            _field_kind(cls, p, source, w)
        if not info.is_bytes and len(paths) != info.count:
            raise _err(source, w, f"{len(paths)} field(s) for a register of {info.count}")
        scale, offset = float(spec.get("scale", 1.0)), float(spec.get("offset", 0.0))
        get = operator.attrgetter(*paths)
        writes.append((r, paths, get, scale, offset, len(paths) > 1, info.type))
    return Input(x["message"], cls, writes)


def _output(x, source, where, reg) -> Output:
    cls = _entry(x, "fields", "{ FIELD = REGISTER(S) }", source, where)
    out = []
    for f, regs in x["fields"].items():
        w = f"{where}.fields.{f}"
        fd = _field_kind(cls, f, source, w)
        regs = regs if isinstance(regs, list) else [regs]
        for r in regs:
            reg(r, w)
        repeated = fd.is_repeated
        if not repeated and (len(regs) != 1 or reg(regs[0], w).count != 1):
            raise _err(source, w, f"{f!r} holds one value: name one scalar register")
        out.append((f, regs, repeated))
    tt = x.get("time_tag", "")
    if tt:
        _field_kind(cls, tt, source, f"{where}.time_tag")
    return Output(x["message"], cls, tt, out)
