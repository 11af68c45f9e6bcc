"""The one controller interface of fc.control (every controller: the ASMC, the PID baseline and
any later baseline), and the mixer feedback every controller may read.

:class:`ControlChain` builds controllers from :data:`fc.control.CONTROLLERS` and talks to each one
only through :class:`Controller`: it never asks which controller it has.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from fc.messages import Reference, StateEstimate, Wrench


@dataclass(slots=True)
class MixerFeedback:
    """What the mixer did with the last wrench (fc.control.mixer.Mixer has these attributes and is
    what the chain binds; this neutral instance is a controller's default before binding)."""

    thrust_cut: bool = False  # the collective was cut (anti-windup of the thrust channel)
    rp_cut: bool = False  # roll / pitch torque was scaled down
    yaw_cut: bool = False  # yaw torque was scaled down
    omega_bar: float = 0.0  # sum s_i w_i of the commanded rotor speeds, rad/s (eq. 8, gyroscopic term)
    achieved: Wrench | None = None  # the wrench the motors are asked to produce (None: not bound yet)


class Controller(Protocol):
    """Estimate + reference -> wrench, once per sample.

    Inputs the chain sets: ``feedback`` (bound once to the chain's mixer) and, before every
    update, ``adapt_enabled`` (the land detector's verdict; a controller without adaptation
    ignores it). ``reset`` has one signature and the same defaults for every controller:
    ``keep_mass`` keeps a learnt mass estimate, ``thrust`` (N) starts with that collective
    (bumpless hand-over between controllers in flight).
    """

    name: str
    wrench: Wrench  # the last output (reused)
    input_fault: bool  # the last input was not finite: the last wrench was kept
    has_mass_estimate: bool
    adapt_enabled: bool
    feedback: MixerFeedback

    @property
    def mass_hat(self) -> float:
        """kg: the controller's mass estimate, or the mass it assumes."""

    @property
    def hover_thrust_n(self) -> float:
        """N: the collective that holds a level hover (the ASMC: m_hat g less an identified additive
        force; PX4's cascade: its hover thrust, estimated or not)."""

    def reset(self, est: StateEstimate | None = None, keep_mass: bool = False,
              thrust: float | None = None) -> None: ...

    def update(self, est: StateEstimate, ref: Reference, dt: float) -> Wrench: ...
