"""The Basilisk node types' configuration: bad values are scenario errors naming the field;
plus unit tests of the pieces the integration tests rely on (wheel layouts, sensor mounting,
the voltage player's timing, Basilisk's voltage-to-step semantics)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import ROOT

from blacklion import native, scenario
from blacklion.nodes.basilisk import config as sc_config
from blacklion.router import NodeContext
from blacklion.scenario import ScenarioError

BASE = """
dt = 0.1
duration = 1.0
[[nodes]]
name = "player"
type = "voltage_profile"
config = {{ wheels = {wheels} {player} }}
[[nodes]]
name = "sc"
type = "basilisk"
[nodes.config]
voltage_command = "player.rw_voltage"
{sc}
[[nodes]]
name = "fsw"
type = "bsk_fsw"
[nodes.config]
{fsw}
"""


def load(write_scenario, sc="", fsw="", player="", wheels=4):
    p = write_scenario(BASE.format(sc=sc, fsw=fsw, player=player, wheels=wheels))
    return scenario.load(p)


def error(write_scenario, **kw) -> str:
    with pytest.raises(ScenarioError) as e:
        load(write_scenario, **kw)
    return str(e.value)


def test_a_good_configuration_loads_with_defaults(write_scenario):
    s = load(write_scenario)
    sc = s.node("sc").config
    assert sc["inertia_kg_m2"][0][0] == 900.0 and sc["wheels"]["type"] == "Honeywell_HR16"
    assert [n.kind for n in s.nodes] == ["sync", "sync", "sync"]
    # the shipped scenarios load
    for name in ("bsk_closed_loop.toml", "bsk_open_loop.toml"):
        scenario.load(ROOT / "scenarios" / name)


@pytest.mark.parametrize(
    "sc, field, words",
    [
        (
            'wheels = { type = "Honeywell_HR99" }',
            "nodes[1].config.wheels.type",
            "must be one of Honeywell_HR16",
        ),
        (
            'wheels = { type = "Honeywell_HR16", max_momentum_nms = 60.0 }',
            "nodes[1].config.wheels.max_momentum_nms",
            "50, 75, 100 Nms",
        ),
        (
            "inertia_kg_m2 = [[900.0, 0, 0], [0, -800.0, 0], [0, 0, 600.0]]",
            "nodes[1].config.inertia_kg_m2",
            "must be symmetric positive definite",
        ),
        (
            "inertia_kg_m2 = [[900.0, 5.0, 0], [0, 800.0, 0], [0, 0, 600.0]]",
            "nodes[1].config.inertia_kg_m2",
            "not symmetric",
        ),
        (
            "inertia_kg_m2 = [[900.0, 0, 0], [0, 800.0, 0]]",
            "nodes[1].config.inertia_kg_m2",
            "3x3 matrix",
        ),
        (
            "inertia_kg_m2 = [[900.0, 0, 0], [0, 800.0], [0, 0, 600.0]]",
            "nodes[1].config.inertia_kg_m2[1]",
            "list of 3 numbers (got 2 elements)",
        ),
        ("sigma_bn = [0.1, 0.2]", "nodes[1].config.sigma_bn", "list of 3 numbers"),
        ("sigma_bn = [1.0, 1.0, 0.0]", "nodes[1].config.sigma_bn", "|sigma| <= 1"),
        (
            "omega_bn_b_rad_s = [0.0, 0.0, 0.0, 1.0]",
            "nodes[1].config.omega_bn_b_rad_s",
            "(got 4 elements)",
        ),
        (
            'omega_bn_b_rad_s = [0.0, "fast", 0.0]',
            "nodes[1].config.omega_bn_b_rad_s[1]",
            "finite number",
        ),
        (
            'wheels = { type = "Honeywell_HR16", initial_speed_rpm = [1.0, 2.0, 3.0] }',
            "nodes[1].config.wheels.initial_speed_rpm",
            "list of 4 numbers",
        ),
        (
            'wheels = { type = "Honeywell_HR16", layout = "custom", spin_axes_b = [[1, 0, 0], [0, 1]] }',
            "nodes[1].config.wheels.spin_axes_b[1]",
            "list of 3 numbers",
        ),
        (
            'wheels = { type = "Honeywell_HR16", layout = "custom", spin_axes_b = [[1, 0, 0], [0, 1, 0], [1, 1, 0]] }',
            "nodes[1].config.wheels.spin_axes_b",
            "span 3 dimensions",
        ),
        (
            'wheels = { type = "Honeywell_HR16", spin_axes_b = [[1, 0, 0]] }',
            "nodes[1].config.wheels.spin_axes_b",
            "only for layout = 'custom'",
        ),
        (
            'star_trackers = [{ name = "st1", boresight_b = [0.0, 1.0] }]',
            "nodes[1].config.star_trackers[0].boresight_b",
            "list of 3 numbers",
        ),
        (
            'star_trackers = [{ name = "st1", boresight_b = [0, 0, 0] }]',
            "nodes[1].config.star_trackers[0].boresight_b",
            "zero vector",
        ),
        (
            'star_trackers = [{ name = "a", boresight_b = [0, 0, 1] }, { name = "a", boresight_b = [0, 1, 0] }]',
            "nodes[1].config.star_trackers[1].name",
            "duplicate",
        ),
        (
            'star_trackers = [{ name = "st1", boresight_b = [0, 0, 1], colour = "red" }]',
            "nodes[1].config.star_trackers[0].colour",
            "unknown key",
        ),
        ("imu = { noise_std_rad_s = [1e-5, 1e-5] }", "nodes[1].config.imu.noise_std_rad_s", "3"),
        ("orbit = { a_m = 7e6, e = 0.01 }", "nodes[1].config.orbit", "missing i_deg"),
        (
            "orbit = { a_m = 6e6, e = 0.0, i_deg = 0, raan_deg = 0, argp_deg = 0, f_deg = 0 }",
            "nodes[1].config.orbit.a_m",
            "Earth's radius",
        ),
        ("task_period_s = 0.0000000001", "nodes[1].config.task_period_s", "nanoseconds"),
        ("mass_kg = -1.0", "nodes[1].config.mass_kg", "must be > 0"),
        ("wheel_count = 4", "nodes[1].config.wheel_count", "unknown key"),
        ('voltage_command = "bad name!"', "nodes[1].config.voltage_command", "invalid"),
        ("css = [{ fov_deg = 60.0 }]", "nodes[1].config.css[0].normal_b", "required"),
        # the sub-tables' keys and types (their models: Wheels, StarTracker, Orbit, ...)
        ("wheels = { type = 16 }", "nodes[1].config.wheels.type", "must be str (got 16)"),
        (
            'star_trackers = [{ name = "st1", boresight_b = [0, 0, 1], noise_std_rad = "x" }]',
            "nodes[1].config.star_trackers[0].noise_std_rad",
            "must be int or float or list (got 'x')",
        ),
        ("star_trackers = [5]", "nodes[1].config.star_trackers[0]", "must be a table"),
        (
            "orbit = { a_m = 7e6, e = 0.0, i_deg = 0, raan_deg = 0, argp_deg = 0, f_dg = 0 }",
            "nodes[1].config.orbit.f_dg",
            "unknown key (did you mean 'f_deg'?)",
        ),
    ],
)
def test_bad_spacecraft_config_names_the_field(write_scenario, sc, field, words):
    if "voltage_command" in sc:
        text = BASE.replace('voltage_command = "player.rw_voltage"\n', "")
        p = write_scenario(text.format(sc=sc, fsw="", player="", wheels=4))
        with pytest.raises(ScenarioError) as e:
            scenario.load(p)
        msg = str(e.value)
    else:
        msg = error(write_scenario, sc=sc)
    assert f"scenario.toml: {field}: " in msg, msg
    assert words in msg, msg


@pytest.mark.parametrize(
    "fsw, field, words",
    [
        ('guidance = "nadir"', "nodes[2].config.guidance", "inertial3D, sunSafePoint"),
        ('nav = "gps"', "nodes[2].config.nav", "truth, sensors"),
        ("K = 0", "nodes[2].config.K", "must be > 0"),
        (
            "inertia_kg_m2 = [[1, 2, 3], [2, 1, 0], [3, 0, 1]]",
            "nodes[2].config.inertia_kg_m2",
            "positive definite",
        ),
        (
            'wheels = { type = "Honeywell_HR16", max_momentum_nms = 10.0 }',
            "nodes[2].config.wheels.max_momentum_nms",
            "Nms",
        ),
        ("voltage_max_v = 0.0", "nodes[2].config.voltage_max_v", "must be > 0"),
        ("sigma_rn = [0, 0]", "nodes[2].config.sigma_rn", "list of 3 numbers"),
        ("control_axes_b = []", "nodes[2].config.control_axes_b", "1 to 3 axes"),
    ],
)
def test_bad_fsw_config_names_the_field(write_scenario, fsw, field, words):
    msg = error(write_scenario, fsw=fsw)
    assert f"scenario.toml: {field}: " in msg and words in msg, msg


@pytest.mark.parametrize(
    "player, field, words",
    [
        (
            ", steps = [{ at_s = 0, voltage_v = [1.0, 2.0] }]",
            "nodes[0].config.steps[0].voltage_v",
            "list of 4 numbers",
        ),
        (
            ", steps = [{ at_s = 2, voltage_v = [0, 0, 0, 0] }, { at_s = 1, voltage_v = [0, 0, 0, 0] }]",
            "nodes[0].config.steps",
            "increasing",
        ),
        (
            ", sines = [{ amplitude_v = [1, 1, 1, 1], period_s = 0 }]",
            "nodes[0].config.sines[0].period_s",
            "must be > 0",
        ),
        (', timing = "late"', "nodes[0].config.timing", "fsw, direct"),
    ],
)
def test_bad_player_config_names_the_field(write_scenario, player, field, words):
    msg = error(write_scenario, player=player)
    assert f"scenario.toml: {field}: " in msg and words in msg, msg


def test_task_period_must_divide_dt():
    from blacklion.nodes.bsk_fsw.config import check_task_period as fsw_period

    assert sc_config.check_task_period(0, 100_000_000) == 100_000_000
    assert sc_config.check_task_period(25_000_000, 100_000_000) == 25_000_000
    with pytest.raises(ValueError, match=r"config.task_period_s: 0.03 s does not divide"):
        sc_config.check_task_period(30_000_000, 100_000_000)
    assert fsw_period(500_000_000, 100_000_000) == 500_000_000
    with pytest.raises(ValueError, match="config.task_period_s: 0.15 s is not a whole number"):
        fsw_period(150_000_000, 100_000_000)


def test_wheel_layouts_and_sensor_mounting():
    pyr = sc_config.spin_axes("pyramid", math.degrees(math.atan(1 / math.sqrt(2))))
    assert pyr.shape == (4, 3)
    # the default elevation gives every body axis the same authority: G G^T = (4/3) I
    assert np.allclose(pyr.T @ pyr, np.eye(3) * 4 / 3)
    skew = sc_config.spin_axes("three_axis_skew", 0)
    assert np.allclose(skew[3], np.ones(3) / math.sqrt(3))
    for bore in ([0, 0, 1], [1, 0, 0], [0, 1, 1], [-1, 2, 0.5]):
        c = sc_config.case_dcm(np.array(bore, dtype=float))
        assert np.allclose(c @ c.T, np.eye(3)) and np.isclose(np.linalg.det(c), 1.0)
        assert np.allclose(c[2], np.array(bore) / np.linalg.norm(bore))


def ctx(config, dt_ns=100_000_000, start=0):
    return NodeContext("player", config, dt_ns, start, 10, 1)


@pytest.mark.parametrize("timing", ["fsw", "direct"])
def test_voltage_player_timing_matches_applied_voltage(timing):
    """What the player publishes in each tick is exactly what ``applied_voltage`` (used by the
    single-process reference) says the spacecraft applies in that tick."""
    from blacklion.nodes.voltage_profile.config import parse
    from blacklion.nodes.voltage_profile.router import VoltageProfileRouter, applied_voltage

    conf = {
        "wheels": 2,
        "timing": timing,
        "steps": [{"at_s": 0.25, "voltage_v": [1.0, -1.0]}],
        "sines": [{"amplitude_v": [0.5, 0.0], "period_s": 1.0}],
    }
    start, dt = 5_000_000_000, 100_000_000
    r = VoltageProfileRouter()
    r.initialize(ctx(conf, dt, start))
    held = [0.0, 0.0]  # the spacecraft holds the last command; 0 V before the first
    for k in range(8):
        t = start + k * dt
        out = r.route_out(t)  # the Delegate's order: publish, (receive), step
        if out:
            msg = out["player.rw_voltage"]
            held = list(msg.voltage_v)
            assert msg.time_tag_ns == (t if timing == "direct" else t - dt)
        elif timing == "direct" or k > 0:
            pytest.fail(f"nothing published in tick {k}")
        assert held == pytest.approx(applied_voltage(parse(conf), k, dt), abs=0), k
        r.step(t, dt)
    # fsw timing: tick 0 carries nothing, tick 3 carries V(t_2): 0 + 0.5 sin(2 pi 0.2)
    if timing == "fsw":
        assert applied_voltage(parse(conf), 3, dt)[0] == pytest.approx(
            0.5 * math.sin(0.4 * math.pi)
        )


def test_basilisk_applies_a_voltage_over_exactly_the_step_it_is_set_for():
    """The node's timing rests on this: a voltage set before step_to(t1) from t0 acts over
    [t0, t1] and nowhere else, whatever the number of Basilisk steps inside."""
    from blacklion.nodes.basilisk.sim import SpacecraftModel, SpacecraftSim, derive_seeds

    cfg = sc_config.parse({"wheels": {"type": "Honeywell_HR16", "layout": "three_axis_skew"}})
    sim = SpacecraftSim(cfg, 25_000_000, derive_seeds(1, SpacecraftModel.seeds_needed(cfg)))
    sim.initialize()
    speeds = [sim.model.wheel_state()["speed_rad_s"][0]]
    for k in range(4):
        sim.model.set_voltage([5.0 if k == 1 else 0.0, 0, 0, 0], k * 100_000_000)
        sim.step_to((k + 1) * 100_000_000)
        speeds.append(sim.model.wheel_state()["speed_rad_s"][0])
    dw = np.diff(speeds)
    js = 50.0 / (6000 * 2 * math.pi / 60)  # HR16 50 Nms: Js = h_max / Omega_max
    assert dw[1] == pytest.approx(0.1 * 0.1 / js, rel=2e-3)  # 5 V * 0.02 N m/V over 0.1 s
    assert abs(dw[0]) < 1e-9 and abs(dw[2]) < 1e-4 and abs(dw[3]) < 1e-4

    # seeds: same seed, same noise; another seed, other noise
    def st(seed):
        s = SpacecraftSim(cfg, 100_000_000, derive_seeds(seed, SpacecraftModel.seeds_needed(cfg)))
        s.initialize()
        s.step_to(100_000_000)
        return s.model.star_tracker(0)["q_cn"]

    assert st(7) == st(7) and st(7) != st(8)


def test_star_tracker_body_attitude_equals_basilisks_dcm_route():
    """The node maps each head's q_CN to sigma_BN with plain-float Euler parameter algebra;
    it must agree with Basilisk's RigidBodyKinematics DCM route."""
    from Basilisk.utilities import RigidBodyKinematics as rbk

    from blacklion.nodes.basilisk.sim import ep_multiply, ep_to_mrp

    rng = np.random.default_rng(1)
    for _ in range(500):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        dcm_cb = sc_config.case_dcm(rng.normal(size=3))
        expected = rbk.C2MRP(dcm_cb.T @ np.array(rbk.EP2C(q)))
        q_cb = rbk.C2EP(dcm_cb)
        got = ep_to_mrp(ep_multiply([q_cb[0], -q_cb[1], -q_cb[2], -q_cb[3]], list(q)))
        assert np.allclose(got, expected, rtol=0, atol=1e-12)
        assert np.linalg.norm(got) <= 1 + 1e-12


def _basilisk_own_run_to(sim, t_ns):
    """Basilisk's own way to run to t_ns: the progress bar, the events and the worker thread."""
    sim.ConfigureStopTime(t_ns)
    sim.ExecuteSimulation()


def test_run_to_on_this_thread_equals_basilisks_execute_simulation(monkeypatch):
    """sim.run_to steps on the calling thread (SingleStepProcesses) instead of Basilisk's
    worker thread: every output, of the spacecraft alone and of spacecraft + flight software
    in two processes, must be bit for bit what ExecuteSimulation gives."""
    from blacklion.nodes.basilisk import reference, sim
    from blacklion.nodes.basilisk.sim import SpacecraftModel, SpacecraftSim, derive_seeds

    flatsat = scenario.load(ROOT / "scenarios" / "flatsat.toml")
    cfg = sc_config.parse(dict(next(n for n in flatsat.nodes if n.type == "basilisk").config))
    dt = 100_000_000

    def spacecraft_run():
        s = SpacecraftSim(cfg, dt, derive_seeds(3, SpacecraftModel.seeds_needed(cfg)))
        s.initialize()
        rows = []
        for k in range(300):
            s.model.set_voltage([math.sin(k / 7) * 5, -2.0, 0.5 * k % 3, 1.0], k * dt)
            s.step_to((k + 1) * dt)
            m = s.model
            rows.append(
                (m.truth(), m.wheel_state(), m.sun_b(), m.star_tracker(0), m.star_tracker(1))
                + (m.rate((k + 1) * dt),)
            )
        return rows

    loop = scenario.load(ROOT / "scenarios" / "bsk_closed_loop.toml")
    sc_spec = next(n for n in loop.nodes if n.type == "basilisk")
    fsw_spec = next(n for n in loop.nodes if n.type == "bsk_fsw")

    def closed_loop_run():
        r = reference.closed_loop(dict(sc_spec.config), dict(fsw_spec.config), dt, 300, 5)
        return {k: v.tobytes() for k, v in r.items()}

    mine = spacecraft_run(), closed_loop_run()
    monkeypatch.setattr(sim, "run_to", _basilisk_own_run_to)
    theirs = spacecraft_run(), closed_loop_run()
    assert mine[0] == theirs[0]
    assert mine[1] == theirs[1]
    # and the states moved (the comparison is not between two constant runs)
    assert mine[0][0][1]["speed_rad_s"] != mine[0][-1][1]["speed_rad_s"]


def test_held_views_read_what_the_readers_read_every_step():
    """The spacecraft node reads Basilisk's outputs through views held for the run and their
    getters called on the views' own pointers (SpacecraftModel.hold_views): over steps with
    changing wheel voltages they must give exactly what fresh reads through the readers give."""
    from blacklion.nodes.basilisk.sim import SpacecraftModel, SpacecraftSim, derive_seeds

    cfg = sc_config.parse(
        {
            "wheels": {"type": "Honeywell_HR16", "layout": "pyramid"},
            "star_trackers": [
                {"name": "st1", "boresight_b": [0, 0, 1]},
                {"name": "st2", "boresight_b": [0, 1, 1]},
            ],
            "css": [{"normal_b": [1, 0, 0]}, {"normal_b": [0, 0, 1], "noise_std": 0.01}],
        }
    )
    seeds = derive_seeds(5, SpacecraftModel.seeds_needed(cfg))
    held, fresh = (SpacecraftSim(cfg, 50_000_000, seeds) for _ in range(2))
    for s in (held, fresh):
        s.initialize()
    assert held.model.hold_views() is True
    dt = 100_000_000
    for k in range(20):
        for s in (held, fresh):
            s.model.set_voltage([0.5 * ((k % 5) - 2), 1.0, -0.7, 0.2 * k], k * dt)
            s.step_to((k + 1) * dt)
        got, want = held.model._outputs(), fresh.model._outputs()
        assert got == want, k
        assert got[0]["sigma_bn"] != [0.0, 0.0, 0.0] and any(got[1]["speed_rad_s"])


needs_outputs = pytest.mark.skipif(
    not native.available("_basilisk_outputs"), reason="the compiled outputs are not built: make cpp"
)


def _spacecraft(monkeypatch, compiled: bool, **extra):
    from blacklion.nodes.basilisk.router import SpacecraftRouter

    conf = {
        "wheels": {"type": "Honeywell_HR16", "layout": "pyramid"},
        "omega_bn_b_rad_s": [0.02, -0.01, 0.25],  # the heads sweep past the sun
        "star_trackers": [
            {"name": "st1", "boresight_b": [1, -1, 0.3], "sun_exclusion_deg": 60.0},
            {"name": "st2", "boresight_b": [1, 1, 0], "sun_exclusion_deg": 45.0},
        ],
        "css": [{"normal_b": [1, 0, 0]}, {"normal_b": [0, 1, 0], "noise_std": 0.01}],
        "voltage_command": "fsw.rw_voltage",
        **extra,
    }
    with monkeypatch.context() as m:
        m.setenv("BLACKLION_BSK_COMPILED", "1" if compiled else "0")
        r = SpacecraftRouter()
        r.initialize(NodeContext("sc", conf, 100_000_000, 7_000_000_000, 300, 11))
    return r


@needs_outputs
def test_compiled_outputs_publish_the_python_outputs_bytes(monkeypatch, caplog):
    """The spacecraft node's compiled route_out (Basilisk's payload structs read in place,
    cpp/python/basilisk_outputs_module.cpp) publishes byte for byte what the Python path
    publishes: 300 ticks with changing wheel voltages, two star tracker heads going in and out
    of their sun exclusion, the IMU invalid at the start, two coarse sun sensors."""
    from blacklion.sim.v1 import spacecraft_pb2 as pb

    caplog.set_level("INFO", logger="blacklion.nodes.basilisk")
    fast, slow = _spacecraft(monkeypatch, True), _spacecraft(monkeypatch, False)
    assert fast._compiled is not None and slow._compiled is None
    assert "compiled outputs (_basilisk_outputs, bsk " in caplog.text  # the node's log says so
    start, dt = 7_000_000_000, 100_000_000
    seen = set()
    for k in range(300):
        t = start + k * dt
        a = [(n, m.DESCRIPTOR.full_name, m.SerializeToString(deterministic=True))
             for n, m in fast.route_out(t)]  # fmt: skip
        b = [(n, m.DESCRIPTOR.full_name, m.SerializeToString(deterministic=True))
             for n, m in slow.route_out(t)]  # fmt: skip
        assert a == b, k
        heads = [pb.StarTrackerMeasurement.FromString(p) for n, _, p in a if n.startswith("sc.st")]
        seen |= {(h.head, h.valid) for h in heads}
        seen.add(("imu", pb.RateMeasurement.FromString(a[3][2]).valid))
        volts = [0.4 * ((k % 7) - 3), 1.5, -0.8, 0.01 * k]
        for r in (fast, slow):
            r.route_in("fsw.rw_voltage", pb.WheelVoltageCommand(voltage_v=volts), None)
            r.step(t, dt)
    assert seen == {(h, v) for h in ("st1", "st2", "imu") for v in (True, False)}
    assert [n for n, _, _ in a] == ["sc.truth", "sc.rw", "sc.sun", "sc.imu", "sc.st1", "sc.st2",
                                    "sc.css"]  # fmt: skip


@needs_outputs
@pytest.mark.parametrize("fault", ["other bytes", "other bsk"])
def test_compiled_outputs_that_disagree_are_not_used(monkeypatch, caplog, fault):
    """Built for another bsk, or not giving the Python bytes on tick 0 (a payload struct laid
    out differently): the node says so and publishes from Python."""
    real = native.load("_basilisk_outputs")

    class Outputs(real.Outputs):
        def fill(self, *args):
            out = super().fill(*args)
            return [out[0] + b"\x00", *out[1:]] if fault == "other bytes" else out

    fake = type("Mod", (), {"Outputs": Outputs, "basilisk_version": real.basilisk_version})
    if fault == "other bsk":
        fake.basilisk_version = staticmethod(lambda: "0.0.1")
    monkeypatch.setattr(native, "load", lambda name: fake)
    caplog.set_level("INFO", logger="blacklion.nodes.basilisk")
    r = _spacecraft(monkeypatch, True)
    assert r._compiled is None
    assert ("differ from the Python" if fault == "other bytes" else "built for bsk 0.0.1") in (
        caplog.text
    )
