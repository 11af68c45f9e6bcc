"""FlightStack: one vehicle's flight software, one step per sensor sample.

The daemon (``fc --sitl``), the in-process runner (sim_bridge.inprocess), the robustness rig
(bench/rig.py), campaigns and the tests all fly through this one object; none of them copies the
step::

    control_step:   sample -> battery (every BATTERY_PERIOD_US) -> core.estimate
                           -> core.control(the commander's last setpoint, commander.control_mode)
                           -> ActuatorCommand (motors, gripper channel), echoing sample.time_us
    commander_step: commander.update(t, estimate) -> the setpoint of the next control step

:meth:`step` is the two in that order. The daemon sends the motor command between them, so the
reply to the simulator never waits for the commander: as in PX4, where the rate and attitude
controllers fly the latest setpoint the slower commander and navigator published. A command or
a mode change therefore flies from the sample after the one it was decided on (2 ms at 500 Hz;
the commander decides at most every 4 ms anyway). Faults are the exception
(:meth:`Commander.decides_first`): while a failsafe flies open loop or on dead-reckoned attitude,
and on a sample whose IMU data or estimate is unusable, the commander steps inside the control
step, before the motors, as it always did (one sample late, the blind landing drifted twice as
far). Every host flies the same order, so the daemon and the in-process runner give the same
flight.

The commander runs at most every Commander.PERIOD_US of simulated time (250 Hz); the estimator,
the controller and the mixer on every sample. GPS fixes go to :meth:`gps`; a tick of the
real-time timer without a new sample goes to :meth:`sensor_gap`.

The simulated battery (fc/battery.py, PX4 SITL's battery_simulator) is part of the stack: it
drains while armed at the rate PX4's does, from the thrust the mixer last asked for, and the
commander reads its :class:`~fc.battery.BatteryStatus` (``commander.battery``, the low-battery
failsafe) as the GCS link does (BATTERY_STATUS, SYS_STATUS).

:meth:`restart` is MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN's "reboot the autopilot" for a process that
stays up: what PX4 keeps over a reboot is kept, the rest starts again (docs/GCS.md, "Reboot").

Besides the step (docs/ROBUSTNESS.md, "Faults on the links and in the processes"):

* **failure injection** (:mod:`fc.failure`, MAV_CMD_INJECT_FAILURE): while a failure is in force,
  the sample and the GPS fix go through the injector before the core, and the motor command after
  it (:meth:`inject_failure`);
* **a new simulation** (:meth:`new_simulation`: the simulator restarted, its clock went back):
  disarmed, estimator and controller back to their initial state, the commander's simulated-time
  stamps forgotten; parameters, mission and ground-station state are kept;
* **at rest before the estimate is trusted** (:class:`RestDetector`): after a start or a new
  simulation, until the estimator has converged on samples of a vehicle at rest, a vehicle that
  moves (an fc restarted under a vehicle in the air: it falls once the new fc answers with its
  motors off) holds the estimator unaligned (so it can neither converge nor arm) and restarts its
  alignment when it comes to rest. Without it the baro zero and the GPS origin were taken in the
  air and the vehicle on the ground read z = +3 m.

The three share one flag, so the common step costs one attribute test more than the bare step.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable

from fc.airframe import Vehicle
from fc.battery import BatterySimulator, BatteryStatus
from fc.commander import Commander
from fc.core import FlightCore
from fc.failure import FailureInjector
from fc.geometry import G
from fc.messages import FIELDS_ACCEL, FIELDS_GYRO, ActuatorCommand, GpsSample, SensorSample, StateEstimate
from fc.mission import MissionStore
from fc.modes import SEV_CRITICAL, SEV_NOTICE, SEV_WARNING
from fc.params import ParamStore

BATTERY_PERIOD_US = 20_000  # the battery model runs at 50 Hz of simulated time (PX4's simulator: 100 Hz)

REST_TAU_S = 0.05  # s, low-pass of the rest detector
REST_ACC = 1.0  # m/s^2: | |f| - g | (low-passed) above this = moving (free fall is 9.8; sensor noise <= 0.05)
REST_RATE = 0.2  # rad/s: |gyro| (low-passed) above this = moving
_sqrt = math.sqrt


class RestDetector:
    """Is the vehicle at rest? From the raw IMU: the specific force's magnitude near g and the
    angular rate near zero, each low-passed (REST_TAU_S). ``update(sample, dt)`` -> moving."""

    def __init__(self) -> None:
        self.acc_lp = 0.0  # | |f| - g |, low-passed
        self.rate_lp = 0.0  # |omega|, low-passed
        self.moving = False
        self._first = True

    def update(self, s: SensorSample, dt: float) -> bool:
        f = s.fields_updated or (FIELDS_ACCEL | FIELDS_GYRO)
        if f & FIELDS_ACCEL == FIELDS_ACCEL and f & FIELDS_GYRO == FIELDS_GYRO:
            a = abs(_sqrt(s.ax * s.ax + s.ay * s.ay + s.az * s.az) - G)
            w = _sqrt(s.gx * s.gx + s.gy * s.gy + s.gz * s.gz)
            if a == a and w == w:  # NaN: no information
                if self._first:
                    self._first = False
                    self.acc_lp, self.rate_lp = a, w
                else:
                    k = dt / (REST_TAU_S + dt)
                    self.acc_lp += (a - self.acc_lp) * k
                    self.rate_lp += (w - self.rate_lp) * k
                self.moving = self.acc_lp > REST_ACC or self.rate_lp > REST_RATE
        return self.moving


class FlightStack:
    """Estimator + commander/navigator + controller chain of one vehicle (see the module docstring).

    ``clock`` is the wall clock the commander uses for what lives in real time (the data-link
    loss timer, the refusal-text rate limit); in-process hosts pass simulated time.
    """

    def __init__(self, vehicle: Vehicle, store: ParamStore, mission: MissionStore | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.vehicle = vehicle
        self.store = store
        self.clock = clock
        self.battery = BatterySimulator(store)
        self._thrust_max = vehicle.thrust_max if vehicle.thrust_max > 0.0 else 1.0
        self._bat_us = -1  # simulated time of the last battery update (-1: none yet)
        self.restarts = 0
        self._build(mission if mission is not None else MissionStore())
        self.failures = FailureInjector(store, n_motors=len(self.core.cmd.u), on_change=self._update_special,
                                        say=lambda text: self.commander.event(SEV_WARNING, text))
        self.estimator_resets = 0  # alignments restarted because the vehicle moved (statistics)
        self.new_simulations = 0
        self._start_settling()

    def _build(self, mission: MissionStore) -> None:
        before = {id(cb) for cb in self.store.listeners()}
        self.core = FlightCore(self.vehicle, self.store)
        self.commander = Commander(self.store, self.core, mission)
        self.commander.clock = self.clock
        self.commander.on_realign = self.realign
        self.commander.battery = self.battery.status
        # the parameter listeners this core and commander registered (dropped by restart())
        self._listeners = [cb for cb in self.store.listeners() if id(cb) not in before]
        self._cmd = self.core.cmd
        self._sp = self.commander.nav.sp  # the setpoint the next control step flies (the commander's last)
        self._t = -1  # simulated time of the control step the commander has not seen yet (-1: none)

    def _start_settling(self) -> None:
        """The estimate is not yet known to come from a vehicle at rest (a start, a new simulation,
        a reboot): the slow path of step() until it is."""
        self.settling = True
        self.rest = RestDetector()
        self._last_t = -1
        self._update_special()

    @property
    def est(self) -> StateEstimate:
        return self.core.est

    def _update_special(self) -> None:
        self._special = self.settling or self.failures.active

    @property
    def battery_status(self) -> BatteryStatus:
        """The battery (one object, updated in place)."""
        return self.battery.status

    def step(self, sample: SensorSample) -> ActuatorCommand:
        """One control step on one sensor sample, then the commander on its estimate (its setpoint
        flies from the next sample): :meth:`control_step` + :meth:`commander_step`. Returns the
        reused ActuatorCommand."""
        cmd = self.control_step(sample)
        self.commander_step()
        return cmd

    def control_step(self, sample: SensorSample) -> ActuatorCommand:
        """The part of a step the motor command waits for: battery (every BATTERY_PERIOD_US),
        estimate, control on the commander's last setpoint. A host that answers a simulator sends
        the command before :meth:`commander_step` (the daemon does: the commander is off the
        reply's path, as PX4's commander and navigator are off its rate controller's)."""
        if self._special:
            return self._control_special(sample)
        core = self.core
        c = self.commander
        t = sample.time_us
        if not 0 <= t - self._bat_us < BATTERY_PERIOD_US:  # 50 Hz (and at once on a new clock)
            self._battery(t)
        est = core.estimate(sample)
        self._t = t
        if c.decides_first(sample, est):  # a failsafe flies, or this sample may start one
            self.commander_step()
        cmd = core.control(self._sp, c.control_mode)
        cmd.gripper = c.gripper
        return cmd

    def commander_step(self) -> None:
        """Modes, failsafes and the navigator (Commander.update, at most every Commander.PERIOD_US)
        on the estimate of the last :meth:`control_step`: the setpoint for the next one."""
        t = self._t
        if t < 0:
            return
        self._t = -1
        est = self.core.est
        c = self.commander
        self._sp = c.update(t, est)
        if self.settling and (c.armed or (est.converged and not self.rest.moving)):
            self.settling = False  # converged at rest (or armed: the pilot's decision): done
            self._update_special()

    def _battery(self, t: int) -> None:
        """The battery model's update at simulated time ``t`` (us), from the thrust last asked for."""
        last = self._bat_us
        self._bat_us = t
        dt = (t - last) * 1e-6 if 0 <= last < t else 0.0
        self.battery.update(dt if dt < 0.1 else 0.1, self.core.wrench.thrust / self._thrust_max,
                            self.commander.control_mode.armed)

    def _control_special(self, sample: SensorSample) -> ActuatorCommand:
        """:meth:`control_step` while settling or while a failure is injected (see the module
        docstring)."""
        core = self.core
        c = self.commander
        inj = self.failures
        if inj.sensors_failed:
            sample = inj.sample(sample)
        if self.settling:
            self._settle(sample)
        t = sample.time_us
        if not 0 <= t - self._bat_us < BATTERY_PERIOD_US:
            self._battery(t)
        est = core.estimate(sample)
        self._t = t
        if c.decides_first(sample, est):
            self.commander_step()
        cmd = core.control(self._sp, c.control_mode)
        cmd.gripper = c.gripper
        if inj.motors_failed:
            return inj.motors(cmd)
        return cmd

    def _settle(self, sample: SensorSample) -> None:
        """Before the estimate is trusted: while a disarmed vehicle moves the estimator is held
        unaligned, and its alignment restarts when it comes to rest (it must align, and converge,
        on samples taken at rest)."""
        t = sample.time_us
        dt = (t - self._last_t) * 1e-6 if self._last_t >= 0 else 0.0
        self._last_t = t
        if not 0.0 < dt < 0.1:
            dt = 0.002
        was = self.rest.moving
        moving = self.rest.update(sample, dt)
        if self.commander.armed:
            return
        if moving != was:
            self.estimator_resets += 1
            self.core.reset_estimator()
            self.commander.estimator_reset("vehicle moving before the estimator converged")
            if not moving:
                self.commander.event(SEV_NOTICE, "Vehicle at rest: estimator aligning")
            else:
                self.commander.event(SEV_WARNING, "Vehicle moving before the estimator converged: "
                                                  "waiting for it to come to rest")
        elif moving:  # held unaligned while it moves: it never converges (nor arms) on a moving vehicle
            self.core.reset_estimator()

    def gps(self, fix: GpsSample) -> None:
        inj = self.failures
        if inj.sensors_failed:
            fix = inj.gps(fix)
            if fix is None:
                return
        self.core.update_gps(fix)

    def sensor_gap(self, gap_s: float, dt: float) -> ActuatorCommand | None:
        """``--realtime``: a timer tick ``gap_s`` seconds after the last sample. Returns the motors
        to send now (a dead-reckoned hold or the blind landing is flying), or None."""
        c = self.commander
        sp = c.sensor_gap(gap_s, dt)
        if sp is None:
            return None
        cmd = self.core.control(sp, c.control_mode)
        cmd.gripper = c.gripper
        if self.failures.motors_failed:
            return self.failures.motors(cmd)
        return cmd

    # -- faults (docs/ROBUSTNESS.md) ----------------------------------------------------------------
    def inject_failure(self, unit: float, ftype: float, instance: float = 0.0) -> tuple[int, str]:
        """MAV_CMD_INJECT_FAILURE: (MAV_RESULT, the STATUSTEXT to send). A STUCK sensor repeats
        what the core received last."""
        return self.failures.inject(unit, ftype, instance, self.core.sample, self.core.gps)

    def new_simulation(self, reason: str) -> None:
        """The simulator restarted (its clock went back): disarm, estimator and controller back to
        their initial state, every simulated-time stamp of the commander forgotten, injected
        failures cleared; then the estimate must converge at rest again before arming."""
        self.new_simulations += 1
        if self.failures.active:
            self.failures.clear()
        self.realign(reason, clock_restart=True)

    def realign(self, reason: str, clock_restart: bool = False) -> None:
        """The estimator starts again and must converge at rest before arming, as after a start:
        the commander no longer trusts the inertial estimate (IMU data was unusable; disarmed), or
        (``clock_restart``) a new simulation."""
        self.core.reset_estimator(clock_restart=clock_restart)
        self.commander.estimator_reset(reason, clock_restart=clock_restart)
        self._start_settling()

    def sensors_lost(self, text: str) -> None:
        """No samples for a while (the host's wall clock): the vehicle is CRITICAL until they
        return (HEARTBEAT system_status; the commander clears it at the next finite estimate)."""
        c = self.commander
        c.critical = True
        c.changed = True
        c.event(SEV_CRITICAL, text)

    def restart(self) -> None:
        """Start the flight software again, as PX4 does after MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
        (the host refuses it while armed). New: the estimator (converges again), the controller
        (the initial mass guess, ASMC_M0), the commander and navigator (disarmed, HOLD, no home
        until the next fix, failsafe history and counters cleared), the battery (a full pack).
        Kept, as PX4 keeps them in its parameter storage and dataman: the parameters (as they
        are now), the mission with its current item, the geofence and the rally points. The
        host keeps its sockets and starts a new flight log."""
        old = self.commander
        for cb in self._listeners:
            self.store.unsubscribe(cb)
        fence, rally = list(old.fence.items), list(old.rally.items)
        self._build(old.mission)
        self.commander.fence.replace(fence)
        self.commander.rally.replace(rally)
        self.battery.reset()
        self.battery.update(0.0, 0.0, armed=False)
        self._bat_us = -1
        if self.failures.active:
            self.failures.clear()
        self._start_settling()  # the new estimator converges at rest before arming, as at a start
        self.restarts += 1
