"""Config of the Basilisk spacecraft node: its model ``Config`` (blacklion.models: keys, types,
defaults; a model per sub-table, ``Wheels``, ``StarTracker``, ...) and ``validate``, which checks
everything else (shapes, ranges, wheel types, positive-definite inertia) and names the field on
error, e.g. ``scenario.toml: nodes[0].config.inertia_kg_m2: must be symmetric positive definite``.

This module imports no Basilisk (the scenario loader imports it): ``parse`` turns a checked
table into a ``SpacecraftConfig`` of plain numbers and numpy arrays for ``sim.py``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from blacklion.fields import ScenarioError, seconds_to_ns
from blacklion.models import NUM as NUMBER
from blacklion.models import SECONDS, Table, checked, key

NUM = (int, float)  # the numbers of the hand checks (isinstance; other nodes' configs import it)
AXES = NUMBER | list  # a number for every axis, or one per axis

# rwFactory types (Basilisk.utilities.simIncludeRW) -> the max_momentum_nms values they accept
# (None: the type has one fixed momentum capacity)
WHEEL_TYPES: dict[str, tuple[float, ...] | None] = {
    "Honeywell_HR16": (50.0, 75.0, 100.0),
    "Honeywell_HR14": (25.0, 50.0, 75.0),
    "Honeywell_HR12": (12.0, 25.0, 50.0),
    "BCT_RWP015": None,
    "NanoAvionics_RW0": None,
}
WHEEL_MODELS = ("BalancedWheels", "JitterSimple", "JitterFullyCoupled")
LAYOUTS = ("pyramid", "three_axis_skew", "custom")
MAX_THRUSTERS = 36  # THRArrayOnTimeCmdMsgPayload.OnTimeRequest[MAX_EFF_CNT]
TANK_MODELS = {
    "constant_volume": "FuelTankModelConstantVolume",
    "constant_density": "FuelTankModelConstantDensity",
}
MAGNETIC_MODELS = ("dipole", "wmm")
# WMM2025 (the coefficient file the PyPI package pygeomag installs): its validity
WMM_VALID = ("2025-01-01", "2030-01-01")

DEFAULT_WHEELS = {
    "type": "Honeywell_HR16",
    "max_momentum_nms": 50.0,
    "layout": "pyramid",
}
DEFAULT_STAR_TRACKERS = [
    {"name": "st1", "boresight_b": [0.0, 0.70710678118654757, 0.70710678118654757]},
    {"name": "st2", "boresight_b": [0.0, -0.70710678118654757, 0.70710678118654757]},
]


class Orbit(Table):
    """Classical elements about the Earth: all six, or none (``{}``)."""

    a_m: NUMBER | None = key("semi-major axis", None)
    e: NUMBER | None = key("eccentricity, in [0, 1)", None)
    i_deg: NUMBER | None = key("inclination", None)
    raan_deg: NUMBER | None = key("right ascension of the ascending node", None)
    argp_deg: NUMBER | None = key("argument of periapsis", None)
    f_deg: NUMBER | None = key("true anomaly", None)


class Wheels(Table):
    type: str = key("rwFactory type", "Honeywell_HR16", enum=tuple(WHEEL_TYPES))
    max_momentum_nms: NUMBER = key("momentum capacity (one of the type's)", 50.0)
    layout: str = key("spin axes: a pyramid, x/y/z + skew, or spin_axes_b", "pyramid", enum=LAYOUTS)
    pyramid_elevation_deg: NUMBER = key(
        "elevation of the pyramid's axes", math.degrees(math.atan(1 / math.sqrt(2)))
    )
    spin_axes_b: list | None = key('layout = "custom": one 3-vector per wheel', None)
    initial_speed_rpm: list | None = key("one per wheel; default: all 0", None, items=float)
    model: str = key("Basilisk's wheel model", "BalancedWheels", enum=WHEEL_MODELS)
    use_friction: bool = key("Coulomb/viscous friction of the type", False)
    use_max_torque: bool = key("the type's torque limit", True)


class StarTracker(Table):
    name: str | None = key("the head's name (required), e.g. 'st1'", None)
    boresight_b: list | None = key("the head's boresight in B (required)", None, items=float)
    noise_std_rad: AXES = key("per axis, of the Gauss-Markov increment", 1e-4)
    noise_correlation: NUMBER = key("Gauss-Markov propagation a (A = a I): 0 white, 1 walk", 0.0)
    walk_bounds_rad: AXES = key("<= 0: unbounded", 0.0)
    sun_exclusion_deg: NUMBER = key("no attitude with the sun this close to the boresight", 30.0)


class Imu(Table):
    noise_std_rad_s: AXES = key("per axis, of the Gauss-Markov increment", 1e-5)
    noise_correlation: NUMBER = key("Gauss-Markov propagation a: 0 white, 1 walk", 0.0)
    walk_bounds_rad_s: AXES = key("<= 0: unbounded", 0.0)
    bias_rad_s: AXES = key("constant rate bias", 0.0)
    max_rate_rad_s: NUMBER = key("saturation", 1e6)
    platform_ypr_deg: list = key("body -> platform 3-2-1 angles", [0.0, 0.0, 0.0], items=float)


class Css(Table):
    normal_b: list | None = key("the sensor's normal in B (required)", None, items=float)
    fov_deg: NUMBER = key("half-angle", 90.0)
    scale: NUMBER = key("output at normal incidence", 1.0)
    noise_std: NUMBER = key("white noise of the output", 0.0)


class Srp(Table):
    area_m2: NUMBER = key("the cannonball's cross-section", 4.0)
    reflection: NUMBER = key("coefficient of reflection C_R, in [1, 2]", 1.3)


class Facet(Table):
    area_m2: NUMBER | None = key("the facet's area (required)", None)
    normal_b: list | None = key("outward normal, in B (normalized; required)", None, items=float)
    position_b_m: list = key("centre of pressure relative to B, in B", [0.0, 0.0, 0.0], items=float)
    specular: NUMBER = key("specular reflection coefficient", 0.0)
    diffuse: NUMBER = key("diffuse reflection coefficient; absorbed: 1 - specular - diffuse", 0.0)


class Drag(Table):
    area_m2: NUMBER = key("the cannonball's cross-section", 4.0)
    cd: NUMBER = key("drag coefficient", 2.2)
    base_density_kg_m3: NUMBER = key("density at the Earth's surface", 1.217)
    scale_height_m: NUMBER = key("the exponential atmosphere's scale height", 8500.0)


class Magnetometer(Table):
    noise_std_t: AXES = key("per axis, white", 1e-8)
    bias_t: AXES = key("constant bias", 0.0)
    scale: NUMBER = key("scale factor", 1.0)
    platform_ypr_deg: list = key("body -> sensor 3-2-1 angles", [0.0, 0.0, 0.0], items=float)


class TorqueBars(Table):
    axes_b: list = key("one axis per bar", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    max_dipole_a_m2: NUMBER = key("each bar's saturation", 30.0)
    command: str = key("message name of the dipole command", "fsw.mtb_dipole")


class Thruster(Table):
    position_b_m: list | None = key("where it acts, from B, in B (required)", None, items=float)
    direction_b: list | None = key("its direction in B (normalized; required)", None, items=float)
    max_thrust_n: NUMBER | None = key("thrust when on (required)", None)
    isp_s: NUMBER | None = key("steady-state specific impulse (required)", None)
    min_on_time_s: NUMBER = key("shorter requests do not start a firing", 0.0)


class FuelTank(Table):
    propellant_kg: NUMBER | None = key("the propellant at the start (required)", None)
    radius_m: NUMBER | None = key("the spherical tank's radius (required)", None)
    position_b_m: list = key("the tank's centre relative to B, in B", [0.0, 0.0, 0.0], items=float)
    model: str = key("Basilisk's tank model", "constant_volume", enum=tuple(TANK_MODELS))


class Config(Table):
    mass_kg: NUMBER = key("the spacecraft's mass", 750.0)
    inertia_kg_m2: list = key(
        "about the centre of mass, in B", [[900.0, 0.0, 0.0], [0.0, 800.0, 0.0], [0.0, 0.0, 600.0]]
    )
    sigma_bn: list = key("initial attitude, MRP", [0.0, 0.0, 0.0], items=float)
    omega_bn_b_rad_s: list = key("initial rate", [0.0, 0.0, 0.0], items=float)
    orbit: Orbit = key("classical elements about the Earth; {} = fixed position, no gravity", {})
    position_n_m: list = key("the position when there is no orbit", [7.0e6, 0.0, 0.0], items=float)
    task_period_s: SECONDS = key("Basilisk integration step; 0 = the scenario's dt", 0)
    wheels: Wheels = key("the reaction wheels", DEFAULT_WHEELS)
    voltage_to_torque_n_m_v: NUMBER = key("motor gain of motorVoltageInterface", 0.02)
    voltage_command: str = key("message name of the wheel voltage command", "fsw.rw_voltage")
    max_voltage_v: NUMBER = key("motor driver saturation, |V| clipped to it; 0 = none", 0.0)
    star_trackers: list[StarTracker] = key("the star tracker heads", DEFAULT_STAR_TRACKERS)
    imu: Imu = key("the rate gyro", {})
    css: list[Css] = key("coarse sun sensors, one table each", [])
    sun_direction_n: list = key("fixed inertial sun direction", [1.0, 0.0, 0.0], items=float)
    # the environment (issue 30): each off by default
    epoch_utc: str = key('the scenario start in UTC, ISO 8601 ("2026-03-20T12:00:00")', "")
    ephemeris: bool = key("Sun, Earth, Moon from SPICE (DE440) at epoch_utc", False)
    eclipse: bool = key("Earth and Moon shadow: CSS, star tracker exclusion, SRP", False)
    gravity_gradient: bool = key("gravity-gradient torque of the Earth (needs orbit)", False)
    srp: Srp = key("cannonball solar radiation pressure; {} = off", {})
    srp_facets: list[Facet] = key("faceted solar radiation pressure (instead of srp); [] = off", [])
    drag: Drag = key("exponential atmosphere and cannonball drag; {} = off (needs orbit)", {})
    magnetic_field: bool | str = key('true or "dipole": centered dipole; "wmm": WMM2025', False)
    magnetometer: Magnetometer = key("3-axis magnetometer; {} = none (needs magnetic_field)", {})
    torque_bars: TorqueBars = key("magnetic torque bars; {} = none (needs magnetic_field)", {})
    # propulsion (issue 30): thrusters commanded by on-time, burning the fuel tank's propellant
    thrusters: list[Thruster] = key("one table per thruster; [] = none", [])
    thruster_command: str = key("message name of the on-time command", "fsw.thr_on_time")
    fuel_tank: FuelTank = key("the thrusters' propellant; {} = none (needed by thrusters)", {})
    plot: bool = key("write <node>_sigma_omega.png into $BLACKLION_RUN_DIR at the end", False)


@dataclasses.dataclass
class WheelsConfig:
    type: str
    max_momentum_nms: float | None
    spin_axes_b: np.ndarray  # (N, 3), unit rows
    initial_speed_rpm: list[float]
    model: str
    use_friction: bool
    use_max_torque: bool

    @property
    def count(self) -> int:
        return len(self.spin_axes_b)


@dataclasses.dataclass
class StarTrackerConfig:
    name: str
    dcm_cb: np.ndarray  # 3x3, case +z = boresight
    noise_std_rad: np.ndarray
    noise_correlation: float
    walk_bounds_rad: np.ndarray
    sun_exclusion_rad: float

    @property
    def boresight_b(self) -> np.ndarray:
        return self.dcm_cb[2]


@dataclasses.dataclass
class ImuConfig:
    noise_std_rad_s: np.ndarray
    noise_correlation: float
    walk_bounds_rad_s: np.ndarray
    bias_rad_s: np.ndarray
    max_rate_rad_s: float
    platform_ypr_rad: np.ndarray


@dataclasses.dataclass
class CssConfig:
    normal_b: np.ndarray
    fov_rad: float
    scale: float
    noise_std: float


@dataclasses.dataclass
class MagnetometerConfig:
    noise_std_t: np.ndarray
    bias_t: np.ndarray
    scale: float
    platform_ypr_rad: np.ndarray


@dataclasses.dataclass
class TorqueBarsConfig:
    axes_b: np.ndarray  # (N, 3), unit rows
    max_dipole_a_m2: float
    command: str


@dataclasses.dataclass
class FacetConfig:
    area_m2: float
    normal_b: np.ndarray  # unit
    position_b_m: np.ndarray
    specular: float
    diffuse: float


@dataclasses.dataclass
class ThrusterConfig:
    position_b_m: np.ndarray
    direction_b: np.ndarray  # unit
    max_thrust_n: float
    isp_s: float
    min_on_time_s: float


@dataclasses.dataclass
class FuelTankConfig:
    propellant_kg: float
    radius_m: float
    position_b_m: np.ndarray
    model: str  # a TANK_MODELS key


@dataclasses.dataclass
class PropulsionConfig:
    thrusters: list[ThrusterConfig]
    tank: FuelTankConfig
    command: str


@dataclasses.dataclass
class EnvironmentConfig:
    epoch_utc: str  # "" = none; else SPICE's "YYYY-MM-DDTHH:MM:SS.ffffff"
    ephemeris: bool
    eclipse: bool
    gravity_gradient: bool
    srp: dict | None  # Srp's keys -> float
    srp_facets: list[FacetConfig]  # [] = no faceted SRP
    drag: dict | None  # Drag's keys -> float
    magnetic_field: str  # "" = none, else a MAGNETIC_MODELS name
    magnetometer: MagnetometerConfig | None
    torque_bars: TorqueBarsConfig | None

    @property
    def on(self) -> bool:
        """Whether any model of the environment is on (the node then publishes
        ``<sc>.environment``)."""
        return bool(
            self.ephemeris
            or self.eclipse
            or self.gravity_gradient
            or self.srp
            or self.srp_facets
            or self.drag
            or self.magnetic_field
        )


@dataclasses.dataclass
class SpacecraftConfig:
    mass_kg: float
    inertia_kg_m2: np.ndarray
    sigma_bn: np.ndarray
    omega_bn_b_rad_s: np.ndarray
    orbit: dict | None  # Orbit's keys -> float, or None
    position_n_m: np.ndarray
    task_period_ns: int  # 0 = the scenario's dt
    wheels: WheelsConfig
    voltage_to_torque_n_m_v: float
    voltage_command: str
    max_voltage_v: float  # 0 = no saturation
    star_trackers: list[StarTrackerConfig]
    imu: ImuConfig
    css: list[CssConfig]
    sun_direction_n: np.ndarray
    env: EnvironmentConfig
    propulsion: PropulsionConfig | None  # None = no thrusters
    plot: bool


# -- field checks: each raises ScenarioError(source, "<field>", "...") ---------------------------


class Fields:
    """Checks values of one (possibly nested) table; errors name ``<field>.<key>``."""

    def __init__(self, source: str, field: str):
        self.source, self.field = source, field

    def at(self, key: str | int) -> Fields:
        sub = f"{self.field}[{key}]" if isinstance(key, int) else f"{self.field}.{key}"
        return Fields(self.source, sub)

    def error(self, message: str) -> ScenarioError:
        return ScenarioError(self.source, self.field, message)

    def table(self, value: Any, model: type[Table]) -> dict:
        """``value`` must be a table of ``model`` (blacklion.models.checked); returns it with
        defaults."""
        if not isinstance(value, dict):
            raise self.error(f"must be a table (got {value!r})")
        return checked(model, value, self.source, self.field)

    def number(self, value: Any, *, positive: bool = False, min: float | None = None) -> float:
        if isinstance(value, bool) or not isinstance(value, NUM) or not math.isfinite(value):
            raise self.error(f"must be a finite number (got {value!r})")
        if positive and not value > 0:
            raise self.error(f"must be > 0 (got {value!r})")
        if min is not None and value < min:
            raise self.error(f"must be >= {min} (got {value!r})")
        return float(value)

    def vector(self, value: Any, n: int = 3, *, nonzero: bool = False) -> np.ndarray:
        if not isinstance(value, list | tuple) or len(value) != n:
            got = f"{len(value)} elements" if isinstance(value, list | tuple) else repr(value)
            raise self.error(f"must be a list of {n} numbers (got {got})")
        out = np.array([self.at(i).number(v) for i, v in enumerate(value)], dtype=float)
        if nonzero and not np.linalg.norm(out) > 1e-12:
            raise self.error("must not be the zero vector")
        return out

    def vector_or_scalar(self, value: Any, n: int = 3) -> np.ndarray:
        if isinstance(value, list):
            return self.vector(value, n)
        return np.full(n, self.number(value))

    def matrix3(self, value: Any) -> np.ndarray:
        if not isinstance(value, list) or len(value) != 3:
            got = f"{len(value)} rows" if isinstance(value, list) else repr(value)
            raise self.error(f"must be a 3x3 matrix: a list of 3 rows of 3 numbers (got {got})")
        return np.array([self.at(i).vector(row) for i, row in enumerate(value)])

    def choice(self, value: str, options) -> str:
        if value not in options:
            raise self.error(f"must be one of {', '.join(options)} (got {value!r})")
        return value

    def seconds_ns(self, value: Any) -> int:
        ns = seconds_to_ns(value, self.source, self.field)
        if ns < 0:
            raise self.error(f"must be >= 0 (got {value!r})")
        return ns


def inertia(f: Fields, value: Any) -> np.ndarray:
    m = f.matrix3(value)
    if not np.allclose(m, m.T, rtol=0, atol=1e-9 * max(1.0, float(np.abs(m).max()))):
        raise f.error("must be symmetric positive definite (it is not symmetric)")
    if not np.all(np.linalg.eigvalsh(m) > 0):
        raise f.error(
            f"must be symmetric positive definite (eigenvalues {np.linalg.eigvalsh(m).round(6).tolist()})"
        )
    return m


def mrp(f: Fields, value: Any) -> np.ndarray:
    s = f.vector(value)
    if np.linalg.norm(s) > 1.0 + 1e-12:
        # Basilisk switches at |sigma| = 1; a larger one is a valid but unusual set: refuse it
        raise f.error(f"must be an MRP with |sigma| <= 1 (got |sigma| = {np.linalg.norm(s):.6g})")
    return s


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def case_dcm(boresight_b: np.ndarray) -> np.ndarray:
    """DCM [CB] of a sensor case whose +z axis is the boresight: x = the body axis (x, else y)
    least aligned with it, made orthogonal; y = z cross x. Rows are the case axes in B."""
    z = unit(boresight_b)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = unit(ref - np.dot(ref, z) * z)
    return np.array([x, np.cross(z, x), z])


def spin_axes(layout: str, elevation_deg: float) -> np.ndarray:
    if layout == "pyramid":
        e = math.radians(elevation_deg)
        az = [math.radians(45.0 + 90.0 * i) for i in range(4)]
        return np.array(
            [[math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)] for a in az]
        )
    # three_axis_skew: x, y, z and the skew wheel along (1, 1, 1)
    return np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1 / math.sqrt(3)] * 3])


def wheels(f: Fields, value: Any) -> WheelsConfig:
    w = f.table(value, Wheels)
    wtype = f.at("type").choice(w["type"], list(WHEEL_TYPES))
    allowed = WHEEL_TYPES[wtype]
    momentum = None
    if allowed is not None:
        momentum = f.at("max_momentum_nms").number(w["max_momentum_nms"])
        if momentum not in allowed:
            raise f.at("max_momentum_nms").error(
                f"{wtype} comes in {', '.join(f'{a:g}' for a in allowed)} Nms (got {momentum:g})"
            )
    layout = f.at("layout").choice(w["layout"], LAYOUTS)
    if layout == "custom":
        axes_v = w["spin_axes_b"]
        if not axes_v:
            raise f.at("spin_axes_b").error(
                "layout = 'custom' needs spin_axes_b: a list of 3-vectors, one per wheel"
            )
        axes = np.array(
            [unit(f.at("spin_axes_b").at(i).vector(a, nonzero=True)) for i, a in enumerate(axes_v)]
        )
    else:
        if w["spin_axes_b"] is not None:
            raise f.at("spin_axes_b").error(f"only for layout = 'custom' (layout is {layout!r})")
        elev = f.at("pyramid_elevation_deg").number(w["pyramid_elevation_deg"])
        if layout == "pyramid" and not 0 < elev < 90:
            raise f.at("pyramid_elevation_deg").error(f"must be in (0, 90) (got {elev:g})")
        axes = spin_axes(layout, elev)
    if np.linalg.matrix_rank(axes, tol=1e-6) < 3:
        raise f.at("spin_axes_b").error("the spin axes must span 3 dimensions (3-axis control)")
    n = len(axes)
    speeds = w["initial_speed_rpm"]
    speeds = [0.0] * n if speeds is None else f.at("initial_speed_rpm").vector(speeds, n).tolist()
    return WheelsConfig(
        type=wtype,
        max_momentum_nms=momentum,
        spin_axes_b=axes,
        initial_speed_rpm=speeds,
        model=f.at("model").choice(w["model"], WHEEL_MODELS),
        use_friction=w["use_friction"],
        use_max_torque=w["use_max_torque"],
    )


def correlation(f: Fields, value: Any) -> float:
    a = f.number(value)
    if not 0.0 <= a <= 1.0:
        raise f.error(f"must be in [0, 1] (got {a:g})")
    return a


def star_trackers(f: Fields, value: Any) -> list[StarTrackerConfig]:
    out, names = [], set()
    for i, head in enumerate(value):
        h = f.at(i)
        t = h.table(head, StarTracker)
        name = t["name"]
        if name is None:
            raise h.at("name").error("is required (the head's name, e.g. 'st1')")
        if not name.isidentifier():
            raise h.at("name").error(f"must be a name like 'st1' (got {name!r})")
        if name in names:
            raise h.at("name").error(f"duplicate star tracker name {name!r}")
        names.add(name)
        if t["boresight_b"] is None:
            raise h.at("boresight_b").error("is required (the head's boresight in B)")
        bore = h.at("boresight_b").vector(t["boresight_b"], nonzero=True)
        excl = h.at("sun_exclusion_deg").number(t["sun_exclusion_deg"], min=0.0)
        out.append(
            StarTrackerConfig(
                name=name,
                dcm_cb=case_dcm(bore),
                noise_std_rad=np.abs(h.at("noise_std_rad").vector_or_scalar(t["noise_std_rad"])),
                noise_correlation=correlation(h.at("noise_correlation"), t["noise_correlation"]),
                walk_bounds_rad=h.at("walk_bounds_rad").vector_or_scalar(t["walk_bounds_rad"]),
                sun_exclusion_rad=math.radians(excl),
            )
        )
    return out


def imu(f: Fields, value: Any) -> ImuConfig:
    t = f.table(value, Imu)
    return ImuConfig(
        noise_std_rad_s=np.abs(f.at("noise_std_rad_s").vector_or_scalar(t["noise_std_rad_s"])),
        noise_correlation=correlation(f.at("noise_correlation"), t["noise_correlation"]),
        walk_bounds_rad_s=f.at("walk_bounds_rad_s").vector_or_scalar(t["walk_bounds_rad_s"]),
        bias_rad_s=f.at("bias_rad_s").vector_or_scalar(t["bias_rad_s"]),
        max_rate_rad_s=f.at("max_rate_rad_s").number(t["max_rate_rad_s"], positive=True),
        platform_ypr_rad=np.radians(f.at("platform_ypr_deg").vector(t["platform_ypr_deg"])),
    )


def css(f: Fields, value: Any) -> list[CssConfig]:
    out = []
    for i, s in enumerate(value):
        h = f.at(i)
        t = h.table(s, Css)
        if t["normal_b"] is None:
            raise h.at("normal_b").error("is required (the sensor's normal in B)")
        fov = h.at("fov_deg").number(t["fov_deg"], positive=True)
        if fov > 180:
            raise h.at("fov_deg").error(f"must be <= 180 (got {fov:g})")
        out.append(
            CssConfig(
                normal_b=unit(h.at("normal_b").vector(t["normal_b"], nonzero=True)),
                fov_rad=math.radians(fov),
                scale=h.at("scale").number(t["scale"], positive=True),
                noise_std=h.at("noise_std").number(t["noise_std"], min=0.0),
            )
        )
    return out


def orbit(f: Fields, value: dict) -> dict | None:
    if not value:
        return None
    keys = list(Orbit.model_fields)
    missing = [k for k in keys if k not in value]
    if missing:
        raise f.error(f"needs all of {', '.join(keys)} (missing {', '.join(missing)})")
    o = {k: f.at(k).number(value[k]) for k in keys}
    if not o["a_m"] > 6.378e6:
        raise f.at("a_m").error(f"must exceed the Earth's radius, 6378 km (got {o['a_m']:g} m)")
    if not 0.0 <= o["e"] < 1.0:
        raise f.at("e").error(f"must be in [0, 1) (got {o['e']:g})")
    return o


def epoch(f: Fields, value: str) -> str:
    if not value:
        return ""
    import datetime

    try:
        t = datetime.datetime.fromisoformat(value)
    except ValueError:
        raise f.error(
            f"must be an ISO 8601 UTC time like '2026-03-20T12:00:00' (got {value!r})"
        ) from None
    if t.tzinfo is not None and t.utcoffset() != datetime.timedelta(0):
        raise f.error(f"must be in UTC (got {value!r})")
    return t.replace(tzinfo=None).isoformat(timespec="microseconds")


def numbers(f: Fields, value: dict, model: type[Table], positive=()) -> dict | None:
    """An optional model's table of numbers ({} = off), defaults applied."""
    if not value:
        return None
    t = f.table(value, model)
    return {k: f.at(k).number(t[k], positive=k in positive) for k in model.model_fields}


def magnetometer(f: Fields, value: dict) -> MagnetometerConfig | None:
    if not value:
        return None
    t = f.table(value, Magnetometer)
    return MagnetometerConfig(
        noise_std_t=np.abs(f.at("noise_std_t").vector_or_scalar(t["noise_std_t"])),
        bias_t=f.at("bias_t").vector_or_scalar(t["bias_t"]),
        scale=f.at("scale").number(t["scale"], positive=True),
        platform_ypr_rad=np.radians(f.at("platform_ypr_deg").vector(t["platform_ypr_deg"])),
    )


def torque_bars(f: Fields, value: dict) -> TorqueBarsConfig | None:
    if not value:
        return None
    t = f.table(value, TorqueBars)
    axes = t["axes_b"]
    if not axes:
        raise f.at("axes_b").error("must be a list of 3-vectors, one per torque bar")
    return TorqueBarsConfig(
        axes_b=np.array(
            [unit(f.at("axes_b").at(i).vector(a, nonzero=True)) for i, a in enumerate(axes)]
        ),
        max_dipole_a_m2=f.at("max_dipole_a_m2").number(t["max_dipole_a_m2"], positive=True),
        command=t["command"],
    )


def facets(f: Fields, value: list) -> list[FacetConfig]:
    out = []
    for i, facet in enumerate(value):
        h = f.at(i)
        t = h.table(facet, Facet)
        for k in ("area_m2", "normal_b"):
            if t[k] is None:
                raise h.at(k).error("is required (a facet needs its area and normal)")
        spec = h.at("specular").number(t["specular"], min=0.0)
        diff = h.at("diffuse").number(t["diffuse"], min=0.0)
        if spec + diff > 1.0:
            raise h.error(
                f"specular + diffuse must be <= 1, the rest is absorbed (got {spec:g} + {diff:g})"
            )
        out.append(
            FacetConfig(
                area_m2=h.at("area_m2").number(t["area_m2"], positive=True),
                normal_b=unit(h.at("normal_b").vector(t["normal_b"], nonzero=True)),
                position_b_m=h.at("position_b_m").vector(t["position_b_m"]),
                specular=spec,
                diffuse=diff,
            )
        )
    return out


def magnetic_model(f: Fields, value: bool | str) -> str:
    if isinstance(value, bool):
        return "dipole" if value else ""
    return f.choice(value, MAGNETIC_MODELS)


def propulsion(f: Fields, c: dict) -> PropulsionConfig | None:
    if not c["thrusters"] and not c["fuel_tank"]:
        return None
    if not c["thrusters"]:
        raise f.at("fuel_tank").error("needs thrusters (the tank only feeds thrusters)")
    if not c["fuel_tank"]:
        raise f.at("thrusters").error(
            "need fuel_tank (the propellant they burn: {propellant_kg, radius_m})"
        )
    if len(c["thrusters"]) > MAX_THRUSTERS:
        raise f.at("thrusters").error(
            f"at most {MAX_THRUSTERS} (Basilisk's MAX_EFF_CNT; got {len(c['thrusters'])})"
        )
    thrusters = []
    for i, thr in enumerate(c["thrusters"]):
        h = f.at("thrusters").at(i)
        t = h.table(thr, Thruster)
        for k in ("position_b_m", "direction_b", "max_thrust_n", "isp_s"):
            if t[k] is None:
                raise h.at(k).error("is required")
        thrusters.append(
            ThrusterConfig(
                position_b_m=h.at("position_b_m").vector(t["position_b_m"]),
                direction_b=unit(h.at("direction_b").vector(t["direction_b"], nonzero=True)),
                max_thrust_n=h.at("max_thrust_n").number(t["max_thrust_n"], positive=True),
                isp_s=h.at("isp_s").number(t["isp_s"], positive=True),
                min_on_time_s=h.at("min_on_time_s").number(t["min_on_time_s"], min=0.0),
            )
        )
    g = f.at("fuel_tank")
    t = g.table(c["fuel_tank"], FuelTank)
    for k in ("propellant_kg", "radius_m"):
        if t[k] is None:
            raise g.at(k).error("is required")
    tank = FuelTankConfig(
        propellant_kg=g.at("propellant_kg").number(t["propellant_kg"], positive=True),
        radius_m=g.at("radius_m").number(t["radius_m"], positive=True),
        position_b_m=g.at("position_b_m").vector(t["position_b_m"]),
        model=g.at("model").choice(t["model"], list(TANK_MODELS)),
    )
    return PropulsionConfig(thrusters=thrusters, tank=tank, command=c["thruster_command"])


def environment(f: Fields, c: dict, has_orbit: bool) -> EnvironmentConfig:
    if c["srp"] and c["srp_facets"]:
        raise f.at("srp_facets").error(
            "srp (cannonball) and srp_facets (faceted) are one or the other: set only one"
        )
    env = EnvironmentConfig(
        epoch_utc=epoch(f.at("epoch_utc"), c["epoch_utc"]),
        ephemeris=c["ephemeris"],
        eclipse=c["eclipse"],
        gravity_gradient=c["gravity_gradient"],
        srp=numbers(f.at("srp"), c["srp"], Srp, positive=("area_m2",)),
        srp_facets=facets(f.at("srp_facets"), c["srp_facets"]),
        drag=numbers(f.at("drag"), c["drag"], Drag, positive=tuple(Drag.model_fields)),
        magnetic_field=magnetic_model(f.at("magnetic_field"), c["magnetic_field"]),
        magnetometer=magnetometer(f.at("magnetometer"), c["magnetometer"]),
        torque_bars=torque_bars(f.at("torque_bars"), c["torque_bars"]),
    )
    if env.ephemeris and not env.epoch_utc:
        raise f.at("ephemeris").error("needs epoch_utc (the UTC time of the scenario start)")
    if env.srp and not 1.0 <= env.srp["reflection"] <= 2.0:
        raise f.at("srp.reflection").error(f"must be in [1, 2] (got {env.srp['reflection']:g})")
    for k in ("gravity_gradient", "drag"):
        if getattr(env, k) and not has_orbit:
            raise f.at(k).error("needs an orbit (the Earth's gravity)")
    for k in ("magnetometer", "torque_bars"):
        if getattr(env, k) is not None and not env.magnetic_field:
            raise f.at(k).error("needs magnetic_field = true")
    if env.magnetic_field == "wmm":
        if not env.epoch_utc:
            raise f.at("magnetic_field").error(
                "'wmm' needs epoch_utc (the model's field changes with the date)"
            )
        lo, hi = WMM_VALID
        if not lo <= env.epoch_utc < hi:
            raise f.at("epoch_utc").error(
                f"WMM2025 is valid from {lo} to {hi} (got {env.epoch_utc[:19]})"
            )
    return env


def parse(config: dict, source: str = "config", field: str = "config") -> SpacecraftConfig:
    """A checked ``SpacecraftConfig`` from the node's config table (defaults applied)."""
    return spacecraft(checked(Config, config, source, field), Fields(source, field))


def spacecraft(c: dict, f: Fields) -> SpacecraftConfig:
    """The ``SpacecraftConfig`` of ``c``, a table ``Config`` checked (its values checked here)."""
    sts = star_trackers(f.at("star_trackers"), c["star_trackers"])
    cfg = SpacecraftConfig(
        mass_kg=f.at("mass_kg").number(c["mass_kg"], positive=True),
        inertia_kg_m2=inertia(f.at("inertia_kg_m2"), c["inertia_kg_m2"]),
        sigma_bn=mrp(f.at("sigma_bn"), c["sigma_bn"]),
        omega_bn_b_rad_s=f.at("omega_bn_b_rad_s").vector(c["omega_bn_b_rad_s"]),
        orbit=orbit(f.at("orbit"), c["orbit"]),
        position_n_m=f.at("position_n_m").vector(c["position_n_m"]),
        task_period_ns=f.at("task_period_s").seconds_ns(c["task_period_s"]),
        wheels=wheels(f.at("wheels"), c["wheels"]),
        voltage_to_torque_n_m_v=f.at("voltage_to_torque_n_m_v").number(
            c["voltage_to_torque_n_m_v"], positive=True
        ),
        voltage_command=c["voltage_command"],
        max_voltage_v=f.at("max_voltage_v").number(c["max_voltage_v"], min=0.0),
        star_trackers=sts,
        imu=imu(f.at("imu"), c["imu"]),
        css=css(f.at("css"), c["css"]),
        sun_direction_n=unit(f.at("sun_direction_n").vector(c["sun_direction_n"], nonzero=True)),
        env=environment(f, c, bool(c["orbit"])),
        propulsion=propulsion(f, c),
        plot=c["plot"],
    )
    from blacklion.protocol.wire import check_name

    names = [("voltage_command", cfg.voltage_command)]
    if cfg.env.torque_bars is not None:
        names.append(("torque_bars.command", cfg.env.torque_bars.command))
    if cfg.propulsion is not None:
        names.append(("thruster_command", cfg.propulsion.command))
    for i, (k, name) in enumerate(names):
        for other, earlier in names[:i]:
            if name == earlier:
                raise f.at(k).error(f"{name!r} is also another command's message name ({other})")
    for k, name in names:
        try:
            check_name(name)
        except Exception as exc:
            raise f.at(k).error(str(exc)) from None
    return cfg


def validate(config: dict, source: str, field: str) -> dict:
    """Scenario-load check (``NodeType.validate``): the table with top-level defaults filled."""
    c = checked(Config, config, source, field)
    spacecraft(c, Fields(source, field))
    return c


def check_task_period(cfg_period_ns: int, dt_ns: int, field: str = "config.task_period_s") -> int:
    """The Basilisk step for a tick of ``dt_ns``: it must divide dt exactly."""
    h = cfg_period_ns or dt_ns
    if h > dt_ns or dt_ns % h:
        raise ValueError(
            f"{field}: {h / 1e9:g} s does not divide the scenario's dt = {dt_ns / 1e9:g} s"
        )
    return h
