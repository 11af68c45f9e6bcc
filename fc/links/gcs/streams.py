"""Telemetry: one builder per streamed message (vehicle state -> MAVLink), and their default rates.

Each builder takes the link (for its encoder) and returns a packed-ready pymavlink message, or None
when there is nothing to say (no home yet, no GPS origin). They read only typed state: the
commander's :class:`~fc.commander.VehicleStatus`, the core's StateEstimate, GpsSample,
ControllerStatus and EstimatorStatus. Values outside a field's range or not finite are clamped or
sent as MAVLink's 'unknown' (never an exception: a stream must not stop on one odd value).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as ML

from fc.geometry import quat_from_euler
from fc.modes import MAIN_ALTCTL, MAIN_AUTO, MAIN_OFFBOARD, MAIN_POSCTL

if TYPE_CHECKING:  # pragma: no cover
    from .server import GcsServer

INT16_MAX = 32767
UINT16_UNKNOWN = 65535  # eph, epv, vel, cog, voltage: 'unknown'

# streamed messages and their default rates (Hz, simulated time); 0 = only on request
DEFAULT_RATES_HZ = {
    ML.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ML.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    ML.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    ML.MAVLINK_MSG_ID_ATTITUDE: 30.0,
    ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
    ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    ML.MAVLINK_MSG_ID_MISSION_CURRENT: 2.0,
    ML.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    ML.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    ML.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 10.0,  # MASS_EST
    ML.MAVLINK_MSG_ID_HOME_POSITION: 0.5,  # and at once on change and on request (PX4 streams it too)
    ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
    ML.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,  # PX4's default on a GCS link too
}

CAPABILITIES = (ML.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | ML.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | ML.MAV_PROTOCOL_CAPABILITY_MISSION_INT | ML.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | ML.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | ML.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | ML.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | ML.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY | ML.MAV_PROTOCOL_CAPABILITY_FTP)
# flight_sw_version (PX4 encoding major<<24 | minor<<16 | patch<<8 | type): the PX4 interface this
# autopilot implements, 1.15.0 release -- QGroundControl warns below 1.4.1 ("unsupported
# version") and MAVSDK / QGC decide PX4 behaviours on it; our own version (0.1.0) is in
# flight_custom_version, where QGC and MAVSDK read the vendor version (bytes 2, 1, 0)
PX4_INTERFACE_VERSION = (1, 15, 0)
FLIGHT_SW_VERSION = ((PX4_INTERFACE_VERSION[0] << 24) | (PX4_INTERFACE_VERSION[1] << 16)
                     | (PX4_INTERFACE_VERSION[2] << 8) | ML.FIRMWARE_VERSION_TYPE_OFFICIAL)
OWN_VERSION = (0, 1, 0)
FLIGHT_CUSTOM_VERSION = [OWN_VERSION[2], OWN_VERSION[1], OWN_VERSION[0], 0, 0, 0, 0, 0]
VENDOR_UID_TAG = 0x41534D43  # 'ASMC', the high bytes of AUTOPILOT_VERSION.uid (low byte: sysid)

SENSOR_BITS = {"gyro": ML.MAV_SYS_STATUS_SENSOR_3D_GYRO, "accel": ML.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
               "mag": ML.MAV_SYS_STATUS_SENSOR_3D_MAG, "baro": ML.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
               "gps": ML.MAV_SYS_STATUS_SENSOR_GPS}
CONTROL_BITS = (ML.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | ML.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | ML.MAV_SYS_STATUS_SENSOR_YAW_POSITION | ML.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                | ML.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | ML.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
AHRS_BIT = ML.MAV_SYS_STATUS_AHRS
GEOFENCE_BIT = ML.MAV_SYS_STATUS_GEOFENCE
PREARM_BIT = ML.MAV_SYS_STATUS_PREARM_CHECK
BATTERY_BIT = ML.MAV_SYS_STATUS_SENSOR_BATTERY
BAT_CELLS = 10  # BATTERY_STATUS.voltages (cells 11..14 in voltages_ext)
INT16_UNKNOWN = 32767  # BATTERY_STATUS.temperature: unknown


def i32(v: float) -> int:
    """Round and clamp to INT32 (0 for a non-finite value)."""
    if not math.isfinite(v):
        return 0
    return max(-(2 ** 31), min(2 ** 31 - 1, int(round(v))))


def i16(v: float) -> int:
    if not math.isfinite(v):
        return 0
    return max(-32768, min(INT16_MAX, int(round(v))))


def u16(v: float, unknown: int = UINT16_UNKNOWN) -> int:
    """Round and clamp to [0, 65534]; ``unknown`` (65535) for a non-finite value."""
    if not math.isfinite(v):
        return unknown
    return max(0, min(UINT16_UNKNOWN - 1, int(round(v))))


def cdeg(rad: float) -> int:
    """Heading in centidegrees 0..35999 (0 for a non-finite angle)."""
    if not math.isfinite(rad):
        return 0
    return int(round(math.degrees(rad) % 360.0 * 100)) % 36000


def cog_cdeg(vn: float, ve: float) -> int:
    """Course over ground, cdeg, or 65535 (unknown) below 0.2 m/s or for a non-finite velocity."""
    if not (math.isfinite(vn) and math.isfinite(ve)) or math.hypot(vn, ve) <= 0.2:
        return UINT16_UNKNOWN
    return int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)) % 36000


class Streams:
    """The builders, bound to a server (its clock, commander and core)."""

    def __init__(self, server: GcsServer):
        self.s = server
        self.builders = {
            ML.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            ML.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            ML.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            ML.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position,
            ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position,
            ML.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
            ML.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            ML.MAVLINK_MSG_ID_ALTITUDE: self.altitude,
            ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            ML.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: self.mass_est,
            ML.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            ML.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
        }
        self._drop_base = (0, 0)  # (packets, errors) at the last SYS_STATUS: drop_rate of the interval
        self._drop_rate = 0

    # -- helpers -------------------------------------------------------------------------------
    def _tb_ms(self) -> int:
        return (self.s.now_us // 1000) & 0xFFFFFFFF

    def _rel_alt(self, e, vs) -> float:
        return (vs.home.z - e.z) if vs.home is not None else -e.z

    # -- builders ------------------------------------------------------------------------------
    def heartbeat(self, link):
        vs = self.s.commander.vehicle_status()
        base = ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if vs.armed:
            base |= ML.MAV_MODE_FLAG_SAFETY_ARMED
        # PX4 also advertises what kind of mode it is in: auto / guided / stabilized, and manual input
        # in the stick modes (checked against PX4's get_mavlink_mode_state, mavlink_messages.cpp:
        # MANUAL_INPUT_ENABLED in ALTCTL and POSCTL)
        base |= ML.MAV_MODE_FLAG_STABILIZE_ENABLED
        main = vs.main_mode
        if main == MAIN_AUTO:
            base |= ML.MAV_MODE_FLAG_AUTO_ENABLED | ML.MAV_MODE_FLAG_GUIDED_ENABLED
        elif main == MAIN_OFFBOARD:
            base |= ML.MAV_MODE_FLAG_GUIDED_ENABLED
        elif main == MAIN_POSCTL or main == MAIN_ALTCTL:
            base |= ML.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        return link.enc.heartbeat_encode(ML.MAV_TYPE_QUADROTOR, ML.MAV_AUTOPILOT_PX4, base,
                                         vs.custom_mode, vs.system_status, 3)

    def sys_status(self, link):
        s = self.s
        c = s.commander
        vs = c.vehicle_status()
        e = s.core.est
        present = enabled = healthy = 0
        for name, ok in c.sensor_health().items():
            bit = SENSOR_BITS[name]
            present |= bit
            enabled |= bit
            if ok:
                healthy |= bit
        present |= CONTROL_BITS | AHRS_BIT | PREARM_BIT
        enabled |= AHRS_BIT | PREARM_BIT | (CONTROL_BITS if vs.armed else 0)
        healthy |= CONTROL_BITS | GEOFENCE_BIT
        if e.attitude_valid:
            healthy |= AHRS_BIT
        if c.preflight_check()[0]:
            healthy |= PREARM_BIT
        # drop_rate_comm: errors among everything received since the previous SYS_STATUS (c%)
        ok, bad = s.stats["rx_packets"], s.stats["rx_errors"]
        bad += s.extra_comm_errors()  # the host's other links count too ("dropped packets on all links")
        d_ok, d_bad = ok - self._drop_base[0], bad - self._drop_base[1]
        if d_ok + d_bad > 0:
            self._drop_rate = min(10000, int(10000 * d_bad / (d_ok + d_bad)))
            self._drop_base = (ok, bad)
        err = s.errors
        sig = sum(err[k] for k in ("unsigned", "bad_signature", "replay"))  # errors_count1: signing rejects
        flood = err["flood"] + err["oversize"]  # errors_count3: flood and oversize drops
        es = s.core.estimator_status()
        sensor = es.rejected + es.gps_rejected  # errors_count4: sensor samples rejected
        # errors_count2: commands / setpoints / params refused for their values
        # load 0; the battery as PX4 reports it (voltage mV, current cA or -1, remaining % or -1);
        # healthy below the critical level (PX4's battery check fails from CRITICAL up)
        b = s.host.battery
        mv, ca, pct = UINT16_UNKNOWN, -1, -1
        if b is not None and b.connected:
            present |= BATTERY_BIT
            enabled |= BATTERY_BIT
            if b.warning < 2:
                healthy |= BATTERY_BIT
            mv = u16(b.voltage_v * 1000.0)
            ca = i16(b.current_a * 100.0) if b.current_a >= 0.0 else -1
            pct = max(0, min(100, int(round(b.remaining * 100.0)))) if b.remaining == b.remaining else -1
        return link.enc.sys_status_encode(present, enabled, healthy, 0, mv, ca, pct, self._drop_rate,
                                          u16(bad), u16(sig), u16(vs.refused), u16(flood), u16(sensor))

    def battery_status(self, link):
        """BATTERY_STATUS as PX4's stream fills it: id 0, every cell the average cell voltage (mV),
        the other slots UINT16_MAX (MAVSDK sums the cells it is given), current cA (-1 unknown),
        consumed mAh (-1 unknown), remaining %, charge_state from the warning level."""
        b = self.s.host.battery
        if b is None or not b.connected:
            return None
        n = max(1, min(BAT_CELLS + 4, int(b.cell_count)))
        cell = u16(b.cell_voltage_v * 1000.0)
        cells = [cell if i < n else UINT16_UNKNOWN for i in range(BAT_CELLS)]
        ext = [cell if BAT_CELLS + i < n else 0 for i in range(4)]
        ca = i16(b.current_a * 100.0) if b.current_a >= 0.0 else -1
        mah = i32(b.discharged_mah) if b.discharged_mah >= 0.0 else -1
        pct = max(0, min(100, int(round(b.remaining * 100.0)))) if b.remaining == b.remaining else -1
        tr = int(b.time_remaining_s) if math.isfinite(b.time_remaining_s) and b.time_remaining_s > 0 else 0
        return link.enc.battery_status_encode(0, ML.MAV_BATTERY_FUNCTION_ALL, ML.MAV_BATTERY_TYPE_LIPO, INT16_UNKNOWN,
                                              cells, ca, mah, -1, pct, max(tr, 0), int(b.charge_state), ext)

    def gps_raw_int(self, link):
        s = self.s
        g = s.core.gps
        if g is None:
            # no raw fix yet: report the estimated global position (fix 3 while valid)
            e = s.core.est
            frame = s.commander.vehicle_status().frame
            if frame is None or not e.pos_valid:
                return link.enc.gps_raw_int_encode(s.now_us, 0, 0, 0, 0, UINT16_UNKNOWN, UINT16_UNKNOWN,
                                                   UINT16_UNKNOWN, UINT16_UNKNOWN, 255)
            lat, lon, alt = frame.to_global(e.x, e.y, e.z)
            return link.enc.gps_raw_int_encode(s.now_us, 3, i32(lat * 1e7), i32(lon * 1e7), i32(alt * 1000),
                                               UINT16_UNKNOWN, UINT16_UNKNOWN, u16(math.hypot(e.vx, e.vy) * 100),
                                               cog_cdeg(e.vx, e.vy), 255)
        return link.enc.gps_raw_int_encode(
            s.now_us, int(g.fix_type), i32(g.lat_deg * 1e7), i32(g.lon_deg * 1e7), i32(g.alt_m * 1000),
            u16(g.eph_m * 100), u16(g.epv_m * 100), u16(math.hypot(g.vn, g.ve) * 100), cog_cdeg(g.vn, g.ve),
            max(0, min(255, int(g.satellites))))

    def attitude(self, link):
        e = self.s.core.est
        return link.enc.attitude_encode(self._tb_ms(), e.roll, e.pitch, e.yaw, e.p, e.q, e.r)

    def attitude_quaternion(self, link):
        e = self.s.core.est
        return link.enc.attitude_quaternion_encode(self._tb_ms(), *quat_from_euler(e.roll, e.pitch, e.yaw),
                                                   e.p, e.q, e.r)

    def local_position(self, link):
        e = self.s.core.est
        return link.enc.local_position_ned_encode(self._tb_ms(), e.x, e.y, e.z, e.vx, e.vy, e.vz)

    def global_position(self, link):
        vs = self.s.commander.vehicle_status()
        e = self.s.core.est
        if vs.frame is None or not e.pos_valid:
            return None
        lat, lon, alt = vs.frame.to_global(e.x, e.y, e.z)
        return link.enc.global_position_int_encode(
            self._tb_ms(), i32(lat * 1e7), i32(lon * 1e7), i32(alt * 1000), i32(self._rel_alt(e, vs) * 1000),
            i16(e.vx * 100), i16(e.vy * 100), i16(e.vz * 100), cdeg(e.yaw))

    def vfr_hud(self, link):
        e = self.s.core.est
        frame = self.s.commander.vehicle_status().frame
        alt = frame.alt0 - e.z if frame is not None else -e.z
        return link.enc.vfr_hud_encode(0.0, math.hypot(e.vx, e.vy), cdeg(e.yaw) // 100, 0, alt, -e.vz)

    def altitude(self, link):
        vs = self.s.commander.vehicle_status()
        e = self.s.core.est
        amsl = vs.frame.alt0 - e.z if vs.frame is not None else math.nan
        rel = self._rel_alt(e, vs)
        return link.enc.altitude_encode(self.s.now_us, amsl if math.isfinite(amsl) else -e.z, amsl, -e.z, rel,
                                        math.nan, rel)

    def extended_sys_state(self, link):
        return link.enc.extended_sys_state_encode(ML.MAV_VTOL_STATE_UNDEFINED,
                                                  self.s.commander.vehicle_status().landed_state)

    def mass_est(self, link):
        return link.enc.named_value_float_encode(self._tb_ms(), b"MASS_EST",
                                                 self.s.core.controller_status().mass_hat)

    def home_position(self, link):
        h = self.s.commander.vehicle_status().home
        if h is None or not math.isfinite(h.lat):
            return None
        q = quat_from_euler(0.0, 0.0, h.yaw)
        return link.enc.home_position_encode(i32(h.lat * 1e7), i32(h.lon * 1e7), i32(h.alt * 1000),
                                             h.x, h.y, h.z, q, 0.0, 0.0, 0.0, self.s.now_us)

    def autopilot_version(self, link):
        return link.enc.autopilot_version_encode(CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, 0, 0,
                                                 FLIGHT_CUSTOM_VERSION, [0] * 8, [0] * 8, 0, 0,
                                                 VENDOR_UID_TAG << 8 | self.s.sysid)

    def mission_current(self, link):
        vs = self.s.commander.vehicle_status()
        n = vs.mission_count
        return link.enc.mission_current_encode(vs.mission_current, n if n else 65535, vs.mission_state,
                                               1 if vs.in_mission_mode else 2)
