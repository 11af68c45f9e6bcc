"""FlightStack: one vehicle's flight software, one step per sensor sample.

The daemon (``fc --sitl``), the in-process runner (sim_bridge.inprocess), the robustness rig
(bench/rig.py), campaigns and the tests all fly through this one object; none of them copies the
step::

    sample -> battery (every BATTERY_PERIOD_US) -> core.estimate -> commander.update
           -> core.control(sp, commander.control_mode)
           -> ActuatorCommand (motors, gripper channel), echoing sample.time_us

The commander runs at most every Commander.PERIOD_US of simulated time (250 Hz); the estimator,
the controller and the mixer on every sample. GPS fixes go to :meth:`gps`; a tick of the
real-time timer without a new sample goes to :meth:`sensor_gap`.

The simulated battery (fc/battery.py, PX4 SITL's battery_simulator) is part of the stack: it
drains while armed at the rate PX4's does, from the thrust the mixer last asked for, and the
commander reads its :class:`~fc.battery.BatteryStatus` (``commander.battery``, the low-battery
failsafe) as the GCS link does (BATTERY_STATUS, SYS_STATUS).

:meth:`restart` is MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN's "reboot the autopilot" for a process that
stays up: what PX4 keeps over a reboot is kept, the rest starts again (docs/GCS.md, "Reboot").
"""
from __future__ import annotations

import time
from collections.abc import Callable

from fc.airframe import Vehicle
from fc.battery import BatterySimulator, BatteryStatus
from fc.commander import Commander
from fc.core import FlightCore
from fc.messages import ActuatorCommand, GpsSample, SensorSample, StateEstimate
from fc.mission import MissionStore
from fc.params import ParamStore

BATTERY_PERIOD_US = 20_000  # the battery model runs at 50 Hz of simulated time (PX4's simulator: 100 Hz)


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

    def _build(self, mission: MissionStore) -> None:
        before = {id(cb) for cb in self.store.listeners()}
        self.core = FlightCore(self.vehicle, self.store)
        self.commander = Commander(self.store, self.core, mission)
        self.commander.clock = self.clock
        self.commander.battery = self.battery.status
        # the parameter listeners this core and commander registered (dropped by restart())
        self._listeners = [cb for cb in self.store.listeners() if id(cb) not in before]
        self._cmd = self.core.cmd

    @property
    def est(self) -> StateEstimate:
        return self.core.est

    @property
    def battery_status(self) -> BatteryStatus:
        """The battery (one object, updated in place)."""
        return self.battery.status

    def step(self, sample: SensorSample) -> ActuatorCommand:
        """One control step on one sensor sample. Returns the reused ActuatorCommand."""
        core = self.core
        c = self.commander
        t = sample.time_us
        last = self._bat_us
        if not 0 <= t - last < BATTERY_PERIOD_US:  # 50 Hz (and at once on a new clock)
            self._bat_us = t
            dt = (t - last) * 1e-6 if 0 <= last < t else 0.0
            self.battery.update(dt if dt < 0.1 else 0.1, core.wrench.thrust / self._thrust_max, c.control_mode.armed)
        est = core.estimate(sample)
        sp = c.update(t, est)
        cmd = core.control(sp, c.control_mode)
        cmd.gripper = c.gripper
        return cmd

    def gps(self, fix: GpsSample) -> None:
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
        return cmd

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
        self.restarts += 1
