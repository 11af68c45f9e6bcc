"""One self-contained HTML flight report: the paper's figures (PNG, base64-embedded), a summary
table, the events and the parameters. No external assets: the page opens anywhere offline.

The numbers are also embedded as JSON (``<script type="application/json" id="metrics">``) so that
scripts and tests can read exactly what the page shows.
"""
from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import math
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_tools.plot import FIGURES, mass_change_times, plot_flight, truth_at
from mavlink_tools.plot import wrap_pi_array as _wrap

__all__ = ["compute_metrics", "write_report", "write_report_data", "report_command",
           "read_metrics", "add_arguments", "run", "main", "SAT_LEVEL", "MASS_TOL"]

SAT_LEVEL = 0.999  # a motor command at or above this is saturated
MASS_TOL = 0.02  # mass-estimate convergence band, fraction of the true mass


def _rmse(e: np.ndarray) -> float:
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if len(e) else math.nan


def _num(v: Any) -> Any:
    """JSON-safe number (NaN -> None)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _convergence(t: np.ndarray, m_hat: np.ndarray, m_true: np.ndarray, t0: float, t1: float) -> float:
    """Time from t0 after which |m_hat - m| <= MASS_TOL m for every sample up to t1 (NaN if never)."""
    sel = (t >= t0) & (t < t1)
    if not sel.any():
        return math.nan
    ts = t[sel]
    bad = np.abs(m_hat[sel] - m_true[sel]) > MASS_TOL * np.abs(m_true[sel])
    if not bad.any():
        return 0.0
    last_bad = int(np.flatnonzero(bad)[-1])
    if last_bad == len(ts) - 1:
        return math.nan  # still outside the band at the end of the segment
    return float(ts[last_bad + 1] - t0)


def compute_metrics(
    log: Mapping[str, np.ndarray],
    truth: Mapping[str, np.ndarray] | None = None,
    *,
    true_mass: float | None = None,
    events: Sequence[tuple[float, int, str]] = (),
) -> dict[str, Any]:
    """Summary numbers over the samples where the controller is in charge (``flying``: armed and
    not idling on the ground; else the armed samples; else all). Mass convergence is timed from
    the first of them (take-off), saturation integrated over them.

    Tracking errors are reference minus truth when a truth is given (``*_source = 'truth'``),
    else reference minus the fc's own estimate (``'estimate'``). Angles in rad, wrapped.
    """
    t = np.asarray(log["t"], dtype=float)
    n = len(t)
    armed = np.asarray(log["armed"], dtype=bool) if "armed" in log else np.ones(n, bool)
    flying = np.asarray(log["flying"], dtype=bool) if "flying" in log else armed
    # the controller's samples: flying (armed, not idling on the ground), else armed, else all
    sel = flying if flying.any() else (armed if armed.any() else np.ones(n, bool))
    ts = t[sel]
    has_truth = truth is not None and "z" in truth and "t" in truth and len(truth["t"]) >= 2
    src = "truth" if has_truth else "estimate"

    def actual(key: str) -> np.ndarray:
        if src == "truth":
            v = truth_at(truth, ts, key)  # type: ignore[arg-type]
            if v is not None:
                return v
        return np.asarray(log[key], dtype=float)[sel]

    def ref(key: str) -> np.ndarray:
        return np.asarray(log[key], dtype=float)[sel]

    out: dict[str, Any] = {"tracking_source": src, "samples": int(n), "armed_samples": int(armed.sum()),
                           "flying_samples": int(flying.sum()), "metric_samples": int(sel.sum())}
    out["alt_rmse_m"] = _rmse(-ref("z_d") - (-actual("z")))
    out["alt_max_err_m"] = float(np.nanmax(np.abs(ref("z_d") - actual("z")))) if len(ts) else math.nan
    out["roll_rmse_rad"] = _rmse(_wrap(ref("roll_d") - actual("roll")))
    out["pitch_rmse_rad"] = _rmse(_wrap(ref("pitch_d") - actual("pitch")))
    out["yaw_rmse_rad"] = _rmse(_wrap(ref("yaw_d") - actual("yaw")))
    out["attitude_rmse_rad"] = _rmse(np.concatenate([
        _wrap(ref("roll_d") - actual("roll")), _wrap(ref("pitch_d") - actual("pitch"))]))
    if src == "truth":  # the estimator's own error, for the record
        out["alt_est_rmse_m"] = _rmse(np.asarray(log["z"], dtype=float)[sel] - actual("z"))

    # mass estimate
    m_hat = ref("m_hat")
    mt = truth_at(truth, ts, "mass") if truth is not None else None
    mass_source = "truth"
    if mt is None and true_mass is not None and math.isfinite(true_mass):
        mt, mass_source = np.full(len(ts), float(true_mass)), "given"
    out["mass_source"] = mass_source if mt is not None else None
    out["mass_true_final_kg"] = float(mt[-1]) if mt is not None and len(mt) else None
    out["mass_hat_final_kg"] = float(m_hat[-1]) if len(m_hat) else None
    if mt is not None and len(ts):
        t_end = ts[-1] + 1e-9
        changes = [c for c in mass_change_times(truth) if ts[0] < c < t_end] if truth is not None else []
        bounds = [ts[0]] + changes + [t_end]
        out["mass_conv_time_s"] = _convergence(ts, m_hat, mt, bounds[0], bounds[1])
        out["mass_reconv"] = [
            {"t_change_s": c, "reconv_time_s": _num(_convergence(ts, m_hat, mt, c, bounds[i + 2]))}
            for i, c in enumerate(changes)
        ]
        out["mass_final_err_kg"] = float(m_hat[-1] - mt[-1])
        out["mass_final_err_pct"] = float(100.0 * (m_hat[-1] - mt[-1]) / mt[-1]) if mt[-1] else math.nan
    else:
        out["mass_conv_time_s"] = math.nan
        out["mass_reconv"] = []
        out["mass_final_err_kg"] = math.nan
        out["mass_final_err_pct"] = math.nan

    # motor saturation: any motor at or above SAT_LEVEL, integrated over the armed samples
    if all(f"u{i}" in log for i in range(1, 5)) and len(ts):
        u = np.stack([np.asarray(log[f"u{i}"], dtype=float)[sel] for i in range(1, 5)])
        sat = np.nanmax(u, axis=0) >= SAT_LEVEL
        dt = np.diff(ts)
        dt = np.append(dt, np.median(dt) if len(dt) else 0.0)
        dt = np.where(dt > 0.2, 0.0, dt)  # do not count the gaps between armed segments
        out["saturation_time_s"] = float(np.sum(dt[sat]))
        out["saturation_fraction"] = float(np.mean(sat))
    else:
        out["saturation_time_s"] = math.nan
        out["saturation_fraction"] = math.nan

    out["log_duration_s"] = float(t[-1] - t[0]) if n else 0.0
    out["flight_duration_s"] = float(ts[-1] - ts[0]) if armed.any() else 0.0
    out["rate_hz"] = float(1.0 / np.median(np.diff(ts))) if len(ts) > 2 and np.median(np.diff(ts)) > 0 else math.nan
    out["events"] = [{"t_s": float(e[0]), "severity": int(e[1]), "text": str(e[2])} for e in events]
    return out


# ------------------------------------------------------------------------------------------
_SEV = {0: "EMERGENCY", 1: "ALERT", 2: "CRITICAL", 3: "ERROR", 4: "WARNING", 5: "NOTICE", 6: "INFO", 7: "DEBUG"}

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1100px;color:#222;padding:0 1em}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left;font-size:.92em}
th{background:#f2f2f2}td.n{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1.5em 0}img{max-width:100%;border:1px solid #eee}figcaption{font-size:.9em;color:#555}
.sev0,.sev1,.sev2,.sev3{color:#b00}.sev4{color:#a60}.note{color:#666;font-size:.9em}
"""


def _fmt(v: Any, unit: str = "", digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{digits}g} {unit}".strip()
    return f"{v} {unit}".strip()


def _summary_rows(m: dict[str, Any]) -> list[tuple[str, str]]:
    src = m["tracking_source"]
    rows = [
        ("flight duration (armed)", _fmt(m["flight_duration_s"], "s")),
        ("log duration", _fmt(m["log_duration_s"], "s")),
        ("control rate", _fmt(m["rate_hz"], "Hz")),
        (f"altitude tracking RMSE (z_d vs {src})", _fmt(m["alt_rmse_m"], "m")),
        (f"altitude max |error| (vs {src})", _fmt(m["alt_max_err_m"], "m")),
        (f"attitude RMSE roll+pitch (vs {src})", _fmt(m["attitude_rmse_rad"], "rad")),
        (f"roll RMSE (vs {src})", _fmt(m["roll_rmse_rad"], "rad")),
        (f"pitch RMSE (vs {src})", _fmt(m["pitch_rmse_rad"], "rad")),
        (f"yaw RMSE (vs {src})", _fmt(m["yaw_rmse_rad"], "rad")),
    ]
    if "alt_est_rmse_m" in m:
        rows.append(("altitude estimate RMSE (estimate vs truth)", _fmt(m["alt_est_rmse_m"], "m")))
    ms = m.get("mass_source")
    rows += [
        (f"mass estimate convergence to {MASS_TOL:.0%} (true mass from {ms or 'n/a'})",
         _fmt(m["mass_conv_time_s"], "s after take-off") if ms else "n/a (no true mass)"),
        ("mass estimate final", _fmt(m["mass_hat_final_kg"], "kg")),
        ("true mass final", _fmt(m["mass_true_final_kg"], "kg")),
        ("mass estimate final error", _fmt(m["mass_final_err_kg"], "kg")
         + (f" ({m['mass_final_err_pct']:+.2f} %)" if m["mass_final_err_pct"] is not None
            and math.isfinite(m["mass_final_err_pct"]) else "")),
    ]
    for rc in m["mass_reconv"]:
        rows.append((f"mass re-convergence after change at {rc['t_change_s']:.2f} s",
                     _fmt(rc["reconv_time_s"], "s")))
    rows.append((f"time in motor saturation (any u >= {SAT_LEVEL})",
                 _fmt(m["saturation_time_s"], "s")
                 + (f" ({100 * m['saturation_fraction']:.2f} % of armed samples)"
                    if math.isfinite(m["saturation_fraction"]) else "")))
    rows.append(("events / failsafes", str(len(m["events"]))))
    return rows


def _table(rows: Iterable[Sequence[str]], header: Sequence[str] | None = None, cls_last: str = "") -> str:
    h = ""
    if header:
        h = "<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in header) + "</tr>"
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table>{h}{body}</table>"


def _jsonable(m: Any) -> Any:
    if isinstance(m, dict):
        return {k: _jsonable(v) for k, v in m.items()}
    if isinstance(m, (list, tuple)):
        return [_jsonable(v) for v in m]
    if isinstance(m, (float, np.floating)):
        return _num(m)
    if isinstance(m, np.integer):
        return int(m)
    return m


def write_report_data(
    log: Mapping[str, np.ndarray],
    truth: Mapping[str, np.ndarray] | None,
    out_html: str | os.PathLike,
    params: Mapping[str, Any] | None = None,
    *,
    events: Sequence[tuple[float, int, str]] = (),
    info: Mapping[str, Any] | None = None,
    changed_params: Sequence[tuple[float, str, float]] = (),
    true_mass: float | None = None,
    title: str | None = None,
    source: str | None = None,
) -> Path:
    """The report from in-memory traces (a ``TraceRecorder.to_dict()`` or a loaded log)."""
    out = Path(out_html)
    out.parent.mkdir(parents=True, exist_ok=True)
    m = compute_metrics(log, truth, true_mass=true_mass, events=events)
    with tempfile.TemporaryDirectory(prefix="fcreport-") as tmp:
        figs = plot_flight(dict(log), dict(truth) if truth is not None else None, tmp,
                           true_mass=true_mass)
        imgs = [(p.stem, base64.b64encode(p.read_bytes()).decode("ascii")) for p in figs]
    title = title or "Flight report"
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p class='note'>{html.escape(source or '')} &middot; generated "
        f"{_dt.datetime.now(_dt.UTC):%Y-%m-%d %H:%M:%S} UTC &middot; "
        f"adaptive SMC with mass estimation and super-twisting observer (Telli et al.). "
        f"Errors: reference minus {m['tracking_source']}, over the {m['metric_samples']} samples with the "
        f"controller in charge; altitudes z up, angles in rad.</p>",
        "<h2>Summary</h2>", _table(_summary_rows(m), ("quantity", "value")),
        "<h2>Events and failsafes</h2>",
    ]
    if m["events"]:
        parts.append("<table><tr><th>time (s)</th><th>severity</th><th>message</th></tr>" + "".join(
            f"<tr class='sev{e['severity']}'><td class='n'>{e['t_s']:.3f}</td>"
            f"<td>{_SEV.get(e['severity'], e['severity'])}</td><td>{html.escape(e['text'])}</td></tr>"
            for e in m["events"]) + "</table>")
    else:
        parts.append("<p class='note'>none logged</p>")
    parts.append("<h2>Figures</h2>")
    captions = {v: k for k, v in FIGURES.items()}
    for stem, b64 in imgs:
        num = captions.get(stem)
        parts.append(f"<figure id='{stem}'><img alt='{stem}' src='data:image/png;base64,{b64}'>"
                     f"<figcaption>{f'Fig. {num}' if num else stem} ({stem}.png)</figcaption></figure>")
    parts.append("<h2>Parameters</h2>")
    p = dict(params or {})
    if p:
        parts.append(_table(((k, f"{v:g}" if isinstance(v, (int, float)) else str(v)) for k, v in sorted(p.items())),
                            ("name", "value")))
    else:
        parts.append("<p class='note'>no parameters in the log</p>")
    if changed_params:
        parts.append("<p>Changed during the flight:</p>" + _table(
            ((f"{t:.3f}", k, f"{v:g}") for t, k, v in changed_params), ("time (s)", "name", "value")))
    if info:
        parts.append("<h2>Log information</h2>" + _table(((k, str(v)) for k, v in info.items()), ("key", "value")))
    payload = json.dumps(_jsonable(m), sort_keys=True).replace("</", "<\\/")
    parts.append(f"<script type='application/json' id='metrics'>{payload}</script>")
    parts.append("</body></html>")
    out.write_text("\n".join(parts), encoding="utf-8")
    return out


def write_report(
    log_path: str | os.PathLike,
    truth_path: str | os.PathLike | None = None,
    out_html: str | os.PathLike = "report.html",
    params: Mapping[str, Any] | None = None,
    *,
    true_mass: float | None = None,
    title: str | None = None,
) -> Path:
    """The report of one ULog (+ optional truth CSV). ``params`` are shown with (and override)
    the log's own parameters ('P' messages). Raises ``LogError`` on an unusable file."""
    from mavlink_tools.logs import LogError, load_truth_csv, read_ulog

    fl = read_ulog(log_path)
    if len(fl.data["t"]) == 0:
        raise LogError(f"{log_path}: no records in the log")
    truth = load_truth_csv(truth_path) if truth_path else None
    allp: dict[str, Any] = dict(fl.params)
    allp.update(params or {})
    return write_report_data(
        fl.data, truth, out_html, allp, events=fl.events, info=fl.info,
        changed_params=fl.changed_params, true_mass=true_mass,
        title=title or f"Flight report: {Path(log_path).name}",
        source=f"log {Path(log_path).name}" + (f", truth {Path(truth_path).name}" if truth_path else "")
        + (" (truncated log: read up to the last complete record)" if fl.truncated else ""),
    )


def read_metrics(html_path: str | os.PathLike) -> dict[str, Any]:
    """The metrics JSON embedded in a report."""
    text = Path(html_path).read_text(encoding="utf-8")
    start = text.index("id='metrics'>") + len("id='metrics'>")
    end = text.index("</script>", start)
    return json.loads(text[start:end].replace("<\\/", "</"))


# ------------------------------------------------------------------------------------------
# command line: `mavtool report`
def add_arguments(ap: Any) -> None:
    ap.add_argument("log", help="flight log (.ulg), or a directory (its newest .ulg)")
    ap.add_argument("--truth", metavar="CSV", help="the simulator's ground-truth CSV (sim-bridge --log)")
    ap.add_argument("-o", "--out", metavar="HTML", default="report.html", help="output file (default: report.html)")
    ap.add_argument("--mass", type=float, metavar="KG", help="true mass when there is no truth CSV")
    ap.add_argument("--title", help="page title")


def report_command(log: str, out_html: str = "report.html", truth: str | None = None,
                   true_mass: float | None = None, title: str | None = None) -> Path:
    from mavlink_tools.logs import LogError, latest_log

    lp = Path(log)
    if lp.is_dir():
        lp = latest_log(lp)
    if not lp.exists():
        raise LogError(f"{lp}: no such file")
    return write_report(lp, truth, out_html, None, true_mass=true_mass, title=title)


def run(ns: Any) -> int:
    import sys

    from mavlink_tools.logs import LogError

    try:
        p = report_command(ns.log, ns.out, ns.truth, ns.mass, ns.title)
    except (LogError, ValueError, OSError) as exc:
        print(f"mavtool report: {exc}", file=sys.stderr)
        return 1
    print(p)
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="mavtool report", description="One self-contained HTML flight report.")
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
