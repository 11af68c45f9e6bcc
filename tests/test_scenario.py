"""Scenario schema (SPEC + extensions) and the World: events, payload, time, truth rows."""
from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from fc.airframe import ConfigError, G, Vehicle
from sim_bridge.scenario import Scenario, load_scenario, parse_scenario
from sim_bridge.sensors import NoiseConfig
from sim_bridge.world import TRUTH_HEADER, World

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
BUNDLED = sorted(SCENARIOS.glob("*.toml"))


def test_defaults_are_the_paper():
    s = parse_scenario({})
    assert s.vehicle == Vehicle() and s.noise == NoiseConfig() and s.events == ()
    assert s.rate_hz == 500 and s.payload_mass == 0.0 and s.seed == 1


def test_spec_example_parses():
    s = parse_scenario({
        "seed": 3, "rate_hz": 250,
        "vehicle": {"mass": 0.5, "geometry": "x", "motor_tau": 0.03},
        "payload": {"mass": 0.1},
        "noise": {"accel": 0.1, "gyro_bias": [0.01, 0.0, 0.0], "accel_bias": 0.02},
        "event": [{"t": 12.0, "force": [0.0, 0.0, -2.0], "duration": 0.5}, {"t": 10.0, "mass": 0.686}],
    })
    assert s.seed == 3 and s.rate_hz == 250 and s.vehicle.geometry == "x" and s.payload_mass == 0.1
    assert s.noise.gyro_bias == (0.01, 0.0, 0.0) and s.noise.accel_bias == (0.02,) * 3
    assert [e.t for e in s.events] == [10.0, 12.0]  # sorted
    assert s.events[1].force_ned == (0.0, 0.0, -2.0) and s.events[1].duration == 0.5


@pytest.mark.parametrize("doc,key", [
    ({"nosie": {}}, "nosie"),
    ({"noise": {"acel": 0.1}}, "noise.acel"),
    ({"vehicle": {"masss": 1.0}}, "vehicle.masss"),
    ({"payload": {"mas": 1.0}}, "payload.mas"),
    ({"event": [{"t": 1.0, "mass": 1.0}, {"t": 2.0, "forse": [0, 0, 1]}]}, "event[1].forse"),
    ({"setpoint": [{"t": 1.0, "zz": -1.0}]}, "setpoint[0].zz"),
    ({"fc": {"mass_gues": 0.3}}, "fc.mass_gues"),
    ({"home": {"latitude": 1.0}}, "home.latitude"),
    ({"sensors": {"imu_hz": 100}}, "sensors.imu_hz"),
    ({"environment": {"wnd": [0, 0, 0]}}, "environment.wnd"),
])
def test_unknown_key_refused_naming_it(doc, key):
    with pytest.raises(ConfigError) as exc:
        parse_scenario(doc)
    assert str(exc.value).startswith(f"{key}: unknown key"), str(exc.value)


@pytest.mark.parametrize("doc,key", [
    ({"rate_hz": 20}, "rate_hz"),
    ({"rate_hz": 5000}, "rate_hz"),
    ({"rate_hz": "fast"}, "rate_hz"),
    ({"seed": -1}, "seed"),
    ({"seed": 1.5}, "seed"),
    ({"duration": 0}, "duration"),
    ({"vehicle": {"mass": -0.1}}, "vehicle.mass"),
    ({"vehicle": {"Ixx": math.nan}}, "vehicle.Ixx"),
    ({"vehicle": {"geometry": "hexa"}}, "vehicle.geometry"),
    ({"payload": {"mass": -0.1}}, "payload.mass"),
    ({"noise": {"accel": math.nan}}, "noise.accel"),
    ({"noise": {"gyro": -0.1}}, "noise.gyro"),
    ({"noise": {"accel_bias": [0.1, 0.2]}}, "noise.accel_bias"),
    ({"event": [{"mass": 0.6}]}, "event[0].t"),
    ({"event": [{"t": -1.0, "mass": 0.6}]}, "event[0].t"),
    ({"event": [{"t": 1.0, "mass": 0.0}]}, "event[0].mass"),
    ({"event": [{"t": 1.0, "force": [0.0, 1.0]}]}, "event[0].force"),
    ({"event": [{"t": 1.0, "force": [0.0, 1.0, math.inf]}]}, r"event[0].force[2]"),
    ({"event": [{"t": 1.0, "force": [0, 0, 1], "duration": -1}]}, "event[0].duration"),
    ({"event": [{"t": 1.0, "mass": 0.5, "duration": 1.0}]}, "event[0].duration"),
    ({"event": [{"t": 1.0}]}, "event[0]"),
    ({"event": [{"t": 1.0, "motor_efficiency": [1, 1, 1.5, 1]}]}, "event[0].motor_efficiency[2]"),
    ({"event": [{"t": 1.0, "motor": 5, "efficiency": 0.5}]}, "event[0].motor"),
    ({"event": [{"t": 1.0, "motor": 2}]}, "event[0].efficiency"),
    ({"event": 3}, "event"),
    ({"setpoint": [{"x": 1.0}]}, "setpoint[0].t"),
    ({"setpoint": [{"t": 1.0, "z": 1.0}]}, "setpoint[0].z"),
    ({"setpoint": [{"t": 2.0}, {"t": 1.0}]}, "setpoint[1].t"),
    ({"fc": {"controller": "lqr"}}, "fc.controller"),
    ({"fc": {"mass_guess": 0}}, "fc.mass_guess"),
    ({"home": {"lat": 95.0}}, "home.lat"),
    ({"sensors": {"gps_hz": 0}}, "sensors.gps_hz"),
    ({"environment": {"drag": -1}}, "environment.drag"),
    ({"noise": 1.0}, "noise"),
])
def test_bad_value_refused_naming_it(doc, key):
    with pytest.raises(ConfigError) as exc:
        parse_scenario(doc)
    assert str(exc.value).startswith(key + ":") or str(exc.value).startswith(key + " "), str(exc.value)


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("rate_hz = \n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_scenario(bad)
    bad.write_text("[noise]\nacel = 0.1\n")
    with pytest.raises(ConfigError, match=r"bad.toml: noise.acel: unknown key"):
        load_scenario(bad)


TAKEOFFS = {"takeoff_1m": 1.0, "takeoff_2m5": 2.5, "takeoff_10m": 10.0}


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.name)
def test_bundled_scenarios_load(path):
    s = load_scenario(path)
    if path.stem in TAKEOFFS:  # take-off to 1, 2.5, 10 m with noise_low's sensors
        assert isinstance(s, Scenario) and s.duration_s == 25.0
        assert s.setpoints[0].t == 1.0 and s.setpoints[0].z == -TAKEOFFS[path.stem]
        assert s.noise == load_scenario(SCENARIOS / "noise_low.toml").noise
    else:
        assert isinstance(s, Scenario) and s.duration_s == 30.0
        assert s.setpoints[0].t == 1.0 and s.setpoints[0].z == -1.0
    World(s)


def test_bundled_set_is_complete():
    names = {p.stem for p in BUNDLED}
    assert {"paper_tracking", "mass_change", "noise_low", "noise_high", "disturbance"} <= names
    assert load_scenario(SCENARIOS / "paper_tracking.toml").fc.mass_guess == pytest.approx(0.340)
    hi, lo = load_scenario(SCENARIOS / "noise_high.toml"), load_scenario(SCENARIOS / "noise_low.toml")
    for k in ("accel", "gyro", "mag", "baro_alt", "gps_pos", "gps_vel"):
        assert getattr(hi.noise, k) == pytest.approx(4 * getattr(lo.noise, k))
    for name in ("mass_change", "noise_low", "noise_high"):
        evs = load_scenario(SCENARIOS / f"{name}.toml").events
        assert [(e.t, e.mass) for e in evs] == [(10.0, 0.686), (20.0, 0.486)]


def test_bundled_harder_scenarios():
    """The issue's harder scenarios carry what their names say."""
    ws = load_scenario(SCENARIOS / "wind_steady.toml")
    assert [(e.t, e.wind_ned, e.duration) for e in ws.events] == [(8.0, (4.0, 0.0, 0.0), None)]
    g = load_scenario(SCENARIOS / "gusts.toml")
    assert g.environment.turbulence == (1.0, 1.0, 0.5) and g.environment.wind_ned == (3.0, 0.0, 0.0)
    mw = load_scenario(SCENARIOS / "motor_weak.toml")
    assert [(e.t, e.motor, e.efficiency) for e in mw.events] == [(10.0, 1, 0.7)]
    cg = load_scenario(SCENARIOS / "cg_offset.toml")
    assert 0.01 <= math.hypot(cg.cg[0], cg.cg[1]) <= 0.02
    mm = load_scenario(SCENARIOS / "model_mismatch.toml")
    v = Vehicle()
    for k, f in (("Ixx", 1.2), ("Iyy", 1.2), ("Izz", 1.2), ("b", 0.8), ("d", 1.2)):
        assert getattr(mm.fc.airframe, k) == pytest.approx(f * getattr(v, k))
    assert mm.vehicle == v
    sd = load_scenario(SCENARIOS / "sensor_delay.toml")
    assert (sd.sensors.imu_latency_ms, sd.sensors.gps_latency_ms) == (4.0, 200.0)


def test_new_keys_parse_and_refuse_bad_values():
    s = parse_scenario({"vehicle": {"cg": [0.01, -0.02, 0.0], "mass": 0.5},
                        "environment": {"turbulence": 0.7, "turbulence_length": [20, 20, 3]},
                        "sensors": {"imu_latency_ms": 2, "gps_latency_ms": 110},
                        "fc": {"airframe": {"Ixx": 4e-3}}})
    assert s.cg == (0.01, -0.02, 0.0) and s.vehicle.mass == 0.5
    assert s.environment.turbulence == (0.7, 0.7, 0.7) and s.environment.turbulence_length == (20, 20, 3)
    assert s.sensors.imu_latency_ms == 2 and s.sensors.gps_latency_ms == 110
    assert s.fc.airframe == Vehicle(Ixx=4e-3)
    assert parse_scenario({"vehicle": {"geometry": "x"}, "fc": {"airframe": {}}}).fc.airframe.geometry == "x"
    for doc, key in (({"vehicle": {"cg": [0.5, 0, 0]}}, r"vehicle.cg\[0\]: must be <= 0.1"),
                     ({"vehicle": {"cg": 0.01}}, "vehicle.cg"),
                     ({"environment": {"turbulence": -1}}, "environment.turbulence"),
                     ({"environment": {"turbulence_length": [1, 0, 1]}}, r"environment.turbulence_length\[1\]"),
                     ({"sensors": {"gps_latency_ms": -5}}, "sensors.gps_latency_ms"),
                     ({"sensors": {"imu_lag": 1}}, "sensors.imu_lag: unknown key"),
                     ({"fc": {"airframe": {"Ixz": 1}}}, "fc.airframe.Ixz: unknown key"),
                     ({"fc": {"airframe": 3}}, "fc.airframe: must be a table")):
        with pytest.raises(ConfigError, match=key):
            parse_scenario(doc)


def test_mass_the_motors_cannot_lift_is_refused_with_the_numbers():
    lift = Vehicle().thrust_max / G  # 0.974 kg
    with pytest.raises(ConfigError, match=r"vehicle.mass: 1.2 kg is more than the motors can lift: "
                                          rf"4 b w_max\^2 / g = 4 x 2.98e-05 x 283\^2 / {G:g} = {lift:.3f} kg"):
        parse_scenario({"vehicle": {"mass": 1.2}})
    with pytest.raises(ConfigError, match=r"event\[1\].mass \(t = 20 s\): 0.9 kg \+ payload.mass 0.1 kg"):
        parse_scenario({"payload": {"mass": 0.1}, "event": [{"t": 10, "mass": 0.5}, {"t": 20, "mass": 0.9}]})
    parse_scenario({"vehicle": {"mass": lift - 1e-3}})  # just liftable: accepted


def test_cg_offset_makes_a_steady_torque():
    from sim_bridge.dynamics import Plant
    pl = Plant(Vehicle(), cg=(0.0, 0.01, 0.0))
    pl.z = -1.0
    pl.on_ground = False
    w = Vehicle().w_hover
    pl.w = [w] * 4
    pl.step(0.002, [w] * 4)
    # equal thrusts, CG 1 cm right of the rotors' centre: a roll torque W * 0.01 m (left side up)
    assert pl.p * Vehicle().Ixx / 0.002 == pytest.approx(0.486 * G * 0.01, rel=0.02)


def test_sensor_latency_reports_the_past():
    from sim_bridge.sensors import SensorRates
    base = parse_scenario({"vehicle": {"mass": 0.486}})
    lag = parse_scenario({"sensors": {"imu_latency_ms": 4, "gps_latency_ms": 200}})
    assert lag.sensors == SensorRates(imu_latency_ms=4.0, gps_latency_ms=200.0)
    wa, wb = World(base), World(lag)
    u = [0.9] * 4  # climb: the readings change every step
    az_a, az_b, gps_a, gps_b = [], [], [], []
    for _ in range(400):
        az_a.append(wa.step(u).az)
        az_b.append(wb.step(u).az)
        ga, gb = wa.gps_due(), wb.gps_due()
        if ga is not None:
            gps_a.append(ga.alt_m)
            gps_b.append(gb.alt_m)
    assert az_b[10:] == az_a[8:-2]  # 4 ms = 2 steps at 500 Hz
    assert gps_b[2:] == pytest.approx(gps_a[:-2], abs=1e-9)  # 200 ms = 2 fixes at 10 Hz


def test_dryden_gusts_have_their_intensity_and_are_seeded():
    sc = parse_scenario({"seed": 3, "environment": {"wind": [3.0, 0.0, 0.0], "turbulence": [1.0, 0.8, 0.5]}})
    w = World(sc)
    g = w.gusts
    xs = [tuple(g.step()) for _ in range(100_000)]
    import numpy as np
    a = np.asarray(xs)
    assert a.std(axis=0) == pytest.approx([1.0, 0.8, 0.5], rel=0.15)
    w2 = World(sc)
    assert tuple(w2.gusts.step()) == xs[0]  # same seed, same gusts
    # the wind the plant sees carries them; without turbulence there is no generator
    w2.step([0.0] * 4)
    assert w2.plant.wind_ned != [3.0, 0.0, 0.0]
    assert World(parse_scenario({})).gusts is None


def test_setpoints_carry_missing_axes():
    s = parse_scenario({"setpoint": [{"t": 1.0, "z": -1.0}, {"t": 5.0, "x": 2.0, "yaw_deg": 90}]})
    a, b = s.setpoints
    assert (a.x, a.y, a.z, a.yaw_deg) == (0.0, 0.0, -1.0, None) and math.isnan(a.yaw_rad)
    assert (b.x, b.y, b.z) == (2.0, 0.0, -1.0) and b.yaw_rad == pytest.approx(math.pi / 2)
    assert s.setpoint_at(0.5) is None and s.setpoint_at(1.0) is a and s.setpoint_at(99.0) is b


# -- World ---------------------------------------------------------------------------------------
def hover_u(world: World) -> float:
    v = world.scenario.vehicle
    return math.sqrt(world.mass * G / (4.0 * v.b)) / v.w_max


def test_time_and_first_sample():
    w = World(parse_scenario({"rate_hz": 300}))
    s = w.first_sample()
    assert s.time_us == 0 and w.time_us == 0 and s.az == pytest.approx(-G)
    times = [w.step([0.0] * 4, 0.0).time_us for _ in range(300)]
    assert times[0] == 3333 and times[-1] == 1_000_000
    assert all(b > a for a, b in zip(times, times[1:]))
    assert w.step([0] * 4) is s  # one reused instance


def test_rests_on_ground_then_hovers_at_w_hover():
    w = World(parse_scenario({}))
    for _ in range(1000):
        s = w.step([0.0] * 4, 0.0)
    assert w.truth.z == 0.0 and s.az == pytest.approx(-G)
    w.plant.z = -1.0  # put it in the air, rotors at hover speed
    w.plant.w[:] = [w.scenario.vehicle.w_hover] * 4
    u = [hover_u(w)] * 4
    for _ in range(1000):
        w.step(u, 0.0)
    assert w.truth.z == pytest.approx(-1.0, abs=1e-6)


def test_mass_event_applied_at_its_time():
    w = World(parse_scenario({"rate_hz": 500, "event": [{"t": 0.5, "mass": 0.686}, {"t": 1.0, "mass": 0.486}]}))
    masses = []
    for _ in range(750):
        w.step([0.0] * 4, 0.0)
        masses.append(w.truth_row()[13])
    # the step starting at t = 0.5 s (the 251st) integrates with the new mass
    assert masses[249] == 0.486 and masses[250] == 0.686
    assert masses[499] == 0.686 and masses[500] == 0.486
    assert w.mass == 0.486


def test_force_event_duration():
    w = World(parse_scenario({"environment": {"drag": 0.0},
                              "event": [{"t": 0.1, "force": [0.0, 0.0, -10.0], "duration": 0.2}]}))
    active = []
    for _ in range(200):
        w.step([0.0] * 4)  # the force is set at the start of a step
        active.append(w.plant.ext_force_ned[2] != 0.0)
    assert active.index(True) == 50 and sum(active) == 100  # 0.2 s at 500 Hz from t = 0.1 s
    assert w.plant.ext_force_ned == [0.0, 0.0, 0.0]
    assert w.truth.z < -0.01  # 10 N up lifted the 0.486 kg vehicle


def test_wind_and_motor_events():
    w = World(parse_scenario({"event": [
        {"t": 0.0, "wind": [1.0, 0.0, 0.0]},
        {"t": 0.01, "wind": [3.0, 0.0, 0.0], "duration": 0.02},
        {"t": 0.02, "motor": 3, "efficiency": 0.5},
        {"t": 0.03, "motor_efficiency": [1.0, 0.9, 1.0, 1.0]}]}))
    assert w.plant.wind_ned == [1.0, 0.0, 0.0]
    seen = []
    for _ in range(25):
        w.step([0.0] * 4)
        seen.append((w.plant.wind_ned[0], tuple(w.plant.motor_efficiency)))
    assert seen[5][0] == 4.0 and seen[-1][0] == 1.0
    assert seen[12][1] == (1.0, 1.0, 0.5, 1.0) and seen[-1][1] == (1.0, 0.9, 1.0, 1.0)


def test_payload_and_gripper_latch():
    w = World(parse_scenario({"payload": {"mass": 0.2}}))
    assert w.payload_attached and w.mass == pytest.approx(0.686)
    w.step([0.0] * 4, 0.0)  # zeros change nothing
    assert w.mass == pytest.approx(0.686)
    w.step([0.0] * 4, 1.0)  # release
    assert not w.payload_attached and w.mass == pytest.approx(0.486)
    w.step([0.0] * 4, 0.0)
    assert w.mass == pytest.approx(0.486)
    w.step([0.0] * 4, -1.0)  # grab
    assert w.mass == pytest.approx(0.686)
    w.step([0.0] * 4, math.nan)  # garbage changes nothing
    assert w.payload_attached


def test_bad_controls_are_safe():
    w = World(parse_scenario({"vehicle": {"motor_tau": 0.0}}))
    w.step([math.nan, -1.0, 2.0, 0.5], 0.0)
    vm = w.scenario.vehicle.w_max
    assert w.plant.w == [0.0, 0.0, vm, 0.5 * vm]


def test_truth_row_and_gps():
    w = World(parse_scenario({}))
    assert len(TRUTH_HEADER.split(",")) == len(w.truth_row()) == 18
    assert TRUTH_HEADER.startswith("t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,mass,w1")
    fixes = [w.gps_due()]
    for _ in range(500):
        w.step([0.0] * 4)
        fixes.append(w.gps_due())
    got = [g.time_us for g in fixes if g is not None]
    assert got == [k * 100000 for k in range(11)]


def test_world_step_cost_reported():
    w = World(load_scenario(SCENARIOS / "noise_high.toml"))
    w.plant.z = -100.0
    u = [hover_u(w)] * 4
    w.first_sample()
    n = 5000
    t0 = time.perf_counter()
    for _ in range(n):
        w.step(u, 0.0)
        w.gps_due()
    us = (time.perf_counter() - t0) / n * 1e6
    print(f"World.step + gps_due: {us:.2f} us")  # (reported: timing figures are the benchmarks')
    assert type(w.plant.z) is float and w.plant.z < -90.0  # plain floats; still in the air
