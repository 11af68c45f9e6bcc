"""The controllers a campaign can fly, by the bench's names (fc.control.CONTROLLERS): asmc,
asmc_paper, pid, px4_hte.

Each entry says whether the metrics that need a mass estimate apply and which parameters
``mavtool campaign tune`` searches (their ranges come from the parameter registry, ``fc.params``).
How the fc is told to fly it is not repeated here: :meth:`ControllerDef.params` is the fc's own
preset (``fc.control.CONTROLLERS``: FC_CTRL and the parameters that define the variant) plus the
baselines' tuning the bench uses (``bench/tuning.py``), so a campaign flies exactly the controllers
the bench and the tests fly. Both loops the metrics judge are tuned for every controller alike:
the altitude loop and the roll/pitch loop (docs/CAMPAIGNS.md).

The table is plain data; the presets are read when a flight is built (``mavtool campaign --help``
stays light).
"""
from __future__ import annotations

from dataclasses import dataclass

_ASMC_TUNE = ("ASMC_Z_LAM", "ASMC_Z_K", "ASMC_Z_ETA", "ASMC_Z_PHI", "ASMC_GAMMA",
              "SMC_RP_LAM", "SMC_RP_K", "SMC_RP_ETA", "SMC_RP_PHI")
_PID_TUNE = ("MPC_Z_P", "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC", "MPC_Z_VEL_D_ACC",
             "MC_ROLL_P", "MC_PITCH_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D",
             "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D")


@dataclass(frozen=True)
class ControllerDef:
    """One named controller as campaigns use it."""

    name: str
    has_mass_estimate: bool  # bench metrics mass_t2pct_* / mass_err_* apply (ASMC m_hat, px4_hte hover thrust)
    tune: tuple[str, ...]  # parameters `campaign tune` searches by default
    doc: str = ""

    def params(self) -> dict[str, float]:
        """The fc parameters that fly it: fc.control's preset (with FC_CTRL), then the bench's tuning."""
        from bench.tuning import TUNING
        from fc.control import controller_params

        return {**controller_params(self.name), **TUNING.get(self.name, {})}

    @property
    def fc_ctrl(self) -> int:
        """The FC_CTRL value of the preset (fc.control.CONTROL_LAWS)."""
        return int(self.params()["FC_CTRL"])


CONTROLLERS: dict[str, ControllerDef] = {
    "asmc": ControllerDef(
        "asmc", True, _ASMC_TUNE,
        doc="adaptive sliding-mode altitude control with mass estimation + attitude SMC (the paper, made robust)"),
    "asmc_paper": ControllerDef(
        "asmc_paper", True, ("ASMC_Z_LAM", "ASMC_Z_K", "ASMC_GAMMA", "SMC_RP_LAM", "SMC_RP_K"),
        doc="the paper's laws as written (no switching term, projection, dead-zone or identifier)"),
    "pid": ControllerDef("pid", False, _PID_TUNE, doc="PX4-style cascaded PID, fixed hover thrust"),
    "px4_hte": ControllerDef(
        "px4_hte", True, _PID_TUNE + ("HTE_HT_NOISE",),
        doc="PX4's cascade with its hover-thrust estimator (mc_hover_thrust_estimator)"),
}


def controller(name: str) -> ControllerDef:
    """The table entry of ``name``; KeyError with the known names otherwise."""
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise KeyError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})") from None
