"""Flight logger: PX4 ULog files written off the control path.

One wide topic, ``fc_step``, one record per control step while armed (and at a low rate while
disarmed), plus logged strings ('L') for events / STATUSTEXT and parameter changes ('P'). With a
``px4`` source (the daemon's FlightStack), PX4's own topics too, with PX4's names, field names and
types (PX4-Autopilot msg/*.msg) at PX4-like logging rates, so that Flight Review's and
PlotJuggler's PX4 views show the flight: :data:`PX4_TOPICS` (docs/LOGS.md, "PX4 topics").
The record layout is defined ONCE, in :data:`LOG_RECORD_SPEC`; :data:`FIELDS` are its names and
the keys of every trace dict (``mavlink_tools.logs.load_flight`` and :class:`TraceRecorder` return
the same keys, plus ``t`` = timestamp in seconds of simulated time).

Format: https://docs.px4.io/main/en/dev_log/ulog_file_format.html (version 1, little endian):
header (magic, version, start timestamp), definitions ('B' flag bits first, 'F' format, 'I' info,
'P' initial parameters), data ('A' add_logged_msg, then 'D' data, 'L' logged strings, 'P' changed
parameters, 'S' sync markers).

Hot path: :meth:`FlightLogger.log_step` does one ``struct.pack_into`` of a complete 'D' message
(3-byte header + msg_id + payload) into a preallocated bytearray: no I/O, no allocation. Full
buffers (or every ``flush_interval_s`` of wall time) are handed to a writer thread that writes
them with one unbuffered ``write`` each, so the file always ends on a message boundary except
if the process dies inside that very write (the reader tolerates that: see
``mavlink_tools.logs``). A killed daemon leaves a log readable up to the last hand-off.

Threading: call ``log_step`` / ``log_event`` / ``log_param`` / ``start_flight`` / ``stop`` from one
thread (the control loop). Only the writer thread touches the file.
"""
from __future__ import annotations

import atexit
import datetime as _dt
import math
import os
import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fc.geometry import quat_from_euler

__all__ = [
    "LogField", "LOG_RECORD_SPEC", "FIELDS", "KEYS", "TOPIC", "FlightLogger", "TraceRecorder",
    "record_values", "flight_filename", "UlogEncoder",
]

TOPIC = "fc_step"


@dataclass(frozen=True, slots=True)
class LogField:
    name: str  # ULog field name == trace dict key
    ctype: str  # ULog type: float, uint64_t, uint32_t, uint8_t
    unit: str
    doc: str  # meaning and frame
    src: str  # Python expression over: t now_us, m mode, a armed, s sample, e est, o att_obs_err,
    #           r ref, c ctrl, w wrench, g cmd, u cmd.u, wm vehicle.w_max, core


def _f(name: str, unit: str, doc: str, src: str) -> LogField:
    return LogField(name, "float", unit, doc, src)


# The one definition of the record. Order = byte order in the file (no padding, 8-byte timestamp first).
LOG_RECORD_SPEC: tuple[LogField, ...] = (
    LogField("timestamp", "uint64_t", "us", "simulated time of the sensor sample (HIL time_usec)", "t"),
    # sensor sample (HIL_SENSOR), body FRD
    _f("accel_x", "m/s^2", "specific force, body FRD x", "s.ax"),
    _f("accel_y", "m/s^2", "specific force, body FRD y", "s.ay"),
    _f("accel_z", "m/s^2", "specific force, body FRD z (about -9.8 at rest)", "s.az"),
    _f("gyro_x", "rad/s", "angular rate, body FRD x", "s.gx"),
    _f("gyro_y", "rad/s", "angular rate, body FRD y", "s.gy"),
    _f("gyro_z", "rad/s", "angular rate, body FRD z", "s.gz"),
    _f("baro_alt", "m", "barometric pressure altitude, AMSL (z up)", "s.pressure_alt_m"),
    # state estimate, NED / FRD
    _f("roll", "rad", "estimated roll (ZYX Euler, FRD)", "e.roll"),
    _f("pitch", "rad", "estimated pitch", "e.pitch"),
    _f("yaw", "rad", "estimated yaw (from north)", "e.yaw"),
    _f("p", "rad/s", "estimated body rate x (FRD)", "e.p"),
    _f("q", "rad/s", "estimated body rate y (FRD)", "e.q"),
    _f("r", "rad/s", "estimated body rate z (FRD)", "e.r"),
    _f("x", "m", "estimated position north (NED, from home)", "e.x"),
    _f("y", "m", "estimated position east (NED)", "e.y"),
    _f("z", "m", "estimated position down (NED; altitude = -z)", "e.z"),
    _f("vx", "m/s", "estimated velocity north (NED)", "e.vx"),
    _f("vy", "m/s", "estimated velocity east (NED)", "e.vy"),
    _f("vz", "m/s", "estimated velocity down (NED)", "e.vz"),
    _f("alt_obs_err", "m", "altitude super-twisting observer: baro altitude minus observed altitude", "e.alt_obs_err_m"),
    _f("att_obs_err_roll", "rad", "attitude observer: measured minus observed roll", "o[0]"),
    _f("att_obs_err_pitch", "rad", "attitude observer: measured minus observed pitch", "o[1]"),
    _f("att_obs_err_yaw", "rad", "attitude observer: measured minus observed yaw", "o[2]"),
    # references
    _f("x_d", "m", "reference position north (NED)", "r.x"),
    _f("y_d", "m", "reference position east (NED)", "r.y"),
    _f("z_d", "m", "reference position down (NED; desired altitude = -z_d)", "r.z"),
    _f("vx_d", "m/s", "reference velocity north (NED)", "r.vx"),
    _f("vy_d", "m/s", "reference velocity east (NED)", "r.vy"),
    _f("vz_d", "m/s", "reference velocity down (NED)", "r.vz"),
    _f("az_d", "m/s^2", "reference acceleration down (NED)", "r.az"),
    _f("roll_d", "rad", "desired roll (output of the position loop)", "c.roll_d"),
    _f("pitch_d", "rad", "desired pitch", "c.pitch_d"),
    _f("yaw_d", "rad", "desired yaw", "c.yaw_d"),
    # controller internals
    _f("s_z", "m/s", "altitude sliding surface S_z = de_z + lambda_z e_z (z up, eq. 10)", "c.s_z"),
    _f("s_roll", "rad/s", "roll sliding surface", "c.s_roll"),
    _f("s_pitch", "rad/s", "pitch sliding surface", "c.s_pitch"),
    _f("s_yaw", "rad/s", "yaw sliding surface", "c.s_yaw"),
    _f("m_hat", "kg", "adaptive mass estimate (eq. 20)", "c.mass_hat"),
    _f("U1", "N", "collective thrust, along -z body", "w.thrust"),
    _f("U2", "N m", "roll torque, body FRD x (the paper's l*U2)", "w.tx"),
    _f("U3", "N m", "pitch torque, body FRD y (the paper's l*U3)", "w.ty"),
    _f("U4", "N m", "yaw torque, body FRD z", "w.tz"),
    # actuators
    _f("u1", "1", "motor 1 command, normalised 0..1", "u[0]"),
    _f("u2", "1", "motor 2 command, normalised 0..1", "u[1]"),
    _f("u3", "1", "motor 3 command, normalised 0..1", "u[2]"),
    _f("u4", "1", "motor 4 command, normalised 0..1", "u[3]"),
    _f("w1", "rad/s", "motor 1 commanded rotor speed u1*w_max", "u[0]*wm"),
    _f("w2", "rad/s", "motor 2 commanded rotor speed", "u[1]*wm"),
    _f("w3", "rad/s", "motor 3 commanded rotor speed", "u[2]*wm"),
    _f("w4", "rad/s", "motor 4 commanded rotor speed", "u[3]*wm"),
    _f("gripper", "1", "gripper command (HIL channel 8): +1 release, -1 grab, 0 no change", "g.gripper"),
    LogField("flying", "uint8_t", "", "1 when armed and the controller is in charge (not idling on the ground; core.flying)", "core.flying"),
    LogField("saturated", "uint8_t", "", "1 when the mixer clipped the wrench (core.saturated)", "core.saturated"),
    LogField("mode", "uint32_t", "", "custom_mode, PX4 layout main<<16 | sub<<24", "m"),
    LogField("armed", "uint8_t", "", "1 when armed", "a"),
)

FIELDS: tuple[str, ...] = tuple(f.name for f in LOG_RECORD_SPEC)
KEYS: tuple[str, ...] = ("t",) + FIELDS  # keys of every trace dict: 't' = timestamp * 1e-6 (s)

_STRUCT_CODE = {"float": "f", "double": "d", "uint64_t": "Q", "uint32_t": "I", "uint8_t": "B",
                "int32_t": "i", "int8_t": "b", "uint16_t": "H"}
_NUMPY_TYPE = {"float": "float32", "uint64_t": "uint64", "uint32_t": "uint32", "uint8_t": "uint8"}

PAYLOAD_FMT = "<" + "".join(_STRUCT_CODE[f.ctype] for f in LOG_RECORD_SPEC)
PAYLOAD_SIZE = struct.calcsize(PAYLOAD_FMT)
MSG_ID = 0
# a whole 'D' message: header (uint16 msg_size, uint8 'D'), uint16 msg_id, payload
RECORD_FMT = "<HBH" + PAYLOAD_FMT[1:]
RECORD_SIZE = struct.calcsize(RECORD_FMT)
assert RECORD_SIZE == 3 + 2 + PAYLOAD_SIZE

_INT_CTYPES = {"uint64_t", "uint32_t", "uint8_t"}

# -------------------------------------------------------------------------------------------
# Code generation from the spec (as namedtuple does): one function that reads the core and packs.
_PRELUDE = (
    "    s = core.sample; e = core.est; r = core.ref; c = core.ctrl; w = core.wrench\n"
    "    g = core.cmd; u = g.u; o = e.att_obs_err; wm = core.vehicle.w_max\n"
)


def _build_fast() -> tuple[Any, Any]:
    args = ", ".join(f.src for f in LOG_RECORD_SPEC)
    src = (
        "def pack(buf, off, core, m, a, t):\n" + _PRELUDE
        + f"    _pack_into(buf, off, {RECORD_SIZE - 3}, 68, {MSG_ID}, {args})\n"
        "def values(core, m, a, t):\n" + _PRELUDE + f"    return ({args},)\n"
    )
    ns: dict[str, Any] = {"_pack_into": struct.Struct(RECORD_FMT).pack_into}
    exec(compile(src, "<fc.flightlog generated>", "exec"), ns)  # noqa: S102 - code from our own spec
    return ns["pack"], ns["values"]


_pack_fast, _values_fast = _build_fast()

def _safe_values(core: Any, mode: Any, armed: Any, now_us: Any) -> tuple:
    """Slow path for a record that would not pack (a value out of its field's range, or a host
    core without some view): every field that cannot be read is NaN (0 for integers)."""
    env: dict[str, Any] = {"t": now_us, "m": mode, "a": armed, "core": core}
    for k, src in (("s", "core.sample"), ("e", "core.est"), ("r", "core.ref"), ("c", "core.ctrl"),
                   ("w", "core.wrench"), ("g", "core.cmd"), ("u", "g.u"), ("o", "e.att_obs_err"),
                   ("wm", "core.vehicle.w_max")):
        try:
            env[k] = eval(src, {}, env)  # noqa: S307 - fixed expressions
        except Exception:  # noqa: BLE001
            env[k] = math.nan if k == "wm" else None
    out = []
    for f, code in zip(LOG_RECORD_SPEC, _SAFE_CODE):
        try:
            v = eval(code, {}, env)  # noqa: S307 - our own spec expressions
            if f.ctype in _INT_CTYPES:
                v = int(v)
            else:
                v = float(v)
        except Exception:  # noqa: BLE001 - any missing/odd attribute -> NaN
            v = 0 if f.ctype in _INT_CTYPES else math.nan
        out.append(v)
    return tuple(out)


_SAFE_CODE = [compile(f.src, f"<field {f.name}>", "eval") for f in LOG_RECORD_SPEC]
_record_struct = struct.Struct(RECORD_FMT)


def record_values(core: Any, mode: int, armed: bool, now_us: int) -> tuple:
    """The record as a tuple in :data:`FIELDS` order (what the logger packs)."""
    try:
        return _values_fast(core, mode, armed, now_us)
    except (AttributeError, TypeError, IndexError):
        return _safe_values(core, mode, armed, now_us)


# -------------------------------------------------------------------------------------------
# ULog encoding of the non-data messages


def _msg(msg_type: str, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"ULog message {msg_type!r} too long ({len(payload)} bytes)")
    return struct.pack("<HB", len(payload), ord(msg_type)) + payload


def _key_value(value: Any) -> tuple[str, bytes]:
    """ULog type name and encoded value of an info / parameter value."""
    if isinstance(value, bool):
        return "uint8_t", struct.pack("<B", int(value))
    if isinstance(value, int):
        if -(2**31) <= value < 2**31:
            return "int32_t", struct.pack("<i", value)
        return "int64_t", struct.pack("<q", value)
    if isinstance(value, float):
        return "float", struct.pack("<f", value)
    b = str(value).encode("utf-8")
    return f"char[{len(b)}]", b


class UlogEncoder:
    """Builds the byte strings of ULog messages for :data:`LOG_RECORD_SPEC`."""

    HEADER_MAGIC = b"\x55\x4c\x6f\x67\x01\x12\x35"
    SYNC_MAGIC = b"\x2F\x73\x13\x20\x25\x0C\xBB\x12"
    VERSION = 1

    @classmethod
    def file_start(cls, start_us: int, params: dict[str, Any], info: dict[str, Any],
                   topics: Iterable[Px4Topic] = ()) -> bytes:
        """Header and definitions: ``fc_step`` (msg_id 0), then each of ``topics`` (its msg_id)."""
        topics = list(topics)
        out = bytearray()
        out += cls.HEADER_MAGIC + bytes([cls.VERSION]) + struct.pack("<Q", int(start_us))
        # 'B' flag bits: must be the first message; no compat / incompat bits, no appended data
        out += _msg("B", bytes(8) + bytes(8) + struct.pack("<QQQ", 0, 0, 0))
        fmt = TOPIC + ":" + "".join(f"{f.ctype} {f.name};" for f in LOG_RECORD_SPEC)
        out += _msg("F", fmt.encode("ascii"))
        for tp in topics:
            out += _msg("F", tp.format().encode("ascii"))
        for k, v in info.items():
            out += cls.info(k, v)
        for k, v in params.items():
            out += cls.param(k, v)
        # data section starts with the subscriptions
        out += _msg("A", struct.pack("<BH", 0, MSG_ID) + TOPIC.encode("ascii"))
        for tp in topics:
            out += _msg("A", struct.pack("<BH", 0, tp.msg_id) + tp.name.encode("ascii"))
        return bytes(out)

    @staticmethod
    def info(key: str, value: Any) -> bytes:
        t, b = _key_value(value)
        k = f"{t} {key}".encode()
        return _msg("I", bytes([len(k)]) + k + b)

    @staticmethod
    def param(name: str, value: Any) -> bytes:
        # PX4 parameters are int32_t or float; ours are all REAL32
        if isinstance(value, bool) or (isinstance(value, int) and -(2**31) <= value < 2**31):
            t, b = "int32_t", struct.pack("<i", int(value))
        else:
            t, b = "float", struct.pack("<f", float(value))
        k = f"{t} {name}".encode()
        return _msg("P", bytes([len(k)]) + k + b)

    @staticmethod
    def logging(now_us: int, text: str, level: int = 6) -> bytes:
        """'L' logged string; level as in syslog / MAVLink severity 0..7, stored as ASCII '0'+level
        (as PX4 does; pyulog's log_level_str decodes it)."""
        lvl = ord("0") + max(0, min(7, int(level)))
        b = text.encode("utf-8", "replace")[: 0xFFFF - 9]
        return _msg("L", struct.pack("<BQ", lvl, int(now_us)) + b)

    @classmethod
    def sync(cls) -> bytes:
        return _msg("S", cls.SYNC_MAGIC)

    @staticmethod
    def data(values: Iterable[Any]) -> bytes:
        return _record_struct.pack(RECORD_SIZE - 3, 68, MSG_ID, *values)


def flight_filename(n: int, when: _dt.datetime | None = None) -> str:
    """``YYYY-mm-dd_HH-MM-SS_flightN.ulg`` (UTC wall-clock time of the start of the flight)."""
    when = when or _dt.datetime.now(_dt.UTC)
    return f"{when:%Y-%m-%d_%H-%M-%S}_flight{n}.ulg"


# -------------------------------------------------------------------------------------------
# PX4's topics (PX4-Autopilot msg/*.msg: the topic names, field names, types and order PX4 logs;
# each a subset: the fields whose quantity this fc has). Written from the ``px4`` source -- the
# daemon's FlightStack: ``core``, ``commander``, ``battery_status``, ``vehicle``, ``store`` -- at
# PX4's default logging intervals (logger/logged_topics.cpp) of simulated time.

_ULOG_CODE = {"float": "f", "double": "d", "bool": "?", "uint8_t": "B", "uint16_t": "H", "uint32_t": "I",
              "int32_t": "i", "uint64_t": "Q"}
_NAN = math.nan
_NAN3 = (_NAN, _NAN, _NAN)
# custom_mode (PX4 layout) -> vehicle_status.nav_state (NAVIGATION_STATE_*)
NAV_STATE = {(4 << 16) | (3 << 24): 4, (4 << 16) | (2 << 24): 17, (4 << 16) | (6 << 24): 18,
             (4 << 16) | (4 << 24): 3, (4 << 16) | (5 << 24): 5, 6 << 16: 14, 3 << 16: 2, 2 << 16: 1, 1 << 16: 0}


@dataclass(frozen=True, slots=True)
class Px4TopicSpec:
    name: str  # PX4's topic name
    interval_us: int  # logged at most this often (simulated time)
    fields: tuple[tuple[str, str], ...]  # (ULog type, field name), in PX4's order
    values: Any  # (source, now_us) -> the values (arrays flattened), or None: nothing new to log
    doc: str = ""


class Px4Topic:
    """A topic of one logger: its spec, msg_id, packer and schedule."""

    __slots__ = ("spec", "name", "msg_id", "interval_us", "next_us", "size", "pack_into", "values", "errors")

    def __init__(self, spec: Px4TopicSpec, msg_id: int):
        self.spec = spec
        self.name = spec.name
        self.msg_id = msg_id
        self.interval_us = spec.interval_us
        self.next_us = 0
        fmt = "<HBH"
        for t, _n in spec.fields:
            base, _, n = t.partition("[")
            fmt += (n.rstrip("]") if n else "") + _ULOG_CODE[base]
        st = struct.Struct(fmt)
        self.size = st.size
        self.pack_into = st.pack_into
        self.values = spec.values
        self.errors = 0

    def format(self) -> str:
        return self.name + ":" + "".join(f"{t} {n};" for t, n in self.spec.fields)


def _body_z(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """The body z axis (FRD) in NED for ZYX Euler angles."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw),
                              math.sin(yaw))
    return cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr


def _v_local_position(src: Any, t: int) -> tuple:
    core = src.core
    e, est = core.est, core.estimator
    lat, lon, alt = est.origin_lat_deg, est.origin_lon_deg, est.origin_alt_m
    glob = lat == lat
    return (t, t, e.pos_valid, e.alt_valid, e.pos_valid, e.alt_valid, e.x, e.y, e.z, e.vx, e.vy, e.vz, e.vz,
            -e.az_up, e.yaw, e.attitude_valid, glob, glob, lat, lon, alt)


def _v_global_position(src: Any, t: int) -> tuple | None:
    e = src.core.est
    f = src.commander.frame  # the estimator's origin (None before the first fix)
    if f is None or not e.pos_valid:
        return None
    lat, lon, alt = f.to_global(e.x, e.y, e.z)
    return (t, t, lat, lon, alt)


def _v_local_position_setpoint(src: Any, t: int) -> tuple:
    core = src.core
    if not core.flying:
        return (t,) + (_NAN,) * 14
    r, c = core.ref, core.ctrl
    f = c.wrench.thrust / src.vehicle.thrust_max
    bx, by, bz = _body_z(c.roll_d, c.pitch_d, c.yaw_d)
    return (t, r.x, r.y, r.z, r.yaw, r.yaw_rate, r.vx, r.vy, r.vz, r.ax, r.ay, r.az, -f * bx, -f * by, -f * bz)


def _v_attitude(src: Any, t: int) -> tuple:
    e = src.core.est
    return (t, t, *quat_from_euler(e.roll, e.pitch, e.yaw))


def _v_attitude_setpoint(src: Any, t: int) -> tuple:
    core = src.core
    if not core.flying:
        return (t,) + (_NAN,) * 10
    c = core.ctrl
    r, p, y = c.roll_d, c.pitch_d, c.yaw_d
    return (t, r, p, y, *quat_from_euler(r, p, y), 0.0, 0.0, -c.wrench.thrust / src.vehicle.thrust_max)


def _v_angular_velocity(src: Any, t: int) -> tuple:
    e = src.core.est
    return (t, t, e.p, e.q, e.r)


def _v_actuator_motors(src: Any, t: int) -> tuple:
    core = src.core
    u = core.cmd.u
    if not core.cmd.armed:
        return (t, t, 0) + (_NAN,) * 12
    return (t, t, 0, u[0], u[1], u[2], u[3]) + (_NAN,) * 8


def _v_vehicle_status(src: Any, t: int) -> tuple:
    c = src.commander
    nav = NAV_STATE.get(c.custom_mode, 4)
    return (t, 2 if c.armed else 1, nav, nav, 1, 1, c.system_status == 5, 2, int(src.store.get("MAV_SYS_ID")), 1)


def _v_battery_status(src: Any, t: int) -> tuple:
    b = src.battery_status
    n = max(0, min(14, int(b.cell_count)))
    cell = b.cell_voltage_v
    i = b.current_a
    return ((t, b.connected, b.voltage_v, b.voltage_v, i, i if i >= 0.0 else 0.0, b.discharged_mah, b.remaining,
             b.time_remaining_s, n, 0, 1) + (cell,) * n + (0.0,) * (14 - n) + (b.warning,))


def _v_sensor_combined(src: Any, t: int) -> tuple:
    core = src.core
    s = core.sample
    dt = int(core.dt * 1e6)
    return (t, s.gx, s.gy, s.gz, dt, 0, s.ax, s.ay, s.az, dt)


class _GpsValues:
    """vehicle_gps_position: each new fix once (core.gps, the last HIL_GPS)."""

    def __init__(self) -> None:
        self.last_us = -1

    def __call__(self, src: Any, t: int) -> tuple | None:
        g = src.core.gps
        if g is None or g.time_us == self.last_us:
            return None
        self.last_us = g.time_us
        vn, ve = g.vn, g.ve
        return (t, g.time_us, g.lat_deg, g.lon_deg, g.alt_m, int(g.fix_type), g.eph_m, g.epv_m, math.hypot(vn, ve),
                vn, ve, g.vd, math.atan2(ve, vn), True, int(g.satellites) & 0xFF)


def _v_hover_thrust(src: Any, t: int) -> tuple:
    core = src.core
    c = core.ctrl
    return (t, t, c.hover_thrust_n / src.vehicle.thrust_max, bool(c.has_mass_estimate and core.flying))


def _v_mass_estimate(src: Any, t: int) -> tuple:
    core = src.core
    c = core.ctrl
    return (t, c.mass_hat, c.hover_thrust_n, bool(c.has_mass_estimate), bool(core.flying and src.commander.control_mode.adapt))


_F, _B, _U8, _U64 = "float", "bool", "uint8_t", "uint64_t"
PX4_TOPICS: tuple[Px4TopicSpec, ...] = (
    Px4TopicSpec("vehicle_local_position", 100_000, (
        (_U64, "timestamp"), (_U64, "timestamp_sample"), (_B, "xy_valid"), (_B, "z_valid"), (_B, "v_xy_valid"),
        (_B, "v_z_valid"), (_F, "x"), (_F, "y"), (_F, "z"), (_F, "vx"), (_F, "vy"), (_F, "vz"), (_F, "z_deriv"),
        (_F, "az"), (_F, "heading"), (_B, "heading_good_for_control"), (_B, "xy_global"), (_B, "z_global"),
        ("double", "ref_lat"), ("double", "ref_lon"), (_F, "ref_alt")),
        _v_local_position, "the estimate, NED from the local origin; az from the measured vertical acceleration"),
    Px4TopicSpec("vehicle_global_position", 200_000, (
        (_U64, "timestamp"), (_U64, "timestamp_sample"), ("double", "lat"), ("double", "lon"), (_F, "alt")),
        _v_global_position, "the estimate as latitude, longitude (deg) and altitude AMSL (m): Flight Review's map"),
    Px4TopicSpec("vehicle_local_position_setpoint", 100_000, (
        (_U64, "timestamp"), (_F, "x"), (_F, "y"), (_F, "z"), (_F, "yaw"), (_F, "yawspeed"), (_F, "vx"), (_F, "vy"),
        (_F, "vz"), ("float[3]", "acceleration"), ("float[3]", "thrust")),
        _v_local_position_setpoint, "the reference generator's output; thrust = the controller's collective "
        "(normalised by the maximum) along the desired body axis, NED; NaN while not flying"),
    Px4TopicSpec("vehicle_attitude", 50_000, (
        (_U64, "timestamp"), (_U64, "timestamp_sample"), ("float[4]", "q")),
        _v_attitude, "estimated attitude, quaternion (w, x, y, z) body FRD -> NED"),
    Px4TopicSpec("vehicle_attitude_setpoint", 50_000, (
        (_U64, "timestamp"), (_F, "roll_body"), (_F, "pitch_body"), (_F, "yaw_body"), ("float[4]", "q_d"),
        ("float[3]", "thrust_body")),
        _v_attitude_setpoint, "the position loop's attitude demand and the normalised collective (-z body); NaN "
        "while not flying"),
    Px4TopicSpec("vehicle_angular_velocity", 20_000, (
        (_U64, "timestamp"), (_U64, "timestamp_sample"), ("float[3]", "xyz")),
        _v_angular_velocity, "estimated body rates, FRD"),
    Px4TopicSpec("actuator_motors", 100_000, (
        (_U64, "timestamp"), (_U64, "timestamp_sample"), ("uint16_t", "reversible_flags"), ("float[12]", "control")),
        _v_actuator_motors, "motor commands 0..1 in the airframe's motor order; NaN unused or disarmed (PX4)"),
    Px4TopicSpec("vehicle_status", 100_000, (
        (_U64, "timestamp"), (_U8, "arming_state"), (_U8, "nav_state_user_intention"), (_U8, "nav_state"),
        (_U8, "hil_state"), (_U8, "vehicle_type"), (_B, "failsafe"), (_U8, "system_type"), (_U8, "system_id"),
        (_U8, "component_id")),
        _v_vehicle_status, "arming state (1 disarmed, 2 armed), PX4 nav_state of the mode, failsafe"),
    Px4TopicSpec("battery_status", 200_000, (
        (_U64, "timestamp"), (_B, "connected"), (_F, "voltage_v"), (_F, "voltage_filtered_v"), (_F, "current_a"),
        (_F, "current_filtered_a"), (_F, "discharged_mah"), (_F, "remaining"), (_F, "time_remaining_s"),
        (_U8, "cell_count"), (_U8, "source"), (_U8, "id"), ("float[14]", "voltage_cell_v"), (_U8, "warning")),
        _v_battery_status, "the simulated battery (fc/battery.py)"),
    Px4TopicSpec("sensor_combined", 20_000, (
        (_U64, "timestamp"), ("float[3]", "gyro_rad"), ("uint32_t", "gyro_integral_dt"),
        ("int32_t", "accelerometer_timestamp_relative"), ("float[3]", "accelerometer_m_s2"),
        ("uint32_t", "accelerometer_integral_dt")),
        _v_sensor_combined, "the HIL_SENSOR sample, body FRD (every sample is in fc_step)"),
    Px4TopicSpec("vehicle_gps_position", 20_000, (
        (_U64, "timestamp"), (_U64, "timestamp_sample"), ("double", "latitude_deg"), ("double", "longitude_deg"),
        ("double", "altitude_msl_m"), (_U8, "fix_type"), (_F, "eph"), (_F, "epv"), (_F, "vel_m_s"), (_F, "vel_n_m_s"),
        (_F, "vel_e_m_s"), (_F, "vel_d_m_s"), (_F, "cog_rad"), (_B, "vel_ned_valid"), (_U8, "satellites_used")),
        None, "each HIL_GPS fix once"),
    Px4TopicSpec("hover_thrust_estimate", 100_000, (
        (_U64, "timestamp"), (_U64, "timestamp_sample"), (_F, "hover_thrust"), (_B, "valid")),
        _v_hover_thrust, "the controller's hover thrust over the maximum collective (the ASMC's m_hat g)"),
    Px4TopicSpec("mass_estimate", 100_000, (
        (_U64, "timestamp"), (_F, "mass_kg"), (_F, "hover_thrust_n"), (_B, "valid"), (_B, "adapting")),
        _v_mass_estimate, "ours (not PX4's): the adaptive mass estimate, kg, its hover thrust, N; adapting = "
        "the adaptation runs (airborne, not landing)"),
)


def px4_topics() -> list[Px4Topic]:
    """A logger's own topic objects (msg_id 1.. in PX4_TOPICS order; fc_step is 0)."""
    out = []
    for i, spec in enumerate(PX4_TOPICS, 1):
        if spec.values is None:  # stateful values (the GPS: each fix once)
            spec = Px4TopicSpec(spec.name, spec.interval_us, spec.fields, _GpsValues(), spec.doc)
        out.append(Px4Topic(spec, i))
    return out


# -------------------------------------------------------------------------------------------

_OPEN, _DATA, _BYTES, _CLOSE, _STOP = range(5)

_LOG_STEP_SRC = """
def log_step(self, core, mode, armed, now_us):
    \"\"\"Record one control step: called after every step with (core, custom_mode, armed,
    time_usec); the logger keeps every armed step and 5 Hz while disarmed, rotates the file at
    arming. Cost: one struct.pack_into into a preallocated buffer; no I/O.\"\"\"
    m = mode; a = armed; t = now_us
    if a:
        if not self._was_armed:
            self._arm_edge(t)
    elif self._was_armed:
        self._was_armed = False  # keep the first disarmed record
        self._next_disarmed_us = t + self.disarmed_period_us
    elif t >= self._next_disarmed_us:
        if not self._open:
            if self._stopped:
                return
            self.start_flight(t)
        self._next_disarmed_us = t + self.disarmed_period_us
    else:
        return
    off = self._off
    try:
{prelude}        _pack_into(self._buf, off, {size}, 68, {msg_id}, {args})
    except (AttributeError, TypeError, IndexError, _struct_error):
        # a core without some attribute (e.g. the PID baseline): slow path, NaN there
        _pack_into(self._buf, off, {size}, 68, {msg_id}, *_safe_values(core, m, a, t))
    off += {rec}
    self._off = off
    if off > self._limit:
        self._handoff()
    if t >= self._px4_next:
        self._px4_step(t)
"""


def _build_log_step() -> Any:
    prelude = "".join("    " + line + "\n" for line in _PRELUDE.splitlines())
    src = _LOG_STEP_SRC.format(prelude=prelude, size=RECORD_SIZE - 3, msg_id=MSG_ID, rec=RECORD_SIZE,
                               args=", ".join(f.src for f in LOG_RECORD_SPEC))
    ns: dict[str, Any] = {"_pack_into": _record_struct.pack_into, "_struct_error": struct.error,
                          "_safe_values": _safe_values}
    exec(compile(src, "<fc.flightlog generated log_step>", "exec"), ns)  # noqa: S102 - from our spec
    return ns["log_step"]


class FlightLogger:
    """Streaming ULog writer, one file per flight (a new file at each arming after the first).

    ``log_step`` is called after every control step; while disarmed the logger keeps only one
    record every ``1/disarmed_rate_hz`` s of simulated time (plus the first one after a disarm).
    """

    def __init__(
        self,
        log_dir: str | os.PathLike,
        params: dict[str, Any] | None = None,
        info: dict[str, Any] | None = None,
        *,
        disarmed_rate_hz: float = 5.0,
        flush_interval_s: float = 0.5,
        chunk_records: int = 2048,
        int_params: Iterable[str] = (),
        px4: Any = None,
    ) -> None:
        """``int_params``: parameters logged as int32_t (PX4's INT32 ones); ``px4``: the source of
        PX4's topics (the daemon's FlightStack: core, commander, battery_status, vehicle, store),
        None for ``fc_step`` only."""
        self.log_dir = Path(log_dir)
        self.int_params = frozenset(int_params)
        self.params = {k: self._typed(k, v) for k, v in (params or {}).items()}
        self._px4_src = px4
        self._topics = px4_topics() if px4 is not None else []
        self._px4_next = 0 if px4 is not None else 1 << 62  # simulated time the next PX4 topic is due
        self.info = dict(info or {})
        self.flush_interval_s = float(flush_interval_s)
        self.disarmed_period_us = int(1e6 / disarmed_rate_hz) if disarmed_rate_hz > 0 else 1 << 62
        self.files: list[Path] = []  # every file this logger opened, in order
        self.error: BaseException | None = None  # first writer-thread error (logging then stops)
        self._chunk_bytes = max(1, int(chunk_records)) * RECORD_SIZE
        self._buf = bytearray(self._chunk_bytes)
        self._limit_full = self._chunk_bytes - RECORD_SIZE  # hand off when off > this
        self._limit = self._limit_full  # the writer lowers it to -1 to ask for a hand-off
        self._off = 0
        # a few spare buffers up front: the loop never allocates unless the writer falls behind
        self._free: deque[bytearray] = deque(bytearray(self._chunk_bytes) for _ in range(3))
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._flight = 0
        self._open = False
        self._was_armed = False
        self._flight_armed = False  # current file already holds an armed segment
        self._next_disarmed_us = 0
        self._stopped = False
        self._thread = threading.Thread(target=self._writer, name="flightlog-writer", daemon=True)
        self._thread.start()
        atexit.register(self.stop)  # normal interpreter exit: flush what the loop still holds

    # -- control-loop side ----------------------------------------------------------------
    @property
    def path(self) -> Path | None:
        """The file being written (None before the first record)."""
        return self.files[-1] if self._open and self.files else None

    def start_flight(self, now_us: int) -> Path:
        """Close the current file (if any) and start a new one. Returns its path."""
        if self._stopped:
            raise RuntimeError("FlightLogger is stopped")
        self._handoff()
        if self._open:
            self._q.put((_CLOSE,))
        self._flight += 1
        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = self.log_dir / flight_filename(self._flight)
        k = 1
        while path.exists() or path in self.files:
            k += 1
            path = self.log_dir / flight_filename(self._flight).replace(".ulg", f"_{k}.ulg")
        info = {
            "sys_name": "asmc-fc",
            "ver_hw": "SITL",
            "ver_sw": "asmc-fc",
            "sys_os_name": "python",
            "time_ref_utc": 0,
            "flight_number": self._flight,
            "log_start_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        }
        info.update(self.info)
        head = UlogEncoder.file_start(now_us, self.params, info, self._topics)
        for tp in self._topics:  # every topic at the start of the file
            tp.next_us = 0
        if self._topics:
            self._px4_next = 0
        self.files.append(path)
        self._q.put((_OPEN, path, head))
        self._open = True
        self._flight_armed = False
        self._next_disarmed_us = 0
        return path

    # log_step(self, core, mode, armed, now_us) is generated from LOG_RECORD_SPEC below the class
    # (one function, the field reads inlined into a single pack_into call)

    def _arm_edge(self, now_us: int) -> None:
        if not self._open or self._flight_armed:
            self.start_flight(now_us)
        self._was_armed = True
        self._flight_armed = True

    def log_event(self, now_us: int, text: str, level: int = 6) -> None:
        """A logged string ('L'): events, failsafes, STATUSTEXT. level = MAV_SEVERITY (0..7)."""
        self._put_bytes(UlogEncoder.logging(now_us, text, level), now_us)

    def log_param(self, name: str, value: float, now_us: int = 0) -> None:
        """A parameter change during the flight ('P' in the data section; readers date it by the
        preceding record). Fits ``ParamStore.subscribe``: ``store.subscribe(logger.log_param)``.
        New files of later flights start with the updated values."""
        if not isinstance(name, str) or not 0 < len(name) <= 16:
            raise TypeError(f"log_param: a parameter name is a str of 1..16 characters, got {name!r}")
        value = self._typed(name, value)
        self.params[name] = value
        if self._open:
            self._put_bytes(UlogEncoder.param(name, value), now_us)

    def _typed(self, name: str, value: Any) -> Any:
        """int for the INT32 parameters (ULog int32_t, as PX4 logs them), else float."""
        v = float(value)
        return int(v) if name in self.int_params and v.is_integer() else v

    def _px4_step(self, t: int) -> None:
        """Write the PX4 topics due at simulated time ``t`` (from log_step; the buffer has room for
        them: each is smaller than an fc_step record, and the buffer is handed off when full)."""
        src = self._px4_src
        nxt = 1 << 62
        for tp in self._topics:
            due = tp.next_us
            if t >= due:
                iv = tp.interval_us
                tp.next_us = due + iv if t - due < iv else t + iv
                try:
                    vals = tp.values(src, t)
                    if vals is not None:
                        off = self._off
                        if off + tp.size > len(self._buf):
                            self._handoff()
                            off = 0
                        tp.pack_into(self._buf, off, tp.size - 3, 68, tp.msg_id, *vals)
                        self._off = off + tp.size
                except Exception:  # noqa: BLE001 - a missing view or an odd value loses that record only
                    tp.errors += 1
            if tp.next_us < nxt:
                nxt = tp.next_us
        self._px4_next = nxt
        if self._off > self._limit:
            self._handoff()

    def _put_bytes(self, b: bytes, now_us: int) -> None:
        if self._stopped:
            return
        if not self._open:
            self.start_flight(now_us)
        if len(b) > len(self._buf) - self._off:
            self._handoff()
            if len(b) > len(self._buf):
                self._q.put((_BYTES, b))
                return
        n = len(b)
        self._buf[self._off:self._off + n] = b
        self._off += n
        if self._off > self._limit_full:  # no room left for a whole record
            self._handoff()

    def flush(self) -> None:
        """Hand the current buffer to the writer now (e.g. when the loop goes idle)."""
        self._handoff()

    def _handoff(self) -> None:
        if self._off:
            self._q.put((_DATA, self._buf, self._off))
            try:
                self._buf = self._free.pop()
            except IndexError:
                self._buf = bytearray(self._chunk_bytes)
            self._off = 0
        self._limit = self._limit_full

    def stop(self, timeout: float = 5.0) -> None:
        """Flush everything, close the file, end the writer thread. Idempotent."""
        if self._stopped:
            return
        self._handoff()
        self._stopped = True
        atexit.unregister(self.stop)
        self.log_step = _ignore  # type: ignore[method-assign]
        self._q.put((_STOP,))
        self._thread.join(timeout)
        self._open = False

    close = stop

    def __enter__(self) -> FlightLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- writer thread --------------------------------------------------------------------
    def _writer(self) -> None:
        f = None
        next_flush = time.monotonic() + self.flush_interval_s
        q = self._q
        while True:
            timeout = next_flush - time.monotonic()
            try:
                item = q.get(timeout=max(0.0, timeout)) if timeout > 0 else q.get_nowait()
            except queue.Empty:
                item = None
            now = time.monotonic()
            if now >= next_flush:
                self._limit = -1  # ask the loop for its buffer at its next record
                next_flush = now + self.flush_interval_s
            if item is None:
                continue
            kind = item[0]
            try:
                if kind == _DATA:
                    _, buf, n = item
                    if f is not None:
                        # a sync marker then whole messages, in one system call, no copy
                        _write_all(f.fileno(), [_SYNC, memoryview(buf)[:n]])
                    self._free.append(buf)
                elif kind == _BYTES:
                    if f is not None:
                        f.write(item[1])
                elif kind == _OPEN:
                    if f is not None:
                        f.close()
                    f = open(item[1], "wb", buffering=0)  # noqa: SIM115 - lives across items
                    f.write(item[2])
                elif kind == _CLOSE:
                    if f is not None:
                        f.close()
                    f = None
                elif kind == _STOP:
                    if f is not None:
                        f.close()
                    return
            except Exception as exc:  # noqa: BLE001 - disk full, directory gone...: stop writing, keep flying
                if self.error is None:
                    self.error = exc
                try:
                    if f is not None:
                        f.close()
                except OSError:
                    pass
                f = None
                if kind == _DATA:
                    self._free.append(item[1])
                elif kind == _STOP:
                    return


_SYNC = UlogEncoder.sync()


def _write_all(fd: int, parts: list) -> None:
    """writev, retried on a short write (regular files practically never write short)."""
    total = sum(len(p) for p in parts)
    done = os.writev(fd, parts)
    if done < total:
        rest = b"".join(bytes(p) for p in parts)[done:]
        while rest:
            rest = rest[os.write(fd, rest):]


FlightLogger.log_step = _build_log_step()  # type: ignore[attr-defined]


def _ignore(*_a: object, **_k: object) -> None:
    return None


class TraceRecorder:
    """In-memory twin of :class:`FlightLogger` for the in-process loop: same record, same keys.

    ``rec.log_step(core, mode, armed, now_us)`` every step; ``rec.to_dict()`` gives
    ``{key: numpy array}`` for :data:`KEYS` (exactly what ``mavlink_tools.logs.load_flight``
    returns for a ULog), ``rec.events`` the ``(t_s, level, text)`` list.
    Every step is kept (armed or not) unless ``armed_only``.
    """

    def __init__(self, armed_only: bool = False) -> None:
        self.rows: list[tuple] = []
        self.events: list[tuple[float, int, str]] = []
        self.armed_only = armed_only

    def log_step(self, core: Any, mode: int, armed: bool, now_us: int) -> None:
        if armed or not self.armed_only:
            self.rows.append(record_values(core, mode, armed, now_us))

    def log_event(self, now_us: int, text: str, level: int = 6) -> None:
        self.events.append((now_us * 1e-6, level, text))

    def to_dict(self) -> dict[str, Any]:
        return rows_to_dict(self.rows)


def rows_to_dict(rows: list[tuple]) -> dict[str, Any]:
    """Tuples in FIELDS order -> {key: array}, with the file's dtypes then widened as the reader
    does (floats -> float64 after a float32 round trip, so in-process and ULog traces match)."""
    import numpy as np

    out: dict[str, Any] = {}
    cols = list(zip(*rows)) if rows else [()] * len(LOG_RECORD_SPEC)
    for f, col in zip(LOG_RECORD_SPEC, cols):
        a = np.asarray(col, dtype=_NUMPY_TYPE[f.ctype])
        out[f.name] = a.astype(np.float64) if f.ctype == "float" else a
    out["t"] = out["timestamp"].astype(np.float64) * 1e-6
    return {k: out[k] for k in KEYS}


def markdown_fields() -> str:
    """The field table of docs/LOGS.md (``python -m fc.flightlog``)."""
    rows = ["| field | type | unit | meaning |", "|---|---|---|---|"]
    for f in LOG_RECORD_SPEC:
        rows.append(f"| `{f.name}` | {f.ctype} | {f.unit} | {f.doc} |")
    return "\n".join(rows)


if __name__ == "__main__":  # pragma: no cover
    print(markdown_fields())
