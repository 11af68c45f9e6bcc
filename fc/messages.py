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
