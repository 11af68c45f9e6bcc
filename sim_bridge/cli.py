"""`sim-bridge`: the bundled rigid-body simulator, serving PX4's HIL link to `fc --sitl`.

Exit status: 0 at the end of the run (``--duration``) or on SIGINT / SIGTERM; 2 for a bad
argument or scenario (one line on stderr, naming the key); 1 when the link cannot be opened
(busy port).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys

from fc.cliutil import OneLineParser

PROG = "sim-bridge"
SPIN_US_MAX = 10_000  # --spin-us: at most 10 ms of busy-waiting per reply

_Parser = OneLineParser


def _positive_or_zero(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if math.isnan(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def _id(text: str) -> int:
    v = _nonneg_int(text)
    if not 1 <= v <= 255:
        raise argparse.ArgumentTypeError(f"must be 1..255, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=PROG,
        description="Quadrotor rigid-body simulator serving PX4's simulator MAVLink API (HIL_SENSOR, "
                    "HIL_GPS, HIL_STATE_QUATERNION out; HIL_ACTUATOR_CONTROLS in) to `fc --sitl`. "
                    "Lockstep by default: one physics step per actuator reply.",
        epilog="Examples: `sim-bridge --speed 0 --scenario scenarios/mass_change.toml --log truth.csv`; "
               "`sim-bridge --listen tcp:127.0.0.1:4560` (then `fc --sitl --sim tcp:127.0.0.1:4560`).",
    )
    p.add_argument("-i", "--instance", type=_nonneg_int, default=0, metavar="N",
                   help="instance N of PX4's multi-vehicle SITL (default 0): listens on 4560+N, where "
                        "`fc --sitl -i N` looks")
    p.add_argument("--listen", default=None, metavar="udp:HOST:PORT|tcp:HOST:PORT",
                   help="HIL endpoint: UDP bind address (default udp:127.0.0.1:4560+N) or a TCP listener")
    p.add_argument("--scenario", metavar="FILE.toml", help="scenario file (default: Table I vehicle, no noise, no events)")
    p.add_argument("--duration", type=_positive_or_zero, metavar="S",
                   help="stop after S s of simulated time (default: the scenario's duration; without one, "
                        "and with 0, until stopped)")
    p.add_argument("--speed", type=_positive_or_zero, default=1.0, metavar="N",
                   help="lockstep pacing: N x real time (default 1); 0 = as fast as possible")
    p.add_argument("--realtime", action="store_true",
                   help="free-run on the wall clock with the last controls received (no lockstep)")
    p.add_argument("--log", metavar="FILE.csv", help="ground-truth CSV, one row per step (SPEC header)")
    p.add_argument("--seed", type=_nonneg_int, metavar="N", help="noise seed (overrides the scenario's)")
    p.add_argument("--sysid", type=_id, default=1, metavar="ID", help="simulator MAVLink system id (default 1)")
    p.add_argument("--compid", type=_id, default=51, metavar="ID", help="simulator MAVLink component id (default 51)")
    p.add_argument("--truth-rate", type=_positive_or_zero, default=50.0, metavar="HZ",
                   help="HIL_STATE_QUATERNION rate in simulated time (default 50; 0 = off)")
    p.add_argument("--status-interval", type=_positive_or_zero, default=5.0, metavar="S",
                   help="status line every S s of wall time (default 5)")
    p.add_argument("--quiet", action="store_true", help="no status lines (warnings and errors only)")
    # HIL link faults (SPEC "HIL link faults")
    p.add_argument("--link-loss", type=_probability, default=0.0, metavar="P",
                   help="drop each HIL datagram sent or received with probability P (seeded by --seed; UDP)")
    p.add_argument("--link-dup", type=_probability, default=0.0, metavar="P",
                   help="duplicate each HIL datagram sent or received with probability P (seeded by --seed; UDP)")
    p.add_argument("--resend-ms", type=_positive_ms, default=50.0, metavar="MS",
                   help="lockstep over UDP: resend a sample whose reply has not come within MS of wall time "
                        "(default 50)")
    p.add_argument("--spin-us", type=_nonneg_int, default=0, metavar="N",
                   help="lockstep over UDP: busy-wait up to N us for the fc's HIL_ACTUATOR_CONTROLS before "
                        f"blocking (0..{SPIN_US_MAX}; default 0: off). Burns a CPU while waiting: for a core of "
                        "its own (docs/SITL.md, \"Command lines\")")
    p.add_argument("--stats-file", metavar="FILE.json",
                   help="write the counters (steps, hil.resends / dups / late, longest wait) here at exit")
    return p


def _probability(text: str) -> float:
    v = _positive_or_zero(text)
    if not v < 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1), got {text!r}")
    return v


def _positive_ms(text: str) -> float:
    v = _positive_or_zero(text)
    if not 1.0 <= v <= 10000.0:
        raise argparse.ArgumentTypeError(f"must be 1..10000 ms, got {text!r}")
    return v


def scenario_has_duration(path: str | None) -> bool:
    """The scenario file gives a ``duration`` (without one, and without --duration, sim-bridge
    runs until stopped, as Gazebo and jMAVSim do)."""
    if not path:
        return False
    import tomllib

    try:
        with open(path, "rb") as f:
            return "duration" in tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError):
        return False  # (load_scenario has said what is wrong with the file already)


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C before the loop's own handler is installed (imports)
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    err = sys.stderr

    def fail(msg: str, code: int = 2) -> int:
        print(f"{PROG}: error: {msg}", file=err, flush=True)
        return code

    from fc.airframe import ConfigError
    from fc.geometry import DEFAULT_ORIGIN
    from fc.links import hil

    try:
        ep = hil.parse_endpoint(args.listen or f"udp:127.0.0.1:{4560 + args.instance}")
    except ValueError as exc:
        return fail(f"--listen {exc}")
    if args.realtime and args.speed not in (0.0, 1.0):
        return fail("--realtime runs at 1x real time; drop --speed")

    try:
        from sim_bridge.scenario import Scenario, load_scenario
        from sim_bridge.world import World

        scenario = load_scenario(args.scenario) if args.scenario else Scenario()
        if args.seed is not None:
            scenario = dataclasses.replace(scenario, seed=args.seed)
        world = World(scenario)
    except ConfigError as exc:
        return fail(str(exc))

    # SPEC: without --duration and without a scenario duration, run until stopped
    duration = args.duration if args.duration is not None else (
        scenario.duration_s if scenario_has_duration(args.scenario) else None)
    if (args.link_loss or args.link_dup) and ep.proto != "udp":
        return fail("--link-loss / --link-dup apply to the UDP link (TCP neither loses nor duplicates)")
    if args.spin_us > SPIN_US_MAX:
        return fail(f"--spin-us {args.spin_us}: must be 0..{SPIN_US_MAX} us")
    if args.spin_us and (args.realtime or ep.proto != "udp" or args.link_loss or args.link_dup):
        return fail("--spin-us is for lockstep over a plain UDP link (not with --realtime, tcp:, "
                    "--link-loss or --link-dup)")
    if args.log:
        try:
            open(args.log, "a").close()  # fail now, with one line, rather than after the wait
        except OSError as exc:
            return fail(f"--log {args.log}: {exc.strerror}")
    if args.stats_file:
        try:
            open(args.stats_file, "a").close()
        except OSError as exc:
            return fail(f"--stats-file {args.stats_file}: {exc.strerror}")

    try:
        link = hil.open_sim_link(ep, args.sysid, args.compid)
    except hil.LinkError as exc:
        return fail(str(exc), 1)
    if args.link_loss or args.link_dup:
        link = hil.FaultyLink(link, args.link_loss, args.link_dup, seed=scenario.seed)

    from sim_bridge.bridge import Bridge, BridgeConfig

    home = getattr(scenario, "home", None)
    origin = (home.lat_deg, home.lon_deg, home.alt_m) if home is not None else DEFAULT_ORIGIN
    cfg = BridgeConfig(
        duration_s=duration, speed=0.0 if args.realtime else args.speed, realtime=args.realtime,
        log_path=args.log, truth_rate_hz=args.truth_rate,
        status_every_s=args.status_interval if args.status_interval > 0 else math.inf, quiet=args.quiet,
        resend_s=args.resend_ms * 1e-3, stats_path=args.stats_file, spin_us=args.spin_us,
    )
    stop = hil.StopFlag()
    bridge = None
    try:
        bridge = Bridge(world, link, cfg, stop=stop, origin=origin)
        rc = bridge.run()
    except OSError as exc:  # e.g. the log disk filled up
        return fail(f"{exc.strerror or exc}", 1)
    finally:
        link.close()
        stop.close()
    if stop.set and bridge is not None:
        bridge.say("stopped by signal")
    return rc


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
