"""fc.control: reference generator, altitude ASMC + attitude SMC (the paper), PX4-style PID
baseline, mixer. See docs/CONTROL.md for the laws, frames and gain choices.

Public API::

    PARAMS                                   every parameter of this package (list[ParamDef])
    ReferenceGenerator(store)                .update(sp, est, dt) -> Reference, .reset(est)
    AsmcController(vehicle, store)           .update(est, ref, dt) -> Wrench, .mass_hat, .reset(est)
    PidController(vehicle, store)            same interface (mass_hat = nominal mass)
    Mixer(vehicle)                           .mix(wrench, u_out) -> bool (saturated)
    Controller, MixerFeedback                the one controller interface (fc.control.base)
    CONTROL_LAWS                             FC_CTRL value -> (name, factory): 0 ASMC, 1 PID
    make_controller(vehicle, store)          the controller FC_CTRL selects
    CONTROLLERS                              name -> the parameters that select it (asmc, asmc_paper, pid, px4_hte)
    controller_params(name)                  CONTROLLERS[name], or ValueError naming the known ones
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
from .chain import CONTROL_LAWS, ControlChain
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


# The controllers by name (bench rows, ``[fc] controller``, campaigns): the parameters that select
# each one. ``pid`` and ``px4_hte`` are the same PX4 cascade without and with PX4's hover-thrust
# estimator (MPC_USE_HTE, whose PX4 default is 1).
CONTROLLERS: dict[str, dict[str, float]] = {
    "asmc": {"FC_CTRL": 0.0},
    # the paper as written (eq. 17, 20, 23, the attitude laws without switching term or integral);
    # the paper gives no gains: PAPER-NOTES' critically damped gamma* = K^2 m / (4 g^2) for K = 5,
    # and the paper-like lambda 2 (docs/CONTROL.md)
    "asmc_paper": {"FC_CTRL": 0.0, "ASMC_PAPER": 1.0, "STO_Z_MODE": 1.0, "ASMC_GAMMA": 0.032, "ASMC_Z_LAM": 2.0},
    "pid": {"FC_CTRL": 1.0, "MPC_USE_HTE": 0.0},
    "px4_hte": {"FC_CTRL": 1.0, "MPC_USE_HTE": 1.0},
}


def controller_params(name: str) -> dict[str, float]:
    """The parameters that select controller ``name`` (a copy); ValueError for an unknown name."""
    try:
        return dict(CONTROLLERS[name])
    except KeyError:
        raise ValueError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})") from None


def make_controller(vehicle: Vehicle, store) -> Controller:
    """The controller FC_CTRL selects (:data:`CONTROL_LAWS`)."""
    return CONTROL_LAWS.get(int(store.get("FC_CTRL")), CONTROL_LAWS[0])[1](vehicle, store)


__all__ = [
    "PARAMS", "ReferenceGenerator", "AsmcController", "PidController", "Mixer", "make_controller",
    "CONTROLLERS", "controller_params", "CONTROL_LAWS", "Controller", "MixerFeedback",
    "ControlChain", "AltitudeAsmc", "AttitudeSmc", "ned_to_up", "accel_to_attitude",
    "sqrt_controller",
]
