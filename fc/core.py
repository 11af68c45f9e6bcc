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
                         SensorSample, Setpoint, StateEstimate)
from fc.params import ParamStore

DT_MIN_S = 1e-4  # dt outside [DT_MIN_S, DT_MAX_S] is clamped (a stalled or jittery link)
DT_MAX_S = 0.02
SENSOR_TIMEOUT_US = 500_000  # a sensor group not updated for this long (sim time) is unhealthy
GPS_TIMEOUT_US = 1_000_000
_isfinite = math.isfinite


class FlightCore:
    """Estimator + control chain (reference generator, controller, mixer) for one vehicle model.

    Attributes read by logs and telemetry after each step: ``sample``, ``est``, ``ref``, ``ctrl``,
    ``wrench`` (what the mixer asks of the motors), ``cmd``, ``flying``, ``saturated``, ``dt``.
    ``airborne`` (set by the host's land detector; True by default) gates the mass adaptation.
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
        self.nonfinite = 0  # motor outputs that had to be replaced (must stay 0: the mixer guards)
        self.steps = 0
        self.gps: GpsSample | None = None  # the last fix received (telemetry: GPS_RAW_INT)
        self._last_us = -1
        # sim time (us) each sensor group last arrived; -1 = never
        self._seen_us = {"accel": -1, "gyro": -1, "mag": -1, "baro": -1, "gps": -1}

    # views of the chain, for logs and telemetry
    @property
    def ctrl(self):
        return self.chain.ctrl

    @property
    def ref(self):
        return self.chain.ref

    @property
    def wrench(self):
        return self.chain.wrench

    @property
    def flying(self) -> bool:
        return self.chain.flying

    @property
    def saturated(self) -> bool:
        return self.chain.saturated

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
        u = self.chain.control(sp, self.est, self.dt, armed, self.airborne)
        if not (_isfinite(u[0]) and _isfinite(u[1]) and _isfinite(u[2]) and _isfinite(u[3])):
            self.nonfinite += 1  # defence in depth: the mixer already never returns NaN
            u[0] = u[1] = u[2] = u[3] = 0.0
        return cmd
