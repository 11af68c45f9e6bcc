"""HIL message conversions: the fc's messages (SI, NED / FRD) <-> MAVLink HIL messages (wire units).

::

    HIL_SENSOR (107)            <-> SensorSample   accel m/s^2 FRD, gyro rad/s, mag gauss, hPa, m, degC
    HIL_GPS (113)               <-> GpsSample      degE7, mm AMSL, cm/s, cog cdeg (65535 unknown), eph/epv cm
    HIL_ACTUATOR_CONTROLS (93)  <-> ActuatorCommand controls[0..3] motors 0..1, [8] gripper,
                                                    mode 1|128 when armed, flags bit 0 = lockstep
    HIL_STATE_QUATERNION (115)  <-  ground truth (simulator -> logs / evaluation; never for control)
    HEARTBEAT (0)                   the fc's (PX4: autopilot 12, armed bit) and the simulator's

Decoding accepts a pymavlink message or the fast path's tuple (:mod:`fc.links.hil.fastmsg`: the
same field names and values). Positions of ground truth use the projection of
:mod:`fc.geometry` about an origin (lat deg, lon deg, alt m AMSL).
"""
from __future__ import annotations

import math
import sys
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from fc.geometry import DEFAULT_ORIGIN, G0, euler_from_quat, geodetic_from_ned, ned_from_geodetic
from fc.messages import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    ActuatorCommand,
    GpsSample,
    SensorSample,
)

from .constants import (
    CH_GRIPPER,
    COG_UNKNOWN,
    EPH_UNKNOWN,
    FIELDS_ALL,
    FLAG_LOCKSTEP,
    INT16_MAX,
    INT32_MAX,
    INT32_MIN,
    LAT_E7_MAX,
    LON_E7_MAX,
    MAVLINK_VERSION,
    MODE_ARMED,
    MODE_CUSTOM,
    N_CONTROLS,
    UINT8_MAX,
    UINT16_UNKNOWN,
)
from .fastmsg import FastSensor

_isfinite = math.isfinite


def _f(x: float) -> float:
    """A float that is safe on the wire (NaN / inf -> 0)."""
    return x if _isfinite(x) else 0.0


def _clamp_int(x: float, lo: int, hi: int) -> int:
    if not _isfinite(x):
        return 0
    v = int(round(x))
    return lo if v < lo else (hi if v > hi else v)


# -- HIL_SENSOR ----------------------------------------------------------------------------------
def whole_groups(fields_updated: int) -> int:
    """Keep only complete sensor groups of ``fields_updated`` (accel, gyro, mag, baro)."""
    f = fields_updated
    return ((FIELDS_ACCEL if f & FIELDS_ACCEL == FIELDS_ACCEL else 0)
            | (FIELDS_GYRO if f & FIELDS_GYRO == FIELDS_GYRO else 0)
            | (FIELDS_MAG if f & FIELDS_MAG == FIELDS_MAG else 0)
            | (FIELDS_BARO if f & FIELDS_BARO == FIELDS_BARO else 0))


# whole_groups() of the fields_updated values a simulator sends (every combination of whole groups)
_WHOLE_GROUPS = {f: f for f in (a | b | c | d for a in (0, FIELDS_ACCEL) for b in (0, FIELDS_GYRO)
                                for c in (0, FIELDS_MAG) for d in (0, FIELDS_BARO)) if f}
# its lookup as a plain function for other modules (``X.get(...)`` on an imported X compiles to a
# slower attribute load than on a module's own global)
_whole_groups_get = _WHOLE_GROUPS.get


def sensor_to_msg(s: SensorSample) -> mavlink.MAVLink_hil_sensor_message:
    """SensorSample -> HIL_SENSOR. ``fields_updated`` 0 means 'all groups' (a complete sample)."""
    fu = whole_groups(s.fields_updated) if s.fields_updated else FIELDS_ALL
    return mavlink.MAVLink_hil_sensor_message(
        int(s.time_us),
        s.ax, s.ay, s.az,
        s.gx, s.gy, s.gz,
        s.mx, s.my, s.mz,
        s.abs_pressure_hpa, 0.0, s.pressure_alt_m, s.temperature_c,
        fu, 0,
    )


def msg_to_sensor(m, out: SensorSample | None = None) -> SensorSample:
    """HIL_SENSOR -> SensorSample (filled in place when ``out`` is given). Only whole groups count."""
    s = out if out is not None else SensorSample()
    if m.__class__ is FastSensor:  # the fast path's tuple: the same fields, unpacked at once
        (s.time_us, s.ax, s.ay, s.az, s.gx, s.gy, s.gz, s.mx, s.my, s.mz, s.abs_pressure_hpa, _,
         s.pressure_alt_m, s.temperature_c, fu) = m[:15]
        s.fields_updated = _WHOLE_GROUPS.get(fu) or whole_groups(fu)
        return s
    s.time_us = int(m.time_usec)
    s.ax, s.ay, s.az = m.xacc, m.yacc, m.zacc
    s.gx, s.gy, s.gz = m.xgyro, m.ygyro, m.zgyro
    s.mx, s.my, s.mz = m.xmag, m.ymag, m.zmag
    s.abs_pressure_hpa = m.abs_pressure
    s.pressure_alt_m = m.pressure_alt
    s.temperature_c = m.temperature
    s.fields_updated = whole_groups(m.fields_updated)
    return s


# -- HIL_GPS -------------------------------------------------------------------------------------
COG_MIN_SPEED = 0.05  # m/s: below this the course over ground is 'unknown' (65535)


def gps_fields(g: GpsSample) -> tuple:
    """HIL_GPS's field values in pymavlink's argument order (time_usec, fix_type, lat, lon, alt,
    eph, epv, vel, vn, ve, vd, cog, satellites_visible, id, yaw) from a GpsSample: degE7, mm AMSL,
    cm/s, cdeg, cm."""
    vn, ve, vd = _f(g.vn), _f(g.ve), _f(g.vd)
    speed = math.hypot(vn, ve)
    if speed >= COG_MIN_SPEED:
        cog = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000
    else:
        cog = COG_UNKNOWN
    return (
        int(g.time_us),
        int(g.fix_type),
        _clamp_int(g.lat_deg * 1e7, -LAT_E7_MAX, LAT_E7_MAX),
        _clamp_int(g.lon_deg * 1e7, -LON_E7_MAX, LON_E7_MAX),
        _clamp_int(g.alt_m * 1000.0, INT32_MIN, INT32_MAX),
        _clamp_int(g.eph_m * 100.0, 0, UINT16_UNKNOWN - 1) if _isfinite(g.eph_m) else EPH_UNKNOWN,
        _clamp_int(g.epv_m * 100.0, 0, UINT16_UNKNOWN - 1) if _isfinite(g.epv_m) else EPH_UNKNOWN,
        _clamp_int(speed * 100.0, 0, UINT16_UNKNOWN - 1),
        _clamp_int(vn * 100.0, -INT16_MAX, INT16_MAX),
        _clamp_int(ve * 100.0, -INT16_MAX, INT16_MAX),
        _clamp_int(vd * 100.0, -INT16_MAX, INT16_MAX),
        cog,
        _clamp_int(g.satellites, 0, UINT8_MAX),
        0,
        0,
    )


def gps_to_msg(g: GpsSample) -> mavlink.MAVLink_hil_gps_message:
    """GpsSample -> HIL_GPS (units: :func:`gps_fields`)."""
    return mavlink.MAVLink_hil_gps_message(*gps_fields(g))


def msg_to_gps(m, out: GpsSample | None = None) -> GpsSample:
    """HIL_GPS -> GpsSample (SI). eph/epv 65535 (unknown) -> NaN, as 'no accuracy claim'."""
    g = out if out is not None else GpsSample()
    g.time_us = int(m.time_usec)
    g.lat_deg = m.lat * 1e-7
    g.lon_deg = m.lon * 1e-7
    g.alt_m = m.alt * 1e-3
    g.vn = m.vn * 0.01
    g.ve = m.ve * 0.01
    g.vd = m.vd * 0.01
    g.eph_m = m.eph * 0.01 if m.eph != EPH_UNKNOWN else math.nan
    g.epv_m = m.epv * 0.01 if m.epv != EPH_UNKNOWN else math.nan
    g.fix_type = int(m.fix_type)
    g.satellites = int(m.satellites_visible)
    return g


def gps_cog_deg(m) -> float:
    """Course over ground of a HIL_GPS in degrees, NaN when unknown (65535)."""
    return math.nan if m.cog == COG_UNKNOWN else m.cog * 0.01


# -- HIL_ACTUATOR_CONTROLS -----------------------------------------------------------------------
_ZERO16 = (0.0,) * N_CONTROLS
_FMAX = sys.float_info.max


def _unit(x: float) -> float:
    """0..1; NaN and +-inf -> 0."""
    return x if 0.0 < x < 1.0 else (1.0 if 1.0 <= x <= _FMAX else 0.0)


def _sym(x: float) -> float:
    """-1..1; NaN and +-inf -> 0."""
    return x if -1.0 < x < 1.0 else (1.0 if 1.0 <= x <= _FMAX else (-1.0 if -_FMAX <= x <= -1.0 else 0.0))


def cmd_to_msg(cmd: ActuatorCommand, lockstep: bool = True) -> mavlink.MAVLink_hil_actuator_controls_message:
    """ActuatorCommand -> HIL_ACTUATOR_CONTROLS. All 16 channels are 0 while disarmed (SPEC),
    motors are clamped to 0..1 (NaN -> 0), the gripper to -1..1; ``time_usec`` echoes the sample."""
    if cmd.armed:
        u = cmd.u
        controls = [0.0] * N_CONTROLS
        controls[0] = _unit(u[0])
        controls[1] = _unit(u[1])
        controls[2] = _unit(u[2])
        controls[3] = _unit(u[3])
        controls[CH_GRIPPER] = _sym(cmd.gripper)
        mode = MODE_CUSTOM | MODE_ARMED
    else:
        controls = _ZERO16
        mode = MODE_CUSTOM
    return mavlink.MAVLink_hil_actuator_controls_message(
        int(cmd.time_us), controls, mode, FLAG_LOCKSTEP if lockstep else 0
    )


def msg_to_cmd(m, out: ActuatorCommand | None = None) -> ActuatorCommand:
    """HIL_ACTUATOR_CONTROLS -> ActuatorCommand. Without the armed bit every output is 0 (as
    PX4's Gazebo plugin does); motors clamped to 0..1, NaN -> 0."""
    c = out if out is not None else ActuatorCommand()
    c.time_us = int(m.time_usec)
    armed = bool(m.mode & MODE_ARMED)
    c.armed = armed
    u = c.u
    if armed:
        ctl = m.controls
        a, b, d, e, g = ctl[0], ctl[1], ctl[2], ctl[3], ctl[CH_GRIPPER]  # _unit / _sym written out
        u[0] = a if 0.0 < a < 1.0 else (1.0 if 1.0 <= a <= _FMAX else 0.0)
        u[1] = b if 0.0 < b < 1.0 else (1.0 if 1.0 <= b <= _FMAX else 0.0)
        u[2] = d if 0.0 < d < 1.0 else (1.0 if 1.0 <= d <= _FMAX else 0.0)
        u[3] = e if 0.0 < e < 1.0 else (1.0 if 1.0 <= e <= _FMAX else 0.0)
        c.gripper = g if -1.0 < g < 1.0 else (1.0 if 1.0 <= g <= _FMAX else (-1.0 if -_FMAX <= g <= -1.0 else 0.0))
    else:
        u[0] = u[1] = u[2] = u[3] = 0.0
        c.gripper = 0.0
    return c


def is_lockstep(m) -> bool:
    """The lockstep flag of a HIL_ACTUATOR_CONTROLS."""
    return bool(m.flags & FLAG_LOCKSTEP)


# -- HIL_STATE_QUATERNION (ground truth) ---------------------------------------------------------
def ned_to_geodetic(x: float, y: float, z: float, origin=DEFAULT_ORIGIN) -> tuple[float, float, float]:
    """Local NED (m) -> (lat deg, lon deg, alt m AMSL) about ``origin`` (lat, lon, alt AMSL):
    :func:`fc.geometry.geodetic_from_ned`, the projection of the simulated GPS and of the fc's
    estimator, so ground truth and GPS agree to the millimetre over a flight."""
    return geodetic_from_ned(x, y, z, origin[0], origin[1], origin[2])


def geodetic_to_ned(lat: float, lon: float, alt: float, origin=DEFAULT_ORIGIN) -> tuple[float, float, float]:
    """Inverse of :func:`ned_to_geodetic` (:func:`fc.geometry.ned_from_geodetic`)."""
    return ned_from_geodetic(lat, lon, alt, origin[0], origin[1], origin[2])


def truth_fields(time_us: int, truth, origin=DEFAULT_ORIGIN,
                 accel_frd: tuple[float, float, float] | None = None) -> tuple:
    """HIL_STATE_QUATERNION's field values in wire order (the quaternion as four floats) from
    ground truth (an object with x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r; NED / FRD):
    position as lat/lon degE7 and alt mm from ``origin``; velocity cm/s; acceleration mG
    (``accel_frd`` m/s^2, specific force, if given, else 0)."""
    lat, lon, alt = ned_to_geodetic(truth.x, truth.y, truth.z, origin)
    vx, vy, vz = _f(truth.vx), _f(truth.vy), _f(truth.vz)
    speed_cm = _clamp_int(math.sqrt(vx * vx + vy * vy + vz * vz) * 100.0, 0, UINT16_UNKNOWN)
    if accel_frd is not None:
        k = 1000.0 / G0  # m/s^2 -> mG
        ax, ay, az = (_clamp_int(a * k, -INT16_MAX, INT16_MAX) for a in accel_frd)
    else:
        ax = ay = az = 0
    return (int(time_us), _f(truth.qw), _f(truth.qx), _f(truth.qy), _f(truth.qz),
            _f(truth.p), _f(truth.q), _f(truth.r),
            _clamp_int(lat * 1e7, -LAT_E7_MAX, LAT_E7_MAX),
            _clamp_int(lon * 1e7, -LON_E7_MAX, LON_E7_MAX),
            _clamp_int(alt * 1000.0, INT32_MIN, INT32_MAX),
            _clamp_int(vx * 100.0, -INT16_MAX, INT16_MAX),
            _clamp_int(vy * 100.0, -INT16_MAX, INT16_MAX),
            _clamp_int(vz * 100.0, -INT16_MAX, INT16_MAX),
            speed_cm, speed_cm, ax, ay, az)


def truth_to_msg(time_us: int, truth, origin=DEFAULT_ORIGIN,
                 accel_frd: tuple[float, float, float] | None = None) -> mavlink.MAVLink_hil_state_quaternion_message:
    """Ground truth -> HIL_STATE_QUATERNION (units and frames: :func:`truth_fields`)."""
    f = truth_fields(time_us, truth, origin, accel_frd)
    return mavlink.MAVLink_hil_state_quaternion_message(f[0], list(f[1:5]), *f[5:])


class Truth(NamedTuple):
    """Decoded HIL_STATE_QUATERNION (for tests and evaluation tools), NED / FRD, SI."""

    time_us: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    qw: float
    qx: float
    qy: float
    qz: float
    p: float
    q: float
    r: float

    @property
    def altitude(self) -> float:
        """Height above the origin, m (z up)."""
        return -self.z

    @property
    def euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) rad, ZYX (:func:`fc.geometry.euler_from_quat`)."""
        return euler_from_quat(self.qw, self.qx, self.qy, self.qz)


def msg_to_truth(m, origin=DEFAULT_ORIGIN) -> Truth:
    """HIL_STATE_QUATERNION -> :class:`Truth` (position back to NED about ``origin``)."""
    x, y, z = geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, origin)
    q = m.attitude_quaternion
    return Truth(int(m.time_usec), x, y, z, m.vx * 0.01, m.vy * 0.01, m.vz * 0.01,
                 q[0], q[1], q[2], q[3], m.rollspeed, m.pitchspeed, m.yawspeed)


# -- HEARTBEAT -----------------------------------------------------------------------------------
def heartbeat_msg(armed: bool = False, mav_type: int = mavlink.MAV_TYPE_QUADROTOR,
                  autopilot: int = mavlink.MAV_AUTOPILOT_PX4) -> mavlink.MAVLink_heartbeat_message:
    """The HEARTBEAT the fc sends to the simulator (PX4: autopilot 12, armed bit in base_mode)."""
    base = MODE_CUSTOM | (MODE_ARMED if armed else 0)
    return mavlink.MAVLink_heartbeat_message(
        mav_type, autopilot, base, 0,
        mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY, MAVLINK_VERSION)


def sim_heartbeat_msg() -> mavlink.MAVLink_heartbeat_message:
    """The simulator's own HEARTBEAT (a generic component, no autopilot)."""
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, MAVLINK_VERSION)
