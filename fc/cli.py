"""`fc --sitl`: run the flight controller against a PX4-protocol simulator (see fc/daemon.py).

Exit status: 0 after SIGINT / SIGTERM; 2 for a bad argument, airframe file or parameter (one
line on stderr); 1 when a socket cannot be opened.
"""
from __future__ import annotations

import argparse
import math
import sys

from fc.cliutil import OneLineParser

PROG = "fc"

_Parser = OneLineParser


MAX_INSTANCE = 249  # MAV_SYS_ID = N + 1 <= 250 (PX4's range)
HIL_PORT = 4560  # + N: the simulator's HIL port (PX4 SITL)
SPIN_US_MAX = 10_000  # --spin-us: at most 10 ms of busy-waiting per sample


def _instance(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= v <= MAX_INSTANCE:
        raise argparse.ArgumentTypeError(f"must be 0..{MAX_INSTANCE}, got {text!r}")
    return v


def _address(text: str) -> str:
    import ipaddress

    try:
        return str(ipaddress.IPv4Address(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an IPv4 address: {text!r} (e.g. 127.0.0.1 or 0.0.0.0)") from None


def _rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or not 10.0 <= v <= 5000.0:
        raise argparse.ArgumentTypeError(f"must be 10..5000 Hz, got {text!r}")
    return v


class _PerGcs(argparse.Action):
    """An option that applies to the --gcs given just before it: stores (index of that --gcs, value)."""

    def __call__(self, parser, namespace, values, option_string=None):
        idx = len(namespace.gcs or []) - 1  # argparse sets every destination's default first
        if idx < 0:
            parser.error(f"{option_string} applies to the --gcs given just before it: put it after a --gcs")
        items = list(vars(namespace).get(self.dest) or [])
        if any(i == idx for i, _ in items):
            parser.error(f"{option_string} given twice for --gcs {namespace.gcs[idx]}")
        items.append((idx, values if self.nargs != 0 else True))
        setattr(namespace, self.dest, items)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=PROG,
        description="Adaptive sliding-mode quadrotor flight controller (MAVLink autopilot, PX4 SITL "
                    "conventions). With --sitl it talks PX4's simulator MAVLink API to a simulator "
                    "(sim-bridge, or any PX4-protocol simulator) and serves ground stations over UDP.",
        epilog="Example: `sim-bridge --speed 0 &` then `fc --sitl --gcs udp:127.0.0.1:14550`.",
    )
    p.add_argument("--sitl", action="store_true", help="software-in-the-loop mode (required: the only mode)")
    p.add_argument("-i", "--instance", type=_instance, default=0, metavar="N",
                   help="instance N of PX4's multi-vehicle SITL (default 0): system id N+1, simulator "
                        "udp:127.0.0.1:4560+N, GCS link on local port 18570+N -> 14550, API link (MAVSDK, "
                        "MAVROS) on local port 14580+N -> 14540+N")
    p.add_argument("--bind", type=_address, default="127.0.0.1", metavar="ADDR",
                   help="local address of the ground-station ports (default 127.0.0.1; 0.0.0.0 serves ground "
                        "stations on other hosts, each answered at the address it sent from)")
    p.add_argument("--sim", default=None, metavar="udp:HOST:PORT|tcp:HOST:PORT",
                   help="simulator HIL endpoint (default udp:127.0.0.1:4560+N; tcp: connects to a listening "
                        "simulator)")
    p.add_argument("--gcs", action="append", metavar="udp:HOST:PORT",
                   help="a ground-station endpoint to send to, from an ephemeral local port (repeatable; "
                        "replaces the two default links); every peer that talks to the fc on that socket is "
                        "answered")
    p.add_argument("--signing-key", action=_PerGcs, dest="signing_key", metavar="FILE",
                   help="MAVLink 2 signing on the --gcs given just before this option: FILE holds the "
                        "32-byte secret key (raw, or 64 hex digits). That link then signs everything it "
                        "sends and ignores unsigned messages (except HEARTBEAT, for telemetry only, and "
                        "RADIO_STATUS); off by default (MAVSDK cannot sign)")
    p.add_argument("--signing-setup", action=_PerGcs, nargs=0, dest="signing_setup",
                   help="the --gcs given just before this option honours an unsigned SETUP_SIGNING "
                        "(key provisioning over a trusted link; with --signing-key the new key is written "
                        "to that FILE)")
    p.add_argument("--airframe", metavar="FILE.toml", help="vehicle model the controller believes "
                   "([vehicle] table; default Table I, geometry plus)")
    p.add_argument("--realtime", action="store_true",
                   help="run on a fixed-rate wall-clock timer instead of lockstep (with sim-bridge --realtime)")
    p.add_argument("--rate", type=_rate, default=500.0, metavar="HZ",
                   help="control rate of the --realtime timer (default 500; lockstep runs one step per sample)")
    p.add_argument("--log-dir", metavar="DIR", help="write ULog flight logs here")
    p.add_argument("--log-ab", type=float, default=0.0, metavar="S",
                   help="benchmark: with --log-dir, log only in every other S s of wall time and report "
                        "steps/s with and without logging in --stats-file (the log then has gaps)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at start (repeatable), e.g. --param MIS_TAKEOFF_ALT=3; wins over "
                        "the parameter file and is not written to it")
    p.add_argument("--param-file", metavar="FILE|none", default=None,
                   help="where parameters set over MAVLink persist (default fc-params-N.toml in the working "
                        "directory, N the instance); 'none' keeps them in memory only")
    p.add_argument("--stats-file", metavar="FILE.json", help="write loop statistics (steps/s, latency p50/p99, "
                   "realtime lateness / missed steps) here at exit")
    p.add_argument("--status-interval", type=float, default=10.0, metavar="S",
                   help="status line every S s of wall time (default 10; 0 = never)")
    p.add_argument("--quiet", action="store_true", help="no status lines (warnings and errors only)")
    p.add_argument("--spin-us", type=int, default=0, metavar="N",
                   help="lockstep over UDP: busy-wait up to N us for the next HIL_SENSOR before blocking "
                        f"(0..{SPIN_US_MAX}; default 0: off). Burns a CPU while waiting: for a core of its own "
                        "(docs/SITL.md, \"Command lines\")")
    p.add_argument("--sample-interval", type=float, default=0.0, metavar="S",
                   help="every S s of simulated time, record RSS, open descriptors and the step latency p99 "
                        "into --stats-file's 'series' (soak runs; default 0: off)")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C before the loop's own handler is installed (imports)
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)

    def fail(msg: str, code: int = 2) -> int:
        print(f"{PROG}: error: {msg}", file=sys.stderr, flush=True)
        return code

    if not args.sitl:
        return fail("only SITL is supported: run `fc --sitl` (see --help)")

    from fc.airframe import ConfigError, Vehicle, load_airframe
    from fc.links import hil
    from fc.links.gcs.link import instance_links, link_config

    n = args.instance
    try:
        sim = hil.parse_endpoint(args.sim or f"udp:127.0.0.1:{HIL_PORT + n}")
    except ValueError as exc:
        return fail(f"--sim {exc}")
    gcs = []
    for text in args.gcs or []:
        try:
            gcs.append(hil.parse_endpoint(text, protos=("udp",)))
        except ValueError as exc:
            return fail(f"--gcs {exc}")
    keys = dict(args.signing_key or [])
    setup = dict(args.signing_setup or [])
    if keys or setup:
        from fc import signing

        for i in sorted(set(keys) | set(setup)):
            key, as_hex = None, True
            if i in keys:
                try:
                    key, as_hex = signing.load_key(keys[i])
                except signing.SigningError as exc:
                    return fail(f"--signing-key {exc}")
            ls = signing.LinkSigning(key, link_id=i, path=keys.get(i), key_hex=as_hex, accept_setup=i in setup)
            gcs[i] = signing.SignedEndpoint(gcs[i], ls)
    links = [link_config(ep, args.bind) for ep in gcs] if gcs else instance_links(n, args.bind)

    try:
        vehicle = load_airframe(args.airframe) if args.airframe else Vehicle()
    except ConfigError as exc:
        return fail(str(exc))

    from fc.paramfile import ParamFileError, ParamSaver, load_params, resolve_param_file
    from fc.params import ParamError
    from fc.registry import default_store
    from fc.sys_params import AUTOSTART

    store = default_store()
    # load order (SPEC "Instances and ports"): the parameter file, then the instance's identity
    # over any stored value, then --param (wins; not written to the file)
    param_path = resolve_param_file(args.param_file, n)
    if param_path is not None and not param_path.resolve().parent.is_dir():
        return fail(f"--param-file {args.param_file}: directory {param_path.resolve().parent} does not exist")
    try:
        loaded = load_params(param_path, store)
    except ParamFileError as exc:
        return fail(str(exc))
    for issue in loaded.issues:
        print(f"{PROG}: warning: {issue}", file=sys.stderr, flush=True)
    # as PX4's SITL start-up: the system id from the instance, the airframe id from the geometry
    store.set("MAV_SYS_ID", n + 1)
    store.set("SYS_AUTOSTART", AUTOSTART.get(vehicle.geometry, 0))
    for item in args.param:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            return fail(f"--param {item!r}: expected NAME=VALUE")
        if name not in store:
            return fail(f"--param {name}: unknown parameter")
        try:
            v = float(value)
        except ValueError:
            return fail(f"--param {name}: not a number: {value!r}")
        try:
            store.set(name, v)
        except ParamError as exc:
            return fail(f"--param {exc}")

    if not (math.isfinite(args.log_ab) and args.log_ab >= 0.0):
        return fail(f"--log-ab {args.log_ab:g}: must be a number of seconds >= 0")
    if args.log_ab and not args.log_dir:
        return fail("--log-ab needs --log-dir (it turns that log on and off)")
    if args.log_dir:
        import os

        try:
            os.makedirs(args.log_dir, exist_ok=True)
        except OSError as exc:
            return fail(f"--log-dir {args.log_dir}: {exc.strerror}")

    if not 0 <= args.spin_us <= SPIN_US_MAX:
        return fail(f"--spin-us {args.spin_us}: must be 0..{SPIN_US_MAX} us")
    if args.spin_us and (args.realtime or sim.proto != "udp"):
        return fail("--spin-us is for lockstep over UDP (not with --realtime or a tcp: simulator)")

    from fc.daemon import Daemon, DaemonConfig

    if not (math.isfinite(args.sample_interval) and args.sample_interval >= 0.0):
        return fail(f"--sample-interval {args.sample_interval:g}: must be a number of seconds >= 0")
    cfg = DaemonConfig(sim=sim, gcs=links, sysid=n + 1, instance=n, realtime=args.realtime, rate_hz=args.rate, log_dir=args.log_dir,
                       stats_file=args.stats_file, log_ab_s=args.log_ab, sample_every_s=args.sample_interval,
                       status_every_s=args.status_interval if args.status_interval > 0 else math.inf,
                       quiet=args.quiet, spin_us=args.spin_us)
    saver = ParamSaver(store, param_path, loaded).start()  # from now on, changes persist
    try:
        daemon = Daemon(vehicle, store, cfg, saver=saver)
    except hil.LinkError as exc:
        saver.close()
        return fail(str(exc), 1)
    except OSError as exc:  # e.g. a ground-station port that cannot be bound
        saver.close()
        return fail(f"cannot open sockets: {exc.strerror or exc}", 1)
    for issue in loaded.issues:  # also to the ground station, once it listens
        daemon.commander.event(4, str(issue))  # MAV_SEVERITY_WARNING
    if param_path is not None and not cfg.quiet:
        how = f"{len(loaded.applied)} loaded" if loaded.existed else "none stored yet"
        print(f"{PROG}: parameters persist in {param_path} ({how})", flush=True)
    return daemon.run()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
