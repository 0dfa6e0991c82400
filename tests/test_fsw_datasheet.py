"""fsw/datasheet.toml is the one source of truth: the generated C header, the register table of
fsw/README.md and the Python codec all follow it, nothing keeps a twin by hand."""

from __future__ import annotations

import re
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from blacklion.fsw import datasheet

ROOT = Path(__file__).resolve().parents[1]
FSW = ROOT / "fsw"
GEN = FSW / "tools" / "gen_header.py"
sys.path.insert(0, str(FSW / "tools"))
import gen_header  # noqa: E402


def test_generated_header_matches_the_datasheet(tmp_path, ds):
    out = tmp_path / "datasheet_gen.h"
    r = subprocess.run([sys.executable, str(GEN), "--out", str(out)], capture_output=True)
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    assert "generated — do not edit" in text.splitlines()[1]
    for d in ds.devices.values():
        for reg in d.registers.values():
            m = f"BL_{d.name}_{reg.name}".upper()
            assert f"#define {m}_ADDR 0x{reg.address:04X}u" in text
            assert f"#define {m}_BYTES {reg.size}u" in text
    for c in ds.commands.values():
        assert f"#define BL_FC_{c.name} {c.code}u" in text
        assert f"#define BL_FC_{c.name}_BYTES {c.length}u" in text
    for p in ds.telemetry.values():
        assert f"#define BL_TM_{p.name}_BYTES {p.length}u" in text
        for f in p.fields:
            assert f"#define BL_TM_{p.name}_{f.name.upper()}_OFF {f.offset}u" in text
    # the build's copy, if there is one, is the same file (make regenerates it when stale)
    built = FSW / "build" / "gen" / "datasheet_gen.h"
    if built.exists() and built.stat().st_mtime >= (FSW / "datasheet.toml").stat().st_mtime:
        assert built.read_text() == text


def test_readme_register_table_is_the_generated_one(ds):
    readme = (FSW / "README.md").read_text()
    a = readme.index(gen_header.BEGIN) + len(gen_header.BEGIN)
    b = readme.index(gen_header.END)
    assert readme[a:b].strip() == gen_header.markdown(ds).strip(), (
        "fsw/README.md's table is stale: python3 fsw/tools/gen_header.py --readme fsw/README.md"
    )


def test_no_hand_kept_twin_in_the_c_sources():
    """Only the generated header defines BL_ constants; the C code never spells an address,
    an APID or a packet offset as a number; the generated header is never committed."""
    files = [p for d in ("src", "bsp", "include", "tests") for p in (FSW / d).glob("*.[ch]")]
    assert len(files) >= 10
    for p in files:
        text = p.read_text()
        assert not re.search(r"#define\s+BL_\w+[ \t]+\S", text), p  # include guards only
        for number in ("0x0C40", "0x0C80", "0x0D00", "0x1A0", "0x0A0", "0x424C5342"):
            assert number.lower() not in text.lower(), (p, number)
    tracked = subprocess.run(
        ["git", "ls-files", "fsw"], cwd=ROOT, capture_output=True, text=True
    ).stdout.split()
    assert not [t for t in tracked if t.endswith("datasheet_gen.h") or "/build/" in t]


def test_register_map_is_consistent(ds):
    size = ds.board["register_file_bytes"]
    assert ds.board["endianness"] == "big"
    assert set(ds.devices) == {"SBC", "IOB1", "IOB2", "IOB3"}
    spans = sorted(
        (r.address, r.address + r.size) for d in ds.devices.values() for r in d.registers.values()
    )
    assert all(a1 <= b0 for (_, a1), (b0, _) in zip(spans, spans[1:], strict=False))
    assert spans[-1][1] <= size
    # the paper's devices: wheels 1 and 3 on IOB1, 2 and 4 on IOB2, sensors on IOB3
    assert {"wheel1_voltage", "wheel3_voltage"} <= set(ds.devices["IOB1"].registers)
    assert {"wheel2_voltage", "wheel4_voltage"} <= set(ds.devices["IOB2"].registers)
    assert {"st1_valid", "st2_valid", "rate_valid"} <= set(ds.devices["IOB3"].registers)
    assert ds.telemetry["ADCS_HK"].length <= ds.register("SBC", "dn_queue").count


@pytest.mark.parametrize(
    "edit, message",
    [
        (('offset = 0x04, type = "f32"', 'offset = 0x02, type = "f32"'), "not aligned"),
        (('offset = 0x008, type = "u32"', 'offset = 0x004, type = "u32"'), "overlaps"),
        (("base = 0x0C80", "base = 0x0C40"), "overlaps"),
        (("code = 2", "code = 1"), "function code must be unique"),
        (('endianness = "big"', 'endianness = "middle"'), "must be 'big' or 'little'"),
    ],
)
def test_bad_datasheets_are_refused(tmp_path, edit, message):
    text = (FSW / "datasheet.toml").read_text()
    assert edit[0] in text
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(datasheet.DatasheetError, match=message):
        datasheet.load(p)


def test_telecommand_encoding(ds):
    pkt = ds.encode_command("SET_MODE", seq=5, mode="SUN_POINT")
    assert len(pkt) == ds.commands["SET_MODE"].length == 9
    w0 = int.from_bytes(pkt[0:2], "big")
    assert (w0 >> 13, (w0 >> 12) & 1, (w0 >> 11) & 1, w0 & 0x7FF) == (0, 1, 1, ds.tc_apid)
    assert int.from_bytes(pkt[2:4], "big") == (3 << 14) | 5
    assert int.from_bytes(pkt[4:6], "big") == len(pkt) - 7
    assert pkt[6] == ds.commands["SET_MODE"].code
    assert pkt[8] == ds.enums["adcs_mode"]["SUN_POINT"]
    x = 0xFF
    for b in pkt:
        x ^= b
    assert x == 0  # the cFS-style rule: 0xFF XOR every byte, checksum included
    with pytest.raises(KeyError):
        ds.encode_command("SET_MODE")  # missing argument


def test_telemetry_round_trip_is_big_endian(ds):
    pkt = ds.encode_telemetry(
        "ADCS_HK",
        seq=7,
        seconds=3,
        cycle=0x01020304,
        mode=2,
        wheel_voltage_v=[1.0, -2.0, 0.5, 10.0],
    )
    off = ds.telemetry["ADCS_HK"].fields[0].offset
    assert pkt[off : off + 4] == b"\x01\x02\x03\x04"
    (p,) = ds.decode_packets(pkt)
    assert (p["seq"], p["seconds"], p["cycle"], p["mode"]) == (7, 3, 0x01020304, 2)
    assert p["wheel_voltage_v"] == [1.0, -2.0, 0.5, 10.0]
    with pytest.raises(datasheet.DatasheetError, match="truncated"):
        ds.decode_packets(pkt[:-1])


def test_a_little_endian_board_reads_and_writes_its_registers_little_endian(tmp_path):
    """The byte order is the datasheet's (a little-endian ARM board of one's own); the CCSDS
    packets stay big-endian."""
    p = tmp_path / "le.toml"
    p.write_text((FSW / "datasheet.toml").read_text().replace('"big"', '"little"'))
    le = datasheet.load(p)
    regs = le.new_register_file()
    assert regs[:4] == (0x424C5342).to_bytes(4, "little")
    le.write(regs, "IOB1", "wheel1_voltage", 1.5)
    a = le.register("IOB1", "wheel1_voltage").address
    assert (
        regs[a : a + 4] == struct.pack("<f", 1.5) and le.read(regs, "IOB1", "wheel1_voltage") == 1.5
    )
    pkt = le.encode_command("NOOP", seq=1)
    assert pkt[:2] == (0x1800 | le.tc_apid).to_bytes(2, "big")
