"""Yamcs in the loop, for real: scenarios/fsw_yamcs.toml shortened — the Basilisk spacecraft,
the C++ SBC node running the PowerPC flight software under qemu-ppc, and the yamcs node
starting Yamcs 5.13 (`make yamcs`), paced to real time. While the run goes, the node runs the
paper's sequence (compressed) as a procedure on YamcsGround, and this test commands through
yamcs-client, sends a telecommand to the node past Yamcs (dropped), and opens the web interface
in headless Chromium. After the run, the recording is decoded by the headless station's
mission database (space-packet-parser) and compared with what Yamcs decoded."""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import threading
import time
from pathlib import Path

import pytest
from conftest import ROOT, browser_page

from blacklion import recording, runner, scenario

SCENARIO = ROOT / "scenarios" / "fsw_yamcs.toml"
SBC = ROOT / "build" / "cpp" / "blacklion-sbc-node"
ELF = ROOT / "fsw" / "build" / "ppc" / "blacklion-fsw"
LIB = ROOT / "build" / "yamcs" / "lib"
MDB = ROOT / "ground" / "mdb" / "blacklion.xml"
ARTIFACT = ROOT / "build" / "test-artifacts" / "yamcs.png"
DURATION_S = 50.0  # sim seconds at pace 1: the live checks below must fit in it
PARAMS = {"monitor_at_s": 2.0, "lock_timeout_s": 30.0, "sun_point_at_s": 12.0, "sun_timeout_s": 0}
Q = "/BlackLion/ADCS_HK_"

needs_all = pytest.mark.skipif(
    not (
        SBC.exists()
        and ELF.exists()
        and shutil.which("qemu-ppc")
        and shutil.which("java")
        and any(LIB.glob("yamcs-core-*.jar"))
        and MDB.exists()
    ),
    reason="needs make cpp fsw mdb yamcs, qemu-ppc and Java",
)


def wait(cond, timeout_s: float, what: str, live=None):
    """Poll ``cond`` until it returns something truthy (deadline, no fixed sleeps)."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if live is not None and not live.thread.is_alive():
            pytest.fail(f"the run ended while waiting for {what}: {live.summary}")
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout_s:g} s")
        time.sleep(0.05)


class Live:
    """The run in a background thread, Yamcs reachable through yamcs-client."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        self.summary: dict | None = None
        self.error: BaseException | None = None
        self.thread: threading.Thread
        self.info: dict = {}
        self.values: dict[int, dict] = {}  # ADCS_HK cycle -> Yamcs's values of that packet
        self.gen_time: dict[int, object] = {}  # cycle -> Yamcs generation time

    def on_data(self, data) -> None:
        by_time: dict = {}
        for pv in data.parameters:
            by_time.setdefault(pv.generation_time, {})[pv.name] = pv.eng_value
        for t, vals in by_time.items():
            cycle = vals.get(Q + "cycle")
            if cycle is not None:
                self.values.setdefault(cycle, {}).update(vals)
                self.gen_time[cycle] = t

    def value(self, field: str):
        v = self.processor.get_parameter_value(Q + field)
        return None if v is None else v.eng_value


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    from yamcs.client import YamcsClient

    run_dir = tmp_path_factory.mktemp("yamcs") / "run"
    s = scenario.load(SCENARIO)
    s.ticks = int(round(DURATION_S * 1e9 / s.dt_ns))
    s.pace = 1.0
    g = s.node("ground").config
    g["http_port"] = 0  # never a fixed port in a test
    g["params"] = PARAMS
    s.node("sbc").config["regfile"] = str(run_dir.parent / "sbc.regs")
    lv = Live(run_dir)

    def go():
        try:
            lv.summary = runner.run(s, run_dir, quiet=True)
        except BaseException as exc:  # noqa: BLE001 - reported by the tests
            lv.error = exc

    lv.thread = threading.Thread(target=go, name="run", daemon=True)
    lv.thread.start()
    info = run_dir / "ground" / "yamcs.json"
    wait(lambda: info.exists() or not lv.thread.is_alive(), 150, "Yamcs to start")
    assert info.exists(), (lv.summary, lv.error)
    lv.info = json.loads(info.read_text())
    lv.client = YamcsClient(lv.info["address"])
    lv.processor = lv.client.get_processor("blacklion", "realtime")
    names = [p.qualified_name for p in lv.client.get_mdb("blacklion").list_parameters()]
    sub = lv.processor.create_parameter_subscription(
        [n for n in names if n.startswith(Q)], on_data=lv.on_data
    )
    yield lv
    lv.thread.join(DURATION_S + 120)
    try:
        sub.cancel()
        lv.client.close()
    except Exception:  # noqa: BLE001 - Yamcs is gone by now
        pass


@pytest.fixture(scope="module")
def ended(live):
    """The run finished: summary, the recording's ADCS_HK packets decoded by the headless
    station's mission database, and the raw bytes of each."""
    from blacklion.ground.mdb import MissionDatabase

    live.thread.join(DURATION_S + 120)
    assert not live.thread.is_alive(), "the run did not end"
    assert live.error is None, repr(live.error)
    mdb = MissionDatabase.load(MDB)
    data = recording.load(live.run_dir)
    hk, raw = {}, {}
    for t_ns, packets in zip(data["sbc.tm"]["sim_time_ns"], data["sbc.tm"]["packet"], strict=True):
        for p in packets:
            d = mdb.decode(p)
            if d.name != "ADCS_HK":
                continue  # the FSW's EVENT packets
            hk[d.values["ADCS_HK.cycle"]] = {"t_s": t_ns / 1e9, **d.values}
            raw[d.values["ADCS_HK.cycle"]] = p
    return live.summary, data, hk, raw


# ---- without Yamcs -----------------------------------------------------------------------
def test_config_errors_name_the_field():
    from blacklion.nodes.yamcs.config import validate

    with pytest.raises(scenario.ScenarioError, match=r"config\.epoch_utc"):
        validate({"epoch_utc": "new year"}, "s.toml", "config")
    with pytest.raises(scenario.ScenarioError, match=r"config\.tm_port"):
        validate({"tm_port": 70000}, "s.toml", "config")
    with pytest.raises(scenario.ScenarioError, match=r"config\.procedure"):
        validate({"procedure": "ground/procedures/none.py"}, "s.toml", "config")
    with pytest.raises(scenario.ScenarioError, match=r"config\.sbc_tm"):
        validate({"sbc_tm": "x"}, "s.toml", "config")


def test_template_placeholders_are_all_filled():
    from blacklion.nodes.yamcs.server import ETC_TEMPLATE, PLACEHOLDER, YamcsError, render

    values = dict.fromkeys(
        ["HTTP_PORT", "TM_PORT", "TC_PORT", "EPOCH_UTC", "MDB_FILE", "DATA_DIR", "DISPLAYS_DIR"],
        "1",
    )
    for f in ETC_TEMPLATE.iterdir():
        assert PLACEHOLDER.search(render(f.read_text(), values, str(f))) is None, f
    with pytest.raises(YamcsError, match="@TC_PORT@"):
        render("port: @TC_PORT@", {}, "x.yaml")


def test_yamcs_missing_jars_is_a_clear_error(tmp_path):
    from blacklion.nodes.yamcs.server import YamcsError, YamcsServer

    with pytest.raises(YamcsError, match="make yamcs"):
        YamcsServer(work_dir=tmp_path, tc_port=1, lib=tmp_path / "nolib").start()
    # Yamcs's jars without ours (the preprocessor the instance names): the same, naming it
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "yamcs-core-5.13.2.jar").write_bytes(b"")
    with pytest.raises(YamcsError, match="blacklion-yamcs jar not found.*make yamcs"):
        YamcsServer(work_dir=tmp_path, tc_port=1, lib=lib).start()


KILLED_PARENT = """
import sys, threading
from pathlib import Path
from blacklion.nodes.yamcs.server import YamcsServer

s = YamcsServer(work_dir=Path(sys.argv[1]), tc_port=9)
s.start()
print(s.proc.pid, flush=True)
threading.Event().wait()  # until killed
"""


@needs_all
def test_yamcs_dies_with_the_process_that_started_it(tmp_path):
    """SIGKILL to the node's process (no finish, no atexit): the kernel ends Yamcs too."""
    import signal
    import subprocess
    import sys

    p = subprocess.Popen(
        [sys.executable, "-c", KILLED_PARENT, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        java = int(p.stdout.readline())
        os.kill(java, 0)  # Yamcs is running
    finally:
        p.kill()
        p.wait()

    def gone():
        try:
            os.kill(java, 0)
        except ProcessLookupError:
            return True
        try:  # a zombie not yet reaped by init counts as gone
            return Path(f"/proc/{java}/stat").read_text().split()[2] == "Z"
        except OSError:
            return True

    try:
        wait(gone, 10, f"Yamcs (pid {java}) to die with its parent")
    finally:
        if not gone():  # never leave it behind, even when the test fails
            os.killpg(java, signal.SIGKILL)


@needs_all
def test_slow_yamcs_start_keeps_the_telemetry_until_it_is_up(tmp_path, monkeypatch):
    """initialize gives up waiting (initialize_wait_s) before Yamcs answers: the node goes on,
    keeps the downlink, and hands all of it to Yamcs once it is up, with its mission time."""
    from blacklion.fsw.datasheet import load
    from blacklion.nodes.yamcs.router import YamcsRouter
    from blacklion.router import NodeContext
    from blacklion.sim.v1.spacecraft_pb2 import CcsdsPackets

    monkeypatch.delenv("BLACKLION_RUN_DIR", raising=False)
    ds = load()
    r = YamcsRouter()
    cfg = {"initialize_wait_s": 0.5, "work_dir": str(tmp_path / "w")}
    r.initialize(NodeContext("ground", cfg, 100_000_000, 0, 100, 0))
    try:
        assert not r._ready.is_set()  # initialize returned before Yamcs was up
        for k in range(5):
            pkt = ds.encode_telemetry("ADCS_HK", k, 0, k * 6553, cycle=k)
            r.route_in("sbc.tm", CcsdsPackets(time_tag_ns=k, packet=[pkt]), None)
        r._time.put(12_300)  # a step's mission time, before Yamcs is up
        wait(r._ready.is_set, 90, "Yamcs to come up")
        from yamcs.client import YamcsClient

        from blacklion.ground.yamcs_ground import parse_utc

        client = YamcsClient(r.info["address"])
        try:

            def tm_in():
                return {link.name: link.in_count for link in client.list_links("blacklion")}["tm"]

            wait(lambda: tm_in() == 5, 10, "Yamcs to count the 5 kept packets")
            wait(lambda: r._time.set_ms == 12_300, 10, "the mission time")
            t = (client.get_time("blacklion") - parse_utc(r.cfg["epoch_utc"])).total_seconds()
        finally:
            client.close()
        assert r.tm_sent == 5 and t == 12.3
    finally:
        r.finish("completed")
    assert r.server.proc is None  # stopped


# ---- live: while the run goes --------------------------------------------------------------@needs_all
def test_web_interface_shows_adcs_housekeeping(live, tmp_path):
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    url = live.info["displays"]["ADCS_HK"]
    assert url.endswith("/telemetry/displays/files/ADCS_HK.par?c=blacklion__realtime")
    with browser_page(1400, 1000) as (page, errors):
        page.goto(url, timeout=60_000)
        # the parameter table fills in with live values: wait for the mode's label
        page.get_by_text("SUN_POINT").first.wait_for(timeout=60_000)
        page.get_by_text("ADCS_HK_cmd_accept").first.wait_for(timeout=10_000)
        text = page.inner_text("body")
        shot = tmp_path / "yamcs.png"
        page.screenshot(path=str(shot), full_page=True)
        # manual commanding, as a person would: Commanding > Send a command > NOOP > Send
        before = live.value("cmd_accept")
        page.goto(
            url.split("/telemetry/")[0] + "/commanding/send/BlackLion/NOOP?c=" + url.split("?c=")[1]
        )
        send = page.get_by_role("button", name="Send")
        acks = page.get_by_text("Yamcs acknowledgments").first
        for attempt in range(3):
            send.click()
            try:
                acks.wait_for(timeout=10_000)
                break
            except PlaywrightTimeout:
                # a click that landed before the form was ready sends nothing (seen once
                # under load): click again, but only if no command went out
                if attempt == 2 or live.value("cmd_accept") != before:
                    raise
        wait(lambda: live.value("cmd_accept") == before + 1, 10, "the GUI's NOOP", live)
        page.screenshot(path=str(tmp_path / "yamcs-command.png"), full_page=True)
    ARTIFACT.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(shot, ARTIFACT)
    shutil.copyfile(tmp_path / "yamcs-command.png", ARTIFACT.with_name("yamcs-command.png"))
    print(
        f"\nYamcs web interface screenshots: {ARTIFACT}, yamcs-command.png beside it (and {shot})"
    )
    for name in ("ADCS_HK_cycle", "ADCS_HK_att_lock", "ADCS_HK_sigma_est_0", "ADCS_HK_mode"):
        assert name in text, name
    assert shot.stat().st_size > 10_000


def test_web_interface_shows_alarms_verifiers_history_and_events(live, tmp_path):
    """What an operator looks at, in the browser while the run goes: the alarm list holds a
    limit alarm of the datasheet, the command history shows the procedure's SET_MODE with its
    Complete verifier OK (SUCCESS), a parameter's chart is drawn from the parameter archive's
    samples (points, not an empty plot), and the event list shows the FSW's events."""

    from blacklion.ground.mdb import MissionDatabase

    limited = {
        "/BlackLion/" + n.replace(".", "_").replace("[", "_").replace("]", "")
        for n in MissionDatabase.load(MDB).limits
    }
    base, c = live.info["url"], "?c=blacklion__realtime"
    wait(lambda: live.value("mode") in ("MONITOR", "SUN_POINT"), 60, "the first command", live)
    with browser_page(1400, 1000) as (page, errors):
        # alarms: a row naming a parameter the datasheet limits
        page.goto(base + "/alarms" + c, timeout=60_000)
        page.get_by_text("/BlackLion/ADCS_HK_").first.wait_for(timeout=60_000)
        rows = page.locator("tr").all_inner_texts()
        shown = {w for r in rows for w in r.split() if w.startswith("/BlackLion/")}
        assert shown and shown <= limited, (shown, rows)
        page.screenshot(path=str(tmp_path / "alarms.png"), full_page=True)
        # command history: SET_MODE, its completion SUCCESS (the Complete verifier)
        page.goto(base + "/commanding/history" + c, timeout=60_000)
        row = page.locator("tr", has_text="/BlackLion/SET_MODE").first
        row.wait_for(timeout=60_000)
        page.locator("tr", has_text="/BlackLion/SET_MODE").filter(
            has_text="SUCCESS"
        ).first.wait_for(timeout=60_000)
        page.screenshot(path=str(tmp_path / "commands.png"), full_page=True)
        # a parameter's chart: the archive's samples it is drawn from hold points
        with page.expect_response(
            lambda r: "/parameters/BlackLion/ADCS_HK_cycle/samples" in r.url, timeout=60_000
        ) as got:
            page.goto(
                base + "/telemetry/parameters/BlackLion/ADCS_HK_cycle/-/chart" + c,
                timeout=60_000,
            )
        samples = got.value.json().get("sample", [])
        assert sum(s.get("n", 0) for s in samples) >= 10, samples[:3]
        page.locator("canvas").first.wait_for(timeout=30_000)
        page.screenshot(path=str(tmp_path / "chart.png"), full_page=True)
        # the event list: the FSW's mode change and the accepted command, source FSW
        page.goto(base + "/events" + c, timeout=60_000)
        page.locator("tr", has_text="MODE_CHANGED").first.wait_for(timeout=60_000)
        events = page.locator("tr", has_text="FSW").all_inner_texts()
        assert any("CMD_ACCEPTED" in e for e in events), events
        page.screenshot(path=str(tmp_path / "events.png"), full_page=True)
    for name in ("alarms", "commands", "chart", "events"):
        shutil.copyfile(tmp_path / f"{name}.png", ARTIFACT.with_name(f"yamcs-{name}.png"))


@needs_all
def test_parameter_archive_answers_the_history_api(live):
    """The instance has a parameter archive: a parameter's history (web interface's History
    and Chart tabs, /api/archive/.../parameters/...) answers with values, not HTTP 500."""
    import datetime as dt

    wait(lambda: len(live.values) > 30, 60, "30 packets in Yamcs", live)
    archive = live.client.get_archive("blacklion")
    t0 = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
    t1 = t0 + dt.timedelta(seconds=DURATION_S + 10)

    def history():
        return list(archive.list_parameter_values(Q + "cycle", start=t0, stop=t1, page_size=20))

    got = wait(history, 30, "the history of ADCS_HK_cycle", live)
    assert all(v.generation_time >= t0 for v in got)
    samples = archive.sample_parameter_values(Q + "cycle", start=t0, stop=t1, sample_count=10)
    assert sum(s.parameter_count for s in samples) > 0


@needs_all
def test_fsw_events_and_command_verifiers_in_yamcs(live):
    """The FSW's EVENT packets are Yamcs events (source FSW, INFO for normal ones); each
    command's Complete verifier turns OK on the FSW's CMD_ACCEPTED event; alarms come from
    the datasheet's limits."""
    archive = live.client.get_archive("blacklion")

    def fsw_events():
        return [e for e in archive.list_events() if e.source == "FSW"]

    evs = wait(
        lambda: [e for e in fsw_events() if "SET_MODE" in e.message and "accepted" in e.message],
        60,
        "the FSW's event for SET_MODE",
        live,
    )
    assert all(e.severity == "INFO" for e in evs)
    assert any(e.event_type == "MODE_CHANGED" for e in fsw_events())

    def completed():
        out = {}
        for h in archive.list_command_history():
            out.setdefault(h.name, []).append(h.attributes.get("CommandComplete_Status"))
        return out if "OK" in out.get("/BlackLion/SET_MODE", []) else None

    wait(completed, 60, "SET_MODE's verifier OK", live)
    from blacklion.ground.mdb import MissionDatabase

    limited = {
        "/BlackLion/" + n.replace(".", "_").replace("[", "_").replace("]", "")
        for n in MissionDatabase.load(MDB).limits
    }
    alarms = wait(lambda: live.processor.list_alarms(), 60, "an alarm", live)
    assert {a.name for a in alarms} <= limited


@needs_all
def test_procedure_on_yamcs_ground_commands_the_paper_sequence(live):
    """The node's procedure (paper_sequence.py on YamcsGround) brings the FSW to SUN_POINT."""
    wait(lambda: live.value("mode") == "SUN_POINT", 60, "SUN_POINT from the procedure", live)
    assert live.value("att_lock") == 1  # SUN_POINT is accepted only with attitude lock
    assert live.value("cmd_accept") >= 2 and live.value("cmd_reject") == 0


@needs_all
def test_command_issued_through_yamcs_client_reaches_the_fsw(live):
    wait(lambda: live.value("mode") == "SUN_POINT", 60, "the procedure's commands", live)
    before = live.value("cmd_accept")
    live.processor.issue_command("/BlackLion/NOOP")
    wait(lambda: live.value("cmd_accept") == before + 1, 10, "cmd_accept + 1", live)
    assert live.value("last_function_code") == 0  # NOOP's
    assert live.value("cmd_reject") == 0


@needs_all
def test_telecommand_port_takes_only_yamcs_datagrams(live):
    """A valid telecommand sent straight to the node's telecommand port (bypassing Yamcs's
    command history) is dropped and said in the node's log; Yamcs's own still go up."""
    from blacklion.fsw.datasheet import load

    accepted = live.value("cmd_accept")
    log = live.run_dir / "logs" / "ground.log"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(load().encode_command("NOOP", 7), ("127.0.0.1", live.info["tc_port"]))
        port = s.getsockname()[1]
    wait(lambda: f"from 127.0.0.1:{port} dropped" in log.read_text(), 10, "the drop", live)
    live.processor.issue_command("/BlackLion/NOOP")  # then one through Yamcs
    wait(lambda: live.value("cmd_accept") == accepted + 1, 10, "Yamcs's NOOP", live)
    assert live.value("cmd_reject") == 0 and live.value("mode") == "SUN_POINT"


@needs_all
def test_yamcs_refuses_an_unknown_command_argument(live):
    """A command with an argument the MDB lacks fails in Yamcs's command history with the
    project validator's words (Yamcs alone would send NOOP() without it); nothing goes up."""
    wait(lambda: live.value("mode") == "SUN_POINT", 60, "the procedure's commands", live)
    accepted = live.value("cmd_accept")
    sent = {link.name: link.out_count for link in live.client.list_links("blacklion")}["tc"]
    cmd = live.processor.issue_command("/BlackLion/NOOP", args={"bogus": 1})
    archive = live.client.get_archive("blacklion")

    def failed():
        for h in archive.list_command_history():
            if h.id == cmd.id and h.attributes.get("CommandComplete_Status") == "NOK":
                return h.attributes
        return None

    attrs = wait(failed, 30, "the refusal in the command history", live)
    why = "telecommand NOOP refused: unknown argument 'bogus' (arguments: none)"
    assert attrs["CommandComplete_Message"] == why
    assert attrs["Acknowledge_Sent_Status"] == "NOK" and "ccsds-seqcount" not in attrs
    links = {link.name: link.out_count for link in live.client.list_links("blacklion")}
    assert links["tc"] == sent
    live.processor.issue_command("/BlackLion/NOOP")  # the next one goes up, as ever
    wait(lambda: live.value("cmd_accept") == accepted + 1, 10, "the next NOOP", live)
    assert live.value("cmd_reject") == 0


@needs_all
def test_yamcs_ground_from_outside_the_run(live):
    """YamcsGround.connect(yamcs.json): the procedure API against the running Yamcs."""
    from blacklion.ground.procedure import CommandRefused, UnknownParameter
    from blacklion.ground.yamcs_ground import YamcsGround

    ground = YamcsGround.connect(live.run_dir / "ground" / "yamcs.json")
    try:
        t0 = ground.now_s()  # Yamcs's mission time, which the node keeps at sim time
        assert 10.0 < t0 < DURATION_S
        ground.wait_until(t0 + 0.5)
        assert ground.now_s() >= t0 + 0.5
        assert ground.wait_for("ADCS_HK.mode", lambda m: m == "SUN_POINT", 5.0) == "SUN_POINT"
        assert isinstance(ground.value("ADCS_HK.sigma_est[2]"), float)
        with pytest.raises(UnknownParameter, match="ADCS_HK.nope"):
            ground.value("ADCS_HK.nope")
        sent = {link.name: link.out_count for link in live.client.list_links("blacklion")}["tc"]
        with pytest.raises(CommandRefused, match="TUMBLE"):
            ground.send("SET_MODE", mode="TUMBLE")
        with pytest.raises(CommandRefused, match="LAUNCH"):
            ground.send("LAUNCH")
        # the procedure API refuses an unknown argument before Yamcs sees it (as the headless
        # station does; Yamcs then refuses it too: test_yamcs_refuses_an_unknown_...)
        with pytest.raises(CommandRefused, match="unknown argument 'bogus'"):
            ground.send("NOOP", bogus=1)
        links = {link.name: link.out_count for link in live.client.list_links("blacklion")}
        assert links["tc"] == sent  # refused before Yamcs saw them
    finally:
        ground.close()


@needs_all
def test_procedure_run_by_hand_against_the_running_yamcs(live, tmp_path):
    import subprocess
    import sys

    proc = tmp_path / "probe.py"
    proc.write_text(
        "def procedure(ground, wait_s=0.3, field='cycle'):\n"
        "    c = ground.value('ADCS_HK.' + field)\n"
        "    ground.wait(wait_s)\n"
        "    ground.wait_for('ADCS_HK.' + field, lambda v: v > c, 5.0)\n"
        "    ground.log(f'{field} went on from {c}')\n"
    )
    info = live.run_dir / "ground" / "yamcs.json"
    cmd = [sys.executable, "-m", "blacklion.ground.yamcs_ground", str(info), str(proc)]
    r = subprocess.run([*cmd, "wait_s=0.2"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "cycle went on from" in r.stderr and "probe.py done" in r.stderr
    from blacklion.ground.yamcs_ground import main

    assert main([str(info), str(proc), "field=nope"]) == 1  # a failing procedure: exit 1


# ---- after the run -------------------------------------------------------------------------
@needs_all
def test_run_completed_and_nothing_left_behind(ended, live):
    summary, *_ = ended
    assert summary["status"] == "completed", summary.get("error")
    # every node exits 0, the yamcs node too (was: a ReferenceError at its exit, exit 1)
    assert {n: v["exit_code"] for n, v in summary["nodes"].items()} == dict.fromkeys(
        summary["nodes"], 0
    )
    work = str(live.run_dir / "ground")
    left = []
    for p in Path("/proc").glob("[0-9]*"):
        try:
            if work in p.joinpath("cmdline").read_bytes().decode(errors="replace"):
                left.append(p.name)
        except OSError:
            pass
    assert not left, left  # Yamcs ended with the node
    log = (live.run_dir / "logs" / "ground.log").read_text()
    assert "procedure paper_sequence.py done" in log
    # the procedure saw each reply at the tick the headless station would (the node Tocks once
    # Yamcs has delivered the tick's telemetry): sent at 2.0 s and 12.0 s, seen 2 ticks later
    assert "[procedure t=    2.200 s] MONITOR accepted" in log
    assert "[procedure t=   12.200 s] SUN_POINT accepted" in log
    assert "did not deliver" not in log
    assert "lock-step lost" not in log  # the procedure never looked busy while it waited
    assert "'tm': (" in log  # the link counters were read before Yamcs stopped
    assert "(other datagrams dropped 1)" in log  # test_telecommand_port_takes_only_yamcs_...
    assert (
        os.path.exists(live.info["log"]) and "Yamcs started" in Path(live.info["log"]).read_text()
    )


@needs_all
def test_recorded_uplink_is_what_yamcs_sent(ended):
    from blacklion.fsw.datasheet import load

    _, data, hk, _ = ended
    ds = load()
    up = [p for packets in data["ground.uplink"]["packet"] for p in packets]
    # the procedure's two SET_MODEs, the web interface's NOOP, yamcs-client's three NOOPs (Yamcs's
    # cFS post-processor numbered them and set the checksum); not the datagram from elsewhere,
    # nor the refused NOOP(bogus=1), which took no sequence count
    assert up[0] == ds.encode_command("SET_MODE", 0, mode="MONITOR")
    assert up[1] == ds.encode_command("SET_MODE", 1, mode="SUN_POINT")
    assert up[2:] == [ds.encode_command("NOOP", n) for n in (2, 3, 4, 5)]
    last = hk[max(hk)]
    assert (last["ADCS_HK.cmd_accept"], last["ADCS_HK.cmd_reject"]) == (6, 0)
    first_monitor = min(c for c, v in hk.items() if v["ADCS_HK.mode"] == "MONITOR")
    assert 2.0 <= hk[first_monitor]["t_s"] < 2.5  # the procedure's MONITOR at 2 s of sim time


@needs_all
def test_headless_station_and_yamcs_decode_the_same_values(ended, live):
    """Every ADCS_HK packet of the run: decoded by space-packet-parser from the recording, and
    by Yamcs from the same bytes; every field equal, and Yamcs's generation time is the
    packet's MET from the epoch (sim time), to the millisecond."""
    import datetime as dt

    from blacklion.ground import xtce
    from blacklion.ground.yamcs_ground import parse_utc, qualified

    _, _, hk, _ = ended
    names = {a: qualified(x) for a, x in xtce.telemetry_names(load_ds()).items()}
    epoch = parse_utc(live.info["epoch_utc"])
    common = sorted(set(hk) & set(live.values))
    assert len(common) > 0.9 * len(hk) and len(hk) > 10 * DURATION_S - 20, (len(common), len(hk))
    compared = 0
    for cycle in common:
        ours, theirs = hk[cycle], live.values[cycle]
        for api, value in ours.items():
            q = names.get(api)
            if q is None or q not in theirs or not api.startswith("ADCS_HK."):
                continue
            y = theirs[q]
            if isinstance(value, float):
                assert y == value or (math.isnan(y) and math.isnan(value)), (cycle, api, y, value)
            else:
                assert y == value, (cycle, api, y, value)
            compared += 1
        met = ours["ADCS_HK.seconds"] + ours["ADCS_HK.subseconds"] / 65536
        gen_ms, rest = divmod(live.gen_time[cycle] - epoch, dt.timedelta(milliseconds=1))
        # exact: the cycle's MET (a whole tick of 100 ms; the board writes floor(f * 65536)
        # subseconds, MetPacketPreprocessor rounds them to the millisecond)
        assert rest == dt.timedelta(0) and gen_ms % 100 == 0, (cycle, gen_ms, met)
        assert gen_ms == round(met * 1000), (cycle, gen_ms, met)
        assert abs(met - ours["t_s"]) <= 0.2  # drained in the tick after the cycle
    assert compared >= 20 * len(common)


def load_ds():
    from blacklion.fsw.datasheet import load

    return load()


@needs_all
def test_ground_open_reopens_yamcs_on_the_runs_archive_at_its_time(ended, live):
    """`blacklion ground open RUN_DIR`: Yamcs on the run's archive, mission time at the run's
    end, so the history of a parameter covers the run (not an empty epoch)."""
    import datetime as dt

    from yamcs.client import YamcsClient

    from blacklion.ground.yamcs_ground import parse_utc
    from blacklion.nodes.yamcs.reopen import open_run

    server, info = open_run(live.run_dir)
    try:
        assert info["address"] != live.info["address"]  # a free port again
        client = YamcsClient(info["address"])
        epoch = parse_utc(info["epoch_utc"])
        assert (client.get_time("blacklion") - epoch).total_seconds() == DURATION_S
        archive = client.get_archive("blacklion")
        stop = epoch + dt.timedelta(seconds=DURATION_S + 1)
        got = list(archive.list_parameter_values(Q + "cycle", start=epoch, stop=stop))
        assert len(got) > 10 * DURATION_S - 20
        assert any(e.source == "FSW" for e in archive.list_events())
        client.close()
    finally:
        server.stop()
    assert server.proc.poll() is not None
