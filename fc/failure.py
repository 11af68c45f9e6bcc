"""Failure injection, as PX4 SITL has it: MAV_CMD_INJECT_FAILURE (420) behind SYS_FAILURE_EN.

PX4 applies an injected sensor failure where the sensor data enters the autopilot
(``SimulatorMavlink::check_failure_injections`` / ``updateFailureConfig``: a blocked sensor is not
published, a stuck one is published again with its last value) and a motor failure at the outputs
(commander's ``FailureInjector``: a motor in the stop mask gets 0). This module does the same inside
the fc, on what it receives (the HIL_SENSOR sample and the HIL_GPS fix, before the estimator) and
on what it sends (the motors of HIL_ACTUATOR_CONTROLS); :class:`fc.stack.FlightStack` applies it.
The simulator knows nothing about it, and nothing in the fc but this module knows which failure
is in force: the failsafes see the failure as they would see the real one.

| unit (param1) | types (param2) | what the fc receives / sends |
|---|---|---|
| gyro 0, accel 1, mag 2, baro 3 | OK 0, OFF 1, STUCK 2 | OFF: the group is not updated (its ``fields_updated`` bits cleared, its values NaN); STUCK: the group's last values before the failure, repeated |
| GPS 4 | OK 0, OFF 1, STUCK 2 | OFF: no HIL_GPS reaches the estimator; STUCK: the last fix before the failure, repeated at the fix rate |
| motor 101 | OK 0, OFF 1 | OFF: that motor's command is 0 (the controller does not know) |

param3 is the instance: 0 every instance, else 1-based (one instance of each sensor, motors 1..4).
Every other unit / type pair is answered UNSUPPORTED (PX4 does the same for what it has not
implemented; our simulator has no optical flow, VIO, distance sensor, airspeed, servo, RC or
battery to fail). With SYS_FAILURE_EN 0 (PX4's default) the command is DENIED with a STATUSTEXT;
setting SYS_FAILURE_EN to 0 clears every failure in force. OK clears one unit (PX4 clears
blocked and stuck both; its baro OK left a stuck baro stuck, which we do not copy).
No allocation per step: one reused SensorSample, GpsSample and ActuatorCommand.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as ML

from fc.messages import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    ActuatorCommand,
    GpsSample,
    SensorSample,
)
from fc.modes import ACCEPTED, DENIED, UNSUPPORTED
from fc.params import ParamDef, ParamStore

OK, OFF, STUCK = ML.FAILURE_TYPE_OK, ML.FAILURE_TYPE_OFF, ML.FAILURE_TYPE_STUCK
TYPE_NAMES = {ML.FAILURE_TYPE_OK: "ok", ML.FAILURE_TYPE_OFF: "off", ML.FAILURE_TYPE_STUCK: "stuck",
              ML.FAILURE_TYPE_GARBAGE: "garbage", ML.FAILURE_TYPE_WRONG: "wrong", ML.FAILURE_TYPE_SLOW: "slow",
              ML.FAILURE_TYPE_DELAYED: "delayed", ML.FAILURE_TYPE_INTERMITTENT: "intermittent"}
UNIT_NAMES = {ML.FAILURE_UNIT_SENSOR_GYRO: "gyro", ML.FAILURE_UNIT_SENSOR_ACCEL: "accel",
              ML.FAILURE_UNIT_SENSOR_MAG: "mag", ML.FAILURE_UNIT_SENSOR_BARO: "baro",
              ML.FAILURE_UNIT_SENSOR_GPS: "gps", ML.FAILURE_UNIT_SENSOR_OPTICAL_FLOW: "optical flow",
              ML.FAILURE_UNIT_SENSOR_VIO: "vio", ML.FAILURE_UNIT_SENSOR_DISTANCE_SENSOR: "distance sensor",
              ML.FAILURE_UNIT_SENSOR_AIRSPEED: "airspeed", ML.FAILURE_UNIT_SYSTEM_BATTERY: "battery",
              ML.FAILURE_UNIT_SYSTEM_MOTOR: "motor", ML.FAILURE_UNIT_SYSTEM_SERVO: "servo",
              ML.FAILURE_UNIT_SYSTEM_AVOIDANCE: "avoidance", ML.FAILURE_UNIT_SYSTEM_RC_SIGNAL: "rc signal",
              ML.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: "mavlink signal"}
MOTOR = ML.FAILURE_UNIT_SYSTEM_MOTOR
GPS = ML.FAILURE_UNIT_SENSOR_GPS
# the HIL_SENSOR groups: unit -> fields_updated bits
SENSOR_GROUPS = {
    ML.FAILURE_UNIT_SENSOR_GYRO: FIELDS_GYRO,
    ML.FAILURE_UNIT_SENSOR_ACCEL: FIELDS_ACCEL,
    ML.FAILURE_UNIT_SENSOR_MAG: FIELDS_MAG,
    ML.FAILURE_UNIT_SENSOR_BARO: FIELDS_BARO,
}
SUPPORTED = {**{u: (OK, OFF, STUCK) for u in SENSOR_GROUPS}, GPS: (OK, OFF, STUCK), MOTOR: (OK, OFF)}
SENSOR_INSTANCES = 1  # one gyro, accel, mag, baro and GPS in HIL_SENSOR / HIL_GPS (id 0)

PARAMS: list[ParamDef] = [
    ParamDef("SYS_FAILURE_EN", 0, 0, 1, "",
             "Enable failure injection (MAV_CMD_INJECT_FAILURE, SITL only): 0 disabled (refused), 1 enabled; "
             "0 also clears every failure in force",
             type="INT32", short="Enable failure injection", group="System",
             values=((0, "Disabled"), (1, "Enabled"))),
]

_NAN = math.nan
_FIELDS_ALL = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
_GYRO, _ACCEL, _MAG, _BARO = (ML.FAILURE_UNIT_SENSOR_GYRO, ML.FAILURE_UNIT_SENSOR_ACCEL, ML.FAILURE_UNIT_SENSOR_MAG,
                              ML.FAILURE_UNIT_SENSOR_BARO)


# each HIL_SENSOR group: its failure unit, its fields_updated bits, its three SensorSample fields
_GROUPS = (
    (_GYRO, FIELDS_GYRO, ("gx", "gy", "gz")),
    (_ACCEL, FIELDS_ACCEL, ("ax", "ay", "az")),
    (_MAG, FIELDS_MAG, ("mx", "my", "mz")),
    (_BARO, FIELDS_BARO, ("abs_pressure_hpa", "pressure_alt_m", "temperature_c")),
)
_NAMES = {u: names for u, _, names in _GROUPS}


def _group(s: SensorSample, u: int) -> tuple[float, ...]:
    """The three values of one HIL_SENSOR group (unit ``u``)."""
    return tuple(getattr(s, n) for n in _NAMES[u])


def _copy_fix(dst: GpsSample, src: GpsSample) -> None:
    dst.time_us, dst.lat_deg, dst.lon_deg, dst.alt_m = src.time_us, src.lat_deg, src.lon_deg, src.alt_m
    dst.vn, dst.ve, dst.vd = src.vn, src.ve, src.vd
    dst.eph_m, dst.epv_m, dst.fix_type, dst.satellites = src.eph_m, src.epv_m, src.fix_type, src.satellites


class FailureInjector:
    """The failures in force and their application (see the module docstring).

    ``inject(unit, type, instance, last_sample, last_fix) -> (MAV_RESULT, text)``; per step, only
    while a failure is in force: ``sample(s)`` and ``gps(fix)`` while :attr:`sensors_failed` (the
    sample the estimator is to see; the fix, or None), ``motors(cmd)`` while :attr:`motors_failed`
    (the command to send). ``on_change()`` is called whenever the set of failures changes (the
    stack caches :attr:`active` for its hot path)."""

    def __init__(self, store: ParamStore, n_motors: int = 4, on_change=None, say=None):
        self.store = store
        self.n_motors = n_motors
        self.on_change = on_change
        self.say = say  # say(text): what the injector did on its own (SYS_FAILURE_EN set to 0)
        self.enabled = store.get("SYS_FAILURE_EN") >= 0.5 if "SYS_FAILURE_EN" in store else False
        self.mode: dict[int, int] = {u: OK for u in (*SENSOR_GROUPS, GPS)}
        self.motor_off = [False] * n_motors
        self.active = False  # any failure in force
        self.motors_failed = False  # any motor off
        self.sensors_failed = False  # any sensor (or GPS) not OK
        self.injected = 0  # accepted injections (OK included), for statistics
        self._held = {u: [0.0, 0.0, 0.0] for u in SENSOR_GROUPS}  # STUCK: the group's last good values
        self._out = SensorSample()
        self._fix = GpsSample()  # STUCK GPS: the last good fix
        self._cmd = ActuatorCommand()
        if "SYS_FAILURE_EN" in store:
            store.subscribe(self._on_param)

    # -- parameters ------------------------------------------------------------------------------
    def _on_param(self, name: str, value: float) -> None:
        if name != "SYS_FAILURE_EN":
            return
        self.enabled = value >= 0.5
        if not self.enabled and self.active:
            self.clear()
            if self.say is not None:
                self.say("Failure injection disabled: every injected failure cleared")

    # -- commands ----------------------------------------------------------------------------------
    def inject(self, unit: float, ftype: float, instance: float = 0.0, last_sample: SensorSample | None = None,
               last_fix: GpsSample | None = None) -> tuple[int, str]:
        """MAV_CMD_INJECT_FAILURE p1 unit, p2 type, p3 instance. Returns (MAV_RESULT, text): what is
        now in force (ACCEPTED), why not (DENIED: the reason alone), or what is not supported. ``last_sample`` /
        ``last_fix``: what the fc received last (a STUCK sensor repeats it)."""
        if not (math.isfinite(unit) and math.isfinite(ftype)):
            return DENIED, "unit and type must be numbers"
        u, t = int(round(unit)), int(round(ftype))
        inst = int(round(instance)) if math.isfinite(instance) else 0
        what = f"{UNIT_NAMES.get(u, f'unit {u}')} {TYPE_NAMES.get(t, f'type {t}')}"
        if u not in SUPPORTED or t not in SUPPORTED[u]:
            return UNSUPPORTED, f"Failure injection: {what} not supported"
        if not self.enabled:
            return DENIED, "disabled (SYS_FAILURE_EN is 0)"
        count = self.n_motors if u == MOTOR else SENSOR_INSTANCES
        if not 0 <= inst <= count:
            return DENIED, f"no {UNIT_NAMES[u]} {inst} ({count} on this vehicle; 0 = all)"
        if u == MOTOR:
            for i in range(self.n_motors):
                if inst == 0 or i == inst - 1:
                    self.motor_off[i] = t == OFF
            which = "motors" if inst == 0 else f"motor {inst}"
        else:
            if t != OK:  # the unit fails now: keep what it reported last (a later STUCK repeats it)
                self._hold(u, last_sample, last_fix)
            self.mode[u] = t
            which = UNIT_NAMES[u]
        self.injected += 1
        self._changed()
        text = f"Failure injected: {which} {TYPE_NAMES[t]}" if t != OK else f"Failure cleared: {which} ok"
        return ACCEPTED, text

    def clear(self) -> None:
        """Every unit OK."""
        for u in self.mode:
            self.mode[u] = OK
        self.motor_off[:] = [False] * self.n_motors
        self._changed()

    def describe(self) -> str:
        """The failures in force, e.g. 'gyro off, motor 2 off' ('' for none)."""
        parts = [f"{UNIT_NAMES[u]} {TYPE_NAMES[m]}" for u, m in self.mode.items() if m != OK]
        parts += [f"motor {i + 1} off" for i, off in enumerate(self.motor_off) if off]
        return ", ".join(parts)

    def _changed(self) -> None:
        self.motors_failed = any(self.motor_off)
        self.sensors_failed = any(m != OK for m in self.mode.values())
        self.active = self.motors_failed or self.sensors_failed
        if self.on_change is not None:
            self.on_change()

    def _hold(self, u: int, s: SensorSample | None, fix: GpsSample | None) -> None:
        """A unit fails: keep what it reported last while it was OK (PX4's _last_* values)."""
        if u == GPS:
            if fix is not None and self.mode[GPS] == OK:
                _copy_fix(self._fix, fix)
            return
        if s is not None and self.mode[u] == OK:  # (while other units fail, ``s`` carries this one's real values)
            self._held[u][:] = _group(s, u)

    # -- per step (only while a sensor failure is in force) ---------------------------------------------
    def sample(self, s: SensorSample) -> SensorSample:
        """The sample the fc is to see: ``s`` with each failed group blocked or stuck. The groups
        still OK refresh the values a later STUCK repeats."""
        o = self._out
        o.time_us = s.time_us
        f = s.fields_updated or _FIELDS_ALL  # (0: a simulator that sends everything)
        mode, held = self.mode, self._held
        for u, bits, names in _GROUPS:  # (this path runs only while a failure is in force)
            m = mode[u]
            if m == OK:
                vals = [getattr(s, n) for n in names]
                for n, v in zip(names, vals):
                    setattr(o, n, v)
                if f & bits == bits:
                    held[u][:] = vals
            elif m == OFF:
                f &= ~bits
                for n in names:
                    setattr(o, n, _NAN)
            else:  # STUCK: the last values, reported as updated
                f |= bits
                for n, v in zip(names, held[u]):
                    setattr(o, n, v)
        o.fields_updated = f
        return o

    def gps(self, fix: GpsSample) -> GpsSample | None:
        """The fix the fc is to see (None: none at all)."""
        m = self.mode[GPS]
        if m == OK:
            _copy_fix(self._fix, fix)  # 10 Hz, only while a failure is in force: the last good fix
            return fix
        if m == OFF:
            return None
        self._fix.time_us = fix.time_us  # STUCK: the old fix, stamped now (PX4 re-publishes it)
        return self._fix

    def motors(self, cmd: ActuatorCommand) -> ActuatorCommand:
        """The command to send: ``cmd`` with the failed motors at 0 (``cmd`` itself is unchanged:
        the controller's own state, and what it believes it commanded, stay as they are)."""
        if not self.motors_failed:
            return cmd
        o = self._cmd
        o.time_us = cmd.time_us
        o.armed = cmd.armed
        o.gripper = cmd.gripper
        u, src = o.u, cmd.u
        off = self.motor_off
        for i in range(len(u)):
            u[i] = 0.0 if i < len(off) and off[i] else src[i]
        return o


__all__ = ["FailureInjector", "PARAMS", "SUPPORTED", "SENSOR_GROUPS", "UNIT_NAMES", "TYPE_NAMES", "OK", "OFF",
           "STUCK", "MOTOR", "GPS"]
