"""Config of the yamcs node: its model ``Config`` and ``validate`` (fields named on error)."""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

from blacklion.fields import ScenarioError
from blacklion.models import NUM, Table, checked, key
from blacklion.nodes.ground_station.config import resolve


class Config(Table):
    downlink: list = key(
        "message names of the flight computer's downlink (blacklion.sim.v1.CcsdsPackets) to"
        ' forward to Yamcs\'s telemetry link; the C++ SBC node publishes "<node>.tm"',
        ["sbc.tm"],
        items=str,
    )
    uplink: str = key(
        'message name the telecommands from Yamcs are published on; "" = "<node>.uplink". The'
        " SBC node's `uplink` list must include it.",
        "",
    )
    http_port: int = key(
        "loopback ports; 0 = pick a free one at start (never fixed ports in CI). Give http_port"
        " a number (e.g. 8090) to open the web interface at a known address.",
        0,
    )
    tm_port: int = key("Yamcs's UDP telemetry link listens here", 0)
    tc_port: int = key("the node listens here for Yamcs's UDP telecommand link", 0)
    tc_from_yamcs_only: bool = key(
        "accept on tc_port only datagrams from the Yamcs process's own socket (Linux /proc);"
        " false: anything that reaches the port goes up (bypassing Yamcs's command history)",
        True,
    )
    epoch_utc: str = key(
        "mission time of the run's start (sim time start_time): Yamcs's mission time and the"
        " generation time of every packet (MET from the cFS secondary header) count from it",
        "2026-01-01T00:00:00Z",
    )
    mdb: str = key('the XTCE mission database; "" = ground/mdb/blacklion.xml (`make mdb`)', "")
    datasheet: str = key(
        "the board datasheet the mdb was made from (`blacklion datasheet xtce`): the web"
        " interface's displays list its packets' fields; \"\" = fsw/datasheet.toml",
        "",
    )
    yamcs_lib: str = key('Yamcs\'s jars; "" = build/yamcs/lib (`make yamcs`)', "")
    java: str = key("the java command", "java")
    start_timeout_s: NUM = key(
        "Yamcs must answer within start_timeout_s of its launch, else the node fails", 90.0
    )
    initialize_wait_s: NUM = key(
        "initialize waits at most initialize_wait_s for Yamcs (keep it below the scenario's"
        " phase_timeout, default 30 s); if Yamcs is slower, the run starts without it:"
        " telemetry is kept and sent once it is up, and the procedure starts then",
        25.0,
    )
    work_dir: str = key(
        'where Yamcs\'s etc/, data/, displays/ and yamcs.log go; "" = RUN_DIR/<node>/ (the run'
        " directory, BLACKLION_RUN_DIR), or a temporary directory removed at the end when the"
        " node runs outside `blacklion run`",
        "",
    )
    procedure: str = key(
        "a mission procedure (ground/procedures/*.py, `def procedure(ground, **params)`), run"
        ' on yamcs-client in the node\'s own thread; "" = none (command from the web interface)',
        "",
    )
    params: dict = key("keyword arguments of the procedure", {})
    abort_on_failure: bool = key(
        "a failed procedure (exception, timeout, refused command) fails the node, so the run"
        " aborts (per the node's policy); false: logged, Yamcs and the bridge go on",
        True,
    )


PATHS = ("mdb", "datasheet", "yamcs_lib", "procedure")  # work_dir: as given (never the repository)


def validate(config: dict, source: str, field: str) -> dict:
    c = checked(Config, config, source, field)
    for k in ("http_port", "tm_port", "tc_port"):
        if not 0 <= c[k] <= 65535:
            raise ScenarioError(source, f"{field}.{k}", f"must be a port 0..65535 (got {c[k]})")
    if not c["downlink"] or not all(isinstance(n, str) and n for n in c["downlink"]):
        raise ScenarioError(source, f"{field}.downlink", "must be a list of message names")
    try:
        t = _dt.datetime.fromisoformat(c["epoch_utc"].replace("Z", "+00:00"))
    except ValueError:
        t = None
    if t is None or t.tzinfo is None:
        raise ScenarioError(
            source,
            f"{field}.epoch_utc",
            f"must be an ISO 8601 UTC time like 2026-01-01T00:00:00Z (got {c['epoch_utc']!r})",
        )
    for k in ("start_timeout_s", "initialize_wait_s"):
        if c[k] <= 0:
            raise ScenarioError(source, f"{field}.{k}", "must be > 0")
    # paths: absolute, or relative to the scenario file's folder if the file is there, else to
    # the repository root (as for the ground_station node)
    for k in PATHS:
        if c[k]:
            c[k] = str(resolve(c[k], source))
    if c["procedure"] and not Path(c["procedure"]).is_file():
        raise ScenarioError(source, f"{field}.procedure", f"{c['procedure']}: no such file")
    return c
