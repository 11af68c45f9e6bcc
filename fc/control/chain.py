"""The control path in one object: reference generator -> controller -> mixer.

:class:`ControlChain` is what ``fc.core`` calls once per sample. It owns the conventions that
otherwise every host would have to repeat:

* disarmed: motors 0, everything reset (m_hat back to ASMC_M0);
* armed with ``Setpoint.idle`` (on the ground, landed): motors at MOT_SPIN_ARM, the reference and
  the controller are held at the current state (keeping the learnt m_hat): no step at take-off;
* flying: ``ref = refgen.update(sp, est, dt)``; ``wrench = ctrl.update(est, ref, dt)``;
  ``mixer.mix(wrench, u)``; the controller reads the mixer's result (collective cut, Omega_bar,
  axis cuts) through its ``feedback`` for the next step (anti-windup, gyroscopic term);
* FC_CTRL changes: applied at once on the ground; in flight with a bumpless hand-over (the new
  controller starts from the current state with the old controller's thrust);
* ``adapt_enabled`` of the controller follows the ``adapt`` argument (the commander's land detector).

Controllers are built from :data:`CONTROL_LAWS` (FC_CTRL value -> name, factory) and used only
through :class:`fc.control.base.Controller`: the chain never asks which one it has.
"""
from __future__ import annotations

import weakref
from collections.abc import Callable

from fc.airframe import Vehicle
from fc.messages import Setpoint, StateEstimate
from fc.params import ParamDef

from ._tunable import _listener
from .asmc import AsmcController
from .base import Controller
from .mixer import Mixer
from .pid import PidController
from .refgen import ReferenceGenerator

PARAMS = [
    ParamDef("MOT_SPIN_ARM", 0.1, 0.0, 0.3, "", "motor command while armed on the ground (idle), 0..1"),
]

# FC_CTRL value -> (name, factory(vehicle, store)): the two laws. The controllers the bench, the
# in-process runner and campaigns name (asmc, asmc_paper, pid, px4_hte) are parameter presets of
# these (fc.control.CONTROLLERS): the paper's configuration reaches into the observer too.
CONTROL_LAWS: dict[int, tuple[str, Callable[..., Controller]]] = {
    0: ("asmc", AsmcController),
    1: ("pid", PidController),
}


class ControlChain:
    def __init__(self, vehicle: Vehicle, store):
        self.vehicle = vehicle
        self.store = store
        self.refgen = ReferenceGenerator(store)
        self.mixer = Mixer(vehicle)
        self._built: dict[int, Controller] = {}
        self.ctrl: Controller = self._controller(store.get("FC_CTRL"))
        self.ref = self.refgen.ref
        self.wrench = self.mixer.achieved  # what the motors are asked to produce (after the mixer)
        self.u = [0.0, 0.0, 0.0, 0.0]
        self.saturated = False
        self.flying = False  # True while the controller is in the loop (armed, not idle)
        self._spin_arm = store.get("MOT_SPIN_ARM")
        self._want = self.ctrl
        store.subscribe(_listener(weakref.ref(self)))  # weak: a dropped chain is not kept alive

    def _controller(self, value: float) -> Controller:
        """The controller of FC_CTRL ``value``, built on first use (unknown values: the ASMC)."""
        k = int(value)
        if k not in CONTROL_LAWS:
            k = 0
        c = self._built.get(k)
        if c is None:
            c = self._built[k] = CONTROL_LAWS[k][1](self.vehicle, self.store)
            c.feedback = self.mixer
        return c

    def _on_param(self, name: str, value: float) -> None:
        if name == "MOT_SPIN_ARM":
            self._spin_arm = value
        elif name == "FC_CTRL":
            self._want = self._controller(value)

    def _select(self, est: StateEstimate, in_flight: bool) -> None:
        want = self._want
        old = self.ctrl
        if want is old:
            return
        if in_flight:
            want.reset(est, keep_mass=True, thrust=old.wrench.thrust)
        else:
            want.reset(est)
        self.ctrl = want

    def control(self, sp: Setpoint, est: StateEstimate, dt: float, armed: bool,
                adapt: bool = True) -> list:
        """One control step. Returns the reused motor list ``u`` (0..1, never NaN)."""
        u = self.u
        if not armed or sp.idle:
            self._select(est, False)
            self.refgen.reset(est)
            self.ctrl.reset(est, keep_mass=armed)
            v = self._spin_arm if armed else 0.0
            u[0] = u[1] = u[2] = u[3] = v
            a = self.wrench
            a.thrust = a.tx = a.ty = a.tz = 0.0
            self.saturated = False
            self.flying = False
            return u
        if self._want is not self.ctrl:
            self._select(est, True)
        ctrl = self.ctrl
        ref = self.refgen.update(sp, est, dt)
        ctrl.adapt_enabled = adapt
        wr = ctrl.update(est, ref, dt)
        self.saturated = self.mixer.mix(wr, u)
        self.flying = True
        return u
