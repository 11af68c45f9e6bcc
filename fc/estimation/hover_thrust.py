"""PX4's hover-thrust estimator (``mc_hover_thrust_estimator``), ported for the ``px4_hte`` baseline.

Two parts, as in PX4-Autopilot ``src/modules/mc_hover_thrust_estimator/``:

:class:`ZeroOrderHoverThrustEkf` -- ``zero_order_hover_thrust_ekf.cpp/.hpp``, line by line. One
state, the hover thrust ``Th`` (normalised collective thrust that balances gravity). Noise-driven
constant model and a measurement of the vertical acceleration (z up)::

    predict:  P += Q dt^2                                   (sic: PX4 scales the variance by dt^2)
    h(T, Th) = g T / Th - g,    H = -g T / Th^2             (T: vertical thrust, normalised)
    S = max(H P H + R s, R s),  K = P H / S,   ratio = innov^2 / (gate^2 S)
    ratio < 1:                 Th += K innov (clamped to [Th_min, Th_max]), P = (1 - K H) P in [1e-10, 1]
    else, if |lpf(sign(innov) min(ratio, 1))| > 0.2:      P += 1e3 Q dt^2   (recovery: bump the variance)
    R <- (1 - a) R + a (res_nb^2 + H P H), in [1, 400],  a = dt / (2 s + dt),  res_nb = residual - lpf(residual, 1 s)

``R`` is learnt from the residuals (Akhlaghi et al. 2017); ``s`` (``setMeasurementNoiseScale``)
is the square of the speed-dependent factor below. The defaults of the bare filter are PX4's
(Th 0.5, P 0.01, Q 12.5e-6, gate 3, R 5 (m/s^2)^2, Th in [0.1, 0.9]); its unit tests
(``zero_order_hover_thrust_ekf_test.cpp``) are reproduced in tests/test_hover_thrust.py.

:class:`HoverThrustEstimator` -- ``MulticopterHoverThrustEstimator.cpp``: the module around the
filter, with PX4's parameters and defaults (``hover_thrust_estimator_params.yaml``):

* runs on every local-position update. PX4's EKF2 publishes it every ``EKF2_PREDICT_US`` = 10 ms,
  with ``az`` the mean of the IMU's delta velocities over that interval (EKF2's output predictor,
  ``getVelocityDerivative``): that boxcar mean is the acceleration low-pass. Here :meth:`update`
  is called every control step with the fc's measured vertical acceleration (``est.az_up``) and
  the vertical thrust then acting; it averages the acceleration and fuses every
  :data:`PERIOD_S`, so the filter sees PX4's rate (its process noise ``Q dt^2`` depends on it);
* only while armed and in air: ``in_air`` latches once not landed and the height above home
  exceeds :data:`IN_AIR_HEIGHT_M` and clears on landing (PX4: ``dist_bottom > 1 m``; see below);
  disarmed resets the filter to MPC_THR_HOVER, HTE_HT_ERR_INIT and R = 5;
* measurement noise scale ``max(|vz| - HTE_VZ_THR + 1, |v_xy| - HTE_VXY_THR + 1, 1)``: above those
  speeds drag and prop wash bias the acceleration, so it is trusted less;
* hover thrust bounded to ``MPC_THR_HOVER -+ HTE_THR_RANGE`` (clamped to [0, 0.8] / [0.2, 0.9]);
* ``valid`` = variance below 0.001 (and, to become valid, the test ratio below 1), true only
  after 2 s of that (PX4's hysteresis; false at once);
* the thrust fed in is the *allocated* vertical thrust, the collective minus what the mixer could
  not allocate, rotated to the vertical with the attitude estimate (``T cos(phi) cos(theta)``).

The one deviation: PX4 latches ``in_air`` at 1 m of height above ground. The paper's scenarios
hover at exactly 1 m, where that test would be decided by sensor noise (a take-off that does not
overshoot would never start the estimator). :data:`IN_AIR_HEIGHT_M` is 0.5 m: the guard against
ground contact that PX4's test stands for is kept, the threshold is below the hover height.

How PX4's position controller uses the estimate (``MPC_USE_HTE``): see :mod:`fc.control.pid`.
Plain floats, no allocation per step.
"""
from __future__ import annotations

from fc.airframe import G
from fc.params import ParamDef

PERIOD_S = 0.01  # s: PX4 EKF2's local-position period (EKF2_PREDICT_US = 10 ms)
IN_AIR_HEIGHT_M = 0.5  # m above home: in_air latch (PX4: dist_bottom > 1 m; see the module doc)
VALID_HYST_S = 2.0  # s: false -> true hysteresis of the validity flag (PX4: 2 s)
VALID_VAR_MAX = 0.001  # hover-thrust variance below which the estimate is valid (PX4)
NOISE_LEARN_TAU_S = 2.0  # s: PX4 _noise_learning_time_constant
LPF_TAU_S = 1.0  # s: PX4 _lpf_time_constant (residual bias and signed test ratio)
ACC_VAR_RESET = 5.0  # (m/s^2)^2: PX4 resetAccelNoise()
ACC_VAR_MIN, ACC_VAR_MAX = 1.0, 400.0

PARAMS = [
    ParamDef("HTE_HT_NOISE", 0.0036, 0.0001, 1.0, "1/s",
             "PX4 hover thrust estimator: process noise of the hover thrust (normalised thrust/s)"),
    ParamDef("HTE_ACC_GATE", 3.0, 1.0, 10.0, "SD",
             "PX4 hover thrust estimator: gate of the acceleration innovation test"),
    ParamDef("HTE_HT_ERR_INIT", 0.1, 0.0, 1.0, "",
             "PX4 hover thrust estimator: 1-sigma initial hover thrust uncertainty (normalised thrust)"),
    ParamDef("HTE_VXY_THR", 10.0, 1.0, 20.0, "m/s",
             "PX4 hover thrust estimator: horizontal speed above which the measurement noise grows"),
    ParamDef("HTE_VZ_THR", 2.0, 1.0, 10.0, "m/s",
             "PX4 hover thrust estimator: vertical speed above which the measurement noise grows"),
    ParamDef("HTE_THR_RANGE", 0.2, 0.01, 0.4, "",
             "PX4 hover thrust estimator: largest deviation of the estimate from MPC_THR_HOVER (normalised)"),
]


def _constrain(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


class ZeroOrderHoverThrustEkf:
    """PX4's ``ZeroOrderHoverThrustEkf``: one-state EKF on the hover thrust (normalised, 0..1).

    ``predict(dt)``, ``fuse_acc_z(acc_z_up, thrust_z_up)``; the setters and getters of PX4's class
    as attributes. Defaults are those of PX4's header (the unit tests run on them)."""

    __slots__ = ("hover_thr", "hover_thr_min", "hover_thr_max", "gate_size", "state_var",
                 "process_var", "acc_var", "acc_var_scale", "dt", "innov", "innov_var",
                 "innov_test_ratio", "residual_lpf", "signed_innov_test_ratio_lpf")

    def __init__(self) -> None:
        self.hover_thr = 0.5
        self.hover_thr_min = 0.1
        self.hover_thr_max = 0.9
        self.gate_size = 3.0
        self.state_var = 0.01  # thrust^2
        self.process_var = 12.5e-6  # thrust^2/s^2
        self.acc_var = ACC_VAR_RESET  # (m/s^2)^2
        self.acc_var_scale = 1.0
        self.dt = 0.02
        self.innov = 0.0
        self.innov_var = 0.0
        self.innov_test_ratio = 0.0
        self.residual_lpf = 0.0
        self.signed_innov_test_ratio_lpf = 0.0

    # -- PX4's setters -----------------------------------------------------------------------
    def reset_accel_noise(self) -> None:
        self.acc_var = ACC_VAR_RESET

    def set_hover_thrust(self, hover_thrust: float) -> None:
        self.hover_thr = _constrain(hover_thrust, 0.1, 0.9)

    def set_process_noise_std_dev(self, process_noise: float) -> None:
        self.process_var = process_noise * process_noise

    def set_measurement_noise_scale(self, scale: float) -> None:
        self.acc_var_scale = scale * scale

    def set_hover_thrust_std_dev(self, hover_thrust_noise: float) -> None:
        self.state_var = hover_thrust_noise * hover_thrust_noise

    # -- the filter --------------------------------------------------------------------------
    def predict(self, dt: float) -> None:
        """State constant; covariance only (PX4: ``_state_var += _process_var * dt * dt``)."""
        self.state_var += self.process_var * dt * dt
        self.dt = dt

    def fuse_acc_z(self, acc_z: float, thrust: float) -> None:
        """Fuse one vertical acceleration (m/s^2, up) measured with vertical thrust ``thrust``
        (normalised, up)."""
        th = self.hover_thr
        H = -G * thrust / (th * th)
        R = self.acc_var * self.acc_var_scale
        P = self.state_var
        innov_var = H * P * H + R
        if innov_var < R:
            innov_var = R
        innov = acc_z - (G * thrust / th - G)
        K = P * H / innov_var
        ratio = innov * innov / (self.gate_size * self.gate_size * innov_var)
        residual = innov
        if ratio < 1.0:
            self.hover_thr = _constrain(th + K * innov, self.hover_thr_min, self.hover_thr_max)
            self.state_var = _constrain((1.0 - K * H) * P, 1e-10, 1.0)
            residual = acc_z - (G * thrust / self.hover_thr - G)  # != innov: the state moved
        elif abs(self.signed_innov_test_ratio_lpf) > 0.2:
            # measurements rejected for a while: the hover thrust jumped or the filter diverges
            self.state_var += 1e3 * self.process_var * self.dt * self.dt
        signed = ratio if innov > 0.0 else (-ratio if innov < 0.0 else 0.0)  # matrix::sign(0) = 0
        dt = self.dt
        a = dt / (LPF_TAU_S + dt)
        self.residual_lpf = (1.0 - a) * self.residual_lpf + a * residual
        self.signed_innov_test_ratio_lpf = ((1.0 - a) * self.signed_innov_test_ratio_lpf
                                            + a * _constrain(signed, -1.0, 1.0))
        a = dt / (NOISE_LEARN_TAU_S + dt)
        rnb = residual - self.residual_lpf
        P = self.state_var
        self.acc_var = _constrain((1.0 - a) * self.acc_var + a * (rnb * rnb + H * P * H),
                                  ACC_VAR_MIN, ACC_VAR_MAX)
        self.innov = innov
        self.innov_var = innov_var
        self.innov_test_ratio = ratio


class HoverThrustEstimator:
    """PX4's ``MulticopterHoverThrustEstimator`` around :class:`ZeroOrderHoverThrustEkf`.

    ``update(dt, armed, landed, height, vz, vxy, acc_up, thrust_up) -> bool`` once per control
    step (True when the filter fused this step); ``hover_thrust`` (normalised), ``valid``,
    ``in_air``, ``ekf``. ``store`` supplies the HTE_* parameters and ``thr_hover`` the initial
    hover thrust (PX4: MPC_THR_HOVER)."""

    def __init__(self, store, thr_hover: float):
        self.ekf = ZeroOrderHoverThrustEkf()
        self._store = store
        self.thr_hover = thr_hover
        self.in_air = False
        self.valid = False
        self._valid_since = -1.0  # s of continuous "valid" conditions (hysteresis), -1 = not
        self._acc_sum = 0.0
        self._n = 0
        self._t = 0.0  # s accumulated since the last fusion
        self.fusions = 0
        self._p: dict[str, float] = {}
        for d in PARAMS:
            self._p[d.name] = store.get(d.name) if store is not None and d.name in store else d.default
        self._err_init = self._p["HTE_HT_ERR_INIT"]
        self._apply()
        self.reset()
        if store is not None:
            store.subscribe(self._on_param)

    # -- parameters (PX4 updateParams) -------------------------------------------------------
    def _on_param(self, name: str, value: float) -> None:
        if name in self._p:
            self._p[name] = float(value)
            self._apply()

    def _apply(self) -> None:
        p = self._p
        ekf = self.ekf
        ekf.set_process_noise_std_dev(p["HTE_HT_NOISE"])
        if abs(p["HTE_HT_ERR_INIT"] - self._err_init) > 1.1920929e-07:  # FLT_EPSILON
            ekf.set_hover_thrust_std_dev(p["HTE_HT_ERR_INIT"])
        self._err_init = p["HTE_HT_ERR_INIT"]
        ekf.gate_size = p["HTE_ACC_GATE"]
        self._set_range()
        self._vxy_thr = p["HTE_VXY_THR"]
        self._vz_thr = p["HTE_VZ_THR"]

    def _set_range(self) -> None:
        r = self._p["HTE_THR_RANGE"]
        self.ekf.hover_thr_min = _constrain(self.thr_hover - r, 0.0, 0.8)
        self.ekf.hover_thr_max = _constrain(self.thr_hover + r, 0.2, 0.9)

    def set_thr_hover(self, thr_hover: float) -> None:
        """A new MPC_THR_HOVER (initial value and centre of the range); applied at the next reset."""
        self.thr_hover = thr_hover
        self._set_range()

    # -- lifecycle -----------------------------------------------------------------------------
    def reset(self) -> None:
        """PX4 reset(): back to MPC_THR_HOVER with the initial uncertainty and R = 5."""
        ekf = self.ekf
        ekf.set_hover_thrust(self.thr_hover)
        ekf.set_hover_thrust_std_dev(self._p["HTE_HT_ERR_INIT"])
        ekf.reset_accel_noise()
        self.in_air = False
        self.valid = False
        self._valid_since = -1.0
        self._acc_sum = 0.0
        self._n = 0
        self._t = 0.0

    @property
    def hover_thrust(self) -> float:
        return self.ekf.hover_thr

    def update(self, dt: float, armed: bool, landed: bool, height: float, vz: float, vxy: float,
               acc_up: float, thrust_up: float) -> bool:
        """One control step. ``height`` m above home, ``vz`` m/s (NED), ``vxy`` m/s horizontal
        speed, ``acc_up`` measured vertical acceleration (m/s^2, z up, gravity removed),
        ``thrust_up`` the vertical thrust acting over this step (normalised, up). Returns True
        when the filter fused (every PERIOD_S in air)."""
        if landed:
            self.in_air = False
        elif height > IN_AIR_HEIGHT_M:
            self.in_air = True
        self._acc_sum += acc_up
        self._n += 1
        self._t += dt
        if self._t < PERIOD_S - 1e-9:
            return False
        t = self._t
        acc = self._acc_sum / self._n
        self._acc_sum = 0.0
        self._n = 0
        self._t = 0.0
        if armed and self.in_air and 0.001 < t < 1.0 and acc - acc == 0.0:
            ekf = self.ekf
            ekf.predict(t)
            if thrust_up - thrust_up == 0.0:
                avz = vz if vz > 0.0 else -vz
                cz = avz - self._vz_thr + 1.0
                cxy = vxy - self._vxy_thr + 1.0
                c = cz if cz > cxy else cxy
                ekf.set_measurement_noise_scale(c if c > 1.0 else 1.0)
                ekf.fuse_acc_z(acc, thrust_up)
                self.fusions += 1
                ok = ekf.state_var < VALID_VAR_MAX
                if not self.valid:
                    ok = ok and ekf.innov_test_ratio < 1.0
                # PX4's hysteresis: false -> true after VALID_HYST_S, true -> false at once
                if ok:
                    if self._valid_since < 0.0:
                        self._valid_since = 0.0
                    else:
                        self._valid_since += t
                    self.valid = self._valid_since >= VALID_HYST_S
                else:
                    self._valid_since = -1.0
                    self.valid = False
                return True
            return False
        self._valid_since = -1.0
        self.valid = False
        if not armed:
            self.reset()
        return False


__all__ = ["PARAMS", "ZeroOrderHoverThrustEkf", "HoverThrustEstimator", "PERIOD_S", "IN_AIR_HEIGHT_M"]
