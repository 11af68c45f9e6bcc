"""fc.control: reference generator, altitude ASMC + attitude SMC (the paper), PX4-style PID
baseline, mixer. See docs/CONTROL.md for the laws, frames and gain choices.

Public API::

    PARAMS                                   every parameter of this package (list[ParamDef])
    ReferenceGenerator(store)                .update(sp, est, dt) -> Reference, .reset(est)
    AsmcController(vehicle, store)           .update(est, ref, dt) -> Wrench, .mass_hat, .reset(est)
    PidController(vehicle, store)            same interface (mass_hat = nominal mass)
    Mixer(vehicle)                           .mix(wrench, u_out) -> bool (saturated)
    Controller, MixerFeedback                the one controller interface (fc.control.base)
    CONTROLLERS                              FC_CTRL value -> (name, factory)
    make_controller(vehicle, store)          the controller FC_CTRL selects
    ControlChain(vehicle, store)             refgen -> controller -> mixer with idle / arming /
                                             FC_CTRL hand-over handled: .control(sp, est, dt, armed, adapt)
"""
from __future__ import annotations

from fc.airframe import Vehicle

from ._tunable import PARAMS_COMMON
from .altitude import PARAMS as _P_ALT
from .altitude import AltitudeAsmc, ned_to_up
from .asmc import AsmcController
from .attitude import PARAMS as _P_ATT
from .attitude import AttitudeSmc
from .base import Controller, MixerFeedback
from .chain import CONTROLLER_IDS, CONTROLLERS, ControlChain
from .chain import PARAMS as _P_CHAIN
from .mixer import Mixer
from .pid import PARAMS as _P_PID
from .pid import PidController
from .position import PARAMS as _P_POS
from .position import accel_to_attitude
from .refgen import PARAMS as _P_REF
from .refgen import ReferenceGenerator, sqrt_controller

PARAMS = list(_P_PID[:1]) + list(_P_ALT) + list(_P_ATT) + list(_P_POS) + list(_P_REF) + list(_P_PID[1:]) \
    + list(PARAMS_COMMON) + list(_P_CHAIN)


def make_controller(vehicle: Vehicle, store) -> Controller:
    """The controller FC_CTRL selects (:data:`CONTROLLERS`)."""
    return CONTROLLERS.get(int(store.get("FC_CTRL")), CONTROLLERS[0])[1](vehicle, store)


__all__ = [
    "PARAMS", "ReferenceGenerator", "AsmcController", "PidController", "Mixer", "make_controller",
    "ControlChain", "Controller", "MixerFeedback", "CONTROLLERS", "CONTROLLER_IDS", "AltitudeAsmc",
    "AttitudeSmc", "ned_to_up", "accel_to_attitude",
    "sqrt_controller",
]
