"""FlightStack: one vehicle's flight software, one step per sensor sample.

The daemon (``fc --sitl``), the in-process runner (sim_bridge.inprocess), the robustness rig
(bench/rig.py), campaigns and the tests all fly through this one object; none of them copies the
step::

    sample -> core.estimate -> commander.update -> core.control(sp, commander.control_mode)
           -> ActuatorCommand (motors, gripper channel), echoing sample.time_us

The commander runs at most every Commander.PERIOD_US of simulated time (250 Hz); the estimator,
the controller and the mixer on every sample. GPS fixes go to :meth:`gps`; a tick of the
real-time timer without a new sample goes to :meth:`sensor_gap`.
"""
from __future__ import annotations

import time
from collections.abc import Callable

from fc.airframe import Vehicle
from fc.commander import Commander
from fc.core import FlightCore
from fc.messages import ActuatorCommand, GpsSample, SensorSample, StateEstimate
from fc.mission import MissionStore
from fc.params import ParamStore


class FlightStack:
    """Estimator + commander/navigator + controller chain of one vehicle (see the module docstring).

    ``clock`` is the wall clock the commander uses for what lives in real time (the data-link
    loss timer, the refusal-text rate limit); in-process hosts pass simulated time.
    """

    def __init__(self, vehicle: Vehicle, store: ParamStore, mission: MissionStore | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.vehicle = vehicle
        self.store = store
        self.core = FlightCore(vehicle, store)
        self.commander = Commander(store, self.core, mission)
        self.commander.clock = clock
        self._cmd = self.core.cmd

    @property
    def est(self) -> StateEstimate:
        return self.core.est

    def step(self, sample: SensorSample) -> ActuatorCommand:
        """One control step on one sensor sample. Returns the reused ActuatorCommand."""
        core = self.core
        c = self.commander
        est = core.estimate(sample)
        sp = c.update(sample.time_us, est)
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
