"""`make figures`: the paper's Fig. 2-10 from in-process flights of the bundled scenarios.

    python -m bench.figures [--out out/figures] [--param NAME=VALUE ...] [--seed N]

- out/figures/paper_tracking/: Fig. 2-8 (take-off, altitude and attitude tracking, initial mass
  guess 30 % low);
- out/figures/mass_change/: Fig. 9 (+0.2 kg at 10 s, back at 20 s);
- out/figures/fig10_altitude_observer_two_noise_levels.png: Fig. 10, noise_low against noise_high.

The same plotting code draws these and a real flight's log (`mavtool plot`, `make demo`); in-process
traces carry the flight log's keys (fc.flightlog.KEYS).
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.figures", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "out" / "figures"))
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="fc parameter for every flight (repeatable)")
    ap.add_argument("--seed", type=int, default=None, metavar="N", help="noise seed of every scenario")
    a = ap.parse_args(argv)
    from mavlink_tools.campaign.spec import parse_param_assignments

    try:
        params = parse_param_assignments(a.param)
    except ValueError as exc:
        ap.error(str(exc))
    out = Path(a.out)
    written: list[Path] = []
    traces = {}
    for name in ("paper_tracking", "mass_change", "noise_low", "noise_high"):
        sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        tr = run(sc if a.seed is None else replace(sc, seed=a.seed), controller="asmc", name=name, params=params)
        traces[name] = tr
    for name in ("paper_tracking", "mass_change"):
        tr = traces[name]
        written += plot_flight(tr.fc, tr.truth, out / name, title=f"in-process, {name}")
    written.append(plot_observer_noise(
        [("noise_low (baro 0.05 m)", traces["noise_low"].fc, traces["noise_low"].truth),
         ("noise_high (baro 0.2 m)", traces["noise_high"].fc, traces["noise_high"].truth)],
        out / "fig10_altitude_observer_two_noise_levels.png"))
    for p in written:
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
