"""Simulator scenarios: the SPEC TOML schema (plus our documented extensions) -> dataclasses.

Every key is optional (defaults: Table I vehicle, no noise, no events). An unknown key or an
unusable value raises :class:`fc.airframe.ConfigError` whose message names the key path, e.g.
``scenarios/x.toml: noise.acel: unknown key (known: ...)`` or ``event[1].t: missing``
(``[[event]]`` / ``[[setpoint]]`` entries are numbered from 0 in file order).

SPEC keys: ``seed``, ``rate_hz``, ``[vehicle]``, ``[payload] mass``, ``[noise]``, ``[[event]]`` with
``t`` and ``mass`` or ``force`` + ``duration``. Ours (see docs/SIMULATOR.md): ``duration``,
``[home]``, ``[environment]`` (drag, wind, Dryden turbulence), ``[sensors]`` (rates, IMU and GPS
latency), ``[fc]`` (mass guess, controller, the believed ``[fc.airframe]``), ``[[setpoint]]``, noise
biases, ``[vehicle] cg`` (centre-of-gravity offset, simulator only), and the event actions ``wind``
and ``motor_efficiency`` / ``motor`` + ``efficiency``.

A scenario whose true mass (airframe plus payload, at start or after a mass event) is more than the
motors can lift (``4 b w_max^2 / g``) is refused, naming the key and both numbers.
"""
from __future__ import annotations

import bisect
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from fc.airframe import ConfigError, Vehicle, vehicle_from_table
from fc.geometry import DEFAULT_ORIGIN, G
from sim_bridge.dynamics import DEFAULT_DRAG
from sim_bridge.sensors import NoiseConfig, SensorRates
from sim_bridge.turbulence import DEFAULT_LENGTHS

Vec3 = tuple[float, float, float]
RATE_MIN_HZ, RATE_MAX_HZ = 50.0, 2000.0


@dataclass(frozen=True, slots=True)
class Event:
    """Something that happens to the true world at simulated time t (s). Any combination of actions.

    ``force`` / ``wind`` with a ``duration`` are transient and add to the steady value; without a
    duration they replace the steady value from t on. ``mass`` sets the airframe mass (the payload,
    while attached, comes on top). ``motor_efficiency`` multiplies each rotor's thrust and torque.
    """

    t: float  # s
    mass: float | None = None  # kg
    force_ned: Vec3 | None = None  # N
    wind_ned: Vec3 | None = None  # m/s
    duration: float | None = None  # s, for force / wind
    motor_efficiency: tuple[float, float, float, float] | None = None  # 0..1 per motor
    motor: int | None = None  # 1..4, with efficiency: one motor's factor
    efficiency: float | None = None


@dataclass(frozen=True, slots=True)
class Home:
    """Local origin (ground level at home). Default: PX4 SITL's home (fc.geometry.DEFAULT_ORIGIN)."""

    lat_deg: float = DEFAULT_ORIGIN[0]  # deg
    lon_deg: float = DEFAULT_ORIGIN[1]  # deg
    alt_m: float = DEFAULT_ORIGIN[2]  # m AMSL


@dataclass(frozen=True, slots=True)
class Environment:
    drag: float = DEFAULT_DRAG  # N/(m/s), linear drag on the air-relative velocity
    wind_ned: Vec3 = (0.0, 0.0, 0.0)  # m/s, steady wind from t = 0
    turbulence: Vec3 = (0.0, 0.0, 0.0)  # m/s, Dryden standard deviations along / across the wind, down
    turbulence_length: Vec3 = DEFAULT_LENGTHS  # m, Dryden length scales L_u, L_v, L_w


@dataclass(frozen=True, slots=True)
class ScenarioSetpoint:
    """Offboard position setpoint from time t (s) on: NED metres, optional yaw (deg)."""

    t: float
    x: float
    y: float
    z: float
    yaw_deg: float | None = None
    takeoff: bool = False  # flown as the navigator's TAKEOFF (MPC_TKO_SPEED ramp), as NAV_TAKEOFF is

    @property
    def yaw_rad(self) -> float:
        """Yaw in rad, NaN when not given (hold heading)."""
        return math.nan if self.yaw_deg is None else math.radians(self.yaw_deg)


@dataclass(frozen=True, slots=True)
class FcConfig:
    """What the flight controller is told at start (in-process loop and demo)."""

    mass_guess: float | None = None  # kg, the controller's initial mass estimate (None: its default)
    controller: str = "asmc"  # a name of fc.control.CONTROLLERS: "asmc", "pid", "px4_hte", ...
    airframe: Vehicle | None = None  # what the fc believes (None: Table I with the true geometry)


@dataclass(frozen=True, slots=True)
class Scenario:
    seed: int = 1
    rate_hz: float = 500.0  # physics step and HIL_SENSOR rate
    vehicle: Vehicle = field(default_factory=Vehicle)  # the true plant
    cg: Vec3 = (0.0, 0.0, 0.0)  # m, body FRD: centre of gravity relative to the rotors' centre
    payload_mass: float = 0.0  # kg, carried while the gripper holds
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    events: tuple[Event, ...] = ()  # sorted by t (stable)
    home: Home = field(default_factory=Home)
    duration_s: float = 30.0  # default run length
    setpoints: tuple[ScenarioSetpoint, ...] = ()  # in time order
    fc: FcConfig = field(default_factory=FcConfig)
    environment: Environment = field(default_factory=Environment)
    sensors: SensorRates = field(default_factory=SensorRates)
    source: str = ""

    def setpoint_at(self, t_s: float) -> ScenarioSetpoint | None:
        """The setpoint in force at t_s (the last one with t <= t_s), or None before the first."""
        i = bisect.bisect_right([s.t for s in self.setpoints], t_s)
        return self.setpoints[i - 1] if i else None


# -- value checks -------------------------------------------------------------------------------
def _num(val, path: str, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise ConfigError(f"{path}: expected a number, got {val!r}")
    v = float(val)
    if not math.isfinite(v):
        raise ConfigError(f"{path}: must be finite, got {val!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ConfigError(f"{path}: must be {'>' if lo_open else '>='} {lo:g}, got {val!r}")
    if hi is not None and v > hi:
        raise ConfigError(f"{path}: must be <= {hi:g}, got {val!r}")
    return v


def _vec(val, path: str, n: int = 3, lo: float | None = None, hi: float | None = None) -> tuple:
    if not isinstance(val, list) or len(val) != n:
        raise ConfigError(f"{path}: expected a list of {n} numbers, got {val!r}")
    return tuple(_num(v, f"{path}[{i}]", lo, hi) for i, v in enumerate(val))


def _vec3_or_num(val, path: str, lo: float, hi: float) -> Vec3:
    """A number (the same on all three axes) or a list of three, each in [lo, hi]."""
    if isinstance(val, list):
        return _vec(val, path, 3, lo, hi)
    x = _num(val, path, lo, hi)
    return (x, x, x)


def _table(val, path: str, known: set[str]) -> dict:
    if not isinstance(val, dict):
        raise ConfigError(f"{path}: must be a table")
    for k in val:
        if k not in known:
            raise ConfigError(f"{path}.{k}: unknown key (known: {', '.join(sorted(known))})")
    return val


def _array_of_tables(val, path: str) -> list[dict]:
    if isinstance(val, dict):  # a single [event] table instead of [[event]]
        return [val]
    if not isinstance(val, list) or not all(isinstance(v, dict) for v in val):
        raise ConfigError(f"{path}: must be an array of tables ([[{path}]])")
    return val


# -- sections -----------------------------------------------------------------------------------
_NOISE_STD = ("accel", "gyro", "mag", "baro_alt", "gps_pos", "gps_vel")
_NOISE_BIAS = ("accel_bias", "gyro_bias")


def _noise(tab) -> NoiseConfig:
    tab = _table(tab, "noise", set(_NOISE_STD) | set(_NOISE_BIAS))
    kw: dict = {}
    for k, v in tab.items():
        if k in _NOISE_BIAS:
            kw[k] = (_num(v, f"noise.{k}"),) * 3 if not isinstance(v, list) else _vec(v, f"noise.{k}")
        else:
            kw[k] = _num(v, f"noise.{k}", lo=0.0)
    return NoiseConfig(**kw)


_EVENT_KEYS = {"t", "mass", "force", "wind", "duration", "motor_efficiency", "motor", "efficiency"}


def _event(tab: dict, path: str) -> Event:
    _table(tab, path, _EVENT_KEYS)
    if "t" not in tab:
        raise ConfigError(f"{path}.t: missing (every event needs its time t, s)")
    kw: dict = {"t": _num(tab["t"], f"{path}.t", lo=0.0)}
    if "mass" in tab:
        kw["mass"] = _num(tab["mass"], f"{path}.mass", lo=0.0, lo_open=True)
    if "force" in tab:
        kw["force_ned"] = _vec(tab["force"], f"{path}.force")
    if "wind" in tab:
        kw["wind_ned"] = _vec(tab["wind"], f"{path}.wind")
    if "duration" in tab:
        if "force" not in tab and "wind" not in tab:
            raise ConfigError(f"{path}.duration: only applies to force or wind")
        kw["duration"] = _num(tab["duration"], f"{path}.duration", lo=0.0, lo_open=True)
    if "motor_efficiency" in tab:
        kw["motor_efficiency"] = _vec(tab["motor_efficiency"], f"{path}.motor_efficiency", 4, 0.0, 1.0)
    if ("motor" in tab) != ("efficiency" in tab):
        k = "efficiency" if "motor" in tab else "motor"
        raise ConfigError(f"{path}.{k}: missing ('motor' and 'efficiency' go together)")
    if "motor" in tab:
        m = tab["motor"]
        if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= 4:
            raise ConfigError(f"{path}.motor: expected an integer 1..4, got {m!r}")
        if "motor_efficiency" in tab:
            raise ConfigError(f"{path}.motor: give either motor_efficiency or motor + efficiency")
        kw["motor"] = m
        kw["efficiency"] = _num(tab["efficiency"], f"{path}.efficiency", 0.0, 1.0)
    if len(kw) == 1:
        raise ConfigError(f"{path}: no action (give mass, force, wind, motor_efficiency or motor + efficiency)")
    return Event(**kw)


def _setpoints(val) -> tuple[ScenarioSetpoint, ...]:
    out: list[ScenarioSetpoint] = []
    x = y = z = 0.0
    for i, tab in enumerate(_array_of_tables(val, "setpoint")):
        path = f"setpoint[{i}]"
        _table(tab, path, {"t", "x", "y", "z", "yaw_deg", "takeoff"})
        if "t" not in tab:
            raise ConfigError(f"{path}.t: missing (every setpoint needs its time t, s)")
        t = _num(tab["t"], f"{path}.t", lo=0.0)
        if out and t < out[-1].t:
            raise ConfigError(f"{path}.t: {t:g} is earlier than setpoint[{i - 1}].t = {out[-1].t:g}")
        # a missing axis keeps the previous setpoint's value (0 before the first)
        x = _num(tab["x"], f"{path}.x") if "x" in tab else x
        y = _num(tab["y"], f"{path}.y") if "y" in tab else y
        z = _num(tab["z"], f"{path}.z", hi=0.0) if "z" in tab else z
        yaw = _num(tab["yaw_deg"], f"{path}.yaw_deg") if "yaw_deg" in tab else None
        to = tab.get("takeoff", False)
        if not isinstance(to, bool):
            raise ConfigError(f"{path}.takeoff: expected true or false, got {to!r}")
        if to and i != 0:
            raise ConfigError(f"{path}.takeoff: only the first setpoint can be a take-off")
        out.append(ScenarioSetpoint(t, x, y, z, yaw, to))
    return tuple(out)


_TOP_KEYS = {"seed", "rate_hz", "duration", "vehicle", "payload", "noise", "event", "home",
             "environment", "sensors", "setpoint", "fc"}


def parse_scenario(data: dict, source: str = "") -> Scenario:
    """Scenario from a parsed TOML document. Raises ConfigError naming the key (prefixed by source)."""
    try:
        return _parse(data, source)
    except ConfigError as exc:
        if source:
            raise ConfigError(f"{source}: {exc}") from None
        raise


def _parse(data: dict, source: str) -> Scenario:
    if not isinstance(data, dict):
        raise ConfigError("scenario: must be a table")
    for k in data:
        if k not in _TOP_KEYS:
            raise ConfigError(f"{k}: unknown key (known: {', '.join(sorted(_TOP_KEYS))})")
    kw: dict = {"source": source}
    for k, v in data.items():
        if k == "seed":
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"seed: expected a non-negative integer, got {v!r}")
            kw["seed"] = v
        elif k == "rate_hz":
            kw["rate_hz"] = _num(v, "rate_hz", RATE_MIN_HZ, RATE_MAX_HZ)
        elif k == "duration":
            kw["duration_s"] = _num(v, "duration", lo=0.0, lo_open=True)
        elif k == "vehicle":
            if isinstance(v, dict) and "cg" in v:
                v = dict(v)
                kw["cg"] = _vec(v.pop("cg"), "vehicle.cg", lo=-0.1, hi=0.1)
            kw["vehicle"] = vehicle_from_table(v, where="vehicle")
        elif k == "payload":
            _table(v, "payload", {"mass"})
            if "mass" in v:
                kw["payload_mass"] = _num(v["mass"], "payload.mass", lo=0.0)
        elif k == "noise":
            kw["noise"] = _noise(v)
        elif k == "event":
            evs = [_event(e, f"event[{i}]") for i, e in enumerate(_array_of_tables(v, "event"))]
            kw["events"] = tuple(sorted(evs, key=lambda e: e.t))
        elif k == "home":
            _table(v, "home", {"lat", "lon", "alt"})
            d = Home()
            kw["home"] = Home(
                lat_deg=_num(v["lat"], "home.lat", -89.0, 89.0) if "lat" in v else d.lat_deg,
                lon_deg=_num(v["lon"], "home.lon", -180.0, 180.0) if "lon" in v else d.lon_deg,
                alt_m=_num(v["alt"], "home.alt", -500.0, 9000.0) if "alt" in v else d.alt_m)
        elif k == "environment":
            _table(v, "environment", {"drag", "wind", "turbulence", "turbulence_length"})
            kw["environment"] = Environment(
                drag=_num(v["drag"], "environment.drag", lo=0.0) if "drag" in v else DEFAULT_DRAG,
                wind_ned=_vec(v["wind"], "environment.wind") if "wind" in v else (0.0, 0.0, 0.0),
                turbulence=_vec3_or_num(v["turbulence"], "environment.turbulence", 0.0, 20.0)
                if "turbulence" in v else (0.0, 0.0, 0.0),
                turbulence_length=_vec3_or_num(v["turbulence_length"], "environment.turbulence_length",
                                               0.1, 1e4) if "turbulence_length" in v else DEFAULT_LENGTHS)
        elif k == "sensors":
            _table(v, "sensors", {"mag_hz", "baro_hz", "gps_hz", "imu_latency_ms", "gps_latency_ms"})
            d = SensorRates()
            rates = {f: _num(v[key], f"sensors.{key}", 0.0, RATE_MAX_HZ, lo_open=True) if key in v else getattr(d, f)
                     for key, f in (("mag_hz", "mag_hz"), ("baro_hz", "baro_hz"), ("gps_hz", "gps_hz"))}
            for key in ("imu_latency_ms", "gps_latency_ms"):
                if key in v:
                    rates[key] = _num(v[key], f"sensors.{key}", 0.0, 1000.0)
            kw["sensors"] = SensorRates(**rates)
        elif k == "setpoint":
            kw["setpoints"] = _setpoints(v)
        elif k == "fc":
            _table(v, "fc", {"mass_guess", "controller", "airframe"})
            mg = _num(v["mass_guess"], "fc.mass_guess", lo=0.0, lo_open=True) if "mass_guess" in v else None
            ctl = v.get("controller", "asmc")
            from fc.control import CONTROLLERS
            if ctl not in CONTROLLERS:
                raise ConfigError(f"fc.controller: unknown value {ctl!r} (use one of: {', '.join(CONTROLLERS)})")
            af = None
            if "airframe" in v:  # what the fc believes; the geometry defaults to the true one (below)
                af = v["airframe"]
                if not isinstance(af, dict):
                    raise ConfigError("fc.airframe: must be a table")
            kw["fc"] = FcConfig(mass_guess=mg, controller=ctl, airframe=af)
    fc_cfg = kw.get("fc")
    if fc_cfg is not None and isinstance(fc_cfg.airframe, dict):
        geo = kw.get("vehicle", Vehicle()).geometry
        kw["fc"] = FcConfig(mass_guess=fc_cfg.mass_guess, controller=fc_cfg.controller,
                            airframe=vehicle_from_table(fc_cfg.airframe, where="fc.airframe",
                                                        base=Vehicle(geometry=geo)))
    _check_lift(kw)
    return Scenario(**kw)


def _check_lift(kw: dict) -> None:
    """Refuse a true mass the motors cannot lift (all four at w_max), naming the key."""
    veh = kw.get("vehicle", Vehicle())
    lift = veh.thrust_max / G  # kg
    pay = kw.get("payload_mass", 0.0)
    cases = [("vehicle.mass" if "vehicle" in kw else "vehicle.mass (default)", veh.mass)]
    for i, e in enumerate(kw.get("events", ())):
        if e.mass is not None:
            cases.append((f"event[{i}].mass (t = {e.t:g} s)", e.mass))
    for key, m in cases:
        if m + pay > lift:
            with_pay = f" + payload.mass {pay:g} kg" if pay > 0.0 else ""
            raise ConfigError(
                f"{key}: {m:g} kg{with_pay} is more than the motors can lift: 4 b w_max^2 / g = "
                f"4 x {veh.b:g} x {veh.w_max:g}^2 / {G:g} = {lift:.3f} kg")


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario TOML file (ConfigError naming the file and the key)."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{p}: scenario file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    return parse_scenario(data, source=str(p))
