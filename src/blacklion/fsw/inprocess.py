"""The flight software in the caller's own process: ``fsw/build/native/libblacklion-fsw.so``
(``make fsw``; fsw/bsp/bsp_lib.c), the same C source as the executable the SBC node runs, with
the register file in plain memory instead of a file shared over ``mmap`` and a call per cycle
instead of the doorbell. What a single-process simulation uses
(``blacklion.nodes.basilisk.reference.flatsat``).

The library's state is static, as on the flight computer: one FSW per process (a second
``InProcessFsw`` of the same library resets the first).
"""

from __future__ import annotations

import ctypes
import os
import struct
from pathlib import Path

from blacklion.fsw.datasheet import Datasheet, load


class InProcessFsw:
    def __init__(self, library: str | os.PathLike, ds: Datasheet | None = None):
        path = Path(library)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no FSW library (make fsw builds it)")
        self.ds = ds or load()
        lib = ctypes.CDLL(str(path.resolve()))
        lib.bl_fsw_regs.restype = ctypes.c_void_p
        lib.bl_fsw_regs_bytes.restype = ctypes.c_uint
        n = lib.bl_fsw_regs_bytes()
        if n != self.ds.board["register_file_bytes"]:
            raise ValueError(
                f"{path}: a register file of {n} bytes, the datasheet's has "
                f"{self.ds.board['register_file_bytes']} (rebuild: make fsw)"
            )
        self._lib = lib
        self._array = (ctypes.c_uint8 * n).from_address(lib.bl_fsw_regs())
        #: the register file, writable in place (struct.pack_into / unpack_from, slices: a
        #: memoryview, whose slices are bytes where the ctypes array's are lists of ints)
        self.regs = memoryview(self._array).cast("B")
        self.cycle = lib.bl_fsw_cycle  # one FSW cycle (what one ring of the doorbell runs)
        lib.bl_fsw_reset()

    def field(self, device: str, name: str) -> tuple[struct.Struct, int]:
        """A register's packer and address, looked up once (the datasheet's read and write
        look them up on every call)."""
        r = self.ds.register(device, name)
        return struct.Struct(r.fmt), r.address
