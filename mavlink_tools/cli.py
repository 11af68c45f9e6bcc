"""`mavtool`: ground-station tools on pymavlink.

    mavtool [--url udpin:127.0.0.1:14550] [--timeout S] [--tlog FILE] COMMAND ...

    mission run FILE        upload, arm, start, follow and check a .plan / QGC WPL 110 mission
    mission upload FILE | mission download [FILE] | mission clear
    watch [--count N] [--duration S]
    param list | param get NAME | param set NAME VALUE
    arm [--force] | disarm [--force] | takeoff [ALT] [--wait] | land [--wait] | mode NAME
    plot ... | report ... | log info ...   (flight-log tools, see --help of each)
    campaign run|tune|replay SPEC.toml ...  (Monte Carlo campaigns on Dask, mavtool campaign --help)

Exit status: 0 ok, 1 a check failed or the vehicle refused, 2 bad usage or file, 3 timeout / no vehicle.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

from fc.cliutil import OneLineParser

EXIT_OK, EXIT_FAIL, EXIT_USAGE, EXIT_TIMEOUT = 0, 1, 2, 3


_Parser = OneLineParser  # one clear line, exit 2 (EXIT_USAGE)


def _out(text: str = "") -> None:
    print(text, flush=True)


def _vehicle(ns):
    from mavlink_tools.client import Vehicle

    v = Vehicle(ns.url, timeout=ns.timeout, tlog=ns.tlog)
    _OPEN.append(v)
    v.connect()
    return v


_OPEN: list = []  # vehicles to close (and their tlogs to flush) however the command ends


# --- mission run -----------------------------------------------------------------------------------
def _default_checks(mf) -> list[dict]:
    checks = [{"type": "mission_finished"}]
    nav = [it for it in mf.items if it.command in (16, 19, 21, 22)]
    if nav and nav[-1].command == 21:
        checks.append({"type": "landed_disarmed"})
    return checks


def cmd_mission_run(ns) -> int:
    from mavlink_tools import expect as X
    from mavlink_tools.client import LANDED_NAMES, Timeout
    from mavlink_tools.missionfile import describe, load

    mf = load(ns.file)  # MissionFileError -> exit 2 in main()
    checks = mf.expect or _default_checks(mf)
    _out(f"mission {mf.path.name}: {len(mf.items)} items ({mf.kind}), {len(checks)} checks")
    for it in mf.items:
        _out("  " + describe(it))
    v = _vehicle(ns)
    s = v.state
    rec = X.FlightRecord(count=len(mf.items))
    printed = [0]

    def on_message(m):
        t = m.get_type()
        if t == "STATUSTEXT":
            report_progress()
        elif t == "GLOBAL_POSITION_INT":
            rec.rel_alt.append((m.time_boot_ms, m.relative_alt / 1000.0))
        elif t == "NAMED_VALUE_FLOAT" and s.mass_est == m.value:
            rec.mass.append((m.time_boot_ms, m.value))

    v.on_message = on_message

    def report_progress():
        while printed[0] < len(s.statustext):
            tm, sev, txt = s.statustext[printed[0]]
            printed[0] += 1
            _out(f"  [{tm / 1000:7.2f} s] vehicle: {txt}")

    _out(f"connected: system {v.target[0]}, mode {s.mode}, {'armed' if s.armed else 'disarmed'}")
    v.upload_mission(mf.items)
    _out(f"uploaded {len(mf.items)} items")
    try:
        v.wait(lambda: s.armable, timeout=ns.timeout, what="the vehicle to become armable")
    except Timeout:
        _out("vehicle not armable yet; trying to arm anyway")
    v.arm()
    rec.t_arm_ms = s.time_ms
    rec.armed = True
    _out(f"armed at t={s.time_ms / 1000:.2f} s")
    v.set_mode("MISSION")
    _out("mission started")
    limit = ns.mission_timeout
    for c in checks:
        if c["type"] == "max_duration":
            limit = min(limit, 3.0 * c["s"] + 10.0)
    end = time.monotonic() + limit
    last_reached = set()
    last_landed = s.landed_state
    hb_timeout = max(5.0, ns.timeout)
    status = EXIT_OK
    while True:
        v.pump(0.05)
        report_progress()
        for seq in sorted(set(s.reached) - last_reached):
            last_reached.add(seq)
            rec.reached[seq] = s.reached[seq]
            extra = f", MASS_EST {s.mass_est:.3f} kg" if math.isfinite(s.mass_est) else ""
            _out(f"  [{s.reached[seq] / 1000:7.2f} s] reached item {seq}{extra}")
        if s.landed_state != last_landed:
            last_landed = s.landed_state
            _out(f"  [{s.time_ms / 1000:7.2f} s] {LANDED_NAMES.get(s.landed_state, s.landed_state)}")
        if rec.armed and not s.armed:
            rec.armed = False
            rec.t_disarm_ms = s.time_ms
            _out(f"  [{s.time_ms / 1000:7.2f} s] disarmed")
        done = len(s.reached) >= len(mf.items) and all(i in s.reached for i in range(len(mf.items)))
        if rec.t_disarm_ms is not None:
            break
        if done and not any(c["type"] == "landed_disarmed" for c in checks):
            break
        if time.monotonic() > end:
            _out(f"mission did not end within {limit:g} s")
            status = EXIT_TIMEOUT
            break
        if time.monotonic() - s.heartbeat_wall > hb_timeout:
            _out("vehicle lost (no heartbeat)")
            status = EXIT_TIMEOUT
            break
    v.drain(0.3)
    report_progress()
    rec.armed = s.armed
    rec.landed_state = s.landed_state
    rec.last_ms = s.time_ms
    rec.statustext = list(s.statustext)
    results = X.evaluate(checks, rec)
    _out("")
    _out(X.table(results))
    v.close()
    if status != EXIT_OK:
        return status
    return EXIT_OK if all(r.passed for r in results) else EXIT_FAIL


def cmd_mission_upload(ns) -> int:
    from mavlink_tools.missionfile import load

    mf = load(ns.file)
    v = _vehicle(ns)
    v.upload_mission(mf.items)
    _out(f"uploaded {len(mf.items)} items")
    v.close()
    return EXIT_OK


def cmd_mission_download(ns) -> int:
    from mavlink_tools.missionfile import describe

    v = _vehicle(ns)
    items = v.download_mission()
    for it in items:
        _out(describe(it))
    if ns.file:
        from fc.mission import GLOBAL_FRAMES

        with open(ns.file, "w") as f:
            f.write("QGC WPL 110\n")
            h = v.state.last.get("HOME_POSITION")
            if h is not None:
                f.write(f"0\t1\t0\t16\t0\t0\t0\t0\t{h.latitude * 1e-7:.7f}\t{h.longitude * 1e-7:.7f}\t"
                        f"{h.altitude / 1000.0:.3f}\t1\n")
            for k, it in enumerate(items, start=1 if h is not None else 0):
                scale = 1e-7 if it.frame in GLOBAL_FRAMES else 1e-4
                f.write(f"{k}\t0\t{it.frame}\t{it.command}\t{it.param1:g}\t{it.param2:g}\t{it.param3:g}\t"
                        f"{it.param4:g}\t{it.x * scale:.7f}\t{it.y * scale:.7f}\t{it.z:.3f}\t{it.autocontinue}\n")
        _out(f"wrote {ns.file}")
    v.close()
    return EXIT_OK


def cmd_mission_clear(ns) -> int:
    v = _vehicle(ns)
    v.state.last.pop("MISSION_ACK", None)
    v.clear_mission()
    _out("mission cleared")
    v.close()
    return EXIT_OK


# --- watch -----------------------------------------------------------------------------------------
def cmd_watch(ns) -> int:
    from mavlink_tools.client import LANDED_NAMES

    v = _vehicle(ns)
    s = v.state
    n = 0
    t_end = time.monotonic() + ns.duration if ns.duration else math.inf
    next_line = time.monotonic()
    shown = len(s.statustext)
    while True:
        v.pump(0.05)
        while shown < len(s.statustext):
            tm, sev, txt = s.statustext[shown]
            shown += 1
            _out(f"[{tm / 1000:7.2f} s] vehicle: {txt}")
        now = time.monotonic()
        if now >= next_line:
            next_line = now + ns.interval
            lp = s.last.get("LOCAL_POSITION_NED")
            at = s.last.get("ATTITUDE")
            gp = s.last.get("GLOBAL_POSITION_INT")
            pos = f"x={lp.x:6.2f} y={lp.y:6.2f} z={lp.z:6.2f} m" if lp else "x=? y=? z=?"
            alt = f"alt={gp.relative_alt / 1000:5.2f} m" if gp else "alt=?"
            att = (f"rpy={math.degrees(at.roll):5.1f} {math.degrees(at.pitch):5.1f} {math.degrees(at.yaw):6.1f} deg"
                   if at else "rpy=?")
            mass = f"MASS_EST={s.mass_est:.3f} kg" if math.isfinite(s.mass_est) else "MASS_EST=?"
            _out(f"t={s.time_ms / 1000:7.2f} s {s.mode:<8} {'ARMED' if s.armed else 'disarmed':<8} "
                 f"{LANDED_NAMES.get(s.landed_state, '?'):<10} {pos} {alt} {att} {mass}")
            n += 1
            if ns.count and n >= ns.count:
                break
        if now >= t_end:
            break
        if now - s.heartbeat_wall > max(5.0, ns.timeout):
            print("mavtool: vehicle lost (no heartbeat)", file=sys.stderr)
            v.close()
            return EXIT_TIMEOUT
    v.close()
    return EXIT_OK


# --- params ----------------------------------------------------------------------------------------
def cmd_param(ns) -> int:
    v = _vehicle(ns)
    try:
        if ns.pcmd == "list":
            for name, val in v.param_list().items():
                _out(f"{name:<16} {val:g}")
        elif ns.pcmd == "get":
            _out(f"{ns.name} {v.param_get(ns.name):g}")
        elif ns.pcmd == "set":
            _out(f"{ns.name} {v.param_set(ns.name, ns.value):g}")
    finally:
        v.close()
    return EXIT_OK


# --- simple commands -------------------------------------------------------------------------------
def cmd_arm(ns) -> int:
    v = _vehicle(ns)
    v.arm(force=ns.force)
    _out("armed")
    v.close()
    return EXIT_OK


def cmd_disarm(ns) -> int:
    v = _vehicle(ns)
    v.disarm(force=ns.force)
    _out("disarmed")
    v.close()
    return EXIT_OK


def cmd_takeoff(ns) -> int:
    v = _vehicle(ns)
    v.takeoff(ns.alt if ns.alt is not None else math.nan)
    _out("takeoff accepted")
    if ns.wait:
        v.wait(lambda: v.state.mode == "HOLD" and v.state.landed_state == 2, timeout=max(ns.timeout, 60),
               what="the take-off to complete")
        gp = v.state.last.get("GLOBAL_POSITION_INT")
        _out(f"holding at {gp.relative_alt / 1000 if gp else float('nan'):.2f} m")
    v.close()
    return EXIT_OK


def cmd_land(ns) -> int:
    v = _vehicle(ns)
    v.land()
    _out("land accepted")
    if ns.wait:
        v.wait(lambda: v.state.landed_state == 1, timeout=max(ns.timeout, 60), what="touchdown")
        _out("landed")
    v.close()
    return EXIT_OK


def cmd_mode(ns) -> int:
    v = _vehicle(ns)
    v.set_mode(ns.name)
    _out(f"mode {v.state.mode}")
    v.close()
    return EXIT_OK


# --- parser ----------------------------------------------------------------------------------------
def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return v


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="mavtool", description="Ground-station tools for the SITL autopilot (pymavlink).",
                 epilog="Exit status: 0 ok, 1 check failed or refused, 2 bad usage or file, 3 timeout or no vehicle.")
    ap.add_argument("--url", default="udpin:127.0.0.1:14550",
                    help="pymavlink connection (default udpin:127.0.0.1:14550, where fc --sitl sends)")
    ap.add_argument("--timeout", type=_positive, default=10.0, metavar="S",
                    help="seconds to wait for the vehicle and for each answer (default 10)")
    ap.add_argument("--tlog", metavar="FILE", help="record every received message as a MAVProxy .tlog")
    sub = ap.add_subparsers(dest="cmd", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    mi = sub.add_parser("mission", help="run, upload, download or clear a mission")
    msub = mi.add_subparsers(dest="mcmd", metavar="ACTION", parser_class=_Parser)
    msub.required = True
    r = msub.add_parser("run", help="upload, arm, start, follow, check the file's expectations")
    r.add_argument("file", help="QGroundControl .plan or QGC WPL 110 file")
    r.add_argument("--mission-timeout", type=_positive, default=600.0, metavar="S",
                   help="give up after S s of wall time (default 600)")
    r.set_defaults(func=cmd_mission_run)
    u = msub.add_parser("upload", help="upload a mission file")
    u.add_argument("file")
    u.set_defaults(func=cmd_mission_upload)
    d = msub.add_parser("download", help="print the vehicle's mission (and write it as QGC WPL 110)")
    d.add_argument("file", nargs="?")
    d.set_defaults(func=cmd_mission_download)
    c = msub.add_parser("clear", help="clear the vehicle's mission")
    c.set_defaults(func=cmd_mission_clear)

    w = sub.add_parser("watch", help="live mode, armed, position, attitude, MASS_EST")
    w.add_argument("--count", type=int, default=0, metavar="N", help="stop after N lines")
    w.add_argument("--duration", type=_positive, default=None, metavar="S", help="stop after S s")
    w.add_argument("--interval", type=_positive, default=1.0, metavar="S", help="seconds between lines (1)")
    w.set_defaults(func=cmd_watch)

    p = sub.add_parser("param", help="list, get or set parameters")
    psub = p.add_subparsers(dest="pcmd", metavar="ACTION", parser_class=_Parser)
    psub.required = True
    psub.add_parser("list", help="all parameters").set_defaults(func=cmd_param)
    g = psub.add_parser("get", help="one parameter")
    g.add_argument("name")
    g.set_defaults(func=cmd_param)
    s = psub.add_parser("set", help="set one parameter (prints the value the vehicle echoes)")
    s.add_argument("name")
    s.add_argument("value", type=_number)
    s.set_defaults(func=cmd_param)

    a = sub.add_parser("arm", help="arm")
    a.add_argument("--force", action="store_true", help="skip the pre-arm checks (bench tests only)")
    a.set_defaults(func=cmd_arm)
    da = sub.add_parser("disarm", help="disarm")
    da.add_argument("--force", action="store_true", help="disarm even in the air (motors stop!)")
    da.set_defaults(func=cmd_disarm)
    t = sub.add_parser("takeoff", help="take off to ALT m above home (default: MIS_TAKEOFF_ALT)")
    t.add_argument("alt", nargs="?", type=_positive)
    t.add_argument("--wait", action="store_true", help="wait until the take-off is complete")
    t.set_defaults(func=cmd_takeoff)
    la = sub.add_parser("land", help="land at the current position")
    la.add_argument("--wait", action="store_true", help="wait for touchdown")
    la.set_defaults(func=cmd_land)
    mo = sub.add_parser("mode", help="set the flight mode: HOLD, TAKEOFF, LAND, MISSION, RTL, OFFBOARD")
    mo.add_argument("name")
    mo.set_defaults(func=cmd_mode)

    # flight-log tools: main() hands their arguments to their own parsers (numpy / matplotlib are
    # imported only when one of them is used)
    for name, text in (("plot", "the paper's figures from a flight log (mavtool plot --help)"),
                       ("report", "one self-contained HTML flight report (mavtool report --help)"),
                       ("log", "flight-log utilities: log info FILE.ulg (mavtool log info --help)"),
                       ("campaign", "Monte Carlo campaigns and gain tuning on Dask (mavtool campaign --help)")):
        x = sub.add_parser(name, help=text, add_help=False)
        x.add_argument("args", nargs=argparse.REMAINDER)
    return ap


_VALUE_OPTS = {"--url", "--timeout", "--tlog"}


def _first_command(argv: list[str]) -> int:
    """Index of the subcommand in argv (skipping the global options and their values), or -1."""
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in _VALUE_OPTS:
            i += 2
            continue
        if a.startswith("-"):
            i += 1
            continue
        return i
    return -1


def _lazy(mod: str):
    import importlib

    return importlib.import_module(mod)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    k = _first_command(argv)
    if k >= 0 and argv[k] in ("plot", "report"):
        return int(_lazy(f"mavlink_tools.{argv[k]}").main(argv[k + 1:]) or 0)
    if k >= 0 and argv[k] == "campaign":
        return int(_lazy("mavlink_tools.campaign.cli").main(argv[k + 1:]) or 0)
    if k >= 0 and argv[k] == "log":
        rest = argv[k + 1:]
        if rest[:1] == ["info"]:
            return int(_lazy("mavlink_tools.logs").main(rest[1:]) or 0)
        print("mavtool log: use 'mavtool log info FILE.ulg'", file=sys.stderr)
        return EXIT_USAGE
    ap = build_parser()
    ns = ap.parse_args(argv)
    from mavlink_tools.client import VehicleError
    from mavlink_tools.missionfile import MissionFileError

    try:
        return int(ns.func(ns) or 0)
    except MissionFileError as exc:
        print(f"mavtool: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except VehicleError as exc:
        print(f"mavtool: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("mavtool: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK
    finally:
        while _OPEN:
            try:
                _OPEN.pop().close()
            except Exception:
                pass


if __name__ == "__main__":
    raise SystemExit(main())
