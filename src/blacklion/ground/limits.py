"""Limit checking on the ground: the alarms of the XTCE mission database (made from the
datasheet's ``limits``), evaluated on decoded telemetry as Yamcs evaluates them.

Yamcs raises the XTCE alarms itself (``DefaultAlarm`` / ``ContextAlarm`` static ranges). The
headless station and the run report use ``AlarmMonitor`` on the same file
(``MissionDatabase.limits``): a value outside ``soft`` is a WARNING, outside ``hard`` a
CRITICAL, a context limit applies only while its context holds; every change of a parameter's
level is one ``Transition``. ``episodes`` folds them into alarms (start, end or still active,
worst level), the run report's list. ``from_recording`` replays a run's downlink.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SEVERITY = {None: 0, "WARNING": 1, "CRITICAL": 2}


@dataclass(frozen=True)
class Transition:
    t_s: float  # sim time of the packet (reception tick, from the run's start)
    parameter: str  # API name, e.g. ADCS_HK.cmd_reject
    level: str | None  # "WARNING", "CRITICAL", None (back in limits)
    value: float


class AlarmMonitor:
    """The level of every limited parameter, packet after packet."""

    def __init__(self, mdb) -> None:
        self.limits = dict(mdb.limits)
        self.level: dict[str, str | None] = {}
        self.transitions: list[Transition] = []

    def check(self, decoded, t_s: float) -> list[Transition]:
        """The transitions one decoded packet causes (also appended to ``transitions``)."""
        out = []
        values = decoded.values
        for api, lim in self.limits.items():
            v = values.get(api)
            if v is None or isinstance(v, str):
                continue
            lvl = lim.level(v, values)
            if lvl != self.level.get(api):
                self.level[api] = lvl
                out.append(Transition(t_s, api, lvl, v))
        self.transitions += out
        return out


def episodes(transitions: list[Transition]) -> list[dict]:
    """Alarms: from a parameter leaving its limits to its return (``end_s`` None: still out
    at the end), with the worst level and value reached, in time order."""
    open_: dict[str, dict] = {}
    out = []
    for tr in transitions:
        e = open_.get(tr.parameter)
        if tr.level is None:
            if e is not None:
                e["end_s"] = tr.t_s
                del open_[tr.parameter]
            continue
        if e is None:
            e = {
                "parameter": tr.parameter,
                "start_s": tr.t_s,
                "end_s": None,
                "level": tr.level,
                "value": tr.value,
                "levels": [(tr.t_s, tr.level)],
            }
            open_[tr.parameter] = e
            out.append(e)
        else:
            e["levels"].append((tr.t_s, tr.level))
            if SEVERITY[tr.level] > SEVERITY[e["level"]]:
                e["level"], e["value"] = tr.level, tr.value
    return out


def from_recording(run_dir, names=("sbc.tm",), mdb=None, data=None) -> list[Transition]:
    """Every transition in a run's recorded downlink (``names``: the CcsdsPackets messages);
    ``data``: the run's recording if already loaded (``recording.load(run_dir)``)."""
    import json

    from blacklion import recording
    from blacklion.ground.mdb import DecodeError, MissionDatabase

    run_dir = Path(run_dir)
    mdb = mdb or MissionDatabase.load()
    start_ns = 0
    sp = run_dir / "scenario.json"
    if sp.exists():
        start_ns = json.loads(sp.read_text()).get("start_time_ns", 0)
    data = recording.load(run_dir) if data is None else data
    mon = AlarmMonitor(mdb)
    rows: list[tuple] = []  # (sim_time_ns, packets)
    for n in names:
        if n in data:
            rows += zip(data[n]["sim_time_ns"], data[n]["packet"], strict=True)
    rows.sort(key=lambda r: r[0])
    for t_ns, packets in rows:
        for p in packets:
            try:
                d = mdb.decode(bytes(p))
            except DecodeError:
                continue
            mon.check(d, (t_ns - start_ns) / 1e9)
    return mon.transitions


def render(eps: list[dict], units: dict[str, str] | None = None) -> list[str]:
    """Markdown lines: one per alarm."""
    if not eps:
        return ["No parameter left its limits."]
    units = units or {}
    lines = [
        "| from (s) | to (s) | parameter | worst level | value |",
        "|---:|---:|---|---|---:|",
    ]
    for e in eps:
        end = "still active" if e["end_s"] is None else f"{e['end_s']:.1f}"
        u = units.get(e["parameter"], "")
        lines.append(
            f"| {e['start_s']:.1f} | {end} | `{e['parameter']}` | {e['level']} | "
            f"{e['value']:.6g} {u} |"
        )
    return lines
