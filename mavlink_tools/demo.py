"""`make demo`: the paper's flight on the bundled simulator, through the real MAVLink interfaces.

1. starts `sim-bridge` (scenarios/mass_change.toml: +0.2 kg at t = 10 s, back at t = 20 s; lockstep,
   as fast as possible) and `fc --sitl` on free local ports;
2. a pymavlink ground station sets the initial mass guess 30 % low (the paper's Fig. 8 case), arms,
   takes off to 1 m, and flies the paper's altitude + attitude trajectory (the setpoints of
   scenarios/paper_tracking.toml) in OFFBOARD, reading MASS_EST as the mass changes; then lands;
3. prints a summary judged by the simulator's ground truth, writes the paper's Fig. 2-10 and an HTML
   report under out/demo/, and stops every process it started (also on Ctrl-C).

    python -m mavlink_tools.demo [--out DIR] [--speed N] [--keep-going]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from mavlink_tools.client import ML, Vehicle, VehicleError
from mavlink_tools.launch import SitlStack, repo_root, spare_cpu

ROOT = repo_root()
MASS_GUESS = 0.340  # kg: 30 % below Table I's 0.486 (Fig. 8)
TYPE_MASK_POS_YAW = 2552  # position + yaw, what MAVSDK sends
OFFBOARD_MODE = 6 << 16  # PX4 custom_mode main 6


def trajectory() -> list[tuple[float, float, float, float]]:
    """(t_s, x, y, z) NED setpoints of the paper_tracking scenario, after take-off."""
    from sim_bridge.scenario import load_scenario

    sc = load_scenario(ROOT / "scenarios" / "paper_tracking.toml")
    return [(s.t, s.x, s.y, s.z) for s in sc.setpoints[1:]]


def fly(stack: SitlStack, duration_s: float, say) -> dict:
    v = Vehicle(stack.gcs_url, timeout=20.0)
    try:
        v.connect()
        say(f"connected to the fc (sysid {v.target[0]}), waiting until it is armable")
        v.wait(lambda: v.state.armable, timeout=30.0, what="pre-arm checks")
        v.param_set("ASMC_M0", MASS_GUESS)
        say(f"ASMC_M0 = {MASS_GUESS} kg (true mass 0.486 kg)")
        v.arm()
        t_arm = v.state.time_ms / 1e3
        v.takeoff(1.0)
        say(f"armed at t = {t_arm:.1f} s, taking off to 1.0 m")
        v.wait(lambda: _alt(v) > 0.95, timeout=30.0, what="take-off altitude")
        traj = trajectory()
        sp = [0.0, 0.0, -1.0]
        mass_seen: list[tuple[float, float]] = []
        v.on_message = lambda m: (m.get_type() == "NAMED_VALUE_FLOAT" and
                                  mass_seen.append((v.state.time_ms / 1e3, v.state.mass_est)))

        def send_sp() -> None:
            v.mav.set_position_target_local_ned_send(v.state.time_ms, v.target[0], v.target[1],
                                                     ML.MAV_FRAME_LOCAL_NED, TYPE_MASK_POS_YAW,
                                                     sp[0], sp[1], sp[2], 0, 0, 0, 0, 0, 0, 0.0, 0)

        v.set_mode("OFFBOARD", before=send_sp)
        say(f"OFFBOARD at t = {v.state.time_ms / 1e3:.1f} s: flying the paper's trajectory")
        i = 0
        t_end = duration_s - 8.0
        last_print = -1.0
        while v.state.time_ms / 1e3 < t_end:
            t = v.state.time_ms / 1e3
            while i < len(traj) and traj[i][0] <= t:
                _, x, y, z = traj[i]
                sp = [x, y, z]
                i += 1
            send_sp()
            v.pump(0.01)
            if t - last_print >= 5.0:
                last_print = t
                say(f"  t = {t:5.1f} s  alt {_alt(v):5.2f} m  MASS_EST {v.state.mass_est:.3f} kg")
        v.set_mode("LAND")
        say(f"LAND at t = {v.state.time_ms / 1e3:.1f} s")
        v.wait(lambda: not v.state.armed, timeout=60.0, what="touchdown and auto-disarm")
        say(f"landed and disarmed at t = {v.state.time_ms / 1e3:.1f} s")
        return {"mass_seen": mass_seen, "t_arm": t_arm}
    finally:
        v.close()


def _alt(v: Vehicle) -> float:
    m = v.state.last.get("LOCAL_POSITION_NED")
    return -m.z if m is not None else 0.0


def summarize(out: Path, flight: dict, wall_s: float, say) -> int:
    import numpy as np

    from mavlink_tools.logs import latest_log, load_flight, load_truth_csv
    from mavlink_tools.plot import plot_flight
    from mavlink_tools.report import write_report

    truth = load_truth_csv(out / "truth.csv")
    log_path = latest_log(out / "logs")
    log = load_flight(log_path)
    tt, alt = truth["t"], -truth["z"]
    # the paper's trajectory is the OFFBOARD segment (take-off and landing are judged by reaching
    # and touchdown, not by tracking a reference that descends into the ground)
    fly_ = (log["flying"] > 0.5) & (log["mode"] == OFFBOARD_MODE)
    t_fc = log["t"][fly_]
    alt_true = np.interp(t_fc, tt, alt)
    rmse = float(np.sqrt(np.mean((alt_true - (-log["z_d"][fly_])) ** 2)))
    roll_e = np.degrees(np.interp(t_fc, tt, truth["roll"]) - log["roll_d"][fly_])
    pitch_e = np.degrees(np.interp(t_fc, tt, truth["pitch"]) - log["pitch_d"][fly_])
    att_rmse = float(np.sqrt(np.mean(np.concatenate([roll_e, pitch_e]) ** 2)))
    sim_s = float(tt[-1])
    say("")
    say("summary (judged by the simulator's ground truth)")
    say(f"  altitude tracking RMSE      {rmse * 100:6.2f} cm   (OFFBOARD segment, {t_fc[-1] - t_fc[0]:.0f} s)")
    say(f"  roll/pitch tracking RMSE    {att_rmse:6.2f} deg")
    rows = []
    for t_check, label in ((9.5, "before +0.2 kg"), (13.0, "3 s after +0.2 kg"), (19.5, "loaded"),
                           (23.0, "3 s after -0.2 kg")):
        seen = [m for (t, m) in flight["mass_seen"] if t >= t_check and math.isfinite(m)]
        if not seen:
            continue
        m_true = float(np.interp(t_check, tt, truth["mass"]))
        rows.append((label, seen[0], m_true))
        say(f"  MASS_EST {label:<18} {seen[0]:.3f} kg, true {m_true:.3f} kg ({(seen[0] - m_true) / m_true:+.1%})")
    say(f"  real-time factor            {sim_s / wall_s:6.1f} x  ({sim_s:.0f} s simulated in {wall_s:.1f} s)")
    figs = plot_flight(log, truth, out / "figures", title="make demo")
    report = write_report(log_path, out / "truth.csv", out / "report.html",
                          title="make demo: the paper's flight over MAVLink")
    say(f"  figures                     {len(figs)} PNG files in {out / 'figures'}")
    say(f"  flight log                  {log_path}")
    say(f"  report                      {report}")
    ok = all(abs(m - mt) / mt < 0.05 for (_, m, mt) in rows) and rmse < 0.1
    return 0 if ok else 1


INTERRUPTED = "interrupted: every process stopped"


def main(argv: list[str] | None = None) -> int:
    """Ctrl-C anywhere (flying, stopping, drawing the figures) ends with one line and status 130."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    ap = argparse.ArgumentParser(prog="make demo", description="the paper's flight over MAVLink SITL")
    ap.add_argument("--out", default=str(ROOT / "out" / "demo"))
    ap.add_argument("--speed", type=float, default=0.0, help="0 = lockstep as fast as possible")
    ap.add_argument("--duration", type=float, default=40.0, help="simulated seconds")
    ap.add_argument("--no-pin", action="store_true",
                    help="let the scheduler place sim-bridge and fc (default: both on one CPU, faster)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    for old in (out / "logs").glob("*.ulg"):
        old.unlink()

    def say(s: str) -> None:
        print(s, flush=True)

    stack = SitlStack(scenario=str(ROOT / "scenarios" / "mass_change.toml"), speed=args.speed,
                      duration_s=args.duration + 20.0, truth_csv=str(out / "truth.csv"),
                      log_dir=str(out / "logs"), fc_args=["--quiet"], sim_args=["--quiet"],
                      cpu=None if args.no_pin else spare_cpu())
    t0 = time.monotonic()
    try:
        with stack:
            where = "unpinned" if stack.cpu is None else f"both on CPU {stack.cpu}"
            say(f"sim-bridge on udp:127.0.0.1:{stack.hil_port} (mass_change, lockstep), "
                f"fc --sitl serving udp:127.0.0.1:{stack.gcs_port} ({where})")
            flight = fly(stack, args.duration, say)
            wall = time.monotonic() - t0
    except (VehicleError, RuntimeError) as exc:
        print(f"demo failed: {exc}", file=sys.stderr)
        return 1
    return summarize(out, flight, wall, say)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # between main() returning and exit
        print(INTERRUPTED, file=sys.stderr)
        sys.exit(130)
