"""A board's register map read from any datasheet, in its own byte order (the board node's).

``datasheet.load`` is the shipped board's codec (big-endian, its devices by name); this is the
generic one: every register of a datasheet that ``check`` passes, as ``DEVICE.name`` → a
precompiled ``struct.Struct`` at its address, in the byte order the datasheet declares.
"""

from __future__ import annotations

import dataclasses
import struct
import tomllib
from pathlib import Path

from blacklion.fsw.check import check
from blacklion.fsw.datasheet import TYPES, DatasheetError


@dataclasses.dataclass(frozen=True)
class Reg:
    name: str  # DEVICE.register
    address: int
    type: str
    count: int
    st: struct.Struct  # the whole register (count values; a byte buffer as one bytes)

    @property
    def size(self) -> int:
        return self.st.size

    @property
    def is_bytes(self) -> bool:
        return self.type == "u8" and self.count > 1


class RegisterMap:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        problems = check(self.path)
        if problems:
            raise DatasheetError(f"{self.path}:{problems[0]}" + (
                f" (and {len(problems) - 1} more: blacklion datasheet check)" if len(problems) > 1 else ""
            ))  # fmt: skip
        raw = tomllib.loads(self.path.read_text(encoding="utf-8"))
        self.board = raw["board"]
        self.order = self.board["endianness"]
        bo = ">" if self.order == "big" else "<"
        self.size = self.board["register_file_bytes"]
        self.regs: dict[str, Reg] = {}
        for d in raw["devices"]:
            for r in d["registers"]:
                n, t = r.get("count", 1), r["type"]
                fmt = f"{n}s" if t == "u8" and n > 1 else TYPES[t][0] * n
                name = f"{d['name']}.{r['name']}"
                self.regs[name] = Reg(name, d["base"] + r["offset"], t, n, struct.Struct(bo + fmt))

    def reg(self, name: str, where: str = "") -> Reg:
        r = self.regs.get(name)
        if r is None:
            raise DatasheetError(
                f"{where or name}: no register {name!r} in {self.path} "
                f"(`blacklion datasheet show {self.path}` lists them)"
            )
        return r

    def read(self, buf, name: str):
        r = self.regs[name]
        v = r.st.unpack_from(buf, r.address)
        return v[0] if len(v) == 1 else list(v)

    def write(self, buf, name: str, value) -> None:
        r = self.regs[name]
        if r.is_bytes:
            r.st.pack_into(buf, r.address, bytes(value))
        elif r.count > 1:
            r.st.pack_into(buf, r.address, *value)
        else:
            r.st.pack_into(buf, r.address, value)
