"""A stand-in vehicle for ground-station tests: the real Commander + GcsServer on a kinematic plant.

No estimator, no controller, no simulator process: ``KinematicCore`` moves its StateEstimate toward
the setpoint with a first-order velocity loop and a ground at z = 0, and models a mass estimate
that converges to the true mass (a payload of ``payload_kg`` is dropped on gripper release). This
tests the link, the commander and the navigator against real MAVSDK / MAVProxy / pymavlink
clients quickly and deterministically; the full stack (sim-bridge + fc --sitl) is tested too.

Run as a process:  python tests/gcs_harness.py --gcs 127.0.0.1:14550 [--speed 1] [--duration 60]
"""
from __future__ import annotations

import argparse
import math
import os
import select
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fc.airframe import G, Vehicle  # noqa: E402
from fc.commander import Commander  # noqa: E402
from fc.messages import ControllerStatus, EstimatorStatus, GpsSample, SensorSample, StateEstimate, Wrench  # noqa: E402
from fc.mission import LocalFrame  # noqa: E402
from fc.nav_params import PARAMS as NAV_PARAMS  # noqa: E402
from fc.params import ParamDef, ParamStore  # noqa: E402

LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0  # PX4 SITL's default home (Zurich)

EXTRA_PARAMS = [
    ParamDef("ASMC_M0", 0.486, 0.1, 3.0, "kg", "initial mass guess (harness)"),
    ParamDef("ASMC_GAMMA", 0.03, 0.0, 1.0, "", "mass adaptation gain (harness)"),
]


def make_store() -> ParamStore:
    return ParamStore(list(NAV_PARAMS) + EXTRA_PARAMS)


class KinematicCore:
    """A stand-in for FlightCore behind the commander's and the link's typed doors
    (fc.commander.VehicleCore, fc.links.gcs.Telemetry): .est, .sample, .gps, .vehicle,
    controller_status() (thrust: hover in the air, 20 % of hover once the ground carries the
    weight, as the real controller's thrust falls at touchdown; the land detector needs it) and
    estimator_status() (origin; health from the ``healthy`` dict, which tests edit: a missing key
    follows the estimate's validity)."""

    def __init__(self, store, mass: float = 0.486, payload_kg: float = 0.0, tau_mass_s: float = 1.5,
                 valid_after_s: float = 0.0):
        self.store = store
        self.est = StateEstimate()
        self.sample = SensorSample(az=-G, fields_updated=0b111111)
        self.frame = LocalFrame(LAT0, LON0, ALT0)
        self.gps = GpsSample(lat_deg=LAT0, lon_deg=LON0, alt_m=ALT0, eph_m=0.5, epv_m=0.8)
        self.healthy = {"gyro": True, "accel": True, "mag": True, "baro": True, "gps": True}
        self.mass = mass
        self.payload = payload_kg
        self.true_mass = mass + payload_kg
        self.mass_hat = store.get("ASMC_M0") if "ASMC_M0" in store else mass
        self.tau_mass = tau_mass_s
        self.valid_after_us = int(valid_after_s * 1e6)
        self.gripper_seen = 0.0
        self.t_us = 0
        self.vehicle = Vehicle(mass=mass)
        self.wrench = Wrench()
        self._ctl = ControllerStatus(thrust_max_n=self.vehicle.thrust_max, has_mass_estimate=True)
        self._est_status = EstimatorStatus(origin=(LAT0, LON0, ALT0))

    def controller_status(self) -> ControllerStatus:
        st = self._ctl
        st.thrust_n = st.demand_n = self.wrench.thrust
        st.mass_hat = self.mass_hat
        st.hover_thrust_n = self.true_mass * G
        return st

    def thrust_and_hover_n(self) -> tuple[float, float]:
        return self.wrench.thrust, self.true_mass * G

    def estimator_status(self) -> EstimatorStatus:
        s = self._est_status
        e = self.est
        h = self.healthy
        s.gyro_ok = h.get("gyro", e.attitude_valid)
        s.accel_ok = h.get("accel", e.attitude_valid)
        s.mag_ok = h.get("mag", e.attitude_valid)
        s.baro_ok = h.get("baro", e.alt_valid)
        s.gps_ok = h.get("gps", e.pos_valid)
        return s

    def step(self, now_us: int, sp, armed: bool, gripper: float) -> StateEstimate:
        e = self.est
        dt = 0.0 if self.t_us == 0 else (now_us - self.t_us) * 1e-6
        self.t_us = now_us
        e.time_us = now_us
        smp = self.sample  # an IMU sample that is never bit-identical to the last (not frozen)
        smp.time_us = now_us
        smp.ax = 1e-6 * ((now_us // 1000) % 97)
        ok = now_us >= self.valid_after_us
        e.attitude_valid = e.alt_valid = e.pos_valid = e.converged = ok
        if gripper > 0 and self.payload > 0:  # release
            self.payload = 0.0
            self.true_mass = self.mass
        if gripper != self.gripper_seen:
            self.gripper_seen = gripper
        flying = armed and not sp.idle
        if flying:
            kp, vmax, vzmax = 2.0, 3.0, 2.0
            cmd = []
            for pos, vel_ff, cur in ((sp.x, sp.vx, e.x), (sp.y, sp.vy, e.y), (sp.z, sp.vz, e.z)):
                v = 0.0
                if math.isfinite(pos):
                    v = kp * (pos - cur) + (vel_ff if math.isfinite(vel_ff) else 0.0)
                elif math.isfinite(vel_ff):
                    v = vel_ff
                cmd.append(v)
            h = math.hypot(cmd[0], cmd[1])
            if h > vmax:
                cmd[0] *= vmax / h
                cmd[1] *= vmax / h
            cmd[2] = max(-vzmax, min(vzmax, cmd[2]))
            a = min(1.0, dt / 0.15) if dt > 0 else 0.0  # first-order velocity response
            e.vx += (cmd[0] - e.vx) * a
            e.vy += (cmd[1] - e.vy) * a
            e.vz += (cmd[2] - e.vz) * a
            if math.isfinite(sp.yaw):
                err = (sp.yaw - e.yaw + math.pi) % (2 * math.pi) - math.pi
                e.r = max(-1.0, min(1.0, 2.0 * err))
                e.yaw = (e.yaw + e.r * dt + math.pi) % (2 * math.pi) - math.pi
            # the mass estimate converges to the truth while flying
            self.mass_hat += (self.true_mass - self.mass_hat) * min(1.0, dt / self.tau_mass)
        else:
            e.vx = e.vy = 0.0
            e.vz = 0.0 if e.z >= -1e-3 else 1.0  # falls slowly if disarmed in the air
            e.r = 0.0
        e.x += e.vx * dt
        e.y += e.vy * dt
        e.z += e.vz * dt
        on_ground = e.z >= 0.0
        if e.z > 0.0:  # the ground
            e.z = 0.0
            e.vz = 0.0
            e.vx = e.vy = 0.0
        hover = self.true_mass * G
        self.wrench.thrust = (0.2 * hover if on_ground else hover) if flying else 0.0
        lat, lon, alt = self.frame.to_global(e.x, e.y, e.z)
        g = self.gps
        g.time_us, g.lat_deg, g.lon_deg, g.alt_m = now_us, lat, lon, alt
        g.vn, g.ve, g.vd = e.vx, e.vy, e.vz
        return e


class Harness:
    """Commander + GcsServer + KinematicCore, stepped at ``rate_hz`` of simulated time."""

    def __init__(self, endpoints, rate_hz: float = 250.0, payload_kg: float = 0.0, store=None, **core_kw):
        from fc.links.gcs import GcsServer

        self.store = store or make_store()
        self.core = KinematicCore(self.store, payload_kg=payload_kg, **core_kw)
        self.commander = Commander(self.store, self.core)
        self.gcs = GcsServer(endpoints, self.commander, self.store, self.core)
        self.dt_us = int(1e6 / rate_hz)
        self.now_us = 0
        self.sp = None

    def step(self) -> None:
        self.now_us += self.dt_us
        c = self.commander
        sp = c.update(self.now_us, self.core.est)
        self.sp = sp
        self.core.step(self.now_us, sp, c.armed, c.gripper)
        self.gcs.tick(self.now_us)

    def poll(self, timeout: float = 0.0) -> None:
        fds = self.gcs.fileno()
        r, _, _ = select.select(fds, [], [], timeout)
        if r:
            self.gcs.poll(self.now_us)

    def run_for(self, sim_s: float, speed: float = 0.0) -> None:
        """Step ``sim_s`` seconds of simulated time, paced at ``speed`` x real time (0: no pacing)."""
        end = self.now_us + int(sim_s * 1e6)
        wall0, sim0 = time.monotonic(), self.now_us
        while self.now_us < end:
            self.step()
            if speed > 0:
                ahead = (self.now_us - sim0) * 1e-6 / speed - (time.monotonic() - wall0)
                self.poll(max(0.0, ahead))
            else:
                self.poll(0.0)

    def close(self) -> None:
        self.gcs.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Kinematic stand-in vehicle with the real GCS link")
    ap.add_argument("--gcs", action="append", default=[], metavar="HOST:PORT")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--duration", type=float, default=120.0, help="simulated seconds")
    ap.add_argument("--payload", type=float, default=0.0, help="payload mass, kg (dropped on release)")
    ap.add_argument("--valid-after", type=float, default=0.0, help="estimate invalid for this long, s")
    ap.add_argument("--ports-file", help="write the GCS socket ports here")
    a = ap.parse_args(argv)
    eps = []
    for g in a.gcs or ["127.0.0.1:14550"]:
        host, _, port = g.rpartition(":")
        eps.append((host.split(":")[-1] or "127.0.0.1", int(port)))
    h = Harness(eps, payload_kg=a.payload, valid_after_s=a.valid_after)
    if a.ports_file:
        Path(a.ports_file).write_text(" ".join(str(p) for p in h.gcs.ports))
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    end = int(a.duration * 1e6)
    wall0 = time.monotonic()
    while not stop and h.now_us < end:
        h.step()
        ahead = h.now_us * 1e-6 / a.speed - (time.monotonic() - wall0) if a.speed > 0 else 0.0
        try:
            h.poll(max(0.0, ahead))
        except InterruptedError:
            pass
    h.close()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("MAVLINK20", "1")
    raise SystemExit(main())
