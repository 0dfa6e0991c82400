"""The report generator (src/blacklion/report) on a real run: the flat-sat cut to 120 s, run by
`blacklion run` (which writes the report because the scenario has a [report] table). The
numbers in report.md and report.json are checked against the recording, decoded here
independently with the FSW's datasheet."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from blacklion import recording, scenario
from blacklion.fsw.datasheet import load

SCENARIO = ROOT / "scenarios" / "flatsat.toml"
FIGURES = ("attitude.png", "messages.png", "errors.png", "wheels.png")


def blacklion(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "blacklion", *args], capture_output=True, text=True, **kw
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("report") / "run"
    r = blacklion("run", str(SCENARIO), "--duration", "120", "--out", str(d), "--quiet", cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert f"report: {d / 'report.md'}" in r.stderr
    return d


def hk_packets(d) -> list[dict]:
    data = recording.load(d)
    ds = load()
    return [
        p
        for packets in data["sbc.tm"]["packet"]
        for p in ds.decode_packets(b"".join(packets))
        if p.get("name") == "ADCS_HK"
    ]


def test_files_exist_and_are_pictures(run_dir):
    import matplotlib.image

    for name in FIGURES:
        p = run_dir / name
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        h, w = matplotlib.image.imread(p).shape[:2]
        assert w >= 800 and h >= 600, (name, w, h)
    md = (run_dir / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in md
    assert not list(run_dir.glob("*.tmp"))


def test_time_to_lock_agrees_with_the_telemetry(run_dir):
    hk = hk_packets(run_dir)
    data = recording.load(run_dir)
    monitor_s = data["gs.uplink"]["sim_time_ns"].iloc[0] / 1e9
    lock = next(p for p in hk if p["att_lock"])
    expected = lock["seconds"] + lock["subseconds"] / 65536 - monitor_s
    m = json.loads((run_dir / "report.json").read_text())
    assert m["time_to_lock_s"] == pytest.approx(expected, abs=1e-9)
    assert m["monitor_sent_s"] == monitor_s == 20.0
    md = (run_dir / "report.md").read_text()
    row = next(ln for ln in md.splitlines() if ln.startswith("| time to attitude lock"))
    assert re.search(r"\*\*([0-9.]+) s\*\* after \"monitoring only\"", row).group(1) == (
        f"{expected:.2f}"
    )


def test_sun_error_commands_and_speed_agree_with_the_run(run_dir):
    m = json.loads((run_dir / "report.json").read_text())
    data = recording.load(run_dir)
    sun = data["sc.sun"].iloc[-1]
    assert m["sun_error_final_deg"] == pytest.approx(np.degrees(np.arccos(sun["sun_b.x"])))
    hk = hk_packets(run_dir)
    assert m["fsw_sun_error_final_deg"] == pytest.approx(np.degrees(hk[-1]["sun_error_rad"]))
    assert m["telecommands_sent"] == sum(len(x) for x in data["gs.uplink"]["packet"]) == 2
    assert (
        (m["telecommands_accepted"], m["telecommands_rejected"])
        == (
            hk[-1]["cmd_accept"],
            hk[-1]["cmd_reject"],
        )
        == (2, 0)
    )
    assert [c["args"]["mode"] for c in m["commands"]] == ["MONITOR", "SUN_POINT"]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert m["ticks_per_s"] == summary["ticks_per_s"]
    assert m["real_time_factor"] == summary["real_time_factor"]
    md = (run_dir / "report.md").read_text()
    assert f"real-time factor **{summary['real_time_factor']:.1f}×**" in md
    for name, node in summary["nodes"].items():
        assert m["nodes"][name]["mean_step_us"] == node["mean_step_us"]
        row = next(ln for ln in md.splitlines() if ln.startswith(f"| {name} |"))
        step = node["mean_step_us"]  # None for a listener: it answers at once
        assert f"| {'—' if step is None else f'{step:.1f}'} |" in row
    assert summary["nodes"]["viz"]["kind"] == "listener"
    counts = recording.summary(run_dir)
    assert {n: v["count"] for n, v in m["messages"].items()} == {
        n: v["count"] for n, v in counts.items()
    }
    g = m["ground"][0]
    assert g["decoded_total"] == len(hk) - 1  # the last downlink is decoded after the end
    assert g["lock_s"] == m["lock_s"]


def test_blacklion_report_rewrites_it_and_reads_a_truncated_recording(run_dir, tmp_path):
    d = tmp_path / "copy"
    shutil.copytree(run_dir, d)
    for name in (*FIGURES, "report.md", "report.json"):
        (d / name).unlink()
    rec = d / "recording.blr"
    rec.write_bytes(rec.read_bytes()[:-100])  # a crash mid-tick: the tail is ignored
    r = blacklion("report", str(d))
    assert r.returncode == 0, r.stderr
    assert "truncated" in r.stderr
    for name in FIGURES:
        assert (d / name).exists()
    m = json.loads((d / "report.json").read_text())
    assert m["lock_s"] == json.loads((run_dir / "report.json").read_text())["lock_s"]


def test_report_of_a_directory_without_a_recording_says_so(tmp_path):
    r = blacklion("report", str(tmp_path))
    assert r.returncode == 1
    assert "no recording.blr" in r.stderr and str(tmp_path) in r.stderr


def test_a_missing_message_is_named(run_dir):
    from blacklion.report import ReportError, generate
    from blacklion.report.data import config_for

    c = config_for(run_dir) | {"spacecraft": "probe"}
    with pytest.raises(ReportError, match=r"no 'probe\.truth' messages"):
        generate(run_dir, c)


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ("sun_axis_b = [1.0, 0.0]", "report.sun_axis_b"),
        ("sun_axis_b = [0, 0, 0]", "report.sun_axis_b"),
        ("spacecraft = 3", "report.spacecraft"),
        ("colour = 'red'", "report.colour"),
        ("uplink = [1]", r"report.uplink\[0\]"),
    ],
)
def test_bad_report_table_names_the_field(write_scenario, table, field):
    p = write_scenario(
        f"dt = 0.1\nticks = 1\n[report]\n{table}\n[[nodes]]\nname = 'a'\ntype = 'null'\n"
    )
    with pytest.raises(scenario.ScenarioError, match=rf"{p}: {field}"):
        scenario.load(p)


def test_a_rejected_telecommand_is_reported(tmp_path):
    """scenarios/fsw_closed_loop.toml (no [report] table: the defaults) sends a bad-checksum
    NOOP at 30 s; the report names it rejected, by the checksum counter, and has no wheel
    figure since that scenario does not record sc.rw."""
    from blacklion import runner
    from blacklion.report import generate

    s = scenario.load(ROOT / "scenarios" / "fsw_closed_loop.toml")
    s.ticks = 400
    d = tmp_path / "run"
    summary = runner.run(s, d, quiet=True)
    assert summary["status"] == "completed", summary["error"]
    md = generate(d).read_text()
    m = json.loads((d / "report.json").read_text())
    assert [(c["command"], c["valid"], c["fsw"]) for c in m["commands"]] == [
        ("SET_MODE", True, "accepted"),
        ("NOOP", False, "rejected (checksum)"),
    ]
    assert (m["telecommands_sent"], m["telecommands_accepted"], m["telecommands_rejected"]) == (
        2,
        1,
        1,
    )
    assert m["rejections"] == {"checksum": 1}
    assert "| 30 | `tc.uplink` | tc | NOOP |  | BAD | rejected (checksum) |" in md
    assert not (d / "wheels.png").exists() and "wheels.png" not in md


def test_blacklion_run_says_when_the_report_cannot_be_made(write_scenario, tmp_path):
    """A completed run whose report cannot be written: the reason is printed, the exit code is
    1, and the run directory stays as it is."""
    p = write_scenario(
        "dt = 0.1\nticks = 3\n[controller]\nport = 0\n[report]\nspacecraft = 'probe'\n"
        "[[nodes]]\nname = 'a'\ntype = 'null'\n"
    )
    d = tmp_path / "run"
    r = blacklion("run", str(p), "--out", str(d), "--quiet")
    assert r.returncode == 1, r.stderr
    assert "report of" in r.stderr and "probe.truth" in r.stderr
    assert json.loads((d / "summary.json").read_text())["status"] == "completed"
    assert (d / "recording.blr").exists() and not (d / "report.md").exists()
