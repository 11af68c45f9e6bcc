"""PX4's hover-thrust estimator (fc/estimation/hover_thrust.py) and the px4_hte baseline.

The first six tests are PX4's own unit tests (PX4-Autopilot
src/modules/mc_hover_thrust_estimator/zero_order_hover_thrust_ekf_test.cpp) with their inputs,
their loop and their tolerances. Their noise comes from the same pseudo-random sequence: each test
seeds ``std::default_random_engine`` with 42, which in libstdc++ is ``minstd_rand0``, and draws
``std::normal_distribution<float>`` (Marsaglia's polar method, one value saved for the next call),
twice per step (thrust, then acceleration, the thrust draw even when its noise is 0).
"""
from __future__ import annotations

import numpy as np
import pytest

from fc.airframe import G, Vehicle
from fc.control import PidController, controller_params
from fc.estimation.hover_thrust import IN_AIR_HEIGHT_M, PERIOD_S, HoverThrustEstimator, ZeroOrderHoverThrustEkf
from fc.messages import Reference, StateEstimate
from fc.registry import default_store

F32 = np.float32
G32 = F32(G)


class _MinstdRand0:
    """libstdc++ std::default_random_engine: x = 16807 x mod (2^31 - 1)."""

    def __init__(self, seed: int):
        self.x = seed % 2147483647 or 1

    def __call__(self) -> int:
        self.x = (16807 * self.x) % 2147483647
        return self.x


class _NormalF32:
    """libstdc++ std::normal_distribution<float> (polar method) over generate_canonical<float>."""

    def __init__(self):
        self.saved = None

    @staticmethod
    def _canonical(g) -> np.float32:
        r = F32(g() - 1) / F32(2147483646.0)  # float(2147483646) = 2^31
        return r if r < 1.0 else np.nextafter(F32(1.0), F32(0.0))

    def __call__(self, g) -> float:
        if self.saved is not None:
            v, self.saved = self.saved, None
            return float(v)
        while True:
            x = F32(F32(2.0) * self._canonical(g) - 1.0)
            y = F32(F32(2.0) * self._canonical(g) - 1.0)
            r2 = F32(x * x + y * y)
            if not (r2 > 1.0 or r2 == 0.0):
                break
        mult = F32(np.sqrt(F32(-2.0) * np.log(r2) / r2))
        self.saved = F32(x * mult)
        return float(F32(y * mult))


class _Fixture:
    """PX4's ZeroOrderHoverThrustEkfTest: a default filter, dt 0.02 s, the generator seeded 42."""

    DT = F32(0.02)

    def __init__(self):
        self.ekf = ZeroOrderHoverThrustEkf()
        self.gen = _MinstdRand0(42)
        self.dist = _NormalF32()

    def run(self, hover_thrust_true, thrust, time, accel_noise=0.0, thr_noise=0.0) -> ZeroOrderHoverThrustEkf:
        t = F32(0.0)
        while t <= F32(time):  # for (float t = 0.f; t <= time; t += _dt)
            self.ekf.predict(float(self.DT))
            noisy_thrust = F32(thrust) + F32(thr_noise) * F32(self.dist(self.gen))
            accel_theory = G32 * F32(thrust) / F32(hover_thrust_true) - G32
            noisy_accel = accel_theory + F32(accel_noise) * F32(self.dist(self.gen))
            self.ekf.fuse_acc_z(float(noisy_accel), float(noisy_thrust))
            t = F32(t + self.DT)
        return self.ekf


ACCEL_NOISE_VAR_MIN = 1.0  # constrained in the implementation


def test_px4_static_case():
    s = _Fixture().run(0.5, 0.5, 2.0)
    assert s.hover_thr == pytest.approx(0.5, abs=1e-4)
    assert s.state_var == pytest.approx(0.0, abs=1e-3)
    assert s.acc_var == pytest.approx(ACCEL_NOISE_VAR_MIN, abs=1.0)


def test_px4_static_convergence_0p5_to_0p72_within_0p01_in_2s():
    s = _Fixture().run(0.72, 0.72, 2.0)
    assert s.hover_thr == pytest.approx(0.72, abs=1e-2)
    assert s.state_var == pytest.approx(0.0, abs=1e-3)
    assert s.acc_var == pytest.approx(ACCEL_NOISE_VAR_MIN, abs=1.0)


def test_px4_static_convergence_with_noise():
    s = _Fixture().run(0.72, 0.72, 10.0, 3.0)
    assert s.hover_thr == pytest.approx(0.72, abs=5e-2)
    assert s.state_var == pytest.approx(0.0, abs=1e-3)
    assert s.acc_var == pytest.approx(9.0, abs=0.2 * 9.0)


def test_px4_large_accel_noise_and_bias():
    s = _Fixture().run(0.72, 0.4, 15.0, 7.0)
    assert s.hover_thr == pytest.approx(0.72, abs=7e-2)
    assert s.state_var == pytest.approx(0.0, abs=1e-3)
    assert s.acc_var == pytest.approx(49.0, abs=0.2 * 49.0)


def test_px4_thrust_and_accel_noise():
    s = _Fixture().run(0.6, 0.72, 15.0, 2.0, 0.01)
    assert s.hover_thr == pytest.approx(0.6, abs=5e-2)
    assert s.state_var == pytest.approx(0.0, abs=1e-3)
    assert s.acc_var == pytest.approx(4.0, abs=0.4 * 4.0)


def test_px4_hover_thrust_jump():
    f = _Fixture()
    f.run(0.8, 0.8, 10.0, 2.0, 0.01)
    s = f.run(0.3, 0.3, 10.0, 2.0, 0.01)
    assert s.hover_thr == pytest.approx(0.3, abs=5e-2)
    assert s.state_var == pytest.approx(0.0, abs=1e-3)
    assert s.acc_var == pytest.approx(4.0, abs=2.0 * 4.0)


def test_gate_rejects_and_recovery_bumps_the_variance():
    """A jump the gate rejects (innovation beyond 3 SD) leaves the state alone; once the signed
    test ratio's 1 s low-pass passes 0.2 the variance is bumped until measurements pass again."""
    ekf = ZeroOrderHoverThrustEkf()
    for _ in range(500):  # settle at 0.5 (variance small, R at its floor)
        ekf.predict(0.02)
        ekf.fuse_acc_z(0.0, 0.5)
    p0 = ekf.state_var
    ekf.predict(0.02)
    ekf.fuse_acc_z(0.0, 0.8)  # hovers at 0.8: 5.9 m/s^2 less than 0.5 predicts, rejected
    assert ekf.innov_test_ratio > 1.0 and ekf.hover_thr == 0.5
    seen_bump = False
    for _ in range(400):
        before = ekf.state_var
        ekf.predict(0.02)
        ekf.fuse_acc_z(0.0, 0.8)  # the true hover thrust is now 0.8
        seen_bump |= ekf.state_var > before + 1e-12 and ekf.innov_test_ratio >= 1.0
    assert seen_bump and ekf.state_var != p0
    assert ekf.hover_thr > 0.52  # accepted again: moving toward 0.8 (slowly: R sits at its floor)


def _hte(**params):
    st = default_store()
    for k, v in params.items():
        st.set(k, v)
    return HoverThrustEstimator(st, 0.5), st


def test_module_runs_at_px4_rate_only_in_air_and_resets_when_disarmed():
    hte, _ = _hte()
    dt = 0.002
    fused = [hte.update(dt, True, False, 0.2, 0.0, 0.0, 0.0, 0.5) for _ in range(100)]
    assert not any(fused) and not hte.in_air  # below IN_AIR_HEIGHT_M: not in air yet
    fused = [hte.update(dt, True, False, IN_AIR_HEIGHT_M + 0.1, 0.0, 0.0, 0.0, 0.5) for _ in range(500)]
    assert hte.in_air and sum(fused) == pytest.approx(1.0 / PERIOD_S, abs=1)  # 100 Hz, as PX4's EKF2
    hte.update(dt, True, False, 0.1, 0.0, 0.0, 0.0, 0.5)
    assert hte.in_air  # latched until landed
    hte.update(dt, True, True, 0.1, 0.0, 0.0, 0.0, 0.5)
    assert not hte.in_air
    hte.ekf.hover_thr = 0.6
    for _ in range(10):
        hte.update(dt, False, True, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert hte.hover_thrust == 0.5 and hte.ekf.state_var == pytest.approx(0.01)  # HTE_HT_ERR_INIT^2


def test_module_valid_after_two_seconds_and_range_around_thr_hover():
    hte, _ = _hte()
    dt = 0.002
    t_valid = None
    for k in range(3000):
        hte.update(dt, True, False, 1.0, 0.0, 0.0, 0.0, 0.62)  # true hover thrust 0.62
        if hte.valid and t_valid is None:
            t_valid = k * dt
    assert t_valid is not None and t_valid >= 2.0  # PX4: 2 s of "variance < 0.001" first
    assert hte.hover_thrust == pytest.approx(0.62, abs=0.01)
    for _ in range(3000):
        hte.update(dt, True, False, 1.0, 0.0, 0.0, 0.0, 0.85)  # beyond MPC_THR_HOVER + HTE_THR_RANGE
    assert hte.hover_thrust <= 0.5 + 0.2 + 1e-9


def test_module_trusts_the_acceleration_less_at_speed():
    hte, _ = _hte()
    hte.in_air = True
    for _ in range(10):
        hte.update(0.002, True, False, 1.0, 4.5, 0.0, 0.0, 0.5)  # |vz| 4.5 m/s, HTE_VZ_THR 2
    assert hte.ekf.acc_var_scale == pytest.approx((4.5 - 2.0 + 1.0) ** 2)
    for _ in range(10):
        hte.update(0.002, True, False, 1.0, 0.0, 12.0, 0.0, 0.5)  # 12 m/s horizontal, HTE_VXY_THR 10
    assert hte.ekf.acc_var_scale == pytest.approx(9.0)
    for _ in range(10):
        hte.update(0.002, True, False, 1.0, 0.5, 1.0, 0.0, 0.5)
    assert hte.ekf.acc_var_scale == 1.0


# ---- the px4_hte baseline: PidController with MPC_USE_HTE ------------------------------------
def _pid(name):
    st = default_store()
    for k, v in controller_params(name).items():
        st.set(k, v)
    return PidController(Vehicle(), st), st


def test_pid_hover_thrust_starts_from_the_same_mass_guess_as_the_asmc():
    ctrl, st = _pid("px4_hte")
    v = Vehicle()
    assert ctrl.hover_thrust == pytest.approx(st.get("ASMC_M0") * G / v.thrust_max)
    st.set("ASMC_M0", 0.34)
    ctrl.reset()
    assert ctrl.mass_hat == pytest.approx(0.34)
    assert ctrl.hte.hover_thrust == pytest.approx(0.34 * G / v.thrust_max)


def test_valid_estimate_replaces_the_hover_thrust_without_a_thrust_step():
    """PX4 PositionControl::updateHoverThrust: i_z += (h_new - h) g / h_new, so at hover (a_z = 0
    before the integrator) the collective does not move."""
    for name, moves in (("px4_hte", True), ("pid", False)):
        ctrl, _ = _pid(name)
        est, ref = StateEstimate(), Reference()
        est.z = ref.z = -1.0
        h_true = 0.56
        thrusts, hs = [], []
        for _k in range(3500):
            # a vehicle whose hover thrust is 0.56: the measured vertical acceleration follows
            # from the last commanded thrust (the integrator makes it hover meanwhile)
            est.az_up = G * ctrl.wrench.thrust / ctrl.thrust_max / h_true - G
            w = ctrl.update(est, ref, 0.002)
            thrusts.append(w.thrust)
            hs.append(ctrl.hover_thrust)
        steps = np.abs(np.diff(thrusts))
        if moves:
            assert ctrl.hte.valid and ctrl.hover_thrust == pytest.approx(h_true, abs=0.01)
            assert ctrl.mass_hat == pytest.approx(h_true * ctrl.thrust_max / G, rel=0.02)
            i = int(np.flatnonzero(np.diff(hs))[0])  # the first replacement
            assert steps[i] < 1e-3 * thrusts[i]
        else:
            assert ctrl.hover_thrust == hs[0] and ctrl.mass_hat == pytest.approx(0.486)
