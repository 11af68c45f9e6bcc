"""Failsafes through the real daemon: the sensor stream lost in `--realtime` (the fc's own timer
keeps running: dead-reckoned attitude, blind landing, motors off) against a real-time simulator in
this test that stops sending HIL_SENSOR while it keeps integrating; and the data-link loss judged on
the WALL clock while the simulation runs ten times faster (lockstep, the conftest fixtures)."""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from test_sitl import _arm_and_takeoff  # noqa: E402

from bench.robust import realtime_sensor_loss  # noqa: E402

HOLD = (4 << 16) | (3 << 24)


def test_realtime_sensor_stream_lost_blind_landing_motors_off():
    r = realtime_sensor_loss(rate_hz=250.0, loss_after_s=4.0)
    print(r)
    assert r["alt_at_loss_m"] > 0.7  # it was flying when the samples stopped
    assert r["detect_s"] is not None and r["motors_off_s"] is not None, r
    assert r["motors_off_s"] <= r["bound_s"]  # COM_SNS_LOSS_T + the blind landing's planned duration
    assert r["alt_at_motors_off_m"] < 0.1  # down (ground truth), not dropped from the air
    assert r["tilt_max_deg"] < 20.0 and r["drift_max_m"] < 1.5  # dead-reckoned attitude: no flip, no fly-away


def test_data_link_loss_is_judged_on_the_wall_clock(sitl):
    s = sitl(duration=3600.0, fc_args=["--quiet", "--param", "NAV_DLL_ACT=3", "--param", "COM_DL_LOSS_T=1"])
    c = s.gcs
    mav = c.mav
    _arm_and_takeoff(s, 1.0)
    end = time.monotonic() + 20
    held = False
    t_last = time.monotonic()
    while time.monotonic() < end and not held:  # heartbeats at 10 Hz of wall time while taking off
        mav.heartbeat_send(6, 8, 0, 0, 4)
        t_last = time.monotonic()
        m = c.recv_match("HEARTBEAT", timeout=0.1, condition=lambda m: m.get_srcComponent() == 1)
        held = m is not None and m.custom_mode == HOLD
    assert held, c.statustext[-5:]
    t0_ms = c.recv_match("LOCAL_POSITION_NED", timeout=2.0).time_boot_ms  # silent since t_last
    lost = c.recv_match("STATUSTEXT", timeout=15.0, condition=lambda m: "Data link lost" in m.text)
    assert lost is not None, c.statustext[-5:]
    wall = time.monotonic() - t_last
    t1_ms = c.recv_match("LOCAL_POSITION_NED", timeout=2.0).time_boot_ms
    # lockstep runs as fast as it goes (about 10x real time here): judged on simulated time the link
    # would be "lost" after 0.1 s of wall time; it is lost after COM_DL_LOSS_T = 1 s of wall time
    print(f"link lost after {wall:.2f} s wall, {1e-3 * (t1_ms - t0_ms):.1f} s simulated")
    assert wall >= 0.9  # (sim-time judging would have said 0.1 s)
    m = c.recv_match("HEARTBEAT", timeout=30.0, condition=lambda m: m.get_srcComponent() == 1 and not m.base_mode & 128)
    assert m is not None and math.isfinite(wall)  # landed and disarmed
