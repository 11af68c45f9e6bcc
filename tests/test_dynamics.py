"""Plant: eq. (1)-(8) in NED / FRD, RK4 against scipy, ground contact, signs, cost."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fc.airframe import G, Vehicle
from sim_bridge.dynamics import STATE_NAMES, Plant, euler_from_quat, quat_from_euler

DT = 0.002


def airborne(vehicle: Vehicle | None = None, z: float = -10.0, w: float | None = None) -> Plant:
    v = vehicle or Vehicle()
    pl = Plant(v)
    w = v.w_hover if w is None else w
    pl.set_state([0.0, 0.0, z, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, w, w, w, w])
    assert not pl.on_ground
    return pl


def test_hover_speed_table_one():
    assert Vehicle().w_hover == pytest.approx(199.9, abs=0.05)


def test_hover_holds_altitude():
    v = Vehicle()
    pl = airborne(v, z=-5.0)
    cmd = [v.w_hover] * 4
    for _ in range(int(5.0 / DT)):
        pl.step(DT, cmd)
    assert pl.z == pytest.approx(-5.0, abs=1e-6)
    assert abs(pl.vz) < 1e-6
    assert pl.accel_ned[2] == pytest.approx(0.0, abs=1e-9)
    assert pl.specific_force_body()[2] == pytest.approx(-G, abs=1e-9)


@pytest.mark.parametrize("motor_tau,dt,tol", [(0.02, 0.002, 3e-8), (0.02, 0.001, 3e-9), (0.0, 0.002, 3e-8)])
def test_rk4_matches_solve_ivp(motor_tau, dt, tol):
    """Free flight with rates, motor lag, drag, wind and force: RK4 vs DOP853 at 1e-12."""
    v = Vehicle(motor_tau=motor_tau, geometry="x")
    pl = Plant(v)
    pl.drag_coeff = 0.1
    pl.wind_ned[:] = [1.0, -0.5, 0.2]
    pl.ext_force_ned[:] = [0.05, 0.1, -0.2]
    qw, qx, qy, qz = quat_from_euler(0.2, -0.1, 0.7)
    wh = v.w_hover
    w0 = [wh * 0.9, wh * 1.1, wh * 0.95, wh * 1.02]
    cmd = [wh * 1.05, wh * 0.97, wh * 1.01, wh * 0.99]
    if motor_tau == 0.0:
        w0 = cmd[:]
    s0 = [1.0, -2.0, -20.0, 0.5, -0.3, 0.2, qw, qx, qy, qz, 0.8, -0.5, 0.3, *w0]
    pl.set_state(s0)
    t_end = 1.0
    for _ in range(int(round(t_end / dt))):
        pl.step(dt, cmd)
    ref = solve_ivp(lambda t, s: pl.derivative(s, cmd), (0.0, t_end), s0, method="DOP853",
                    rtol=1e-12, atol=1e-12).y[:, -1]
    got = np.array(pl.get_state())
    ref[6:10] /= np.linalg.norm(ref[6:10])
    scale = np.maximum(1.0, np.abs(ref))
    err = np.abs(got - ref) / scale
    worst = int(np.argmax(err))
    assert err.max() < tol, f"{STATE_NAMES[worst]}: rk4 {got[worst]} vs ivp {ref[worst]}"
    assert abs(pl.p) > 0.1  # really rotating


def test_rk4_fourth_order():
    v = Vehicle()
    wh = v.w_hover
    cmd = [wh * 1.05, wh * 0.97, wh * 1.01, wh * 0.99]
    s0 = [0, 0, -50, 0.5, -0.3, 0.2, *quat_from_euler(0.2, -0.1, 0.7), 0.8, -0.5, 0.3, wh, wh, wh, wh]

    def run(dt):
        pl = Plant(v)
        pl.set_state(s0)
        for _ in range(int(round(0.5 / dt))):
            pl.step(dt, cmd)
        return np.array(pl.get_state())

    ref = run(0.0005)
    e1 = np.abs(run(0.01) - ref).max()
    e2 = np.abs(run(0.005) - ref).max()
    assert e1 / e2 > 12.0  # ~16 for 4th order


def test_quaternion_stays_unit():
    v = Vehicle()
    pl = airborne(v, z=-1000.0)
    pl.p, pl.q, pl.r = 3.0, -2.0, 5.0
    for _ in range(2000):
        pl.step(DT, [v.w_hover] * 4)
    assert pl.qw ** 2 + pl.qx ** 2 + pl.qy ** 2 + pl.qz ** 2 == pytest.approx(1.0, abs=1e-12)


def test_rests_on_ground_with_zero_commands():
    pl = Plant(Vehicle())
    assert pl.on_ground and pl.z == 0.0
    for _ in range(int(2.0 / DT)):
        pl.step(DT, [0.0] * 4)
        assert pl.z == 0.0
    assert pl.on_ground
    assert pl.vz == 0.0 and pl.accel_ned == [0.0, 0.0, 0.0]
    assert pl.specific_force_body() == pytest.approx((0.0, 0.0, -G))


def test_below_hover_stays_on_ground_above_hover_lifts_off():
    v = Vehicle()
    pl = Plant(v)
    for _ in range(500):
        pl.step(DT, [0.95 * v.w_hover] * 4)
    assert pl.on_ground and pl.z == 0.0
    for _ in range(500):
        pl.step(DT, [1.1 * v.w_hover] * 4)
    assert not pl.on_ground
    assert pl.z < -0.05 and pl.vz < 0.0


def test_ground_levels_attitude_keeps_yaw():
    pl = Plant(Vehicle())
    pl.set_attitude_euler(0.2, -0.1, 1.0)
    for _ in range(500):
        pl.step(DT, [0.0] * 4)
    roll, pitch, yaw = pl.euler()
    assert roll == 0.0 and pitch == 0.0
    assert yaw == pytest.approx(1.0, abs=1e-9)


def test_touchdown_stops_without_bounce():
    v = Vehicle()
    pl = airborne(v, z=-1.0, w=0.0)
    landed_at = None
    for i in range(1000):
        pl.step(DT, [0.0] * 4)
        assert pl.z <= 0.0
        if pl.on_ground and landed_at is None:
            landed_at = i
            assert pl.accel_ned[2] < -100.0  # the stop decelerates the vehicle
    assert landed_at is not None and landed_at * DT == pytest.approx(math.sqrt(2.0 / G), abs=0.01)
    assert pl.z == 0.0 and pl.vz == 0.0 and pl.on_ground


def test_nan_and_out_of_range_commands():
    v = Vehicle(motor_tau=0.0)
    pl = airborne(v)
    pl.step(DT, [math.nan, -5.0, 1e6, 100.0])
    assert pl.w == [0.0, 0.0, v.w_max, 100.0]


def test_motor_lag_time_constant():
    v = Vehicle(motor_tau=0.02)
    pl = airborne(v, w=0.0)
    for _ in range(10):  # 20 ms = tau
        pl.step(DT, [200.0] * 4)
    assert pl.w[0] == pytest.approx(200.0 * (1.0 - math.exp(-1.0)), rel=1e-9)


@pytest.mark.parametrize("geometry,left", [("plus", (2,)), ("x", (1, 2))])
def test_roll_sign_left_rotor_up_rolls_right(geometry, left):
    v = Vehicle(geometry=geometry)
    pl = airborne(v)
    cmd = [v.w_hover] * 4
    for i in left:
        cmd[i] *= 1.05
    for _ in range(20):
        pl.step(DT, cmd)
    assert pl.p > 0.0
    assert abs(pl.q) < 0.01 * abs(pl.p)  # only gyroscopic coupling


@pytest.mark.parametrize("geometry,front", [("plus", (3,)), ("x", (0, 2))])
def test_pitch_sign_front_rotor_up_pitches_up(geometry, front):
    v = Vehicle(geometry=geometry)
    pl = airborne(v)
    cmd = [v.w_hover] * 4
    for i in front:
        cmd[i] *= 1.05
    for _ in range(50):
        pl.step(DT, cmd)
    assert pl.q > 0.0 and pl.euler()[1] > 0.0
    assert pl.vx < 0.0  # nose up: thrust tilts backwards


@pytest.mark.parametrize("geometry,ccw", [("plus", (0, 2)), ("x", (0, 1))])
def test_yaw_sign_ccw_rotors_up_yaws_right(geometry, ccw):
    v = Vehicle(geometry=geometry)
    pl = airborne(v)
    cmd = [v.w_hover * 0.98] * 4
    for i in ccw:
        cmd[i] = v.w_hover * 1.02
    for _ in range(50):
        pl.step(DT, cmd)
    assert pl.r > 0.0 and pl.euler()[2] > 0.0


def test_angular_momentum_with_rotor_momentum_is_conserved():
    # negligible rotor forces; two CCW rotors spinning: h = [0, 0, -Jr Omega_bar] (points up)
    v = Vehicle(b=1e-15, d=1e-15, motor_tau=0.0)
    pl = airborne(v, z=-1e6, w=0.0)
    w_r = [250.0, 0.0, 250.0, 0.0]  # plus: rotors 1 and 3 are CCW
    pl.w[:] = w_r
    pl.p, pl.q, pl.r = 1.0, -0.7, 0.4

    def world_momentum():
        hz = -v.Jr * 500.0
        lb = np.array([v.Ixx * pl.p, v.Iyy * pl.q, v.Izz * pl.r + hz])
        qw, qx, qy, qz = pl.qw, pl.qx, pl.qy, pl.qz
        R = np.array([
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
            [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
            [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]])
        return R @ lb

    L0 = world_momentum()
    for _ in range(1000):
        pl.step(DT, w_r)
    assert np.allclose(world_momentum(), L0, atol=1e-9)
    assert not np.allclose([pl.p, pl.q], [1.0, -0.7], atol=1e-3)  # the gyroscopic term acted


def test_mass_and_external_force_at_run_time():
    v = Vehicle()
    pl = airborne(v)
    pl.drag_coeff = 0.0
    pl.mass = 0.686
    pl.ext_force_ned[:] = [0.3, 0.0, 0.0]
    pl.step(DT, [v.w_hover] * 4)
    assert pl.accel_ned[2] == pytest.approx(G * (1.0 - 0.486 / 0.686), rel=1e-6)
    assert pl.accel_ned[0] == pytest.approx(0.3 / 0.686, rel=1e-3)


def test_wind_drag_pushes_downwind():
    v = Vehicle()
    pl = airborne(v)
    pl.drag_coeff = 0.05
    pl.wind_ned[:] = [3.0, 0.0, 0.0]
    pl.step(DT, [v.w_hover] * 4)
    assert pl.accel_ned[0] == pytest.approx(0.05 * 3.0 / v.mass, rel=1e-2)


def test_motor_efficiency_scales_thrust():
    v = Vehicle(motor_tau=0.0)
    pl = airborne(v)
    pl.set_motor_efficiency([0.5, 1.0, 1.0, 1.0])
    pl.step(DT, [v.w_hover] * 4)
    assert pl.thrust() == pytest.approx(3.5 * v.b * v.w_hover ** 2)
    assert pl.p > 0.0  # plus: the right rotor (1) is weak -> rolls right


def test_euler_roundtrip():
    for rpy in [(0.1, -0.2, 0.3), (-1.0, 0.5, -2.5), (0.0, 0.0, math.pi - 1e-3)]:
        assert euler_from_quat(*quat_from_euler(*rpy)) == pytest.approx(rpy, abs=1e-12)


def test_step_cost_reported():
    v = Vehicle()
    pl = airborne(v, z=-100.0)
    cmd = [v.w_hover * 1.001, v.w_hover * 0.999, v.w_hover, v.w_hover]
    n = 5000
    t0 = time.perf_counter()
    for _ in range(n):
        pl.step(DT, cmd)
    us = (time.perf_counter() - t0) / n * 1e6
    print(f"Plant.step: {us:.2f} us")  # (reported: timing figures are the benchmarks')
    assert all(type(getattr(pl, k)) is float for k in ("x", "y", "z", "vx", "vy", "vz"))  # no numpy in the hot path
