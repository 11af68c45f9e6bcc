"""Typed messages between the fc's modules (PX4 uORB-style topics, as slotted dataclasses).

Conventions, everywhere outside ``fc/control`` internals:
  * world frame NED (x north, y east, z down), metres, relative to the local origin (home);
  * body frame FRD (x forward, y right, z down);
  * angles in radians, ZYX Euler (roll phi, pitch theta, yaw psi), rates in rad/s;
  * time in microseconds of *simulated* time (``time_usec`` of the HIL link) unless named ``_s``.

Messages are mutable and reused in the hot path (one instance per topic, filled in place) so the
control loop allocates nothing per step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

NAN = math.nan

# HIL_SENSOR.fields_updated groups (SPEC: whole groups only)
FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111000
FIELDS_MAG = 0b111000000
FIELDS_BARO = (1 << 9) | (1 << 11) | (1 << 12)


@dataclass(slots=True)
class SensorSample:
    """One HIL_SENSOR sample. Body FRD, SI units."""

    time_us: int = 0
    ax: float = 0.0  # specific force, m/s^2 (about -9.8 on z at rest)
    ay: float = 0.0
    az: float = 0.0
    gx: float = 0.0  # angular rate, rad/s
    gy: float = 0.0
    gz: float = 0.0
    mx: float = 0.0  # magnetic field, gauss
    my: float = 0.0
    mz: float = 0.0
    abs_pressure_hpa: float = 1013.25
    pressure_alt_m: float = 0.0  # pressure altitude AMSL, m
    temperature_c: float = 15.0
    fields_updated: int = 0


@dataclass(slots=True)
class GpsSample:
    """One HIL_GPS fix, SI units (the link converts from degE7 / mm / cm/s)."""

    time_us: int = 0
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0  # AMSL
    vn: float = 0.0  # m/s NED
    ve: float = 0.0
    vd: float = 0.0
    eph_m: float = 1.0
    epv_m: float = 1.0
    fix_type: int = 3
    satellites: int = 10


@dataclass(slots=True)
class StateEstimate:
    """The estimator's output: attitude, rates, local position and velocity (NED / FRD)."""

    time_us: int = 0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    p: float = 0.0  # body rates FRD, rad/s (bias-corrected)
    q: float = 0.0
    r: float = 0.0
    x: float = 0.0  # NED position, m, from the local origin
    y: float = 0.0
    z: float = 0.0
    vx: float = 0.0  # NED velocity, m/s
    vy: float = 0.0
    vz: float = 0.0
    az_up: float = 0.0  # measured vertical acceleration (z up, gravity removed), m/s^2
    # super-twisting observer internals (for logs and the paper's figures)
    alt_obs_err_m: float = 0.0  # baro altitude minus observed altitude
    att_obs_err: list = field(default_factory=lambda: [0.0, 0.0, 0.0])  # filter angle - observed angle, rad
    droll: float = 0.0  # super-twisting observers' Euler-rate estimates, rad/s (logs, Fig. 7)
    dpitch: float = 0.0
    dyaw: float = 0.0
    # health
    attitude_valid: bool = False
    alt_valid: bool = False
    pos_valid: bool = False
    converged: bool = False


@dataclass(slots=True)
class Setpoint:
    """What navigation asks of the controller. NED; NaN in a position axis means 'velocity control'
    on that axis (then the velocity field is the command); NaN velocity means zero feed-forward."""

    x: float = NAN
    y: float = NAN
    z: float = NAN
    vx: float = NAN
    vy: float = NAN
    vz: float = NAN
    yaw: float = NAN  # rad; NaN = hold current heading
    yaw_rate: float = NAN
    max_speed_xy: float = NAN  # m/s limit for this leg (DO_CHANGE_SPEED); NaN = parameter default
    # ground handling: when True the controller idles the motors (armed on ground / landed)
    idle: bool = False


@dataclass(slots=True)
class Reference:
    """Smooth reference from the reference generator: position, velocity, acceleration (NED)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    ax: float = 0.0
    ay: float = 0.0
    az: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0
    yaw_acc: float = 0.0


@dataclass(slots=True)
class Wrench:
    """Controller output: collective thrust (N, along -z body) and body torques (N m, FRD)."""

    thrust: float = 0.0
    tx: float = 0.0
    ty: float = 0.0
    tz: float = 0.0


@dataclass(slots=True)
class ActuatorCommand:
    """What goes to HIL_ACTUATOR_CONTROLS: motors normalised 0..1 (w_i = u_i * w_max)."""

    time_us: int = 0
    u: list = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    gripper: float = 0.0  # +1 release, -1 grab, 0 no change
    armed: bool = False


# --- between the commander and the core (PX4: vehicle_control_mode / controller status topics) ----
@dataclass(slots=True)
class ControlMode:
    """Commander -> core, once per commander step: how the core is to control (PX4's
    vehicle_control_mode, plus the blind landing's open-loop override of fc/failsafe.py)."""

    armed: bool = False
    adapt: bool = True  # mass adaptation allowed (the land detector: airborne and not landing)
    blind_thrust_n: float = NAN  # NaN: closed-loop control; else the open-loop collective, N
    blind_level: bool = False  # blind landing: level the attitude on the live gyro ...
    blind_dr: object | None = None  # ... else on this dead-reckoned attitude (fc.failsafe.AttitudeDR)
    blind_dt: float = 0.0  # s, the blind step's dt (the timer's in --realtime)


@dataclass(slots=True)
class ControllerStatus:
    """Core -> commander, failsafes, telemetry: what the controller and the mixer did last step."""

    thrust_n: float = 0.0  # collective the motors are asked to produce (after the mixer), N
    demand_n: float = 0.0  # collective the controller asked for, N
    thrust_max_n: float = 0.0  # the airframe's maximum collective, N
    tx: float = 0.0  # achieved body torques (after the mixer), N m FRD
    ty: float = 0.0
    tz: float = 0.0
    mass_hat: float = NAN  # kg: the controller's mass estimate (the nominal mass without estimator)
    hover_thrust_n: float = NAN  # N: the collective that holds a level hover, as the controller reckons it
    has_mass_estimate: bool = False  # the controller estimates the mass (ASMC) or assumes it (PID)
    saturated: bool = False  # the mixer cut something
    thrust_cut: bool = False  # the mixer cut the collective
    flying: bool = False  # armed and the controller in the loop (not idling on the ground)
    rest_x: float = NAN  # m local NED: where the horizontal reference comes to rest braking now
    rest_y: float = NAN  # (NaN while not flying); the commander's HOLD / LAND / RTL stop point


@dataclass(slots=True)
class EstimatorStatus:
    """Estimator -> commander, failsafes, telemetry (PX4's estimator_status / sensor health)."""

    gyro_ok: bool = False  # each sensor group arrived recently (sim time) and what it feeds is valid
    accel_ok: bool = False
    mag_ok: bool = False
    baro_ok: bool = False
    gps_ok: bool = False
    origin: tuple | None = None  # (lat deg, lon deg, alt m AMSL) of the local NED origin; None before a fix
    z_fast: bool = False  # altitude observer in its recovery mode (fast gains)
    z_recoveries: int = 0  # times the recovery mode was entered
    z_innovation_lp: float = 0.0  # low-passed baro innovation of the altitude observer, m
    rejected: int = 0  # sensor samples refused as implausible
    gps_rejected: int = 0  # GPS fixes refused
    torque_lagged: tuple = (0.0, 0.0, 0.0)  # the rotors' torque state (motor lag), N m FRD

    def health(self) -> dict[str, bool]:
        return {"gyro": self.gyro_ok, "accel": self.accel_ok, "mag": self.mag_ok, "baro": self.baro_ok,
                "gps": self.gps_ok}


@dataclass(slots=True)
class Home:
    """The home position (PX4 home_position): set at the first fix and at arming."""

    lat: float  # deg
    lon: float  # deg
    alt: float  # AMSL, m
    x: float  # local NED, m
    y: float
    z: float
    yaw: float  # rad
