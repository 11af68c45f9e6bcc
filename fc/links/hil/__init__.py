"""The HIL link (simulator <-> fc): message conversions, the fast codec and the transports, as PX4
does it.

Both processes use this package: ``fc --sitl`` (the PX4 side of ``SimulatorMavlink``) and
``sim-bridge`` (the jMAVSim / Gazebo side). One place converts, so both agree on units. Laid out
like PX4's simulator module, one job per file::

    constants.py    identities (sysid / compid), message ids, mode and lockstep flags, wire ranges
    convert.py      SensorSample / GpsSample / ActuatorCommand / ground truth <-> HIL_* messages
                    (SI and NED / FRD inside, MAVLink units on the wire), HEARTBEATs
    fastmsg.py      FastSensor, FastActuatorControls, FastTruth, FastGps: the fast path's decoded
                    tuples (pymavlink's field names, duck-typed message methods)
    fastpath.py     Codec: pymavlink's MAVLink object plus byte-identical struct encoders and
                    decoders for the per-step messages; the MAVLink CRC; sensor_payload /
                    actuator_payload / payload_to_cmd, the lockstep loops' message-free decoders
    endpoint.py     Endpoint, parse_endpoint ('udp:HOST:PORT' / 'tcp:HOST:PORT'), LinkError
    transports.py   HilLink and the four transports (FcUdpLink, SimUdpServer, FcTcpLink,
                    SimTcpServer), open_fc_link / open_sim_link
    faults.py       FaultyLink: seeded datagram loss and duplication (sim-bridge --link-loss / --link-dup)
    stopflag.py     StopFlag: SIGINT / SIGTERM -> a flag and a select() wake-up
    spin.py         SpinWait: --spin-us, the busy-wait for the peer's datagram on both sides

Geometry (the geodetic projection of ground truth, quaternion -> Euler) comes from
:mod:`fc.geometry`. Everything public is re-exported here: ``from fc.links import hil; hil.Codec``.
See docs/SITL.md.
"""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from fc.geometry import DEFAULT_ORIGIN, EARTH_RADIUS_M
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
    FC_COMPID,
    FC_SYSID,
    FIELD_GROUPS,
    FIELDS_ALL,
    FLAG_LOCKSTEP,
    MAVLINK_VERSION,
    MODE_ARMED,
    MODE_CUSTOM,
    MSG_HEARTBEAT,
    MSG_HIL_ACTUATOR_CONTROLS,
    MSG_HIL_GPS,
    MSG_HIL_SENSOR,
    MSG_HIL_STATE_QUATERNION,
    N_CONTROLS,
    SIM_COMPID,
    SIM_SYSID,
)
from .convert import (
    COG_MIN_SPEED,
    Truth,
    cmd_to_msg,
    geodetic_to_ned,
    gps_cog_deg,
    gps_fields,
    gps_to_msg,
    heartbeat_msg,
    is_lockstep,
    msg_to_cmd,
    msg_to_gps,
    msg_to_sensor,
    msg_to_truth,
    ned_to_geodetic,
    sensor_to_msg,
    sim_heartbeat_msg,
    truth_fields,
    truth_to_msg,
    whole_groups,
)
from .convert import _sym as _sym
from .convert import _unit as _unit
from .endpoint import DEFAULT_SIM_ENDPOINT, Endpoint, LinkError, parse_endpoint
from .fastmsg import FastActuatorControls, FastGps, FastSensor, FastTruth
from .fastpath import (
    Codec,
    actuator_payload,
    crc16,
    fast_decode_actuator,
    fast_decode_gps,
    fast_decode_sensor,
    fast_decode_truth,
    payload_to_cmd,
    sensor_payload,
)
from .fastpath import _crc_binascii as _crc_binascii
from .faults import FaultyLink
from .spin import SpinWait
from .stopflag import StopFlag
from .transports import (
    RCVBUF,
    WAIT_S,
    FcTcpLink,
    FcUdpLink,
    HilLink,
    SimTcpServer,
    SimUdpServer,
    open_fc_link,
    open_sim_link,
)

__all__ = [
    # constants
    "SIM_SYSID", "SIM_COMPID", "FC_SYSID", "FC_COMPID", "MODE_CUSTOM", "MODE_ARMED", "FLAG_LOCKSTEP",
    "MAVLINK_VERSION", "FIELDS_ACCEL", "FIELDS_GYRO", "FIELDS_MAG", "FIELDS_BARO", "FIELDS_ALL",
    "FIELD_GROUPS", "N_CONTROLS", "CH_GRIPPER", "MSG_HIL_SENSOR", "MSG_HIL_GPS",
    "MSG_HIL_ACTUATOR_CONTROLS", "MSG_HIL_STATE_QUATERNION", "MSG_HEARTBEAT", "COG_UNKNOWN",
    "EPH_UNKNOWN", "COG_MIN_SPEED", "DEFAULT_ORIGIN", "EARTH_RADIUS_M", "DEFAULT_SIM_ENDPOINT",
    "RCVBUF", "WAIT_S",
    # conversions
    "SensorSample", "GpsSample", "ActuatorCommand", "Truth", "whole_groups", "sensor_to_msg",
    "msg_to_sensor", "gps_fields", "gps_to_msg", "msg_to_gps", "gps_cog_deg", "cmd_to_msg", "msg_to_cmd",
    "is_lockstep", "ned_to_geodetic", "geodetic_to_ned", "truth_fields", "truth_to_msg", "msg_to_truth",
    "heartbeat_msg", "sim_heartbeat_msg",
    # fast path
    "FastSensor", "FastActuatorControls", "FastTruth", "FastGps", "Codec", "crc16",
    "fast_decode_sensor", "fast_decode_actuator", "fast_decode_truth", "fast_decode_gps",
    "sensor_payload", "actuator_payload", "payload_to_cmd",
    # endpoints, transports, signals
    "Endpoint", "LinkError", "parse_endpoint", "HilLink", "FcUdpLink", "SimUdpServer", "FcTcpLink",
    "SimTcpServer", "open_fc_link", "open_sim_link", "StopFlag", "SpinWait", "FaultyLink",
    # pymavlink's dialect module (hosts read ids and enums from it)
    "mavlink",
]
# _unit, _sym (the clamps of the actuator channels) and _crc_binascii are imported for the tests.
