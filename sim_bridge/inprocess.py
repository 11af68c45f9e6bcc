"""In-process closed loop: the simulator's World and the very same FlightCore the daemon runs,
stepped at the scenario rate with no I/O. Used by tests, the benchmark and the figures.

The flight is scripted by the scenario: the vehicle is armed once the estimator has converged,
idles on the ground until the first ``[[setpoint]]``, then flies the setpoints (position steps in
NED; the fc's reference generator smooths them), as the SITL demo does through offboard mode. A
first setpoint with ``takeoff = true`` is flown by the navigator's TAKEOFF behaviour instead (the
MPC_TKO_SPEED climb of NAV_TAKEOFF), until the next setpoint.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fc.airframe import Vehicle
from fc.control import CONTROLLERS, controller_params
from fc.core import FlightCore
from fc.failsafe import Failsafes
from fc.flightlog import TraceRecorder
from fc.messages import Setpoint
from fc.navigator import Navigator
from fc.params import ParamStore, default_store
from sim_bridge.scenario import Scenario
from sim_bridge.world import World

OFFBOARD_MODE = 6 << 16  # PX4 custom_mode of OFFBOARD, logged as the in-process flight's mode
TRUTH_KEYS = ("t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r", "mass",
              "w1", "w2", "w3", "w4")


@dataclass
class Trace:
    """A flight's record, numpy arrays by key: ``fc`` has the flight log's keys
    (:data:`fc.flightlog.KEYS`, as ``mavlink_tools.logs.load_flight`` returns them) and ``truth``
    the simulator's CSV columns (:data:`TRUTH_KEYS`)."""

    scenario: str
    controller: str
    fc: dict = field(default_factory=dict)
    truth: dict = field(default_factory=dict)
    steps: int = 0
    wall_s: float = 0.0
    failsafes: list = field(default_factory=list)  # (t_s, name) of every failsafe that would have fired

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.wall_s if self.wall_s > 0 else 0.0


def make_store(scenario: Scenario, controller: str, overrides: dict | None = None) -> ParamStore:
    store = default_store()
    for k, v in controller_params(controller).items():  # the parameters that select it
        store.set(k, v)
    if scenario.fc.mass_guess is not None:
        store.set("ASMC_M0", scenario.fc.mass_guess)
    for k, v in (overrides or {}).items():
        store.set(k, v)
    return store


def run(scenario: Scenario, controller: str | None = None, duration_s: float | None = None,
        record: bool = True, believed: Vehicle | None = None, params: dict | None = None,
        name: str = "") -> Trace:
    """Fly one scenario in-process. ``believed`` is the vehicle model the fc uses (default: the
    scenario's ``[fc.airframe]``, else Table I with the scenario's geometry: the fc knows its frame,
    not its true mass). The failsafe detectors of fc/failsafe.py watch every flying step (they do
    not act: there is no commander here); ``Trace.failsafes`` lists what would have fired
    (recorded flights only)."""
    controller = controller or scenario.fc.controller or "asmc"
    world = World(scenario)
    store = make_store(scenario, controller, params)
    vehicle = believed or scenario.fc.airframe or Vehicle(geometry=scenario.vehicle.geometry)
    core = FlightCore(vehicle, store)
    fs = Failsafes(store)  # watched, not acted on: the bench reports any failsafe that would fire
    dt_us = int(round(1e6 / scenario.rate_hz))
    n_steps = int(round((duration_s if duration_s is not None else scenario.duration_s) * scenario.rate_hz))
    sps = sorted(scenario.setpoints, key=lambda s: s.t)
    sp = Setpoint(idle=True)
    next_sp = 0
    rec = TraceRecorder()
    truth_rows: list = []
    armed = False
    failsafes: list = []
    nav = None  # the navigator, while a take-off setpoint is being flown
    sample = world.first_sample()
    t0 = time.perf_counter()
    for _ in range(n_steps):
        est = core.estimate(sample)
        gps = world.gps_due()
        if gps is not None:
            core.update_gps(gps)
        t_s = sample.time_us * 1e-6
        if not armed and est.converged:
            armed = True
        while next_sp < len(sps) and sps[next_sp].t <= t_s:
            s = sps[next_sp]
            sp = Setpoint(x=s.x, y=s.y, z=s.z, yaw=s.yaw_rad)
            nav = None
            if s.takeoff:  # as NAV_TAKEOFF: the navigator's TAKEOFF climb (MPC_TKO_SPEED ramp)
                nav = Navigator(store)
                nav.takeoff(est, s.z, s.yaw_rad)
            next_sp += 1
        if nav is not None:
            sp = nav.update(core.dt, est)
        cmd = core.control(sp, armed)
        if record and core.flying:  # (frozen-IMU detection off: a noise-free hover repeats samples)
            fsn = fs.imu_step(sample, core.dt, clearly_airborne=False) or fs.estimator_step(core, est, core.dt)
            if fsn:
                failsafes.append((t_s, fsn))
        if record:
            rec.log_step(core, OFFBOARD_MODE, armed, sample.time_us)
            truth_rows.append(world.truth_row())
        sample = world.step(cmd.u, cmd.gripper)
    wall = time.perf_counter() - t0
    tr = Trace(scenario=name, controller=controller, steps=n_steps, wall_s=wall, failsafes=failsafes)
    if record and rec.rows:
        tr.fc = rec.to_dict()
        b = np.asarray(truth_rows, dtype=float)
        tr.truth = {k: b[:, i] for i, k in enumerate(TRUTH_KEYS)}
    return tr

