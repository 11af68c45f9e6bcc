"""fc.links.hil as a package: the public names of the former single module, its light imports and
the wire constants taken from pymavlink (the behaviour itself: test_hil_codec.py, test_sitl.py)."""
from __future__ import annotations

import subprocess
import sys

from pymavlink.dialects.v20 import common as mavlink

from fc.links import hil
from fc.messages import FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG

# every public name of fc/links/hil.py before it became a package (the hosts and tests use them)
FORMER_NAMES = """ActuatorCommand CH_GRIPPER COG_MIN_SPEED COG_UNKNOWN Codec DEFAULT_ORIGIN DEFAULT_SIM_ENDPOINT
EARTH_RADIUS_M EPH_UNKNOWN Endpoint FC_COMPID FC_SYSID FIELDS_ACCEL FIELDS_ALL FIELDS_BARO FIELDS_GYRO
FIELDS_MAG FIELD_GROUPS FLAG_LOCKSTEP FastActuatorControls FastGps FastSensor FastTruth FcTcpLink FcUdpLink
GpsSample HilLink LinkError MODE_ARMED MODE_CUSTOM MSG_HEARTBEAT MSG_HIL_ACTUATOR_CONTROLS MSG_HIL_GPS
MSG_HIL_SENSOR MSG_HIL_STATE_QUATERNION N_CONTROLS RCVBUF SIM_COMPID SIM_SYSID SensorSample SimTcpServer
SimUdpServer StopFlag Truth WAIT_S cmd_to_msg crc16 fast_decode_actuator fast_decode_gps fast_decode_sensor
fast_decode_truth geodetic_to_ned gps_cog_deg gps_fields gps_to_msg heartbeat_msg is_lockstep msg_to_cmd
msg_to_gps msg_to_sensor msg_to_truth ned_to_geodetic open_fc_link open_sim_link parse_endpoint
sensor_to_msg sim_heartbeat_msg truth_fields truth_to_msg whole_groups mavlink""".split()


def test_every_former_name_is_exported():
    missing = [n for n in FORMER_NAMES if not hasattr(hil, n)]
    assert not missing
    assert set(FORMER_NAMES) <= set(hil.__all__)
    assert all(hasattr(hil, n) for n in hil.__all__)


def test_one_job_per_module():
    from fc.links.hil import constants, convert, endpoint, fastmsg, fastpath, stopflag, transports

    assert hil.Codec is fastpath.Codec and hil.FastSensor is fastmsg.FastSensor
    assert hil.sensor_to_msg is convert.sensor_to_msg and hil.Truth is convert.Truth
    assert hil.FcUdpLink is transports.FcUdpLink and hil.parse_endpoint is endpoint.parse_endpoint
    assert hil.StopFlag is stopflag.StopFlag and hil.MSG_HIL_SENSOR is constants.MSG_HIL_SENSOR


def test_wire_constants_are_pymavlinks():
    assert FIELDS_ACCEL == (mavlink.HIL_SENSOR_UPDATED_XACC | mavlink.HIL_SENSOR_UPDATED_YACC
                            | mavlink.HIL_SENSOR_UPDATED_ZACC)
    assert FIELDS_GYRO == (mavlink.HIL_SENSOR_UPDATED_XGYRO | mavlink.HIL_SENSOR_UPDATED_YGYRO
                           | mavlink.HIL_SENSOR_UPDATED_ZGYRO)
    assert FIELDS_MAG == (mavlink.HIL_SENSOR_UPDATED_XMAG | mavlink.HIL_SENSOR_UPDATED_YMAG
                          | mavlink.HIL_SENSOR_UPDATED_ZMAG)
    assert FIELDS_BARO == (mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE | mavlink.HIL_SENSOR_UPDATED_PRESSURE_ALT
                           | mavlink.HIL_SENSOR_UPDATED_TEMPERATURE)
    assert hil.FIELDS_ALL == FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
    hb = hil.heartbeat_msg(True)
    assert hb.mavlink_version == hil.MAVLINK_VERSION == 3
    assert hb.base_mode == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    buf = hil.Codec(1, 51).encode_sensor(hil.SensorSample())
    assert buf[0] == mavlink.PROTOCOL_MARKER_V2 and len(buf) == mavlink.HEADER_LEN_V2 + buf[1] + 2


def test_importing_the_link_loads_no_estimator_or_controller():
    code = ("import sys, fc.links.hil; print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('fc', 'sim_bridge', 'mavlink_tools', 'numpy') and not m.startswith('fc.links.hil')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['fc', 'fc.geometry', 'fc.links', 'fc.links.mavframe', 'fc.messages']"  # (framing)
