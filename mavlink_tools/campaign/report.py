"""report.html of a campaign: one self-contained page (figures as embedded PNG, no external assets).

- the summary per controller (success rate, p50 / p95 / max of every metric) and the failure reasons;
- robustness maps: the success rate and the median of ``[report] metric`` over two sampled keys
  (``[report] map``; default the first two numeric sampled columns), one panel per controller side
  by side on one colour scale; one sampled key gives curves instead;
- histograms of every metric, the controllers overlaid on the same bins;
- the worst flights of each controller (failures first, then the largest metric), each with its
  exact files under replay/ and one command that replays it in SITL (and the in-process one).
The summary is also embedded as JSON (``<script type="application/json" id="summary">``).
"""
from __future__ import annotations

import base64
import html
import io
import json
import math
from pathlib import Path

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(nrows: int, ncols: int, size, right: float = 0.97):
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)  # fixed margins: a layout engine costs seconds per figure
    axes = fig.subplots(nrows, ncols, squeeze=False)
    fig.subplots_adjust(left=0.1, right=right, bottom=0.08, top=0.93, wspace=0.3, hspace=0.45)
    return fig, axes


def _edges(vals, n: int, categorical: bool, span: tuple | None = None):
    import numpy as np

    v = np.asarray(vals, dtype=float)
    if span is not None and not categorical:  # a uniform distribution: bins over its whole range
        e = np.linspace(span[0], span[1], n + 1)
        return e, (e[1:] + e[:-1]) / 2
    if categorical:
        u = np.unique(v)
        if len(u) == 1:
            return np.array([u[0] - 0.5, u[0] + 0.5]), u
        mids = (u[1:] + u[:-1]) / 2
        e = np.concatenate([[u[0] - (mids[0] - u[0])], mids, [u[-1] + (u[-1] - mids[-1])]])
        return e, u
    lo, hi = float(np.nanmin(v)), float(np.nanmax(v))
    if hi <= lo:
        hi = lo + 1e-9
    e = np.linspace(lo, hi, n + 1)
    return e, (e[1:] + e[:-1]) / 2


def _dist_of(spec, col: str):
    for d in spec.dists:
        if col in d.columns():
            return d
    return None


def _is_grid(spec, col: str) -> bool:
    d = _dist_of(spec, col)
    return d is not None and d.kind in ("grid", "choice")


def _span(spec, col: str):
    d = _dist_of(spec, col)
    return d.args if d is not None and d.kind == "uniform" and d.args[1] > d.args[0] else None


def robustness_maps(spec, rows: list[dict], metric: str) -> str | None:
    """The maps as one PNG (base64), or None when nothing is sampled."""
    import numpy as np

    keys = list(spec.report.map)
    if not keys:
        return None
    ctrls = list(spec.controllers)
    if len(keys) == 1:
        k = keys[0]
        ex, centers = _edges([r[k] for r in rows], spec.report.bins, _is_grid(spec, k), _span(spec, k))
        fig, ax = _figure(1, 2, (11.0, 4.0))
        for j, c in enumerate(ctrls):
            rs = [r for r in rows if r["controller"] == c]
            x = np.asarray([r[k] for r in rs], float)
            idx = np.clip(np.digitize(x, ex) - 1, 0, len(centers) - 1)
            sr = [np.mean([rs[i]["success"] for i in np.flatnonzero(idx == b)]) if (idx == b).any() else np.nan
                  for b in range(len(centers))]
            med = [np.nanmedian([_f(rs[i].get(metric)) for i in np.flatnonzero(idx == b)]) if (idx == b).any()
                   else np.nan for b in range(len(centers))]
            ax[0, 0].plot(centers, sr, "o-", color=_COLORS[j % 6], label=c)
            ax[0, 1].plot(centers, med, "o-", color=_COLORS[j % 6], label=c)
        ax[0, 0].set_ylim(-0.05, 1.05)
        for a, lab in ((ax[0, 0], "success rate"), (ax[0, 1], f"{metric} (median)")):
            a.set_xlabel(k)
            a.set_ylabel(lab)
            a.grid(True, alpha=0.4)
            a.legend(fontsize="small")
        return _png(fig)
    kx, ky = keys
    ex, cx = _edges([r[kx] for r in rows], spec.report.bins, _is_grid(spec, kx), _span(spec, kx))
    ey, cy = _edges([r[ky] for r in rows], spec.report.bins, _is_grid(spec, ky), _span(spec, ky))
    grids = {}
    for c in ctrls:
        rs = [r for r in rows if r["controller"] == c]
        ix = np.clip(np.digitize([r[kx] for r in rs], ex) - 1, 0, len(cx) - 1)
        iy = np.clip(np.digitize([r[ky] for r in rs], ey) - 1, 0, len(cy) - 1)
        ok = np.full((len(cy), len(cx)), np.nan)
        med = np.full((len(cy), len(cx)), np.nan)
        cnt = np.zeros((len(cy), len(cx)), int)
        for b_y in range(len(cy)):
            for b_x in range(len(cx)):
                sel = np.flatnonzero((ix == b_x) & (iy == b_y))
                cnt[b_y, b_x] = sel.size
                if sel.size:
                    ok[b_y, b_x] = np.mean([rs[i]["success"] for i in sel])
                    vals = [_f(rs[i].get(metric)) for i in sel]
                    vals = [v for v in vals if math.isfinite(v)]
                    if vals:
                        med[b_y, b_x] = float(np.median(vals))
        grids[c] = (ok, med, cnt)
    allmed = np.concatenate([g[1].ravel() for g in grids.values()])
    allmed = allmed[np.isfinite(allmed)]
    vmin, vmax = (float(allmed.min()), float(allmed.max())) if allmed.size else (0.0, 1.0)
    n = len(ctrls)
    fig, ax = _figure(2, n, (4.4 * n + 1.4, 7.6), right=0.86)
    for j, c in enumerate(ctrls):
        ok, med, cnt = grids[c]
        for row, (data, cmap, lo, hi, lab) in enumerate(((ok, "RdYlGn", 0.0, 1.0, "success rate"),
                                                         (med, "viridis", vmin, vmax, f"{metric} (median)"))):
            a = ax[row, j]
            im = a.pcolormesh(ex, ey, data, cmap=cmap, vmin=lo, vmax=hi, shading="flat")
            a.set_title(f"{c}: {lab}", fontsize="medium")
            a.set_xlabel(kx)
            a.set_ylabel(ky)
            if row == 0:
                for b_y in range(len(cy)):
                    for b_x in range(len(cx)):
                        if cnt[b_y, b_x] and math.isfinite(ok[b_y, b_x]):
                            a.text(cx[b_x], cy[b_y], f"{ok[b_y, b_x]:.0%}", ha="center", va="center",
                                   fontsize=7)
            if j == n - 1:
                cax = fig.add_axes([0.89, 0.55 - 0.47 * row, 0.015, 0.38])
                fig.colorbar(im, cax=cax, label=lab)
    return _png(fig)


def _f(v) -> float:
    return float(v) if v is not None else math.nan


def histograms(spec, rows: list[dict], metrics: tuple[str, ...]) -> str | None:
    import numpy as np

    have = [m for m in metrics if any(r.get(m) is not None for r in rows)]
    if not have:
        return None
    ncol = 3
    nrow = math.ceil(len(have) / ncol)
    fig, ax = _figure(nrow, ncol, (12.0, 3.0 * nrow + 0.5))
    for i, m in enumerate(have):
        a = ax[i // ncol, i % ncol]
        allv = np.asarray([r[m] for r in rows if r.get(m) is not None], float)
        bins = np.histogram_bin_edges(allv, bins=20) if allv.size else 10
        for j, c in enumerate(spec.controllers):
            v = [r[m] for r in rows if r["controller"] == c and r.get(m) is not None]
            if v:
                a.hist(v, bins=bins, histtype="step", lw=1.4, color=_COLORS[j % 6], label=f"{c} ({len(v)})")
        a.set_title(m, fontsize="medium")
        a.grid(True, alpha=0.3)
        a.legend(fontsize="x-small")
    for k in range(len(have), nrow * ncol):
        ax[k // ncol, k % ncol].set_visible(False)
    return _png(fig)


def _severity(r: dict) -> int:
    """Failures by the verdict's order (errors, crashes, failsafes, envelope, ...), successes last."""
    from mavlink_tools.campaign.flight import REASONS

    if r["success"]:
        return len(REASONS)
    f = r.get("failure") or ""
    return next((i for i, x in enumerate(REASONS) if f.startswith(x)), len(REASONS) - 1)


def worst_flights(spec, rows: list[dict], metric: str, k: int) -> list[dict]:
    """Per controller the k worst rows: failed flights first (crashes before failsafes before leaving
    the envelope), then by the metric, largest first."""
    out = []
    for c in spec.controllers:
        rs = [r for r in rows if r["controller"] == c]
        rs.sort(key=lambda r: (_severity(r), -_f(r.get(metric)) if r.get(metric) is not None else 0.0,
                               r["flight"]))
        out += rs[:k]
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def _table(head, rows) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in head)
    b = "".join("<tr>" + "".join(f"<td>{x}</td>" for x in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>"


def write_report(spec, rows: list[dict], summ: dict, out_dir: Path, metrics: tuple[str, ...], info=None,
                 replays: list | None = None) -> Path:
    """Write report.html; ``replays`` (a list) receives (controller, flight, failure, SITL command)
    of every worst flight listed, worst first per controller."""
    from mavlink_tools.campaign.api import flight_spec_of, write_replay
    from mavlink_tools.campaign.results import failure_counts

    out = Path(out_dir)
    metric = spec.report.metric
    parts = [f"<h1>Campaign {html.escape(spec.name)}</h1>",
             f"<p>{spec.n_samples} sampled flights x {len(spec.controllers)} controllers "
             f"({', '.join(html.escape(c) for c in spec.controllers)}), profile "
             f"<code>{html.escape(spec.profile)}</code>, {spec.duration:g} s each then LAND, seed {spec.seed}. "
             f"Sampled: {', '.join(f'<code>{html.escape(d.key)}</code> ({d.kind})' for d in spec.dists) or 'nothing'}."
             f" Judged on the simulator's ground truth.</p>"]
    if info is not None and info.ran:
        oh = info.overhead
        parts.append(f"<p>This run: {info.ran} flights on {html.escape(info.scheduler)} in {info.wall_s:.1f} s "
                     f"({info.steps / info.wall_s:.0f} steps/s"
                     + (f", scheduling overhead {oh:.1%}" if oh is not None else "") + ")"
                     + (f"; {info.done_before} resumed from disk" if info.done_before else "") + ".</p>")
    head = ["controller", "flights", "success"] + [f"{m} p50 / p95 / max" for m in metrics]
    body = []
    for c, s in summ["controllers"].items():
        cells = [f"<b>{html.escape(c)}</b>", str(s["flights"]),
                 "-" if s["success_rate"] is None else f"{s['success_rate']:.1%}"]
        for m in metrics:
            p = s["metrics"][m]
            cells.append(" / ".join(_fmt(p[q]) for q in ("p50", "p95", "max")))
        body.append(cells)
    parts += ["<h2>Summary</h2>", _table(head, body)]
    fc = failure_counts(rows, spec.controllers)
    parts += ["<h2>Failures</h2>",
              _table(["controller", "reasons"],
                     [[html.escape(c), html.escape(", ".join(f"{k}: {v}" for k, v in d.items()) or "none")]
                      for c, d in fc.items()])]
    try:
        img = robustness_maps(spec, rows, metric)
    except Exception as exc:  # noqa: BLE001 - a report must not lose the results
        img, parts = None, parts + [f"<p>robustness maps failed: {html.escape(str(exc))}</p>"]
    if img:
        parts += [f"<h2>Robustness maps: {html.escape(' x '.join(spec.report.map))}</h2>",
                  f"<img alt='robustness maps' src='data:image/png;base64,{img}'>"]
    img = histograms(spec, rows, metrics)
    if img:
        parts += ["<h2>Histograms</h2>", f"<img alt='histograms' src='data:image/png;base64,{img}'>"]
    worst = worst_flights(spec, rows, metric, spec.report.worst)
    if worst:
        scols = spec.sample_columns()
        wrows = []
        for r in worst:
            fs = flight_spec_of(spec, r["flight"], r["controller"])
            _, cmd = write_replay(fs, out, str(spec.path))
            if replays is not None:
                replays.append((r["controller"], r["flight"], r.get("failure") or "", cmd))
            inproc = (f"mavtool campaign replay {spec.path} --flight {r['flight']} --controller {r['controller']} "
                      f"--csv flight-{r['flight']}-{r['controller']}.csv")
            wrows.append([str(r["flight"]), html.escape(r["controller"]), _fmt(r["success"]),
                          html.escape(r.get("failure") or ""), _fmt(r.get(metric)),
                          "<br>".join(f"{html.escape(c)} = {_fmt(r.get(c))}" for c in scols) or "-",
                          f"<pre>{html.escape(cmd)}</pre><pre>{html.escape(inproc)}</pre>"])
        parts += [f"<h2>Worst flights (failures first, worst kind first; then the largest {html.escape(metric)})</h2>",
                  "<p>Each replays with the exact sampled scenario, airframe and parameters (files under "
                  "<code>replay/</code>): in SITL with the first command (fly the profile with any ground "
                  "station), or bit for bit in-process with the second.</p>",
                  _table(["flight", "controller", "success", "failure", metric, "sampled", "replay"], wrows)]
    style = ("body{font-family:sans-serif;max-width:1400px;margin:1em auto;padding:0 1em}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;padding:3px 6px;"
             "font-size:13px;vertical-align:top}pre{margin:0;white-space:pre-wrap;font-size:12px}"
             "img{max-width:100%}")
    doc = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>campaign {html.escape(spec.name)}</title>"
           f"<style>{style}</style></head><body>" + "\n".join(parts)
           + f"<script type='application/json' id='summary'>{json.dumps(summ)}</script></body></html>")
    path = out / "report.html"
    path.write_text(doc)
    return path
