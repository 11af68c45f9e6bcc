"""Shared helpers of ``fc.control``: parameter binding with bumpless gain changes.

Every controller reads its gains from the :class:`~fc.params.ParamStore` once, into plain
attributes (no dict look-up on the hot path), and listens for changes. A change of a *gain*
(a factor multiplying a state: lam, K, P, I, D, ...) is not applied as a step: the attribute
moves to the new value through a first-order lag of time constant ``FC_GAIN_TAU`` while the
controller is running (bumpless transfer, no thrust or torque step). Limits and switches apply
at once. While the controller is reset / idle, changes apply at once.
"""
from __future__ import annotations

import weakref

from fc.params import ParamDef

PARAMS_COMMON = [
    ParamDef("FC_GAIN_TAU", 0.5, 0.0, 5.0, "s",
             "time constant with which a changed controller gain takes effect in flight (bumpless); 0 = at once"),
]


def _listener(ref: weakref.ref):
    def cb(name: str, value: float) -> None:
        obj = ref()
        if obj is not None:
            obj._on_param(name, value)
    return cb


DT_MAX = 0.05  # s: a longer step (a stalled link) is integrated as this long


class Tunable:
    """Mixin: binds parameters to attributes.

    Subclasses define ``_BIND``: a tuple of ``(param, attribute, scale, is_gain)`` and may override
    :meth:`_derive` (recompute derived constants; called after every change and slew step).
    """

    _BIND: tuple = ()

    def _bind_params(self, store) -> None:
        self._store = store
        self._binds = {p: (a, s, g) for p, a, s, g in self._BIND}
        self._targets = {}
        self._slewing = False
        self._running = False
        self._gain_tau = store.get("FC_GAIN_TAU") if "FC_GAIN_TAU" in store else 0.5
        for p, (a, s, _g) in self._binds.items():
            setattr(self, a, store.get(p) * s)
        self._derive()
        store.subscribe(_listener(weakref.ref(self)))

    def _derive(self) -> None:  # pragma: no cover - overridden where needed
        pass

    def _on_param(self, name: str, value: float) -> None:
        if name == "FC_GAIN_TAU":
            self._gain_tau = value
            return
        b = self._binds.get(name)
        if b is None:
            return
        attr, scale, is_gain = b
        v = value * scale
        if is_gain and self._running and self._gain_tau > 0.0:
            self._targets[attr] = v
            self._slewing = True
        else:
            self._targets.pop(attr, None)
            setattr(self, attr, v)
            self._slewing = bool(self._targets)
            self._on_param_applied(attr)
        self._derive()

    def _on_param_applied(self, attr: str) -> None:
        """Hook for immediate (non-slewed) changes."""

    def _begin_step(self, est, ref, dt: float) -> float:
        """The controllers' common preamble: refuse a non-finite input (NaN/Inf anywhere in the
        estimate, the reference or dt; ``input_fault`` set, states untouched: the caller returns
        its last wrench), clamp dt to DT_MAX, slew gains. Returns dt, or -1.0 on a fault."""
        chk = (est.x + est.y + est.z + est.vx + est.vy + est.vz + est.roll + est.pitch + est.yaw
               + est.p + est.q + est.r
               + ref.x + ref.y + ref.z + ref.vx + ref.vy + ref.vz + ref.ax + ref.ay + ref.az
               + ref.yaw + ref.yaw_rate + ref.yaw_acc + dt)
        if chk - chk != 0.0 or not dt > 0.0:
            self.input_fault = True
            return -1.0
        self.input_fault = False
        if dt > DT_MAX:
            dt = DT_MAX
        self._running = True
        if self._slewing:
            self._slew(dt)
        return dt

    def _slew(self, dt: float) -> None:
        """Move slewing gains toward their targets (called by update while ``_slewing``)."""
        k = dt / (self._gain_tau + dt) if self._gain_tau > 0.0 else 1.0
        done = []
        for attr, tgt in self._targets.items():
            cur = getattr(self, attr)
            new = cur + k * (tgt - cur)
            if abs(new - tgt) <= 1e-4 * (abs(tgt) + 1e-6):
                new = tgt
                done.append(attr)
            setattr(self, attr, new)
        for attr in done:
            del self._targets[attr]
        self._slewing = bool(self._targets)
        self._derive()

    def _snap_gains(self) -> None:
        """Apply pending gain changes at once (on reset: nothing is flying on them)."""
        for attr, tgt in self._targets.items():
            setattr(self, attr, tgt)
        self._targets.clear()
        self._slewing = False
        self._derive()
