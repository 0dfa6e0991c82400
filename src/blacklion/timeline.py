"""Command and telemetry timeline of a run (``blacklion timeline RUN_DIR``; docs/checks.md).

From the recording alone: every telecommand delivered on an uplink (``CcsdsPackets`` whose
packets have the telecommand type bit), decoded with the FSW datasheet; whether the flight
software accepted or rejected it, read from the ``cmd_accept`` / ``rej_*`` counters of the
``ADCS_HK`` telemetry that followed; the changes of the discrete telemetry (mode, lock, sensor
validity); and the faults the controller injected (``controller.faults``).

The verdict is the FSW's own, not a prediction. When the downlink has the FSW's EVENT packets
(each telecommand's CMD_ACCEPTED or CMD_REJECTED with its sequence count, function code and
reason), they decide, paired as the headless station and Yamcs's verifiers pair them
(``blacklion.ground.verifiers``: within the verifier's window, else "no response"). Without
them (a recording of an FSW that sends none), the counters do: a telecommand recorded in tick k
is answered by the housekeeping recorded from tick k + 1 on, several answered in one cycle
matched in order, using the packet's own checks (APID, length, checksum) to tell which of them
was rejected. Each telecommand says which decided (``judged_by``) and, with events, what the
counters said (``counter_verdict``) when that differs.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

from blacklion.fsw.datasheet import TC_HEADER_BYTES, DatasheetError, checksum, load
from blacklion.protocol.faults import CCSDS_TYPE, RECORD_NAME

DISCRETE = ("mode", "att_lock", "sensor_valid", "last_function_code")
REJECTS = (
    "rej_length",
    "rej_header",
    "rej_apid",
    "rej_checksum",
    "rej_function_code",
    "rej_argument",
)
NO_RESPONSE_CYCLES = 50  # housekeeping packets without a counter change: "no response"

_ds = None


def _datasheet():
    global _ds
    if _ds is None:
        _ds = load()
    return _ds


def decode_telecommand(p: bytes) -> dict | None:
    """A telecommand packet as the FSW would see it: command, arguments and what is wrong
    with it (``problem``: None, or the rej_* counter it should hit). None if not a
    telecommand (type bit 0) or too short for a primary header."""
    if len(p) < 6:
        return None
    w0, w1, ln = struct.unpack_from(">HHH", p, 0)
    if not (w0 >> 12) & 1:
        return None
    ds = _datasheet()
    tc = {
        "apid": w0 & 0x7FF,
        "seq": w1 & 0x3FFF,
        "bytes": len(p),
        "hex": p.hex(),
        "command": None,
        "args": {},  # enum values by name
        "raw_args": {},
        "problem": None,
    }
    by_code = {c.code: c for c in ds.commands.values()}
    if ln + 7 != len(p) or len(p) < TC_HEADER_BYTES or len(p) > ds.tc_max_bytes:
        tc["problem"] = "rej_length"
    elif (w0 >> 13) != 0 or not (w0 >> 11) & 1:
        tc["problem"] = "rej_header"
    elif tc["apid"] != ds.tc_apid:
        tc["problem"] = "rej_apid"
    elif checksum(p) != p[7]:
        tc["problem"] = "rej_checksum"
    if len(p) >= TC_HEADER_BYTES:
        cmd = by_code.get(p[6] & 0x7F)
        if cmd is None:
            tc["problem"] = tc["problem"] or "rej_function_code"
        else:
            tc["command"] = cmd.name
            if tc["problem"] is None and len(p) != cmd.length:
                tc["problem"] = "rej_length"
            for a in cmd.args:
                if a.offset + a.size <= len(p):
                    from blacklion.fsw.datasheet import TYPES

                    (v,) = struct.unpack_from(">" + TYPES[a.type][0], p, a.offset)
                    tc["raw_args"][a.name] = v
                    if a.enum:
                        names = {n: k for k, n in ds.enums[a.enum].items()}
                        v = names.get(v, v)
                    tc["args"][a.name] = v
    return tc


def _pool(run_dir: Path):
    from blacklion.recording import _pool_for

    return _pool_for(run_dir)


def entries(run_dir) -> list[dict]:
    """The timeline as dicts, in time order: ``kind`` tc | tm | fault, ``t_s``, ``tick``."""
    from blacklion.recording import iter_envelopes

    run_dir = Path(run_dir)
    start_ns = 0
    sp = run_dir / "scenario.json"
    if sp.exists():
        start_ns = json.loads(sp.read_text()).get("start_time_ns", 0)
    tl = _Timeline(_Classes(_pool(run_dir)), _datasheet())
    for env in iter_envelopes(run_dir / "recording.blr"):
        t_s = (env.sim_time_ns - start_ns) / 1e9
        if env.name == RECORD_NAME:
            tl.faults(env, t_s)
        elif env.type == CCSDS_TYPE:
            tl.packets(env, t_s)
    return tl.finish()


class _Classes:
    """Message classes by full type name from the run's schema (None: not in it)."""

    def __init__(self, pool) -> None:
        self.pool = pool
        self.classes: dict = {}

    def __call__(self, typ: str):
        from google.protobuf import message_factory

        if typ not in self.classes:
            try:
                self.classes[typ] = message_factory.GetMessageClass(
                    self.pool.FindMessageTypeByName(typ)
                )
            except KeyError:
                self.classes[typ] = None
        return self.classes[typ]


class _Timeline:
    """The entries as the recording is read in order: faults (a span per fault that changes
    messages tick after tick, an entry per changed packet), telecommands, and the changes of
    the discrete telemetry in ADCS_HK, which also answer the telecommands waiting."""

    def __init__(self, cls: _Classes, ds) -> None:
        self.cls, self.ds = cls, ds
        self.out: list[dict] = []
        self.pending: list[dict] = []  # telecommands not yet answered
        self.events: list[tuple[int, float, dict]] = []  # the FSW's EVENT packets
        self.last_hk: dict | None = None
        self.spans: dict[int, dict] = {}  # fault id -> its open span entry
        self.tc_faults: dict[tuple[int, str], list] = {}  # (tick, message) -> packet faults

    def faults(self, env, t_s: float) -> None:
        c = self.cls(env.type)
        if c is None:
            return
        for ev in c.FromString(env.payload).events:
            if ev.packet >= 0 or ev.kind == "delay":
                self._packet_fault(env, t_s, ev)
            else:
                self._message_fault(env, t_s, ev)

    def _packet_fault(self, env, t_s: float, ev) -> None:
        was = decode_telecommand(ev.original_bytes or ev.new_bytes)
        what = f" ({was['command'] or '?'} seq {was['seq']})" if was else ""
        e = {
            "kind": "fault",
            "t_s": t_s,
            "tick": env.tick,
            "fault": ev.fault,
            "fault_kind": ev.kind,
            "target": ev.target,
            "detail": ev.detail + what,
            "count": 1,
            "original": ev.original_bytes.hex(),
            "new": ev.new_bytes.hex(),
        }
        self.out.append(e)
        self.tc_faults.setdefault((env.tick, ev.target), []).append(e)

    def _message_fault(self, env, t_s: float, ev) -> None:
        span = self.spans.get(ev.fault)
        if span is not None and span["last_tick"] >= env.tick - 1:  # the same span goes on
            span["count"] += 1
            span["last_tick"] = env.tick
            span["t_end_s"] = t_s
            return
        e = {
            "kind": "fault",
            "t_s": t_s,
            "tick": env.tick,
            "t_end_s": t_s,
            "last_tick": env.tick,
            "fault": ev.fault,
            "fault_kind": ev.kind,
            "target": ev.target,
            "field": ev.field,
            "detail": ev.detail
            or (f"first {_nums(ev.original)} -> {_nums(ev.value)}" if ev.field else ""),
            "count": 1,
        }
        self.spans[ev.fault] = e
        self.out.append(e)

    def packets(self, env, t_s: float) -> None:
        c = self.cls(CCSDS_TYPE)
        if c is None:
            return
        for p in c.FromString(env.payload).packet:
            p = bytes(p)
            tc = decode_telecommand(p)
            if tc is not None:
                self._telecommand(env, t_s, tc, p)
                continue
            try:
                pkts = self.ds.decode_packets(p)
            except DatasheetError:
                continue
            for hk in pkts:
                if hk.get("name") == "EVENT":
                    self.events.append((env.tick, t_s, hk))
                if hk.get("name") == "ADCS_HK":
                    self._housekeeping(env, t_s, hk)

    def _telecommand(self, env, t_s: float, tc: dict, p: bytes) -> None:
        faults = self.tc_faults.get((env.tick, env.name), [])
        tc.update(
            kind="tc",
            t_s=t_s,
            tick=env.tick,
            message=env.name,
            verdict="no response",
            answered_t_s=None,
            counter=None,
            faults=[f for f in faults if f["new"] == p.hex()],
            _waited=0,
        )
        self.out.append(tc)
        self.pending.append(tc)

    def _housekeeping(self, env, t_s: float, hk: dict) -> None:
        last = self.last_hk
        self.last_hk = hk
        if last is None:
            text = (
                "first ADCS_HK: "
                + ", ".join(f"{k}={_show(k, hk[k])}" for k in DISCRETE)
                + f", cmd_accept={hk['cmd_accept']}, cmd_reject={hk['cmd_reject']}"
            )
        else:
            _answer(self.pending, last, hk, env.tick, t_s, self.out, env.name)
            changes = [
                f"{k} {_show(k, last[k])} -> {_show(k, hk[k])}"
                for k in DISCRETE
                if hk[k] != last[k]
            ]
            if not changes:
                return
            text = ", ".join(changes)
        self.out.append(
            {"kind": "tm", "t_s": t_s, "tick": env.tick, "message": env.name, "text": text}
        )

    def finish(self) -> list[dict]:
        out = self.out
        for e in out:
            e.pop("_waited", None)
            e.pop("last_tick", None)
            if e["kind"] == "tc":
                e["judged_by"] = "counters"
        if self.events:
            _judge_by_events([e for e in out if e["kind"] == "tc"], self.events)
        out.sort(key=lambda e: (e["tick"], {"fault": 0, "tc": 1, "tm": 2}[e["kind"]]))
        return out


def _judge_by_events(tcs: list[dict], events: list[tuple[int, float, dict]]) -> None:
    """Each telecommand's verdict from the EVENT packets (the headless station's verifiers);
    an event in tick k answers the telecommands recorded before it."""
    from blacklion.ground.verifiers import Verifiers, parse

    ds = _datasheet()
    names = {c.code: c.name for c in ds.commands.values()}
    label = {e: {n: k for k, n in ds.enums[e].items()} for e in ("event_id", "reject_reason")}
    v = Verifiers()
    of = {}
    stream = [(tc["tick"], 1, tc) for tc in tcs] + [(k, 0, e) for k, _, e in events]
    times = {id(e): t for _, t, e in events}
    for _, is_tc, x in sorted(stream, key=lambda s: (s[0], s[1])):
        if is_tc:
            c = v.released(*parse(bytes.fromhex(x["hex"]), names), x["t_s"])
            of[id(c)] = x
            continue
        t_s = times[id(x)]
        for c in v.expire(t_s):
            _verdict(of[id(c)], c)
        judged = v.event(
            label["event_id"].get(x["event"], ""),
            x["function_code"],
            x["tc_seq"],
            label["reject_reason"].get(x["reason"], str(x["reason"])),
            t_s,
        )
        if judged is not None:
            _verdict(of[id(judged)], judged)
    for c in v.pending:  # the run ended before a verdict or the window's end
        _verdict(of[id(c)], c)


def _verdict(tc: dict, c) -> None:
    was = tc["verdict"]
    tc["judged_by"] = "EVENT"
    if c.verdict in ("accepted", "rejected"):
        tc["verdict"], tc["answered_t_s"] = c.verdict, c.at_s
        tc["counter"] = "EVENT " + ("CMD_ACCEPTED" if c.verdict == "accepted" else "CMD_REJECTED")
        if c.reason:
            tc["counter"] += f" {c.reason}"
    else:
        tc["verdict"], tc["answered_t_s"], tc["counter"] = "no response", None, None
    if was != tc["verdict"]:
        tc["counter_verdict"] = was


def _answer(pending, last, hk, tick, t_s, out, name) -> None:
    """Match the counter changes of one housekeeping packet to the telecommands waiting."""
    dacc = (hk["cmd_accept"] - last["cmd_accept"]) & 0xFFFF
    drej = {k: (hk[k] - last[k]) & 0xFFFF for k in REJECTS}
    reset = hk["cmd_accept"] < last["cmd_accept"] or hk["cmd_reject"] < last["cmd_reject"]
    for tc in list(pending):
        if tc["tick"] >= tick:
            continue  # not yet seen by the FSW
        verdict = None
        if reset and tc["command"] == "RESET_COUNTERS" and tc["problem"] is None:
            verdict, counter = "accepted", "counters reset"
            reset = False
        elif tc["problem"] and drej.get(tc["problem"], 0) > 0 and drej[tc["problem"]] < 0x8000:
            verdict, counter = "rejected", tc["problem"]
            drej[tc["problem"]] -= 1
        elif tc["problem"] is None and 0 < dacc < 0x8000:
            verdict, counter = "accepted", "cmd_accept"
            dacc -= 1
        else:
            k = next((k for k, v in drej.items() if 0 < v < 0x8000), None)
            if k is not None:
                verdict, counter = "rejected", k
                drej[k] -= 1
            elif 0 < dacc < 0x8000:
                verdict, counter = "accepted", "cmd_accept"
                dacc -= 1
        if verdict is None:
            tc["_waited"] += 1
            if tc["_waited"] >= NO_RESPONSE_CYCLES:
                pending.remove(tc)
            continue
        pending.remove(tc)
        tc["verdict"], tc["counter"], tc["answered_t_s"] = verdict, counter, t_s
        if counter in hk:
            tc["counter"] = f"{counter} {last[counter]} -> {hk[counter]}"


def _nums(vs) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in vs) + "]"


def _show(k, v):
    if k == "mode":
        names = {n: m for m, n in _datasheet().enums["adcs_mode"].items()}
        return names.get(v, v)
    if k == "sensor_valid":
        return f"0b{v:03b}"
    return v


def render(run_dir, entries_: list[dict] | None = None) -> str:
    """The timeline as text (for the terminal and the run report)."""
    run_dir = Path(run_dir)
    es = entries(run_dir) if entries_ is None else entries_
    lines = [f"timeline of {run_dir}"]
    tcs = [e for e in es if e["kind"] == "tc"]
    n = {
        v: sum(1 for e in tcs if e["verdict"] == v) for v in ("accepted", "rejected", "no response")
    }
    lines.append(
        f"  {len(tcs)} telecommands: {n['accepted']} accepted, {n['rejected']} rejected, "
        f"{n['no response']} without response; "
        f"{sum(1 for e in es if e['kind'] == 'fault')} fault entries"
    )
    if tcs and not any(e["kind"] == "tm" for e in es):
        lines.append("  (no ADCS_HK telemetry in the recording: no verdicts)")
    lines.append(f"  {'t [s]':>9} {'tick':>6}  event")
    for e in es:
        head = f"  {e['t_s']:9.3f} {e['tick']:>6}  "
        if e["kind"] == "tc":
            args = " ".join(f"{k}={v}" for k, v in e["args"].items())
            what = (e["command"] or "function code ?") + (f" {args}" if args else "")
            bad = f" [{e['problem']}]" if e["problem"] else ""
            verdict = e["verdict"].upper()
            if e["answered_t_s"] is not None:
                verdict += f" at {e['answered_t_s']:.3f} s ({e['counter']})"
            if e.get("counter_verdict"):
                verdict += f" [the counters say: {e['counter_verdict']}]"
            lines.append(
                f"{head}TC    {e['message']}: {what} (seq {e['seq']}, apid {e['apid']:#05x}, "
                f"{e['bytes']} bytes){bad} -> {verdict}"
            )
            for f in e["faults"]:
                lines.append(
                    f"{'':19}        corrupted by fault {f['fault']} ({f['fault_kind']}: {f['detail']})"
                )
        elif e["kind"] == "tm":
            lines.append(f"{head}TM    {e['message']}: {e['text']}")
        else:
            what = f"{e['target']}" + (f" {e['field']}" if e.get("field") else "")
            span = ""
            if e.get("t_end_s") is not None:
                span = f" until {e['t_end_s']:.3f} s ({e['count']} messages)"
            lines.append(
                f"{head}FAULT {e['fault']} {e['fault_kind']} on {what}{span}"
                + (f": {e['detail']}" if e.get("detail") else "")
            )
    sp = run_dir / "summary.json"
    if sp.exists():
        checks = json.loads(sp.read_text()).get("checks") or []
        if checks:
            lines.append("  checks:")
            for c in checks:
                lines.append(f"    {c['status'].upper():<7} {c['name']}: {c['detail']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="blacklion timeline", description=__doc__.split("\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--json", action="store_true", help="the entries as JSON")
    a = p.parse_args(argv)
    run_dir = Path(a.run_dir)
    if not (run_dir / "recording.blr").exists():
        print(f"blacklion timeline: {run_dir}: no recording.blr", file=__import__("sys").stderr)
        return 2
    if a.json:
        print(json.dumps(entries(run_dir), indent=2))
    else:
        print(render(run_dir))
    return 0
