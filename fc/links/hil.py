"""The HIL link (simulator <-> fc): message conversions and the two transports, as PX4 does it.

Both processes use this module: ``fc --sitl`` (the PX4 side of ``SimulatorMavlink``) and
``sim-bridge`` (the jMAVSim / Gazebo side). One place converts, so both agree on units.

Conversions (SI and NED / FRD inside, MAVLink units on the wire)::

    HIL_SENSOR (107)            <-> SensorSample   accel m/s^2 FRD, gyro rad/s, mag gauss, hPa, m, degC
    HIL_GPS (113)               <-> GpsSample      degE7, mm AMSL, cm/s, cog cdeg (65535 unknown), eph/epv cm
    HIL_ACTUATOR_CONTROLS (93)  <-> ActuatorCommand controls[0..3] motors 0..1, [8] gripper,
                                                    mode 1|128 when armed, flags bit 0 = lockstep
    HIL_STATE_QUATERNION (115)  <-  ground truth (simulator -> logs / evaluation; never for control)

Transports (all sockets non-blocking; every ``recv`` drains what is there and returns at once):

* UDP, the default: ``SimUdpServer`` binds HOST:PORT (127.0.0.1:4560); ``FcUdpLink`` sends to it
  from its own ephemeral port, HEARTBEAT first. The simulator talks to the address of the first
  HEARTBEAT it hears (the fc), the fc accepts datagrams only from the simulator's address.
* TCP, as PX4's ``simulator_mavlink start -c``: ``SimTcpServer`` listens, ``FcTcpLink`` connects
  (and retries every 0.5 s like PX4); one connection at a time, TCP_NODELAY.

MAVLink 2 is parsed with pymavlink's ``MAVLink`` object (``robust_parsing``): garbage becomes
counted ``bad`` packets, never an exception. Each UDP datagram is parsed on its own (a truncated
datagram cannot swallow the next one).
"""
from __future__ import annotations

import binascii
import errno
import math
import socket
import struct
import sys
import time
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from fc.messages import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    ActuatorCommand,
    GpsSample,
    SensorSample,
)

# -- identities and constants (SPEC "HIL link") ------------------------------------------------
SIM_SYSID = 1
SIM_COMPID = 51
FC_SYSID = 1
FC_COMPID = 1

DEFAULT_SIM_ENDPOINT = "udp:127.0.0.1:4560"

MODE_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
MODE_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128
FLAG_LOCKSTEP = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP  # 1
FIELDS_ALL = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
FIELD_GROUPS = (FIELDS_ACCEL, FIELDS_GYRO, FIELDS_MAG, FIELDS_BARO)

N_CONTROLS = 16
CH_GRIPPER = 8  # controls[8]: +1 release, -1 grab, 0 no change (SPEC)

MSG_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR  # 107
MSG_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS  # 113
MSG_HIL_ACTUATOR_CONTROLS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS  # 93
MSG_HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION  # 115
MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT

# Where a simulator without its own origin puts the local NED origin (PX4 SITL's default home).
DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)  # lat deg, lon deg, alt m AMSL
EARTH_RADIUS_M = 6378137.0  # WGS84 equatorial radius (as sim_bridge.sensors)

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
COG_UNKNOWN = 65535
EPH_UNKNOWN = 65535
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
        _clamp_int(g.lat_deg * 1e7, -900000000, 900000000),
        _clamp_int(g.lon_deg * 1e7, -1800000000, 1800000000),
        _clamp_int(g.alt_m * 1000.0, -(2**31), 2**31 - 1),
        _clamp_int(g.eph_m * 100.0, 0, 65534) if _isfinite(g.eph_m) else EPH_UNKNOWN,
        _clamp_int(g.epv_m * 100.0, 0, 65534) if _isfinite(g.epv_m) else EPH_UNKNOWN,
        _clamp_int(speed * 100.0, 0, 65534),
        _clamp_int(vn * 100.0, -32767, 32767),
        _clamp_int(ve * 100.0, -32767, 32767),
        _clamp_int(vd * 100.0, -32767, 32767),
        cog,
        _clamp_int(g.satellites, 0, 255),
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
    return bool(m.flags & FLAG_LOCKSTEP)


# -- HIL_STATE_QUATERNION (ground truth) ---------------------------------------------------------
def ned_to_geodetic(x: float, y: float, z: float, origin=DEFAULT_ORIGIN) -> tuple[float, float, float]:
    """Local NED (m) -> (lat deg, lon deg, alt m AMSL). Flat earth on the WGS84 equatorial
    radius around ``origin``: the same projection as the simulated GPS (sim_bridge.sensors), so
    ground truth and GPS agree to the millimetre over a flight."""
    lat0, lon0, alt0 = origin
    k_lat = math.degrees(1.0 / EARTH_RADIUS_M)
    k_lon = math.degrees(1.0 / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat0 + x * k_lat, lon0 + y * k_lon, alt0 - z


def geodetic_to_ned(lat: float, lon: float, alt: float, origin=DEFAULT_ORIGIN) -> tuple[float, float, float]:
    """Inverse of :func:`ned_to_geodetic`."""
    lat0, lon0, alt0 = origin
    k_lat = math.degrees(1.0 / EARTH_RADIUS_M)
    k_lon = math.degrees(1.0 / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return (lat - lat0) / k_lat, (lon - lon0) / k_lon, alt0 - alt


def truth_fields(time_us: int, truth, origin=DEFAULT_ORIGIN,
                 accel_frd: tuple[float, float, float] | None = None) -> tuple:
    """HIL_STATE_QUATERNION's field values in wire order (the quaternion as four floats) from
    ground truth (an object with x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r; NED / FRD):
    position as lat/lon degE7 and alt mm from ``origin``; velocity cm/s; acceleration mG
    (``accel_frd`` m/s^2, specific force, if given, else 0)."""
    lat, lon, alt = ned_to_geodetic(truth.x, truth.y, truth.z, origin)
    vx, vy, vz = _f(truth.vx), _f(truth.vy), _f(truth.vz)
    speed_cm = _clamp_int(math.sqrt(vx * vx + vy * vy + vz * vz) * 100.0, 0, 65535)
    if accel_frd is not None:
        k = 1000.0 / 9.80665
        ax, ay, az = (_clamp_int(a * k, -32767, 32767) for a in accel_frd)
    else:
        ax = ay = az = 0
    return (int(time_us), _f(truth.qw), _f(truth.qx), _f(truth.qy), _f(truth.qz),
            _f(truth.p), _f(truth.q), _f(truth.r),
            _clamp_int(lat * 1e7, -900000000, 900000000),
            _clamp_int(lon * 1e7, -1800000000, 1800000000),
            _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1),
            _clamp_int(vx * 100.0, -32767, 32767),
            _clamp_int(vy * 100.0, -32767, 32767),
            _clamp_int(vz * 100.0, -32767, 32767),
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
        """(roll, pitch, yaw) rad, ZYX."""
        w, x, y, z = self.qw, self.qx, self.qy, self.qz
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        s = 2.0 * (w * y - z * x)
        pitch = math.asin(-1.0 if s < -1.0 else (1.0 if s > 1.0 else s))
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        return roll, pitch, yaw


def msg_to_truth(m, origin=DEFAULT_ORIGIN) -> Truth:
    x, y, z = geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, origin)
    q = m.attitude_quaternion
    return Truth(int(m.time_usec), x, y, z, m.vx * 0.01, m.vy * 0.01, m.vz * 0.01,
                 q[0], q[1], q[2], q[3], m.rollspeed, m.pitchspeed, m.yawspeed)


# -- HEARTBEAT / helpers -------------------------------------------------------------------------
def heartbeat_msg(armed: bool = False, mav_type: int = mavlink.MAV_TYPE_QUADROTOR,
                  autopilot: int = mavlink.MAV_AUTOPILOT_PX4) -> mavlink.MAVLink_heartbeat_message:
    """The HEARTBEAT the fc sends to the simulator (PX4: autopilot 12, armed bit in base_mode)."""
    base = MODE_CUSTOM | (MODE_ARMED if armed else 0)
    return mavlink.MAVLink_heartbeat_message(
        mav_type, autopilot, base, 0,
        mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY, 3)


def sim_heartbeat_msg() -> mavlink.MAVLink_heartbeat_message:
    """The simulator's own HEARTBEAT (a generic component, no autopilot)."""
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)


# -- endpoints -----------------------------------------------------------------------------------
class Endpoint(NamedTuple):
    proto: str  # "udp" or "tcp"
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.proto}:{self.host}:{self.port}"

    def sockaddr(self) -> tuple[str, int]:
        """(IPv4 address, port), resolving a host name once."""
        try:
            infos = socket.getaddrinfo(self.host, self.port, socket.AF_INET,
                                       socket.SOCK_DGRAM if self.proto == "udp" else socket.SOCK_STREAM)
        except socket.gaierror as exc:
            raise LinkError(f"{self}: cannot resolve host {self.host!r}: {exc.strerror}") from None
        return infos[0][4][0], infos[0][4][1]


class LinkError(OSError):
    """A link that cannot be opened (busy port, unresolvable host); the message says which."""


def parse_endpoint(text: str, protos: tuple[str, ...] = ("udp", "tcp")) -> Endpoint:
    """'udp:HOST:PORT' / 'tcp:HOST:PORT' -> Endpoint. Raises ValueError with a clear message."""
    parts = str(text).strip().split(":")
    if len(parts) != 3:
        raise ValueError(f"{text!r}: expected {'|'.join(protos)}:HOST:PORT")
    proto, host, port_s = parts
    proto = proto.lower()
    if proto not in protos:
        raise ValueError(f"{text!r}: protocol must be {' or '.join(protos)}")
    if not host:
        raise ValueError(f"{text!r}: missing host")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"{text!r}: port must be a number") from None
    if not 1 <= port <= 65535:
        raise ValueError(f"{text!r}: port must be 1..65535")
    return Endpoint(proto, host, port)


# -- codec ---------------------------------------------------------------------------------------
# The two messages of every lockstep step (HIL_SENSOR sim -> fc, HIL_ACTUATOR_CONTROLS fc -> sim),
# and the ground truth (HIL_STATE_QUATERNION, 50 Hz, which the fc only counts) have a fast path: ``struct`` on pymavlink's own payload layout (its ``unpacker``, ``crc_extra``)
# and pymavlink's own CRC function (fastcrc's mcrf4xx when pymavlink has it, else the same
# CRC-16/MCRF4XX through binascii). tests/test_hil_codec.py proves it equal to pymavlink: the
# same bytes (sequence numbers included) when encoding, the same field values when decoding, and
# anything that is not exactly one valid, unsigned MAVLink 2 frame of those ids goes to pymavlink.
# HIL_GPS (10 Hz) has one too.
_SENSOR_CLS = mavlink.MAVLink_hil_sensor_message
_ACT_CLS = mavlink.MAVLink_hil_actuator_controls_message
_SENSOR_S = _SENSOR_CLS.unpacker  # "<QfffffffffffffIB", 65 bytes
_ACT_S = _ACT_CLS.unpacker  # "<QQ16fB", 81 bytes
_STATE_CLS = mavlink.MAVLink_hil_state_quaternion_message
_GPS_CLS = mavlink.MAVLink_hil_gps_message
_GPS_S = _GPS_CLS.unpacker  # "<QiiiHHHhhhHBBBH", 39 bytes (wire order; fieldnames order differs)
_STATE_S = _STATE_CLS.unpacker  # "<Q4ffffiiihhhHHhhh", 64 bytes
_HDR_S = struct.Struct("<BBBBBB")  # len, incompat, compat, seq, sysid, compid (after the magic)
_CRC_S = struct.Struct("<H")
_MAGIC2 = b"\xfd"
_BIT_REVERSE = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _crc_binascii(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's x25) with the C CRC-CCITT of binascii: the reflected CRC of some
    bytes is the bit-reversed unreflected CRC of the bit-reversed bytes (init 0xFFFF either way)."""
    r = binascii.crc_hqx(data.translate(_BIT_REVERSE), _BIT_REVERSE[crc & 0xFF] << 8 | _BIT_REVERSE[crc >> 8])
    return _BIT_REVERSE[r & 0xFF] << 8 | _BIT_REVERSE[r >> 8]


crc16 = getattr(mavlink, "mcrf4xx", None) or _crc_binascii  # (data, init) -> MAVLink CRC


class FastSensor(NamedTuple):
    """A HIL_SENSOR decoded by the fast path: pymavlink's field names and values, plus the header.
    Duck-types the parts of a pymavlink message the hosts use (fields, ``get_msgId``, ``get_src*``)."""

    time_usec: int
    xacc: float
    yacc: float
    zacc: float
    xgyro: float
    ygyro: float
    zgyro: float
    xmag: float
    ymag: float
    zmag: float
    abs_pressure: float
    diff_pressure: float
    pressure_alt: float
    temperature: float
    fields_updated: int
    id: int
    seq: int
    src_system: int
    src_component: int



class FastActuatorControls(NamedTuple):
    """A HIL_ACTUATOR_CONTROLS decoded by the fast path (see :class:`FastSensor`)."""

    time_usec: int
    controls: tuple
    mode: int
    flags: int
    seq: int
    src_system: int
    src_component: int



class FastTruth(NamedTuple):
    """A HIL_STATE_QUATERNION decoded by the fast path (see :class:`FastSensor`); the fc only
    counts it (ground truth is never an input), so it costs no pymavlink parse."""

    time_usec: int
    attitude_quaternion: tuple
    rollspeed: float
    pitchspeed: float
    yawspeed: float
    lat: int
    lon: int
    alt: int
    vx: int
    vy: int
    vz: int
    ind_airspeed: int
    true_airspeed: int
    xacc: int
    yacc: int
    zacc: int
    seq: int
    src_system: int
    src_component: int



class FastGps(NamedTuple):
    """A HIL_GPS decoded by the fast path (see :class:`FastSensor`), in pymavlink's field order."""

    time_usec: int
    fix_type: int
    lat: int
    lon: int
    alt: int
    eph: int
    epv: int
    vel: int
    vn: int
    ve: int
    vd: int
    cog: int
    satellites_visible: int
    id: int
    yaw: int
    seq: int
    src_system: int
    src_component: int



def _duck(cls, msg_id: int, name: str) -> None:
    """The parts of a pymavlink message the hosts use, for a fast-path tuple class."""
    cls.get_msgId = lambda self: msg_id
    cls.get_type = lambda self: name
    cls.get_srcSystem = lambda self: self.src_system
    cls.get_srcComponent = lambda self: self.src_component
    cls.get_seq = lambda self: self.seq


for _cls, _mid, _name in ((FastSensor, MSG_HIL_SENSOR, "HIL_SENSOR"),
                          (FastActuatorControls, MSG_HIL_ACTUATOR_CONTROLS, "HIL_ACTUATOR_CONTROLS"),
                          (FastTruth, MSG_HIL_STATE_QUATERNION, "HIL_STATE_QUATERNION"),
                          (FastGps, MSG_HIL_GPS, "HIL_GPS")):
    _duck(_cls, _mid, _name)

# A frame qualifies for the fast path when it is exactly one unsigned MAVLink 2 frame (magic 0xFD,
# incompat and compat flags 0) of that id, no longer than the message's full payload, with a valid
# CRC; the payload is then zero-padded back to its full size (MAVLink 2 trims trailing zeros), as
# pymavlink's decode does.
_SENSOR_EXTRA = bytes((_SENSOR_CLS.crc_extra,))
_ACT_EXTRA = bytes((_ACT_CLS.crc_extra,))
_STATE_EXTRA = bytes((_STATE_CLS.crc_extra,))
_GPS_EXTRA = bytes((_GPS_CLS.crc_extra,))
_ZEROS = bytes(128)
_tuple_new = tuple.__new__


def _fast_decoder(cls, msg_id: int, layout: struct.Struct, extra: bytes, fields=None):
    """``decode(data) -> cls | None`` for one message id. ``fields`` maps the unpacked wire-order
    values to ``cls``'s field order (None: the same order)."""
    full = layout.size + 12  # frame length with the full payload
    unpack = layout.unpack

    def decode(data: bytes):
        n = len(data)
        if n < 12 or n > full or data[0] != 0xFD or data[1] + 12 != n or data[2] or data[3] \
                or data[7] != msg_id or data[8] or data[9]:
            return None
        end = n - 2
        if crc16(data[1:end] + extra, 0xFFFF) != data[end] | data[end + 1] << 8:
            return None
        t = unpack(data[10:end] if n == full else data[10:end] + _ZEROS[:full - n])
        return _tuple_new(cls, (t if fields is None else fields(t)) + (data[4], data[5], data[6]))

    decode.__doc__ = f"``data`` exactly one valid {cls.__name__} frame -> its fields (as pymavlink decodes them), else None."
    return decode


fast_decode_sensor = _fast_decoder(FastSensor, MSG_HIL_SENSOR, _SENSOR_S, _SENSOR_EXTRA)
fast_decode_actuator = _fast_decoder(FastActuatorControls, MSG_HIL_ACTUATOR_CONTROLS, _ACT_S, _ACT_EXTRA,
                                     lambda t: (t[0], t[2:18], t[18], t[1]))
fast_decode_truth = _fast_decoder(FastTruth, MSG_HIL_STATE_QUATERNION, _STATE_S, _STATE_EXTRA,
                                  lambda t: (t[0], t[1:5]) + t[5:])
# HIL_GPS wire order: time_usec, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, fix_type, sats, id, yaw
fast_decode_gps = _fast_decoder(FastGps, MSG_HIL_GPS, _GPS_S, _GPS_EXTRA,
                                lambda w: (w[0], w[11]) + w[1:11] + w[12:])

_FAST_DECODERS = {MSG_HIL_SENSOR: fast_decode_sensor, MSG_HIL_ACTUATOR_CONTROLS: fast_decode_actuator,
                  MSG_HIL_STATE_QUATERNION: fast_decode_truth, MSG_HIL_GPS: fast_decode_gps}
def _id3(msg_id: int) -> bytes:
    return bytes((msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16))


_SENSOR_ID3, _ACT_ID3, _STATE_ID3, _GPS_ID3 = (_id3(i) for i in (MSG_HIL_SENSOR, MSG_HIL_ACTUATOR_CONTROLS,
                                                                 MSG_HIL_STATE_QUATERNION, MSG_HIL_GPS))
# whole_groups() of the fields_updated values a simulator sends (every combination of whole groups)
_WHOLE_GROUPS = {f: f for f in (a | b | c | d for a in (0, FIELDS_ACCEL) for b in (0, FIELDS_GYRO)
                                for c in (0, FIELDS_MAG) for d in (0, FIELDS_BARO)) if f}


def _frame(mav, id3: bytes, extra: bytes, payload: bytes) -> bytes:
    """MAVLink 2 framing as pymavlink's MAVLink_message._pack (unsigned): header with ``mav``'s
    sequence number (advanced), sysid and compid, CRC over header[1:] + payload + crc_extra."""
    seq = mav.seq
    mav.seq = (seq + 1) & 0xFF
    body = _HDR_S.pack(len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent) + id3 + payload
    return _MAGIC2 + body + _CRC_S.pack(crc16(body + extra, 0xFFFF))


class Codec:
    """pymavlink's MAVLink object as a pure encoder / decoder (no file): ``pack`` keeps the
    sequence number, ``feed`` returns the messages in some bytes (bad data counted, not raised).

    ``fast``: message ids (HIL_SENSOR and / or HIL_ACTUATOR_CONTROLS) that ``feed`` decodes with
    the fast path when the bytes are exactly one valid frame of that id (a :class:`FastSensor` /
    :class:`FastActuatorControls` then, with pymavlink's field values). ``encode_sensor`` and
    ``encode_controls`` are ``pack(sensor_to_msg(s))`` / ``pack(cmd_to_msg(cmd, lockstep))``
    without building the message object: the same bytes, the same sequence numbers."""

    def __init__(self, sysid: int, compid: int, fast: tuple = ()):
        self.sysid = sysid
        self.compid = compid
        self.mav = self._new()
        self.bad = 0
        self.fast_rx = 0  # messages decoded by the fast path
        decs = [_FAST_DECODERS[i] for i in fast]
        self._fast = decs[0] if len(decs) == 1 else (self._fast_any(decs) if decs else None)

    @staticmethod
    def _fast_any(decs):
        def dec(data):
            for d in decs:
                m = d(data)
                if m is not None:
                    return m
            return None
        return dec

    def _new(self) -> mavlink.MAVLink:
        m = mavlink.MAVLink(None, self.sysid, self.compid)
        m.robust_parsing = True
        return m

    def pack(self, msg) -> bytes:
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return buf

    # -- fast encoders (byte-identical to pack(); pymavlink does it when signing) ----------------
    # The payload with its trailing zero bytes trimmed (at least one kept), framed by _frame.
    def encode_sensor(self, s: SensorSample) -> bytes:
        """``pack(sensor_to_msg(s))``, byte for byte."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.pack(sensor_to_msg(s))
        fu = s.fields_updated
        if fu:
            fu = _WHOLE_GROUPS.get(fu) or whole_groups(fu)
        else:
            fu = FIELDS_ALL
        payload = _SENSOR_S.pack(int(s.time_us), s.ax, s.ay, s.az, s.gx, s.gy, s.gz, s.mx, s.my, s.mz,
                                 s.abs_pressure_hpa, 0.0, s.pressure_alt_m, s.temperature_c, fu, 0)
        payload = payload.rstrip(b"\0") or b"\0"  # the id byte is 0: always something to trim
        return _frame(mav, _SENSOR_ID3, _SENSOR_EXTRA, payload)

    def encode_controls(self, cmd: ActuatorCommand, lockstep: bool = True) -> bytes:
        """``pack(cmd_to_msg(cmd, lockstep))``, byte for byte (the last byte, ``mode``, is never 0:
        nothing to trim)."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.pack(cmd_to_msg(cmd, lockstep))
        if cmd.armed:
            u = cmd.u
            a, b, c, d, g = u[0], u[1], u[2], u[3], cmd.gripper
            payload = _ACT_S.pack(
                int(cmd.time_us), FLAG_LOCKSTEP if lockstep else 0,
                a if 0.0 < a < 1.0 else (1.0 if 1.0 <= a <= _FMAX else 0.0),
                b if 0.0 < b < 1.0 else (1.0 if 1.0 <= b <= _FMAX else 0.0),
                c if 0.0 < c < 1.0 else (1.0 if 1.0 <= c <= _FMAX else 0.0),
                d if 0.0 < d < 1.0 else (1.0 if 1.0 <= d <= _FMAX else 0.0),
                0.0, 0.0, 0.0, 0.0,
                g if -1.0 < g < 1.0 else (1.0 if 1.0 <= g <= _FMAX else (-1.0 if -_FMAX <= g <= -1.0 else 0.0)),
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, MODE_CUSTOM | MODE_ARMED)
        else:
            payload = _ACT_S.pack(int(cmd.time_us), FLAG_LOCKSTEP if lockstep else 0, *_ZERO16, MODE_CUSTOM)
        return _frame(mav, _ACT_ID3, _ACT_EXTRA, payload)

    def encode_truth(self, time_us: int, truth, origin=DEFAULT_ORIGIN,
                     accel_frd: tuple[float, float, float] | None = None) -> bytes:
        """``pack(truth_to_msg(time_us, truth, origin, accel_frd))``, byte for byte."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.pack(truth_to_msg(time_us, truth, origin, accel_frd))
        payload = _STATE_S.pack(*truth_fields(time_us, truth, origin, accel_frd)).rstrip(b"\0") or b"\0"
        return _frame(mav, _STATE_ID3, _STATE_EXTRA, payload)

    def encode_gps(self, g: GpsSample) -> bytes:
        """``pack(gps_to_msg(g))``, byte for byte."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.pack(gps_to_msg(g))
        f = gps_fields(g)
        payload = _GPS_S.pack(f[0], f[2], f[3], f[4], f[5], f[6], f[7], f[8], f[9], f[10], f[11], f[1],
                              f[12], f[13], f[14]).rstrip(b"\0") or b"\0"
        return _frame(mav, _GPS_ID3, _GPS_EXTRA, payload)

    def feed(self, data: bytes, datagram: bool = False) -> list:
        """Parse bytes; ``datagram`` drops a trailing partial packet (one UDP datagram each)."""
        fast = self._fast
        if fast is not None:
            mav = self.mav
            if len(mav.buf) == mav.buf_index:  # nothing pending in pymavlink's parser
                m = fast(data)
                if m is not None:
                    self.fast_rx += 1
                    return [m]
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:  # pragma: no cover - robust_parsing should not raise; never die on input
            self.bad += 1
            self._reset()
            return []
        if datagram and self.mav.buf_len() > 0:
            self.bad += 1
            self._reset()  # reset the parser state; keep the sequence number
        if not msgs:
            return []
        out = []
        for m in msgs:
            if m.get_msgId() < 0:  # MAVLink_bad_data
                self.bad += 1
            else:
                out.append(m)
        return out

    def _reset(self) -> None:
        seq = self.mav.seq
        self.mav = self._new()
        self.mav.seq = seq


# -- transports ----------------------------------------------------------------------------------
RCVBUF = 1 << 20


class HilLink:
    """Common part of the four transports: one socket, a codec, counters."""

    side = "?"
    FAST_RX: tuple = ()  # message ids the codec decodes with the fast path (what the peer sends per step)
    blocking_wait = False  # (SimUdpServer: recv1(0) waits)

    def __init__(self, endpoint: Endpoint, sysid: int, compid: int):
        self.endpoint = endpoint
        self.codec = Codec(sysid, compid, self.FAST_RX)
        self.sock: socket.socket | None = None
        self.peer: tuple | None = None  # who we are talking to (address)
        self.peer_sysid: int | None = None
        self.rx_packets = 0
        self.rx_foreign = 0  # datagrams / connections from someone else, ignored
        self.tx_packets = 0
        self.tx_errors = 0
        self.last_rx_wall = 0.0  # time.monotonic() of the last packet from the peer
        self.generation = 0  # +1 each time a (new) peer is adopted / connected
        self.events: list[str] = []  # human-readable link events for the host to print

    # the host selects on this; it may change (TCP reconnect)
    def fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else -1

    @property
    def connected(self) -> bool:
        return self.sock is not None and self.peer is not None

    @property
    def bad(self) -> int:
        return self.codec.bad

    def pack(self, msg) -> bytes:
        return self.codec.pack(msg)

    def encode_sensor(self, sample: SensorSample) -> bytes:
        """``pack(sensor_to_msg(sample))`` without the message object (same bytes)."""
        return self.codec.encode_sensor(sample)

    def encode_controls(self, cmd: ActuatorCommand, lockstep: bool = True) -> bytes:
        """``pack(cmd_to_msg(cmd, lockstep))`` without the message object (same bytes)."""
        return self.codec.encode_controls(cmd, lockstep)

    def send(self, msg) -> bool:
        return self.send_bytes(self.codec.pack(msg))

    def send_bytes(self, buf: bytes) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError

    def recv(self, limit: int = 0) -> list:
        """Drain the socket: list of (perf_counter_ns at receipt, message). ``limit`` > 0 reads at
        most that many datagrams (TCP: chunks), for a host that polls first and knows one is there."""
        raise NotImplementedError  # pragma: no cover

    def recv1(self, flags: int = 0):  # noqa: ARG002 - the UDP links' hot path takes recvfrom flags
        """The lockstep hot path: at most one datagram (TCP: one chunk), as ``recv(1)``."""
        return self.recv(1)

    def service(self) -> None:
        """Periodic housekeeping (TCP connect / accept). Cheap; call every loop iteration."""

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
        self.sock = None

    def _event(self, text: str) -> None:
        self.events.append(text)

    def pop_events(self) -> list[str]:
        ev, self.events = self.events, []
        return ev


_perf_ns = time.perf_counter_ns
_monotonic = time.monotonic


_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)  # a non-blocking call on a blocking socket
WAIT_S = 0.1  # SimUdpServer.recv1(0): the longest blocking wait (a signal is seen within it)


class _UdpMixin:
    def recv(self, limit: int = 0) -> list:
        out = []
        sock = self.sock
        if sock is None:
            return out
        n = 0
        while True:
            if limit and n >= limit:
                break
            n += 1
            try:
                data, addr = sock.recvfrom(65535, _DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP from an earlier send; harmless on UDP
                continue
            except OSError:
                break
            t = _perf_ns()
            if addr != self.peer and not self._accept(addr, data):
                self.rx_foreign += 1
                continue
            codec = self.codec  # (after _accept: a new peer gets a new codec)
            fast = codec._fast
            if fast is not None and len(codec.mav.buf) == codec.mav.buf_index and (m := fast(data)) is not None:
                codec.fast_rx += 1  # the per-step message: Codec.feed's fast path, one call less
                self.last_rx_wall = _monotonic()
                self.rx_packets += 1
                out.append((t, m))
                continue
            msgs = codec.feed(data, True)
            if msgs:
                self.last_rx_wall = _monotonic()
                self.rx_packets += len(msgs)
                for m in msgs:
                    out.append((t, m))
        return out

    def recv1(self, flags: int = _DONTWAIT):
        """The lockstep hot path: at most one datagram, the same outcome as ``recv(1)`` (a
        sequence of (perf_counter_ns at receipt, message); empty when nothing was waiting), with
        the per-step message of the peer written out: one ``recvfrom``, the address check and the
        fast decoder. Datagrams are parsed one by one (``feed(data, True)`` resets a partial
        frame), so pymavlink's parser never holds bytes here and the fast path needs no check.
        ``flags`` 0 on a link with ``blocking_wait``: wait for the datagram (up to WAIT_S)."""
        try:
            data, addr = self.sock.recvfrom(65535, flags)
        except (OSError, AttributeError):  # nothing waiting, an ICMP error, no socket (as recv(1))
            return ()
        t = _perf_ns()
        if addr == self.peer:
            codec = self.codec
            fast = codec._fast
            if fast is not None:
                m = fast(data)
                if m is not None:
                    codec.fast_rx += 1
                    self.last_rx_wall = _monotonic()
                    self.rx_packets += 1
                    return ((t, m),)
        elif not self._accept(addr, data):
            self.rx_foreign += 1
            return ()
        msgs = self.codec.feed(data, True)
        if not msgs:
            return ()
        self.last_rx_wall = _monotonic()
        self.rx_packets += len(msgs)
        return [(t, m) for m in msgs]

    def _accept(self, addr, data) -> bool:  # noqa: ARG002
        """A datagram from an address that is not the peer's: True to take it (and that sender)."""
        return False


class FcUdpLink(_UdpMixin, HilLink):
    """fc side of the UDP link: an ephemeral socket that sends to the simulator's HOST:PORT and
    accepts datagrams only from that address."""

    side = "fc"
    FAST_RX = (MSG_HIL_SENSOR, MSG_HIL_STATE_QUATERNION, MSG_HIL_GPS)

    def __init__(self, endpoint: Endpoint, sysid: int = FC_SYSID, compid: int = FC_COMPID):
        super().__init__(endpoint, sysid, compid)
        self.addr = endpoint.sockaddr()
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
            s.bind(("127.0.0.1" if self.addr[0].startswith("127.") else "0.0.0.0", 0))
        except OSError as exc:
            s.close()
            raise LinkError(f"cannot open a UDP socket for {endpoint}: {exc.strerror}") from None
        s.setblocking(False)
        self.sock = s
        self.peer = self.addr  # UDP: the simulator's address is known from the start

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1] if self.sock else 0

    def send_bytes(self, buf: bytes) -> bool:
        try:
            self.sock.sendto(buf, self.addr)
            self.tx_packets += 1
            return True
        except (BlockingIOError, InterruptedError, ConnectionRefusedError, OSError):
            self.tx_errors += 1
            return False



class SimUdpServer(_UdpMixin, HilLink):
    """Simulator side of the UDP link: binds HOST:PORT (no SO_REUSEADDR: a busy port is an
    error) and talks to the address of the first HEARTBEAT it hears. A different sender is
    ignored while the current fc is alive; after ``peer_timeout_s`` of silence a new fc's
    HEARTBEAT takes over (an fc restarted on another port)."""

    side = "sim"
    FAST_RX = (MSG_HIL_ACTUATOR_CONTROLS,)

    def __init__(self, endpoint: Endpoint, sysid: int = SIM_SYSID, compid: int = SIM_COMPID,
                 peer_timeout_s: float = 3.0):
        super().__init__(endpoint, sysid, compid)
        addr = endpoint.sockaddr()
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
            s.bind(addr)
        except OSError as exc:
            s.close()
            why = "address already in use" if exc.errno == errno.EADDRINUSE else exc.strerror
            raise LinkError(f"cannot listen on {endpoint}: {why}") from None
        # A blocking socket with a receive timeout: the lockstep wait for the reply is then one
        # recvfrom (recv1(0)) instead of a poll and a recvfrom; every other call passes
        # MSG_DONTWAIT. Without MSG_DONTWAIT / SO_RCVTIMEO: non-blocking, the host polls first.
        s.setblocking(False)
        if _DONTWAIT:
            try:
                us = int(WAIT_S * 1e6)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", us // 1_000_000, us % 1_000_000))
                s.setblocking(True)
                self.blocking_wait = True
            except (OSError, struct.error):
                s.setblocking(False)
        self.sock = s
        self.peer_timeout_s = peer_timeout_s

    def _accept(self, addr, data) -> bool:
        if addr == self.peer:
            return True
        # a HEARTBEAT from a new address: adopt it if we have no (live) peer
        alive = self.peer is not None and time.monotonic() - self.last_rx_wall < self.peer_timeout_s
        if alive:
            return False
        msgs = Codec(0, 0).feed(data, datagram=True)
        for m in msgs:
            if m.get_msgId() == MSG_HEARTBEAT:
                old = self.peer
                self.peer = addr
                self.peer_sysid = m.get_srcSystem()
                self.codec = Codec(self.codec.sysid, self.codec.compid, self.FAST_RX)
                self.generation += 1
                self._event(f"fc {'re' if old else ''}connected from udp:{addr[0]}:{addr[1]} "
                            f"(sysid {self.peer_sysid} compid {m.get_srcComponent()})")
                return True
        return False

    def send_bytes(self, buf: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self.sock.sendto(buf, _DONTWAIT, self.peer)
            self.tx_packets += 1
            return True
        except (BlockingIOError, InterruptedError, ConnectionRefusedError, OSError):
            self.tx_errors += 1
            return False



class _TcpStream(HilLink):
    """A connected TCP stream: non-blocking sends with a small backlog buffer."""

    MAX_BACKLOG = 1 << 20

    def __init__(self, endpoint: Endpoint, sysid: int, compid: int):
        super().__init__(endpoint, sysid, compid)
        self.conn: socket.socket | None = None
        self._out = bytearray()

    def fileno(self) -> int:
        return self.conn.fileno() if self.conn is not None else -1

    @property
    def connected(self) -> bool:
        return self.conn is not None

    def _set_conn(self, c: socket.socket, peer) -> None:
        c.setblocking(False)
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn = c
        self.peer = peer
        self._out = bytearray()
        self.codec = Codec(self.codec.sysid, self.codec.compid, self.FAST_RX)
        self.last_rx_wall = time.monotonic()
        self.generation += 1

    def _drop(self, why: str) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
            self._event(f"TCP connection {self.peer[0]}:{self.peer[1]} closed ({why})" if self.peer
                        else f"TCP connection closed ({why})")
        self.conn = None
        self.peer = None

    def send_bytes(self, buf: bytes) -> bool:
        c = self.conn
        if c is None:
            return False
        if self._out:
            self._out += buf
            self._flush()
            return True
        try:
            n = c.send(buf)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self.tx_errors += 1
            self._drop(exc.strerror or "send failed")
            return False
        self.tx_packets += 1
        if n < len(buf):
            self._out += buf[n:]
            if len(self._out) > self.MAX_BACKLOG:
                self._drop("peer not reading")
        return True

    def _flush(self) -> None:
        c = self.conn
        if c is None or not self._out:
            return
        try:
            n = c.send(self._out)
            del self._out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            self._drop(exc.strerror or "send failed")

    def recv(self, limit: int = 0) -> list:
        out = []
        c = self.conn
        if c is None:
            return out
        if self._out:
            self._flush()
        pc = time.perf_counter_ns
        n = 0
        while self.conn is not None:
            if limit and n >= limit:
                break
            n += 1
            try:
                data = c.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._drop(exc.strerror or "recv failed")
                break
            if not data:
                self._drop("closed by peer")
                break
            t = pc()
            msgs = self.codec.feed(data)
            if msgs:
                self.last_rx_wall = time.monotonic()
                self.rx_packets += len(msgs)
                for m in msgs:
                    out.append((t, m))
        return out

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
        self.conn = None
        super().close()


class FcTcpLink(_TcpStream):
    """fc side of the TCP link: connects to the simulator, retrying every ``retry_s`` (PX4 does
    the same) until it answers, and again after the connection drops."""

    side = "fc"
    FAST_RX = (MSG_HIL_SENSOR, MSG_HIL_STATE_QUATERNION, MSG_HIL_GPS)

    def __init__(self, endpoint: Endpoint, sysid: int = FC_SYSID, compid: int = FC_COMPID,
                 retry_s: float = 0.5):
        super().__init__(endpoint, sysid, compid)
        self.addr = endpoint.sockaddr()
        self.retry_s = retry_s
        self._pending: socket.socket | None = None
        self._next_try = 0.0
        self.service()

    def fileno(self) -> int:
        if self.conn is not None:
            return self.conn.fileno()
        return -1

    def service(self) -> None:
        if self.conn is not None:
            return
        now = time.monotonic()
        p = self._pending
        if p is not None:
            err = p.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err == 0:
                try:
                    peer = p.getpeername()
                except OSError:  # still connecting
                    if now < self._next_try + 2.0:
                        return
                    peer = None
                if peer is not None:
                    self._pending = None
                    self._set_conn(p, peer)
                    self._event(f"connected to simulator at {self.endpoint}")
                    return
            p.close()
            self._pending = None
            self._next_try = now + self.retry_s
            return
        if now < self._next_try:
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        rc = s.connect_ex(self.addr)
        if rc in (0, errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY):
            self._pending = s
            self._next_try = now
            if rc == 0:
                self.service()
        else:
            s.close()
            self._next_try = now + self.retry_s

    def close(self) -> None:
        if self._pending is not None:
            self._pending.close()
            self._pending = None
        super().close()


class SimTcpServer(_TcpStream):
    """Simulator side of the TCP link: listens on HOST:PORT and serves one fc at a time (a second
    connection is refused while one is open)."""

    side = "sim"
    FAST_RX = (MSG_HIL_ACTUATOR_CONTROLS,)

    def __init__(self, endpoint: Endpoint, sysid: int = SIM_SYSID, compid: int = SIM_COMPID):
        super().__init__(endpoint, sysid, compid)
        addr = endpoint.sockaddr()
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT only; a listener still conflicts
            s.bind(addr)
            s.listen(2)
        except OSError as exc:
            s.close()
            why = "address already in use" if exc.errno == errno.EADDRINUSE else exc.strerror
            raise LinkError(f"cannot listen on {endpoint}: {why}") from None
        s.setblocking(False)
        self.sock = s  # the listener

    def listen_fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else -1

    def service(self) -> None:
        if self.sock is None:
            return
        while True:
            try:
                c, addr = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if self.conn is not None:
                self.rx_foreign += 1
                c.close()
                continue
            self._set_conn(c, addr)
            self._event(f"fc connected from tcp:{addr[0]}:{addr[1]}")


def open_fc_link(endpoint: Endpoint) -> HilLink:
    return FcUdpLink(endpoint) if endpoint.proto == "udp" else FcTcpLink(endpoint)


def open_sim_link(endpoint: Endpoint, sysid: int = SIM_SYSID, compid: int = SIM_COMPID) -> HilLink:
    if endpoint.proto == "udp":
        return SimUdpServer(endpoint, sysid, compid)
    return SimTcpServer(endpoint, sysid, compid)


# -- clean stop on SIGINT / SIGTERM (both processes) ---------------------------------------------
class StopFlag:
    """SIGINT / SIGTERM set ``.set`` and wake a select() through a socketpair (signal.set_wakeup_fd),
    so an event loop blocked in select returns at once instead of after its timeout."""

    def __init__(self) -> None:
        import signal

        self.set = False
        self.signum = 0
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self._w.setblocking(False)
        self._old = {}
        self._old_wakeup = signal.set_wakeup_fd(self._w.fileno())
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:  # noqa: ARG002
        self.set = True
        self.signum = signum

    def fileno(self) -> int:
        return self._r.fileno()

    def drain(self) -> None:
        try:
            while self._r.recv(256):
                pass
        except (BlockingIOError, InterruptedError, OSError):
            pass

    def close(self) -> None:
        """Stop waking through the socketpair. The handlers stay installed (a second Ctrl-C during
        shutdown must not become a KeyboardInterrupt traceback)."""
        import signal

        try:
            signal.set_wakeup_fd(self._old_wakeup)
        except (ValueError, OSError):
            pass
        self._r.close()
        self._w.close()
