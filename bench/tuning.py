"""The baselines' tuning, shared by the bench, the closed-loop tests and campaigns (plain data).

The baselines as tuned by the same procedure as the ASMC's new parts (docs/BENCHMARKS.md, "Tuning"):
a grid over the parameters that handle the mass / hover thrust and the attitude disturbances, on
mass_change, disturbance, noise_low (and motor_weak, cg_offset for the attitude), within PX4's
parameter ranges, keeping the value with the smallest mass-change dip and disturbance tilt that
does not raise noise_low's u1_tv. The ASMC's results are its defaults. PX4's defaults are the
parameters' own defaults (fc/control/pid.py, fc/estimation/hover_thrust.py).
"""
from __future__ import annotations

TUNING: dict[str, dict[str, float]] = {
    "pid": {"MPC_Z_VEL_I_ACC": 3.0, "MC_ROLLRATE_I": 0.8, "MC_PITCHRATE_I": 0.8},
    "px4_hte": {"MPC_Z_VEL_I_ACC": 3.0, "MC_ROLLRATE_I": 0.8, "MC_PITCHRATE_I": 0.8, "HTE_HT_NOISE": 0.3},
}
