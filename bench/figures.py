"""`make figures`: the paper's Fig. 2-10 from in-process flights of the bundled scenarios, for the
project's controller and for the paper's law as written.

    python -m bench.figures [--out out/figures] [--controllers asmc asmc_paper] [--stats]
                            [--param NAME=VALUE ...] [--seed N]

Per controller C (``asmc``: the project's; ``asmc_paper``: eq. 17, 20, 23 as written, docs/FIGURES.md):

- out/figures/C/paper_tracking/: Fig. 2-8 (take-off, altitude and attitude tracking, initial mass
  guess 30 % low);
- out/figures/C/mass_change/: Fig. 9 (+0.2 kg at 10 s, back at 20 s);
- out/figures/C/fig10_altitude_observer_two_noise_levels.png: Fig. 10, noise_low against noise_high.

The same plotting code draws these and a real flight's log (`mavtool plot`, `make demo`); in-process
traces carry the flight log's keys (fc.flightlog.KEYS). docs/FIGURES.md says, per figure, which
scenario it is, which choices are the project's own, and what the paper claims against what the
flight shows.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from mavlink_tools.plot import plot_flight, plot_observer_noise
from sim_bridge.inprocess import run
from sim_bridge.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def stats(controllers) -> list[str]:
    """The numbers docs/FIGURES.md quotes, from the same flights as the figures: the bench's metrics
    (bench/metrics.py) plus, after 6 s, the RMS of the sliding surfaces, the estimate's altitude
    error against the truth and the baro-minus-observer error, and the rotors' total variation."""
    import numpy as np

    from bench import metrics
    out = []
    for ctrl in controllers:
        for name in ("paper_tracking", "mass_change", "noise_low", "noise_high"):
            sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
            tr = run(sc, controller=ctrl, name=name)
            m = metrics.flight_metrics(sc, tr, ctrl)
            fc, t = tr.fc, tr.fc["t"]
            st = t > 6.0
            w = np.vstack([fc[k][st] for k in ("w1", "w2", "w3", "w4")])
            w_tv = float(np.mean(np.sum(np.abs(np.diff(w, axis=1)), axis=1)) / (t[st][-1] - t[st][0]))
            rms = lambda x: float(np.sqrt(np.mean(x ** 2)))  # noqa: E731
            out.append(
                f"{ctrl:<11} {name:<15} alt_rmse_m {m['alt_rmse_m']} att_rmse_deg {m['att_rmse_deg']} "
                f"takeoff_overshoot_pct {m['takeoff_overshoot_pct']} dip_m {m['dip_m']} "
                f"mass_t2pct {m['mass_t2pct_takeoff_s']}/{m['mass_t2pct_change_s']} mass_err_pct "
                f"{m['mass_err_pct']} u1_tv {m['u1_tv']} rotor_tv {w_tv:.0f} rad/s^2 "
                f"S_z_rms {rms(fc['s_z'][st]):.4f} S_att_rms "
                f"{rms(np.concatenate([fc['s_roll'][st], fc['s_pitch'][st]])):.4f} "
                f"alt_est_err_rms {rms(fc['z'][st] - tr.truth['z'][st]):.4f} "
                f"baro_obs_rms {rms(fc['alt_obs_err'][st]):.4f} failsafes {m['failsafes']}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.figures", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "out" / "figures"))
    ap.add_argument("--controllers", nargs="*", default=["asmc", "asmc_paper"],
                    help="controller names (default: asmc asmc_paper)")
    ap.add_argument("--stats", action="store_true",
                    help="print the figures' numbers (docs/FIGURES.md) instead of drawing them")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="fc parameter for every flight (repeatable)")
    ap.add_argument("--seed", type=int, default=None, metavar="N", help="noise seed of every scenario")
    a = ap.parse_args(argv)
    from mavlink_tools.campaign.spec import parse_param_assignments

    try:
        params = parse_param_assignments(a.param)
    except ValueError as exc:
        ap.error(str(exc))
    if a.stats:
        for line in stats(a.controllers):
            print(line)
        return 0
    written: list[Path] = []
    for ctrl in a.controllers:
        out = Path(a.out) / ctrl
        traces = {}
        for name in ("paper_tracking", "mass_change", "noise_low", "noise_high"):
            sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
            traces[name] = run(sc if a.seed is None else replace(sc, seed=a.seed), controller=ctrl, name=name,
                               params=params)
        for name in ("paper_tracking", "mass_change"):
            tr = traces[name]
            written += plot_flight(tr.fc, tr.truth, out / name, title=f"in-process, {name}, {ctrl}")
        written.append(plot_observer_noise(
            [("noise_low (baro 0.05 m)", traces["noise_low"].fc, traces["noise_low"].truth),
             ("noise_high (baro 0.2 m)", traces["noise_high"].fc, traces["noise_high"].truth)],
            out / "fig10_altitude_observer_two_noise_levels.png"))
    for p in written:
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
