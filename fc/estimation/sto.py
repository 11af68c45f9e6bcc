"""Super-twisting sliding-mode observer, the paper's eq. (21)-(23).

For a second-order channel ``x1' = x2, x2' = f + xi`` with x1 measured::

    e      = y - x1_hat                                   (measured minus estimated, PAPER-NOTES)
    x1_hat' = x2_hat + alpha |e|^(1/2) sgn(e)              (21)-(22), v1
    x2_hat' = f      + beta  sgn(e)                        (21)-(22), v2

``f`` is the known part of the dynamics (the model or a measured acceleration), ``xi`` the unknown
rest. With ``e2 = x2 - x2_hat`` the errors obey ``e' = e2 - v1``, ``e2' = F - v2`` where
``F = f(x2) - f(x2_hat) + xi``; if ``|F| < f+``, Levant's gains ``alpha = 1.5 sqrt(f+)``,
``beta = 1.1 f+`` make ``e = e2 = 0`` in finite time (Moreno-Osorio give a Lyapunov proof).
See :func:`levant_gains`.

Discrete time (what this code actually does)
-------------------------------------------
Forward Euler at the step ``dt`` of the caller::

    e   = y_k - x1_k
    v1  = alpha sqrt|e| sgn e ;  v2 = beta sgn e
    x1_{k+1} = x1_k + (x2_k + v1) dt
    x2_{k+1} = x2_k + (f_k  + v2) dt

This is the usual explicit discretisation: it no longer converges to zero but to a
boundary layer ``|e| = O(beta dt^2)``, ``|x2 - x2_true| = O(beta dt)`` (the "chattering" of the
velocity estimate is about ``beta * dt`` peak to peak). With measurement noise of amplitude delta
the accuracies become ``O(delta)`` on x1 and ``O(sqrt(L delta))`` on x2 (L ~ beta): larger gains
converge faster and let more noise through.

Multi-rate use (measurements slower than the step, e.g. a 50 Hz barometer in a 500 Hz loop):
:meth:`correct` computes the injections v1, v2 from a *fresh* measurement and holds them for the
measurement interval; :meth:`predict` integrates one step with whatever injection is held (zero once
the hold has run out, so a lost sensor makes the observer run open loop on f instead of on a stale
error). With one measurement per step, ``correct(y, dt); predict(f, dt)`` is exactly :meth:`update`.
The held injection acts one half interval late on average; that only matters for
``|e| < (alpha T / 2)^2`` (0.2 mm for alpha = 1.5 at 50 Hz), i.e. it changes nothing measurable.
"""
from __future__ import annotations

import math

from fc.geometry import PI as _PI
from fc.geometry import TWO_PI as _TWO_PI

# The angle wraps below are fc.geometry.wrap_pi inlined (range (-pi, pi]) for arguments within one
# turn of that range: the error of two wrapped angles, x1_hat after one step.


def levant_gains(f_plus: float) -> tuple[float, float]:
    """(alpha, beta) = (1.5 sqrt(f+), 1.1 f+), Levant's rule for a perturbation bound f+."""
    if not f_plus > 0.0:
        raise ValueError(f"f+ must be > 0, got {f_plus!r}")
    return 1.5 * math.sqrt(f_plus), 1.1 * f_plus


class SuperTwistingObserver:
    """One channel of eq. (21)-(22), explicit Euler. Plain floats, no allocation per step.

    ``wrap=True`` treats x1 as an angle: the error is wrapped to (-pi, pi] and x1_hat is kept there
    (yaw crosses +-pi).
    """

    __slots__ = ("alpha", "beta", "wrap", "x1", "x2", "e", "v1", "v2", "hold")

    def __init__(self, alpha: float, beta: float, x1: float = 0.0, x2: float = 0.0, wrap: bool = False):
        self.alpha = 0.0
        self.beta = 0.0
        self.set_gains(alpha, beta)
        self.wrap = bool(wrap)
        self.x1 = float(x1)  # estimate of the measured state
        self.x2 = float(x2)  # estimate of its derivative
        self.e = 0.0  # last output error y - x1_hat (before the step)
        self.v1 = 0.0  # held output injections
        self.v2 = 0.0
        self.hold = 0.0  # s of injection left (multi-rate use)

    def set_gains(self, alpha: float, beta: float) -> None:
        """Change the gains; the state is kept, so nothing jumps."""
        a, b = float(alpha), float(beta)
        if not (a >= 0.0 and b >= 0.0 and math.isfinite(a) and math.isfinite(b)):
            raise ValueError(f"super-twisting gains must be finite and >= 0, got {alpha!r}, {beta!r}")
        self.alpha, self.beta = a, b

    def reset(self, x1: float = 0.0, x2: float = 0.0) -> None:
        self.x1, self.x2 = float(x1), float(x2)
        self.e = self.v1 = self.v2 = self.hold = 0.0

    # -- single rate: eq. (21)-(22), one Euler step ---------------------------------------------
    def update(self, y_meas: float, f_model: float, dt: float) -> float:
        """One step with a fresh measurement y_meas; returns the output error e = y - x1_hat."""
        x1 = self.x1
        e = y_meas - x1
        if self.wrap:
            if e > _PI:
                e -= _TWO_PI
            elif e <= -_PI:
                e += _TWO_PI
        self.e = e
        if e > 0.0:
            v1 = self.alpha * math.sqrt(e)
            v2 = self.beta
        elif e < 0.0:
            v1 = -self.alpha * math.sqrt(-e)
            v2 = -self.beta
        else:
            v1 = v2 = 0.0
        x2 = self.x2
        x1 += (x2 + v1) * dt
        if self.wrap:
            if x1 > _PI:
                x1 -= _TWO_PI
            elif x1 <= -_PI:
                x1 += _TWO_PI
        self.x1 = x1
        self.x2 = x2 + (f_model + v2) * dt
        return e

    # -- multi rate ---------------------------------------------------------------------------
    def correct(self, y_meas: float, hold: float) -> float:
        """New measurement: compute the injections and hold them for ``hold`` seconds."""
        e = y_meas - self.x1
        if self.wrap:
            if e > _PI:
                e -= _TWO_PI
            elif e <= -_PI:
                e += _TWO_PI
        self.e = e
        if e > 0.0:
            self.v1 = self.alpha * math.sqrt(e)
            self.v2 = self.beta
        elif e < 0.0:
            self.v1 = -self.alpha * math.sqrt(-e)
            self.v2 = -self.beta
        else:
            self.v1 = self.v2 = 0.0
        self.hold = hold
        return e

    def predict(self, f_model: float, dt: float) -> None:
        """One Euler step with the held injection (none once the hold has expired)."""
        x2 = self.x2
        if self.hold > 0.5 * dt:
            self.hold -= dt
            x1 = self.x1 + (x2 + self.v1) * dt
            self.x2 = x2 + (f_model + self.v2) * dt
        else:
            x1 = self.x1 + x2 * dt
            self.x2 = x2 + f_model * dt
        if self.wrap:
            if x1 > _PI:
                x1 -= _TWO_PI
            elif x1 <= -_PI:
                x1 += _TWO_PI
        self.x1 = x1
