"""`mavtool campaign`: Monte Carlo robustness campaigns and gain tuning on Dask (docs/CAMPAIGNS.md).

    mavtool campaign run SPEC.toml [--scheduler tcp://HOST:PORT] [--workers N] [-o DIR] [--fresh] [--no-report]
    mavtool campaign tune SPEC.toml --trials N --metric NAME [--controller asmc] [--scheduler ADDR]
                          [--workers N] [-o DIR]
    mavtool campaign replay SPEC.toml --flight N --controller NAME [--csv FILE] [--figures DIR]

Exit status: 0 done, 1 flights lost or raised, 2 bad usage or spec, 3 scheduler unreachable, 130 interrupted.
Only the standard library is imported until a command runs (Dask, Optuna and the fc load lazily).
"""
from __future__ import annotations

import argparse
import os
import signal
import sys

from fc.cliutil import OneLineParser

EXIT_OK, EXIT_FAIL, EXIT_USAGE, EXIT_UNREACHABLE, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1: {text!r}")
    return v


def _scheduler(text: str) -> str:
    if "://" not in text:
        text = "tcp://" + text
    proto, _, rest = text.partition("://")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls", "inproc", "ucx", "ws", "wss") or not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected tcp://HOST:PORT, got {text!r}")
    return text


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog="mavtool campaign", description="Monte Carlo campaigns and gain tuning on Dask.")
    sub = ap.add_subparsers(dest="cmd", metavar="ACTION", parser_class=OneLineParser)
    sub.required = True

    def common(p) -> None:
        p.add_argument("spec", metavar="SPEC.toml", help="campaign spec (docs/CAMPAIGNS.md)")
        p.add_argument("--scheduler", type=_scheduler, metavar="tcp://HOST:PORT",
                       help="run on this Dask cluster (default: an embedded LocalCluster)")
        p.add_argument("--workers", type=_positive_int, metavar="N",
                       help=f"embedded cluster: worker processes (default: the CPU count, {os.cpu_count()})")
        p.add_argument("-o", "--out", metavar="DIR", help="output directory (default out/campaign/<spec stem>)")
        p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                       help="progress bar on stderr (default: only on a terminal)")

    r = sub.add_parser("run", help="fly the campaign: results.parquet, summary.json, report.html")
    common(r)
    r.add_argument("--fresh", action="store_true", help="discard the parts of an earlier run in DIR")
    r.add_argument("--no-report", action="store_true", help="skip report.html (results and summary only)")
    t = sub.add_parser("tune", help="Optuna over a controller's parameters: best_params.toml")
    common(t)
    t.add_argument("--trials", type=_positive_int, required=True, metavar="N", help="trials (campaigns) to run")
    t.add_argument("--metric", required=True, metavar="NAME", help="bench metric whose p95 to minimise")
    t.add_argument("--controller", default="asmc", metavar="NAME", help="controller to tune (default asmc)")
    p = sub.add_parser("replay", help="fly one campaign flight again in-process, exactly; export its trace")
    p.add_argument("spec", metavar="SPEC.toml")
    p.add_argument("--flight", type=int, required=True, metavar="N")
    p.add_argument("--controller", required=True, metavar="NAME")
    p.add_argument("--csv", metavar="FILE", help="write the trace (fc keys and true_*) as CSV")
    p.add_argument("--figures", metavar="DIR", help="write the paper's figures of the flight")
    return ap


def _say(text: str = "") -> None:
    print(text, flush=True)


def _sigterm(signum, frame):
    raise KeyboardInterrupt


def _summary_lines(summ: dict, metric: str) -> list[str]:
    lines = [f"{'controller':<12} {'flights':>7} {'success':>8} {metric + ' p50':>18} {metric + ' p95':>18}"]
    for c, s in summ["controllers"].items():
        m = s["metrics"].get(metric, {})
        f = lambda v: "-" if v is None else f"{v:.5g}"  # noqa: E731
        sr = "-" if s["success_rate"] is None else f"{s['success_rate']:.1%}"
        lines.append(f"{c:<12} {s['flights']:>7} {sr:>8} {f(m.get('p50')):>18} {f(m.get('p95')):>18}")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    ns = ap.parse_args(argv)
    if getattr(ns, "scheduler", None) and getattr(ns, "workers", None):
        ap.error("--workers sizes the embedded cluster; with --scheduler the cluster's own workers run")
    from fc.airframe import ConfigError
    from mavlink_tools.campaign.results import ResumeError
    from mavlink_tools.campaign.spec import SpecError, load_spec

    prev = signal.signal(signal.SIGTERM, _sigterm)
    out = None
    try:
        spec = load_spec(ns.spec)
        if ns.cmd == "replay":
            from mavlink_tools.campaign.api import replay

            row = replay(spec, ns.flight, ns.controller, ns.csv, ns.figures)
            row.pop("trace")
            for k, v in row.items():
                _say(f"{k:<16} {v}")
            if ns.csv:
                _say(f"wrote {ns.csv}")
            return EXIT_OK
        from pathlib import Path

        from mavlink_tools.campaign.api import default_out

        out = Path(ns.out) if ns.out else default_out(spec)
        if ns.cmd == "run":
            from mavlink_tools.campaign.api import run_campaign

            res = run_campaign(spec, out, ns.scheduler, ns.workers, fresh=ns.fresh, progress=ns.progress, say=_say,
                               report=not ns.no_report)
            info = res["info"]
            for ln in _summary_lines(res["summary"], spec.report.metric):
                _say(ln)
            if info.ran:
                oh = "" if info.overhead is None else f", scheduling overhead {info.overhead:.1%}"
                _say(f"{info.ran} flights in {info.wall_s:.1f} s ({info.ran / info.wall_s:.2f} flights/s, "
                     f"{info.steps / info.wall_s:.0f} steps/s on {info.workers} workers{oh})")
            seen = set()
            for ctrl, flight, failure, cmd in res["replays"]:
                if ctrl not in seen:  # the worst flight of each controller, replayable in SITL
                    seen.add(ctrl)
                    _say(f"worst {ctrl} flight {flight} ({failure or 'success'}): {cmd}")
            _say(f"wrote {out / 'results.parquet'}, {out / 'summary.json'}"
                 + ("" if ns.no_report else f", {out / 'report.html'}"))
            status = EXIT_OK
            if info.errors:
                print(f"mavtool campaign: {info.errors} flights raised an error; the first:\n{info.first_error}",
                      file=sys.stderr)
                status = EXIT_FAIL
            if not res["complete"]:
                print(f"mavtool campaign: {info.lost} flights lost ({'; '.join(info.lost_errors[:2])}); "
                      "run the same command again to fly them", file=sys.stderr)
                status = EXIT_FAIL
            return status
        from mavlink_tools.campaign.tune import format_table, tune

        res = tune(spec, out, ns.trials, ns.metric, ns.controller, ns.scheduler, ns.workers, ns.progress, say=_say)
        _say(format_table(res["table"]))
        _say(f"wrote {out / 'best_params.toml'} (fc --param-file) and {out / 'tune.json'}")
        return EXIT_OK
    except (SpecError, ConfigError, ResumeError) as exc:
        print(f"mavtool campaign: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ConnectionError as exc:
        print(f"mavtool campaign: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except KeyboardInterrupt:
        where = f"; the finished flights are in {out}, run the same command again to resume" if out else ""
        print(f"mavtool campaign: interrupted{where}", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, prev)


if __name__ == "__main__":
    raise SystemExit(main())
