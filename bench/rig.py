"""In-process vehicle for robustness tests and `make robust`: the simulator's World and the fc's own
FlightStack (estimator, commander, controller), stepped as ``fc/daemon.py`` steps it per
HIL_SENSOR, with no sockets. The ground-station side is the Commander's API (what fc/links/gcs
calls).

Hooks for hostile sensors: ``corrupt(sample) -> sample`` changes what the fc sees (the simulator's
truth is untouched); ``drop`` (a predicate on simulated time) withholds samples as a silent
simulator would in ``--realtime`` mode: the world keeps integrating with the last motor command and
the fc runs ``FlightStack.sensor_gap`` on its timer, as the real-time daemon does.

Every time is simulated; the commander's wall clock (data-link loss) follows simulated time here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from fc.airframe import Vehicle
from fc.geometry import tilt_from_quat
from fc.messages import SensorSample
from fc.registry import default_store
from fc.stack import FlightStack
from sim_bridge.scenario import Event, Scenario, load_scenario
from sim_bridge.world import World


@dataclass
class Track:
    """Ground truth and fc state sampled every ``every`` steps."""

    t: list = field(default_factory=list)
    alt: list = field(default_factory=list)  # true altitude, z up
    tilt_deg: list = field(default_factory=list)
    dist: list = field(default_factory=list)  # horizontal distance from the start, m
    armed: list = field(default_factory=list)
    mode: list = field(default_factory=list)
    u_max: list = field(default_factory=list)


class Rig:
    def __init__(self, scenario: Scenario | str, params: dict | None = None, believed: Vehicle | None = None):
        if isinstance(scenario, str):
            scenario = load_scenario(scenario)
        self.scenario = scenario
        self.world = World(scenario)
        self.store = default_store()
        if scenario.fc.mass_guess is not None:
            self.store.set("ASMC_M0", scenario.fc.mass_guess)
        for k, v in (params or {}).items():
            self.store.set(k, v)
        self.vehicle = believed or Vehicle(geometry=scenario.vehicle.geometry)
        self.stack = FlightStack(self.vehicle, self.store, clock=lambda: self.world.time_us * 1e-6)
        self.core = self.stack.core
        self.c = self.stack.commander
        self.sample = self.world.first_sample()
        self.u = [0.0, 0.0, 0.0, 0.0]
        self.gripper = 0.0
        self.dt = 1.0 / scenario.rate_hz
        self.corrupt = None  # sample -> sample (what the fc sees)
        self.drop = None  # t_s -> bool: withhold this sample (a silent simulator, real-time mode)
        self.gps_drop = None  # t_s -> bool: withhold this GPS fix
        self.track = Track()
        self.every = max(1, int(round(scenario.rate_hz / 50)))  # 50 Hz tracking
        self.steps = 0
        self.fc_steps = 0
        self._gap = 0.0
        self._x0 = self._y0 = 0.0
        self._fake = SensorSample()

    # -- the daemon's step -----------------------------------------------------------------------
    def step(self) -> None:
        w = self.world
        gps = w.gps_due()
        t_s = w.time_us * 1e-6
        stack = self.stack
        if self.drop is not None and self.drop(t_s):
            self._gap += self.dt
            cmd = stack.sensor_gap(self._gap, self.dt)  # the real-time timer tick without a sample
            if cmd is not None:
                self.u[:] = cmd.u
        else:
            self._gap = 0.0
            if gps is not None and not (self.gps_drop is not None and self.gps_drop(t_s)):
                stack.gps(gps)
            s = self.sample
            if self.corrupt is not None:
                f = self._fake
                for k in SensorSample.__slots__:
                    setattr(f, k, getattr(s, k))
                s = self.corrupt(f)
            cmd = stack.step(s)
            self.u[:] = cmd.u
            self.gripper = cmd.gripper
            self.fc_steps += 1
        self.sample = w.step(self.u, self.gripper)
        self.steps += 1
        if self.steps % self.every == 0:
            self._record()

    def _record(self) -> None:
        p = self.world.truth
        tr = self.track
        tr.t.append(self.world.time_us * 1e-6)
        tr.alt.append(-p.z)
        tr.tilt_deg.append(math.degrees(tilt_from_quat(p.qw, p.qx, p.qy, p.qz)))
        tr.dist.append(math.hypot(p.x - self._x0, p.y - self._y0))
        tr.armed.append(self.c.armed)
        tr.mode.append(self.c.mode)
        tr.u_max.append(max(self.u))

    def run(self, seconds: float, until=None) -> bool:
        """Step ``seconds`` of simulated time, or until ``until()`` (then True)."""
        n = int(round(seconds / self.dt))
        for _ in range(n):
            self.step()
            if until is not None and until():
                return True
        return until is None

    # -- flights ---------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.world.time_us * 1e-6

    @property
    def alt(self) -> float:
        return -self.world.truth.z

    def texts(self) -> list[str]:
        return [t for _, t in self.c.events]

    def take_off(self, alt: float = 1.0, settle_s: float = 3.0) -> None:
        """Arm when armable, take off to ``alt`` m and hold ``settle_s``; raises if it cannot."""
        c = self.c
        if not self.run(20.0, lambda: c.armable):
            raise RuntimeError("never armable: " + "; ".join(self.texts()[-5:]))
        r, why = c.arm(c.now_us)
        if r != 0:
            raise RuntimeError(f"arming refused: {why}")
        p = self.world.truth
        self._x0, self._y0 = p.x, p.y
        r, why = c.takeoff(c.home.alt + alt, c.now_us)  # p7 AMSL, as PX4
        if r != 0:
            raise RuntimeError(f"take-off refused: {why}")
        if not self.run(30.0, lambda: c.mode == "HOLD" and c.in_air):
            raise RuntimeError("take-off did not complete: " + "; ".join(self.texts()[-5:]))
        self.run(settle_s)

    def landed_disarmed(self) -> bool:
        return not self.c.armed and self.alt < 0.05


def hover_scenario(path: str, duration_s: float = 120.0, events: tuple = (), **kw) -> Scenario:
    """The robustness base scenario with extra events (dataclasses.replace, no file per variant)."""
    sc = load_scenario(path)
    evs = tuple(sorted(tuple(sc.events) + tuple(events), key=lambda e: e.t))
    return replace(sc, duration_s=duration_s, events=evs, setpoints=(), **kw)


__all__ = ["Event", "Rig", "Track", "hover_scenario"]
