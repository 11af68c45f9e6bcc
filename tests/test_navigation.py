"""RTL, rally points and the geofence on the full stack in-process (plant, sensors, estimator,
controller, commander, navigator; no I/O), judged by the simulator's ground truth.

The ground station is a script calling the commander's public API, the calls fc/links/gcs makes
for SET_POSITION_TARGET_LOCAL_NED, DO_SET_MODE, NAV_RETURN_TO_LAUNCH and the fence / rally upload.
"""
from __future__ import annotations

import math

import pytest

from fc import mission as M
from fc.airframe import Vehicle
from fc.commander import ACCEPTED
from fc.stack import FlightStack
from sim_bridge.inprocess import OffboardScript, make_store
from sim_bridge.scenario import parse_scenario
from sim_bridge.world import World

NOISE = {"accel": 0.05, "gyro": 0.005, "mag": 0.005, "baro_alt": 0.05, "gps_pos": 0.3, "gps_vel": 0.1}
CRUISE = {"t": 1.0, "x": 0.0, "y": 0.0, "z": -2.0}, {"t": 8.0, "x": 6.0, "y": 4.0, "z": -2.0}


class Flight:
    """One in-process flight: OFFBOARD setpoints until ``until_s``, then ``action(c, now_us)`` once;
    the RTL phases and the commander's STATUSTEXTs recorded with their times (s)."""

    def __init__(self, seed: int = 1, setpoints=CRUISE, params: dict | None = None):
        sc = parse_scenario({"duration": 60.0, "seed": seed, "noise": NOISE, "setpoint": list(setpoints)})
        self.world = World(sc)
        self.stack = FlightStack(Vehicle(), make_store(sc, "asmc", params), clock=lambda: self.world.time_us * 1e-6)
        self.c = self.stack.commander
        self.pilot = OffboardScript(self.c, sc.setpoints)
        self.sample = self.world.first_sample()
        self.phases: list[tuple[float, str]] = []
        self.texts: list[tuple[float, str]] = []
        self.track: list[tuple[float, float, float, float]] = []  # t, true x, y, up (m)

    def run(self, until_s: float, end_s: float, action=None, stop_disarmed: bool = True) -> None:
        c, w, st = self.c, self.world, self.stack
        done = False
        while w.time_us * 1e-6 < end_s:
            gps = w.gps_due()
            if gps is not None:
                st.gps(gps)
            cmd = st.step(self.sample)
            now = self.sample.time_us
            t = now * 1e-6
            if t < until_s:
                self.pilot.update(now)
            elif not done:
                done = True
                if action is not None:
                    action(c, now)
            ph = c.return_.phase
            if not self.phases or self.phases[-1][1] != ph:
                self.phases.append((t, ph))
            while c.events:  # (what the GCS link sends as STATUSTEXT, drained as it does)
                self.texts.append((t, c.events.popleft()[1]))
            tr = w.truth
            self.track.append((t, tr.x, tr.y, -tr.z))
            if done and stop_disarmed and not c.armed:
                break
            self.sample = w.step(cmd.u, cmd.gripper)

    def phase_times(self) -> dict[str, float]:
        return {ph: t for t, ph in self.phases}

    def said(self, part: str) -> bool:
        return any(part in text for _t, text in self.texts)


def rtl(c, now_us: int) -> None:
    assert c.rtl(now_us)[0] == ACCEPTED


def test_rtl_from_moving_flight_is_deterministic():
    """RTL commanded while the vehicle still moves at cruise speed (at 11 s, 3 s into a 7 m leg),
    with GPS noise, on three seeds: the phases return -> descend -> land follow at the same times
    within 0.5 s (the report said RTL once hovered 15 s before descending), and the vehicle lands
    and disarms within NAV_ACC_RAD + 0.3 m of home by ground truth."""
    starts = []
    for seed in (1, 2, 3):
        f = Flight(seed)
        f.run(11.0, 45.0, rtl)
        pt = f.phase_times()
        assert [p for _t, p in f.phases][1:] == ["return", "descend", "land"], f.phases
        assert not f.c.armed, "did not land and disarm"
        _t, x, y, up = f.track[-1]
        assert math.hypot(x, y) < 0.3 + 0.3 and up < 0.05, f.track[-1]
        assert f.said("RTL: land at destination") and f.said("Disarmed") or f.said("Landed"), f.texts
        starts.append((pt["descend"], pt["land"]))
    for k in range(2):
        vals = [s[k] for s in starts]
        assert max(vals) - min(vals) < 0.5, starts


def test_rtl_goes_to_a_closer_rally_point():
    """A rally point 3 m from the vehicle (and 4 m from home) is RTL's destination (PX4 RTL_TYPE 0):
    the vehicle lands there, by ground truth."""
    f = Flight(1)
    f.run(10.5, 10.5)  # in the air over (6, 4) at 2 m
    frame = f.c.frame
    assert frame is not None
    lat, lon, _alt = frame.to_global(4.0, 1.0, 0.0)
    f.c.replace_mission([M.MissionItem(0, 3, M.RALLY_POINT,
                                       x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=0.0,
                                       mission_type=M.TYPE_RALLY)], M.TYPE_RALLY)
    f.run(0.0, 45.0, rtl)
    assert not f.c.armed
    _t, x, y, up = f.track[-1]
    assert math.hypot(x - 4.0, y - 1.0) < 0.6 and up < 0.05, f.track[-1]


def circle_fence(c, radius_m: float) -> None:
    """An inclusion circle of ``radius_m`` around the local origin (home)."""
    lat, lon, _alt = c.frame.to_global(0.0, 0.0, 0.0)
    c.replace_mission([M.MissionItem(0, 3, M.FENCE_CIRCLE_INCLUSION, param1=radius_m, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)),
                                     mission_type=M.TYPE_FENCE)], M.TYPE_FENCE)


@pytest.mark.parametrize("action,mode,lands", [(2, "HOLD", False), (3, "RTL", True), (5, "LAND", True)])
def test_geofence_breach_takes_gf_action(action, mode, lands):
    """An inclusion circle of 4 m and an OFFBOARD position step to (6, 4), 7.2 m out, flown at up
    to 3.8 m/s: the breach is predicted from the reference's rest point (GF_PREDICT 1) and said
    (STATUSTEXT "Geofence breached"), GF_ACTION's mode is taken, and by ground truth the vehicle
    never leaves the fence by more than 0.2 m (GPS noise); RTL and LAND end on the ground. Without
    the prediction, or holding where the breach was seen, it flew 2.9 m past the fence and back."""
    f = Flight(1, params={"GF_ACTION": action})
    f.run(7.5, 7.5)  # hovering at 2 m over home, GPS origin set
    circle_fence(f.c, 4.0)
    f.run(40.0, 40.0 if not lands else 60.0, stop_disarmed=True)
    assert f.said("Geofence breached"), f.texts
    assert any(mode in text for _t, text in f.texts if "Geofence" in text), f.texts
    r_max = max(math.hypot(x, y) for _t, x, y, _up in f.track)
    assert r_max < 4.0 + 0.2, r_max
    if lands:
        assert not f.c.armed and f.track[-1][3] < 0.05
    else:
        assert f.c.armed and f.c.is_mode("HOLD") and f.track[-1][3] > 1.5


def test_gf_max_hor_dist_clamps_offboard_and_a_warning_fence_lets_the_leg_go_on():
    """GF_MAX_HOR_DIST 4 m: the OFFBOARD setpoint 7.2 m out is clamped (said once per setpoint
    stream, not per noise crossing) and the vehicle stays within 4.3 m by ground truth. An
    inclusion circle of 4 m with GF_ACTION 1 (warning): the breach is said once, the leg goes on
    to (6, 4)."""
    f = Flight(1, params={"GF_ACTION": 1, "GF_MAX_HOR_DIST": 4.0})
    f.run(25.0, 25.0)
    assert f.said("Offboard setpoint clamped"), f.texts
    assert max(math.hypot(x, y) for _t, x, y, _up in f.track) < 4.3
    assert sum("Geofence breached" in text for _t, text in f.texts) <= 1, f.texts

    f = Flight(1, params={"GF_ACTION": 1})
    f.run(7.5, 7.5)
    circle_fence(f.c, 4.0)
    f.run(25.0, 25.0)
    assert sum("Geofence breached" in text for _t, text in f.texts) == 1, f.texts
    assert f.c.is_mode("OFFBOARD")
    _t, x, y, _up = f.track[-1]
    assert math.hypot(x - 6.0, y - 4.0) < 0.5
