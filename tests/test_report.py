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
    """The flat-sat cut to 120 s: its two checks "from t = 400 s" never get data, so they fail
    and `blacklion run` exits 3; the report is written all the same."""
    d = tmp_path_factory.mktemp("report") / "run"
    r = blacklion("run", str(SCENARIO), "--duration", "120", "--out", str(d), "--quiet", cwd=ROOT)
    assert r.returncode == 3, r.stderr
    assert "checks: 2 passed, 2 failed" in r.stderr
    assert f"report: {d / 'report.md'}" in r.stderr
    return d


def md_table(md: str, heading: str) -> list[list[str]]:
    """The rows (cells stripped) of the first table under ``## heading`` in report.md."""
    rows, inside = [], False
    for ln in md.splitlines():
        if ln.startswith("## "):
            if inside:
                break
            inside = ln == f"## {heading}"
        elif inside and ln.startswith("|") and not ln.startswith("|--"):
            rows.append([c.strip() for c in re.split(r"(?<!\\)\|", ln)[1:-1]])
    assert rows, f"no table under ## {heading}"
    return rows[1:]  # without the header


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
    # every packet (ADCS_HK and the FSW's EVENTs) but the last downlink's, decoded after the end
    tm = recording.load(run_dir)["sbc.tm"]["packet"]
    assert g["decoded_total"] == sum(len(ps) for ps in tm) - len(tm.iloc[-1])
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


def test_shadow_spans_and_their_words():
    """The eclipse row from the shadow factor: spans out of full sunlight, the umbra in them,
    a run that ends in shadow; no environment recorded, no row."""
    from types import SimpleNamespace

    from blacklion.report.markdown import eclipse_text
    from blacklion.report.metrics import shadow_intervals

    t = np.arange(10.0)
    f = np.array([1, 0.5, 0, 0, 0.5, 1, 1, 0.3, 0.2, 0.1])
    spans = shadow_intervals(SimpleNamespace(shadow_t_s=t, shadow=f))
    assert spans == [
        {"start_s": 1.0, "end_s": 5.0, "umbra_start_s": 2.0, "umbra_end_s": 4.0},
        {"start_s": 7.0, "end_s": None, "umbra_start_s": None, "umbra_end_s": None},
    ]
    assert eclipse_text(spans) == (
        "in shadow 1.0 s–5.0 s (umbra 2.0 s–4.0 s); in shadow 7.0 s–the end (penumbra only)"
        " — grey bands on the figures"
    )
    assert eclipse_text([]).startswith("sunlit throughout")
    assert shadow_intervals(SimpleNamespace(shadow_t_s=None, shadow=None)) == []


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


def test_the_checks_are_listed_with_their_status(run_dir):
    """Every check of summary.json is a row of report.md's Checks table: its expectation,
    window, PASSED/FAILED, when it was decided and why; report.json has them too."""
    summary = json.loads((run_dir / "summary.json").read_text())
    m = json.loads((run_dir / "report.json").read_text())
    assert [c["name"] for c in m["checks"]] == [c["name"] for c in summary["checks"]]
    assert m["checks_failed"] == summary["checks_failed"] == 2
    rows = md_table((run_dir / "report.md").read_text(), "Checks")
    assert len(rows) == len(summary["checks"]) == 4
    for row, c in zip(rows, summary["checks"], strict=True):
        assert row[0] == c["name"]
        assert row[1].startswith(f"`{c['expect']}`")
        assert row[3] == ("PASSED" if c["passed"] else "**FAILED**")
        assert row[4] == f"{c['t_s']:g}"
        assert row[5] == c["detail"]
    lock, true_sun, fsw_sun, rejected = rows
    assert lock[2] == "after SET_MODE(mode=1), within 60 s" and lock[3] == "PASSED"
    assert "2.1 s after SET_MODE at 20 s" in lock[5]
    assert true_sun[2] == "from 400 s" and true_sun[3] == "**FAILED**"
    assert "no data" in true_sun[5] and "no data" in fsw_sun[5]  # the run ended at 120 s
    assert rejected[3] == "PASSED"
    assert "| checks | **2 passed, 2 failed**" in (run_dir / "report.md").read_text()


def test_no_faults_no_fault_table(run_dir):
    md = (run_dir / "report.md").read_text()
    assert "## Faults injected" not in md
    rows = md_table(md, "Command and telemetry timeline")
    tcs = [r for r in rows if r[2] == "TC"]
    assert [r[0] for r in tcs] == ["20.000", "90.000"]
    assert all("**ACCEPTED at" in r[4] for r in tcs)


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory):
    """scenarios/fault_demo.toml (50 s, ~3 s wall) by `blacklion run`: its [report] table
    writes the report with the faults, the corrupted telecommand and the timeline."""
    d = tmp_path_factory.mktemp("fault_report") / "run"
    r = blacklion("run", str(ROOT / "scenarios" / "fault_demo.toml"), "--out", str(d), "--quiet")
    assert r.returncode == 0, r.stderr
    assert f"report: {d / 'report.md'}" in r.stderr
    return d


def test_faults_are_listed_with_what_they_changed(fault_run):
    summary = json.loads((fault_run / "summary.json").read_text())
    m = json.loads((fault_run / "report.json").read_text())
    # counted from the controller.faults records, independently of the controller's counter
    events: dict[int, int] = {}
    for ev in recording.load(fault_run)["controller.faults"]["events"]:
        for e in ev:
            events[e["fault"]] = events.get(e["fault"], 0) + 1
    assert {f["id"]: f["changed"] for f in m["faults"]} == events == {0: 200, 1: 1, 2: 50}
    assert {f["id"]: f["applied"] for f in summary["faults"]} == events
    rows = md_table((fault_run / "report.md").read_text(), "Faults injected")
    assert [(r[0], r[3], r[4], r[5], r[6]) for r in rows] == [
        ("0", "200", "20.000", "39.900", "no"),
        ("1", "1", "30.000", "30.000", "no"),
        ("2", "50", "45.000", "49.900", "yes"),  # the wheel stays failed
    ]
    assert rows[0][1] == "`name = 'sc.st1', kind = 'dropout', start = 20, stop = 40`"


def test_the_timeline_shows_the_rejected_telecommand_and_the_lost_head(fault_run):
    md = (fault_run / "report.md").read_text()
    rows = md_table(md, "Command and telemetry timeline")
    tcs = [r for r in rows if r[2] == "TC"]
    assert [(r[0], r[3]) for r in tcs] == [
        ("5.000", "`tc.uplink`"),
        ("30.000", "`tc.uplink`"),
        ("35.000", "`tc.uplink`"),
    ]
    assert "**ACCEPTED at 5.100 s" in tcs[0][4] and "**ACCEPTED at 35.100 s" in tcs[2][4]
    bad = tcs[1][4]
    assert "[rej_checksum] → **REJECTED at 30.100 s (EVENT CMD_REJECTED CHECKSUM)**" in bad
    assert "the FSW's verdict from its EVENT packets" in md
    assert "corrupted by fault 1 (bitflip" in bad
    tm = [(r[0], r[4]) for r in rows if r[2] == "TM"]
    assert ("20.100", "sensor_valid 0b111 -> 0b110") in tm  # the FSW saw head 1 go
    assert ("40.100", "sensor_valid 0b110 -> 0b111") in tm  # and come back
    assert ("35.100", "mode MONITOR -> SUN_POINT") in tm
    faults = [r for r in rows if r[2] == "FAULT"]
    assert [r[3] for r in faults] == ["`sc.st1`", "`tc.uplink`", "`sbc.rw_voltage`"]
    assert "1 rejected" in md and "| checks | **7 passed, 0 failed**" in md
    assert [r[3] for r in md_table(md, "Checks")] == ["PASSED"] * 7
    m = json.loads((fault_run / "report.json").read_text())
    assert [e["verdict"] for e in m["timeline"] if e["kind"] == "tc"] == [
        "accepted",
        "rejected",
        "accepted",
    ]


def test_timeline_figure_is_in_the_report(fault_run):
    """timeline.png (faults, telecommands, sensor_valid / att_lock / mode) is written and
    linked; what it draws is the timeline checked above (the picture itself is looked at, not
    asserted pixel by pixel)."""
    import matplotlib.image

    md = (fault_run / "report.md").read_text()
    assert "![timeline](timeline.png)" in md
    img = matplotlib.image.imread(fault_run / "timeline.png")
    h, w = img.shape[:2]
    assert w >= 800 and h >= 600
    assert json.loads((fault_run / "report.json").read_text())["figures"]["timeline"] == (
        "timeline.png"
    )


@pytest.mark.slow
def test_a_tightened_check_fails_the_run_and_the_report_says_why(tmp_path):
    """The flat-sat's own checks with the lock window tightened to 1 s (the FSW locks 2.1 s
    after "monitoring only"): `blacklion run` exits 3, and report.md marks it FAILED with the
    reason. 30 s of sim time: the "from t = 400 s" checks fail for want of data."""
    text = SCENARIO.read_text()
    assert text.count("within = 60") == 1
    text = text.replace("within = 60", "within = 1").replace('cwd = ".."', f'cwd = "{ROOT}"')
    p = tmp_path / "flatsat_tight.toml"
    p.write_text(text)
    d = tmp_path / "run"
    r = blacklion("run", str(p), "--duration", "30", "--out", str(d), "--quiet", cwd=ROOT)
    assert r.returncode == 3, r.stderr
    summary = json.loads((d / "summary.json").read_text())
    assert summary["status"] == "completed"
    lock = summary["checks"][0]
    assert lock["name"].startswith("attitude lock") and not lock["passed"]
    assert "never true" in lock["detail"], lock["detail"]
    row = md_table((d / "report.md").read_text(), "Checks")[0]
    assert (row[2], row[3], row[5]) == (
        "after SET_MODE(mode=1), within 1 s",
        "**FAILED**",
        lock["detail"],
    )
    assert [c["passed"] for c in summary["checks"]] == [False, False, False, True]
