"""The simulated world: plant + sensors + scheduled events + payload/gripper, one step at a time.

Used by every host (HIL bridge, in-process loop, bench, tests)::

    world = World(load_scenario("scenarios/mass_change.toml"))
    sample = world.first_sample()            # t = 0
    while ...:
        gps = world.gps_due()                # GpsSample or None (10 Hz)
        sample = world.step(u, gripper)      # one physics step of 1 / rate_hz

Time: ``time_us = round(k * 1e6 / rate_hz)`` after k steps (integer microseconds, starts at 0, only
increases); the plant always integrates exactly ``1 / rate_hz``. Events with ``t <= time`` are
applied at the start of the step that begins at that time.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

from fc.messages import GpsSample, SensorSample
from sim_bridge.dynamics import Plant
from sim_bridge.scenario import Event, Scenario
from sim_bridge.sensors import SensorSuite
from sim_bridge.turbulence import DrydenGusts

TRUTH_HEADER = "t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,mass,w1,w2,w3,w4"
_EPS_S = 1e-9  # event-time tolerance, s


class World:
    """The true world of one scenario. ``step`` is the hot path (one reused SensorSample)."""

    TRUTH_HEADER = TRUTH_HEADER  # the SPEC CSV header of truth_row()

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.rate_hz = float(scenario.rate_hz)
        self.dt_s = 1.0 / self.rate_hz
        self.steps = 0
        self.time_us = 0
        self.plant = Plant(scenario.vehicle, scenario.cg)
        self.plant.drag_coeff = scenario.environment.drag
        env = scenario.environment
        self.gusts = None  # Dryden turbulence ([environment] turbulence), added to the wind every step
        if any(sg > 0.0 for sg in env.turbulence):
            self.gusts = DrydenGusts(env.turbulence, env.turbulence_length, env.wind_ned,
                                     1.0 / float(scenario.rate_hz), scenario.seed)
        self._wind_base = [0.0, 0.0, 0.0]
        h = scenario.home
        self.sensors = SensorSuite(scenario.noise, scenario.seed, h.lat_deg, h.lon_deg, h.alt_m,
                                   scenario.sensors)
        self.airframe_mass = scenario.vehicle.mass  # kg, without payload
        self.payload_mass = scenario.payload_mass  # kg
        self.payload_attached = True  # the payload starts attached (SPEC channel 8)
        self._events: list[Event] = list(scenario.events)  # sorted by t
        self._next_event = 0
        self._steady_force = [0.0, 0.0, 0.0]
        self._steady_wind = list(scenario.environment.wind_ned)
        self._transients: list[tuple[float, str, tuple[float, float, float]]] = []  # (t_end, kind, vec)
        self._next_change_s = self._events[0].t if self._events else math.inf
        self._sample = SensorSample()
        self._w_cmd = [0.0, 0.0, 0.0, 0.0]
        self._w_max = scenario.vehicle.w_max
        self._update_mass()
        self._update_env()
        self._apply_due(0.0)

    # -- ground truth ---------------------------------------------------------------------------
    @property
    def mass(self) -> float:
        """True total mass, kg (airframe + payload while attached)."""
        return self.plant.mass

    @property
    def truth(self) -> Plant:
        """The plant: ground-truth state as plain attributes (NED / FRD)."""
        return self.plant

    @property
    def time_s(self) -> float:
        return self.steps * self.dt_s

    def truth_row(self) -> tuple:
        """Ground truth in SPEC CSV order (:data:`TRUTH_HEADER`): s, m, m/s, rad, rad/s, kg, rad/s."""
        pl = self.plant
        roll, pitch, yaw = pl.euler()
        w = pl.w
        return (self.time_us * 1e-6, pl.x, pl.y, pl.z, pl.vx, pl.vy, pl.vz, roll, pitch, yaw,
                pl.p, pl.q, pl.r, pl.mass, w[0], w[1], w[2], w[3])

    # -- stepping -------------------------------------------------------------------------------
    def first_sample(self) -> SensorSample:
        """The sensor sample at the current time without stepping (t = 0 at start)."""
        return self.sensors.sample(self.plant, self.time_us, self._sample)

    def step(self, u: Sequence[float], gripper: float = 0.0) -> SensorSample:
        """One physics step of 1/rate_hz with motor commands u (4 x 0..1; NaN -> 0, clamped) and the
        gripper channel (+1 release, -1 grab, 0 no change). Returns the new (reused) sample."""
        if gripper > 0.5:
            if self.payload_attached:
                self.payload_attached = False
                self._update_mass()
        elif gripper < -0.5:
            if not self.payload_attached:
                self.payload_attached = True
                self._update_mass()
        t = self.steps * self.dt_s
        if t + _EPS_S >= self._next_change_s:
            self._apply_due(t)
        wm = self._w_max
        c = self._w_cmd
        # the plant clamps rotor commands to [0, w_max] and maps NaN to 0
        c[0], c[1], c[2], c[3] = u[0] * wm, u[1] * wm, u[2] * wm, u[3] * wm
        gu = self.gusts
        if gu is not None:
            g = gu.step()
            wb = self._wind_base
            wp = self.plant.wind_ned
            wp[0] = wb[0] + g[0]
            wp[1] = wb[1] + g[1]
            wp[2] = wb[2] + g[2]
        self.plant.step(self.dt_s, c)
        self.steps += 1
        self.time_us = round(self.steps * 1e6 / self.rate_hz)
        return self.sensors.sample(self.plant, self.time_us, self._sample)

    def gps_due(self) -> GpsSample | None:
        """A GPS fix if one is due at the current time (10 Hz by default), else None."""
        return self.sensors.gps(self.plant, self.time_us)

    # -- events ---------------------------------------------------------------------------------
    def _apply_due(self, t: float) -> None:
        """Start events whose time has come, end transients whose duration is over."""
        evs = self._events
        changed_env = False
        while self._next_event < len(evs) and evs[self._next_event].t <= t + _EPS_S:
            ev = evs[self._next_event]
            self._next_event += 1
            if ev.mass is not None:
                self.airframe_mass = ev.mass
                self._update_mass()
            if ev.motor_efficiency is not None:
                self.plant.set_motor_efficiency(ev.motor_efficiency)
            if ev.motor is not None:
                eff = list(self.plant.motor_efficiency)
                eff[ev.motor - 1] = ev.efficiency
                self.plant.set_motor_efficiency(eff)
            for kind, vec in (("force", ev.force_ned), ("wind", ev.wind_ned)):
                if vec is None:
                    continue
                changed_env = True
                if ev.duration is None:
                    steady = self._steady_force if kind == "force" else self._steady_wind
                    steady[:] = vec
                else:
                    self._transients.append((ev.t + ev.duration, kind, vec))
        n_before = len(self._transients)
        self._transients = [tr for tr in self._transients if tr[0] > t + _EPS_S]
        if changed_env or len(self._transients) != n_before:
            self._update_env()
        nxt = evs[self._next_event].t if self._next_event < len(evs) else math.inf
        for tr in self._transients:
            nxt = min(nxt, tr[0])
        self._next_change_s = nxt

    def _update_env(self) -> None:
        f = list(self._steady_force)
        w = list(self._steady_wind)
        for _, kind, vec in self._transients:
            tgt = f if kind == "force" else w
            for i in range(3):
                tgt[i] += vec[i]
        self.plant.ext_force_ned[:] = f
        self.plant.wind_ned[:] = w
        self._wind_base[:] = w
        if self.gusts is not None:
            self.gusts.set_mean_wind(w)

    def _update_mass(self) -> None:
        self.plant.mass = self.airframe_mass + (self.payload_mass if self.payload_attached else 0.0)
