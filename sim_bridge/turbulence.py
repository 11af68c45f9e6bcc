"""Dryden wind turbulence, seeded: the ``gusts`` scenario's ``[environment] turbulence``.

The continuous Dryden model of MIL-F-8785C (the form of MATLAB's "Dryden Wind Turbulence Model
(Continuous)"), with Taylor's frozen-turbulence hypothesis at the speed ``V`` of the air past the
vehicle (here the mean wind, at least :data:`V_MIN`), components along the mean wind (u), across
it (v, horizontal) and down (w)::

    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u/V) s)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2      (H_w alike)

Discretised at the physics step ``dt``: u is the exact first-order Gauss-Markov process
``x' = a x + sqrt(1 - a^2) n`` (``a = exp(-dt V / L)``), which has the Dryden u-spectrum and
variance sigma_u^2. v and w use the partial fractions
``(1 + sqrt(3) tau s)/(1 + tau s)^2 = sqrt(3)/(1 + tau s) + (1 - sqrt(3))/(1 + tau s)^2``:
``x1`` the same Gauss-Markov process, ``x2' = a x2 + (1 - a) x1`` (a second first-order stage), output
``sqrt(3) x1 + (1 - sqrt(3)) x2`` scaled by the exact stationary standard deviation of that
discrete system (computed once), so each component's standard deviation is its sigma.

Defaults of the lengths: MIL-F-8785C low altitude at h = 10 ft, its lowest altitude:
``L_w = h = 3.05 m``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2 = 23.0 m`` (h in ft).
The noise comes from its own ``numpy`` generator seeded from the scenario seed (the sensors'
noise sequence is unchanged by turning turbulence on). Plain floats per step.
"""
from __future__ import annotations

import math

import numpy as np

V_MIN = 1.0  # m/s: the frozen-turbulence speed never drops below this (hover in calm air)
FT = 0.3048
_H_FT = 10.0
DEFAULT_LENGTHS = (_H_FT / (0.177 + 0.000823 * _H_FT) ** 1.2 * FT,
                   _H_FT / (0.177 + 0.000823 * _H_FT) ** 1.2 * FT,
                   _H_FT * FT)  # m: L_u, L_v, L_w
SEED_OFFSET = 0x5EED  # the turbulence generator's seed is the scenario seed plus this
BLOCK = 4096
_S3 = math.sqrt(3.0)


def _second_order_std(a: float) -> float:
    """Stationary std of y = sqrt(3) x1 + (1 - sqrt(3)) x2, x1' = a x1 + sqrt(1 - a^2) n,
    x2' = a x2 + (1 - a) x1 (discrete Lyapunov equation, closed form)."""
    b = 1.0 - a
    p11 = 1.0
    # x2' = a x2 + b x1 ; x1' = a x1 + c n  ->  P12 = E[x1 x2]:  P12 = a^2 P12 + a b P11
    p12 = a * b * p11 / (1.0 - a * a)
    # P22 = a^2 P22 + 2 a b P12 + b^2 P11
    p22 = (2.0 * a * b * p12 + b * b * p11) / (1.0 - a * a)
    c1, c2 = _S3, 1.0 - _S3
    return math.sqrt(c1 * c1 * p11 + 2.0 * c1 * c2 * p12 + c2 * c2 * p22)


class DrydenGusts:
    """Turbulence velocity (NED, m/s) added to the wind. ``step()`` advances one physics step and
    returns the reused list ``gust_ned``."""

    def __init__(self, sigma: tuple[float, float, float], lengths: tuple[float, float, float],
                 mean_wind_ned, dt: float, seed: int):
        self.sigma = tuple(float(s) for s in sigma)
        self.lengths = tuple(float(v) for v in lengths)
        self.gust_ned = [0.0, 0.0, 0.0]
        self._rng = np.random.default_rng(seed + SEED_OFFSET)
        self._buf: list[float] = []
        self._i = 0
        self.dt = dt
        self.set_mean_wind(mean_wind_ned)
        # start in the stationary distribution (no spin-up transient)
        n = self._rng.standard_normal(5).tolist()
        self._u = n[0]
        self._v1, self._v2 = n[1], self._x2_given_x1(self._av, n[1], n[2])
        self._w1, self._w2 = n[3], self._x2_given_x1(self._aw, n[3], n[4])

    @staticmethod
    def _x2_given_x1(a: float, x1: float, n: float) -> float:
        """A stationary draw of the second stage x2 given x1 (x1 has unit variance)."""
        b = 1.0 - a
        p12 = a * b / (1.0 - a * a)
        p22 = (2.0 * a * b * p12 + b * b) / (1.0 - a * a)
        return p12 * x1 + math.sqrt(max(p22 - p12 * p12, 0.0)) * n

    def set_mean_wind(self, wind_ned) -> None:
        """Mean wind (NED, m/s): direction of u, and the frozen-turbulence speed V."""
        wn, we = float(wind_ned[0]), float(wind_ned[1])
        h = math.hypot(wn, we)
        self._cu, self._su = (wn / h, we / h) if h > 1e-9 else (1.0, 0.0)  # u along the wind (north if calm)
        v = math.sqrt(wn * wn + we * we + float(wind_ned[2]) ** 2)
        self.V = v if v > V_MIN else V_MIN
        dt = self.dt
        lu, lv, lw = self.lengths
        self._au = math.exp(-dt * self.V / lu)
        self._av = math.exp(-dt * self.V / lv)
        self._aw = math.exp(-dt * self.V / lw)
        self._cu_n = math.sqrt(1.0 - self._au * self._au)
        self._cv_n = math.sqrt(1.0 - self._av * self._av)
        self._cw_n = math.sqrt(1.0 - self._aw * self._aw)
        self._kv = self.sigma[1] / _second_order_std(self._av)
        self._kw = self.sigma[2] / _second_order_std(self._aw)

    def step(self) -> list[float]:
        i = self._i
        if i + 3 > len(self._buf):
            self._buf = self._rng.standard_normal(BLOCK).tolist()
            i = 0
        b = self._buf
        self._i = i + 3
        au, av, aw = self._au, self._av, self._aw
        u = self._u = au * self._u + self._cu_n * b[i]
        v1 = self._v1
        self._v2 = av * self._v2 + (1.0 - av) * v1
        v1 = self._v1 = av * v1 + self._cv_n * b[i + 1]
        w1 = self._w1
        self._w2 = aw * self._w2 + (1.0 - aw) * w1
        w1 = self._w1 = aw * w1 + self._cw_n * b[i + 2]
        gu = self.sigma[0] * u
        gv = self._kv * (_S3 * v1 + (1.0 - _S3) * self._v2)
        gw = self._kw * (_S3 * w1 + (1.0 - _S3) * self._w2)
        g = self.gust_ned
        g[0] = self._cu * gu - self._su * gv
        g[1] = self._su * gu + self._cu * gv
        g[2] = gw
        return g
