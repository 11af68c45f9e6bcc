"""FlightCore: the one control path (estimator -> reference -> controller -> mixer).

Hosts (the SITL daemon, the in-process loop, the benchmark, the tests) call, per sensor sample::

    est = core.estimate(sample)          # dt from sample.time_us (the system's one clock)
    sp  = <navigation>(est)              # commander / scenario setpoints
    cmd = core.control(sp, armed)        # ActuatorCommand echoing sample.time_us

No I/O, no allocation per step. Motors are exactly zero while disarmed, at MOT_SPIN_ARM while armed
on the ground (``Setpoint.idle``), and never NaN (the controller keeps its last good wrench on a
non-finite input; the mixer turns a non-finite wrench into zero motors).
"""
from __future__ import annotations

import math

from fc.airframe import Vehicle
from fc.control import ControlChain
from fc.estimation import Estimator
from fc.messages import (FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG, ActuatorCommand, GpsSample,
                         SensorSample, Setpoint, StateEstimate, Wrench)
from fc.params import ParamStore

DT_MIN_S = 1e-4  # dt outside [DT_MIN_S, DT_MAX_S] is clamped (a stalled or jittery link)
DT_MAX_S = 0.02
SENSOR_TIMEOUT_US = 500_000  # a sensor group not updated for this long (sim time) is unhealthy
GPS_TIMEOUT_US = 1_000_000
BLIND_KP, BLIND_KD = 16.0, 8.0  # blind-landing attitude hold: 1/s^2, 1/s (4 rad/s, critically damped)
_isfinite = math.isfinite


class FlightCore:
    """Estimator + control chain (reference generator, controller, mixer) for one vehicle model.

    Attributes read by logs and telemetry after each step: ``sample``, ``est``, ``ref``, ``ctrl``,
    ``wrench`` (what the mixer asks of the motors), ``cmd``, ``flying``, ``saturated``, ``dt``.
    ``airborne`` (set by the host's land detector; True by default) gates the mass adaptation.
    ``override_thrust`` (N; NaN = off, the default) is set by the commander's blind landing
    (fc/failsafe.py): while armed, ``control`` then drives all four motors equally to that collective
    thrust, with no torque and without the estimate (there is no usable one).
    """

    def __init__(self, vehicle: Vehicle, store: ParamStore):
        self.vehicle = vehicle
        self.store = store
        self.estimator = Estimator(vehicle, store)
        self.chain = ControlChain(vehicle, store)
        self.sample = SensorSample()
        self.est: StateEstimate = self.estimator.state
        self.cmd = ActuatorCommand()
        self.cmd.u = self.chain.u
        self.dt = 0.002  # s, the last step's dt
        self.airborne = True
        self.override_thrust = math.nan
        self.override_level = False  # blind landing: hold the attitude level from the live gyro ...
        self.override_dr = None  # ... else from this fc.failsafe.AttitudeDR (dead reckoning)
        self.override_dt = 0.0  # s, the blind step's dt (the timer's in --realtime)
        self._ow = Wrench()
        # views of the chain for logs and telemetry: plain attributes (the flight log reads them
        # every step), refreshed after each chain step; ref and wrench are the chain's own objects
        self.ref = self.chain.ref
        self.wrench = self.chain.wrench
        self.ctrl = self.chain.ctrl
        self.flying = self.chain.flying
        self.saturated = self.chain.saturated
        self.nonfinite = 0  # motor outputs that had to be replaced (must stay 0: the mixer guards)
        self.steps = 0
        self.gps: GpsSample | None = None  # the last fix received (telemetry: GPS_RAW_INT)
        self._last_us = -1
        # sim time (us) each sensor group last arrived; -1 = never
        self._seen_us = {"accel": -1, "gyro": -1, "mag": -1, "baro": -1, "gps": -1}

    @property
    def mass_hat(self) -> float:
        """Current mass estimate, kg (the PID baseline reports its nominal mass)."""
        return self.chain.ctrl.mass_hat

    # -- the step ----------------------------------------------------------------------------
    def estimate(self, sample: SensorSample) -> StateEstimate:
        """Fuse one sensor sample. dt comes from time_us; a repeated or older stamp is not fused."""
        t = sample.time_us
        last = self._last_us
        if last >= 0:
            if t <= last:
                return self.est
            dt = (t - last) * 1e-6
            dt = DT_MIN_S if dt < DT_MIN_S else (DT_MAX_S if dt > DT_MAX_S else dt)
            self.dt = dt
        self._last_us = t
        self.sample = sample
        f = sample.fields_updated
        seen = self._seen_us
        if f & FIELDS_ACCEL:
            seen["accel"] = t
        if f & FIELDS_GYRO:
            seen["gyro"] = t
        if f & FIELDS_MAG:
            seen["mag"] = t
        if f & FIELDS_BARO:
            seen["baro"] = t
        self.est = self.estimator.update(sample, self.dt, self.chain.wrench, self.chain.ctrl.mass_hat)
        return self.est

    def update_gps(self, gps: GpsSample) -> None:
        self.gps = gps
        if gps.fix_type >= 3:
            self._seen_us["gps"] = max(self._last_us, 0)
        self.estimator.update_gps(gps)

    @property
    def healthy(self) -> dict[str, bool]:
        """Per-sensor health for SYS_STATUS and the arming checks: the group arrived recently (sim
        time) and the estimate it feeds is valid."""
        now = self._last_us
        seen = self._seen_us
        est = self.est

        def fresh(k: str, timeout: int = SENSOR_TIMEOUT_US) -> bool:
            return seen[k] >= 0 and now - seen[k] <= timeout

        return {
            "gyro": fresh("gyro") and est.attitude_valid,
            "accel": fresh("accel") and est.attitude_valid,
            "mag": fresh("mag") and est.attitude_valid,
            "baro": fresh("baro") and est.alt_valid,
            "gps": fresh("gps", GPS_TIMEOUT_US) and est.pos_valid,
        }

    def control(self, sp: Setpoint, armed: bool) -> ActuatorCommand:
        """One control step on the latest estimate. Returns the reused ActuatorCommand."""
        cmd = self.cmd
        cmd.time_us = self.sample.time_us
        cmd.armed = armed
        self.steps += 1
        ot = self.override_thrust
        if ot == ot and armed:  # blind landing: open-loop collective, no position / altitude estimate
            w = self._ow
            w.thrust = ot
            w.tx = w.ty = w.tz = 0.0
            dr = self.override_dr
            if self.override_level:  # the gyro still works: a PD attitude hold (level, no yaw rate)
                e, v = self.est, self.vehicle
                tx = -v.Ixx * (BLIND_KP * e.roll + BLIND_KD * e.p)
                ty = -v.Iyy * (BLIND_KP * e.pitch + BLIND_KD * e.q)
                tz = -v.Izz * BLIND_KD * e.r
                if _isfinite(tx + ty + tz):
                    w.tx, w.ty, w.tz = tx, ty, tz
            elif dr is not None:  # no gyro: level the dead-reckoned attitude
                w.tx, w.ty, w.tz = dr.command()
            u = self.chain.u
            mixer = self.chain.mixer
            mixer.mix(w, u)
            if dr is not None:
                a = mixer.achieved
                dr.step(a.tx, a.ty, a.tz, self.override_dt)
            return cmd
        chain = self.chain
        u = chain.control(sp, self.est, self.dt, armed, self.airborne)
        self.ctrl = chain.ctrl  # (FC_CTRL may have switched it)
        self.flying = chain.flying
        self.saturated = chain.saturated
        if not (_isfinite(u[0]) and _isfinite(u[1]) and _isfinite(u[2]) and _isfinite(u[3])):
            self.nonfinite += 1  # defence in depth: the mixer already never returns NaN
            u[0] = u[1] = u[2] = u[3] = 0.0
        return cmd
