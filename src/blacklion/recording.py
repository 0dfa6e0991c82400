"""The recording: every message that went through the broker, append-only.

Format of ``recording.blr`` (documented in docs/protocol.md, "Recording")::

    magic   8 bytes   b"BLREC\\x00\\x01\\n"      (format version 1)
    record  repeated  u32 little-endian length N, then N bytes of blacklion.v1.DataEnvelope

Records are written one tick at a time, in (tick, publisher, seq) order, and flushed whenever
the controller is about to wait and at least every 10 ms of wall time (a write per tick would
cost a system call per tick at thousands of ticks per second), so a controller killed with
SIGKILL loses at most its last 10 ms (110 ms at maximum pace, where the tick engine's ticks
are written a slice late: docs/protocol.md, "Recording"), any other end loses nothing, and a
truncated tail is detected and ignored. Beside it, ``schema.binpb`` (a FileDescriptorSet of every payload type) makes the
recording readable without the nodes' code, and ``topology.json`` says who sent what to whom.
"""

from __future__ import annotations

import json
import struct
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message

from blacklion.v1 import data_pb2

FORMAT_VERSION = 1  # what RecordingWriter writes; docs/recording-format.md
_PREFIX = b"BLREC\x00"  # the magic: this, one byte of format version, then "\n"
MAGIC = _PREFIX + bytes([FORMAT_VERSION]) + b"\n"
_LEN = struct.Struct("<I")
FLUSH_S = 0.01  # longest time written records stay in the buffer while ticks keep coming


class RecordingError(Exception):
    pass


class RecordingWriter:
    def __init__(self, path: Path):
        self.path = Path(path)
        # a 64 KiB buffer: at maximum pace ~2 KB per tick, so the OS sees one write per ~30
        # ticks rather than per 4 (8 KiB), and the 10 ms flush below still bounds what a
        # SIGKILL can lose
        self._f = open(self.path, "wb", buffering=1 << 16)  # noqa: SIM115 - lives as long as the run
        self._f.write(MAGIC)
        self._f.flush()
        self.count = 0
        self.dirty = False
        self._flushed = time.monotonic()

    def write_tick(self, envelopes: list[bytes]) -> None:
        if envelopes:
            pack = _LEN.pack
            self._f.write(b"".join([pack(len(e)) + e for e in envelopes]))
            self.count += len(envelopes)
            self.dirty = True
            if time.monotonic() - self._flushed >= FLUSH_S:
                self.flush()

    def flush(self) -> None:
        """Hand what is written to the OS (readers see it; a crash no longer loses it)."""
        if self.dirty:
            self._f.flush()
            self.dirty = False
            self._flushed = time.monotonic()

    def close(self) -> None:
        self._f.close()


def format_version(path: Path) -> int:
    """The format version of a recording, from its magic; RecordingError if it has none or
    one this reader does not know (the message names the file and the versions known)."""
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
    if len(head) < len(MAGIC) or not head.startswith(_PREFIX) or head[-1:] != b"\n":
        raise RecordingError(f"{path}: not a Black Lion recording (bad magic)")
    v = head[len(_PREFIX)]
    if v not in READERS:
        known = ", ".join(map(str, sorted(READERS)))
        raise RecordingError(
            f"{path}: recording format version {v}, which this Black Lion cannot read "
            f"(it reads {known})"
        )
    return v


def iter_envelopes(path: Path) -> Iterator[data_pb2.DataEnvelope]:
    """Yield every complete record, by the reader of the file's format version; warn about
    (and stop at) a truncated tail."""
    reader = READERS[format_version(path)]
    with open(path, "rb") as f:
        data = f.read()
    yield from reader(path, data)


def _records_v1(path: Path, data: bytes) -> Iterator[data_pb2.DataEnvelope]:
    """Version 1: after the magic, records of u32 little-endian length + DataEnvelope."""
    pos, end = len(MAGIC), len(data)
    while pos < end:
        if pos + 4 > end:
            warnings.warn(
                f"{path}: truncated record header at byte {pos}; ignoring the tail", stacklevel=3
            )
            return
        (n,) = _LEN.unpack_from(data, pos)
        if pos + 4 + n > end:
            warnings.warn(
                f"{path}: truncated record at byte {pos}; ignoring the tail", stacklevel=3
            )
            return
        env = data_pb2.DataEnvelope()
        env.ParseFromString(data[pos + 4 : pos + 4 + n])
        yield env
        pos += 4 + n


# format version -> its reader (path, whole file) -> envelopes. A new version adds its reader
# here and keeps the old ones: every recording ever written stays readable.
READERS = {1: _records_v1}


def _pool_for(run_dir: Path) -> descriptor_pool.DescriptorPool:
    pool = descriptor_pool.DescriptorPool()
    p = run_dir / "schema.binpb"
    if p.exists():
        fds = descriptor_pb2.FileDescriptorSet.FromString(p.read_bytes())
        for fd in fds.file:
            pool.Add(fd)
    return pool


def _repeated(f) -> bool:
    r = getattr(f, "is_repeated", None)  # protobuf >= 5.28; `label` is gone in 7
    return r if r is not None else f.label == FieldDescriptor.LABEL_REPEATED


# per message type and key prefix, how flatten reads each field, made once:
# (field name, kind, key in the flat dict, detail: the nested plan or the enum's names)
_SCALAR, _LIST, _MAP, _MESSAGES, _MESSAGE, _ENUM = range(6)
_PLANS: dict = {}


def _plan(desc, prefix: str) -> list[tuple[str, int, str, object]]:
    plan = _PLANS.get((desc, prefix))
    if plan is None:
        plan = []
        for f in desc.fields:
            key = prefix + f.name
            if _repeated(f):
                if f.type == FieldDescriptor.TYPE_MESSAGE:
                    kind = _MAP if f.message_type.GetOptions().map_entry else _MESSAGES
                else:
                    kind = _LIST
                plan.append((f.name, kind, key, None))
            elif f.type == FieldDescriptor.TYPE_MESSAGE:
                plan.append((f.name, _MESSAGE, key, _plan(f.message_type, key + ".")))
            elif f.type == FieldDescriptor.TYPE_ENUM:
                names = {n: v.name for n, v in f.enum_type.values_by_number.items()}
                plan.append((f.name, _ENUM, key, names))
            else:
                plan.append((f.name, _SCALAR, key, None))
        _PLANS[(desc, prefix)] = plan
    return plan


def _fill(msg, plan, out: dict) -> dict:
    for name, kind, key, detail in plan:
        v = getattr(msg, name)
        if kind == _SCALAR:
            out[key] = v
        elif kind == _MESSAGE:
            _fill(v, detail, out)
        elif kind == _LIST:
            out[key] = list(v)
        elif kind == _MESSAGES:
            out[key] = [_fill(x, _plan(x.DESCRIPTOR, ""), {}) for x in v]
        elif kind == _MAP:
            out[key] = dict(v)
        else:  # an enum: its value's name, the number if the type does not know it
            out[key] = detail.get(v, v)
    return out


def flatten(msg, prefix: str = "", out: dict | None = None) -> dict:
    """Protobuf message -> flat dict; nested fields as ``a.b``, repeated fields as lists."""
    return _fill(msg, _plan(msg.DESCRIPTOR, prefix), {} if out is None else out)


def load(run_dir) -> dict:
    """Message name -> pandas DataFrame, one row per message: tick, sim_time_ns, publisher,
    seq, then the decoded payload fields."""
    import pandas as pd

    run_dir = Path(run_dir)
    pool = _pool_for(run_dir)
    classes: dict[str, type[Message] | None] = {}
    rows: dict[str, list[dict]] = {}
    for env in iter_envelopes(run_dir / "recording.blr"):
        if env.type not in classes:
            try:
                classes[env.type] = message_factory.GetMessageClass(
                    pool.FindMessageTypeByName(env.type)
                )
            except KeyError:
                classes[env.type] = None
        row = {
            "tick": env.tick,
            "sim_time_ns": env.sim_time_ns,
            "publisher": env.publisher,
            "seq": env.seq,
        }
        cls = classes[env.type]
        if cls is None:
            row["payload"] = env.payload
        else:
            row.update(flatten(cls.FromString(env.payload)))
        rows.setdefault(env.name, []).append(row)
    return {name: pd.DataFrame(r) for name, r in sorted(rows.items())}


def summary(run_dir) -> dict:
    """Counts per message name without decoding payloads (for ``blacklion inspect``)."""
    run_dir = Path(run_dir)
    counts: dict[str, dict] = {}
    p = run_dir / "recording.blr"
    if p.exists():
        for env in iter_envelopes(p):
            c = counts.setdefault(
                env.name,
                {
                    "count": 0,
                    "publisher": env.publisher,
                    "type": env.type,
                    "first_tick": env.tick,
                    "bytes": 0,
                },
            )
            c["count"] += 1
            c["last_tick"] = env.tick
            c["bytes"] += len(env.payload)
    topo = {}
    tp = run_dir / "topology.json"
    if tp.exists():
        topo = json.loads(tp.read_text())
    for name, c in counts.items():
        c["subscribers"] = topo.get("messages", {}).get(name, {}).get("subscribers", [])
    return counts
