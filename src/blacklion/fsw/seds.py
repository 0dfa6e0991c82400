"""The datasheet as a CCSDS SEDS document (Electronic Data Sheets, CCSDS 876.0-B-1).

The paper's roadmap names SEDS as the format a board's datasheet should be exchanged in: this
writes one ``PackageFile`` with a ``DataTypeSet`` holding the scalar types (with their byte
order), an array type per (type, count), one ``ContainerDataType`` per device — its registers
in address order, the gaps as ``PaddingEntry`` — and one per telemetry packet and telecommand
(their fields after the CCSDS headers). No SEDS schema is packaged for this machine, so the
document is checked structurally (tests/test_datasheet_check.py): every container's entries add
up to its device's or packet's size. Only the standard library, like datasheet.py.
"""

from __future__ import annotations

import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

from blacklion.fsw.datasheet import TC_HEADER_BYTES, TM_HEADER_BYTES, TYPES

NS = "http://www.ccsds.org/schema/sois/seds"
_FLOAT = {"f32": "IEEE754_2008_single", "f64": "IEEE754_2008_double"}


def _order(order: str) -> str:
    return "bigEndian" if order == "big" else "littleEndian"


class _Types:
    """The DataTypeSet: each scalar and array type once, named by what it is."""

    def __init__(self, parent: ET.Element):
        self.set = ET.SubElement(parent, "DataTypeSet")
        self.made: set[str] = set()

    def scalar(self, t: str, order: str) -> str:
        name = f"{t}_{order[0]}e" if TYPES[t][1] > 1 else t
        if name in self.made:
            return name
        self.made.add(name)
        bits = 8 * TYPES[t][1]
        if t in _FLOAT:
            e = ET.SubElement(self.set, "FloatDataType", name=name)
            ET.SubElement(
                e, "FloatDataEncoding", encodingAndPrecision=_FLOAT[t], byteOrder=_order(order)
            )
            r = ET.SubElement(e, "Range")
            ET.SubElement(r, "PrecisionRange").text = "single" if t == "f32" else "double"
            return name
        signed = t.startswith("i")
        e = ET.SubElement(self.set, "IntegerDataType", name=name)
        ET.SubElement(
            e,
            "IntegerDataEncoding",
            sizeInBits=str(bits),
            encoding="twosComplement" if signed else "unsigned",
            byteOrder=_order(order),
        )
        lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        r = ET.SubElement(e, "Range")
        ET.SubElement(
            r, "MinMaxRange", rangeType="inclusiveMinInclusiveMax", min=str(lo), max=str(hi)
        )
        return name

    def of(self, t: str, count: int, order: str) -> str:
        base = self.scalar(t, order)
        if count == 1:
            return base
        name = f"{base}_x{count}"
        if name not in self.made:
            self.made.add(name)
            e = ET.SubElement(self.set, "ArrayDataType", name=name, dataTypeRef=base)
            ET.SubElement(ET.SubElement(e, "DimensionList"), "Dimension", size=str(count))
        return name


def _container(types: _Types, name: str, desc: str, entries, size: int, order: str) -> None:
    """``entries``: (name, type, count, offset, description) from the container's start."""
    c = ET.SubElement(types.set, "ContainerDataType", name=name)
    if desc:
        c.set("shortDescription", desc)
    lst, at = ET.SubElement(c, "EntryList"), 0
    for ename, t, count, off, edesc in sorted(entries, key=lambda e: e[3]):
        if off > at:
            ET.SubElement(lst, "PaddingEntry", sizeInBits=str(8 * (off - at)))
        e = ET.SubElement(lst, "Entry", name=ename, type=types.of(t, count, order))
        if edesc:
            e.set("shortDescription", edesc)
        at = off + TYPES[t][1] * count
    if size > at:
        ET.SubElement(lst, "PaddingEntry", sizeInBits=str(8 * (size - at)))


def _fields(specs):
    """A packet's fields one after another (datasheet.py lays them out so): from its body's
    start, after the CCSDS headers."""
    off, out = 0, []
    for f in specs:
        n = f.get("count", 1)
        out.append((f["name"], f["type"], n, off, f.get("description", "")))
        off += TYPES[f["type"]][1] * n
    return out, off


def seds(path: str | Path) -> str:
    """The SEDS XML of the datasheet at ``path`` (one that ``check`` passes)."""
    raw = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    b = raw["board"]
    order = b["endianness"]
    root = ET.Element("PackageFile", xmlns=NS)
    pkg = ET.SubElement(root, "Package", name=b.get("name", "board"))
    pkg.set(
        "shortDescription",
        f"{b['register_file_bytes']}-byte register file, {order}-endian, "
        f"{b.get('cycle_hz', '?')} Hz cycle (datasheet version {b.get('version', '?')})",
    )
    types = _Types(pkg)
    for d in sorted(raw.get("devices", []), key=lambda d: d["base"]):
        entries = [
            (r["name"], r["type"], r.get("count", 1), r["offset"], r.get("description", ""))
            for r in d.get("registers", [])
        ]
        _container(types, d["name"], d.get("description", ""), entries, d["size"], order)
    for p in raw.get("telemetry", {}).get("packets", []):  # CCSDS fields: big-endian
        entries, end = _fields(p.get("fields", []))
        desc = f"APID {p['apid']:#05x}; the body after the {TM_HEADER_BYTES}-byte headers"
        _container(types, p["name"], desc, entries, end, "big")
    tc = raw.get("telecommand", {})
    for c in tc.get("commands", []):
        entries, end = _fields(c.get("args", []))
        desc = (
            f"APID {tc['apid']:#05x}, function code {c['code']}; the arguments after the "
            f"{TC_HEADER_BYTES}-byte headers"
        )
        _container(types, f"TC_{c['name']}", desc, entries, end, "big")
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, "unicode") + "\n"
