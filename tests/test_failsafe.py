"""Failsafes, one test each, in-process (bench/rig.py: the simulator's World + the fc's FlightCore and
Commander stepped as the daemon steps them). Judged by ground truth: every failsafe ends in its safe
state (HOLD, or landed and disarmed / motors stopped) within its documented bound of simulated
time (docs/ROBUSTNESS.md), without flipping or flying away. The real-time daemon path of the
sensor-loss failsafe runs against real processes in test_robust_realtime.py."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.rig import Event, Rig, hover_scenario  # noqa: E402
from fc.failsafe import BlindLanding  # noqa: E402

BASE = str(ROOT / "scenarios" / "robust_hover.toml")


def flying(events=(), params=None, alt=1.0) -> Rig:
    r = Rig(hover_scenario(BASE, events=events), params=params)
    r.take_off(alt)
    return r


def after(r: Rig, t0: float, key: str):
    i = next(i for i, t in enumerate(r.track.t) if t >= t0)
    return getattr(r.track, key)[i:]


def record(r: Rig, name: str) -> dict:
    recs = [h for h in r.c.fs.history if h["name"] == name]
    assert recs, f"failsafe {name} did not trigger: {r.texts()[-6:]}"
    return recs[0]


def assert_landed_safely(r: Rig, t0: float, max_tilt_deg: float = 15.0, max_dist_m: float = 1.0):
    assert not r.c.armed, r.texts()[-6:]
    assert r.alt < 0.05 and r.world.truth.vz ** 2 < 1e-4  # on the ground, at rest
    assert max(after(r, t0, "tilt_deg")) < max_tilt_deg  # never flipped
    assert max(after(r, t0, "dist")) < max_dist_m  # never flew away


def test_parameters_have_px4_names_and_defaults():
    from fc.registry import default_store

    s = default_store()
    assert s.get("NAV_DLL_ACT") == 0 and s.get("COM_DL_LOSS_T") == 10.0  # PX4: off, 10 s
    assert s.get("COM_OF_LOSS_T") == 0.5
    for name in ("COM_DLL_LAND_T", "COM_SNS_LOSS_T", "COM_SNS_BAD_T", "COM_POS_FS_DELAY", "COM_EST_ZREC_T",
                 "COM_EST_ALT_ERR", "COM_MHAT_BND_T", "COM_THR_SAT_T", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"):
        assert name in s and len(name) <= 16


# --- data link -------------------------------------------------------------------------------------
@pytest.mark.parametrize("act,mode", [(1, "HOLD"), (3, "LAND")])
def test_data_link_lost(act, mode):
    r = flying(params={"NAV_DLL_ACT": act, "COM_DL_LOSS_T": 2.0, "COM_DLL_LAND_T": 3.0})
    r.c.gcs_heartbeat(r.c.now_us)  # a ground station was there ...
    t0 = r.t  # ... and goes silent now
    assert r.run(10.0, lambda: r.c.fs.history)
    rec = record(r, "data_link_lost")
    assert r.c.mode == mode
    assert rec["wall"] - t0 == pytest.approx(2.0, abs=0.05)  # COM_DL_LOSS_T (the rig's clock = sim time)
    r.run(30.0, lambda: not r.c.armed)
    texts = r.texts()
    assert any(t.startswith("Data link lost") for t in texts)
    if act == 1:
        assert "Data link still lost: LAND" in texts  # after COM_DLL_LAND_T of HOLD
    # bound: COM_DL_LOSS_T (+ COM_DLL_LAND_T) + the landing from 1 m (+ COM_DISARM_LAND)
    assert rec["safe_wall"] - rec["wall"] < (3.0 if act == 1 else 0.0) + 1.0 / 0.4 + 2.0 + 3.0
    assert_landed_safely(r, t0)


def test_data_link_loss_is_off_by_default_and_judged_on_the_wall_clock():
    r = flying()
    r.c.gcs_heartbeat(r.c.now_us)
    r.run(15.0)  # 15 s without a heartbeat, NAV_DLL_ACT 0 (PX4's default): nothing happens
    assert r.c.mode == "HOLD" and r.c.armed and not r.c.fs.history
    r.store.set("NAV_DLL_ACT", 3)
    r.c.gcs_heartbeat(r.c.now_us)
    r.c.clock = lambda: 0.0  # a fast simulation, but no wall time passes: the link is not lost
    r.run(15.0)
    assert r.c.mode == "HOLD" and not r.c.fs.history


def test_data_link_regained_keeps_holding():
    r = flying(params={"NAV_DLL_ACT": 1, "COM_DL_LOSS_T": 2.0, "COM_DLL_LAND_T": 5.0})
    r.c.gcs_heartbeat(r.c.now_us)
    assert r.run(5.0, lambda: r.c.fs.history)
    r.run(1.0)
    for _ in range(16):  # the ground station is back (1 Hz... here 2 Hz) before COM_DLL_LAND_T
        r.c.gcs_heartbeat(r.c.now_us)
        r.run(0.5)
    assert r.c.mode == "HOLD" and r.c.in_air and "Data link regained" in r.texts()


# --- offboard --------------------------------------------------------------------------------------
def test_offboard_setpoints_stop_hold():
    r = flying()
    c = r.c
    for _ in range(5):
        c.offboard_setpoint(c.now_us, 1, 2552, 0.5, 0.0, -1.2, 0, 0, 0, 0, 0)
        r.run(0.1)
    assert c.set_mode_name("OFFBOARD")[0] == 0
    for _ in range(30):
        c.offboard_setpoint(c.now_us, 1, 2552, 0.5, 0.0, -1.2, 0, 0, 0, 0, 0)
        r.run(0.1)
    t0 = r.t
    assert r.run(2.0, lambda: c.mode == "HOLD")
    rec = record(r, "offboard_lost")
    assert rec["wall"] - t0 <= 0.5 + 0.01  # COM_OF_LOSS_T; HOLD is the safe state at once
    r.run(3.0)
    assert c.armed and c.in_air and abs(r.alt - 1.2) < 0.15


# --- sensors ---------------------------------------------------------------------------------------
def _nan_imu(s):
    s.ax = math.nan
    s.gy = math.inf
    return s


def _blind_bound(r: Rig, rec: dict) -> float:
    return r.store.get("COM_SNS_BAD_T") + BlindLanding(1.0, 0.0, r.store.get("MPC_LAND_SPEED")).duration_s + 0.1


def test_unusable_imu_samples_blind_landing_then_motors_off():
    r = flying()
    t0 = r.t
    rejected0 = r.core.estimator.rejected
    r.corrupt = _nan_imu
    assert r.run(15.0, lambda: not r.c.armed)
    rec = record(r, "sensor_bad")
    assert rec["wall"] - t0 == pytest.approx(r.store.get("COM_SNS_BAD_T"), abs=0.01)
    assert rec["safe_wall"] - t0 < _blind_bound(r, rec)
    assert r.core.estimator.rejected > rejected0  # the estimator refused them (coasting meanwhile)
    assert r.u == [0.0, 0.0, 0.0, 0.0]
    assert any("blind landing" in t for t in r.texts()) and "Disarmed: blind landing complete, motors stopped" in r.texts()
    assert_landed_safely(r, t0)


def test_frozen_imu_samples_blind_landing():
    r = flying()
    t0 = r.t
    frozen = {}

    def freeze(s):
        if not frozen:
            frozen.update({k: getattr(s, k) for k in ("ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz",
                                                        "pressure_alt_m", "abs_pressure_hpa")})
        for k, v in frozen.items():
            setattr(s, k, v)
        return s  # time_usec still advances: only the content is stuck

    r.corrupt = freeze
    assert r.run(15.0, lambda: not r.c.armed)
    rec = record(r, "sensor_frozen")
    assert rec["safe_wall"] - t0 < _blind_bound(r, rec)
    assert_landed_safely(r, t0)


def _nan_accel(s):
    s.ax = s.ay = s.az = math.nan
    return s


@pytest.mark.parametrize("ground_s", [0.0, 2.0, 5.0])
def test_after_unusable_imu_data_the_estimator_realigns_before_the_next_flight(ground_s):
    """What the estimator integrated on unusable IMU data is not trusted again: after the blind
    landing (and ``ground_s`` more of bad data on the ground) arming is refused until the data is
    back and the estimator has re-aligned at rest; the next flight then reaches its altitude by
    ground truth. (Before: arming was accepted at once and the hover sat 0.2-0.4 m off.)"""
    r = flying(alt=1.5)
    r.corrupt = _nan_accel
    assert r.run(15.0, lambda: not r.c.armed)
    r.run(ground_s)
    assert r.c.arm(r.c.now_us)[1].endswith("IMU data unusable (the estimator re-aligns when it is back)")
    n0 = len(r.texts())
    r.corrupt = None
    r.run(0.05)
    assert "IMU data usable again: estimator aligning at rest" in r.texts()[n0:]
    ok, why = r.c.preflight_check()
    assert not ok and why in ("attitude estimate not valid", "altitude estimate not valid",
                              "no position estimate (GPS)", "estimator not converged"), why  # (a new one)
    r.take_off(1.5, settle_s=5.0)
    alt = after(r, r.t - 3.0, "alt")
    assert max(abs(a - 1.5) for a in alt) < 0.1, (min(alt), max(alt))


def test_resting_on_the_ground_is_not_frozen():
    """Noise-free samples of a vehicle at rest are bit-identical too: no false alarm there."""
    sc = hover_scenario(BASE)
    from dataclasses import replace

    from sim_bridge.sensors import NoiseConfig

    r = Rig(replace(sc, noise=NoiseConfig()))
    r.take_off(1.0)
    assert r.c.land()[0] == 0
    assert r.run(20.0, lambda: not r.c.armed)
    assert not r.c.fs.history and "Disarmed: landed" in r.texts()


def test_baro_lost_lands_on_the_accelerometer():
    r = flying()
    t0 = r.t

    def no_baro(s):
        s.pressure_alt_m = math.nan
        return s

    r.corrupt = no_baro
    assert r.run(20.0, lambda: not r.c.armed)
    rec = record(r, "altitude_lost")
    assert rec["action"] == "LAND" and rec["wall"] - t0 < 0.6  # the estimator's 0.5 s baro timeout
    assert rec["safe_wall"] - rec["wall"] < 1.0 / 0.4 + 2.0 + 3.0
    assert_landed_safely(r, t0)


def test_gps_lost_lands():
    r = flying()
    t0 = r.t
    r.gps_drop = lambda t: t >= t0
    assert r.run(20.0, lambda: not r.c.armed)
    rec = record(r, "position_lost")
    assert rec["wall"] - t0 < 1.0 + r.store.get("COM_POS_FS_DELAY") + 0.15
    assert_landed_safely(r, t0)


def test_nonfinite_estimate_blind_landing():
    r = flying()
    t0 = r.t
    real = r.core.estimate

    def broken(s):
        e = real(s)
        e.z = math.nan
        return e

    r.core.estimate = broken
    assert r.run(15.0, lambda: not r.c.armed)
    rec = record(r, "estimate_nonfinite")
    assert rec["wall"] - t0 < 0.01
    assert_landed_safely(r, t0)


# --- estimator, mass, thrust -------------------------------------------------------------------------
def test_estimator_divergence_lands():
    """An accelerometer bias beyond what the altitude observer learns: its recovery mode cycles (the
    estimate is repeatedly lost), the divergence failsafe lands."""
    r = flying()
    t0 = r.t

    def bias(s):
        s.az -= 2.5
        return s

    r.corrupt = bias
    assert r.run(40.0, lambda: not r.c.armed)
    rec = record(r, "estimator_diverged")
    assert rec["wall"] - t0 < 10.0  # 3 recoveries in 10 s at the latest
    assert_landed_safely(r, t0)


def test_mass_estimate_pinned_at_its_bound_lands():
    r = Rig(hover_scenario(BASE, events=(Event(t=8.0, mass=0.75),)), params={"ASMC_M_MAX": 0.6})
    r.take_off(1.0)
    t0 = 8.0
    assert r.run(30.0, lambda: not r.c.armed)
    rec = record(r, "mass_pinned")
    assert rec["wall"] - t0 < 1.0 + r.store.get("COM_MHAT_BND_T") + 3.0
    assert_landed_safely(r, t0)


def test_low_thrust_margin_refuses_climbs_and_lands():
    r = Rig(hover_scenario(BASE, events=(Event(t=8.0, mass=1.05),)))  # heavier than the motors can lift
    r.take_off(1.0)
    assert r.run(10.0, lambda: r.c.fs.history)
    rec = record(r, "thrust_margin")
    assert r.c.mode == "LAND" and r.c.fs.no_climb
    assert rec["wall"] - 8.0 < 2.0 * r.store.get("COM_THR_SAT_T") + 1.0
    assert r.c.takeoff(2.0)[0] == 2  # DENIED: no climbing now
    assert any("no climb" in t for t in r.texts()) and any("climbing refused" in t for t in r.texts())
    assert r.run(20.0, lambda: not r.c.armed)
    assert_landed_safely(r, 8.0, max_tilt_deg=10.0)


def test_short_realtime_gap_coasts_and_recovers():
    """--realtime: samples stop for less than COM_SNS_LOSS_T: the attitude is held on dead reckoning
    and normal control resumes when they return (no failsafe)."""
    r = flying()
    t0 = r.t
    r.drop = lambda t: t0 <= t < t0 + 0.3
    r.run(5.0)
    assert r.c.armed and r.c.mode == "HOLD" and not r.c.fs.history
    assert max(after(r, t0, "tilt_deg")) < 5.0 and abs(r.alt - 1.0) < 0.15


def test_realtime_sensor_stream_lost_blind_landing():
    r = flying()
    t0 = r.t
    r.drop = lambda t: t >= t0
    assert r.run(15.0, lambda: not r.c.armed)
    rec = record(r, "sensor_lost")
    assert rec["wall"] - t0 == pytest.approx(r.store.get("COM_SNS_LOSS_T"), abs=0.02)
    assert rec["safe_wall"] - t0 < r.store.get("COM_SNS_LOSS_T") + BlindLanding(1.0, 0, 0.4).duration_s + 0.1
    assert_landed_safely(r, t0)


def _land_and_time_touchdown(r: Rig, max_s: float = 30.0) -> tuple[float, float, float]:
    """LAND; returns (true touchdown time, 'Landing detected' time, true altitude then)."""
    c = r.c
    assert c.land()[0] == 0
    t_touch = t_det = alt_det = math.nan
    end = r.t + max_s
    while c.in_air and r.t < end:
        r.step()
        if r.alt < 0.005 and t_touch != t_touch:
            t_touch = r.t
    if not c.in_air:
        t_det, alt_det = r.t, r.alt
    return t_touch, t_det, alt_det


def test_landing_with_an_unknown_payload_is_detected_and_disarms():
    """0.15 kg of payload the fc was not told about: the mass is learnt in flight; after LAND the
    land detector declares the landing within 1 s of the true touchdown and the vehicle disarms.
    (The touchdown's one-step stop reads 21 g here; the simulated IMU now saturates at 16 g as a
    real one does, where before the estimator rejected the sample as implausible and the
    estimated altitude went on descending 0.37 m into the ground for 1.3 s.)"""
    from dataclasses import replace

    from sim_bridge.scenario import load_scenario

    sc = load_scenario(str(ROOT / "missions" / "payload_scenario.toml"))
    sc = replace(sc, fc=replace(sc.fc, mass_guess=None))  # the fc starts from ASMC_M0 = 0.486 kg
    r = Rig(sc)
    assert r.world.mass > 1.25 * r.store.get("ASMC_M0")
    r.take_off(1.5, 8.0)
    assert r.core.mass_hat == pytest.approx(r.world.mass, rel=0.03)
    rejected = r.core.estimator.rejected
    t_touch, t_det, alt = _land_and_time_touchdown(r)
    assert 0.0 < t_det - t_touch < 1.0 and alt < 0.005, (t_touch, t_det, r.texts()[-4:])
    assert r.core.estimator.rejected == rejected  # the touchdown sample was used, not rejected
    assert r.run(5.0, lambda: not r.c.armed) and "Disarmed: landed" in r.texts()


@pytest.mark.parametrize("alt", [1.0, 3.0])
def test_land_detector_never_fires_in_the_air(alt):
    """The descent stopped with the thrust below hover counts as ground contact only after the
    descent was under way (at the start of LAND the vehicle is still and below hover thrust too):
    'Landing detected' comes with the true altitude on the ground, within 1 s of the touchdown."""
    r = flying(alt=alt)
    t_touch, t_det, alt_det = _land_and_time_touchdown(r)
    assert alt_det < 0.005 and 0.0 < t_det - t_touch < 1.0, (alt_det, t_touch, t_det)


def test_offboard_descent_to_the_ground_lands_and_disarms():
    """Brought down to the ground in OFFBOARD (a setpoint below the ground, as a script landing by
    setpoints does): the land detector sees the ground in any mode and COM_DISARM_LAND disarms
    (PX4's behaviour). Until the touchdown is seen the mass adapts to the ground's push (LAND
    freezes it for the whole descent); disarming resets it to ASMC_M0 anyway."""
    r = Rig("scenarios/robust_hover.toml")
    r.take_off(1.5)
    c = r.c
    m_flying = r.core.mass_hat
    t0 = r.t

    def setpoint():
        c.offboard_setpoint(c.now_us, 1, 0b110111111000, 0.0, 0.0, 0.5, 0, 0, 0, 0, 0)  # 0.5 m below ground

    setpoint()
    assert c.set_mode(6, 0)[0] == 0
    landed = r.run(20.0, lambda: (setpoint() if r.steps % 25 == 0 else None) or not c.in_air)
    assert landed, r.texts()[-5:]
    assert "Landing detected" in r.texts()
    assert r.alt < 0.05
    assert abs(r.core.mass_hat - m_flying) / m_flying < 0.15  # frozen once the touchdown is seen
    assert r.run(2.0 + 1.0, lambda: (setpoint() if r.steps % 25 == 0 else None) or not c.armed)
    assert any("Disarmed: landed" in t for t in r.texts())
    assert r.t - t0 < 12.0
