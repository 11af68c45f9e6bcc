"""FlightCore: the estimator and the control chain (reference generator, controller, mixer).

The host (:class:`fc.stack.FlightStack`) calls, per sensor sample::

    est = core.estimate(sample)          # dt from sample.time_us (the system's one clock)
    sp, mode = <commander>(est, ...)     # Setpoint and ControlMode from the commander
    cmd = core.control(sp, mode)         # ActuatorCommand echoing sample.time_us

What the core publishes (typed messages, refreshed every step, read by the commander, the GCS
link and the flight log): ``est`` (StateEstimate), ``sample`` (the SensorSample it fused),
and, refreshed on call, :meth:`controller_status` (ControllerStatus) and :meth:`estimator_status`
(EstimatorStatus); for logs ``ref``, ``ctrl``, ``wrench``, ``cmd``, ``flying``, ``saturated``, ``dt``.

No I/O, no allocation per step. Motors are exactly zero while disarmed, at MOT_SPIN_ARM while armed
on the ground (``Setpoint.idle``), and never NaN (the controller keeps its last good wrench on a
non-finite input; the mixer turns a non-finite wrench into zero motors). While the commander's
ControlMode carries a blind-landing thrust (fc/failsafe.py), the motors fly that open-loop
collective instead, with no use of the state estimate.
"""
from __future__ import annotations

import math

from fc.airframe import Vehicle
from fc.control import ControlChain
from fc.estimation import Estimator
from fc.messages import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    ActuatorCommand,
    ControllerStatus,
    ControlMode,
    EstimatorStatus,
    GpsSample,
    SensorSample,
    Setpoint,
    StateEstimate,
    Wrench,
)
from fc.params import ParamStore

DT_MIN_S = 1e-4  # dt outside [DT_MIN_S, DT_MAX_S] is clamped (a stalled or jittery link)
DT_MAX_S = 0.02
SENSOR_TIMEOUT_US = 500_000  # a sensor group not updated for this long (sim time) is unhealthy
GPS_TIMEOUT_US = 1_000_000
BLIND_KP, BLIND_KD = 16.0, 8.0  # blind-landing attitude hold: 1/s^2, 1/s (4 rad/s, critically damped)
_isfinite = math.isfinite


class FlightCore:
    """Estimator + control chain for one vehicle model (see the module docstring)."""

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
        self._ow = Wrench()
        # views of the chain for logs and telemetry: plain attributes (the flight log reads them
        # every step), refreshed after each chain step; ref and wrench are the chain's own objects
        self.ref = self.chain.ref
        self.wrench = self.chain.wrench
        self.ctrl = self.chain.ctrl
        self.flying = self.chain.flying
        self.saturated = self.chain.saturated
        self._ctl_status = ControllerStatus(thrust_max_n=vehicle.thrust_max)
        self._est_status = EstimatorStatus()
        self._blind = False  # the last step flew the blind landing's open-loop collective
        self._blind_demand = 0.0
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

    def reset_clock(self) -> None:
        """A new simulation (time went back): the next sample is fused as the first one."""
        self._last_us = -1

    def reset_estimator(self, clock_restart: bool = False) -> None:
        """Back to the unaligned estimator (re-align, new baro zero, new GPS origin), sensor
        health forgotten, the controller back to its initial guesses (the next step is disarmed,
        and a disarmed step resets the reference and the controller, mass included). With
        ``clock_restart`` the simulated clock went back as well (a new simulation)."""
        self.estimator.reset()
        self.est = self.estimator.state
        seen = self._seen_us
        for k in seen:
            seen[k] = -1
        self.gps = None
        self._blind = False
        self._blind_demand = 0.0
        ctrl = self.chain.ctrl
        self.chain.refgen.reset(self.est)
        ctrl.reset(self.est, keep_mass=False)
        if clock_restart:
            self._last_us = -1
            self.dt = 0.002

    def estimator_status(self) -> EstimatorStatus:
        """Sensor health and the estimator's own status, refreshed now (one reused object).

        A sensor is healthy when its group arrived recently (simulated time) and the estimate it
        feeds is valid."""
        now = self._last_us
        seen = self._seen_us
        est = self.est
        e = self.estimator
        s = self._est_status

        def fresh(k: str, timeout: int = SENSOR_TIMEOUT_US) -> bool:
            return seen[k] >= 0 and now - seen[k] <= timeout

        att = est.attitude_valid
        s.gyro_ok = fresh("gyro") and att
        s.accel_ok = fresh("accel") and att
        s.mag_ok = fresh("mag") and att
        s.baro_ok = fresh("baro") and est.alt_valid
        s.gps_ok = fresh("gps", GPS_TIMEOUT_US) and est.pos_valid
        lat, lon, alt = e.origin_lat_deg, e.origin_lon_deg, e.origin_alt_m
        s.origin = (lat, lon, alt) if _isfinite(lat + lon + alt) else None
        s.z_fast = e.z_fast
        s.z_recoveries = e.z_recoveries
        s.z_innovation_lp = e.z_innovation_lp
        s.rejected = e.rejected
        s.gps_rejected = e.gps_rejected
        s.torque_lagged = e.torque_lagged
        return s

    def thrust_and_hover_n(self) -> tuple[float, float]:
        """(the collective thrust the mixer last flew, the controller's hover thrust), N: the two
        fields of :meth:`controller_status` the land detector reads every commander step, without
        refreshing the whole status."""
        chain = self.chain
        return chain.wrench.thrust, chain.ctrl.hover_thrust_n

    def controller_status(self) -> ControllerStatus:
        """What the controller and the mixer did in the last step, refreshed now (one reused object)."""
        st = self._ctl_status
        chain = self.chain
        a = chain.wrench
        ctrl = chain.ctrl
        st.thrust_n = a.thrust
        st.tx = a.tx
        st.ty = a.ty
        st.tz = a.tz
        st.demand_n = self._blind_demand if self._blind else ctrl.wrench.thrust
        st.thrust_cut = chain.mixer.thrust_cut
        st.mass_hat = ctrl.mass_hat
        st.hover_thrust_n = ctrl.hover_thrust_n
        st.has_mass_estimate = ctrl.has_mass_estimate
        st.saturated = chain.saturated
        st.flying = f = chain.flying
        st.rest_x, st.rest_y = chain.refgen.rest_point_xy() if f else (math.nan, math.nan)
        return st

    def control(self, sp: Setpoint, mode: ControlMode) -> ActuatorCommand:
        """One control step on the latest estimate, as ``mode`` (the commander's) says. Returns
        the reused ActuatorCommand."""
        cmd = self.cmd
        cmd.time_us = self.sample.time_us
        armed = mode.armed
        cmd.armed = armed
        self.steps += 1
        chain = self.chain
        ot = mode.blind_thrust_n
        if ot == ot and armed:  # blind landing: open-loop collective, no position / altitude estimate
            w = self._ow
            w.thrust = ot
            w.tx = w.ty = w.tz = 0.0
            dr = mode.blind_dr
            if mode.blind_level:  # the gyro still works: a PD attitude hold (level, no yaw rate)
                e, v = self.est, self.vehicle
                tx = -v.Ixx * (BLIND_KP * e.roll + BLIND_KD * e.p)
                ty = -v.Iyy * (BLIND_KP * e.pitch + BLIND_KD * e.q)
                tz = -v.Izz * BLIND_KD * e.r
                if _isfinite(tx + ty + tz):
                    w.tx, w.ty, w.tz = tx, ty, tz
            elif dr is not None:  # no gyro: level the dead-reckoned attitude
                w.tx, w.ty, w.tz = dr.command()
            mixer = chain.mixer
            mixer.mix(w, chain.u)
            a = mixer.achieved
            if dr is not None:
                dr.step(a.tx, a.ty, a.tz, mode.blind_dt)
            self._blind = True
            self._blind_demand = ot
            return cmd
        u = chain.control(sp, self.est, self.dt, armed, mode.adapt)
        self.ctrl = chain.ctrl  # (FC_CTRL may have switched it)
        self.flying = chain.flying
        self.saturated = chain.saturated
        self._blind = False
        if not (_isfinite(u[0]) and _isfinite(u[1]) and _isfinite(u[2]) and _isfinite(u[3])):
            self.nonfinite += 1  # defence in depth: the mixer already never returns NaN
            u[0] = u[1] = u[2] = u[3] = 0.0
        return cmd
