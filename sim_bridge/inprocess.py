"""In-process closed loop: the simulator's World and the very same FlightStack the daemon runs
(estimator, commander, controller), stepped at the scenario rate with no I/O. Used by tests, the
benchmark, the figures and campaigns.

The flight is scripted by the scenario's ``[[setpoint]]`` list, flown as a ground station flies
offboard through the commander (:class:`OffboardScript`, what `make demo` does over MAVLink): at the
first setpoint's time (or as soon as the vehicle is armable, if later) it streams position
setpoints at 20 Hz (MAVSDK's rate), switches to OFFBOARD and arms; the commander takes off when
the setpoint is above the vehicle. A first setpoint with ``takeoff = true`` is flown as a
ground station's take-off instead (NAV_TAKEOFF to its altitude, the navigator's MPC_TKO_SPEED
climb), and the setpoints after it in OFFBOARD again. GPS fixes reach the fc before the sample of
the same time, as sim-bridge sends them. Everything the commander does, failsafes included, is
part of the flight (``Trace.failsafes``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fc.airframe import Vehicle
from fc.control import CONTROLLERS, controller_params  # noqa: F401 - CONTROLLERS: the names, re-exported
from fc.flightlog import TraceRecorder
from fc.modes import ACCEPTED, MODES
from fc.params import ParamStore
from fc.registry import default_store
from fc.stack import FlightStack
from sim_bridge.scenario import Scenario
from sim_bridge.world import World

SETPOINT_PERIOD_US = 50_000  # offboard setpoints at 20 Hz (MAVSDK)
FRAME_LOCAL_NED = 1
POS_YAW_MASK = 0b100111111000  # type_mask: position + yaw (MAVSDK's set_position_ned: 2552)
POS_MASK = POS_YAW_MASK | 0b10000000000  # position only: yaw ignored (heading held)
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
    failsafes: list = field(default_factory=list)  # (t_s, name) of every failsafe that fired

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.wall_s if self.wall_s > 0 else 0.0


class OffboardScript:
    """A scripted ground station flying a scenario's setpoints in OFFBOARD through the commander's
    public API (the same calls fc/links/gcs makes for SET_POSITION_TARGET_LOCAL_NED, DO_SET_MODE,
    ARM_DISARM)."""

    def __init__(self, commander, setpoints):
        self.c = commander
        self.sps = sorted(setpoints, key=lambda s: s.t)
        self.k = -1  # index of the setpoint in force
        self.next_us = 0
        self.started = False

    def update(self, now_us: int) -> None:
        sps = self.sps
        t_s = now_us * 1e-6
        k = self.k
        while k + 1 < len(sps) and sps[k + 1].t <= t_s:
            k += 1
        if k < 0:
            return
        changed = k != self.k
        self.k = k
        c = self.c
        if not self.started and not c.armable:
            return  # wait until the vehicle can arm (setpoints then start at once)
        s = sps[k]
        if s.takeoff:  # a ground station's take-off (NAV_TAKEOFF, p7 AMSL), then armed
            if not self.started and c.home is not None:
                if c.takeoff(c.home.alt + (c.home.z - s.z), now_us)[0] == ACCEPTED and c.arm(now_us)[0] == ACCEPTED:
                    self.started = True
            return
        if changed or now_us >= self.next_us:
            yaw = s.yaw_rad
            c.offboard_setpoint(now_us, FRAME_LOCAL_NED, POS_YAW_MASK if yaw == yaw else POS_MASK,
                                s.x, s.y, s.z, 0.0, 0.0, 0.0, yaw, 0.0)
            self.next_us = now_us + SETPOINT_PERIOD_US
        main, sub = MODES["OFFBOARD"]
        if not self.started:
            if c.set_mode(main, sub, now_us)[0] == ACCEPTED and c.arm(now_us)[0] == ACCEPTED:
                self.started = True
        elif changed and not c.is_mode("OFFBOARD"):  # after a take-off setpoint
            c.set_mode(main, sub, now_us)


def make_store(scenario: Scenario, controller: str, overrides: dict | None = None) -> ParamStore:
    """The fc's parameters for a flight: the controller's preset (fc.control.CONTROLLERS), the
    scenario's mass guess, then ``overrides``."""
    store = default_store()
    for k, v in controller_params(controller).items():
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
    scenario's ``[fc.airframe]``, else Table I with the scenario's geometry: the fc knows its
    frame, not its true mass)."""
    controller = controller or scenario.fc.controller or "asmc"
    world = World(scenario)
    store = make_store(scenario, controller, params)
    vehicle = believed or scenario.fc.airframe or Vehicle(geometry=scenario.vehicle.geometry)
    stack = FlightStack(vehicle, store, clock=lambda: world.time_us * 1e-6)
    core, c = stack.core, stack.commander
    pilot = OffboardScript(c, scenario.setpoints)
    n_steps = int(round((duration_s if duration_s is not None else scenario.duration_s) * scenario.rate_hz))
    rec = TraceRecorder()
    truth_rows: list = []
    sample = world.first_sample()
    t0 = time.perf_counter()
    for _ in range(n_steps):
        gps = world.gps_due()
        if gps is not None:
            stack.gps(gps)
        cmd = stack.step(sample)
        if record:
            rec.log_step(core, c.custom_mode, c.armed, sample.time_us)
            truth_rows.append(world.truth_row())
        pilot.update(sample.time_us)
        sample = world.step(cmd.u, cmd.gripper)
    wall = time.perf_counter() - t0
    fired = [(r["t_us"] * 1e-6, r["name"]) for r in c.fs.history]
    tr = Trace(scenario=name, controller=controller, steps=n_steps, wall_s=wall, failsafes=fired)
    if record and rec.rows:
        tr.fc = rec.to_dict()
        b = np.asarray(truth_rows, dtype=float)
        tr.truth = {k: b[:, i] for i, k in enumerate(TRUTH_KEYS)}
    return tr



def core_steps_per_s(scenario: Scenario, duration_s: float = 20.0, controller: str = "asmc") -> float:
    """The bare loop: plant + sensors + estimator + controller + mixer (FlightCore), with the
    scenario's setpoints handed straight to the core (armed once the estimator has converged) and
    no commander, ground-station link or logging. A speed reference (bench: ``core_steps_per_s``),
    not a flight anyone flies: the full stack is :func:`run`."""
    from fc.core import FlightCore
    from fc.messages import ControlMode, Setpoint

    world = World(scenario)
    core = FlightCore(scenario.fc.airframe or Vehicle(geometry=scenario.vehicle.geometry),
                      make_store(scenario, controller))
    mode = ControlMode()
    sps = sorted(scenario.setpoints, key=lambda s: s.t)
    sp = Setpoint(idle=True)
    k = 0
    n = int(round(duration_s * scenario.rate_hz))
    sample = world.first_sample()
    t0 = time.perf_counter()
    for _ in range(n):
        gps = world.gps_due()
        if gps is not None:
            core.update_gps(gps)
        est = core.estimate(sample)
        if not mode.armed and est.converged:
            mode.armed = True
        while k < len(sps) and sps[k].t * 1e6 <= sample.time_us:
            s = sps[k]
            sp = Setpoint(x=s.x, y=s.y, z=s.z, yaw=s.yaw_rad)
            k += 1
        cmd = core.control(sp, mode)
        sample = world.step(cmd.u, cmd.gripper)
    return n / (time.perf_counter() - t0)
