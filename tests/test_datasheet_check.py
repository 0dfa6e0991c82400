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
