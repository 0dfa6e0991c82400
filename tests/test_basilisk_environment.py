"""The spacecraft node's fixes and environment (issue 30), in one process with real Basilisk:
the IMU's delta angle over a whole tick, the motor driver's voltage saturation, per-scenario
sensor noise, the ground procedure's settling criterion; then the environment models, each
checked against physics computed here, not only against Basilisk itself."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from conftest import ROOT

from blacklion.ground.procedure import load_procedure
from blacklion.nodes.basilisk.config import parse
from blacklion.nodes.basilisk.sim import SpacecraftModel, SpacecraftSim, derive_seeds
from blacklion.protocol.controller import node_seed

MS = 1_000_000
PAPER = ROOT / "ground" / "procedures" / "paper_sequence.py"


def make(config: dict, period_ns: int = 100 * MS, tick_ns: int | None = None, seed: int = 7):
    cfg = parse(config)
    sim = SpacecraftSim(
        cfg, period_ns, derive_seeds(seed, SpacecraftModel.seeds_needed(cfg)), tick_ns
    )
    sim.initialize()
    return sim


# ---- fixes ---------------------------------------------------------------------------------


@pytest.mark.parametrize("tick_ns, share", [(100 * MS, 1.0), (None, 0.25)])
def test_imu_delta_angle_covers_the_whole_tick(tick_ns, share):
    """4 Basilisk steps per 0.1 s tick, a free spin about a principal axis: the delta angle the
    node publishes is the tick's rotation; an IMU in the 25 ms task gives a quarter of it."""
    w = 0.01
    sim = make(
        {"omega_bn_b_rad_s": [0.0, 0.0, w], "imu": {"noise_std_rad_s": 0.0}},
        25 * MS,
        tick_ns,
    )
    for k in (1, 2, 3):
        sim.step_to(k * 100 * MS)
        dr = sim.model.rate(k * 100 * MS)["delta_angle_p_rad"]
        assert dr[2] == pytest.approx(share * w * 0.1, rel=1e-9), (k, dr)
        assert abs(dr[0]) < 1e-15 and abs(dr[1]) < 1e-15


@pytest.mark.parametrize("limit, torque", [(10.0, 0.2), (0.0, 0.34)])
def test_the_motor_voltage_saturates(limit, torque):
    """17 V into 0.02 N m/V with the wheels' torque cap off: 10 V's torque with a 10 V driver,
    17 V's without one."""
    sim = make(
        {
            "max_voltage_v": limit,
            "wheels": {"use_max_torque": False},
            "voltage_to_torque_n_m_v": 0.02,
        }
    )
    sim.model.set_voltage([17.0, -17.0, 3.0, 0.0], 0)
    sim.step_to(100 * MS)
    got = sim.model.wheel_state()["motor_torque_n_m"]
    assert got == pytest.approx([torque, -torque, 0.06, 0.0], rel=1e-12)


# scenarios asked to share their spacecraft's noise: the same closed loop seen by another
# ground (Yamcs) and with faults injected, so that the difference is the ground or the faults
SHARED = {frozenset({"fsw_closed_loop.toml", "fsw_yamcs.toml", "fault_demo.toml"})}


def test_each_shipped_scenario_draws_its_own_sensor_noise():
    seeds: dict[int, set[str]] = {}
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        scen = tomllib.loads(path.read_text())
        for i, node in enumerate(scen.get("nodes", [])):
            if node.get("type") == "basilisk":
                seeds.setdefault(node_seed(scen.get("seed", 0), i), set()).add(path.name)
    assert len(seeds) >= 3
    for names in seeds.values():
        assert len(names) == 1 or frozenset(names) in SHARED, names


class ScriptedGround:
    """Telemetry of sun_error_rad per 0.1 s: the FSW's approach with an overshoot."""

    poll_s = 0.1

    def __init__(self, error_deg):
        self.t, self.error_deg = 0.0, error_deg

    def now_s(self):
        return self.t

    def value(self, name):
        assert name == "ADCS_HK.sun_error_rad"
        return math.radians(self.error_deg(self.t))

    def wait_until(self, t_s):
        self.t = round(t_s, 6)


def overshoot(t):
    """Under 1 deg at 171 s, out again to 4.8 deg, back under 1 deg at 250 s for good."""
    if t < 171.0:
        return 10.0
    if t < 190.0:
        return 0.9
    if t < 250.0:
        return 4.8
    return 0.5


def test_sun_pointing_reached_is_a_settling_criterion():
    settle = load_procedure(PAPER).__globals__["settle"]
    since, worst = settle(ScriptedGround(overshoot), math.radians(1.0), 60.0, 1000.0)
    assert since == pytest.approx(250.0) and math.degrees(worst) == pytest.approx(0.5)
    # the first reading under 1 deg (171 s) is not it; a window shorter than the dip is fooled
    since, _ = settle(ScriptedGround(overshoot), math.radians(1.0), 10.0, 1000.0)
    assert since == pytest.approx(171.0)
    with pytest.raises(TimeoutError, match="not held below 1 deg for 60 s"):
        settle(ScriptedGround(overshoot), math.radians(1.0), 60.0, 300.0)


# ---- the environment -----------------------------------------------------------------------

ORBIT = {"a_m": 7.0e6, "e": 0.0, "i_deg": 0.0, "raan_deg": 0.0, "argp_deg": 0.0, "f_deg": 113.5}
EPOCH = "2026-03-20T12:00:00"
R_SUN_M, R_EARTH_M = 695_700_000.0, 6_378_136.6
MU_EARTH = 3.986004415e14  # Basilisk's createEarth


def sun_earth_angles(r_sc, r_sun):
    """Angular radii of the Sun and the Earth seen from the spacecraft, and the angle between
    their centres: the conical shadow geometry, computed here from positions alone."""
    to_sun, to_earth = r_sun - r_sc, -r_sc
    a = np.arcsin(R_SUN_M / np.linalg.norm(to_sun, axis=-1))
    b = np.arcsin(R_EARTH_M / np.linalg.norm(to_earth, axis=-1))
    cos_c = np.sum(to_sun * to_earth, axis=-1) / (
        np.linalg.norm(to_sun, axis=-1) * np.linalg.norm(to_earth, axis=-1)
    )
    return a, b, np.arccos(np.clip(cos_c, -1, 1))


def test_eclipse_entry_and_exit_match_the_geometry():
    """A full orbit at 1 s steps through the Earth's shadow: the tick Basilisk's eclipse first
    reports shadow (< 1) and the tick it reports full sun again are the ticks the cone
    geometry says the Sun's disc starts and stops being covered; umbra (0) where the Earth
    covers the whole disc."""
    sim = make(
        {"orbit": ORBIT, "epoch_utc": EPOCH, "ephemeris": True, "eclipse": True},
        1_000_000_000,
    )
    m, rows = sim.model, []
    for k in range(5800):  # one orbit (5828 s): one entry, one exit
        if k:
            sim.step_to(k * 1_000_000_000)
        v = m.env.values()
        rows.append((m.truth()["r_bn_n_m"], v["sun_n_m"], v["shadow_factor"]))
    r = np.array([x[0] for x in rows])
    sun = np.array([x[1] for x in rows])
    shadow = np.array([x[2] for x in rows])
    a, b, c = sun_earth_angles(r, sun)
    covered = c < a + b  # some of the disc behind the Earth
    umbra = c < b - a  # all of it
    assert covered.any() and not covered.all()
    entry, exit_ = (
        np.flatnonzero(np.diff(covered.astype(int)) == 1),
        np.flatnonzero(np.diff(covered.astype(int)) == -1),
    )
    assert len(entry) == 1 and len(exit_) == 1
    assert np.flatnonzero(np.diff((shadow < 1).astype(int)) == 1).tolist() == entry.tolist()
    assert np.flatnonzero(np.diff((shadow < 1).astype(int)) == -1).tolist() == exit_.tolist()
    assert (shadow[umbra] == 0).all() and (shadow[~covered] == 1).all()
    assert umbra.sum() > 1000  # ~35 min of umbra at 622 km
    # the Sun from SPICE at the March equinox: along +x of J2000, 1 AU
    assert sun[0][0] / np.linalg.norm(sun[0]) > 0.9999
    assert np.linalg.norm(sun[0]) == pytest.approx(1.496e11, rel=0.01)


def test_in_the_umbra_the_coarse_sun_sensors_read_nothing_and_no_head_is_blinded():
    sim = make(
        {
            "orbit": ORBIT,
            "epoch_utc": EPOCH,
            "ephemeris": True,
            "eclipse": True,
            "css": [{"normal_b": [1.0, 0.0, 0.0], "fov_deg": 180.0}],
            "star_trackers": [
                {"name": "st1", "boresight_b": [1.0, 0.0, 0.0], "sun_exclusion_deg": 30.0}
            ],
        },
        1_000_000_000,
    )
    m, seen = sim.model, set()
    for k in range(1, 2500, 10):
        sim.step_to(k * 1_000_000_000)
        s, st = m.env.shadow(), m.star_tracker(0)
        if s == 1.0:
            assert m.css_values()[0] != 0.0 and not st["valid"]  # the sun in its 30 deg cone
            seen.add("sun")
        elif s == 0.0:
            assert m.css_values() == [0.0] and st["valid"]
            seen.add("umbra")
    assert seen == {"sun", "umbra"}


def wheel_momentum(sim):
    """H of hub + wheels about the centre of mass, in N (Basilisk's sum of the hub's and each
    effector's contributions, computeEnergyMomentum), and the state it belongs to."""
    sim.model.hub.computeEnergyMomentum(sim.time_ns * 1e-9)
    return np.array(sim.model.hub.totRotAngMomPntC_N).reshape(3), sim.model.truth()


SPIN = {
    "omega_bn_b_rad_s": [0.02, -0.01, 0.03],
    "sigma_bn": [0.1, 0.2, -0.3],
    "wheels": {"initial_speed_rpm": [500.0, -300.0, 100.0, 0.0]},
}


def test_angular_momentum_of_hub_and_wheels_is_conserved_without_external_torques():
    """In orbit, wheels driven hard (internal torques only): |H(t) - H(0)| / |H(0)| < 1e-12."""
    sim = make({**SPIN, "orbit": ORBIT})
    h0, _ = wheel_momentum(sim)
    worst = 0.0
    for k in range(1, 601):
        sim.model.set_voltage([5.0, -8.0, 3.0 * math.sin(k / 20), 10.0], (k - 1) * 100 * MS)
        sim.step_to(k * 100 * MS)
        h, _ = wheel_momentum(sim)
        worst = max(worst, np.linalg.norm(h - h0) / np.linalg.norm(h0))
    assert worst < 1e-12, worst
    assert np.abs(sim.model.wheel_state()["speed_rad_s"]).max() > 10.0  # the wheels did work


def gravity_gradient_n(t, inertia):
    """3 mu / r^5 (r x I r), r in B, rotated to N: the torque computed here."""
    from Basilisk.utilities import RigidBodyKinematics as rbk

    bn = rbk.MRP2C(t["sigma_bn"])
    r = bn @ np.array(t["r_bn_n_m"])
    return bn.T @ (3 * MU_EARTH / np.linalg.norm(r) ** 5 * np.cross(r, inertia @ r))


def test_angular_momentum_changes_at_the_gravity_gradient_torque():
    """Only gravity gradient on, a spacecraft far from its gravity-gradient equilibrium: over
    each step dH = the trapezoid of the torque computed from the states at its ends, to 1e-5
    of the step's change; and dH is not 0 (without the model it would be)."""
    inertia = [[900.0, 30.0, -20.0], [30.0, 800.0, 10.0], [-20.0, 10.0, 400.0]]
    sim = make({**SPIN, "inertia_kg_m2": inertia, "orbit": ORBIT, "gravity_gradient": True})
    inertia = np.array(inertia)
    h_prev, t_prev = wheel_momentum(sim)
    h_first = h_prev
    for k in range(1, 301):
        sim.step_to(k * 100 * MS)
        h, t = wheel_momentum(sim)
        expected = 0.05 * (gravity_gradient_n(t_prev, inertia) + gravity_gradient_n(t, inertia))
        assert np.linalg.norm(h - h_prev - expected) < 1e-5 * np.linalg.norm(expected), k
        h_prev, t_prev = h, t
    assert np.linalg.norm(h - h_first) / np.linalg.norm(h_first) > 1e-6
    published = sim.model.env.values()["gravity_gradient_torque_b_n_m"]
    assert np.linalg.norm(published) > 0


@pytest.mark.parametrize("std, bias", [(1e-7, 0.0), (5e-8, 2e-7)])
def test_magnetometer_noise_statistics_match_the_configuration(std, bias):
    """Over four seeds x 500 samples per axis: the measured minus the true field has the
    configured bias and standard deviation (to 5 sigma of the estimators)."""
    errors = []
    for seed in (1, 2, 3, 4):
        sim = make(
            {
                "orbit": ORBIT,
                "magnetic_field": True,
                "magnetometer": {"noise_std_t": std, "bias_t": bias},
            },
            seed=seed,
        )
        tam = sim.model.env.tam
        for k in range(1, 501):
            sim.step_to(k * 100 * MS)
            errors.append(np.array(sim.model.env.tam_s()) - np.array(tam.tamTrue_S).reshape(3))
    e = np.array(errors)
    n = len(e)
    assert np.abs(e.mean(axis=0) - bias).max() < 5 * std / math.sqrt(n)
    assert np.abs(e.std(axis=0) / std - 1).max() < 5 / math.sqrt(2 * n)
    # the seeds give different noise: not one sequence four times
    assert not np.allclose(e[:500], e[500:1000])


def test_torque_bars_apply_their_dipole_cross_the_field():
    """Dipoles commanded along x, y, z (the y one beyond its 30 A m^2): torque = m x B in B."""
    from Basilisk.utilities import RigidBodyKinematics as rbk

    sim = make({"orbit": ORBIT, "magnetic_field": True, "torque_bars": {"max_dipole_a_m2": 30.0}})
    sim.model.set_dipole([10.0, -50.0, 5.0], 0)
    field_0 = np.array(sim.model.env.values()["magnetic_field_n_t"])  # what the step uses
    sim.step_to(100 * MS)
    v = sim.model.env.values()
    b_b = rbk.MRP2C(sim.model.truth()["sigma_bn"]) @ field_0
    expected = np.cross([10.0, -30.0, 5.0], b_b)
    assert np.linalg.norm(b_b) == pytest.approx(2.4e-5, rel=0.2)  # ~0.24 gauss at 622 km
    assert np.allclose(v["torque_bar_torque_b_n_m"], expected, rtol=1e-9, atol=0)


def test_srp_pushes_away_from_the_sun_and_stops_in_the_shadow():
    sim = make(
        {
            "orbit": ORBIT,
            "epoch_utc": EPOCH,
            "ephemeris": True,
            "eclipse": True,
            "srp": {"area_m2": 4.0, "reflection": 1.3},
        },
        1_000_000_000,
    )
    sim.step_to(1_000_000_000)
    v = sim.model.env.values()
    f, sun = np.array(v["srp_force_n_n"]), np.array(v["sun_n_m"])
    # P = 1361 W/m^2 / c at 1 AU, F = P C_R A away from the sun
    assert v["shadow_factor"] == 1.0
    assert np.linalg.norm(f) == pytest.approx(4.54e-6 * 1.3 * 4.0, rel=0.02)
    assert f @ sun / (np.linalg.norm(f) * np.linalg.norm(sun)) < -0.9999
    sim.step_to(600_000_000_000)  # 10 min into the umbra
    v = sim.model.env.values()
    assert v["shadow_factor"] == 0.0 and np.linalg.norm(v["srp_force_n_n"]) == 0.0


C_LIGHT = 299_792_458.0
AU_M = 149_597_870_700.0


def flat_plate(area, n_hat, s_hat, specular, diffuse, pressure):
    """The flat-plate SRP force (Montenbruck & Gill 3.75): absorbed, specular and diffuse
    parts of the light falling on a plate of normal n_hat lit from s_hat (towards the sun)."""
    c = float(np.dot(n_hat, s_hat))
    if c <= 0:
        return np.zeros(3)
    return (
        -pressure
        * area
        * c
        * ((1 - specular) * s_hat + 2 * (specular * c + diffuse / 3) * np.asarray(n_hat))
    )


def sun_b(sim, v):
    """The sun's direction from the spacecraft in B and its distance (the facets' torque
    turns B away from N by ~1e-10 rad in a step: enough to show in the force's components)."""
    from Basilisk.utilities import RigidBodyKinematics as rbk

    t = sim.model.truth()
    to_sun = rbk.MRP2C(t["sigma_bn"]) @ (np.array(v["sun_n_m"]) - np.array(t["r_bn_n_m"]))
    return to_sun / np.linalg.norm(to_sun), float(np.linalg.norm(to_sun))


def test_a_flat_facet_facing_the_sun_gets_the_flat_plate_force():
    """srp_facets: a 2 m^2 facet facing the sun (spec 0.3, diff 0.2) at r from B, and a 3 m^2
    one facing away: the force is the flat plate's, P A (1 + spec + 2 diff / 3) away from the
    sun (P = 1361 W/m^2 / c at 1 AU: Basilisk takes 1368, within 1 %), exactly along the
    sun line; the torque is r x F; the facet facing away adds nothing."""
    r_cop = np.array([0.0, 0.5, 0.2])
    sim = make(
        {
            "srp_facets": [
                {
                    "area_m2": 2.0,
                    "normal_b": [1.0, 0.0, 0.0],
                    "position_b_m": r_cop.tolist(),
                    "specular": 0.3,
                    "diffuse": 0.2,
                },
                {"area_m2": 3.0, "normal_b": [-1.0, 0.0, 0.0], "position_b_m": [0.0, -4.0, 0.0]},
            ]
        }
    )
    sim.step_to(100 * MS)
    v = sim.model.env.values()
    f, tau = np.array(v["srp_force_b_n"]), np.array(v["srp_torque_b_n_m"])
    s_hat, distance = sun_b(sim, v)
    pressure = 1361.0 / C_LIGHT * (AU_M / distance) ** 2
    expected = flat_plate(2.0, [1.0, 0.0, 0.0], s_hat, 0.3, 0.2, pressure)
    assert np.linalg.norm(expected) == pytest.approx(pressure * 2.0 * (1 + 0.3 + 0.4 / 3))
    assert f == pytest.approx(expected, rel=1e-2, abs=1e-12 * np.linalg.norm(expected))
    assert f @ s_hat / np.linalg.norm(f) < -1 + 1e-12
    assert tau == pytest.approx(np.cross(r_cop, f), abs=1e-12 * np.linalg.norm(tau))
    assert v["srp_force_n_n"] == [0.0, 0.0, 0.0]  # the cannonball's field: not this model


def test_a_tilted_facet_gets_the_flat_plate_normal_and_sun_line_parts():
    """A facet whose normal is 60 deg from the sun: the force's parts along the sun line and
    the normal are the flat plate's (their ratio, which P does not change, to 1e-12)."""
    n_hat = np.array([0.5, math.sqrt(3) / 2, 0.0])
    sim = make(
        {
            "srp_facets": [
                {"area_m2": 1.5, "normal_b": n_hat.tolist(), "specular": 0.6, "diffuse": 0.1}
            ]
        }
    )
    sim.step_to(100 * MS)
    v = sim.model.env.values()
    s_hat, distance = sun_b(sim, v)
    f = np.array(v["srp_force_b_n"])
    # f = a s_hat + b n_hat: solve in the plane they span
    (a, b), *_ = np.linalg.lstsq(np.array([s_hat, n_hat]).T, f, rcond=None)
    c = float(n_hat @ s_hat)
    assert c == pytest.approx(0.5, abs=1e-6)
    assert np.linalg.norm(a * s_hat + b * n_hat - f) < 1e-12 * np.linalg.norm(f)
    assert b / a == pytest.approx(2 * (0.6 * c + 0.1 / 3) / (1 - 0.6), rel=1e-12)
    pressure = 1361.0 / C_LIGHT * (AU_M / distance) ** 2
    assert a == pytest.approx(-pressure * 1.5 * c * (1 - 0.6), rel=1e-2)


def test_srp_facets_stop_in_the_shadow():
    sim = make(
        {
            "orbit": ORBIT,
            "epoch_utc": EPOCH,
            "ephemeris": True,
            "eclipse": True,
            "srp_facets": [{"area_m2": 4.0, "normal_b": [1.0, 0.0, 0.0]}],
        },
        1_000_000_000,
    )
    sim.step_to(600_000_000_000)  # 10 min into the umbra
    v = sim.model.env.values()
    assert v["shadow_factor"] == 0.0 and v["srp_force_b_n"] == [0.0, 0.0, 0.0]


def test_the_wmm_field_is_the_world_magnetic_models():
    """magnetic_field = "wmm": along an equatorial orbit (geocentric = geodetic latitude 0),
    Basilisk's WMM2025 field in N (the Earth-fixed frame taken as N: no Earth rotation) in
    north, east, down components equals pygeomag's own evaluation of the same coefficients
    at the same place and decimal year, to 1e-9 relative; and it is not the dipole's."""
    from pygeomag import GeoMag

    geo = GeoMag(coefficients_file="wmm/WMM_2025.COF")
    sim = make({"orbit": ORBIT, "epoch_utc": EPOCH, "magnetic_field": "wmm"}, 1_000_000_000)
    dipole = make({"orbit": ORBIT, "magnetic_field": "dipole"}, 1_000_000_000)
    year = 2026 + (31 + 28 + 19) / 365 + 12 / (24 * 365)  # 2026-03-20T12:00 (WMM's decimal year)
    for k in (1, 700, 1400, 2100, 2800):  # about a quarter of a longitude apart
        sim.step_to(k * 1_000_000_000)
        r = np.array(sim.model.truth()["r_bn_n_m"])
        b = np.array(sim.model.env.values()["magnetic_field_n_t"])
        lon = math.atan2(r[1], r[0])
        north, east, down = [0, 0, 1.0], [-math.sin(lon), math.cos(lon), 0], -r / np.linalg.norm(r)
        got = np.array([b @ north, b @ east, b @ down]) * 1e9  # nT
        want = geo.calculate(
            glat=0.0,
            glon=math.degrees(lon),
            alt=np.linalg.norm(r) / 1000 - 6378.137,  # WGS 84 equatorial radius
            time=year + k / (86400 * 365),
        )
        assert got == pytest.approx([want.x, want.y, want.z], rel=1e-9, abs=1e-9 * want.f), k
        assert 2e4 < want.f < 5e4
        dipole.step_to(k * 1_000_000_000)
        assert not np.allclose(b, dipole.model.env.values()["magnetic_field_n_t"], rtol=1e-3)


@pytest.mark.parametrize(
    "config, field, message",
    [
        (
            {"srp": {"area_m2": 1.0}, "srp_facets": [{"area_m2": 1.0, "normal_b": [1, 0, 0]}]},
            "config.srp_facets",
            "one or the other",
        ),
        ({"srp_facets": [{"area_m2": 1.0}]}, "config.srp_facets[0].normal_b", "is required"),
        (
            {
                "srp_facets": [
                    {"area_m2": 1.0, "normal_b": [1, 0, 0], "specular": 0.7, "diffuse": 0.5}
                ]
            },
            "config.srp_facets[0]",
            "specular + diffuse must be <= 1",
        ),
        (
            {"srp_facets": [{"area_m2": 0.0, "normal_b": [1, 0, 0]}]},
            "config.srp_facets[0].area_m2",
            "> 0",
        ),
        ({"magnetic_field": "igrf"}, "config.magnetic_field", "dipole, wmm"),
        ({"magnetic_field": "wmm"}, "config.magnetic_field", "needs epoch_utc"),
        (
            {"magnetic_field": "wmm", "epoch_utc": "2031-06-01T00:00:00"},
            "config.epoch_utc",
            "WMM2025 is valid from 2025-01-01 to 2030-01-01",
        ),
    ],
)
def test_environment_config_errors_name_the_field(config, field, message):
    from blacklion.scenario import ScenarioError

    with pytest.raises(ScenarioError) as e:
        parse(config)
    assert field in str(e.value) and message in str(e.value), str(e.value)


def test_magnetic_field_true_is_the_dipole():
    assert parse({"magnetic_field": True}).env.magnetic_field == "dipole"
    assert parse({}).env.magnetic_field == ""


# ---- the distributed node against the same modules in one process --------------------------

MODELS = {
    "ephemeris_eclipse": {"epoch_utc": EPOCH, "ephemeris": True, "eclipse": True},
    "gravity_gradient": {"gravity_gradient": True},
    "srp": {"srp": {"area_m2": 6.0}},
    "drag": {"drag": {"base_density_kg_m3": 1e-3, "scale_height_m": 60_000.0}},
    "magnetic": {"magnetic_field": True, "magnetometer": {"noise_std_t": 1e-7}},
    "srp_facets": {
        "srp_facets": [
            {"area_m2": 3.0, "normal_b": [1.0, 0.0, 0.0], "position_b_m": [0.0, 0.4, 0.0]},
            {"area_m2": 2.0, "normal_b": [0.0, 1.0, 1.0], "specular": 0.5, "diffuse": 0.2},
            {"area_m2": 2.0, "normal_b": [0.0, -1.0, 0.0], "diffuse": 0.3},
        ]
    },
    "wmm": {"epoch_utc": EPOCH, "magnetic_field": "wmm", "magnetometer": {"noise_std_t": 1e-7}},
}


@pytest.mark.parametrize("model", list(MODELS))
def test_each_model_distributed_equals_one_process_basilisk(tmp_path, model):
    """scenarios/bsk_open_loop.toml (voltage player -> spacecraft node, 4 Basilisk steps per
    tick) with one model on, 100 ticks: the recorded truth, sensors and environment equal a
    single-process Basilisk simulation of the same modules fed the same voltages, bit for bit."""
    import dataclasses

    from blacklion import recording, runner, scenario
    from blacklion.nodes.basilisk import reference

    scen = scenario.load(ROOT / "scenarios" / "bsk_open_loop.toml")
    sc = scen.node("sc")
    sc.config.update(MODELS[model])
    scen = dataclasses.replace(scen, ticks=100)
    scen.record_names = [*scen.record_names, "sc.environment", "sc.tam"]
    summary = runner.run(scen, tmp_path / "run", quiet=True)
    assert summary["status"] == "completed", summary["error"]
    r = reference.compare(tmp_path / "run")
    assert r["mode"] == "open loop"
    assert max(r["relative_error"].values()) == 0.0, r["relative_error"]
    data = recording.load(tmp_path / "run")
    env, ref = data["sc.environment"], r["_ref"]
    fields = [k[4:] for k in ref if k.startswith("env.")]
    assert fields
    for f in fields:
        want = np.asarray(ref[f"env.{f}"], dtype=float)
        if want.ndim == 2:
            got = env[[f"{f}.{a}" for a in "xyz"]].to_numpy(dtype=float)
        else:
            got = env[f].to_numpy(dtype=float)
        assert np.array_equal(got, want), f
    if model in ("magnetic", "wmm"):
        got = data["sc.tam"][[f"field_s_t.{a}" for a in "xyz"]].to_numpy(dtype=float)
        assert np.array_equal(got, np.asarray(ref["tam"])) and np.abs(got).max() > 1e-6
    # the model did something: its quantity is not all zero
    key = {
        "ephemeris_eclipse": "sun_n_m",
        "gravity_gradient": "gravity_gradient_torque_b_n_m",
        "srp": "srp_force_n_n",
        "drag": "drag_force_b_n",
        "magnetic": "magnetic_field_n_t",
        "srp_facets": "srp_torque_b_n_m",
        "wmm": "magnetic_field_n_t",
    }[model]
    assert np.abs(np.asarray(ref[f"env.{key}"])).max() > 0, key


@pytest.mark.slow
def test_the_flatsat_environment_variant_crosses_the_shadow_and_still_points(tmp_path):
    """--variant environment end to end (the FSW under qemu-ppc, the headless ground): only the
    spacecraft's environment, the ground's settling window, the viz's Earth and the recorded
    names differ from the flat-sat; the orbit leaves the umbra within the 10 minutes, the FSW
    still reaches sun pointing under 1 deg (the scenario's checks), and the report says when
    the spacecraft was in shadow."""
    from blacklion import recording, report, runner, scenario
    from blacklion.report import metrics
    from blacklion.report.data import read

    base = scenario.load(ROOT / "scenarios" / "flatsat.toml")
    var = scenario.load(ROOT / "scenarios" / "flatsat.toml", "environment")
    sc = var.node("sc").config
    assert sc["ephemeris"] and sc["eclipse"] and sc["gravity_gradient"] and sc["srp"]
    assert var.node("gs").config["params"]["sun_settle_s"] == 60.0
    assert "sun_settle_s" not in base.node("gs").config["params"]  # the default: 60 s
    assert var.node("viz").config["environment"] == "sc.environment"
    for x, y in zip(base.nodes, var.nodes, strict=True):
        if x.name not in ("sc", "gs", "viz"):
            assert x == y, x.name
    summary = runner.run(var, tmp_path / "run", quiet=True)
    assert summary["status"] == "completed", summary["error"]
    assert [c["passed"] for c in summary["checks"]] == [True] * len(summary["checks"])
    shadow = recording.load(tmp_path / "run")["sc.environment"]["shadow_factor"].to_numpy()
    assert shadow[0] == 0.0 and shadow[-1] == 1.0  # in the umbra at the start, sunlit at the end
    spans = metrics.shadow_intervals(read(tmp_path / "run"))
    assert len(spans) == 1 and spans[0]["start_s"] == 0.0 and spans[0]["umbra_start_s"] == 0.0
    assert 250 < spans[0]["umbra_end_s"] < spans[0]["end_s"] < 400  # penumbra after the umbra
    md = report.generate(tmp_path / "run").read_text()  # as `blacklion run` writes it
    assert f"| eclipse | in shadow 0.0 s–{spans[0]['end_s']:.1f} s (umbra 0.0 s–" in md
