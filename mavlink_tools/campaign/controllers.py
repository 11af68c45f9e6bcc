"""The controllers a campaign can fly, by the bench's names: one table, extended by new baselines.

Each entry says how the fc is told to fly that controller (``FC_CTRL`` plus any parameters that
define the variant, e.g. a paper-exact ASMC is the ASMC with other settings), whether the metrics
that need a mass estimate apply, and which parameters ``mavtool campaign tune`` searches (their
ranges come from the parameter registry, ``fc.params``). Both loops that the metrics judge are
tuned for every controller alike: the altitude loop and the roll/pitch loop (docs/CAMPAIGNS.md).

No fc import here: the table is plain data (``mavtool campaign --help`` stays light).
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class ControllerDef:
    """How the fc flies one named controller."""

    name: str
    fc_ctrl: int  # value of the FC_CTRL parameter (fc.control.make_controller)
    has_mass_estimate: bool  # bench metrics mass_t2pct_* / mass_err_* apply
    tune: tuple[str, ...]  # parameters `campaign tune` searches by default
    params: dict[str, float] = field(default_factory=dict)  # fixed parameters that define the variant
    doc: str = ""


CONTROLLERS: dict[str, ControllerDef] = {
    "asmc": ControllerDef(
        "asmc", 0, True,
        tune=("ASMC_Z_LAM", "ASMC_Z_K", "ASMC_Z_ETA", "ASMC_Z_PHI", "ASMC_GAMMA",
              "SMC_RP_LAM", "SMC_RP_K", "SMC_RP_ETA", "SMC_RP_PHI"),
        doc="adaptive sliding-mode altitude control with mass estimation + attitude SMC (the paper)"),
    "pid": ControllerDef(
        "pid", 1, False,
        tune=("MPC_Z_P", "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC", "MPC_Z_VEL_D_ACC",
              "MC_ROLL_P", "MC_PITCH_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D",
              "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D"),
        doc="PX4-style cascaded PID baseline"),
    # issue 13 adds "px4_hte" (PX4 with its hover-thrust estimator) and "asmc_paper" here
}


def controller(name: str) -> ControllerDef:
    """The table entry of ``name``; KeyError with the known names otherwise."""
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise KeyError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})") from None
