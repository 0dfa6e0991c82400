"""`blacklion datasheet check|show`: every error of a board's datasheet, each with its line."""

import subprocess
import sys

from conftest import ROOT

from blacklion.fsw import check

# A small board of one's own (little-endian ARM, three wheels, a rate sensor), as a team with
# its own flight software writes it; then the same with one mistake of each kind.
GOOD = """\
[board]
name = "my-arm-board"
version = 1
endianness = "little"
register_file_bytes = 1024
cycle_hz = 10
magic = 0x4D594252

[[devices]]
name = "CTRL"
base = 0x000
size = 0x40
registers = [
  { name = "magic", offset = 0x00, type = "u32", access = "board" },
  { name = "cycle", offset = 0x04, type = "u32", access = "board" },
]

[[devices]]
name = "GYRO"
base = 0x040
size = 0x40
registers = [
  { name = "valid", offset = 0x00, type = "u32", access = "board" },
  { name = "omega", offset = 0x08, type = "f64", count = 3, access = "board" },
]

[[devices]]
name = "WHEELS"
base = 0x080
size = 0x40
registers = [
  { name = "voltage", offset = 0x00, type = "f32", count = 3, access = "fsw" },
]

[telecommand]
apid = 0x100
max_bytes = 32
commands = []

[telemetry]
packets = [
  { name = "HK", apid = 0x101, fields = [{ name = "cycle", type = "u32" }] },
]
"""


def _write(tmp_path, text):
    p = tmp_path / "board.toml"
    p.write_text(text)
    return p


def test_a_datasheet_of_another_board_and_byte_order_checks_clean(tmp_path):
    p = _write(tmp_path, GOOD)
    assert check.check(p) == []
    table = check.show(p)
    assert "little-endian" in table and "| 0x0048 | GYRO | omega | f64[3] | 24 | board |" in table


def test_every_error_is_named_with_its_line(tmp_path):
    bad = (
        GOOD.replace('endianness = "little"', 'endianness = "middle"')
        .replace('{ name = "cycle", offset = 0x04', '{ name = "cycle", offset = 0x02')
        .replace('{ name = "omega", offset = 0x08, type = "f64", count = 3', '{ name = "omega", offset = 0x30, type = "f64", count = 3')
        .replace('{ name = "voltage", offset = 0x00, type = "f32"', '{ name = "voltage", offset = 0x00, type = "float"')
        .replace("base = 0x080", "base = 0x060")
        .replace("apid = 0x101", "apid = 0x100")
    )  # fmt: skip
    lines = bad.splitlines()
    got: dict[tuple[int, str], str] = {}
    for p in check.check(_write(tmp_path, bad)):
        got[(p.line, p.field)] = got.get((p.line, p.field), "") + p.text + "; "

    def line(s):
        return next(i + 1 for i, t in enumerate(lines) if s in t)

    assert "must be 'big' or 'little'" in got[(line("endianness"), "board.endianness")]
    assert "not aligned for u32" in got[(line('name = "cycle"'), "CTRL.cycle")]
    assert "overlaps CTRL.magic" in got[(line('name = "cycle"'), "CTRL.cycle")]
    assert "ends beyond the device" in got[(line('name = "omega"'), "GYRO.omega")]
    assert "unknown type 'float'" in got[(line('name = "voltage"'), "WHEELS.voltage")]
    assert "not a multiple of 64" in got[(line("base = 0x060"), "WHEELS.base")]
    wheels = line('name = "WHEELS"') - 1  # its [[devices]] header
    assert "overlaps device GYRO" in got[(wheels, "device WHEELS")]
    assert "APID 0x100 is also telecommand.apid's" in got[(line('name = "HK"'), "packet HK")]


def test_the_command_exits_2_with_a_line_per_problem_and_0_on_the_shipped_datasheet(tmp_path):
    bad = _write(tmp_path, GOOD.replace('count = 3, access = "fsw"', 'count = 0, access = "rw"'))
    r = subprocess.run(
        [sys.executable, "-m", "blacklion", "datasheet", "check", str(bad)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    err = r.stderr.splitlines()
    assert len(err) == 2 and all(e.startswith(f"{bad}:") for e in err), r.stderr
    assert "count must be an integer >= 1" in r.stderr and "access must be" in r.stderr
    shipped = ROOT / "fsw" / "datasheet.toml"
    r = subprocess.run(
        [sys.executable, "-m", "blacklion", "datasheet", "show", str(shipped)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0 and "| 0x0c40 | IOB1 | wheel1_voltage | f32 | 4 | fsw |" in r.stdout


def test_the_seds_export_holds_every_register_and_field_at_its_size(tmp_path):
    """No SEDS schema is packaged here: the document is checked structurally — every device's
    and packet's container adds up to its size, each register at its offset and byte order."""
    import xml.etree.ElementTree as ET

    from blacklion.fsw import datasheet, seds

    ns = {"s": "http://www.ccsds.org/schema/sois/seds"}
    for path in (ROOT / "fsw" / "datasheet.toml", _write(tmp_path, GOOD)):
        root = ET.fromstring(seds.seds(path))
        types = root.find("s:Package/s:DataTypeSet", ns)
        bits = {}
        for e in types:
            tag = e.tag.split("}")[1]
            if tag == "IntegerDataType":
                bits[e.get("name")] = int(e.find("s:IntegerDataEncoding", ns).get("sizeInBits"))
            elif tag == "FloatDataType":
                enc = e.find("s:FloatDataEncoding", ns).get("encodingAndPrecision")
                bits[e.get("name")] = 32 if enc.endswith("single") else 64
        for e in types.findall("s:ArrayDataType", ns):
            n = int(e.find("s:DimensionList/s:Dimension", ns).get("size"))
            bits[e.get("name")] = n * bits[e.get("dataTypeRef")]

        def layout(name, types=types, bits=bits):
            c = types.find(f"s:ContainerDataType[@name='{name}']", ns)
            at, out = 0, {}
            for e in c.find("s:EntryList", ns):
                if e.tag.endswith("PaddingEntry"):
                    at += int(e.get("sizeInBits"))
                else:
                    out[e.get("name")] = (at // 8, e.get("type"))
                    at += bits[e.get("type")]
            return at // 8, out

        raw = __import__("tomllib").loads(path.read_text())
        order = "be" if raw["board"]["endianness"] == "big" else "le"
        for d in raw["devices"]:
            size, regs = layout(d["name"])
            assert size == d["size"], d["name"]
            for r in d["registers"]:
                off, t = regs[r["name"]]
                assert off == r["offset"], (d["name"], r["name"])
                assert t.startswith(r["type"]) and (r["type"] == "u8" or f"_{order}" in t)
        if path.name == "datasheet.toml":
            ds = datasheet.load(path)
            for p in ds.telemetry.values():
                size, _ = layout(p.name)
                assert size == p.length - datasheet.TM_HEADER_BYTES, p.name
