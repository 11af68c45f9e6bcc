"""Sensors: values at rest, noise statistics and reproducibility, baro, rates, GPS."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fc.airframe import G, Vehicle
from fc.messages import FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG, SensorSample
from sim_bridge.dynamics import Plant
from sim_bridge.sensors import (
    EARTH_RADIUS_M,
    MAG_NED_GAUSS,
    NoiseConfig,
    SensorRates,
    SensorSuite,
    isa_altitude_m,
    isa_pressure_hpa,
)

ALL = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
NOISE = NoiseConfig(accel=0.05, gyro=0.005, mag=0.005, baro_alt=0.05, gps_pos=0.3, gps_vel=0.1,
                    accel_bias=(0.1, -0.2, 0.05), gyro_bias=(0.01, 0.0, -0.02))


def collect(suite: SensorSuite, plant: Plant, n: int, dt_us: int = 2000):
    out = SensorSample()
    rows = []
    for k in range(n):
        suite.sample(plant, k * dt_us, out)
        rows.append((out.ax, out.ay, out.az, out.gx, out.gy, out.gz, out.mx, out.my, out.mz,
                     out.pressure_alt_m, out.fields_updated))
    return np.array(rows)


def test_at_rest_no_noise():
    pl = Plant(Vehicle())
    s = SensorSuite(NoiseConfig(), seed=1, home_alt_m=488.0).sample(pl, 0, SensorSample())
    assert (s.ax, s.ay, s.az) == pytest.approx((0.0, 0.0, -G))
    assert (s.gx, s.gy, s.gz) == (0.0, 0.0, 0.0)
    assert (s.mx, s.my, s.mz) == pytest.approx(MAG_NED_GAUSS)
    assert s.pressure_alt_m == pytest.approx(488.0, abs=1e-6)
    assert s.abs_pressure_hpa == pytest.approx(isa_pressure_hpa(488.0))
    assert s.temperature_c == pytest.approx(15.0 - 0.0065 * 488.0)
    assert s.fields_updated == ALL


def test_body_frame_rotation():
    pl = Plant(Vehicle())
    pl.set_attitude_euler(0.0, 0.0, math.pi / 2)  # facing east
    s = SensorSuite().sample(pl, 0, SensorSample())
    # north field appears on the body's left (-y)
    assert (s.mx, s.my, s.mz) == pytest.approx((0.0, -MAG_NED_GAUSS[0], MAG_NED_GAUSS[2]), abs=1e-12)
    pl.set_attitude_euler(0.3, 0.0, 0.0)  # rolled right on the ground (before the plant levels it)
    s = SensorSuite().sample(pl, 0, SensorSample())
    assert s.ay == pytest.approx(-G * math.sin(0.3)) and s.az == pytest.approx(-G * math.cos(0.3))


def test_noise_statistics_match_config():
    pl = Plant(Vehicle())
    rows = collect(SensorSuite(NOISE, seed=7), pl, 20000)
    acc, gyr = rows[:, 0:3] - [0.0, 0.0, -G], rows[:, 3:6]
    assert acc.mean(axis=0) == pytest.approx(NOISE.accel_bias, abs=0.003)
    assert gyr.mean(axis=0) == pytest.approx(NOISE.gyro_bias, abs=3e-4)
    assert acc.std(axis=0) == pytest.approx([0.05] * 3, rel=0.03)
    assert gyr.std(axis=0) == pytest.approx([0.005] * 3, rel=0.03)
    mag = rows[rows[:, 10].astype(int) & FIELDS_MAG > 0][:, 6:9] - MAG_NED_GAUSS
    assert mag.std(axis=0) == pytest.approx([0.005] * 3, rel=0.05)
    baro = rows[rows[:, 10].astype(int) & FIELDS_BARO > 0][:, 9] - 488.0
    assert baro.std() == pytest.approx(0.05, rel=0.08) and abs(baro.mean()) < 0.01
    # independent axes and samples
    assert abs(np.corrcoef(acc[:, 0], acc[:, 1])[0, 1]) < 0.03
    assert abs(np.corrcoef(acc[:-1, 2], acc[1:, 2])[0, 1]) < 0.03


def test_same_seed_same_samples_other_seed_differs():
    pl = Plant(Vehicle())
    a = collect(SensorSuite(NOISE, seed=3), pl, 5000)
    b = collect(SensorSuite(NOISE, seed=3), pl, 5000)
    c = collect(SensorSuite(NOISE, seed=4), pl, 5000)
    assert np.array_equal(a, b)
    assert not np.allclose(a[:, 0], c[:, 0])


def test_baro_monotone_with_altitude():
    pl = Plant(Vehicle())
    suite = SensorSuite(NoiseConfig(), home_alt_m=100.0, rates=SensorRates(baro_hz=2000.0))
    out = SensorSample()
    last_p = math.inf
    for k, z in enumerate(np.linspace(0.0, -500.0, 51)):
        pl.z = float(z)
        suite.sample(pl, k * 1000, out)
        assert out.fields_updated & FIELDS_BARO == FIELDS_BARO
        assert out.abs_pressure_hpa < last_p
        assert out.pressure_alt_m == pytest.approx(100.0 - z, abs=1e-6)
        last_p = out.abs_pressure_hpa
    assert isa_pressure_hpa(0.0) == pytest.approx(1013.25)
    assert isa_altitude_m(isa_pressure_hpa(1234.5)) == pytest.approx(1234.5, abs=1e-9)
    assert isa_pressure_hpa(1000.0) == pytest.approx(898.75, abs=0.05)  # ISA table


def test_group_rates_and_whole_groups():
    pl = Plant(Vehicle())
    rows = collect(SensorSuite(NOISE, rates=SensorRates(mag_hz=100.0, baro_hz=50.0)), pl, 500)  # 1 s
    f = rows[:, 10].astype(int)
    assert all(x & (FIELDS_ACCEL | FIELDS_GYRO) == FIELDS_ACCEL | FIELDS_GYRO for x in f)
    assert all((x & FIELDS_MAG) in (0, FIELDS_MAG) and (x & FIELDS_BARO) in (0, FIELDS_BARO) for x in f)
    assert sum(x & FIELDS_MAG > 0 for x in f) == 100
    assert sum(x & FIELDS_BARO > 0 for x in f) == 50
    assert f[0] == ALL


def test_gps_10hz_and_geometry():
    pl = Plant(Vehicle())
    pl.x, pl.y, pl.z = 111.0, -50.0, -20.0
    pl.vx, pl.vy, pl.vz = 1.0, 2.0, -0.5
    suite = SensorSuite(NoiseConfig(), home_lat=47.0, home_lon=8.0, home_alt_m=400.0)
    fixes = [g for k in range(1000) if (g := suite.gps(pl, k * 2000)) is not None]  # 2 s at 500 Hz
    assert len(fixes) == 20
    assert all(b.time_us - a.time_us == 100000 for a, b in zip(fixes, fixes[1:]))
    g = fixes[0]
    assert g.lat_deg == pytest.approx(47.0 + math.degrees(111.0 / EARTH_RADIUS_M), abs=1e-12)
    assert g.lon_deg == pytest.approx(8.0 - math.degrees(50.0 / (EARTH_RADIUS_M * math.cos(math.radians(47.0)))))
    assert g.alt_m == pytest.approx(420.0)
    assert (g.vn, g.ve, g.vd) == (1.0, 2.0, -0.5)
    assert g.fix_type == 3 and g.eph_m > 0.0


def test_gps_noise():
    pl = Plant(Vehicle())
    suite = SensorSuite(NOISE, seed=5, home_lat=0.0, home_lon=0.0, home_alt_m=0.0,
                        rates=SensorRates(gps_hz=1000.0))
    fixes = [suite.gps(pl, k * 1000) for k in range(5000)]
    north = np.array([math.radians(g.lat_deg) * EARTH_RADIUS_M for g in fixes])
    vd = np.array([g.vd for g in fixes])
    assert north.std() == pytest.approx(0.3, rel=0.06)
    assert vd.std() == pytest.approx(0.1, rel=0.06)
    assert fixes[0].eph_m == pytest.approx(0.3)


def test_imu_saturates_at_its_range():
    """+-16 g and +-2000 deg/s, as a real IMU reports a touchdown's one-step stop (the plant zeroes
    the vertical speed within a step: 0.4 m/s in 2 ms is 20 g): clipped, never beyond."""
    from sim_bridge.sensors import ACCEL_RANGE, GYRO_RANGE

    assert ACCEL_RANGE == pytest.approx(16 * 9.80665) and GYRO_RANGE == pytest.approx(math.radians(2000))
    pl = Plant(Vehicle())
    pl.accel_ned = [300.0, -300.0, -250.0]  # NED, m/s^2 (up 25 g: specific force -z beyond range)
    pl.p, pl.q, pl.r = 50.0, -50.0, 1.0
    s = SensorSuite().sample(pl, 0, SensorSample())
    assert (s.ax, s.ay, s.az) == (ACCEL_RANGE, -ACCEL_RANGE, -ACCEL_RANGE)
    assert (s.gx, s.gy, s.gz) == (GYRO_RANGE, -GYRO_RANGE, 1.0)
    pl.accel_ned = [1.0, 2.0, 3.0]  # within range: untouched
    s = SensorSuite().sample(pl, 0, SensorSample())
    assert (s.ax, s.ay, s.az) == pytest.approx((1.0, 2.0, 3.0 - G))
