"""Per-step cost of refgen + controller + mixer: ``python -m fc.control.bench``.

No plant: the estimate follows the reference (perfect tracking with a small offset), which drives
every branch of the hot path (moving reference on all axes, non-zero errors, coupling terms). Each
figure is the best of ``--repeat`` runs, timer overhead subtracted.
"""
from __future__ import annotations

import argparse
import sys
import time

from fc.airframe import Vehicle
from fc.messages import Setpoint, StateEstimate
from fc.params import ParamStore

from . import PARAMS, ControlChain


def measure(ctrl: int, moving: bool, steps: int = 5000, geometry: str = "plus") -> tuple[float, ...]:
    st = ParamStore(PARAMS)
    st.set("FC_CTRL", ctrl)
    ch = ControlChain(Vehicle(geometry=geometry), st)
    est = StateEstimate(z=-1.0)
    dt = 0.002
    ch.control(Setpoint(idle=True), est, dt, True)
    sp = Setpoint(x=30.0, y=-20.0, z=-15.0, yaw=3.0) if moving else Setpoint(x=0.0, y=0.0, z=-1.0, yaw=0.0)
    rg, c, mx = ch.refgen, ch.ctrl, ch.mixer
    u = [0.0] * 4
    pc = time.perf_counter
    a = b = m = tot = 0.0
    for _k in range(steps):
        r = ch.ref
        est.x, est.y, est.z = r.x + 0.01, r.y - 0.01, r.z + 0.005
        est.vx, est.vy, est.vz = r.vx, r.vy, r.vz
        est.roll, est.pitch, est.yaw = c.roll_d + 0.001, c.pitch_d - 0.001, r.yaw
        est.p, est.q, est.r = 0.01, -0.01, r.yaw_rate
        t0 = pc()
        ref = rg.update(sp, est, dt)
        t1 = pc()
        w = c.update(est, ref, dt)
        t2 = pc()
        mx.mix(w, u)
        t3 = pc()
        ch.control(sp, est, dt, True)
        t4 = pc()
        a += t1 - t0
        b += t2 - t1
        m += t3 - t2
        tot += t4 - t3
    return tuple(x / steps * 1e6 for x in (a, b, m, tot))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fc.control.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--steps", type=int, default=5000)
    args = ap.parse_args(argv)
    if args.repeat < 1 or args.steps < 1:
        print("python -m fc.control.bench: --repeat and --steps must be >= 1", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    for _ in range(100000):
        time.perf_counter()
    ov = (time.perf_counter() - t0) / 100000 * 1e6
    print(f"{'case':<22} {'refgen':>8} {'ctrl':>8} {'mixer':>8} {'chain':>8}   (us per step)")
    for ctrl, name in ((0, "ASMC"), (1, "PID")):
        for moving in (False, True):
            best = None
            for _ in range(args.repeat):
                r = measure(ctrl, moving, args.steps)
                best = r if best is None else tuple(min(x, y) for x, y in zip(best, r))
            case = f"{name} {'moving' if moving else 'hover'}"
            print(f"{case:<22} " + " ".join(f"{max(x - ov, 0.0):8.2f}" for x in best))
    return 0


if __name__ == "__main__":
    sys.exit(main())
