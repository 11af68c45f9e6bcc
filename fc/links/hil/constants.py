"""Identities, message ids and flag values of the HIL link (SPEC "HIL link"), named from pymavlink's
MAVLink 2 ``common`` dialect where it has them."""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from fc.messages import FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG

# -- identities ----------------------------------------------------------------------------------
SIM_SYSID = 1
SIM_COMPID = 51
FC_SYSID = 1
FC_COMPID = 1

# -- HEARTBEAT / HIL_ACTUATOR_CONTROLS mode and flags --------------------------------------------
MODE_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
MODE_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128
FLAG_LOCKSTEP = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP  # 1
MAVLINK_VERSION = 3  # HEARTBEAT.mavlink_version of MAVLink 1 and 2 (pymavlink's heartbeat default)

# -- HIL_SENSOR fields_updated: whole groups of pymavlink's HIL_SENSOR_UPDATED_* bits ------------
FIELDS_ALL = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
FIELD_GROUPS = (FIELDS_ACCEL, FIELDS_GYRO, FIELDS_MAG, FIELDS_BARO)

# -- HIL_ACTUATOR_CONTROLS channels --------------------------------------------------------------
N_CONTROLS = 16
CH_GRIPPER = 8  # controls[8]: +1 release, -1 grab, 0 no change (SPEC)

# -- message ids ---------------------------------------------------------------------------------
MSG_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR  # 107
MSG_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS  # 113
MSG_HIL_ACTUATOR_CONTROLS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS  # 93
MSG_HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION  # 115
MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT

# -- "unknown" values and wire ranges (MAVLink field types) --------------------------------------
UINT16_UNKNOWN = 65535  # UINT16_MAX: a HIL_GPS cog / eph / epv that is not known
COG_UNKNOWN = UINT16_UNKNOWN
EPH_UNKNOWN = UINT16_UNKNOWN
LAT_E7_MAX = 900_000_000  # 90 deg in degE7
LON_E7_MAX = 1_800_000_000  # 180 deg in degE7
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
INT16_MAX = 32767  # int16 velocities / accelerations are clamped to +-INT16_MAX
UINT8_MAX = 255
