"""Closed-loop checks on the real plant, sensors, estimator and controller (in-process, no I/O).

Judged by the simulator's ground truth, never by the fc's own estimate.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench import metrics
from fc.airframe import Vehicle
from fc.core import FlightCore
from fc.messages import ControlMode, Setpoint
from fc.registry import default_store
from sim_bridge.inprocess import run
from sim_bridge.scenario import load_scenario

SCEN = Path(__file__).resolve().parent.parent / "scenarios"


@pytest.fixture(scope="module")
def mass_change():
    sc = load_scenario(SCEN / "mass_change.toml")
    return sc, run(sc, controller="asmc")


_FLIGHTS: dict = {}


def flight(name: str, ctrl: str = "asmc"):
    """(scenario, trace, metrics) of one bench flight, flown once per test session: the full stack
    (plant, sensors, estimator, controller) on a bundled scenario, the baselines with the bench's
    tuning (bench/tuning.py), metrics from ground truth (bench/metrics.py)."""
    from bench.tuning import TUNING
    key = (name, ctrl)
    if key not in _FLIGHTS:
        sc = load_scenario(SCEN / f"{name}.toml")
        tr = run(sc, controller=ctrl, params=TUNING.get(ctrl))
        _FLIGHTS[key] = (sc, tr, metrics.flight_metrics(sc, tr, ctrl))
    return _FLIGHTS[key]


# ---- the issue's targets, asserted as they are stated (docs/BENCHMARKS.md, bench/targets.py) ----
def test_target_mass_change_dip_and_time_to_2pct():
    """mass_change: ASMC dip at most 0.12 m and at most half the px4_hte dip; m_hat within 2 % at
    most 1.5 s after each change; the px4_hte baseline's own hover thrust within 2 % in 3 s."""
    m = flight("mass_change")[2]
    b = flight("mass_change", "px4_hte")[2]
    assert m["dip_m"] <= 0.12 and m["dip_m"] <= 0.5 * b["dip_m"], (m["dip_m"], b["dip_m"])
    assert "mass_t2pct_change_s" not in m["not_reached"] and m["mass_t2pct_change_s"] <= 1.5, m
    assert "mass_t2pct_change_s" not in b["not_reached"] and b["mass_t2pct_change_s"] <= 3.0, b


def test_target_disturbance_force_is_not_learnt_as_mass():
    """disturbance (2 N down for 0.5 s): m_hat error under 5 % throughout the force; dip no worse
    than px4_hte's."""
    m = flight("disturbance")[2]
    b = flight("disturbance", "px4_hte")[2]
    assert m["mass_err_force_pct"] is not None and m["mass_err_force_pct"] < 5.0, m
    assert m["dip_m"] <= b["dip_m"], (m["dip_m"], b["dip_m"])


@pytest.mark.parametrize("name", ["wind_steady", "motor_weak"])
def test_target_wind_and_weak_motor_rejected(name):
    """A steady 4 m/s wind and a motor at 70 %: mean horizontal offset at most 5 cm, worst 0.5 m,
    tilt back within 2 deg of its trim in at most 3 s; no failsafe."""
    m = flight(name)[2]
    assert m["xy_offset_m"] <= 0.05 and m["xy_max_m"] <= 0.5, m
    assert m["tilt_recover_s"] is not None and m["tilt_recover_s"] <= 3.0, m
    assert "tilt_recover_s" not in m["not_reached"] and m["failsafes"] == 0


def test_target_noise_low_rmse_and_chattering():
    """noise_low: altitude RMSE at most 1 cm; u1_tv below both baselines'."""
    m = flight("noise_low")[2]
    assert m["alt_rmse_m"] <= 0.01, m
    for base in ("pid", "px4_hte"):
        assert m["u1_tv"] < flight("noise_low", base)[2]["u1_tv"], base


def test_target_cg_offset_no_worse_than_px4_hte():
    """cg_offset (1.8 cm, the fc not told): horizontal offset no worse than px4_hte's, and no
    failsafe (the bench checks model_mismatch, sensor_delay and gusts alike)."""
    m = flight("cg_offset")[2]
    b = flight("cg_offset", "px4_hte")[2]
    assert m["failsafes"] == 0
    assert m["xy_offset_m"] <= b["xy_offset_m"], (m["xy_offset_m"], b["xy_offset_m"])


@pytest.mark.xfail(strict=True, reason="target not met (docs/BENCHMARKS.md): on the full flight stack the "
                   "ASMC's cg_offset altitude RMSE is 0.58 cm against px4_hte's 0.51 cm")
def test_target_cg_offset_altitude_no_worse_than_px4_hte():
    m = flight("cg_offset")[2]
    b = flight("cg_offset", "px4_hte")[2]
    assert m["alt_rmse_m"] <= b["alt_rmse_m"], (m["alt_rmse_m"], b["alt_rmse_m"])


def test_paper_configuration_flies_and_its_observer_stays_above_ground():
    """asmc_paper (eq. 17, 20, 23 as written) flies mass_change: before the fix its eq.-23 observer
    integrated a free fall on the ground (-2.4 m) and fired the divergence failsafe."""
    sc, tr, m = flight("mass_change", "asmc_paper")
    assert m["failsafes"] == 0
    armed = tr.fc["armed"] > 0.5
    assert np.min(-tr.fc["z"][armed]) > -0.05  # the estimate never sinks into the ground
    assert m["alt_rmse_m"] < 0.03 and m["dip_m"] < 0.3, m
    assert "mass_t2pct_change_s" not in m["not_reached"], m


def _at(trace, t):
    return int(np.searchsorted(trace.fc["t"], t))


def test_mass_change_estimate_within_2pct_after_each_change(mass_change):
    sc, tr = mass_change
    m_true, m_hat = tr.truth["mass"], tr.fc["m_hat"]
    changes = [e.t for e in sc.events if e.mass is not None]
    assert changes, "mass_change scenario has no mass event"
    for t_change in changes:
        i = _at(tr, t_change + 3.0)
        j = _at(tr, t_change + 6.0)
        rel = np.abs(m_hat[i:j] - m_true[i:j]) / m_true[i:j]
        assert rel.max() < 0.02, f"m_hat off by {rel.max():.1%} 3-6 s after the change at {t_change} s"


def test_mass_change_holds_altitude_by_ground_truth(mass_change):
    _, tr = mass_change
    alt = -tr.truth["z"]
    i, j = _at(tr, 6.0), _at(tr, 9.9)
    assert np.all(np.abs(alt[i:j] - 1.0) < 0.05), "not hovering at the 1 m setpoint before the change"
    k = _at(tr, 10.0)
    assert np.max(np.abs(alt[k:] - -tr.fc["z_d"][k:])) < 0.3, "lost altitude after the mass change"


def test_noise_high_projection_keeps_mass_in_bounds():
    sc = load_scenario(SCEN / "noise_high.toml")
    store = default_store()
    tr = run(sc, controller="asmc")
    lo, hi = store.get("ASMC_M_MIN"), store.get("ASMC_M_MAX")
    m_hat = tr.fc["m_hat"]
    assert np.all(np.isfinite(m_hat))
    assert m_hat.min() >= lo - 1e-9 and m_hat.max() <= hi + 1e-9
    alt = -tr.truth["z"]
    steady = tr.fc["t"] > 6.0
    assert np.sqrt(np.mean((alt[steady] - -tr.fc["z_d"][steady]) ** 2)) < 0.15


def test_paper_tracking_follows_attitude_and_altitude():
    sc = load_scenario(SCEN / "paper_tracking.toml")
    tr = run(sc, controller="asmc")
    mass_ev, force_ev, sp_t = metrics.scenario_events(sc)
    m = metrics.compute(tr.fc, tr.truth, mass_ev, force_ev, sp_t)
    assert m["alt_rmse_m"] is not None and m["alt_rmse_m"] < 0.10, m
    assert m["att_rmse_deg"] is not None and m["att_rmse_deg"] < 3.0, m
    # the 30 % low initial guess is corrected
    assert abs(tr.fc["m_hat"][-1] - tr.truth["mass"][-1]) / tr.truth["mass"][-1] < 0.03
    # it really moved: roll and pitch references were exercised
    assert np.max(np.abs(tr.fc["pitch_d"])) > math.radians(2)
    assert np.max(np.abs(tr.fc["roll_d"])) > math.radians(2)


def test_pid_baseline_hovers():
    sc = load_scenario(SCEN / "mass_change.toml")
    tr = run(sc, controller="pid", duration_s=9.0)
    alt = -tr.truth["z"]
    i = _at(tr, 6.0)
    assert np.all(np.abs(alt[i:] - 1.0) < 0.15)


def test_quad_x_airframe_flies_same_loop():
    import dataclasses
    sc = load_scenario(SCEN / "mass_change.toml")
    sc = dataclasses.replace(sc, vehicle=dataclasses.replace(sc.vehicle, geometry="x"))
    tr = run(sc, controller="asmc", duration_s=9.0)
    alt = -tr.truth["z"]
    i = _at(tr, 6.0)
    assert np.all(np.abs(alt[i:] - 1.0) < 0.05)
    assert np.max(np.abs(tr.truth["roll"][i:])) < math.radians(3)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e30])
def test_nonfinite_or_absurd_sensor_values_never_reach_the_motors(bad):
    """Poison one field of the sample at a time while flying: motors stay finite and in 0..1."""
    sc = load_scenario(SCEN / "mass_change.toml")
    from sim_bridge.world import World

    world = World(sc)
    core = FlightCore(Vehicle(), default_store())
    sample = world.first_sample()
    fields = ("ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz", "abs_pressure_hpa", "pressure_alt_m")
    sp = Setpoint(idle=True)
    for k in range(3000):
        if k == 500:
            sp = Setpoint(x=0.0, y=0.0, z=-1.0)
        if k >= 2000 and k % 7 == 0:
            setattr(sample, fields[(k // 7) % len(fields)], bad)
        est = core.estimate(sample)
        gps = world.gps_due()
        if gps is not None:
            core.update_gps(gps)
        cmd = core.control(sp, ControlMode(armed=est.converged or k > 400))
        assert all(math.isfinite(u) and 0.0 <= u <= 1.0 for u in cmd.u), (k, cmd.u)
        sample = world.step(cmd.u, 0.0)
    assert abs(-world.truth.z - 1.0) < 0.2, "the vehicle did not keep flying through poisoned samples"


@pytest.mark.parametrize("name,alt", [("takeoff_1m", 1.0), ("takeoff_2m5", 2.5), ("takeoff_10m", 10.0)])
def test_takeoff_does_not_overshoot(name, alt):
    """NAV_TAKEOFF's climb (the navigator's MPC_TKO_SPEED ramp, starting and braking at TKO_ACC,
    with its own velocity as feed-forward) with noise_low's sensors: the reference stays within
    0.3 % of the take-off altitude, and the true altitude's peak within 3 % of the climb (the
    issue's target; it was 15 % at 1 m when the ramp stopped dead with its feed-forward on)."""
    sc = load_scenario(SCEN / f"{name}.toml")
    assert sc.setpoints[0].takeoff
    tr = run(sc, controller="asmc")
    ref_alt = -tr.fc["z_d"]
    assert ref_alt.max() <= alt * 1.003, ref_alt.max()  # (the ramp's last step leaves < 2 mm)
    m = metrics.flight_metrics(sc, tr, "asmc")
    assert m["takeoff_overshoot_pct"] <= 3.0, m["takeoff_overshoot_pct"]
    assert m["settle_s"] is not None  # it did arrive


@pytest.mark.parametrize("mode", ["offboard", "takeoff"])
def test_heavier_than_guessed_vehicle_lifts_off(mode):
    """A vehicle 75 % heavier than ASMC_M0 (0.60 kg against 0.34 kg: the first U1 is below its
    weight) lifts off and holds the commanded 1 m by ground truth, in OFFBOARD and by NAV_TAKEOFF:
    the gradient law may raise m_hat on the ground (fc/control/altitude.py, ground spool-up); with
    the identifier waiting for ID_IN_AIR_M alone it sat on the ground for ever."""
    from sim_bridge.scenario import parse_scenario

    sp = {"t": 1.0, "z": -1.0, **({"takeoff": True} if mode == "takeoff" else {"x": 0.0, "y": 0.0})}
    sc = parse_scenario({"duration": 8.0, "seed": 3, "vehicle": {"mass": 0.60}, "fc": {"mass_guess": 0.34},
                         "setpoint": [sp]})
    tr = run(sc, controller="asmc")
    z_true = -tr.truth["z"]
    late = tr.truth["t"] > 6.0
    assert np.all(np.abs(z_true[late] - 1.0) < 0.05), (z_true[late].min(), z_true[late].max())
    assert abs(tr.fc["m_hat"][-1] - 0.60) < 0.03 * 0.60, tr.fc["m_hat"][-1]
