"""The message tuples of the HIL fast path (:mod:`fc.links.hil.fastpath`): pymavlink's field names
and values in pymavlink's field order, plus the MAVLink header's sequence number and source ids.
Each duck-types the parts of a pymavlink message the hosts use (the fields, ``get_msgId``,
``get_type``, ``get_srcSystem``, ``get_srcComponent``, ``get_seq``)."""
from __future__ import annotations

from typing import NamedTuple

from .constants import MSG_HIL_ACTUATOR_CONTROLS, MSG_HIL_GPS, MSG_HIL_SENSOR, MSG_HIL_STATE_QUATERNION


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
del _cls, _mid, _name
