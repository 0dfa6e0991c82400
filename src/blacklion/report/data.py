"""What the report reads from a run directory: truth, telemetry, telecommands, run statistics.

Everything comes from the run directory alone: ``recording.blr`` through
``blacklion.recording.load`` (payloads decoded with ``schema.binpb``), the CCSDS packets
through the flight computer's datasheet (``blacklion.fsw.datasheet``), ``summary.json`` and
``topology.json``. No node code is imported."""

from __future__ import annotations

import dataclasses
import json
import struct
from pathlib import Path

import numpy as np

from blacklion import recording, timeline
from blacklion.fsw.datasheet import TC_HEADER_BYTES, TYPES, Datasheet, checksum, load
from blacklion.models import filled
from blacklion.report.config import Config

CCSDS_TYPE = "blacklion.sim.v1.CcsdsPackets"
GROUND_TM_TYPE = "blacklion.sim.v1.GroundTelemetry"  # a ground station's decoded telemetry
PROCEDURE_TYPE = "blacklion.sim.v1.ProcedureLog"
FSW_CPU_TYPE = "blacklion.sim.v1.FswCpu"  # a full-system board's FSW cycles (<node>.cpu)


class ReportError(Exception):
    """The run directory lacks what the report needs (names the file or message)."""


@dataclasses.dataclass
class Telecommand:
    t_s: float  # sim time of the tick it was sent in
    message: str  # the uplink message name
    publisher: str
    name: str  # command name from the datasheet, or "?" if the packet is not one
    args: dict
    valid: bool  # APID, length and checksum as the datasheet says


@dataclasses.dataclass
class FlatsatRun:
    run_dir: Path
    config: dict  # the [report] table, defaults filled in
    summary: dict
    topology: dict
    counts: dict  # message name -> count, publisher, type, subscribers (recording.summary)
    start_s: float
    dt_s: float
    ticks: int
    t_s: np.ndarray  # truth times
    sigma_bn: np.ndarray  # (N, 3)
    omega_bn_b: np.ndarray  # (N, 3) rad/s
    sun_t_s: np.ndarray
    sun_b: np.ndarray  # (N, 3) unit
    rw_t_s: np.ndarray | None
    rw_speed_rad_s: np.ndarray | None  # (N, wheels)
    hk: list[dict]  # decoded ADCS_HK packets, each with t_s (MET) and rx_t_s (envelope time)
    undecoded_tm: int  # telemetry packets of an unknown APID
    commands: list[Telecommand]
    ground: list[dict]  # per GroundTelemetry name: what the ground decoded (see _ground)
    procedures: list[dict]  # per ProcedureLog name: state, log lines, command counts
    checks: list[dict]  # summary.json "checks" ([[checks]] results), scenario order
    check_specs: list[dict]  # the scenario's [[checks]] tables (scenario.json), same order
    faults: list[dict]  # summary.json "faults", each with "changed" from controller.faults
    timeline: list[dict]  # blacklion.timeline.entries: telecommands, verdicts, TM changes, faults
    alarms: list[dict] = dataclasses.field(default_factory=list)  # blacklion.ground.limits
    units: dict = dataclasses.field(default_factory=dict)  # API name -> unit (the MDB's)
    # the spacecraft's shadow factor (<sc>.environment, when recorded): 1 sunlit, 0 umbra
    shadow_t_s: np.ndarray | None = None
    shadow: np.ndarray | None = None
    # per FswCpu name (a full-system board's <node>.cpu, when recorded): the columns of _cpu
    cpu: dict[str, dict] = dataclasses.field(default_factory=dict)

    @property
    def sun_axis_b(self) -> np.ndarray:
        a = np.asarray(self.config["sun_axis_b"], dtype=float)
        return a / np.linalg.norm(a)

    def sun_error_deg(self) -> np.ndarray:
        """True sun-pointing error: angle between the body sun axis and the sun direction."""
        c = self.sun_b @ self.sun_axis_b / np.linalg.norm(self.sun_b, axis=1)
        return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _need(data: dict, name: str, run_dir: Path):
    if name not in data:
        raise ReportError(
            f"{run_dir}/recording.blr: no {name!r} messages (add it to [recording] names)"
        )
    return data[name]


def _vec(df, prefix: str) -> np.ndarray:
    return np.column_stack([df[f"{prefix}.{c}"].to_numpy(dtype=float) for c in "xyz"])


def decode_telecommand(ds: Datasheet, packet: bytes) -> tuple[str, dict, bool]:
    """(command name, args, valid) of one uplink packet, the FSW's checks in the datasheet's
    words: primary header, APID, length and checksum."""
    if len(packet) < TC_HEADER_BYTES:
        return "?", {}, False
    w0, _, ln = struct.unpack_from(">HHH", packet, 0)
    code = packet[6] & 0x7F
    cmd = next((c for c in ds.commands.values() if c.code == code), None)
    if cmd is None:
        return "?", {}, False
    valid = (
        (w0 >> 12) & 1 == 1
        and w0 & 0x7FF == ds.tc_apid
        and ln + 7 == len(packet)
        and len(packet) == cmd.length
        and checksum(packet) == packet[7]
    )
    args = {}
    if len(packet) >= cmd.length:
        for a in cmd.args:
            (v,) = struct.unpack_from(">" + TYPES[a.type][0], packet, a.offset)
            if a.enum:
                names = {n: k for k, n in ds.enums[a.enum].items()}
                v = names.get(v, v)
            args[a.name] = v
    return cmd.name, args, valid


def config_for(run_dir: Path) -> dict:
    """The run's [report] table (scenario.json), defaults filled in; defaults if it has none."""
    p = run_dir / "scenario.json"
    table = None
    if p.exists():
        table = json.loads(p.read_text()).get("report")
    c = filled(Config, {})
    c.update(table or {})
    return c


def read(run_dir, config: dict | None = None) -> FlatsatRun:
    run_dir = Path(run_dir)
    if not (run_dir / "recording.blr").exists():
        raise ReportError(f"{run_dir}: no recording.blr (not a run directory?)")
    c = config_for(run_dir) if config is None else config
    summary = _json(run_dir / "summary.json")
    topology = _json(run_dir / "topology.json")
    scen = _json(run_dir / "scenario.json")
    data = recording.load(run_dir)
    sc = c["spacecraft"]
    truth = _need(data, f"{sc}.truth", run_dir)
    sun = _need(data, f"{sc}.sun", run_dir)
    rw = data.get(f"{sc}.rw")
    env = data.get(f"{sc}.environment")
    if c["telemetry"] in topology.get("messages", {}) and c["telemetry"] not in data:
        tm = None  # published, but the run ended before its first message (a 1-tick run)
    else:
        tm = _need(data, c["telemetry"], run_dir)
    ds = load()

    hk, unknown = [], 0
    modes = {v: k for k, v in ds.enums["adcs_mode"].items()}
    rows = [] if tm is None else zip(tm["sim_time_ns"], tm["packet"], strict=True)
    for t_ns, packets in rows:
        for p in ds.decode_packets(b"".join(packets)):
            if p.get("name") != "ADCS_HK":
                unknown += "name" not in p
                continue
            p["t_s"] = p["seconds"] + p["subseconds"] / 65536.0
            p["rx_t_s"] = t_ns / 1e9
            p["mode_name"] = modes.get(p["mode"], str(p["mode"]))
            hk.append(p)

    uplink = list(c["uplink"])
    if not uplink:
        fsw = topology.get("messages", {}).get(c["telemetry"], {}).get("publisher")
        uplink = sorted(
            n
            for n, m in topology.get("messages", {}).items()
            if m.get("type") == CCSDS_TYPE and fsw in m.get("subscribers", [])
        )
    commands = []
    for name in uplink:
        df = data.get(name)
        if df is None:
            continue
        for t_ns, pub, packets in zip(
            df["sim_time_ns"], df["publisher"], df["packet"], strict=True
        ):
            for pk in packets:
                cmd, args, valid = decode_telecommand(ds, pk)
                commands.append(Telecommand(t_ns / 1e9, name, pub, cmd, args, valid))
    commands.sort(key=lambda x: x.t_s)
    entries = timeline.entries(run_dir) if (uplink or summary.get("faults")) else []
    faults = _faults(summary, entries)
    by_type = lambda t: sorted(  # noqa: E731
        n for n, m in topology.get("messages", {}).items() if m.get("type") == t and n in data
    )

    alarms, units = _alarms(run_dir, c["telemetry"], data)
    procedures = [_procedure(n, data[n]) for n in by_type(PROCEDURE_TYPE)]
    if not procedures:
        procedures = _node_log_procedures(run_dir, summary)
    return FlatsatRun(
        run_dir=run_dir,
        config=c,
        summary=summary,
        topology=topology,
        counts=recording.summary(run_dir),
        start_s=scen.get("start_time_ns", 0) / 1e9,
        dt_s=scen.get("dt_ns", summary.get("dt_ns", 0)) / 1e9,
        ticks=summary.get("ticks", int(truth["tick"].max()) + 1),
        t_s=truth["sim_time_ns"].to_numpy() / 1e9,
        sigma_bn=_vec(truth, "sigma_bn"),
        omega_bn_b=_vec(truth, "omega_bn_b_rad_s"),
        sun_t_s=sun["sim_time_ns"].to_numpy() / 1e9,
        sun_b=_vec(sun, "sun_b"),
        rw_t_s=None if rw is None else rw["sim_time_ns"].to_numpy() / 1e9,
        rw_speed_rad_s=None if rw is None else np.array(rw["speed_rad_s"].tolist(), dtype=float),
        hk=hk,
        undecoded_tm=unknown,
        commands=commands,
        ground=[_ground(n, data[n]) for n in by_type(GROUND_TM_TYPE)],
        procedures=procedures,
        checks=list(summary.get("checks") or []),
        check_specs=list(scen.get("checks") or []),
        faults=faults,
        timeline=entries,
        alarms=alarms,
        units=units,
        shadow_t_s=None if env is None else env["sim_time_ns"].to_numpy() / 1e9,
        shadow=None if env is None else env["shadow_factor"].to_numpy(dtype=float),
        cpu={n: _cpu(data[n]) for n in by_type(FSW_CPU_TYPE)},
    )


def _cpu(df) -> dict:
    """A board's FSW CPU per tick: sim time, instructions, the longest cycle's, its fraction of
    the frame, and the frame."""
    return {
        "t_s": df["sim_time_ns"].to_numpy() / 1e9,
        "instructions": df["instructions"].to_numpy(dtype=np.int64),
        "max_cycle_instructions": df["max_cycle_instructions"].to_numpy(dtype=np.int64),
        "max_cycle_guest_ns": df["max_cycle_guest_ns"].to_numpy(dtype=np.int64),
        "frame_fraction": df["frame_fraction"].to_numpy(dtype=float),
        "frame_ns": df["frame_ns"].to_numpy(dtype=np.int64),
    }


def _alarms(run_dir: Path, tm_name: str, data) -> tuple[list[dict], dict]:
    """The alarms of the recorded downlink: the mission database's limits (made from the
    datasheet; what Yamcs raises and the headless station checks), blacklion.ground.limits."""
    if tm_name not in data:
        return [], {}
    try:
        from blacklion.ground import limits
        from blacklion.ground.mdb import MdbError, MissionDatabase

        mdb = MissionDatabase.load()
    except (MdbError, OSError, ImportError):
        return [], {}  # no mission database (`make mdb`): no alarm list
    return limits.episodes(limits.from_recording(run_dir, (tm_name,), mdb, data)), mdb.units


def _node_log_procedures(run_dir: Path, summary: dict) -> list[dict]:
    """A yamcs node's procedure log (its lines ``[procedure t=...]`` in the node's log: Yamcs
    keeps its own archive, no ProcedureLog message is recorded)."""
    out = []
    for name, n in (summary.get("nodes") or {}).items():
        log = run_dir / (n.get("log") or f"logs/{name}.log")
        try:
            lines = [ln for ln in log.read_text(errors="replace").splitlines()]
        except OSError:
            continue
        lines = [ln for ln in lines if ln.startswith("[procedure t=")]
        if lines:
            sent = sum(1 for ln in lines if "] sent " in ln)
            out.append(
                {
                    "name": f"{name} (node log)",
                    "publisher": name,
                    "state": "from the node's log",
                    "error": "",
                    "commands_sent": sent,
                    "commands_refused": 0,
                    "lines": lines,
                }
            )
    return out


def _ground(name: str, df) -> dict:
    """A ground station's GroundTelemetry: totals, and when it first saw attitude lock."""
    last = df.iloc[-1]
    lock_s, packets = None, 0
    for pkts in df["packet"]:
        for p in pkts:
            packets += 1
            if lock_s is None and p["name"] == "ADCS_HK":
                v = {x["name"]: x["value"] for x in p["parameter"]}
                if v.get("ADCS_HK.att_lock") == 1:
                    lock_s = p["seconds"] + p["subseconds"] / 65536.0
    return {
        "name": name,
        "publisher": last["publisher"],
        "messages": len(df),
        "packets": packets,
        "decoded_total": int(last["decoded_total"]),
        "undecoded_total": int(last["undecoded_total"]),
        "lock_s": lock_s,
    }


def _procedure(name: str, df) -> dict:
    last = df.iloc[-1]
    return {
        "name": name,
        "publisher": last["publisher"],
        "state": last["state"],
        "error": last["error"],
        "commands_sent": int(last["commands_sent"]),
        "commands_refused": int(last["commands_refused"]),
        "lines": [x for lines in df["line"] for x in lines],
    }


def _faults(summary: dict, entries: list[dict]) -> list[dict]:
    """summary.json's faults, each with what the controller.faults records say it did:
    ``changed`` (messages or packets changed) and the sim times of the first and last."""
    out = []
    for f in summary.get("faults") or []:
        mine = [e for e in entries if e["kind"] == "fault" and e["fault"] == f["id"]]
        out.append(
            {
                **f,
                "changed": sum(e["count"] for e in mine),
                "first_s": mine[0]["t_s"] if mine else None,
                "last_s": max(e.get("t_end_s", e["t_s"]) for e in mine) if mine else None,
            }
        )
    return out


def _json(p: Path) -> dict:
    if not p.exists():
        return {}
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ReportError(f"{p}: not JSON ({exc})") from None


# ---- attitude ----------------------------------------------------------------------------
def mrp_to_quat(s: np.ndarray) -> np.ndarray:
    """(N, 3) MRPs -> (N, 4) quaternions [w, x, y, z]."""
    s = np.atleast_2d(s)
    n2 = np.sum(s * s, axis=1, keepdims=True)
    return np.hstack([(1 - n2), 2 * s]) / (1 + n2)


def attitude_angle_deg(sigma_a: np.ndarray, sigma_b: np.ndarray) -> np.ndarray:
    """Principal rotation angle between two attitudes given as MRPs, degrees (0..180)."""
    qa, qb = mrp_to_quat(sigma_a), mrp_to_quat(sigma_b)
    w = np.abs(np.sum(qa * qb, axis=1))
    # |vector part of qa^-1 qb| = sqrt(1 - w^2), computed without cancellation
    wa, va = qa[:, :1], qa[:, 1:]
    wb, vb = qb[:, :1], qb[:, 1:]
    v = wa * vb - wb * va - np.cross(va, vb)
    return np.degrees(2 * np.arctan2(np.linalg.norm(v, axis=1), w))
