"""Single-process Basilisk references for the spacecraft node, and their comparison with a run.

- ``open_loop``: the spacecraft stepped alone, fed a voltage-profile node's profile with the
  same timing the distributed run has (``voltage_profile.router.applied_voltage``).
- ``flatsat``: the flat-sat's spacecraft, flight software (the C FSW's native build, in-process)
  and ground station in ONE process and one thread, with a Black Lion run's exchange timing.
- ``closed_loop``: spacecraft and flight software in ONE Basilisk simulation (dynamics process
  first, flight software after it at the same time step, as in scenarioAttitudeFeedbackRW),
  either connected directly (``exchange_delay=False``: the command computed from the state at
  t_k acts over [t_k, t_k+1]) or through the one-tick exchange delay of a Black Lion run
  (``exchange_delay=True``: it acts over [t_k+1, t_k+2], 0 V in tick 0).

``python -m blacklion.nodes.basilisk.reference RUN_DIR`` compares a run's recording with the
references its scenario implies and prints the figures (for a flat-sat run: whether each
quantity is bit for bit the one-process run's, and both tick loops' wall times).

Errors are relative to the signal's scale: max_k |run_k - ref_k| / max_k |ref_k| per quantity
(per-sample relative errors are meaningless where a component crosses zero).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from blacklion.nodes.basilisk.config import parse as parse_sc
from blacklion.protocol.controller import node_seed

QUANTITIES = ("sigma_bn", "omega_bn_b_rad_s", "r_bn_n_m", "v_bn_n_m_s", "wheel_speed_rad_s")


def _row(model) -> dict:
    t, w = model.truth(), model.wheel_state()
    return {**t, "wheel_speed_rad_s": w["speed_rad_s"], "wheel_torque_n_m": w["motor_torque_n_m"]}


def _stack(rows: list[dict]) -> dict[str, np.ndarray]:
    return {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}


def open_loop(sc_config: dict, profile_config: dict, dt_ns: int, ticks: int, seed: int) -> dict:
    """Per tick k, the state at t_k (what the node publishes in tick k), plus star tracker
    quaternions ``q_<head>``, IMU rates ``imu``, with an environment model on its values
    ``env.<Environment field>``, with a magnetometer ``tam`` and with thrusters
    ``thr.<ThrusterState field>`` (the profile's firings started as the node starts them)."""
    from blacklion.nodes.basilisk.config import check_task_period
    from blacklion.nodes.basilisk.sim import SpacecraftModel, SpacecraftSim, derive_seeds
    from blacklion.nodes.voltage_profile.config import parse as parse_profile
    from blacklion.nodes.voltage_profile.router import applied_firing, applied_voltage

    cfg = parse_sc(sc_config)
    prof = parse_profile(profile_config)
    sim = SpacecraftSim(
        cfg,
        check_task_period(cfg.task_period_ns, dt_ns),
        derive_seeds(seed, SpacecraftModel.seeds_needed(cfg)),
        dt_ns,
    )
    sim.initialize()
    m = sim.model
    rows = []
    for k in range(ticks):
        t = k * dt_ns
        row = _row(m)
        for i, st in enumerate(cfg.star_trackers):
            row[f"q_{st.name}"] = m.star_tracker(i)["q_cn"]
        row["imu"] = m.rate(t)["omega_pn_p_rad_s"]
        if cfg.env.on:
            row.update({f"env.{k}": v for k, v in m.env.values().items()})
        if cfg.env.magnetometer is not None:
            row["tam"] = m.env.tam_s()
        if m.propulsion is not None:
            row.update({f"thr.{key}": v for key, v in m.propulsion.values(t).items()})
        rows.append(row)
        m.set_voltage(applied_voltage(prof, k, dt_ns), t)
        if m.propulsion is not None and (on := applied_firing(prof, k, dt_ns)) is not None:
            m.fire(on, t)
        sim.step_to(t + dt_ns)
    return _stack(rows)


def closed_loop(
    sc_config: dict,
    fsw_config: dict,
    dt_ns: int,
    ticks: int,
    seed: int,
    exchange_delay: bool = True,
    timing: dict | None = None,
) -> dict:
    """Per tick k, the state at t_k; ``voltage_v``: the voltage applied over tick k.
    ``timing``, if given, gets ``ticking_s``: the wall time of the tick loop alone (what a
    run's ``tick_wall_s`` is compared with: imports and set-up left out of both)."""
    from Basilisk.architecture import messaging
    from Basilisk.simulation import simpleNav
    from Basilisk.utilities import SimulationBaseClass

    from blacklion.nodes.basilisk.config import check_task_period
    from blacklion.nodes.basilisk.sim import (
        SpacecraftModel,
        add_imu_task,
        derive_seeds,
        run_to,
        saturate,
    )
    from blacklion.nodes.bsk_fsw.config import check_task_period as fsw_period
    from blacklion.nodes.bsk_fsw.config import parse as parse_fsw
    from blacklion.nodes.bsk_fsw.fsw import FswModel

    cfg, fcfg = parse_sc(sc_config), parse_fsw(fsw_config)
    if fcfg.nav != "truth":
        raise ValueError("the closed-loop reference models nav = 'truth' only")
    if cfg.max_voltage_v and not exchange_delay:
        raise ValueError("the undelayed closed-loop reference models no max_voltage_v")
    sim = SimulationBaseClass.SimBaseClass()
    dyn = sim.CreateNewProcess("dynamics", 2)  # first at equal times
    period = check_task_period(cfg.task_period_ns, dt_ns)
    dyn.addTask(sim.CreateNewTask("dynamicsTask", period))
    imu_task = add_imu_task(sim, dyn, period, dt_ns)
    fsw = sim.CreateNewProcess("fsw", 1)
    fsw.addTask(sim.CreateNewTask("fswTask", fsw_period(fcfg.task_period_ns, dt_ns)))

    seeds = derive_seeds(seed, SpacecraftModel.seeds_needed(cfg))
    delayed = messaging.ArrayMotorVoltageMsg()
    payload = messaging.ArrayMotorVoltageMsgPayload()
    n = cfg.wheels.count
    payload.voltage = [0.0] * n
    delayed.write(payload, 0)
    # the FSW's output message exists only once FswModel is built: connect the direct case after
    sc = SpacecraftModel(sim, "dynamicsTask", cfg, seeds, voltage_in=delayed, imu_task=imu_task)
    nav = simpleNav.SimpleNav()  # no noise: sigma_BN, omega_BN_B, sun heading of the truth
    nav.ModelTag = "simpleNav"
    nav.scStateInMsg.subscribeTo(sc.hub.scStateOutMsg)
    nav.sunStateInMsg.subscribeTo(sc.sun_msg)
    sim.AddModelToTask("dynamicsTask", nav, 0)
    f = FswModel(sim, "fswTask", fcfg, nav.attOutMsg, sc.wheels.rwSpeedOutMsg, sun_in=nav.attOutMsg)
    if not exchange_delay:
        sc.motor.motorVoltageInMsg.subscribeTo(f.voltage_out_msg)
    sim.InitializeSimulation()

    rows = []
    pending = [0.0] * n  # exchange delay: what the FSW computed in the previous tick
    t0 = time.perf_counter()
    for k in range(ticks):
        t = k * dt_ns
        run_to(sim, t)  # dynamics up to t, then the FSW at t
        row = _row(sc)
        if exchange_delay:
            row["voltage_v"] = pending
            payload.voltage = saturate(pending, cfg.max_voltage_v)
            delayed.write(payload, t)
            pending = f.voltages()
        else:
            row["voltage_v"] = f.voltages()
        rows.append(row)
    if timing is not None:
        timing["ticking_s"] = time.perf_counter() - t0
    return _stack(rows)


def flatsat(scen, fsw_library, timing: dict | None = None) -> dict:
    """The flat-sat (scenarios/flatsat.toml, a loaded ``scenario.Scenario``) in ONE process and
    one thread: the spacecraft's Basilisk simulation stepped from Python, the flight software's
    native build called in-process (``fsw.inprocess``: the same C source as the SBC node runs,
    its registers written and read as the SBC node does, cpp/nodes/sbc_node.cpp) and the
    ground station's Router called directly (its procedure on its own thread, as in the node;
    decoding for the procedure, with no GroundTelemetry built: ``telemetry = false``).
    No sockets, no serialization, no controller, no recording: what a monolithic simulation of
    the same spacecraft, flight software and ground does, with the same exchange timing as a
    Black Lion run (each tick: outputs of the tick, then the inputs, then the steps), so the
    trajectory is the distributed run's, bit for bit.

    Returns per tick k the state at t_k (``_row``), ``procedure``: the ground procedure's log
    lines. ``timing``, if given, gets ``ticking_s`` (the tick loop alone) and ``parts_s``
    (spacecraft, fsw, ground)."""
    from blacklion.nodes.ground_station.router import GroundStationRouter
    from blacklion.router import NodeContext
    from blacklion.sim.v1.ground_pb2 import ProcedureLog

    i_sc, sc_spec = _one_node(scen, "basilisk", lambda n: n.type == "basilisk")
    _, sbc_spec = _one_node(
        scen,
        "SBC (blacklion-sbc-node, or a board node on fsw/datasheet.toml)",
        lambda n: _is_sbc({"command": n.command, "type": n.type, "config": n.config}),
    )
    i_gs, gs_spec = _one_node(scen, "ground_station", lambda n: n.type == "ground_station")
    dt, t0, ticks = scen.dt_ns, scen.start_time_ns, scen.ticks
    sim, cfg = _spacecraft(scen, i_sc, sc_spec)
    m = sim.model
    sbc_cfg = _sbc_config(sbc_spec.type, dict(sbc_spec.config))
    sbc = _InProcessSbc(scen, fsw_library, sc_spec.name, cfg, sbc_cfg)
    uplinks = set(sbc_cfg.get("uplink", ["tc.uplink"]))
    tm_name = f"{sbc_spec.name}.tm"
    gs = GroundStationRouter()
    # the ground decodes for its procedure, and builds no GroundTelemetry (the distributed run
    # publishes and records it; a monolithic simulation keeps the decoded values it has)
    config = {**gs_spec.config, "telemetry": False}
    ctx = NodeContext(gs_spec.name, config, dt, t0, ticks, node_seed(scen.seed, i_gs))
    gs.initialize(ctx)
    if tm_name not in gs.wants:
        raise ValueError(f"{scen.source}: the ground does not take {tm_name}")
    app = gs.start_application(ctx)

    rows: list[dict] = []
    lines: list[str] = []
    voltage = [0.0] * cfg.wheels.count  # what the spacecraft applies (0 V until the FSW's first)
    volts_out = tm_out = None  # the SBC's outputs, published the tick after they are made
    up: list[bytes] = []
    heads, sbc_step = sbc.heads, sbc.step
    part = {"spacecraft": 0.0, "fsw": 0.0, "ground": 0.0}
    clock = time.perf_counter
    start = clock()
    try:
        for k in range(ticks):
            t, bsk_t = t0 + k * dt, k * dt
            # the tick's outputs: the spacecraft's state and sensors at t, the ground's uplink
            c0 = clock()
            rows.append(_row(m))
            st = [m.star_tracker(i) for i in heads]
            rate = m.rate(bsk_t)
            c1 = clock()
            for name, msg in gs.route_out(t):
                if name in uplinks:
                    up.extend(msg.packet)
                elif isinstance(msg, ProcedureLog):
                    lines.extend(msg.line)
            # the inputs: the voltages of the FSW's last tick, the downlink to the ground
            if tm_out is not None:
                gs.route_in(tm_name, tm_out, None)
            c2 = clock()
            if volts_out is not None:
                voltage = volts_out
            m.set_voltage(voltage, bsk_t)
            sim.step_to(bsk_t + dt)
            c3 = clock()
            volts_out, tm_out = sbc_step(st, rate, t, bsk_t, dt, up)
            c4 = clock()
            gs.step(t, dt)
            c5 = clock()
            part["spacecraft"] += (c1 - c0) + (c3 - c2)
            part["fsw"] += c4 - c3
            part["ground"] += (c2 - c1) + (c5 - c4)
    finally:
        gs.finish("completed")
        app.join(10)
    if timing is not None:
        timing["ticking_s"] = clock() - start
        timing["parts_s"] = part
    out: dict[str, Any] = _stack(rows)
    out["procedure"] = lines
    return out


def _one_node(scen, what: str, test) -> tuple[int, Any]:
    """The scenario's one node that passes ``test``: (index, node)."""
    found = [(i, n) for i, n in enumerate(scen.nodes) if test(n)]
    if len(found) != 1:
        raise ValueError(
            f"{scen.source}: the flat-sat reference needs one {what} node, "
            f"the scenario has {len(found)}"
        )
    return found[0]


def _spacecraft(scen, index: int, spec):
    """The basilisk node's simulation, initialized, with its config; seeded as the node is."""
    from blacklion.nodes.basilisk.config import check_task_period
    from blacklion.nodes.basilisk.sim import SpacecraftModel, SpacecraftSim, derive_seeds

    cfg = parse_sc(dict(spec.config))
    seeds = derive_seeds(node_seed(scen.seed, index), SpacecraftModel.seeds_needed(cfg))
    sim = SpacecraftSim(cfg, check_task_period(cfg.task_period_ns, scen.dt_ns), seeds, scen.dt_ns)
    sim.initialize()
    sim.model.hold_views()  # each output read through a view held for the run: ~8x cheaper
    return sim, cfg


class _InProcessSbc:
    """The SBC node's tick with the FSW's native build called in-process: the sensors into
    IOB3, the FSW cycles of [t, t + dt) with the uplink queued between them, the voltages and
    the downlink's packets out (as cpp/nodes/sbc_node.cpp does with the registers)."""

    def __init__(self, scen, fsw_library, sc_name: str, cfg, sbc: dict):
        from blacklion.fsw.inprocess import InProcessFsw

        prefix = f"{sc_name}."
        st_names = [prefix + st.name for st in cfg.star_trackers]
        self.heads = [st_names.index(n) for n in sbc.get("star_trackers", ["sc.st1", "sc.st2"])]
        if len(self.heads) != 2:
            raise ValueError(
                f"{scen.source}: the SBC takes two star tracker heads, not {len(self.heads)}"
            )
        if sbc.get("rate", "sc.imu") != prefix + "imu":
            raise ValueError(f"{scen.source}: the SBC's rate sensor is not {prefix}imu")
        self.hz = int(sbc.get("cycle_hz", 10))
        self.fsw = fsw = InProcessFsw(fsw_library)
        f = fsw.field
        self.st_fields = [
            (
                f("IOB3", f"st{h}_valid"),
                f("IOB3", f"st{h}_time_tag_ns"),
                f("IOB3", f"st{h}_sigma_bn"),
            )
            for h in (1, 2)
        ]
        self.rate_fields = (
            f("IOB3", "rate_valid"),
            f("IOB3", "rate_time_tag_ns"),
            f("IOB3", "rate_omega_b_rad_s"),
        )
        self.clock_fields = (f("SBC", "cycle"), f("SBC", "met_seconds"), f("SBC", "met_subseconds"))
        self.bytes_fields = f("SBC", "up_bytes"), f("SBC", "dn_bytes")
        self.queues = fsw.ds.register("SBC", "up_queue"), fsw.ds.register("SBC", "dn_queue")
        self.volt_fields = [
            f("IOB1", "wheel1_voltage"),
            f("IOB2", "wheel2_voltage"),
            f("IOB1", "wheel3_voltage"),
            f("IOB2", "wheel4_voltage"),
        ]
        self.cycles = 0
        regs = fsw.regs

        def put(field, *v):
            field[0].pack_into(regs, field[1], *v)

        def get(field):
            return field[0].unpack_from(regs, field[1])[0]

        self.put, self.get = put, get
        from blacklion.sim.v1.spacecraft_pb2 import CcsdsPackets

        self.packets = CcsdsPackets

    def step(self, st, rate, t: int, bsk_t: int, dt: int, up: list[bytes]):
        """(the voltages, the downlink as CcsdsPackets) of the SBC's step in [t, t + dt)."""
        fsw, hz, put, get = self.fsw, self.hz, self.put, self.get
        regs = fsw.regs
        t0 = t - bsk_t
        for (valid, tag, sigma), s in zip(self.st_fields, st, strict=True):
            put(valid, 1 if s["valid"] else 0)
            put(tag, s["time_tag_ns"] + t0)
            put(sigma, *s["sigma_bn"])
        valid, tag, omega = self.rate_fields
        put(valid, 1 if rate["valid"] else 0)
        put(tag, rate["time_tag_ns"] + t0 if rate["valid"] else 0)
        put(omega, *rate["omega_pn_p_rad_s"])
        cycle_f, met_s_f, met_sub_f = self.clock_fields
        up_bytes_f, dn_bytes_f = self.bytes_fields
        up_queue, dn_queue = self.queues
        split = fsw.ds.split_packets  # whole packets (DatasheetError on a malformed downlink)
        packets = []
        cycles = self.cycles
        due = (bsk_t + dt) * hz // 1_000_000_000
        while cycles < due:
            put(cycle_f, cycles & 0xFFFFFFFF)
            put(met_s_f, cycles // hz)
            put(met_sub_f, (cycles % hz) * 65536 // hz)
            if up and get(up_bytes_f) == 0:  # whole packets that fit; one too big is dropped
                q, used = b"", 0
                while used < len(up) and len(q) + len(up[used]) <= up_queue.count:
                    q += up[used]
                    used += 1
                del up[: max(used, 1)]
                if q:
                    regs[up_queue.address : up_queue.address + len(q)] = q
                    put(up_bytes_f, len(q))
            fsw.cycle()
            cycles += 1
            n = get(dn_bytes_f)
            dn = bytes(regs[dn_queue.address : dn_queue.address + n])
            put(dn_bytes_f, 0)
            cuts = [i for i, _ in split(dn)] + [len(dn)]
            packets += [dn[a:b] for a, b in zip(cuts, cuts[1:], strict=False)]
        self.cycles = cycles
        return [get(v) for v in self.volt_fields], self.packets(time_tag_ns=t, packet=packets)


# -- the exchange-delay bound -------------------------------------------------------------------


def impulse_norms(inertia_kg_m2: float, K: float, P: float) -> dict[str, float]:
    """Peak and L1 norm of the impulse responses, body torque -> sigma and -> omega, of one
    axis of the mrpFeedback loop linearized about the reference: sigma' = omega / 4,
    I omega' = -K sigma - P omega + d (gyroscopic and wheel terms neglected)."""
    A = np.array([[0.0, 0.25], [-K / inertia_kg_m2, -P / inertia_kg_m2]])
    w, V = np.linalg.eig(A)
    c = np.linalg.solve(V, np.array([0.0, 1.0 / inertia_kg_m2]))
    horizon = 40.0 / float(np.min(-w.real))  # e^-40: the tail is nothing
    t = np.linspace(0.0, horizon, 200_001)
    x = np.real(V @ (c[:, None] * np.exp(w[:, None] * t[None, :])))
    h = np.abs(x)
    dt = t[1] - t[0]
    l1 = (h[:, 1:] + h[:, :-1]).sum(axis=1) * dt / 2
    return {
        "peak_sigma": h[0].max(),
        "l1_sigma": l1[0],
        "peak_omega": h[1].max(),
        "l1_omega": l1[1],
    }


def delay_bound(
    applied_torque_b_n_m: np.ndarray, inertia_diag_kg_m2, K: float, P: float, dt_s: float
) -> dict[str, np.ndarray]:
    """Per-axis bounds on |x_run - x_ideal| (sigma, omega) for the one-tick exchange delay.

    ``applied_torque_b_n_m[k]``: the body torque the wheels applied over tick k in the run.
    With the delay, tick k gets the command of the state at t_k-1 where the ideal loop would
    use the one of t_k, i.e. the ideal feedback plus a disturbance
    delta_k = a_k - a_k+1 (delta_0 = -a_1: no command in tick 0). By superposition on the
    linearized loop (``impulse_norms``), on each axis
        |e(t)| <= peak(h) |a_1| dt + ||h||_1 max_k>=1 |a_k+1 - a_k|,
    where the first term is the missing first tick and the second, O(dt), the lag after it.
    """
    a = np.asarray(applied_torque_b_n_m, dtype=float)
    first = np.abs(a[1]) * dt_s
    lag = np.abs(np.diff(a[1:], axis=0)).max(axis=0)
    out = {"sigma_bn": np.zeros(3), "omega_bn_b_rad_s": np.zeros(3)}
    for i, inertia in enumerate(inertia_diag_kg_m2):
        n = impulse_norms(float(inertia), K, P)
        out["sigma_bn"][i] = n["peak_sigma"] * first[i] + n["l1_sigma"] * lag[i]
        out["omega_bn_b_rad_s"][i] = n["peak_omega"] * first[i] + n["l1_omega"] * lag[i]
    return out


# -- a run's recording -------------------------------------------------------------------------


def from_recording(run_dir: Path, sc_name: str) -> dict[str, Any]:
    """The quantities as arrays, and ``_data``: the recording's tables (recording.load)."""
    from blacklion import recording

    data = recording.load(run_dir)
    tr, rw = data[f"{sc_name}.truth"], data[f"{sc_name}.rw"]

    def v3(df, field):
        return df[[f"{field}.x", f"{field}.y", f"{field}.z"]].to_numpy(dtype=float)

    out = {q: v3(tr, q) for q in QUANTITIES[:4]}
    out["wheel_speed_rad_s"] = np.array(rw["speed_rad_s"].tolist(), dtype=float)
    out["tick"] = tr["tick"].to_numpy()
    out["sim_time_ns"] = tr["sim_time_ns"].to_numpy()
    out["_data"] = data
    return out


def scaled_error(run: np.ndarray, ref: np.ndarray) -> float:
    """max |run - ref| / max |ref| (over every sample and component)."""
    scale = float(np.abs(ref).max())
    return float(np.abs(run - ref).max()) / (scale if scale > 0 else 1.0)


def errors(run: dict, ref: dict, quantities=QUANTITIES) -> dict[str, float]:
    n = len(run["sigma_bn"])
    return {q: scaled_error(run[q], ref[q][:n]) for q in quantities}


def _nodes(scen: dict, type_: str) -> list[tuple[int, dict]]:
    return [(i, n) for i, n in enumerate(scen["nodes"]) if n.get("type") == type_]


def _is_sbc_command(command) -> bool:
    """A node command that runs the SBC node (cpp/nodes/sbc_node.cpp)."""
    return bool(command) and Path(command[0]).name == "blacklion-sbc-node"


def _is_sbc(node: dict) -> bool:
    """The SBC node, or a board node on the shipped FSW's datasheet (the flat-sat's)."""
    if node.get("type") == "board":
        return str((node.get("config") or {}).get("datasheet", "")).endswith("fsw/datasheet.toml")
    return _is_sbc_command(node.get("command"))


def _sbc_config(type_: str | None, cfg: dict) -> dict:
    """The SBC node's keys (star_trackers, rate, uplink, cycle_hz) of either kind of node: a
    board node's from its wiring (the reference writes the registers as the SBC node does)."""
    if type_ != "board":
        return cfg
    ins = cfg.get("inputs", [])
    return {
        "star_trackers": [
            i["message"] for i in ins if i["type"].endswith(".StarTrackerMeasurement")
        ],
        "rate": next((i["message"] for i in ins if i["type"].endswith(".RateMeasurement")), ""),
        "uplink": (cfg.get("uplink") or {}).get("messages", []),
        "cycle_hz": cfg.get("cycle_hz") or 10,
    }


def _compare_flatsat(scen: dict, summary: dict, run: dict, out: dict) -> dict:
    """A flat-sat run against ``flatsat`` (the same flat-sat in one process), with the FSW
    library of the repository the run's SBC node ran in."""
    from types import SimpleNamespace

    sbc = next(n for n in scen["nodes"] if _is_sbc(n))
    library = Path(scen["base_dir"]) / (sbc.get("cwd") or ".") / "fsw/build/native"
    nodes = [SimpleNamespace(**n) for n in scen["nodes"]]
    timing: dict = {}
    ref = flatsat(
        SimpleNamespace(**{**scen, "ticks": summary["ticks"], "nodes": nodes}),
        library / "libblacklion-fsw.so",
        timing,
    )
    (_, gs), *_ = _nodes(scen, "ground_station")
    data = run["_data"]
    log = data.get(f"{gs['name']}.procedure")
    out["mode"] = "flat-sat"
    out["bit_identical"] = {q: bool(np.array_equal(run[q], ref[q])) for q in QUANTITIES}
    out["max_abs_difference"] = {q: float(np.abs(run[q] - ref[q]).max()) for q in QUANTITIES}
    out["procedure_log_equal"] = (
        None if log is None else ref["procedure"] == [x for ln in log["line"] for x in ln]
    )
    out["tick_wall_s"] = {"distributed": summary["tick_wall_s"], "one_process": timing["ticking_s"]}
    out["_ref"], out["_run"] = ref, run
    return out


def compare(run_dir) -> dict:
    """Figures for a run of a spacecraft node driven by a voltage_profile node (open loop), a
    bsk_fsw node (closed loop), or the flat-sat's SBC and ground_station nodes."""
    run_dir = Path(run_dir)
    scen = json.loads((run_dir / "scenario.json").read_text())
    summary = json.loads((run_dir / "summary.json").read_text())
    dt_ns, ticks = scen["dt_ns"], summary["ticks"]
    flat = bool(_nodes(scen, "ground_station")) and any(_is_sbc(n) for n in scen["nodes"])
    if not _nodes(scen, "basilisk") or not (
        flat or _nodes(scen, "voltage_profile") or _nodes(scen, "bsk_fsw")
    ):
        raise ValueError(
            f"{run_dir}: no single-process reference for this run (it needs a basilisk node "
            "with a voltage_profile or bsk_fsw node, or the flat-sat's SBC and ground_station "
            "nodes)"
        )
    (i_sc, sc_node), *_ = _nodes(scen, "basilisk")
    seed = node_seed(scen["seed"], i_sc)
    run = from_recording(run_dir, sc_node["name"])
    out: dict = {"ticks": ticks, "dt_ns": dt_ns}
    if flat:
        return _compare_flatsat(scen, summary, run, out)
    if _nodes(scen, "voltage_profile"):
        (_, prof), *_ = _nodes(scen, "voltage_profile")
        ref = open_loop(sc_node["config"], prof["config"], dt_ns, ticks, seed)
        data = run["_data"]
        sensors = []
        for st in parse_sc(sc_node["config"]).star_trackers:
            df = data[f"{sc_node['name']}.{st.name}"]
            run[f"q_{st.name}"] = df[[f"q_cn.q{i}" for i in range(4)]].to_numpy(dtype=float)
            sensors.append(f"q_{st.name}")
        df = data[f"{sc_node['name']}.imu"]
        run["imu"] = df[[f"omega_pn_p_rad_s.{a}" for a in "xyz"]].to_numpy(dtype=float)
        out["mode"] = "open loop"
        out["relative_error"] = errors(run, ref, QUANTITIES + tuple(sensors) + ("imu",))
        out["_ref"], out["_run"] = ref, run
        return out
    (_, fsw), *_ = _nodes(scen, "bsk_fsw")
    out["mode"] = "closed loop"
    delayed = closed_loop(sc_node["config"], fsw["config"], dt_ns, ticks, seed, True)
    ideal = closed_loop(sc_node["config"], fsw["config"], dt_ns, ticks, seed, False)
    out["relative_error_vs_delayed_reference"] = errors(run, delayed)
    out["max_abs_difference_vs_ideal"] = {
        q: float(np.abs(run[q] - ideal[q][: len(run[q])]).max()) for q in QUANTITIES
    }
    # body torque the wheels applied over tick k: WheelState at t_k+1 (torque reacts on the hub
    # with the opposite sign; the bound uses magnitudes of differences, so the sign is moot)
    cfg = parse_sc(sc_node["config"])
    fcfg_raw = fsw["config"]
    tau = np.array(run["_data"][f"{sc_node['name']}.rw"]["motor_torque_n_m"].tolist())
    applied = tau[1:] @ cfg.wheels.spin_axes_b
    K, P = float(fcfg_raw.get("K", 3.5)), float(fcfg_raw.get("P", 30.0))
    bound = delay_bound(applied, np.diag(cfg.inertia_kg_m2), K, P, dt_ns / 1e9)
    diff = {
        q: np.abs(run[q] - ideal[q][: len(run[q])]).max(axis=0)
        for q in ("sigma_bn", "omega_bn_b_rad_s")
    }
    out["delay_bound_per_axis"] = {q: v.tolist() for q, v in bound.items()}
    out["difference_vs_ideal_per_axis"] = {q: v.tolist() for q, v in diff.items()}
    out["final"] = {
        "sigma_bn_norm": float(np.linalg.norm(run["sigma_bn"][-1])),
        "omega_bn_b_norm_rad_s": float(np.linalg.norm(run["omega_bn_b_rad_s"][-1])),
        "ideal_sigma_bn_norm": float(np.linalg.norm(ideal["sigma_bn"][len(run["sigma_bn"]) - 1])),
    }
    out["_ideal"], out["_delayed"], out["_run"] = ideal, delayed, run
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m blacklion.nodes.basilisk.reference RUN_DIR", file=sys.stderr)
        return 2
    r = compare(argv[0])
    print(json.dumps({k: v for k, v in r.items() if not k.startswith("_")}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
